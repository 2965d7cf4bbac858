"""Errors of the turn and section analysis against the simulated truth, per quantity.

    python scripts/turn_accuracy.py [--scenario giant_slalom downhill] [--seeds 1 2] [--solver graph_batch]

Each run is simulated, solved, and analysed twice with :func:`skinav_graph.evaluate.turns.analyse_course`:
on the truth (the reference) and on the solution. Turns are paired by time (the truth turn whose span holds
the solution turn's middle), sections by their gate names (:func:`~skinav_graph.evaluate.turns.phase_errors`).
Printed per quantity: the RMS and the maximum of
(solution − truth), the median σ the solution reports, and RMS(error/σ) (1 when σ is honest; pooled over the
runs), plus the turn counts.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", nargs="+", default=["giant_slalom", "downhill"])
    p.add_argument("--seeds", nargs="+", type=int, default=[1])
    p.add_argument("--solver", default="graph_batch")
    p.add_argument("--draws", type=int, default=None, help="sigma draws (default: the settings')")
    args = p.parse_args(argv)

    from skinav_graph.app.config import config_from_dict
    from skinav_graph.evaluate.turns import QUANTITIES, TurnSettings, analyse_course, phase_errors
    from skinav_graph.app.loader import run_config_mapping
    from skinav_graph.app.pipeline import prepare, run_solvers, solver_settings
    from skinav_graph.sim import simulate

    settings = TurnSettings() if args.draws is None else TurnSettings(sigma_draws=args.draws)
    pooled = {kind: {q[0]: ([], []) for q in QUANTITIES} for kind in ("turn", "section")}
    for sc in args.scenario:
        for seed in args.seeds:
            run = simulate(sc, seed=seed)
            cfg = config_from_dict(run_config_mapping(run))
            out = run_solvers(prepare(run, cfg), (args.solver,), {args.solver: solver_settings(cfg, args.solver)})[args.solver]
            window = (run.motion_start_s, run.motion_end_s)
            t0 = time.perf_counter()
            sol = analyse_course(out.trajectory, run.gates, settings=settings, window_s=window)
            dt = time.perf_counter() - t0
            ref = analyse_course(run.reference, run.gates, settings=settings, window_s=window)
            print(f"{sc} seed {seed} ({args.solver}): turns {len(sol.turns)} (truth {len(ref.turns)}, gates "
                  f"{len(run.gates)}), run time {sol.run_time_s:.3f} ± {sol.run_time_sigma_s:.3f} s (truth "
                  f"{ref.run_time_s:.3f}), top speed {sol.top_speed_mps:.2f} ± {sol.top_speed_sigma_mps:.2f} m/s "
                  f"(truth {ref.top_speed_mps:.2f}); analysis {dt:.2f} s")
            for kind, a, b in (("turn", sol.turns, ref.turns), ("section", sol.sections, ref.sections)):
                for key, (e, sg) in phase_errors(a, b).items():
                    ok = np.isfinite(e)
                    pooled[kind][key][0].extend(e[ok])
                    pooled[kind][key][1].extend(sg[ok])
    for kind in ("turn", "section"):
        print(f"\n{kind}s, pooled over {len(args.scenario) * len(args.seeds)} runs: solution − truth")
        print(f"  {'quantity':22s} {'unit':>5s} {'n':>4s} {'RMS':>9s} {'max|e|':>9s} {'median σ':>9s} {'RMS(e/σ)':>9s}")
        for key, unit, label in QUANTITIES:
            e, s = (np.array(x, float) for x in pooled[kind][key])
            if not len(e):
                continue
            ok = np.isfinite(s) & (s > 0)
            z = np.sqrt(np.mean((e[ok] / s[ok]) ** 2)) if ok.any() else np.nan
            print(f"  {label:22s} {unit:>5s} {len(e):4d} {np.sqrt(np.mean(e ** 2)):9.4f} {np.max(np.abs(e)):9.4f} "
                  f"{np.median(s) if ok.any() else np.nan:9.4f} {z:9.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
