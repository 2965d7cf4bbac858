"""Course metrics for coaches: split times and speeds at gate lines, speed along the course, turn radius,
g-load and lean angle.

Inputs: only a trajectory's positions and velocities (``pos_n``, ``vel_n``), never its attitude or the IMU,
so the same functions apply to a reference and to any solution and their results can be compared. The
acceleration is the time derivative of ``vel_n`` (optionally smoothed); g-load and lean come from the
specific force a − g it implies (what the skier's body balances), not from the roll of a torso-worn IMU.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..data.samples import Gates, Trajectory
from ..core.errors import DataError
from ..nav.signals import moving_mean
from .metrics import json_float

STANDARD_GRAVITY_MPS2 = 9.80665
_STRAIGHT_CURVATURE_PER_M = 1e-9     # below this (radius > 1e9 m, round-off on a straight line): straight
_MIN_LEAN_G_LOAD = 0.3               # below this (in the air) the specific force has no direction to lean along


def path_distance_m(pos_n: np.ndarray, *, horizontal: bool = False) -> np.ndarray:
    """(..., N) cumulative distance along the path from the first sample (3D, or horizontal N-E only)."""
    p = np.asarray(pos_n, float)
    d2 = sum(np.diff(p[..., c], axis=-1) ** 2 for c in range(2 if horizontal else 3))     # by components
    d = np.sqrt(d2)
    return np.concatenate([np.zeros(d.shape[:-1] + (1,)), np.cumsum(d, axis=-1)], axis=-1)


def course_directions_ne(gate_pos_n: np.ndarray) -> np.ndarray:
    """(G, 2) unit horizontal course directions (N, E) at each gate from the gate sequence: central
    differences (previous gate to next gate, which averages out the left/right zig-zag of a slalom); the first
    and last gate take their neighbour's direction (the line through the only two gates when there are two).
    The same gate lines then serve every trajectory scored."""
    g = np.asarray(gate_pos_n, float)[:, :2]
    if len(g) < 2:
        raise DataError("course directions from gates need at least 2 gates; pass directions for a single gate")
    d = np.empty_like(g)
    if len(g) == 2:
        d[:] = g[1] - g[0]
    else:
        d[1:-1] = g[2:] - g[:-2]
        d[0], d[-1] = d[1], d[-2]
    n = np.linalg.norm(d, axis=1)
    if (n < 1e-9).any():
        raise DataError(f"gates: coincident neighbours leave no course direction at gate {int(np.argmin(n))}")
    return d / n[:, None]


@dataclass(frozen=True, eq=False)
class GateSplits:
    """Crossings of the gate lines (NaN where a line was not crossed).

    ``t_s`` crossing time; ``split_s`` time since the first crossed gate; ``section_s`` time since the
    previous gate; ``speed_mps`` 3-D speed |v| at the crossing; ``lateral_m`` where on the line the skier crossed,
    relative to the gate (positive to the right of the course direction); ``directions_ne`` the course
    direction each line is perpendicular to.
    """

    names: tuple[str, ...]
    t_s: np.ndarray
    split_s: np.ndarray
    section_s: np.ndarray
    speed_mps: np.ndarray
    lateral_m: np.ndarray
    directions_ne: np.ndarray

    def to_dict(self) -> dict:
        """{"gates": [{"name", "t_s", "split_s", "section_s", "speed_mps", "lateral_m"}, ...]}, NaN if not crossed."""
        return {"gates": [{"name": n, "t_s": json_float(t), "split_s": json_float(s), "section_s": json_float(c),
                           "speed_mps": json_float(v), "lateral_m": json_float(l)}
                          for n, t, s, c, v, l in zip(self.names, self.t_s, self.split_s, self.section_s,
                                                      self.speed_mps, self.lateral_m)]}


def gate_splits(traj: Trajectory, gates: Gates, *, directions_ne: np.ndarray | None = None,
                max_lateral_m: float | None = None) -> GateSplits:
    """Times the trajectory crosses the line through each gate perpendicular to the local course direction.

    A crossing is a sign change of (p_NE − gate_NE)·u from behind to ahead of the line (u the course
    direction), interpolated linearly between samples. Gates are taken in order: each crossing must follow
    the previous gate's; among several candidates the one nearest the gate wins. ``max_lateral_m`` rejects
    crossings farther than that from the gate. Directions default to :func:`course_directions_ne`; with a
    single gate, to the trajectory's horizontal direction of travel nearest the gate.
    """
    G = len(gates)
    t, p = traj.t_s, traj.pos_n[:, :2]
    speed = np.linalg.norm(traj.vel_n, axis=1)
    g = gates.pos_n[:, :2]
    if directions_ne is None:
        if G >= 2:
            u_all = course_directions_ne(gates.pos_n)
        else:
            k = int(np.argmin(np.linalg.norm(p - g[0], axis=1)))
            v = traj.vel_n[k, :2]
            if np.linalg.norm(v) < 1e-6:
                raise DataError("gate_splits: the trajectory is at rest nearest the gate; pass directions_ne")
            u_all = (v / np.linalg.norm(v))[None, :]
    else:
        u_all = np.asarray(directions_ne, float)
        if u_all.shape != (G, 2):
            raise DataError(f"directions_ne: expected shape ({G}, 2), got {u_all.shape}")
        u_all = u_all / np.linalg.norm(u_all, axis=1, keepdims=True)
    t_cross = np.full(G, np.nan)
    v_cross = np.full(G, np.nan)
    lateral = np.full(G, np.nan)
    t_prev = -np.inf
    for i in range(G):
        u = u_all[i]
        r = np.array([-u[1], u[0]])           # right of the course direction (N-E plane, viewed from above)
        s = (p - g[i]) @ u
        k = np.flatnonzero((s[:-1] < 0) & (s[1:] >= 0))
        if k.size == 0:
            continue
        frac = -s[k] / (s[k + 1] - s[k])
        tc = t[k] + frac * (t[k + 1] - t[k])
        lat = ((p[k] + frac[:, None] * (p[k + 1] - p[k])) - g[i]) @ r
        ok = tc > t_prev
        if max_lateral_m is not None:
            ok &= np.abs(lat) <= max_lateral_m
        if not ok.any():
            continue
        j = np.flatnonzero(ok)[np.argmin(np.abs(lat[ok]))]
        t_cross[i], lateral[i] = tc[j], lat[j]
        v_cross[i] = speed[k[j]] + frac[j] * (speed[k[j] + 1] - speed[k[j]])
        t_prev = tc[j]
    crossed = np.isfinite(t_cross)
    split = t_cross - (t_cross[crossed][0] if crossed.any() else np.nan)
    section = np.concatenate([[np.nan], np.diff(t_cross)])
    return GateSplits(gates.names, t_cross, split, section, v_cross, lateral, u_all)


@dataclass(frozen=True, eq=False)
class CourseKinematics:
    """Per-sample course quantities of a trajectory (see the module docstring for the inputs used).

    ``distance_m`` along the 3D path; ``speed_mps`` the 3-D speed |v|; ``ground_speed_mps`` the horizontal
    speed |v_NE| (what GPX and map tools call speed); ``accel_n`` dv/dt; ``specific_force_n`` a − g;
    ``g_load`` |a − g| / g0 (1 at rest); ``turn_radius_m`` |v|³/|v × a| of the 3D path (inf when straight);
    ``lean_deg`` the angle of the specific force from the vertical, in the plane across the horizontal
    direction of travel, positive leaning right (NaN in the air, below 0.3 g); ``curvature_h_per_m`` the signed curvature of the horizontal
    path, positive turning right (clockwise seen from above). NaN where slower than the minimum speed.
    """

    t_s: np.ndarray
    distance_m: np.ndarray
    speed_mps: np.ndarray
    accel_n: np.ndarray
    specific_force_n: np.ndarray
    g_load: np.ndarray
    turn_radius_m: np.ndarray
    lean_deg: np.ndarray
    ground_speed_mps: np.ndarray | None = None
    curvature_h_per_m: np.ndarray | None = None

    def speed_at_distance(self, distance_m) -> np.ndarray:
        """3-D speed (m/s) at given distances along the course (speed along the course)."""
        return np.interp(distance_m, self.distance_m, self.speed_mps)


def smoothing_size(t_s: np.ndarray, smooth_s: float) -> int:
    """Odd number of samples of a centred ``smooth_s`` window (1: no smoothing)."""
    if smooth_s <= 0 or len(t_s) < 2:
        return 1
    return max(int(round(smooth_s / float(np.median(np.diff(t_s))))), 1) | 1


def kinematics_arrays(t_s: np.ndarray, vel_n: np.ndarray, *, smooth_s: float = 0.0,
                      gravity_n: np.ndarray | None = None, min_speed_mps: float = 1.0,
                      vectors: bool = True) -> dict[str, np.ndarray]:
    """The per-sample quantities of :class:`CourseKinematics` (but distance) from velocities ``(..., N, 3)``:
    leading axes are independent trajectories on the same times (e.g. error draws), all computed at once.
    ``vectors=False`` leaves out ``accel_n`` and ``specific_force_n`` (the turn analysis needs only the scalars).

    Computed component by component on (..., N) arrays: on the error draws' (K, N, 3) that is 1.5–2x faster than
    whole-vector operations (np.cross, norm), with the same arithmetic per sample; a velocity laid out component
    by component in memory (:func:`~skinav_graph.evaluate.turns.error_draws`) makes every component contiguous."""
    t = np.asarray(t_s, float)
    v = np.asarray(vel_n, float)
    size = smoothing_size(t, smooth_s)
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    a = []
    for vc in (vx, vy, vz):
        ac = np.gradient(vc, t, axis=-1, edge_order=2)
        a.append(moving_mean(ac, size, axis=-1) if size > 1 else ac)
    ax, ay, az = a
    g = (np.array([0.0, 0.0, STANDARD_GRAVITY_MPS2]) if gravity_n is None else np.asarray(gravity_n, float))
    fx, fy, fz = ax - g[..., 0], ay - g[..., 1], az - g[..., 2]
    speed = np.sqrt(vx * vx + vy * vy + vz * vz)
    slow = speed < min_speed_mps
    v_h = np.hypot(vx, vy)
    with np.errstate(divide="ignore", invalid="ignore"):
        cx = vy * az - vz * ay                       # |v × a| by components
        cy = vz * ax - vx * az
        cz = vx * ay - vy * ax
        curvature = np.sqrt(cx * cx + cy * cy + cz * cz) / speed ** 3
        radius = np.where(curvature > _STRAIGHT_CURVATURE_PER_M, 1.0 / curvature, np.inf)
        kappa_h = cz / v_h ** 3
        f_right = (fy * vx - fx * vy) / v_h          # f · (right of travel)
    radius[slow] = np.nan
    lean = np.degrees(np.arctan2(f_right, -fz))
    slow_h = (v_h < min_speed_mps) | slow
    g_load = np.sqrt(fx * fx + fy * fy + fz * fz) / STANDARD_GRAVITY_MPS2
    lean[slow_h | (g_load < _MIN_LEAN_G_LOAD)] = np.nan
    kappa_h[slow_h] = np.nan
    out = {"speed_mps": speed, "ground_speed_mps": v_h, "g_load": g_load, "turn_radius_m": radius,
           "lean_deg": lean, "curvature_h_per_m": kappa_h}
    if vectors:
        out["accel_n"] = np.stack([ax, ay, az], axis=-1)
        out["specific_force_n"] = np.stack([fx, fy, fz], axis=-1)
    return out


def course_kinematics(traj: Trajectory, *, smooth_s: float = 0.0, gravity_n: np.ndarray | None = None,
                      min_speed_mps: float = 1.0) -> CourseKinematics:
    """Speed, distance, acceleration, g-load, turn radius and lean of ``traj`` (reference or solution).

    ``smooth_s`` > 0 averages the acceleration over a centred window of that length (differentiated noisy
    velocities); ``gravity_n`` is (3,) or (N, 3) (default: standard gravity straight down; pass
    ``LocalFrame.gravity_n(pos_n)`` for normal gravity).
    """
    t, v = traj.t_s, traj.vel_n
    if len(t) < 3:
        raise DataError("course kinematics need at least 3 samples")
    k = kinematics_arrays(t, v, smooth_s=smooth_s, gravity_n=gravity_n, min_speed_mps=min_speed_mps)
    return CourseKinematics(t, path_distance_m(traj.pos_n), k["speed_mps"], k["accel_n"], k["specific_force_n"],
                            k["g_load"], k["turn_radius_m"], k["lean_deg"], k["ground_speed_mps"],
                            k["curvature_h_per_m"])
