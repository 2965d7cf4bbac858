"""Combined faults (issue 19): a consumer-grade slalom as a real logger delivers it — recorded from the middle of the
run, the IMU 20 ms late, 0.3 s of IMU lost, an 8 m burst on 8 fixes, two gross fixes, strong magnetic anomalies —
solves with every solver, with and without the magnetometer; a solver that stops does not take the others'
outputs with it."""
from __future__ import annotations

import json

import numpy as np
import pytest

from skinav_graph.app.config import load_config
from skinav_graph.app.loader import load_run, write_run_folder
from skinav_graph.app.outputs import write_solve_outputs
from skinav_graph.app.pipeline import prepare, run_solvers_isolated, solve_config, solver_settings
from skinav_graph.cli import _print_quality
from skinav_graph.core.settings import from_mapping
from skinav_graph.sim import SimulationSettings, simulate

pytest.importorskip("skinav_graph.solvers.ekf", reason="the EKF solver is not installed")

LOGGER = dict(imu_profile="consumer_mems", imu_saturation=False, start_in_motion=True, final_stop=False,
              imu_time_offset_s=0.02, imu_gaps=[{"start_s": 20.0, "duration_s": 0.3}],
              gnss_multipath_bursts=[{"start_s": 20.0, "fixes": 8, "offset_m": 8.0, "azimuth_deg": 0.0}],
              gnss_gross_fixes=[{"at_s": 30.0, "offset_m": 1.0e3}, {"at_s": 35.0, "offset_m": 1.0e5}],
              mag_overrides={"disturbance_count": 6, "disturbance_amplitude_uT": 6.0})
SOLVERS = ("graph_batch", "graph_isam2", "graph_fixed_lag", "ekf_rts")


@pytest.fixture(scope="module")
def logger_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("logger") / "run"
    write_run_folder(folder, simulate("slalom", seed=1, settings=from_mapping(SimulationSettings, LOGGER)))
    return folder / "run.yaml"


@pytest.mark.parametrize("magnetometer", [False, True])
def test_the_logger_as_delivered_solves_with_every_solver(logger_run, tmp_path, magnetometer):
    """Without the magnetometer the heading of a record without a static phase is weakly observed at its start:
    the graph's marginals and the time offset's sensitivities found the system indeterminate under Cholesky and
    graph_batch stopped with a GTSAM traceback, the solve writing nothing for any solver. Now each falls back
    (QR) and says so in its verdict; every solver writes its solution, the burst and the gross fixes are
    screened, and the errors stay at the decimetre level."""
    import dataclasses

    def mag(cfg):
        return dataclasses.replace(cfg, scenario=dataclasses.replace(cfg.scenario, use_magnetometer=magnetometer))
    res = solve_config(logger_run, solvers=SOLVERS, out_dir=tmp_path / "out", report=False, cfg_overrides=mag)
    assert res.failures == {} and list(res.outputs) == list(SOLVERS)
    assert {f"{s}.csv" for s in SOLVERS} <= set(res.files)
    screened = res.problem.gnss.screening
    assert (~screened.position_ok).sum() == 10            # the 8 burst fixes and the 2 gross ones
    for name, out in res.outputs.items():
        assert out.quality.verdict != "failed", (name, out.quality.line())
        rms = res.metrics[out.final]["rms"]
        assert np.hypot(rms["n"], rms["e"]) < 0.35, (name, rms)
        assert res.metrics[out.final]["nees"]["mean"] < 20.0, name
    if not magnetometer:
        fallbacks = set(res.outputs["graph_batch"].stats.fallbacks)
        assert "sensitivities_qr" in fallbacks
        assert "needed" in res.outputs["graph_batch"].quality.line()


def test_a_solver_that_stops_does_not_take_the_others_with_it(logger_run, tmp_path, capsys):
    """graph_batch handed the EKF's settings stops inside (an AttributeError, as any defect of one solver would):
    it gets a failed verdict with a one-line reason in summary.json and the printout, ekf_rts is written."""
    cfg = load_config(logger_run)
    problem = prepare(load_run(cfg, logger_run), cfg)
    wrong = solver_settings(cfg, "ekf_rts")
    outputs, failures = run_solvers_isolated(problem, ("graph_batch", "ekf_rts"),
                                             {"graph_batch": wrong, "ekf_rts": wrong})
    assert list(outputs) == ["ekf_rts"] and list(failures) == ["graph_batch"]
    assert failures["graph_batch"].startswith("AttributeError: ") and "\n" not in failures["graph_batch"]
    files = write_solve_outputs(tmp_path / "out", problem.run, outputs, {}, "", cfg, failures=failures)
    assert "ekf_rts.csv" in files and "graph_batch.csv" not in files
    summary = json.loads((tmp_path / "out" / "summary.json").read_text(encoding="utf-8"))
    stopped = summary["solvers"]["graph_batch"]
    assert stopped["failed"] == failures["graph_batch"] and stopped["quality"]["verdict"] == "failed"
    assert summary["solvers"]["ekf_rts"]["quality"]["verdict"] in ("ok", "warning")
    assert _print_quality(outputs, True, failures) is True
    err = capsys.readouterr().err
    assert "SOLVER FAILED: graph_batch" in err and failures["graph_batch"] in err


def test_fixed_lag_magnetometer_residuals_are_those_of_its_own_chunks():
    """A consumer-grade slalom with the IMU 20 ms late, solved in two chunks: each chunk refines the local field
    error, and its disturbance cells absorb the difference. Judged at the last chunk's field error, the first
    chunk's magnetometer residuals were twice their σ — "mag residuals 1.78× their σ", a failed verdict and a
    robust restart on a solution as good as graph_batch's. Each block is now judged at its chunk's field."""
    from skinav_graph.problem.problem import prepare_problem
    from skinav_graph.solvers.registry import run_solver
    from skinav_graph.solvers.quality import RATIO_WARNING
    run = simulate("slalom", seed=1, settings=from_mapping(SimulationSettings, {
        "imu_profile": "consumer_mems", "imu_saturation": False, "imu_time_offset_s": 0.02}))
    out = run_solver("graph_fixed_lag", prepare_problem(run))
    assert out.stats.details["chunks"] >= 2 and "robust_restart" not in out.stats.fallbacks
    mag = next(c for c in out.quality.checks if c.name == "mag residuals")
    assert mag.value < RATIO_WARNING, out.quality.line()
