"""Raw GNSS tightly coupled in the EKF + RTS smoother: the truth recovered without errors, honest σ with them,
and the faults of real receivers (a multipath burst on one satellite, a wrong ephemeris, a receiver clock jump)
rejected or modelled, and counted."""
import dataclasses

import numpy as np
import pytest

from skinav_graph.core.settings import from_mapping
from skinav_graph.problem.problem import prepare_problem
from skinav_graph.problem.settings import ModelSettings
from skinav_graph.sim import SimulationSettings, simulate
from skinav_graph.solvers.registry import run_solver

TIGHT = {"gnss": {"coupling": "tight"}}


def _run(seed=3, **extra):
    st = {"raw_gnss": {}, "static_duration_s": 60.0, **extra}
    return simulate("giant_slalom", seed=seed, settings=from_mapping(SimulationSettings, st))


def _horizontal(run, traj):
    ref = run.reference
    m = (ref.t_s >= run.motion_start_s) & (ref.t_s <= run.motion_end_s)
    e = np.stack([np.interp(ref.t_s[m], traj.t_s, traj.pos_n[:, a]) - ref.pos_n[m, a] for a in (0, 1, 2)], axis=1)
    s = np.stack([np.sqrt(np.interp(ref.t_s[m], traj.t_s, traj.cov_nav[:, a, a])) for a in (0, 1, 2)], axis=1)
    return e, s


def _solve(run, model=TIGHT):
    return run_solver("ekf_rts", prepare_problem(run, from_mapping(ModelSettings, model)))


def test_error_free_raw_measurements_recover_the_truth_and_the_clock():
    run = _run(sensor_errors=False)
    # the model told the data are precise (no correlated errors, decimetre pseudoranges, cm/s range rates)
    out = _solve(run, {**TIGHT, "raw_gnss": {"pseudorange_sigma_m": 0.1, "correlation_s": 0.0,
                                             "range_rate_sigma_mps": 0.01}})
    e, _ = _horizontal(run, out.trajectory)
    assert np.sqrt(np.mean(e ** 2, axis=0)).max() < 0.05, np.sqrt(np.mean(e ** 2, axis=0))
    clock0 = run.metadata["raw_gnss"]["clock"]["initial_bias_s"] * 299792458.0
    assert abs(out.clock.bias_m[0] - clock0) < 0.5, (out.clock.bias_m[0], clock0)
    assert out.quality.verdict == "ok"


def test_seeded_noisy_runs_are_consistent_with_their_sigma():
    """Pooled over four seeds: the position error of a run from pseudoranges is one slowly varying draw (the
    satellites' errors), so a single run is one sample of e/σ, not hundreds."""
    z2, e2 = [], []
    for seed in (7, 8, 9, 10):
        run = _run(seed=seed)
        e, s = _horizontal(run, _solve(run).trajectory)
        z2.append(np.mean((e / s) ** 2, axis=0))
        e2.append(np.mean(e[:, :2] ** 2))
    z = np.sqrt(np.mean(z2, axis=0))
    assert (z < 1.5).all() and z.mean() > 0.3, z      # honest (not over-confident), not uselessly wide
    assert np.sqrt(np.mean(e2)) < 1.5


def _with(run, **changes):
    return run.replace(gnss_raw=dataclasses.replace(run.gnss_raw, **changes))


def test_a_multipath_burst_on_one_satellite_is_rejected_and_counted():
    run = _run(seed=5)
    obs = run.gnss_raw
    sat = obs.sat[0]
    t_mid = run.epoch_gpst_unix_s + run.motion_start_s + 20.0
    burst = (obs.sat == sat) & (np.abs(obs.t_s - t_mid) <= 4.0)
    pr = obs.pseudorange_m.copy()
    pr[burst] += 40.0
    clean, hit = _solve(run), _solve(_with(run, pseudorange_m=pr))
    inn = hit.innovations_of("pseudorange")
    sel = inn.label == sat
    t_abs = inn.t_s + run.epoch_gpst_unix_s
    in_burst = sel & (np.abs(t_abs - t_mid) <= 4.0)
    assert in_burst.sum() >= 6 and (~inn.accepted[in_burst]).mean() > 0.8
    ec, _ = _horizontal(run, clean.trajectory)
    eh, _ = _horizontal(run, hit.trajectory)
    assert np.sqrt(np.mean(eh[:, :2] ** 2)) < 1.2 * np.sqrt(np.mean(ec[:, :2] ** 2)) + 0.05


def test_a_wrong_ephemeris_is_rejected_and_named():
    run = _run(seed=5)
    obs = run.gnss_raw
    sat = obs.sat[1]
    pos = obs.sat_pos_ecef_m.copy()
    r = pos[obs.sat == sat]
    pos[obs.sat == sat] += 50.0 * r / np.linalg.norm(r, axis=1, keepdims=True)   # 50 m too high: ~50 m of range
    out = _solve(_with(run, sat_pos_ecef_m=pos))
    inn = out.innovations_of("pseudorange")
    assert (~inn.accepted[inn.label == sat]).mean() > 0.8
    check = next(c for c in out.quality.checks if c.name == "pseudorange satellites")
    assert check.status == "warning" and sat in check.text


def test_a_receiver_clock_jump_is_taken_out_and_counted():
    run = _run(seed=6)
    obs = run.gnss_raw
    t_jump = run.epoch_gpst_unix_s + run.motion_start_s + 25.0
    after = obs.t_s >= t_jump
    pr, cp = obs.pseudorange_m.copy(), obs.carrier_m.copy()
    pr[after] += 299792.458           # the receiver steps its clock by 1 ms
    cp[after] += 299792.458
    clean, jumped = _solve(run), _solve(_with(run, pseudorange_m=pr, carrier_m=cp))
    assert len(jumped.clock.jumps) == len(clean.clock.jumps) + 1
    assert any(abs(v - 299792.458) < 1e-6 for _, v in jumped.clock.jumps)
    e0, _ = _horizontal(run, clean.trajectory)
    e1, _ = _horizontal(run, jumped.trajectory)
    assert np.abs(e1 - e0).max() < 0.05


@pytest.mark.parametrize("k", [3, 4])
def test_tight_beats_loose_in_a_masked_section(k):
    sky = {"masked_sections": [{"start_s": 15.0, "duration_s": 15.0, "keep_satellites": k,
                                "relative_to": "motion_start"}]}
    run = _run(seed=3, sky=sky)
    both = {"raw_gnss": {"with_fixes": True}}
    loose = _solve(run, {**both, "gnss": {"coupling": "loose"}})
    tight = _solve(run, {**both, "gnss": {"coupling": "tight"}})
    ref = run.reference
    sec = (ref.t_s > run.motion_start_s + 15.0) & (ref.t_s < run.motion_start_s + 30.0)

    def section_max(out):
        t = out.trajectory
        return max(np.hypot(np.interp(ref.t_s[sec], t.t_s, t.pos_n[:, 0]) - ref.pos_n[sec, 0],
                            np.interp(ref.t_s[sec], t.t_s, t.pos_n[:, 1]) - ref.pos_n[sec, 1]))
    assert section_max(tight) < section_max(loose)
