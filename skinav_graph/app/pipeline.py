"""One run, end to end: load -> prepare (motion, outages, magnetometer switch) -> solve with each solver ->
evaluate -> write outputs, report and recording.

This module orchestrates; the core it calls (data, solvers, evaluation) knows nothing of files, and the edge
modules it calls (io, report, viz) know nothing of solvers.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from .config import RunConfig, load_config, resolved_yaml
from ..data.samples import OutageWindow, Run, apply_outages
from ..core.errors import ConfigError, DataError, SkinavError
from ..problem.problem import Problem, find_static, prepare_problem
from ..core.settings import from_mapping
from ..data.solution import SolverOutput
from ..solvers.registry import SOLVERS, run_solver, settings_class, spec
from ..problem.alignment import static_intervals
from ..problem.clock_alignment import align_run
from ..sensors.imu_timing import imu_timing
from ..evaluate import evaluate_solutions as _evaluate
from ..evaluate import evaluate_points, point_reference

Progress = Callable[[str, float, float], None]


def solver_settings(cfg: RunConfig, name: str, file: str | None = None):
    """The validated settings object of solver ``name`` from the run.yaml section ``solve.<section>``."""
    section = spec(name).section
    return from_mapping(settings_class(name), getattr(cfg.solve, section), key_path=f"solve.{section}", file=file)


# ---- preparing a run ----------------------------------------------------------------------------------------
def detect_motion(run: Run, mask: np.ndarray) -> tuple[float, float]:
    """(start, end) of the motion part on the run clock.

    Configured or simulated values win; otherwise the static phases of ``mask`` (the one static detection of
    the run, :func:`skinav_graph.problem.problem.find_static`) mark the rest, and motion spans from the end of the
    first to the start of the last.
    """
    start, end = run.motion_start_s, run.motion_end_s
    if start is not None and end is not None:
        return start, end
    t = run.imu_b.t_s
    intervals = static_intervals(mask, t)
    s, e = float(t[0]), float(t[-1])
    if intervals and intervals[0][0] == 0:          # the recording starts at rest
        s = float(t[intervals[0][1] - 1])
        intervals = intervals[1:]
    if intervals and intervals[-1][1] == len(t):     # and ends at rest
        e = float(t[intervals[-1][0]])
    return (start if start is not None else s), (end if end is not None else e)


def outage_windows(cfg: RunConfig, run: Run, motion_start_s: float) -> tuple[OutageWindow, ...]:
    out = []
    for i, o in enumerate(cfg.scenario.outages):
        if o.relative_to == "motion_start":
            t0 = motion_start_s + o.start_s
        elif o.relative_to == "run_start":
            t0 = o.start_s
        else:
            if run.epoch_gpst_unix_s is None:
                raise ConfigError("absolute GPS times need epoch_gpst_unix_s", key_path=f"scenario.outages[{i}].relative_to")
            t0 = o.start_s - run.epoch_gpst_unix_s
        w = OutageWindow(t0, t0 + o.duration_s)
        if w.end_s <= run.gnss.t_s[0] or w.start_s >= run.gnss.t_s[-1]:
            raise ConfigError(f"window [{w.start_s:.2f}, {w.end_s:.2f}) s lies outside the GNSS data "
                              f"[{run.gnss.t_s[0]:.2f}, {run.gnss.t_s[-1]:.2f}] s", key_path=f"scenario.outages[{i}]")
        out.append(w)
    return tuple(out)


def prepare(run: Run, cfg: RunConfig) -> Problem:
    """The problem every solver gets: the clocks of separate loggers aligned (the loader did it for files,
    :mod:`skinav_graph.problem.clock_alignment`), one static detection (on all the GNSS fixes), the motion part, the outage
    windows (fixes withheld from the solvers, kept for evaluation), the magnetometer switch, the shared models
    and the alignment."""
    run = align_run(run, cfg.model.time_offset, screening=cfg.model.gnss.screening)   # separate loggers
    mask = find_static(run, cfg.model)
    start, end = detect_motion(run, mask)
    run = run.replace(motion_start_s=start, motion_end_s=end)
    if run.imu_timing is None:         # a run built in memory (the loader sets it for files)
        t = cfg.inputs.imu.timing
        run = run.replace(imu_timing=imu_timing(run.imu.t_s, run.imu_model.rate_hz, gap_factor=t.gap_factor,
                                                rate_tolerance=t.rate_tolerance))
    windows = outage_windows(cfg, run, start)
    if windows:
        kept, withheld = apply_outages(run.gnss, windows)
        run = run.replace(gnss=kept, gnss_withheld=withheld, outages=windows)
        k = cfg.scenario.outage_raw_satellites
        if k is not None and run.gnss_raw is not None:
            epoch = run.epoch_gpst_unix_s or 0.0
            spans = [(w.start_s + epoch, w.start_s + w.duration_s + epoch) for w in windows]
            run = run.replace(gnss_raw=run.gnss_raw.keep_highest_within(spans, k))
    if not cfg.scenario.use_magnetometer:
        run = run.replace(mag=None, mag_model=None, mag_calibration=None)
    return prepare_problem(run, cfg.model, static_mask=mask)


# ---- solving and evaluating ----------------------------------------------------------------------------------
def run_solvers(problem: Problem, names: tuple[str, ...], settings: dict, progress: Progress | None = None
                ) -> dict[str, SolverOutput]:
    return {name: run_solver(name, problem, settings[name], progress) for name in names}


def failure_line(err: BaseException) -> str:
    """One line for a solver that stopped: the error's kind and the first line of its message that says
    something (GTSAM's start with a blank one)."""
    lines = [x.strip() for x in str(err).splitlines() if x.strip()]
    return f"{type(err).__name__}: {lines[0] if lines else 'no message'}"[:300]


def run_solvers_isolated(problem: Problem, names: tuple[str, ...], settings: dict, progress: Progress | None = None
                         ) -> tuple[dict[str, SolverOutput], dict[str, str]]:
    """(outputs of the solvers that solved, {solver: one-line reason} of those that stopped): a solver that fails
    does not take the others with it. A configuration error is the user's to fix and stops the solve."""
    outputs, failures = {}, {}
    for name in names:
        try:
            outputs[name] = run_solver(name, problem, settings[name], progress)
        except ConfigError:
            raise
        except Exception as err:  # noqa: BLE001 - any solver failure becomes its failed verdict; the others go on
            failures[name] = failure_line(err)
    return outputs, failures


def evaluate_solutions(run: Run, outputs: dict[str, SolverOutput], cfg: RunConfig) -> dict:
    """One :class:`~skinav_graph.evaluate.scoring.Evaluation` per named solution ({} without a reference): computed
    once, their metrics go to metrics.json and their error series to the report."""
    solutions = {name: traj for out in outputs.values() for name, traj in out.solutions.items()}
    e = cfg.evaluation
    return _evaluate(run, solutions, estimate_boresight=e.boresight, estimate_time_offset=e.time_offset,
                     max_time_offset_s=e.max_time_offset_s, interpolation=e.interpolation)


def evaluate_outputs(run: Run, outputs: dict[str, SolverOutput], cfg: RunConfig,
                     evaluations: dict | None = None) -> dict:
    """metrics.json content: one entry per named solution, in the documented stable layout."""
    evs = evaluate_solutions(run, outputs, cfg) if evaluations is None else evaluations
    if evs or run.reference is not None:
        return {name: ev.metrics for name, ev in evs.items()}
    return point_metrics(run, outputs, cfg)


def point_metrics(run: Run, outputs: dict[str, SolverOutput], cfg: RunConfig) -> dict:
    """Without a reference trajectory: score positions on a position-only reference (``run.reference_points``,
    over the motion part), else on the GNSS fixes withheld by the outage windows whose quality is good enough to
    be a reference (RTK fixed by default) — the real-data protocol."""
    ref = point_reference(run, cfg.evaluation.points_max_quality)
    if ref is None:
        return {}                  # unscored_reason() says why
    out = {}
    for o in outputs.values():
        for name, traj in o.solutions.items():
            try:
                m = evaluate_points(traj, ref.t_s, ref.pos_n, lever_arm_b_m=run.lever_arm_b_m, windows=run.outages,
                                    interpolation=cfg.evaluation.interpolation).metrics
            except DataError:
                if ref.withheld:
                    raise
                return {}          # the reference positions do not overlap the solution: unscored_reason()
            out[name] = {"reference": ref.label, **m}
    return out


def unscored_reason(run: Run, cfg: RunConfig) -> str:
    """Why a run's solutions could not be scored (for metrics.json and the printout when metrics are empty)."""
    if run.reference is not None:
        return "the reference trajectory does not overlap the solutions"
    if run.reference_points is not None:
        return "the reference positions do not overlap the solutions' motion part"
    if run.gnss_withheld is None:
        return "no reference trajectory and no GNSS fix withheld by an outage window: nothing to score against"
    q = run.gnss_withheld.quality
    worst = cfg.evaluation.points_max_quality
    return (f"no reference trajectory, and none of the {len(q)} GNSS fixes withheld by the outage windows has "
            f"quality <= {worst} (evaluation.points_max_quality; withheld qualities: "
            f"{', '.join(str(int(v)) for v in sorted(set(q.tolist())))}): positions not scored")


@dataclass(frozen=True)
class SolveResult:
    run: Run
    outputs: dict[str, SolverOutput]
    metrics: dict
    out_dir: Path
    files: tuple[str, ...]
    evaluations: dict = dataclasses.field(default_factory=dict)
    metrics_note: str | None = None      # why there are no metrics (None when there are)
    problem: Problem | None = None       # what the solvers were given (screening, alignment, static phases)
    failures: dict = dataclasses.field(default_factory=dict)   # {solver: one-line reason} of those that stopped


def solve_config(config_path: str | Path, *, solvers: tuple[str, ...] | None = None, out_dir: str | Path | None = None,
                 rerun: str | None = None, report: bool | None = None, progress: Progress | None = None,
                 cfg_overrides: Callable[[RunConfig], RunConfig] | None = None) -> SolveResult:
    """The ``solve`` command as a library call."""
    # lazy import: +13 ms of import time, paid only when this runs
    from . import outputs as out_io
    # lazy import: +14 ms of import time, paid only when this runs
    from .loader import load_run
    config_path = Path(config_path)
    cfg = load_config(config_path)
    if cfg_overrides is not None:
        cfg = cfg_overrides(cfg)
    if solvers:
        cfg = dataclasses.replace(cfg, solve=dataclasses.replace(cfg.solve, solvers=tuple(solvers)))
    if rerun is not None:
        cfg = dataclasses.replace(cfg, output=dataclasses.replace(cfg.output, rerun=rerun))
    if report is not None:
        cfg = dataclasses.replace(cfg, output=dataclasses.replace(cfg.output, report=report))
    names = cfg.solve.solvers
    for n in names:
        spec(n)
    settings = {n: solver_settings(cfg, n, str(config_path)) for n in names}
    out = Path(out_dir) if out_dir is not None else (config_path.resolve().parent / cfg.output.dir)
    # lazy import: +14 ms of import time, paid only when this runs
    from .loader import input_paths
    # lazy import: +13 ms of import time, paid only when this runs
    from ..io.outdir import check_output_dir
    check_output_dir(out, inputs=input_paths(cfg, config_path), command="solve")    # before any work

    problem = prepare(load_run(cfg, config_path), cfg)
    run = problem.run
    outputs, failures = run_solvers_isolated(problem, names, settings, progress)
    evaluations = evaluate_solutions(run, outputs, cfg) if outputs else {}
    metrics = evaluate_outputs(run, outputs, cfg, evaluations) if outputs else {}
    note = None if metrics else unscored_reason(run, cfg) if outputs else "no solver produced a solution"
    files = out_io.write_solve_outputs(out, run, outputs, metrics, resolved_yaml(cfg), cfg, progress=progress,
                                       evaluations=evaluations, metrics_note=note,
                                       screening=problem.gnss.screening, failures=failures)
    return SolveResult(run, outputs, metrics, out, files, evaluations, note, problem=problem, failures=failures)


__all__ = ["SOLVERS", "solve_config", "prepare", "run_solvers", "run_solvers_isolated", "failure_line", "evaluate_solutions", "evaluate_outputs",
           "detect_motion", "outage_windows", "SkinavError"]
