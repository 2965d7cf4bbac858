"""GNSS synthesis: antenna positions and velocities with time-correlated errors.

Epochs at t_k = k / rate on the run clock (GPS time) over the recording, or at the times given.
The antenna sits at ``lever_arm_b_m`` in the body frame:

    p_a = p + R_nb a,        v_a = v + R_nb (ω_nb^b × a)       (Earth-fixed velocity)

Position error per n axis = Gauss–Markov (pos_sigma_h/h/v, pos_tau_s; exact discrete recursion) + white
(pos_white_h/h/v) + with probability ``outlier_probability`` per epoch an outlier N(0, outlier_sigma_m) on all
three axes. Velocity error: white N(0, vel_sigma_h/h/v). The velocity is the antenna's at the epoch
(``velocity_time_tag`` instantaneous: a Doppler velocity) or its mean over the interval since the previous epoch
(interval_average: (p_a(t_k) − p_a(t_k − Δt)) / Δt, exactly, as a receiver that differences its positions or
averages over the epoch reports it). Injected position faults (bursts, steps, gross fixes)
come on top and leave the velocities alone. Reported sigmas are the model's
(:attr:`.GnssErrorModel.reported_sigma_pos_n`, ``reported_sigma_vel_n``), whatever the errors drawn; with
sensor errors off the fixes are the exact antenna positions and velocities with those same sigmas.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from ..data.samples import GnssFixes
from ..nav.earth import LocalFrame
from ..sensors.profiles import GnssErrorModel
from .imu import gauss_markov
from .truth import TruthTrajectory


def antenna_pos_vel_n(truth: TruthTrajectory, t: np.ndarray, lever_arm_b_m: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    arm = np.asarray(lever_arm_b_m, float)
    R = truth.R_nb(t)
    pos = truth.pos_n(t) + R @ arm
    vel = truth.vel_n(t) + np.einsum("nij,nj->ni", R, np.cross(truth.omega_nb_b(t), arm))
    return pos, vel


def synthesize_gnss(model: GnssErrorModel, truth: TruthTrajectory, frame: LocalFrame, lever_arm_b_m: np.ndarray,
                    quality: int, errors: bool, rng: Callable[[str], np.random.Generator], *,
                    t_s: np.ndarray | None = None, pos_offset_n: np.ndarray | None = None,
                    correlated_scale: float = 1.0, velocity_time_tag: str = "instantaneous") -> tuple[GnssFixes, dict]:
    """Fixes at ``t_s`` (default: k / rate over the truth). ``pos_offset_n`` (N, 3) is added to the positions
    after the receiver's errors, errors on or off (the injected faults of :mod:`.faults`); ``correlated_scale``
    multiplies the drawn Gauss–Markov error while the reported sigmas stay the model's (an optimistic receiver)."""
    t = truth.sample_times(model.rate_hz) if t_s is None else np.asarray(t_s, float)
    n = len(t)
    pos, vel = antenna_pos_vel_n(truth, t, lever_arm_b_m)
    if velocity_time_tag == "interval_average" and n:
        step = float(np.median(np.diff(t))) if n > 1 else 1.0 / model.rate_hz
        t_prev = np.concatenate([[t[0] - step], t[:-1]])
        t_prev = np.maximum(t_prev, truth.t_first)
        p_prev, _ = antenna_pos_vel_n(truth, t_prev, lever_arm_b_m)
        span = t - t_prev
        ok = span > 0
        vel[ok] = (pos[ok] - p_prev[ok]) / span[ok, None]
    info: dict = dict(outlier_epochs=np.zeros(0, int))
    if errors:
        sh, sv = model.pos_sigma_h_m, model.pos_sigma_v_m
        correlated = correlated_scale * gauss_markov(rng("gnss_pos_correlated"), n, [sh, sh, sv], model.pos_tau_s,
                                                     1.0 / model.rate_hz)
        white = (np.array([model.pos_white_h_m, model.pos_white_h_m, model.pos_white_v_m])
                 * rng("gnss_pos_white").standard_normal((n, 3)))
        o_rng = rng("gnss_outliers")
        is_out = o_rng.random(n) < model.outlier_probability
        outliers = np.where(is_out[:, None], model.outlier_sigma_m * o_rng.standard_normal((n, 3)), 0.0)
        vel_err = model.reported_sigma_vel_n() * rng("gnss_vel_white").standard_normal((n, 3))
        pos_err = correlated + white + outliers
        pos = pos + pos_err
        vel = vel + vel_err
        info = dict(pos_error_n=pos_err, vel_error_n=vel_err, outlier_epochs=np.flatnonzero(is_out))
    if pos_offset_n is not None:
        pos = pos + np.asarray(pos_offset_n, float)
    lat, lon, h = frame.to_geodetic(pos)
    fixes = GnssFixes(t, lat, lon, h, np.tile(model.reported_sigma_pos_n(), (n, 1)),
                      np.full(n, int(quality)), vel, np.tile(model.reported_sigma_vel_n(), (n, 1)))
    return fixes, info
