"""Magnetometer synthesis: the Earth field seen by the body, local anomalies, unit errors, and the
calibration a pre-run calibration dance would have produced.

Samples are instantaneous at t_k = k / rate on the run clock (or at the stamps given), in the IMU's sensor axes
(raw); a magnetometer whose clock is off by ``time_offset_s`` measures at t_k − time_offset_s:

    h_b    = R_nbᵀ (h_n + d_n(p))                         true field in the body frame
    raw    = (I + E) R_body_imuᵀ h_b + h_hard + r(t) + white

* ``h_n``: the true field at the origin and date, constant over the course (a 2 km course changes it by
  ~0.02 µT): WMM2025 (:func:`skinav_graph.nav.earth.reference_field_n_uT`) off by the simulation's
  ``mag_field_offset`` (:func:`skinav_graph.sim.faults.offset_field`);
* ``d_n(p)``: ``disturbance_count`` smooth anomalies (lifts, pylons, snow guns) at random points near the
  skier's path, d_n = Σ a_i exp(−|p − c_i|² / 2L²) with |a_i| = disturbance_amplitude_uT, L = disturbance_length_m;
* soft iron E_ij ~ N(0, soft_iron_sigma), hard iron h_hard ~ N(0, hard_iron_sigma_uT) per axis;
* residual drift r(t): Gauss–Markov with σ = residual_bias_sigma_uT/√2, T = residual_bias_tau_s;
* white noise N(0, noise_sigma_uT).

Calibration: ``soft_iron = (I + E)⁻¹ (I + δS)`` and ``hard_iron = h_hard + δh`` with δh ~ N(0, σ_r/√2)
per axis and δS_ij ~ N(0, 0.1 σ_r / |h_n|): after ``MagCalibration.apply`` the residual bias is
δS·h − S·δh + S·r(t), of order σ_r = residual_bias_sigma_uT (a near-constant part from the calibration and a
slow drift, together the Gauss–Markov d_m of the paper's Eq. 3 that the solvers model).

With sensor errors off the samples are exactly R_body_imuᵀ R_nbᵀ h_n (no anomalies either) and the
calibration is the identity.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from ..data.samples import MagCalibration, MagSamples
from ..sensors.profiles import MagErrorModel
from .imu import gauss_markov
from .truth import TruthTrajectory


def disturbance_sources(model: MagErrorModel, truth: TruthTrajectory, motion_window_s: tuple[float, float],
                        rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(centres_n (M, 3), amplitudes_n_uT (M, 3)) of the local anomalies."""
    m = int(model.disturbance_count)
    if m <= 0 or model.disturbance_amplitude_uT <= 0.0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    t_c = rng.uniform(motion_window_s[0], motion_window_s[1], m)
    offset = rng.normal(0.0, 0.5 * model.disturbance_length_m, (m, 3)) * np.array([1.0, 1.0, 0.2])
    centres = truth.pos_n(t_c) + offset
    d = rng.standard_normal((m, 3))
    amps = model.disturbance_amplitude_uT * d / np.linalg.norm(d, axis=1, keepdims=True)
    return centres, amps


def disturbance_field_n(pos_n: np.ndarray, centres: np.ndarray, amps: np.ndarray, length_m: float) -> np.ndarray:
    out = np.zeros(np.shape(pos_n))
    for c, a in zip(centres, amps):
        r2 = np.sum((pos_n - c) ** 2, axis=-1, keepdims=True)
        out = out + a * np.exp(-0.5 * r2 / length_m**2)
    return out


def synthesize_mag(model: MagErrorModel, truth: TruthTrajectory, field_n_uT: np.ndarray, R_body_imu: np.ndarray,
                   motion_window_s: tuple[float, float], errors: bool,
                   rng: Callable[[str], np.random.Generator], *, t_s: np.ndarray | None = None,
                   time_offset_s: float = 0.0, clock_drift: float = 0.0) -> tuple[MagSamples, MagCalibration, dict]:
    """Raw magnetometer samples (sensor axes), the calibration to apply, and the truth of the errors.

    ``t_s``: the sample stamps (default k / rate over the truth); the samples measure the truth at
    ``(t_s − time_offset_s) / (1 + clock_drift)`` (a clock late by the offset, running fast by the drift)."""
    t = truth.sample_times(model.rate_hz) if t_s is None else np.asarray(t_s, float)
    n = len(t)
    t_true = (t - time_offset_s) / (1.0 + clock_drift)
    R_nb = truth.R_nb(t_true)
    h_n = np.broadcast_to(np.asarray(field_n_uT, float), (n, 3))
    if not errors:
        h_b = np.einsum("nji,nj->ni", R_nb, h_n)
        return MagSamples(t, h_b @ R_body_imu), MagCalibration(), dict(disturbance_centres_n=[])

    centres, amps = disturbance_sources(model, truth, motion_window_s, rng("mag_disturbances"))
    h_n = h_n + disturbance_field_n(truth.pos_n(t_true), centres, amps, model.disturbance_length_m)
    h_s = np.einsum("nji,nj->ni", R_nb, h_n) @ R_body_imu        # R_body_imuᵀ h_b, row-wise
    E = model.soft_iron_sigma * rng("mag_soft_iron").standard_normal((3, 3))
    hard = model.hard_iron_sigma_uT * rng("mag_hard_iron").standard_normal(3)
    sig_r = model.residual_bias_sigma_uT
    drift = gauss_markov(rng("mag_residual_drift"), n, np.full(3, sig_r / np.sqrt(2.0)),
                         model.residual_bias_tau_s, 1.0 / model.rate_hz)
    white = model.noise_sigma_uT * rng("mag_white_noise").standard_normal((n, 3))
    raw = h_s @ (np.eye(3) + E).T + hard + drift + white

    cal_rng = rng("mag_calibration_error")
    dh = sig_r / np.sqrt(2.0) * cal_rng.standard_normal(3)
    dS = 0.1 * sig_r / max(float(np.linalg.norm(field_n_uT)), 1e-9) * cal_rng.standard_normal((3, 3))
    cal = MagCalibration(hard_iron_uT=hard + dh, soft_iron=np.linalg.inv(np.eye(3) + E) @ (np.eye(3) + dS))
    info = dict(soft_iron_E=E, hard_iron_uT=hard, calibration_hard_error_uT=dh, calibration_soft_error=dS,
                disturbance_centres_n=centres, disturbance_amplitudes_uT=amps, residual_drift_uT=drift)
    return MagSamples(t, raw), cal, info
