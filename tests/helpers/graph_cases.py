"""A hand-made dynamic run for the graph tests: the truth is our own strapdown (local-level mechanization,
normal gravity, Earth and transport rate), so it is independent of GTSAM's preintegration.

Static for ``static_s``, then turns: the specific force of each sample is chosen from the current true state
so that the n-frame acceleration follows smooth ski-like turns, and the body rolls into the turns with rates
up to ~100 °/s. GNSS epochs sit ``gnss_offset_s`` after IMU time stamps, so the graph has to split samples;
their truth comes from a partial strapdown step.
"""
from __future__ import annotations

import datetime as dt

import numpy as np

from skinav_graph.models import strapdown
from skinav_graph.data.samples import GnssFixes, ImuSamples, MagSamples, Run, Trajectory
from skinav_graph.nav.earth import LocalFrame, reference_field_n_uT
from skinav_graph.nav.rotations import R_from_euler, quat_wxyz_from_R
from skinav_graph.sensors.profiles import GNSS_PROFILES, IMU_PROFILES, MAG_PROFILES, gnss_model, imu_model, mag_model

FRAME = LocalFrame(46.30, 7.48, 2200.0)
DATE = dt.date(2026, 2, 15)


def _inputs(t: float, t0: float):
    """Desired n-frame acceleration and body rate at time t (motion starts at t0)."""
    if t <= t0:
        return np.zeros(3), np.zeros(3)
    u = t - t0
    ramp = min(u / 3.0, 1.0)
    a = np.array([1.5 * ramp * np.cos(0.15 * u), 4.0 * ramp * np.sin(1.2 * u), 0.3 * ramp * np.sin(0.5 * u)])
    w = ramp * np.array([1.0 * np.sin(1.2 * u + 0.3), 0.4 * np.cos(0.8 * u), 0.9 * np.sin(1.2 * u)])
    return a, w


def dynamic_run(duration_s: float = 40.0, static_s: float = 10.0, rate_hz: float = 100.0, gnss_hz: float = 1.0,
                gnss_offset_s: float = 0.0037, lever_arm=(0.1, -0.05, -0.4), with_mag: bool = True,
                rpy0_deg=(2.0, -3.0, 35.0)):
    """Noise-free run and its truth (Trajectory at the IMU times; antenna truth at the GNSS times)."""
    n = int(round(duration_s * rate_hz)) + 1
    t = np.arange(n) / rate_hz
    R0 = R_from_euler(np.radians(rpy0_deg))
    s = strapdown.from_n(FRAME, np.zeros(3), np.zeros(3), R0)
    f = np.zeros((n, 3))
    w = np.zeros((n, 3))
    states = [s.copy()]
    g_t = np.arange(1.0 / gnss_hz, duration_s, 1.0 / gnss_hz) + gnss_offset_s
    g_t = g_t[g_t < t[-1]]
    g_states = []
    gi = 0
    for j in range(1, n):
        tm = 0.5 * (t[j - 1] + t[j])
        a_n, w_b = _inputs(tm, static_s)
        w_ie, _ = strapdown.frame_rates(s.lat_rad, s.h_m, s.vel_l)
        g = np.array([0.0, 0.0, strapdown.gravity_scalar(s.lat_rad, s.h_m)])
        # body rate relative to inertial space: the commanded rate plus the Earth rate in the body frame
        w[j] = w_b + s.R_lb.T @ w_ie
        f[j] = s.R_lb.T @ (a_n - g + 2.0 * np.cross(w_ie, s.vel_l))
        dtj = t[j] - t[j - 1]
        while gi < len(g_t) and g_t[gi] <= t[j]:
            tau = g_t[gi] - t[j - 1]
            g_states.append(s.copy() if tau <= 0 else strapdown.step(s, f[j], w[j], tau))
            gi += 1
        s = strapdown.step(s, f[j], w[j], dtj)
        states.append(s.copy())
    g_t = g_t[: len(g_states)]
    pos, vel, R = _to_n(states)
    gpos, gvel, gR = _to_n(g_states)
    imu = ImuSamples(t, f, w)
    arm = np.asarray(lever_arm, float)
    ant = gpos + np.einsum("kij,j->ki", gR, arm)
    lat, lon, h = FRAME.to_geodetic(ant)
    gm = gnss_model(GNSS_PROFILES["l1_float"])
    # antenna velocity: v + R (ω_nb × arm); ω_nb from the sample covering the epoch
    jj = np.searchsorted(t, g_t)
    w_nb = w[jj] - np.einsum("kji,j->ki", gR, FRAME.earth_rate_n)
    ant_v = gvel + np.einsum("kij,kj->ki", gR, np.cross(w_nb, arm))
    ng = len(g_t)
    gnss = GnssFixes(g_t, lat, lon, h, np.tile(gm.reported_sigma_pos_n(), (ng, 1)), np.full(ng, 2), ant_v,
                     np.tile(gm.reported_sigma_vel_n(), (ng, 1)))
    mag = mag_m = None
    if with_mag:
        mag_m = mag_model(MAG_PROFILES["mti_mag"])
        h_n = reference_field_n_uT(FRAME.lat0_deg, FRAME.lon0_deg, FRAME.h0_m, DATE)
        mi = np.arange(0, n, int(round(rate_hz / 20.0)))
        mag = MagSamples(t[mi], np.einsum("kji,j->ki", R[mi], h_n))
    ref = Trajectory(t, pos, vel, quat_wxyz_from_R(R), accel_bias_b=np.zeros((n, 3)), gyro_bias_b=np.zeros((n, 3)))
    run = Run(name="graph_dynamic", frame=FRAME, imu=imu, gnss=gnss, imu_model=imu_model(IMU_PROFILES["mti_class"]),
              gnss_model=gm, mag=mag, mag_model=mag_m, lever_arm_b_m=arm, reference=ref,
              motion_start_s=static_s, motion_end_s=float(t[-1]), date=DATE,
              metadata={"synchronous_clocks": True})      # exact stamps: no time offset to estimate
    truth_gnss = dict(t_s=g_t, pos_n=gpos, vel_n=gvel, R_nb=gR, antenna_n=ant, antenna_vel_n=ant_v)
    return run, truth_gnss


def _to_n(states):
    lat = np.array([x.lat_rad for x in states])
    lon = np.array([x.lon_rad for x in states])
    h = np.array([x.h_m for x in states])
    from skinav_graph.nav.earth import R_en
    pos = FRAME.to_n(np.degrees(lat), np.degrees(lon), h)
    R_nl = FRAME.R_en0.T @ R_en(lat, lon)
    vel = np.einsum("kij,kj->ki", R_nl, np.array([x.vel_l for x in states]))
    R = R_nl @ np.array([x.R_lb for x in states])
    return pos, vel, R


__all__ = ["dynamic_run", "FRAME", "DATE"]


def truth_start_problem(run: Run, cov0=None, model=None):
    """The run's problem with the alignment replaced by the true initial state (index 0), so that graph tests
    do not depend on the alignment; ``cov0`` the (15, 15) prior (default: a loose diagonal)."""
    import dataclasses

    from skinav_graph.problem.settings import ModelSettings
    from skinav_graph.problem.problem import prepare_problem
    from skinav_graph.core.settings import from_mapping
    p = prepare_problem(run, from_mapping(ModelSettings, model or {}))
    ref = run.reference
    C = np.diag(np.r_[np.full(3, 0.01), np.full(3, 0.01), np.full(3, 0.01), np.full(6, 1e-4)]) if cov0 is None \
        else np.asarray(cov0, float)
    al = dataclasses.replace(p.alignment, index=0, t_s=float(run.imu.t_s[0]), pos_n=ref.pos_n[0], vel_n=ref.vel_n[0],
                             R_nb=ref.R_nb[0], accel_bias_b=np.zeros(3), gyro_bias_b=np.zeros(3), cov0=C,
                             cov_nav0=C[:9, :9], sigma_bias0=np.sqrt(np.diag(C)[9:]), static_interval=None,
                             method="truth", heading_source="truth")
    return dataclasses.replace(p, alignment=al)
