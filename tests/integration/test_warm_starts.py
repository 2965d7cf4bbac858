"""Bounded cost (issue 19): the solves after the first start from the solution before — on stamps shifted by the time
offsets (models.timing.solve_recentred), after a poor start, in the post-fit loop (solvers.robust) — and end where a
solve from scratch ends."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from skinav_graph.core.settings import from_mapping
from skinav_graph.models.timing import recentred_at
from skinav_graph.nav.rotations import R_from_euler, attitude_error_n
from skinav_graph.problem.problem import prepare_problem
from skinav_graph.sim import SimulationSettings, simulate
from skinav_graph.solvers import robust
from skinav_graph.solvers.graph import GraphSettings, solve_batch
from skinav_graph.solvers.graph import batch as B
from skinav_graph.solvers.graph import common as C
from skinav_graph.solvers.graph import warm as W
from skinav_graph.solvers.registry import run_solver, solver_function

from helpers.calibration_cases import short_run, with_time_offset


@pytest.fixture(scope="module")
def late():
    """A giant slalom whose IMU is 20 ms late against GPS time (the offset estimated)."""
    return prepare_problem(with_time_offset(short_run("giant_slalom", 1), 0.020))


def test_a_solution_is_mapped_onto_shifted_stamps(late):
    """A warm start solved on stamps shifted 30 ms less than the model's: every keyframe takes the state 30 ms later
    on the old clock — exact for a cubic position, a constant turn rate and linear biases."""
    p = late.recentred(0.030, 0.0)
    model = C.prepare(p, GraphSettings())
    t_old = np.arange(model.kf.t_s[0] - 1.0, model.kf.t_s[-1] + 1.0, 0.37)
    pos = lambda t: np.stack([0.2 * t**3 - t, 5.0 * t, 0.01 * t**2], axis=-1)
    vel = lambda t: np.stack([0.6 * t**2 - 1.0, np.full_like(t, 5.0), 0.02 * t], axis=-1)
    rot = lambda t: R_from_euler(np.stack([0.1 + 0 * t, -0.2 + 0 * t, 0.3 * t], axis=-1))
    lin = lambda t, a: np.outer(t, a) + 0.01
    old = C.empty_states(len(t_old))
    old.pos_n[:], old.vel_n[:], old.R_nb[:] = pos(t_old), vel(t_old), rot(t_old)
    old.accel_bias_b[:], old.gyro_bias_b[:] = lin(t_old, [1e-3, 2e-3, 3e-3]), lin(t_old, [1e-5, -1e-5, 2e-5])
    old.time_offset_gnss_s = 0.004
    warm = W.GraphWarm(t_old, p.timing.applied_gnss_s - 0.030, 0.0, old, None, None)
    st = W.warm_states(model, warm, C.initial_states(model))
    t = model.kf.t_s + 0.030
    assert np.abs(st.pos_n - pos(t)).max() < 1e-9 and np.abs(st.vel_n - vel(t)).max() <= 1.2 * 0.37**2 / 8    # linear: v″h²/8
    assert np.degrees(np.abs(attitude_error_n(st.R_nb, rot(t))).max()) < 1e-9
    assert np.abs(st.accel_bias_b - lin(t, [1e-3, 2e-3, 3e-3])).max() < 1e-12
    assert st.time_offset_gnss_s == pytest.approx(0.004 - 0.030)          # the residual loses the shift


@pytest.mark.parametrize("name", ["graph_batch", "graph_isam2"])
def test_recentring_starts_warm_and_ends_where_a_cold_solve_ends(late, name):
    """The offsets are located, the run shifted and solved again from the solution before; the full solve on the
    last shift (iSAM2's from the batch solution) agrees with a solve of that problem from dead reckoning."""
    out = solver_function(name)(late, GraphSettings())
    cal = out.stats.calibration
    assert cal.recentred >= 1 and abs(cal.time_offset_gnss_s - 0.020) < 0.002
    assert out.stats.details["start"] == "warm" and out.timings_s["recentring"] > 0.0
    final = recentred_at(late, out.warm.applied_gnss_s, out.warm.applied_mag_s)
    cold, _, _ = B._solve_once("graph_batch", final, GraphSettings(), None, None, cal.recentred, True)
    assert cold.stats.details["start"] == "dead_reckoning"
    a, b = out.trajectory, cold.trajectory
    assert np.abs(a.pos_n - b.pos_n).max() < (2e-3 if name == "graph_batch" else 0.05)
    assert np.degrees(np.abs(attitude_error_n(a.R_nb, b.R_nb)).max()) < (2e-3 if name == "graph_batch" else 0.05)
    sa, sb = np.sqrt(np.diagonal(a.cov_nav, axis1=1, axis2=2)), np.sqrt(np.diagonal(b.cov_nav, axis1=1, axis2=2))
    assert np.abs(sa / sb - 1.0).max() < (0.01 if name == "graph_batch" else 0.05)
    assert abs(cold.stats.calibration.time_offset_gnss_s - cal.time_offset_gnss_s) < 2e-4


def test_the_ekf_takes_over_the_forward_pass_that_found_the_offsets(late, monkeypatch):
    """One forward pass from the start per shift: the full solve smooths the last one (the magnetometer's
    regating passes resume it)."""
    from skinav_graph.solvers.ekf import solver as ekf
    fresh = []
    orig = ekf.forward
    monkeypatch.setattr(ekf, "forward", lambda *a, resume=None, **k: (fresh.append(resume is None),
                                                                       orig(*a, resume=resume, **k))[1])
    out = ekf.solve(late)
    assert out.stats.calibration.recentred >= 1 and out.timings_s["recentring"] > 0.0
    assert sum(fresh) == out.stats.calibration.recentred + 1


def test_a_poor_start_stops_early_and_restarts_from_the_forward_filter():
    """No static phase, 3 °/s gyro and 0.5 m/s² accelerometer turn-on biases: the dead-reckoned start needs far more
    than first_attempt_iterations; the first pass stops there (it ran 150 iterations before) and the solve starts
    from the EKF's forward pass."""
    s = from_mapping(SimulationSettings, {"start_in_motion": True, "turn_on_bias_gyro_dps": 3.0,
                                          "turn_on_bias_accel_mps2": 0.5, "with_magnetometer": False})
    p = prepare_problem(simulate("giant_slalom", seed=2, settings=s))
    settings = GraphSettings()
    out = solve_batch(p, settings)
    first = out.stats.details["first_attempt"]["checks"][0]
    assert "robust_restart" in out.stats.fallbacks and first["value"] == settings.first_attempt_iterations
    assert out.stats.details["start"] == "first_pass" and out.stats.converged
    assert {"robust_first_attempt", "robust_first_pass"} <= set(out.timings_s)
    with pytest.raises(B._PoorStart):
        B._solve_once("graph_batch", p, settings, None, None, 0, False, cap=settings.first_attempt_iterations)


def test_the_post_fit_loop_resolves_from_the_solution_in_hand():
    """An 8 m multipath burst hidden in the slalom's unresolved turns: the loop excludes it and solves again — from
    the solution in hand, to the solution a solve from scratch of the same exclusions gives."""
    s = from_mapping(SimulationSettings, {"static_duration_s": 60.0, "end_static_s": 3.0, "imu_saturation": False,
                                          "gnss_multipath_bursts": [{"start_s": 20.0, "fixes": 10, "offset_m": 8.0,
                                                                     "azimuth_deg": 90.0}]})
    p = prepare_problem(simulate("slalom", seed=1, settings=s))
    warm = run_solver("graph_batch", p)
    assert warm.stats.details["solves"] >= 2 and warm.stats.details["start"] == "warm"
    assert warm.timings_s["postfit_solves"] > 0.0 and warm.warm is None        # nothing solver-private leaves
    cold = robust.solve(lambda q, settings, progress, start=None: solve_batch(q, settings, progress), p,
                        GraphSettings())
    assert cold.stats.details["solves"] == warm.stats.details["solves"]
    assert cold.stats.details["gnss_excluded_after_fit"] == warm.stats.details["gnss_excluded_after_fit"]
    assert np.abs(cold.trajectory.pos_n - warm.trajectory.pos_n).max() < 2e-3


def test_the_ekf_filters_again_from_the_smoothed_start_after_a_poor_one(monkeypatch):
    """A car drive started in motion with an ADIS16405's raw turn-on biases (seed 5: 1 m/s² and 3.8 °/s on an
    axis): the forward pass linearized on a start metres per second² and degrees off keeps an error of 3.9σ in
    pitch after smoothing; filtered again from the smoothed start (the alignment's covariance unchanged) the
    pitch error is 1.0σ, as from the true start."""
    from skinav_graph.solvers.ekf import solver as ekf
    s = from_mapping(SimulationSettings, {"start_in_motion": True, "start_in_motion_after_s": 20.0,
                                          "final_stop": False, "with_magnetometer": False, "gnss_rate_hz": 5.0,
                                          "imu_profile": "adis16405"})
    run = simulate("car", seed=5, settings=s)
    p = prepare_problem(run)

    def pitch_z(out):
        from skinav_graph.evaluate.metrics import error_sigma, error_values
        t, ref = out.trajectory, run.reference
        e = error_values(t.pos_n, t.vel_n, t.R_nb, ref.pos_n, ref.vel_n, ref.R_nb)[:, 7]
        return float(np.sqrt(np.mean((e / error_sigma(t.cov_nav, t.R_nb)[:, 7]) ** 2)))

    out = ekf.solve(p)
    assert out.stats.details["relinearized_start"] == 1 and pitch_z(out) < 1.3
    monkeypatch.setattr(ekf, "RELINEARIZE_PASSES", 0)
    once = ekf.solve(p)
    assert "relinearized_start" not in once.stats.details and pitch_z(once) > 2.5
