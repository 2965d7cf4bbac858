"""Saturated IMU samples: found on hand-made signals by both rules, clipped peaks rebuilt inside their bracket,
named in every output, and a gyro clipped far below its peaks costs both solvers little with honest σ."""
import dataclasses

import numpy as np
import pytest

from skinav_graph.data.samples import ImuSamples
from skinav_graph.evaluate import evaluate
from skinav_graph.problem.settings import ModelSettings
from skinav_graph.models.imu import ImuModelSettings, ImuSaturationSettings, repair_imu, unknown_imu
from skinav_graph.problem.problem import prepare_problem
from skinav_graph.sensors.saturation import detect_saturation, reconstruct_peaks
from skinav_graph.sim import SimulationSettings, simulate
from skinav_graph.solvers.registry import settings_class, solver_function

DEG = np.pi / 180.0


def _sine_peaks(amplitude_dps=400.0, clip_dps=300.0, seconds=2.0, noise_dps=0.0, seed=0):
    """A roll rate of ±amplitude at 1 Hz clipped at ±clip, the other axes and the accelerometer quiet."""
    t = np.arange(1, int(seconds * 100) + 1) * 0.01
    true = np.zeros((len(t), 3))
    true[:, 0] = amplitude_dps * DEG * np.sin(2 * np.pi * t)
    true[:, 0] += noise_dps * DEG * np.random.default_rng(seed).standard_normal(len(t))
    f = np.tile([0.0, 0.0, -9.81], (len(t), 1))
    return t, f, true, np.clip(true, -clip_dps * DEG, clip_dps * DEG)


def test_range_rule_finds_every_clipped_sample_with_its_margin():
    t, f, _, w = _sine_peaks()
    sat = detect_saturation(t, f, w, gyro_range=300 * DEG, accel_range=50.0)
    expect = np.abs(w[:, 0]) >= 0.99 * 300 * DEG
    assert np.array_equal(sat.gyro_mask[:, 0], expect) and not sat.gyro_mask[:, 1:].any() and not sat.accel_mask.any()
    assert [(s.sensor, s.axis, s.rule, round(s.level / DEG, 9)) for s in sat.stretches] == \
        [("gyro", 0, "range", 300.0), ("gyro", 0, "range", -300.0)] * 2
    assert sum(s.samples for s in sat.stretches) == sat.samples == int(expect.sum())
    # the same signal, nothing clipped: nothing found
    assert detect_saturation(t, f, w, gyro_range=500 * DEG).ok
    # a configured range the signal exceeds is not where the sensor clips: nothing found, and said so
    _, _, unclipped, _ = _sine_peaks()
    wrong = detect_saturation(t, f, unclipped, gyro_range=300 * DEG)
    assert wrong.ok and len(wrong.notes) == 2
    assert wrong.notes[0].startswith("IMU gyro x: values up to +400 °/s, beyond the configured range ±300 °/s")


def test_flat_tops_are_found_where_the_range_is_not_known():
    t, f, true, w = _sine_peaks(clip_dps=250.0)
    w[:, 0] = np.where(true[:, 0] < 0, 0.55 * true[:, 0], w[:, 0])   # negative peaks (220 °/s) not clipped
    sat = detect_saturation(t, f, w)                                 # no range known
    assert {(s.rule, round(s.level / DEG, 6)) for s in sat.stretches} == {("flat_top", 250.0)}
    assert sat.gyro_mask[:, 0].sum() == int((w[:, 0] >= 0.99 * 250 * DEG).sum()) and len(sat.stretches) == 2
    # quantised values repeating at rest are below any real range; two equal extremes are not a flat top
    rest = np.round(np.random.default_rng(1).normal(0, 0.2, (len(t), 3)) / 0.05) * 0.05 * DEG
    assert detect_saturation(t, f, rest).ok
    spike = np.zeros((len(t), 3))
    spike[50:52, 1] = 150 * DEG
    assert detect_saturation(t, f, spike).ok
    spike[52, 1] = 150 * DEG
    assert [(s.axis, s.start, s.stop) for s in detect_saturation(t, f, spike).stretches] == [(1, 50, 53)]


@pytest.mark.parametrize("noise_dps", [0.0, 0.5])
def test_a_clipped_peak_is_rebuilt_inside_its_bracket(noise_dps):
    t, f, true, w = _sine_peaks(noise_dps=noise_dps, seed=3)
    sat = detect_saturation(t, f, w, gyro_range=300 * DEG)
    f2, w2, done = reconstruct_peaks(sat, f, w)
    assert done.treated and np.array_equal(f2, f)
    for s in done.stretches:
        sl = slice(s.start, s.stop)
        excess = float(np.mean(np.abs(true[sl, 0]) - np.abs(w[sl, 0])))
        rebuilt = np.abs(w2[sl, 0]) - np.abs(w[sl, 0])
        assert rebuilt.min() >= 0.0 and np.mean(rebuilt) == pytest.approx(s.excess_mean)
        assert abs(s.excess_mean - excess) <= 3 * s.excess_sigma           # honest
        assert abs(s.excess_mean - excess) < 0.3 * excess                  # and useful: the rebuilt peak is close
        assert s.excess_sigma < 0.5 * excess
    assert np.array_equal(w2[~sat.gyro_mask], w[~sat.gyro_mask])


def test_saturation_is_described_and_its_noise_goes_to_the_body_axes(small_run):
    imu = small_run.imu
    w = imu.angular_rate_b.copy()
    w[100:104, 0] = 0.5                                              # a flat top on the sensor x axis
    run = small_run.replace(imu=ImuSamples(imu.t_s, imu.specific_force_b, w),
                            imu_model=dataclasses.replace(small_run.imu_model, gyro_range=0.5))
    rep = repair_imu(run)
    sat = rep.imu_saturation
    assert sat.treated and len(sat.stretches) >= 1 and sat.gyro_mask[100:104, 0].all()
    line = sat.describe()[0]
    assert line.startswith(f"IMU gyro saturated: {sat.samples} samples (x {sat.gyro_mask[:, 0].sum()}) in "
                           f"{len(sat.stretches)} stretches from ") and "at range +28.65 °/s (margin 1 %)" in line
    d = sat.as_dict()
    assert d["sensors"]["gyro"]["samples"] == sat.samples and d["stretches"][0]["rule"] == "range"
    u = unknown_imu(rep)
    # R_body_imu is a 90° yaw: the sensor x axis is the body y axis
    assert (u.gyro_density2[100:104, 1] > 0).all() and u.gyro_density2[:, [0, 2]].max() < 1e-20
    assert (99, 103) in u.spans or any(a <= 100 and b >= 103 for a, b in u.spans)
    off = repair_imu(run, ImuModelSettings(saturation=ImuSaturationSettings(treat=False)))
    assert not off.imu_saturation.treated and unknown_imu(off) is None
    assert "taken as measured (model.imu.saturation.treat: false)" in off.imu_saturation.describe()[0]


# ---- both solvers on a giant slalom whose roll-rate peaks (183 °/s) the gyro clips at 120 °/s ------------------
SHORT = SimulationSettings(static_duration_s=60.0, end_static_s=3.0)
SOLVERS = ("graph_batch", "ekf_rts")


def _clipped(run, range_dps):
    r = range_dps * DEG
    imu = ImuSamples(run.imu.t_s, run.imu.specific_force_b, np.clip(run.imu.angular_rate_b, -r, r))
    return run.replace(imu=imu, imu_model=dataclasses.replace(run.imu_model, gyro_range=r))


def _scored(run, problem, name):
    out = solver_function(name)(problem, settings_class(name)())
    ev = evaluate(out.trajectory, run.reference, estimate_boresight=False,
                  motion_window=(run.motion_start_s, run.motion_end_s))
    return ev


@pytest.fixture(scope="module")
def clipped_gs():
    base = simulate("giant_slalom", seed=1, settings=SHORT)
    run = _clipped(base, 120.0)
    clean = prepare_problem(base)
    problem = prepare_problem(run)
    return base, run, problem, {n: _scored(base, clean, n) for n in SOLVERS}


@pytest.mark.parametrize("name", SOLVERS)
def test_a_gyro_clipped_below_its_peaks_costs_little_and_sigma_stays_honest(clipped_gs, name):
    base, run, problem, clean = clipped_gs
    sat = problem.run.imu_saturation
    assert sat.treated and sat.gyro_mask[:, 0].sum() > 500 and len(sat.stretches) > 20
    ev = _scored(run, problem, name)
    e, c = ev.errors, clean[name].errors
    m, mc = ev.in_window, clean[name].in_window
    pos, pos_c = np.linalg.norm(e.values[m, :3], axis=1).max(), np.linalg.norm(c.values[mc, :3], axis=1).max()
    vel, vel_c = np.abs(e.values[m, 3:6]).max(), np.abs(c.values[mc, 3:6]).max()
    print(name, "max position", round(pos, 3), "clean", round(pos_c, 3), "max velocity", round(vel, 3), round(vel_c, 3))
    assert pos <= 2.0 * pos_c and vel <= 2.0 * vel_c
    # honest around the clipped stretches: within 1 s of one
    t = e.t_s
    near = np.zeros(len(t), bool)
    for s in sat.stretches:
        near |= (t >= sat.t_s[s.start] - 1.0) & (t <= sat.t_s[s.stop - 1] + 1.0)
    z = e.values[near] / e.sigma[near]
    norm_rms = np.sqrt(np.mean(z**2, axis=0))
    print(name, "around the clipped stretches: RMS(error/σ)", np.round(norm_rms, 2), "NEES", np.mean(ev.nees[near]))
    assert norm_rms.max() < 1.5 and np.mean(ev.nees[near]) < 1.5 * 9
    assert np.abs(z[:, :3]).max() < 3.5


def test_untreated_saturation_is_what_the_treatment_removes(clipped_gs):
    base, run, _, clean = clipped_gs
    p = prepare_problem(run, ModelSettings(imu=ImuModelSettings(saturation=ImuSaturationSettings(treat=False))))
    ev = _scored(run, p, "graph_batch")
    m = ev.in_window
    pos = np.linalg.norm(ev.errors.values[m, :3], axis=1).max()
    pos_c = np.linalg.norm(clean["graph_batch"].errors.values[clean["graph_batch"].in_window, :3], axis=1).max()
    assert pos > 4 * pos_c and np.mean(ev.nees[m]) > 100


def test_info_and_the_report_name_the_saturated_samples(tmp_path, small_run, capsys):
    from skinav_graph.cli import main
    from skinav_graph.app.loader import write_run_folder
    from skinav_graph.app.outputs import summary
    from skinav_graph.report.document import Document
    from skinav_graph.report.single import imu_saturation_section
    imu = small_run.imu
    w = np.clip(imu.angular_rate_b, -0.2, 0.2)                                                  # 11.5 °/s
    run = small_run.replace(imu=ImuSamples(imu.t_s, imu.specific_force_b, w),
                            imu_model=dataclasses.replace(small_run.imu_model, gyro_range=0.2))
    n_clipped = int((np.abs(w) >= 0.99 * 0.2).any(axis=1).sum())
    path = write_run_folder(tmp_path / "run", run)
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert f"IMU gyro saturated: {n_clipped} samples (" in out and "taken as measured" not in out
    prepared = repair_imu(run)
    s = summary(prepared, {}, {})["run"]["imu_saturation"]
    assert s["samples"] == n_clipped and s["treated"] and s["gyro_range_dps"] == pytest.approx(11.4591559026)
    doc = Document("r")
    imu_saturation_section(doc, prepared)
    md = doc.to_markdown("figs")
    assert "IMU saturation" in md and f"| gyro | {n_clipped} |" in md
    clean = Document("r")
    imu_saturation_section(clean, repair_imu(small_run))
    assert "IMU saturation" not in clean.to_markdown("figs")
