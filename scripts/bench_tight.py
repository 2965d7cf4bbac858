"""Loose vs tight coupling under a masked sky (issue 18, item 5): tables of horizontal error and NEES.

    python scripts/bench_tight.py sim  [--solvers ekf_rts graph_batch] [--seeds 3] [--k 0 1 2 3 4 6]
    python scripts/bench_tight.py walk [--solvers ekf_rts graph_batch] [--k 0 2 3 4 6 all]

``sim``: the simulated giant slalom and downhill with a 15 s masked section 15 s after the start keeping the k
highest satellites (the receiver makes no fix below 4; its fixes degrade below 6), raw measurements at 1 Hz;
loose = the receiver's fixes, tight = each satellite's pseudorange and Doppler beside the fixes made from at
least 6 satellites. Per cell: maximum and RMS horizontal error in the section, and the mean 2-dof NEES of the
horizontal position over the motion (95 % bounds of the mean printed in the header).

``walk``: configs/walk_rtklib.yaml (loose) against configs/walk_tight.yaml (tight; the RTK positions and the
u-blox log's raw measurements) with the source protocol's 15 s outages, inside which only the k satellites of
highest elevation keep their raw measurements: the 3-D error at the withheld RTK-fixed epochs (RMS, maximum).
"""
from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from skinav_graph.core.settings import from_mapping  # noqa: E402
from skinav_graph.nav.chi2 import chi2_quantile  # noqa: E402
from skinav_graph.problem.problem import prepare_problem  # noqa: E402
from skinav_graph.problem.settings import ModelSettings  # noqa: E402
from skinav_graph.sim import SimulationSettings, simulate  # noqa: E402
from skinav_graph.solvers.registry import run_solver  # noqa: E402

SECTION_START_S, SECTION_S = 15.0, 15.0


def horizontal_errors(run, traj):
    ref = run.reference
    e = np.stack([np.interp(ref.t_s, traj.t_s, traj.pos_n[:, a]) - ref.pos_n[:, a] for a in (0, 1)], axis=1)
    cov = np.stack([np.stack([np.interp(ref.t_s, traj.t_s, traj.cov_nav[:, a, b]) for b in (0, 1)], axis=1)
                    for a in (0, 1)], axis=1)
    nees = np.einsum("ki,kij,kj->k", e, np.linalg.inv(cov), e)
    return np.hypot(e[:, 0], e[:, 1]), nees


def sim_table(solvers, seeds, ks) -> None:
    n_ref = None
    rows = []
    t0 = time.perf_counter()
    for scenario in ("giant_slalom", "downhill"):
        for k in ks:
            sky = {"masked_sections": [{"start_s": SECTION_START_S, "duration_s": SECTION_S, "keep_satellites": k,
                                        "relative_to": "motion_start"}]}
            acc = {}
            for seed in seeds:
                run = simulate(scenario, seed=seed, settings=from_mapping(
                    SimulationSettings, {"raw_gnss": {}, "sky": sky, "static_duration_s": 60.0}))
                ref = run.reference
                sec = (ref.t_s > run.motion_start_s + SECTION_START_S) & \
                      (ref.t_s < run.motion_start_s + SECTION_START_S + SECTION_S)
                motion = (ref.t_s >= run.motion_start_s) & (ref.t_s <= run.motion_end_s)
                n_ref = int(motion.sum())
                for coupling in ("loose", "tight"):
                    model = from_mapping(ModelSettings, {"gnss": {"coupling": coupling},
                                                         "raw_gnss": {"with_fixes": True}})
                    problem = prepare_problem(run, model)
                    for name in solvers:
                        out = run_solver(name, problem)
                        eh, nees = horizontal_errors(run, out.trajectory)
                        a = acc.setdefault((coupling, name), {"max": [], "rms": [], "nees": [], "verdict": []})
                        a["max"].append(float(eh[sec].max()))
                        a["rms"].append(float(np.sqrt(np.mean(eh[sec] ** 2))))
                        a["nees"].append(float(np.mean(nees[motion])))
                        a["verdict"].append(out.quality.verdict)
            for name in solvers:
                lo, ti = acc[("loose", name)], acc[("tight", name)]
                rows.append((scenario, k, name, np.mean(lo["max"]), np.mean(lo["rms"]), np.mean(lo["nees"]),
                             np.mean(ti["max"]), np.mean(ti["rms"]), np.mean(ti["nees"]),
                             "/".join(sorted(set(lo["verdict"] + ti["verdict"])))))
            print(f"... {scenario} k={k}: {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    # the mean of n 2-dof NEES values of correlated samples: a loose bound from ~n/100 independent ones
    n_eff = max(1, (n_ref or 100) // 100)
    lo_b, hi_b = chi2_quantile(0.025, 2 * n_eff) / n_eff, chi2_quantile(0.975, 2 * n_eff) / n_eff
    print(f"| scenario | k | solver | loose max m | loose RMS m | loose NEES | tight max m | tight RMS m | tight NEES "
          f"| tight/loose max | verdicts |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for sc, k, name, lm, lr, ln, tm, tr, tn, v in rows:
        print(f"| {sc} | {k} | {name} | {lm:.2f} | {lr:.2f} | {ln:.2f} | {tm:.2f} | {tr:.2f} | {tn:.2f} | "
              f"{tm / lm:.2f} | {v} |")
    print(f"\nseeds {list(seeds)}; mean horizontal NEES (2 dof) over the motion, 95 % bounds of a mean of ~{n_eff} "
          f"independent values: {lo_b:.2f}–{hi_b:.2f}; {time.perf_counter() - t0:.0f} s in all")


def walk_table(solvers, ks) -> None:
    # lazy import: the app layer (run.yaml, outputs) only for this table
    from skinav_graph.app.pipeline import solve_config
    rows = []
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for k in ["loose"] + list(ks):
            cfg_path = ROOT / "configs" / ("walk_rtklib.yaml" if k == "loose" else "walk_tight.yaml")

            def override(cfg, k=k):
                import dataclasses
                if k in ("loose", "all"):
                    return cfg
                return dataclasses.replace(cfg, scenario=dataclasses.replace(cfg.scenario,
                                                                            outage_raw_satellites=int(k)))
            res = solve_config(cfg_path, solvers=tuple(solvers), out_dir=Path(tmp) / str(k), report=False,
                               cfg_overrides=override)
            for name in solvers:
                m = res.metrics[name]
                rows.append((k, name, m["rms"]["3d"], m.get("outage_max", {}).get("3d", math.nan),
                             m.get("nees", {}).get("mean", math.nan)))
            print(f"... walk {k}: {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    print("| raw satellites kept in the outages | solver | 3-D RMS m | 3-D max in outages m | NEES (3 dof) |")
    print("|---|---|---|---|---|")
    for k, name, r, mx, ne in rows:
        label = "loose (RTK positions only)" if k == "loose" else f"tight, {k}"
        print(f"| {label} | {name} | {r:.3f} | {mx:.3f} | {ne:.2f} |")
    print(f"\n{time.perf_counter() - t0:.0f} s in all")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("what", choices=("sim", "walk"))
    ap.add_argument("--solvers", nargs="+", default=["ekf_rts", "graph_batch"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[3])
    ap.add_argument("--k", nargs="+", default=None)
    a = ap.parse_args()
    if a.what == "sim":
        sim_table(a.solvers, a.seeds, [int(k) for k in (a.k or [0, 1, 2, 3, 4, 6])])
    else:
        walk_table(a.solvers, a.k or ["0", "2", "3", "4", "6", "all"])


if __name__ == "__main__":
    main()
