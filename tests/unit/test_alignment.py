"""Static detection and initial alignment on hand-made runs with exact physics (tests/synthetic_runs.py)."""
import math

import numpy as np
import pytest

from skinav_graph.problem.alignment import AlignmentSettings, align, detect_static, static_intervals, veto_moving_gnss
from skinav_graph.data.samples import ImuSamples
from skinav_graph.core.errors import DataError, SolverError
import dataclasses

from skinav_graph.nav.rotations import R_from_euler, attitude_error_n

from helpers.synthetic_runs import constant_attitude_run

DEG = math.pi / 180.0


def _wobble_imu(seed=0):
    """Static 0–10 s, rotating 10–20 s, static 20–24 s, rotating 24–25 s, static 25–26 s (1 s)."""
    rng = np.random.default_rng(seed)
    t = np.arange(2601) / 100.0
    moving = ((t > 10) & (t <= 20)) | ((t > 24) & (t <= 25))
    w = np.zeros((len(t), 3))
    w[moving, 2] = 1.0 * np.sin(2 * np.pi * t[moving])
    f = np.tile([0.0, 0.0, -9.81], (len(t), 1))
    f[moving, 0] += 2.0 * np.cos(2 * np.pi * t[moving])
    f += rng.standard_normal(f.shape) * 0.03
    w += rng.standard_normal(w.shape) * 0.0087
    return ImuSamples(t, f, w), moving


def test_detect_static_finds_rest_and_drops_short_runs():
    imu, moving = _wobble_imu()
    mask = detect_static(imu, window_s=1.0, min_duration_s=2.0)
    t = imu.t_s
    assert not (mask & moving).any(), "a moving sample was marked static"
    iv = static_intervals(mask, t)
    assert len(iv) == 2                              # the 1 s rest at 25–26 s is dropped
    (a0, b0), (a1, b1) = iv
    # half a window (+ half the 0.1 s smoothing) of margin next to the motion
    assert a0 == 0 and 9.4 <= t[b0 - 1] <= 9.5
    assert 20.5 <= t[a1] <= 20.6 and 23.4 <= t[b1 - 1] <= 23.5


def test_detect_static_ignores_vibration():
    """An idling engine shakes the unit at 15–40 Hz (raw spread 3 °/s, 0.3 m/s²): still at rest."""
    rng = np.random.default_rng(1)
    t = np.arange(3001) / 100.0
    f = np.tile([0.0, 0.0, -9.81], (len(t), 1)) + 0.15 * np.sin(2 * np.pi * 23.0 * t)[:, None] * [1, 1, 1]
    w = np.radians(2.5) * np.column_stack([np.sin(2 * np.pi * 17.0 * t), np.sin(2 * np.pi * 31.0 * t + 1),
                                           np.sin(2 * np.pi * 37.0 * t + 2)])
    imu = ImuSamples(t, f + rng.standard_normal(f.shape) * 0.01, w)
    assert detect_static(imu).all()
    assert not detect_static(imu, smooth_s=0.0).any()


def test_static_intervals_split_at_time_gaps_and_check_shapes():
    t = np.concatenate([np.arange(100) / 100.0, 5.0 + np.arange(100) / 100.0])
    assert static_intervals(np.ones(200, bool), t) == [(0, 100), (100, 200)]
    with pytest.raises(DataError):
        static_intervals(np.ones(3, bool), np.arange(4.0))
    imu, _ = _wobble_imu()
    with pytest.raises(DataError):
        detect_static(imu, window_s=0.0)


def test_noise_free_static_mag_alignment_is_exact():
    R = R_from_euler(np.radians([3.0, -2.0, 140.0]))
    up_b = R.T @ np.array([0.0, 0.0, -1.0])
    run, tr = constant_attitude_run(rpy_deg=(3.0, -2.0, 140.0), gyro_bias=(0.01, -0.02, 0.005),
                                    accel_bias=0.02 * up_b, lever_arm=(-0.15, 0.0, -0.35))
    al = align(run)
    assert al.method == "static_mag" and al.heading_source == "magnetometer" and al.index == 0
    assert np.abs(attitude_error_n(al.R_nb, tr["R_nb"])).max() < 1e-9
    assert np.abs(al.gyro_bias_b - tr["gyro_bias"]).max() < 1e-12
    # the bias along gravity is estimable (here the whole bias is along it)
    assert np.abs(al.accel_bias_b - tr["accel_bias"]).max() < 1e-9
    assert np.abs(al.pos_n).max() < 1e-6 and np.all(al.vel_n == 0)
    assert al.cov0.shape == (15, 15) and np.allclose(al.cov0, al.cov0.T)
    assert np.all(np.linalg.eigvalsh(al.cov0) > 0)
    assert np.allclose(al.cov_nav0, al.cov0[:9, :9]) and np.allclose(al.sigma_bias0 ** 2, np.diag(al.cov0)[9:])


def test_seeded_static_mag_alignment_errors_match_sigmas():
    """Over 40 seeded runs (random biases from the sensor model, mag residual bias, declination error)
    the normalised errors of roll, pitch, heading, gyro bias and vertical accel bias have RMS in [0.5, 1.5]."""
    rng = np.random.default_rng(7)
    z = []
    for seed in range(40):
        ba = rng.standard_normal(3) * 0.0301
        bg = rng.standard_normal(3) * 0.00873
        bm = rng.standard_normal(3) * 0.5
        decl = rng.standard_normal() * 0.5
        rpy = (rng.uniform(-10, 10), rng.uniform(-10, 10), rng.uniform(-180, 180))
        run, tr = constant_attitude_run(rpy_deg=rpy, static_s=30.0, seed=seed, accel_bias=ba, gyro_bias=bg,
                                        mag_bias_uT=bm, declination_error_deg=decl)
        # the hand-made data have neither a gravity anomaly nor scale-factor errors
        run = run.replace(imu_model=dataclasses.replace(run.imu_model, accel_scale_factor_sigma=0.0))
        al = align(run, settings=AlignmentSettings(gravity_sigma_mps2=1e-6))
        phi = attitude_error_n(al.R_nb, tr["R_nb"])
        sig = np.sqrt(np.diag(al.cov0))
        u_b = tr["R_nb"].T @ np.array([0.0, 0.0, -1.0])
        dba_v = (tr["accel_bias"] - al.accel_bias_b) @ u_b
        sig_ba_v = math.sqrt(u_b @ al.cov0[9:12, 9:12] @ u_b)
        z.append(np.concatenate([phi / sig[6:9], (tr["gyro_bias"] - al.gyro_bias_b) / sig[12:15],
                                 [dba_v / sig_ba_v]]))
    rms = np.sqrt(np.mean(np.square(z), axis=0))
    print("normalised RMS roll pitch heading bg_xyz ba_vertical", np.round(rms, 2))
    assert np.all((rms > 0.5) & (rms < 1.5)), rms


def test_tilt_is_correlated_with_horizontal_accel_bias():
    """A horizontal accelerometer bias tilts the static leveling by b/g; cov0 says so (correlation ≈ ±1)."""
    run, tr = constant_attitude_run(rpy_deg=(0.0, 0.0, 0.0), accel_bias=(0.05, 0.0, 0.0))
    al = align(run)
    phi = attitude_error_n(al.R_nb, tr["R_nb"])
    assert abs(phi[1] + 0.05 / 9.80) < 1e-5           # φ_E = -b_N / g: the leveling pitches up by b_x / g
    c = al.cov0[7, 9] / math.sqrt(al.cov0[7, 7] * al.cov0[9, 9])
    assert c < -0.95


def test_static_course_alignment_without_magnetometer():
    heading = 40.0
    c = heading * DEG
    a = np.array([math.cos(c), math.sin(c), 0.1])
    run, tr = constant_attitude_run(rpy_deg=(2.0, 5.0, heading), with_mag=False, static_s=30.0, accel_s=10.0,
                                    accel_n=a, gyro_bias=(0.01, 0.0, -0.01))
    al = align(run)
    assert al.method == "static_course" and al.heading_source == "gnss_course" and al.index == 0
    assert np.abs(attitude_error_n(al.R_nb, tr["R_nb"])).max() < 1e-8
    assert np.abs(al.gyro_bias_b - tr["gyro_bias"]).max() < 1e-12
    # the same run handed over with the magnetometer removed by the pipeline
    run_m, _ = constant_attitude_run(rpy_deg=(2.0, 5.0, heading), static_s=30.0, accel_s=10.0, accel_n=a)
    al_m = align(run_m.replace(mag=None, mag_model=None, mag_calibration=None))
    assert al_m.method == "static_course"
    assert align(run_m, settings=AlignmentSettings(use_magnetometer=False)).method == "static_course"


def test_seeded_static_course_heading_within_sigma():
    z = []
    for seed in range(20):
        heading = -120.0 + 11.0 * seed
        c = heading * DEG
        run, tr = constant_attitude_run(rpy_deg=(2.0, -3.0, heading), with_mag=False, static_s=20.0,
                                        accel_s=6.0, accel_n=(1.5 * math.cos(c), 1.5 * math.sin(c), 0.2), seed=seed)
        al = align(run)
        sig = np.sqrt(np.diag(al.cov0))
        z.append(attitude_error_n(al.R_nb, tr["R_nb"])[2] / sig[8])
    rms = float(np.sqrt(np.mean(np.square(z))))
    # the course offset (5° default) is not simulated here: the errors are smaller than the sigma
    assert 0.1 < rms < 1.5


def test_alignment_in_motion_without_static_phase():
    c = -70.0 * DEG
    a = np.array([0.8 * math.cos(c), 0.8 * math.sin(c), 0.3])
    run, tr = constant_attitude_run(rpy_deg=(4.0, -8.0, -70.0), with_mag=False, static_s=0.0, accel_s=20.0,
                                    accel_n=a, v0_n=5.0 * a / np.linalg.norm(a[:2]), lever_arm=(0.1, 0.0, -0.3))
    al = align(run)        # uniform acceleration looks static to the IMU; the GNSS speed vetoes it
    assert al.method == "gnss_course" and al.static_interval is None
    err = attitude_error_n(al.R_nb, tr["R_nb"])
    assert np.abs(err).max() < 0.1 * DEG
    assert np.abs(al.pos_n - tr["pos_n"][al.index]).max() < 1e-3
    assert np.abs(al.vel_n - tr["vel_n"][al.index]).max() < 1e-3
    sig = np.sqrt(np.diag(al.cov0))
    assert sig[6] > 1.0 * DEG and sig[8] > 5.0 * DEG


def test_veto_moving_gnss_discards_uniform_motion():
    run, _ = constant_attitude_run(static_s=0.0, accel_s=10.0, accel_n=(0.0, 0.0, 0.0), v0_n=(3.0, 0.0, 0.0),
                                   with_mag=False)
    raw = detect_static(run.imu_b)
    assert raw.all()
    assert not veto_moving_gnss(raw, run, 0.5).any()


def test_no_heading_source_raises():
    run, _ = constant_attitude_run(with_mag=False, static_s=20.0)
    with pytest.raises(SolverError, match="course_min_speed_mps"):
        align(run)


@pytest.mark.slow
def test_alignment_on_the_simulators_static_phase():
    """Seeded simulated giant-slalom runs: roll, pitch, heading and gyro bias at the start within 3σ, and
    their normalised errors pooled over five seeds not over-confident."""
    from skinav_graph.sim import simulate
    z = []
    for seed in range(1, 6):
        run = simulate("giant_slalom", seed=seed)
        al = align(run)
        ref = run.reference
        assert al.method == "static_mag" and al.index == 0
        assert run.motion_start_s - 1.0 < run.imu.t_s[al.static_interval[1] - 1] <= run.motion_start_s
        sig = np.sqrt(np.diag(al.cov0))
        e = np.concatenate([attitude_error_n(al.R_nb, ref.R_nb[0]) / sig[6:9],
                            (ref.gyro_bias_b[0] - al.gyro_bias_b) / sig[12:15]])
        assert np.all(np.abs(e) < 3.0), (seed, e)
        z.append(e)
    assert np.sqrt(np.mean(np.square(z))) < 1.5
