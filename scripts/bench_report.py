"""Time the single-run report for a simulated ~4-minute run (downhill: 150 s static, 77 s of motion, 10 s stop)
with a 10 s GNSS outage and three solutions.

    python scripts/bench_report.py [--scenario downhill] [--seed 1] [--synthetic] [--tight] [--out DIR]

With the solvers installed (skinav_graph.solvers.ekf, skinav_graph.solvers.graph) the solutions are ekf_forward, ekf_rts and
graph_batch; with ``--synthetic`` (or without the solvers) they are the reference plus a known perturbation
whose size follows the covariance they carry (tests/report_cases.py). Prints the evaluation time, the time of
every figure, of the turn analysis and the time to write the report files (with the turn analysis given, as
the pipeline does); wall and CPU seconds. ``--tight``: the run with raw GNSS and a 15 s masked section keeping 3
satellites, solved tightly coupled where the solver is (model.gnss.coupling auto), with the raw GNSS figures timed
too (satellites, sky, residuals per satellite, receiver clock).
"""
from __future__ import annotations

import argparse
import importlib.util
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="downhill")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--synthetic", action="store_true", help="perturbed-reference solutions instead of the solvers")
    p.add_argument("--tight", action="store_true", help="raw GNSS and a masked section, tightly coupled")
    p.add_argument("--out", help="keep the report here (default: a temporary folder)")
    args = p.parse_args(argv)

    from skinav_graph.data.samples import OutageWindow, apply_outages
    from skinav_graph.evaluate import evaluate_solutions
    from skinav_graph.report import figures as F
    from skinav_graph.report import single
    from skinav_graph.sim import simulate

    settings = None
    if args.tight:
        from skinav_graph.core.settings import from_mapping
        from skinav_graph.sim import SimulationSettings
        settings = from_mapping(SimulationSettings, {"raw_gnss": {}, "sky": {"masked_sections": [
            {"start_s": 30.0, "duration_s": 15.0, "keep_satellites": 3, "relative_to": "motion_start"}]}})
    run = simulate(args.scenario, seed=args.seed, settings=settings)
    w = OutageWindow(run.motion_start_s + 12.0, run.motion_start_s + 22.0)
    kept, withheld = apply_outages(run.gnss, (w,))
    run = run.replace(gnss=kept, gnss_withheld=withheld, outages=(w,))
    dur = run.imu.t_s[-1] - run.imu.t_s[0]
    have_solvers = all(importlib.util.find_spec(m) is not None for m in ("skinav_graph.solvers.ekf", "skinav_graph.solvers.graph"))
    if args.synthetic or not have_solvers:
        from report_cases import make_outputs
        outputs = make_outputs(run)
        kind = "synthetic (reference + known perturbation)"
    else:
        from skinav_graph.app.pipeline import prepare, run_solvers, solver_settings
        from skinav_graph.app.config import config_from_dict
        from skinav_graph.app.loader import run_config_mapping
        cfg = config_from_dict(run_config_mapping(run))
        names = ("ekf_rts", "graph_batch")
        t0 = time.perf_counter()
        problem = prepare(run, cfg)      # the solvers take the prepared problem (shared models, alignment)
        run = problem.run
        outputs = run_solvers(problem, names, {n: solver_settings(cfg, n) for n in names})
        kind = f"solvers {', '.join(names)} ({time.perf_counter() - t0:.1f} s to solve)"
    sols = F.all_solutions(outputs)
    print(f"run {args.scenario} seed {args.seed}: {dur:.0f} s, {len(run.imu)} IMU samples, outage {w.start_s:.1f}–"
          f"{w.end_s:.1f} s; solutions {', '.join(sols)}: {kind}")

    t0, c0 = time.perf_counter(), time.process_time()
    evs = evaluate_solutions(run, sols, estimate_boresight=False)
    metrics = {n: e.metrics for n, e in evs.items()}
    t1, c1 = time.perf_counter(), time.process_time()
    print(f"evaluation of {len(evs)} solutions: {t1 - t0:.2f} s wall, {c1 - c0:.2f} s CPU")

    # every figure, timed on its own (build + PNG), then the whole report as the pipeline writes it
    import io
    splits = single.compute_splits(run, outputs)
    figs = {"course_map": lambda: F.course_map(run, outputs), "errors": lambda: F.error_curves(run, evs),
            "outage_errors": lambda: F.outage_errors(run, evs),
            "innovations_gnss_pos": lambda: F.innovations_figure(run, outputs, "gnss_pos"),
            "attitude": lambda: F.attitude_figure(run, outputs), "static_gyro": lambda: F.static_gyro_figure(run, outputs),
            "biases": lambda: F.bias_figure(run, outputs), "speed": lambda: F.speed_figure(run, outputs, splits=splits)}
    if any(o.satellite_use() is not None for o in outputs.values()):
        tight = next(n for n, o in outputs.items() if o.satellite_use() is not None)
        figs.update({"satellites": lambda: F.satellites_figure(run, outputs), "sky": lambda: F.sky_figure(run, outputs),
                     f"satellite_residuals_{tight}": lambda: F.satellite_residuals_figure(run, outputs, tight),
                     "receiver_clock": lambda: F.clock_figure(run, outputs)})
    from skinav_graph.evaluate import analyse_run
    a, b = time.perf_counter(), time.process_time()
    course = analyse_run(run, next(iter(outputs.values())).trajectory)
    print(f"  {'turn analysis':22s} {time.perf_counter() - a:5.2f} s wall {time.process_time() - b:5.2f} s CPU "
          f"({len(course.turns)} turns, {course.settings.sigma_draws} draws)")
    for name, make in figs.items():
        a, b = time.perf_counter(), time.process_time()
        make().savefig(io.BytesIO(), format="png", dpi=90)
        print(f"  {name:22s} {time.perf_counter() - a:5.2f} s wall {time.process_time() - b:5.2f} s CPU")

    folder = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench_report_"))
    folder.mkdir(parents=True, exist_ok=True)
    t2, c2 = time.perf_counter(), time.process_time()
    single.write_report(folder, run, outputs, metrics, evaluations=evs, course=course)
    t3, c3 = time.perf_counter(), time.process_time()
    n_fig = len(list((folder / single.FIGURE_DIR).iterdir()))
    size = (folder / "report.html").stat().st_size / 1e6
    print(f"write_report ({n_fig} figures, report.html {size:.1f} MB): {t3 - t2:.2f} s wall, {c3 - c2:.2f} s CPU "
          f"-> {folder}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
