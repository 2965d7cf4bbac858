"""Scoring a full-rate solution against a reference trajectory (the paper's tables of RMS and maximum PVA
errors), with its consistency (NEES, normalized errors) from the solution's own covariance."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from ..data.samples import OutageWindow, Run, Trajectory
from ..core.errors import DataError
from ..nav.rotations import euler_from_R
from . import align
from .metrics import (ERROR_KEYS, NAV_DOF, ErrorSeries, by_key, error_sigma, error_values, json_float, max_abs,
                      nav_error_state, nees, nees_summary, norm_rms, rms)


@dataclass(frozen=True, eq=False)
class Evaluation:
    """Result of :func:`evaluate`.

    ``errors`` covers every solution sample inside the reference span; ``in_window`` marks those scored
    (inside the motion window). ``metrics`` is the JSON-ready dict of metrics.json (layout in :func:`evaluate`).
    ``R_ref_sol`` is the boresight (solution body -> reference body), ``nees`` the per-sample NEES (None
    without a covariance).
    """

    errors: ErrorSeries
    in_window: np.ndarray
    metrics: dict
    R_ref_sol: np.ndarray
    time_offset_s: float
    nees: np.ndarray | None

    @property
    def boresight_deg(self) -> np.ndarray:
        """Boresight roll, pitch, yaw in degrees (ZYX of R_ref_sol)."""
        return np.degrees(euler_from_R(self.R_ref_sol))

    def position_error_at(self, t_s) -> np.ndarray:
        """(M, 3) E, N, h errors (m) interpolated at solution times ``t_s``."""
        return self.errors.at(t_s)[:, :3]


def _window_mask(t: np.ndarray, window: tuple[float | None, float | None] | None) -> np.ndarray:
    if window is None:
        return np.ones(len(t), bool)
    t0 = -np.inf if window[0] is None else float(window[0])
    t1 = np.inf if window[1] is None else float(window[1])
    if np.isnan(t0) or np.isnan(t1) or not t1 > t0:
        raise DataError(f"motion window must be (start_s, end_s) with start < end, got {window}")
    return (t >= t0) & (t <= t1)


def evaluate(solution: Trajectory, reference: Trajectory, *,
             motion_window: tuple[float | None, float | None] | None = None,
             windows: tuple[OutageWindow, ...] = (), estimate_boresight: bool = True,
             estimate_time_offset: bool = False, max_time_offset_s: float = 0.2, interpolation: str = "cubic",
             include_reference_covariance: bool = False,
             unmeasured: tuple[tuple[float, float], ...] = ()) -> Evaluation:
    """Score ``solution`` against ``reference`` (both in the same n frame).

    Steps: (1) optionally estimate a constant clock offset from velocities (|offset| ≤ max_time_offset_s,
    see :func:`.align.estimate_time_offset`); (2) interpolate the reference to the solution's times inside the
    reference span (``interpolation`` "linear" or "cubic", attitude by SLERP); (3) optionally estimate the
    boresight over the motion window and express the solution's attitude for the reference body; (4) error
    series and metrics over the motion window (the whole overlap when None; either end may be None for
    open); maxima inside ``windows``. Windows are in solution time.

    Note that an estimated boresight also absorbs any *constant* attitude error of the solution; score with
    ``estimate_boresight=False`` when both trajectories are known to share the body frame (simulation).
    ``include_reference_covariance`` adds the reference's own cov_nav (if any) to the solution's in the
    NEES and the sigmas (independent errors). ``unmeasured``: (start_s, end_s) spans without IMU samples (the
    gaps of ``run.imu_timing``); the motion there was not measured, so like an outage they are scored apart
    (``imu_gap_max``) and left out of ``rms``, ``max`` and ``norm_rms`` — but not out of the NEES: the σ must
    cover the errors inside a gap too.

    ``metrics`` layout (stable; keys e n h in m, ve vn vd in m/s, roll pitch heading in deg)::

        {"rms": {key: ..}, "max": {key: ..}, "outage_max": {key: ..} (only when windows are given),
         "imu_gap_max": {key: ..} (only when unmeasured spans are given),
         "norm_rms": {key: ..}, "nees": {"mean": .., "dof": 9, "fraction_in_95": ..},
         "boresight_deg": [roll, pitch, yaw], "time_offset_s": .., "samples": N, "window_s": [t0, t1]}

    ``max`` is the maximum |error|; ``norm_rms`` the RMS of error/σ; ``nees.fraction_in_95`` the fraction of
    samples whose NEES lies inside the two-sided 95 % χ²(9) bounds; ``window_s`` the first and last scored
    solution time. Values are NaN where undefined (no covariance; no sample inside the windows); all numbers are
    plain Python floats/ints.
    """
    offset = 0.0
    if estimate_time_offset:
        offset = align.estimate_time_offset(solution, reference, max_offset_s=max_time_offset_s,
                                            window=motion_window)
    t_query = solution.t_s - offset
    overlap = align.overlap_mask(t_query, reference.t_s)
    if overlap.sum() < 2:
        raise DataError(f"solution [{solution.t_s[0]:.3f}, {solution.t_s[-1]:.3f}] s and reference "
                        f"[{reference.t_s[0]:.3f}, {reference.t_s[-1]:.3f}] s overlap in fewer than 2 samples")
    sol = solution if overlap.all() else solution.select(overlap)
    ref = align.interpolate_trajectory(reference, t_query[overlap], method=interpolation)
    t = sol.t_s
    in_window = _window_mask(t, motion_window)
    if not in_window.any():
        raise DataError(f"no solution sample inside the reference span lies in the motion window {motion_window}")

    R_ref_sol = (align.estimate_boresight(ref.R_nb[in_window], sol.R_nb[in_window]) if estimate_boresight
                 else np.eye(3))
    R_sol = sol.R_nb @ R_ref_sol.T
    values = error_values(sol.pos_n, sol.vel_n, R_sol, ref.pos_n, ref.vel_n, ref.R_nb)

    cov = sol.cov_nav
    if cov is not None and include_reference_covariance and ref.cov_nav is not None:
        cov = cov + ref.cov_nav
    sigma = None if cov is None else error_sigma(cov, R_sol)
    nees_values = None
    if cov is not None:
        delta = nav_error_state(sol.pos_n, sol.vel_n, R_sol, ref.pos_n, ref.vel_n, ref.R_nb)
        nees_values = nees(delta, cov)
    errors = ErrorSeries(t, values, sigma)

    in_gap = np.zeros(len(t), bool)
    for t0, t1 in unmeasured:
        in_gap |= (t > t0) & (t < t1)
    scored = in_window & ~in_gap
    w = values[scored]
    metrics: dict = {"rms": by_key(rms(w)), "max": by_key(max_abs(w))}
    if windows:
        inside = np.zeros(len(t), bool)
        for win in windows:
            inside |= win.contains(t)
        metrics["outage_max"] = by_key(max_abs(values[inside]))
    if unmeasured:
        metrics["imu_gap_max"] = by_key(max_abs(values[in_window & in_gap]))
    metrics["norm_rms"] = (by_key(norm_rms(w, sigma[scored])) if sigma is not None
                           else {k: float("nan") for k in ERROR_KEYS})
    metrics["nees"] = nees_summary(None if nees_values is None else nees_values[in_window], NAV_DOF)
    metrics["boresight_deg"] = [json_float(a) for a in np.degrees(euler_from_R(R_ref_sol))]
    metrics["time_offset_s"] = json_float(offset)
    metrics["samples"] = int(in_window.sum())
    tw = t[in_window]
    metrics["window_s"] = [json_float(tw[0]), json_float(tw[-1])]
    in_window.setflags(write=False)
    return Evaluation(errors, in_window, metrics, R_ref_sol, offset, nees_values)


def evaluate_solutions(run: Run, solutions: Mapping[str, Trajectory], **options) -> dict[str, Evaluation]:
    """:func:`evaluate` of each named solution against ``run.reference`` over the run's motion window, with
    maxima inside the run's outage windows and apart inside its IMU gaps; ``options`` are evaluate's
    (estimate_boresight, interpolation, ...).
    {} when the run has no reference. The pipeline computes these once: metrics.json holds their ``metrics``
    and the report plots their error series."""
    if run.reference is None:
        return {}
    gaps = () if run.imu_timing is None else tuple((g.start_s, g.end_s) for g in run.imu_timing.gaps)
    return {name: evaluate(traj, run.reference, motion_window=(run.motion_start_s, run.motion_end_s),
                           windows=run.outages, unmeasured=gaps, **options)
            for name, traj in solutions.items()}


def evaluation_options(metrics_entry: Mapping | None) -> dict:
    """Options for :func:`evaluate` that reproduce the alignment a metrics.json entry reports: a boresight is
    estimated when the entry has a non-zero one, a time offset when it has one (for callers that have the
    metrics but not the evaluations: the recording, the report)."""
    m = metrics_entry if isinstance(metrics_entry, Mapping) else {}
    bore = np.asarray([np.nan if v is None else v for v in m.get("boresight_deg") or [0.0]], float)
    offset = m.get("time_offset_s")
    offset = 0.0 if offset is None or not np.isfinite(offset) else float(offset)
    opts = {"estimate_boresight": bool(np.any(np.nan_to_num(bore) != 0.0)), "estimate_time_offset": offset != 0.0}
    if offset != 0.0:
        opts["max_time_offset_s"] = max(0.2, 1.5 * abs(offset))
    return opts
