"""Loose vs tight coupling under a masked sky, both solver families: the horizontal error in a 15 s section in
which the receiver keeps only k satellites (a forest: no fix below 4, degraded fixes below 6), on a simulated
giant slalom with raw GNSS.

    python scripts/tight_vs_loose.py                      # k = open sky, 3, 4; ekf_rts, graph_batch, graph_isam2
    python scripts/tight_vs_loose.py --keep 0 2 3 4 6 --seed 5 --solver graph_batch
    python scripts/tight_vs_loose.py --no-fixes           # tight from the raw measurements alone

The section starts 15 s after the motion start. Loose uses the receiver's fixes; tight each satellite's
pseudorange and Doppler with the receiver clock and, by default, the fixes as measurements too
(``model.raw_gnss.with_fixes``: the simulated fixes stand for a solution of another source, their frame offset
estimated; a fix from fewer than ``fix_min_satellites`` satellites is left out). Printed per case: the maximum
and RMS horizontal error in the section, the RMS over the run, RMS(error/σ) north and east over the run, the
satellite measurements rejected, the quality verdict and the solve's wall time.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from skinav_graph.core.settings import from_mapping  # noqa: E402
from skinav_graph.problem.problem import prepare_problem  # noqa: E402
from skinav_graph.problem.settings import ModelSettings  # noqa: E402
from skinav_graph.sim import SimulationSettings, simulate  # noqa: E402
from skinav_graph.solvers.registry import run_solver  # noqa: E402

OPEN_SKY = 99


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--keep", type=int, nargs="+", default=[OPEN_SKY, 3, 4],
                   help=f"satellites kept in the section ({OPEN_SKY}: open sky)")
    p.add_argument("--seed", type=int, default=3)
    p.add_argument("--scenario", default="giant_slalom")
    p.add_argument("--solver", action="append", help="default: ekf_rts, graph_batch, graph_isam2")
    p.add_argument("--no-fixes", action="store_true", help="tight without the fixes as measurements")
    args = p.parse_args(argv)
    solvers = args.solver or ["ekf_rts", "graph_batch", "graph_isam2"]
    print(f"{'k':>4s} {'solver':12s} {'coupling':8s} {'sect max':>8s} {'sect RMS':>8s} {'run RMS':>8s} "
          f"{'N e/σ':>6s} {'E e/σ':>6s} {'sat rej':>7s} {'verdict':8s} {'solve s':>7s}")
    for k in args.keep:
        sky = {} if k == OPEN_SKY else {"masked_sections": [{"start_s": 15.0, "duration_s": 15.0, "keep_satellites": k,
                                                             "relative_to": "motion_start"}]}
        run = simulate(args.scenario, seed=args.seed, settings=from_mapping(SimulationSettings, {
            "raw_gnss": {}, "sky": sky, "static_duration_s": 60.0}))
        ref = run.reference
        sec = (ref.t_s > run.motion_start_s + 15.0) & (ref.t_s < run.motion_start_s + 30.0)
        for solver in solvers:
            for coupling in ("loose", "tight"):
                model = from_mapping(ModelSettings, {"gnss": {"coupling": coupling},
                                                     "raw_gnss": {"with_fixes": not args.no_fixes}})
                problem = prepare_problem(run, model)
                t0 = time.perf_counter()
                out = run_solver(solver, problem)
                dt = time.perf_counter() - t0
                traj = out.trajectory
                e = [np.interp(ref.t_s, traj.t_s, traj.pos_n[:, a]) - ref.pos_n[:, a] for a in (0, 1)]
                s = [np.interp(ref.t_s, traj.t_s, np.sqrt(traj.cov_nav[:, a, a])) for a in (0, 1)]
                eh = np.hypot(*e)
                rej = sum(int((~i.accepted).sum()) for i in out.innovations if i.kind in ("pseudorange", "range_rate"))
                print(f"{'open' if k == OPEN_SKY else k:>4} {solver:12s} {coupling:8s} {eh[sec].max():8.3f} "
                      f"{np.sqrt(np.mean(eh[sec] ** 2)):8.3f} {np.sqrt(np.mean(eh ** 2)):8.3f} "
                      f"{np.sqrt(np.mean((e[0] / s[0]) ** 2)):6.2f} {np.sqrt(np.mean((e[1] / s[1]) ** 2)):6.2f} "
                      f"{rej if coupling == 'tight' else '':>7} {out.quality.verdict:8s} {dt:7.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
