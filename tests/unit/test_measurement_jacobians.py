"""One numerical-Jacobian test for every measurement object's residual (skinav_graph.models.measurements): H
against finite differences of the error-state feedback (apply_correction), at a state with every optional state
present (biases, disturbances, GNSS error, local field error, time offsets)."""
import dataclasses

import numpy as np
import pytest

from skinav_graph.nav.earth import LocalFrame
from skinav_graph.models import error_state as es, measurements as ms
from skinav_graph.solvers.ekf import model as mdl
from skinav_graph.problem.problem import prepare_problem
from skinav_graph.nav.rotations import R_from_euler
from skinav_graph.models.strapdown import from_n, state_tuple

from helpers.synthetic_runs import constant_attitude_run

FRAME = LocalFrame(46.30, 7.48, 2200.0)


@pytest.fixture(scope="module")
def model():
    """Every state the models can have: biases, disturbances, GNSS error, local field error, time offsets."""
    run, _ = constant_attitude_run(static_s=2.0)
    problem = prepare_problem(run.replace(metadata={"synchronous_clocks": False}))
    return mdl.make_model(problem), problem


def _numeric_H(fun, x, xb, n, eps):
    nu0 = fun(x, xb)
    H = np.zeros((len(nu0), n))
    for i in range(n):
        dx = np.zeros(n)
        dx[i] = eps[i]
        x1, xb1 = es.apply_correction(x, xb, dx)
        H[:, i] = -(fun(x1, xb1) - nu0) / eps[i]      # ν = z - h(x): ∂ν/∂δx = -H
    return H


@pytest.mark.parametrize("kind", ["gnss_pos", "gnss_vel", "mag", "zupt", "zaru"])
def test_measurement_jacobians_match_numerical_derivatives(model, kind):
    m, problem = model
    rng = np.random.default_rng(3)
    x = state_tuple(from_n(FRAME, np.array([300.0, 50.0, 80.0]), np.array([15.0, -6.0, 5.0]),
                           R_from_euler(np.radians([40.0, -20.0, 150.0]))))
    xb = np.zeros(m.n)
    xb[9:] = rng.standard_normal(m.n - 9) * 1e-3
    xb[m.dtg], xb[m.dtm] = 0.03, -0.02       # time offsets of tens of ms: their cross terms are exercised
    gnss = dataclasses.replace(problem.gnss, lever_arm_b_m=np.array([-0.15, 0.05, -0.35]))
    omega_m = np.array([1.2, -0.4, 0.9])
    h_l = (22.0, 1.3, 42.5)
    w_il = np.array([5e-5, 1e-6, -5.3e-5])

    def corrected_omega(xb_):
        return omega_m - es.sensor_correction(xb_, m)[1]

    accel, omega_dot = np.array([3.0, -2.0, 1.0]), np.array([4.0, -9.0, 2.5])
    funs = {
        "gnss_pos": lambda x_, xb_: ms.gnss_pos_residual(x_, xb_, m, gnss, 0.004, 0.808, 0.1306, 2150.0,
                                                          corrected_omega(xb_))[0],
        "gnss_vel": lambda x_, xb_: ms.gnss_vel_residual(x_, m, gnss, corrected_omega(xb_), w_il, accel, 0.004,
                                                          np.array([15.2, -6.1, 4.9]), xb_, omega_dot)[0],
        "mag": lambda x_, xb_: ms.mag_residual(x_, xb_, m, h_l, np.array([30.0, -10.0, 35.0]),
                                                tuple(corrected_omega(xb_)), 0.003, 0.0)[0],
        "zupt": lambda x_, xb_: ms.zupt_residual(x_, m)[0],
        "zaru": lambda x_, xb_: ms.zaru_residual(x_, xb_, m, w_il, omega_m * 1e-3)[0],
    }
    Hs = {
        "gnss_pos": ms.gnss_pos_residual(x, xb, m, gnss, 0.004, 0.808, 0.1306, 2150.0, corrected_omega(xb))[1],
        "gnss_vel": ms.gnss_vel_residual(x, m, gnss, corrected_omega(xb), w_il, accel, 0.004,
                                          np.array([15.2, -6.1, 4.9]), xb, omega_dot)[1],
        "mag": ms.mag_residual(x, xb, m, h_l, np.array([30.0, -10.0, 35.0]), tuple(corrected_omega(xb)), 0.003,
                                0.0)[1],
        "zupt": ms.zupt_residual(x, m)[1],
        "zaru": ms.zaru_residual(x, xb, m, w_il, omega_m * 1e-3)[1],
    }
    eps = np.full(m.n, 1e-6)
    eps[:3] = 1e-3
    eps[3:6] = 1e-4
    H_num = _numeric_H(funs[kind], x, xb, m.n, eps)
    H = Hs[kind]
    assert np.abs(H - H_num).max() < 2e-4 * max(1.0, np.abs(H_num).max()), (kind, np.abs(H - H_num).max(0))
    # the calibration states are really in the models: the time offsets and the local field error
    present = {"gnss_pos": [m.dtg], "gnss_vel": [m.dtg], "mag": [m.dtm, m.dh, m.dh + 1, m.dh + 2]}.get(kind, [])
    for i in present:
        assert np.abs(H_num[:, i]).max() > 1e-2, (kind, m.names[i])


def test_the_interval_averaged_velocity_jacobian_matches_numerical_derivatives(model):
    """model.gnss.velocity_time_tag interval_average: v + R (ā − W) − g Δt/2, its offset rate R m̄ + g."""
    from skinav_graph.models.gnss import IntervalAverage
    m, problem = model
    x = state_tuple(from_n(FRAME, np.array([300.0, 50.0, 80.0]), np.array([15.0, -6.0, 5.0]),
                           R_from_euler(np.radians([40.0, -20.0, 150.0]))))
    rng = np.random.default_rng(4)
    xb = np.zeros(m.n)
    xb[9:] = rng.standard_normal(m.n - 9) * 1e-3
    xb[m.dtg] = 0.03
    n = len(problem.gnss.t_s)
    iv = IntervalAverage(np.full(n, 1.0), np.tile([-3.0, 1.5, 4.9], (n, 1)), np.tile([2.0, -8.0, -9.0], (n, 1)),
                         np.tile([0.0, 0.0, 9.806], (n, 1)))
    gnss = dataclasses.replace(problem.gnss, lever_arm_b_m=np.array([-0.15, 0.05, -0.35]), interval=iv)
    omega_m = np.array([1.2, -0.4, 0.9])
    w_il = np.array([5e-5, 1e-6, -5.3e-5])
    accel, omega_dot = np.array([3.0, -2.0, 1.0]), np.array([4.0, -9.0, 2.5])

    def fun(x_, xb_):
        w = omega_m - es.sensor_correction(xb_, m)[1]
        return ms.gnss_vel_residual(x_, m, gnss, w, w_il, accel, 0.004, np.array([15.2, -6.1, 4.9]), xb_, omega_dot,
                                    fix=0)
    eps = np.full(m.n, 1e-6)
    eps[:3] = 1e-3
    eps[3:6] = 1e-4
    H_num = _numeric_H(lambda a, b: fun(a, b)[0], x, xb, m.n, eps)
    nu, H = fun(x, xb)
    assert np.abs(H - H_num).max() < 2e-4 * max(1.0, np.abs(H_num).max())
    assert np.abs(H_num[:, m.dtg]).max() > 1.0 and np.abs(H_num[:, 6:9]).max() > 1.0
    # the prediction: v + R (ā − W) − g Δt/2 + (R m̄ + g) δt
    R = es.R_of(x)
    pred = np.array(x[3:6]) + R @ iv.rotating_b[0] - iv.gravity_n[0] * 0.5 + accel * 0.004 \
        + (R @ iv.mean_force_b[0] + iv.gravity_n[0]) * 0.03
    np.testing.assert_allclose(nu, np.array([15.2, -6.1, 4.9]) - pred, atol=1e-9)


def test_the_interval_average_of_an_exact_run_is_its_mean_velocity():
    """On an error-free simulated giant slalom whose receiver reports interval-averaged velocities, the shared
    model's mean velocity from the IMU and the true state at the fix reproduces the reported velocity."""
    from skinav_graph.models.gnss import GnssModelSettings, gnss_model
    from skinav_graph.sim import SimulationSettings, simulate
    run = simulate("giant_slalom", 1, SimulationSettings(static_duration_s=60.0, end_static_s=3.0,
                                                         sensor_errors=False,
                                                         gnss_velocity_time_tag="interval_average"))
    g = gnss_model(run, GnssModelSettings(velocity_time_tag="interval_average"))
    ref = run.reference
    moving = np.flatnonzero((g.t_s > run.motion_start_s + 5) & (g.t_s < run.motion_end_s - 5))
    j = np.searchsorted(ref.t_s, g.t_s[moving])
    assert np.allclose(ref.t_s[j], g.t_s[moving])
    pred = np.array([ref.vel_n[jj] + g.velocity_term(i, ref.R_nb[jj], np.zeros(3)) for i, jj in zip(moving, j)])
    err = np.abs(pred - g.vel_n[moving]).max()
    inst = np.abs(ref.vel_n[j] - g.vel_n[moving]).max()       # taken as instantaneous: metres per second off
    assert err < 0.01 and inst > 0.5, (err, inst)


def test_mag_attitude_block_is_the_shared_models(model):
    """The EKF's scalar magnetometer Jacobian is the shared model's R_nbᵀ [h×] (in the local-level frame)."""
    m, problem = model
    R = R_from_euler(np.radians([25.0, -8.0, 130.0]))
    x = state_tuple(from_n(FRAME, np.zeros(3), np.zeros(3), R))
    _, H = ms.mag_residual(x, np.zeros(m.n), m, tuple(problem.mag.field_n_uT), np.zeros(3), (0.0, 0.0, 0.0), 0.0)
    assert np.abs(H[:, 6:9] - problem.mag.attitude_jacobian(es.R_of(x))).max() < 1e-9


def test_mag_lag_term_carries_the_gyro_bias():
    """Applied at an epoch ``lag`` later, φ(t_m) = φ(t_e) + R δb_g lag: the H columns of b_g are H_φ R lag."""
    run, _ = constant_attitude_run(static_s=2.0)
    m = mdl.make_model(prepare_problem(run))
    x = state_tuple(from_n(FRAME, np.zeros(3), np.zeros(3), R_from_euler(np.radians([10.0, 5.0, 60.0]))))
    _, H = ms.mag_residual(x, np.zeros(m.n), m, (22.0, 1.3, 42.5), np.zeros(3), (0.0, 0.0, 0.0), 0.0, 0.08)
    Hphi = H[:, 6:9]
    for i in m.bg:
        assert np.allclose(H[:, i:i + 3], Hphi @ es.R_of(x) * 0.08)


@pytest.fixture(scope="module")
def raw_model():
    """A tightly coupled model with every raw state: clock bias and drift, inter-system biases, frame offset,
    and the IMU–GNSS time offset."""
    from skinav_graph.core.settings import from_mapping
    from skinav_graph.problem.settings import ModelSettings
    from skinav_graph.sim import SimulationSettings, simulate
    run = simulate("giant_slalom", seed=5, settings=from_mapping(SimulationSettings, {"raw_gnss": {},
                                                                                      "static_duration_s": 60.0}))
    run = run.replace(metadata={**run.metadata, "synchronous_clocks": False})
    settings = from_mapping(ModelSettings, {"gnss": {"coupling": "tight"}, "raw_gnss": {"with_fixes": True},
                                            "time_offset": {"estimate": True}})
    problem = prepare_problem(run, settings)
    m = mdl.make_model(problem)
    assert m.clk is not None and m.isb and m.off is not None and m.dtg is not None
    return m, problem


V0 = np.array([14.0, -6.0, 4.0])


def _raw_state(m, problem, seed: int):
    """(pos0, x, xb): a moving state of the raw model's run, every error state small and random, the clock, the
    frame offset and the time offset set."""
    frame = problem.run.frame
    pos0 = frame.to_n(*frame.to_geodetic(np.array([120.0, -40.0, 15.0])))
    x = state_tuple(from_n(frame, pos0, V0, R_from_euler(np.radians([35.0, -15.0, 140.0]))))
    xb = np.zeros(m.n)
    xb[9:] = np.random.default_rng(seed).standard_normal(m.n - 9) * 1e-3
    xb[m.clk], xb[m.clk + 1] = 3500.0, -60.0
    xb[m.off:m.off + 3] = [1.5, -2.0, 0.7]
    xb[m.dtg] = 0.03
    return pos0, x, xb


@pytest.mark.parametrize("kind", ["pseudorange", "range_rate"])
@pytest.mark.slow
def test_raw_gnss_jacobians_match_numerical_derivatives(raw_model, kind):
    m, problem = raw_model
    raw = problem.raw
    _, x, xb = _raw_state(m, problem, 4)
    rows = np.array(list(raw.rows(len(raw.t_s) // 2)))
    omega_m = np.array([1.1, -0.5, 0.8])

    def omega(xb_):
        return omega_m - es.sensor_correction(xb_, m)[1]

    funs = {"pseudorange": lambda x_, xb_: ms.pseudorange_residual(x_, xb_, m, raw, rows, 0.004, omega(xb_))[0],
            "range_rate": lambda x_, xb_: ms.range_rate_residual(x_, xb_, m, raw, rows, omega(xb_), dt_s=0.004)[0]}
    H = {"pseudorange": ms.pseudorange_residual(x, xb, m, raw, rows, 0.004, omega(xb))[1],
         "range_rate": ms.range_rate_residual(x, xb, m, raw, rows, omega(xb), dt_s=0.004)[1]}[kind]
    eps = np.full(m.n, 1e-4)        # ranges of 2e7 m: a smaller step drowns in their rounding (2e-9 m)
    eps[:3] = 1e-3
    eps[m.clk], eps[m.clk + 1] = 1e-3, 1e-4
    eps[m.off:m.off + 3] = 1e-3
    eps[m.dtg] = 1e-4
    H_num = _numeric_H(funs[kind], x, xb, m.n, eps)
    # the lines of sight turn with the position (|v_sat| / range ≈ 4e-5 per metre) and over the time offset: the
    # range rate holds them, which costs ~2e-3 of its O(1) coefficients
    tol = 2e-4 if kind == "pseudorange" else 3e-3
    assert np.abs(H - H_num).max() < tol * max(1.0, np.abs(H_num).max()), (kind, np.abs(H - H_num).max(0))
    present = {"pseudorange": [m.clk, *m.isb, m.off, m.dtg], "range_rate": [m.clk + 1]}[kind]
    for i in present:
        assert np.abs(H_num[:, i]).max() > 1e-2, (kind, m.names[i])


@pytest.mark.slow
def test_carrier_jacobian_matches_numerical_derivatives(raw_model):
    """The carrier's time difference (ms.carrier_residual) against finite differences of the error state at this
    epoch: the velocity over the interval, the lever arm's turn, the clock and its clone."""
    m, problem = raw_model
    raw = problem.raw
    assert m.clk_prev is not None
    pos0, x, xb = _raw_state(m, problem, 6)
    v0 = V0
    xp = state_tuple(from_n(problem.run.frame, pos0 - 0.5 * v0, v0 - np.array([1.0, 2.0, 0.0]),
                            R_from_euler(np.radians([30.0, -12.0, 120.0]))))
    xb[m.clk_prev] = 3470.0
    e = next(e for e in range(1, len(raw.t_s)) if np.isfinite(raw.carrier_delta_m[list(raw.rows(e))]).sum() >= 4)
    rows = np.array([r for r in raw.rows(e) if np.isfinite(raw.carrier_delta_m[r])])
    interval = 0.5
    disp = 0.5 * v0 + np.array([0.1, -0.2, 0.0])

    def fun(dx):
        # the model's claim: the error state then is the one now (the same δv, δφ), and a velocity error changes
        # the displacement by δv·Δt
        x1, xb1 = es.apply_correction(x, xb, dx)
        xp1, _ = es.apply_correction(xp, xb, dx)
        d = disp + (np.array(x1[3:6]) - np.array(x[3:6])) * interval
        return ms.carrier_residual(x1, xp1, xb1, m, raw, rows, 0.004, 0.002, d, interval)[0]

    H = ms.carrier_residual(x, xp, xb, m, raw, rows, 0.004, 0.002, disp, interval)[1]
    eps = np.full(m.n, 1e-4)
    eps[:3] = 1e-3
    eps[m.clk], eps[m.clk_prev] = 1e-3, 1e-3
    nu0 = fun(np.zeros(m.n))
    H_num = np.zeros((len(nu0), m.n))
    for i in range(m.n):
        dx = np.zeros(m.n)
        dx[i] = eps[i]
        H_num[:, i] = -(fun(dx) - nu0) / eps[i]
    assert np.abs(H - H_num).max() < 3e-3 * max(1.0, np.abs(H_num).max()), np.abs(H - H_num).max(0)
    for i in (3, 4, 5, 6, 7, 8, m.clk, m.clk_prev, m.dtg):
        assert np.abs(H_num[:, i]).max() > 1e-3, m.names[i]
