"""Strapdown mechanization in the local-level frame (the paper's Eq. 1, after Titterton & Weston).

    ṙ = D⁻¹ vⁿ,   v̇ⁿ = Rⁿ_b fᵇ − (2ωⁿ_ie + ωⁿ_en) × vⁿ + gⁿ,   Ṙⁿ_b = Rⁿ_b [ωᵇ_ib×] − [ωⁿ_in×] Rⁿ_b

with r = (latitude, longitude, height), D⁻¹ = diag(1/(R_M+h), 1/((R_N+h) cos φ), −1), transport rate
ωⁿ_en = (v_E/(R_N+h), −v_N/(R_M+h), −v_E tan φ/(R_N+h)) and WGS-84 normal gravity at (φ, h).

One step integrates one IMU sample over its interval under the sample convention of
:mod:`skinav_graph.data` (constant ωᵇ_ib and fᵇ over the interval): the attitude by the rotation vector
ω dt, the specific force rotated across the interval with J(ω dt) (sculling), the slowly varying frame
rotation, Coriolis and gravity at the interval's midpoint. Position is integrated with the trapezoid of the
velocity, whose error telescopes to dt²/12·Δa over a whole run.

The local-level state is converted to and from the run's n frame (tangent plane at the origin) at the edges,
so callers see only n-frame quantities.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .data import ImuSamples
from .earth import E2, A_M, OMEGA_IE_RADPS, LocalFrame, R_en, normal_gravity_mps2
from .rotations import cross3, exp_so3, exp_so3_single, left_jacobian_so3_single, skew


@dataclass
class LocalLevelState:
    """Navigation state in the local-level frame at the current position (mutable, for loops)."""

    lat_rad: float
    lon_rad: float
    h_m: float
    vel_l: np.ndarray      # (3,) NED velocity in the local-level frame, m/s
    R_lb: np.ndarray       # (3, 3) body -> local-level

    def copy(self) -> "LocalLevelState":
        return LocalLevelState(self.lat_rad, self.lon_rad, self.h_m, self.vel_l.copy(), self.R_lb.copy())


def from_n(frame: LocalFrame, pos_n: np.ndarray, vel_n: np.ndarray, R_nb: np.ndarray) -> LocalLevelState:
    """Local-level state from n-frame position, velocity and attitude."""
    lat, lon, h = frame.to_geodetic(pos_n)
    R_nl = frame.R_n_local(pos_n)
    return LocalLevelState(math.radians(float(lat)), math.radians(float(lon)), float(h),
                           R_nl.T @ np.asarray(vel_n, float), R_nl.T @ np.asarray(R_nb, float))


def to_n(frame: LocalFrame, s: LocalLevelState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pos_n, vel_n, R_nb) of a local-level state."""
    pos_n = frame.to_n(math.degrees(s.lat_rad), math.degrees(s.lon_rad), s.h_m)
    R_nl = frame.R_en0.T @ R_en(s.lat_rad, s.lon_rad)
    return pos_n, R_nl @ s.vel_l, R_nl @ s.R_lb


def _radii(lat: float) -> tuple[float, float]:
    s2 = math.sin(lat) ** 2
    w = math.sqrt(1.0 - E2 * s2)
    return A_M * (1.0 - E2) / w**3, A_M / w


def frame_rates(lat: float, h: float, vel_l: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(ωⁿ_ie, ωⁿ_en) at latitude/height for local-level velocity ``vel_l``."""
    R_M, R_N = _radii(lat)
    w_ie = np.array([OMEGA_IE_RADPS * math.cos(lat), 0.0, -OMEGA_IE_RADPS * math.sin(lat)])
    w_en = np.array([vel_l[1] / (R_N + h), -vel_l[0] / (R_M + h), -vel_l[1] * math.tan(lat) / (R_N + h)])
    return w_ie, w_en


def step(s: LocalLevelState, specific_force_b: np.ndarray, angular_rate_b: np.ndarray, dt: float) -> LocalLevelState:
    """Advance ``s`` by one IMU sample of length ``dt``; returns a new state."""
    theta = np.asarray(angular_rate_b, float) * dt
    dv_b = left_jacobian_so3_single(theta) @ (np.asarray(specific_force_b, float) * dt)

    # Frame rates and gravity at the interval midpoint (position and velocity extrapolated half a step).
    w_ie, w_en = frame_rates(s.lat_rad, s.h_m, s.vel_l)
    w_in = w_ie + w_en
    dv_sf = s.R_lb @ dv_b
    dv_sf -= 0.5 * cross3(w_in * dt, dv_sf)          # the frame turns while the force acts
    R_M, R_N = _radii(s.lat_rad)
    lat_mid = s.lat_rad + 0.5 * s.vel_l[0] * dt / (R_M + s.h_m)
    g_mid = float(normal_gravity_mps2(lat_mid, s.h_m - 0.5 * s.vel_l[2] * dt))
    v_mid = s.vel_l + 0.5 * (dv_sf + np.array([0.0, 0.0, g_mid * dt]))   # gravity too, or Coriolis drifts
    w_ie_m, w_en_m = frame_rates(lat_mid, s.h_m, v_mid)
    dv_cor = (np.array([0.0, 0.0, g_mid]) - cross3(2.0 * w_ie_m + w_en_m, v_mid)) * dt
    vel_new = s.vel_l + dv_sf + dv_cor

    # Position by the trapezoid of the velocity.
    v_avg = 0.5 * (s.vel_l + vel_new)
    h_new = s.h_m - v_avg[2] * dt
    h_avg = 0.5 * (s.h_m + h_new)
    lat_new = s.lat_rad + v_avg[0] / (R_M + h_avg) * dt
    lat_avg = 0.5 * (s.lat_rad + lat_new)
    R_M2, R_N2 = _radii(lat_avg)
    lat_new = s.lat_rad + v_avg[0] / (R_M2 + h_avg) * dt
    lon_new = s.lon_rad + v_avg[1] / ((R_N2 + h_avg) * math.cos(lat_avg)) * dt

    # Attitude: body turns by θ relative to inertial space, the local-level frame by ω_in dt.
    R_new = exp_so3_single(-(w_ie_m + w_en_m) * dt) @ s.R_lb @ exp_so3_single(theta)
    return LocalLevelState(lat_new, lon_new, h_new, vel_new, R_new)


def integrate(frame: LocalFrame, imu: ImuSamples, start_index: int, pos_n: np.ndarray, vel_n: np.ndarray,
              R_nb: np.ndarray, stop_index: int | None = None,
              accel_bias_b: np.ndarray | None = None, gyro_bias_b: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Free-inertial integration from the state at ``imu.t_s[start_index]``.

    Uses samples start_index+1 .. stop_index-1 (each covers the interval ending at its time stamp), with
    constant biases removed. Returns n-frame (pos_n, vel_n, R_nb) at imu.t_s[start_index:stop_index].
    """
    stop = len(imu) if stop_index is None else stop_index
    ba = np.zeros(3) if accel_bias_b is None else np.asarray(accel_bias_b, float)
    bg = np.zeros(3) if gyro_bias_b is None else np.asarray(gyro_bias_b, float)
    s = from_n(frame, pos_n, vel_n, R_nb)
    n = stop - start_index
    lat = np.empty(n)
    lon = np.empty(n)
    h = np.empty(n)
    vel_l = np.empty((n, 3))
    R_lb = np.empty((n, 3, 3))
    f = imu.specific_force_b
    w = imu.angular_rate_b
    t = imu.t_s
    for k in range(n):
        if k > 0:
            j = start_index + k
            s = step(s, f[j] - ba, w[j] - bg, t[j] - t[j - 1])
        lat[k], lon[k], h[k] = s.lat_rad, s.lon_rad, s.h_m
        vel_l[k] = s.vel_l
        R_lb[k] = s.R_lb
    pos = frame.to_n(np.degrees(lat), np.degrees(lon), h)
    R_nl = frame.R_en0.T @ R_en(lat, lon)
    return pos, np.einsum("kij,kj->ki", R_nl, vel_l), R_nl @ R_lb




def _quat_mul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product of (..., 4) wxyz quaternion stacks."""
    pw, px, py, pz = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qw, qx, qy, qz = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([pw * qw - px * qx - py * qy - pz * qz,
                     pw * qx + px * qw + py * qz - pz * qy,
                     pw * qy - px * qz + py * qw + pz * qx,
                     pw * qz + px * qy - py * qx + pz * qw], axis=-1)


def body_attitudes(imu: ImuSamples, start_index: int, stop_index: int, R0_nb: np.ndarray,
                   gyro_bias_b: np.ndarray, earth_rate_n: np.ndarray) -> np.ndarray:
    """Attitude R_nb at samples start..stop-1 from R0_nb at ``start_index`` by the bias-corrected gyros alone.

    R(t_k) = Exp(-ω_ie (t_k - t_0)) R0 ΔR_1 ⋯ ΔR_k with ΔR_m = Exp((ω_m - b) dt_m): exact in the Earth-fixed
    frame n; the transport rate (v/R ≈ 3e-6 rad/s at 20 m/s) is left out, so use it near rest or over short
    spans (alignment). The running product is a log-depth parallel scan, so 10⁵ samples take milliseconds.
    """
    n = stop_index - start_index
    theta = (imu.angular_rate_b[start_index + 1:stop_index] - np.asarray(gyro_bias_b, float)) \
        * imu.dt_s[start_index + 1:stop_index, None]
    a = np.linalg.norm(theta, axis=1)
    half = 0.5 * a
    s = np.where(a > 1e-12, np.sin(half) / np.where(a > 1e-12, a, 1.0), 0.5 - a**2 / 48.0)
    q = np.concatenate([np.cos(half)[:, None], theta * s[:, None]], axis=1)
    shift = 1
    while shift < len(q):      # Hillis–Steele inclusive scan: q[i] <- q[i-shift] ⊗ q[i]
        q = np.concatenate([q[:shift], _quat_mul(q[:-shift], q[shift:])], axis=0)
        shift *= 2
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    rel = np.empty((n, 3, 3))
    rel[0] = np.eye(3)
    rel[1:, 0, 0] = 1 - 2 * (y * y + z * z)
    rel[1:, 0, 1] = 2 * (x * y - w * z)
    rel[1:, 0, 2] = 2 * (x * z + w * y)
    rel[1:, 1, 0] = 2 * (x * y + w * z)
    rel[1:, 1, 1] = 1 - 2 * (x * x + z * z)
    rel[1:, 1, 2] = 2 * (y * z - w * x)
    rel[1:, 2, 0] = 2 * (x * z - w * y)
    rel[1:, 2, 1] = 2 * (y * z + w * x)
    rel[1:, 2, 2] = 1 - 2 * (x * x + y * y)
    t = imu.t_s[start_index:stop_index] - imu.t_s[start_index]
    earth = exp_so3(-np.outer(t, np.asarray(earth_rate_n, float)))
    return earth @ np.asarray(R0_nb, float) @ rel


__all__ = ["LocalLevelState", "from_n", "to_n", "frame_rates", "step", "integrate", "body_attitudes", "skew"]
