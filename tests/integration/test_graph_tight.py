"""The factor graph tightly coupled with raw GNSS (solvers/graph/raw.py) on simulated slaloms: a noise-free run
recovers the truth and the receiver clock, a seeded noisy run is consistent with its σ, batch and iSAM2 (and
the EKF, the same model) agree, tight beats loose in a masked section, and a multipath burst on one satellite is
rejected and counted."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from skinav_graph.core.settings import from_mapping
from skinav_graph.evaluate import ERROR_KEYS, evaluate, pool
from skinav_graph.nav.satellites import C_MPS
from skinav_graph.problem.problem import prepare_problem
from skinav_graph.problem.settings import ModelSettings
from skinav_graph.sim import SimulationSettings, simulate
from skinav_graph.sim.simulate import simulate_with_raw_truth
from skinav_graph.solvers.graph import GraphSettings
from skinav_graph.solvers.registry import run_solver

SHORT = {"static_duration_s": 60.0, "end_static_s": 3.0}


def _model(coupling: str = "tight", with_fixes: bool = False) -> ModelSettings:
    return from_mapping(ModelSettings, {"gnss": {"coupling": coupling}, "raw_gnss": {"with_fixes": with_fixes}})


def _errors(traj, ref) -> tuple[np.ndarray, np.ndarray]:
    pos = np.stack([np.interp(ref.t_s, traj.t_s, traj.pos_n[:, a]) for a in range(3)], 1) - ref.pos_n
    vel = np.stack([np.interp(ref.t_s, traj.t_s, traj.vel_n[:, a]) for a in range(3)], 1) - ref.vel_n
    return pos, vel


@pytest.fixture(scope="module")
def noise_free():
    """No sensor error, and a receiver clock without noise (its drawn bias and drift only): the simulated TCXO's
    drift walks by 0.19 m/s/√s, faster than the model's default clock_drift_noise_mps_rtsec (0.05), so with it the
    smoothed clock — and through it the position — follow the truth only to decimetres."""
    run, rt = simulate_with_raw_truth("giant_slalom", seed=5, settings=from_mapping(SimulationSettings, {
        "raw_gnss": {"clock": {"h0": 0.0, "h_minus2": 0.0}}, "sensor_errors": False}))
    problem = prepare_problem(run, _model())
    outs = {name: run_solver(name, problem, s) for name, s in (
        ("graph_batch", None), ("graph_isam2", None),
        ("graph_fixed_lag", GraphSettings(chunk_s=60.0, fixed_lag_s=20.0)))}
    return run, rt, problem, outs


@pytest.mark.parametrize("solver", ["graph_batch", "graph_isam2", "graph_fixed_lag"])
def test_noise_free_raw_gnss_recovers_the_truth_and_the_clock(noise_free, solver):
    run, rt, problem, outs = noise_free
    out = outs[solver]
    pos, vel = _errors(out.trajectory, run.reference)
    print(solver, "max |pos err|", np.abs(pos).max(axis=0), "max |vel err|", np.abs(vel).max(axis=0))
    assert np.abs(pos).max() < 0.02 and np.abs(vel).max() < 0.01
    assert "gnss_pos" not in {i.kind for i in out.innovations}       # the fixes are not measurements here
    clock = out.clock
    assert clock is not None and len(clock.t_s) >= len(problem.raw) - 1
    meta = run.metadata["raw_gnss"]
    # the simulated clock: its drawn bias and drift (metadata), the steps taken out before solving
    b0, d0 = meta["clock"]["initial_bias_s"] * C_MPS, meta["clock"]["initial_drift_sps"] * C_MPS
    shift = np.zeros(len(clock.t_s))
    for t, step in clock.jumps:
        shift[clock.t_s >= t] += step
    truth_b = b0 + d0 * (clock.t_s - rt.epoch_t_s[0]) - shift
    assert np.abs(clock.bias_m - truth_b).max() < 0.02
    assert np.abs(clock.drift_mps - d0).max() < 0.005
    isb = meta["inter_system_bias_m"]
    assert np.allclose(clock.isb_m, [isb[s] - isb[clock.systems[0]] for s in clock.systems[1:]], atol=0.01)
    # honest σ: finite, a metre or so for the bias (pseudoranges of a few metres), well below for the drift
    assert np.all((clock.bias_sigma_m > 0.1) & (clock.bias_sigma_m < 5.0))
    assert np.all((clock.drift_sigma_mps > 1e-3) & (clock.drift_sigma_mps < 0.2))
    for kind in ("pseudorange", "range_rate"):
        inn = out.innovations_of(kind)
        assert inn.accepted.all() and np.sqrt(np.mean(inn.residual ** 2)) < 0.01
        assert set(inn.label) == set(problem.raw.satellites)


def test_noise_free_batch_and_isam2_agree(noise_free):
    run, rt, problem, outs = noise_free
    b, i = outs["graph_batch"], outs["graph_isam2"]
    assert np.abs(b.trajectory.pos_n - i.trajectory.pos_n).max() < 0.01
    assert np.abs(b.clock.bias_m - i.clock.bias_m).max() < 0.01
    assert np.allclose(b.clock.bias_sigma_m, i.clock.bias_sigma_m, rtol=0.05)


@pytest.fixture(scope="module")
def noisy():
    """Seeded noisy slaloms, tightly coupled with the fixes as measurements too (the fixes of another source:
    their frame offset estimated) — graph_batch, graph_isam2 and ekf_rts on each."""
    cases = []
    for seed in (1, 2, 3, 4, 5, 6):     # a run's position error is a few slow draws: e/σ needs several runs
        run = simulate("giant_slalom", seed=seed, settings=from_mapping(SimulationSettings, {"raw_gnss": {}, **SHORT}))
        problem = prepare_problem(run, _model(with_fixes=True))
        cases.append((run, problem, {s: run_solver(s, problem) for s in ("graph_batch", "graph_isam2", "ekf_rts")}))
    return cases


def test_noisy_run_is_consistent_with_its_sigma(noisy):
    evs = [evaluate(outs["graph_batch"].trajectory, run.reference, estimate_boresight=False,
                    motion_window=(run.motion_start_s, run.motion_end_s)) for run, _, outs in noisy]
    c = pool(evs)
    print("graph_batch tight RMS(e/σ)", dict(zip(ERROR_KEYS, np.round(c.norm_rms, 2))), "NEES", c.mean_nees)
    assert np.all(c.norm_rms[:6] < 1.5), dict(zip(ERROR_KEYS, np.round(c.norm_rms, 2)))
    assert c.nees_in_bounds
    for _, _, outs in noisy:
        assert outs["graph_batch"].quality.verdict == "ok", outs["graph_batch"].quality.line()


def test_noisy_batch_isam2_and_ekf_agree(noisy):
    """One model: the graph's two solvers within centimetres, the graph and the EKF's smoother on the same clock."""
    for run, problem, outs in noisy:
        b, i, e = (outs[s] for s in ("graph_batch", "graph_isam2", "ekf_rts"))
        assert np.abs(b.trajectory.pos_n - i.trajectory.pos_n).max() < 0.03
        assert np.abs(b.clock.bias_m - i.clock.bias_m).max() < 0.03
        de = np.interp(b.clock.t_s, e.clock.t_s, e.clock.bias_m) - b.clock.bias_m
        assert np.abs(de).max() < 0.2 and np.sqrt(np.mean(de ** 2)) < 0.05
        assert np.allclose(b.clock.isb_m, e.clock.isb_m, atol=0.05)
        # the frame offset (σ 0.7-1.6 m) to a decimetre: the EKF's carrier difference takes the error state as
        # constant over the interval, the graph's is exact
        assert np.allclose(b.clock.frame_offset_n_m, e.clock.frame_offset_n_m, atol=0.1)


@pytest.mark.parametrize("keep", [3, 4])
def test_tight_beats_loose_in_a_masked_section(keep):
    """15 s in which the receiver keeps ``keep`` satellites: with 3 it makes no fix, with 4 degraded (biased)
    ones — which the loose solve uses and the tight one leaves out (fewer than fix_min_satellites), using those
    satellites' pseudoranges and Doppler instead."""
    sky = {"masked_sections": [{"start_s": 15.0, "duration_s": 15.0, "keep_satellites": keep,
                                "relative_to": "motion_start"}]}
    run = simulate("giant_slalom", seed=3, settings=from_mapping(SimulationSettings, {"raw_gnss": {}, "sky": sky,
                                                                                      **SHORT}))
    ref = run.reference
    sec = (ref.t_s > run.motion_start_s + 15.0) & (ref.t_s < run.motion_start_s + 30.0)
    worst = {}
    for coupling in ("loose", "tight"):
        out = run_solver("graph_batch", prepare_problem(run, _model(coupling, with_fixes=True)))
        pos, _ = _errors(out.trajectory, ref)
        worst[coupling] = float(np.hypot(pos[sec, 0], pos[sec, 1]).max())
        if coupling == "tight":
            inn = out.innovations_of("pseudorange")
            in_sec = (inn.t_s > run.motion_start_s + 15.5) & (inn.t_s < run.motion_start_s + 29.5)
            assert len(set(inn.label[in_sec])) <= keep + 1        # the k kept (one may change in the section)
    print(keep, "section max horizontal error", worst)
    assert worst["tight"] < (0.3 if keep == 4 else 1.0) * worst["loose"]
    assert worst["tight"] < 0.5


def test_multipath_burst_on_one_satellite_is_rejected_and_counted():
    """40 m on the highest GPS satellite for 8 s in motion: its 8 pseudoranges are rejected (and no other), counted
    in the statistics and the quality verdict, and the solution stays where the clean run's is."""
    run = simulate("giant_slalom", seed=1, settings=from_mapping(SimulationSettings, {"raw_gnss": {}, **SHORT}))
    obs = run.gnss_raw
    t = obs.t_s - run.epoch_gpst_unix_s
    a, b = run.motion_start_s + 20.0, run.motion_start_s + 28.0
    win = (t >= a) & (t < b)
    gps = [s for s in np.unique(obs.sat[win]) if s.startswith("G")]
    sat = max(gps, key=lambda s: obs.elevation_rad[win & (obs.sat == s)].mean())
    pr = obs.pseudorange_m.copy()
    pr[win & (obs.sat == sat)] += 40.0
    burst = run.replace(gnss_raw=dataclasses.replace(obs, pseudorange_m=pr))
    for solver in ("graph_batch", "graph_isam2"):
        clean = run_solver(solver, prepare_problem(run, _model()))
        out = run_solver(solver, prepare_problem(burst, _model()))
        inn = out.innovations_of("pseudorange")
        hit = (inn.label == sat) & (inn.t_s >= a) & (inn.t_s < b)
        assert hit.sum() == 8 and not inn.accepted[hit].any() and inn.accepted[~hit].all()
        assert out.stats.details["pseudorange_rejected"] == 8
        assert clean.stats.details["pseudorange_rejected"] == 0
        check = {c.name: c for c in out.quality.checks}["pseudorange rejections"]
        assert 8 / len(inn) <= check.value < 0.05 and check.status == "ok"     # of those in motion
        d = np.linalg.norm(out.trajectory.pos_n - clean.trajectory.pos_n, axis=1)
        assert d.max() < 0.05, (solver, d.max())


def test_frame_offset_of_fixes_of_another_source_is_estimated():
    """Fixes 3 m east, 2 m north and 1 m down of the pseudoranges' frame (an RTK base with approximate
    coordinates): the offset is estimated (pseudoranges' frame = fixes' + o, so o = −shift), the trajectory stays in
    the fixes' frame, and graph and EKF find the same."""
    run = simulate("giant_slalom", seed=5, settings=from_mapping(SimulationSettings, {
        "raw_gnss": {"clock": {"h0": 0.0, "h_minus2": 0.0}}, "sensor_errors": False, **SHORT}))
    shift = np.array([2.0, 3.0, 1.0])
    g = run.gnss
    lat, lon, h = run.frame.to_geodetic(run.frame.to_n(g.lat_deg, g.lon_deg, g.height_m) + shift)
    moved = run.replace(gnss=dataclasses.replace(g, lat_deg=lat, lon_deg=lon, height_m=h))
    problem = prepare_problem(moved, _model(with_fixes=True))
    assert problem.raw.estimate_frame_offset
    for solver in ("graph_batch", "ekf_rts"):
        out = run_solver(solver, problem)
        print(solver, "frame offset", out.clock.frame_offset_n_m, "σ", out.clock.frame_offset_sigma_m)
        assert np.allclose(out.clock.frame_offset_n_m, -shift, atol=0.03)
        # pseudoranges of metres against a 30 m prior; each satellite's own slow error (σ 1 m) shares the offset's
        # signature in the vertical
        assert np.all(out.clock.frame_offset_sigma_m < 2.0)
        pos, _ = _errors(out.trajectory, run.reference)
        w = (run.reference.t_s > run.motion_start_s) & (run.reference.t_s < run.motion_end_s)
        assert np.allclose(np.median(pos[w], axis=0), shift, atol=0.05)
