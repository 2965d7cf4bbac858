"""Measurement models of the graph against their definitions and numerical derivatives."""
from __future__ import annotations

import gtsam
import numpy as np
import pytest

from skinav_graph.solvers.graph import GraphSettings
from skinav_graph.solvers.graph.common import empty_states as _empty_states, mag_blocks as _mag_blocks
from skinav_graph.solvers.graph.model import GraphModel
from skinav_graph.solvers.graph.noise import MAG_CAL, OFFSET_GNSS, TURN_ON, B, D, L, U, V, X, Z
from skinav_graph.solvers.graph.output import gtsam_to_nav
from skinav_graph.nav.rotations import exp_so3
from skinav_graph.sensors.profiles import gauss_markov_discrete

from helpers.graph_cases import dynamic_run, truth_start_problem


@pytest.fixture(scope="module")
def case():
    run, truth_gnss = dynamic_run(duration_s=25.0, static_s=5.0)
    model = GraphModel(truth_start_problem(run), GraphSettings())
    return run, truth_gnss, model


def _whitened_error(factor, values) -> np.ndarray:
    return np.asarray(factor.whitenedError(values)) if hasattr(factor, "whitenedError") else None


def _columns(jf: gtsam.JacobianFactor, dims: dict, A: np.ndarray) -> dict:
    """The Jacobian blocks of a linearized factor by key (its keys in its own order, with their dimensions)."""
    out, c = {}, 0
    for key in jf.keys():
        out[key] = A[:, c:c + dims[key]]
        c += dims[key]
    return out


def _linear_error(factor: gtsam.LinearContainerFactor, values: gtsam.Values, sigmas) -> np.ndarray:
    """Unwhitened error vector of a linear container factor at ``values``."""
    jf = gtsam.JacobianFactor(factor.linearize(values))
    A, b = jf.jacobian()
    return -b * np.asarray(sigmas)      # the linearization at ``values`` has zero delta: error = A·0 − b


def test_velocity_factor_residual_is_the_nav_frame_difference(case):
    run, tg, model = case
    i = int(model.used_fixes[10])
    k = int(model.kf_of_fix[i])
    f = model.gnss_vel_factor(i, tg["R_nb"][i], np.zeros(3))
    meas = np.asarray(f.prior())
    v = meas + np.array([0.3, -0.2, 0.1])
    for R in (np.eye(3), exp_so3(np.array([0.3, -1.0, 2.0]))):   # the attitude must not matter
        vals = gtsam.Values()
        vals.insert(V(k), v)
        vals.insert(X(k), gtsam.Pose3(gtsam.Rot3(R), np.zeros(3)))
        assert np.allclose(f.unwhitenedError(vals), [0.3, -0.2, 0.1], atol=1e-12)
    # ... unlike a NavState prior, whose velocity residual is rotated by the estimate's attitude
    R = exp_so3(np.array([0.0, 0.0, 1.0]))
    nav_prior = gtsam.PriorFactorNavState(1, gtsam.NavState(gtsam.Rot3(), np.zeros(3), meas),
                                          gtsam.noiseModel.Unit.Create(9))
    vals = gtsam.Values()
    vals.insert(1, gtsam.NavState(gtsam.Rot3(R), np.zeros(3), v))
    assert not np.allclose(nav_prior.unwhitenedError(vals)[6:9], [0.3, -0.2, 0.1], atol=1e-3)


def test_velocity_factor_removes_the_lever_arm_rate(case):
    """With the true attitude, the corrected antenna velocity is the IMU's true velocity (to the rate
    interpolation between samples: this hand-made truth has piecewise-constant rates)."""
    run, tg, model = case
    errs, errs_no_arm = [], []
    for n, i in enumerate(model.used_fixes):
        f = model.gnss_vel_factor(int(i), tg["R_nb"][i], np.zeros(3))
        errs.append(np.asarray(f.prior()) - tg["vel_n"][i])
        errs_no_arm.append(run.gnss.vel_n[i] - tg["vel_n"][i])
    assert np.abs(errs).max() < 0.01
    assert np.abs(errs_no_arm).max() > 0.1      # the lever arm term is real at these rates


def test_gnss_position_factors(case):
    """White model: GPSFactorArm = p + R arm − gps. Correlated model: Z = p + R L + white noise, and the
    chain factor is e_i − φ e_prev with e = gps − Z."""
    run, tg, model = case
    i0, i1 = int(model.used_fixes[3]), int(model.used_fixes[4])
    k1 = int(model.kf_of_fix[i1])
    pose = gtsam.Pose3(gtsam.Rot3(tg["R_nb"][i1]), tg["pos_n"][i1])
    fs, new = model.gnss_pos_factors(i1, i0)
    prior_l, ref_frame, chain = fs
    assert [key for key, _ in new] == [L(i1), Z(i1)]
    w = np.array([0.04, -0.03, 0.08])
    e0, e1 = np.array([0.2, -0.1, 0.3]), np.array([0.15, -0.05, 0.35])
    vals = gtsam.Values()
    vals.insert(X(k1), pose)
    vals.insert(L(i1), model.arm_b)
    vals.insert(Z(i1), tg["antenna_n"][i1] + w)
    vals.insert(Z(i0), model.gnss_pos_n[i0] - e0)
    assert np.allclose(ref_frame.unwhitenedError(vals), -w, atol=1e-9)
    vals.update(Z(i1), model.gnss_pos_n[i1] - e1)
    dt = run.gnss.t_s[i1] - run.gnss.t_s[i0]
    phi, sw = gauss_markov_discrete(model.gm_sigma, np.full(3, model.gm_tau), dt)
    assert np.allclose(_linear_error(chain, vals, sw), e1 - phi * e0, atol=1e-9)
    white = GraphModel(truth_start_problem(run, model={"gnss": {"correlated_error": "white"}}), GraphSettings())
    (gps,), extra = white.gnss_pos_factors(i1, None)
    vals2 = gtsam.Values()
    vals2.insert(X(k1), pose)
    assert extra == [] and np.allclose(gps.unwhitenedError(vals2), tg["antenna_n"][i1] - run.gnss_pos_n[i1],
                                       atol=1e-9)


def test_magnetometer_factor_against_numerical_derivatives(case):
    """The linear factor equals the model m̄ − (Rᵀ(h + δh) + M d) to first order, with the right Jacobians
    (δh: the local field's difference from WMM, in MAG_CAL)."""
    run, tg, model = case
    st = _empty_states(len(model.kf))
    st.R_nb[:] = run.reference.R_nb[model.kf.sample_index]
    on_fix = model.kf.gnss_index >= 0
    st.R_nb[on_fix] = tg["R_nb"][model.kf.gnss_index[on_fix]]     # true attitude at the keyframe times
    blocks = _mag_blocks(model, st)
    worst = max(np.abs(blocks.mean_b_uT[q] - st.R_nb[blocks.keyframe[q]].T @ model.h_n).max()
                for q in range(len(blocks.keyframe)))
    assert worst < 1e-6
    q = len(blocks.keyframe) // 2
    k = int(blocks.keyframe[q])
    j = int(blocks.cell[q])
    R0 = st.R_nb[k]
    # noise-free samples rotated into the keyframe frame reproduce Rᵀh exactly (no disturbance simulated)
    assert np.allclose(blocks.mean_b_uT[q], R0.T @ model.h_n, atol=1e-6)
    d0 = np.array([0.4, -0.2, 0.3])
    f = model.mag_factor(q, blocks, R0, d0)
    sig = model.mag_sigma(q, blocks)

    def model_error(dtheta, dd, dh=np.zeros(3)):
        R = R0 @ exp_so3(dtheta)
        return R.T @ (model.h_n + dh) + blocks.M[q] @ (d0 + dd) - blocks.mean_b_uT[q]

    h = 1e-6
    J = np.zeros((3, 9))
    z = np.zeros(3)
    for a in range(3):
        e = np.zeros(3)
        e[a] = h
        J[:, a] = (model_error(e, z) - model_error(-e, z)) / (2 * h)
        J[:, 3 + a] = (model_error(z, e) - model_error(z, -e)) / (2 * h)
        J[:, 6 + a] = (model_error(z, z, e) - model_error(z, z, -e)) / (2 * h)
    vals = gtsam.Values()
    vals.insert(X(k), gtsam.Pose3(gtsam.Rot3(R0), np.array([5.0, 1.0, 2.0])))
    vals.insert(D(j), d0)
    vals.insert(MAG_CAL, np.zeros(3))
    lin = gtsam.JacobianFactor(f.linearize(vals))
    A, b = lin.jacobian()
    cols = _columns(lin, {X(k): 6, D(j): 3, MAG_CAL: 3}, A)
    A_x, A_d = cols[X(k)], cols[D(j)]
    assert np.allclose(A_x[:, 0:3] * sig[:, None], J[:, 0:3], rtol=1e-6, atol=1e-6)
    assert np.allclose(A_x[:, 3:6], 0.0)
    assert np.allclose(A_d * sig[:, None], J[:, 3:6], rtol=1e-6, atol=1e-9)
    assert np.allclose(cols[MAG_CAL] * sig[:, None], J[:, 6:9], rtol=1e-6, atol=1e-9)
    assert np.allclose(-b * sig, model_error(np.zeros(3), np.zeros(3)), atol=1e-9)
    # at an attitude 1° away the linear model's error stays within ½|δθ|²|h|
    dth = np.radians(1.0) * np.array([0.6, -0.48, 0.64])
    vals.update(X(k), gtsam.Pose3(gtsam.Rot3(R0 @ exp_so3(dth)), np.zeros(3)))
    jf = gtsam.JacobianFactor(f.linearize(vals))
    lin_err = -jf.jacobian()[1] * sig
    bound = 0.5 * np.dot(dth, dth) * np.linalg.norm(model.h_n)
    assert np.abs(lin_err - model_error(dth, np.zeros(3))).max() < bound


@pytest.mark.parametrize("process", ["gauss_markov", "turn_on_plus_gauss_markov"])
def test_bias_process_factor_is_exact(case, process):
    """b_j − φ b_i − (1 − φ) c = w, with c the turn-on constant (none for the plain Gauss–Markov process), φ and
    σ_w those of the shared bias process."""
    run, tg, model = case
    m = GraphModel(truth_start_problem(run, model={"imu": {"bias_process": process}}), GraphSettings())
    f = m.imu_factors(3, m.preintegrate(3, gtsam.imuBias.ConstantBias()))[1]
    dt = m.kf.t_s[4] - m.kf.t_s[3]
    phi, sw = m.bias.transition(dt)
    bi, bj = np.array([0.03, -0.02, 0.01, 0.004, -0.002, 0.001]), np.array([0.02, 0.01, -0.03, 0.001, 0.002, -0.003])
    c = np.array([0.01, 0.02, -0.01, 0.003, 0.0, -0.001])
    vals = gtsam.Values()
    vals.insert(B(3), gtsam.imuBias.ConstantBias(bi[:3], bi[3:]))
    vals.insert(B(4), gtsam.imuBias.ConstantBias(bj[:3], bj[3:]))
    expected = bj - phi * bi
    if process == "turn_on_plus_gauss_markov":
        vals.insert(TURN_ON, gtsam.imuBias.ConstantBias(c[:3], c[3:]))
        expected = expected - (1.0 - phi) * c
    assert np.allclose(_linear_error(f, vals, sw), expected, atol=1e-12)


def test_alignment_prior_carries_the_problems_prior_covariance(case):
    """The prior factors alone give the problem's prior covariance (converted to GTSAM's tangent space) as the
    marginal of (X, V, B) at the alignment keyframe, correlations included; the turn-on constant's factor adds
    no information on the total bias."""
    run, tg, _ = case
    rng = np.random.default_rng(3)
    A = rng.normal(size=(15, 15))
    C = A @ A.T * 1e-4 + np.diag(np.r_[np.full(9, 1e-3), np.full(6, 1e-5)])
    model = GraphModel(truth_start_problem(run, cov0=C), GraphSettings())
    expected = model.problem.prior_covariance()
    expected[9:15, 9:15] += np.diag(model._bias_floor ** 2)
    graph = gtsam.NonlinearFactorGraph()
    for f in model.prior_factors():
        graph.add(f)
    al = model.alignment
    vals = gtsam.Values()
    vals.insert(X(0), gtsam.Pose3(gtsam.Rot3(al.R_nb), al.pos_n))
    vals.insert(V(0), al.vel_n)
    vals.insert(B(0), gtsam.imuBias.ConstantBias(al.accel_bias_b, al.gyro_bias_b))
    vals.insert(TURN_ON, model.turn_on_initial())
    cov_g = gtsam.Marginals(graph, vals).jointMarginalCovariance([X(0), V(0), B(0)]).fullMatrix()
    T = gtsam_to_nav(al.R_nb[None])[0]
    assert np.allclose(T @ cov_g @ T.T, expected, rtol=1e-6, atol=1e-12)


@pytest.fixture(scope="module")
def offset_case(case):
    """The same run with the time offsets estimated, and its states at the truth (keyframes at the fixes)."""
    run, tg, _ = case
    model = GraphModel(truth_start_problem(run, model={"time_offset": {"estimate": True}}), GraphSettings())
    st = _empty_states(len(model.kf))
    ref = run.reference
    st.R_nb[:] = ref.R_nb[model.kf.sample_index]
    st.vel_n[:] = ref.vel_n[model.kf.sample_index]
    on_fix = model.kf.gnss_index >= 0
    st.R_nb[on_fix] = tg["R_nb"][model.kf.gnss_index[on_fix]]
    st.vel_n[on_fix] = tg["vel_n"][model.kf.gnss_index[on_fix]]
    st.pos_n[on_fix] = tg["pos_n"][model.kf.gnss_index[on_fix]]
    return run, tg, model, st


def test_time_offset_links_are_the_antenna_motion_to_first_order(offset_case):
    """L(i) − R̂ᵀ v̂_ant δt = a and U(i) − V(k) − â_ant δt = 0: at the truth of the fix and an offset δt that lands
    on an IMU sample, p + R L is the true antenna position δt later and U + R̂(ω̂ × a) (the velocity factor's
    lever-arm term) the antenna velocity, to the second-order terms (½ a δt², ½ ȧ δt²)."""
    run, tg, model, st = offset_case
    ref = run.reference
    i = int(model.used_fixes[15])                          # in the turns
    k = int(model.kf_of_fix[i])
    j = int(np.searchsorted(ref.t_s, tg["t_s"][i])) + 1      # the IMU sample after the next one
    dt = float(ref.t_s[j] - tg["t_s"][i])
    assert 0.005 < dt < 0.02
    link_l, link_u = model.gnss_link_factors(i, st)
    # the factors' solutions at δt: L and U from zero error
    vals = gtsam.Values()
    vals.insert(OFFSET_GNSS, np.array([dt]))
    vals.insert(V(k), st.vel_n[k])
    vals.insert(L(i), model.arm_b)
    vals.insert(U(i), np.zeros(3))
    A_l, b_l = gtsam.JacobianFactor(link_l.linearize(vals)).jacobian()
    L_sol = model.arm_b - np.linalg.lstsq(A_l[:, :3], -b_l, rcond=None)[0]    # error is linear in L
    A_u, b_u = gtsam.JacobianFactor(link_u.linearize(vals)).jacobian()
    cols = _columns(gtsam.JacobianFactor(link_u.linearize(vals)), {U(i): 3, V(k): 3, OFFSET_GNSS: 1}, A_u)
    U_sol = -np.linalg.solve(cols[U(i)], -b_u)
    ant_later = ref.pos_n[j] + ref.R_nb[j] @ model.arm_b
    R = st.R_nb[k]
    assert np.abs(tg["pos_n"][i] + R @ L_sol - ant_later).max() < 2e-3
    assert np.abs(tg["pos_n"][i] + R @ model.arm_b - ant_later).max() > 0.05     # the offset is not negligible
    w_later = run.imu.angular_rate_b[j + 1] - ref.R_nb[j].T @ run.frame.earth_rate_n
    vant_later = ref.vel_n[j] + ref.R_nb[j] @ np.cross(w_later, model.arm_b)
    assert np.abs(U_sol + model.antenna_rate_term(k, R, np.zeros(3)) - vant_later).max() < 0.02
    assert np.abs(tg["antenna_vel_n"][i] - vant_later).max() > 0.02


def test_magnetometer_time_offset_column_is_the_blocks_derivative(offset_case):
    """MAG_CAL's last column is −∂m̄/∂δt_m: the change of each block's mean when its samples are taken later."""
    run, tg, model, st = offset_case
    assert model.mag_cal_dim == 4
    h = 2e-5
    mo = _piece_motion_of(model, st)
    b0 = model.mag_average(mo, st.R_nb, 0.0)
    bp, bm = model.mag_average(mo, st.R_nb, h), model.mag_average(mo, st.R_nb, -h)
    same = (bp.count == b0.count) & (bm.count == b0.count)
    same[-1] = False                  # the last sample cannot be taken later than the last keyframe
    assert same.sum() > 10
    fd = (bp.mean_b_uT - bm.mean_b_uT)[same] / (2 * h)
    assert np.abs(fd - b0.dmean_dt[same]).max() < 1e-3 * np.abs(fd).max()
    assert np.abs(fd).max() > 10.0                      # µT/s: the body turns
    q = int(np.flatnonzero(same)[len(np.flatnonzero(same)) // 2])
    k, j = int(b0.keyframe[q]), int(b0.cell[q])
    f = model.mag_factor(q, b0, st.R_nb[k], np.zeros(3), 1.0, np.zeros(3))
    vals = gtsam.Values()
    vals.insert(X(k), gtsam.Pose3(gtsam.Rot3(st.R_nb[k]), np.zeros(3)))
    vals.insert(D(j), np.zeros(3))
    vals.insert(MAG_CAL, np.zeros(4))
    jf = gtsam.JacobianFactor(f.linearize(vals))
    cols = _columns(jf, {X(k): 6, D(j): 3, MAG_CAL: 4}, jf.jacobian()[0])
    sig = model.mag_sigma(q, b0)
    assert np.allclose(cols[MAG_CAL][:, 3] * sig, -b0.dmean_dt[q], rtol=1e-9, atol=1e-12)
    assert np.allclose(cols[MAG_CAL][:, :3] * sig[:, None], st.R_nb[k].T, atol=1e-12)


def _piece_motion_of(model, st):
    from skinav_graph.solvers.graph.motion import piece_motion
    return piece_motion(model.kf, model.imu.specific_force_b, model.imu.angular_rate_b, st.accel_bias_b[:-1],
                        st.gyro_bias_b[:-1], rotation_only=True)
