"""The simulator: scenario shapes, exact truth, determinism, error statistics, settings errors."""
from __future__ import annotations

import dataclasses
import datetime as dt

import numpy as np
import pytest
import yaml

from skinav_graph.data.samples import Gates
from skinav_graph.nav.earth import LocalFrame
from skinav_graph.core.errors import ConfigError
from skinav_graph.nav.rotations import R_from_euler, exp_so3, log_so3
from skinav_graph.sensors.profiles import GNSS_PROFILES, IMU_PROFILES, gauss_markov_discrete, gnss_model, imu_model
from skinav_graph.core.settings import from_mapping
from skinav_graph.sim import SCENARIOS, SimulationSettings, build_truth, simulate
from skinav_graph.sim.course import smooth_step
from skinav_graph.sim.gnss import antenna_pos_vel_n, synthesize_gnss
from skinav_graph.sim.imu import add_imu_errors, band_limited_noise, gauss_markov
from skinav_graph.sim.simulate import random_streams
from skinav_graph.sim.truth import TruthTrajectory, imu_increments, rates_from_increments

pytestmark = pytest.mark.slow      # simulations and real recordings: seconds each

EXACT = SimulationSettings(sensor_errors=False)


@pytest.fixture(scope="module")
def gs():
    return simulate("giant_slalom", seed=1)


@pytest.fixture(scope="module")
def gs_exact():
    return simulate("giant_slalom", seed=1, settings=EXACT)


@pytest.fixture(scope="module")
def dh_exact():
    return simulate("downhill", seed=1, settings=EXACT)


def _speed(run):
    return np.linalg.norm(run.reference.vel_n, axis=1)


def _course(run):
    """Samples from 10 s after the push-off to the start of the stop."""
    t = run.reference.t_s
    return (t >= run.motion_start_s + 10.0) & (t <= run.metadata["truth"]["stop_start_s"])


# ---- API and settings ----------------------------------------------------------------------------------

def test_scenarios_and_run_fields(gs):
    assert {"giant_slalom", "downhill", "slalom"} <= set(SCENARIOS)
    assert gs.name == "giant_slalom_seed1"
    assert gs.date == dt.date(2026, 2, 15)
    assert gs.frame == LocalFrame(46.30, 7.48, 2200.0)
    assert gs.motion_start_s == 150.0 and gs.motion_end_s == 211.0
    assert gs.epoch_gpst_unix_s == (dt.datetime(2026, 2, 15, 10) - dt.datetime(1970, 1, 1)).total_seconds()
    np.testing.assert_array_equal(gs.lever_arm_b_m, [-0.15, 0.0, -0.35])
    np.testing.assert_array_equal(gs.R_body_imu, np.eye(3))
    assert isinstance(gs.gates, Gates) and len(gs.gates) > 20
    assert gs.mag is not None and gs.mag_model is not None and gs.mag_calibration is not None
    md = gs.metadata
    for key in ("scenario", "seed", "imu_profile", "mag_profile", "gnss_profile", "sensor_errors", "truth"):
        assert key in md
    assert md["simulated"] is True
    assert md["profiles"] == {"imu": "mti_class", "mag": "mti_mag", "gnss": "l1_float"}
    assert (md["scenario"], md["seed"], md["imu_profile"], md["gnss_profile"]) == \
        ("giant_slalom", 1, "mti_class", "l1_float")
    yaml.safe_dump(md)            # plain data: the lead writes it into run.yaml
    # IMU clock: t_j = j / rate; GNSS and magnetometer on integer multiples of their periods.
    np.testing.assert_array_equal(gs.imu.t_s, np.arange(len(gs.imu)) / 100.0)
    np.testing.assert_allclose(gs.gnss.t_s, np.arange(len(gs.gnss)), atol=1e-12)
    np.testing.assert_allclose(gs.mag.t_s, np.arange(len(gs.mag)) / 20.0, atol=1e-12)
    assert gs.gnss.t_s[-1] <= gs.imu.t_s[-1] and gs.mag.t_s[-1] <= gs.imu.t_s[-1]


def test_unknown_scenario_names_key_and_closest():
    with pytest.raises(ConfigError) as e:
        simulate("giant_slalon", seed=1)
    assert e.value.key_path == "scenario" and "giant_slalom" in str(e.value)
    with pytest.raises(ConfigError) as e:
        simulate("downhil")
    assert "downhill" in str(e.value)


@pytest.mark.parametrize("seed", [-1, 1.5, "3", True])
def test_bad_seed(seed):
    with pytest.raises(ConfigError) as e:
        simulate("giant_slalom", seed=seed)
    assert e.value.key_path == "seed"


@pytest.mark.parametrize("changes, key", [
    (dict(static_duration_s=10.0), "static_duration_s"),
    (dict(imu_profile="mti_klass"), "imu_profile"),
    (dict(date="2026-13-01"), "date"),
    (dict(start_time_gpst="25:00"), "start_time_gpst"),
    (dict(speed_scale=5.0), "speed_scale"),
])
def test_bad_settings_raise_config_error_with_key(changes, key):
    with pytest.raises(ConfigError) as e:
        simulate("giant_slalom", seed=1, settings=dataclasses.replace(SimulationSettings(), **changes))
    assert e.value.key_path == key


def test_settings_from_mapping():
    s = from_mapping(SimulationSettings, {"origin": {"lat_deg": 47.0}, "imu_rate_hz": 200, "lever_arm_b_m": [0, 0, -0.3]},
                     key_path="simulation")
    assert s.origin.lat_deg == 47.0 and s.origin.lon_deg == 7.48 and s.imu_rate_hz == 200.0
    assert s.lever_arm_b_m == (0.0, 0.0, -0.3)
    with pytest.raises(ConfigError) as e:
        from_mapping(SimulationSettings, {"imu_profil": "mti_class"}, key_path="simulation")
    assert "imu_profile" in str(e.value)
    with pytest.raises(ConfigError) as e:
        from_mapping(SimulationSettings, {"origin": {"lat_deg": 95.0}}, key_path="simulation")
    assert e.value.key_path == "simulation.origin.lat_deg"


# ---- scenario shapes -----------------------------------------------------------------------------------

def test_giant_slalom_shape(gs_exact):
    run, ref = gs_exact, gs_exact.reference
    t = ref.t_s
    truth = run.metadata["truth"]
    assert t[-1] == pytest.approx(150.0 + 61.0 + 10.0)
    motion = truth["motion_end_s"] - truth["motion_start_s"]
    assert 55.0 <= motion <= 65.0
    # Static phase: no motion at all.
    st = t <= run.motion_start_s
    assert np.abs(ref.vel_n[st]).max() < 1e-12
    assert np.ptp(ref.pos_n[st], axis=0).max() < 1e-12
    assert np.ptp(ref.quat_nb_wxyz[st], axis=0).max() < 1e-12
    # Speed, roll, pitch during the course.
    c = _course(run)
    speed = _speed(run)
    assert 15.0 <= speed[c].min() and speed[c].max() <= 25.0
    eul = np.degrees(ref.euler_rad)
    assert 90.0 <= np.ptp(eul[c, 0]) <= 120.0                 # roll swings ~100° peak to peak
    assert np.ptp(eul[c, 1]) >= 20.0                           # pitch changes by tens of degrees
    assert -75.0 < eul[c, 1].min() and eul[c, 1].max() < 0.0
    # Gates ~25 m apart, alternating sides, a turn every 1.5–2 s.
    gates = run.gates.pos_n
    spacing = np.linalg.norm(np.diff(gates, axis=0), axis=1)
    assert 22.0 <= np.median(spacing) <= 29.0
    t_gate = np.asarray(truth["gate_times_s"])
    assert np.all((np.diff(t_gate) >= 1.5) & (np.diff(t_gate) <= 2.0))
    k = np.searchsorted(t, t_gate)
    v = ref.vel_n[k]
    rel = gates - ref.pos_n[k]
    side = np.sign(v[:, 0] * rel[:, 1] - v[:, 1] * rel[:, 0])   # +1: pole to the right of the skier
    assert np.all(side[1:] == -side[:-1])
    assert np.all(np.linalg.norm(rel[:, :2], axis=1) < 1.5)
    # The pole stands on the snow, ~1 m below the IMU.
    assert np.all(np.abs(rel[:, 2] - 1.0) < 0.2)
    # Heading follows the horizontal velocity within the small offset.
    course_dir = np.arctan2(ref.vel_n[c, 1], ref.vel_n[c, 0])
    off = np.degrees(np.angle(np.exp(1j * (ref.euler_rad[c, 2] - course_dir))))
    assert np.abs(off).max() < 6.0
    # A real slope: ~22° between push-off and stop.
    dp = ref.pos_n[c][-1] - ref.pos_n[c][0]
    assert np.degrees(np.arctan2(dp[2], np.hypot(dp[0], dp[1]))) == pytest.approx(22.0, abs=3.0)
    # Stop, then standing still for end_static_s.
    end = t >= truth["motion_end_s"]
    assert t[-1] - truth["motion_end_s"] == pytest.approx(10.0)
    assert speed[end].max() < 1e-6


def test_downhill_shape_and_jump(dh_exact):
    run, ref = dh_exact, dh_exact.reference
    t = ref.t_s
    truth = run.metadata["truth"]
    assert 60.0 <= truth["motion_end_s"] - truth["motion_start_s"] <= 90.0
    speed = _speed(run)
    fast = (t >= run.motion_start_s + 20.0) & (t <= truth["stop_start_s"])
    assert speed[fast].min() > 30.0
    assert np.median(np.diff(truth["gate_times_s"])) > 3.5           # long turns
    assert speed[t >= truth["motion_end_s"]].max() < 1e-6
    # Jump: ballistic flight with near-zero specific force, then a short high-g landing pulse in range.
    j = truth["jump"]
    assert j["flight_s"] > 0.8 and j["length_m"] > 25.0
    f = np.linalg.norm(run.imu.specific_force_b, axis=1)
    flight = (t > j["takeoff_s"] + 0.1) & (t < j["landing_s"])
    assert f[flight].max() < 0.05
    mid = np.argmin(np.abs(t - (j["takeoff_s"] + 0.5 * j["flight_s"])))
    assert f[mid] < 0.5
    landing = (t >= j["landing_s"]) & (t <= j["landing_end_s"])
    assert 2.0 * 9.81 < f[landing].max() < run.imu_model.accel_range
    # Smooth, resolved transitions: differences shrink with their order (a step in f would give
    # |Δ³f| ≈ 2|Δf|, a kink |Δ³f| ≈ 2|Δ²f|).
    window = (t > j["takeoff_s"] - 1.0) & (t < j["landing_end_s"] + 1.0)
    d1, d2, d3 = (np.abs(np.diff(run.imu.specific_force_b[window], k, axis=0)).max() for k in (1, 2, 3))
    assert d1 < 3.5 and d2 < 0.4 * d1 and d3 < 0.6 * d2
    # Terrain bumps and varied slope show in the vertical specific force away from the jump.
    course = (t > run.motion_start_s + 10) & (t < j["takeoff_s"] - 2)
    assert np.ptp(run.imu.specific_force_b[course, 2]) > 5.0


def test_slalom_shape_and_gyro_saturation():
    run = simulate("slalom", seed=1, settings=dataclasses.replace(SimulationSettings(), static_duration_s=60.0))
    truth = run.metadata["truth"]
    assert 50.0 <= truth["motion_end_s"] - truth["motion_start_s"] <= 60.0
    c = _course(run)
    speed = _speed(run)
    assert 10.0 <= speed[c].min() and speed[c].max() <= 14.0
    assert 0.85 <= truth["turn_period_median_s"] <= 0.95 and 10.0 <= truth["gate_spacing_median_m"] <= 12.0
    lo, median, hi = truth["turn_peak_rate_dps"]            # exact body rates, gate to gate
    assert lo > 240.0 and 300.0 <= median <= 450.0 and hi <= 450.0
    # an MTi-class ±300 °/s gyro saturates in every turn's edge change, at exactly its range
    sat = run.metadata["faults"]["saturation"]
    assert sat["gyro_range_dps"] == 300.0 and sat["gyro_clipped_samples"][0] > 10 * truth["gate_count"] // 2
    assert np.abs(run.imu.angular_rate_b).max() == pytest.approx(np.radians(300.0), abs=1e-15)
    assert sat["accel_clipped_rows"] == 0


def test_landing_saturates_when_harder_than_the_range():
    run = simulate("downhill", seed=1, settings=SimulationSettings(jump_landing_s=0.1))
    rng_ = run.imu_model.accel_range
    assert np.abs(run.imu.specific_force_b).max() == pytest.approx(rng_)
    assert run.metadata["sensor_truth"]["imu"]["accel_saturated_samples"] > 0


# ---- truth and exact IMU -------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def dh_truth():
    truth, design = build_truth("downhill", SimulationSettings(static_duration_s=60.0))
    return truth, design


def test_truth_derivatives_match_finite_differences(dh_truth):
    truth, design = dh_truth
    rng = np.random.default_rng(0)
    t = np.sort(rng.uniform(62.0, 135.0, 200))
    h = 1e-4
    vel_fd = (truth.pos_n(t + h) - truth.pos_n(t - h)) / (2 * h)
    np.testing.assert_allclose(truth.vel_n(t), vel_fd, atol=2e-6)
    acc_fd = (truth.vel_n(t + h) - truth.vel_n(t - h)) / (2 * h)
    np.testing.assert_allclose(truth.acc_n(t), acc_fd, atol=5e-4)
    R0, R1 = truth.R_nb(t - h), truth.R_nb(t + h)
    w_fd = log_so3(np.swapaxes(R0, 1, 2) @ R1) / (2 * h)
    np.testing.assert_allclose(truth.omega_nb_b(t), w_fd, atol=2e-6)
    # Outside the run the skier stands still.
    assert np.all(truth.vel_n(np.array([-1.0, truth.t_last + 1.0])) == 0.0)


def test_imu_increments_against_independent_quadrature(dh_truth):
    """Δv from the fast path (n-frame f, Earth turn) equals a brute-force ∫ R_b0b(τ) f_b(τ) dτ."""
    truth, design = dh_truth
    rate = 100.0
    j_takeoff = design.info["jump"]["takeoff_s"]
    landing = design.info["jump"]["landing_s"] + 0.2
    blocks = [np.arange(k0 - 1, k0 + 6) / rate for k0 in (8000, round(j_takeoff * rate) - 3, round(landing * rate) - 3)]
    pairs = [imu_increments(truth, b, 4) for b in blocks]       # sample 0 of a block is not used
    t = np.concatenate([b[1:] for b in blocks])
    dtheta = np.concatenate([p[0][1:] for p in pairs])
    dv = np.concatenate([p[1][1:] for p in pairs])
    x, w = np.polynomial.legendre.leggauss(40)
    w_ie = truth.frame.earth_rate_n
    for k, t1 in enumerate(t):
        t0 = t1 - 0.01
        R_ib0 = exp_so3(w_ie * t0) @ truth.R_nb(t0)
        total = np.zeros(3)
        for a in np.linspace(t0, t1, 5)[:-1]:            # the 4 spline pieces of the interval
            b = a + 0.0025
            tau = 0.5 * (a + b) + 0.5 * (b - a) * x
            R_ib = exp_so3(w_ie[None, :] * tau[:, None]) @ truth.R_nb(tau)
            fb = truth.specific_force_b(tau)
            total += 0.5 * (b - a) * np.einsum("q,qij,qj->i", w, R_ib0.T[None] @ R_ib, fb)
        np.testing.assert_allclose(dv[k], total, atol=1e-13, rtol=1e-11)
        R_ib1 = exp_so3(w_ie * t1) @ truth.R_nb(t1)
        np.testing.assert_allclose(dtheta[k], log_so3(R_ib0.T @ R_ib1), atol=1e-14)


def test_rates_reproduce_the_increments():
    rng = np.random.default_rng(1)
    dtheta = rng.normal(0, 0.03, (50, 3))
    dv = rng.normal(0, 0.2, (50, 3))
    dt_ = np.full(50, 0.01)
    f, w = rates_from_increments(dtheta, dv, dt_)
    np.testing.assert_allclose(w * 0.01, dtheta, atol=1e-15)
    from skinav_graph.nav.rotations import left_jacobian_so3
    np.testing.assert_allclose(np.einsum("nij,nj->ni", left_jacobian_so3(w * 0.01), f * 0.01), dv, atol=1e-15)


def test_smooth_step_is_flat_outside_and_monotone():
    x = np.linspace(-0.5, 1.5, 2001)
    s = smooth_step(x)
    assert np.all(s[x <= 0] == 0.0) and np.all(s[x >= 1] == 1.0)
    assert np.all(np.diff(s) >= 0.0) and smooth_step(0.5) == pytest.approx(0.5)


def test_error_free_gnss_and_magnetometer_are_exact(gs_exact):
    run = gs_exact
    truth, _ = build_truth("giant_slalom", EXACT)
    pos_a, vel_a = antenna_pos_vel_n(truth, run.gnss.t_s, run.lever_arm_b_m)
    np.testing.assert_allclose(run.gnss_pos_n, pos_a, atol=1e-6)
    np.testing.assert_allclose(run.gnss.vel_n, vel_a, atol=1e-12)
    # Antenna velocity = derivative of the antenna position (lever-arm term included).
    h = 1e-4
    fd = (antenna_pos_vel_n(truth, run.gnss.t_s + h, run.lever_arm_b_m)[0]
          - antenna_pos_vel_n(truth, run.gnss.t_s - h, run.lever_arm_b_m)[0]) / (2 * h)
    np.testing.assert_allclose(vel_a, fd, atol=1e-5)
    assert np.abs(run.reference.accel_bias_b).max() == 0.0 and np.abs(run.reference.gyro_bias_b).max() == 0.0
    np.testing.assert_array_equal(run.gnss.sigma_pos_n[0], run.gnss_model.reported_sigma_pos_n())
    np.testing.assert_array_equal(run.gnss.sigma_vel_n[0], run.gnss_model.reported_sigma_vel_n())
    assert np.all(run.gnss.quality == 2)
    # Magnetometer: exactly the WMM field rotated into the body.
    h_n = np.asarray(run.metadata["reference_field_n_uT"])
    R = truth.R_nb(run.mag.t_s)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", R, run.mag_b.field_b_uT), np.broadcast_to(h_n, (len(R), 3)),
                               atol=1e-9)
    assert 45.0 < np.linalg.norm(h_n) < 50.0 and h_n[2] > 0         # Valais: ~48 µT, dipping down


# ---- determinism and random streams --------------------------------------------------------------------

def _assert_runs_identical(a, b):
    assert a.equals(b)
    np.testing.assert_array_equal(a.imu.specific_force_b, b.imu.specific_force_b)
    np.testing.assert_array_equal(a.imu.angular_rate_b, b.imu.angular_rate_b)
    np.testing.assert_array_equal(a.gnss.lat_deg, b.gnss.lat_deg)
    np.testing.assert_array_equal(a.mag.field_b_uT, b.mag.field_b_uT)


def test_same_seed_bit_identical_other_seed_different(gs):
    _assert_runs_identical(gs, simulate("giant_slalom", seed=1))
    other = simulate("giant_slalom", seed=2)
    assert not np.array_equal(other.imu.angular_rate_b, gs.imu.angular_rate_b)
    assert not np.array_equal(other.gnss.lat_deg, gs.gnss.lat_deg)
    assert not np.array_equal(other.mag.field_b_uT, gs.mag.field_b_uT)
    for name in ("t_s", "pos_n", "vel_n", "quat_nb_wxyz"):          # the truth does not depend on the seed
        np.testing.assert_array_equal(getattr(other.reference, name), getattr(gs.reference, name))
    assert not np.array_equal(other.reference.gyro_bias_b, gs.reference.gyro_bias_b)
    assert other.name == "giant_slalom_seed2"


def test_switching_one_source_keeps_the_others(gs):
    s = dataclasses.replace(SimulationSettings(), gnss_outliers=True, gnss_outlier_probability=0.1)
    out = simulate("giant_slalom", seed=1, settings=s)
    np.testing.assert_array_equal(out.imu.angular_rate_b, gs.imu.angular_rate_b)
    np.testing.assert_array_equal(out.mag.field_b_uT, gs.mag.field_b_uT)
    epochs = np.asarray(out.metadata["sensor_truth"]["gnss"]["outlier_epochs"], int)
    assert 8 <= len(epochs) <= 40
    assert out.gnss_model.outlier_probability == 0.1 and gs.gnss_model.outlier_probability == 0.0
    d = np.linalg.norm(out.gnss_pos_n - gs.gnss_pos_n, axis=1)
    clean = np.setdiff1d(np.arange(len(d)), epochs)
    assert d[clean].max() < 1e-6 and np.median(d[epochs]) > 5.0
    np.testing.assert_array_equal(out.gnss.vel_n, gs.gnss.vel_n)
    no_mag = simulate("giant_slalom", seed=1, settings=dataclasses.replace(SimulationSettings(), with_magnetometer=False))
    assert no_mag.mag is None and no_mag.mag_model is None and no_mag.mag_calibration is None
    np.testing.assert_array_equal(no_mag.imu.specific_force_b, gs.imu.specific_force_b)
    np.testing.assert_array_equal(no_mag.gnss.lat_deg, gs.gnss.lat_deg)


# ---- error statistics ----------------------------------------------------------------------------------

def test_imu_white_noise_and_in_run_bias(gs, gs_exact):
    m = gs.imu_model
    ref = gs.reference
    st = ref.t_s < gs.motion_start_s
    for meas, exact, bias, density, gm_sigma, gm_tau in (
            (gs.imu.specific_force_b, gs_exact.imu.specific_force_b, ref.accel_bias_b, m.accel_noise_density,
             m.accel_bias_sigma, m.accel_bias_tau_s),
            (gs.imu.angular_rate_b, gs_exact.imu.angular_rate_b, ref.gyro_bias_b, m.gyro_noise_density,
             m.gyro_bias_sigma, m.gyro_bias_tau_s)):
        resid = meas - exact - bias
        density, gm_sigma, gm_tau = (np.broadcast_to(x, 3) for x in (density, gm_sigma, gm_tau))
        np.testing.assert_allclose(resid[st].std(axis=0), density * np.sqrt(m.rate_hz), rtol=0.03)
        # In-run part of the bias: Gauss–Markov increments of the exact discrete size.
        phi, sigma_w = gauss_markov_discrete(gm_sigma, gm_tau, 1.0 / m.rate_hz)
        innov = bias[1:] - phi * bias[:-1] - (1 - phi) * bias[0]    # turn-on part is constant
        np.testing.assert_allclose(innov.std(axis=0), sigma_w, rtol=0.03)
    turn_on = np.asarray(gs.metadata["sensor_truth"]["imu"]["gyro_turn_on_bias"])
    assert np.abs(ref.gyro_bias_b[0] - turn_on).max() < 5 * np.max(m.gyro_bias_sigma)


def test_vibration_only_while_moving_and_scaled_with_speed(gs, gs_exact):
    m = gs.imu_model
    ref = gs.reference
    resid = gs.imu.specific_force_b - gs_exact.imu.specific_force_b - ref.accel_bias_b
    c = _course(gs)
    speed = _speed(gs)[c]
    white = np.broadcast_to(m.accel_noise_density, 3) * np.sqrt(m.rate_hz)
    expected = white[None, :] ** 2 + (m.vibration_accel_rms * speed / 20.0)[:, None] ** 2
    ratio = (resid[c] ** 2).mean(axis=0) / expected.mean(axis=0)
    np.testing.assert_allclose(ratio, 1.0, atol=0.1)


def test_error_sources_draws_have_their_sigmas():
    model = imu_model(IMU_PROFILES["mti_class"])
    scale, turn_on = [], []
    for seed in range(300):
        e = add_imu_errors(model, np.zeros((4, 3)), np.zeros((4, 3)), np.zeros(4), random_streams(seed))
        scale.append(e["gyro"]["scale_factor"])
        turn_on.append(e["accel"]["turn_on_bias"])
    np.testing.assert_allclose(np.std(scale, axis=0), model.gyro_scale_factor_sigma, rtol=0.15)
    np.testing.assert_allclose(np.std(turn_on, axis=0), model.accel_turn_on_bias_sigma, rtol=0.15)


def test_gauss_markov_and_band_limited_noise():
    rng = np.random.default_rng(3)
    x = gauss_markov(rng, 400_000, [2.0, 0.5], [50.0, 200.0], 1.0)
    np.testing.assert_allclose(x.std(axis=0), [2.0, 0.5], rtol=0.05)
    lag1 = [np.corrcoef(x[1:, i], x[:-1, i])[0, 1] for i in range(2)]
    np.testing.assert_allclose(lag1, np.exp(-1.0 / np.array([50.0, 200.0])), atol=2e-3)
    v = band_limited_noise(np.random.default_rng(4), 100_000, 100.0, (5.0, 50.0))
    np.testing.assert_allclose(v.std(axis=0), 1.0, rtol=0.02)
    P = np.abs(np.fft.rfft(v, axis=0)) ** 2
    f = np.fft.rfftfreq(len(v), 0.01)
    assert P[f < 5.0].sum() / P.sum() < 1e-12


def test_gnss_errors_match_the_model_on_a_long_static_run():
    frame = LocalFrame(46.3, 7.48, 2200.0)
    t = np.linspace(0.0, 40_000.0, 11)
    truth = TruthTrajectory(frame, t, np.zeros((11, 3)), np.tile([0.1, -0.2, 2.0], (11, 1)))
    model = dataclasses.replace(gnss_model(GNSS_PROFILES["l1_float"]), outlier_probability=0.02)
    fixes, info = synthesize_gnss(model, truth, frame, np.array([-0.15, 0.0, -0.35]), 2, True, random_streams(9))
    pos_a, vel_a = antenna_pos_vel_n(truth, fixes.t_s, np.array([-0.15, 0.0, -0.35]))
    err = fixes.pos_n(frame) - pos_a
    out = np.zeros(len(err), bool)
    out[info["outlier_epochs"]] = True
    assert out.mean() == pytest.approx(0.02, abs=0.003)
    np.testing.assert_allclose(err[~out].std(axis=0), model.reported_sigma_pos_n(), rtol=0.06)
    np.testing.assert_allclose(err[out].std(axis=0), model.outlier_sigma_m, rtol=0.15)
    np.testing.assert_allclose((fixes.vel_n - vel_a).std(axis=0), model.reported_sigma_vel_n(), rtol=0.03)
    # Time-correlated, not white: neighbouring epochs share the Gauss–Markov part.
    gm = err[~out][:, 0]
    rho = np.corrcoef(gm[1:], gm[:-1])[0, 1]
    expected = np.exp(-1.0 / model.pos_tau_s) * model.pos_sigma_h_m**2 / model.reported_sigma_pos_n()[0] ** 2
    assert rho == pytest.approx(expected, abs=0.03)


def test_magnetometer_calibrated_field_and_residual(gs, gs_exact):
    h_n = np.asarray(gs.metadata["reference_field_n_uT"])
    m = gs.mag_model
    resid = gs.mag_b.field_b_uT - gs_exact.mag_b.field_b_uT
    truth, _ = build_truth("giant_slalom")
    p = truth.pos_n(gs.mag.t_s)
    centres = np.asarray(gs.metadata["sensor_truth"]["mag"]["disturbance_centres_n"])
    assert len(centres) == m.disturbance_count
    dist = np.min(np.linalg.norm(p[:, None, :] - centres[None], axis=2), axis=1)
    far = dist > 4.0 * m.disturbance_length_m
    # Calibrated magnitude matches WMM; the residual bias is of order residual_bias_sigma_uT.
    assert np.linalg.norm(gs.mag_b.field_b_uT[far], axis=1).mean() == pytest.approx(np.linalg.norm(h_n), abs=1.5)
    assert np.abs(resid[far].mean(axis=0)).max() < 4.0 * m.residual_bias_sigma_uT
    assert m.noise_sigma_uT * 0.9 < resid[far].std(axis=0).min() and resid[far].std(axis=0).max() < 0.6
    # Near an anomaly the field is visibly disturbed.
    near = dist < m.disturbance_length_m
    assert near.any() and np.linalg.norm(resid[near], axis=1).max() > 0.3 * m.disturbance_amplitude_uT
    # Raw samples carry the hard iron (several µT) that the calibration removes.
    raw_minus = gs.mag.field_b_uT - gs_exact.mag.field_b_uT
    hard = np.asarray(gs.metadata["sensor_truth"]["mag"]["hard_iron_uT"])
    assert np.linalg.norm(hard) > 2.0
    assert np.linalg.norm(np.median(raw_minus, axis=0) - hard) < 0.25 * np.linalg.norm(hard) + 2.0


# ---- mounting, rates, profiles -------------------------------------------------------------------------

def test_mounting_rotates_sensor_axes_only(gs_exact):
    rpy = (5.0, -3.0, 90.0)
    R = R_from_euler(np.radians(rpy))
    ex = simulate("giant_slalom", seed=1, settings=dataclasses.replace(EXACT, imu_mounting_rpy_deg=rpy))
    np.testing.assert_allclose(ex.R_body_imu, R, atol=1e-15)
    assert np.abs(ex.imu.specific_force_b - gs_exact.imu.specific_force_b).max() > 1.0
    np.testing.assert_allclose(ex.imu_b.specific_force_b, gs_exact.imu.specific_force_b, atol=1e-12)
    np.testing.assert_allclose(ex.imu_b.angular_rate_b, gs_exact.imu.angular_rate_b, atol=1e-14)
    np.testing.assert_allclose(ex.mag_b.field_b_uT, gs_exact.mag_b.field_b_uT, atol=1e-11)
    # With errors, the reference biases are the sensor biases expressed in the body frame.
    noisy = simulate("giant_slalom", seed=1, settings=dataclasses.replace(SimulationSettings(), imu_mounting_rpy_deg=rpy))
    st = noisy.imu.t_s < noisy.motion_start_s
    ra = noisy.imu_b.specific_force_b - gs_exact.imu.specific_force_b - noisy.reference.accel_bias_b
    rg = noisy.imu_b.angular_rate_b - gs_exact.imu.angular_rate_b - noisy.reference.gyro_bias_b
    assert np.abs(ra[st].mean(axis=0)).max() < 0.01               # scale factor × g at most
    assert np.abs(rg[st].mean(axis=0)).max() < 3e-4
    assert np.abs(noisy.reference.gyro_bias_b[0]).max() > 1e-3    # the bias itself is much larger


def test_rate_overrides_and_profile_quality():
    s = dataclasses.replace(EXACT, static_duration_s=60.0, imu_rate_hz=200.0, gnss_rate_hz=5.0, mag_rate_hz=50.0,
                            gnss_profile="rtk_fix")
    run = simulate("giant_slalom", seed=1, settings=s)
    assert run.imu_model.rate_hz == 200.0 and run.gnss_model.rate_hz == 5.0 and run.mag_model.rate_hz == 50.0
    np.testing.assert_array_equal(run.imu.t_s, np.arange(len(run.imu)) / 200.0)
    assert len(run.imu) == 131 * 200 + 1
    np.testing.assert_allclose(np.diff(run.gnss.t_s), 0.2, atol=1e-12)
    np.testing.assert_allclose(np.diff(run.mag.t_s), 0.02, atol=1e-12)
    assert np.all(run.gnss.quality == 1)
    assert run.metadata["gnss_profile"] == "rtk_fix"


@pytest.mark.parametrize("speed_scale, slope_deg", [(0.6, 8.0), (1.3, 35.0)])
def test_shape_knobs_at_their_limits_still_give_a_flyable_downhill(speed_scale, slope_deg):
    s = dataclasses.replace(EXACT, static_duration_s=60.0, speed_scale=speed_scale, slope_deg=slope_deg)
    run = simulate("downhill", seed=1, settings=s)
    j = run.metadata["truth"]["jump"]
    assert j["takeoff_speed_mps"] == pytest.approx(33.0 * speed_scale)
    assert j["flight_s"] > 0.5 and j["flight_specific_force_max_mps2"] < 0.05
    assert run.metadata["truth"]["speed_max_mps"] > 20.0 * speed_scale
    dp = run.reference.pos_n[-1] - run.reference.pos_n[0]
    assert dp[2] > 0.0                                        # downhill all the same
