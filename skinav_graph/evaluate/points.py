"""Position-only scoring against sparse reference points, e.g. RTK-fixed GNSS epochs withheld inside
simulated outages (the real-data protocol: no attitude truth, cm-level antenna positions)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..data.samples import OutageWindow, Run, Trajectory
from ..core.errors import DataError
from ..nav.rotations import skew
from . import align
from .metrics import by_key, json_float, max_abs, nees, nees_summary, norm_rms, rms

POINT_KEYS = ("e", "n", "h", "horizontal", "3d")
POINT_NORM_KEYS = ("e", "n", "h")


@dataclass(frozen=True, eq=False)
class PointEvaluation:
    """Result of :func:`evaluate_points`: per scored point the error solution − reference in E, N, h (m),
    its 1-sigma and NEES (dof 3) from the solution's position/attitude covariance (None without one)."""

    t_s: np.ndarray
    errors_enh: np.ndarray            # (M, 3)
    sigma_enh: np.ndarray | None      # (M, 3)
    nees: np.ndarray | None           # (M,)
    metrics: dict

    @property
    def horizontal_m(self) -> np.ndarray:
        return np.hypot(self.errors_enh[:, 0], self.errors_enh[:, 1])

    @property
    def position_3d_m(self) -> np.ndarray:
        return np.linalg.norm(self.errors_enh, axis=1)


def _stats(e: np.ndarray) -> np.ndarray:
    """(M, 5) columns e, n, h, horizontal, 3d."""
    return np.column_stack([e, np.hypot(e[:, 0], e[:, 1]), np.linalg.norm(e, axis=1)])


def evaluate_points(solution: Trajectory, ref_t_s, ref_pos_n, *, lever_arm_b_m=None,
                    windows: tuple[OutageWindow, ...] = (), time_offset_s: float = 0.0,
                    interpolation: str = "cubic") -> PointEvaluation:
    """Score the solution's positions at sparse reference points (n-frame NED ``ref_pos_n``, (M, 3), at
    strictly increasing reference times ``ref_t_s``).

    The solution is interpolated at ``ref_t_s + time_offset_s`` (the offset is solution clock minus
    reference clock). With ``lever_arm_b_m`` the reference is the antenna: the solution's point is
    pos_n + R_nb·lever_arm. Points outside the solution's span are dropped and counted.

    ``metrics``: {"rms": {e, n, h, horizontal, 3d}, "max": {..}, "outage_max": {..} (only with windows: the
    points inside them), "norm_rms": {e, n, h}, "nees": {"mean", "dof": 3, "fraction_in_95"},
    "samples": M, "dropped": k, "window_s": [t0, t1]}; metres; NaN where undefined.
    """
    t = np.asarray(ref_t_s, float)
    p_ref = np.asarray(ref_pos_n, float)
    if t.ndim != 1 or p_ref.shape != (len(t), 3):
        raise DataError(f"reference points: expected times (M,) and positions (M, 3), got {t.shape} and {p_ref.shape}")
    if not (np.isfinite(t).all() and np.isfinite(p_ref).all()):
        raise DataError("reference points: non-finite time or position")
    if (np.diff(t) <= 0).any():
        raise DataError("reference points: times must increase strictly")
    arm = None if lever_arm_b_m is None else np.asarray(lever_arm_b_m, float)
    if arm is not None and arm.shape != (3,):
        raise DataError(f"lever_arm_b_m: expected shape (3,), got {arm.shape}")
    t_sol = t + time_offset_s
    keep = align.overlap_mask(t_sol, solution.t_s)
    if not keep.any():
        raise DataError(f"no reference point lies inside the solution span "
                        f"[{solution.t_s[0]:.3f}, {solution.t_s[-1]:.3f}] s")
    sol = align.interpolate_trajectory(solution, t_sol[keep], method=interpolation)
    p_sol = sol.pos_n.copy()
    P = None
    if sol.cov_nav is not None:
        A = np.zeros((len(sol), 3, 9))
        A[:, :, 0:3] = np.eye(3)
        P = sol.cov_nav
    if arm is not None:
        arm_n = sol.R_nb @ arm
        p_sol += arm_n
        if P is not None:
            # p_ant,true = p_est + δp + Exp(φ) R l ≈ p_ant,est + δp − (R l)× φ
            A[:, :, 6:9] = -skew(arm_n)
    d = p_sol - p_ref[keep]                                # NED, solution − reference
    enh = np.column_stack([d[:, 1], d[:, 0], -d[:, 2]])
    sigma = nees_values = None
    if P is not None:
        P_ant = A @ P @ np.swapaxes(A, 1, 2)
        var = np.diagonal(P_ant, axis1=1, axis2=2)
        sigma = np.sqrt(np.maximum(var[:, [1, 0, 2]], 0.0))
        nees_values = nees(-d, P_ant)
    tk = t[keep]
    s = _stats(enh)
    metrics: dict = {"rms": by_key(rms(s), POINT_KEYS), "max": by_key(max_abs(s), POINT_KEYS)}
    if windows:
        inside = np.zeros(len(tk), bool)
        for w in windows:
            inside |= w.contains(tk)
        metrics["outage_max"] = by_key(max_abs(s[inside]), POINT_KEYS)
    metrics["norm_rms"] = (by_key(norm_rms(enh, sigma), POINT_NORM_KEYS) if sigma is not None
                           else {k: float("nan") for k in POINT_NORM_KEYS})
    metrics["nees"] = nees_summary(nees_values, 3)
    metrics["samples"] = int(keep.sum())
    metrics["dropped"] = int((~keep).sum())
    metrics["window_s"] = [json_float(tk[0]), json_float(tk[-1])]
    return PointEvaluation(tk, enh, sigma, nees_values, metrics)


@dataclass(frozen=True, eq=False)
class PointReference:
    """The points a run's positions are scored on when it has no reference trajectory: ``label`` says which
    (metrics.json ``reference``, the report), ``t_s`` and ``pos_n`` (antenna positions, n frame) the points."""

    label: str
    t_s: np.ndarray
    pos_n: np.ndarray
    withheld: bool            # the run's own GNSS fixes withheld by its outage windows (else a reference file)


def point_reference(run: Run, max_quality: int) -> PointReference | None:
    """The run's position-only reference (``run.reference_points``, every row), else its GNSS fixes withheld by
    outage windows of quality <= ``max_quality`` (the real-data protocol); None when there is neither."""
    if run.reference_points is not None:      # scored over the motion part, as a reference trajectory is
        r = run.reference_points
        lo = -np.inf if run.motion_start_s is None else run.motion_start_s
        hi = np.inf if run.motion_end_s is None else run.motion_end_s
        r = r.select((r.t_s >= lo) & (r.t_s <= hi))
        return PointReference("reference positions", r.t_s, r.pos_n(run.frame), False) if len(r) else None
    if run.gnss_withheld is None:
        return None
    good = run.gnss_withheld.quality <= max_quality
    if not good.any():
        return None
    ref = run.gnss_withheld.select(good)
    return PointReference(f"withheld GNSS fixes of quality <= {max_quality}", ref.t_s, ref.pos_n(run.frame), True)
