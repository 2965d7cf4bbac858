"""GNSS screening before any solver: gross fixes, multipath bursts and steps found from the GNSS alone.

A solver linearised at, initialised from or pulled by a fix hundreds of metres off (or a burst of fixes a few
metres off) can land far from the truth; a χ² gate inside the solver needs a good prediction to work, which is
what such faults take away. The GNSS itself carries what is needed to find them first: the receiver's
velocities (Doppler) are not affected by position multipath, so a position that jumps while the velocity says
nothing happened is a fault.

Rule (with velocities). Between consecutive fixes the positions must agree with the velocities through the
cubic that fits both ends: d_i = p_i − p_{i−1} − ½(v_i + v_{i−1})Δt + (a_i − a_{i−1})Δt²/12 (a from the velocity
differences). Its clean spread is set by the dynamics the 1 Hz samples cannot resolve (ski turns: ~0.6 m RMS
across the track, ~0.2 m downhill) and is measured robustly from the run itself (1.4826 × median absolute
value, per axis, with the receiver's σ as a floor). A jump is a d_i whose normalised squared length exceeds the
χ²(3) quantile of ``jump_probability`` (and is longer than ``min_jump_m``). A jump closed by the opposite jump
(they cancel to within ``CLOSURE_FRACTION``) within ``MAX_EXCURSION_S`` is an excursion and the fixes between
are flagged: a gross fix lies between two consecutive jumps, a multipath burst between two a few seconds
apart. A jump that nothing closes is reported but not flagged: at 1 Hz a step in the positions and a
manoeuvre the samples do not resolve (the landing of a jump) look alike, and the solvers, which have the IMU,
judge it with their χ² gates.

Without velocities, each position is compared with the robust prediction from its neighbours (a line through
the two fixes on each side, median of the four two-point predictions), which finds gross faults (beyond
``MIN_GROSS_M``) but not metre-level bursts.

Velocities faster than ``MAX_SPEED_MPS`` are flagged first; a fix without a usable velocity breaks the chain
(the positions on either side are not compared through it).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..nav.chi2 import chi2_quantile
from ..core.settings import setting

_MAD = 1.4826      # MAD -> σ for a normal distribution
WINDOW_FIXES = 15            # the robust spread over this many fixes on each side (standing, gliding, turns differ)
MAX_EXCURSION_S = 120.0      # a jump closed by the opposite jump within this long is an excursion
CLOSURE_FRACTION = 0.3       # ... when the two cancel to within this fraction of the smaller
MAX_SPEED_MPS = 120.0        # a faster GNSS velocity is an error (the downhill speed record is 70 m/s)
MIN_GROSS_M = 30.0           # without velocities only positions this far from their neighbours' prediction


@dataclass(frozen=True)
class ScreeningSettings:
    """Screening of the GNSS fixes before solving (``model.gnss.screening``)."""

    enabled: bool = setting(True, doc="screen the GNSS fixes for gross errors, bursts and steps before solving")
    jump_probability: float = setting(1.0 - 1e-6, doc="a position change that disagrees with the velocities by more "
                                      "than this χ²(3) quantile of its robust spread is a jump",
                                      range=(0.9, 1.0 - 1e-12))
    min_jump_m: float = setting(5.0, doc="smallest position jump that counts as a fault, whatever the spread (the "
                                "cubic through 1 Hz fixes misses giant-slalom turns by up to ~1.5 m and slalom turns, "
                                "which 1 Hz cannot resolve, by up to ~4.5 m)", unit="m", range=(0.0, 1e6))


@dataclass(frozen=True, eq=False)
class GnssScreening:
    """Which fixes passed: ``position_ok`` (N,), ``velocity_ok`` (N,) and why the others did not."""

    position_ok: np.ndarray
    velocity_ok: np.ndarray
    reason: tuple[str, ...]          # per fix, "" when both passed
    jumps: tuple[tuple[float, float], ...]   # (time, size m) of every jump found

    @property
    def flagged(self) -> np.ndarray:
        return np.flatnonzero(~self.position_ok | ~self.velocity_ok)

    def summary(self) -> dict:
        return {"positions_flagged": int((~self.position_ok).sum()),
                "velocities_flagged": int((~self.velocity_ok).sum()),
                "jumps": [{"t_s": float(t), "size_m": float(s)} for t, s in self.jumps]}


def _robust_sigma(x: np.ndarray, floor: np.ndarray, window: int) -> np.ndarray:
    """(N, k) local robust spread of the rows of ``x`` (N, k): 1.4826·median|x| over the rows within ``window``
    on each side, at least ``floor`` (NaN rows ignored)."""
    n = len(x)
    if n == 0:
        return np.zeros(x.shape)
    w = min(2 * window + 1, n)
    pad_lo = w // 2
    padded = np.concatenate([np.full((pad_lo, x.shape[1]), np.nan), np.abs(x),
                             np.full((w - 1 - pad_lo, x.shape[1]), np.nan)])
    win = np.lib.stride_tricks.sliding_window_view(padded, w, axis=0)        # (N, k, w)
    with np.errstate(all="ignore"):
        import warnings
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)      # an all-NaN window: no spread there
            out = _MAD * np.nanmedian(win, axis=2)
    return np.maximum(np.nan_to_num(out, nan=0.0), floor)


def _neighbour_outliers(t: np.ndarray, x: np.ndarray, floor: np.ndarray, threshold: float, window: int
                        ) -> np.ndarray:
    """(N,) bool: x_i far from the median of the two-point line predictions of its neighbours (i±1, i±2)."""
    n = len(t)
    bad = np.zeros(n, bool)
    if n < 4:
        return bad
    preds = []
    for a, b in ((-2, -1), (1, 2), (-1, 1), (-2, 2)):
        ia = np.clip(np.arange(n) + a, 0, n - 1)
        ib = np.clip(np.arange(n) + b, 0, n - 1)
        valid = (ia != np.arange(n)) & (ib != np.arange(n)) & (ia != ib)
        dt = np.where(valid, t[ib] - t[ia], 1.0)
        w = np.where(valid, (t - t[ia]) / dt, 0.0)
        p = x[ia] + w[:, None] * (x[ib] - x[ia])
        p[~valid] = np.nan
        preds.append(p)
    pred = np.nanmedian(np.stack(preds), axis=0)
    r = x - pred
    ok = np.isfinite(r).all(axis=1)
    sig = _robust_sigma(np.where(ok[:, None], r, np.nan), floor, window)
    z2 = np.where(ok, np.sum((np.nan_to_num(r) / sig) ** 2, axis=1), 0.0)
    # a fault also spoils its neighbours' predictions: flag the local maxima only, then look again without them
    cand = np.flatnonzero(z2 > threshold)
    if cand.size == 0:
        return bad
    peak = [i for i in cand if z2[i] >= z2[max(0, i - 2):i + 3].max()]
    bad[peak] = True
    keep = ~bad
    again = _neighbour_outliers(t[keep], x[keep], floor, threshold, window)
    bad[np.flatnonzero(keep)[again]] = True
    return bad


def screen_gnss(t_s: np.ndarray, pos_n: np.ndarray, sigma_pos_n: np.ndarray, vel_n: np.ndarray | None,
                sigma_vel_n: np.ndarray | None, settings: ScreeningSettings = ScreeningSettings()) -> GnssScreening:
    """Screen antenna positions (n frame) and velocities; see the module docstring for the rule."""
    t = np.asarray(t_s, float)
    p = np.asarray(pos_n, float)
    n = len(t)
    pos_ok = np.ones(n, bool)
    vel_ok = np.ones(n, bool)
    reason = [""] * n
    jumps: list[tuple[float, float]] = []
    if not settings.enabled or n < 4:
        return GnssScreening(pos_ok, vel_ok, tuple(reason), ())
    thr = chi2_quantile(settings.jump_probability, 3)
    have_v = np.zeros(n, bool) if vel_n is None else np.isfinite(vel_n).all(axis=1)
    # velocities against their neighbours: the floor is the acceleration limit over the spacing
    W = WINDOW_FIXES
    if have_v.any():
        speed = np.linalg.norm(np.where(have_v[:, None], np.asarray(vel_n, float), 0.0), axis=1)
        bad_v = have_v & (speed > MAX_SPEED_MPS)
        vel_ok[bad_v] = False
        for i in np.flatnonzero(bad_v):
            reason[i] = f"velocity of {speed[i]:.0f} m/s"
    use_v = have_v & vel_ok
    sig_floor = np.maximum(np.median(np.asarray(sigma_pos_n, float), axis=0), 1e-3)
    if use_v.sum() >= 4:
        _screen_with_velocity(t, p, np.asarray(vel_n, float), use_v, sig_floor, thr, settings, pos_ok, reason, jumps)
    else:
        bad = _neighbour_outliers(t, p, np.maximum(sig_floor, MIN_GROSS_M / 5.0), thr, W)
        pos_ok &= ~bad
        for i in np.flatnonzero(bad):
            reason[i] = "position far from its neighbours"
    return GnssScreening(pos_ok, vel_ok, tuple(reason), tuple(jumps))


def _screen_with_velocity(t, p, v, use_v, sig_floor, thr, settings, pos_ok, reason, jumps) -> None:
    idx = np.flatnonzero(use_v)
    tt, pp, vv = t[idx], p[idx], v[idx]
    dt = np.diff(tt)[:, None]
    a = np.gradient(vv, tt, axis=0) if len(tt) > 2 else np.zeros_like(vv)
    d = pp[1:] - pp[:-1] - 0.5 * (vv[1:] + vv[:-1]) * dt + (a[1:] - a[:-1]) * dt**2 / 12.0
    # only neighbours in the data are compared: across a missing fix or velocity the cubic says little
    step = np.median(np.diff(t)) if len(t) > 1 else 1.0
    linked = (np.diff(idx) == 1) & (dt[:, 0] < 2.5 * step)
    W = WINDOW_FIXES
    sig = _robust_sigma(np.where(linked[:, None], d, np.nan), sig_floor, W)
    # the spread measured again where it was measured, without the jumps in it
    respread = lambda jump: _robust_sigma(np.where((linked & ~jump)[:, None], d, np.nan), sig_floor, W)
    bad, found = excursions(tt, d, sig, linked, thr, settings.min_jump_m, respread)
    jumps.extend(found)
    for k, text in bad.items():
        pos_ok[idx[k]] = False
        reason[idx[k]] = f"position {text} against the velocities"


def excursions(t: np.ndarray, d: np.ndarray, sig: np.ndarray, linked: np.ndarray, threshold: float,
               min_jump_m: float, respread: Callable[[np.ndarray], np.ndarray] | None = None
               ) -> tuple[dict[int, str], list[tuple[float, float]]]:
    """The excursions in a series of increments: ``d`` (M-1, 3) between consecutive points of times ``t`` (M,),
    their clean spread ``sig`` (M-1, 3) and whether they link consecutive data (``linked``).

    A jump is an increment with normalised squared length above ``threshold`` and longer than ``min_jump_m``.
    When the spread is measured from the increments themselves, ``respread(jump)`` measures it again without
    the jumps (M-1,) bool, and the jumps are found again with it. The local spread only: a run-wide floor
    (the median spread) would hide a burst in a record without a static phase, whose median is the turns'. A
    jump closed by the opposite jump within ``MAX_EXCURSION_S`` (they cancel to within ``CLOSURE_FRACTION``) is
    an excursion, and so is a jump with the
    start or the end of the data on its shorter side. Returns ({point index: description} of the points inside
    excursions, [(time, size)] of every jump)."""
    d = np.where(linked[:, None], d, 0.0)
    z2 = np.sum((d / sig) ** 2, axis=1)
    is_jump = (z2 > threshold) & (np.linalg.norm(d, axis=1) > min_jump_m)
    if is_jump.any() and respread is not None:   # a fault makes the increments large at its edges only
        sig = respread(is_jump)
        z2 = np.sum((d / sig) ** 2, axis=1)
        is_jump = (z2 > threshold) & (np.linalg.norm(d, axis=1) > min_jump_m)
    found = [(float(t[k + 1]), float(np.linalg.norm(d[k]))) for k in np.flatnonzero(is_jump)]
    bad: dict[int, str] = {}
    ks = list(np.flatnonzero(is_jump))
    used: set[int] = set()
    for n1, k1 in enumerate(ks):
        if k1 in used:
            continue
        for k2 in ks[n1 + 1:]:
            if k2 in used or t[k2 + 1] - t[k1 + 1] > MAX_EXCURSION_S or not linked[k1:k2 + 1].all():
                continue
            closure = np.linalg.norm(d[k1] + d[k2])
            if closure < CLOSURE_FRACTION * min(np.linalg.norm(d[k1]), np.linalg.norm(d[k2])):
                used.update((k1, k2))
                for k in range(k1 + 1, k2 + 1):
                    bad[k] = f"excursion of {np.linalg.norm(d[k1]):.1f} m ({t[k1 + 1]:.1f}–{t[k2]:.1f} s)"
                break
    # the start and the end of the data close an excursion too (a gross first fix, a burst at the end)
    open_ks = [k for k in ks if k not in used]
    n = len(t)
    for k, side in ((open_ks[0], "start"), (open_ks[-1], "end")) if open_ks else ():
        span = range(0, k + 1) if side == "start" else range(k + 1, n)
        through = linked[:k].all() if side == "start" else linked[k + 1:].all()
        dur = (t[k] - t[0]) if side == "start" else (t[-1] - t[k + 1])
        if through and len(span) and dur <= MAX_EXCURSION_S and len(span) < n - len(span):
            used.add(k)
            for kk in span:
                bad[kk] = f"excursion of {np.linalg.norm(d[k]):.1f} m at the {side}"
    return bad, found


__all__ = ["ScreeningSettings", "GnssScreening", "screen_gnss", "excursions"]
