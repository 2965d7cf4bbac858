"""Benchmark: time and file size of the Rerun recording of a 4-minute run (24,000 IMU samples, 3 solutions).

The inputs are built here without solvers: a smooth slalom reference at the IMU rate and three solutions
made of it with a known perturbation, full covariances, biases and innovations at realistic rates (GNSS
10 Hz position and velocity, magnetometer 20 Hz), two GNSS outages and 40 gates.

    /work/main/.venv/bin/python scripts/bench_rerun.py [--duration 240] [--repeat 3] [--out FILE.rrd]
"""
from __future__ import annotations

import argparse
import datetime as dt
import tempfile
import time
from pathlib import Path

import numpy as np

from skinav_graph.sensors import profiles as sensors
from skinav_graph.data.samples import Gates, GnssFixes, ImuSamples, OutageWindow, Run, Trajectory, apply_outages
from skinav_graph.nav.earth import LocalFrame
from skinav_graph.nav.rotations import R_from_euler, quat_wxyz_from_R
from skinav_graph.data.solution import Innovations, SolverOutput


def slalom_reference(duration_s: float, rate_hz: float = 100.0) -> Trajectory:
    """A smooth downhill slalom: 15 m/s down a 20° slope, ±8 m turns every 2.5 s, heading along the path."""
    t = np.arange(1, int(duration_s * rate_hz) + 1) / rate_hz
    w = 2 * np.pi / 2.5
    north, east = 15.0 * t, 8.0 * np.sin(w * t)
    vn, ve = np.full_like(t, 15.0), 8.0 * w * np.cos(w * t)
    down, vd = 15.0 * np.tan(np.radians(20.0)) * t, np.full_like(t, 15.0 * np.tan(np.radians(20.0)))
    roll = np.radians(40.0) * np.sin(w * t)
    R = R_from_euler(np.column_stack([roll, np.full_like(t, np.radians(-20.0)), np.arctan2(ve, vn)]))
    return Trajectory(t, np.column_stack([north, east, down]), np.column_stack([vn, ve, vd]), quat_wxyz_from_R(R),
                      accel_bias_b=np.tile([0.02, -0.01, 0.03], (len(t), 1)),
                      gyro_bias_b=np.tile(np.radians([0.5, -0.3, 0.2]), (len(t), 1)))


def perturbed(ref: Trajectory, rng, scale: float) -> Trajectory:
    """The reference with a slowly varying error and a full covariance of matching size."""
    n, t = len(ref), ref.t_s
    dp = scale * np.column_stack([np.sin(t / 7.0), np.cos(t / 11.0), 0.5 * np.sin(t / 5.0)])
    sig = scale * (1.0 + 0.5 * np.sin(t / 13.0) ** 2)
    A = rng.normal(size=(9, 9)) * 0.1 + np.eye(9)
    base = A @ A.T / 9.0
    cov = base[None] * np.concatenate([np.ones(6), np.full(3, 1e-4)])[None, :, None] * sig[:, None, None] ** 2
    R = R_from_euler(np.radians([1.0, -0.5, 2.0]) * scale) @ ref.R_nb
    return Trajectory(t, ref.pos_n + dp, ref.vel_n + 0.1 * dp, quat_wxyz_from_R(R), cov,
                      ref.accel_bias_b + 0.005, ref.gyro_bias_b + 1e-4, np.full((n, 6), 0.01))


def innovations(kind: str, t_s: np.ndarray, rng, sigma: float) -> Innovations:
    m = len(t_s)
    res = rng.normal(size=(m, 3)) * sigma
    return Innovations(kind, t_s, res, np.full((m, 3), sigma), (res ** 2).sum(1) / sigma ** 2,
                       rng.random(m) > 0.02)


def bench_inputs(duration_s: float = 240.0, seed: int = 1) -> tuple[Run, dict[str, SolverOutput]]:
    rng = np.random.default_rng(seed)
    frame = LocalFrame(46.3, 7.48, 2200.0)
    ref = slalom_reference(duration_s)
    n = len(ref)
    imu = ImuSamples(ref.t_s, np.tile([0.0, 0.0, -9.81], (n, 1)), np.zeros((n, 3)))
    tg = ref.t_s[9::10]                          # 10 Hz GNSS
    pg = ref.pos_n[9::10] + rng.normal(size=(len(tg), 3)) * 0.3
    lat, lon, h = frame.to_geodetic(pg)
    gnss_all = GnssFixes(tg, lat, lon, h, np.tile([0.3, 0.3, 0.6], (len(tg), 1)), np.full(len(tg), 2),
                         ref.vel_n[9::10], np.full((len(tg), 3), 0.1), np.full(len(tg), 9))
    outages = (OutageWindow(60.0, 70.0), OutageWindow(150.0, 165.0))
    gnss, withheld = apply_outages(gnss_all, outages)
    gate_idx = np.arange(125, n, n // 40)[:40]
    gates = Gates(tuple(f"G{i + 1}" for i in range(len(gate_idx))), ref.pos_n[gate_idx] + [0.0, 1.5, 0.0])
    run = Run(name="bench_slalom", frame=frame, imu=imu, gnss=gnss,
              imu_model=sensors.imu_model(sensors.IMU_PROFILES["mti_class"]),
              gnss_model=sensors.gnss_model(sensors.GNSS_PROFILES["l1_float"]), reference=ref, gates=gates,
              outages=outages, gnss_withheld=withheld, motion_start_s=5.0, motion_end_s=duration_s - 5.0,
              date=dt.date(2026, 2, 15))
    tm = ref.t_s[4::5]                           # 20 Hz magnetometer
    inn = (innovations("gnss_pos", gnss.t_s, rng, 0.3), innovations("gnss_vel", gnss.t_s, rng, 0.1),
           innovations("mag", tm, rng, 0.5))
    outputs = {"ekf_rts": SolverOutput("ekf_rts", {"ekf_forward": perturbed(ref, rng, 0.5),
                                                   "ekf_rts": perturbed(ref, rng, 0.3)}, "ekf_rts", inn),
               "graph_batch": SolverOutput("graph_batch", {"graph_batch": perturbed(ref, rng, 0.25)}, "graph_batch",
                                           inn[:2])}
    return run, outputs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=240.0, help="run length in seconds (100 Hz IMU)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", help="keep the recording here (default: a temporary folder)")
    args = ap.parse_args()
    from skinav_graph.viz.recording import write_recording

    t0 = time.perf_counter()
    run, outputs = bench_inputs(args.duration)
    n_sol = sum(len(o.solutions) for o in outputs.values())
    print(f"inputs: {len(run.imu)} IMU samples, {n_sol} solutions + reference, {len(run.gnss)} GNSS fixes, "
          f"built in {time.perf_counter() - t0:.2f} s")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(args.out) if args.out else Path(tmp) / "bench.rrd"
        times = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            write_recording(path, run, outputs, {})
            times.append(time.perf_counter() - t0)
        size = path.stat().st_size
    print(f"write_recording: best {min(times):.2f} s, median {float(np.median(times)):.2f} s over {args.repeat} runs")
    print(f"file size: {size / 1e6:.1f} MB ({size / len(run.imu):.0f} bytes per IMU sample)")


if __name__ == "__main__":
    main()
