"""Consistency pooled over many runs: are the solutions' σ honest?

One run holds few independent samples of the slow errors (the GNSS error is Gauss–Markov with τ of tens of
seconds, the turn-on biases are constants), so a single run's RMS(error/σ) scatters by ±40 %. Pooled over the
runs of several seeds the statistics settle: the RMS of error/σ per component should be near 1, and the mean
NEES (9 navigation states) inside the two-sided 95 % bounds of the mean of as many χ²(9) values as there are
runs — each run counted as one sample, because its samples are strongly correlated.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..nav.chi2 import mean_bounds
from .metrics import ERROR_KEYS, NAV_DOF
from .scoring import Evaluation


@dataclass(frozen=True)
class PooledConsistency:
    runs: int
    rms: np.ndarray            # (9,) RMS of the errors over every scored sample of every run (m, m/s, deg)
    norm_rms: np.ndarray       # (9,) RMS of error/σ
    mean_nees: float           # mean over the runs of each run's mean NEES
    nees_bounds: tuple[float, float]

    @property
    def nees_in_bounds(self) -> bool:
        return bool(self.nees_bounds[0] <= self.mean_nees <= self.nees_bounds[1])

    def norm_rms_within(self, lo: float = 0.7, hi: float = 1.3) -> bool:
        return bool(np.all((self.norm_rms >= lo) & (self.norm_rms <= hi)))

    def table(self) -> dict:
        return {"runs": self.runs, "rms": dict(zip(ERROR_KEYS, map(float, self.rms))),
                "norm_rms": dict(zip(ERROR_KEYS, map(float, self.norm_rms))), "mean_nees": self.mean_nees,
                "nees_bounds_95": list(self.nees_bounds), "nees_in_bounds": self.nees_in_bounds}


def pool(evaluations: Sequence[Evaluation]) -> PooledConsistency:
    """Pooled statistics of evaluations (one per run) of solutions that carry a covariance."""
    if not evaluations:
        raise ValueError("pool: no evaluations")
    e2, z2, nees = [], [], []
    for ev in evaluations:
        w = ev.in_window
        if ev.errors.sigma is None or ev.nees is None:
            raise ValueError("pool: a solution without covariance has no consistency")
        v = ev.errors.values[w]
        e2.append(v**2)
        z2.append((v / ev.errors.sigma[w]) ** 2)
        nees.append(float(ev.nees[w].mean()))
    return PooledConsistency(runs=len(evaluations), rms=np.sqrt(np.concatenate(e2).mean(axis=0)),
                             norm_rms=np.sqrt(np.concatenate(z2).mean(axis=0)), mean_nees=float(np.mean(nees)),
                             nees_bounds=mean_bounds(NAV_DOF, len(evaluations)))


__all__ = ["PooledConsistency", "pool"]
