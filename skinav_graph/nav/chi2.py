"""χ² distribution: CDF and quantiles for the gates, the consistency bounds and the quality verdicts.

Written here instead of importing ``scipy.stats``, which costs ~0.4 s of start-up for every command that
solves. The regularized lower incomplete gamma P(a, x) comes from its power series for x < a + 1 and from
its continued fraction (modified Lentz) otherwise, both to ~1e-14; quantiles invert the CDF by bisection on
a bracket, which is plenty fast for the handful of quantiles a run needs. The tests compare with SciPy.
"""
from __future__ import annotations

import math
from functools import lru_cache

_EPS = 1e-15
_TINY = 1e-300


def _gamma_pq(a: float, x: float) -> tuple[float, float]:
    """(P(a, x), Q(a, x) = 1 - P): regularized incomplete gammas, a > 0, x >= 0, each computed directly where
    it is small so that tail probabilities keep their relative accuracy."""
    if x <= 0.0:
        return 0.0, 1.0
    prefactor = math.exp(a * math.log(x) - x - math.lgamma(a))
    if x < a + 1.0:
        term = total = 1.0 / a
        ap = a
        for _ in range(10000):
            ap += 1.0
            term *= x / ap
            total += term
            if abs(term) < abs(total) * _EPS:
                break
        p = min(1.0, total * prefactor)
        return p, 1.0 - p
    b = x + 1.0 - a
    c = 1.0 / _TINY
    d = 1.0 / b
    h = d
    for i in range(1, 10000):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        d = _TINY if abs(d) < _TINY else d
        c = b + an / c
        c = _TINY if abs(c) < _TINY else c
        d = 1.0 / d
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < _EPS:
            break
    q = max(0.0, prefactor * h)
    return 1.0 - q, q


def chi2_cdf(x: float, dof: int) -> float:
    """P(χ²(dof) <= x)."""
    if dof <= 0:
        raise ValueError(f"chi-square degrees of freedom must be positive, got {dof}")
    return _gamma_pq(0.5 * dof, 0.5 * max(float(x), 0.0))[0]


@lru_cache(maxsize=256)
def chi2_quantile(probability: float, dof: int) -> float:
    """x with P(χ²(dof) <= x) = ``probability`` (0 < probability < 1)."""
    p = float(probability)
    if not 0.0 < p < 1.0:
        raise ValueError(f"probability must be inside (0, 1), got {probability}")
    if dof <= 0:
        raise ValueError(f"chi-square degrees of freedom must be positive, got {dof}")
    upper = p > 0.5                 # solve on the smaller tail: Q(x) = 1 - p, or P(x) = p

    def below(x: float) -> bool:     # is the quantile above x?
        pq = _gamma_pq(0.5 * dof, 0.5 * x)
        return pq[1] > 1.0 - p if upper else pq[0] < p

    lo, hi = 0.0, max(1.0, float(dof))
    while below(hi):
        lo, hi = hi, 2.0 * hi
    for _ in range(400):
        mid = 0.5 * (lo + hi)
        if below(mid):
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-13 * hi:
            break
    return 0.5 * (lo + hi)


def chi2_bounds(dof: int, probability: float = 0.95) -> tuple[float, float]:
    """Two-sided bounds containing ``probability`` of a χ²(dof) variable."""
    a = 0.5 * (1.0 - probability)
    return chi2_quantile(a, dof), chi2_quantile(1.0 - a, dof)


def mean_bounds(dof: int, samples: int, probability: float = 0.95) -> tuple[float, float]:
    """Two-sided bounds of the mean of ``samples`` independent χ²(dof) values (sum ~ χ²(dof·samples))."""
    lo, hi = chi2_bounds(dof * samples, probability)
    return lo / samples, hi / samples


__all__ = ["chi2_cdf", "chi2_quantile", "chi2_bounds", "mean_bounds"]
