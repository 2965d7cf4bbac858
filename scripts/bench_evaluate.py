"""Benchmark of the evaluation core on a full-rate run: prints wall times.

    PYTHONPATH=. /work/main/.venv/bin/python scripts/bench_evaluate.py [duration_s]

Builds a closed-form ski-like reference at 100 Hz, a solution with correlated errors and a full 9x9
covariance per sample, and times evaluate() (with and without the time-offset search and boresight),
evaluate_points() at 1 Hz, course_kinematics() and gate_splits().
"""
from __future__ import annotations

import sys
import time

import numpy as np

from skinav_graph.data.samples import Gates, OutageWindow, Trajectory
from skinav_graph.evaluate import course_kinematics, evaluate, evaluate_points, gate_splits
from skinav_graph.nav.rotations import R_from_euler, exp_so3, quat_wxyz_from_R


def _truth(t):
    w = 2 * np.pi / 2.5
    pos = np.column_stack([15.0 * t, 6.0 * np.sin(w * t), 4.5 * t])
    vel = np.column_stack([np.full_like(t, 15.0), 6.0 * w * np.cos(w * t), np.full_like(t, 4.5)])
    rph = np.column_stack([0.8 * np.sin(w * t), -0.25 + 0 * t, np.arctan2(vel[:, 1], vel[:, 0])])
    return pos, vel, R_from_euler(rph)


def _timed(label, fn, repeat=3):
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    print(f"{label:<48s} {best * 1e3:9.1f} ms")
    return out


def main() -> None:
    duration = float(sys.argv[1]) if len(sys.argv) > 1 else 600.0
    rng = np.random.default_rng(0)
    t = np.arange(0.0, duration, 0.01)
    n = len(t)
    pos, vel, R = _truth(t)
    ref = Trajectory(t, pos, vel, quat_wxyz_from_R(R))
    A = rng.normal(size=(n, 9, 9)) * 0.05
    P = A @ np.swapaxes(A, 1, 2) + np.eye(9) * 1e-4
    d = (np.linalg.cholesky(P) @ rng.normal(size=(n, 9, 1)))[..., 0]
    sol = Trajectory(t + 0.003, pos - d[:, :3], vel - d[:, 3:6],
                     quat_wxyz_from_R(np.swapaxes(exp_so3(d[:, 6:]), 1, 2) @ R), P)
    windows = (OutageWindow(100.0, 105.0), OutageWindow(200.0, 210.0))
    print(f"{n} samples ({duration:.0f} s at 100 Hz), full 9x9 covariance")
    _timed("evaluate (boresight, cubic)", lambda: evaluate(sol, ref, windows=windows))
    _timed("evaluate (no boresight, linear)", lambda: evaluate(sol, ref, estimate_boresight=False,
                                                               interpolation="linear"))
    ev = _timed("evaluate (boresight + time offset)", lambda: evaluate(sol, ref, estimate_time_offset=True))
    print(f"  estimated time offset {ev.metrics['time_offset_s'] * 1e3:.3f} ms (true 3.000 ms), "
          f"NEES {ev.metrics['nees']['mean']:.2f}")
    tp = np.arange(0.5, duration - 1.0, 1.0)
    _timed("evaluate_points (1 Hz, lever arm)", lambda: evaluate_points(sol, tp, _truth(tp)[0],
                                                                       lever_arm_b_m=[0.0, 0.0, -0.5]))
    _timed("course_kinematics", lambda: course_kinematics(ref, smooth_s=0.1))
    gates = Gates(tuple(f"g{i}" for i in range(40)),
                  np.column_stack([np.linspace(50, 15 * duration - 50, 40), np.zeros(40), np.zeros(40)]))
    _timed("gate_splits (40 gates)", lambda: gate_splits(ref, gates))


if __name__ == "__main__":
    main()
