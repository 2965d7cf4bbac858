"""Benchmark of the factor-graph solvers: wall and CPU time per stage, real-time factor, peak memory.

    python scripts/bench_graph.py                 # a simulated giant slalom (~4 min) with all three solvers
    python scripts/bench_graph.py --long 1.0      # plus a one-hour recording through graph_fixed_lag (and
                                                  # graph_batch unless --no-long-batch)

The one-hour recording is made with the simulator's own machinery (quintic-spline truth, exact IMU
increments, its IMU / magnetometer / GNSS error synthesis): giant-slalom runs, each followed by a five-minute
"chair lift" back to the start (smooth straight motion up the slope) and the next run's static phase, so the
dynamics stay plausible over the hour. Each measurement runs in a fresh child process, so the reported peak
memory (ru_maxrss of the child, GTSAM's C++ allocations included) belongs to that solver alone.
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from skinav_graph.data.samples import ImuSamples, Run, Trajectory  # noqa: E402
from skinav_graph.nav.earth import LocalFrame, reference_field_n_uT  # noqa: E402
from skinav_graph.solvers.graph import GraphSettings  # noqa: E402
from skinav_graph.problem.problem import prepare_problem  # noqa: E402
from skinav_graph.solvers.registry import solver_function  # noqa: E402
from skinav_graph.nav.rotations import attitude_error_n, quat_wxyz_from_R  # noqa: E402
from skinav_graph.sensors.profiles import GNSS_PROFILES, IMU_PROFILES, MAG_PROFILES, gnss_model, imu_model, mag_model  # noqa: E402
from skinav_graph.sim import SimulationSettings, simulate  # noqa: E402
from skinav_graph.sim.course import design_course, smooth_step  # noqa: E402
from skinav_graph.sim.gnss import synthesize_gnss  # noqa: E402
from skinav_graph.sim.imu import add_imu_errors  # noqa: E402
from skinav_graph.sim.magnetometer import synthesize_mag  # noqa: E402
from skinav_graph.sim.simulate import PLANS, random_streams  # noqa: E402
from skinav_graph.sim.truth import TruthTrajectory, imu_increments, rates_from_increments  # noqa: E402


def long_run(hours: float = 1.0, seed: int = 0, static_s: float = 60.0, lift_s: float = 300.0) -> Run:
    """A recording of ``hours`` of giant-slalom runs and lift rides (see the module docstring)."""
    rate = 100.0
    plan, _ = PLANS["giant_slalom"]
    run_s = static_s + plan.motion_s + 10.0
    t_run = np.arange(int(round(run_s * rate)) + 1) / rate
    d = design_course(plan, t_run, static_s, 160.0)
    t_lift = np.arange(1, int(round(lift_s * rate)) + 1) / rate
    u = smooth_step(t_lift / lift_s)[:, None]
    cycle_s = run_s + lift_s
    n_cycles = int(np.ceil(hours * 3600.0 / cycle_s))
    ts, ps, es = [], [], []
    t0, heading_turns = 0.0, 0.0
    for c in range(n_cycles):
        e_run = d.euler_rad.copy()
        e_run[:, 2] += heading_turns
        ts.append(t0 + t_run if c == 0 else t0 + t_run[1:])
        ps.append(d.pos_n if c == 0 else d.pos_n[1:])
        es.append(e_run if c == 0 else e_run[1:])
        # the lift: back to the start, turning to the start attitude (heading the short way round)
        e_end, e_start = e_run[-1], d.euler_rad[0].copy()
        k = np.round((e_end[2] - e_start[2]) / (2 * np.pi))
        e_start[2] += 2 * np.pi * k
        heading_turns = 2 * np.pi * k
        ts.append(t0 + run_s + t_lift)
        ps.append(d.pos_n[-1] + (d.pos_n[0] - d.pos_n[-1]) * u)
        es.append(e_end + (e_start - e_end) * u)
        t0 += cycle_s
    t_grid = np.concatenate(ts)
    keep = t_grid <= hours * 3600.0 + 1e-9
    t_grid = t_grid[keep]
    frame = LocalFrame(46.30, 7.48, 2200.0)
    truth = TruthTrajectory(frame, t_grid, np.concatenate(ps)[keep], np.concatenate(es)[keep])
    dtheta, dv = imu_increments(truth, t_grid, 1)
    dt = np.concatenate([[t_grid[1] - t_grid[0]], np.diff(t_grid)])
    f_b, w_b = rates_from_increments(dtheta, dv, dt)
    rng = random_streams(seed)
    imu_m = imu_model(IMU_PROFILES["mti_class"])
    vel = truth.vel_n(t_grid)
    err = add_imu_errors(imu_m, f_b, w_b, np.linalg.norm(vel, axis=1), rng)
    imu = ImuSamples(t_grid, err["accel"]["measured"], err["gyro"]["measured"])
    gnss_m = gnss_model(GNSS_PROFILES["l1_float"])
    gnss, _ = synthesize_gnss(gnss_m, truth, frame, np.array([-0.15, 0.0, -0.35]), 2, True, rng)
    mag_m = mag_model(MAG_PROFILES["mti_mag"])
    date = SimulationSettings().date
    import datetime as dt_
    day = dt_.date.fromisoformat(date)
    field = reference_field_n_uT(frame.lat0_deg, frame.lon0_deg, frame.h0_m, day)
    mag, cal, _ = synthesize_mag(mag_m, truth, field, np.eye(3), (static_s, t_grid[-1]), True, rng)
    ref = Trajectory(t_grid, truth.pos_n(t_grid), vel, quat_wxyz_from_R(truth.R_nb(t_grid)),
                     accel_bias_b=err["accel"]["bias"], gyro_bias_b=err["gyro"]["bias"])
    return Run(name=f"long_{hours:g}h", frame=frame, imu=imu, gnss=gnss, imu_model=imu_m, gnss_model=gnss_m,
               mag=mag, mag_model=mag_m, mag_calibration=cal, lever_arm_b_m=np.array([-0.15, 0.0, -0.35]),
               reference=ref, motion_start_s=static_s, motion_end_s=float(t_grid[-1]), date=day)


def _child(conn, name: str, run: Run, settings: GraphSettings):
    c0 = time.process_time()
    w0 = time.perf_counter()
    out = solver_function(name)(prepare_problem(run), settings)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    traj = out.trajectory
    ref = run.reference
    t = ref.t_s
    m = t >= (run.motion_start_s or t[0])
    e = np.concatenate([traj.pos_n - ref.pos_n, traj.vel_n - ref.vel_n,
                        np.degrees(attitude_error_n(traj.R_nb, ref.R_nb))], axis=1)[m]
    conn.send(dict(wall=wall, cpu=cpu, timings=out.timings_s, rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                   rms=np.sqrt((e**2).mean(axis=0)), max=np.abs(e).max(axis=0), details=out.stats.details))
    conn.close()


def measure(name: str, run: Run, settings: GraphSettings) -> dict:
    parent, child = mp.Pipe()
    p = mp.get_context("fork").Process(target=_child, args=(child, name, run, settings))
    p.start()
    res = parent.recv()
    p.join()
    return res


def report(title: str, name: str, run: Run, res: dict) -> None:
    dur = run.imu.t_s[-1] - run.imu.t_s[0]
    stages = ", ".join(f"{k} {v:.2f}" for k, v in res["timings"].items())
    print(f"{title:10s} {name:16s} wall {res['wall']:6.2f} s  cpu {res['cpu']:6.2f} s  real-time x{dur / res['wall']:6.0f}"
          f"  peak RSS {res['rss_mb']:6.0f} MB")
    print(f"{'':28s}stages (s): {stages}")
    r, mx = res["rms"], res["max"]
    print(f"{'':28s}RMS pos {np.round(r[0:3], 3)} m  vel {np.round(r[3:6], 3)} m/s  att {np.round(r[6:9], 3)} deg")
    print(f"{'':28s}MAX pos {np.round(mx[0:3], 3)} m  vel {np.round(mx[3:6], 3)} m/s  att {np.round(mx[6:9], 3)} deg")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--long", type=float, default=0.0, help="also a recording of this many hours")
    ap.add_argument("--no-long-batch", action="store_true", help="skip graph_batch on the long recording")
    args = ap.parse_args()
    s = GraphSettings()
    run = simulate("giant_slalom", seed=args.seed)
    dur = run.imu.t_s[-1]
    print(f"giant_slalom seed {args.seed}: {dur:.0f} s, {len(run.imu)} IMU samples, {len(run.gnss)} GNSS fixes, "
          f"{len(run.mag.t_s)} magnetometer samples; keyframes every {s.keyframe_interval_s} s")
    for name in ("graph_batch", "graph_isam2", "graph_fixed_lag"):
        report("4-min run", name, run, measure(name, run, s))
    if args.long > 0:
        w0 = time.perf_counter()
        lr = long_run(args.long, seed=args.seed)
        print(f"\nlong recording: {lr.imu.t_s[-1]:.0f} s, {len(lr.imu)} IMU samples, {len(lr.gnss)} GNSS fixes "
              f"(made in {time.perf_counter() - w0:.1f} s)")
        names = ["graph_fixed_lag"] + ([] if args.no_long_batch else ["graph_batch"])
        for name in names:
            res = measure(name, lr, s)
            report(f"{args.long:g} h", name, lr, res)
            if name == "graph_fixed_lag":
                print(f"{'':28s}chunks {res['details'].get('chunks')} of {s.chunk_s:g} s + {s.fixed_lag_s:g} s lag")


if __name__ == "__main__":
    main()
