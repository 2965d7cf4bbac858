"""Separate loggers: the IMU clock found from the motion, measured (issue 19, item 1).

    python scripts/clock_alignment.py                 # 48 seeded runs + 4 without motion + a simulated day
    python scripts/clock_alignment.py --seeds 1 --no-day

Every run is simulated with the IMU logger's clock off by an offset (0.3 s, 4.7 s, 93 s, 1,800 s, the sign
alternating with the seed) and drifting (0, 30, 100 ppm), then solved through the pipeline's own preparation
(:func:`skinav_graph.app.pipeline.prepare`: the coarse alignment, then the solver's fine estimate) with one
solver. The same run with its stamps corrected by the true clock and declared synchronous is the "known clock"
baseline. Printed per run: the offset found (coarse + fine, at the middle of the record) against the truth, in
units of the fine estimate's σ, and the accuracy ratios (aligned / known clock) of position, velocity and
attitude RMS over the motion part. Runs cut before the course turns ("without motion") must stop with the
message. The simulated day (4 runs, lift queues ± 40 s) goes through the ``day`` command: the offset over the
day's span and the drift from its runs, each run then solved with its fine estimate.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from skinav_graph.app.config import config_from_dict  # noqa: E402
from skinav_graph.app.loader import run_config_mapping  # noqa: E402
from skinav_graph.app.pipeline import prepare  # noqa: E402
from skinav_graph.core.errors import SkinavError  # noqa: E402
from skinav_graph.data.samples import ImuSamples  # noqa: E402
from skinav_graph.evaluate import evaluate  # noqa: E402
from skinav_graph.problem.clock_alignment import ClockAlignment, ClockAlignmentError  # noqa: E402
from skinav_graph.sim import SimulationSettings, simulate  # noqa: E402
from skinav_graph.solvers.registry import run_solver  # noqa: E402

OFFSETS = (0.3, 4.7, 93.0, 1800.0)
DRIFTS = (0.0, 30.0, 100.0)
SCENARIOS = ("giant_slalom", "downhill")
SHORT = dict(static_duration_s=60.0, end_static_s=3.0)


def known_clock(run, offset_s: float, drift_ppm: float):
    """``run`` with its IMU and magnetometer stamps on GPS time by the true clock, declared synchronous."""
    gps = lambda t: (t - offset_s) / (1.0 + drift_ppm * 1e-6)
    imu = ImuSamples(gps(run.imu.t_s), run.imu.specific_force_b, run.imu.angular_rate_b)
    mag = None if run.mag is None else dataclasses.replace(run.mag, t_s=gps(run.mag.t_s))
    return run.replace(imu=imu, mag=mag, metadata={**run.metadata, "synchronous_clocks": True})


def solve(run, solver: str):
    cfg = config_from_dict(run_config_mapping(run))
    t0 = time.perf_counter()
    problem = prepare(run, cfg)
    out = run_solver(solver, problem)
    p = problem.run
    ev = evaluate(out.trajectory, run.reference, estimate_boresight=False, motion_window=(p.motion_start_s, p.motion_end_s))
    return problem, out, ev.metrics["rms"], time.perf_counter() - t0


def accuracy(rms: dict) -> dict:
    return {"pos": float(np.sqrt(sum(rms[k] ** 2 for k in ("e", "n", "h")))),
            "vel": float(np.sqrt(sum(rms[k] ** 2 for k in ("ve", "vn", "vd")))),
            "att": float(np.sqrt(sum(rms[k] ** 2 for k in ("roll", "pitch", "heading"))))}


def one_run(scenario: str, seed: int, offset: float, drift: float, solver: str) -> dict:
    settings = SimulationSettings(**SHORT, imu_time_offset_s=offset, imu_clock_drift_ppm=drift)
    run = simulate(scenario, seed=seed, settings=settings)
    row = dict(scenario=scenario, seed=seed, offset=offset, drift=drift)
    try:
        problem, out, rms, wall = solve(run, solver)
    except SkinavError as err:
        return dict(row, status="stopped", message=str(err))
    coarse = ClockAlignment.from_dict(problem.run.metadata["clock_alignment"])
    # a drifting clock's one offset is that of the motion, where its information is
    t_mid = 0.5 * (problem.run.motion_start_s + problem.run.motion_end_s)
    cal = out.stats.calibration
    found = coarse.offset_applied_at(t_mid) + (cal.time_offset_gnss_s or 0.0)
    truth = offset + drift * 1e-6 * t_mid
    err = found - truth
    _, _, rms_known, wall_known = solve(known_clock(run, offset, drift), solver)
    a, k = accuracy(rms), accuracy(rms_known)
    return dict(row, status="solved", coarse_error_s=coarse.offset_at(t_mid) - truth, error_s=err,
                sigma_s=cal.time_offset_gnss_sigma_s, verdict=out.quality.verdict,
                ratio={q: a[q] / k[q] for q in a}, acc=a, known=k, wall=wall, wall_known=wall_known)


def without_motion(scenario: str, seed: int, offset: float, solver: str) -> dict:
    """The run cut 6 s after the push-off (no turn yet): must stop with the message."""
    run = simulate(scenario, seed=seed, settings=SimulationSettings(**SHORT, imu_time_offset_s=offset))
    cut = run.motion_start_s + 6.0
    imu_keep = run.imu.t_s <= cut + offset
    imu = ImuSamples(run.imu.t_s[imu_keep], run.imu.specific_force_b[imu_keep], run.imu.angular_rate_b[imu_keep])
    mag = run.mag.select(run.mag.t_s <= cut + offset) if run.mag is not None else None
    gnss = run.gnss.select(run.gnss.t_s <= cut)
    ref = run.reference.select(run.reference.t_s <= cut)
    cut_run = run.replace(imu=imu, mag=mag, gnss=gnss, reference=ref, motion_end_s=cut)
    row = dict(scenario=scenario, seed=seed, offset=offset, drift=0.0)
    try:
        solve(cut_run, solver)
    except ClockAlignmentError as err:
        return dict(row, status="stopped", message=str(err))
    except SkinavError as err:
        return dict(row, status="other error", message=str(err))
    return dict(row, status="SOLVED (wrong)")


def the_day(solver: str, seed: int = 3) -> list[dict]:
    """A simulated day (4 runs) with the IMU clock 1,800 s off and 100 ppm fast, solved by the day command, against
    the same day with exact stamps."""
    # lazy imports: the day machinery is only needed here
    import json

    import yaml

    from skinav_graph.app.day.recording import write_simulated_day
    from skinav_graph.app.day.run import run_day
    from skinav_graph.sim.day import DaySimulationSettings, simulate_day
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        res = {}
        for name, off, ppm in (("aligned", 1800.0, 100.0), ("known", 0.0, 0.0)):
            s = DaySimulationSettings(runs=4, queue_jitter_s=40.0, duration_h=0.75,
                                      simulation=SimulationSettings(imu_time_offset_s=off, imu_clock_drift_ppm=ppm))
            day = simulate_day(s, seed=seed)
            path = write_simulated_day(Path(tmp) / name, day)
            yaml_path = Path(tmp) / name / "day_run.yaml"
            yaml_path.write_text(f"name: {name}\nrecording: recording.yaml\nsolvers: [{solver}]\nworkers: 1\n"
                                 f"output: {{dir: out}}\n")
            t0 = time.perf_counter()
            r = run_day(yaml_path)
            summ = json.loads((r.out_dir / "summary.json").read_text())
            runs = []
            for k in range(len(r.records)):
                sol = r.out_dir / f"run_{k + 1:02d}" / "solution"
                m = json.loads((sol / "metrics.json").read_text())
                s_run = json.loads((sol / "summary.json").read_text())
                meta = yaml.safe_load((sol.parent / "run" / "run.yaml").read_text())["metadata"]
                mw = s_run["run"]["motion_window_s"]
                s_run["t_rec_mid"] = meta["window_on_recording_clock_s"][0] + 0.5 * (mw[0] + mw[1])
                runs.append((next(iter(m.values()))["rms"], s_run))
            res[name] = (summ, runs, time.perf_counter() - t0)
            _ = path
        summ, runs, wall = res["aligned"]
        _, runs_known, _ = res["known"]
        clock = summ["clock_alignment"]
        for k, ((rms, s_run), (rms_k, _)) in enumerate(zip(runs, runs_known)):
            cal = next(iter(s_run["solvers"].values()))["stats"]["calibration"] if "solvers" in s_run else {}
            a, kk = accuracy(rms), accuracy(rms_k)
            tm = s_run["t_rec_mid"]
            found = ClockAlignment.from_dict(clock).offset_at(tm) + (cal.get("time_offset_gnss_s") or 0.0)
            rows.append(dict(scenario="day", seed=seed, offset=1800.0, drift=100.0, status="solved", run=k + 1,
                             error_s=found - (1800.0 + 100e-6 * tm),
                             ratio={q: a[q] / kk[q] for q in a}, acc=a, known=kk,
                             fine_s=cal.get("time_offset_gnss_s"), sigma_s=cal.get("time_offset_gnss_sigma_s"),
                             day_offset_s=clock["offset_s"], day_drift_ppm=clock["drift_ppm"],
                             day_drift_sigma_ppm=clock["drift_sigma_ppm"], wall=wall / len(runs)))
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=2, help="seeds per (scenario, offset, drift)")
    ap.add_argument("--solver", default="graph_batch")
    ap.add_argument("--no-day", action="store_true")
    args = ap.parse_args()
    t_start = time.perf_counter()
    rows = []
    seed = 100
    for scenario in SCENARIOS:
        for offset in OFFSETS:
            for drift in DRIFTS:
                for _ in range(args.seeds):
                    seed += 1
                    sign = 1.0 if seed % 2 else -1.0
                    rows.append(one_run(scenario, seed, sign * offset, drift, args.solver))
                    _print_row(rows[-1])
    for scenario in SCENARIOS:
        for seed, offset in ((201, 93.0), (202, -1800.0)):
            rows.append(without_motion(scenario, seed, offset, args.solver))
            _print_row(rows[-1])
    if not args.no_day:
        for r in the_day(args.solver):
            rows.append(r)
            _print_row(r)
    _summary(rows)
    print(f"\n{time.perf_counter() - t_start:.0f} s in all")
    return 0


def _print_row(r: dict) -> None:
    head = f"{r['scenario']:>12s} {r['seed']:4d} {r['offset']:+8.1f} s {r['drift']:5.0f} ppm"
    if r["status"] != "solved":
        print(f"{head}  {r['status']}: {r.get('message', '')[:150]}", flush=True)
        return
    rat = r["ratio"]
    if r["scenario"] == "day":
        print(f"{head}  run {r['run']}: day clock {r['day_offset_s']:.3f} s, drift {r['day_drift_ppm']:+.1f} ± "
              f"{r['day_drift_sigma_ppm']:.1f} ppm; fine remainder {1e3 * (r['fine_s'] or 0):+.1f} ± "
              f"{1e3 * (r['sigma_s'] or 0):.1f} ms; final {1e3 * r['error_s']:+.2f} ms (e/σ "
              f"{r['error_s'] / r['sigma_s']:+.2f}); ratio pos {rat['pos']:.2f} vel {rat['vel']:.2f} "
              f"att {rat['att']:.2f}", flush=True)
        return
    z = r["error_s"] / r["sigma_s"] if r["sigma_s"] else float("nan")
    print(f"{head}  coarse {1e3 * r['coarse_error_s']:+7.1f} ms, final {1e3 * r['error_s']:+6.2f} ± "
          f"{1e3 * r['sigma_s']:.2f} ms (e/σ {z:+.2f}); ratio pos {rat['pos']:.2f} vel {rat['vel']:.2f} "
          f"att {rat['att']:.2f}; {r['verdict']}; {r['wall']:.1f} + {r['wall_known']:.1f} s", flush=True)


def _summary(rows: list[dict]) -> None:
    print("\n| set | runs | found | stopped (message) | max |e|/σ | RMS(e/σ) | coarse error max | "
          "ratio pos (mean / max) | vel | att |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    groups = {}
    for r in rows:
        key = r["scenario"] if r["scenario"] == "day" else (
            f"{r['scenario']}, no motion" if r.get("status") != "solved" and r["seed"] > 200 else
            f"{r['scenario']}, {abs(r['offset']):g} s")
        groups.setdefault(key, []).append(r)
    for key, rs in groups.items():
        solved = [r for r in rs if r["status"] == "solved"]
        stopped = [r for r in rs if r["status"] == "stopped"]
        z = np.array([r["error_s"] / r["sigma_s"] for r in solved if "error_s" in r and r["sigma_s"]])
        ce = [abs(r["coarse_error_s"]) for r in solved if "coarse_error_s" in r]
        rat = lambda q: (f"{np.mean([r['ratio'][q] for r in solved]):.3f} / {np.max([r['ratio'][q] for r in solved]):.3f}"
                         if solved else "–")
        print(f"| {key} | {len(rs)} | {len(solved)} | {len(stopped)} | "
              f"{np.abs(z).max():.2f} | {np.sqrt(np.mean(z ** 2)):.2f} | " if len(z) else
              f"| {key} | {len(rs)} | {len(solved)} | {len(stopped)} | – | – | ", end="")
        print(f"{1e3 * max(ce):.0f} ms | " if ce else "– | ", end="")
        print(f"{rat('pos')} | {rat('vel')} | {rat('att')} |")


if __name__ == "__main__":
    sys.exit(main())
