"""The paper's tables from campaign records, side by side for every solver, as Markdown, CSV and JSON.

Tables 1 and 2: maximum PVA errors per outage scenario over all runs, without and with magnetometer updates
(the row "GNSS throughout" is the maximum over the motion part, the outage rows the maximum inside the outage
window). Table 3: their difference (with − without) in cm, cm/s and degrees, as the paper prints it. Table 4: RMS
per run without outages, with the mean row.
"""
from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

KEYS = ("e", "n", "h", "ve", "vn", "vd", "roll", "pitch", "heading")
HEADERS = ("E", "N", "h", "vE", "vN", "vD", "roll", "pitch", "heading")
UNITS = ("m",) * 3 + ("m/s",) * 3 + ("deg",) * 3
DIFF_SCALE = (100.0,) * 6 + (1.0,) * 3          # Table 3: cm and cm/s
DIFF_UNITS = ("cm",) * 3 + ("cm/s",) * 3 + ("deg",) * 3


def _row_label(outage_s: float) -> str:
    return "GNSS throughout" if outage_s == 0 else f"GNSS outage of {outage_s:g} s"


def _final_solutions(records: list[dict]) -> list[str]:
    names = []
    for r in records:
        for sol in r["final"].values():
            if sol not in names:
                names.append(sol)
    return names


def _max_table(records: list[dict], magnetometer: bool, solutions: list[str]) -> dict:
    out: dict = {}
    durations = sorted({r["outage_s"] for r in records})
    for sol in solutions:
        rows = {}
        for d in durations:
            sel = [r for r in records if r["outage_s"] == d and r["magnetometer"] == magnetometer and sol in r["solutions"]]
            if not sel:
                continue
            field = "max" if d == 0 else "outage_max"
            rows[_row_label(d)] = {k: float(np.nanmax([r["solutions"][sol][field][k] for r in sel])) for k in KEYS}
            rows[_row_label(d)]["runs"] = len(sel)
        if rows:
            out[sol] = rows
    return out


def campaign_tables(records: list[dict], *, rms_magnetometer: bool = False) -> dict:
    """{"table1": {solution: {row: {key: value}}}, "table2": ..., "table3": ..., "table4": {solution: {run: ...,
    "mean": ...}}} from the campaign records."""
    sols = _final_solutions(records)
    t1 = _max_table(records, False, sols)
    t2 = _max_table(records, True, sols)
    t3 = {}
    for sol in sols:
        if sol in t1 and sol in t2:
            t3[sol] = {row: {k: (t2[sol][row][k] - t1[sol][row][k]) * s for k, s in zip(KEYS, DIFF_SCALE)}
                       for row in t1[sol] if row in t2[sol]}
    t4 = {}
    for sol in sols:
        sel = [r for r in records if r["outage_s"] == 0 and r["magnetometer"] == rms_magnetometer and sol in r["solutions"]]
        if sel:
            rows = {r["run"]: {k: float(r["solutions"][sol]["rms"][k]) for k in KEYS} for r in sel}
            rows["mean"] = {k: float(np.mean([rows[r["run"]][k] for r in sel])) for k in KEYS}
            t4[sol] = rows
    return {"table1": t1, "table2": t2, "table3": t3, "table4": t4, "rms_magnetometer": rms_magnetometer}


TITLES = {
    "table1": "Table 1 — maximum PVA errors, without magnetometer updates (max over runs; outage rows: inside the outage)",
    "table2": "Table 2 — maximum PVA errors, with magnetometer updates",
    "table3": "Table 3 — difference of the maximum errors, with minus without magnetometer updates",
    "table4": "Table 4 — RMS per run without outages, and the mean",
}


def _fmt(v: float, unit: str) -> str:
    return f"{v:.1f}" if unit in ("cm", "cm/s") else f"{v:.2f}"


def tables_markdown(tables: dict) -> str:
    parts = []
    for key in ("table1", "table2", "table3", "table4"):
        t = tables.get(key) or {}
        if not t:
            continue
        units = DIFF_UNITS if key == "table3" else UNITS
        title = TITLES[key]
        if key == "table4":
            title += f" ({'with' if tables.get('rms_magnetometer') else 'without'} magnetometer updates)"
        parts.append(f"### {title}\n")
        parts.append("| | solution | " + " | ".join(f"{h} [{u}]" for h, u in zip(HEADERS, units)) + " |")
        parts.append("|---|---|" + "---:|" * len(KEYS))
        rows = list(dict.fromkeys(r for sol in t.values() for r in sol))
        for row in rows:
            first = True
            for sol, data in t.items():
                if row not in data:
                    continue
                label = f"**{row}**" if row == "mean" else row
                vals = " | ".join(_fmt(data[row][k], u) for k, u in zip(KEYS, units))
                parts.append(f"| {label if first else ''} | {sol} | {vals} |")
                first = False
        parts.append("")
    return "\n".join(parts)


def tables_csv(tables: dict) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["table", "row", "solution"] + [f"{k}_{u.replace('/', 'p')}" for k, u in zip(KEYS, UNITS)])
    for key in ("table1", "table2", "table3", "table4"):
        for sol, rows in (tables.get(key) or {}).items():
            for row, vals in rows.items():
                w.writerow([key, row, sol] + [repr(float(vals[k])) for k in KEYS])
    return buf.getvalue()


def write_campaign_tables(folder: Path, name: str, tables: dict, records: list[dict], *, wall_s: float) -> None:
    """tables.md, tables.csv, tables.json and records.json (every cell's metrics) into ``folder``."""
    from ..pipeline import dumps_json
    folder = Path(folder)
    md = (f"# Campaign {name}\n\n{len(records)} solves, {len({r['run'] for r in records})} runs, "
          f"{wall_s:.1f} s wall time.\n\n" + tables_markdown(tables))
    (folder / "tables.md").write_text(md, encoding="utf-8")
    (folder / "tables.csv").write_text(tables_csv(tables), encoding="utf-8")
    (folder / "tables.json").write_text(dumps_json({"name": name, "wall_s": wall_s, **tables}), encoding="utf-8")
    (folder / "records.json").write_text(dumps_json(records), encoding="utf-8")


__all__ = ["campaign_tables", "tables_markdown", "tables_csv", "write_campaign_tables"]
