"""Wall time and peak memory of simulating ~4-minute runs (both scenarios, default settings, sensor errors on).

    /work/main/.venv/bin/python scripts/bench_simulate.py [--repeat N] [--raw-hz F]

``--raw-hz F`` adds the sky and raw GNSS at F Hz (settings ``sky: {}``, ``raw_gnss: {rate_hz: F}``).

Each scenario runs in a fresh child process so that its peak resident memory (ru_maxrss) is its own.
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import resource
import time


def _one(scenario: str, repeat: int, raw_hz, queue) -> None:
    t0 = time.perf_counter()
    import skinav_graph.sim as sim                       # import cost reported separately
    t_import = time.perf_counter() - t0
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    times = []
    for i in range(repeat):
        t0 = time.perf_counter()
        settings = sim.SimulationSettings() if raw_hz is None else sim.SimulationSettings(
            sky=sim.SkySettings(), raw_gnss=sim.RawGnssSettings(rate_hz=raw_hz))
        run = sim.simulate(scenario, seed=i + 1, settings=settings)
        times.append(time.perf_counter() - t0)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    queue.put(dict(scenario=scenario, duration_s=float(run.imu.t_s[-1]), imu_samples=len(run.imu),
                   import_s=t_import, times=times, peak_mb=peak / 1024.0, after_import_mb=base / 1024.0))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--raw-hz", type=float, default=None, help="also simulate the sky and raw GNSS at this rate")
    args = ap.parse_args()
    ctx = mp.get_context("spawn")
    print(f"{'scenario':<14}{'run length':>11}{'IMU samples':>13}{'best':>8}{'median':>8}{'peak RSS':>10}{'after import':>14}")
    for scenario in ("giant_slalom", "downhill"):
        q = ctx.Queue()
        p = ctx.Process(target=_one, args=(scenario, args.repeat, args.raw_hz, q))
        p.start()
        r = q.get()
        p.join()
        ts = sorted(r["times"])
        print(f"{r['scenario']:<14}{r['duration_s']:>9.0f} s{r['imu_samples']:>13d}{ts[0]:>7.2f}s{ts[len(ts) // 2]:>7.2f}s"
              f"{r['peak_mb']:>8.0f}MB{r['after_import_mb']:>12.0f}MB")


if __name__ == "__main__":
    main()
