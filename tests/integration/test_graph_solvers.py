"""End-to-end tests of the factor-graph solvers on simulated giant-slalom runs."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from skinav_graph.data.samples import GnssFixes, OutageWindow, apply_outages
from skinav_graph.core.errors import ConfigError
from skinav_graph.solvers.graph import GraphSettings, solve_batch, solve_fixed_lag, solve_isam2
from skinav_graph.problem.settings import ModelSettings
from skinav_graph.problem.problem import prepare_problem
from skinav_graph.nav.rotations import attitude_error_n
from skinav_graph.core.settings import from_mapping
from skinav_graph.sim import SimulationSettings, simulate
from skinav_graph.sim.faults import MagFieldOffset
from skinav_graph.solvers.registry import solver_function

DEG = np.pi / 180.0


def solve(fn, run, settings=GraphSettings(), model: dict | None = None, progress=None):
    """A graph solver on ``run`` with the shared models (``model``: overrides as in run.yaml's model:)."""
    return fn(prepare_problem(run, from_mapping(ModelSettings, model or {})), settings, progress)


def _errors(run, traj):
    ref = run.reference
    t = ref.t_s
    m = (t >= run.motion_start_s) & (t <= t[-1] - 10.0)       # the motion part (the run ends with 10 s at rest)
    e = np.concatenate([traj.pos_n - ref.pos_n, traj.vel_n - ref.vel_n, attitude_error_n(traj.R_nb, ref.R_nb)],
                       axis=1)
    return e, m


@pytest.fixture(scope="module")
def clean_run():
    return simulate("giant_slalom", seed=1, settings=SimulationSettings(sensor_errors=False))


@pytest.fixture(scope="module")
def noisy_runs():
    # The true field is WMM exactly here: this checks the modelled errors; the simulator's default true field is
    # off WMM by the WMM error model, which the graph does not model yet (issue 12, item 2: roll error/σ 1.58).
    exact_field = SimulationSettings(mag_field_offset=MagFieldOffset())
    return {seed: simulate("giant_slalom", seed=seed, settings=exact_field) for seed in (1, 2)}


@pytest.fixture(scope="module")
def batch_outputs(noisy_runs):
    return {seed: solve(solve_batch, run) for seed, run in noisy_runs.items()}


@pytest.mark.parametrize("name, tol_p, tol_v, tol_a_deg", [("graph_batch", 1e-3, 5e-4, 2e-3),
                                                           ("graph_isam2", 2e-3, 1e-3, 5e-3),
                                                           ("graph_fixed_lag", 1e-3, 5e-4, 2e-3)])
def test_noise_free_run_recovers_the_truth(clean_run, name, tol_p, tol_v, tol_a_deg):
    out = solve(solver_function(name), clean_run)
    assert out.final == name and set(out.solutions) == {name}
    traj = out.trajectory
    assert np.array_equal(traj.t_s, clean_run.imu.t_s)
    e, m = _errors(clean_run, traj)
    assert np.abs(e[:, 0:3]).max() < tol_p            # whole run, static phase included
    assert np.abs(e[:, 3:6]).max() < tol_v
    assert np.abs(e[:, 6:9]).max() < tol_a_deg * DEG
    ref = clean_run.reference
    assert np.abs(traj.accel_bias_b - ref.accel_bias_b).max() < 1e-3
    assert np.abs(traj.gyro_bias_b - ref.gyro_bias_b).max() < 1e-4
    # post-fit GNSS residuals vanish; the innovations carry the factor sigmas
    pos = out.innovations_of("gnss_pos")
    assert np.abs(pos.residual).max() < 1e-3 and np.allclose(pos.sigma, clean_run.gnss.sigma_pos_n[:len(pos.sigma)])
    assert np.abs(out.innovations_of("gnss_vel").residual).max() < 1e-3
    assert out.innovations_of("mag") is not None and out.innovations_of("zupt") is not None


def test_noisy_runs_are_accurate_and_consistent(noisy_runs, batch_outputs):
    """RMS of error/sigma per component (pos NED, vel NED, φ_n) pooled over two seeds lies in [0.5, 1.5].

    Pooled, because a single run has few independent samples of the slow errors (the GNSS error is
    Gauss–Markov with T = 30 s over ~60 s of motion)."""
    z2, rms = [], []
    for seed, run in noisy_runs.items():
        traj = batch_outputs[seed].trajectory
        e, m = _errors(run, traj)
        z2.append(((e[m] / traj.sigma_nav[m]) ** 2).mean(axis=0))
        rms.append(np.sqrt((e[m] ** 2).mean(axis=0)))
    z = np.sqrt(np.mean(z2, axis=0))
    assert np.all((z > 0.5) & (z < 1.5)), z
    rms = np.mean(rms, axis=0)
    # well inside the paper's real-data figures (0.27/0.23/0.51 m, 0.19/0.17/0.24 m/s, 2.6/2.5/3.2°)
    assert np.all(rms[0:3] < [0.3, 0.3, 0.5]) and np.all(rms[3:6] < 0.05) and np.all(rms[6:9] < 0.3 * DEG)


def test_noisy_run_estimates_biases_within_their_sigma(noisy_runs, batch_outputs):
    run = noisy_runs[1]
    traj = batch_outputs[1].trajectory
    _, m = _errors(run, traj)
    err = np.concatenate([traj.accel_bias_b - run.reference.accel_bias_b,
                          traj.gyro_bias_b - run.reference.gyro_bias_b], axis=1)[m]
    z = np.sqrt(((err / traj.sigma_bias[m]) ** 2).mean(axis=0))
    assert np.all(z < 2.0), z
    # the gyro bias is known to a few °/h after the static phase
    assert np.abs(err[:, 3:6]).max() < 0.01 * DEG


def test_batch_and_isam2_agree_at_the_end(noisy_runs, batch_outputs):
    run = noisy_runs[1]
    b = batch_outputs[1].trajectory
    i = solve(solve_isam2, run).trajectory
    assert np.abs(i.pos_n[-1] - b.pos_n[-1]).max() < 0.01
    assert np.abs(i.vel_n[-1] - b.vel_n[-1]).max() < 0.002
    assert np.abs(attitude_error_n(b.R_nb[-1], i.R_nb[-1])).max() < 0.05 * DEG
    assert np.allclose(i.sigma_nav[-1], b.sigma_nav[-1], rtol=0.1)
    _, m = _errors(run, b)
    assert np.abs(i.pos_n[m] - b.pos_n[m]).max() < 0.05


def test_fixed_lag_agrees_with_batch(noisy_runs, batch_outputs):
    """Chunks of 80 s with 30 s of lag: boundaries at 80 and 160 s, the second one in the motion."""
    run = noisy_runs[1]
    b = batch_outputs[1].trajectory
    out = solve(solve_fixed_lag, run, GraphSettings(chunk_s=80.0, fixed_lag_s=30.0))
    f = out.trajectory
    assert out.stats.details["chunks"] == 3
    _, m = _errors(run, b)
    assert np.abs(f.pos_n[m] - b.pos_n[m]).max() < 0.05
    assert np.abs(f.vel_n[m] - b.vel_n[m]).max() < 0.01
    assert np.abs(attitude_error_n(b.R_nb[m], f.R_nb[m])).max() < 0.1 * DEG
    # it sees less of the future, so it is never more certain, and only a little less in the motion (most at the
    # motion start in the second chunk: its roll also rests on the local field's inclination, which the batch
    # knows from the whole run; 1.32 with the field taken as exact, 1.56 with it estimated)
    ratio = f.sigma_nav / b.sigma_nav
    assert ratio.min() > 0.99 and ratio[m].max() < 1.6


def test_gnss_outlier_is_caught_by_the_robust_kernel(noisy_runs, batch_outputs):
    """A 30 m outlier moves the solution metres without a kernel, millimetres with Huber (screening off, so that
    the kernel is what is tested); with the screening on, it never reaches the graph."""
    run = noisy_runs[1]
    clean = batch_outputs[1].trajectory
    i = int(np.searchsorted(run.gnss.t_s, run.motion_start_s + 20.0))
    lat = run.gnss.lat_deg.copy()
    lat[i] += 30.0 / 111_000.0                          # 30 m north
    bad = run.replace(gnss=dataclasses.replace(run.gnss, lat_deg=lat))
    j = int(np.searchsorted(run.imu.t_s, run.gnss.t_s[i]))
    errs = {}
    no_screening = {"gnss": {"screening": {"enabled": False}}}
    for kernel in ("none", "huber"):
        out = solve(solve_batch, bad, GraphSettings(robust_kernel=kernel, robust_threshold_sigma=2.0),
                    model=no_screening)
        errs[kernel] = float(np.linalg.norm(out.trajectory.pos_n[j] - clean.pos_n[j]))
        if kernel == "huber":
            inn = out.innovations_of("gnss_pos")
            assert not inn.accepted[np.searchsorted(inn.t_s, run.gnss.t_s[i])]
            assert inn.accepted.sum() == len(inn.accepted) - 1
    assert errs["none"] > 1.0
    assert errs["huber"] < 0.05
    screened = solve(solve_batch, bad, GraphSettings(robust_kernel="none"))
    inn = screened.innovations_of("gnss_pos")
    assert not inn.accepted[np.searchsorted(inn.t_s, run.gnss.t_s[i])] and inn.accepted.sum() == len(inn) - 1
    assert float(np.linalg.norm(screened.trajectory.pos_n[j] - clean.pos_n[j])) < 0.05       # one fix less


def test_ten_second_outage_is_bridged(noisy_runs):
    run = noisy_runs[1]
    t0 = run.motion_start_s + 10.0
    w = OutageWindow(t0, t0 + 10.0)
    kept, withheld = apply_outages(run.gnss, (w,))
    out = solve(solve_batch, run.replace(gnss=kept, outages=(w,), gnss_withheld=withheld))
    e, _ = _errors(run, out.trajectory)
    inside = w.contains(run.imu.t_s)
    assert np.abs(e[inside, 0:3]).max() < 1.0          # the paper: about 1 m
    assert np.abs(e[inside, 3:6]).max() < 0.15
    z = np.sqrt(((e[inside] / out.trajectory.sigma_nav[inside]) ** 2).mean(axis=0))
    assert np.all(z < 2.0)


def test_without_magnetometer_and_gnss_velocity(noisy_runs):
    """Static alignment with the heading from the GNSS course; positions only."""
    run = noisy_runs[2]
    g = run.gnss
    no_vel = GnssFixes(g.t_s, g.lat_deg, g.lon_deg, g.height_m, g.sigma_pos_n, g.quality)
    bare = run.replace(mag=None, mag_model=None, mag_calibration=None, gnss=no_vel)
    calls = []
    out = solve(solve_batch, bare, progress=lambda stage, done, total: calls.append(stage))
    assert out.stats.magnetometer == "no magnetometer" and out.stats.alignment_method == "static_course"
    assert out.innovations_of("mag") is None and out.innovations_of("gnss_vel") is None
    e, m = _errors(run, out.trajectory)
    assert np.sqrt((e[m, 0:3] ** 2).mean(axis=0)).max() < 0.5
    assert np.sqrt((e[m, 6:9] ** 2).mean(axis=0)).max() < 0.5 * DEG
    for stage in set(calls):
        assert calls.count(stage) <= 100


def test_bad_settings_raise_config_errors(noisy_runs):
    with pytest.raises(ConfigError, match="keyframe_intervall"):
        from_mapping(GraphSettings, {"keyframe_intervall": 1.0}, key_path="solve.graph")
    with pytest.raises(ConfigError, match="bias_process"):
        from_mapping(ModelSettings, {"imu": {"bias_process": "brownian"}}, key_path="model")
    with pytest.raises(ConfigError, match="solve.graph.bias_model"):       # a model setting, not the graph's
        from_mapping(GraphSettings, {"bias_model": "random_walk"}, key_path="solve.graph")
    with pytest.raises(ConfigError, match="fixed_lag_s"):
        solve(solve_fixed_lag, noisy_runs[1], GraphSettings(fixed_lag_s=2.0, keyframe_interval_s=1.0))


def test_isam2_per_keyframe_updates_on_a_hand_made_run():
    """Hand-made truth (our strapdown), GNSS epochs between IMU samples, updates at every keyframe."""
    from helpers.graph_cases import dynamic_run
    run, _ = dynamic_run(duration_s=30.0, static_s=8.0)
    s = GraphSettings(isam2_update="keyframe", keyframe_interval_s=0.5)
    out = solve(solve_isam2, run, s)
    assert out.stats.details["updates"] >= len(run.imu.t_s) // 60
    e = np.concatenate([out.trajectory.pos_n - run.reference.pos_n,
                        attitude_error_n(out.trajectory.R_nb, run.reference.R_nb)], axis=1)
    assert np.abs(e[:, 0:3]).max() < 2e-3 and np.abs(e[:, 3:6]).max() < 0.01 * DEG
