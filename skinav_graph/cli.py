"""Command line: ``python -m skinav_graph <command> ...``. Thin: parses arguments and calls the library.

Every error skinav_graph raises on purpose is printed as one line on stderr with exit status 2; heavy imports
(gtsam, rerun, matplotlib) happen inside the commands that need them.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from . import __version__
from .core.errors import SkinavError
from .viz.view import view

DEMO_SCENARIO, DEMO_SEED = "giant_slalom", 1
DEMO_SOLVERS = ("graph_batch", "ekf_rts")


class _Bars:
    """Progress bars on stderr, one per stage, fed by ``progress(stage, done, total)`` calls."""

    def __init__(self, enabled: bool):
        self.enabled = enabled and sys.stderr.isatty()
        self.bars = {}

    def __call__(self, stage: str, done: float, total: float) -> None:
        if not self.enabled:
            return
        from tqdm import tqdm
        bar = self.bars.get(stage)
        if bar is None:
            bar = self.bars[stage] = tqdm(total=float(total), desc=stage, unit="", leave=False,
                                          bar_format="{desc:>22}: {percentage:3.0f}%|{bar}| {elapsed}<{remaining}")
        bar.n = float(done)
        bar.refresh()
        if done >= total:
            bar.close()

    def close(self) -> None:
        for b in self.bars.values():
            b.close()


def _log(quiet: bool, msg: str) -> None:
    if not quiet:
        print(msg, file=sys.stderr)


def cmd_simulate(args) -> int:
    # lazy import: +224 ms of import time, paid only when this runs
    from .app.loader import write_run_folder
    # lazy import: +12 ms of import time, paid only when this runs
    from .io.outdir import check_output_dir
    # lazy import: +1.3 s of import time, paid only when this runs
    from .sim import simulate
    check_output_dir(args.out, inputs=[args.settings] if args.settings else [], command="simulate")
    settings = _simulation_settings(args)
    t0 = time.perf_counter()
    run = simulate(args.scenario, seed=args.seed, settings=settings)
    path = write_run_folder(Path(args.out), run,
                            header=f"# skinav_graph {__version__}: simulated {args.scenario}, seed {args.seed}\n")
    injected = [k for k in run.metadata.get("faults", {}) if k != "mag_field"]
    _log(args.quiet, f"simulated {args.scenario} (seed {args.seed}): {len(run.imu)} IMU samples, {len(run.gnss)} GNSS "
                     f"fixes, {0 if run.mag is None else len(run.mag)} magnetometer samples"
                     f"{'; faults: ' + ', '.join(injected) if injected else ''} in "
                     f"{time.perf_counter() - t0:.1f} s -> {path}")
    print(path)
    return 0


def _simulation_settings(args):
    # lazy import: +260 ms of import time, paid only when this runs
    from .app.config import yaml_mapping
    # lazy import: +12 ms of import time, paid only when this runs
    from .core.settings import from_mapping
    # lazy import: +2.5 s of import time, paid only when this runs
    from .sim import SimulationSettings
    data = {}
    if args.settings:
        data = yaml_mapping(Path(args.settings), "the simulation settings")
    if args.noise_free:
        data = {**data, "sensor_errors": False}
    return from_mapping(SimulationSettings, data, file=args.settings)


def _solve(config, args, *, solvers, out_dir, report=None) -> int:
    """Solve with progress bars, print the metrics table and the output folder (solve and demo)."""
    # lazy import: +273 ms of import time, paid only when this runs
    from .app.pipeline import solve_config
    bars = _Bars(not args.quiet)
    t0 = time.perf_counter()
    try:
        res = solve_config(config, solvers=solvers, out_dir=out_dir, rerun=args.rerun, report=report, progress=bars)
    finally:
        bars.close()
    for line in _timing_lines(res.run):
        _log(args.quiet, f"warning: {line}")
    _log(args.quiet, f"solved {res.run.name} with {', '.join(res.outputs)} in {time.perf_counter() - t0:.1f} s "
                     f"-> {res.out_dir}")
    for line in _screening_lines(res.problem):
        _log(args.quiet, f"warning: {line}")
    clock = res.run.metadata.get("clock_alignment")
    if clock:
        # lazy import: the clock alignment's record, only for runs it aligned
        from .problem.clock_alignment import ClockAlignment
        a = ClockAlignment.from_dict(clock)
        _log(args.quiet, f"clocks aligned by the motion: {a.describe()}" + ("; the offsets below are what remained"
                                                                             if a.applied else ""))
    for name, out in res.outputs.items():
        line = out.stats.calibration.describe()
        if line:
            _log(args.quiet, f"{name}: {line}")
        use = out.satellite_use()       # tightly coupled: satellites, rejections and the receiver clock, one line
        if use is not None or out.clock is not None:
            _log(args.quiet, f"{name}: " + "; ".join(([f"raw GNSS {use.describe()}"] if use is not None else [])
                                                     + ([out.clock.describe(biases=False)] if out.clock is not None
                                                        else [])))
    if res.metrics and not args.quiet:
        print(_metrics_table(res.metrics), file=sys.stderr)
    elif res.metrics_note:
        _log(args.quiet, f"not scored: {res.metrics_note}")
    failed = _print_quality(res.outputs, args.quiet, res.failures)
    print(res.out_dir)
    return EXIT_QUALITY_FAILED if failed else 0


EXIT_QUALITY_FAILED = 3


def _print_quality(outputs, quiet: bool, failures: dict | None = None) -> bool:
    """One line per solver with its verdict; a failed one (or one that stopped without a solution, ``failures``)
    is printed even with --quiet, framed so that it cannot be missed. Returns whether any failed."""
    bar = "!" * 78
    for name, reason in (failures or {}).items():
        print(f"{bar}\nSOLVER FAILED: {name} produced no solution: {reason}\nThe other solvers' outputs are written "
              f"(exit status {EXIT_QUALITY_FAILED}).\n{bar}", file=sys.stderr)
    failed = bool(failures)
    for name, out in outputs.items():
        q = out.quality
        if q is None:
            continue
        if q.failed:
            failed = True
            print(f"{bar}\nQUALITY CHECK FAILED for {name}: {q.line()}\nThe outputs are written for inspection, "
                  f"but this solution is not to be trusted (exit status {EXIT_QUALITY_FAILED}).\n{bar}",
                  file=sys.stderr)
        else:
            _log(quiet, f"quality {name}: {q.line()}")
    return failed


def _screening_lines(problem) -> list[str]:
    if problem is None:
        return []
    sc = problem.gnss.screening
    n = int((~sc.position_ok).sum())
    out = [f"{n} GNSS position(s) screened out before solving (gross errors or bursts), e.g. "
           f"{next(r for r in sc.reason if r)}"] if n else []
    if (~sc.velocity_ok).any():
        out.append(f"{int((~sc.velocity_ok).sum())} GNSS velocities screened out before solving")
    return out


def _timing_lines(run) -> list[str]:
    """IMU timing faults and saturation, each with what the solvers did about it."""
    return (([] if run.imu_timing is None else run.imu_timing.describe())
            + ([] if run.imu_saturation is None else run.imu_saturation.describe()))


def cmd_solve(args) -> int:
    return _solve(args.config, args, solvers=tuple(args.solver) if args.solver else None, out_dir=args.out,
                  report=False if args.no_report else None)


_UNITS = {"e": "m", "n": "m", "h": "m", "horizontal": "m", "3d": "m", "ve": "m/s", "vn": "m/s", "vd": "m/s",
          "roll": "deg", "pitch": "deg", "heading": "deg"}


def _consistency_line(m: dict, keys: list[str]) -> str:
    """RMS(error/σ) under the table's columns (1 when the σ are honest) and the mean NEES against its 95 % bounds;
    '' for a solution without covariance."""
    z = m.get("norm_rms") or {}
    nees = m.get("nees") or {}
    finite = lambda v: isinstance(v, (int, float)) and v == v
    if not any(finite(z.get(k)) for k in keys) and not finite(nees.get("mean")):
        return ""
    cols = " ".join(f"{z[k]:10.2f}" if finite(z.get(k)) else " " * 10 for k in keys)
    out = f"  {'  RMS(e/σ)':26s}{cols}"
    if finite(nees.get("mean")):
        lo, hi = nees["bounds_95"]
        verdict = ("within" if lo <= nees["mean"] <= hi else "above: σ too small" if nees["mean"] > hi
                   else "below: σ too large")
        out += f"   NEES {nees['mean']:.2f}, dof {nees['dof']}, 95 % {lo:.1f}–{hi:.1f}: {verdict}"
    return out


def _metrics_table(metrics: dict) -> str:
    keys = [k for k in _UNITS if k in next(iter(metrics.values()))["rms"]]
    first = next(iter(metrics.values()))
    title = "RMS over the motion part" if "ve" in keys else f"RMS against {first.get('reference', 'the reference')}"
    lines = [f"{title:28s}" + " ".join(f"{k:>10s}" for k in keys),
             " " * 28 + " ".join(f"{_UNITS[k]:>10s}" for k in keys)]
    for name, m in metrics.items():
        lines.append(f"  {name:26s}" + " ".join(f"{m['rms'][k]:10.3f}" for k in keys))
        if "outage_max" in m:
            lines.append(f"  {'  max inside outages':26s}" + " ".join(f"{m['outage_max'][k]:10.3f}" for k in keys))
        if "imu_gap_max" in m:
            lines.append(f"  {'  max inside IMU gaps':26s}" + " ".join(f"{m['imu_gap_max'][k]:10.3f}" for k in keys))
        line = _consistency_line(m, keys)
        if line:
            lines.append(line)
    return "\n".join(lines)


def cmd_demo(args) -> int:
    """Simulate the embedded demo (a giant-slalom run) and solve it: the README's first command."""
    # lazy import: +224 ms of import time, paid only when this runs
    from .app.loader import write_run_folder
    # lazy import: +12 ms of import time, paid only when this runs
    from .io.outdir import check_output_dir, make_output_root
    # lazy import: +1.3 s of import time, paid only when this runs
    from .sim import SimulationSettings, simulate
    out = check_output_dir(args.out, command="demo")
    for sub in ("run", "solution"):
        check_output_dir(out / sub, command="demo")
    t0 = time.perf_counter()
    run = simulate(DEMO_SCENARIO, seed=DEMO_SEED, settings=SimulationSettings())
    make_output_root(out, "demo")
    cfg_path = write_run_folder(out / "run", run, command="demo", header=f"# skinav_graph {__version__}: embedded demo, "
                                                         f"simulated {DEMO_SCENARIO}, seed {DEMO_SEED}\n")
    _log(args.quiet, f"demo run simulated in {time.perf_counter() - t0:.1f} s -> {cfg_path}")
    return _solve(cfg_path, args, solvers=tuple(args.solver) if args.solver else DEMO_SOLVERS,
                  out_dir=out / "solution")


def cmd_campaign(args) -> int:
    # lazy import: +308 ms of import time, paid only when this runs
    from .app.campaign import run_campaign
    # lazy import: +182 ms of import time, paid only when this runs
    from .report.tables import tables_markdown
    bars = _Bars(not args.quiet)
    try:
        res = run_campaign(args.config, out_dir=args.out, scheduler=args.scheduler, progress=bars)
    finally:
        bars.close()
    _log(args.quiet, f"campaign {res.config.name}: {len(res.records)} solves in {res.wall_s:.1f} s -> {res.out_dir}")
    if not args.quiet:
        print(tables_markdown(res.tables), file=sys.stderr)
    print(res.out_dir)
    return 0


def cmd_day(args) -> int:
    # lazy import: +301 ms of import time, paid only when this runs
    from .app.day.run import run_day
    bars = _Bars(not args.quiet)
    try:
        res = run_day(args.config, out_dir=args.out, scheduler=args.scheduler, workers=args.workers, progress=bars)
    finally:
        bars.close()
    counts = {}
    for s in res.segments:
        counts[s.kind] = counts.get(s.kind, 0) + 1
    _log(args.quiet, f"day {res.config.name}: {len(res.records)} runs ({', '.join(f'{n} {k}' for k, n in counts.items())} "
                     f"segments) in {res.wall_s:.1f} s -> {res.out_dir}")
    if not args.quiet:
        for r in res.records:
            print(f"  run {r['run']:>2}  {r['start_utc'] or r['start_s']}  {r['duration_s']:>7} s  drop "
                  f"{r['vertical_drop_m']:>6} m  top {r['top_speed_kmh']:>5} km/h  gates {r['gate_time_s'] or '-'}",
                  file=sys.stderr)
    print(res.out_dir)
    return 0


def cmd_compare(args) -> int:
    """Compare solved runs of one course (the first folder is the baseline)."""
    # lazy import: +219 ms of import time, paid only when this runs
    from .app.compare import compare_folders
    t0 = time.perf_counter()
    res = compare_folders(args.folders, Path(args.out))
    for c in res.comparisons:
        _log(args.quiet, f"{c.name} − {c.base}: {c.run_time_delta_s:+.3f} ± {c.run_time_sigma_s:.3f} s"
                         + (" (significant)" if c.run_time_significant else " (within the uncertainty)"))
    _log(args.quiet, f"compared {len(res.runs)} runs in {time.perf_counter() - t0:.1f} s -> {res.out_dir}")
    print(res.out_dir)
    return 0


def cmd_simulate_day(args) -> int:
    # lazy import: +260 ms of import time, paid only when this runs
    from .app.config import yaml_mapping
    # lazy import: +1.1 s of import time, paid only when this runs
    from .app.day.recording import write_simulated_day
    # lazy import: +12 ms of import time, paid only when this runs
    from .io.outdir import check_output_dir
    # lazy import: +12 ms of import time, paid only when this runs
    from .core.settings import from_mapping
    # lazy import: +1.1 s of import time, paid only when this runs
    from .sim.day import DaySimulationSettings, simulate_day
    check_output_dir(args.out, inputs=[args.settings] if args.settings else [], command="simulate-day")
    data = yaml_mapping(Path(args.settings), "the day simulation settings") if args.settings else {}
    if args.runs is not None:
        data["runs"] = args.runs
    if args.hours is not None:
        data["duration_h"] = args.hours
    if args.no_reference:
        data["with_reference"] = False
    settings = from_mapping(DaySimulationSettings, data, file=args.settings)
    bars = _Bars(not args.quiet)
    t0 = time.perf_counter()
    try:
        day = simulate_day(settings, seed=args.seed)
        path = write_simulated_day(Path(args.out), day, progress=bars,
                                   header=f"# skinav_graph {__version__}: simulated day, seed {args.seed}\n")
    finally:
        bars.close()
    _log(args.quiet, f"simulated a day of {day.duration_s / 3600:.2f} h with {len(day.runs)} runs in "
                     f"{time.perf_counter() - t0:.1f} s -> {path}")
    print(path)
    return 0


def cmd_view(args) -> int:
    return view(Path(args.target))


def cmd_info(args) -> int:
    """Load a run.yaml and its files, check them and print what is there."""
    # lazy import: +260 ms of import time, paid only when this runs
    from .app.config import load_config
    # lazy import: +224 ms of import time, paid only when this runs
    from .app.loader import load_run
    # lazy import: +183 ms of import time, paid only when this runs
    from .models.imu import run_saturation
    cfg = load_config(args.config)
    run = load_run(cfg, args.config)
    run = run.replace(imu_saturation=run_saturation(run, cfg.model.imu.saturation))
    dur = run.imu.t_s[-1] - run.imu.t_s[0]
    print(f"run {run.name}: {dur:.1f} s, IMU {len(run.imu)} samples ({len(run.imu) / dur:.1f} Hz), "
          f"GNSS {len(run.gnss)} fixes, magnetometer {'none' if run.mag is None else len(run.mag)}, "
          f"reference {'yes' if run.reference is not None else 'no'}, gates {0 if run.gates is None else len(run.gates)}")
    print(f"origin {run.frame.lat0_deg:.7f}, {run.frame.lon0_deg:.7f}, {run.frame.h0_m:.2f} m; "
          f"solvers {', '.join(cfg.solve.solvers)}")
    for line in _timing_lines(run):
        print(line)
    if cfg.inputs.gnss.format in ("ubx_raw", "rinex"):
        print(f"GNSS fixes: the single-point solution of the raw measurements (format {cfg.inputs.gnss.format})")
    if run.gnss_raw is not None:
        # lazy import: +10 ms of import time (pyrtklib5 is loaded already), paid only for raw GNSS
        from .app.loader import load_raw_gnss
        # lazy import: +1 ms of import time, paid only for raw GNSS
        from .io.raw_gnss import describe
        for line in describe(load_raw_gnss(cfg, args.config)):
            print(line)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m skinav_graph",
                                description="Ski-racing GPS/MEMS-IMU/magnetometer trajectory smoothing: factor graphs "
                                            "(GTSAM) beside a classic EKF + RTS smoother.")
    p.add_argument("--version", action="version", version=f"skinav_graph {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    s = sub.add_parser("simulate", help="simulate a ski run and write a native run folder")
    s.add_argument("--scenario", required=True, help="giant_slalom, downhill, slalom or car")
    s.add_argument("--seed", type=int, default=1, help="random seed (the same seed gives the same files)")
    s.add_argument("--out", required=True, help="run folder to write (its run.yaml is what solve takes)")
    s.add_argument("--settings", help="YAML file of simulation settings (origin, date, profiles, ...)")
    s.add_argument("--noise-free", action="store_true", help="error-free sensors (for checks)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_simulate)

    s = sub.add_parser("solve", help="solve a run with one or more solvers and write the outputs")
    s.add_argument("config", help="the run's run.yaml")
    s.add_argument("--solver", action="append", metavar="NAME",
                   help="graph_batch, graph_isam2, graph_fixed_lag or ekf_rts; repeat for several (default: run.yaml)")
    s.add_argument("--out", help="output folder (default: output.dir of run.yaml)")
    s.add_argument("--rerun", metavar="FILE.rrd", help="also write a Rerun recording, inside the output folder")
    s.add_argument("--no-report", action="store_true", help="skip the HTML/Markdown report")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_solve)

    s = sub.add_parser("demo", help="simulate the embedded giant-slalom demo and solve it")
    s.add_argument("--out", default="demo_out", help="folder for the demo run and its solution (default demo_out)")
    s.add_argument("--solver", action="append", metavar="NAME", help="solvers (default: graph_batch and ekf_rts)")
    s.add_argument("--rerun", metavar="FILE.rrd", default=None, help="also write a Rerun recording")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_demo)

    s = sub.add_parser("campaign", help="solve a grid of runs x outages x magnetometer on/off x solvers; "
                                        "write the paper's tables and the campaign report")
    s.add_argument("config", help="campaign.yaml")
    s.add_argument("--out", help="output folder (default: output.dir of the campaign file)")
    s.add_argument("--scheduler", metavar="ADDRESS", help="run on a Dask distributed cluster (tcp://host:port)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_campaign)

    s = sub.add_parser("day", help="split a day-long recording into runs, solve them all in parallel, index them")
    s.add_argument("config", help="day.yaml")
    s.add_argument("--out", help="output folder (default: output.dir of the day file)")
    s.add_argument("--workers", type=int, help="parallel local worker processes (default: workers of the day file)")
    s.add_argument("--scheduler", metavar="ADDRESS", help="solve on a Dask distributed cluster (tcp://host:port)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_day)

    s = sub.add_parser("simulate-day", help="simulate a training day (runs, lift rides, standing) as one recording")
    s.add_argument("--out", required=True, help="recording folder to write (its day.yaml is what day takes)")
    s.add_argument("--runs", type=int, help="number of runs (default 4)")
    s.add_argument("--hours", type=float, help="length of the day; standing pauses fill it")
    s.add_argument("--seed", type=int, default=1)
    s.add_argument("--settings", help="YAML file of day simulation settings")
    s.add_argument("--no-reference", action="store_true", help="do not write the true trajectory")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_simulate_day)

    s = sub.add_parser("compare", help="compare solved runs of one course: time and speed differences along the "
                                       "course, per sector and per turn, racing lines; report and CSV/JSON tables")
    s.add_argument("folders", nargs="+", metavar="OUT_DIR", help="solve output folders; the first is the baseline")
    s.add_argument("--out", required=True, help="folder for the comparison (written whole or not at all)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_compare)

    s = sub.add_parser("view", help="open a Rerun recording (FILE.rrd or a solve output folder) in the viewer")
    s.add_argument("target", metavar="FILE.rrd|RUN_OUTPUT_DIR")
    s.set_defaults(func=cmd_view)

    s = sub.add_parser("info", help="check a run.yaml and its data files and print a summary")
    s.add_argument("config")
    s.set_defaults(func=cmd_info)
    return p


def _one_blas_thread() -> None:
    """One OpenBLAS thread for a command, unless the user chose (OPENBLAS_NUM_THREADS, OMP_NUM_THREADS): the
    solvers' matrices are 3 to 33 wide, far below where BLAS threads pay, and starting OpenBLAS with a thread
    per core costs ~0.07 s CPU at numpy's import. Worker processes (campaigns, days) inherit it. Only before numpy
    is loaded: a library caller that imported it has chosen already."""
    import os
    if "numpy" not in sys.modules and not any(v in os.environ for v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")):
        os.environ["OPENBLAS_NUM_THREADS"] = "1"


def main(argv: list[str] | None = None) -> int:
    _one_blas_thread()
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return 2
    try:
        return args.func(args)
    except SkinavError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted; nothing was written", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
