"""Accuracy of ekf_forward and ekf_rts on a seeded simulated run, with and without a GNSS outage.

Prints, over the motion part, RMS and maximum errors of position (N, E, D), velocity (N, E, D) and attitude
(φ_n N, E, D and roll, pitch, heading), RMS(error/σ) of the 9 cov_nav components, and the maxima inside an
outage of ``--outage-s`` seconds starting ``--outage-after-s`` after the start of motion. Usage:

    /work/main/.venv/bin/python scripts/ekf_accuracy.py [--seed 1] [--scenario giant_slalom] [--no-mag]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from skinav_graph.data import OutageWindow, apply_outages  # noqa: E402
from skinav_graph.ekf import EkfSettings, solve  # noqa: E402
from skinav_graph.rotations import attitude_error_n, euler_from_R, wrap_angle  # noqa: E402
from skinav_graph.sim import simulate  # noqa: E402


def errors(run, traj):
    ref = run.reference
    e_euler = wrap_angle(euler_from_R(traj.R_nb) - euler_from_R(ref.R_nb))
    return (np.hstack([traj.pos_n - ref.pos_n, traj.vel_n - ref.vel_n, attitude_error_n(traj.R_nb, ref.R_nb)]),
            e_euler)


def row(label, v, deg):
    out = f"  {label:<14}" + " ".join(f"{x:7.3f}" for x in v[:6])
    return out + " " + " ".join(f"{x:7.3f}" for x in np.degrees(v[6:9] if deg else v[6:9]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--scenario", default="giant_slalom")
    ap.add_argument("--no-mag", action="store_true")
    ap.add_argument("--outage-s", type=float, default=10.0)
    ap.add_argument("--outage-after-s", type=float, default=10.0)
    a = ap.parse_args()
    run = simulate(a.scenario, seed=a.seed)
    settings = EkfSettings(use_magnetometer=not a.no_mag)
    t0 = run.motion_start_s + a.outage_after_s
    window = OutageWindow(t0, t0 + a.outage_s)
    kept, withheld = apply_outages(run.gnss, (window,))
    cases = {"no outage": run, f"{a.outage_s:g} s outage": run.replace(gnss=kept, outages=(window,),
                                                                     gnss_withheld=withheld)}
    t = run.reference.t_s
    motion = (t >= run.motion_start_s) & (t <= run.motion_end_s)
    print(f"{run.name}: motion {run.motion_start_s:.1f}–{run.motion_end_s:.1f} s, magnetometer "
          f"{'off' if a.no_mag else 'on'}; outage [{window.start_s:.1f}, {window.end_s:.1f}) s")
    print("  columns: pos N E D (m), vel N E D (m/s), attitude φ_n N E D (deg); then roll pitch heading (deg)")
    for case, r in cases.items():
        res = solve(r, settings)
        print(f"{case}:")
        for name, traj in res.solutions.items():
            e, ee = errors(run, traj)
            m = motion if case == "no outage" else window.contains(t)
            rms = np.sqrt((e[motion] ** 2).mean(axis=0))
            mx = np.abs(e[m]).max(axis=0)
            z = np.sqrt(((e[motion] / traj.sigma_nav[motion]) ** 2).mean(axis=0))
            print(f" {name}")
            print(row("RMS", rms, True) + "   rph " + " ".join(f"{x:6.3f}" for x in
                                                           np.degrees(np.sqrt((ee[motion] ** 2).mean(0)))))
            print(row("max" if case == "no outage" else "max in outage", mx, True) + "   rph " +
                  " ".join(f"{x:6.3f}" for x in np.degrees(np.abs(ee[m]).max(0))))
            print(f"  {'RMS(e/σ)':<14}" + " ".join(f"{x:7.2f}" for x in z))


if __name__ == "__main__":
    main()
