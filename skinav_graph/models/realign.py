"""Attitude in motion from GNSS velocity changes: Wahba's problem on a few seconds of data (core, no I/O).

Over an interval the velocity changes by what the specific force does in the navigation frame plus gravity,
v(t₂) − v(t₁) − g (t₂ − t₁) = R(t₀) ∫ ΔR(t₀→t) f_b dt, with ΔR the gyro rotation since t₀. The GNSS velocities
give the left side in the local-level frame, the IMU the integral in the body frame at t₀; two or more
intervals whose increments are not parallel fix R(t₀) — a weighted Wahba problem, solved in closed form
(Kabsch, SVD). On a ski run the increments of consecutive seconds differ by the turns' centripetal
acceleration (~1 g, alternating), so a few seconds give the attitude to a degree or two whatever it was
before. The EKF uses it where its linearisation cannot follow: after a long IMU gap the attitude may be off by
tens of degrees, which a filter's first-order update does not undo (the factor graph re-linearises instead).

The magnetic field, where there is one, is one more vector pair (the samples turned into the body frame at t₀
and averaged, against the reference field): on a straight the velocity increments are all parallel and leave the
turn about them open, which the field closes.

What is neglected: Coriolis and transport rate over the window (2 ω_ie × v ≈ 2.5 mm/s² at 17 m/s), the gyro
bias error over the window (its estimate is applied), the correlation of consecutive increments that share a
fix. The GNSS velocities are the antenna's; the lever-arm term R (ω × arm) is removed with the attitude of the
previous iteration (iterated until the attitude settles). The covariance is the Wahba information Σ w_k (|u_k|² I − u_k u_kᵀ)
inverted, doubled because the same velocities are used again by the filter's own updates.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..nav.rotations import R_from_quat_wxyz, exp_so3, log_so3, quat_wxyz_from_R

MIN_INTERVALS = 2
MAX_ITERATIONS = 20      # of the lever-arm correction
CONVERGED_RAD = 1e-6     # ... until the attitude moves by less than this
MAX_SIGMA_DEG = 10.0     # axes measured worse than this are left to the filter (a straight: increments parallel)


@dataclass(frozen=True)
class Realignment:
    """R_lb at the start time, its (3, 3) covariance (φ, R_true = Exp(φ) R), and how many intervals it used."""

    R_lb: np.ndarray
    cov_phi: np.ndarray
    intervals: int


def body_increments(t_s: np.ndarray, f_b: np.ndarray, w_b: np.ndarray, j0: int, t_query: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """(Q, 3) ∫ ΔR f dt from t_s[j0] to each of the increasing times ``t_query`` (> t_s[j0]) in the body frame
    at t_s[j0], and (Q, 3, 3) ΔR there; sample j holds its rates over (t[j-1], t[j]] (piecewise exact up to the
    sculling term of one sample)."""
    R = np.eye(3)
    U = np.zeros(3)
    out_u, out_R = [], []
    q = 0
    j = j0 + 1
    t_prev = float(t_s[j0])
    while q < len(t_query) and j < len(t_s):
        t_end = min(float(t_s[j]), float(t_query[q]))
        h = t_end - t_prev
        if h > 0:
            dR = exp_so3(w_b[j] * h)
            U = U + R @ (exp_so3(0.5 * w_b[j] * h) @ f_b[j]) * h      # midpoint rotation over the piece
            R = R @ dR
        t_prev = t_end
        if t_end >= float(t_query[q]) - 1e-12:
            out_u.append(U.copy())
            out_R.append(R.copy())
            q += 1
        else:
            j += 1
    return np.array(out_u).reshape(-1, 3), np.array(out_R).reshape(-1, 3, 3)


def _kabsch(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> np.ndarray:
    """R minimising Σ w_k |a_k − R b_k|² (a proper rotation)."""
    B = (a * w[:, None]).T @ b
    U, _, Vt = np.linalg.svd(B)
    d = np.sign(np.linalg.det(U @ Vt))
    return U @ np.diag([1.0, 1.0, d]) @ Vt


def realign(t_s: np.ndarray, f_b: np.ndarray, w_b: np.ndarray, j0: int, t_fix: np.ndarray, vel_l: np.ndarray,
            sigma_vel: np.ndarray, gravity_l: np.ndarray, lever_arm_b: np.ndarray, R_guess: np.ndarray,
            field: tuple | None = None) -> Realignment | None:
    """R_lb at t_s[j0] from the antenna velocities ``vel_l`` (K, 3; local-level frame) with 1-sigma
    ``sigma_vel`` (K, 3) at the fix times ``t_fix`` (K,, all after t_s[j0]), the bias-corrected body-frame
    samples ``f_b``, ``w_b`` and the lever arm; ``R_guess``, the attitude before, for the first lever-arm
    correction and to keep the turn about increments that are all parallel (a straight: only the tilt towards
    them is measured — the covariance says so with a huge σ about that axis, which a user of the result drops).
    None with fewer than ``MIN_INTERVALS`` intervals or with two axes worse than ``MAX_SIGMA_DEG``.

    ``field`` = (t_mag (M,), m_b (M, 3), h_l (3,), variance) adds the magnetic field as one more vector pair: the
    samples (calibrated, disturbance removed) turned into the body frame at t_s[j0] with the gyro and averaged,
    against the reference field, with the per-axis variance of that mean — on a straight it gives the turn
    about the increments that they cannot."""
    t_fix = np.asarray(t_fix, float)
    if len(t_fix) < MIN_INTERVALS + 1:
        return None
    U, dR = body_increments(t_s, f_b, w_b, j0, t_fix)
    if len(U) < MIN_INTERVALS + 1:
        return None
    K = len(U)
    j_fix = np.clip(np.searchsorted(t_s, t_fix[:K], side="left"), 0, len(t_s) - 1)
    arm_rate = np.cross(w_b[j_fix], lever_arm_b)                       # ω × arm in the body frame at each fix
    dt = np.diff(t_fix[:K])
    b = np.diff(U, axis=0)
    var = np.sum(sigma_vel[:K] ** 2, axis=1) / 3.0
    w = 1.0 / (var[1:] + var[:-1])
    if field is not None:
        t_mag, m_b, h_l, var_m = field
        inside = (t_mag > t_s[j0]) & (t_mag <= t_fix[K - 1])
        if inside.sum() >= 3:
            _, dRm = body_increments(t_s, f_b, w_b, j0, t_mag[inside])
            m0 = np.einsum("kij,kj->i", dRm, m_b[inside][:len(dRm)]) / len(dRm)
            b = np.vstack([b, m0])
            w = np.append(w, 1.0 / var_m)
    R = R_guess = np.asarray(R_guess, float)
    # the lever-arm term needs the attitude: iterate to convergence. Two passes were not enough after a long gap
    # in a slalom (R_guess tens of degrees off, ω × arm ~3 m/s in the turns): 3.6° off without any sensor error
    for _ in range(MAX_ITERATIONS):
        v_imu = vel_l[:K] - np.einsum("ij,kjl,kl->ki", R, dR, arm_rate)
        a = np.diff(v_imu, axis=0) - gravity_l[None, :] * dt[:, None]
        if len(b) > K - 1:
            a = np.vstack([a, h_l])
        R_prev, R = R, _kabsch(a, b, w)
        if np.linalg.norm(log_so3(R @ R_prev.T)) < CONVERGED_RAD:
            break
    u = b @ R.T
    info = sum(wk * (uk @ uk * np.eye(3) - np.outer(uk, uk)) for wk, uk in zip(w, u))
    lam, V = np.linalg.eigh(info)
    lam = np.maximum(lam, 1e-12 * lam[-1])              # an unobserved axis: a huge but finite σ
    cov = 2.0 * (V / lam) @ V.T
    poor = np.sqrt(2.0 / lam) > np.radians(MAX_SIGMA_DEG)
    if poor.sum() >= 2:
        return None                                      # one direction only: not an attitude
    if poor.any():
        # a straight: the turn about the increments (the poor axis n) is noise. Keep R_guess's: R = T R with T
        # the twist about n of R_guess Rᵀ (T n = n keeps R b = a), so R_guess Rᵀ is a swing perpendicular to n
        R = _twist(R_guess @ R.T, V[:, int(np.flatnonzero(poor)[0])]) @ R
    return Realignment(R_lb=R, cov_phi=cov, intervals=K - 1)


def _twist(D: np.ndarray, n: np.ndarray) -> np.ndarray:
    """The rotation about the unit vector n in D's swing-twist decomposition D = swing · twist."""
    q = quat_wxyz_from_R(D[None])[0]
    t = np.concatenate([[q[0]], (q[1:] @ n) * n])
    nt = np.linalg.norm(t)
    return np.eye(3) if nt < 1e-12 else R_from_quat_wxyz((t / nt)[None])[0]


__all__ = ["Realignment", "realign", "body_increments", "MAX_SIGMA_DEG"]
