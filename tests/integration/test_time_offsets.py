"""Temporal calibration (skinav_graph.models.timing): the IMU–GNSS and magnetometer–IMU time offsets estimated
by both solver families, the output on GPS time with honest σ."""
from __future__ import annotations

import numpy as np
import pytest

from skinav_graph.data.samples import Trajectory
from skinav_graph.core.errors import ConfigError
from skinav_graph.evaluate import evaluate
from skinav_graph.problem.settings import ModelSettings
from skinav_graph.models.timing import TimeOffsetSettings, restamp, shifted_run, state_rates, time_offset_model
from skinav_graph.problem.problem import prepare_problem
from skinav_graph.nav.rotations import R_from_euler, quat_wxyz_from_R
from skinav_graph.core.settings import from_mapping
from skinav_graph.solvers.registry import settings_class, solver_function

from helpers.calibration_cases import short_run, with_time_offset

SOLVERS = ("graph_batch", "ekf_rts")


def _turning_trajectory(n=201, dt=0.01, v=(12.0, -3.0, 1.0), yaw_rate=0.8, cov=None):
    t = np.arange(n) * dt
    pos = np.outer(t, v)
    R = R_from_euler(np.column_stack([np.zeros(n), np.zeros(n), yaw_rate * t]))
    return Trajectory(t, pos, np.tile(v, (n, 1)), quat_wxyz_from_R(R), cov)


def test_state_rates_are_velocity_acceleration_and_the_n_frame_turn_rate():
    traj = _turning_trajectory()
    xd = state_rates(traj)
    assert np.allclose(xd[:, 0:3], [12.0, -3.0, 1.0])
    assert np.allclose(xd[:, 3:6], 0.0, atol=1e-9)
    assert np.allclose(xd[:, 6:9], [0.0, 0.0, 0.8], atol=1e-9)


def test_restamp_moves_to_gps_time_and_adds_the_offsets_uncertainty():
    """t − δt̂; cov += ẋ σ² ẋᵀ + c ẋᵀ + ẋ cᵀ. Where the IMU-clock errors absorb the offset entirely
    (e_x = −ẋ e_δt, so cov = ẋ σ² ẋᵀ and c = −ẋ σ²), the output at GPS time is exact: its covariance is zero."""
    sigma = 0.01
    xd = np.r_[12.0, -3.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.8]
    absorbed = np.tile(np.outer(xd, xd) * sigma**2, (201, 1, 1))
    traj = _turning_trajectory(cov=absorbed)
    out = restamp(traj, 0.025, sigma**2, np.tile(-xd * sigma**2, (201, 1)))
    assert np.allclose(out.t_s, traj.t_s - 0.025) and np.array_equal(out.pos_n, traj.pos_n)
    assert np.abs(out.cov_nav).max() < 1e-12
    independent = restamp(traj, 0.025, sigma**2)            # no correlation: the variances add
    assert np.allclose(independent.cov_nav, 2.0 * absorbed, rtol=1e-6, atol=1e-15)
    assert np.allclose(np.sqrt(independent.cov_nav[:, 8, 8]), np.sqrt(2.0) * 0.8 * sigma)    # 0.8 rad/s × 10 ms


def test_auto_estimates_unless_the_run_declares_synchronous_clocks():
    run = short_run("giant_slalom", 1)
    assert run.metadata["synchronous_clocks"] is True                   # the simulator knows its clocks
    auto = TimeOffsetSettings()
    assert not time_offset_model(auto, run, True).estimate_gnss
    logger = with_time_offset(run)
    tm = time_offset_model(auto, logger, True)
    assert tm.estimate_gnss and tm.gnss_sigma_s == 0.1 and tm.mag_sigma_s == 0.02
    assert time_offset_model(auto, logger, False).mag_sigma_s == 0.0    # no magnetometer
    assert time_offset_model(TimeOffsetSettings(estimate=True), run, True).estimate_gnss
    assert not time_offset_model(TimeOffsetSettings(estimate=False), logger, True).estimate_gnss


def test_shifted_run_moves_the_imu_and_magnetometer_stamps():
    run = short_run("giant_slalom", 1)
    s = shifted_run(run, 0.125, 0.01)
    assert np.allclose(s.imu.t_s, run.imu.t_s - 0.125) and np.allclose(s.mag.t_s, run.mag.t_s - 0.115)
    assert np.array_equal(s.gnss.t_s, run.gnss.t_s)


def test_time_offset_settings_are_checked():
    with pytest.raises(ConfigError, match=r"model\.time_offset\.estimate.*one of auto, True, False, got 'maybe'"):
        from_mapping(ModelSettings, {"time_offset": {"estimate": "maybe"}}, key_path="model")
    with pytest.raises(ConfigError, match=r"model\.time_offset\.gnss_sigma_s.*> 0"):
        from_mapping(ModelSettings, {"time_offset": {"gnss_sigma_s": 0.0}}, key_path="model")
    with pytest.raises(ConfigError, match="did you mean 'max_abs_s'"):
        from_mapping(ModelSettings, {"time_offset": {"max_abs": 1.0}}, key_path="model")


def _solve(name, run, model=None):
    problem = prepare_problem(run, from_mapping(ModelSettings, model or {}))
    return solver_function(name)(problem, settings_class(name)())


def _rms(run, out):
    ev = evaluate(out.trajectory, run.reference, estimate_boresight=False,
                  motion_window=(run.motion_start_s, run.motion_end_s))
    return ev.metrics["rms"]


@pytest.mark.parametrize("scenario", ["giant_slalom", "downhill"])
@pytest.mark.parametrize("solver", SOLVERS)
def test_a_20_ms_imu_latency_and_a_magnetometer_lag_are_recovered(scenario, solver):
    """The IMU 20 ms late against GPS time and its magnetometer sample stamped t taken at IMU time t + 15 ms
    (seed 1): both offsets are found to ±2 ms and within 3σ, the run is solved again about them (the first-order
    models see the remainder), and attitude and velocity are as good as on the same run without offsets, solved
    alike (RMS within 1.2×; what estimating costs on a run that has no offset is in docs/results/accuracy.md)."""
    run = short_run(scenario, 1)
    out = _solve(solver, with_time_offset(run, 0.020, 0.015))
    cal = out.stats.calibration
    for value, sigma, true in ((cal.time_offset_gnss_s, cal.time_offset_gnss_sigma_s, 0.020),
                               (cal.time_offset_mag_s, cal.time_offset_mag_sigma_s, 0.015)):
        assert abs(value - true) < 0.002 and abs(value - true) < 3.0 * sigma, (value, sigma, true)
    assert 0.0005 < cal.time_offset_gnss_sigma_s < 0.003 and cal.recentred == 1
    assert out.stats.to_dict()["calibration"]["time_offset_gnss_s"] == pytest.approx(cal.time_offset_gnss_s)
    assert np.allclose(out.trajectory.t_s, run.imu.t_s + 0.020 - cal.time_offset_gnss_s)     # on GPS time
    base = _rms(run, _solve(solver, with_time_offset(run, 0.0)))
    rms = _rms(run, out)
    for key in ("ve", "vn", "vd", "roll", "pitch", "heading"):
        assert rms[key] <= 1.2 * base[key], (key, rms[key], base[key])


def test_an_offset_beyond_the_bound_is_held_there_and_reported():
    out = _solve("ekf_rts", with_time_offset(short_run("giant_slalom", 1), 0.020),
                 {"time_offset": {"max_abs_s": 0.01, "recentre_s": 1.0}})
    cal = out.stats.calibration
    assert cal.bound_hit and "time_offset_bound" in out.stats.fallbacks
    assert abs(cal.time_offset_gnss_s) <= 0.01 + 1e-12
    assert "bound" in cal.describe()



def test_post_fit_residuals_use_the_offset_each_keyframe_was_solved_with():
    """A chunked solve finalizes each chunk's keyframes with that chunk's offset estimate (offsets_kf); the
    post-fit residuals and their accept flags must use it, not the last chunk's: on an RTK drive the last
    chunk's offset made graph_fixed_lag reject half of its clean fixes."""
    from skinav_graph.solvers.graph import GraphSettings
    from skinav_graph.solvers.graph import common as C
    from skinav_graph.solvers.graph.output import innovations
    p = prepare_problem(with_time_offset(short_run("giant_slalom", 1), 0.020))
    model = C.prepare(p, GraphSettings())
    assert model.estimate_offset_gnss
    st = C.initial_states(model)
    st.time_offset_gnss_s = 0.0
    base = innovations(model, st, None)[0]
    st.offsets_kf = np.full(len(model.kf), 0.05)
    moved = innovations(model, st, None)[0]
    k = model.kf_of_fix[model.in_span]
    v_ant = np.array([st.vel_n[kk] + model.antenna_rate_term(int(kk), st.R_nb[kk], st.gyro_bias_b[kk]) for kk in k])
    assert np.allclose(base.residual - moved.residual, 0.05 * v_ant, atol=1e-9)      # the antenna 50 ms later
    assert np.abs(0.05 * v_ant).max() > 0.01                     # the initial states move: the check can fail
