"""Separate loggers (skinav_graph.problem.clock_alignment): the IMU clock's offset found over an hour from the turns
both sensors see, the drift over a day, too little motion and ambiguous alignments stopped with one line, and a
device-relative Xsens export solved with absolute GNSS without an epoch."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from skinav_graph.cli import main
from skinav_graph.data.samples import GnssFixes, ImuSamples
from skinav_graph.models.timing import CoarseClockSettings
from skinav_graph.nav.rotations import log_so3
from skinav_graph.problem.clock_alignment import (ClockAlignmentError, TurnSignalAccumulator, align_clocks,
                                                  find_clock_alignment, gnss_acceleration, gnss_course,
                                                  heading_rate)
from skinav_graph.sim import SimulationSettings, simulate
from skinav_graph.sim.simulate import build_truth, clock_offset_parts
from skinav_graph.sim.truth import imu_increments, rates_from_increments

from helpers.logger_files import write_xsens_export, write_rtklib_pos

SHORT = dict(static_duration_s=60.0, end_static_s=3.0)
COARSE = CoarseClockSettings()


def _sim(scenario, seed, offset=0.0, drift=0.0, errors=True):
    return simulate(scenario, seed=seed, settings=SimulationSettings(**SHORT, imu_time_offset_s=offset,
                                                                      imu_clock_drift_ppm=drift,
                                                                      sensor_errors=errors))


def test_the_simulated_logger_samples_on_its_own_clock():
    """A sample stamped τ holds the exact mean rates over the true interval ending at GPS time
    (τ − offset) / (1 + drift): the whole seconds of a large offset on the stamps, the rest in the truth grid."""
    off, ppm = 1800.3, 200.0
    run = _sim("giant_slalom", 1, off, ppm, errors=False)
    settings = SimulationSettings(**SHORT, imu_time_offset_s=off, imu_clock_drift_ppm=ppm, sensor_errors=False)
    truth, _ = build_truth("giant_slalom", settings)
    assert clock_offset_parts(off) == (1800.0, pytest.approx(0.3))
    assert run.imu.t_s[0] == 1800.0 and not run.metadata["synchronous_clocks"]
    k = slice(100, len(run.imu.t_s) - 100)
    t_end = (run.imu.t_s[k] - off) / (1.0 + ppm * 1e-6)
    t = np.concatenate([[t_end[0] - 0.01 / (1.0 + ppm * 1e-6)], t_end])
    dtheta, dv = imu_increments(truth, t, 8)
    f, w = rates_from_increments(dtheta[1:], dv[1:], np.diff(t))
    assert np.abs(w - run.imu.angular_rate_b[k]).max() < 1e-6
    assert np.abs(f - run.imu.specific_force_b[k]).max() < 1e-4
    assert run.metadata["faults"]["time_offsets"]["imu_clock_drift_ppm"] == ppm


def test_the_heading_rate_is_the_euler_heading_rate_whatever_the_pitch():
    """On a downhill (body pitched −50°, roll swinging with every turn) the rate of the forward axis' azimuth is the
    Euler heading rate; the vertical component of ω is not (it holds the roll rate times sin θ)."""
    run = _sim("downhill", 1, errors=False)
    imu, ref = run.imu_b, run.reference
    bin_s = 0.02
    acc = TurnSignalAccumulator(bin_s)
    acc.add(imu.t_s, imu.specific_force_b, imu.angular_rate_b)
    sig = acc.result()
    tc = (sig.first_bin + np.arange(len(sig)) + 0.5) * bin_s
    heading = np.unwrap(ref.euler_rad[:, 2])
    truth = np.gradient(heading, ref.t_s)
    moving = (tc > run.motion_start_s + 5.0) & (tc < run.motion_end_s - 5.0)
    ours = sig.turn_rate[moving]
    expected = np.interp(tc[moving] - 0.005, ref.t_s, truth)        # samples cover (t − 10 ms, t]
    err = ours - expected
    scale = np.sqrt(np.mean(expected**2))
    assert np.sqrt(np.mean(err**2)) < 0.15 * scale        # 12 % measured: the vertical from the mean specific force
    down = np.einsum("nji,j->ni", ref.R_nb, [0.0, 0.0, 1.0])             # vertical in body axes
    vertical_rate = np.einsum("ni,ni->n", imu.angular_rate_b, down)
    vr = np.interp(tc[moving], ref.t_s, vertical_rate)
    assert np.sqrt(np.mean((vr - expected) ** 2)) > 1.5 * scale          # 2.1× the signal measured
    # the bins of a stream cut anywhere give the same signal
    acc2 = TurnSignalAccumulator(bin_s)
    for part in np.array_split(np.arange(len(imu.t_s)), 7):
        acc2.add(imu.t_s[part], imu.specific_force_b[part], imu.angular_rate_b[part])
    np.testing.assert_allclose(acc2.result().turn_rate, sig.turn_rate, rtol=0, atol=1e-12, equal_nan=True)
    assert heading_rate(np.tile([0.0, 0.0, -9.8], (5, 1)), np.zeros((5, 3)), 0.02).tolist() == [0.0] * 5


@pytest.mark.parametrize("scenario, seed, offset, drift", [("giant_slalom", 2, 93.0, 30.0),
                                                           ("downhill", 3, -1800.0, 100.0),
                                                           ("giant_slalom", 4, 0.3, 0.0)])
def test_the_offset_is_found_within_an_hour(scenario, seed, offset, drift):
    run = _sim(scenario, seed, offset, drift)
    a = align_clocks(run.imu_b, run.gnss, run.frame, COARSE, lever_arm_b_m=run.lever_arm_b_m)
    t_mid = 0.5 * (run.gnss.t_s[0] + run.gnss.t_s[-1])
    err = a.offset_at(t_mid) - (offset + drift * 1e-6 * t_mid)
    # the last stage on the fixes' accelerations: within the fine estimate's reach, inside its σ
    assert [st.signal for st in a.stretches] == ["acceleration"] and a.course == "position"
    assert abs(err) < 0.06 and abs(err) < 3.0 * a.offset_sigma_s, (err, a.offset_sigma_s)
    assert a.correlation > 0.85 and not a.drift_estimated and a.drift_ppm == 0.0
    assert abs(a.envelope_offset_s - offset) < 2.0
    # stamps back on GPS time
    np.testing.assert_allclose(a.gps_time(a.stamp(np.array([0.0, 50.0]))), [0.0, 50.0], atol=1e-9)


def test_a_known_drift_is_taken_out_and_a_search_range_is_honoured():
    run = _sim("giant_slalom", 5, 120.0, 100.0)
    a = align_clocks(run.imu_b, run.gnss, run.frame, dataclasses.replace(COARSE, drift_ppm=100.0),
                     lever_arm_b_m=run.lever_arm_b_m)
    assert a.drift_ppm == 100.0 and abs(a.offset_s - 120.0) < 0.06
    with pytest.raises(ClockAlignmentError, match=r"range_s"):
        align_clocks(run.imu_b, run.gnss, run.frame, COARSE, search_s=(-60.0, 60.0))


def _cut(run, seconds_after_push_off, offset=0.0):
    cut = run.motion_start_s + seconds_after_push_off
    keep = run.imu.t_s <= cut + offset
    imu = ImuSamples(run.imu.t_s[keep], run.imu.specific_force_b[keep], run.imu.angular_rate_b[keep])
    return imu, run.gnss.select(run.gnss.t_s <= cut)


def test_too_little_motion_stops_with_one_line_naming_what_to_set():
    run = _sim("giant_slalom", 6)
    imu, gnss = _cut(run, 6.0)          # straight push-off: no turn yet
    with pytest.raises(ClockAlignmentError) as e:
        align_clocks(imu, gnss, run.frame, COARSE)
    msg = str(e.value)
    assert "too little motion" in msg and "model.time_offset.coarse.min_turning_deg" in msg and "\n" not in msg
    assert "inputs.imu.time_offset_s" in msg and "search: false" in msg


def test_two_runs_that_fit_alike_are_ambiguous():
    """The IMU record holds the same run twice (a logger left on through two identical descents) and the GNSS one:
    both placements explain the turns alike — it stops naming both, never picks one."""
    run = _sim("giant_slalom", 7)
    imu = run.imu_b
    d = float(imu.t_s[-1] - imu.t_s[0]) + 0.01
    twice = ImuSamples(np.concatenate([imu.t_s, imu.t_s + d]) + 500.0, np.vstack([imu.specific_force_b] * 2),
                       np.vstack([imu.angular_rate_b] * 2))
    with pytest.raises(ClockAlignmentError) as e:
        align_clocks(twice, run.gnss, run.frame, COARSE)
    (o1, _), (o2, _) = e.value.candidates
    assert sorted([round(o1), round(o2)]) == [500, round(500 + d)] and "ambiguous" in str(e.value)
    assert "model.time_offset.coarse.range_s" in str(e.value) and "\n" not in str(e.value)
    # one of the two at the stamps as read: the stamps' claim decides between placements that fit alike
    at_stamps = twice.shifted(-500.0)
    a = align_clocks(at_stamps, run.gnss, run.frame, COARSE, lever_arm_b_m=run.lever_arm_b_m)
    assert abs(a.offset_s) < 0.03


def test_the_drift_of_a_day_is_estimated_from_its_runs():
    """Four runs over 45 minutes with the logger 1,800 s off and 100 ppm fast: the offset and the drift."""
    from skinav_graph.sim.day import DaySimulationSettings, simulate_day
    day = simulate_day(DaySimulationSettings(runs=4, queue_jitter_s=40.0, duration_h=0.75, simulation=SimulationSettings(
        imu_time_offset_s=1800.0, imu_clock_drift_ppm=100.0)), seed=3)
    acc = TurnSignalAccumulator(0.05, lever_arm_b_m=day.lever_arm_b_m)
    g_t, g_p, g_v = [], [], []
    for c in day.chunks():
        acc.add(c.imu_t_s, c.specific_force_s, c.angular_rate_s)
        g_t.append(c.gnss_t_s), g_p.append(c.gnss_pos_n), g_v.append(c.gnss_vel_n)
    t, pos, vel = np.concatenate(g_t), np.vstack(g_p), np.vstack(g_v)
    lat, lon, h = day.frame.to_geodetic(pos)
    n = len(t)
    gnss = GnssFixes(t, lat, lon, h, np.full((n, 3), 0.3), np.full(n, 2), vel, np.full((n, 3), 0.05))
    sig = acc.result()
    a = find_clock_alignment(sig, gnss_course(gnss, day.frame, 1.0), COARSE,
                             (sig.span_s[0] - t[-1], sig.span_s[1] - t[0]), gnss_acceleration(gnss, day.frame, 1.0))
    assert a.drift_estimated and len(a.stretches) == 4 and {st.signal for st in a.stretches} == {"acceleration"}
    assert abs(a.drift_ppm - 100.0) < max(3.0 * a.drift_sigma_ppm, 10.0), (a.drift_ppm, a.drift_sigma_ppm)
    assert abs(a.drift_sigma_ppm) < 30.0
    for s in a.stretches:       # every run's offset on the line, within the coarse reach
        tm = 0.5 * (s.t0_s + s.t1_s)
        assert abs(a.offset_at(tm) - (1800.0 + 1e-4 * tm)) < 0.06


def test_a_device_relative_xsens_export_solves_with_absolute_gnss_without_an_epoch(tmp_path):
    """The IMU as an MT Manager export (PacketCounter only, no UTC), 93 s late and 30 ppm fast on its own clock,
    the GNSS as an RTKLIB .pos on GPS time, no epoch given: the loader places the IMU, the alignment finds it, the
    fine estimate the rest; the solution is as good as the same run's with its clock known."""
    from skinav_graph.app.config import dump_yaml
    from skinav_graph.app.loader import run_config_mapping
    from skinav_graph.app.pipeline import solve_config
    from skinav_graph.evaluate import evaluate
    off, ppm = 93.0, 30.0
    run = _sim("giant_slalom", 8, off, ppm)
    write_xsens_export(tmp_path / "MT_logger.txt", run.imu, run.mag, counter_start=40_000)
    write_rtklib_pos(tmp_path / "rover.pos", run.gnss, run.epoch_gpst_unix_s)
    m = run_config_mapping(run, solve={"solvers": ["graph_batch"]})
    m.pop("epoch_gpst_unix_s")
    m.pop("metadata")                      # a real logger: nothing declared
    m.pop("motion")
    m["inputs"] = {"imu": {"file": "MT_logger.txt", "format": "csv", "mapping": "xsens_mt_manager"},
                   "gnss": {"file": "rover.pos", "format": "rtklib_pos"}}
    m["output"] = {"dir": "out", "report": False}
    m["sensors"]["imu"]["rate_hz"] = 100.0
    (tmp_path / "run.yaml").write_text(dump_yaml(m))
    res = solve_config(tmp_path / "run.yaml")
    clock = res.run.metadata["clock_alignment"]
    cal = next(iter(res.outputs.values())).stats.calibration
    # the IMU's first stamp was put at the first fix: the offset found is relative to that placement
    out = next(iter(res.outputs.values()))
    assert out.quality.verdict != "failed" and clock["correlation"] > 0.95
    ev = evaluate(out.trajectory, run.reference, estimate_boresight=False,
                  motion_window=(run.motion_start_s, run.motion_end_s))
    known = dataclasses.replace(run.imu, t_s=(run.imu.t_s - off) / (1 + ppm * 1e-6))
    from skinav_graph.app.config import config_from_dict
    from skinav_graph.app.pipeline import prepare
    from skinav_graph.solvers.registry import run_solver
    ref_run = run.replace(imu=known, mag=None, mag_model=None, mag_calibration=None,
                          metadata={**run.metadata, "synchronous_clocks": True})
    base = run_solver("graph_batch", prepare(ref_run, config_from_dict(run_config_mapping(ref_run))))
    ev0 = evaluate(base.trajectory, run.reference, estimate_boresight=False,
                   motion_window=(run.motion_start_s, run.motion_end_s))
    for k in ("e", "n", "h", "ve", "vn", "vd"):
        assert ev.metrics["rms"][k] < 1.3 * ev0.metrics["rms"][k] + 0.01, (k, ev.metrics["rms"], ev0.metrics["rms"])
    assert abs(cal.time_offset_gnss_s) < 0.06


def test_too_little_motion_is_one_line_and_exit_2_on_the_command_line(tmp_path, capsys):
    from skinav_graph.app.loader import write_run_folder
    run = _sim("giant_slalom", 9, 93.0)
    imu, gnss = _cut(run, 6.0, 93.0)
    short = run.replace(imu=imu, gnss=gnss, mag=None, mag_model=None, mag_calibration=None, reference=None,
                        motion_end_s=None)
    path = write_run_folder(tmp_path / "run", short)
    assert main(["solve", str(path), "--solver", "ekf_rts", "--no-report", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "too little motion" in err[0] and "Traceback" not in err[0]
