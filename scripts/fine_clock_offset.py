"""The fine clock offset on synchronous records: unbiased, honest, and what it costs (issue 19, item 5).

    python scripts/fine_clock_offset.py                # 8 seeds per set, graph_batch
    python scripts/fine_clock_offset.py --seeds 4 --solver ekf_rts

Every record's clocks are synchronous (the truth offset is 0). Each is solved twice with one solver: the clock
held (``model.time_offset.estimate: false``) and estimated (true). Per set: the offset estimate's mean and
RMS(e/σ); the attitude RMS (roll, pitch, heading together) estimated over held, per run (mean and max) and of
the set's mean RMS; and the same ratio for the estimated solution put back on the true clock (its output
re-stamped by its own offset error): what the estimate costs besides the time error of its output.

Sets: the project's simulator (giant slalom, downhill; GNSS velocities instantaneous; and a giant slalom whose
receiver reports interval-averaged velocities, solved with model.gnss.velocity_time_tag instantaneous — the
wrong tag — and interval_average), and an independent generator (tests/helpers/independent_sim.py: another
closed-form truth, MEMS and consumer grades, both velocity tags).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from skinav_graph.core.settings import from_mapping  # noqa: E402
from skinav_graph.evaluate import evaluate  # noqa: E402
from skinav_graph.problem.problem import prepare_problem  # noqa: E402
from skinav_graph.problem.settings import ModelSettings  # noqa: E402
from skinav_graph.sim import SimulationSettings, simulate  # noqa: E402
from skinav_graph.solvers.registry import run_solver  # noqa: E402

from helpers.independent_sim import independent_run  # noqa: E402

SHORT = dict(static_duration_s=60.0, end_static_s=3.0)


def ours(scenario, tag="instantaneous"):
    return lambda seed: simulate(scenario, seed=seed, settings=SimulationSettings(**SHORT, gnss_velocity_time_tag=tag))


def theirs(grade, tag="instantaneous"):
    return lambda seed: independent_run(seed, grade, velocity_time_tag=tag)


SETS = [  # (name, run maker, model.gnss.velocity_time_tag)
    ("ours giant_slalom", ours("giant_slalom"), "instantaneous"),
    ("ours downhill", ours("downhill"), "instantaneous"),
    ("ours giant_slalom, averaged velocities, tag wrong", ours("giant_slalom", "interval_average"), "instantaneous"),
    ("ours giant_slalom, averaged velocities, tag right", ours("giant_slalom", "interval_average"),
     "interval_average"),
    ("independent MEMS", theirs("mems"), "instantaneous"),
    ("independent consumer", theirs("consumer"), "instantaneous"),
    ("independent MEMS, averaged velocities, tag wrong", theirs("mems", "interval_average"), "instantaneous"),
    ("independent MEMS, averaged velocities, tag right", theirs("mems", "interval_average"), "interval_average"),
]


def attitude(run, traj):
    r = evaluate(traj, run.reference, estimate_boresight=False,
                 motion_window=(run.motion_start_s, run.motion_end_s)).metrics["rms"]
    return float(np.sqrt(r["roll"] ** 2 + r["pitch"] ** 2 + r["heading"] ** 2))


def one(run, solver, tag):
    out = {}
    for est in (False, True):
        model = from_mapping(ModelSettings, {"time_offset": {"estimate": est}, "gnss": {"velocity_time_tag": tag}})
        out[est] = run_solver(solver, prepare_problem(run, model))
    cal = out[True].stats.calibration
    e, s = cal.time_offset_gnss_s, cal.time_offset_gnss_sigma_s
    held, est = attitude(run, out[False].trajectory), attitude(run, out[True].trajectory)
    back = attitude(run, out[True].trajectory.shifted(e))      # on the true clock: the solution alone
    return dict(e=e, s=s, held=held, est=est, back=back)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--solver", default="graph_batch")
    ap.add_argument("--only", default="", help="run only the sets whose name contains this")
    args = ap.parse_args()
    t0 = time.perf_counter()
    table = []
    for name, make, tag in SETS:
        if args.only and args.only not in name:
            continue
        rows = []
        for seed in range(1, args.seeds + 1):
            r = one(make(seed), args.solver, tag)
            rows.append(r)
            print(f"{name:52s} seed {seed:2d}: offset {1e3 * r['e']:+6.2f} ± {1e3 * r['s']:.2f} ms, attitude held "
                  f"{r['held']:.4f}° estimated {r['est']:.4f}° (×{r['est'] / r['held']:.3f}), on the true clock "
                  f"{r['back']:.4f}° (×{r['back'] / r['held']:.3f})", flush=True)
        e = np.array([r["e"] for r in rows])
        z = e / np.array([r["s"] for r in rows])
        ratio = np.array([r["est"] / r["held"] for r in rows])
        back = np.array([r["back"] / r["held"] for r in rows])
        held_m, est_m = np.mean([r["held"] for r in rows]), np.mean([r["est"] for r in rows])
        table.append((name, len(rows), 1e3 * e.mean(), 1e3 * np.mean([r["s"] for r in rows]),
                      float(np.sqrt(np.mean(z**2))), ratio.mean(), ratio.max(), est_m / held_m, back.mean()))
    print("\n| set | runs | mean offset | mean σ | RMS(e/σ) | attitude est/held, per run mean / max | of the mean "
          "RMS | on the true clock (mean) |")
    print("|---|---|---|---|---|---|---|---|")
    for name, n, em, sm, zr, rm, rx, rr, bm in table:
        print(f"| {name} | {n} | {em:+.2f} ms | {sm:.2f} ms | {zr:.2f} | {rm:.3f} / {rx:.3f} | {rr:.3f} | {bm:.3f} |")
    print(f"\n{time.perf_counter() - t0:.0f} s in all")
    return 0


if __name__ == "__main__":
    sys.exit(main())
