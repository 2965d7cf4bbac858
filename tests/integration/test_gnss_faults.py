"""GNSS faults before and inside the solvers: gross fixes, multipath bursts, steps — screened from the GNSS alone
(skinav_graph.sensors.screening), skipped by every solver and recorded as rejected; the clean fixes all kept."""
from __future__ import annotations

import numpy as np
import pytest

from skinav_graph.problem.problem import prepare_problem
from skinav_graph.sensors.screening import ScreeningSettings, screen_gnss
from skinav_graph.core.settings import from_mapping
from skinav_graph.sim import SimulationSettings, simulate
from skinav_graph.solvers.registry import run_solver

SHORT = {"static_duration_s": 60.0, "end_static_s": 3.0}


def _sim(scenario="giant_slalom", seed=1, **faults):
    return simulate(scenario, seed=seed, settings=from_mapping(SimulationSettings, {**SHORT, **faults}))


def _max_pos_error(run, out) -> float:
    ref = run.reference
    m = (ref.t_s >= run.motion_start_s) & (ref.t_s <= run.motion_end_s)
    return float(np.abs(out.trajectory.pos_n - ref.pos_n)[m].max())


def _screen(run, with_velocity=True):
    g = run.gnss
    return screen_gnss(g.t_s, run.gnss_pos_n, g.sigma_pos_n, g.vel_n if with_velocity else None,
                       g.sigma_vel_n if with_velocity else None)


@pytest.mark.parametrize("scenario", ["giant_slalom", "downhill", "slalom"])
def test_clean_runs_lose_no_fix(scenario):
    for seed in (1, 2):
        run = _sim(scenario, seed)
        s = _screen(run)
        assert s.position_ok.all() and s.velocity_ok.all(), (scenario, seed, s.summary())


def test_gross_bursts_and_edges_are_flagged_exactly():
    run = _sim(gnss_gross_fixes=[{"at_s": 20.0, "offset_m": 1000.0}],
               gnss_multipath_bursts=[{"start_s": 35.0, "fixes": 10, "offset_m": 8.0}])
    bad = np.flatnonzero(np.linalg.norm(run.gnss_pos_n - _sim().gnss_pos_n, axis=1) > 1e-6)
    assert len(bad) == 11
    s = _screen(run)
    assert np.array_equal(np.flatnonzero(~s.position_ok), bad), (bad, s.flagged)
    assert all("excursion" in s.reason[i] for i in bad) and s.velocity_ok.all()
    # without velocities only the gross fix can be told (metre-level bursts need them)
    s = _screen(run, with_velocity=False)
    assert set(np.flatnonzero(~s.position_ok)) == {bad[0]} or bad[0] in np.flatnonzero(~s.position_ok)
    # a gross first fix, and a burst that runs to the end of the data
    clean = _sim()
    pos = clean.gnss_pos_n.copy()
    pos[0] += [0.0, 1e6, 0.0]
    pos[-5:] += [6.0, 0.0, 0.0]
    g = clean.gnss
    s = screen_gnss(g.t_s, pos, g.sigma_pos_n, g.vel_n, g.sigma_vel_n)
    assert set(np.flatnonzero(~s.position_ok)) == {0, len(pos) - 5, len(pos) - 4, len(pos) - 3, len(pos) - 2,
                                                   len(pos) - 1}


def test_screening_can_be_switched_off():
    run = _sim(gnss_gross_fixes=[{"at_s": 20.0, "offset_m": 1000.0}])
    g = run.gnss
    s = screen_gnss(g.t_s, run.gnss_pos_n, g.sigma_pos_n, g.vel_n, g.sigma_vel_n, ScreeningSettings(enabled=False))
    assert s.position_ok.all()


@pytest.fixture(scope="module")
def clean_errors():
    run = _sim()
    p = prepare_problem(run)
    return run, {n: _max_pos_error(run, run_solver(n, p)) for n in ("graph_batch", "ekf_rts")}


@pytest.mark.parametrize("offset_m", [1e3, 1e5, 1e6])
def test_a_gross_fix_changes_nothing(clean_errors, offset_m):
    """One fix moved by 1 km, 100 km, 1000 km changes the maximum position error by less than 5 cm."""
    _, base = clean_errors
    run = _sim(gnss_gross_fixes=[{"at_s": 25.0, "offset_m": offset_m}])
    p = prepare_problem(run)
    for name in ("graph_batch", "ekf_rts"):
        out = run_solver(name, p)
        assert abs(_max_pos_error(run, out) - base[name]) < 0.05, (name, offset_m)
        assert out.measurement_counts()["gnss_pos"]["rejected"] == 1
        assert not out.quality.failed


@pytest.mark.parametrize("scenario, fault", [
    ("slalom", {"gnss_multipath_bursts": [{"start_s": 20.0, "fixes": 10, "offset_m": 8.0, "azimuth_deg": 90.0}]}),
    ("giant_slalom", {"gnss_steps": [{"start_s": 25.0, "duration_s": 15.0, "offset_m": 3.0, "azimuth_deg": 45.0}]}),
])
def test_faults_the_screening_cannot_see_are_excluded_after_the_fit(scenario, fault):
    """A burst hidden in the slalom's unresolved turns (1 Hz cannot follow a turn every 0.9 s) and a 3 m step below
    the screening's jump size: the solution's own post-fit residuals find them (skinav_graph.solvers.robust) — exactly the
    faulty fixes are rejected and the maximum error stays that of the clean run (+ < 0.5 m)."""
    clean = _sim(scenario, imu_saturation=False)          # clipping is a fault of its own (tests/test_saturation)
    run = _sim(scenario, imu_saturation=False, **fault)
    faulty = np.flatnonzero(np.linalg.norm(run.gnss_pos_n - clean.gnss_pos_n, axis=1) > 1e-6)
    p_clean, p = prepare_problem(clean), prepare_problem(run)
    assert p.gnss.position_ok.all()            # the screening did not see it
    for name in ("graph_batch", "ekf_rts"):
        base = _max_pos_error(clean, run_solver(name, p_clean))
        out = run_solver(name, p)
        assert _max_pos_error(run, out) - base < 0.5, name
        inn = out.innovations_of("gnss_pos")
        bad = np.isin(inn.t_s, run.gnss.t_s[faulty])
        assert not inn.accepted[bad].any() and inn.accepted[~bad].all(), name
        assert out.stats.details["gnss_excluded_after_fit"] == len(faulty)


def test_a_multipath_burst_is_screened_and_no_clean_fix_is_rejected(clean_errors):
    """An 8 m offset on 10 consecutive fixes (velocities clean) raises the maximum position error by < 0.5 m."""
    _, base = clean_errors
    run = _sim(gnss_multipath_bursts=[{"start_s": 25.0, "fixes": 10, "offset_m": 8.0}])
    burst = np.flatnonzero(np.linalg.norm(run.gnss_pos_n - _sim().gnss_pos_n, axis=1) > 1e-6)
    p = prepare_problem(run)
    for name in ("graph_batch", "ekf_rts"):
        out = run_solver(name, p)
        assert _max_pos_error(run, out) - base[name] < 0.5, name
        inn = out.innovations_of("gnss_pos")
        in_burst = np.isin(inn.t_s, run.gnss.t_s[burst])
        assert not inn.accepted[in_burst].any() and inn.accepted[~in_burst].all(), name


def test_a_receiver_too_optimistic_about_its_error_is_rescaled():
    """The correlated GNSS error three times what the receiver's σ say: the post-fit residuals against their
    redundancy say so (variance component estimation), the σ are scaled and the run solved again — the NEES comes
    back near its clean value; a clean run is left alone."""
    from skinav_graph.evaluate import evaluate
    for scale, expect_scaled in ((3.0, True), (1.0, False)):
        run = _sim(gnss_correlated_error_scale=scale)
        out = run_solver("graph_batch", prepare_problem(run))
        d = out.stats.details
        assert (d["gnss_sigma_scale"] != 1.0) == expect_scaled, d
        nees = evaluate(out.trajectory, run.reference, estimate_boresight=False,
                        motion_window=(run.motion_start_s, run.motion_end_s)).metrics["nees"]
        assert nees["mean"] < 19.0, (scale, nees)          # 95 % bound of one χ²(9) value; unscaled: ~30


def test_the_sigma_are_left_alone_where_the_residuals_cannot_tell():
    """An RTK-grade receiver (σ 1–2 cm) and an IMU modelled 30× noisier than it is (as the real consumer units'
    configurations do, for what the model lacks): the solution follows every fix, the redundancy is ~0 and the
    residuals cannot tell a receiver's optimism from the solution's own error — no scale is estimated or applied
    (on the real walk and drive the estimate was 4–6 and the scaled σ cost 20–50 % of the accuracy)."""
    from skinav_graph.problem.settings import ModelSettings
    from skinav_graph.solvers.robust import MIN_REDUNDANCY, gnss_sigma_scale, postfit_gnss_residuals
    from skinav_graph.core.settings import from_mapping
    run = _sim(gnss_profile="rtk_fix")
    p = prepare_problem(run, from_mapping(ModelSettings, {"imu": {"noise_scale": 30.0}}))
    out = run_solver("graph_batch", p)
    d = out.stats.details
    assert d["gnss_sigma_scale"] == 1.0 and not np.isfinite(d["gnss_sigma_scale_estimate"]), d
    traj = out.trajectory
    j = np.searchsorted(traj.t_s, p.gnss.t_s)
    ok = (j < len(traj.t_s)) & p.gnss.position_ok
    P = np.diagonal(traj.cov_nav[j[ok]][:, :3, :3], axis1=1, axis2=2)
    assert np.mean(np.maximum(1.0 - P / p.gnss.fix_sigma_n[ok] ** 2, 0.0)) < MIN_REDUNDANCY
    assert not np.isfinite(gnss_sigma_scale(p, traj, postfit_gnss_residuals(p, traj)))



def test_a_solution_that_lost_track_does_not_exclude_the_fixes_that_bring_it_back():
    """A 2 s IMU gap in the slalom (two turns unmeasured) throws the EKF's forward pass off by metres; the post-fit
    loop must not take the fixes after it for faults — most of the fixes in motion disagree with that solution,
    and a 150 s static phase must not dilute the count (it did: 45 fixes excluded, 8.6 m error to the end)."""
    run = simulate("slalom", seed=1, settings=from_mapping(SimulationSettings, {
        "imu_gaps": [{"start_s": 20.0, "duration_s": 2.0}], "with_magnetometer": False}))
    out = run_solver("ekf_rts", prepare_problem(run))
    assert out.stats.details["gnss_excluded_after_fit"] == 0, out.stats.details
    ref = run.reference
    late = (ref.t_s > run.motion_start_s + 30.0) & (ref.t_s < run.motion_end_s)
    j = np.searchsorted(out.trajectory.t_s, ref.t_s[late] - 1e-9)
    assert np.abs(out.trajectory.pos_n[j] - ref.pos_n[late]).max() < 1.0


@pytest.mark.parametrize("seed", [1, 2])
def test_a_burst_is_screened_in_a_record_without_a_static_phase(seed):
    """Issue 19: a slalom recorded from the middle of the run (no static phase, no final stop) with an 8 m burst on
    8 fixes. The screening's spread is measured around each increment; raised to the run's median spread (the
    turns', where no static phase pulls it down) it hid the burst, whose σ then inflated the GNSS σ (×2.9–5.6)."""
    moving = dict(start_in_motion=True, final_stop=False, imu_saturation=False)
    burst = [{"start_s": 20.0, "fixes": 8, "offset_m": 8.0, "azimuth_deg": 0.0}]
    clean, run = _sim("slalom", seed, **moving), _sim("slalom", seed, gnss_multipath_bursts=burst, **moving)
    faulty = np.flatnonzero(np.linalg.norm(run.gnss_pos_n - clean.gnss_pos_n, axis=1) > 1e-6)
    assert len(faulty) == 8
    assert _screen(clean).position_ok.all()
    s = _screen(run)
    assert np.array_equal(np.flatnonzero(~s.position_ok), faulty), s.summary()
