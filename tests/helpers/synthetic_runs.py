"""Small hand-made runs with exact physics for unit tests that do not need the simulator.

The body keeps a constant attitude and moves with a piecewise-constant n-frame acceleration, so the IMU
samples are exact in closed form: f_n = a_n + 2 ω_ie × v_n - g_n(p), ω_ib^b = R_bn ω_ie (Earth-fixed n).
"""
from __future__ import annotations

import datetime as dt

import numpy as np

from skinav_graph.data.samples import GnssFixes, ImuSamples, MagSamples, Run
from skinav_graph.nav.earth import LocalFrame, reference_field_n_uT
from skinav_graph.nav.rotations import R_from_euler, exp_so3
from skinav_graph.sensors.profiles import GNSS_PROFILES, IMU_PROFILES, MAG_PROFILES, gnss_model, imu_model, mag_model

FRAME = LocalFrame(46.30, 7.48, 2200.0)
DATE = dt.date(2026, 2, 15)


def constant_attitude_run(*, rpy_deg=(3.0, -2.0, 40.0), static_s=30.0, accel_s=0.0, accel_n=(0, 0, 0),
                          v0_n=(0.0, 0.0, 0.0), rate_hz=100.0, gnss_hz=1.0, seed=None, with_mag=True,
                          accel_bias=(0, 0, 0), gyro_bias=(0, 0, 0), mag_bias_uT=(0, 0, 0),
                          declination_error_deg=0.0, gnss_noise=True, lever_arm=(0.0, 0.0, 0.0)):
    """Static for ``static_s`` then constant acceleration ``accel_n`` for ``accel_s`` (attitude constant).

    With ``seed`` None the sensors are error-free; otherwise white noise of the MTi profile is added
    (IMU, magnetometer) and GNSS white noise at the profile's reported sigma if ``gnss_noise``.
    """
    rng = np.random.default_rng(seed)
    imu_m = imu_model(IMU_PROFILES["mti_class"])
    gnss_m = gnss_model(GNSS_PROFILES["l1_float"])
    mag_m = mag_model(MAG_PROFILES["mti_mag"])
    R = R_from_euler(np.radians(rpy_deg))
    n = int(round((static_s + accel_s) * rate_hz)) + 1
    t = np.arange(n) / rate_hz
    a_n = np.asarray(accel_n, float)
    tm = np.clip(t - static_s, 0.0, None)
    moving = (t > static_s)[:, None]
    v0 = np.asarray(v0_n, float)
    vel = v0 + np.where(moving, a_n * tm[:, None], 0.0)
    pos = v0 * t[:, None] + np.where(moving, 0.5 * a_n * tm[:, None] ** 2, 0.0)
    w_ie = FRAME.earth_rate_n
    # sample j covers (t[j-1], t[j]]: mean specific force over the interval (v is linear inside it)
    v_mid = vel - 0.5 * np.where(moving, a_n, 0.0) / rate_hz
    p_mid = pos - 0.5 * vel / rate_hz
    f_n = np.where(moving, a_n, 0.0) + 2.0 * np.cross(w_ie, v_mid) - FRAME.gravity_n(p_mid)
    f_b = f_n @ R + np.asarray(accel_bias, float)
    w_b = np.tile(R.T @ w_ie, (n, 1)) + np.asarray(gyro_bias, float)
    if seed is not None:
        f_b = f_b + rng.standard_normal((n, 3)) * np.asarray(imu_m.accel_noise_density) * np.sqrt(rate_hz)
        w_b = w_b + rng.standard_normal((n, 3)) * np.asarray(imu_m.gyro_noise_density) * np.sqrt(rate_hz)
    imu = ImuSamples(t, f_b, w_b)

    step = int(round(rate_hz / gnss_hz))
    gi = np.arange(0, n, step)
    arm = np.asarray(lever_arm, float)
    ant = pos[gi] + R @ arm
    sig = gnss_m.reported_sigma_pos_n()
    if seed is not None and gnss_noise:
        ant = ant + rng.standard_normal(ant.shape) * sig
    lat, lon, h = FRAME.to_geodetic(ant)
    sv = gnss_m.reported_sigma_vel_n()
    gv = vel[gi] + (rng.standard_normal((len(gi), 3)) * sv if (seed is not None and gnss_noise) else 0.0)
    gnss = GnssFixes(t[gi], lat, lon, h, np.tile(sig, (len(gi), 1)), np.full(len(gi), 2), gv,
                     np.tile(sv, (len(gi), 1)))
    mag = None
    if with_mag:
        h_n = reference_field_n_uT(FRAME.lat0_deg, FRAME.lon0_deg, FRAME.h0_m, DATE)
        h_true = exp_so3(np.array([0.0, 0.0, np.radians(declination_error_deg)])) @ h_n
        mi = np.arange(0, n, int(round(rate_hz / 20.0)))
        fb = np.tile(R.T @ h_true, (len(mi), 1)) + np.asarray(mag_bias_uT, float)
        if seed is not None:
            fb = fb + rng.standard_normal(fb.shape) * mag_m.noise_sigma_uT
        mag = MagSamples(t[mi], fb)
    truth = dict(R_nb=R, pos_n=pos, vel_n=vel, accel_bias=np.asarray(accel_bias, float),
                 gyro_bias=np.asarray(gyro_bias, float))
    run = Run(name="synthetic", frame=FRAME, imu=imu, gnss=gnss, imu_model=imu_m, gnss_model=gnss_m,
              mag=mag, mag_model=mag_m if with_mag else None, lever_arm_b_m=arm, date=DATE,
              motion_start_s=static_s if accel_s > 0 else None,
              metadata={"synchronous_clocks": True})      # exact stamps: no time offset to estimate
    return run, truth
