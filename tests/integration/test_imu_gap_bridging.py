"""IMU gaps bridged honestly: filled from hand-made signals exactly, σ the error the signal shows, carried into
the problem and the solvers' epochs and keyframes, named in the outputs; on seeded giant slaloms with 0.3, 0.5
and 2 s of IMU rows removed in motion both solvers keep the position error inside 3σ everywhere and a 0.5 s gap
costs at most 2x the clean maximum error."""
import dataclasses

import numpy as np
import pytest

from skinav_graph.cli import _timing_lines
from skinav_graph.data.samples import ImuSamples
from skinav_graph.solvers.ekf.filter import ForwardFilter
from skinav_graph.solvers.ekf.model import make_model
from skinav_graph.solvers.ekf.settings import EkfSettings
from skinav_graph.solvers.ekf.solver import initial_state
from skinav_graph.evaluate import evaluate
from skinav_graph.solvers.graph.model import GraphModel
from skinav_graph.solvers.graph.output import _acceleration_bridge
from skinav_graph.solvers.graph.settings import GraphSettings
from skinav_graph.sensors.imu_timing import GAP_RULES, bridge_gaps, imu_timing
from skinav_graph.app.outputs import summary
from skinav_graph.models import imu_model
from skinav_graph.problem.settings import ModelSettings
from skinav_graph.models.imu import ImuGapSettings, ImuModelSettings, filled_samples
from skinav_graph.problem.problem import prepare_problem
from skinav_graph.models.realign import realign
from skinav_graph.report.document import Document
from skinav_graph.report.single import imu_timing_section
from skinav_graph.nav.rotations import R_from_euler, exp_so3, log_so3
from skinav_graph.sim import SimulationSettings, simulate
from skinav_graph.solvers.registry import settings_class, solver_function


def _drop(t, *arrays, start, count):
    keep = np.ones(len(t), bool)
    keep[start:start + count] = False
    return (t[keep],) + tuple(a[keep] for a in arrays)


def test_a_gap_in_a_quadratic_signal_is_filled_exactly():
    t = np.arange(2000) * 0.01
    f = np.column_stack([0.3 * t**2 - 2 * t, 1.0 + 0.1 * t, np.full_like(t, -9.81)])
    w = np.column_stack([0.02 * (t - 7) ** 2, -0.5 * t, np.zeros_like(t)])
    tg, fg, wg = _drop(t, f, w, start=1000, count=50)
    gaps = imu_timing(tg, 100.0).gaps
    br = bridge_gaps(tg, fg, wg, gaps)
    assert np.allclose(br.t_s, t, atol=1e-9) and np.allclose(br.specific_force, f, atol=1e-8)
    assert np.allclose(br.angular_rate, w, atol=1e-8)
    assert br.source.tolist() == list(range(1000)) + [-1] * 50 + list(range(1000, 1950))
    (b,) = br.bridges
    assert (b.first, b.count, b.gap) == (1000, 50, gaps[0]) and b.trials > 1000
    assert max(b.accel_sigma + b.gyro_sigma) < 1e-9                 # every quadratic rule is exact here
    assert all(GAP_RULES[r][1] >= 1 for r in b.accel_rule + b.gyro_rule)
    assert GAP_RULES[b.accel_rule[0]][1] == 2                        # a line cannot follow 0.3 t²


def test_sigma_of_a_bridge_is_the_error_the_signal_shows():
    """A noisy turn-like signal with 24 gaps of 0.5 s: the filled mean over each gap is off by its σ, RMS ~1."""
    rng = np.random.default_rng(7)
    t = np.arange(40000) * 0.01
    phase = 2 * np.pi * t / 1.6 + 0.3 * np.sin(2 * np.pi * t / 23.0)
    w = np.column_stack([2.5 * np.sin(phase), 0.8 * np.cos(phase), 0.4 * np.sin(2 * phase)])
    f = np.column_stack([3 * np.cos(phase), 6 * np.sin(phase), -9.81 + 4 * np.cos(2 * phase)])
    w += 0.01 * rng.standard_normal(w.shape)
    f += 0.3 * rng.standard_normal(f.shape)
    starts = np.arange(1000, 39000, 1600)
    keep = np.ones(len(t), bool)
    for s in starts:
        keep[s:s + 50] = False
    br = bridge_gaps(t[keep], f[keep], w[keep], imu_timing(t[keep], 100.0).gaps)
    assert len(br.bridges) == len(starts)
    z = []
    for b, s in zip(br.bridges, starts):
        sl = slice(b.first, b.first + b.count)
        z.append(np.concatenate([(br.angular_rate[sl].mean(0) - w[s:s + 50].mean(0)) / b.gyro_sigma,
                                 (br.specific_force[sl].mean(0) - f[s:s + 50].mean(0)) / b.accel_sigma]))
    z = np.array(z)
    rms = np.sqrt(np.mean(z**2, axis=0))
    print("RMS(error/σ) of the filled means, gyro xyz accel xyz:", np.round(rms, 2))
    assert np.all((rms > 0.5) & (rms < 1.5)) and np.abs(z).max() < 4.0


def test_a_rate_mismatch_does_not_change_the_model():
    t = np.arange(3000) / 50.0                       # a 50 Hz stream configured as 100 Hz
    tm = imu_timing(t, 100.0)
    assert tm.rate_mismatch and tm.gaps == ()        # measured against the measured interval: not 2999 gaps
    assert "gaps are measured against the measured interval" in tm.describe()[0]
    t2 = np.delete(t, np.arange(1000, 1010))
    assert [g.missing_samples for g in imu_timing(t2, 100.0).gaps] == [10]
    # the noise model applies its densities over each sample's actual interval: the rate does not enter it
    from skinav_graph.sensors.profiles import IMU_PROFILES, imu_model as sensor_model
    e100 = sensor_model(IMU_PROFILES["mti_class"])
    e50 = dataclasses.replace(e100, rate_hz=50.0)
    imu = ImuSamples(t, np.tile([0.1, 0.2, -9.8], (len(t), 1)), np.tile([0.01, 0.0, 0.02], (len(t), 1)))
    a = imu_model(e100).interval_densities2(imu, np.array([1, 100]), np.array([50, 900]))
    b = imu_model(e50).interval_densities2(imu, np.array([1, 100]), np.array([50, 900]))
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


def test_the_problem_carries_the_bridged_record_and_both_solvers_cut_at_its_edges(small_run):
    imu = small_run.imu
    t, f, w = _drop(imu.t_s, imu.specific_force_b, imu.angular_rate_b, start=200, count=50)
    run = small_run.replace(imu=ImuSamples(t, f, w))           # built in memory: no imu_timing yet
    mask = np.zeros(len(t), bool)
    mask[:150] = True
    p = prepare_problem(run, static_mask=mask)
    assert len(p.run.imu) == len(imu) and np.allclose(p.run.imu.t_s, imu.t_s)
    (b,) = p.run.imu_timing.bridges
    assert (b.first, b.count) == (200, 50) and filled_samples(p.run)[200:250].all()
    assert p.static_mask.shape == (len(imu),) and p.static_mask[:150].all() and not p.static_mask[150:].any()
    assert p.imu.unknown.spans == ((200, 249),) and p.imu.unknown_edges().tolist() == [199, 249]
    assert (p.imu.unknown.accel_density2[200:250] > 0).all() and not p.imu.unknown.accel_density2[:200].any()
    model = make_model(p)
    P0, xb0 = initial_state(p, model)
    epochs = ForwardFilter(p, EkfSettings(), model, P0, xb0).epochs
    assert {199, 249} <= set(epochs.tolist())
    gm = GraphModel(p, GraphSettings())
    assert {imu.t_s[199], imu.t_s[249]} <= set(gm.kf.t_s.tolist())
    # named: printout, summary.json, report
    line = _timing_lines(p.run)[0]
    assert line.startswith("IMU gap at 2.000 s: 0.510 s without samples (50 missing); bridged with 50 samples (")
    s = summary(p.run, {}, {})["run"]["imu_timing"]["gaps"][0]["bridged"]
    assert s["samples_filled"] == 50 and s["unknown_s"] == pytest.approx(0.5) and len(s["gyro_sigma_dps"]) == 3
    doc = Document("r")
    imu_timing_section(doc, p.run)
    md = doc.to_markdown("figs")
    assert "modelled as unknown" in md and "| 2.000 | 2.510 | 0.510 | 50 | filled (50) |" in md
    held = prepare_problem(run, ModelSettings(imu=ImuModelSettings(gaps=ImuGapSettings(bridge=False))))
    assert len(held.run.imu) == len(t) and held.imu.unknown is None
    assert _timing_lines(held.run)[0].endswith("the first sample after it is held over the gap "
                                               "(model.imu.gaps.bridge: false)")


def test_white_acceleration_bridge_gains():
    T = np.full(5, 0.8)
    tau = np.array([0.0, 0.2, 0.4, 0.6, 0.8])
    (kpp, kpv), (kvp, kvv) = _acceleration_bridge(tau, T)
    assert np.allclose([kpp[0], kpv[0], kvp[0], kvv[0]], 0) and np.allclose([kpp[-1], kvv[-1]], 1)
    assert np.allclose([kpv[-1], kvp[-1]], 0, atol=1e-12)
    h = 1e-6                                           # the position gains are the integrals of the velocity gains
    (p1, q1), _ = _acceleration_bridge(tau[1:4] + h, T[1:4])
    (p0, q0), _ = _acceleration_bridge(tau[1:4] - h, T[1:4])
    assert np.allclose((p1 - p0) / (2 * h), kvp[1:4], atol=1e-6) and np.allclose((q1 - q0) / (2 * h), kvv[1:4],
                                                                                  atol=1e-6)


def test_realignment_recovers_the_attitude_from_velocity_changes():
    """A body turning at a constant rate while its acceleration alternates like a turn: the attitude at the start
    from three seconds of exact velocities (lever arm included), and inside 3σ of its covariance with noise."""
    t = np.arange(0, 401) * 0.01
    R0 = R_from_euler(np.radians([35.0, -20.0, 130.0]))
    w_b = np.array([0.8, -0.3, 0.5])
    acc_n = lambda s: np.column_stack([4 * np.sin(2.0 * s), 6 * np.cos(2.4 * s), 1.5 * np.sin(1.3 * s)])  # noqa
    vel_n = lambda s: np.column_stack([-2 * np.cos(2.0 * s), 2.5 * np.sin(2.4 * s), -1.5 / 1.3 * np.cos(1.3 * s)])  # noqa
    g = np.array([0.0, 0.0, 9.8])
    # samples: constant rate, specific force the mean over each interval (fine sub-steps)
    f_b = np.zeros((len(t), 3))
    for j in range(1, len(t)):
        sub = t[j - 1] + (np.arange(20) + 0.5) * 0.0005
        Rs = R0 @ exp_so3(np.outer(sub, w_b))
        f_b[j] = np.mean(np.einsum("kji,kj->ki", Rs, acc_n(sub) - g), axis=0)
    w = np.tile(w_b, (len(t), 1))
    arm = np.array([-0.15, 0.0, -0.35])
    tf = np.array([0.5, 1.5, 2.5, 3.5])
    R_fix = R0 @ exp_so3(np.outer(tf, w_b))
    v_ant = vel_n(tf) + np.einsum("kij,j->ki", R_fix, np.cross(w_b, arm))
    sig = np.full((4, 3), 0.05)
    est = realign(t, f_b, w, 0, tf, v_ant, sig, g, arm, np.eye(3))
    assert est is not None and est.intervals == 3
    assert np.degrees(np.linalg.norm(log_so3(est.R_lb @ R0.T))) < 0.05
    rng = np.random.default_rng(2)
    z = []
    for _ in range(40):
        e = realign(t, f_b, w, 0, tf, v_ant + 0.05 * rng.standard_normal((4, 3)), sig, g, arm, np.eye(3))
        phi = log_so3(e.R_lb @ R0.T)
        z.append(phi @ np.linalg.solve(e.cov_phi, phi))
    assert np.mean(z) < 3.0                           # ≤ 3 dof on average (the covariance is doubled on purpose)
    assert realign(t, f_b, w, 0, tf[:2], v_ant[:2], sig[:2], g, arm, np.eye(3)) is None   # one interval only


# ---- both solvers on seeded giant slaloms with IMU rows removed in motion ---------------------------------------
SHORT = SimulationSettings(static_duration_s=60.0, end_static_s=3.0)
SOLVERS = ("graph_batch", "ekf_rts")
GAPS = (0.3, 0.5, 2.0)


def _without_rows(run, t0, duration):
    t = run.imu.t_s
    keep = ~((t > t0) & (t <= t0 + duration))
    return run.replace(imu=ImuSamples(t[keep], run.imu.specific_force_b[keep], run.imu.angular_rate_b[keep]))


def _run_solver(run, problem, name):
    out = solver_function(name)(problem, settings_class(name)())
    ev = evaluate(out.trajectory, run.reference, estimate_boresight=False,
                  motion_window=(run.motion_start_s, run.motion_end_s))
    m = ev.in_window
    e, s = ev.errors.values[m, :3], ev.errors.sigma[m, :3]
    return out, float(np.linalg.norm(e, axis=1).max()), float(np.abs(e / s).max())


@pytest.fixture(scope="module")
def gap_results():
    base = simulate("giant_slalom", seed=1, settings=SHORT)
    res = {(0.0, n): _run_solver(base, prepare_problem(base), n) for n in SOLVERS}
    for d in GAPS:
        run = _without_rows(base, base.motion_start_s + 20.0, d)
        p = prepare_problem(run)
        for n in SOLVERS:
            res[(d, n)] = _run_solver(run, p, n)
    return base, res


@pytest.mark.parametrize("name", SOLVERS)
def test_gaps_in_motion_keep_the_position_error_inside_3_sigma(gap_results, name):
    _, res = gap_results
    clean = res[(0.0, name)][1]
    for d in GAPS:
        out, worst, z = res[(d, name)]
        print(f"{name} gap {d} s: max position error {worst:.3f} m (clean {clean:.3f}), max |error|/σ {z:.2f}")
        assert z <= 3.0, (d, z)
    assert res[(0.5, name)][1] <= 2.0 * clean
    if name == "ekf_rts":          # the 2 s gap in a turn left the attitude tens of degrees off: re-aligned
        assert res[(2.0, name)][0].stats.details["attitude_realignments"] == 1


def test_the_gap_held_as_before_is_what_the_bridging_removes(gap_results):
    base, res = gap_results
    run = _without_rows(base, base.motion_start_s + 20.0, 0.5)
    p = prepare_problem(run, ModelSettings(imu=ImuModelSettings(gaps=ImuGapSettings(bridge=False))))
    _, worst, z = _run_solver(run, p, "graph_batch")
    assert worst > 3 * res[(0.0, "graph_batch")][1] and z > 10


def test_realignment_converges_when_the_lever_arm_term_is_large():
    """A slalom turns at 300–450 °/s: ω × arm is metres per second, and after a long gap the attitude before is
    tens of degrees off. The lever-arm correction needs the attitude it is solving for: two passes left the
    noise-free re-alignment of a 2 s slalom gap 3.6° off; iterated to convergence it recovers the attitude."""
    t = np.arange(0, 401) * 0.01
    R0 = R_from_euler(np.radians([35.0, -20.0, 130.0]))
    w_b = np.array([5.0, -2.0, 3.0]) / np.linalg.norm([5.0, -2.0, 3.0]) * 8.0     # 460 °/s
    acc_n = lambda s: np.column_stack([4 * np.sin(2.0 * s), 6 * np.cos(2.4 * s), 1.5 * np.sin(1.3 * s)])  # noqa
    vel_n = lambda s: np.column_stack([-2 * np.cos(2.0 * s), 2.5 * np.sin(2.4 * s), -1.5 / 1.3 * np.cos(1.3 * s)])  # noqa
    g = np.array([0.0, 0.0, 9.8])
    f_b = np.zeros((len(t), 3))
    for j in range(1, len(t)):
        sub = t[j - 1] + (np.arange(40) + 0.5) * 0.00025
        Rs = R0 @ exp_so3(np.outer(sub, w_b))
        f_b[j] = np.mean(np.einsum("kji,kj->ki", Rs, acc_n(sub) - g), axis=0)
    w = np.tile(w_b, (len(t), 1))
    arm = np.array([-0.15, 0.0, -0.35])
    tf = np.array([0.5, 1.5, 2.5, 3.5])
    R_fix = R0 @ exp_so3(np.outer(tf, w_b))
    v_ant = vel_n(tf) + np.einsum("kij,j->ki", R_fix, np.cross(w_b, arm))
    for off_deg in (40.0, 90.0):                       # what the gap left: tens of degrees off (two passes: 1.8°, 4.6°)
        guess = exp_so3(np.radians(off_deg) * np.array([0.6, -0.5, 0.62])) @ R0
        est = realign(t, f_b, w, 0, tf, v_ant, np.full((4, 3), 0.05), g, arm, guess)
        assert np.degrees(np.linalg.norm(log_so3(est.R_lb @ R0.T))) < 0.05, off_deg


def test_the_ekf_after_a_2s_gap_in_a_slalom_keeps_the_next_fixes():
    """Two slalom turns unmeasured: the EKF re-aligns at the end of the gap, and the epoch's GNSS velocity is
    linearised at the re-aligned attitude — at the attitude the gap left (tens of degrees off) its lever-arm term
    (R (ω × arm), metres per second in the turns) put ~2 m/s into the velocity, the next twelve fixes were rejected
    and the position was a metre off for 12 s. Now no fix in motion is rejected, and after the gap the position
    error is at the clean run's level."""
    run = simulate("slalom", seed=1, settings=SimulationSettings(static_duration_s=60.0, end_static_s=3.0,
                                                                 imu_saturation=False, with_magnetometer=False))
    t_gap = run.motion_start_s + 20.0
    gap = _without_rows(run, t_gap, 2.0)

    def after_gap_max(r):
        out = solver_function("ekf_rts")(prepare_problem(r), settings_class("ekf_rts")())
        ev = evaluate(out.trajectory, run.reference, estimate_boresight=False,
                      motion_window=(run.motion_start_s, run.motion_end_s))
        m = ev.in_window & (ev.errors.t_s > t_gap + 2.5)
        return out, float(np.linalg.norm(ev.errors.values[m, :3], axis=1).max())
    _, clean = after_gap_max(run)
    out, e_max = after_gap_max(gap)
    assert "forced_gnss" not in out.stats.fallbacks
    inn = out.innovations_of("gnss_pos")
    moving = (inn.t_s > run.motion_start_s) & (inn.t_s < run.motion_end_s)
    assert inn.accepted[moving].all()
    assert e_max < clean + 0.15, (e_max, clean)
