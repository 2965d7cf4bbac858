"""The error state of the navigation solution, and the nominal state it corrects.

Error state (all in the local-level NED frame l at the current position, which differs from the run's n frame by
at most a few 1e-4 rad over a ski course)::

    δp (3)  position error, NED metres:  lat_true = lat + δp_N/(R_M+h), lon_true = lon + δp_E/((R_N+h) cos lat),
            h_true = h - δp_D
    δv (3)  velocity error, v_true = v + δv
    φ  (3)  attitude error, R_true = Exp(φ) R_est (the cov_nav convention)
    then the states of the shared models: the IMU bias processes, the magnetometer disturbances, the GNSS
    correlated error, the local field's error and the time offsets (:class:`ErrorModel` names their indices).

The nominal navigation state is the strapdown's flat tuple (:func:`skinav_graph.models.strapdown.state_tuple`:
lat, lon, h, v_N, v_E, v_D, R_lb row-major); the nominal values of the other states live in a vector ``xb`` of
length n (navigation part 0). The measurement objects (:mod:`.measurements`) give their Jacobians in this error
state; the EKF (:mod:`skinav_graph.solvers.ekf`) propagates and corrects it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..nav.earth import radii_of_curvature_scalar as radii
from ..nav.rotations import log_so3


@dataclass(frozen=True, eq=False)
class ErrorModel:
    """State layout and noise of the error-state filter for one run (built from the shared models)."""

    n: int
    names: tuple[str, ...]
    ba: tuple[int, ...]            # first index of each 3-block whose sum is the accel bias error
    bg: tuple[int, ...]
    dm: int | None                 # slow magnetic disturbance block (d_m of Eq. 3)
    dmf: int | None                # fast magnetic disturbance block (anomalies passed through)
    eg: int | None                 # GNSS correlated error block
    inv_tau: np.ndarray            # (n,) 1/τ of each state (0: no decay)
    q_gm: np.ndarray               # (n,) driving-noise density² of each bias/GM state
    q_accel: np.ndarray            # (3,) accel white-noise density²
    q_gyro: np.ndarray             # (3,) gyro white-noise density²
    prior_sigma: np.ndarray        # (n,) model prior of the bias/d_m/e_g states (nav part unused)
    dh: int | None = None          # local field error block δh_n (3, full prior covariance ``dh_prior``)
    dtg: int | None = None         # IMU–GNSS time offset (scalar)
    dtm: int | None = None         # magnetometer–IMU time offset (scalar)
    dh_prior: np.ndarray | None = None
    clk: int | None = None         # receiver clock bias b (m); its drift d (m/s) is the next state (raw GNSS)
    isb: tuple[int, ...] = ()      # inter-system bias of each constellation after the clock's reference (m)
    off: int | None = None         # frame offset of the GNSS fixes from the pseudoranges' frame (3, NED m)
    sat_bias: int | None = None    # first of one slowly varying pseudorange error per satellite (m, raw_gnss.satellites)
    couplings: tuple[tuple[int, int], ...] = ()   # (i, j): state i integrates state j (ẋ_i = x_j + …)
    clk_prev: int | None = None    # the clock bias at the last raw epoch: a clone for the carrier's time difference

    def nominal(self, xb: np.ndarray, i: int | None, size: int = 1):
        """The nominal value of an optional state (0 or zeros when the model has none)."""
        if i is None:
            return 0.0 if size == 1 else np.zeros(size)
        return float(xb[i]) if size == 1 else xb[i:i + size]

    def bias_map(self) -> np.ndarray:
        """(6, n) matrix mapping the error state to the (accel, gyro) bias errors."""
        T = np.zeros((6, self.n))
        for i in self.ba:
            T[0:3, i:i + 3] = np.eye(3)
        for i in self.bg:
            T[3:6, i:i + 3] = np.eye(3)
        return T

    @property
    def constant_bias_split(self) -> bool:
        """The bias is a turn-on constant block plus an evolving block (two blocks per sensor)."""
        return len(self.ba) == 2


def R_of(x: tuple) -> np.ndarray:
    return np.array(x[6:15]).reshape(3, 3)


def apply_correction(x: tuple, xb: np.ndarray, dx: np.ndarray) -> tuple[tuple, np.ndarray]:
    """The nominal state moved by the error-state estimate ``dx`` (the filter's feedback, closed loop).

    Scalar arithmetic (hot path); R' = Exp(φ) R exactly, which keeps R orthonormal to rounding."""
    lat, lon, h = x[0], x[1], x[2]
    d = dx[:9].tolist()
    RM, RN = radii(lat)
    tx, ty, tz = d[6], d[7], d[8]
    a2 = tx * tx + ty * ty + tz * tz
    if a2 < 1e-12:
        c1, c2 = 1.0 - a2 / 6.0, 0.5 - a2 / 24.0
    else:
        a = math.sqrt(a2)
        c1, c2 = math.sin(a) / a, (1.0 - math.cos(a)) / a2
    e00, e01, e02 = 1.0 - c2 * (ty * ty + tz * tz), -c1 * tz + c2 * tx * ty, c1 * ty + c2 * tx * tz
    e10, e11, e12 = c1 * tz + c2 * tx * ty, 1.0 - c2 * (tx * tx + tz * tz), -c1 * tx + c2 * ty * tz
    e20, e21, e22 = -c1 * ty + c2 * tx * tz, c1 * tx + c2 * ty * tz, 1.0 - c2 * (tx * tx + ty * ty)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = x[6:15]
    xb = xb + dx
    xb[:9] = 0.0
    return ((lat + d[0] / (RM + h), lon + d[1] / ((RN + h) * math.cos(lat)), h - d[2],
             x[3] + d[3], x[4] + d[4], x[5] + d[5],
             e00 * r00 + e01 * r10 + e02 * r20, e00 * r01 + e01 * r11 + e02 * r21, e00 * r02 + e01 * r12 + e02 * r22,
             e10 * r00 + e11 * r10 + e12 * r20, e10 * r01 + e11 * r11 + e12 * r21, e10 * r02 + e11 * r12 + e12 * r22,
             e20 * r00 + e21 * r10 + e22 * r20, e20 * r01 + e21 * r11 + e22 * r21, e20 * r02 + e21 * r12 + e22 * r22),
            xb)


def state_difference(x_true: tuple, x_est: tuple) -> np.ndarray:
    """Navigation error (δp NED m, δv, φ) with x_true = apply_correction(x_est, ·, error): the inverse of
    :func:`apply_correction` (first order in position, exact in attitude)."""
    lat, h = x_est[0], x_est[2]
    RM, RN = radii(lat)
    dp = ((x_true[0] - lat) * (RM + h), (x_true[1] - x_est[1]) * (RN + h) * math.cos(lat), -(x_true[2] - h))
    dv = np.array(x_true[3:6]) - np.array(x_est[3:6])
    phi = log_so3(R_of(x_true) @ R_of(x_est).T)
    return np.concatenate([dp, dv, phi])


def sensor_correction(xb: np.ndarray, m: ErrorModel) -> tuple[np.ndarray, np.ndarray]:
    """(accel bias, gyro bias) of the nominal bias states: corrected = measured - bias."""
    return bias_of(xb, m.ba), bias_of(xb, m.bg)


def bias_of(xb: np.ndarray, blocks: tuple[int, ...]) -> np.ndarray:
    b = np.zeros(3)
    for i in blocks:
        b = b + xb[i:i + 3]
    return b


def _cross(a, b) -> tuple[float, float, float]:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def n_to_l_angle(lat: float, lon: float, lat0: float, lon0: float) -> np.ndarray:
    """θ with R_nl ≈ Exp(θ): the local-level frame at (lat, lon) relative to the n frame at (lat0, lon0)
    (the transport rate integrated; accurate to θ² ≈ 1e-7 over a few km)."""
    lm = 0.5 * (lat + lat0)
    dlon = lon - lon0
    return np.array([dlon * math.cos(lm), -(lat - lat0), -dlon * math.sin(lm)])


def rotate_n_to_l(v_n: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """R_nlᵀ v_n ≈ v_n - θ × v_n."""
    return v_n - np.array(_cross(theta, v_n))
