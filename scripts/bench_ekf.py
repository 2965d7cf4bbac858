"""Benchmark of the EKF + RTS smoother on a simulated ~4-minute giant-slalom run.

Prints wall time and CPU time per stage, the real-time factor and the peak memory (tracemalloc, Python
allocations incl. numpy buffers) of ``skinav_graph.solvers.ekf.solve``. Usage:

    /work/main/.venv/bin/python scripts/bench_ekf.py [--seed 1] [--repeat 3] [--no-mag]
"""
from __future__ import annotations

import argparse
import resource
import sys
import time
import tracemalloc
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from skinav_graph.solvers.ekf import EkfSettings, solve  # noqa: E402
from skinav_graph.problem.problem import prepare_problem  # noqa: E402
from skinav_graph.sim import SimulationSettings, simulate  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-mag", action="store_true")
    ap.add_argument("--static-s", type=float, default=170.0, help="static phase; 170 s gives ~4 min in total")
    a = ap.parse_args()
    run = simulate("giant_slalom", seed=a.seed, settings=SimulationSettings(static_duration_s=a.static_s))
    if a.no_mag:
        run = run.replace(mag=None, mag_model=None, mag_calibration=None)
    duration = float(run.imu.t_s[-1] - run.imu.t_s[0])
    settings = EkfSettings()
    problem = prepare_problem(run)
    print(f"run: {run.name}, {duration:.1f} s, {len(run.imu)} IMU samples, {len(run.gnss)} GNSS fixes, "
          f"{0 if run.mag is None else len(run.mag)} magnetometer samples")
    solve(problem, settings)                              # warm-up (imports, caches)
    best = None
    for _ in range(a.repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        out = solve(problem, settings)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        if best is None or wall < best[0]:
            best = (wall, cpu, out.timings_s)
    wall, cpu, stages = best
    print("stages (s): " + ", ".join(f"{k} {v:.3f}" for k, v in stages.items()))
    print(f"forward + smoother + output: wall {wall:.2f} s (best of {a.repeat}), cpu {cpu:.2f} s, "
          f"real-time factor {duration / wall:.0f}x")
    tracemalloc.start()
    solve(problem, settings)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak traced memory of one solve: {peak / 2**20:.0f} MiB; peak resident set of the process "
          f"(simulation included): {rss:.0f} MiB")


if __name__ == "__main__":
    main()
