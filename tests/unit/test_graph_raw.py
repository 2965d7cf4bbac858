"""The graph's raw GNSS factors (solvers/graph/raw.py) against the shared model: the EKF's residual functions at
the same state, numerical derivatives, the exact clock process, and the facts of GTSAM's own factors that made us
not use them."""
from __future__ import annotations

import dataclasses

import gtsam
import numpy as np
import pytest

from skinav_graph.core.settings import from_mapping
from skinav_graph.models import measurements as ms
from skinav_graph.models.strapdown import from_n, state_tuple
from skinav_graph.nav.earth import OMEGA_IE_RADPS
from skinav_graph.nav.satellites import C_MPS
from skinav_graph.problem.problem import prepare_problem
from skinav_graph.problem.settings import ModelSettings
from skinav_graph.sim import SimulationSettings, simulate
from skinav_graph.solvers.ekf import model as ekf_model
from skinav_graph.solvers.graph import GraphSettings
from skinav_graph.solvers.graph.common import initial_states
from skinav_graph.solvers.graph.keyframes import build_keyframes
from skinav_graph.solvers.graph.model import GraphModel
from skinav_graph.solvers.graph.noise import ANT, CLK, OFFSET_GNSS, RAW_CAL, V
from skinav_graph.solvers.graph.raw import PREFIT_PR_M, RawWeights

pytestmark = pytest.mark.slow      # simulations and real recordings: seconds each


@pytest.fixture(scope="module")
def case():
    """A short simulated slalom with raw GNSS, tightly coupled with the fixes as measurements too (so that RAW_CAL
    holds the inter-system biases and the frame offset)."""
    run = simulate("giant_slalom", seed=2, settings=from_mapping(SimulationSettings, {
        "raw_gnss": {}, "static_duration_s": 60.0, "end_static_s": 2.0, "with_magnetometer": False}))
    problem = prepare_problem(run, from_mapping(ModelSettings, {"gnss": {"coupling": "tight"},
                                                                "raw_gnss": {"with_fixes": True}}))
    return run, problem, GraphModel(problem, GraphSettings())


def _state_at(run, model, e: int, clock=(1234.5, -61.0), cal=(3.0, -20.0, 0.7, -0.4, 0.2)):
    """Keyframe states with the truth at the raw epoch e's keyframe, its antenna, a clock and RAW_CAL."""
    rg = model.raw
    k = int(rg.kf_of_epoch[e])
    ref = run.reference
    j = int(np.argmin(np.abs(ref.t_s - model.kf.t_s[k])))
    st = initial_states(model)
    st.R_nb[k], st.pos_n[k], st.vel_n[k] = ref.R_nb[j], ref.pos_n[j], ref.vel_n[j]
    st.gyro_bias_b[k] = st.accel_bias_b[k] = 0.0
    st.raw_ant_n[e] = st.pos_n[k] + st.R_nb[k] @ rg.arm_b
    st.raw_clock[e] = clock
    c = np.zeros(rg.cal_dim)                       # inter-system biases, frame offset, then the satellites' errors
    given = np.asarray(cal, float)[:rg.cal_dim]
    c[:len(given)] = given
    st.raw_cal = c
    return st, k


def _moving_epoch(run, model) -> int:
    rg = model.raw
    t = rg.raw.t_s[rg.epochs]
    return int(rg.epochs[np.argmin(np.abs(t - (run.motion_start_s + 20.0)))])


def test_raw_epochs_are_keyframes_and_share_a_fixs_keyframe(case):
    run, problem, model = case
    rg = model.raw
    assert rg.cal_dim == problem.raw.n_isb + 3 + len(problem.raw.satellites) and problem.raw.n_isb == 2
    k = rg.kf_of_epoch[rg.epochs]
    assert np.allclose(model.kf.t_s[k], problem.raw.t_s[rg.epochs], atol=1e-6)
    # an epoch stamped a rounding away from a fix is put on the fix's keyframe, not on one of its own
    imu = run.imu_b
    g = np.array([10.00373, 11.00373])
    kf = build_keyframes(imu, g, 1.0, raw_t_s=np.array([10.00373 + 2e-7, 10.5, 11.00373 - 3e-7]))
    assert kf.raw_index is not None and len(kf) == len(build_keyframes(imu, g, 1.0, raw_t_s=np.array([10.5])))
    assert np.array_equal(kf.keyframe_of_raw(3)[[0, 2]], kf.keyframe_of_gnss(2))
    assert kf.t_s[kf.keyframe_of_raw(3)[1]] == pytest.approx(10.5)


def test_pseudorange_and_range_rate_are_the_ekfs_model(case):
    """At one physical state the graph's predictions are the EKF's (models.measurements): the residuals agree to
    a millimetre (the frame offset is added in the run's n frame here and in the local level there, 1e-4 rad apart)."""
    run, problem, model = case
    rg = model.raw
    e = _moving_epoch(run, model)
    st, k = _state_at(run, model, e)
    r_pr, r_rr, _ = rg.residuals(st, [e])
    rows = np.arange(problem.raw.epoch_start[e], problem.raw.epoch_stop[e])
    m = ekf_model.make_model(problem)
    x = state_tuple(from_n(run.frame, st.pos_n[k], st.vel_n[k], st.R_nb[k]))
    xb = np.zeros(m.n)
    xb[m.clk], xb[m.clk + 1] = st.raw_clock[e]
    for n, i in enumerate(m.isb):
        xb[i] = st.raw_cal[n]
    xb[m.off:m.off + 3] = st.raw_cal[rg.n_isb:rg.n_isb + 3]
    if m.sat_bias is not None:        # the satellites' slow errors: the EKF's Gauss-Markov states, the graph's run constants
        xb[m.sat_bias:m.sat_bias + rg.n_sat] = st.raw_cal[rg.n_isb + 3:]
    nu_pr, _, _ = ms.pseudorange_residual(x, xb, m, problem.raw, rows, 0.0)
    # the EKF's arm velocity uses ω_ib, the graph's ω_nb: the Earth's rate moves the arm by 3e-5 m/s
    omega_ib = model.body_rate(k, st.R_nb[k], st.gyro_bias_b[k]) + st.R_nb[k].T @ run.frame.earth_rate_n
    nu_rr, _ = ms.range_rate_residual(x, xb, m, problem.raw, rows, omega_ib)
    assert np.all(np.isfinite(r_pr[rows])) and np.all(np.isfinite(r_rr[rows]))
    assert np.abs(r_pr[rows] - nu_pr).max() < 1e-3
    assert np.abs(r_rr[rows] - nu_rr).max() < 2e-4
    # ... and they are the measurement minus the truth's prediction: the residuals at the truth are the clock,
    # the ISB and the offset we set (the simulated clock is far from 1234.5 m)
    assert np.abs(r_pr[rows]).max() > 100.0


def _factor_parts(f: gtsam.LinearContainerFactor, values: gtsam.Values, dims: dict):
    jf = gtsam.JacobianFactor(f.linearize(values))
    A, b = jf.jacobian()
    out, c = {}, 0
    for key in jf.keys():
        out[key] = A[:, c:c + dims[key]]
        c += dims[key]
    return out, b


def test_linear_factors_against_numerical_derivatives_of_the_model(case):
    """The pseudorange factor's columns (antenna, clock, ISB and frame offset) and the range rate's (velocity,
    drift) are the derivatives of the shared model's prediction; whitened by the model's σ."""
    run, problem, model = case
    rg = model.raw
    e = _moving_epoch(run, model)
    st, k = _state_at(run, model, e)
    w = RawWeights(*(np.ones(len(problem.raw.sat)),) * 3)
    rows = np.arange(problem.raw.epoch_start[e], problem.raw.epoch_stop[e])
    f = rg.pseudorange_factor(e, st, w.pr)
    vals = gtsam.Values()
    vals.insert(ANT(e), st.raw_ant_n[e])
    vals.insert(CLK(e), st.raw_clock[e])
    vals.insert(RAW_CAL, st.raw_cal)
    cols, b = _factor_parts(f, vals, {ANT(e): 3, CLK(e): 2, RAW_CAL: rg.cal_dim})
    sig = rg.sig_pr[rows]
    h0, _ = rg.pseudorange_model(rows, st.raw_ant_n[e], st.raw_clock[e], st.raw_cal)
    assert np.allclose(b * sig, problem.raw.pseudorange_m[rows] - h0, atol=1e-9)
    for key, x0, fun in ((ANT(e), st.raw_ant_n[e], lambda v: rg.pseudorange_model(rows, v, st.raw_clock[e], st.raw_cal)),
                         (CLK(e), st.raw_clock[e], lambda v: rg.pseudorange_model(rows, st.raw_ant_n[e], v, st.raw_cal)),
                         (RAW_CAL, st.raw_cal, lambda v: rg.pseudorange_model(rows, st.raw_ant_n[e], st.raw_clock[e], v))):
        num = np.zeros((len(rows), len(x0)))
        for i in range(len(x0)):
            d = np.zeros(len(x0))
            d[i] = 1e-3
            num[:, i] = (fun(x0 + d)[0] - fun(x0 - d)[0]) / 2e-3
        assert np.allclose(cols[key] * sig[:, None], num, atol=1e-5), key   # rounding of 2e7 m over 1e-3
    # the range rate: velocity and drift columns
    f = rg.range_rate_factor(e, st, w.rr)
    vals = gtsam.Values()
    vals.insert(V(k), st.vel_n[k])
    vals.insert(CLK(e), st.raw_clock[e])
    cols, b = _factor_parts(f, vals, {V(k): 3, CLK(e): 2})
    sig = rg.sig_rr[rows]
    vel = rg.antenna_velocity(k, st)[0]
    num = np.zeros((len(rows), 3))
    for i in range(3):
        d = np.zeros(3)
        d[i] = 1e-3
        num[:, i] = (rg.range_rate_model(rows, st.raw_ant_n[e], vel + d, st.raw_clock[e], st.raw_cal)[0]
                     - rg.range_rate_model(rows, st.raw_ant_n[e], vel - d, st.raw_clock[e], st.raw_cal)[0]) / 2e-3
    assert np.allclose(cols[V(k)] * sig[:, None], num, atol=1e-9)
    assert np.allclose(cols[CLK(e)] * sig[:, None], [[0.0, 1.0]] * len(rows))


def test_pseudorange_factor_holds_the_line_of_sight_only(case):
    """50 m away from its linearization point the factor's error is the exact model's to |δ|²/(2ρ) (~0.1 mm)."""
    run, problem, model = case
    rg = model.raw
    e = _moving_epoch(run, model)
    st, _ = _state_at(run, model, e)
    f = rg.pseudorange_factor(e, st, np.ones(len(problem.raw.sat)))
    rows = np.arange(problem.raw.epoch_start[e], problem.raw.epoch_stop[e])
    moved = st.raw_ant_n[e] + np.array([30.0, -35.0, 20.0])
    clock, cal = st.raw_clock[e] + [7.0, 0.3], st.raw_cal + 0.5
    vals = gtsam.Values()
    vals.insert(ANT(e), moved)
    vals.insert(CLK(e), clock)
    vals.insert(RAW_CAL, cal)
    err = np.sqrt(2.0 * f.error(vals))
    h, _ = rg.pseudorange_model(rows, moved, clock, cal)
    exact = np.linalg.norm((h - problem.raw.pseudorange_m[rows]) / rg.sig_pr[rows])
    assert abs(err - exact) / exact < 1e-5


def test_clock_process_factor_is_the_models_exact_transition(case):
    run, problem, model = case
    rg = model.raw
    a, b = int(rg.epochs[3]), int(rg.epochs[4])
    f = rg.clock_process_factor(a, b)
    Phi, Q = problem.raw.clock_process(float(problem.raw.t_s[b] - problem.raw.t_s[a]))
    rng = np.random.default_rng(1)
    for _ in range(3):
        ka, kb = rng.normal(size=2) * [100.0, 5.0], rng.normal(size=2) * [100.0, 5.0]
        vals = gtsam.Values()
        vals.insert(CLK(a), ka)
        vals.insert(CLK(b), kb)
        w = kb - Phi @ ka
        assert f.error(vals) == pytest.approx(0.5 * w @ np.linalg.solve(Q, w), rel=1e-9)


def test_time_offset_column_is_the_antenna_acceleration(case):
    """With the IMU–GNSS offset estimated, the range rate's OFFSET_GNSS column is −u·a_ant (the velocity δt later)."""
    run, problem, _ = case
    p = dataclasses.replace(problem, timing=dataclasses.replace(problem.timing, gnss_sigma_s=0.1))
    model = GraphModel(p, GraphSettings())
    assert model.estimate_offset_gnss
    rg = model.raw
    e = _moving_epoch(run, model)
    st, k = _state_at(run, model, e)
    w = RawWeights(*(np.ones(len(p.raw.sat)),) * 3)
    rows = np.arange(p.raw.epoch_start[e], p.raw.epoch_stop[e])
    vals = gtsam.Values()
    vals.insert(V(k), st.vel_n[k])
    vals.insert(CLK(e), st.raw_clock[e])
    vals.insert(OFFSET_GNSS, np.zeros(1))
    cols, _ = _factor_parts(rg.range_rate_factor(e, st, w.rr), vals, {V(k): 3, CLK(e): 2, OFFSET_GNSS: 1})
    a_ant = model.antenna_acceleration(k, st.R_nb[k], st.vel_n[k], st.accel_bias_b[k], st.gyro_bias_b[k])
    assert np.allclose(cols[OFFSET_GNSS][:, 0], cols[V(k)] @ a_ant)
    assert np.linalg.norm(a_ant) > 0.5           # in a turn: the column carries something


def test_gates_reject_a_gross_error_and_the_clock_is_not_one(case):
    """The first pass gates each satellite around the epoch's median (a clock error of a kilometre is no
    rejection, a 200 m error on one satellite is); later passes gate at the shared χ² quantile."""
    run, problem, model = case
    rg = model.raw
    e = _moving_epoch(run, model)
    st, k = _state_at(run, model, e)
    rows = np.arange(problem.raw.epoch_start[e], problem.raw.epoch_stop[e])
    r, _, _ = rg.residuals(st, [e])
    st.raw_clock[e, 0] += float(np.median(r[rows]))      # the clock that fits these pseudoranges
    r, _, _ = rg.residuals(st, [e])
    w = rg.weights(st, first=True, epochs=[e])
    assert np.all(w.pr[rows] == 1.0) and np.all(w.rr[rows] == 1.0)
    st.raw_clock[e, 0] += 1000.0
    assert np.all(rg.weights(st, first=True, epochs=[e]).pr[rows] == 1.0)
    st.raw_clock[e, 0] -= 1000.0
    bad = problem.raw.pseudorange_m.copy()
    bad[rows[2]] += 20.0 * PREFIT_PR_M
    raw2 = dataclasses.replace(problem.raw, pseudorange_m=bad)
    rg2 = type(rg)(model, raw2)
    w2 = rg2.weights(st, first=True, epochs=[e])
    assert w2.pr[rows[2]] == 0.0 and np.all(np.delete(w2.pr[rows], 2) == 1.0)
    # at a solution: the χ² gate of model.gnss.gate_probability, then the kernel's weight
    sig = rg.sig_pr[rows[2]]
    bad = problem.raw.pseudorange_m.copy()
    for d, expect in ((0.9 * np.sqrt(problem.raw.gate_pr), "kept"), (1.1 * np.sqrt(problem.raw.gate_pr), "rejected")):
        bad[rows[2]] = problem.raw.pseudorange_m[rows[2]] - r[rows[2]] + d * sig
        w3 = type(rg)(model, dataclasses.replace(problem.raw, pseudorange_m=bad)).weights(st, first=False, epochs=[e])
        assert (w3.pr[rows[2]] > 0) == (expect == "kept")
    assert w3.pr[rows[2]] == 0.0


def test_gtsam_pseudorange_factor_adds_the_sagnac_term(case):
    """Why the graph does not use gtsam.PseudorangeFactorArm: its range carries the Earth-rotation (Sagnac)
    correction ω_e (x_s y_r − y_s x_r)/c, which the shared model's satellite positions — in the ECEF frame at
    reception — already hold; otherwise (ecef_T_nav = (R_en0, ecef0)) it is the same geometry."""
    run, problem, model = case
    rg = model.raw
    e = _moving_epoch(run, model)
    st, k = _state_at(run, model, e, clock=(0.0, 0.0), cal=(0.0,) * 5)
    r = int(problem.raw.epoch_start[e])
    vals = gtsam.Values()
    vals.insert(1, st.pose(k))
    vals.insert(2, 0.0)
    T = gtsam.Pose3(gtsam.Rot3(run.frame.R_en0), run.frame.ecef0_m)
    f = gtsam.PseudorangeFactorArm(1, 2, 0.0, problem.raw.sat_pos_ecef_m[r], rg.arm_b, T, 0.0,
                                   gtsam.noiseModel.Unit.Create(1))
    ours = rg.pseudorange_model(np.array([r]), st.raw_ant_n[e], np.zeros(2), None)[0][0]
    s, a = problem.raw.sat_pos_ecef_m[r], rg.ecef(st.raw_ant_n[e], None)
    sagnac = OMEGA_IE_RADPS / C_MPS * (s[0] * a[1] - s[1] * a[0])
    assert abs(sagnac) > 1.0
    assert f.unwhitenedError(vals)[0] == pytest.approx(ours + sagnac, abs=1e-6)


def _carrier_epoch(run, model) -> int:
    """A moving epoch whose previous epoch is in the graph and shares carrier arcs with it."""
    rg = model.raw
    e = _moving_epoch(run, model)
    while not rg.has_cp[rg.raw.epoch_start[e]:rg.raw.epoch_stop[e]].sum() >= 4:
        e += 1
    return e


def _truth_at(run, model, st, e: int) -> int:
    rg = model.raw
    k = int(rg.kf_of_epoch[e])
    ref = run.reference
    j = int(np.argmin(np.abs(ref.t_s - model.kf.t_s[k])))
    st.R_nb[k], st.pos_n[k], st.vel_n[k] = ref.R_nb[j], ref.pos_n[j], ref.vel_n[j]
    st.raw_ant_n[e] = st.pos_n[k] + st.R_nb[k] @ rg.arm_b
    return k


def test_carrier_difference_is_the_ekfs_model_and_the_truth(case):
    """The carrier's time difference: the graph's prediction (ANT and CLK of two epochs) is the EKF's
    (models.measurements.carrier_residual: the antenna then as the antenna now less the displacement) to a
    millimetre, and at the true states and the true clock the residuals are the carrier's noise (mm), not the
    ambiguity (the simulated N is ±1e6 cycles)."""
    from skinav_graph.sim import simulate_with_raw_truth
    run, problem, model = case
    rg = model.raw
    e = _carrier_epoch(run, model)
    p = e - 1
    st, k = _state_at(run, model, e, clock=(1234.5, -61.0))
    kp = _truth_at(run, model, st, p)
    st.raw_clock[p] = (1200.0, -61.0)
    rows = np.arange(problem.raw.epoch_start[e], problem.raw.epoch_stop[e])
    rows = rows[rg.has_cp[rows]]
    r_cp = rg.residuals(st, [e, p])[2][rows]
    assert np.all(np.isfinite(r_cp))
    m = ekf_model.make_model(problem)
    assert m.clk_prev is not None
    x = state_tuple(from_n(run.frame, st.pos_n[k], st.vel_n[k], st.R_nb[k]))
    xp = state_tuple(from_n(run.frame, st.pos_n[kp], st.vel_n[kp], st.R_nb[kp]))
    xb = np.zeros(m.n)
    xb[m.clk], xb[m.clk_prev] = st.raw_clock[e, 0], st.raw_clock[p, 0]
    R_el = ms.R_en(x[0], x[1])
    ecef = lambda s_: np.array(ms.geodetic2ecef(s_[0], s_[1], s_[2], deg=False))
    disp_l = R_el.T @ (ecef(x) - ecef(xp))
    interval = float(problem.raw.t_s[e] - problem.raw.t_s[p])
    nu, _ = ms.carrier_residual(x, xp, xb, m, problem.raw, rows, 0.0, 0.0, disp_l, interval)
    assert np.abs(r_cp - nu).max() < 1e-3
    # at the truth (the simulator's clock), only the carrier noise is left
    _, truth = simulate_with_raw_truth("giant_slalom", seed=2, settings=from_mapping(SimulationSettings, {
        "raw_gnss": {}, "static_duration_s": 60.0, "end_static_s": 2.0, "with_magnetometer": False}))
    te = np.searchsorted(truth.epoch_t_s, problem.raw.t_s[[p, e]] - 1e-6)
    st.raw_clock[e, 0], st.raw_clock[p, 0] = C_MPS * truth.clock_bias_s[te[1]], C_MPS * truth.clock_bias_s[te[0]]
    r_true = rg.residuals(st, [e, p])[2][rows]
    assert np.abs(r_true).max() < 0.05 and np.sqrt(np.mean(r_true ** 2)) < 0.02, r_true


def test_carrier_factor_is_the_model_and_unflagged_slips_are_rejected(case):
    """The carrier factor on four variables (ANT and CLK now and then) is the shared model's ½‖W(z − h)‖²; cycle
    slips the receiver did not flag are rejected — 50 cycles by the first-pass rule with the epoch's median (the
    clock increment) taken out, 1 cycle by the gate at a solution — and the rest stay."""
    run, problem, model = case
    rg = model.raw
    e = _carrier_epoch(run, model)
    p = e - 1
    st, k = _state_at(run, model, e)
    _truth_at(run, model, st, p)
    st.raw_clock[p] = (1200.0, -61.0)
    rows = np.arange(problem.raw.epoch_start[e], problem.raw.epoch_stop[e])
    rows = rows[rg.has_cp[rows]]
    w = RawWeights(*(np.ones(len(problem.raw.sat)),) * 3)
    f = rg.carrier_factor(e, st, w.cp)
    vals = gtsam.Values()
    for key, v in ((ANT(e), st.raw_ant_n[e]), (ANT(p), st.raw_ant_n[p]), (CLK(e), st.raw_clock[e]),
                   (CLK(p), st.raw_clock[p])):
        vals.insert(key, np.asarray(v, float))
    sig = rg.sig_cp[rows]

    def h(ant_e=st.raw_ant_n[e], ant_p=st.raw_ant_n[p], ck=st.raw_clock[e], ckp=st.raw_clock[p]):
        return rg.carrier_model(rows, ant_e, ant_p, ck, ckp, st.raw_cal)[0]

    def model_error(**x):
        r = (problem.raw.carrier_delta_m[rows] - h(**x)) / sig
        return 0.5 * float(r @ r)

    # the factor is ½‖W(z − h)‖² of the model to first order: at the linearization point, and moved by a few
    # centimetres in each variable (second-order terms: |δA|²/ρ ~ 1e-10 m)
    assert f.error(vals) == pytest.approx(model_error(), rel=1e-9)
    rng = np.random.default_rng(8)
    for _ in range(3):
        d = {"ant_e": rng.normal(0, 0.05, 3), "ant_p": rng.normal(0, 0.05, 3), "ck": rng.normal(0, 0.05, 2),
             "ckp": rng.normal(0, 0.05, 2)}
        moved = gtsam.Values()
        x = {"ant_e": st.raw_ant_n[e] + d["ant_e"], "ant_p": st.raw_ant_n[p] + d["ant_p"],
             "ck": st.raw_clock[e] + d["ck"], "ckp": st.raw_clock[p] + d["ckp"]}
        for key, name in ((ANT(e), "ant_e"), (ANT(p), "ant_p"), (CLK(e), "ck"), (CLK(p), "ckp")):
            moved.insert(key, np.asarray(x[name], float))
        assert f.error(moved) == pytest.approx(model_error(**x), rel=1e-6)
    # unflagged slips on two satellites: 50 cycles caught by the first pass even with the clock increment 30 m
    # off (the epoch's median), 1 cycle by the gate at a solution (the true states, the fitting clock)
    st.raw_clock[e, 0] = st.raw_clock[p, 0] + float(np.median(problem.raw.carrier_delta_m[rows] - (h() - (
        st.raw_clock[e, 0] - st.raw_clock[p, 0]))))
    raw2 = dataclasses.replace(problem.raw, carrier_delta_m=problem.raw.carrier_delta_m.copy())
    raw2.carrier_delta_m[rows[1]] += 50 * 0.1903
    raw2.carrier_delta_m[rows[3]] += 0.1903
    rg2 = type(rg)(model, raw2)
    w_sol = rg2.weights(st, first=False, epochs=[e])
    assert w_sol.cp[rows[1]] == 0.0 and w_sol.cp[rows[3]] == 0.0
    assert np.all(w_sol.cp[np.delete(rows, [1, 3])] > 0.0)
    st.raw_clock[e, 0] += 30.0
    w_first = rg2.weights(st, first=True, epochs=[e])
    assert w_first.cp[rows[1]] == 0.0 and np.all(w_first.cp[np.delete(rows, [1, 3])] == 1.0)
