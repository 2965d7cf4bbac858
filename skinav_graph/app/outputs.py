"""The files of a ``solve`` output folder (written whole or not at all).

=====================================  ======================================================================
file                                   content
=====================================  ======================================================================
``config_resolved.yaml``               the configuration as used (profiles expanded)
``<solution>.csv``                     one per named solution (``.parquet`` with output.solution_format) (``ekf_forward``, ``ekf_rts``, ``graph_batch``,
                                       ...): the trajectory at the IMU rate with roll/pitch/heading, 1-sigma
                                       columns and the bias estimates with their sigmas
``innovations_<solver>_<kind>.csv``    innovations (filters) or post-fit residuals (smoothers) of gnss_pos,
                                       gnss_vel, mag, zupt, pseudorange, range_rate, with predicted sigma, NIS
                                       and accepted flag (the raw GNSS kinds: a ``sat`` column, one row per
                                       satellite and epoch)
``metrics.json``                       errors against the reference per solution (when the run has one)
``summary.json``                       run facts, motion window, outages, timings and solver statistics (a
                                       tightly coupled solver: ``satellites``, ``clock``)
``course.json``                        turns and sectors of the first solver's final solution, each quantity
                                       with its 1-sigma (:mod:`skinav_graph.evaluate.turns`)
``gates.csv``                          the run's gates (native gates CSV), when it has gates
``report.html``, ``report.md``         the single-run report (when enabled)
``*.rrd``                              the Rerun recording (when ``output.rerun`` or ``--rerun`` is set)
=====================================  ======================================================================
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..data.solution import INNOVATION_AXES, INNOVATION_UNITS, Innovations, SolverOutput, innovation_definition
from ..io.outdir import staged_directory
from ..io.native import format_gates, trajectory_bytes
from ..io.tables import table_bytes
from ..io.jsonout import dumps_json
from ..io.columnar import trajectory_parquet_bytes
from .loader import READ_REPORTS_KEY
from ..core.errors import DataError
from ..core.errors import ConfigError
from ..solvers.quality import solver_failed



def format_innovations(inn: Innovations, solver: str = "") -> str:
    return innovations_bytes(inn, solver).decode("utf-8")


def innovations_bytes(inn: Innovations, solver: str = "") -> bytes:
    """The UTF-8 bytes of :func:`format_innovations`' text (written as they are)."""
    k = inn.residual.shape[1]
    axes = INNOVATION_AXES.get(inn.kind, ())[:k]
    if len(axes) < k:
        axes = tuple(str(i) for i in range(k))
    u = INNOVATION_UNITS.get(inn.kind, "").replace("/", "p")     # column names: m, mps, uT
    # raw GNSS kinds: one row per satellite and epoch, the satellite beside the time
    sat = ["sat"] if inn.label is not None else []
    cols = ["t_s"] + sat + [f"residual_{a}_{u}" for a in axes] + [f"sigma_{a}_{u}" for a in axes] + ["nis", "accepted"]
    data = np.column_stack([inn.t_s, inn.residual, inn.sigma, inn.nis, inn.accepted.astype(float)])
    what, _ = innovation_definition(solver)
    meaning = ("residual = measured - predicted before the update (innovation); sigma = sqrt(diag(S)), "
               "S = H P H' + R" if what == "innovation" else
               "residual = measured - predicted at the solution (post-fit residual); sigma = the measurement's "
               "1-sigma sqrt(diag(R))")
    return table_bytes(cols, data, [f"skinav_graph innovations v1: {inn.kind} ({solver or 'solver'})",
                                     f"{meaning}; nis = squared norm of residual/sigma; accepted 0 = rejected "
                                     "by the gate (filter) or the robust kernel (graph)"],
                        int_columns=("accepted",), formats=["%.6f"] + ["%.6g"] * (2 * k + 1) + ["%d"],
                        text_columns={"sat": inn.label} if sat else None)


def write_solve_outputs(out_dir: str | Path, run, outputs: dict[str, SolverOutput], metrics: dict,
                        config_text: str, cfg, progress=None, evaluations: dict | None = None,
                        metrics_note: str | None = None, screening=None, failures: dict | None = None
                        ) -> tuple[str, ...]:
    """Write every output of a solve into ``out_dir``; returns the file names written. ``evaluations`` (the
    pipeline's, one per solution) spare the report from evaluating again; ``metrics_note`` says in metrics.json
    why there are no metrics; ``failures`` ({solver: one-line reason}) are the solvers that stopped: summary.json
    and the report give them a failed verdict, the others' outputs are written as usual."""
    from concurrent.futures import ThreadPoolExecutor

    out_dir = Path(out_dir)
    with staged_directory(out_dir, command="solve") as stage, ThreadPoolExecutor(max_workers=1) as pool:
        # the turn analysis is whole-array numpy (the GIL released) and the CSV files are formatted by pyarrow
        # (released too): on a second core they overlap (0.13 s of a demo solve); the results are the same
        course_job = pool.submit(_course, run, outputs, cfg)
        (stage / "config_resolved.yaml").write_text(config_text, encoding="utf-8")
        for solver, out in outputs.items():
            for name, traj in out.solutions.items():
                _write_solution(stage, name, traj, (f"skinav_graph solution v1: {name} (solver {solver})",),
                                cfg.output.solution_format)
            for inn in out.innovations:
                (stage / f"innovations_{solver}_{inn.kind}.csv").write_bytes(innovations_bytes(inn, solver))
        if metrics:
            (stage / "metrics.json").write_text(dumps_json(metrics), encoding="utf-8")
        elif metrics_note:
            (stage / "metrics.json").write_text(dumps_json({"scored": False, "note": metrics_note}), encoding="utf-8")
        (stage / "summary.json").write_text(dumps_json(summary(run, outputs, metrics, metrics_note, screening,
                                                               failures)), encoding="utf-8")
        course = course_job.result()
        if course is not None:
            (stage / "course.json").write_text(dumps_json(course.to_dict()), encoding="utf-8")
        if run.gates is not None and len(run.gates):      # compare needs the gate lines beside the solutions
            (stage / "gates.csv").write_text(format_gates(run.gates), encoding="utf-8")
        if cfg.output.export is not None and outputs:
            # lazy import: +12 ms of import time, paid only when this runs
            from ..io import export
            first = list(outputs.values())[0]     # the first solver listed is the one exported
            export.write_exports(stage / "export", first.final, first.trajectory, run.frame,
                                 _epoch(run), cfg.output.export, run.gates,
                                 window_s=(run.motion_start_s, run.motion_end_s))
        if cfg.output.report:
            # lazy import: +336 ms of import time, paid only when this runs
            from ..report import single
            single.write_report(stage, run, outputs, metrics, evaluations=evaluations, course=course,
                                points_max_quality=cfg.evaluation.points_max_quality, failures=failures)
        if cfg.output.rerun and outputs:
            # lazy import: +232 ms of import time, paid only when this runs
            from ..viz import recording
            recording.write_recording(stage / cfg.output.rerun, run, outputs, metrics, evaluations=evaluations,
                                      evaluation=dict(estimate_boresight=cfg.evaluation.boresight,
                                                      estimate_time_offset=cfg.evaluation.time_offset,
                                                      max_time_offset_s=cfg.evaluation.max_time_offset_s,
                                                      interpolation=cfg.evaluation.interpolation))
        files = tuple(sorted(p.name for p in stage.iterdir()))
    return files


def _write_solution(stage: Path, name: str, traj, comments, fmt: str) -> None:
    """``<name>.csv`` (output precision) or ``<name>.parquet`` (exact float64, :mod:`.columnar`)."""
    if fmt == "parquet":
        (stage / f"{name}.parquet").write_bytes(trajectory_parquet_bytes(traj, comments))
    else:
        (stage / f"{name}.csv").write_bytes(trajectory_bytes(traj, comments, with_euler=True, exact=False))


def _course(run, outputs: dict[str, SolverOutput], cfg):
    """Turn and sector analysis of the first solver's final solution (None when it cannot be made)."""
    # lazy import: +22 ms of import time, paid only when this runs
    from ..evaluate.turns import analyse_run
    if not outputs:
        return None
    try:
        return analyse_run(run, next(iter(outputs.values())).trajectory, cfg.evaluation.turns)
    except DataError:
        return None


def _epoch(run) -> float:
    if run.epoch_gpst_unix_s is None:
        raise ConfigError("exports need the absolute GPS time of run time 0", key_path="epoch_gpst_unix_s")
    return run.epoch_gpst_unix_s


def _raw_gnss_summary(out: SolverOutput) -> dict:
    """A tightly coupled solver's satellites (per epoch, rejections per satellite) and receiver clock; nothing for
    a loosely coupled one (its summary stays as it was)."""
    extra = {}
    use = out.satellite_use()
    if use is not None:
        extra["satellites"] = use.summary()
    if out.clock is not None:
        extra["clock"] = out.clock.summary()
    return extra


def summary(run, outputs: dict[str, SolverOutput], metrics: dict, metrics_note: str | None = None,
            screening=None, failures: dict | None = None) -> dict:
    stopped = {name: {"solutions": [], "final": None, "failed": reason, "quality": solver_failed(reason).to_dict()}
               for name, reason in (failures or {}).items()}
    return {
        "run": {"name": run.name, "imu_samples": len(run.imu), "gnss_fixes_used": len(run.gnss),
                "gnss_fixes_withheld": 0 if run.gnss_withheld is None else len(run.gnss_withheld),
                "magnetometer": run.mag is not None, "duration_s": float(run.imu.t_s[-1] - run.imu.t_s[0]),
                "motion_window_s": [run.motion_start_s, run.motion_end_s],
                "outages_s": [[w.start_s, w.end_s] for w in run.outages],
                "origin": {"lat_deg": run.frame.lat0_deg, "lon_deg": run.frame.lon0_deg, "height_m": run.frame.h0_m},
                "epoch_gpst_unix_s": run.epoch_gpst_unix_s,
                "imu_timing": None if run.imu_timing is None else run.imu_timing.as_dict(),
                "gnss_screening": None if screening is None else screening.summary(),
                "imu_saturation": None if run.imu_saturation is None else run.imu_saturation.as_dict(),
                # what the readers kept, skipped, ignored and replaced (e.g. zero sigmas of a .pos)
                "inputs_read": run.metadata.get(READ_REPORTS_KEY, {}),
                # separate loggers: the IMU clock found from the motion (skinav_graph.problem.clock_alignment)
                "clock_alignment": run.metadata.get("clock_alignment")},
        "solvers": {name: {"solutions": list(out.solutions), "final": out.final, "timings_s": out.timings_s,
                           "quality": None if out.quality is None else out.quality.to_dict(),
                           "stats": out.stats.to_dict(), "measurements": out.measurement_counts(),
                           **_raw_gnss_summary(out)}
                    for name, out in outputs.items()} | stopped,
        "metrics_available": bool(metrics),
        **({"metrics_note": metrics_note} if not metrics and metrics_note else {}),
    }
