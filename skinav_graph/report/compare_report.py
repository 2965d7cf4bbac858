"""The comparison report of ``compare``: ``compare.html`` (self-contained) and ``compare.md`` (+
``compare_figures/*.png``), in the style of the run report, and the tables it shows as rows for CSV files.

Content: the runs (run time, difference to the baseline with σ and whether it is significant, top speed), the
racing lines overlaid on the course rotated to the fall line, the time difference, speed difference and line
offset along the course with their ±2σ band (the significance threshold), and the sector and turn tables of
differences (:mod:`skinav_graph.evaluate.compare`). Pure: :func:`build_compare_report` returns a Document.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
from matplotlib.figure import Figure

from .. import __version__
from ..data.samples import Gates
from ..evaluate.compare import SIGNIFICANCE, PhaseDifferences, RunComparison, RunOnCourse
from . import figures as F
from .document import Document, fmt

FIGURE_DIR = "compare_figures"
# (quantity, header, decimals, scale) of the difference tables
_COLUMNS = (("time_s", "Δ time [ms]", 0, 1000.0), ("entry_speed_mps", "Δ entry 3-D speed [km/h]", 1, 3.6),
            ("min_speed_mps", "Δ min 3-D speed [km/h]", 1, 3.6), ("min_radius_m", "Δ min radius [m]", 1, 1.0),
            ("peak_g_load", "Δ peak g-load [g]", 2, 1.0), ("path_length_m", "Δ path length [m]", 2, 1.0),
            ("energy_change_jpkg", "Δ mech. energy [J/kg]", 0, 1.0))


def _styles(names: Sequence[str]) -> dict[str, dict]:
    return {n: {"color": F._PALETTE[i % len(F._PALETTE)], "ls": "-"} for i, n in enumerate(names)}


def _cell(d: float, s: float, digits: int, scale: float, significant: bool) -> str:
    text = fmt(d * scale, digits)
    if np.isfinite(s):
        text += f" ±{fmt(s * scale, digits)}"
    return text + (" *" if significant else "")


def difference_rows(diff: PhaseDifferences) -> tuple[list[str], list[list[str]]]:
    """A sector or turn difference table: Δ ± σ per quantity, ``*`` where |Δ| > 2σ."""
    paired = diff.kind == "turn"            # sectors pair by name, turns by position: show the baseline's label
    headers = [{"section": "sector"}.get(diff.kind, diff.kind)] + (["baseline"] if paired else []) \
        + [c[1] for c in _COLUMNS]
    rows = []
    for i, lab in enumerate(diff.labels):
        rows.append([lab] + ([diff.base_labels[i]] if paired else []) + [
            _cell(diff.delta[k][i], diff.sigma[k][i], dg, sc, bool(diff.significant(k)[i])) for k, _, dg, sc in _COLUMNS])
    return headers, rows


def summary_rows(runs: Sequence[RunOnCourse], comparisons: Sequence[RunComparison]) -> list[list[str]]:
    by = {c.name: c for c in comparisons}
    rows = []
    for r in runs:
        c = by.get(r.name)
        a = r.course
        rows.append([r.name, f"{fmt(a.run_time_s, 3)} ±{fmt(a.run_time_sigma_s, 3)}",
                     "baseline" if c is None else
                     f"{fmt(c.run_time_delta_s, 3)} ±{fmt(c.run_time_sigma_s, 3)}" + (" *" if c.run_time_significant else ""),
                     a.run_time_from, f"{fmt(a.top_speed_mps * 3.6, 1)} at {a.top_speed_distance_m:.0f} m",
                     str(len(a.turns))])
    return rows


def along_course_rows(c: RunComparison, every_m: float = 5.0) -> tuple[list[str], list[list[str]]]:
    """The along-course differences of one run for a CSV file (every ``every_m`` metres)."""
    a = c.along
    k = np.flatnonzero(np.isclose(np.mod(a.s_m + 1e-9, every_m), 0.0, atol=1e-6) | (a.s_m == a.s_m[-1]))
    headers = ["run", "s_m", "dt_s", "sigma_dt_s", "dspeed_3d_mps", "sigma_dspeed_mps", "lateral_m"]
    rows = [[c.name, f"{a.s_m[i]:.1f}", f"{a.dt_s[i]:.4f}", f"{a.sigma_dt_s[i]:.4f}", f"{a.dspeed_mps[i]:.4f}",
             f"{a.sigma_dspeed_mps[i]:.4f}", f"{a.lateral_m[i]:.3f}"] for i in k]
    return headers, rows


def lines_figure(runs: Sequence[RunOnCourse], gates: Gates | None, *, max_points: int = 2000) -> Figure:
    """Racing lines overlaid: every run's path on the baseline's fall-line axes (free aspect), gates."""
    styles = _styles([r.name for r in runs])
    base = runs[0].traj.pos_n
    u, rr = F.fall_line_axes(base)
    fig, axes = F.new_figure(1, 1, 13.0, 5.0)
    ax = axes[0, 0]
    ax.set_gid("lines")
    along, across = [], []
    for r in runs:
        k = F.stride_index(len(r.traj), max_points)
        a, c = r.traj.pos_n[k, :2] @ u, r.traj.pos_n[k, :2] @ rr
        ax.plot(a, c, lw=1.1, label=r.name, **styles[r.name])
        along.append(a)
        across.append(c)
    if gates is not None and len(gates):
        ga, gc = gates.pos_n[:, :2] @ u, gates.pos_n[:, :2] @ rr
        ax.plot(ga, gc, label="gates", **F._GATE)
        every = max(1, int(np.ceil(len(ga) / 20)))
        for j, nm in enumerate(gates.names):
            if j % every == 0:
                ax.annotate(nm, (ga[j], gc[j]), xytext=(0, 9), textcoords="offset points", fontsize=7, ha="center")
        along.append(ga)
        across.append(gc)
    ax.set_xlim(*F._limits(along, 0.03))
    ax.set_ylim(*F._limits(across, 0.12, min_span=10.0))
    ax.set_xlabel("down the fall line [m]")
    ax.set_ylabel("across [m] (right +)")
    ax.grid(True, lw=0.3)
    F._legend(ax, loc="best", ncol=3)
    ax.set_title("racing lines, fall line left to right (free aspect: across stretched)", y=1.0)
    return fig


def along_course_figure(comparisons: Sequence[RunComparison], names: Sequence[str]) -> Figure:
    """Time difference, 3-D speed difference and line offset to the baseline against the distance along
    the common line, with the ±2σ band of the time and speed differences."""
    styles = _styles(names)
    fig, axes = F.new_figure(3, 1, 12.0, 8.5, sharex=True)
    for c in comparisons:
        a, st = c.along, styles[c.name]
        for ax, y, s, scale in ((axes[0, 0], a.dt_s, a.sigma_dt_s, 1.0), (axes[1, 0], a.dspeed_mps, a.sigma_dspeed_mps, 3.6)):
            if np.isfinite(s).any():
                ax.fill_between(a.s_m, (y - SIGNIFICANCE * s) * scale, (y + SIGNIFICANCE * s) * scale,
                                color=st["color"], alpha=0.15, lw=0, label=f"{c.name} ±{SIGNIFICANCE:g}σ")
            ax.plot(a.s_m, y * scale, lw=1.0, label=f"{c.name} − {c.base}", **st)
        axes[2, 0].plot(a.s_m, a.lateral_m, lw=1.0, label=c.name, **st)
    lo, hi = axes[2, 0].get_ylim()
    if hi - lo < 1.0:                       # identical lines: show a metre, not the round-off
        axes[2, 0].set_ylim(0.5 * (lo + hi) - 0.5, 0.5 * (lo + hi) + 0.5)
    labels = ("time difference [s] (+: slower)", "3-D speed difference [km/h]", "line: across the baseline [m]")
    for ax, lab in zip(axes[:, 0], labels):
        ax.axhline(0.0, color="0.5", lw=0.5)
        ax.set_ylabel(lab)
        ax.grid(True, lw=0.3)
    axes[-1, 0].set_xlabel(f"distance along the baseline's line [m] (baseline {names[0]})")
    F._legend(axes[0, 0], loc="best", ncol=2)
    fig.suptitle(f"differences to {names[0]} along the course (time counted from {comparisons[0].along.start})")
    return fig


def build_compare_report(runs: Sequence[RunOnCourse], comparisons: Sequence[RunComparison],
                         gates: Gates | None, sources: Sequence[str]) -> Document:
    names = [r.name for r in runs]
    doc = Document("skinav_graph comparison: " + " vs ".join(names))
    doc.meta(f"skinav_graph {__version__}. Baseline {names[0]}; differences are run − baseline; ± is 1-sigma from "
             f"each solution's covariance (runs independent); * marks a difference larger than {SIGNIFICANCE:g}σ "
             "(significant). Speeds are 3-D.")
    doc.table(["run", "source"], [[n, s] for n, s in zip(names, sources)])
    doc.heading("Run times")
    doc.table(["run", "run time [s]", "Δ to baseline [s]", "timed", "top 3-D speed [km/h]", "turns"],
              summary_rows(runs, comparisons))
    doc.figure("lines", lines_figure(runs, gates), "Racing lines of every run on the course (the baseline's fall "
                                                   "line left to right, across stretched), gates as triangles.")
    doc.figure("along_course", along_course_figure(comparisons, names),
               "Along the baseline's line: time difference (positive: the run is behind), 3-D speed difference at "
               f"equal distance, both with ±{SIGNIFICANCE:g}σ, and where the run's line lies across the baseline's.")
    for c in comparisons:
        if c.sections is not None and len(c.sections.labels):
            doc.heading(f"Sectors: {c.name} − {c.base}")
            doc.table(*difference_rows(c.sections))
        doc.heading(f"Turns: {c.name} − {c.base}")
        if len(c.turns.labels):
            doc.table(*difference_rows(c.turns), caption="Turns paired by the position of their apex along the "
                                                         "baseline's line (same direction).")
        else:
            doc.note("No turns could be paired.")
    return doc


__all__ = ["FIGURE_DIR", "build_compare_report", "difference_rows", "summary_rows", "along_course_rows",
           "lines_figure", "along_course_figure"]
