"""Time whole ``solve`` processes of the demo run from outside, as a user runs them: wall and CPU seconds.

    python scripts/bench_solve.py                         # graph_batch and ekf_rts, --no-report, median of 5
    python scripts/bench_solve.py --runs 9 --report       # also the solve with its report
    python scripts/bench_solve.py --run D/run/run.yaml    # a run folder made before (demo --out D)
    python scripts/bench_solve.py --no-bytecode-cache     # compile the package's sources in every process

    python scripts/bench_solve.py --coupling              # loose vs tight (raw GNSS) solves, in this process

The demo run is made once (``python -m skinav_graph demo --out TMP --solver graph_batch``) unless ``--run``
names one. Each case runs once to warm the page and bytecode caches, then ``--runs`` times, each into a fresh
output folder: ``python -m skinav_graph solve RUN.yaml --out X --solver NAME --no-report --quiet``. Printed:
the median and the minimum of the wall time and of the CPU time of the child (user + system, from
``os.wait4``; it includes every thread the child starts), its peak memory, and the issue's target.

On a shared machine the wall time depends on the other processes (the load average is printed before and
after); the CPU time does not, and is the figure to compare between commits. A normal Python installation
caches compiled bytecode (pip writes it on install; Python writes ``__pycache__`` on first import): the
children here run with a bytecode cache in a temporary folder (``PYTHONPYCACHEPREFIX``), whatever
``PYTHONDONTWRITEBYTECODE`` says; ``--no-bytecode-cache`` shows the cost of compiling the package every time.

``--coupling`` times loosely and tightly coupled solves of the same demo-length run in this process: the demo's
scenario and seed simulated with raw GNSS (``raw_gnss: {}``), each solver (default graph_batch, graph_isam2,
ekf_rts) on the receiver's fixes and on the satellites' pseudoranges and range rates (``model.gnss.coupling:
tight``; the fixes then serve the alignment only), the CPU time of ``run_solver`` (``time.process_time``: every
thread of the process) and the wall time, median of ``--runs`` after one warm-up each, and the ratio against the
issue's target (tight at most 2× loose). The problems are prepared once each (tight: the raw model with its
single-point clock), their time printed apart.
"""
from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

TARGETS_S = {"graph_batch": 0.75, "ekf_rts": 1.0}
TIGHT_OVER_LOOSE = 2.0


def child_env(pycache: Path | None) -> dict:
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    if pycache is None:
        env["PYTHONDONTWRITEBYTECODE"] = "1"
    else:
        env["PYTHONPYCACHEPREFIX"] = str(pycache)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def timed(cmd: list[str], env: dict) -> tuple[float, float, float]:
    """(wall s, CPU s = user + system of the child, peak RSS MB) of one process."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    err = proc.stderr.read().decode(errors="replace")
    proc.stderr.close()
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode not in (0, 3):           # 3: a failed quality verdict, the outputs are still written
        raise SystemExit(f"{' '.join(cmd)} failed with status {proc.returncode}:\n{err}")
    return wall, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024.0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run", help="run.yaml of an existing run folder (default: make the demo run once)")
    p.add_argument("--solver", action="append", help="solvers to time, one process each (default: graph_batch, "
                                                     "ekf_rts)")
    p.add_argument("--runs", type=int, default=5, help="timed processes per case (default 5)")
    p.add_argument("--report", action="store_true", help="also time graph_batch with the report")
    p.add_argument("--no-bytecode-cache", action="store_true", help="compile the package in every process")
    p.add_argument("--coupling", action="store_true", help="loose vs tight solves of the demo-length run with raw "
                                                            "GNSS, in this process")
    args = p.parse_args(argv)
    if args.coupling:
        return coupling(args.solver or ["graph_batch", "graph_isam2", "ekf_rts"], args.runs)
    solvers = args.solver or ["graph_batch", "ekf_rts"]
    py = sys.executable
    with tempfile.TemporaryDirectory(prefix="bench_solve_") as tmp:
        tmp = Path(tmp)
        env = child_env(None if args.no_bytecode_cache else tmp / "pycache")
        run_yaml = Path(args.run).resolve() if args.run else None
        if run_yaml is None:
            t0 = time.perf_counter()
            subprocess.run([py, "-m", "skinav_graph", "demo", "--out", str(tmp / "demo"), "--solver", "graph_batch",
                            "--quiet"], cwd=ROOT, env=env, check=True, stdout=subprocess.DEVNULL)
            run_yaml = tmp / "demo" / "run" / "run.yaml"
            print(f"demo run made in {time.perf_counter() - t0:.1f} s: {run_yaml}")
        cases = [(s, ["--solver", s, "--no-report"]) for s in solvers]
        if args.report:
            cases.append(("graph_batch + report", ["--solver", "graph_batch"]))
        print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} cores; "
              f"bytecode cache {'off' if args.no_bytecode_cache else 'on'}; median of {args.runs} processes "
              "after one warm-up")
        print(f"{'case':24s} {'wall s':>8s} {'min':>6s} {'CPU s':>8s} {'min':>6s} {'peak MB':>8s} {'target s':>9s}")
        n = 0
        for label, extra in cases:
            walls, cpus, rss = [], [], []
            for i in range(args.runs + 1):
                out = tmp / f"out{n}"
                n += 1
                cmd = [py, "-m", "skinav_graph", "solve", str(run_yaml), "--out", str(out), "--quiet", *extra]
                w, c, m = timed(cmd, env)
                shutil.rmtree(out, ignore_errors=True)
                if i:                       # the first process warms the caches
                    walls.append(w)
                    cpus.append(c)
                    rss.append(m)
            target = TARGETS_S.get(label)
            print(f"{label:24s} {statistics.median(walls):8.3f} {min(walls):6.3f} {statistics.median(cpus):8.3f} "
                  f"{min(cpus):6.3f} {max(rss):8.0f} {'' if target is None else f'{target:9.2f}'}")
        print(f"load average after:  {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
        print("CPU s = user + system time of the child process (all its threads): the stable figure on a shared "
              "machine; wall s depends on the load.")
    return 0


def coupling(solvers: list[str], runs: int) -> int:
    """Loose vs tight solves of the demo's run with raw GNSS (module docstring)."""
    sys.path.insert(0, str(ROOT))
    from skinav_graph.cli import DEMO_SCENARIO, DEMO_SEED
    from skinav_graph.core.settings import from_mapping
    from skinav_graph.problem.problem import prepare_problem
    from skinav_graph.problem.settings import ModelSettings
    from skinav_graph.sim import SimulationSettings, simulate
    from skinav_graph.solvers.registry import run_solver

    run = simulate(DEMO_SCENARIO, seed=DEMO_SEED, settings=from_mapping(SimulationSettings, {"raw_gnss": {}}))
    print(f"{run.name}: {run.imu.t_s[-1] - run.imu.t_s[0]:.0f} s, {len(run.gnss)} fixes, {len(run.gnss_raw)} raw "
          f"measurements; load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} cores; "
          f"median of {runs} after one warm-up")
    problems = {}
    for c in ("loose", "tight"):
        t0 = time.process_time()
        problems[c] = prepare_problem(run, from_mapping(ModelSettings, {"gnss": {"coupling": c}}))
        print(f"prepare {c}: {time.process_time() - t0:.2f} s CPU"
              + (f" ({len(problems[c].raw)} raw epochs)" if problems[c].raw is not None else ""))
    print(f"{'solver':14s} {'loose CPU s':>11s} {'tight CPU s':>11s} {'ratio':>6s} {'loose wall':>10s} "
          f"{'tight wall':>10s} {'target':>7s}")
    for name in solvers:
        cpu, wall = {}, {}
        for c, problem in problems.items():
            cs, ws = [], []
            for i in range(runs + 1):
                w0, c0 = time.perf_counter(), time.process_time()
                run_solver(name, problem)
                if i:
                    cs.append(time.process_time() - c0)
                    ws.append(time.perf_counter() - w0)
            cpu[c], wall[c] = statistics.median(cs), statistics.median(ws)
        ratio = cpu["tight"] / cpu["loose"]
        print(f"{name:14s} {cpu['loose']:11.3f} {cpu['tight']:11.3f} {ratio:6.2f} {wall['loose']:10.3f} "
              f"{wall['tight']:10.3f} {'≤ %.1f' % TIGHT_OVER_LOOSE:>7s}" + ("" if ratio <= TIGHT_OVER_LOOSE else "  OVER"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
