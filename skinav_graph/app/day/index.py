"""The day's index: one row per run (CSV and a self-contained HTML page) and every segment (CSV). Edge: files.

``index.csv`` columns: ``run``, ``start_utc`` (ISO, where the recording's absolute time is known),
``start_s`` (recording clock), ``duration_s``, ``vertical_drop_m``, ``top_speed_kmh``, ``distance_m``,
``gate_time_s`` (first to last gate crossed; empty without gates), ``gates_crossed``, ``solution`` (the
solution the facts come from, or ``gnss``), ``position_rms_m`` (against the reference, when there is one),
``folder``. ``segments.csv``: ``kind, start_s, end_s, duration_s`` for the whole day.
"""
from __future__ import annotations

import csv
import html
import io
from pathlib import Path

from ...io.atomic import atomic_write_text

INDEX_COLUMNS = ("run", "start_utc", "start_s", "duration_s", "vertical_drop_m", "top_speed_kmh", "distance_m",
                 "gate_time_s", "gates_crossed", "solution", "position_rms_m", "folder")


def _r(x, nd):
    return "" if x is None else round(float(x), nd)


def index_row(k: int, rec: dict, epoch: float | None, folder: str | None) -> dict:
    f = rec["facts"]
    start = f.get("start_s")
    utc = ""
    if epoch is not None and start is not None:
        # lazy import: +132 ms of import time, paid only when this runs
        from ...io.timesys import iso_utc_from_gpst_unix
        utc = iso_utc_from_gpst_unix(epoch + start, 0)
    top = f.get("top_speed_mps")
    return {"run": k + 1, "start_utc": utc, "start_s": _r(start, 2), "duration_s": _r(f.get("duration_s"), 2),
            "vertical_drop_m": _r(f.get("vertical_drop_m"), 1), "top_speed_kmh": _r(None if top is None else 3.6 * top, 1),
            "distance_m": _r(f.get("distance_m"), 0), "gate_time_s": _r(f.get("gate_time_s"), 2),
            "gates_crossed": f.get("gates_crossed", 0), "solution": rec.get("solution", ""),
            "position_rms_m": _r(rec.get("position_rms_m"), 3), "folder": folder or ""}


def _csv(rows: list[dict], columns) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns), lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def write_index(out_dir: Path, name: str, rows: list[dict], segments, epoch: float | None) -> None:
    out_dir = Path(out_dir)
    atomic_write_text(out_dir / "index.csv", _csv(rows, INDEX_COLUMNS))
    seg_rows = [{"kind": s.kind, "start_s": round(s.start_s, 2), "end_s": round(s.end_s, 2),
                 "duration_s": round(s.duration_s, 2)} for s in segments]
    atomic_write_text(out_dir / "segments.csv", _csv(seg_rows, ("kind", "start_s", "end_s", "duration_s")))
    atomic_write_text(out_dir / "index.html", index_html(name, rows, segments))


def index_html(name: str, rows: list[dict], segments) -> str:
    heads = ["run", "start (UTC)", "duration s", "vertical drop m", "top speed km/h", "distance m", "gate time s",
             "gates", "solution", "position RMS m", "folder"]
    keys = ["run", "start_utc", "duration_s", "vertical_drop_m", "top_speed_kmh", "distance_m", "gate_time_s",
            "gates_crossed", "solution", "position_rms_m", "folder"]
    body = []
    for r in rows:
        cells = []
        for k in keys:
            v = html.escape(str(r[k]))
            if k == "folder" and r[k]:
                v = f'<a href="{v}/solution/">{v}</a>'
            cells.append(f"<td>{v}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    counts = {}
    for s in segments:
        counts[s.kind] = counts.get(s.kind, 0) + 1
    summary = ", ".join(f"{n} {k}" for k, n in counts.items())
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(name)}: runs</title>
<style>body{{font-family:sans-serif;margin:2em}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:4px 8px;text-align:right}}th{{background:#eee}}</style></head>
<body><h1>{html.escape(name)}</h1>
<p>{len(rows)} runs; segments of the day: {html.escape(summary)}.</p>
<table><thead><tr>{''.join(f'<th>{h}</th>' for h in heads)}</tr></thead>
<tbody>
{chr(10).join(body)}
</tbody></table></body></html>
"""


__all__ = ["write_index", "index_row", "index_html", "INDEX_COLUMNS"]
