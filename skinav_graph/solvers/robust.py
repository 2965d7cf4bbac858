"""Solving with GNSS faults the screening could not see: exclude what the solution itself rejects, solve again.

The GNSS-only screening (:mod:`skinav_graph.sensors.screening`) finds gross fixes and bursts whose jumps stand out of the
dynamics the 1 Hz fixes resolve; in a slalom (a turn every 0.9 s, which 1 Hz cannot resolve) the clean
position-velocity disagreement alone reaches ±4 m, and an 8 m burst hides in it. Inside a solver the IMU makes
such a burst obvious — but the burst has already pulled the solution towards it, and clean fixes next to it
then look wrong too.

So :func:`solve` iterates: solve; compute every fix's post-fit residual against the solution (antenna position
at the fix time: the same definition for every solver); exclude (the screened fixes stay out)

* the excursions of the residual series — the residuals of clean fixes change slowly (the correlated GNSS
  error), a solution pulled by a burst or a step is smooth (the IMU), so the residuals jump at the fault's
  edges by most of its size: the same jump-and-closure rule as the screening (:func:`.screening.excursions`),
  on residual increments whose spread the GNSS model gives (white parts and the Gauss–Markov increment);
* every fix whose normalised squared residual (by the fix's σ and a 10 cm allowance for the solution's own
  error) exceeds the GNSS gate;

and solve again. Fixes excluded wrongly (pulled clean neighbours) come back when the next solution no longer
disagrees with them; the loop stops when the excluded set no longer changes.

Then the GNSS σ themselves are checked (variance component estimation): the post-fit residuals of the used fixes,
normalised by their σ, against their expectation Σ(1 − P_pp/σ²) with P_pp the solution's own position variance
at the fix (its redundancy). A receiver whose σ are honest gives a scale near 1 (0.75–1.06 on seeded runs); one
whose correlated error is three times what it reports gives 2–3. Above ``SIGMA_SCALE_LIMIT`` every GNSS
position σ is multiplied by the estimated scale and the run solved once more, so that the reported σ stay honest
(``details.gnss_sigma_scale``). The estimate needs redundancy: where the GNSS is far more precise than the
IMU-propagated solution between fixes (RTK: σ of 1 cm), the solution follows every fix (P_pp ≈ σ²), the residuals
measure the solution's own error as much as the receiver's and nothing tells them apart; below a mean redundancy
of ``MIN_REDUNDANCY`` (0.02 on two real RTK recordings, 0.23 on simulated RTK, 0.63 on the simulated L1 runs) the σ are left alone.
A run whose solution rejects more than a third of its fixes in motion is not iterated: that solution has lost track and
its quality verdict says so. Clean runs cost one solve (a post-fit residual beyond a 0.9999 gate is rare).
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np

from ..nav.chi2 import chi2_quantile
from ..problem.problem import Problem
from .quality import in_motion
from ..sensors.screening import GnssScreening, excursions

MAX_SOLVES = 4
MAX_EXCLUDED_FRACTION = 1.0 / 3.0
RESIDUAL_MIN_JUMP_M = 1.0     # the residuals have no dynamics in them: a metre-level jump is a fault
RESIDUAL_SLACK_M = 0.1        # what a solution's own error adds to a residual increment over a second
SIGMA_SCALE_LIMIT = 1.5       # the clean runs' estimates stay below 1.1
MIN_REDUNDANCY = 0.1           # mean share of a fix's σ² not explained by the solution's own variance


def postfit_gnss_residuals(problem: Problem, traj) -> np.ndarray:
    """(N, 3) post-fit residual (measured − predicted antenna position) of every fix the solvers use as a
    measurement against ``traj`` (NaN outside its time span, and for the fixes a tightly coupled solve does not
    use: :meth:`~skinav_graph.problem.problem.Problem.fixes_as_measurements` — excluding those would change
    nothing but cost a solve): p + R a at the nearest IMU sample, moved by the velocity to the fix time."""
    g = problem.gnss
    t = traj.t_s
    r = np.full((len(g), 3), np.nan)
    inside = (g.t_s >= t[0]) & (g.t_s <= t[-1]) & problem.fixes_as_measurements()
    if not inside.any():
        return r
    j = np.clip(np.searchsorted(t, g.t_s[inside]), 0, len(t) - 1)
    j_prev = np.clip(j - 1, 0, len(t) - 1)
    j = np.where(np.abs(t[j_prev] - g.t_s[inside]) < np.abs(t[j] - g.t_s[inside]), j_prev, j)
    dt = g.t_s[inside] - t[j]
    pred = traj.pos_n[j] + traj.vel_n[j] * dt[:, None] + np.einsum("kij,j->ki", traj.R_nb[j], g.lever_arm_b_m)
    r[inside] = g.antenna_pos_n[inside] - pred
    return r


def postfit_outliers(problem: Problem, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """((N,) excursions, (N,) beyond the gate): the fixes the post-fit residuals ``r`` condemn (module docstring)."""
    g = problem.gnss
    sc = problem.settings.gnss.screening
    gate = chi2_quantile(problem.settings.gnss.gate_probability, 3)
    have = np.isfinite(r).all(axis=1)
    # a solver's own error (the filter's linearisation, a few centimetres) must not condemn a centimetre-level fix
    sigma = np.sqrt(g.fix_sigma_n**2 + RESIDUAL_SLACK_M**2)
    beyond = have & (np.sum((np.nan_to_num(r) / sigma) ** 2, axis=1) > gate)
    excursion = np.zeros(len(g), bool)
    idx = np.flatnonzero(have)
    if len(idx) >= 3:
        t = g.t_s[idx]
        d = np.diff(r[idx], axis=0)
        dt = np.diff(t)
        step = np.median(dt)
        linked = (np.diff(idx) == 1) & (dt < 2.5 * step)
        w = g.white_sigma_n[idx]
        gm_w = np.array([g.gm_transition(x)[1] for x in dt]) if g.use_gm else np.zeros((len(dt), 3))
        sig = np.sqrt(w[1:] ** 2 + w[:-1] ** 2 + gm_w**2 + RESIDUAL_SLACK_M**2)
        # a solution pulled towards a fault makes the residuals ramp next to it: only jumps of the fault's size
        # (at least half the largest) make an excursion
        size = np.linalg.norm(np.where(linked[:, None], d, 0.0), axis=1)
        min_jump = max(RESIDUAL_MIN_JUMP_M, 0.5 * float(size.max(initial=0.0)))
        bad, _ = excursions(t, d, sig, linked, chi2_quantile(sc.jump_probability, 3), min_jump)
        excursion[idx[list(bad)]] = True
    return excursion, beyond


def gnss_sigma_scale(problem: Problem, traj, r: np.ndarray) -> float:
    """Estimated factor on the GNSS position σ from the post-fit residuals ``r`` of the used fixes (NaN without
    them, or without the redundancy to tell: module docstring)."""
    g = problem.gnss
    ok = np.isfinite(r).all(axis=1) & g.position_ok
    if traj.cov_nav is None or ok.sum() < 10:
        return float("nan")
    j = np.clip(np.searchsorted(traj.t_s, g.t_s[ok]), 0, len(traj.t_s) - 1)
    P = np.diagonal(traj.cov_nav[j][:, :3, :3], axis1=1, axis2=2)
    s2 = g.fix_sigma_n[ok] ** 2
    redundancy = np.maximum(1.0 - P / s2, 0.0)
    if redundancy.mean() < MIN_REDUNDANCY:
        return float("nan")
    return float(np.sqrt(np.sum(r[ok] ** 2 / s2) / np.sum(redundancy)))


def with_gnss_sigma_scaled(problem: Problem, scale: float) -> Problem:
    """``problem`` with every GNSS position σ (white and correlated parts) multiplied by ``scale``."""
    g = problem.gnss
    return dataclasses.replace(problem, gnss=dataclasses.replace(
        g, fix_sigma_n=g.fix_sigma_n * scale, white_sigma_n=g.white_sigma_n * scale, gm_sigma_n=g.gm_sigma_n * scale))


def with_gnss_excluded(problem: Problem, excluded: np.ndarray) -> Problem:
    """``problem`` with the fixes ``excluded`` (N,) bool taken out on top of the screening's."""
    sc = problem.gnss.screening
    base = problem.base_position_ok
    ok = base & ~excluded
    reason = tuple(r if not (excluded[i] and base[i]) else "post-fit residual beyond the GNSS gate"
                   for i, r in enumerate(sc.reason))
    screening = GnssScreening(ok, sc.velocity_ok, reason, sc.jumps)
    return dataclasses.replace(problem, gnss=dataclasses.replace(problem.gnss, screening=screening))


def solve(fn, problem: Problem, settings, progress=None):
    """``fn(problem, settings, progress)`` with the post-fit checks of the module docstring; every solve after the
    first gets ``start=`` the solution in hand, which the solver starts from (its warm start: the states, the
    stamps its time offsets ended on). The output's statistics gain ``details.solves``,
    ``details.gnss_excluded_after_fit`` (the fixes the loop took out), ``details.gnss_sigma_scale_estimate`` and
    ``details.gnss_sigma_scale`` (the factor applied, 1 when none); its timings ``postfit_solves``, the time of the
    solves before the last."""
    base_ok = problem.base_position_ok
    t_last = time.perf_counter()
    out = fn(problem, settings, progress)
    solves = 1
    earlier = 0.0                   # the time of the solves before the last (timings_s.postfit_solves)
    r = postfit_gnss_residuals(problem, out.trajectory)
    # the σ first, from the fixes outside excursions (a burst would inflate the estimate; the gate would cut the
    # tail a too optimistic receiver makes), then the exclusions with the σ as they should be
    excursion, _ = postfit_outliers(problem, r)
    scale = gnss_sigma_scale(with_gnss_excluded(problem, excursion & base_ok), out.trajectory, r)
    applied = scale if np.isfinite(scale) and scale > SIGMA_SCALE_LIMIT else 1.0
    if applied != 1.0:
        problem = with_gnss_sigma_scaled(problem, applied)
    excluded = np.zeros(len(problem.gnss), bool)
    stale = applied != 1.0          # the σ changed: the solution in hand is not this problem's
    considered = max(int(in_motion(base_ok & np.isfinite(r).all(axis=1), problem.gnss_at_rest()).sum()), 1)
    while solves < MAX_SOLVES:
        excursion, beyond = postfit_outliers(problem, r)
        new = (excursion | beyond) & base_ok
        if new.sum() > MAX_EXCLUDED_FRACTION * considered or (np.array_equal(new, excluded) and not stale):
            break
        excluded, stale = new, False
        earlier += time.perf_counter() - t_last
        t_last = time.perf_counter()
        # from the solution in hand (the solver's warm start: its states, the stamps its time offsets ended on)
        out = fn(with_gnss_excluded(problem, excluded), settings, progress, start=out)
        solves += 1
        r = postfit_gnss_residuals(problem, out.trajectory)
    details = dict(out.stats.details, solves=solves, gnss_excluded_after_fit=int(excluded.sum()),
                   gnss_sigma_scale_estimate=scale, gnss_sigma_scale=applied)
    if earlier:
        out.timings_s["postfit_solves"] = earlier
    return dataclasses.replace(out, stats=dataclasses.replace(out.stats, details=details), warm=None)


__all__ = ["solve", "postfit_gnss_residuals", "postfit_outliers", "gnss_sigma_scale", "with_gnss_excluded",
           "with_gnss_sigma_scaled", "MAX_SOLVES", "SIGMA_SCALE_LIMIT", "MIN_REDUNDANCY"]
