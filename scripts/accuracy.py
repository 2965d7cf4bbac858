"""Accuracy and consistency of solvers on seeded simulated runs, pooled over seeds — and how the solvers compare.

    python scripts/accuracy.py                                       # giant slalom + downhill, seeds 1-8
    python scripts/accuracy.py --scenarios slalom --seeds 1 2 3 --solvers graph_batch graph_isam2 ekf_rts
    python scripts/accuracy.py --outage 10 --no-mag                  # a 10 s outage 10 s after motion start
    python scripts/accuracy.py --model mag.fast_disturbance_sigma_uT=0.2 --model imu.bias_process=random_walk
    python scripts/accuracy.py --time-offset-ms 20 --mag-offset-ms 15    # a logger's clock offsets, estimated
    python scripts/accuracy.py --field-off 0.5 0 0.5                      # the true field off WMM (dec °, inc °, µT)

Every solver gets the same problem (shared models, static phases, alignment: skinav_graph.problem.problem). Scored
over the motion part against the simulator's truth (E, N, h m; vE, vN, vD m/s; roll, pitch, heading deg). Per
scenario and solver: pooled RMS, maximum, RMS(error/σ), mean NEES with the 95 % bounds for that many runs
(skinav_graph.evaluate.consistency), the maximum inside the outage, and the RMS ratio of every solver to the
first one.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from skinav_graph.data.samples import OutageWindow, apply_outages  # noqa: E402
from skinav_graph.evaluate import ERROR_KEYS, evaluate, pool  # noqa: E402
from skinav_graph.problem.settings import ModelSettings  # noqa: E402
from skinav_graph.problem.problem import prepare_problem  # noqa: E402
from skinav_graph.core.settings import from_mapping  # noqa: E402
from skinav_graph.sim import SimulationSettings, simulate  # noqa: E402
from skinav_graph.solvers.registry import settings_class, solver_function  # noqa: E402


def overrides(items: list[str]) -> dict:
    out: dict = {}
    for kv in items:
        key, value = kv.split("=", 1)
        d = out
        *parents, last = key.split(".")
        for p in parents:
            d = d.setdefault(p, {})
        import yaml
        d[last] = yaml.safe_load(value)
    return out


def clock_offsets(run, imu_gnss_s: float, mag_imu_s: float):
    """The run as a logger with clock offsets records it (IMU late against GPS time; the magnetometer sample
    stamped t taken at IMU time t + mag_imu_s), its clocks no longer declared synchronous."""
    mag = None if run.mag is None else run.mag.shifted(imu_gnss_s - mag_imu_s)
    return run.replace(imu=run.imu.shifted(imu_gnss_s), mag=mag, metadata={**run.metadata, "synchronous_clocks": False})


def field_off_wmm(run, dec_deg: float, inc_deg: float, mag_uT: float):
    """The run with its magnetometer seeing the WMM field turned by these declination and inclination changes and
    scaled by the magnitude change: R_nbᵀ δh added to every calibrated sample (reference attitude)."""
    from skinav_graph.data.samples import MagSamples
    from skinav_graph.nav.rotations import exp_so3
    h = np.asarray(run.metadata["reference_field_n_uT"], float)
    g = exp_so3(np.array([0.0, 0.0, np.radians(dec_deg)])) @ h
    axis = np.cross(g, [0.0, 0.0, 1.0])
    g = exp_so3(axis / np.linalg.norm(axis) * np.radians(inc_deg)) @ g
    g *= (np.linalg.norm(h) + mag_uT) / np.linalg.norm(g)
    mb, ref = run.mag_b, run.reference
    j = np.clip(np.searchsorted(ref.t_s, mb.t_s - 1e-9), 0, len(ref.t_s) - 1)
    field = mb.field_b_uT + np.einsum("kji,j->ki", ref.R_nb[j], g - h)
    return run.replace(mag=MagSamples(mb.t_s, field @ run.R_body_imu), mag_calibration=None)   # back to sensor axes


def row(label: str, values, fmt: str = "{:7.3f}") -> str:
    return f"  {label:34s}" + "".join(fmt.format(v) for v in values)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="+", default=["giant_slalom", "downhill"])
    ap.add_argument("--seeds", type=int, nargs="+", default=list(range(1, 9)))
    ap.add_argument("--solvers", nargs="+", default=["graph_batch", "ekf_rts"])
    ap.add_argument("--outage", type=float, default=0.0, help="outage length (s), 10 s after the motion start")
    ap.add_argument("--no-mag", action="store_true")
    ap.add_argument("--model", action="append", default=[], help="model override key=value (under model:)")
    ap.add_argument("--simulation", action="append", default=[], help="simulation setting key=value")
    ap.add_argument("--time-offset-ms", type=float, default=None,
                    help="the IMU's stamps late against GPS time by this; the run no longer declares synchronous "
                    "clocks, so the offsets are estimated (0: estimated, none injected)")
    ap.add_argument("--mag-offset-ms", type=float, default=0.0,
                    help="with --time-offset-ms: the magnetometer sample stamped t taken at IMU time t + this")
    ap.add_argument("--field-off", type=float, nargs=3, default=None, metavar=("DEC_DEG", "INC_DEG", "MAG_UT"),
                    help="the magnetometer sees the WMM field turned and scaled by these")
    a = ap.parse_args()
    ms = from_mapping(ModelSettings, overrides(a.model), key_path="model")
    sim = from_mapping(SimulationSettings, overrides(a.simulation), key_path="simulation")
    print(f"{'':36s}" + "".join(f"{k:>7s}" for k in ERROR_KEYS))
    for scen in a.scenarios:
        evs = {n: [] for n in a.solvers}
        in_outage = {n: [] for n in a.solvers}
        wall = {n: 0.0 for n in a.solvers}
        offsets = {n: [] for n in a.solvers}
        for seed in a.seeds:
            run = simulate(scen, seed=seed, settings=sim)
            if a.field_off is not None and run.mag is not None:
                run = field_off_wmm(run, *a.field_off)
            if a.time_offset_ms is not None:
                run = clock_offsets(run, a.time_offset_ms * 1e-3, a.mag_offset_ms * 1e-3)
            if a.no_mag:
                run = run.replace(mag=None, mag_model=None, mag_calibration=None)
            windows = ()
            if a.outage > 0:
                t0 = run.motion_start_s + 10.0
                windows = (OutageWindow(t0, t0 + a.outage),)
                kept, withheld = apply_outages(run.gnss, windows)
                run = run.replace(gnss=kept, gnss_withheld=withheld, outages=windows)
            problem = prepare_problem(run, ms)
            for name in a.solvers:
                t0 = time.perf_counter()
                out = solver_function(name)(problem, settings_class(name)())
                wall[name] += time.perf_counter() - t0
                cal = out.stats.calibration
                if cal.time_offset_gnss_s is not None:
                    offsets[name].append((1e3 * (cal.time_offset_gnss_s - (a.time_offset_ms or 0.0) * 1e-3),
                                          1e3 * cal.time_offset_gnss_sigma_s))
                ev = evaluate(out.trajectory, run.reference, motion_window=(run.motion_start_s, run.motion_end_s),
                              windows=windows, estimate_boresight=False)
                evs[name].append(ev)
                if windows:
                    in_outage[name].append([ev.metrics["outage_max"][k] for k in ERROR_KEYS])
        print(f"\n{scen}, seeds {a.seeds[0]}..{a.seeds[-1]} ({len(a.seeds)} runs)"
              f"{', no magnetometer' if a.no_mag else ''}{f', {a.outage:g} s outage' if a.outage else ''}")
        first = None
        for name in a.solvers:
            p = pool(evs[name])
            mx = np.max([[ev.metrics["max"][k] for k in ERROR_KEYS] for ev in evs[name]], axis=0)
            print(row(f"{name} RMS", p.rms))
            print(row(f"{name} MAX", mx))
            if in_outage[name]:
                print(row(f"{name} MAX inside the outage", np.max(in_outage[name], axis=0)))
            print(row(f"{name} RMS(error/sigma)", p.norm_rms))
            lo, hi = p.nees_bounds
            print(f"  {name + ' mean NEES':34s}{p.mean_nees:7.2f}   (95 % bounds for {p.runs} runs: "
                  f"[{lo:.2f}, {hi:.2f}] {'inside' if p.nees_in_bounds else 'OUTSIDE'}); "
                  f"{wall[name] / len(a.seeds):.2f} s per run")
            if offsets[name]:
                e = np.array(offsets[name])
                print(f"  {name + ' IMU-GNSS offset error':34s} RMS {np.sqrt(np.mean(e[:, 0]**2)):.2f} ms, max "
                      f"{np.abs(e[:, 0]).max():.2f} ms, mean σ {e[:, 1].mean():.2f} ms, RMS(error/σ) "
                      f"{np.sqrt(np.mean((e[:, 0] / e[:, 1])**2)):.2f}")
            if first is None:
                first = p.rms
            else:
                print(row(f"{name} RMS / {a.solvers[0]} RMS", p.rms / first))


if __name__ == "__main__":
    main()
