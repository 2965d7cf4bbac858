"""Bringing a solution and a reference onto common times and a common body frame.

Time offset convention: ``time_offset_s`` is the solution's clock minus the reference's clock, so the
solution sample stamped ``t`` is compared with the reference at ``t - time_offset_s``.

Boresight convention: ``R_ref_sol`` maps solution-body vectors to reference-body vectors,
R_nb_sol = R_nb_ref @ R_ref_sol; the solution attitude expressed for the reference body is
R_nb_sol @ R_ref_solᵀ (a right factor, so φ_n covariances are unchanged by it).
"""
from __future__ import annotations

import numpy as np

from ..data.samples import Trajectory
from ..core.errors import DataError
from ..nav.rotations import exp_so3, log_so3, slerp_attitude

INTERPOLATION_METHODS = ("linear", "cubic")
_TIME_TOL_S = 1e-9


def _interp_linear(t_src: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """np.interp along axis 0 for (N, ...) arrays."""
    flat = values.reshape(len(t_src), -1)
    out = np.empty((len(t), flat.shape[1]))
    for j in range(flat.shape[1]):
        out[:, j] = np.interp(t, t_src, flat[:, j])
    return out.reshape((len(t),) + values.shape[1:])


def interpolate_trajectory(traj: Trajectory, t_s: np.ndarray, *, method: str = "cubic") -> Trajectory:
    """``traj`` at times ``t_s`` (increasing, inside the trajectory's span).

    ``method="linear"``: positions and velocities linearly. ``"cubic"``: positions by a cubic Hermite spline
    whose derivative is the trajectory's own velocity (exact for cubic motion, local, no ringing) and
    velocities by a cubic spline. Attitude always by SLERP. Covariances, biases and their sigmas linearly
    (a convex combination of covariance matrices stays positive semi-definite).
    """
    if method not in INTERPOLATION_METHODS:
        raise DataError(f"interpolation method must be one of {INTERPOLATION_METHODS}, got {method!r}")
    t = np.asarray(t_s, float)
    if t.ndim != 1 or t.size == 0:
        raise DataError(f"interpolation times: expected a non-empty (N,) array, got shape {t.shape}")
    if len(traj) < 2:
        raise DataError("cannot interpolate a trajectory with fewer than 2 samples")
    t0, t1 = traj.t_s[0], traj.t_s[-1]
    if t[0] < t0 - _TIME_TOL_S or t[-1] > t1 + _TIME_TOL_S:
        raise DataError(f"interpolation times [{t[0]:.6f}, {t[-1]:.6f}] s leave the trajectory span "
                        f"[{t0:.6f}, {t1:.6f}] s")
    src = traj.t_s
    if len(t) == len(src) and np.allclose(t, src, rtol=0.0, atol=_TIME_TOL_S):
        return traj                                    # same sampling: exact, and the common case
    t = np.clip(t, t0, t1)
    if method == "linear":
        pos = _interp_linear(src, traj.pos_n, t)
        vel = _interp_linear(src, traj.vel_n, t)
    else:
        from scipy.interpolate import CubicHermiteSpline, CubicSpline    # only here: a 0.5 s import
        pos = CubicHermiteSpline(src, traj.pos_n, traj.vel_n, axis=0)(t)
        vel = CubicSpline(src, traj.vel_n, axis=0)(t) if len(src) > 2 else _interp_linear(src, traj.vel_n, t)
    opt = lambda a: None if a is None else _interp_linear(src, a, t)
    return Trajectory(t, pos, vel, slerp_attitude(src, traj.quat_nb_wxyz, t), opt(traj.cov_nav),
                      opt(traj.accel_bias_b), opt(traj.gyro_bias_b), opt(traj.sigma_bias))


def overlap_mask(t_s: np.ndarray, span_t_s: np.ndarray) -> np.ndarray:
    """(N,) bool: times inside [span_t_s[0], span_t_s[-1]]."""
    t = np.asarray(t_s, float)
    return (t >= span_t_s[0] - _TIME_TOL_S) & (t <= span_t_s[-1] + _TIME_TOL_S)


def estimate_time_offset(solution: Trajectory, reference: Trajectory, *, max_offset_s: float = 0.2,
                         window: tuple[float | None, float | None] | None = None, grid_points: int = 81) -> float:
    """Constant clock offset (solution minus reference, s) minimizing the mean squared n-frame velocity
    difference |v_sol(t) − v_ref(t − d)|² over the solution samples in ``window``, for |d| ≤ max_offset_s.

    Velocities do not depend on the boresight or the lever arm, and vary quickly in skiing, which makes
    the minimum sharp. The same solution samples (those whose shifted times stay inside the reference for
    every d) enter every cost, so costs are comparable. A grid search finds the basin, a bounded Brent
    search (parabolic steps) refines it. The reference velocity is a cubic spline, so the cost is smooth.
    """
    if not (np.isfinite(max_offset_s) and max_offset_s > 0):
        raise DataError(f"max_time_offset_s must be positive, got {max_offset_s}")
    t = solution.t_s
    use = (t - max_offset_s >= reference.t_s[0]) & (t + max_offset_s <= reference.t_s[-1])
    if window is not None:
        use &= (window[0] is None or t >= window[0]) & (window[1] is None or t <= window[1])
    if use.sum() < 10:
        raise DataError(f"time-offset search: only {int(use.sum())} solution samples lie inside the reference "
                        f"span (shrunk by ±{max_offset_s} s) and the motion window; need at least 10")
    from scipy.interpolate import CubicSpline        # only here: a 0.5 s import
    from scipy.optimize import minimize_scalar
    ts, vs = t[use], solution.vel_n[use]
    spline = CubicSpline(reference.t_s, reference.vel_n, axis=0)

    def cost(d: float) -> float:
        return float(np.mean(np.sum((vs - spline(ts - d)) ** 2, axis=1)))

    grid = np.linspace(-max_offset_s, max_offset_s, grid_points)
    costs = np.array([cost(d) for d in grid])
    k = int(np.argmin(costs))
    step = grid[1] - grid[0]
    lo, hi = max(grid[k] - step, -max_offset_s), min(grid[k] + step, max_offset_s)
    res = minimize_scalar(cost, bounds=(lo, hi), method="bounded", options={"xatol": 1e-7})
    return float(res.x) if res.fun <= costs[k] else float(grid[k])


def estimate_boresight(R_nb_ref: np.ndarray, R_nb_sol: np.ndarray, *, iterations: int = 10) -> np.ndarray:
    """The constant rotation R_ref_sol (solution body -> reference body) best aligning the two attitudes.

    The paper (Eq. 5) estimates the boresight as a random constant in its EKF; for scoring a closed form is
    enough: the chordal L2 mean of R_nb_refᵀ R_nb_sol (projection of the summed matrices onto SO(3) by SVD),
    refined to the geodesic L2 (Karcher) mean by Gauss–Newton steps on the manifold.
    """
    Ra, Rb = np.asarray(R_nb_ref, float), np.asarray(R_nb_sol, float)
    if Ra.shape != Rb.shape or Ra.ndim != 3 or Ra.shape[1:] != (3, 3) or len(Ra) == 0:
        raise DataError(f"boresight: expected two (N, 3, 3) attitude stacks, got {Ra.shape} and {Rb.shape}")
    D = np.swapaxes(Ra, 1, 2) @ Rb
    U, _, Vt = np.linalg.svd(D.sum(axis=0))
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    for _ in range(iterations):
        delta = log_so3(R.T @ D).mean(axis=0)
        R = R @ exp_so3(delta)
        if np.linalg.norm(delta) < 1e-14:
            break
    return R
