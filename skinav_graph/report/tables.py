"""The paper's tables from campaign records, side by side for every solver, as Markdown, CSV and JSON.

Tables 1 and 2: maximum PVA errors per outage scenario over all runs, without and with magnetometer updates
(the row "GNSS throughout" is the maximum over the motion part, the outage rows the maximum inside the outage
window). Table 3: their difference (with − without) in cm, cm/s and degrees, as the paper prints it. Table 4: RMS
per run without outages, with the mean row. These use the clean runs only.

The stress table (:func:`stress_table`) puts every fault of a campaign's fault axis beside the clean run, per
solver: RMS and maximum errors of position, velocity and attitude, their ratio to the clean run's, the mean NEES
with its 95 % bounds, and a verdict.
"""
from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from ..evaluate.metrics import chi2_bounds
from ..io.jsonout import dumps_json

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


def is_clean(record: dict) -> bool:
    """A record of a clean run (records without a fault axis are clean)."""
    return record.get("fault", "clean") == "clean"


def campaign_tables(records: list[dict], *, rms_magnetometer: bool = False) -> dict:
    """{"table1": {solution: {row: {key: value}}}, "table2": ..., "table3": ..., "table4": {solution: {run: ...,
    "mean": ...}}} from the clean campaign records."""
    records = [r for r in records if is_clean(r)]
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
    if tables.get("stress"):
        parts.append(stress_markdown(tables["stress"]))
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


# ---- the stress table -----------------------------------------------------------------------------------------
STRESS_GROUPS = (("position", ("e", "n", "h"), "m"), ("velocity", ("ve", "vn", "vd"), "m/s"),
                 ("attitude", ("roll", "pitch", "heading"), "deg"))
STRESS_RULE = ("RMS = root-sum-square of the per-axis RMS (mean over the runs), max = worst axis (max over the runs), "
               "both over the motion part with GNSS throughout, outside IMU gaps (the motion there was not "
               "measured; the NEES includes them); ratio = fault / clean run (same runs, same "
               "magnetometer setting). Verdict: pass when every ratio is at most the fault's max_ratio and the mean "
               "NEES (mean over the M runs of each run's mean) lies inside the 95 % bounds of the mean of M "
               "χ²(dof) samples, χ²_{M·dof}(0.025, 0.975)/M (conservative for a time average); error when the "
               "solver failed.")


def _group_values(metrics: dict, keys) -> tuple[float, float]:
    """(root-sum-square of the per-axis RMS, worst-axis maximum) of one solution's metrics."""
    rms = float(np.sqrt(sum(float(metrics["rms"][k]) ** 2 for k in keys)))
    return rms, float(max(float(metrics["max"][k]) for k in keys))


def _mean(values) -> float:
    v = np.asarray(values, float)
    return float(np.mean(v)) if v.size else float("nan")


def stress_table(records: list[dict], faults: list[str]) -> dict:
    """{"rule": text, "rows": [...]}: one row per fault (the clean run first) × magnetometer setting × solver.

    A row holds, per group g of ``STRESS_GROUPS``, ``g_rms``, ``g_max`` (fault runs), ``g_rms_clean``,
    ``g_max_clean`` and ``g_rms_ratio``, ``g_max_ratio``; ``nees_mean``, ``nees_bounds`` (95 %), ``max_ratio``,
    ``runs``, ``verdict`` ("pass", "fail", "error") with ``reasons``. Only cells without outage are used.
    """
    base = [r for r in records if float(r["outage_s"]) == 0.0]
    clean = {(r["run"], bool(r["magnetometer"])): r for r in base if is_clean(r)}
    solvers = list(dict.fromkeys(s for r in clean.values() for s in r.get("final", {})))
    rows = []
    # one clean row per run variant (another sensor grade: the baseline of its own faults, 'fault @variant')
    variants = list(dict.fromkeys(r.get("variant", "base") for r in clean.values()))
    groups = [("clean" if v == "base" else f"clean @{v}",
               lambda r, v=v: is_clean(r) and r.get("variant", "base") == v) for v in variants]
    groups += [(f, lambda r, f=f: r.get("fault", "clean") == f) for f in faults if f != "clean"]
    for fault, member in groups:
        for mag in sorted({m for _, m in clean}):
            runs = [r for r in base if member(r) and bool(r["magnetometer"]) == mag and (r["run"], mag) in clean]
            for solver in solvers:
                pairs = [(r, clean[(r["run"], mag)]) for r in runs]
                pairs = [(r, c) for r, c in pairs if solver in c.get("final", {})]
                if not pairs:
                    continue
                sol = pairs[0][1]["final"][solver]
                row = {"fault": fault, "magnetometer": mag, "solver": solver, "solution": sol,
                       "max_ratio": float(pairs[0][0].get("max_ratio", 1.0 if _is_clean_row(fault) else 1.5))}
                failed = [f"{r['run']}: {r['failed'][solver]}" for r, _ in pairs if solver in r.get("failed", {})]
                ok = [(r["solutions"][sol], c["solutions"][sol]) for r, c in pairs
                      if solver not in r.get("failed", {}) and sol in r["solutions"] and sol in c["solutions"]]
                row["runs"] = len(ok)
                reasons = []
                for g, keys, _ in STRESS_GROUPS:
                    for part, agg in (("rms", _mean), ("max", lambda v: float(np.max(v)) if len(v) else float("nan"))):
                        i = 0 if part == "rms" else 1
                        val = agg([_group_values(m, keys)[i] for m, _ in ok])
                        ref = agg([_group_values(c, keys)[i] for _, c in ok])
                        ratio = val / ref if ref > 0 else float("nan")
                        row.update({f"{g}_{part}": val, f"{g}_{part}_clean": ref, f"{g}_{part}_ratio": ratio})
                        if not ratio <= row["max_ratio"] and np.isfinite(ratio):
                            reasons.append(f"{g} {part} ×{ratio:.2f}")
                nees = [m.get("nees", {}).get("mean", float("nan")) for m, _ in ok]
                dof = int(ok[0][0].get("nees", {}).get("dof", 9)) if ok else 9
                row["nees_mean"] = _mean(nees)
                row["nees_dof"] = dof
                lo, hi = (b / max(len(ok), 1) for b in chi2_bounds(dof * max(len(ok), 1)))
                row["nees_bounds"] = [lo, hi]
                if np.isfinite(row["nees_mean"]) and not lo <= row["nees_mean"] <= hi:
                    reasons.append(f"NEES {row['nees_mean']:.1f} outside [{lo:.1f}, {hi:.1f}]")
                verdicts = [(r.get("quality") or {}).get(solver) for r, _ in pairs]
                order = ("ok", "warning", "failed")
                seen = [v["verdict"] for v in verdicts if v]
                row["quality"] = max(seen, key=order.index) if seen else None
                if failed:
                    row["verdict"], reasons = "error", failed
                else:
                    row["verdict"] = "fail" if reasons else "pass"
                if row["verdict"] == "fail" and row["quality"] != "failed":
                    reasons.append("silent: the quality verdict did not fail")
                row["reasons"] = reasons
                rows.append(row)
    return {"rule": STRESS_RULE, "rows": rows}


def _is_clean_row(fault: str) -> bool:
    """A clean row of the stress table: 'clean', or 'clean @variant' for a run variant's."""
    return fault == "clean" or fault.startswith("clean @")


def _stress_cell(row: dict, key: str) -> str:
    v, c, r = row[key], row[f"{key}_clean"], row[f"{key}_ratio"]
    if not np.isfinite(v):
        return "–"
    return f"{v:.2f} ({c:.2f}) ×{r:.1f}" if not _is_clean_row(row["fault"]) else f"{v:.2f}"


def stress_rows(stress: dict) -> tuple[list[str], list[list[str]]]:
    """(headers, rows) of the stress table for Markdown and the report."""
    rows = stress.get("rows", [])
    with_mag = len({r["magnetometer"] for r in rows}) > 1
    headers = ["fault", "solution"] + (["magnetometer"] if with_mag else [])
    for g, _, unit in STRESS_GROUPS:
        headers += [f"{g} RMS [{unit}]", f"{g} max [{unit}]"]
    headers += ["NEES mean [95 % bounds]", "limit", "quality", "verdict"]
    out = []
    for r in rows:
        cells = [r["fault"], r["solution"]] + (["with" if r["magnetometer"] else "without"] if with_mag else [])
        for g, _, _ in STRESS_GROUPS:
            cells += [_stress_cell(r, f"{g}_rms"), _stress_cell(r, f"{g}_max")]
        lo, hi = r["nees_bounds"]
        cells.append("–" if not np.isfinite(r["nees_mean"]) else f"{r['nees_mean']:.1f} [{lo:.1f}, {hi:.1f}]")
        cells.append(f"×{r['max_ratio']:g}" if not _is_clean_row(r["fault"]) else "")
        cells.append(r.get("quality") or "–")
        verdict = r["verdict"] + (f": {'; '.join(r['reasons'])}" if r["reasons"] else "")
        cells.append(verdict.replace("|", "/"))
        out.append(cells)
    return headers, out


def stress_worst(stress: dict) -> tuple[list[str], list[tuple[str, bool]], np.ndarray, dict]:
    """(faults, columns (solution, magnetometer), worst of the six error ratios (faults × columns, NaN where not
    solved or failed), verdicts {(i, j): "pass"|"fail"|"error"}) of the fault rows."""
    rows = [r for r in stress["rows"] if not _is_clean_row(r["fault"])]
    faults = list(dict.fromkeys(r["fault"] for r in rows))
    cols = list(dict.fromkeys((r["solution"], r["magnetometer"]) for r in rows))
    worst = np.full((len(faults), len(cols)), np.nan)
    verdicts = {}
    keys = [f"{g}_{p}_ratio" for g, _, _ in STRESS_GROUPS for p in ("rms", "max")]
    for r in rows:
        i, j = faults.index(r["fault"]), cols.index((r["solution"], r["magnetometer"]))
        vals = np.array([r[k] for k in keys], float)
        worst[i, j] = np.nanmax(vals) if np.isfinite(vals).any() else np.nan
        verdicts[i, j] = r["verdict"]
    return faults, cols, worst, verdicts


def stress_matrix_markdown(stress: dict) -> str:
    """Faults × solutions at a glance: the worst error ratio to the clean run and the verdict."""
    faults, cols, worst, verdicts = stress_worst(stress)
    with_mag = len({m for _, m in cols}) > 1
    head = [f"{s}{' (mag)' if m else ' (no mag)'}" if with_mag else s for s, m in cols]
    lines = ["| fault | " + " | ".join(head) + " |", "|---|" + "---:|" * len(cols)]
    for i, f in enumerate(faults):
        cells = []
        for j in range(len(cols)):
            v = verdicts.get((i, j))
            cells.append("" if v is None else "error" if v == "error" else f"×{worst[i, j]:.3g} {v}")
        lines.append(f"| {f} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def stress_markdown(stress: dict) -> str:
    headers, rows = stress_rows(stress)
    lines = ["### Stress table — every fault beside the clean run: value (clean) ×ratio\n", stress["rule"] + "\n",
             "Worst of the six ratios (position, velocity, attitude; RMS and max) and the verdict:\n",
             stress_matrix_markdown(stress) + "\n", "Every value:\n",
             "| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(c) + " |" for c in rows]
    passed = sum(r["verdict"] == "pass" for r in stress["rows"] if not _is_clean_row(r["fault"]))
    total = sum(not _is_clean_row(r["fault"]) for r in stress["rows"])
    lines.append(f"\n{passed} of {total} fault cells pass.\n")
    return "\n".join(lines)


def stress_csv(stress: dict) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    cols = ["fault", "magnetometer", "solver", "solution", "runs", "max_ratio"]
    for g, _, _ in STRESS_GROUPS:
        cols += [f"{g}_{p}{s}" for p in ("rms", "max") for s in ("", "_clean", "_ratio")]
    w.writerow(cols + ["nees_mean", "nees_low", "nees_high", "verdict", "reasons"])
    for r in stress["rows"]:
        w.writerow([r[c] if not isinstance(r[c], float) else repr(r[c]) for c in cols]
                   + [repr(r["nees_mean"]), repr(r["nees_bounds"][0]), repr(r["nees_bounds"][1]), r["verdict"],
                      "; ".join(r["reasons"])])
    return buf.getvalue()


def write_campaign_tables(folder: Path, name: str, tables: dict, records: list[dict], *, wall_s: float) -> None:
    """tables.md, tables.csv, tables.json and records.json (every cell's metrics) into ``folder``; stress.csv with
    a fault axis."""
    folder = Path(folder)
    faults = {r.get("fault", "clean") for r in records} - {"clean"}
    md = (f"# Campaign {name}\n\n{len(records)} cells ({sum(len(r['final']) for r in records)} solves), "
          f"{len({r['run'] for r in records})} runs{f', {len(faults)} faults' if faults else ''}, "
          f"{wall_s:.1f} s wall time.\n\n" + tables_markdown(tables))
    (folder / "tables.md").write_text(md, encoding="utf-8")
    (folder / "tables.csv").write_text(tables_csv(tables), encoding="utf-8")
    (folder / "tables.json").write_text(dumps_json({"name": name, "wall_s": wall_s, **tables}), encoding="utf-8")
    (folder / "records.json").write_text(dumps_json(records), encoding="utf-8")
    if tables.get("stress"):
        (folder / "stress.csv").write_text(stress_csv(tables["stress"]), encoding="utf-8")


__all__ = ["campaign_tables", "tables_markdown", "tables_csv", "write_campaign_tables", "stress_table",
           "stress_rows", "stress_worst", "stress_matrix_markdown", "stress_markdown", "stress_csv", "is_clean",
           "STRESS_GROUPS"]
