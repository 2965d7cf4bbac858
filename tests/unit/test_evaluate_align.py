"""Interpolation of the reference, time-offset recovery, boresight estimation and the Euler-angle Jacobian."""
import numpy as np
import pytest

from skinav_graph.data.samples import Trajectory
from skinav_graph.core.errors import DataError
from skinav_graph.evaluate import estimate_boresight, estimate_time_offset, evaluate, interpolate_trajectory
from skinav_graph.nav.rotations import (R_from_euler, attitude_error_n, euler_from_R, euler_jacobian_phi_n, exp_so3,
                                        wrap_angle)
from helpers.evaluate_cases import from_arrays, trajectory, truth


# ---------------------------------------------------------------- Euler Jacobian
def test_euler_jacobian_matches_central_differences():
    rng = np.random.default_rng(3)
    rph = np.column_stack([rng.uniform(-np.pi, np.pi, 50), rng.uniform(-1.3, 1.3, 50), rng.uniform(-np.pi, np.pi, 50)])
    R = R_from_euler(rph)
    J = euler_jacobian_phi_n(R)
    h = 1e-6
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        num = wrap_angle(euler_from_R(exp_so3(e) @ R) - euler_from_R(exp_so3(-e) @ R)) / (2 * h)
        np.testing.assert_allclose(J[:, :, i], num, atol=2e-8)


def test_euler_jacobian_known_values():
    # Level, heading 0: φ_n about N, E, D are exactly roll, pitch, heading rates.
    np.testing.assert_allclose(euler_jacobian_phi_n(np.eye(3)), np.eye(3), atol=1e-15)
    # Heading 90°: a rotation about north is a (negative) pitch change, about east a roll change.
    J = euler_jacobian_phi_n(R_from_euler(np.array([0.0, 0.0, np.pi / 2])))
    np.testing.assert_allclose(J, [[0, 1, 0], [-1, 0, 0], [0, 0, 1]], atol=1e-15)


# ---------------------------------------------------------------- interpolation
def _polynomial_traj(t):
    c = np.array([[1.0, 2.0, -1.0], [3.0, -1.5, 0.2], [0.7, 0.4, -0.3], [-0.05, 0.02, 0.01]])  # p = Σ c_k t^k
    pos = sum(c[k] * t[:, None] ** k for k in range(4))
    vel = sum(k * c[k] * t[:, None] ** (k - 1) for k in range(1, 4))
    w = np.array([0.3, -0.2, 0.9])                       # constant body rate: geodesic, SLERP is exact
    R0 = R_from_euler(np.array([0.2, -0.1, 2.0]))
    R = R0 @ exp_so3(t[:, None] * w)
    return pos, vel, R


def test_cubic_interpolation_recovers_cubic_motion_and_linear_does_not():
    t_ref = np.arange(0.0, 10.01, 1.0)                    # sparse (1 Hz) reference
    ref = from_arrays(t_ref, *_polynomial_traj(t_ref))
    tq = np.arange(0.05, 9.96, 0.1)
    pos, vel, R = _polynomial_traj(tq)
    cub = interpolate_trajectory(ref, tq, method="cubic")
    np.testing.assert_allclose(cub.pos_n, pos, atol=1e-9)
    np.testing.assert_allclose(cub.vel_n, vel, atol=1e-9)
    assert np.abs(attitude_error_n(cub.R_nb, R)).max() < 1e-12
    lin = interpolate_trajectory(ref, tq, method="linear")
    assert np.abs(lin.pos_n - pos).max() > 0.05          # chord error of the curved path
    assert np.abs(attitude_error_n(lin.R_nb, R)).max() < 1e-12   # SLERP either way


def test_linear_interpolation_exact_for_linear_motion_and_covariance():
    t = np.array([0.0, 1.0, 3.0])
    pos = np.array([[0.0, 0, 0], [2.0, 1, -1], [6.0, 3, -3]])
    vel = np.tile([2.0, 1.0, -1.0], (3, 1))
    cov = np.stack([np.eye(9) * s for s in (1.0, 3.0, 7.0)])
    ref = Trajectory(t, pos, vel, np.tile([1.0, 0, 0, 0], (3, 1)), cov)
    out = interpolate_trajectory(ref, np.array([0.5, 2.0]), method="linear")
    np.testing.assert_allclose(out.pos_n, [[1.0, 0.5, -0.5], [4.0, 2.0, -2.0]], atol=1e-14)
    np.testing.assert_allclose(out.cov_nav[:, 0, 0], [2.0, 5.0])


def test_ski_reference_at_100hz_interpolates_far_below_the_errors_scored():
    t_ref = np.arange(0.0, 20.0, 0.01)
    ref = trajectory(t_ref)
    tq = np.arange(0.0037, 19.98, 0.0123)
    pos, vel, R = truth(tq)
    out = interpolate_trajectory(ref, tq)
    assert np.abs(out.pos_n - pos).max() < 1e-6
    assert np.abs(out.vel_n - vel).max() < 1e-5
    # SLERP is exact for constant rates only: chord error ≈ α dt²/8 with α ≈ 5 rad/s² here (6e-5 rad)
    assert np.abs(attitude_error_n(out.R_nb, R)).max() < 1.5e-4


def test_interpolation_outside_span_or_bad_method_raises():
    ref = trajectory(np.arange(0.0, 2.0, 0.01))
    with pytest.raises(DataError, match="leave the trajectory span"):
        interpolate_trajectory(ref, np.array([0.5, 2.5]))
    with pytest.raises(DataError, match="interpolation method"):
        interpolate_trajectory(ref, np.array([0.5]), method="spline")


# ---------------------------------------------------------------- time offset
@pytest.mark.parametrize("offset", [0.0731, -0.1234, 0.0])
def test_time_offset_of_a_known_shift_is_recovered(offset):
    t_ref = np.arange(0.0, 30.0, 0.01)
    ref = trajectory(t_ref)
    t_sol = np.arange(1.002, 29.0, 0.01)                 # solution clock: event at true time τ stamped τ + offset
    sol = from_arrays(t_sol, *truth(t_sol - offset))
    est = estimate_time_offset(sol, ref, max_offset_s=0.2)
    assert abs(est - offset) < 1e-5
    ev = evaluate(sol, ref, estimate_time_offset=True, estimate_boresight=False)
    assert abs(ev.metrics["time_offset_s"] - offset) < 1e-5
    assert ev.metrics["rms"]["e"] < 1e-3 and ev.metrics["rms"]["heading"] < 1e-2
    if offset != 0.0:                                     # ignoring the offset costs real error
        plain = evaluate(sol, ref, estimate_boresight=False)
        assert plain.metrics["rms"]["ve"] > 100 * ev.metrics["rms"]["ve"]


def test_time_offset_search_stays_inside_its_bound():
    t_ref = np.arange(0.0, 30.0, 0.01)
    t_sol = np.arange(1.0, 29.0, 0.01)
    sol = from_arrays(t_sol, *truth(t_sol - 0.35))
    est = estimate_time_offset(sol, trajectory(t_ref), max_offset_s=0.2)
    assert -0.2 <= est <= 0.2 and est > 0.19
    with pytest.raises(DataError, match="must be positive"):
        estimate_time_offset(sol, trajectory(t_ref), max_offset_s=0.0)


# ---------------------------------------------------------------- boresight
def _angle_deg(R):
    return np.degrees(np.linalg.norm(attitude_error_n(np.eye(3), R)))


@pytest.mark.parametrize("bore_rph_deg", [(1.0, -2.0, 3.0), (178.0, 40.0, -95.0)])
def test_known_boresight_is_recovered_noise_free(bore_rph_deg):
    t = np.arange(0.0, 20.0, 0.01)
    pos, vel, R_ref = truth(t)
    R_b = R_from_euler(np.radians(bore_rph_deg))
    R_hat = estimate_boresight(R_ref, R_ref @ R_b)
    assert _angle_deg(R_hat.T @ R_b) < 1e-6
    ev = evaluate(from_arrays(t, pos, vel, R_ref @ R_b), from_arrays(t, pos, vel, R_ref))
    np.testing.assert_allclose(ev.metrics["boresight_deg"], bore_rph_deg, atol=1e-6)
    for k in ("roll", "pitch", "heading"):
        assert ev.metrics["max"][k] < 1e-6


def test_boresight_with_attitude_noise_within_expected_accuracy():
    rng = np.random.default_rng(11)
    t = np.arange(0.0, 30.0, 0.01)
    pos, vel, R_ref = truth(t)
    R_b = R_from_euler(np.radians([0.7, -1.2, 2.5]))
    sigma = np.radians(0.5)
    R_sol = exp_so3(rng.normal(0.0, sigma, (len(t), 3))) @ R_ref @ R_b
    R_hat = estimate_boresight(R_ref, R_sol)
    err = np.degrees(attitude_error_n(np.eye(3), R_hat.T @ R_b))
    per_axis_sigma_deg = 0.5 / np.sqrt(len(t))           # mean of N isotropic errors
    assert np.abs(err).max() < 5 * per_axis_sigma_deg
    assert np.abs(err).max() > 1e-4                       # noise did enter


def test_no_boresight_estimate_leaves_the_misalignment_as_error():
    t = np.arange(0.0, 10.0, 0.01)
    pos, vel, R_ref = truth(t)
    R_b = R_from_euler(np.radians([0.0, 0.0, 2.0]))       # yaw misalignment
    ev = evaluate(from_arrays(t, pos, vel, R_ref @ R_b), from_arrays(t, pos, vel, R_ref), estimate_boresight=False)
    assert ev.metrics["boresight_deg"] == [0.0, 0.0, 0.0]
    assert 1.0 < ev.metrics["rms"]["heading"] < 3.0


def test_time_offset_with_velocity_noise_within_expected_accuracy():
    rng = np.random.default_rng(2)
    t_ref = np.arange(0.0, 30.0, 0.01)
    t_sol = np.arange(1.0, 29.0, 0.01)
    pos, vel, R = truth(t_sol - 0.05)
    sigma_v = 0.05
    sol = from_arrays(t_sol, pos, vel + rng.normal(0.0, sigma_v, vel.shape), R)
    est = estimate_time_offset(sol, trajectory(t_ref), max_offset_s=0.2)
    # least squares: σ_d = σ_v / sqrt(Σ|a|²) over the samples used
    accel = np.gradient(vel, t_sol, axis=0)
    sigma_d = sigma_v / np.sqrt(np.sum(accel ** 2))
    assert abs(est - 0.05) < 5 * sigma_d and sigma_d < 1e-4


def test_interpolation_at_the_own_sample_times_is_exact():
    ref = trajectory(np.arange(0.0, 5.0, 0.01))
    assert interpolate_trajectory(ref, ref.t_s.copy()) is ref
    inner = interpolate_trajectory(ref, ref.t_s[10:-10])
    np.testing.assert_allclose(inner.pos_n, ref.pos_n[10:-10], atol=1e-12)
    np.testing.assert_allclose(inner.quat_nb_wxyz, ref.quat_nb_wxyz[10:-10], atol=1e-12)
