"""IMU gaps and gyro saturation on seeded simulated runs: what they cost each solver and whether σ stays honest.

    python scripts/imu_faults.py                                          # gaps 0.3/0.5/2 s and a 120 °/s gyro
    python scripts/imu_faults.py --scenarios giant_slalom --seeds 1 2 --offsets 20 --gaps 2
    python scripts/imu_faults.py --clip-dps 100 150 --no-gaps
    python scripts/imu_faults.py --untreated                              # the same faults as before the treatment
    python scripts/imu_faults.py --scenarios --run-folder slalom1/run.yaml,wide1/run.yaml   # a run folder (e.g. a
                                      # slalom saturating its ±300 °/s gyro) against a clean twin (optional)

Gaps: the IMU rows stamped inside (motion start + offset, + length] are removed from the simulated run (as a
logger that drops rows delivers them). Saturation: the gyro is clipped at ±range and the IMU model given that
range. Every faulty run is compared with the same run without the fault, solved the same way. Per scenario,
fault and solver over all seeds and offsets: the worst maximum position error, the worst max |position
error|/σ anywhere in the motion (the gaps' criterion: within 3σ), and pooled over the runs within 5 s of the
faults (window): RMS(error/σ) per component and the mean NEES (9 dof); below it the same for the clean runs
(NEES in the same windows) and the worst and median ratio of the maximum position error to the clean run's.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from skinav_graph.data.samples import ImuSamples  # noqa: E402
from skinav_graph.evaluate import ERROR_KEYS, evaluate  # noqa: E402
from skinav_graph.problem.settings import ModelSettings  # noqa: E402
from skinav_graph.models.imu import ImuGapSettings, ImuModelSettings, ImuSaturationSettings  # noqa: E402
from skinav_graph.problem.problem import prepare_problem  # noqa: E402
from skinav_graph.sim import SimulationSettings, simulate  # noqa: E402
from skinav_graph.solvers.registry import settings_class, solver_function  # noqa: E402

SHORT = SimulationSettings(static_duration_s=60.0, end_static_s=3.0)
WINDOW_S = 5.0


def without_rows(run, t0: float, length_s: float):
    t = run.imu.t_s
    keep = ~((t > t0) & (t <= t0 + length_s))
    return run.replace(imu=ImuSamples(t[keep], run.imu.specific_force_b[keep], run.imu.angular_rate_b[keep]))


def clipped(run, range_dps: float):
    r = np.radians(range_dps)
    imu = ImuSamples(run.imu.t_s, run.imu.specific_force_b, np.clip(run.imu.angular_rate_b, -r, r))
    return run.replace(imu=imu, imu_model=dataclasses.replace(run.imu_model, gyro_range=r))


def fault_spans(problem) -> list[tuple[float, float]]:
    """Time spans of the reconstructed stretches (gaps, clipped peaks) of a prepared problem."""
    u = problem.imu.unknown
    t = problem.run.imu.t_s
    return [] if u is None else [(float(t[a]), float(t[b])) for a, b in u.spans]


def solve_scored(run, problem, name: str):
    out = solver_function(name)(problem, settings_class(name)())
    return evaluate(out.trajectory, run.reference, estimate_boresight=False,
                    motion_window=(run.motion_start_s, run.motion_end_s))


def scores(ev, spans) -> dict:
    """Maximum position error and max |error|/σ over the motion; squared error/σ and NEES within the window."""
    e = ev.errors
    m = ev.in_window
    near = np.zeros(len(e.t_s), bool)
    for a, b in spans:
        near |= (e.t_s >= a - WINDOW_S) & (e.t_s <= b + WINDOW_S)
    near &= m
    z = e.values / e.sigma
    return {"pos_max": float(np.linalg.norm(e.values[m, :3], axis=1).max()),
            "z_pos_max": float(np.abs(z[m, :3]).max()), "z2_near": z[near] ** 2, "nees_near": ev.nees[near]}


def report(label: str, rows: list[dict], clean: list[dict] | None = None) -> None:
    if not sum(len(r["nees_near"]) for r in rows):
        print(f"  {label:38s} nothing reconstructed (no gap, no sample at the range)")
        return
    z2 = np.concatenate([r["z2_near"] for r in rows])
    nees = np.concatenate([r["nees_near"] for r in rows])
    line = (f"  {label:38s} max pos {max(r['pos_max'] for r in rows):6.3f} m, worst max|e|/σ pos "
            f"{max(r['z_pos_max'] for r in rows):5.2f}; within {WINDOW_S:g} s: NEES {np.mean(nees):6.2f}, RMS(e/σ) "
            + " ".join(f"{k} {v:.2f}" for k, v in zip(ERROR_KEYS, np.sqrt(np.mean(z2, axis=0)))))
    if clean:
        ratio = [r["pos_max"] / c["pos_max"] for r, c in zip(rows, clean)]
        line += (f"\n  {'':38s} clean: max pos {max(c['pos_max'] for c in clean):6.3f} m, worst max|e|/σ pos "
                 f"{max(c['z_pos_max'] for c in clean):5.2f}, NEES in the same windows "
                 f"{np.mean(np.concatenate([c['nees_near'] for c in clean])):6.2f}; max pos ratio to clean: worst "
                 f"{max(ratio):4.2f}, median {np.median(ratio):4.2f}")
    print(line)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="*", default=["giant_slalom", "downhill"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4])
    ap.add_argument("--solvers", nargs="+", default=["graph_batch", "ekf_rts"])
    ap.add_argument("--gaps", type=float, nargs="+", default=[0.3, 0.5, 2.0], help="gap lengths (s)")
    ap.add_argument("--offsets", type=float, nargs="+", default=[12.0, 20.0, 33.0],
                    help="gap starts after the motion start (s)")
    ap.add_argument("--clip-dps", type=float, nargs="+", default=[120.0], help="gyro ranges (°/s)")
    ap.add_argument("--no-gaps", action="store_true")
    ap.add_argument("--no-clip", action="store_true")
    ap.add_argument("--untreated", action="store_true", help="gaps held and saturation taken as measured")
    ap.add_argument("--run-folder", nargs="*", default=[], help="run.yaml files solved as they are (they need a "
                    "reference), each optionally with ',CLEAN/run.yaml': the same run without the fault")
    a = ap.parse_args()
    ms = ModelSettings()
    if a.untreated:
        ms = ModelSettings(imu=ImuModelSettings(gaps=ImuGapSettings(bridge=False),
                                                saturation=ImuSaturationSettings(treat=False)))
    for scen in a.scenarios:
        results: dict = {}
        for seed in a.seeds:
            base = simulate(scen, seed=seed, settings=SHORT)
            pb = prepare_problem(base, ms)
            clean = {n: solve_scored(base, pb, n) for n in a.solvers}
            faults = []
            if not a.no_gaps:
                faults += [(f"gap {d:g} s", without_rows(base, base.motion_start_s + off, d))
                           for d in a.gaps for off in a.offsets]
            if not a.no_clip:
                faults += [(f"gyro clipped at {r:g} °/s", clipped(base, r)) for r in a.clip_dps]
            for label, run in faults:
                p = prepare_problem(run, ms)
                spans = fault_spans(p) or fault_spans(prepare_problem(run))
                for n in a.solvers:
                    results.setdefault((label, n), []).append(
                        (scores(solve_scored(run, p, n), spans), scores(clean[n], spans)))
        print(f"\n{scen}, seeds {a.seeds}{', untreated' if a.untreated else ''} "
              f"(gaps at {', '.join(f'{o:g}' for o in a.offsets)} s after the motion start)")
        for (label, n), rows in results.items():
            report(f"{label}, {n} ({len(rows)} runs)", [r for r, _ in rows], [c for _, c in rows])
    for item in a.run_folder:
        from skinav_graph.app.config import load_config
        from skinav_graph.app.loader import load_run
        from skinav_graph.app.pipeline import prepare
        path, _, clean_path = item.partition(",")

        def problem_of(p: str, model: ModelSettings | None):
            cfg = load_config(p)
            if model is not None:
                cfg = dataclasses.replace(cfg, model=model)
            return prepare(load_run(cfg, p), cfg)
        p = problem_of(path, ms if a.untreated else None)
        print(f"\n{path}" + (f" against {clean_path}" if clean_path else ""))
        for line in p.run.imu_saturation.describe() + p.run.imu_timing.describe():
            print("  " + line)
        spans = fault_spans(p) or fault_spans(problem_of(path, None))
        clean = problem_of(clean_path, None) if clean_path else None
        for n in a.solvers:
            report(n, [scores(solve_scored(p.run, p, n), spans)],
                   [scores(solve_scored(clean.run, clean, n), spans)] if clean else None)

if __name__ == "__main__":
    main()
