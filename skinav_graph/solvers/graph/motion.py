"""Body-frame motion increments inside keyframe intervals, batched over all intervals at once.

For every IMU piece (see :mod:`skinav_graph.solvers.graph.keyframes`) the rotation, velocity and position
increments from the start of its keyframe interval to the end of the piece, in the body frame of the
interval start, with the interval's bias removed. Constant specific force and rate over a piece are
integrated exactly: ΔR ← ΔR Exp(θ), Δv ← Δv + ΔR J(θ) f dt, Δp ← Δp + Δv dt + ΔR N(θ) f dt² with
θ = ω dt, J(θ) = ∫₀¹ Exp(sθ) ds and N(θ) = ∫₀¹ (1 − s) Exp(sθ) ds — the same increments GTSAM's Galilean
preintegration composes. Python loops run over the position inside an interval (tens of steps), numpy over
the intervals, so a one-hour run takes a fraction of a second.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...nav.rotations import exp_so3, skew
from .keyframes import Keyframes


def _coefficients(theta: np.ndarray):
    """(K, J, N) matrices: skew(θ), J(θ) = ∫₀¹Exp(sθ)ds and N(θ) = ∫₀¹(1−s)Exp(sθ)ds, batched (M, 3)."""
    a2 = np.einsum("ij,ij->i", theta, theta)
    a = np.sqrt(a2)
    small = a < 1e-3
    a_s = np.where(small, 1.0, a)
    a2_s = a_s * a_s
    # J = I + c1 K + c2 K², N = I/2 + c3 K + c4 K²
    c1 = np.where(small, 0.5 - a2 / 24.0, (1.0 - np.cos(a_s)) / a2_s)
    c2 = np.where(small, 1.0 / 6.0 - a2 / 120.0, (a_s - np.sin(a_s)) / (a2_s * a_s))
    c3 = np.where(small, 1.0 / 6.0 - a2 / 120.0, (a_s - np.sin(a_s)) / (a2_s * a_s))
    c4 = np.where(small, 1.0 / 24.0 - a2 / 720.0, (0.5 * a2_s - 1.0 + np.cos(a_s)) / (a2_s * a2_s))
    K = skew(theta)
    K2 = K @ K
    eye = np.eye(3)
    J = eye + c1[:, None, None] * K + c2[:, None, None] * K2
    N = 0.5 * eye + c3[:, None, None] * K + c4[:, None, None] * K2
    return K, J, N


@dataclass(frozen=True, eq=False)
class PieceMotion:
    """Increments at the end of the pieces ``offset : offset + len`` relative to the start of their keyframe
    interval (body frame of the interval start)."""

    dR: np.ndarray      # (P, 3, 3)
    dv_b: np.ndarray    # (P, 3)
    dp_b: np.ndarray    # (P, 3)
    tau_s: np.ndarray   # (P,) time from the interval start to the piece end
    f_b: np.ndarray     # (P, 3) bias-corrected specific force of the piece
    w_b: np.ndarray     # (P, 3) bias-corrected angular rate of the piece
    dR_start: np.ndarray  # (P, 3, 3) rotation at the start of the piece
    offset: int = 0     # index of the first piece


def interval_of_piece(kf: Keyframes) -> np.ndarray:
    """(P,) keyframe interval of every piece (interval i runs from keyframe i to i+1)."""
    return np.searchsorted(kf.piece_start, np.arange(len(kf.piece_dt)), side="right") - 1


def piece_motion(kf: Keyframes, specific_force_b: np.ndarray, angular_rate_b: np.ndarray,
                 accel_bias_b: np.ndarray, gyro_bias_b: np.ndarray, i0: int = 0, i1: int | None = None,
                 rotation_only: bool = False) -> PieceMotion:
    """Increments for the pieces of intervals i0 .. i1-1 (all by default); the biases are (K-1, 3), one per
    keyframe interval, or (3,). ``rotation_only`` skips the velocity and position increments (zeros)."""
    nint = len(kf) - 1
    i1 = nint if i1 is None else min(i1, nint)
    a, b = int(kf.piece_start[i0]), int(kf.piece_start[i1])
    P = b - a
    interval = np.searchsorted(kf.piece_start, np.arange(a, b), side="right") - 1
    ba = np.broadcast_to(np.asarray(accel_bias_b, float), (nint, 3))[interval]
    bg = np.broadcast_to(np.asarray(gyro_bias_b, float), (nint, 3))[interval]
    f = specific_force_b[kf.piece_sample[a:b]] - ba
    w = angular_rate_b[kf.piece_sample[a:b]] - bg
    dt = kf.piece_dt[a:b]
    dR = np.empty((P, 3, 3))
    dR_start = np.empty((P, 3, 3))
    dv = np.zeros((P, 3)) if rotation_only else np.empty((P, 3))
    dp = np.zeros((P, 3)) if rotation_only else np.empty((P, 3))
    tau = np.empty(P)
    first = kf.piece_start[i0:i1] - a
    count = kf.piece_start[i0 + 1:i1 + 1] - kf.piece_start[i0:i1]
    n = i1 - i0
    cur_R = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    cur_v = np.zeros((n, 3))
    cur_p = np.zeros((n, 3))
    cur_t = np.zeros(n)
    # the per-piece factors at once (one numpy call each instead of one per step of the loop)
    theta = w * dt[:, None]
    step_R = exp_so3(theta)
    if not rotation_only:
        _, J, N = _coefficients(theta)
    n_all = int(count.min()) if n else 0         # steps every interval of the range still takes
    for m in range(n_all):                       # the same steps as below, without gathering the running ones
        idx = first + m
        h = dt[idx]
        dR_start[idx] = cur_R
        if not rotation_only:
            cur_p += cur_v * h[:, None] + np.einsum("kij,kjl,kl->ki", cur_R, N[idx], f[idx]) * (h * h)[:, None]
            cur_v += np.einsum("kij,kjl,kl->ki", cur_R, J[idx], f[idx]) * h[:, None]
            dv[idx] = cur_v
            dp[idx] = cur_p
        cur_R = cur_R @ step_R[idx]
        cur_t += h
        dR[idx] = cur_R
        tau[idx] = cur_t
    for m in range(n_all, int(count.max()) if n else 0):
        act = np.flatnonzero(count > m)
        idx = first[act] + m
        h = dt[idx]
        R0 = cur_R[act]
        dR_start[idx] = R0
        if not rotation_only:
            cur_p[act] += cur_v[act] * h[:, None] + np.einsum("kij,kjl,kl->ki", R0, N[idx], f[idx]) * (h * h)[:, None]
            cur_v[act] += np.einsum("kij,kjl,kl->ki", R0, J[idx], f[idx]) * h[:, None]
            dv[idx] = cur_v[act]
            dp[idx] = cur_p[act]
        cur_R[act] = R0 @ step_R[idx]
        cur_t[act] += h
        dR[idx] = cur_R[act]
        tau[idx] = cur_t[act]
    return PieceMotion(dR=dR, dv_b=dv, dp_b=dp, tau_s=tau, f_b=f, w_b=w, dR_start=dR_start, offset=a)


__all__ = ["PieceMotion", "piece_motion", "interval_of_piece"]
