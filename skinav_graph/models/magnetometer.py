"""The magnetometer as every estimator models it (the paper's Eq. 3 with its disturbance).

    m_b = R_nbᵀ (h_n + δh_n) + d_slow + d_fast + w

* h_n: the reference field at the run origin (WMM2025 for the run date);
* δh_n: the local field's difference from the model, a random constant in the n frame (``field_error:
  estimate``). WMM describes the core field; the crust adds ~0.3–0.5° of declination and inclination and
  0.1–0.5 µT of magnitude, more in the mountains. Taken as exact, that error turns into attitude error (the
  magnetometer then pulls roll and pitch by the inclination error and the heading by the declination error).
  Its prior is the declination, inclination and magnitude σ mapped to NED (:func:`field_error_covariance`).
  The inclination and magnitude are seen as the body turns (an n-frame constant against the body-frame
  d_slow); the declination only where the GNSS makes the heading observable, so its prior is the honest
  σ of the model's declination (``model.alignment.declination_sigma_deg``, the same number the alignment's
  heading uses);
* d_slow: what the hard/soft-iron calibration left, a first-order Gauss–Markov process (σ, τ of the
  magnetometer profile's residual: minutes) — estimated with the trajectory (``disturbance: estimate``) or
  folded into the noise (``none``);
* d_fast: small unmodelled disturbances that the gate lets through (the fringes of local anomalies, soft-iron
  residuals that turn with the attitude), Gauss–Markov with ``fast_disturbance_sigma_uT`` and
  ``fast_disturbance_tau_s`` (about a second): an estimator that took it for white noise would average it down
  and pull the attitude by it. The EKF carries it as a state; the factor graph, which averages the samples of a
  keyframe interval, gives each average the exact variance of the averaged process;
* w: white noise of the profile.

With a magnetometer–IMU time offset δt_m (:mod:`.timing`) the sample is taken at IMU time t_m + δt_m, when the
body has turned by ω δt_m: m_b = Exp(−ω δt_m) R_nbᵀ (h_n + δh_n) + d, to first order a change −ω × m δt_m.

Gating, one rule for both solvers: a sample (or block) whose field magnitude differs from the estimated
|h_n + δh_n| by more than ``norm_gate_uT`` is a local anomaly (the magnitude does not depend on the attitude, so
this works before any estimate exists); a block of about a second (the graph's keyframe interval, the EKF's
1-s windows) whose mean residual at the smoothed solution — in the n frame, where an anomaly is a fixed
vector — has a normalised square above the χ²(3) quantile ``gate_probability`` is rejected
(:func:`screen_samples`); the samples within ``reject_neighbours_s`` of a rejected one go with it (an anomaly's
tails). The smoothed solution knows the attitude on both sides of an anomaly; a forward filter, gating on its
innovations, follows the anomaly's slow rise into its disturbance states and lets it through.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..nav.chi2 import chi2_quantile
from ..core.errors import SolverError
from ..nav.rotations import skew
from ..sensors.profiles import gauss_markov_mean_variance
from ..core.settings import setting
from ..nav.earth import reference_field_n_uT

DISTURBANCES = ("estimate", "none")
FIELD_ERRORS = ("estimate", "none")
GATE_BLOCK_S = 1.0      # the gates average about a second of samples (the graph: its 1-s keyframe blocks)


@dataclass(frozen=True)
class MagModelSettings:
    """How the estimators model the magnetometer (``model.mag``)."""

    disturbance: str = setting("estimate", choices=DISTURBANCES,
                               doc="slow body-frame disturbance d_m of Eq. 3 (the calibration residual, σ and τ "
                               "of the magnetometer profile): estimate it, or none (its σ is added to the noise)")
    fast_disturbance_sigma_uT: float = setting(0.3, doc="σ of the fast disturbance (unmodelled small "
                                               "disturbances correlated over about a second; 0: none)",
                                               unit="µT", range=(0.0, 100.0))
    fast_disturbance_tau_s: float = setting(1.0, doc="its correlation time (≈ anomaly size / speed)", unit="s",
                                            range=(0.01, 1000.0))
    field_error: str = setting("estimate", choices=FIELD_ERRORS,
                               doc="the local field's difference from WMM (a constant in the n frame): estimate "
                               "it, with the declination σ of model.alignment.declination_sigma_deg and the "
                               "inclination and magnitude σ below, or none (WMM taken as exact)")
    inclination_sigma_deg: float = setting(0.5, doc="1-sigma error of the WMM inclination at the site",
                                           unit="°", range=(0.0, 30.0))
    magnitude_sigma_uT: float = setting(0.5, doc="1-sigma error of the WMM field magnitude at the site",
                                        unit="µT", range=(0.0, 50.0))
    gate_probability: float = setting(0.999, doc="a magnetometer block (about a second of samples) whose mean "
                                      "residual at the smoothed solution has a normalised square above this χ²(3) "
                                      "quantile is rejected", range=(0.5, 1.0 - 1e-12))
    norm_gate_uT: float = setting(1.0, doc="a sample or block whose field magnitude differs from the estimated "
                                  "local field's by more than this is a local anomaly and rejected", unit="µT",
                                  range=(0.0, 1000.0), open_low=True)
    reject_neighbours_s: float = setting(1.0, doc="the samples this close to a rejected one are rejected too "
                                         "(an anomaly's fringes pass the gate but still bias the attitude)",
                                         unit="s", range=(0.0, 60.0))


@dataclass(frozen=True, eq=False)
class MagModel:
    """The magnetometer model of one run."""

    settings: MagModelSettings
    field_n_uT: np.ndarray           # (3,) reference field at the origin, NED
    white_sigma_uT: float
    slow_sigma_uT: float             # d_slow σ (0 if none)
    slow_tau_s: float
    fast_sigma_uT: float
    fast_tau_s: float
    field_error_cov_n: np.ndarray | None = None   # (3, 3) prior of δh_n (None: WMM taken as exact)

    @property
    def estimate_slow(self) -> bool:
        return self.settings.disturbance == "estimate" and self.slow_sigma_uT > 0

    @property
    def estimate_field(self) -> bool:
        return self.field_error_cov_n is not None

    def sample_variance(self) -> float:
        """Per-axis variance of one sample's noise that no state carries (white, plus d_slow when it is not
        estimated)."""
        v = self.white_sigma_uT**2
        if not self.estimate_slow:
            v += self.slow_sigma_uT**2
        return v

    def block_variance(self, count: np.ndarray, span_s: np.ndarray) -> np.ndarray:
        """Per-axis variance of the mean of ``count`` samples spread over ``span_s``: white/count, the averaged
        fast disturbance, and d_slow when it is not estimated."""
        v = self.white_sigma_uT**2 / np.maximum(np.asarray(count, float), 1.0)
        if self.fast_sigma_uT > 0:
            v = v + gauss_markov_mean_variance(self.fast_sigma_uT, self.fast_tau_s, span_s)
        if not self.estimate_slow:
            v = v + self.slow_sigma_uT**2
        return v

    def local_field(self, dh_n: np.ndarray | None = None) -> np.ndarray:
        """h_n + δh_n: the field the magnetometer sees (the reference without an estimate)."""
        return self.field_n_uT if dh_n is None else self.field_n_uT + np.asarray(dh_n, float)

    def predicted(self, R_nb: np.ndarray, d_b: np.ndarray | None = None, dh_n: np.ndarray | None = None
                  ) -> np.ndarray:
        """R_nbᵀ (h_n + δh_n) (+ d_b), batched over leading axes."""
        m = np.einsum("...ji,j->...i", np.asarray(R_nb), self.local_field(dh_n))
        return m if d_b is None else m + d_b

    def attitude_jacobian(self, R_nb: np.ndarray, dh_n: np.ndarray | None = None) -> np.ndarray:
        """(3, 3) ∂(R_nbᵀ h)/∂φ_n for R_true = Exp(φ_n) R_est: R_nbᵀ [h×], h = h_n + δh_n."""
        return np.asarray(R_nb).T @ skew(self.local_field(dh_n))

    def field_jacobian(self, R_nb: np.ndarray) -> np.ndarray:
        """(3, 3) ∂(R_nbᵀ (h_n + δh_n))/∂δh_n: R_nbᵀ."""
        return np.asarray(R_nb).T

    @staticmethod
    def offset_jacobian(predicted_b: np.ndarray, omega_nb_b: np.ndarray) -> np.ndarray:
        """(3,) ∂m/∂δt_m of the sample taken δt_m later on the IMU clock: −ω × m (the body turned by ω δt_m)."""
        return -np.cross(omega_nb_b, predicted_b)

    @property
    def first_gate_uT(self) -> float:
        """The magnitude gate before any estimate: ``norm_gate_uT`` widened by 2σ of what is not known yet — the
        slow disturbance (it changes |m| by up to |d| as the body turns) and the reference's magnitude error."""
        u2 = self.slow_sigma_uT**2
        if self.estimate_field:
            u2 += self.settings.magnitude_sigma_uT**2
        return self.settings.norm_gate_uT + 2.0 * float(np.sqrt(u2))

    def magnitude_ok(self, field_b_uT: np.ndarray, dh_n: np.ndarray | None = None, first: bool = False
                     ) -> np.ndarray:
        """(N,) bool: the field magnitude is within ``norm_gate_uT`` of the (estimated) local field's (``first``:
        before any estimate, within :attr:`first_gate_uT` of the reference's)."""
        gate = self.first_gate_uT if first else self.settings.norm_gate_uT
        return np.abs(np.linalg.norm(field_b_uT, axis=-1) - np.linalg.norm(self.local_field(dh_n))) <= gate

    def field_summary(self, dh_n: np.ndarray, cov_n: np.ndarray | None) -> dict:
        """The estimated local field against the reference: declination, inclination (°) and magnitude (µT)
        differences with their 1-sigma (from the covariance of δh_n, to first order)."""
        h = self.field_n_uT
        J = _dim_jacobian(h)                          # ∂(D, I, F)/∂h
        hl = self.local_field(dh_n)
        dD, dI, dF = _dim(hl) - _dim(h)
        out = {"declination_deg": float(np.degrees(dD)), "inclination_deg": float(np.degrees(dI)),
               "magnitude_uT": float(dF), "field_n_uT": [float(v) for v in hl]}
        if cov_n is not None:
            s = np.sqrt(np.maximum(np.diag(J @ cov_n @ J.T), 0.0))
            out.update(declination_sigma_deg=float(np.degrees(s[0])), inclination_sigma_deg=float(np.degrees(s[1])),
                       magnitude_sigma_uT=float(s[2]))
        return out


def _dim(h: np.ndarray) -> np.ndarray:
    """(declination, inclination (rad), magnitude) of an NED field."""
    H = np.hypot(h[0], h[1])
    return np.array([np.arctan2(h[1], h[0]), np.arctan2(h[2], H), np.linalg.norm(h)])


def _dim_jacobian(h: np.ndarray) -> np.ndarray:
    """(3, 3) ∂(declination, inclination, magnitude)/∂h_n."""
    n, e, d = h
    H2 = n * n + e * e
    H = np.sqrt(H2)
    F2 = H2 + d * d
    return np.array([[-e / H2, n / H2, 0.0],
                     [-d * n / (H * F2), -d * e / (H * F2), H / F2],
                     [n, e, d] / np.sqrt(F2)])


def field_error_covariance(h_n: np.ndarray, declination_sigma_deg: float, inclination_sigma_deg: float,
                           magnitude_sigma_uT: float) -> np.ndarray:
    """(3, 3) NED covariance of δh_n from independent declination, inclination and magnitude errors:
    J diag(σ_D², σ_I², σ_F²) Jᵀ with J = ∂h/∂(D, I, F), whose columns are orthogonal (east-ish, the tilt of h in
    its vertical plane, along h). A zero σ leaves that direction out (a floor of 1e-6 µT keeps it regular)."""
    h = np.asarray(h_n, float)
    F = float(np.linalg.norm(h))
    D, I = np.arctan2(h[1], h[0]), np.arctan2(h[2], np.hypot(h[0], h[1]))
    J = np.column_stack([F * np.cos(I) * np.array([-np.sin(D), np.cos(D), 0.0]),
                         F * np.array([-np.sin(I) * np.cos(D), -np.sin(I) * np.sin(D), np.cos(I)]),
                         h / F])
    s = np.array([np.radians(declination_sigma_deg), np.radians(inclination_sigma_deg), magnitude_sigma_uT])
    C = J @ np.diag(s**2) @ J.T
    return 0.5 * (C + C.T) + np.eye(3) * 1e-12


def running_mean(t_s: np.ndarray, values: np.ndarray, span_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(mean, count): the mean of ``values`` (N, ...) over the samples within ±span/2 of each sample (sorted
    ``t_s``), by cumulative sums."""
    t = np.asarray(t_s, float)
    v = np.asarray(values, float)
    lo = np.searchsorted(t, t - 0.5 * span_s, side="left")
    hi = np.searchsorted(t, t + 0.5 * span_s, side="right")
    c = np.concatenate([np.zeros((1,) + v.shape[1:]), np.cumsum(v, axis=0)])
    count = hi - lo
    return (c[hi] - c[lo]) / count.reshape((-1,) + (1,) * (v.ndim - 1)), count


def screen_samples(mag: MagModel, t_s: np.ndarray, field_b_uT: np.ndarray, d_b: np.ndarray | None = None,
                   dh_n: np.ndarray | None = None, residual_n: np.ndarray | None = None) -> np.ndarray:
    """(N,) bool: the samples the shared gates accept, decided per sample on the ~1 s around it
    (``GATE_BLOCK_S``, the factor graph's keyframe blocks): the mean magnitude |m − d| against the local field's
    |h_n + δh_n| (``norm_gate_uT``), and — given ``residual_n`` (N, 3), each sample's R m − (h_n + δh_n) − R d at a
    smoothed solution, in the n frame where an anomaly is a fixed vector — the χ²(3) gate on its mean with the
    variance of such a mean (:meth:`MagModel.block_variance`). The samples within ``reject_neighbours_s`` of a
    rejected one go with it. Without ``d_b``/``dh_n`` (the first pass, before any estimate) the magnitude is
    judged against the reference's with the wider :attr:`MagModel.first_gate_uT`."""
    s = mag.settings
    m = np.asarray(field_b_uT, float) - (0.0 if d_b is None else np.asarray(d_b, float))
    first = d_b is None and dh_n is None
    dev = np.linalg.norm(m, axis=1) - np.linalg.norm(mag.local_field(dh_n))
    dev_mean, count = running_mean(t_s, dev, GATE_BLOCK_S)
    bad = np.abs(dev_mean) > (mag.first_gate_uT if first else s.norm_gate_uT)
    if residual_n is not None:
        r_mean, _ = running_mean(t_s, residual_n, GATE_BLOCK_S)
        span = np.minimum(GATE_BLOCK_S, (count - 1) * np.median(np.diff(t_s))) if len(t_s) > 1 else np.zeros(len(m))
        var = mag.block_variance(count, span)
        bad |= np.sum(r_mean**2, axis=1) / var > chi2_quantile(s.gate_probability, 3)
    return ~with_neighbours(bad, np.asarray(t_s, float), s.reject_neighbours_s)


def with_neighbours(bad: np.ndarray, t_s: np.ndarray, radius_s: float) -> np.ndarray:
    """``bad`` grown by ``radius_s`` on both sides in time (sorted ``t_s``): the neighbours of a rejected sample
    go with it."""
    bad = np.asarray(bad, bool)
    idx = np.flatnonzero(bad)
    if radius_s <= 0 or idx.size == 0:
        return bad.copy()
    lo = np.searchsorted(t_s, t_s[idx] - radius_s, side="left")
    hi = np.searchsorted(t_s, t_s[idx] + radius_s, side="right")
    diff = np.zeros(len(t_s) + 1, np.int64)
    np.add.at(diff, lo, 1)
    np.add.at(diff, hi, -1)
    return np.cumsum(diff[:-1]) > 0


def mag_model(run, settings: MagModelSettings = MagModelSettings(), declination_sigma_deg: float = 0.5
              ) -> MagModel:
    """The shared magnetometer model of ``run`` (which must have magnetometer samples and a date);
    ``declination_sigma_deg`` is the σ of the model's declination (``model.alignment``)."""
    if run.date is None:
        raise SolverError("the magnetometer needs the date of the run for the WMM reference field: give 'date' "
                          "in run.yaml or switch the magnetometer off (scenario.use_magnetometer: false)")
    f, m = run.frame, run.mag_model
    h_n = reference_field_n_uT(f.lat0_deg, f.lon0_deg, f.h0_m, run.date)
    h_n = np.asarray(h_n, float)
    cov = None
    if settings.field_error == "estimate":
        cov = field_error_covariance(h_n, declination_sigma_deg, settings.inclination_sigma_deg,
                                     settings.magnitude_sigma_uT)
    return MagModel(settings=settings, field_n_uT=h_n, white_sigma_uT=float(m.noise_sigma_uT),
                    slow_sigma_uT=float(m.residual_bias_sigma_uT), slow_tau_s=float(m.residual_bias_tau_s),
                    fast_sigma_uT=float(settings.fast_disturbance_sigma_uT),
                    fast_tau_s=float(settings.fast_disturbance_tau_s), field_error_cov_n=cov)


__all__ = ["MagModelSettings", "MagModel", "mag_model", "with_neighbours", "running_mean", "screen_samples",
           "field_error_covariance",
           "DISTURBANCES", "FIELD_ERRORS", "GATE_BLOCK_S"]
