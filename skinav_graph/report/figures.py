"""The report's figures (the paper's Figs. 3–10 and the coaching views): pure plotting, no file I/O.

Every function takes core data (Run, SolverOutputs, Evaluations, GateSplits) and returns a
``matplotlib.figure.Figure`` built without pyplot (no global figure registry, no display, no backend
switch: ``Figure.savefig`` renders with Agg). Functions raise :class:`~skinav_graph.core.errors.DataError` when
what they plot is absent (no reference, no outage, no static phase...); :func:`skinav_graph.report.single`
decides which apply to a run.

Curves are thinned before plotting (``max_points``): noisy signals keep each bucket's minimum and maximum so
that peaks survive, smooth ones a stride. One colour per solver (:func:`solution_styles`: a colour-blind safe
palette without red, so that rejected measurements, black ×, stand out); forward-filter solutions (names ending
in ``_forward``) are dashed, the reference is black. Every band is ±3σ (``SIGMA_SCALE``). Axes carry ids
(``set_gid``) where tests read what a figure shows (limits, lines) rather than its pixels.

Titles of axes are placed with ``y=1.0`` (no ticks above any axes here): matplotlib's automatic placement
measures every tick label of the axes at each draw.

Sign conventions are those of :mod:`skinav_graph.evaluate`: errors are solution minus reference, E/N/h,
vE/vN/vD, roll/pitch/heading.
"""
from __future__ import annotations

from typing import Iterable, Mapping

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from ..data.samples import OutageWindow, Run, Trajectory
from ..core.errors import DataError
from ..evaluate import ERROR_KEYS, ERROR_UNITS, Evaluation, GateSplits, PointEvaluation, course_kinematics
from ..evaluate.sky import (FIX_MIN_SATELLITES, NOT_USED, PARTLY_REJECTED, REJECTED, USED, SkyWindow, counts_with_gaps,
                            few_satellite_windows, masked_sections, satellite_order, satellite_use_by_solver, sky_tracks)
from ..data.solution import C_LIGHT_MPS, INNOVATION_AXES, INNOVATION_UNITS, RAW_GNSS_KINDS, SolverOutput
from ..data.solution import innovation_definition
from ..nav.signals import moving_mean

REFERENCE_COLOR = "black"
# One palette for the solvers (Okabe–Ito, colour-blind safe, without red and yellow: rejected measurements are
# black ×, GNSS outages yellow); a solver's forward and smoothed solutions share its colour, forward dashed.
_PALETTE = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#56B4E9", "#E69F00", "#8c564b", "#7f7f7f")
_OUTAGE_COLOR = "#f2c14e"
_REJECTED = dict(marker="x", color="black", ms=7, mew=1.6, ls="none")
_WITHHELD = dict(marker="o", mfc="none", mec="0.25", ms=5, ls="none")
_GATE = dict(marker="^", mfc="white", mec="black", ms=7, ls="none")
SIGMA_SCALE = 3.0          # one σ convention for every band of the report: ±3σ
_LABELS = {"e": "E", "n": "N", "h": "h", "ve": "vE", "vn": "vN", "vd": "vD", "roll": "roll", "pitch": "pitch",
           "heading": "heading"}
_AXES_NAMES = {k: tuple(a.upper() if k != "mag" else a for a in v) for k, v in INNOVATION_AXES.items()}
_INNOVATION_UNITS = {k: u.replace("uT", "µT") for k, u in INNOVATION_UNITS.items()}
_INNOVATION_TITLES = {"gnss_pos": "GNSS position", "gnss_vel": "GNSS velocity", "mag": "magnetometer",
                      "zupt": "zero-velocity"}


# ---- helpers ---------------------------------------------------------------------------------------------------
def new_figure(rows: int, cols: int, width: float, height: float, *, sharex: bool | str = False,
            left: float = 0.8, right: float = 0.2, bottom: float = 0.55, top: float = 0.6, hspace: float = 0.3,
            wspace: float = 0.32):
    """A figure with a grid of axes and fixed margins in inches: a layout engine (constrained, tight) would
    double the rendering time, and the labels here are short and known."""
    fig = Figure(figsize=(width, height))
    fig.subplots_adjust(left=left / width, right=1.0 - right / width, bottom=bottom / height, top=1.0 - top / height,
                        hspace=hspace, wspace=wspace)
    axes = fig.subplots(rows, cols, sharex=sharex, squeeze=False)
    for ax in axes.flat:      # ~5 value ticks: enough to read, and ticks are most of matplotlib's drawing time
        ax.yaxis.set_major_locator(MaxNLocator(nbins=4, steps=[1, 2, 2.5, 5, 10]))
    return fig, axes


def stride_index(n: int, max_points: int) -> np.ndarray:
    """Every k-th index (and the last) so that about ``max_points`` remain."""
    if n <= max_points:
        return np.arange(n)
    idx = np.arange(0, n, int(np.ceil(n / max_points)))
    return idx if idx[-1] == n - 1 else np.append(idx, n - 1)


def envelope_index(y: np.ndarray, max_points: int) -> np.ndarray:
    """Indices keeping the minimum and maximum of each of ``max_points // 2`` buckets, in time order: a
    thinned noisy curve keeps its peaks (what the tables' maxima are taken from)."""
    y = np.asarray(y, float)
    n = len(y)
    if n <= max_points:
        return np.arange(n)
    buckets = max(max_points // 2, 1)
    size = int(np.ceil(n / buckets))
    pad = buckets * size - n
    yy = np.concatenate([y, np.full(pad, np.nan)]).reshape(buckets, size)
    filled_lo = np.where(np.isnan(yy), np.inf, yy)
    filled_hi = np.where(np.isnan(yy), -np.inf, yy)
    base = np.arange(buckets) * size
    idx = np.concatenate([base + filled_lo.argmin(axis=1), base + filled_hi.argmax(axis=1), [0, n - 1]])
    return np.unique(idx[idx < n])


def bucket_max(t: np.ndarray, y: np.ndarray, max_points: int) -> tuple[np.ndarray, np.ndarray]:
    """(t, y) thinned to about ``max_points`` by the maximum of each bucket, at the bucket's first time: a band
    drawn from it covers every sample (a stride would alias the saw-tooth of a filter's σ between updates)."""
    n = len(t)
    if n <= max_points:
        return np.asarray(t), np.asarray(y)
    size = int(np.ceil(n / max_points))
    starts = np.arange(0, n, size)
    m = np.maximum.reduceat(np.asarray(y, float), starts)
    return np.append(np.asarray(t)[starts], t[-1]), np.append(m, m[-1])     # the last bucket reaches the end


def _break_gaps(t: np.ndarray, *ys: np.ndarray, factor: float = 5.0):
    """Insert NaN where the time step exceeds ``factor`` × the median step, so lines do not bridge data gaps."""
    t = np.asarray(t, float)
    if len(t) < 3:
        return (t,) + ys
    dt = np.diff(t)
    gap = np.flatnonzero(dt > factor * np.median(dt)) + 1
    if gap.size == 0:
        return (t,) + ys
    return (np.insert(t, gap, np.nan),) + tuple(np.insert(np.asarray(y, float), gap, np.nan) for y in ys)


def _family(name: str) -> str:
    """The solver a solution name belongs to (``ekf_forward`` and ``ekf_rts`` are the EKF's)."""
    for suffix in ("_forward", "_rts"):
        if name.endswith(suffix):
            return name[: -len(suffix)]
    return name


def solution_styles(names: Iterable[str]) -> dict[str, dict]:
    """Line style of each solution name: colour by solver (in order of appearance), dashed for forward
    filters."""
    families: dict[str, str] = {}
    styles = {}
    for name in dict.fromkeys(names):
        fam = families.setdefault(_family(name), _PALETTE[len(families) % len(_PALETTE)])
        styles[name] = {"color": fam, "ls": "--" if name.endswith("_forward") else "-"}
    return styles


def unwrap_deg(y_deg: np.ndarray, near_deg: float | None = None) -> np.ndarray:
    """Angles in degrees made continuous (no ±360° jumps), then shifted by whole turns so that their median
    is within 180° of ``near_deg`` (default: the first value in [0, 360))."""
    y = np.degrees(np.unwrap(np.radians(np.asarray(y_deg, float))))
    if len(y) == 0:
        return y
    target = (y[0] % 360.0) if near_deg is None else near_deg
    ref = y[0] if near_deg is None else np.median(y)
    return y + 360.0 * np.round((target - ref) / 360.0)


def all_solutions(outputs: Mapping[str, SolverOutput]) -> dict[str, Trajectory]:
    """Every named solution of every solver, in solver order."""
    out: dict[str, Trajectory] = {}
    for o in outputs.values():
        out.update(o.solutions)
    return out


def _shade_outages(ax, outages: tuple[OutageWindow, ...], label: bool = False) -> None:
    for i, w in enumerate(outages):
        ax.axvspan(w.start_s, w.end_s, color=_OUTAGE_COLOR, alpha=0.3, lw=0,
                   label="GNSS outage" if (label and i == 0) else None)


def motion_mask(run: Run, t: np.ndarray) -> np.ndarray:
    t0 = -np.inf if run.motion_start_s is None else run.motion_start_s
    t1 = np.inf if run.motion_end_s is None else run.motion_end_s
    return (t >= t0) & (t <= t1)


def _time_inside(t: np.ndarray, t_query: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    """(len(t),) bool: t matches one of t_query within tol."""
    q = np.sort(np.asarray(t_query, float))
    if len(q) == 0:
        return np.zeros(len(t), bool)
    k = np.clip(np.searchsorted(q, t), 1, len(q) - 1) if len(q) > 1 else np.zeros(len(t), int)
    near = np.minimum(np.abs(q[k] - t), np.abs(q[np.maximum(k - 1, 0)] - t))
    return near <= tol


def rejected_fix_mask(run: Run, outputs: Mapping[str, SolverOutput]) -> np.ndarray:
    """(len(run.gnss),) bool: fixes some solver's gate rejected (from its gnss_pos innovations)."""
    t_rej = [inn.t_s[~inn.accepted] for o in outputs.values() for inn in o.innovations
             if inn.kind == "gnss_pos" and (~inn.accepted).any()]
    if not t_rej:
        return np.zeros(len(run.gnss), bool)
    return _time_inside(run.gnss.t_s, np.concatenate(t_rej))


def _legend(ax, **kw) -> None:
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(fontsize="small", **kw)


# ---- the masked sky (tightly coupled solves, the simulator's masked sections) ----------------------------------
_SKY_COLORS = {"section": "0.45", "few": "#6a3d9a"}
_SKY_LABELS = {"section": "masked section", "few": f"stretch with < {FIX_MIN_SATELLITES} satellites"}
_SYSTEM_COLORS = {"G": "#0072B2", "E": "#D55E00", "C": "#009E73", "R": "#CC79A7", "J": "#56B4E9"}
_SYSTEM_NAMES = {"G": "GPS", "E": "Galileo", "C": "BeiDou", "R": "GLONASS", "J": "QZSS"}


def masked_sky_windows(run: Run, outputs: Mapping[str, SolverOutput]) -> list[SkyWindow]:
    """The simulator's masked sections, then the stretches where the first tightly coupled solver used fewer
    satellites than a receiver needs for a fix of its own (nothing for a loosely coupled solve of a real run)."""
    out = list(masked_sections(run))
    use = satellite_use_by_solver(dict(outputs))
    if use:
        out += list(few_satellite_windows(next(iter(use.values()))))
    return out


def _shade_sky(ax, windows: Iterable[SkyWindow], label: bool = False) -> None:
    """Time axes: the masked sections shaded grey, the few-satellite stretches hatched."""
    seen = set()
    for w in windows:
        lab = (f"{_SKY_LABELS[w.kind]}" if label and w.kind not in seen else None)
        seen.add(w.kind)
        if w.kind == "section":
            ax.axvspan(w.start_s, w.end_s, color=_SKY_COLORS["section"], alpha=0.18, lw=0, label=lab)
        else:
            ax.axvspan(w.start_s, w.end_s, facecolor="none", edgecolor=_SKY_COLORS["few"], hatch="///", lw=0,
                       alpha=0.6, label=lab)


def _draw_sky_windows(ax, windows: Iterable[SkyWindow], path: Trajectory, ar) -> None:
    """The course map: the masked sections as a grey band under the path, the few-satellite stretches dashed
    purple over it (the path's speed colours show between the dashes)."""
    seen = set()
    for w in windows:
        k = w.contains(path.t_s)
        if k.sum() < 2:
            continue
        a, c = ar(path.pos_n[k])
        first = w.kind not in seen
        seen.add(w.kind)
        if w.kind == "section":
            keep = "" if w.keep is None else f", {w.keep} satellites kept"
            ax.plot(a, c, color=_SKY_COLORS["section"], lw=12, alpha=0.35, solid_capstyle="round", zorder=1,
                    label=f"masked sky (simulated section{keep})" if first else None)
        else:
            ax.plot(a, c, color=_SKY_COLORS["few"], lw=2.4, ls=(0, (2.5, 2.5)), zorder=6, solid_capstyle="butt",
                    label=f"fewer than {FIX_MIN_SATELLITES} satellites used" if first else None)


# ---- Fig. 3: course map ----------------------------------------------------------------------------------------
def fall_line_axes(pos_n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(u, r): horizontal unit vectors (N, E) down the course (first to last point of ``pos_n``) and to its
    right; the map is drawn in (along = p·u, across = p·r)."""
    d = np.asarray(pos_n, float)[-1, :2] - np.asarray(pos_n, float)[0, :2]
    n = float(np.linalg.norm(d))
    u = d / n if n > 1e-6 else np.array([1.0, 0.0])
    return u, np.array([-u[1], u[0]])


def _limits(values: list[np.ndarray], margin: float = 0.05, min_span: float = 1.0) -> tuple[float, float]:
    v = np.concatenate([np.asarray(x, float).ravel() for x in values if len(x)])
    v = v[np.isfinite(v)]
    lo, hi = float(v.min()), float(v.max())
    pad = max(margin * (hi - lo), 0.5 * max(min_span - (hi - lo), 0.0))
    return lo - pad, hi + pad


def course_map(run: Run, outputs: Mapping[str, SolverOutput], *, max_points: int = 2000,
               max_zooms: int = 3) -> Figure:
    """The course seen from above, rotated so that the fall line (start to finish) runs left to right, with
    free aspect (a 900 m course 40 m wide stays readable; the across axis is stretched, as its label says):
    the final solution of the first solver coloured by its 3-D speed, the other solutions and the reference
    as thin lines, gates (labelled), start and finish, GNSS fixes used / rejected / withheld, outage
    stretches highlighted; below, a zoom at true scale on the end of each GNSS outage (at most
    ``max_zooms``), where a forward filter has drifted most.
    Axes ids: ``map`` and ``zoom1``, ``zoom2``... (the tests read their limits and lines)."""
    from matplotlib.collections import LineCollection
    sols = all_solutions(outputs)
    styles = solution_styles(sols)
    final = next(iter(outputs.values())).final if outputs else None
    path = sols[final] if final else run.reference
    if path is None:
        raise DataError("nothing to map: no solution and no reference")
    m = motion_mask(run, path.t_s)
    if m.sum() < 2:
        m = np.ones(len(path), bool)
    u, r = fall_line_axes(path.pos_n[m])
    ar = lambda ne: (np.asarray(ne)[..., :2] @ u, np.asarray(ne)[..., :2] @ r)
    sky_windows = masked_sky_windows(run, outputs)
    zooms = list(run.outages[:max_zooms])
    # then the masked sky (the simulator's sections, else where the solver used few satellites), after the outages
    zooms += [w for w in sky_windows if w.kind == "section" or not any(v.kind == "section" for v in sky_windows)
              ][: max_zooms - len(zooms)]
    fig, axes = new_figure(2 if zooms else 1, max(len(zooms), 1), 13.0, 8.6 if zooms else 5.2,
                           bottom=0.6, top=0.55, hspace=0.35, right=0.25)
    if zooms:
        gs = axes[0, 0].get_subplotspec().get_gridspec()
        for ax in axes[0]:
            ax.remove()
        ax = fig.add_subplot(gs[0, :])
        ax.yaxis.set_major_locator(MaxNLocator(nbins=4, steps=[1, 2, 2.5, 5, 10]))
    else:
        ax = axes[0, 0]
    ax.set_gid("map")
    g = run.gnss_pos_n
    rejected = rejected_fix_mask(run, outputs)
    withheld = None if run.gnss_withheld is None else run.gnss_withheld.pos_n(run.frame)
    course_pts = []
    for i, w in enumerate(run.outages):
        k = w.contains(path.t_s)
        a, c = ar(path.pos_n[k])
        ax.plot(a, c, color=_OUTAGE_COLOR, lw=8, alpha=0.6, solid_capstyle="round", zorder=1,
                label="GNSS outage" if i == 0 else None)
    _draw_sky_windows(ax, sky_windows, path, ar)
    if run.reference is not None:
        k = stride_index(len(run.reference), max_points)
        a, c = ar(run.reference.pos_n[k])
        ax.plot(a, c, color=REFERENCE_COLOR, lw=0.8, label="reference", zorder=3)
    for name, traj in sols.items():
        if name == final:
            continue
        k = np.flatnonzero(motion_mask(run, traj.t_s))
        k = k[stride_index(len(k), max_points)] if len(k) > 1 else stride_index(len(traj), max_points)
        a, c = ar(traj.pos_n[k])
        ax.plot(a, c, lw=0.8, label=name, zorder=4, **styles[name])
    k = np.flatnonzero(m)
    k = k[stride_index(len(k), max_points)]
    a, c = ar(path.pos_n[k])
    course_pts += [a, c]
    speed = np.linalg.norm(path.vel_n[k], axis=1) * 3.6
    seg = np.stack([np.column_stack([a[:-1], c[:-1]]), np.column_stack([a[1:], c[1:]])], axis=1)
    lc = LineCollection(seg, array=0.5 * (speed[1:] + speed[:-1]), cmap="viridis", lw=2.6, zorder=5,
                        label=f"{final} (colour: 3-D speed)")
    ax.add_collection(lc)
    fig.colorbar(lc, ax=ax, pad=0.01, fraction=0.03).set_label("3-D speed [km/h]")
    ga, gc = ar(g)
    ax.plot(ga[~rejected], gc[~rejected], ".", color="0.55", ms=2.5, label="GNSS fix used", zorder=2)
    if rejected.any():
        ax.plot(ga[rejected], gc[rejected], label="GNSS fix rejected by the gate", zorder=7, **_REJECTED)
    if withheld is not None:
        wa, wc = ar(withheld)
        ax.plot(wa, wc, label="GNSS fix withheld (outage)", zorder=7, **_WITHHELD)
    if run.gates is not None and len(run.gates):
        gp_a, gp_c = ar(run.gates.pos_n)
        ax.plot(gp_a, gp_c, label="gates", zorder=8, **_GATE)
        every = max(1, int(np.ceil(len(gp_a) / 20)))
        for j, nm in enumerate(run.gates.names):
            if j % every == 0:      # labels beside the pole, away from the track (alternating sides)
                side = 1 if gp_c[j] >= np.interp(gp_a[j], a, c) else -1
                ax.annotate(nm, (gp_a[j], gp_c[j]), xytext=(0, 9 * side), textcoords="offset points",
                            fontsize=7, ha="center", va="center", annotation_clip=True)
        course_pts += [gp_a, gp_c]
    ax.plot(a[:1], c[:1], "o", mfc="white", mec="black", ms=9, mew=1.5, zorder=9)
    ax.annotate("start", (a[0], c[0]), xytext=(-6, 0), textcoords="offset points", ha="right", va="center",
                fontsize=8, fontweight="bold")
    ax.plot(a[-1:], c[-1:], "s", color="black", ms=8, zorder=9)
    ax.annotate("finish", (a[-1], c[-1]), xytext=(6, 0), textcoords="offset points", ha="left", va="center",
                fontsize=8, fontweight="bold")
    along, across = course_pts[0::2], course_pts[1::2]
    ax.set_xlim(*_limits(along, 0.04))
    ax.set_ylim(*_limits(across, 0.12, min_span=10.0))
    heading = float(np.degrees(np.arctan2(u[1], u[0])) % 360.0)
    ax.set_xlabel(f"down the fall line [m] (heading {heading:.0f}°)")
    ax.set_ylabel("across [m] (right +)")
    ax.grid(True, lw=0.3)
    ax.set_title(f"{run.name}: the course from above, fall line left to right (free aspect: across stretched)",
                 y=1.0)
    _legend(ax, loc="best", ncol=3)
    for zi, w in enumerate(zooms):
        z = axes[1, zi]
        z.set_gid(f"zoom{zi + 1}")
        # centred where the path leaves the outage (a forward filter's drift peaks there), wide enough for
        # the largest departure of a solution from the base path inside the outage
        outage = isinstance(w, OutageWindow)
        base = run.reference if run.reference is not None else path
        inside = w.contains(base.t_s)
        if inside.sum() < 2:
            z.set_visible(False)
            continue
        k_end = min(int(np.searchsorted(base.t_s, w.end_s)), len(base) - 1)
        cx, cy = ar(base.pos_n[k_end])
        drift = 0.0
        for traj in sols.values():
            kk = w.contains(traj.t_s)
            if kk.any():
                on = np.column_stack([np.interp(traj.t_s[kk], base.t_s, base.pos_n[:, i]) for i in range(2)])
                drift = max(drift, float(np.max(np.linalg.norm(traj.pos_n[kk, :2] - on, axis=1))))
        half = max(8.0, 4.0 * drift)
        near = (base.t_s >= w.start_s - 2.0) & (base.t_s <= w.end_s + 3.0)
        za, zc = ar(base.pos_n[near])
        if outage:
            z.plot(za, zc, color=_OUTAGE_COLOR, lw=8, alpha=0.5, solid_capstyle="round")
        else:
            zw = w.contains(base.t_s)
            z.plot(*ar(base.pos_n[zw]), color=_SKY_COLORS[w.kind], lw=8, alpha=0.5, solid_capstyle="round")
        if run.reference is not None:
            z.plot(za, zc, color=REFERENCE_COLOR, lw=1.0)
        for name, traj in sols.items():
            kk = (traj.t_s >= w.start_s - 2.0) & (traj.t_s <= w.end_s + 3.0)
            ta, tc = ar(traj.pos_n[kk])
            z.plot(ta, tc, lw=1.0, **styles[name])
        if withheld is not None and outage:
            kw = w.contains(run.gnss_withheld.t_s)
            z.plot(wa[kw], wc[kw], **_WITHHELD)
        if not outage:        # the fixes the receiver still made under the masked sky, and those a gate rejected
            z.xaxis.set_major_locator(MaxNLocator(nbins=4, steps=[1, 2, 5, 10]))    # 4-digit ticks stay apart
            kg = (run.gnss.t_s >= w.start_s - 2.0) & (run.gnss.t_s <= w.end_s + 3.0)
            z.plot(ga[kg & ~rejected], gc[kg & ~rejected], ".", color="0.45", ms=4)
            z.plot(ga[kg & rejected], gc[kg & rejected], **_REJECTED)
        z.set_xlim(cx - half, cx + half)
        z.set_ylim(cy - half, cy + half)
        z.set_aspect("equal", adjustable="box")
        z.grid(True, lw=0.3)
        z.set_title(f"end of outage {zi + 1} ({w.start_s:.1f}–{w.end_s:.1f} s), true scale" if outage else
                    f"end of the {_SKY_LABELS[w.kind]} ({w.start_s:.1f}–{w.end_s:.1f} s), true scale",
                    fontsize="medium", y=1.0)
        z.set_xlabel("down [m]")
    return fig


# ---- error curves ---------------------------------------------------------------------------------------------
def error_curves(run: Run, evaluations: Mapping[str, Evaluation], *, keys: tuple[str, ...] = ERROR_KEYS,
                 sigma_scale: float = SIGMA_SCALE, max_points: int = 1200, window: tuple[float, float] | None = None,
                 title: str | None = None) -> Figure:
    """Errors (solution − reference) per key against time with ±``sigma_scale``·σ bands from each solution's
    covariance, every solution together (forward and smoothed), outage windows shaded. Without ``window`` the
    scored samples (the motion window) are drawn, else the samples inside ``window``."""
    if not evaluations:
        raise DataError("error curves need at least one evaluation (a run with a reference)")
    styles = solution_styles(evaluations)
    cols = 3 if len(keys) % 3 == 0 else len(keys)
    rows = int(np.ceil(len(keys) / cols))
    fig, axes = new_figure(rows, cols, 13.0, 2.6 * rows + 0.6, sharex=True)
    for i, key in enumerate(keys):
        ax = axes[i // cols, i % cols]
        j = ERROR_KEYS.index(key)
        for name, ev in evaluations.items():
            es = ev.errors
            m = ev.in_window if window is None else (es.t_s >= window[0]) & (es.t_s <= window[1])
            t, y = es.t_s[m], es.values[m, j]
            if len(t) == 0:
                continue
            st = styles[name]
            if es.sigma is not None:        # a coarse band (bucket maxima) is cheap to fill and covers every sample
                tb, sb = bucket_max(t, sigma_scale * es.sigma[m, j], max(max_points // 4, 50))
                ax.fill_between(tb, -sb, sb, color=st["color"], alpha=0.12, lw=0, step="post",
                                label=f"{name} ±{sigma_scale:g}σ" if i == 0 and not name.endswith("_forward") else None)
            k = envelope_index(y, max_points)
            ax.plot(t[k], y[k], lw=0.9, label=name, **st)
        _shade_outages(ax, run.outages, label=(i == 0))
        ax.axhline(0.0, color="0.5", lw=0.5)
        ax.set_ylabel(f"{_LABELS[key]} [{ERROR_UNITS[j]}]")
        ax.grid(True, lw=0.3)
        if window is not None:
            ax.set_xlim(*window)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    _legend(axes[0, 0], loc="upper left", ncol=2)
    fig.suptitle(title or f"{run.name}: errors (solution − reference) with ±{sigma_scale:g}σ bands (forward dashed)")
    return fig


def outage_errors(run: Run, evaluations: Mapping[str, Evaluation], *, outage: OutageWindow | None = None,
                  keys: tuple[str, ...] = ("e", "n", "h", "roll", "pitch", "heading"), sigma_scale: float = SIGMA_SCALE,
                  before_s: float | None = None, after_s: float | None = None) -> Figure:
    """Errors through one GNSS outage (default: the first), zoomed on it, forward and smoothed solutions
    together: position (how far the gap is bridged) and attitude (the paper's Figs. 7–8)."""
    if outage is None:
        if not run.outages:
            raise DataError("the run has no GNSS outage window")
        outage = run.outages[0]
    d = outage.duration_s
    before = max(5.0, 0.5 * d) if before_s is None else before_s
    after = max(10.0, d) if after_s is None else after_s
    return error_curves(run, evaluations, keys=keys, sigma_scale=sigma_scale,
                        window=(outage.start_s - before, outage.end_s + after),
                        title=f"{run.name}: errors through the {d:g} s GNSS outage at "
                              f"{outage.start_s:.1f} s (±{sigma_scale:g}σ)")


# ---- Figs. 4–5: innovations -----------------------------------------------------------------------------------
def innovations_figure(run: Run, outputs: Mapping[str, SolverOutput], kind: str, *, max_points: int = 1500,
                       sigma_scale: float = SIGMA_SCALE) -> Figure:
    """Innovations (filters) or post-fit residuals (smoothers) of one measurement kind per axis, every solver
    that reports them, with ±``sigma_scale``·σ where σ is what each family reports (the legend says which:
    :func:`~skinav_graph.data.solution.innovation_definition`); rejected measurements marked (the paper's Figs. 4–5)."""
    have = {s: o.innovations_of(kind) for s, o in outputs.items() if o.innovations_of(kind) is not None}
    have = {s: inn for s, inn in have.items() if len(inn)}
    if not have:
        raise DataError(f"no solver reports {kind} innovations")
    k_axes = max(inn.residual.shape[1] for inn in have.values())
    names = _AXES_NAMES.get(kind, tuple(str(i) for i in range(k_axes)))
    unit = _INNOVATION_UNITS.get(kind, "")
    styles = solution_styles(have)
    fig, axes = new_figure(k_axes, 1, 12.0, 2.2 * k_axes + 0.9, sharex=True, top=0.8)
    for a in range(k_axes):
        ax = axes[a, 0]
        for solver, inn in have.items():
            if a >= inn.residual.shape[1]:
                continue
            st = styles[solver]
            what, sig = innovation_definition(solver)
            acc = inn.accepted
            k = stride_index(len(inn), max_points)
            ka = k[acc[k]]
            ax.plot(inn.t_s[ka], inn.residual[ka, a], ".", ms=2.5, color=st["color"],
                    label=f"{solver}: {what}" if a == 0 else None)
            ts, sg = _break_gaps(inn.t_s[k], sigma_scale * inn.sigma[k, a])
            ax.plot(ts, sg, color=st["color"], lw=0.7, alpha=0.8,
                    label=f"±{sigma_scale:g}·{sig}" if a == 0 else None)
            ax.plot(ts, -sg, color=st["color"], lw=0.7, alpha=0.8)
            if (~acc).any():
                ax.plot(inn.t_s[~acc], inn.residual[~acc, a],
                        label="rejected" if (a == 0 and solver == next(iter(have))) else None, **_REJECTED)
        _shade_outages(ax, run.outages)
        ax.axhline(0.0, color="0.5", lw=0.5)
        ax.set_ylabel(f"{names[a] if a < len(names) else a} [{unit}]")
        ax.grid(True, lw=0.3)
        # rejected outliers and the first, unconverged σ can be far off: keep the bulk readable
        acc_vals = np.concatenate([np.abs(inn.residual[inn.accepted, a]) for inn in have.values()
                                   if a < inn.residual.shape[1]] + [np.zeros(1)])
        sig_vals = np.concatenate([inn.sigma[:, a] for inn in have.values() if a < inn.sigma.shape[1]] + [np.zeros(1)])
        lim = 1.15 * max(np.nanmax(acc_vals), sigma_scale * np.nanquantile(sig_vals, 0.99), 1e-6)
        ax.set_ylim(-lim, lim)
    axes[-1, 0].set_xlabel("time [s]")
    _legend(axes[0, 0], loc="upper right", ncol=2)
    fig.suptitle(f"{run.name}: {_INNOVATION_TITLES.get(kind, kind)} innovations / residuals "
                 f"(measured − predicted, ±{sigma_scale:g}σ; rejected: black ×, beyond the axis if large)")
    return fig


# ---- Fig. 6: attitude ------------------------------------------------------------------------------------------
def gnss_course_deg(run: Run, min_speed_mps: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """(t_s, azimuth of travel in degrees) from the GNSS velocities (or, without velocities, from consecutive
    positions), where the horizontal speed exceeds ``min_speed_mps``."""
    g = run.gnss
    if g.vel_n is not None and g.has_velocity.any():
        ok = g.has_velocity
        t, v = g.t_s[ok], g.vel_n[ok]
    else:
        p = run.gnss_pos_n
        if len(p) < 2:
            return np.zeros(0), np.zeros(0)
        t = 0.5 * (g.t_s[1:] + g.t_s[:-1])
        v = np.diff(p, axis=0) / np.diff(g.t_s)[:, None]
    fast = np.hypot(v[:, 0], v[:, 1]) > min_speed_mps
    return t[fast], np.degrees(np.arctan2(v[fast, 1], v[fast, 0]))


def attitude_figure(run: Run, outputs: Mapping[str, SolverOutput], *, max_points: int = 1500,
                    motion_only: bool = True) -> Figure:
    """Roll, pitch and heading of the reference and the solutions over the run, with the GNSS-derived course
    azimuth beside the heading (the paper's Fig. 6: an indication only — the IMU's heading is where the
    torso points, the azimuth where the skier travels)."""
    sols = all_solutions(outputs)
    styles = solution_styles(sols)
    fig, axes = new_figure(3, 1, 12.0, 8.0, sharex=True)
    curves = ([("reference", run.reference, {"color": REFERENCE_COLOR, "ls": "-"})] if run.reference is not None else [])
    curves += [(n, tr, styles[n]) for n, tr in sols.items()]
    near = None
    for name, traj, st in curves:
        m = motion_mask(run, traj.t_s) if motion_only else np.ones(len(traj), bool)
        idx = np.flatnonzero(m)
        idx = idx[stride_index(len(idx), max_points)]
        eul = np.degrees(traj.euler_rad[idx])
        heading = unwrap_deg(eul[:, 2], near)
        near = float(np.median(heading)) if near is None else near       # every curve on the same turn
        for a, y in enumerate((eul[:, 0], eul[:, 1], heading)):
            axes[a, 0].plot(traj.t_s[idx], y, lw=1.2 if name == "reference" else 0.9, label=name, **st)
    tc, az = gnss_course_deg(run)
    if motion_only and len(tc):
        keep = motion_mask(run, tc)
        tc, az = tc[keep], az[keep]
    if len(tc):
        axes[2, 0].plot(tc, unwrap_deg(az, near), ".", color="0.35", ms=3, label="GNSS course azimuth")
    for a, lab in enumerate(("roll", "pitch", "heading")):
        _shade_outages(axes[a, 0], run.outages, label=(a == 0))
        axes[a, 0].set_ylabel(f"{lab} [deg]")
        axes[a, 0].grid(True, lw=0.3)
    axes[2, 0].set_ylabel("heading [deg] (unwrapped)")
    axes[2, 0].set_xlabel("time [s]")
    _legend(axes[0, 0], loc="upper right", ncol=2)
    _legend(axes[2, 0], loc="upper right")
    fig.suptitle(f"{run.name}: attitude{' during the motion' if motion_only else ''}")
    return fig


# ---- raw GNSS, tightly coupled: satellites, sky, residuals per satellite, receiver clock ------------------------
def _positions_at(traj: Trajectory, t_s: np.ndarray) -> np.ndarray:
    """(len(t_s), 3) positions of ``traj`` interpolated at ``t_s`` (held at its ends)."""
    return np.column_stack([np.interp(t_s, traj.t_s, traj.pos_n[:, i]) for i in range(3)])


def _raw_use(outputs: Mapping[str, SolverOutput]) -> dict:
    use = satellite_use_by_solver(dict(outputs))
    if not use:
        raise DataError("no solver reports raw GNSS (pseudorange, range rate) innovations: not tightly coupled")
    return use


def satellites_figure(run: Run, outputs: Mapping[str, SolverOutput], *, max_points: int = 2000) -> Figure:
    """Satellites used along the course: above, the course map (rotated to the fall line as :func:`course_map`)
    coloured by the number of satellites the first tightly coupled solver used at each raw GNSS epoch; below,
    that number against time for every tightly coupled solver with the satellites it rejected, the masked sky
    shaded and the four a receiver needs for its own fix marked. Axes ids ``satellites_map``, ``satellites``."""
    from matplotlib.collections import LineCollection
    from matplotlib.colors import BoundaryNorm
    use = _raw_use(outputs)
    first_solver = next(iter(use))
    path = outputs[first_solver].trajectory
    windows = masked_sky_windows(run, outputs)
    fig, axes = new_figure(2, 1, 13.0, 8.2, bottom=0.6, top=0.75, hspace=0.38, right=0.25)
    ax = axes[0, 0]
    ax.set_gid("satellites_map")
    m = motion_mask(run, path.t_s)
    if m.sum() < 2:
        m = np.ones(len(path), bool)
    u, r = fall_line_axes(path.pos_n[m])
    ar = lambda ne: (np.asarray(ne)[..., :2] @ u, np.asarray(ne)[..., :2] @ r)
    t, used, _ = counts_with_gaps(use[first_solver])
    k = np.flatnonzero(m)
    k = k[stride_index(len(k), max_points)]
    a, c = ar(path.pos_n[k])
    # each path segment takes the count of the last epoch at or before it (what the solver had there)
    j = np.clip(np.searchsorted(t, path.t_s[k], side="right") - 1, 0, len(t) - 1)
    n_seg = used[j][:-1]
    top = max(int(used.max()), FIX_MIN_SATELLITES + 1)
    bounds = np.arange(-0.5, top + 1.0)
    cmap = "cividis"
    seg = np.stack([np.column_stack([a[:-1], c[:-1]]), np.column_stack([a[1:], c[1:]])], axis=1)
    lc = LineCollection(seg, array=n_seg, cmap=cmap, norm=BoundaryNorm(bounds, 256), lw=3.2, zorder=5)
    ax.add_collection(lc)
    cb = fig.colorbar(lc, ax=ax, pad=0.01, fraction=0.03)
    cb.set_label("satellites used")
    cb.locator = MaxNLocator(nbins=6, integer=True)
    cb.update_ticks()
    _draw_sky_windows(ax, windows, path, ar)
    if run.gates is not None and len(run.gates):
        ga, gc = ar(run.gates.pos_n)
        ax.plot(ga, gc, zorder=8, **_GATE)
    ax.plot(a[:1], c[:1], "o", mfc="white", mec="black", ms=9, mew=1.5, zorder=9)
    ax.plot(a[-1:], c[-1:], "s", color="black", ms=8, zorder=9)
    ax.set_xlim(*_limits([a], 0.04))
    ax.set_ylim(*_limits([c], 0.12, min_span=10.0))
    ax.set_xlabel("down the fall line [m]")
    ax.set_ylabel("across [m] (right +)")
    ax.grid(True, lw=0.3)
    ax.set_title(f"satellites {first_solver} used along the course (start: circle, finish: square)", y=1.0)
    _legend(ax, loc="best")
    ax = axes[1, 0]
    ax.set_gid("satellites")
    styles = solution_styles(use)
    for solver, us in use.items():
        tt, uu, rr_ = counts_with_gaps(us)
        ax.step(tt, uu, where="post", lw=1.4, label=f"{solver}: used", **styles[solver])
        if rr_.any():       # a step area, and a × on each epoch: one rejection in a long run stays visible
            ax.fill_between(tt, 0, rr_, step="post", color="black", alpha=0.6, lw=0)
            ax.plot(tt[rr_ > 0], rr_[rr_ > 0], label=f"{solver}: satellites rejected (every measurement)",
                    **dict(_REJECTED, ms=5, mew=1.2))
    ax.axhline(FIX_MIN_SATELLITES, color="0.3", lw=0.8, ls=":",
               label=f"{FIX_MIN_SATELLITES}: the fewest for a receiver's own fix")
    _shade_sky(ax, windows, label=True)
    _shade_outages(ax, run.outages, label=True)
    ax.set_ylim(0, top + 1.5)
    ax.set_ylabel("satellites")
    ax.set_xlabel("time [s]")
    ax.grid(True, lw=0.3)
    _legend(ax, loc="lower left", ncol=3)
    fig.suptitle(f"{run.name}: satellites used per raw GNSS epoch (tightly coupled)")
    return fig


def sky_figure(run: Run, outputs: Mapping[str, SolverOutput]) -> Figure:
    """The sky plot of the run's raw observations (zenith at the centre, north up, azimuth clockwise), each
    satellite's track in its constellation's colour where the first tightly coupled solver used it, grey where
    it did not (below a mask, or an epoch left out), black × where it rejected it; beside it, per satellite, the
    epochs used, rejected and not used."""
    use = satellite_use_by_solver(dict(outputs))
    solver = next(iter(use)) if use else None
    tracks = sky_tracks(run, use.get(solver) if use else None)
    if tracks is None:
        raise DataError("the run has no raw GNSS observations (azimuth and elevation of the satellites)")
    fig = Figure(figsize=(13.0, 7.2))
    fig.subplots_adjust(left=0.04, right=0.97, bottom=0.14, top=0.88, wspace=0.25)
    gs = fig.add_gridspec(1, 2, width_ratios=[1.25, 1.0])
    ax = fig.add_subplot(gs[0, 0], projection="polar")
    ax.set_gid("sky")
    ax.set_theta_zero_location("N")
    ax.set_theta_direction(-1)
    sats = tracks.satellites
    for sat in sats:
        k = np.flatnonzero(tracks.sat == sat)
        th, rad, st = np.radians(tracks.azimuth_deg[k]), 90.0 - tracks.elevation_deg[k], tracks.status[k]
        col = _SYSTEM_COLORS.get(sat[0], "0.3")
        th_b, rad_b = _break_gaps(tracks.t_s[k], th, rad)[1:]
        ax.plot(th_b, rad_b, color="0.8", lw=0.8, zorder=1)
        ok = (st == USED) | (st == PARTLY_REJECTED)
        ax.plot(th[ok], rad[ok], ".", color=col, ms=3.5, zorder=3)
        ax.plot(th[st == NOT_USED], rad[st == NOT_USED], ".", color="0.7", ms=2.5, zorder=2)
        if (st == REJECTED).any():
            ax.plot(th[st == REJECTED], rad[st == REJECTED], zorder=5, **dict(_REJECTED, ms=5, mew=1.2))
        if (st == PARTLY_REJECTED).any():
            ax.plot(th[st == PARTLY_REJECTED], rad[st == PARTLY_REJECTED], zorder=5,
                    **dict(_REJECTED, marker="+", ms=6, mew=1.2))
        ax.annotate(sat, (th[-1], rad[-1]), xytext=(3, 3), textcoords="offset points", fontsize=7, color=col,
                    fontweight="bold", zorder=6)
    ax.set_ylim(0, 90)
    ax.set_yticks([0, 30, 60, 90])
    ax.set_yticklabels(["90°", "60°", "30°", "0°"], fontsize=7)
    ax.set_xticks(np.radians([0, 90, 180, 270]))
    ax.set_xticklabels(["N", "E", "S", "W"])
    ax.grid(True, lw=0.4)
    from matplotlib.lines import Line2D
    handles = [Line2D([], [], ls="none", marker="o", ms=5, color=_SYSTEM_COLORS[x], label=f"{_SYSTEM_NAMES[x]}: used")
               for x in _SYSTEM_NAMES if any(s_[0] == x for s_ in sats)]
    handles += [Line2D([], [], ls="none", marker="o", ms=4, color="0.7", label="not used"),
                Line2D([], [], label="rejected", **dict(_REJECTED, ms=5, mew=1.2)),
                Line2D([], [], label="one measurement rejected", **dict(_REJECTED, marker="+", ms=6, mew=1.2))]
    ax.legend(handles=handles, loc="lower left", bbox_to_anchor=(-0.08, -0.1), fontsize="small")
    ax.set_title("sky plot (centre: zenith; rings: elevation)", y=1.06, fontsize="medium")
    bx = fig.add_subplot(gs[0, 1])
    bx.set_gid("satellite_use")
    y = np.arange(len(sats))[::-1]
    count = lambda x, code: int(((tracks.sat == x) & (tracks.status == code)).sum())
    n_used = np.array([count(x, USED) + count(x, PARTLY_REJECTED) for x in sats])
    n_rej = np.array([count(x, REJECTED) for x in sats])
    n_not = np.array([count(x, NOT_USED) for x in sats])
    bx.barh(y, n_used, color=[_SYSTEM_COLORS.get(x[0], "0.3") for x in sats], height=0.75, label="used")
    bx.barh(y, n_rej, left=n_used, color="black", height=0.75, label="rejected (every measurement)")
    bx.barh(y, n_not, left=n_used + n_rej, color="0.8", height=0.75, label="not used")
    counts = use[solver].counts if use else {}
    short = {"pseudorange": "PR", "range_rate": "RR", "carrier": "CP"}
    for yi, x, total in zip(y, sats, n_used + n_rej + n_not):     # the measurements rejected, per kind
        rej = [f"{short.get(k, k)} {c['rejected']}" for k, c in counts.get(x, {}).items() if c["rejected"]]
        if rej:
            bx.annotate("rejected " + ", ".join(rej), (total, yi), xytext=(3, 0), textcoords="offset points",
                        va="center", fontsize=7)
    bx.set_xlim(0, 1.3 * max(int((n_used + n_rej + n_not).max()), 1))
    bx.set_yticks(y)
    bx.set_yticklabels(sats, fontsize=7)
    bx.set_xlabel("raw GNSS epochs")
    bx.grid(True, axis="x", lw=0.3)
    bx.set_title(f"per satellite: epochs {solver} used, rejected, not used" if solver else
                 "per satellite: epochs observed", fontsize="medium", y=1.0)
    _legend(bx, loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=3)
    fig.suptitle(f"{run.name}: the satellites across the sky and what {solver or 'the solver'} did with them")
    return fig


def satellite_residuals_figure(run: Run, outputs: Mapping[str, SolverOutput], solver: str | None = None) -> Figure:
    """Per satellite (rows, by constellation) against time: the raw GNSS residuals of one tightly coupled solver
    (default: the first) as residual/σ in colour (σ its own definition: a filter's √S, a smoother's σ_meas),
    rejected ones as black ×, pseudorange, range rate and carrier difference side by side; a satellite's gap is an epoch it was not
    used (not tracked, masked, below the elevation mask). Axes ids ``residuals_<kind>``."""
    from matplotlib.colors import TwoSlopeNorm
    use = _raw_use(outputs)
    solver = solver or next(iter(use))
    out = outputs[solver]
    kinds = [inn for inn in out.innovations if inn.kind in RAW_GNSS_KINDS and inn.label is not None and len(inn)]
    sats = sorted(use[solver].satellites, key=satellite_order)
    row = {x: i for i, x in enumerate(sats[::-1])}
    windows = masked_sky_windows(run, outputs)
    fig, axes = new_figure(1, len(kinds), 13.0, max(3.2, 0.2 * len(sats) + 1.6), sharex=True, left=0.6,
                           right=1.1, wspace=0.12)
    what, sig = innovation_definition(solver)
    norm = TwoSlopeNorm(vmin=-SIGMA_SCALE, vcenter=0.0, vmax=SIGMA_SCALE)
    sc = None
    titles = {"pseudorange": "pseudorange", "range_rate": "range rate (Doppler)",
              "carrier": "carrier (time-differenced)"}
    for ax, inn in zip(axes[0], kinds):
        ax.set_gid(f"residuals_{inn.kind}")
        yy = np.array([row[str(x)] for x in inn.label])
        z = inn.residual[:, 0] / np.where(inn.sigma[:, 0] > 0, inn.sigma[:, 0], np.nan)
        acc = inn.accepted
        sc = ax.scatter(inn.t_s[acc], yy[acc], c=np.clip(z[acc], -SIGMA_SCALE, SIGMA_SCALE), cmap="PuOr_r",
                        norm=norm, marker="s", s=9, lw=0)
        if (~acc).any():
            ax.plot(inn.t_s[~acc], yy[~acc], **dict(_REJECTED, ms=6))
        _shade_sky(ax, windows)
        _shade_outages(ax, run.outages)
        ax.set_yticks(np.arange(len(sats)))
        ax.set_yticklabels(sats[::-1], fontsize=7)
        ax.set_ylim(-0.7, len(sats) - 0.3)
        ax.set_xlabel("time [s]")
        ax.grid(True, axis="x", lw=0.3)
        n_rej = int((~acc).sum())
        ax.set_title(f"{titles[inn.kind]}: {len(inn)} {what}s, {n_rej} rejected", fontsize="medium", y=1.0)
    if sc is not None:
        cb = fig.colorbar(sc, ax=list(axes[0]), pad=0.01, fraction=0.03, extend="both")
        cb.set_label(f"residual / {sig}")
    fig.suptitle(f"{run.name}: {solver}'s raw GNSS residuals per satellite (colour: residual/{sig}, clipped at "
                 f"±{SIGMA_SCALE:g}; rejected: black ×; masked sky shaded)")
    return fig


def clock_figure(run: Run, outputs: Mapping[str, SolverOutput], *, sigma_scale: float = SIGMA_SCALE) -> Figure:
    """The receiver clock every tightly coupled solver estimated (:class:`~skinav_graph.data.solution.ReceiverClock`):
    the bias (m; µs on the right), the bias less its straight line (the clock's wander) with ±3σ, and the drift
    with ±3σ (m/s; ns/s on the right); clock jumps taken out as dotted lines."""
    clocks = {n: o.clock for n, o in outputs.items() if o.clock is not None and len(o.clock.t_s)}
    if not clocks:
        raise DataError("no solver reports a receiver clock (not tightly coupled)")
    styles = solution_styles(clocks)
    c = C_LIGHT_MPS
    fig, axes = new_figure(3, 1, 12.0, 8.0, sharex=True, right=0.9)
    # a u-blox keeps its clock within a millisecond: hundreds of km of bias, read in km
    km = max(float(np.max(np.abs(ck.bias_m))) for ck in clocks.values()) > 1e4
    b_scale = 1e-3 if km else 1.0
    for name, ck in clocks.items():
        st = styles[name]
        t = ck.t_s
        axes[0, 0].plot(t, ck.bias_m * b_scale, lw=1.2, label=name, **st)
        line = np.polyval(np.polyfit(t, ck.bias_m, 1), t) if len(t) > 1 else ck.bias_m
        w = ck.bias_m - line
        axes[1, 0].fill_between(t, w - sigma_scale * ck.bias_sigma_m, w + sigma_scale * ck.bias_sigma_m,
                                color=st["color"], alpha=0.15, lw=0, label=f"{name} ±{sigma_scale:g}σ")
        axes[1, 0].plot(t, w, lw=1.0, **st)
        axes[2, 0].fill_between(t, ck.drift_mps - sigma_scale * ck.drift_sigma_mps,
                                ck.drift_mps + sigma_scale * ck.drift_sigma_mps, color=st["color"], alpha=0.15, lw=0)
        axes[2, 0].plot(t, ck.drift_mps, lw=1.0, **st)
        for tj, step in ck.jumps:
            for ax in axes[:, 0]:
                ax.axvline(tj, color="0.3", lw=0.8, ls=":")
            axes[0, 0].annotate(f"jump {step / c * 1e6:+.0f} µs", (tj, 1.0), xycoords=("data", "axes fraction"),
                                xytext=(2, -10), textcoords="offset points", fontsize=7)
    for ax, lab in zip(axes[:, 0], ("bias [km]" if km else "bias [m]", "bias − straight line [m]", "drift [m/s]")):
        ax.set_ylabel(lab)
        ax.grid(True, lw=0.3)
        _shade_sky(ax, masked_sky_windows(run, outputs))
    for ax, scale, unit in ((axes[0, 0], 1e6 / c / b_scale, "µs"), (axes[2, 0], 1e9 / c, "ns/s")):
        sec = ax.secondary_yaxis("right", functions=(lambda v, s=scale: v * s, lambda v, s=scale: v / s))
        sec.set_ylabel(f"[{unit}]")
    axes[-1, 0].set_xlabel("time [s]")
    _legend(axes[0, 0], loc="best")
    _legend(axes[1, 0], loc="best")
    fig.suptitle(f"{run.name}: receiver clock (bias c·Δt, drift c·dΔt/dt) with ±{sigma_scale:g}σ")
    return fig


# ---- Fig. 9: static gyro ---------------------------------------------------------------------------------------
def moving_average(y: np.ndarray, size: int) -> np.ndarray:
    """Centred moving average along axis 0, a low-pass filter; the edges mirror the data (repeating the last
    noisy sample instead would pull the ends towards it)."""
    return moving_mean(y, max(int(size), 1), axis=0, mode="reflect")


def static_gyro_figure(run: Run, outputs: Mapping[str, SolverOutput], *, lowpass_window_s: float = 10.0,
                       max_points: int = 1500) -> Figure:
    """Gyro signals over the static phase before the motion (z first, the paper's Fig. 9), raw and low-pass
    filtered (centred moving average over ``lowpass_window_s``), with every solution's gyro-bias estimate and
    the true bias when the reference has one. The
    Earth rate seen by the resting IMU (≈ 0.004 °/s, from the reference or final attitude) is removed from
    the signal so that what remains is the bias the solvers estimate."""
    imu = run.imu_b
    if run.motion_start_s is None:
        raise DataError("the static phase is unknown (no motion start)")
    static = imu.t_s < run.motion_start_s
    if static.sum() < 20:
        raise DataError(f"only {int(static.sum())} IMU samples before the motion start")
    t = imu.t_s[static]
    sols = {n: tr for n, tr in all_solutions(outputs).items() if tr.gyro_bias_b is not None}
    att_src = run.reference if run.reference is not None else (
        next(iter(outputs.values())).trajectory if outputs else None)
    w = imu.angular_rate_b[static].copy()
    earth_note = ""
    if att_src is not None and att_src.t_s[0] <= t[-1]:
        k = np.clip(np.searchsorted(att_src.t_s, t), 0, len(att_src) - 1)
        w -= np.einsum("nji,j->ni", att_src.R_nb[k], run.frame.earth_rate_n)
        earth_note = " − Earth rate"
    rate = 1.0 / float(np.median(np.diff(t))) if len(t) > 1 else 100.0
    w_lp = moving_average(w, min(round(lowpass_window_s * rate), len(t)))
    styles = solution_styles(sols)
    fig, axes = new_figure(3, 1, 12.0, 8.0, sharex=True)
    for row, a in enumerate((2, 0, 1)):
        ax = axes[row, 0]
        k = envelope_index(w[:, a], max_points)
        ax.plot(t[k], np.degrees(w[k, a]), color="0.7", lw=0.5, label=f"raw{earth_note}")
        ks = stride_index(len(t), max_points)
        ax.plot(t[ks], np.degrees(w_lp[ks, a]), color="#1f77b4", lw=1.5,
                label=f"{lowpass_window_s:g} s moving average{earth_note}")
        for name, tr in sols.items():
            m = tr.t_s <= t[-1]
            if m.any():
                kk = np.flatnonzero(m)[stride_index(int(m.sum()), max_points)]
                ax.plot(tr.t_s[kk], np.degrees(tr.gyro_bias_b[kk, a]), lw=1.2, label=f"{name} bias estimate",
                        color=styles[name]["color"], ls="-." if styles[name]["ls"] == "--" else "-")
        if run.reference is not None and run.reference.gyro_bias_b is not None:
            m = run.reference.t_s <= t[-1]
            kk = np.flatnonzero(m)[stride_index(int(m.sum()), max_points)]
            ax.plot(run.reference.t_s[kk], np.degrees(run.reference.gyro_bias_b[kk, a]), color=REFERENCE_COLOR,
                    ls="--", lw=1.2, label="true bias")
        spread = np.degrees(np.std(w_lp[:, a]) + 3 * np.std(w[:, a] - w_lp[:, a]))
        centre = np.degrees(np.median(w_lp[:, a]))
        ax.set_ylim(centre - max(spread, 0.05), centre + max(spread, 0.05))
        # the numbers the lines are too close to read: mean signal, estimates at the motion start, truth
        lines = [f"static mean {np.degrees(np.mean(w[:, a])):+.4f}"]
        for name, tr in sols.items():
            k_end = min(int(np.searchsorted(tr.t_s, t[-1])), len(tr) - 1)
            lines.append(f"{name} {np.degrees(tr.gyro_bias_b[k_end, a]):+.4f}")
        if run.reference is not None and run.reference.gyro_bias_b is not None:
            k_end = min(int(np.searchsorted(run.reference.t_s, t[-1])), len(run.reference) - 1)
            lines.append(f"true {np.degrees(run.reference.gyro_bias_b[k_end, a]):+.4f}")
        ax.text(0.005, 0.04, "°/s at the motion start: " + ", ".join(lines), transform=ax.transAxes, fontsize=7.5,
                bbox=dict(facecolor="white", alpha=0.8, lw=0))
        ax.set_ylabel(f"gyro {'xyz'[a]} [°/s]")
        ax.grid(True, lw=0.3)
    _legend(axes[0, 0], loc="upper right", ncol=3)
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle(f"{run.name}: gyro signals in the static phase ({t[-1] - t[0]:.0f} s) and bias estimates")
    return fig


# ---- Fig. 10: biases -------------------------------------------------------------------------------------------
def bias_figure(run: Run, outputs: Mapping[str, SolverOutput], *, max_points: int = 600) -> Figure:
    """Accelerometer and gyro bias estimates of every solution over time with ±σ, true biases dashed when the
    reference has them (the paper's Fig. 10)."""
    sols = {n: tr for n, tr in all_solutions(outputs).items()
            if tr.accel_bias_b is not None or tr.gyro_bias_b is not None}
    ref = run.reference
    has_true = ref is not None and (ref.accel_bias_b is not None or ref.gyro_bias_b is not None)
    if not sols and not has_true:
        raise DataError("no solution estimates biases and the reference has none")
    styles = solution_styles(sols)
    fig, axes = new_figure(2, 3, 13.0, 6.5, sharex=True)
    t_first = min([tr.t_s[0] for tr in sols.values()] + ([ref.t_s[0]] if has_true else []))
    t_last = max([tr.t_s[-1] for tr in sols.values()] + ([ref.t_s[-1]] if has_true else []))
    settle = t_first + 0.1 * (t_last - t_first)       # the turn-on σ of the first seconds would flatten the rest
    for row, (attr, scale, unit, s0) in enumerate((("accel_bias_b", 1.0, "m/s²", 0), ("gyro_bias_b", np.degrees(1.0), "°/s", 3))):
        for a in range(3):
            ax = axes[row, a]
            vals, sig = [], []
            for name, tr in sols.items():
                b = getattr(tr, attr)
                if b is None:
                    continue
                k = stride_index(len(tr), max_points)
                st = styles[name]
                if tr.sigma_bias is not None:
                    kb = stride_index(len(tr), max(max_points // 2, 50))
                    s = tr.sigma_bias[kb, s0 + a] * scale
                    ax.fill_between(tr.t_s[kb], b[kb, a] * scale - s, b[kb, a] * scale + s, color=st["color"],
                                    alpha=0.15, lw=0)
                ax.plot(tr.t_s[k], b[k, a] * scale, lw=1.0, label=name, **st)
                late = tr.t_s >= settle
                vals.append(b[late, a] * scale)
                if tr.sigma_bias is not None:
                    sig.append(tr.sigma_bias[late, s0 + a] * scale)
            if ref is not None and getattr(ref, attr) is not None:
                k = stride_index(len(ref), max_points)
                ax.plot(ref.t_s[k], getattr(ref, attr)[k, a] * scale, color=REFERENCE_COLOR, ls="--", lw=1.0,
                        label="true")
                vals.append(getattr(ref, attr)[ref.t_s >= settle, a] * scale)
            v = np.concatenate(vals) if vals else np.zeros(0)
            if v.size:
                pad = max(0.15 * np.ptp(v), 2.0 * float(np.median(np.concatenate(sig))) if sig else 0.0, 1e-9)
                ax.set_ylim(v.min() - pad, v.max() + pad)
            if run.motion_start_s is not None:
                ax.axvline(run.motion_start_s, color="0.4", lw=0.7, ls=":")
            _shade_outages(ax, run.outages)
            ax.set_title(f"{'accelerometer' if row == 0 else 'gyro'} {'xyz'[a]}", fontsize="medium", y=1.0)
            ax.set_ylabel(f"[{unit}]")
            ax.grid(True, lw=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    _legend(axes[0, 0], loc="best")
    fig.suptitle(f"{run.name}: bias estimates with ±σ (dotted line: motion start)")
    return fig


# ---- coaching views: speed along the course, gate splits --------------------------------------------------------
def _motion_trajectory(run: Run, traj: Trajectory) -> Trajectory:
    m = motion_mask(run, traj.t_s)
    if m.sum() < 3:
        raise DataError("fewer than 3 samples inside the motion window")
    return Trajectory(traj.t_s[m], traj.pos_n[m], traj.vel_n[m], traj.quat_nb_wxyz[m])


def speed_figure(run: Run, outputs: Mapping[str, SolverOutput], *, splits: Mapping[str, GateSplits] | None = None,
                 max_points: int = 1500) -> Figure:
    """Speed against the distance along the course (motion part) for the reference and every solution, and
    the speed difference to the reference; gate crossings of the reference (or the first trajectory) as
    vertical lines."""
    sols = all_solutions(outputs)
    styles = solution_styles(sols)
    curves = ([("reference", run.reference, {"color": REFERENCE_COLOR, "ls": "-"})] if run.reference is not None else [])
    curves += [(n, tr, styles[n]) for n, tr in sols.items()]
    if not curves:
        raise DataError("nothing to plot: no reference and no solution")
    with_diff = run.reference is not None and bool(sols)
    fig, axes = new_figure(2 if with_diff else 1, 1, 12.0, 7.0 if with_diff else 4.5, sharex=True)
    kin = {}
    for name, traj, st in curves:
        ck = course_kinematics(_motion_trajectory(run, traj))
        kin[name] = ck
        k = stride_index(len(ck.t_s), max_points)
        axes[0, 0].plot(ck.distance_m[k], ck.speed_mps[k] * 3.6, lw=1.2 if name == "reference" else 0.9,
                        label=name, **st)
    base_name = curves[0][0]
    base = kin[base_name]
    if with_diff:
        for name, traj, st in curves[1:]:
            ck = kin[name]
            # compare at equal times, plotted at the reference's distance
            d_ref = np.interp(ck.t_s, base.t_s, base.distance_m)
            dv = ck.speed_mps - np.interp(ck.t_s, base.t_s, base.speed_mps)
            k = envelope_index(dv, max_points)
            axes[1, 0].plot(d_ref[k], dv[k] * 3.6, lw=0.8, label=name, **st)
        axes[1, 0].axhline(0.0, color="0.5", lw=0.5)
        axes[1, 0].set_ylabel("3-D speed − reference [km/h]")
        axes[1, 0].grid(True, lw=0.3)
    if splits and base_name in splits:
        tc = splits[base_name].t_s
        ok = np.isfinite(tc)
        for ax in axes[:, 0]:
            for d in np.interp(tc[ok], base.t_s, base.distance_m):
                ax.axvline(d, color="0.6", lw=0.5, ls=":")
    axes[0, 0].set_ylabel("3-D speed [km/h]")
    axes[0, 0].grid(True, lw=0.3)
    axes[-1, 0].set_xlabel(f"distance along the course [m] ({base_name})")
    _legend(axes[0, 0], loc="lower center", ncol=4)
    fig.suptitle(f"{run.name}: 3-D speed along the course" + (" (dotted: gate crossings)" if splits else ""))
    return fig


def points_errors_figure(run: Run, point_evaluations: Mapping[str, PointEvaluation], *,
                         sigma_scale: float = SIGMA_SCALE, points: str = "the withheld GNSS fixes (in the outages)"
                         ) -> Figure:
    """A real run's accuracy evidence: the position errors (solution − reference point: a withheld GNSS fix or
    a reference position, through the lever arm) of every solution against time, E, N, h, with
    ±``sigma_scale``·σ of each solution, outages shaded. ``points`` names them in the title."""
    if not point_evaluations:
        raise DataError(f"no solution was scored on {points}")
    styles = solution_styles(point_evaluations)
    fig, axes = new_figure(3, 1, 12.0, 7.0, sharex=True)
    for a, lab in enumerate(("E", "N", "h")):
        ax = axes[a, 0]
        for name, pe in point_evaluations.items():
            st = styles[name]
            ax.plot(pe.t_s, pe.errors_enh[:, a], "o" if not name.endswith("_forward") else ".", ms=3,
                    color=st["color"], ls="none", label=name if a == 0 else None)
            if pe.sigma_enh is not None:
                ts, sg = _break_gaps(pe.t_s, sigma_scale * pe.sigma_enh[:, a])
                ax.plot(ts, sg, color=st["color"], lw=0.7, ls=st["ls"],
                        label=f"±{sigma_scale:g}σ" if a == 0 and name == next(iter(point_evaluations)) else None)
                ax.plot(ts, -sg, color=st["color"], lw=0.7, ls=st["ls"])
        _shade_outages(ax, run.outages, label=(a == 0))
        ax.axhline(0.0, color="0.5", lw=0.5)
        ax.set_ylabel(f"{lab} [m]")
        ax.grid(True, lw=0.3)
    axes[-1, 0].set_xlabel("time [s]")
    _legend(axes[0, 0], loc="upper right", ncol=3)
    fig.suptitle(f"{run.name}: position errors on {points}, ±{sigma_scale:g}σ")
    return fig


__all__ = ["course_map", "satellites_figure", "sky_figure", "satellite_residuals_figure", "clock_figure",
           "masked_sky_windows", "error_curves", "outage_errors", "innovations_figure", "attitude_figure",
           "static_gyro_figure", "bias_figure", "speed_figure", "points_errors_figure", "gnss_course_deg",
           "rejected_fix_mask", "solution_styles", "all_solutions", "stride_index", "envelope_index", "bucket_max",
           "moving_average", "motion_mask", "new_figure"]
