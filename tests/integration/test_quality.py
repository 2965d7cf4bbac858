"""The quality verdict: a solution whose residuals do not fit their σ, or that had to reject much of its data, is
failed — loudly (exit status 3, an alert in the report, summary.json) — and graph_batch, whose start from dead
reckoning can mislead it, solves again from the EKF's forward pass when its first verdict fails."""
from __future__ import annotations

import json

import numpy as np
import yaml

from skinav_graph.cli import EXIT_QUALITY_FAILED, main
from skinav_graph.app.loader import write_run_folder
from skinav_graph.problem.problem import prepare_problem
from skinav_graph.solvers.quality import RATIO_FAILED, assess
from skinav_graph.core.settings import from_mapping
from skinav_graph.sim import SimulationSettings, simulate
from skinav_graph.data.solution import Innovations, SolverOutput
from skinav_graph.solvers.registry import run_solver

from helpers.small_runs import made_stats


def _hand(nis_scale: float = 1.0, rejected: int = 0, converged: bool = True, kind: str = "gnss_pos"
          ) -> SolverOutput:
    """A hand-made output: 100 residuals (GNSS positions unless ``kind``) of unit σ scaled to mean NIS ≈
    3·nis_scale."""
    import dataclasses

    from skinav_graph.data.samples import Trajectory
    rng = np.random.default_rng(1)
    n = 100
    res = rng.standard_normal((n, 3)) * np.sqrt(nis_scale)
    acc = np.ones(n, bool)
    acc[:rejected] = False
    inn = Innovations(kind, np.arange(n, dtype=float), res, np.ones((n, 3)), np.sum(res**2, axis=1), acc)
    t = np.arange(3, dtype=float)
    traj = Trajectory(t, np.zeros((3, 3)), np.zeros((3, 3)), np.tile([1.0, 0, 0, 0], (3, 1)))
    return SolverOutput("s", {"s": traj}, "s", dataclasses.replace(made_stats(), converged=converged), (inn,))


def test_the_rule_on_hand_made_residuals():
    ok = assess(_hand())
    assert ok.verdict == "ok" and not ok.failed
    ratio = next(c for c in ok.checks if c.name == "gnss_pos residuals").value
    assert 0.8 < ratio < 1.2
    assert assess(_hand(nis_scale=2.0)).verdict == "warning"
    big = assess(_hand(nis_scale=1.5 * RATIO_FAILED))
    assert big.failed and "gnss_pos residuals" in big.line()
    assert assess(_hand(rejected=15)).verdict == "warning"
    assert assess(_hand(rejected=40)).verdict == "warning"
    assert assess(_hand(rejected=60)).failed
    # the fixes at rest do not dilute the fraction: 30 of the 40 fixes in motion rejected
    t = np.arange(100, dtype=float)
    assert assess(_hand(rejected=30), static_t_s=t[40:]).failed
    assert assess(_hand(rejected=5), static_t_s=t[5:]).verdict == "ok"       # 5 fixes in motion: all counted
    assert assess(_hand(converged=False)).failed
    # screened fixes were never offered to the solver: they are not its rejections
    assert assess(_hand(rejected=60), screened_t_s=np.arange(60, dtype=float)).verdict == "ok"
    # a magnetometer largely disturbed is a warning, not a failed solution (its GNSS checks tell that)
    assert assess(_hand(rejected=40, kind="mag")).verdict == "warning"
    assert assess(_hand(nis_scale=1.5 * RATIO_FAILED, kind="mag")).failed


def test_the_magnetometer_residuals_are_judged_by_what_most_samples_say():
    """A filter applies the magnetometer samples the shared gates chose at the smoothed solution ungated, so its
    innovations carry the forward pass's transients (the heading settling after a start in motion or an IMU gap):
    NIS of 108 on 8 % of the samples made the mean 3.8× its expectation — a failed verdict on a right
    solution. The median says what the rest say; residuals 2.2× their σ throughout still fail."""
    import dataclasses

    out = _hand(kind="mag")
    inn = out.innovations[0]
    transient = inn.residual.copy()
    transient[:8] = 6.0                                   # NIS 108 on 8 samples, unit σ elsewhere
    inn_t = dataclasses.replace(inn, residual=transient, nis=np.sum(transient**2, axis=1))
    assert inn_t.nis.sum() / 300 > RATIO_FAILED          # the mean NIS / dof: what the check used to fail on
    q = assess(dataclasses.replace(out, innovations=(inn_t,)))
    assert q.verdict == "ok", q.line()
    assert 0.8 < next(c for c in q.checks if c.name == "mag residuals").value < 1.25
    assert assess(_hand(nis_scale=2.2**2, kind="mag")).failed


def test_every_solver_passes_on_a_clean_run():
    run = simulate("giant_slalom", seed=2, settings=SimulationSettings(static_duration_s=60.0, end_static_s=3.0))
    p = prepare_problem(run)
    for name in ("graph_batch", "graph_isam2", "ekf_rts"):
        q = run_solver(name, p).quality
        assert q.verdict == "ok", (name, q.line())


def test_start_in_motion_with_large_turn_on_biases_converges_for_every_solver():
    """No static phase, 3 °/s gyro and 0.5 m/s² accelerometer turn-on biases, no magnetometer: graph_batch's
    dead-reckoned start drifts by tens of degrees and its first solution fails the verdict; it starts again from
    the EKF's forward pass. Every solver ends at the decimetre level."""
    s = from_mapping(SimulationSettings, {"start_in_motion": True, "turn_on_bias_gyro_dps": 3.0,
                                          "turn_on_bias_accel_mps2": 0.5, "with_magnetometer": False})
    run = simulate("giant_slalom", seed=2, settings=s)
    p = prepare_problem(run)
    ref = run.reference
    m = (ref.t_s >= run.motion_start_s) & (ref.t_s <= run.motion_end_s)
    for name in ("graph_batch", "graph_isam2", "graph_fixed_lag", "ekf_rts"):
        out = run_solver(name, p)
        rms = np.sqrt(((out.trajectory.pos_n - ref.pos_n)[m] ** 2).mean(axis=0))
        assert np.all(rms < 0.8) and not out.quality.failed, (name, rms, out.quality.line())
        if name == "graph_batch":
            assert "robust_restart" in out.stats.fallbacks and out.stats.details["first_attempt"]["verdict"] == "failed"


def test_a_failed_verdict_is_loud_and_every_output_is_written(tmp_path, capsys):
    """GNSS sigmas 20× too small (a receiver far too optimistic): the residuals cannot fit, the verdict fails;
    solve writes every output, prints the failure framed (also with --quiet) and exits with status 3."""
    run = simulate("giant_slalom", seed=1, settings=SimulationSettings(static_duration_s=60.0, end_static_s=3.0))
    cfg = write_run_folder(tmp_path / "run", run)
    data = yaml.safe_load(cfg.read_text())
    data.setdefault("sensors", {}).setdefault("gnss", {})["sigma_scale"] = 0.05
    cfg.write_text(yaml.safe_dump(data))
    out = tmp_path / "out"
    code = main(["solve", str(cfg), "--out", str(out), "--quiet", "--solver", "graph_batch", "--no-report"])
    err = capsys.readouterr().err
    assert code == EXIT_QUALITY_FAILED
    assert "QUALITY CHECK FAILED for graph_batch" in err and "not to be trusted" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["solvers"]["graph_batch"]["quality"]["verdict"] == "failed"
    assert (out / "graph_batch.csv").exists() and (out / "metrics.json").exists()


def test_a_solution_metres_off_its_fixes_fails_whatever_sigma_the_solver_used():
    """The residual check normalises by the σ the solver used; the fit check by the receiver's: a trajectory
    metres off its fixes fails even where the solver inflated its GNSS σ (the robust loop's σ scale, a filter's
    innovation covariance) so far that its own residuals look fine."""
    from skinav_graph.solvers.quality import FIT_FAILED, FIT_WARNING, gnss_fit_ratio
    out = _hand()
    t = np.arange(100, dtype=float)
    rng = np.random.default_rng(2)
    sigma = np.full((100, 3), 0.3)
    honest = rng.standard_normal((100, 3)) * 0.3
    used = np.ones(100, bool)
    fit = gnss_fit_ratio(out, t, honest, sigma, used)
    assert 0.7 < fit < 1.3
    assert assess(out, gnss_fit=fit).verdict == "ok"
    off = honest + np.array([3.0, -4.0, 8.0])            # metres off, the solver's own residuals unit-sized
    bad = assess(out, gnss_fit=gnss_fit_ratio(out, t, off, sigma, used))
    check = next(c for c in bad.checks if c.name == "gnss_pos fit")
    assert bad.failed and check.status == "failed" and check.value > FIT_FAILED and "receiver's σ" in bad.line()
    # 2.5× the receiver's σ (an optimistic receiver, the σ scaled by the robust loop): not failed
    assert assess(out, gnss_fit=gnss_fit_ratio(out, t, honest * 2.5, sigma, used)).verdict == "ok"
    assert assess(out, gnss_fit=gnss_fit_ratio(out, t, honest * 4.0, sigma, used)).verdict == "warning"
    assert FIT_WARNING < 4.0**2 < FIT_FAILED
    # the fixes the solver rejected are not counted: a burst it rejected does not fail a good solution
    rejected = _hand(rejected=10)
    burst = honest.copy()
    burst[:10] += 8.0
    assert assess(rejected, gnss_fit=gnss_fit_ratio(rejected, t, burst, sigma, used)).verdict != "failed"
