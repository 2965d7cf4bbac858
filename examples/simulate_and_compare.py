"""Simulate a giant-slalom run, solve it with the factor graph and the EKF + RTS smoother, compare both against the
simulated truth — the library calls behind `python -m skinav_graph demo`.

    python examples/simulate_and_compare.py [seed]
"""
import sys

from skinav_graph.core.settings import from_mapping
from skinav_graph.evaluate import evaluate
from skinav_graph.problem.problem import prepare_problem
from skinav_graph.sim import SimulationSettings, simulate
from skinav_graph.solvers.registry import run_solver


def main(seed: int = 1) -> None:
    # a short static phase keeps the example quick; the paper's runs stand 2-3 minutes before the start
    run = simulate("giant_slalom", seed=seed, settings=from_mapping(SimulationSettings, {"static_duration_s": 60.0}))
    problem = prepare_problem(run)          # models, static phases and the alignment, shared by both solvers
    print(f"{run.name}: {len(run.imu)} IMU samples, {len(run.gnss)} GNSS fixes, motion from "
          f"{run.motion_start_s:.1f} s to {run.motion_end_s:.1f} s")
    print(f"{'solver':12s} {'verdict':8s} {'E':>6s} {'N':>6s} {'h':>6s} m   {'roll':>5s} {'pitch':>5s} {'head':>5s} deg (RMS)")
    for name in ("graph_batch", "ekf_rts"):
        out = run_solver(name, problem)
        ev = evaluate(out.trajectory, run.reference, motion_window=(run.motion_start_s, run.motion_end_s))
        r = ev.metrics["rms"]
        print(f"{name:12s} {out.quality.verdict:8s} {r['e']:6.3f} {r['n']:6.3f} {r['h']:6.3f}     "
              f"{r['roll']:5.2f} {r['pitch']:5.2f} {r['heading']:5.2f}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 1)
