"""Turn-by-turn and section analysis for coaches, with 1-sigma from the solution's covariance.

Inputs are a trajectory's positions and velocities (``pos_n``, ``vel_n``) and, for σ, its ``cov_nav``; the
gates for sections. Pure core: no file I/O, no plotting.

Turn cycles (the rule)
    The signed curvature of the horizontal path κ = (v_N a_E − v_E a_N) / |v_NE|³ (positive turning right, seen
    from above; the acceleration averaged over ``smooth_s`` first) changes sign between two turns, at the
    edge change. A new turn direction is *established* when |κ| exceeds 1 / ``switch_radius_m`` with the
    opposite sign to the current one (the hysteresis: wiggles of κ about zero on a straight or in a long
    traverse never cut). The cut is the middle of the transition before it: from where κ last leaves the
    old direction (|κ| below 1 / ``transition_radius_m``) to where it enters the new one, interpolated
    between samples — at a quick edge change that is the sign change of κ, after a straight its middle (the
    noise of a nearly straight path moves it little). A turn cycle runs from one cut to the next (its direction is the established
    one), so the start before the first cut and the stop after the last are not cycles. The turning phase
    of a cycle is where the 3-D turn radius is below ``straight_radius_m`` (30 m: Falda-Buscaiot et al.,
    Front. Sports Act. Living 2020), the rest is straight.

Quantities per turn and per section between consecutive gates crossed (``QUANTITIES``)
    time, entry / exit / minimum / maximum 3-D speed, minimum 3-D turn radius, peak g-load |a − g|/g0, peak
    lean |angle of a − g from the vertical across the direction of travel|, path length (3-D), time turning
    and straight, change of the specific mechanical energy e = g0·h + |v|²/2 (J/kg, h up) and its rate (W/kg).

σ by sampling (why not linearised)
    Half of the quantities are extrema, sign-change or gate-crossing times, or depend on the acceleration,
    which the per-sample covariance does not describe; linearising would need the covariance *between*
    samples anyway. So the position/velocity error is drawn ``sigma_draws`` times: at each sample δ = L_k z_k
    with L_k the Cholesky factor of the solution's 6×6 position-velocity covariance (exact marginals, cross
    terms kept; position first, so that position errors come from the slow components only) and z a
    unit first-order Gauss–Markov process in time per component, with correlation times
    ``position_error_correlation_s`` and ``velocity_error_correlation_s`` (the covariance carries no
    correlation in time; these are the stated assumption, checked against the truth by
    ``scripts/turn_accuracy.py``). Every draw is analysed with the cuts and gate crossings re-found near the
    estimate's, and σ is the spread of the draws (seeded: the same input gives the same σ).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..data.samples import Gates, Trajectory
from ..core.errors import ConfigError, DataError
from ..core.settings import setting
from ..nav.signals import ar1
from .course import STANDARD_GRAVITY_MPS2, course_directions_ne, kinematics_arrays, path_distance_m
from .metrics import json_float
from .course import gate_splits

# (key, unit, label) of every quantity of a turn or section, in table order
QUANTITIES: tuple[tuple[str, str, str], ...] = (
    ("time_s", "s", "time"),
    ("entry_speed_mps", "m/s", "entry speed (3-D)"),
    ("exit_speed_mps", "m/s", "exit speed (3-D)"),
    ("min_speed_mps", "m/s", "min speed (3-D)"),
    ("max_speed_mps", "m/s", "max speed (3-D)"),
    ("min_radius_m", "m", "min radius"),
    ("peak_g_load", "g", "peak g-load"),
    ("peak_lean_deg", "deg", "peak lean"),
    ("path_length_m", "m", "path length"),
    ("turning_s", "s", "turning"),
    ("straight_s", "s", "straight"),
    ("energy_change_jpkg", "J/kg", "Δ mech. energy"),
    ("energy_rate_wpkg", "W/kg", "energy rate"),
)
QUANTITY_KEYS = tuple(q[0] for q in QUANTITIES)


@dataclass(frozen=True)
class TurnSettings:
    """How turns are cut and their uncertainty drawn (``evaluation.turns`` in run.yaml)."""

    straight_radius_m: float = setting(30.0, doc="turning phase where the 3-D turn radius is below this, straight "
                                                 "above (Falda-Buscaiot et al. 2020)", unit="m", range=(1.0, 10000.0))
    switch_radius_m: float = setting(400.0, doc="hysteresis of the turn cut: the turn direction changes only once "
                                                "the horizontal radius of the new direction falls below this; the "
                                                "cut is placed in the edge change before it", unit="m",
                                     range=(1.0, 100000.0))
    transition_radius_m: float = setting(1000.0, doc="the cut is the middle of the edge change: from where the "
                                                     "horizontal radius of the old direction last rises above "
                                                     "this to where the new one's falls below it (a straight "
                                                     "between two turns is cut in its middle)", unit="m",
                                         range=(1.0, 1000000.0))
    smooth_s: float = setting(0.3, doc="the acceleration is averaged over this centred window before curvature, "
                                       "g-load and lean (removes ski vibration)", unit="s", range=(0.0, 5.0))
    min_speed_mps: float = setting(3.0, doc="no curvature or lean below this speed", unit="m/s", range=(0.0, 50.0))
    sigma_draws: int = setting(48, doc="σ by sampling: number of draws of the trajectory error (0: no σ)",
                               range=(0, 10000))
    position_error_correlation_s: float = setting(30.0, doc="assumed correlation time of the position errors in "
                                                            "the draws", unit="s", range=(0.01, 10000.0))
    velocity_error_correlation_s: float = setting(1.0, doc="assumed correlation time of the velocity errors in "
                                                           "the draws", unit="s", range=(0.01, 10000.0))
    seed: int = setting(0, doc="seed of the draws", range=(0, None))


@dataclass(frozen=True, eq=False)
class PhaseTable:
    """Turns or sections: one row per phase, ``values[key]`` and ``sigma[key]`` per quantity of
    ``QUANTITIES`` (``sigma`` None without a covariance). ``direction`` +1 right, −1 left (turns only);
    ``apex_t_s`` the time of the minimum radius (turns)."""

    kind: str
    labels: tuple[str, ...]
    t_start_s: np.ndarray
    t_end_s: np.ndarray
    values: dict[str, np.ndarray]
    sigma: dict[str, np.ndarray] | None
    direction: np.ndarray | None = None
    apex_t_s: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.labels)

    def to_dict(self) -> dict:
        rows = []
        for i, lab in enumerate(self.labels):
            r = {"label": lab, "t_start_s": json_float(self.t_start_s[i]), "t_end_s": json_float(self.t_end_s[i])}
            if self.direction is not None:
                r["direction"] = "right" if self.direction[i] > 0 else "left"
            for k in QUANTITY_KEYS:
                r[k] = json_float(self.values[k][i])
                if self.sigma is not None:
                    r[f"sigma_{k}"] = json_float(self.sigma[k][i])
            rows.append(r)
        return {"kind": self.kind, "rows": rows}


@dataclass(frozen=True, eq=False)
class CourseAnalysis:
    """What :func:`analyse_course` finds: ``turns``, ``sections`` (None without gates), the run time (first
    to last gate crossed, else the analysed window) with σ, the top speed and where it happened, and the
    nominal per-sample series the figures draw (``t_s``, ``distance_m``, ``speed_mps``, ...)."""

    turns: PhaseTable
    sections: PhaseTable | None
    run_time_s: float
    run_time_sigma_s: float
    run_time_from: str
    top_speed_mps: float
    top_speed_sigma_mps: float
    top_speed_t_s: float
    top_speed_distance_m: float
    series: dict[str, np.ndarray]
    settings: TurnSettings

    def to_dict(self) -> dict:
        return {"run_time_s": json_float(self.run_time_s), "run_time_sigma_s": json_float(self.run_time_sigma_s),
                "run_time_from": self.run_time_from, "top_speed_mps": json_float(self.top_speed_mps),
                "top_speed_sigma_mps": json_float(self.top_speed_sigma_mps),
                "top_speed_t_s": json_float(self.top_speed_t_s),
                "top_speed_distance_m": json_float(self.top_speed_distance_m),
                "turns": self.turns.to_dict(), "sections": None if self.sections is None else self.sections.to_dict()}


# ---- cuts ------------------------------------------------------------------------------------------------------
def turn_cuts(t_s: np.ndarray, kappa_per_m: np.ndarray, switch_radius_m: float,
              transition_radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(fractional sample index of each cut, direction after it: +1 right / −1 left) by the hysteresis rule
    of the module docstring. NaN curvature (too slow) counts as zero."""
    k = np.nan_to_num(np.asarray(kappa_per_m, float))
    on, off = 1.0 / switch_radius_m, 1.0 / transition_radius_m
    strong = np.flatnonzero(np.abs(k) > on)
    if strong.size == 0:
        return np.zeros(0), np.zeros(0, int)
    sgn = np.sign(k[strong]).astype(int)
    change = np.flatnonzero(sgn[1:] != sgn[:-1]) + 1          # first strong sample of each new direction
    if change.size == 0:
        return np.zeros(0), np.zeros(0, int)
    # every change at once; seg = κ·d over [j_old, j_new] is > 0 in the new direction d. The transition runs
    # from where κ last leaves the old direction (the last seg ≤ −off; j_old itself is one) to where it enters
    # the new one (the first seg ≥ off from there; j_new itself is one).
    j_old, j_new, d = strong[change - 1], strong[change], sgn[change]
    n = len(k)
    pos = np.arange(n)
    last_low = np.maximum.accumulate(np.where(k <= -off, pos, -1))       # last κ ≤ −off at or before i
    last_high = np.maximum.accumulate(np.where(k >= off, pos, -1))       # last κ ≥ off at or before i
    first_high = np.minimum.accumulate(np.where(k >= off, pos, n)[::-1])[::-1]    # first κ ≥ off at or after i
    first_low = np.minimum.accumulate(np.where(k <= -off, pos, n)[::-1])[::-1]
    a_abs = np.where(d > 0, last_low[j_new], last_high[j_new])
    b_abs = np.minimum(np.where(d > 0, first_high[a_abs], first_low[a_abs]), j_new)
    a, b = a_abs - j_old, b_abs - j_old
    seg = lambda i: k[np.minimum(j_old + i, n - 1)] * d
    sa, sa1, sb, sb1 = seg(a), seg(a + 1), seg(b), seg(np.maximum(b - 1, 0))
    with np.errstate(divide="ignore", invalid="ignore"):
        fa = np.where(sa1 != sa, (sa + off) / (sa - sa1), 0.0)
        fb = np.where((b > 0) & (sb != sb1), (off - sb1) / (sb - sb1), 0.0)
    x0 = a + np.clip(fa, 0, 1)
    x1 = np.where(b > 0, b - 1 + np.clip(fb, 0, 1), b.astype(float))
    return j_old + 0.5 * (x0 + np.maximum(x1, x0)), d.astype(int)


def _match_cuts(draw_cuts: list[tuple[np.ndarray, np.ndarray]], cut0: np.ndarray, dirs: np.ndarray,
                max_shift: float) -> np.ndarray:
    """(K, C): in every draw, the cut of the same direction nearest each nominal cut (the nominal where a
    draw has none within ``max_shift`` samples)."""
    out = np.repeat(cut0[None, :], len(draw_cuts), axis=0)
    for k, (c, d) in enumerate(draw_cuts):
        for sign in (1, -1):
            cand = c[d == sign]
            sel = np.flatnonzero(dirs == sign)
            if not cand.size or not sel.size:
                continue
            j = np.argmin(np.abs(cand[None, :] - cut0[sel, None]), axis=1)
            near = np.abs(cand[j] - cut0[sel]) <= max_shift
            out[k, sel[near]] = cand[j[near]]
    return out


def _refine(y: np.ndarray, c: np.ndarray, half: int, rising: np.ndarray | None = None) -> np.ndarray:
    """(K, C) fractional indices of the sign change of y (K, N) nearest each nominal cut c (C,) within
    ±half samples (the nominal where a draw has none). ``rising`` (C,) bool: only − to + changes (else + to −)."""
    K, N = y.shape
    out = np.repeat(np.asarray(c, float)[None, :], K, axis=0)
    offs = np.arange(-half, half)
    for j, cj in enumerate(c):
        i = np.clip(int(cj) + offs, 0, N - 2)
        a, b = y[:, i], y[:, i + 1]
        ch = np.sign(a) != np.sign(b)
        if rising is not None:
            ch &= (b > a) if rising[j] else (b < a)
        ch &= np.isfinite(a) & np.isfinite(b)
        if not ch.any():
            continue
        dist = np.where(ch, np.abs(i + 0.5 - cj), np.inf)
        m = np.argmin(dist, axis=1)
        ok = np.isfinite(dist[np.arange(K), m])
        ia = i[m]
        aa, bb = a[np.arange(K), m], b[np.arange(K), m]
        with np.errstate(divide="ignore", invalid="ignore"):
            frac = np.clip(np.where(bb != aa, aa / (aa - bb), 0.0), 0.0, 1.0)
        out[ok, j] = (ia + frac)[ok]
    return out


def _at(y: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """y (K, N) linearly interpolated at fractional indices idx (K, W)."""
    i0 = np.clip(np.floor(idx).astype(int), 0, y.shape[1] - 2)
    f = idx - i0
    a = np.take_along_axis(y, i0, axis=1)
    b = np.take_along_axis(y, i0 + 1, axis=1)
    return a + f * (b - a)


def _window_stats(series: dict[str, np.ndarray], t: np.ndarray, bounds: np.ndarray) -> dict[str, np.ndarray]:
    """Every quantity of ``QUANTITIES`` for the consecutive windows between fractional indices
    ``bounds`` (K, W + 1); arrays (K, W)."""
    K = bounds.shape[0]
    tt = np.broadcast_to(t, (K, len(t)))
    ta, tb = _at(tt, bounds[:, :-1]), _at(tt, bounds[:, 1:])
    speed = series["speed_mps"]
    out = {"time_s": tb - ta}
    out["entry_speed_mps"] = _at(speed, bounds[:, :-1])
    out["exit_speed_mps"] = _at(speed, bounds[:, 1:])
    dist = series["distance_m"]
    out["path_length_m"] = _at(dist, bounds[:, 1:]) - _at(dist, bounds[:, :-1])
    e = series["energy_jpkg"]
    out["energy_change_jpkg"] = _at(e, bounds[:, 1:]) - _at(e, bounds[:, :-1])
    with np.errstate(divide="ignore", invalid="ignore"):
        out["energy_rate_wpkg"] = out["energy_change_jpkg"] / out["time_s"]
    turning = series["turning_cum_s"]
    out["turning_s"] = _at(turning, bounds[:, 1:]) - _at(turning, bounds[:, :-1])
    out["straight_s"] = out["time_s"] - out["turning_s"]
    # extrema over the samples inside each window (endpoints enter through the entry/exit speeds)
    src = {"min_speed_mps": (speed, np.minimum), "min_radius_m": (series["turn_radius_m"], np.minimum),
           "max_speed_mps": (speed, np.maximum), "peak_g_load": (series["g_load"], np.maximum),
           "peak_lean_deg": (np.abs(series["lean_deg"]), np.maximum)}
    W, N = bounds.shape[1] - 1, speed.shape[1]
    ext = {q: np.full((K, W), np.nan) for q in src}
    for k in range(K):          # per draw: its windows have their own bounds
        idx = np.clip(np.ceil(bounds[k] - 1e-9).astype(int), 0, N)
        end = max(int(idx[-1]), 1)
        empty = idx[1:] <= idx[:-1]
        starts = np.minimum(idx[:-1], end - 1)
        for q, (y, op) in src.items():
            fill = np.inf if op is np.minimum else -np.inf
            r = op.reduceat(np.where(np.isnan(y[k, :end]), fill, y[k, :end]), starts)
            ext[q][k] = np.where(np.isinf(r) | empty, np.nan, r)
    out.update(ext)
    out["min_speed_mps"] = np.fmin(out["min_speed_mps"], np.fmin(out["entry_speed_mps"], out["exit_speed_mps"]))
    out["max_speed_mps"] = np.fmax(out["max_speed_mps"], np.fmax(out["entry_speed_mps"], out["exit_speed_mps"]))
    return out


# ---- draws -----------------------------------------------------------------------------------------------------
def error_draws(traj: Trajectory, settings: TurnSettings) -> tuple[np.ndarray, np.ndarray]:
    """(pos_n, vel_n) of shape (K + 1, N, 3): the estimate first, then ``settings.sigma_draws`` draws of
    estimate + error (module docstring). Without a covariance, only the estimate."""
    pos, vel = traj.pos_n[None], traj.vel_n[None]
    K = settings.sigma_draws
    if traj.cov_nav is None or K == 0:
        return pos, vel
    P = np.array(traj.cov_nav[:, :6, :6])
    P = 0.5 * (P + np.swapaxes(P, 1, 2))
    # Cholesky, position first: the position error comes from the slow components alone, the velocity
    # error from both (the cross-covariance); a tiny jitter keeps semi-definite blocks factorisable
    scale = np.maximum(np.einsum("nii->n", P) / 6.0, 1e-30)
    L = np.linalg.cholesky(P + 1e-9 * scale[:, None, None] * np.eye(6))
    t = traj.t_s
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    rng = np.random.default_rng(settings.seed)
    white = rng.standard_normal((K, len(t), 6))
    rho = np.exp(-dt / np.array([settings.position_error_correlation_s] * 3
                                 + [settings.velocity_error_correlation_s] * 3))
    w = np.ascontiguousarray(np.moveaxis(white, -1, 0))     # (6, K, N): each component's draws contiguous
    z = np.empty((len(t), 6, K))
    for c in range(6):        # unit-variance AR(1), started in its stationary distribution
        z[0, c] = w[c, :, 0]
        z[1:, c] = ar1(w[c, :, 1:], float(rho[c]), float(np.sqrt(1.0 - rho[c] ** 2)), w[c, :, 0], axis=1).T
    d = L @ z                  # (N, 6, K): δ = L z per sample and draw (a batched matmul: 7x an einsum)
    # laid out component by component (3, K + 1, N) and returned as (K + 1, N, 3) views: the analysis works on
    # one component of every draw at a time, contiguous in memory
    out_pos, out_vel = np.empty((3, K + 1, len(t))), np.empty((3, K + 1, len(t)))
    for c in range(3):
        out_pos[c, 0], out_vel[c, 0] = traj.pos_n[:, c], traj.vel_n[:, c]
        np.add(traj.pos_n[:, c], d[:, c, :].T, out=out_pos[c, 1:])
        np.add(traj.vel_n[:, c], d[:, 3 + c, :].T, out=out_vel[c, 1:])
    return np.moveaxis(out_pos, 0, -1), np.moveaxis(out_vel, 0, -1)


def _series(t: np.ndarray, pos: np.ndarray, vel: np.ndarray, s: TurnSettings) -> dict[str, np.ndarray]:
    k = kinematics_arrays(t, vel, smooth_s=s.smooth_s, min_speed_mps=s.min_speed_mps, vectors=False)
    k["distance_m"] = path_distance_m(pos)
    k["height_m"] = -(pos[..., 2] - pos[:1, :1, 2])           # up, from the first sample of the estimate
    k["energy_jpkg"] = STANDARD_GRAVITY_MPS2 * k["height_m"] + 0.5 * k["speed_mps"] ** 2
    dt = np.gradient(t)
    turning = np.nan_to_num(k["turn_radius_m"], nan=np.inf) < s.straight_radius_m
    k["turning_cum_s"] = np.concatenate([np.zeros((len(pos), 1)),
                                         np.cumsum(0.5 * (turning[:, 1:] * dt[1:] + turning[:, :-1] * dt[:-1]),
                                                   axis=1)], axis=1)
    return k


def _gate_crossings(t: np.ndarray, pos: np.ndarray, gates: Gates, nominal_t: np.ndarray,
                    directions_ne: np.ndarray, half: int) -> np.ndarray:
    """(K, G) fractional indices where each draw crosses each gate line near the estimate's crossing."""
    out = np.full((pos.shape[0], len(gates)), np.nan)
    N = pos.shape[1]
    for j in np.flatnonzero(np.isfinite(nominal_t)):
        c = float(np.interp(nominal_t[j], t, np.arange(N, dtype=float)))
        lo, hi = max(int(c) - half - 1, 0), min(int(c) + half + 2, N)       # only around the crossing
        s = (pos[:, lo:hi, :2] - gates.pos_n[j, :2]) @ directions_ne[j]
        out[:, j] = lo + _refine(s, np.array([c - lo]), half, rising=np.array([True]))[:, 0]
    return out


def _table(kind: str, labels: list[str], bounds_all: np.ndarray, series: dict[str, np.ndarray], t: np.ndarray,
           direction: np.ndarray | None = None) -> PhaseTable:
    """The phases between consecutive ``bounds_all`` (K draws, W + 1): the estimate's values (draw 0) and the
    spread of the other draws as σ."""
    stats = _window_stats(series, t, bounds_all)
    values = {k: v[0] for k, v in stats.items()}
    sigma = {k: np.nanstd(v[1:], axis=0, ddof=1) for k, v in stats.items()} if bounds_all.shape[0] > 2 else None
    tt = np.broadcast_to(t, (1, len(t)))
    b0 = bounds_all[:1]
    apex = None
    if kind == "turn":
        r = np.nan_to_num(series["turn_radius_m"][0], nan=np.inf)
        apex = np.full(len(labels), np.nan)
        for i, (a, b) in enumerate(zip(b0[0, :-1], b0[0, 1:])):
            lo, hi = int(np.ceil(a)), int(np.floor(b)) + 1
            if hi > lo:
                apex[i] = t[lo + int(np.argmin(r[lo:hi]))]
    return PhaseTable(kind, tuple(labels), _at(tt, b0[:, :-1])[0], _at(tt, b0[:, 1:])[0], values, sigma,
                      None if direction is None else np.asarray(direction), apex)


def analyse_course(traj: Trajectory, gates: Gates | None = None, *, settings: TurnSettings | None = None,
                   window_s: tuple[float | None, float | None] | None = None,
                   gate_splits_t_s: np.ndarray | None = None) -> CourseAnalysis:
    """Turn cycles, sections between gates, run time and top speed of ``traj`` inside ``window_s`` (the
    motion window; default the whole trajectory), each with σ (module docstring). ``gate_splits_t_s`` are
    the gate crossing times of ``traj`` (from :func:`~.course.gate_splits`); computed when not given."""
    s = settings or TurnSettings()
    if s.switch_radius_m > s.transition_radius_m:
        raise ConfigError(f"{s.switch_radius_m:g} m is above transition_radius_m {s.transition_radius_m:g} m: a turn "
                          "must be established beyond its edge change", key_path="evaluation.turns.switch_radius_m")
    if window_s is not None:
        t0 = -np.inf if window_s[0] is None else window_s[0]
        t1 = np.inf if window_s[1] is None else window_s[1]
        m = (traj.t_s >= t0) & (traj.t_s <= t1)
        traj = traj.select(m)
    if len(traj) < 10:
        raise DataError(f"turn analysis needs at least 10 samples in the window, got {len(traj)}")
    t = traj.t_s
    pos, vel = error_draws(traj, s)
    series = _series(t, pos, vel, s)
    dt = float(np.median(np.diff(t)))
    kappa = series["curvature_h_per_m"]
    cut0, dirs = turn_cuts(t, kappa[0], s.switch_radius_m, s.transition_radius_m)
    if len(cut0):
        cuts = _match_cuts([turn_cuts(t, kk, s.switch_radius_m, s.transition_radius_m) for kk in kappa],
                           cut0, dirs, 1.0 / dt)
        cuts[:, 1:] = np.maximum(cuts[:, 1:], cuts[:, :-1])   # keep the order in every draw
    else:
        cuts = np.zeros((pos.shape[0], 0))
    n_turns = max(len(cut0) - 1, 0)
    labels = [f"T{i + 1:02d} {'R' if dirs[i] > 0 else 'L'}" for i in range(n_turns)]
    turns = _table("turn", labels, cuts if n_turns else np.zeros((pos.shape[0], 1)), series, t,
                   dirs[:n_turns] if n_turns else np.zeros(0, int))

    sections = None
    run_from = f"analysed window {t[0]:.2f}–{t[-1]:.2f} s"
    run_time = np.full(pos.shape[0], t[-1] - t[0])
    run_time[1:] = np.nan                      # a window has no uncertainty to draw
    if gates is not None and len(gates) >= 2:
        if gate_splits_t_s is None:
            gate_splits_t_s = gate_splits(traj, gates).t_s
        tg = np.asarray(gate_splits_t_s, float)
        cross = _gate_crossings(t, pos, gates, tg, course_directions_ne(gates.pos_n), max(int(round(0.5 / dt)), 2))
        ok = np.flatnonzero(np.isfinite(tg))
        if len(ok) >= 2:
            b = cross[:, ok]
            b[:, 1:] = np.maximum(b[:, 1:], b[:, :-1])
            names = [gates.names[i] for i in ok]
            sections = _table("section", [f"{a}–{c}" for a, c in zip(names[:-1], names[1:])], b, series, t)
            tt = np.broadcast_to(t, (b.shape[0], len(t)))
            run_time = _at(tt, b[:, -1:])[:, 0] - _at(tt, b[:, :1])[:, 0]
            run_from = f"{names[0]} → {names[-1]}"
    sp = series["speed_mps"]
    k_top = int(np.nanargmax(sp[0]))
    sig = lambda x: float(np.std(x[1:], ddof=1)) if len(x) > 2 and np.isfinite(x[1:]).all() else float("nan")
    nominal = {k: v[0] for k, v in series.items() if v.ndim >= 2 and v.shape[0] == pos.shape[0]}
    nominal["t_s"] = t
    return CourseAnalysis(turns, sections, float(run_time[0]), sig(run_time), run_from, float(sp[0, k_top]),
                          sig(np.nanmax(sp, axis=1)), float(t[k_top]), float(series["distance_m"][0, k_top]),
                          nominal, s)




def pair_phases(sol: PhaseTable, ref: PhaseTable) -> list[tuple[int, int]]:
    """(row of ``sol``, row of ``ref``) pairs of the same phase: sectors by label, turns by time (the ``ref``
    turn whose span holds the middle of the ``sol`` turn, same direction)."""
    if sol.kind == "section":
        return [(i, ref.labels.index(lab)) for i, lab in enumerate(sol.labels) if lab in ref.labels]
    mid = 0.5 * (sol.t_start_s + sol.t_end_s)
    out = []
    for i, m in enumerate(mid):
        j = np.flatnonzero((ref.t_start_s <= m) & (ref.t_end_s > m))
        if j.size and sol.direction[i] == ref.direction[j[0]]:
            out.append((i, int(j[0])))
    return out


def phase_errors(sol: PhaseTable, ref: PhaseTable) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per quantity: (sol − ref over the paired phases, σ that ``sol`` reports for them; NaN without)."""
    pairs = pair_phases(sol, ref)
    i = np.array([p[0] for p in pairs], int)
    j = np.array([p[1] for p in pairs], int)
    return {k: (sol.values[k][i] - ref.values[k][j],
                sol.sigma[k][i] if sol.sigma is not None else np.full(len(i), np.nan)) for k in QUANTITY_KEYS}


def analyse_run(run, traj: Trajectory, settings: TurnSettings | None = None) -> CourseAnalysis:
    """:func:`analyse_course` of ``traj`` over the run's motion window, with the run's gates (``run`` is a
    :class:`~skinav_graph.data.samples.Run`)."""
    gates = run.gates if run.gates is not None and len(run.gates) >= 2 else None
    return analyse_course(traj, gates, settings=settings, window_s=(run.motion_start_s, run.motion_end_s))


__all__ = ["QUANTITIES", "QUANTITY_KEYS", "TurnSettings", "PhaseTable", "CourseAnalysis", "analyse_course",
           "analyse_run", "pair_phases", "phase_errors", "turn_cuts", "error_draws"]
