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
    model = diagonal(sigmas)
    if len(blocks) > 3:           # the wrapper's JacobianFactor takes at most three keys
        return _linear_custom_factor(blocks, rhs, model, linpoint)
    args = []
    for key, A in blocks:
        args += [key, np.asarray(A, float)]
    jf = gtsam.JacobianFactor(*args, np.asarray(rhs, float), model)
    return gtsam.LinearContainerFactor(jf, linpoint)


def _accessor(values: gtsam.Values, key: int):
    """The typed read of ``key`` (a Point3 or a Vector: what the linear factors' variables are)."""
    try:
        values.atPoint3(key)
        return lambda v: v.atPoint3(key)
    except RuntimeError:
        return lambda v: v.atVector(key)


def _linear_custom_factor(blocks, rhs, model, linpoint: gtsam.Values) -> gtsam.CustomFactor:
    """:func:`linear_factor` on more than three vector-space variables, as a CustomFactor: error Σ A_i (x_i −
    x_i⁰) − rhs, Jacobians A_i (the carrier differences, one per raw epoch: ~20 µs a linearization)."""
    keys = [int(k) for k, _ in blocks]
    A = [np.asarray(a, float) for _, a in blocks]
    get = [_accessor(linpoint, k) for k in keys]
    x0 = [np.asarray(g(linpoint), float) for g in get]
    b = np.asarray(rhs, float)

    def error(_factor, values, jacobians):
        e = -b.copy()
        for Ai, gi, x0i in zip(A, get, x0):
            e += Ai @ (np.asarray(gi(values), float) - x0i)
        if jacobians is not None:
            for q, Ai in enumerate(A):
                jacobians[q] = Ai
        return e

    return gtsam.CustomFactor(model, gtsam.KeyVector(keys), error)


__all__ = ["X", "V", "B", "L", "Z", "D", "U", "ANT", "ARM", "CLK", "RAW_CAL", "TURN_ON", "OFFSET_GNSS", "MAG_CAL", "diagonal", "gaussian", "mestimator", "robust", "robust_weight",
           "linear_factor"]
