"""The quality verdict every solution carries: did the solver converge, and do its residuals fit their σ?

A solver can return a trajectory that is far from the truth without any error — a batch optimization that
settled in a wrong minimum, a filter that lost track in a GNSS burst. What betrays it are the measurements:
their residuals grow beyond the noise the models expect and the gates start rejecting clean data. The checks:

``convergence``
    the optimizer stopped at its iteration limit (failed), or needed a fallback such as QR for Cholesky
    (noted as a warning).
``<kind> residuals`` (gnss_pos, gnss_vel, mag; tightly coupled also pseudorange and range_rate, one satellite's
    measurement each)
    the mean normalised residual squared of the accepted measurements against its χ² expectation, the number of
    components: ratio = mean NIS / dof. A filter's innovations (normalised by their predicted covariance S)
    have ratio ≈ 1, a smoother's post-fit residuals (normalised by the measurement σ alone) ≤ 1. Above
    ``RATIO_WARNING`` (the residuals 1.3× larger than their σ, the bound the consistency tests use) a
    warning, above ``RATIO_FAILED`` (√3 ≈ 1.7×) failed. The magnetometer's ratio is robust: the median NIS
    over its χ²(3) median (1 for residuals that fit). Its samples are chosen before a filter's pass, by the shared
    gates at the smoothed solution, and the filter applies them ungated; its innovations then carry what the
    forward pass went through on the way — the seconds before the heading settles in a record that starts in
    motion, the seconds after an IMU gap, a disturbance just under the gates being absorbed — with NIS of tens
    to hundreds on a minority of samples, which a mean turns into a failed verdict on a right solution (issue
    19: ekf_rts "mag residuals 1.81× their σ" on a solution as good as the graph's). A heading that is wrong
    moves every residual, and the median with them.
``gnss_pos fit``
    the size of the post-fit residuals of the accepted GNSS positions against the σ the *receiver* reported —
    the trajectory against the fixes, the same for every solver (:func:`skinav_graph.solvers.robust.postfit_gnss_residuals`):
    mean (r/σ)² per component. The residual check above normalises by the σ the solver used, which a solver can
    inflate (the robust loop scales the GNSS σ when its residuals are larger than the receiver says; a filter's
    innovation covariance grows with its own uncertainty), so a solution metres off its fixes could pass it.
    Above ``FIT_WARNING`` (residuals 3× the receiver's σ: a receiver three times optimistic about its slow
    error gives 2–3×) a warning, above ``FIT_FAILED`` (5×: metres off an L1 float fix) failed.
``<kind> rejections``
    the fraction of measurements the gates rejected (the screened GNSS fixes not counted: they were never
    offered to the solver; the GNSS fixes at rest not counted either when the run has some in motion — a static
    phase of minutes is easy to fit and would dilute the fraction): above 10 % a warning, above 50 % failed — a
    solution that rejects most of the clean-looking fixes in motion has lost track (a diverged solution rejects
    60–95 % of them, a 3 m GNSS step over 15 s of a one-minute run 27 %). The magnetometer's rejections are at most a warning: a local
    disturbance (a lift station, a start hut, rebar under the snow) takes out many samples of a solution that
    is right, and a solution that lost track shows it in its GNSS checks; the warning says how much of the
    magnetometer was not used.

The verdict is the worst status of the checks. It is printed, written to summary.json and shown at the top of
the report; a failed verdict makes the ``solve`` command exit with status 3 after writing every output (see
the docs, architecture/robustness: the outputs are there to be looked at, but nothing downstream should take them as a result).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..data.solution import SolverOutput
from ..nav.chi2 import chi2_quantile

RATIO_WARNING = 1.3**2
RATIO_FAILED = 3.0
FIT_WARNING = 3.0**2
FIT_FAILED = 5.0**2
REJECT_WARNING = 0.10
REJECT_FAILED = 0.50
MIN_MOTION_FIXES = 10     # fewer GNSS fixes in motion: the fraction is taken over all of them
STATUSES = ("ok", "warning", "failed")
_DOF = {"gnss_pos": 3, "gnss_vel": 3, "mag": 3, "pseudorange": 1, "range_rate": 1, "carrier": 1}


@dataclass(frozen=True)
class Check:
    name: str
    status: str            # ok, warning, failed
    value: float
    limit: str             # what was expected
    text: str

    def to_dict(self) -> dict:
        return {"name": self.name, "status": self.status, "value": float(self.value), "expected": self.limit,
                "text": self.text}


@dataclass(frozen=True)
class Quality:
    verdict: str
    checks: tuple[Check, ...]

    @property
    def failed(self) -> bool:
        return self.verdict == "failed"

    def problems(self) -> list[Check]:
        return [c for c in self.checks if c.status != "ok"]

    def line(self) -> str:
        """One line for the printout."""
        bad = self.problems()
        if not bad:
            return "ok"
        return f"{self.verdict}: " + "; ".join(c.text for c in bad)

    def to_dict(self) -> dict:
        return {"verdict": self.verdict, "checks": [c.to_dict() for c in self.checks]}


def _status(value: float, warn: float, fail: float) -> str:
    return "failed" if value > fail else "warning" if value > warn else "ok"


def in_motion(usable: np.ndarray, at_rest: np.ndarray) -> np.ndarray:
    """The ``usable`` GNSS fixes not ``at_rest`` — what a rejected or excluded fraction is taken over (a static
    phase of minutes is fitted whatever happens in the run) — or all ``usable`` ones when fewer than
    ``MIN_MOTION_FIXES`` are in motion."""
    moving = usable & ~at_rest
    return moving if moving.sum() >= MIN_MOTION_FIXES else usable


def gnss_fit_ratio(out: SolverOutput, t_s: np.ndarray, residual_n: np.ndarray, sigma_n: np.ndarray,
                   used: np.ndarray) -> float:
    """Mean (r/σ)² per component of the post-fit residuals ``residual_n`` (N, 3) of the fixes at ``t_s`` against
    their reported σ, over the fixes ``used`` (position used by the solver) that its gnss_pos innovations accept
    (all used ones when it has none); NaN when none."""
    ok = np.asarray(used, bool) & np.isfinite(residual_n).all(axis=1)
    inn = out.innovations_of("gnss_pos")
    if inn is not None and len(inn):
        ok &= np.isin(t_s, inn.t_s[inn.accepted])
    if not ok.any():
        return float("nan")
    return float(np.mean((residual_n[ok] / sigma_n[ok]) ** 2))


def assess(out: SolverOutput, screened_t_s: np.ndarray | None = None, static_t_s: np.ndarray | None = None,
           gnss_fit: float | None = None) -> Quality:
    """The verdict of ``out``; ``screened_t_s`` are the times of the GNSS fixes the screening took out (they do
    not count as the solver's rejections: it never saw them), ``static_t_s`` those of the fixes at rest;
    ``gnss_fit`` the post-fit residual size against the receiver's σ (:func:`gnss_fit_ratio`)."""
    checks: list[Check] = []
    st = out.stats
    if not st.converged:
        checks.append(Check("convergence", "failed", float(st.iterations), "below the iteration limit",
                            f"stopped at the iteration limit ({st.iterations} iterations)"))
    elif st.fallbacks:
        checks.append(Check("convergence", "warning", float(st.iterations), "no fallback",
                            f"needed {', '.join(st.fallbacks)}"))
    else:
        checks.append(Check("convergence", "ok", float(st.iterations), "below the iteration limit",
                            f"{st.iterations} iterations"))
    for kind, dof in _DOF.items():
        inn = out.innovations_of(kind)
        if inn is None or len(inn) == 0:
            continue
        offered = np.ones(len(inn), bool)
        if kind == "gnss_pos" and screened_t_s is not None and len(screened_t_s):
            offered = ~np.isin(inn.t_s, screened_t_s)
        acc = inn.accepted & offered
        if acc.any():
            axes = np.isfinite(inn.sigma[acc]) & (inn.sigma[acc] < 1e3)      # partial velocities: fewer dof
            if kind == "mag":
                ratio, what = float(np.median(inn.nis[acc]) / chi2_quantile(0.5, dof)), "median NIS / its χ² median"
            else:
                ratio, what = float(np.sum(inn.nis[acc]) / max(int(axes.sum()), 1)), "mean NIS / dof"
            s = _status(ratio, RATIO_WARNING, RATIO_FAILED)
            checks.append(Check(f"{kind} residuals", s, ratio, f"≤ {RATIO_WARNING:.2f} ({what})",
                                f"{kind} residuals {np.sqrt(ratio):.2f}× their σ"))
        counted = offered
        if kind != "mag" and static_t_s is not None and len(static_t_s):
            counted = in_motion(offered, np.isin(inn.t_s, static_t_s))
        n = int(counted.sum())
        if n:
            frac = float((~inn.accepted & counted).sum() / n)
            s = _status(frac, REJECT_WARNING, math.inf if kind == "mag" else REJECT_FAILED)
            checks.append(Check(f"{kind} rejections", s, frac, f"≤ {REJECT_WARNING:.0%}",
                                f"{frac:.0%} of the {kind} measurements rejected"))
        if inn.label is not None and n:
            checks.extend(_satellite_checks(kind, inn, counted))
    if gnss_fit is not None and np.isfinite(gnss_fit):
        s = _status(gnss_fit, FIT_WARNING, FIT_FAILED)
        checks.append(Check("gnss_pos fit", s, gnss_fit, f"≤ {FIT_WARNING:.0f} (mean (r/σ)², the receiver's σ)",
                            f"the trajectory {np.sqrt(gnss_fit):.1f}× the receiver's σ off its accepted fixes"))
    verdict = max((c.status for c in checks), key=STATUSES.index, default="ok")
    return Quality(verdict, tuple(checks))


def _satellite_checks(kind: str, inn, counted: np.ndarray) -> list[Check]:
    """Raw GNSS: the satellite whose measurements were rejected most often (a wrong ephemeris, a multipath burst
    that lasted): named, a warning above the rejection warning share — the others carried the solution."""
    sats, idx = np.unique(inn.label[counted], return_inverse=True)
    n = np.bincount(idx)
    rej = np.bincount(idx, weights=(~inn.accepted[counted]).astype(float))
    frac = rej / np.maximum(n, 1)
    w = int(np.argmax(frac))
    s = "warning" if frac[w] > REJECT_WARNING else "ok"
    bad = int((frac > REJECT_WARNING).sum())
    return [Check(f"{kind} satellites", s, float(frac[w]), f"≤ {REJECT_WARNING:.0%} of any satellite's",
                  f"{sats[w]}: {frac[w]:.0%} of its {int(n[w])} {kind} measurements rejected"
                  + (f" ({bad} satellites above {REJECT_WARNING:.0%})" if bad > 1 else ""))]


def solver_failed(reason: str) -> Quality:
    """The verdict of a solver that stopped without a solution: failed, with its one-line ``reason``."""
    return Quality("failed", (Check("solver", "failed", math.nan, "a solution", f"no solution: {reason}"),))


__all__ = ["Check", "Quality", "assess", "solver_failed", "gnss_fit_ratio", "FIT_WARNING", "FIT_FAILED", "in_motion", "RATIO_WARNING", "RATIO_FAILED", "REJECT_WARNING", "REJECT_FAILED",
           "MIN_MOTION_FIXES"]
