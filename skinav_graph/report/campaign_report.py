"""The campaign report: ``campaign_report.html`` (self-contained) and ``campaign_report.md`` (+
``campaign_figures/*.png``): the grid, the paper's Tables 1–4 side by side for every solver, figures comparing
the solvers (maximum errors against the outage length with and without magnetometer; RMS per run), the
consistency of each solver's covariance over the grid (clean runs), the stress table when the campaign has a
fault axis, and the timings.

The figure functions are pure (records in, ``Figure`` out); :func:`write_campaign_report` writes the files.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from ..core.errors import DataError
from .document import Document, flatten, fmt
from .figures import new_figure, solution_styles
from .tables import (DIFF_UNITS, HEADERS, KEYS, TITLES, UNITS, _final_solutions, _fmt, is_clean, stress_rows,
                     stress_worst)

FIGURE_DIR = "campaign_figures"
_GROUPS = (("position", KEYS[0:3], "m"), ("velocity", KEYS[3:6], "m/s"), ("attitude", KEYS[6:9], "deg"))


def _metric(rec: dict, sol: str, field: str, key: str) -> float:
    v = rec["solutions"].get(sol, {}).get(field, {}).get(key)
    return float("nan") if v is None else float(v)


def _nanmax(values) -> float:
    v = np.asarray(values, float)
    return float(np.nanmax(v)) if np.isfinite(v).any() else float("nan")


def _nanmean(values) -> float:
    v = np.asarray(values, float)
    return float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")


# ---- figures ----------------------------------------------------------------------------------------------
def max_error_vs_outage_figure(records: list[dict]) -> Figure:
    """Per key: the maximum error over the runs against the outage length (0 = GNSS throughout: the maximum
    over the motion; else the maximum inside the outage), one colour per final solution, solid without and
    dashed with magnetometer updates; the single runs as faint dots (Tables 1–2 as curves)."""
    sols = _final_solutions(records)
    styles = solution_styles(sols)
    durations = sorted({float(r["outage_s"]) for r in records})
    mags = sorted({bool(r["magnetometer"]) for r in records})
    fig, axes = new_figure(3, 3, 13.0, 9.0, sharex=True)
    for i, key in enumerate(KEYS):
        ax = axes[i // 3, i % 3]
        for sol in sols:
            for mag in mags:
                xs, ys = [], []
                for d in durations:
                    field = "max" if d == 0 else "outage_max"
                    vals = [_metric(r, sol, field, key) for r in records
                            if float(r["outage_s"]) == d and bool(r["magnetometer"]) == mag and sol in r["solutions"]]
                    if not vals:
                        continue
                    xs.append(d)
                    ys.append(_nanmax(vals))
                    ax.plot([d] * len(vals), vals, ".", color=styles[sol]["color"], alpha=0.3, ms=4)
                if xs:
                    ax.plot(xs, ys, "s--" if mag else "o-", color=styles[sol]["color"], lw=1.2, ms=5,
                            mfc="none" if mag else styles[sol]["color"],
                            label=f"{sol}, {'with' if mag else 'without'} magnetometer")
        ax.set_ylabel(f"max |{HEADERS[i]}| [{UNITS[i]}]")
        ax.set_ylim(bottom=0.0)
        ax.grid(True, lw=0.3)
        ax.set_xticks(durations)
    for ax in axes[-1]:
        ax.set_xlabel("GNSS outage [s] (0: GNSS throughout)")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    if handles:
        axes[0, 0].legend(fontsize="small", loc="upper left")
    fig.suptitle("Maximum errors over the runs against the outage length (dots: single runs)")
    return fig


def rms_per_run_figure(records: list[dict], *, magnetometer: bool = False) -> Figure:
    """Table 4 as a figure: per key the mean RMS over the runs without outage (bars) and each run (dots), per
    final solution."""
    sel = [r for r in records if float(r["outage_s"]) == 0 and bool(r["magnetometer"]) == magnetometer]
    sols = [s for s in _final_solutions(records) if any(s in r["solutions"] for r in sel)]
    if not sols:
        raise DataError(f"no run solved without outage and {'with' if magnetometer else 'without'} magnetometer")
    styles = solution_styles(sols)
    fig, axes = new_figure(1, 3, 13.0, 4.2, left=0.7, bottom=0.5, top=0.55)
    width = 0.8 / len(sols)
    for g, (title, keys, unit) in enumerate(_GROUPS):
        ax = axes[0, g]
        x = np.arange(len(keys))
        for j, sol in enumerate(sols):
            xo = x + (j - (len(sols) - 1) / 2) * width
            per_run = np.array([[_metric(r, sol, "rms", k) for k in keys] for r in sel if sol in r["solutions"]])
            means = np.nanmean(per_run, axis=0) if np.isfinite(per_run).any() else np.full(len(keys), np.nan)
            ax.vlines(xo, 0.0, np.nan_to_num(means), lw=max(4.0, 40.0 / len(sols)), color=styles[sol]["color"],
                      alpha=0.55)
            for row in per_run:
                ax.plot(xo, row, ".", color=styles[sol]["color"], ms=5)
        ax.set_xticks(x)
        ax.set_xticklabels([HEADERS[KEYS.index(k)] for k in keys])
        ax.set_ylabel(f"RMS [{unit}]")
        ax.set_title(title, fontsize="medium", y=1.0)
        ax.set_ylim(bottom=0.0)
        ax.set_xlim(-0.6, len(keys) - 0.4)
        ax.grid(True, axis="y", lw=0.3)
    axes[0, 0].legend(handles=[Patch(color=styles[s]["color"], alpha=0.55, label=s) for s in sols], fontsize="small",
                      loc="upper left")
    fig.suptitle(f"RMS errors of {len({r['run'] for r in sel})} runs without outages, "
                 f"{'with' if magnetometer else 'without'} magnetometer (bars: mean, dots: runs)")
    return fig


def stress_figure(stress: dict) -> Figure:
    """The stress table at a glance: per fault (rows) and solution × magnetometer setting (columns) the worst of
    the six error ratios to the clean run, coloured on a log scale (white at 1, red above, blue below), with the
    verdict letter (P pass, F fail, E error)."""
    from matplotlib.colors import LogNorm
    faults, cols, ratio, verdicts = stress_worst(stress)
    with_mag = len({m for _, m in cols}) > 1
    marks = {ij: v[0].upper() for ij, v in verdicts.items()}
    fig, axes = new_figure(1, 1, max(6.5, 3.9 + 1.2 * len(cols)), 1.6 + 0.28 * len(faults), left=2.6, bottom=1.0,
                           top=0.45, right=1.3)
    ax = axes[0, 0]
    from matplotlib import colormaps
    cmap = colormaps["RdBu_r"].with_extremes(bad="0.85")      # grey: not solved, or failed
    shown = np.ma.masked_invalid(np.clip(ratio, 1 / 20.0, 20.0))
    im = ax.imshow(shown, cmap=cmap, norm=LogNorm(vmin=1 / 20.0, vmax=20.0), aspect="auto")
    for (i, j), m in marks.items():
        txt = "E" if m == "E" else f"{ratio[i, j]:.3g} {m}"
        dark = np.isfinite(ratio[i, j]) and abs(np.log10(max(ratio[i, j], 1e-9))) > 0.8
        ax.text(j, i, txt, ha="center", va="center", fontsize="x-small", color="white" if dark else "black")
    ax.set_yticks(range(len(faults)))
    ax.set_yticklabels(faults, fontsize="x-small")
    ax.set_xticks(range(len(cols)))
    ax.set_xticklabels([f"{s}\n{'with' if m else 'without'} mag" if with_mag else s for s, m in cols],
                       fontsize="x-small", rotation=30, ha="right")
    fig.colorbar(im, ax=ax, fraction=0.04, pad=0.02).set_label("worst ratio to the clean run", fontsize="small")
    fig.suptitle("Worst RMS/max error ratio per fault and solution (P pass, F fail, E error)", fontsize="small")
    return fig


# ---- tables -----------------------------------------------------------------------------------------------
def _paper_table(doc: Document, key: str, tables: dict) -> None:
    t = tables.get(key) or {}
    title = TITLES[key]
    if key == "table4":
        title += f" ({'with' if tables.get('rms_magnetometer') else 'without'} magnetometer updates)"
    doc.heading(title, 3)
    if not t:
        why = {"table1": "no cell was solved without magnetometer updates",
               "table2": "no cell was solved with magnetometer updates",
               "table3": "it needs the grid solved both without and with magnetometer updates",
               "table4": "no cell without outage has the magnetometer setting of Table 4"}[key]
        doc.note(f"Not available in this campaign: {why}.")
        return
    units = DIFF_UNITS if key == "table3" else UNITS
    headers = ["", "solution"] + [f"{h} [{u}]" for h, u in zip(HEADERS, units)]
    with_runs = key in ("table1", "table2")
    if with_runs:
        headers.append("runs")
    rows = []
    for row in dict.fromkeys(r for sol in t.values() for r in sol):
        first = True
        for sol, data in t.items():
            if row not in data:
                continue
            cells = [row if first else "", sol] + [_fmt(data[row][k], u) for k, u in zip(KEYS, units)]
            if with_runs:
                cells.append(str(data[row].get("runs", "")))
            rows.append(cells)
            first = False
    doc.table(headers, rows)


def grid_rows(cfg, records: list[dict], wall_s: float | None) -> list[list[str]]:
    runs = list(dict.fromkeys(r["run"] for r in records))
    starts = {r["run"]: r.get("outage_start_s") for r in records if float(r["outage_s"]) > 0}
    solvers = list(cfg.solvers)
    rows = [["campaign", cfg.name], ["runs", f"{len(runs)}: " + ", ".join(runs)]]
    if cfg.runs.scenarios:
        rows.append(["simulated", f"scenarios {', '.join(cfg.runs.scenarios)} × seeds "
                                  f"{', '.join(str(s) for s in cfg.runs.seeds)}"])
        if cfg.runs.simulation:
            rows += [[f"simulation.{k}", v] for k, v in flatten(cfg.runs.simulation)]
    if cfg.runs.folders:
        rows.append(["run folders", ", ".join(cfg.runs.folders)])
    lo, hi = cfg.outages.start_after_motion_s
    rows.append(["GNSS outages", ", ".join("none" if d == 0 else f"{d:g} s" for d in cfg.outages.durations_s)
                 + f"; starting {lo:g}{'' if hi == lo else f'–{hi:g}'} s after the motion starts"])
    if starts:
        rows.append(["outage start per run", ", ".join(f"{k} {fmt(v, 1)} s" for k, v in starts.items())])
    rows.append(["magnetometer", ", ".join("with" if m else "without" for m in cfg.magnetometer)])
    rows.append(["solvers", ", ".join(solvers)])
    if cfg.solve:
        rows += [[f"solve.{k}", v] for k, v in flatten(cfg.solve)]
    faults = getattr(cfg, "faults", ())
    for v in getattr(getattr(cfg, "runs", None), "variants", ()):
        rows.append([f"run variant {v.name}", ", ".join(f"{k}: {x}" for k, x in flatten(v.simulation or {})) or "–"])
    for f in faults:
        what = ", ".join(f"{k}: {v}" for k, v in flatten(f.simulation or {})) or ("" if f.combine else "–")
        if f.combine:
            what = " + ".join(f.combine) + (f"; {what}" if what else "")
        on = [v for v in getattr(f, "variants", ("base",)) if v != "base"]
        rows.append([f"fault {f.name}", what + (f" (on {', '.join(on)})" if on else "")])
    pairs = getattr(cfg, "pairs", None)
    if pairs is not None and pairs.faults:
        rows.append(["fault pairs", f"every pair of {', '.join(pairs.faults)} (on {', '.join(pairs.variants)})"])
    axes = "runs × faults × outages × magnetometer" if faults else "runs × outages × magnetometer"
    rows.append(["cells", f"{len(records)} ({axes}), {len(records) * len(solvers)} solves"])
    cell_s = sum(float(r.get("wall_s", 0.0)) for r in records)
    rows.append(["time", f"{cell_s:.1f} s of cell work" + (f", {wall_s:.1f} s wall time to simulate and solve the grid" if wall_s else "")])
    return rows


def timing_rows(records: list[dict]) -> list[list[str]]:
    by_solver: dict[str, list[dict]] = {}
    for r in records:
        for solver, t in (r.get("timings_s") or {}).items():
            by_solver.setdefault(solver, []).append(t)
    rows = []
    for solver, ts in by_solver.items():
        total = [float(t.get("total", np.nan)) for t in ts]
        parts = dict.fromkeys(k for t in ts for k in t if k != "total")
        rows.append([solver, str(len(ts)), fmt(_nanmean(total), 2), fmt(_nanmax(total), 2),
                     ", ".join(f"{k} {fmt(_nanmean([t.get(k, np.nan) for t in ts]), 2)}" for k in parts) or "–"])
    return rows


def consistency_rows(records: list[dict]) -> list[list[str]]:
    """Per final solution and magnetometer setting: NEES (median over the cells of the mean NEES, mean fraction
    inside the 95 % bounds) and the mean RMS(error/σ) of the position, velocity and attitude components."""
    rows = []
    for sol in _final_solutions(records):
        for mag in sorted({bool(r["magnetometer"]) for r in records}):
            sel = [r["solutions"][sol] for r in records if sol in r["solutions"] and bool(r["magnetometer"]) == mag]
            if not sel:
                continue
            nees = np.array([m.get("nees", {}).get("mean", np.nan) for m in sel], float)
            frac = [m.get("nees", {}).get("fraction_in_95", np.nan) for m in sel]
            nrms = np.array([[m.get("norm_rms", {}).get(k, np.nan) for k in KEYS] for m in sel], float)
            nees_median = float(np.nanmedian(nees)) if np.isfinite(nees).any() else float("nan")
            rows.append([sol, "with" if mag else "without", str(len(sel)), fmt(nees_median, 2), fmt(_nanmean(frac), 2)]
                        + [fmt(_nanmean(nrms[:, 3 * g:3 * g + 3]), 2) for g in range(3)])
    return rows


# ---- the report -------------------------------------------------------------------------------------------
def build_campaign_report(cfg, records: list[dict], tables: dict, *, wall_s: float | None = None) -> Document:
    all_records = records
    records = [r for r in records if is_clean(r)]       # the paper's part: clean runs
    doc = Document(f"skinav_graph campaign: {cfg.name}")
    from .. import __version__
    doc.meta(f"skinav_graph {__version__}. Maxima are maximum |error| (solution − reference) over the runs: "
             "over the motion part for 'GNSS throughout', inside the outage window for the outage rows.")
    doc.heading("Grid")
    doc.table(["item", "value"], grid_rows(cfg, all_records, wall_s))
    doc.heading("The paper's tables")
    for key in ("table1", "table2", "table3", "table4"):
        _paper_table(doc, key, tables)
    doc.heading("Figures")
    if len({float(r["outage_s"]) for r in records}) > 1 or len({bool(r["magnetometer"]) for r in records}) > 1:
        doc.figure("max_error_vs_outage", max_error_vs_outage_figure(records),
                   "Maximum errors against the outage length per solver, without (solid) and with (dashed) "
                   "magnetometer updates; faint dots: single runs.")
    rms_mag = bool(tables.get("rms_magnetometer", False))
    if any(float(r["outage_s"]) == 0 and bool(r["magnetometer"]) == rms_mag for r in records):
        doc.figure("rms_per_run", rms_per_run_figure(records, magnetometer=rms_mag),
                   "RMS errors without outages (Table 4): mean over the runs (bars) and each run (dots).")
    doc.heading("Consistency")
    doc.table(["solution", "magnetometer", "cells", "NEES mean (median over cells)", "NEES in 95 %",
               "RMS(e/σ) position", "velocity", "attitude"], consistency_rows(records),
              caption="Honest covariances give a mean NEES near 9 (dof), 95 % of the samples inside the χ² bounds "
                      "and RMS(error/σ) near 1.")
    if tables.get("stress"):
        stress = tables["stress"]
        doc.heading("Stress table: faults against the clean run")
        doc.note(stress["rule"])
        headers, rows = stress_rows(stress)
        faulty = [r for r in stress["rows"] if not r["fault"].split(" @")[0] == "clean"]
        doc.table(headers, rows, caption=f"Each cell: value on the fault runs (clean run) ×ratio. "
                                         f"{sum(r['verdict'] == 'pass' for r in faulty)} of {len(faulty)} fault "
                                         "cells pass.")
        if faulty:
            doc.figure("stress", stress_figure(stress), "Worst of the six error ratios (position, velocity, "
                                                         "attitude; RMS and max) per fault and solution.")
    doc.heading("Timings")
    doc.table(["solver", "solves", "mean total [s]", "max total [s]", "mean parts [s]"], timing_rows(all_records))
    return doc


def write_campaign_report(folder: Path, cfg, records: list[dict], tables: dict, *, wall_s: float | None = None) -> None:
    """``campaign_report.html`` (self-contained), ``campaign_report.md`` and ``campaign_figures/*.png``."""
    build_campaign_report(cfg, records, tables, wall_s=wall_s).write(Path(folder), "campaign_report", FIGURE_DIR)


__all__ = ["write_campaign_report", "build_campaign_report", "max_error_vs_outage_figure", "rms_per_run_figure",
           "stress_figure", "FIGURE_DIR"]
