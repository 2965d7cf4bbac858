"""What the index says about one run, from a trajectory or a bare GNSS track (pure core)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...data.samples import Gates, Trajectory


@dataclass(frozen=True)
class RunFacts:
    start_s: float             # push-off, on the clock of the samples given
    duration_s: float
    vertical_drop_m: float     # height at the start minus height at the end
    top_speed_mps: float       # 3-D where the vertical velocity is known, else horizontal; over 1 s
    distance_m: float          # along the path
    gate_time_s: float         # first to last gate crossed (NaN without gates or crossings)
    gates_crossed: int

    def to_dict(self) -> dict:
        return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in self.__dict__.items()}


def run_facts(t_s: np.ndarray, pos_n: np.ndarray, vel_n: np.ndarray | None = None, *,
              speed_mps: np.ndarray | None = None, start_s: float | None = None, end_s: float | None = None,
              gates: Gates | None = None, speed_window_s: float = 1.0) -> RunFacts:
    """Facts of the part of a track between ``start_s`` and ``end_s`` (default: all of it). The speed is the
    norm of ``vel_n`` (NaN vertical components count as 0), else ``speed_mps``, else differenced positions."""
    t = np.asarray(t_s, float)
    p = np.asarray(pos_n, float)
    a = t[0] if start_s is None else start_s
    b = t[-1] if end_s is None else end_s
    m = (t >= a) & (t <= b)
    if m.sum() < 2:
        return RunFacts(float(a), float(b - a), float("nan"), float("nan"), float("nan"), float("nan"), 0)
    t, p = t[m], p[m]
    if vel_n is not None:
        v = np.asarray(vel_n, float)[m]
        speed = np.linalg.norm(np.nan_to_num(v), axis=1)
    elif speed_mps is not None:
        speed = np.asarray(speed_mps, float)[m]
    else:
        step = np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(t)
        speed = np.concatenate([step[:1], step])
    # top speed over a window: one noisy sample is no top speed
    c = np.concatenate([[0.0], np.cumsum(speed)])
    lo = np.searchsorted(t, t - speed_window_s / 2, "left")
    hi = np.searchsorted(t, t + speed_window_s / 2, "right")
    top = float(np.max((c[hi] - c[lo]) / np.maximum(hi - lo, 1)))
    dist = float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())
    gate_time, crossed = float("nan"), 0
    if gates is not None and len(gates):
        # lazy import: +55 ms of import time, paid only when this runs
        from ...evaluate.course import gate_splits
        vel = np.asarray(vel_n, float)[m] if vel_n is not None else np.gradient(p, t, axis=0)
        traj = Trajectory(t, p, np.nan_to_num(vel), np.tile([1.0, 0.0, 0.0, 0.0], (len(t), 1)))
        ts = gate_splits(traj, gates).t_s
        ok = np.isfinite(ts)
        crossed = int(ok.sum())
        if crossed >= 2:
            gate_time = float(ts[ok][-1] - ts[ok][0])
    return RunFacts(float(t[0]), float(t[-1] - t[0]), float(p[-1, 2] - p[0, 2]), top, dist, gate_time, crossed)


__all__ = ["RunFacts", "run_facts"]
