"""Strapdown mechanization in the local-level frame (the paper's Eq. 1, after Titterton & Weston).

    ṙ = D⁻¹ vⁿ,   v̇ⁿ = Rⁿ_b fᵇ − (2ωⁿ_ie + ωⁿ_en) × vⁿ + gⁿ,   Ṙⁿ_b = Rⁿ_b [ωᵇ_ib×] − [ωⁿ_in×] Rⁿ_b

with r = (latitude, longitude, height), D⁻¹ = diag(1/(R_M+h), 1/((R_N+h) cos φ), −1), transport rate
ωⁿ_en = (v_E/(R_N+h), −v_N/(R_M+h), −v_E tan φ/(R_N+h)) and WGS-84 normal gravity at (φ, h).

One step integrates one IMU sample over its interval under the sample convention of
:mod:`skinav_graph.data.samples` (constant ωᵇ_ib and fᵇ over the interval): the attitude by the rotation vector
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

from ..data.samples import ImuSamples
from ..nav import earth as _earth
from ..nav.earth import (OMEGA_IE_RADPS, LocalFrame, R_en, normal_gravity_scalar, radii_of_curvature_scalar)
from ..nav.rotations import exp_so3, skew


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


gravity_scalar = normal_gravity_scalar


def frame_rates(lat: float, h: float, vel_l: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(ωⁿ_ie, ωⁿ_en) at latitude/height for local-level velocity ``vel_l``."""
    R_M, R_N = radii_of_curvature_scalar(lat)
    w_ie = np.array([OMEGA_IE_RADPS * math.cos(lat), 0.0, -OMEGA_IE_RADPS * math.sin(lat)])
    w_en = np.array([vel_l[1] / (R_N + h), -vel_l[0] / (R_M + h), -vel_l[1] * math.tan(lat) / (R_N + h)])
    return w_ie, w_en


# The Earth helpers inlined in step_tuple (radii_of_curvature_sin2, normal_gravity_sin2): the same expressions in
# the same order, their constant subexpressions evaluated once here (the same doubles), and no call per use.
_E2 = _earth.E2
_A_M = _earth.A_M
_ONE_E2 = 1.0 - _earth.E2
_G_E = _earth.GAMMA_E_MPS2
_K_S = _earth._K_SOMIGLIANA
_G_H1 = 2.0 / _earth.A_M
_G_H2 = 1.0 + _earth.F + _earth._M
_G_H3 = 2.0 * _earth.F
_G_H4 = 3.0 / _earth.A_M**2
_sqrt, _sin, _cos = math.sqrt, math.sin, math.cos


def step_tuple(s: tuple, fx: float, fy: float, fz: float, wx: float, wy: float, wz: float, dt: float):
    """One IMU sample on a flat state tuple (lat, lon, h, v_N, v_E, v_D, R_lb row-major): the mechanization
    in scalar arithmetic, ~10x faster than numpy on 3-vectors. Returns (new state, Δv_sf) where Δv_sf is the
    specific-force velocity increment in the local-level frame (the EKF's transition matrix uses it)."""
    lat, lon, h, vn, ve, vd, r00, r01, r02, r10, r11, r12, r20, r21, r22 = s
    # body increments: θ = ω dt; Δv_b = J(θ) f dt (sculling), Exp(θ) by Rodrigues
    tx, ty, tz = wx * dt, wy * dt, wz * dt
    a2 = tx * tx + ty * ty + tz * tz
    if a2 < 1e-8:
        j1, j2 = 0.5 - a2 / 24.0, 1.0 / 6.0 - a2 / 120.0
        e1, e2 = 1.0 - a2 / 6.0, 0.5 - a2 / 24.0
    else:
        a = _sqrt(a2)
        sa, ca = _sin(a), _cos(a)
        j1, j2 = (1.0 - ca) / a2, (a - sa) / (a2 * a)
        e1, e2 = sa / a, (1.0 - ca) / a2
    ux, uy, uz = fx * dt, fy * dt, fz * dt
    cx, cy, cz = ty * uz - tz * uy, tz * ux - tx * uz, tx * uy - ty * ux          # θ × u
    ccx, ccy, ccz = ty * cz - tz * cy, tz * cx - tx * cz, tx * cy - ty * cx     # θ × (θ × u)
    bx, by, bz = ux + j1 * cx + j2 * ccx, uy + j1 * cy + j2 * ccy, uz + j1 * cz + j2 * ccz
    dvn = r00 * bx + r01 * by + r02 * bz
    dve = r10 * bx + r11 * by + r12 * bz
    dvd = r20 * bx + r21 * by + r22 * bz

    # Earth geometry once per step: over one step the latitude changes by < 1e-6 rad, which moves the radii,
    # the Earth-rate components and gravity by < 1e-8 relative (sub-nm per step).
    sl, cl = _sin(lat), _cos(lat)
    s2 = sl * sl
    w_ = _sqrt(1.0 - _E2 * s2)                  # radii_of_curvature_sin2(s2)
    RN = _A_M / w_
    RM = RN * _ONE_E2 / (w_ * w_)
    rmh, rnh = RM + h, RN + h
    tl = sl / cl
    ien, ied = OMEGA_IE_RADPS * cl, -OMEGA_IE_RADPS * sl
    # the frame turns while the force acts (rates at the start of the interval)
    hx, hy, hz = 0.5 * (ien + ve / rnh) * dt, -0.5 * vn / rmh * dt, 0.5 * (ied - ve * tl / rnh) * dt
    dvn, dve, dvd = (dvn - (hy * dvd - hz * dve), dve - (hz * dvn - hx * dvd), dvd - (hx * dve - hy * dvn))

    # gravity and Coriolis at the interval midpoint (position and velocity extrapolated half a step; the
    # half-step in latitude matters for gravity: 5e-8 m/s² of bias would grow to mm over a run)
    hm = h - 0.5 * vd * dt
    s2m = s2 + sl * cl * vn * dt / rmh
    g = (_G_E * (1.0 + _K_S * s2m) / _sqrt(1.0 - _E2 * s2m)          # normal_gravity_sin2(s2m, hm)
         * (1.0 - _G_H1 * (_G_H2 - _G_H3 * s2m) * hm + _G_H4 * hm * hm))
    mn, me, md = vn + 0.5 * dvn, ve + 0.5 * dve, vd + 0.5 * (dvd + g * dt)
    enn, ene, end = me / rnh, -mn / rmh, -me * tl / rnh
    kx, ky, kz = 2.0 * ien + enn, ene, 2.0 * ied + end
    vn1 = vn + dvn - (ky * md - kz * me) * dt
    ve1 = ve + dve - (kz * mn - kx * md) * dt
    vd1 = vd + dvd + (g - (kx * me - ky * mn)) * dt

    # position by the trapezoid of the velocity
    an, ae, ad = 0.5 * (vn + vn1), 0.5 * (ve + ve1), 0.5 * (vd + vd1)
    h1 = h - ad * dt
    h_avg = 0.5 * (h + h1)
    dlat_half = 0.5 * an / (rmh - h + h_avg) * dt
    s2a = s2 + 2.0 * sl * cl * dlat_half
    w_ = _sqrt(1.0 - _E2 * s2a)                 # radii_of_curvature_sin2(s2a)
    RNa = _A_M / w_
    RMa = RNa * _ONE_E2 / (w_ * w_)
    lat1 = lat + an / (RMa + h_avg) * dt
    lon1 = lon + ae / ((RNa + h_avg) * (cl - sl * dlat_half)) * dt

    # attitude: R' = Exp(-ω_in dt) R Exp(θ); the frame angle (~1e-6 rad) to second order
    q00, q01, q02 = 1.0 - e2 * (ty * ty + tz * tz), -e1 * tz + e2 * tx * ty, e1 * ty + e2 * tx * tz
    q10, q11, q12 = e1 * tz + e2 * tx * ty, 1.0 - e2 * (tx * tx + tz * tz), -e1 * tx + e2 * ty * tz
    q20, q21, q22 = -e1 * ty + e2 * tx * tz, e1 * tx + e2 * ty * tz, 1.0 - e2 * (tx * tx + ty * ty)
    p00 = r00 * q00 + r01 * q10 + r02 * q20
    p01 = r00 * q01 + r01 * q11 + r02 * q21
    p02 = r00 * q02 + r01 * q12 + r02 * q22
    p10 = r10 * q00 + r11 * q10 + r12 * q20
    p11 = r10 * q01 + r11 * q11 + r12 * q21
    p12 = r10 * q02 + r11 * q12 + r12 * q22
    p20 = r20 * q00 + r21 * q10 + r22 * q20
    p21 = r20 * q01 + r21 * q11 + r22 * q21
    p22 = r20 * q02 + r21 * q12 + r22 * q22
    px, py, pz = -(ien + enn) * dt, -ene * dt, -(ied + end) * dt       # frame rotation vector, negated
    hxx, hyy, hzz = 0.5 * px * px, 0.5 * py * py, 0.5 * pz * pz
    f00, f01, f02 = 1.0 - hyy - hzz, -pz + 0.5 * px * py, py + 0.5 * px * pz
    f10, f11, f12 = pz + 0.5 * px * py, 1.0 - hxx - hzz, -px + 0.5 * py * pz
    f20, f21, f22 = -py + 0.5 * px * pz, px + 0.5 * py * pz, 1.0 - hxx - hyy
    return ((lat1, lon1, h1, vn1, ve1, vd1,
             f00 * p00 + f01 * p10 + f02 * p20, f00 * p01 + f01 * p11 + f02 * p21, f00 * p02 + f01 * p12 + f02 * p22,
             f10 * p00 + f11 * p10 + f12 * p20, f10 * p01 + f11 * p11 + f12 * p21, f10 * p02 + f11 * p12 + f12 * p22,
             f20 * p00 + f21 * p10 + f22 * p20, f20 * p01 + f21 * p11 + f22 * p21, f20 * p02 + f21 * p12 + f22 * p22),
            (dvn, dve, dvd))


def state_tuple(s: LocalLevelState) -> tuple:
    return (s.lat_rad, s.lon_rad, s.h_m, *map(float, s.vel_l), *map(float, np.asarray(s.R_lb).ravel()))


def state_from_tuple(x: tuple) -> LocalLevelState:
    return LocalLevelState(x[0], x[1], x[2], np.array(x[3:6]), np.array(x[6:15]).reshape(3, 3))


def step(s: LocalLevelState, specific_force_b: np.ndarray, angular_rate_b: np.ndarray, dt: float) -> LocalLevelState:
    """Advance ``s`` by one IMU sample of length ``dt``; returns a new state."""
    f = specific_force_b
    w = angular_rate_b
    x, _ = step_tuple(state_tuple(s), float(f[0]), float(f[1]), float(f[2]), float(w[0]), float(w[1]),
                      float(w[2]), float(dt))
    return state_from_tuple(x)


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
    x = state_tuple(from_n(frame, pos_n, vel_n, R_nb))
    f = (imu.specific_force_b[start_index + 1:stop] - ba).tolist()
    w = (imu.angular_rate_b[start_index + 1:stop] - bg).tolist()
    dt = imu.dt_s[start_index + 1:stop].tolist()
    out = [x]
    for fj, wj, dtj in zip(f, w, dt):
        x, _ = step_tuple(x, fj[0], fj[1], fj[2], wj[0], wj[1], wj[2], dtj)
        out.append(x)
    return states_to_n(frame, np.array(out))


def states_to_n(frame: LocalFrame, states: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n-frame (pos_n, vel_n, R_nb) of stacked state tuples (K, 15)."""
    lat, lon, h = states[:, 0], states[:, 1], states[:, 2]
    pos = frame.to_n(np.degrees(lat), np.degrees(lon), h)
    R_nl = frame.R_en0.T @ R_en(lat, lon)
    return pos, np.einsum("kij,kj->ki", R_nl, states[:, 3:6]), R_nl @ states[:, 6:15].reshape(-1, 3, 3)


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


__all__ = ["LocalLevelState", "from_n", "to_n", "frame_rates", "gravity_scalar", "step", "step_tuple", "state_tuple",
           "state_from_tuple", "integrate", "states_to_n", "body_attitudes", "skew"]
