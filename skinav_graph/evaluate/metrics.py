"""Error series, their 1-sigma from the solution covariance, and the summary statistics of metrics.json.

Sign conventions: the reported errors are *solution minus reference* in E, N, h (h = −D), vE, vN, vD and
roll, pitch, heading (Euler-angle differences wrapped to (−180, 180] degrees). The NEES uses the 9-state error
in the order and sense of ``Trajectory.cov_nav``: δx = (p_ref − p_sol, v_ref − v_sol, φ_n) with
R_ref = Exp(φ_n) R_sol, i.e. truth ⊖ estimate for every block, so cross-covariances keep their sign.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..nav.chi2 import chi2_bounds
from ..core.errors import DataError
from ..nav.rotations import attitude_error_n, euler_from_R, euler_jacobian_phi_n, wrap_angle

# The stable keys of metrics.json, in the column order of ErrorSeries.values.
ERROR_KEYS = ("e", "n", "h", "ve", "vn", "vd", "roll", "pitch", "heading")
ERROR_UNITS = ("m", "m", "m", "m/s", "m/s", "m/s", "deg", "deg", "deg")
POSITION_KEYS, VELOCITY_KEYS, ATTITUDE_KEYS = ERROR_KEYS[:3], ERROR_KEYS[3:6], ERROR_KEYS[6:]
# Index into cov_nav (pn, pe, pd, vn, ve, vd, φ) of each position/velocity key; h = −D has the variance of D.
_COV_INDEX = {"e": 1, "n": 0, "h": 2, "ve": 4, "vn": 3, "vd": 5}
NAV_DOF = 9


@dataclass(frozen=True, eq=False)
class ErrorSeries:
    """Errors (solution − reference) at the solution's times; ``values``/``sigma`` columns follow ``keys``."""

    t_s: np.ndarray
    values: np.ndarray               # (N, 9): m, m/s, deg
    sigma: np.ndarray | None = None  # (N, 9) 1-sigma from the solution's cov_nav, same units
    keys: tuple[str, ...] = ERROR_KEYS
    units: tuple[str, ...] = ERROR_UNITS

    def __post_init__(self) -> None:
        for name in ("t_s", "values", "sigma"):
            a = getattr(self, name)
            if a is not None:
                a = np.array(a, float)
                a.setflags(write=False)
                object.__setattr__(self, name, a)
        n, k = len(self.t_s), len(self.keys)
        if self.values.shape != (n, k) or (self.sigma is not None and self.sigma.shape != (n, k)):
            raise DataError(f"ErrorSeries: values/sigma must be ({n}, {k})")

    def __len__(self) -> int:
        return len(self.t_s)

    def _col(self, key: str) -> int:
        if key not in self.keys:
            raise DataError(f"ErrorSeries: unknown key {key!r}; keys are {self.keys}")
        return self.keys.index(key)

    def __getitem__(self, key: str) -> np.ndarray:
        return self.values[:, self._col(key)]

    def sigma_of(self, key: str) -> np.ndarray | None:
        return None if self.sigma is None else self.sigma[:, self._col(key)]

    @property
    def horizontal_m(self) -> np.ndarray:
        return np.hypot(self["e"], self["n"])

    @property
    def position_3d_m(self) -> np.ndarray:
        return np.sqrt(self["e"] ** 2 + self["n"] ** 2 + self["h"] ** 2)

    def select(self, mask) -> "ErrorSeries":
        return ErrorSeries(self.t_s[mask], self.values[mask], None if self.sigma is None else self.sigma[mask],
                           self.keys, self.units)

    def at(self, t_s) -> np.ndarray:
        """Errors linearly interpolated at ``t_s`` (inside the series' span), (M, 9). Attitude columns are
        interpolated as numbers: fine between the closely spaced samples of a full-rate solution."""
        t = np.atleast_1d(np.asarray(t_s, float))
        if t.min() < self.t_s[0] or t.max() > self.t_s[-1]:
            raise DataError(f"ErrorSeries.at: times leave the series span [{self.t_s[0]}, {self.t_s[-1]}] s")
        return np.stack([np.interp(t, self.t_s, self.values[:, j]) for j in range(len(self.keys))], axis=1)


def error_values(pos_sol: np.ndarray, vel_sol: np.ndarray, R_sol: np.ndarray,
                 pos_ref: np.ndarray, vel_ref: np.ndarray, R_ref: np.ndarray) -> np.ndarray:
    """(N, 9) errors solution − reference in ERROR_KEYS order (m, m/s, deg)."""
    dp = np.asarray(pos_sol) - np.asarray(pos_ref)
    dv = np.asarray(vel_sol) - np.asarray(vel_ref)
    datt = np.degrees(wrap_angle(euler_from_R(R_sol) - euler_from_R(R_ref)))
    return np.column_stack([dp[:, 1], dp[:, 0], -dp[:, 2], dv[:, 1], dv[:, 0], dv[:, 2], datt])


def error_sigma(cov_nav: np.ndarray, R_nb: np.ndarray) -> np.ndarray:
    """(N, 9) 1-sigma in ERROR_KEYS order from (N, 9, 9) cov_nav; attitude through the Euler Jacobian at R_nb."""
    P = np.asarray(cov_nav, float)
    var = np.diagonal(P, axis1=1, axis2=2)
    out = np.empty((len(P), len(ERROR_KEYS)))
    for j, key in enumerate(ERROR_KEYS[:6]):
        out[:, j] = var[:, _COV_INDEX[key]]
    J = euler_jacobian_phi_n(R_nb)
    P_euler = J @ P[:, 6:9, 6:9] @ np.swapaxes(J, 1, 2)
    out[:, 6:] = np.degrees(np.degrees(np.diagonal(P_euler, axis1=1, axis2=2)))   # rad² -> deg²
    return np.sqrt(np.maximum(out, 0.0))


def nav_error_state(pos_sol, vel_sol, R_sol, pos_ref, vel_ref, R_ref) -> np.ndarray:
    """(N, 9) δx = truth ⊖ estimate in cov_nav order (pn, pe, pd, vn, ve, vd, φ_n)."""
    return np.column_stack([np.asarray(pos_ref) - np.asarray(pos_sol), np.asarray(vel_ref) - np.asarray(vel_sol),
                            attitude_error_n(R_sol, R_ref)])


def nees(delta: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Normalized estimation error squared δᵀ P⁻¹ δ per sample, (N,).

    Singular covariances (a state held exactly) use the pseudo-inverse: directions with eigenvalues below
    1e-12 of the largest are left out (their error is not scored, the dof stays nominal)."""
    d = np.asarray(delta, float)
    P = np.asarray(cov, float)
    try:
        L = np.linalg.cholesky(P)
    except np.linalg.LinAlgError:
        lam, V = np.linalg.eigh(P)
        y = np.einsum("nji,nj->ni", V, d)
        keep = lam > 1e-12 * lam[:, -1:]
        return np.sum(np.where(keep, y ** 2 / np.where(keep, lam, 1.0), 0.0), axis=1)
    z = np.linalg.solve(L, d[..., None])[..., 0]
    return np.einsum("ni,ni->n", z, z)


def json_float(x) -> float:
    """A plain Python float for metrics.json; undefined values are NaN (json.dumps writes NaN, and the
    campaign tables aggregate with nanmax/nanmean), infinities too."""
    x = float(x)
    return x if np.isfinite(x) else float("nan")


def rms(values: np.ndarray) -> np.ndarray:
    """Column RMS of (N, k) values; NaN where there are no samples."""
    v = np.asarray(values, float)
    return np.sqrt(np.mean(v ** 2, axis=0)) if len(v) else np.full(v.shape[1], np.nan)


def max_abs(values: np.ndarray) -> np.ndarray:
    v = np.asarray(values, float)
    return np.max(np.abs(v), axis=0) if len(v) else np.full(v.shape[1], np.nan)


def by_key(values: np.ndarray, keys: tuple[str, ...] = ERROR_KEYS) -> dict[str, float]:
    return {k: json_float(v) for k, v in zip(keys, values)}


def norm_rms(values: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """Column RMS of error/σ over the samples with σ > 0 (NaN for a column without any)."""
    v, s = np.asarray(values, float), np.asarray(sigma, float)
    ok = s > 0
    z = np.where(ok, v / np.where(ok, s, 1.0), 0.0)
    n = ok.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, np.sqrt((z ** 2).sum(axis=0) / np.maximum(n, 1)), np.nan)


def nees_summary(nees_values: np.ndarray | None, dof: int) -> dict:
    """{"mean", "dof", "fraction_in_95", "bounds_95", "consistent"}; NaN values without a covariance or samples.

    ``consistent`` says whether the mean NEES lies inside the two-sided 95 % χ²(dof) bounds ``bounds_95``. The
    samples of one run are strongly correlated (the errors are slow), so the whole run counts as one sample:
    the bounds are those of a single χ²(dof) value — loose, and a solution outside them is clearly too
    optimistic (above) or too pessimistic (below) about its own errors."""
    lo, hi = chi2_bounds(dof)
    if nees_values is None or len(nees_values) == 0:
        return {"mean": float("nan"), "dof": dof, "fraction_in_95": float("nan"), "bounds_95": [lo, hi],
                "consistent": None}
    v = np.asarray(nees_values, float)
    mean = json_float(v.mean())
    return {"mean": mean, "dof": dof, "fraction_in_95": json_float(np.mean((v >= lo) & (v <= hi))),
            "bounds_95": [lo, hi], "consistent": bool(lo <= mean <= hi) if np.isfinite(mean) else None}
