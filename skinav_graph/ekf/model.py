"""The error-state model: state layout, continuous error dynamics and their discretisation, measurement models.

Error state (all in the local-level NED frame l at the current position, which differs from the run's n frame
by at most a few 1e-4 rad over a ski course and is rotated into n for output)::

    δp (3)  position error, NED metres:  lat_true = lat + δp_N/(R_M+h), lon_true = lon + δp_E/((R_N+h) cos lat),
            h_true = h - δp_D
    δv (3)  velocity error, v_true = v + δv
    φ  (3)  attitude error, R_true = Exp(φ) R_est (the cov_nav convention)
    then, per axis, bias errors (measured = (1 + s) true + bias):
      bias_model "constant_plus_gauss_markov": accel turn-on constant c_a, gyro c_g, accel GM g_a, gyro GM g_g
            (bias = c + g, the way the sensor model draws them: the constant part neither decays nor forgets)
      bias_model "gauss_markov": one GM state per axis with the total sigma (paper Eq. 2)
    d_m (3) body-frame magnetic disturbance of Eq. 3 (GM: the calibration residual and its slow drift), optional
    d_f (3) fast magnetic disturbance (GM, τ ≈ the time to pass a local anomaly), optional: what the gate lets
            through of the anomalies near lifts, pylons or snow guns is correlated over ~1 s, and a filter that
            treats it as white noise pulls the attitude (and the slow d_m) by it
    e_g (3) time-correlated GNSS position error (GM, NED), optional
    s_a, s_g (3 + 3) accelerometer and gyro scale-factor errors (random constants), optional: in ski turns the
            specific force swings by 2–3 g, so 500 ppm turns into a bias-like error of ~0.01 m/s²

Continuous error dynamics (Titterton & Weston / Groves, φ-angle form, terms below 1e-6 /s dropped)::

    δṗ = δv
    δv̇ = -[f_l×] φ - R_lb (δb_a + diag(f_b) δs_a) - [(2ω_ie + ω_en)×] δv + (2g/R) δp_D e_D
    φ̇  = -[ω_in×] φ - R_lb (δb_g + diag(ω_b) δs_g) - (∂ω_en/∂v) δv
    ḃ  = -b/τ + w  (GM states; τ = ∞ for the constants)

Discretisation over a covariance interval Δt (a few IMU samples): with A = ∫F dt built from the interval's
accumulated specific-force increment ΔV = ∫f_l dt and the mean attitude, Φ = I + A + A²/2 + A³/6 (exact for
constant F up to the tiny Earth-rate terms), and the process noise by the second-order series
Q_d = Q_c Δt + (A Q_c + Q_c Aᵀ) Δt/2 + A Q_c Aᵀ Δt/3 with Q_c = G diag(q) Gᵀ (white accel/gyro noise through
R_lb, GM driving noise 2σ²/τ).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..data import Run
from ..earth import A_M, E2, OMEGA_IE_RADPS
from ..rotations import log_so3
from .settings import EkfSettings


def vec3(x) -> np.ndarray:
    """Per-axis model values may be given as one number for all three axes."""
    return np.broadcast_to(np.asarray(x, float), (3,)).copy()


def skew3(v) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def radii(lat: float) -> tuple[float, float]:
    s = math.sin(lat)
    w = math.sqrt(1.0 - E2 * s * s)
    RN = A_M / w
    return RN * (1.0 - E2) / (w * w), RN


@dataclass(frozen=True, eq=False)
class ErrorModel:
    """State layout and noise of the error-state filter for one run."""

    n: int
    names: tuple[str, ...]
    ba: tuple[int, ...]            # first index of each 3-block whose sum is the accel bias error
    bg: tuple[int, ...]
    dm: int | None                 # slow magnetic disturbance block (d_m of Eq. 3)
    dmf: int | None                # fast magnetic disturbance block (anomalies passed through)
    eg: int | None                 # GNSS correlated error block
    sa: int | None                 # accelerometer scale-factor block
    sg: int | None                 # gyro scale-factor block
    inv_tau: np.ndarray            # (n,) 1/τ of each state (0: no decay)
    q_gm: np.ndarray               # (n,) driving-noise density² of each GM state
    q_accel: np.ndarray            # (3,) accel white-noise density² (incl. vibration, scaled)
    q_gyro: np.ndarray             # (3,) gyro white-noise density²
    prior_sigma: np.ndarray        # (n,) sensor-model prior of the bias/d_m/e_g states (nav part unused)
    gnss_gm_sigma: np.ndarray      # (3,) GM part of the GNSS position error (NED), zeros if not modelled

    def bias_map(self) -> np.ndarray:
        """(6, n) matrix mapping the error state to the (accel, gyro) bias errors."""
        T = np.zeros((6, self.n))
        for i in self.ba:
            T[0:3, i:i + 3] = np.eye(3)
        for i in self.bg:
            T[3:6, i:i + 3] = np.eye(3)
        return T


def make_model(run: Run, settings: EkfSettings, use_mag: bool) -> ErrorModel:
    m = run.imu_model
    acc_nd, gyr_nd = m.effective_noise_density()
    scale = settings.process_noise_scale
    names = [f"{k}{a}" for k in ("p", "v", "phi") for a in "NED"]
    inv_tau: list[float] = [0.0] * 9
    q_gm: list[float] = [0.0] * 9
    prior: list[float] = [0.0] * 9
    ba, bg = [], []

    def block(prefix: str, sigma, tau, axes="xyz"):
        """Append a 3-state block, or return None if its sigma is zero on every axis (a state with neither
        prior nor noise would make the covariance singular); a zero axis gets 1e-3 of the block's largest."""
        sigma, tau = vec3(sigma), vec3(tau)
        if not (sigma > 0).any():
            return None
        sigma = np.maximum(sigma, 1e-3 * sigma.max())
        start = len(names)
        for k in range(3):
            names.append(f"{prefix}{axes[k]}")
            it = 0.0 if not np.isfinite(tau[k]) else 1.0 / tau[k]
            inv_tau.append(it)
            q_gm.append(scale * 2.0 * sigma[k] ** 2 * it)
            prior.append(float(sigma[k]))
        return start

    inf3 = np.full(3, np.inf)
    if settings.bias_model == "constant_plus_gauss_markov":
        parts = ((ba, "ba_c", m.accel_turn_on_bias_sigma, inf3), (bg, "bg_c", m.gyro_turn_on_bias_sigma, inf3),
                 (ba, "ba_gm", m.accel_bias_sigma, m.accel_bias_tau_s),
                 (bg, "bg_gm", m.gyro_bias_sigma, m.gyro_bias_tau_s))
    else:
        sa, sg = m.total_bias_sigma()
        parts = ((ba, "ba", sa, m.accel_bias_tau_s), (bg, "bg", sg, m.gyro_bias_tau_s))
    for target, prefix, sigma, tau in parts:
        i = block(prefix, sigma, tau)
        if i is not None:
            target.append(i)
    dm = dmf = None
    if use_mag and settings.estimate_mag_disturbance:
        mm = run.mag_model
        dm = block("dm", mm.residual_bias_sigma_uT, mm.residual_bias_tau_s)
    if use_mag and settings.mag_fast_disturbance_sigma_uT > 0:
        dmf = block("dmf", settings.mag_fast_disturbance_sigma_uT, settings.mag_fast_disturbance_tau_s)
    sa = sg = None
    if settings.estimate_scale_factors:
        if m.accel_scale_factor_sigma > 0:
            sa = block("sa", m.accel_scale_factor_sigma, inf3)
        if m.gyro_scale_factor_sigma > 0:
            sg = block("sg", m.gyro_scale_factor_sigma, inf3)
    eg = None
    g = run.gnss_model
    gm_sigma = np.zeros(3)
    if settings.model_gnss_correlated_error and max(g.pos_sigma_h_m, g.pos_sigma_v_m) > 0:
        gm_sigma = g.sigma_scale * settings.gnss_sigma_scale * np.array([g.pos_sigma_h_m, g.pos_sigma_h_m,
                                                                          g.pos_sigma_v_m])
        eg = block("eg", gm_sigma, g.pos_tau_s, axes="NED")
        gm_sigma = np.asarray(prior[eg:eg + 3]) if eg is not None else np.zeros(3)
    return ErrorModel(n=len(names), names=tuple(names), ba=tuple(ba), bg=tuple(bg), dm=dm, dmf=dmf, eg=eg, sa=sa, sg=sg,
                      inv_tau=np.array(inv_tau), q_gm=np.array(q_gm), q_accel=scale * vec3(acc_nd) ** 2,
                      q_gyro=scale * vec3(gyr_nd) ** 2, prior_sigma=np.array(prior), gnss_gm_sigma=gm_sigma)


class Transition:
    """Builds Φ and Q_d for one covariance interval; keeps its work arrays between calls (hot path).

    Q_d is the second-order series Q_c Δt + (A Q_c + Q_c Aᵀ) Δt/2 + A Q_c Aᵀ Δt/3 (A = F Δt), which for the
    GM states matches the exact σ²(1 - φ²) to O((Δt/τ)²)."""

    def __init__(self, model: ErrorModel):
        self.model = model
        n = model.n
        self.n = n
        self._A = np.zeros((n, n))
        self._I = np.eye(n)
        self._gm = np.flatnonzero(model.inv_tau > 0)
        self._gm_flat = self._gm * (n + 1)
        self._gm_rate = -model.inv_tau[self._gm]
        self._gm_var = model.q_gm[self._gm] / (2.0 * model.inv_tau[self._gm])
        self._isotropic = bool(np.ptp(model.q_accel) == 0 and np.ptp(model.q_gyro) == 0)
        q = model.q_gm.copy()
        if self._isotropic:
            q[3:6] = model.q_accel[0]
            q[6:9] = model.q_gyro[0]
        self._qc = q                       # diagonal of Q_c (isotropic case)
        self._Qc = np.diag(q)
        self._bias_cols = [(3, i) for i in model.ba] + [(6, i) for i in model.bg]

    def __call__(self, dt: float, R_avg: np.ndarray, dV, lat: float, h: float, vel, fb_int=None, wb_int=None
                 ) -> tuple[np.ndarray, np.ndarray]:
        """Φ and Q_d over ``dt`` (may be negative: backward prediction, Q_d then for |dt|) with mean attitude
        ``R_avg`` (R_lb), specific-force increment ``dV`` (l frame), the state (lat, h, velocity) and, for the
        scale-factor states, the body-frame increments ∫f_b dt and ∫ω_b dt of the interval."""
        m = self.model
        A = self._A
        RM, RN = radii(lat)
        rm, rn = RM + h, RN + h
        sl, cl = math.sin(lat), math.cos(lat)
        wn = OMEGA_IE_RADPS * cl
        wd = -OMEGA_IE_RADPS * sl
        en, ee, ed = vel[1] / rn, -vel[0] / rm, -vel[1] * sl / cl / rn
        A[0, 3] = A[1, 4] = A[2, 5] = dt
        cn, ce, cd = (2.0 * wn + en) * dt, ee * dt, (2.0 * wd + ed) * dt      # -[(2ω_ie + ω_en)×] dt
        A[3, 4], A[3, 5], A[4, 3], A[4, 5], A[5, 3], A[5, 4] = cd, -ce, -cd, cn, ce, -cn
        A[5, 2] = 2.0 * 9.80665 / math.sqrt(rm * rn) * dt
        A[3, 7], A[3, 8], A[4, 6], A[4, 8], A[5, 6], A[5, 7] = dV[2], -dV[1], -dV[2], dV[0], dV[1], -dV[0]
        pn, pe, pd = (wn + en) * dt, ee * dt, (wd + ed) * dt                    # -[ω_in×] dt
        A[6, 7], A[6, 8], A[7, 6], A[7, 8], A[8, 6], A[8, 7] = pd, -pe, -pd, pn, pe, -pn
        A[6, 4] = -dt / rn
        A[7, 3] = dt / rm
        A[8, 4] = dt * sl / cl / rn
        Rdt = R_avg * (-dt)
        for r, i in self._bias_cols:
            A[r:r + 3, i:i + 3] = Rdt
        if m.sa is not None:            # δv̇ = -R_lb diag(f_b) δs_a
            A[3:6, m.sa:m.sa + 3] = R_avg * (-np.asarray(fb_int))
        if m.sg is not None:            # φ̇ = -R_lb diag(ω_b) δs_g
            A[6:9, m.sg:m.sg + 3] = R_avg * (-np.asarray(wb_int))
        A.flat[self._gm_flat] = self._gm_rate * dt
        A2 = A @ A
        Phi = self._I + A + 0.5 * A2 + (A2 @ A) * (1.0 / 6.0)
        adt = abs(dt)
        if self._isotropic:
            AQ = A * self._qc
            Qc = self._Qc
        else:
            Qc = self._Qc.copy()
            Qc[3:6, 3:6] = (R_avg * m.q_accel) @ R_avg.T
            Qc[6:9, 6:9] = (R_avg * m.q_gyro) @ R_avg.T
            AQ = A @ Qc
        # backwards (dt < 0) this is ∫₀^|dt| Φ(-s) Q_c Φ(-s)ᵀ ds to the same order: A carries the sign
        Qd = Qc * adt + (AQ + AQ.T) * (0.5 * adt) + (AQ @ A.T) * (adt / 3.0)
        # the GM states on their own are exact: φ = exp(-Δt/τ), σ_w² = σ²(1 - φ²) (σ² = q τ / 2)
        phi = np.exp(self._gm_rate * dt)
        Phi.flat[self._gm_flat] = phi
        Qd.flat[self._gm_flat] = self._gm_var * np.abs(1.0 - phi * phi)
        return Phi, Qd


# ------------------------------------------------------------------------------------------------- nominal state
# The nominal navigation state is the strapdown's flat tuple (lat, lon, h, v_N, v_E, v_D, R_lb row-major);
# the nominal values of the other states (biases, d_m, e_g) live in a vector ``xb`` of length n (nav part 0).


def R_of(x: tuple) -> np.ndarray:
    return np.array(x[6:15]).reshape(3, 3)


def apply_correction(x: tuple, xb: np.ndarray, dx: np.ndarray) -> tuple[tuple, np.ndarray]:
    """The nominal state moved by the error-state estimate ``dx`` (the filter's feedback, closed loop).

    Scalar arithmetic (hot path); R' = Exp(φ) R exactly, which keeps R orthonormal to rounding."""
    lat, lon, h = x[0], x[1], x[2]
    d = dx[:9].tolist()
    s = math.sin(lat)
    w = math.sqrt(1.0 - E2 * s * s)
    RN = A_M / w
    RM = RN * (1.0 - E2) / (w * w)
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


def sensor_correction(xb: np.ndarray, m: ErrorModel) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(accel bias, 1/(1+s_a), gyro bias, 1/(1+s_g)): corrected = (measured - bias) / (1 + scale factor)."""
    ka = 1.0 / (1.0 + xb[m.sa:m.sa + 3]) if m.sa is not None else np.ones(3)
    kg = 1.0 / (1.0 + xb[m.sg:m.sg + 3]) if m.sg is not None else np.ones(3)
    return bias_of(xb, m.ba), ka, bias_of(xb, m.bg), kg


def bias_of(xb: np.ndarray, blocks: tuple[int, ...]) -> np.ndarray:
    b = np.zeros(3)
    for i in blocks:
        b = b + xb[i:i + 3]
    return b


def n_to_l_angle(lat: float, lon: float, lat0: float, lon0: float) -> np.ndarray:
    """θ with R_nl ≈ Exp(θ): the local-level frame at (lat, lon) relative to the n frame at (lat0, lon0)
    (the transport rate integrated; accurate to θ² ≈ 1e-7 over a few km)."""
    lm = 0.5 * (lat + lat0)
    dlon = lon - lon0
    return np.array([dlon * math.cos(lm), -(lat - lat0), -dlon * math.sin(lm)])


def rotate_n_to_l(v_n: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """R_nlᵀ v_n ≈ v_n - θ × v_n."""
    return v_n - np.array(_cross(theta, v_n))


# ------------------------------------------------------------------------------------------------- measurements
# Each returns (ν, H) with ν = z - h(x̂) and H = ∂h/∂δx, so that ν ≈ H δx + noise.


def _cross(a, b) -> tuple[float, float, float]:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def gnss_pos_residual(x: tuple, xb: np.ndarray, m: ErrorModel, arm_b: np.ndarray, dt_off: float,
                      lat_m: float, lon_m: float, h_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Antenna position at the fix time t_j + dt_off: p + R_lb arm + v dt_off (+ e_g)."""
    lat, lon, h = x[0], x[1], x[2]
    RM, RN = radii(lat)
    R = R_of(x)
    ra = R @ arm_b
    nu = np.array([(lat_m - lat) * (RM + h) - x[3] * dt_off, (lon_m - lon) * (RN + h) * math.cos(lat) - x[4] * dt_off,
                   -(h_m - h) - x[5] * dt_off]) - ra
    H = np.zeros((3, m.n))
    H[0, 0] = H[1, 1] = H[2, 2] = 1.0
    H[0, 3] = H[1, 4] = H[2, 5] = dt_off
    H[:, 6:9] = -skew3(ra)
    if m.eg is not None:
        nu -= xb[m.eg:m.eg + 3]
        H[0, m.eg] = H[1, m.eg + 1] = H[2, m.eg + 2] = 1.0
    return nu, H


def gnss_vel_residual(x: tuple, xb: np.ndarray, m: ErrorModel, arm_b: np.ndarray, omega_b: np.ndarray,
                      w_il_l: np.ndarray, accel_l: np.ndarray, dt_off: float, vel_meas_l: np.ndarray,
                      kg=(1.0, 1.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """Antenna velocity v + R_lb (ω_lb × arm) at the fix time (+ acceleration × dt_off); ``omega_b`` is the
    corrected ω_ib = (ω_m - b_g) ⊙ kg with kg = 1/(1 + s_g)."""
    R = R_of(x)
    omega = omega_b - R.T @ w_il_l
    lever = R @ np.array(_cross(omega, arm_b))
    nu = vel_meas_l - (np.array(x[3:6]) + lever + accel_l * dt_off)
    H = np.zeros((3, m.n))
    H[0, 3] = H[1, 4] = H[2, 5] = 1.0
    H[:, 6:9] = -skew3(lever)
    Hb = (R @ skew3(arm_b)) * np.asarray(kg)     # ∂(R (ω × a))/∂b_g, ∂ω/∂b_g = -diag(kg)
    for i in m.bg:
        H[:, i:i + 3] = Hb
    if m.sg is not None:                         # ∂ω/∂s_g = -diag(ω kg)
        H[:, m.sg:m.sg + 3] = Hb * omega_b
    return nu, H


def mag_residual(x: tuple, xb: np.ndarray, m: ErrorModel, h_l: tuple, field_b: np.ndarray,
                 omega_b: tuple, dt_off: float, lag_s: float = 0.0, kg=(1.0, 1.0, 1.0)
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 3: z = R_lbᵀ h_l - d_m, with ``x`` the nominal state at the IMU sample nearest the mag sample and
    the body turned by ω dt_off to the mag sample's time. ``lag_s`` > 0 when the update is applied to the
    error state of a later epoch: φ then was φ_epoch + R_lb δb_g lag (φ̇ = -R_lb δb_g).
    Scalar arithmetic (20 Hz hot path)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = x[6:15]
    hx, hy, hz = h_l
    bx = r00 * hx + r10 * hy + r20 * hz           # R_lbᵀ h_l
    by = r01 * hx + r11 * hy + r21 * hz
    bz = r02 * hx + r12 * hy + r22 * hz
    ox, oy, oz = omega_b[0] * dt_off, omega_b[1] * dt_off, omega_b[2] * dt_off
    px, py, pz = bx - (oy * bz - oz * by), by - (oz * bx - ox * bz), bz - (ox * by - oy * bx)
    # R_lbᵀ [h×]
    a00, a01, a02 = r10 * hz - r20 * hy, r20 * hx - r00 * hz, r00 * hy - r10 * hx
    a10, a11, a12 = r11 * hz - r21 * hy, r21 * hx - r01 * hz, r01 * hy - r11 * hx
    a20, a21, a22 = r12 * hz - r22 * hy, r22 * hx - r02 * hz, r02 * hy - r12 * hx
    H = np.zeros((3, m.n))
    H[:, 6:9] = ((a00, a01, a02), (a10, a11, a12), (a20, a21, a22))
    if lag_s != 0.0:
        L = lag_s
        Hb = ((L * (a00 * r00 + a01 * r10 + a02 * r20), L * (a00 * r01 + a01 * r11 + a02 * r21),
               L * (a00 * r02 + a01 * r12 + a02 * r22)),
              (L * (a10 * r00 + a11 * r10 + a12 * r20), L * (a10 * r01 + a11 * r11 + a12 * r21),
               L * (a10 * r02 + a11 * r12 + a12 * r22)),
              (L * (a20 * r00 + a21 * r10 + a22 * r20), L * (a20 * r01 + a21 * r11 + a22 * r21),
               L * (a20 * r02 + a21 * r12 + a22 * r22)))
        for i in m.bg:
            H[:, i:i + 3] = Hb
    nu = np.array((field_b[0] - px, field_b[1] - py, field_b[2] - pz))
    for i in (m.dm, m.dmf):
        if i is not None:
            nu += xb[i:i + 3]
            H[0, i] = H[1, i + 1] = H[2, i + 2] = -1.0
    if dt_off != 0.0:
        # pred = Exp(-ω dt_off) R_lbᵀ h: its φ columns turn with it, and ω carries the gyro corrections
        Wt = skew3((ox, oy, oz))
        H[:, 6:9] -= Wt @ H[:, 6:9]
        Hw = skew3((bx, by, bz)) * (-dt_off) * np.asarray(kg)   # ∂pred/∂ω = [hb×] dt_off, ∂ω/∂b = -diag(kg)
        for i in m.bg:
            H[:, i:i + 3] += Hw
        if m.sg is not None:
            H[:, m.sg:m.sg + 3] += Hw * np.asarray(omega_b)
    return nu, H


def zupt_residual(x: tuple, m: ErrorModel) -> tuple[np.ndarray, np.ndarray]:
    H = np.zeros((3, m.n))
    H[0, 3] = H[1, 4] = H[2, 5] = 1.0
    return np.array((-x[3], -x[4], -x[5])), H


def zaru_residual(x: tuple, xb: np.ndarray, m: ErrorModel, w_ie_l: np.ndarray, omega_mean_b: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """At rest the mean measured rate is the Earth rate in the body frame plus the gyro bias."""
    R = R_of(x)
    H = np.zeros((3, m.n))
    for i in m.bg:
        H[0, i] = H[1, i + 1] = H[2, i + 2] = 1.0
    return omega_mean_b - (R.T @ w_ie_l + bias_of(xb, m.bg)), H
