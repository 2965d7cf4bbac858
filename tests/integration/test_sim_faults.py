"""Faults the simulator injects on request: each test checks that the generated data really contain the fault."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import yaml

from skinav_graph.core.errors import ConfigError
from skinav_graph.io import native
from skinav_graph.app.loader import write_run_folder
from skinav_graph.sim import SimulationSettings, build_truth, simulate
from skinav_graph.sim.faults import (REALISTIC_FIELD_OFFSET, GnssStep, GrossFix, ImuGap, MagFieldOffset,
                                     MultipathBurst, StrayStamp, field_elements)

SHORT = SimulationSettings(static_duration_s=60.0, end_static_s=3.0)
EXACT = dataclasses.replace(SHORT, sensor_errors=False)
DEG = np.pi / 180.0


@pytest.fixture(scope="module")
def gs_short():
    return simulate("giant_slalom", seed=3, settings=SHORT)


@pytest.fixture(scope="module")
def gs_exact():
    return simulate("giant_slalom", seed=3, settings=EXACT)


def _with(base, **changes):
    return dataclasses.replace(base, **changes)


# ---- start in motion, turn-on biases, overrides ----------------------------------------------------------------
def test_start_in_motion_without_final_stop_is_the_same_truth_cut_out(gs_exact):
    run = simulate("giant_slalom", seed=3, settings=_with(EXACT, start_in_motion=True, start_in_motion_after_s=8.0,
                                                          final_stop=False))
    ref, full = run.reference, gs_exact.reference
    assert run.imu.t_s[0] == 0.0 and run.motion_start_s == 0.0 and run.motion_end_s == run.imu.t_s[-1]
    shift = 60.0 + 8.0
    k0 = int(round(shift * 100))
    n = len(ref)
    np.testing.assert_allclose(ref.pos_n - ref.pos_n[0], full.pos_n[k0:k0 + n] - full.pos_n[k0], atol=1e-6)
    np.testing.assert_allclose(ref.vel_n, full.vel_n[k0:k0 + n], atol=1e-6)
    np.testing.assert_allclose(run.imu.angular_rate_b, gs_exact.imu.angular_rate_b[k0:k0 + n], atol=1e-9)
    speed = np.linalg.norm(ref.vel_n, axis=1)
    assert speed[0] > 12.0 and speed[-1] > 12.0 and speed.min() > 10.0        # moving from first to last sample
    # no static phase: the gyros turn at the first sample already
    assert np.degrees(np.abs(run.imu.angular_rate_b[:100])).max() > 20.0
    assert run.gnss.t_s[0] == 0.0 and run.gnss.t_s[-1] <= run.imu.t_s[-1]
    rec = run.metadata["faults"]["recording"]
    assert rec["start_in_motion"] and not rec["final_stop"] and rec["speed_at_start_mps"] == pytest.approx(speed[0])
    assert all(0.0 <= t <= run.imu.t_s[-1] for t in run.metadata["truth"]["gate_times_s"])


def test_turn_on_bias_values_and_profile_overrides(gs_exact):
    s = _with(EXACT, turn_on_bias_gyro_dps=(3.0, -3.0, 3.0), turn_on_bias_accel_mps2=(0.5, 0.5, -0.5),
              imu_overrides={"gyro_noise_dps_rthz": 0.1, "gyro_turn_on_bias_dps": 4.0})
    run = simulate("giant_slalom", seed=3, settings=s)
    # error-free otherwise: the samples are the exact ones plus exactly the bias
    n = len(run.imu)
    np.testing.assert_allclose(run.imu.angular_rate_b - gs_exact.imu.angular_rate_b,
                               np.tile([3, -3, 3], (n, 1)) * DEG, atol=1e-15)
    np.testing.assert_allclose(run.imu.specific_force_b - gs_exact.imu.specific_force_b,
                               np.tile([0.5, 0.5, -0.5], (n, 1)), atol=1e-13)
    np.testing.assert_allclose(run.reference.gyro_bias_b[0], np.array([3, -3, 3]) * DEG, atol=1e-15)
    m = run.imu_model          # the model written with the run: overrides, and at least the injected bias
    np.testing.assert_allclose(m.gyro_turn_on_bias_sigma, [4.0 * DEG] * 3)
    np.testing.assert_allclose(m.accel_turn_on_bias_sigma, [0.5] * 3)
    np.testing.assert_allclose(m.gyro_noise_density, [0.1 * DEG] * 3)
    # with sensor errors the values replace the draw; the in-run part stays small
    noisy = simulate("giant_slalom", seed=3, settings=_with(SHORT, turn_on_bias_gyro_dps=(3.0, -3.0, 3.0)))
    np.testing.assert_allclose(noisy.metadata["sensor_truth"]["imu"]["gyro_turn_on_bias"], np.array([3, -3, 3]) * DEG)
    in_run = np.abs(noisy.reference.gyro_bias_b[0] - np.array([3, -3, 3]) * DEG).max()
    assert in_run < 5 * noisy.imu_model.gyro_bias_sigma[0]
    with pytest.raises(ConfigError) as e:
        simulate("giant_slalom", seed=3, settings=_with(EXACT, imu_overrides={"gyro_rang_dps": 100}))
    assert e.value.key_path == "imu_overrides.gyro_rang_dps" and "gyro_range_dps" in str(e.value)


def test_saturation_is_exact_and_counted_per_axis():
    s = _with(SHORT, imu_overrides={"gyro_range_dps": 120.0, "accel_range_mps2": 15.0})
    run = simulate("giant_slalom", seed=3, settings=s)
    w, f = run.imu.angular_rate_b, run.imu.specific_force_b
    assert np.abs(w).max() == 120.0 * DEG and np.abs(f).max() == 15.0
    sat = run.metadata["faults"]["saturation"]
    np.testing.assert_array_equal(sat["gyro_clipped_samples"], (np.abs(w) == 120.0 * DEG).sum(axis=0))
    np.testing.assert_array_equal(sat["accel_clipped_samples"], (np.abs(f) == 15.0).sum(axis=0))
    assert sum(sat["gyro_clipped_samples"]) > 10 and sum(sat["accel_clipped_samples"]) > 10
    assert sat["gyro_range_dps"] == pytest.approx(120.0) and run.imu_model.gyro_range == pytest.approx(120.0 * DEG)
    # imu_saturation: false keeps the full signal; true clips even error-free samples
    free = simulate("giant_slalom", seed=3, settings=_with(s, imu_saturation=False))
    assert np.abs(free.imu.angular_rate_b).max() > 150.0 * DEG and "saturation" not in free.metadata["faults"]
    clipped_exact = simulate("giant_slalom", seed=3, settings=_with(s, sensor_errors=False, imu_saturation=True))
    assert np.abs(clipped_exact.imu.angular_rate_b).max() == 120.0 * DEG


# ---- time offsets, gaps, rate, stray stamp ---------------------------------------------------------------------
def test_magnetometer_measures_at_its_own_clock():
    s = _with(EXACT, imu_time_offset_s=0.02, mag_time_offset_s=-0.05)
    run = simulate("giant_slalom", seed=3, settings=s)
    truth, _ = build_truth("giant_slalom", s)
    h_n = np.asarray(run.metadata["true_field_n_uT"])
    t_true = run.mag.t_s - 0.02 + 0.05
    np.testing.assert_allclose(np.einsum("nij,nj->ni", truth.R_nb(t_true), run.mag_b.field_b_uT),
                               np.broadcast_to(h_n, (len(run.mag), 3)), atol=1e-9)
    np.testing.assert_array_equal(run.mag.t_s, np.arange(len(run.mag)) / 20.0)      # stamps stay on the grid
    # the truth stays on GPS time: the reference is the truth at the stamps
    np.testing.assert_allclose(run.reference.pos_n, truth.pos_n(run.imu.t_s), atol=1e-12)
    off = run.metadata["faults"]["time_offsets"]
    assert off["undo_with_inputs_time_offset_s"] == {"imu": -0.02, "mag": pytest.approx(0.03)}


def test_imu_gaps_are_missing_from_imu_csv_and_the_rest_is_untouched(gs_short, tmp_path):
    gaps = (ImuGap(start_s=10.0, duration_s=0.3), ImuGap(start_s=20.0, duration_s=0.5),
            ImuGap(start_s=30.0, duration_s=2.0))
    run = simulate("giant_slalom", seed=3, settings=_with(SHORT, imu_gaps=gaps, imu_gaps_in_mag=True))
    back = native.read_imu(write_run_folder(tmp_path / "run", run).parent / "imu.csv")
    assert back.equals(run.imu)
    t0 = run.motion_start_s
    for g, rec in zip(gaps, run.metadata["faults"]["imu_gaps"]):
        a, b = t0 + g.start_s, t0 + g.start_s + g.duration_s
        assert not ((back.t_s > a) & (back.t_s <= b)).any()
        assert rec["rows_removed"] == round(g.duration_s * 100)
        k = np.searchsorted(back.t_s, b, side="right")
        assert back.t_s[k] - back.t_s[k - 1] == pytest.approx(g.duration_s + 0.01)
        assert not ((run.mag.t_s > a) & (run.mag.t_s <= b)).any()
    assert len(gs_short.imu) - len(run.imu) == 280
    keep = np.isin(gs_short.imu.t_s, run.imu.t_s)
    np.testing.assert_array_equal(run.imu.angular_rate_b, gs_short.imu.angular_rate_b[keep])   # same draws elsewhere
    assert len(run.reference) == len(gs_short.reference)                                   # the truth is whole
    with pytest.raises(ConfigError) as e:
        simulate("giant_slalom", seed=3, settings=_with(SHORT, imu_gaps=(ImuGap(start_s=500.0, duration_s=1.0),)))
    assert e.value.key_path == "imu_gaps[0]" and "outside the recording" in str(e.value)


def test_rate_mismatch_and_stray_stamp_in_the_file(tmp_path):
    s = _with(EXACT, imu_true_rate_hz=98.0, imu_stray_stamp=StrayStamp(after_motion_s=20.0, stamp_s=1.0e7))
    run = simulate("giant_slalom", seed=3, settings=s)
    np.testing.assert_allclose(np.diff(run.imu.t_s), 1.0 / 98.0, rtol=1e-9)
    assert run.imu_model.rate_hz == 100.0                       # the sensor model keeps the nominal rate
    path = write_run_folder(tmp_path / "run", run)
    assert yaml.safe_load(path.read_text())["sensors"]["imu"]["rate_hz"] == 100.0
    stray = run.metadata["file_faults"]["imu_stray_stamp"]
    assert stray["true_t_s"] == pytest.approx(run.motion_start_s + 20.0, abs=0.006)
    rows = [ln for ln in (path.parent / "imu.csv").read_text().splitlines() if ln and not ln.startswith("#")][1:]
    stamps = np.array([float(r.split(",")[0]) for r in rows])
    assert len(stamps) == len(run.imu) and stamps[stray["index"]] == 1.0e7
    others = np.arange(len(stamps)) != stray["index"]
    np.testing.assert_array_equal(stamps[others], run.imu.t_s[others])
    assert run.imu.t_s[stray["index"]] == stray["true_t_s"]      # the run in memory keeps the true stamp


# ---- GNSS faults ----------------------------------------------------------------------------------------------
def test_gnss_bursts_steps_and_gross_fixes_move_positions_only(gs_short):
    s = _with(SHORT, gnss_multipath_bursts=(MultipathBurst(start_s=15.0, fixes=10, offset_m=8.0, azimuth_deg=90.0),),
              gnss_steps=(GnssStep(start_s=35.0, duration_s=6.0, offset_m=2.0, azimuth_deg=0.0, elevation_deg=30.0),),
              gnss_gross_fixes=(GrossFix(at_s=45.0, offset_m=1.0e6), GrossFix(at_s=50.0, offset_m=1.0e5)))
    run = simulate("giant_slalom", seed=3, settings=s)
    d = run.gnss_pos_n - gs_short.gnss_pos_n
    t = run.gnss.t_s - run.motion_start_s
    burst = (t >= 15.0) & (t < 25.0)
    step = (t >= 35.0) & (t < 41.0)
    assert burst.sum() == 10 and step.sum() == 6
    np.testing.assert_allclose(d[burst], np.tile([0.0, 8.0, 0.0], (10, 1)), atol=1e-6)
    up30 = [2.0 * np.cos(30 * DEG), 0.0, -2.0 * np.sin(30 * DEG)]       # north and 30° up (n is down)
    np.testing.assert_allclose(d[step], np.tile(up30, (6, 1)), atol=1e-6)
    gross = [int(np.argmin(np.abs(t - x))) for x in (45.0, 50.0)]
    np.testing.assert_allclose(np.linalg.norm(d[gross], axis=1), [1.0e6, 1.0e5], rtol=1e-9)
    clean = ~(burst | step)
    clean[gross] = False
    assert np.abs(d[clean]).max() < 1e-6
    # velocities and reported sigmas are what the receiver reports, untouched
    np.testing.assert_array_equal(run.gnss.vel_n, gs_short.gnss.vel_n)
    np.testing.assert_array_equal(run.gnss.sigma_pos_n, gs_short.gnss.sigma_pos_n)
    np.testing.assert_array_equal(run.imu.angular_rate_b, gs_short.imu.angular_rate_b)
    info = run.metadata["faults"]["gnss"]
    assert info["multipath_bursts"][0]["epochs"] == np.flatnonzero(burst).tolist()
    az = [np.degrees(np.arctan2(r["offset_n_m"][1], r["offset_n_m"][0])) for r in info["gross_fixes"]]
    again = simulate("giant_slalom", seed=3, settings=s).metadata["faults"]["gnss"]["gross_fixes"]
    assert [r["offset_n_m"] for r in again] == [r["offset_n_m"] for r in info["gross_fixes"]]   # seeded stream
    assert abs(az[0] - az[1]) > 1e-6                                                        # one draw each


def test_optimistic_receiver_scales_the_correlated_error_only(gs_short):
    run = simulate("giant_slalom", seed=3, settings=_with(SHORT, gnss_correlated_error_scale=3.0))
    truth, _ = build_truth("giant_slalom", SHORT)
    from skinav_graph.sim.gnss import antenna_pos_vel_n
    pos_a, _ = antenna_pos_vel_n(truth, run.gnss.t_s, run.lever_arm_b_m)
    e3, e1 = run.gnss_pos_n - pos_a, gs_short.gnss_pos_n - pos_a
    # error = correlated + white: tripling the correlated part is e3 − e1 = 2·correlated, the white part cancels
    white_h = gs_short.gnss_model.pos_white_h_m
    corr = 0.5 * (e3 - e1)
    assert np.std(e1 - corr, axis=0)[0] == pytest.approx(white_h, rel=0.3)
    np.testing.assert_array_equal(run.gnss.sigma_pos_n, gs_short.gnss.sigma_pos_n)
    assert run.metadata["faults"]["gnss"]["correlated_error_scale"] == 3.0


# ---- magnetic field -------------------------------------------------------------------------------------------
def test_true_field_is_off_wmm_by_the_set_angles_and_magnitude(gs_short):
    run = simulate("giant_slalom", seed=3, settings=_with(EXACT, mag_field_offset=MagFieldOffset(0.5, -0.5, 0.5)))
    truth, _ = build_truth("giant_slalom", EXACT)
    h_true = np.einsum("nij,nj->ni", truth.R_nb(run.mag.t_s), run.mag_b.field_b_uT)   # what the sensor saw, in n
    d, i, f = field_elements(h_true.mean(axis=0))
    d0, i0, f0 = field_elements(np.asarray(run.metadata["reference_field_n_uT"]))     # WMM, what solvers compute
    assert (d - d0, i - i0, f - f0) == (pytest.approx(0.5, abs=1e-9), pytest.approx(-0.5, abs=1e-9),
                                        pytest.approx(0.5, abs=1e-9))
    assert np.ptp(h_true, axis=0).max() < 1e-9
    # the default with sensor errors: the WMM2025 error model's 1-sigma; without: WMM exactly
    mf = gs_short.metadata["faults"]["mag_field"]
    assert (mf["declination_offset_deg"], mf["inclination_offset_deg"], mf["magnitude_offset_uT"]) == (
        pytest.approx(REALISTIC_FIELD_OFFSET.declination_deg), pytest.approx(REALISTIC_FIELD_OFFSET.inclination_deg),
        pytest.approx(REALISTIC_FIELD_OFFSET.magnitude_uT))
    exact = simulate("giant_slalom", seed=3, settings=EXACT).metadata
    assert exact["true_field_n_uT"] == exact["reference_field_n_uT"]
    # local anomalies through the profile overrides
    many = simulate("giant_slalom", seed=3, settings=_with(SHORT, mag_overrides={"disturbance_count": 5,
                                                                                 "disturbance_amplitude_uT": 6.0}))
    assert len(many.metadata["sensor_truth"]["mag"]["disturbance_centres_n"]) == 5
    amps = many.metadata["sensor_truth"]["mag"]["disturbance_amplitudes_uT"]
    np.testing.assert_allclose(np.linalg.norm(amps, axis=1), 6.0)
    yaml.safe_dump(many.metadata)


def test_simulate_command_takes_faults_from_the_settings_file(tmp_path, capsys):
    from skinav_graph.cli import main
    settings = tmp_path / "faults.yaml"
    settings.write_text("static_duration_s: 60\nend_static_s: 3\nimu_time_offset_s: 0.02\n"
                        "imu_gaps: [{start_s: 20, duration_s: 0.5}]\n"
                        "gnss_gross_fixes: [{at_s: 30, offset_m: 1.0e5, azimuth_deg: 0}]\n")
    assert main(["simulate", "--scenario", "slalom", "--seed", "2", "--settings", str(settings),
                 "--out", str(tmp_path / "run")]) == 0
    assert "faults: saturation, time_offsets, imu_gaps, gnss" in capsys.readouterr().err
    meta = yaml.safe_load((tmp_path / "run" / "run.yaml").read_text())["metadata"]
    assert meta["faults"]["imu_gaps"][0]["rows_removed"] == 50
    assert meta["faults"]["gnss"]["gross_fixes"][0]["offset_n_m"] == pytest.approx([1.0e5, 0.0, 0.0])
    settings.write_text("imu_gaps: [{start_s: 20}]\n")
    assert main(["simulate", "--scenario", "slalom", "--settings", str(settings), "--out", str(tmp_path / "r2")]) == 2
    assert "imu_gaps[0].duration_s" in capsys.readouterr().err and not (tmp_path / "r2").exists()
