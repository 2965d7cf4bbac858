"""Noise models, robust kernels and the linear (exact) factors of the graph."""
from __future__ import annotations

import gtsam
import numpy as np

from .settings import GraphSettings

# Keys: keyframe states, GNSS lever arm / antenna / antenna velocity (per fix), magnetometer disturbance (per
# grid cell), the turn-on bias constant and the calibration constants (one per run).
X = gtsam.symbol_shorthand.X
V = gtsam.symbol_shorthand.V
B = gtsam.symbol_shorthand.B


def L(i: int) -> int:
    return gtsam.symbol("l", int(i))


def Z(i: int) -> int:
    return gtsam.symbol("z", int(i))


def D(j: int) -> int:
    return gtsam.symbol("d", int(j))


def U(i: int) -> int:
    """The antenna velocity of GNSS fix i (with the time offset estimated)."""
    return gtsam.symbol("u", int(i))


def ANT(e: int) -> int:
    """The antenna position at raw GNSS epoch e (tight coupling, :mod:`.raw`)."""
    return gtsam.symbol("a", int(e))


def ARM(e: int) -> int:
    """The lever arm of raw GNSS epoch e (held at the arm, or carrying the IMU–GNSS time offset)."""
    return gtsam.symbol("r", int(e))


def CLK(e: int) -> int:
    """The receiver clock (bias m, drift m/s) at raw GNSS epoch e."""
    return gtsam.symbol("k", int(e))


# The raw GNSS constants of the run: the inter-system biases, then the frame offset of the fixes (n, m) when
# estimated, one vector (so that a pseudorange factor has three keys: antenna, clock, these).
RAW_CAL = gtsam.symbol("g", 0)
TURN_ON = gtsam.symbol("c", 0)
# The run's calibration constants (models.timing, models.magnetometer): the IMU–GNSS time offset (Vector1, s),
# and the magnetometer's: the local field's difference from WMM (µT, n frame) and the magnetometer–IMU time
# offset (s), stacked in one vector (so that a magnetometer block's factor has at most three keys, the most a
# JacobianFactor takes).
OFFSET_GNSS = gtsam.symbol("o", 0)
MAG_CAL = gtsam.symbol("f", 0)


def diagonal(sigmas) -> gtsam.noiseModel.Diagonal:
    return gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sigmas, float))


def gaussian(cov: np.ndarray) -> gtsam.noiseModel.Base:
    cov = 0.5 * (np.asarray(cov, float) + np.asarray(cov, float).T)
    return gtsam.noiseModel.Gaussian.Covariance(cov)


def mestimator(s: GraphSettings):
    """The GTSAM m-estimator of the settings' robust kernel, or None. GTSAM applies it to the norm of the whole
    whitened residual vector, so the threshold is a Mahalanobis distance."""
    if s.robust_kernel == "huber":
        return gtsam.noiseModel.mEstimator.Huber.Create(s.robust_threshold_sigma)
    if s.robust_kernel == "cauchy":
        return gtsam.noiseModel.mEstimator.Cauchy.Create(s.robust_threshold_sigma)
    return None


def robust(base: gtsam.noiseModel.Base, s: GraphSettings) -> gtsam.noiseModel.Base:
    m = mestimator(s)
    return base if m is None else gtsam.noiseModel.Robust.Create(m, base)


def robust_weight(distance: np.ndarray, s: GraphSettings) -> np.ndarray:
    """IRLS weight ρ'(d)/d of the kernel at Mahalanobis distances ``distance`` (1 for 'none')."""
    d = np.abs(np.asarray(distance, float))
    k = s.robust_threshold_sigma
    if s.robust_kernel == "huber":
        return np.where(d <= k, 1.0, k / np.maximum(d, 1e-300))
    if s.robust_kernel == "cauchy":
        return 1.0 / (1.0 + (d / k) ** 2)
    return np.ones_like(d)


def linear_factor(blocks: list[tuple[int, np.ndarray]], rhs: np.ndarray, sigmas: np.ndarray,
                  linpoint: gtsam.Values) -> gtsam.LinearContainerFactor:
    """A linear factor ‖Σ A_i δx_i − rhs‖² in the tangent spaces at ``linpoint`` as a nonlinear factor.

    Exact for vector-space variables (points, vectors, biases) with any linearization point, because their
    local coordinates are plain differences; for poses it is the first-order model around ``linpoint``.
    """
    if len(blocks) > 3:           # the wrapper's JacobianFactor takes at most three keys
        return _linear_factor_many(blocks, rhs, sigmas, linpoint)
    model = diagonal(sigmas)
    args = []
    for key, A in blocks:
        args += [key, np.asarray(A, float)]
    jf = gtsam.JacobianFactor(*args, np.asarray(rhs, float), model)
    return gtsam.LinearContainerFactor(jf, linpoint)


def _linear_factor_many(blocks, rhs, sigmas, linpoint: gtsam.Values) -> gtsam.LinearContainerFactor:
    """:func:`linear_factor` on more than three variables (the carrier's time difference: two epochs' antenna and
    clock): its information AᵀA, Aᵀb, bᵀb (whitened) summed from pairwise HessianFactors into one
    (``HessianFactor(graph)`` adds them up), then back to the equivalent JacobianFactor — native factors all the
    way, where a Python CustomFactor cost 2× the solve (one callback per factor and linearization)."""
    w = 1.0 / np.asarray(sigmas, float)
    A = [np.asarray(a, float) * w[:, None] for _, a in blocks]
    b = np.asarray(rhs, float) * w
    keys = [int(k) for k, _ in blocks]
    g = gtsam.GaussianFactorGraph()
    n = len(blocks)
    zero = [(np.zeros((a.shape[1], a.shape[1])), np.zeros(a.shape[1])) for a in A]
    full = [(a.T @ a, a.T @ b) for a in A]
    for i in range(n):
        for j in range(i + 1, n):
            # each block's own information once: block i in its pair with i + 1, the last in its pair with n − 2
            Gii, gi = full[i] if j == i + 1 else zero[i]
            Gjj, gj = full[j] if (i, j) == (n - 2, n - 1) else zero[j]
            g.add(gtsam.HessianFactor(keys[i], keys[j], Gii, A[i].T @ A[j], gi, Gjj, gj,
                                      float(b @ b) if (i, j) == (0, 1) else 0.0))
    return gtsam.LinearContainerFactor(gtsam.JacobianFactor(gtsam.HessianFactor(g)), linpoint)


__all__ = ["X", "V", "B", "L", "Z", "D", "U", "ANT", "ARM", "CLK", "RAW_CAL", "TURN_ON", "OFFSET_GNSS", "MAG_CAL", "diagonal", "gaussian", "mestimator", "robust", "robust_weight",
           "linear_factor"]
