"""Accuracy of the graph solvers (and ekf_rts) on seeded simulated runs, with and without a GNSS outage.

    python scripts/graph_accuracy.py                      # giant slalom seed 1, no outage and 10 s outage
    python scripts/graph_accuracy.py --seeds 1 2 3 4 5 6  # also RMS(error/sigma) pooled over the seeds

Errors are scored over the motion part (motion start to 10 s before the end of the recording) with direct
differences against the simulator's truth: position and velocity N, E, D, attitude φ_n (R_true =
Exp(φ_n) R_est) in degrees. The outage is 10 s long and starts 10 s after the motion starts (the paper's
protocol); "in outage" is the maximum inside it.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from skinav_graph.data import OutageWindow, apply_outages  # noqa: E402
from skinav_graph.graph import SOLVERS, GraphSettings  # noqa: E402
from skinav_graph.rotations import attitude_error_n  # noqa: E402
from skinav_graph.sim import simulate  # noqa: E402

COLS = "pN pE pD vN vE vD φN φE φD".split()


def solve(name: str, run):
    if name == "ekf_rts":
        from skinav_graph.ekf import EkfSettings, solve as ekf_solve
        return ekf_solve(run, EkfSettings()).solutions["ekf_rts"]
    return SOLVERS[name](run, GraphSettings()).trajectory


def score(run, traj, window=None):
    ref = run.reference
    t = ref.t_s
    m = (t >= run.motion_start_s) & (t <= t[-1] - 10.0)
    e = np.concatenate([traj.pos_n - ref.pos_n, traj.vel_n - ref.vel_n,
                        np.degrees(attitude_error_n(traj.R_nb, ref.R_nb))], axis=1)
    sig = np.concatenate([traj.sigma_nav[:, :6], np.degrees(traj.sigma_nav[:, 6:])], axis=1)
    out = dict(rms=np.sqrt((e[m] ** 2).mean(axis=0)), max=np.abs(e[m]).max(axis=0),
               z2=((e[m] / sig[m]) ** 2).mean(axis=0))
    if window is not None:
        w = window.contains(t)
        out["max_outage"] = np.abs(e[w]).max(axis=0)
    return out


def row(label: str, v) -> str:
    return f"  {label:30s}" + "".join(f"{x:8.3f}" for x in v)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="giant_slalom")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1])
    ap.add_argument("--solvers", nargs="+", default=["graph_batch", "graph_isam2", "ekf_rts"])
    args = ap.parse_args()
    pooled = {}
    for seed in args.seeds:
        run = simulate(args.scenario, seed=seed)
        t0 = run.motion_start_s + 10.0
        w = OutageWindow(t0, t0 + 10.0)
        kept, withheld = apply_outages(run.gnss, (w,))
        cut = run.replace(gnss=kept, outages=(w,), gnss_withheld=withheld)
        print(f"\n{args.scenario} seed {seed}" + " " * 14 + "".join(f"{c:>8s}" for c in COLS)
              + "\n  (m, m/s, deg)")
        for name in args.solvers:
            a = score(run, solve(name, run))
            b = score(cut, solve(name, cut), w)
            print(row(f"{name} RMS", a["rms"]))
            print(row(f"{name} MAX", a["max"]))
            print(row(f"{name} RMS, 10 s outage", b["rms"]))
            print(row(f"{name} MAX, 10 s outage", b["max"]))
            print(row(f"{name} MAX in the outage", b["max_outage"]))
            pooled.setdefault(name, []).append(a["z2"])
    if len(args.seeds) > 1:
        print(f"\nRMS(error/sigma) pooled over seeds {args.seeds} (no outage)")
        for name, z2 in pooled.items():
            print(row(name, np.sqrt(np.mean(z2, axis=0))))


if __name__ == "__main__":
    main()
