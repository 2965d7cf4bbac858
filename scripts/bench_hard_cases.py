"""Cost and pitch honesty of every solver on the hard cases of issue 19, against the same run made easy.

Each case is a run and its easy twin: the simulated car drive (``car`` scenario, 437 s, 5 Hz GNSS, start in motion)
with a raw ADIS16405 (3 °/s turn-on gyro bias) against the same drive with calibrated sensors, the ADIS16488
likewise; the real walk and drive (configs/walk_rtklib.yaml, configs/drive_rtklib.yaml) with the IMU–GNSS clock
offset estimated against held; stress-campaign cells (giant slalom and slalom started in motion with large turn-on
biases, a 20 ms IMU clock offset) against the clean run. Every (run, solver) is solved in its own process with
``python -m skinav_graph solve`` from the code tree ``--code`` (default: this repository), so that two trees (main
at the branch point, the branch) are timed alike on the same run folders; the simulated runs are written by this
repository's simulator (their sensor keys are explicit, so an older tree reads them under a profile it knows).

Printed per (case, solver): the solver's time (``timings_s.total``: every solve, restart and recentring inside
it), its stages, the ratio to the easy twin (issue 19: at most 3), the 3-D position and pitch RMS and the pitch
RMS(e/σ) (issue 19: at most 1.3 on the car). Results are merged into ``--json`` under ``--label`` so that a
table of before/after can be printed from several invocations (each one stays within a few minutes):

    python scripts/bench_hard_cases.py --label after --cases car16405,car16405_cal
    python scripts/bench_hard_cases.py --label before --code /tmp/base --cases car16405
    python scripts/bench_hard_cases.py --table            # both labels side by side
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"
if not SHARED.is_dir():
    SHARED = Path("/work/shared/data")
WORK = Path(os.environ.get("BENCH_WORK", "/tmp/bench_hard_cases"))
PYTHON = sys.executable
SOLVERS = ("graph_batch", "graph_isam2", "ekf_rts")

CAR = dict(start_in_motion=True, start_in_motion_after_s=20.0, final_stop=False, with_magnetometer=False,
           gnss_rate_hz=5.0, fall_line_heading_deg=40.0, origin=dict(lat_deg=47.4, lon_deg=8.5, height_m=450.0))
CALIBRATED = dict(gyro_turn_on_bias_dps=0.02, accel_turn_on_bias_mps2=0.01)   # what a calibration leaves
RAW_16405 = dict(turn_on_bias_gyro_dps=[3.0, -3.0, 3.0], turn_on_bias_accel_mps2=[0.4, -0.4, 0.4])
SLALOM_HARD = dict(start_in_motion=True, final_stop=False, imu_saturation=False,
                   turn_on_bias_gyro_dps=[3.0, -3.0, 3.0], turn_on_bias_accel_mps2=[0.5, -0.5, 0.5])

# name -> (kind, what, easy twin or None). The car runs are solved as a logger's record is (the clocks not declared
# synchronous: the IMU–GNSS offset estimated), as the issue's car set was; *_sync with the simulator's clock.
EST = {"time_offset": {"estimate": True}}
CASES: dict[str, tuple[str, dict, str | None]] = {
    "car16405": ("sim", dict(scenario="car", settings={**CAR, "imu_profile": "adis16405", **RAW_16405}, model=EST),
                 "car16405_cal"),
    "car16405_cal": ("sim", dict(scenario="car", settings={**CAR, "imu_profile": "adis16405",
                                                           "imu_overrides": CALIBRATED}, model=EST), None),
    "car16488": ("sim", dict(scenario="car", settings={**CAR, "imu_profile": "adis16488"}, model=EST), "car16488_cal"),
    "car16488_cal": ("sim", dict(scenario="car", settings={**CAR, "imu_profile": "adis16488",
                                                           "imu_overrides": CALIBRATED}, model=EST), None),
    "car16405_sync": ("sim", dict(scenario="car", settings={**CAR, "imu_profile": "adis16405", **RAW_16405}),
                      "car16405_cal_sync"),
    "car16405_cal_sync": ("sim", dict(scenario="car", settings={**CAR, "imu_profile": "adis16405",
                                                                "imu_overrides": CALIBRATED}), None),
    "walk": ("real", dict(config="walk_rtklib.yaml", model={}), "walk_held"),
    "walk_held": ("real", dict(config="walk_rtklib.yaml", model={"time_offset": {"estimate": False}}), None),
    "drive": ("real", dict(config="drive_rtklib.yaml", model={}), "drive_held"),
    "drive_held": ("real", dict(config="drive_rtklib.yaml", model={"time_offset": {"estimate": False}}), None),
    "gs_clean": ("sim", dict(scenario="giant_slalom", settings={"imu_saturation": False}), None),
    "gs_motion_biases": ("sim", dict(scenario="giant_slalom", settings=SLALOM_HARD), "gs_clean"),
    "gs_offset_20ms": ("sim", dict(scenario="giant_slalom", settings={"imu_saturation": False,
                                                                     "imu_time_offset_s": 0.02}), "gs_clean"),
    "sl_clean": ("sim", dict(scenario="slalom", settings={"imu_saturation": False}), None),
    "sl_motion_biases": ("sim", dict(scenario="slalom", settings=SLALOM_HARD), "sl_clean"),
}


def _known_profile(text: str) -> str:
    """run.yaml with the IMU profile name replaced by one every tree knows (the keys are all written out)."""
    data = yaml.safe_load(text)
    data["sensors"]["imu"]["profile"] = "consumer_mems"
    return yaml.safe_dump(data, sort_keys=False)


def prepare(name: str) -> Path:
    """The run.yaml of case ``name`` (simulated once into WORK, a real config copied with absolute paths)."""
    kind, what, _ = CASES[name]
    folder = WORK / "runs" / name
    run_yaml = folder / "run.yaml"
    if run_yaml.exists():
        return run_yaml
    folder.parent.mkdir(parents=True, exist_ok=True)
    if kind == "sim":
        settings = folder.parent / f"{name}.simulation.yaml"
        settings.write_text(yaml.safe_dump(what["settings"]), encoding="utf-8")
        subprocess.run([PYTHON, "-m", "skinav_graph", "simulate", "--scenario", what["scenario"], "--seed", "1",
                        "--out", str(folder), "--settings", str(settings), "--quiet"], cwd=REPO, check=True)
        if what.get("model"):
            cfg = yaml.safe_load(run_yaml.read_text(encoding="utf-8"))
            cfg.setdefault("model", {}).update(what["model"])
            run_yaml.write_text(yaml.safe_dump(cfg, sort_keys=False), encoding="utf-8")
        base = folder / "run_any_tree.yaml"
        base.write_text(_known_profile(run_yaml.read_text(encoding="utf-8")), encoding="utf-8")
        return run_yaml
    folder.mkdir(parents=True, exist_ok=True)
    cfg = yaml.safe_load((REPO / "configs" / what["config"]).read_text(encoding="utf-8"))
    for section in cfg["inputs"].values():
        if isinstance(section, dict) and "file" in section:
            section["file"] = str(SHARED / Path(section["file"]).relative_to("../../shared/data"))
    if what["model"]:
        cfg.setdefault("model", {}).update(what["model"])
    cfg["output"] = {"dir": str(folder / "out")}
    run_yaml.write_text(yaml.safe_dump(cfg, sort_keys=False), encoding="utf-8")
    return run_yaml


def solve(name: str, solver: str, code: Path, label: str, timeout_s: float | None = None) -> dict:
    run_yaml = prepare(name)
    if code != REPO and (run_yaml.parent / "run_any_tree.yaml").exists():
        run_yaml = run_yaml.parent / "run_any_tree.yaml"
    out = WORK / "out" / label / name / solver
    t0 = time.perf_counter()
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    try:
        proc = subprocess.run([PYTHON, "-m", "skinav_graph", "solve", str(run_yaml), "--solver", solver, "--out",
                               str(out), "--no-report", "--quiet"], cwd=code, capture_output=True, text=True,
                              timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return {"wall_s": time.perf_counter() - t0, "timeout_s": timeout_s, "error": [f"stopped after {timeout_s:.0f} s"]}
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    # the process's CPU time: what a shared, loaded machine changes least (load, reading, writing included)
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    rec = {"wall_s": wall, "cpu_s": cpu, "exit": proc.returncode}
    try:
        summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))["solvers"][solver]
    except (OSError, KeyError, json.JSONDecodeError):
        rec["error"] = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["no output"]
        return rec
    rec["timings_s"] = summary["timings_s"]
    rec["verdict"] = (summary.get("quality") or {}).get("verdict")
    rec["fallbacks"] = summary["stats"].get("fallbacks")
    details = summary["stats"].get("details") or {}
    rec["solves"] = details.get("solves")
    try:
        metrics = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return rec
    final = metrics.get(summary["final"]) or {}
    rms, z = final.get("rms") or {}, final.get("norm_rms") or {}
    if rms:
        rec["rms_3d_m"] = (rms["e"] ** 2 + rms["n"] ** 2 + rms["h"] ** 2) ** 0.5
        rec.update(rms_pitch_deg=rms.get("pitch"), rms_roll_deg=rms.get("roll"), rms_heading_deg=rms.get("heading"))
    if z:
        rec.update(z_pitch=z.get("pitch"), z_roll=z.get("roll"), z_heading=z.get("heading"))
    rec["calibration"] = summary["stats"].get("calibration")
    if final.get("nees"):
        rec["nees"] = final["nees"].get("mean")
    return rec


def _load(path: Path) -> dict:
    return json.loads(path.read_text(encoding="utf-8")) if path.exists() else {}


def table(results: dict, labels: list[str], solvers: tuple[str, ...]) -> str:
    def f(x, d=2):
        return "–" if x is None else f"{x:.{d}f}"

    lines = []
    head = f"{'case':18s} {'solver':12s}"
    for lab in labels:
        head += f" | {lab + ' s':>9s} {'×easy':>6s} {'3D m':>6s} {'pitch°':>7s} {'z_pitch':>7s} {'stages (s)':40s}"
    lines.append(head)
    for name in CASES:
        twin = CASES[name][2]
        for solver in solvers:
            row = f"{name:18s} {solver:12s}"
            have = False
            for lab in labels:
                r = results.get(lab, {}).get(name, {}).get(solver)
                if r is None:
                    row += f" | {'':9s} {'':6s} {'':6s} {'':7s} {'':7s} {'':40s}"
                    continue
                have = True
                tot = (r.get("timings_s") or {}).get("total")
                if tot is None and r.get("timeout_s"):
                    row += f" | {'>' + format(r['timeout_s'], '.0f'):>9s} {'':6s} {'':6s} {'':7s} {'':7s} {'stopped':40s}"
                    have = True
                    continue
                e = results.get(lab, {}).get(twin, {}).get(solver) if twin else None
                etot = (e.get("timings_s") or {}).get("total") if e else None
                ratio = tot / etot if tot is not None and etot else None
                st = {k: v for k, v in (r.get("timings_s") or {}).items() if k != "total" and v >= 0.05 * (tot or 1)}
                stages = ", ".join(f"{k} {v:.1f}" for k, v in st.items()) if "error" not in r else r["error"][0][:40]
                row += (f" | {f(tot, 1):>9s} {f(ratio, 2):>6s} {f(r.get('rms_3d_m'), 3):>6s} "
                        f"{f(r.get('rms_pitch_deg'), 3):>7s} {f(r.get('z_pitch')):>7s} {stages[:40]:40s}")
            if have:
                lines.append(row)
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=",".join(CASES), help="comma-separated case names: " + ", ".join(CASES))
    ap.add_argument("--solvers", default=",".join(SOLVERS))
    ap.add_argument("--code", type=Path, default=REPO, help="code tree to solve with (default: this repository)")
    ap.add_argument("--label", default="after", help="name of this tree's results in --json")
    ap.add_argument("--json", type=Path, default=WORK / "results.json")
    ap.add_argument("--table", action="store_true", help="only print the table of --json")
    ap.add_argument("--timeout", type=float, default=None, help="stop a solve after this many seconds (recorded as such)")
    args = ap.parse_args(argv)
    solvers = tuple(args.solvers.split(","))
    results = _load(args.json)
    if not args.table:
        for name in args.cases.split(","):
            if name not in CASES:
                ap.error(f"unknown case {name!r}; known: {', '.join(CASES)}")
            for solver in solvers:
                rec = solve(name, solver, args.code.resolve(), args.label, args.timeout)
                results.setdefault(args.label, {}).setdefault(name, {})[solver] = rec
                args.json.parent.mkdir(parents=True, exist_ok=True)
                args.json.write_text(json.dumps(results, indent=1), encoding="utf-8")
                tot = (rec.get("timings_s") or {}).get("total")
                print(f"{args.label} {name} {solver}: total {tot if tot is None else round(tot, 1)} s, wall "
                      f"{rec['wall_s']:.1f} s, pitch RMS(e/σ) {rec.get('z_pitch')}", flush=True)
    labels = [lab for lab in ("before", "after") if lab in results] + \
        [lab for lab in results if lab not in ("before", "after")]
    print(table(results, labels, solvers))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
