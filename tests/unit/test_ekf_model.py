"""The EKF's error model against the mechanization and the measurement functions it linearises."""
import math

import numpy as np
import pytest

from skinav_graph.nav.earth import LocalFrame
from skinav_graph.models import error_state as es
from skinav_graph.solvers.ekf import model as mdl
from skinav_graph.problem.problem import prepare_problem
from skinav_graph.nav.rotations import R_from_euler
from skinav_graph.models.strapdown import from_n, state_tuple, step_tuple

from helpers.synthetic_runs import constant_attitude_run

FRAME = LocalFrame(46.30, 7.48, 2200.0)


@pytest.fixture(scope="module")
def model():
    """Every state the models can have: biases, disturbances, GNSS error, local field error, time offsets."""
    run, _ = constant_attitude_run(static_s=2.0)
    problem = prepare_problem(run.replace(metadata={"synchronous_clocks": False}))
    return mdl.make_model(problem), problem


def _imu_sequence(k=10, dt=0.01):
    """A hard ski turn: 2.5 g load, 90 °/s roll and yaw rates, changing within the interval."""
    t = np.arange(1, k + 1) * dt
    f = np.column_stack([3.0 + 2.0 * np.sin(8 * t), 6.0 * np.cos(5 * t), -22.0 + 4.0 * t])
    w = np.column_stack([1.6 * np.cos(6 * t), 0.4 + 0.2 * t, 1.5 * np.sin(4 * t + 0.3)])
    return f, w, dt


def _propagate(x, xb, m, f, w, dt, perturb=None):
    """Strapdown over the samples with the sensor corrections of ``xb`` (+ a perturbation of the truth)."""
    ba, bg = es.sensor_correction(xb, m)
    dV = np.zeros(3)
    R_first = es.R_of(x)
    for fj, wj in zip(f, w):
        x, dv = step_tuple(x, *(fj - ba), *(wj - bg), dt)
        dV += dv
    return x, dV, R_first


def _phi_pair(m, k):
    x0 = state_tuple(from_n(FRAME, np.array([120.0, -40.0, 30.0]), np.array([14.0, -9.0, 4.0]),
                            R_from_euler(np.radians([35.0, -12.0, 160.0]))))
    xb = np.zeros(m.n)
    f, w, dt = _imu_sequence(k)
    x1, dV, R0 = _propagate(x0, xb, m, f, w, dt)
    Phi, Q = mdl.Transition(m)(k * dt, 0.5 * (R0 + es.R_of(x1)), dV, x1[0], x1[2], x1[3:6])
    eps = np.full(m.n, 1e-6)
    eps[:3] = 1e-2
    eps[3:6] = 1e-3
    eps[6:9] = 1e-4
    Phi_num = np.zeros((m.n, m.n))
    for i in range(m.n):
        dx = np.zeros(m.n)
        dx[i] = eps[i]
        # the true trajectory starts at x0 ⊕ δx_nav and has the sensor errors xb + δx_extra
        xt0, xbt = es.apply_correction(x0, xb, dx)
        xt1, *_ = _propagate(xt0, xbt, m, f, w, dt)
        col = np.zeros(m.n)
        col[:9] = es.state_difference(xt1, x1)
        col[9:] = (xbt * np.exp(-m.inv_tau * k * dt))[9:]      # GM states decay, constants stay
        Phi_num[:, i] = col / eps[i]
    return Phi, Phi_num


def _col_err(Phi, Phi_num, rows, i):
    scale = max(np.abs(Phi_num[:, i]).max(), 1e-12)
    return np.abs(Phi[rows, i] - Phi_num[rows, i]).max() / scale


def test_one_step_transition_matches_finite_differences_of_the_mechanization(model):
    """Φ of one IMU sample against finite differences of strapdown.step_tuple on the error state, in a
    2.5 g, 90 °/s turn: every entry within 1e-3 of its column's scale."""
    m, _ = model
    Phi, Phi_num = _phi_pair(m, 1)
    for i in range(m.n):
        assert _col_err(Phi, Phi_num, slice(None), i) < 1e-3, m.names[i]


def test_interval_transition_matches_finite_differences_of_the_mechanization(model):
    """Over a 0.1 s covariance interval (10 samples, the default) in the same turn, the first-order couplings
    p←v, v←φ, v←b_a, φ←b_g stay within 2e-3 of the column scale. The second-order products (p, v ← b_g
    through φ, ~1e-3 of the column) use the interval's mean specific force and attitude and are within 1e-2.
    (On a simulated run, a 0.01 s interval gave the same errors and sigmas to three digits.)"""
    m, _ = model
    Phi, Phi_num = _phi_pair(m, 10)
    first_order = {"p": slice(0, 3), "v": slice(3, 6), "phi": slice(6, 9)}
    for i, name in enumerate(m.names):
        rows = first_order["v"] if name.startswith(("ba", "phi")) else \
            first_order["phi"] if name.startswith("bg") else slice(None)
        assert _col_err(Phi, Phi_num, rows, i) < 2e-3, name
        assert _col_err(Phi, Phi_num, slice(None), i) < 1e-2, name
    # the cross terms that matter are really there (not trivially zero)
    assert abs(Phi[3, 7]) > 0.1 and abs(Phi[6, m.bg[0]]) > 0.05 and abs(Phi[3, m.ba[0]]) > 0.05


def test_process_noise_is_symmetric_psd_and_exact_for_gauss_markov(model):
    m, _ = model
    R = R_from_euler(np.radians([10.0, 20.0, 30.0]))
    Phi, Q = mdl.Transition(m)(0.1, R, (0.3, -0.2, -0.98), 0.8, 2000.0, (5.0, 1.0, -0.5))
    assert np.allclose(Q, Q.T)
    assert np.linalg.eigvalsh(Q).min() > -1e-18
    gm = np.flatnonzero(m.inv_tau > 0)
    for i in gm:
        phi = math.exp(-0.1 * m.inv_tau[i])
        sigma2 = m.q_gm[i] / (2.0 * m.inv_tau[i])
        assert Q[i, i] == pytest.approx(sigma2 * (1.0 - phi**2), rel=1e-9)
        assert Phi[i, i] == pytest.approx(phi, rel=1e-12)
    # velocity random walk and attitude random walk of the white noise, and of an interval's own densities (the
    # velocity's carries 3 % of attitude noise through the 10 m/s² specific force: [f×]² q_g Δt³/3)
    assert Q[3, 3] == pytest.approx(m.q_accel[0] * 0.1, rel=5e-2)
    assert Q[6, 6] == pytest.approx(m.q_gyro[0] * 0.1, rel=1e-2)
    q_a, q_g = 4.0 * m.q_accel, 9.0 * m.q_gyro
    _, Q2 = mdl.Transition(m)(0.1, np.eye(3), (0.3, -0.2, -0.98), 0.8, 2000.0, (5.0, 1.0, -0.5), q_a, q_g)
    coupling = Q[3, 3] - m.q_accel[0] * 0.1          # grows with the gyro density
    assert Q2[3, 3] == pytest.approx(q_a[0] * 0.1 + 9.0 * coupling, rel=1e-2)
    assert Q2[6, 6] == pytest.approx(q_g[0] * 0.1, rel=1e-2)


def test_backward_transition_inverts_forward(model):
    m, _ = model
    R = R_from_euler(np.radians([40.0, -5.0, 100.0]))
    T = mdl.Transition(m)
    dV = np.array([1.0, -0.5, -0.98])
    vel = (10.0, 3.0, 2.0)
    Pf, Qf = T(0.1, R, dV, 0.8, 2000.0, vel)
    Pf = Pf.copy()
    Pb, Qb = T(-0.1, R, -dV, 0.8, 2000.0, vel)      # the increments of the reversed interval
    assert np.abs(Pb @ Pf - np.eye(m.n)).max() < 1e-4
    assert np.linalg.eigvalsh(Qb).min() > -1e-15
    assert np.allclose(np.diag(Qb)[:9], np.diag(Qf)[:9], rtol=0.05, atol=1e-18)


def test_apply_correction_and_state_difference_are_inverse():
    x = state_tuple(from_n(FRAME, np.array([500.0, -200.0, 100.0]), np.array([20.0, 3.0, -2.0]),
                           R_from_euler(np.radians([60.0, -30.0, -100.0]))))
    dx = np.array([0.7, -0.4, 0.2, 0.05, -0.02, 0.01, 0.01, -0.02, 0.015])
    x1, _ = es.apply_correction(x, np.zeros(9), dx)
    assert np.abs(es.state_difference(x1, x) - dx).max() < 1e-7
    R = es.R_of(x1)
    assert np.abs(R @ R.T - np.eye(3)).max() < 1e-14


def test_small_angle_n_to_local_rotation_matches_the_frame():
    for pos in ([2000.0, -1500.0, 300.0], [-800.0, 2500.0, -100.0]):
        lat, lon, _ = FRAME.to_geodetic(np.array(pos))
        theta = es.n_to_l_angle(math.radians(lat), math.radians(lon), FRAME.lat0_rad, FRAME.lon0_rad)
        v = np.array([22.0, 1.3, 42.5])
        exact = FRAME.R_n_local(np.array(pos)).T @ v
        assert np.abs(es.rotate_n_to_l(v, theta) - exact).max() < 1e-5 * np.linalg.norm(v)
        assert np.linalg.norm(theta) > 1e-4      # the test moves far enough to matter
