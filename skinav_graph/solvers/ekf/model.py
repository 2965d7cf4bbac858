"""The EKF's error dynamics: the error-state layout of one run (:func:`make_model`; the layout, nominal state and
feedback are :mod:`skinav_graph.models.error_state`, the measurements :mod:`skinav_graph.models.measurements`)
and the discretisation of the continuous error dynamics (:class:`Transition`).

Error state (all in the local-level NED frame l at the current position, which differs from the run's n frame
by at most a few 1e-4 rad over a ski course and is rotated into n for output)::

    δp (3)  position error, NED metres:  lat_true = lat + δp_N/(R_M+h), lon_true = lon + δp_E/((R_N+h) cos lat),
            h_true = h - δp_D
    δv (3)  velocity error, v_true = v + δv
    φ  (3)  attitude error, R_true = Exp(φ) R_est (the cov_nav convention)
    then, per axis, the states of the shared models (:mod:`skinav_graph.models`; measured = true + bias):
      bias process "turn_on_plus_gauss_markov": accel turn-on constant c_a, gyro c_g, accel GM g_a, gyro GM g_g
            (bias = c + g, the way the sensor model draws them: the constant part neither decays nor forgets);
            "gauss_markov": one GM state per axis with the total σ (paper Eq. 2); "random_walk": one state per
            axis, no decay, driven by the random-walk density
    d_m (3) body-frame magnetic disturbance of Eq. 3 (GM: the calibration residual and its slow drift), optional
    d_f (3) fast magnetic disturbance (GM, τ ≈ a second), optional: what the gate lets through of the anomalies
            near lifts, pylons or snow guns is correlated over ~1 s, and a filter that treats it as white noise
            pulls the attitude (and the slow d_m) by it
    e_g (3) time-correlated GNSS position error (GM, NED), optional
    δh (3)  the local magnetic field's difference from WMM (random constant, n frame NED), optional
    δt_g    IMU–GNSS time offset (random constant, s), optional
    δt_m    magnetometer–IMU time offset (random constant, s), optional

The unestimated scale-factor errors enter as process noise of each covariance interval (the shared IMU
model's increment noise), the vibration as a bounded shake added to the output covariance.

Continuous error dynamics (Titterton & Weston / Groves, φ-angle form, terms below 1e-6 /s dropped)::

    δṗ = δv
    δv̇ = -[f_l×] φ - R_lb δb_a - [(2ω_ie + ω_en)×] δv + (2g/R) δp_D e_D
    φ̇  = -[ω_in×] φ - R_lb δb_g - (∂ω_en/∂v) δv
    ḃ  = -b/τ + w  (GM states; τ = ∞ for the constants)

Discretisation over a covariance interval Δt (a few IMU samples): with A = ∫F dt built from the interval's
accumulated specific-force increment ΔV = ∫f_l dt and the mean attitude, Φ = I + A + A²/2 + A³/6 (exact for
constant F up to the tiny Earth-rate terms), and the process noise by the second-order series
Q_d = Q_c Δt + (A Q_c + Q_c Aᵀ) Δt/2 + A Q_c Aᵀ Δt/3 with Q_c = G diag(q) Gᵀ (white accel/gyro noise through
R_lb — white plus the interval's scale-factor noise — and the bias/GM driving noise).
"""
from __future__ import annotations

import math
import numpy as np

from ...nav.earth import OMEGA_IE_RADPS, normal_gravity_scalar, radii_of_curvature_scalar as radii
from ...models.error_state import ErrorModel
from ...models.raw_gnss_settings import CLOCK_BIAS_PRIOR_M, CLOCK_DRIFT_PRIOR_MPS
from ...problem.problem import Problem


def make_model(problem: Problem) -> ErrorModel:
    """Error states of ``problem``'s models: navigation, the bias process of :mod:`skinav_graph.models.imu`,
    the magnetometer's slow and fast disturbances, the GNSS correlated error."""
    imu, bias = problem.imu, problem.imu.bias
    names = [f"{k}{a}" for k in ("p", "v", "phi") for a in "NED"]
    inv_tau: list[float] = [0.0] * 9
    q_gm: list[float] = [0.0] * 9
    prior: list[float] = [0.0] * 9
    ba, bg = [], []

    def block(prefix: str, sigma, itau, q, axes="xyz"):
        """Append a 3-state block, or return None if its sigma is zero on every axis (a state with neither
        prior nor noise would make the covariance singular); a zero axis gets 1e-3 of the block's largest."""
        sigma = np.broadcast_to(np.asarray(sigma, float), (3,))
        if not (sigma > 0).any():
            return None
        sigma = np.maximum(sigma, 1e-3 * sigma.max())
        itau = np.broadcast_to(np.asarray(itau, float), (3,))
        q = np.broadcast_to(np.asarray(q, float), (3,))
        start = len(names)
        for k in range(3):
            names.append(f"{prefix}{axes[k]}")
            inv_tau.append(float(itau[k]))
            q_gm.append(float(q[k]))
            prior.append(float(sigma[k]))
        return start

    it, q = bias.inverse_tau(), bias.driving_density2()
    parts = []
    if bias.has_constant:
        parts += [(ba, "ba_c", bias.turn_on_sigma[:3], 0.0, 0.0), (bg, "bg_c", bias.turn_on_sigma[3:], 0.0, 0.0)]
        suffix = "_gm"
    else:
        suffix = ""
    parts += [(ba, "ba" + suffix, bias.evolving_sigma[:3], it[:3], q[:3]),
              (bg, "bg" + suffix, bias.evolving_sigma[3:], it[3:], q[3:])]
    for target, prefix, sigma, itau, qq in parts:
        i = block(prefix, sigma, itau, qq)
        if i is not None:
            target.append(i)
    dm = dmf = None
    mag = problem.mag
    if mag is not None and mag.estimate_slow:
        dm = block("dm", mag.slow_sigma_uT, 1.0 / mag.slow_tau_s, 2.0 * mag.slow_sigma_uT**2 / mag.slow_tau_s)
    if mag is not None and mag.fast_sigma_uT > 0:
        dmf = block("dmf", mag.fast_sigma_uT, 1.0 / mag.fast_tau_s, 2.0 * mag.fast_sigma_uT**2 / mag.fast_tau_s)
    eg = None
    g = problem.gnss
    if g.use_gm:
        eg = block("eg", g.gm_sigma_n, 1.0 / g.gm_tau_s, 2.0 * g.gm_sigma_n**2 / g.gm_tau_s, axes="NED")
    dh = None
    dh_prior = None
    if mag is not None and mag.estimate_field:
        dh_prior = mag.field_error_cov_n
        dh = block("dh", np.sqrt(np.diag(dh_prior)), 0.0, 0.0, axes="NED")

    def scalar(name: str, sigma: float) -> int:
        names.append(name)
        inv_tau.append(0.0)
        q_gm.append(0.0)
        prior.append(float(sigma))
        return len(names) - 1

    tm = problem.timing
    dtg = scalar("dt_gnss", tm.gnss_sigma_s) if tm is not None and tm.estimate_gnss else None
    dtm = scalar("dt_mag", tm.mag_sigma_s) if tm is not None and tm.estimate_mag and mag is not None else None
    clk, isb, off, couplings, sat_bias, clk_prev = None, (), None, (), None, None
    raw = problem.raw
    if raw is not None:          # the receiver clock (b, d: ḃ = d + w_b, ḋ = w_d), inter-system biases, frame offset
        rs = raw.settings
        clk = scalar("clk_bias", CLOCK_BIAS_PRIOR_M)
        scalar("clk_drift", CLOCK_DRIFT_PRIOR_MPS)
        q_gm[clk], q_gm[clk + 1] = rs.clock_bias_noise_m_rtsec**2, rs.clock_drift_noise_mps_rtsec**2
        isb = tuple(scalar(f"isb_{s}", rs.inter_system_sigma_m) for s in raw.systems[1:])
        if raw.estimate_frame_offset:
            off = block("off", rs.frame_offset_sigma_m, 0.0, 0.0, axes="NED")
        couplings = ((clk, clk + 1),)
        if np.isfinite(raw.carrier_delta_m).any():
            # b at the last raw epoch, copied there (Φ of the next interval): the carrier's time difference sees
            # b − b_prev, a white frequency noise the drift state does not carry (0.5 m over a second)
            clk_prev = scalar("clk_prev", CLOCK_BIAS_PRIOR_M)
        if rs.satellite_bias_sigma_m > 0 and raw.use_pseudorange:
            sig, tau = rs.satellite_bias_sigma_m, rs.satellite_bias_tau_s
            for k, sat in enumerate(raw.satellites):
                i = scalar(f"sat_{sat}", sig)
                sat_bias = i if k == 0 else sat_bias
                inv_tau[i], q_gm[i] = 1.0 / tau, 2.0 * sig**2 / tau
    return ErrorModel(n=len(names), names=tuple(names), ba=tuple(ba), bg=tuple(bg), dm=dm, dmf=dmf, eg=eg,
                      inv_tau=np.array(inv_tau), q_gm=np.array(q_gm), q_accel=imu.accel_white_density**2,
                      q_gyro=imu.gyro_white_density**2, prior_sigma=np.array(prior), dh=dh, dtg=dtg, dtm=dtm,
                      dh_prior=dh_prior, clk=clk, isb=isb, off=off, couplings=couplings, sat_bias=sat_bias,
                      clk_prev=clk_prev)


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
        self._Qc = np.diag(model.q_gm)
        self._bias_cols = [(3, i) for i in model.ba] + [(6, i) for i in model.bg]
        self._couplings = model.couplings

    def __call__(self, dt: float, R_avg: np.ndarray, dV, lat: float, h: float, vel, q_accel=None, q_gyro=None
                 ) -> tuple[np.ndarray, np.ndarray]:
        """Φ and Q_d over ``dt`` (may be negative: backward prediction, Q_d then for |dt|) with mean attitude
        ``R_avg`` (R_lb), specific-force increment ``dV`` (l frame), the state (lat, h, velocity) and the
        interval's accel and gyro noise densities² per body axis (default: the white noise)."""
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
        A[5, 2] = 2.0 * normal_gravity_scalar(lat, h) / math.sqrt(rm * rn) * dt
        A[3, 7], A[3, 8], A[4, 6], A[4, 8], A[5, 6], A[5, 7] = dV[2], -dV[1], -dV[2], dV[0], dV[1], -dV[0]
        pn, pe, pd = (wn + en) * dt, ee * dt, (wd + ed) * dt                    # -[ω_in×] dt
        A[6, 7], A[6, 8], A[7, 6], A[7, 8], A[8, 6], A[8, 7] = pd, -pe, -pd, pn, pe, -pn
        A[6, 4] = -dt / rn
        A[7, 3] = dt / rm
        A[8, 4] = dt * sl / cl / rn
        Rdt = R_avg * (-dt)
        for r, i in self._bias_cols:
            A[r:r + 3, i:i + 3] = Rdt
        A.flat[self._gm_flat] = self._gm_rate * dt
        for i, j in self._couplings:
            A[i, j] = dt
        A2 = A @ A
        Phi = self._I + A + 0.5 * A2 + (A2 @ A) * (1.0 / 6.0)
        adt = abs(dt)
        Qc = self._Qc.copy()
        Qc[3:6, 3:6] = (R_avg * (m.q_accel if q_accel is None else q_accel)) @ R_avg.T
        Qc[6:9, 6:9] = (R_avg * (m.q_gyro if q_gyro is None else q_gyro)) @ R_avg.T
        AQ = A @ Qc
        # backwards (dt < 0) this is ∫₀^|dt| Φ(-s) Q_c Φ(-s)ᵀ ds to the same order: A carries the sign
        Qd = Qc * adt + (AQ + AQ.T) * (0.5 * adt) + (AQ @ A.T) * (adt / 3.0)
        # the GM states on their own are exact: φ = exp(-Δt/τ), σ_w² = σ²(1 - φ²) (σ² = q τ / 2)
        phi = np.exp(self._gm_rate * dt)
        Phi.flat[self._gm_flat] = phi
        Qd.flat[self._gm_flat] = self._gm_var * np.abs(1.0 - phi * phi)
        return Phi, Qd
