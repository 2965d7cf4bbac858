"""The IMU as every estimator models it: white noise, the bias processes, unestimated scale factors, vibration.

Built once per run from the sensor profile (:class:`skinav_graph.sensors.profiles.ImuErrorModel`, what the simulator
draws) and the ``model.imu`` settings; the EKF turns it into process noise and bias states, the factor graph
into preintegration covariances and bias factors. The choices made here, once for both:

* White noise: the profile's densities (× ``noise_scale``).
* Vibration (ski chatter, 5–50 Hz): band-limited, so it shakes velocity and attitude by a stationary amount
  but does not random-walk them — a white-noise density of the same variance would make the covariance grow
  as if it did (σ about 2× too large on a ski run). It stays out of the process noise; its stationary shake
  (:attr:`ImuModel.vibration_sigma_v_mps`, :attr:`ImuModel.vibration_sigma_theta_rad`) is added to the
  output covariance.
* Scale-factor errors are not estimated (their ~500 ppm need ~3 g turns to be seen and then alias with the
  biases): each increment carries them as noise, σ_s·|x − x̄| with x̄ the record's mean of the raw signal
  (gravity, for the accelerometer: a constant error the bias takes up), correlated over
  ``scale_factor_correlation_s`` — as white noise of density² = (σ_s |x − x̄|)² T_c, which does not depend on
  how often a solver propagates.
* Biases (accelerometer, gyro; measured = true + bias) follow one :class:`BiasProcess`.
* What the IMU did not measure — the samples lost in a gap (:func:`skinav_graph.sensors.imu_timing.bridge_gaps`) and
  the part of a clipped peak above the range (:func:`skinav_graph.sensors.saturation.reconstruct_peaks`) — is
  reconstructed once, in :func:`repair_imu`, and is *unknown* to the estimators: each reconstructed stretch
  carries the 1-sigma σ̄ of its mean (per axis) as extra noise, density² σ̄² T over the stretch's T seconds —
  the variance of a constant error of σ̄ held over the stretch (σ̄² T² in the increment), spread as white noise
  so that a solver may cut the stretch anywhere (:class:`UnknownImu`). Both solvers put a covariance epoch or
  keyframe at each stretch's edges, so the inflation stays on the stretch.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..data.samples import ImuSamples, Run
from ..sensors.imu_timing import DEFAULT_GAP_WINDOW_S, bridge_gaps, imu_timing
from ..sensors.saturation import (DEFAULT_FIT_SAMPLES, DEFAULT_FLAT_SAMPLES, DEFAULT_MARGIN, Saturation,
                                  detect_saturation, reconstruct_peaks)
from ..sensors.profiles import ImuErrorModel, gauss_markov_discrete, random_walk_density
from ..core.settings import setting

BIAS_PROCESSES = ("turn_on_plus_gauss_markov", "gauss_markov", "random_walk")


@dataclass(frozen=True)
class ImuGapSettings:
    """IMU gaps as unknown motion (``model.imu.gaps``; found by ``inputs.imu.timing``)."""

    bridge: bool = setting(True, doc="fill each IMU gap with its missing samples (the best of a few local fits, "
                           "chosen on virtual gaps around it) and model them as unknown by the fit's measured "
                           "error; false: the first sample after a gap is held over it with the white noise only")
    window_s: float = setting(DEFAULT_GAP_WINDOW_S, doc="virtual gaps of the same length within this of a gap "
                              "say which fit bridges it best and how far off it is", unit="s", range=(1.0, 3600.0))


@dataclass(frozen=True)
class ImuSaturationSettings:
    """Saturated IMU samples (``model.imu.saturation``; ranges from ``sensors.imu``)."""

    treat: bool = setting(True, doc="reconstruct clipped peaks (one peak between the unclipped neighbours) and "
                          "model the excess above the range as unknown; false: detect and report only")
    margin: float = setting(DEFAULT_MARGIN, doc="a sample within this fraction of the range (or of a flat "
                            "top's level) counts as saturated", range=(0.0, 0.2))
    flat_samples: int = setting(DEFAULT_FLAT_SAMPLES, doc="this many identical values in a row at an axis's "
                                "extreme are a flat top: saturation where the range is not known",
                                range=(2, 10000))
    fit_samples: int = setting(DEFAULT_FIT_SAMPLES, doc="unclipped samples on each side of a clipped stretch "
                               "that shape its reconstruction", range=(2, 100))


@dataclass(frozen=True)
class ImuModelSettings:
    """How the estimators model the IMU (``model.imu``)."""

    bias_process: str = setting(
        "turn_on_plus_gauss_markov", choices=BIAS_PROCESSES,
        doc="inertial sensor biases: turn_on_plus_gauss_markov — a random constant per run (turn-on σ) plus "
        "a first-order Gauss–Markov part (in-run σ, τ), as the sensor model draws them; gauss_markov — one "
        "Gauss–Markov process per axis with the total σ and the in-run τ (the paper's Eq. 2); random_walk — "
        "the total σ at the start, then a random walk of density √(2σ²/τ) of the in-run part")
    scale_factor_correlation_s: float = setting(
        1.0, doc="the unestimated scale-factor errors act as noise correlated over this long (about half a "
        "turn)", unit="s", range=(0.01, 100.0))
    noise_scale: float = setting(1.0, doc="multiplies the white-noise densities (inflation for an IMU noisier "
                                 "than its datasheet)", range=(0.01, 1000.0))
    gaps: ImuGapSettings = setting(default_factory=ImuGapSettings, doc="IMU gaps bridged as unknown motion")
    saturation: ImuSaturationSettings = setting(default_factory=ImuSaturationSettings,
                                                doc="saturated samples detected and treated as unknown")


@dataclass(frozen=True, eq=False)
class BiasProcess:
    """Accelerometer and gyro biases as stacked 6-vectors (accel xyz, gyro xyz).

    ``kind`` is one of ``BIAS_PROCESSES``. The *evolving* part follows b_{k+1} = φ b_k + w (mean zero);
    for ``turn_on_plus_gauss_markov`` the total bias is a constant c plus the evolving part g, so
    b_{k+1} − c = φ (b_k − c) + w.
    """

    kind: str
    turn_on_sigma: np.ndarray     # (6,) random constant per run (0 for the other kinds)
    evolving_sigma: np.ndarray    # (6,) stationary σ of the evolving part (GM) or its initial σ (random walk)
    tau_s: np.ndarray             # (6,) correlation time of the evolving part (inf: none)
    rw_density: np.ndarray        # (6,) random-walk density per √s (random_walk kind; 0 otherwise)

    @property
    def has_constant(self) -> bool:
        return self.kind == "turn_on_plus_gauss_markov"

    def total_sigma(self) -> np.ndarray:
        """(6,) 1-sigma of the whole bias at the start."""
        return np.hypot(self.turn_on_sigma, self.evolving_sigma)

    def transition(self, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(φ, σ_w) of the evolving part over ``dt_s``: exact for the Gauss–Markov kinds."""
        if self.kind == "random_walk":
            return np.ones(6), self.rw_density * np.sqrt(abs(dt_s))
        return gauss_markov_discrete(self.evolving_sigma, self.tau_s, abs(dt_s))

    def driving_density2(self) -> np.ndarray:
        """(6,) density² q of the continuous driving noise (ḃ = -b/τ + w, E[w w] = q δ)."""
        if self.kind == "random_walk":
            return self.rw_density**2
        inv_tau = np.where(np.isfinite(self.tau_s), 1.0 / self.tau_s, 0.0)
        return 2.0 * self.evolving_sigma**2 * inv_tau

    def inverse_tau(self) -> np.ndarray:
        """(6,) 1/τ of the evolving part (0 for the random walk)."""
        if self.kind == "random_walk":
            return np.zeros(6)
        return np.where(np.isfinite(self.tau_s), 1.0 / self.tau_s, 0.0)


def bias_process(error: ImuErrorModel, kind: str) -> BiasProcess:
    """The bias process of ``kind`` from the profile's turn-on and in-run (Gauss–Markov) sigmas."""
    turn_on = np.concatenate([error.accel_turn_on_bias_sigma, error.gyro_turn_on_bias_sigma])
    in_run = np.concatenate([error.accel_bias_sigma, error.gyro_bias_sigma])
    tau = np.concatenate([error.accel_bias_tau_s, error.gyro_bias_tau_s])
    if kind == "turn_on_plus_gauss_markov":
        return BiasProcess(kind, turn_on, in_run, tau, np.zeros(6))
    total = np.hypot(turn_on, in_run)
    if kind == "gauss_markov":
        return BiasProcess(kind, np.zeros(6), total, tau, np.zeros(6))
    if kind == "random_walk":
        rw = np.where(np.isfinite(tau) & (tau > 0), random_walk_density(in_run, np.where(tau > 0, tau, 1.0)), 0.0)
        return BiasProcess(kind, np.zeros(6), total, np.full(6, np.inf), rw)
    raise ValueError(f"unknown bias process {kind!r}; known: {', '.join(BIAS_PROCESSES)}")


@dataclass(frozen=True, eq=False)
class UnknownImu:
    """Extra noise of the reconstructed samples of one (repaired) IMU record, body axes: density² per sample
    and the stretches ``(first, last)`` (inclusive sample indices) it covers."""

    accel_density2: np.ndarray           # (N, 3) (m/s²)²/Hz
    gyro_density2: np.ndarray            # (N, 3) (rad/s)²/Hz
    spans: tuple[tuple[int, int], ...]

    def edges(self) -> np.ndarray:
        """Sample indices at which a stretch starts (the sample before it) or ends: where the solvers cut."""
        e = {j for a, b in self.spans for j in (a - 1, b)}
        return np.array(sorted(j for j in e if j >= 0), dtype=np.int64)


@dataclass(frozen=True, eq=False)
class ImuModel:
    """What every estimator assumes about the IMU of one run (SI, per body axis)."""

    error: ImuErrorModel
    settings: ImuModelSettings
    accel_white_density: np.ndarray      # (3,) m/s²/√Hz
    gyro_white_density: np.ndarray       # (3,) rad/s/√Hz
    bias: BiasProcess
    vibration_sigma_v_mps: np.ndarray    # (3,) stationary velocity shake of the vibration
    vibration_sigma_theta_rad: np.ndarray  # (3,) stationary attitude shake
    unknown: UnknownImu | None = None    # reconstructed samples (gaps, saturation) of the run's record

    def unknown_edges(self) -> np.ndarray:
        """Sample indices where the solvers put an epoch or keyframe (:meth:`UnknownImu.edges`)."""
        return np.zeros(0, np.int64) if self.unknown is None else self.unknown.edges()

    def scale_factor_density2(self, imu: ImuSamples) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) accel and gyro density² of the scale-factor noise at each sample: (σ_s |x − x̄|)² T_c."""
        e, tc = self.error, self.settings.scale_factor_correlation_s
        w = imu.dt_s
        out = []
        for raw, sf in ((imu.specific_force_b, e.accel_scale_factor_sigma),
                        (imu.angular_rate_b, e.gyro_scale_factor_sigma)):
            mean = np.average(raw, axis=0, weights=w)
            out.append((sf**2 * tc) * (raw - mean) ** 2)
        return out[0], out[1]

    def interval_densities2(self, imu: ImuSamples, starts: np.ndarray, stops: np.ndarray
                            ) -> tuple[np.ndarray, np.ndarray]:
        """(M, 3) accel and gyro noise density² over each interval of samples [starts[m], stops[m]): the white
        noise plus the interval's mean (time-weighted) scale-factor noise and unknown-sample noise. Empty
        intervals get the white part."""
        sa, sg = self.scale_factor_density2(imu)
        u = self.unknown
        if u is not None and len(u.accel_density2) == len(imu):
            sa, sg = sa + u.accel_density2, sg + u.gyro_density2
        dt = imu.dt_s
        out = []
        for sf2, white in ((sa, self.accel_white_density), (sg, self.gyro_white_density)):
            c = np.concatenate([np.zeros((1, 3)), np.cumsum(sf2 * dt[:, None], axis=0)])
            ct = np.concatenate([[0.0], np.cumsum(dt)])
            span = ct[stops] - ct[starts]
            mean = np.where(span[:, None] > 0, (c[stops] - c[starts]) / np.where(span > 0, span, 1.0)[:, None], 0.0)
            out.append(white**2 + mean)
        return out[0], out[1]


def imu_model(error: ImuErrorModel, settings: ImuModelSettings = ImuModelSettings(),
              unknown: UnknownImu | None = None) -> ImuModel:
    """The shared IMU model from the sensor profile (and the reconstructed samples of the run, :func:`repair_imu`)."""
    va, vg = error.vibration_increment_sigma(np.array([10.0]))   # √2 σ_V for intervals ≫ 1/f_low
    scale = settings.noise_scale
    return ImuModel(error=error, settings=settings,
                    accel_white_density=scale * np.asarray(error.accel_noise_density, float),
                    gyro_white_density=scale * np.asarray(error.gyro_noise_density, float),
                    bias=bias_process(error, settings.bias_process),
                    vibration_sigma_v_mps=np.full(3, va[0] / np.sqrt(2.0)),
                    vibration_sigma_theta_rad=np.full(3, vg[0] / np.sqrt(2.0)), unknown=unknown)


# ---- what the IMU did not measure ------------------------------------------------------------------------------
def repair_imu(run: Run, settings: ImuModelSettings = ImuModelSettings()) -> Run:
    """``run`` with its IMU record repaired, once: saturation detected (always) and, with
    ``saturation.treat``, the clipped peaks reconstructed; gaps (``run.imu_timing``, computed with the default
    rule when missing) filled with ``gaps.bridge``. The record of what was done is on the returned run
    (``imu_saturation``, ``imu_timing.bridges``); :func:`unknown_imu` turns it into noise. A run repaired
    before is returned as it is."""
    if run.imu_saturation is not None:
        return run
    imu = run.imu
    timing = run.imu_timing or imu_timing(imu.t_s, run.imu_model.rate_hz)
    ss = settings.saturation
    sat = run_saturation(run, ss)
    f, w = imu.specific_force_b, imu.angular_rate_b
    if ss.treat and sat.stretches:
        f, w, sat = reconstruct_peaks(sat, f, w, ss.fit_samples)
    else:
        sat = dataclasses.replace(sat, prepared=True)
    t = imu.t_s
    if settings.gaps.bridge and timing.gaps:
        br = bridge_gaps(t, f, w, timing.gaps, settings.gaps.window_s)
        t, f, w = br.t_s, br.specific_force, br.angular_rate
        timing = dataclasses.replace(timing, bridges=br.bridges)
    elif timing.gaps:
        timing = dataclasses.replace(timing, held=True)
    new_imu = imu if t is imu.t_s and f is imu.specific_force_b and w is imu.angular_rate_b else ImuSamples(t, f, w)
    return run.replace(imu=new_imu, imu_timing=timing, imu_saturation=sat)


def run_saturation(run: Run, settings: ImuSaturationSettings = ImuSaturationSettings()) -> Saturation:
    """The saturated samples of ``run``'s IMU record (sensor axes, ranges of its IMU model): detection only."""
    imu, em = run.imu, run.imu_model
    return detect_saturation(imu.t_s, imu.specific_force_b, imu.angular_rate_b, accel_range=em.accel_range,
                             gyro_range=em.gyro_range, margin=settings.margin, flat_samples=settings.flat_samples)


def filled_samples(run: Run) -> np.ndarray:
    """(N,) bool: the samples of a repaired run's record that fill a gap."""
    filled = np.zeros(len(run.imu), bool)
    for b in (() if run.imu_timing is None else run.imu_timing.bridges):
        filled[b.first:b.first + b.count] = True
    return filled


def unknown_imu(run: Run) -> UnknownImu | None:
    """The extra noise of a repaired run's reconstructed samples (module docstring; None when there are none),
    rotated from the sensor axes to the body axes (the diagonal of R q Rᵀ)."""
    n = len(run.imu)
    qa, qg = np.zeros((n, 3)), np.zeros((n, 3))
    spans = []
    bridges = () if run.imu_timing is None else run.imu_timing.bridges
    filled = filled_samples(run)
    for b in bridges:
        sl = slice(b.first, b.first + b.count)
        qa[sl] += np.square(b.accel_sigma) * b.unknown_s
        qg[sl] += np.square(b.gyro_sigma) * b.unknown_s
        spans.append((b.first, b.first + b.count - 1))
    sat: Saturation | None = run.imu_saturation
    if sat is not None and sat.treated and sat.stretches:
        real = np.flatnonzero(~filled)          # original sample i is sample real[i] of the repaired record
        dt = run.imu.dt_s
        for s in sat.stretches:
            idx = real[s.start:s.stop]
            q = s.excess_sigma**2 * float(dt[idx].sum())
            (qa if s.sensor == "accel" else qg)[idx, s.axis] += q
            spans.append((int(idx[0]), int(idx[-1])))
    if not spans:
        return None
    R2 = np.square(run.R_body_imu)            # diag(R diag(q) Rᵀ) = (R∘R) q per sample
    return UnknownImu(qa @ R2.T, qg @ R2.T, tuple(sorted(set(spans))))


def angular_rate_at(imu: ImuSamples, t_s: float | np.ndarray) -> np.ndarray:
    """Instantaneous ω_ib at ``t_s`` (a time: (3,); (N,) times: (N, 3)): the samples are means over (t[j-1],
    t[j]], so interpolate linearly between the interval midpoints (at ski-racing angular accelerations the
    covering sample alone is off by ~0.05 rad/s)."""
    tc = imu.t_s - 0.5 * imu.dt_s
    w = imu.angular_rate_b
    t = np.asarray(t_s, float)
    j = np.clip(np.searchsorted(tc, t), 1, len(tc) - 1)
    a = np.clip((t - tc[j - 1]) / (tc[j] - tc[j - 1]), 0.0, 1.0)[..., None]
    return (1.0 - a) * w[j - 1] + a * w[j]


KINEMATICS_HALF_WINDOW_S = 0.05


def kinematics_at(imu: ImuSamples, t_s: np.ndarray, half_window_s: float = KINEMATICS_HALF_WINDOW_S
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(mean specific force (N, 3), angular acceleration ω̇ (N, 3)) in the body frame at the times ``t_s``, from the
    samples within ±``half_window_s``: each sample's specific force turned into the body frame at t by the gyro
    (first order, ω (t_i − t)) and averaged, ω̇ the least-squares slope of the rates. One sample alone carries the
    accelerometer noise and the ski vibration (~1 m/s²) and the gyro noise differentiated; a coefficient that
    noisy makes a time offset look observable where nothing accelerates. ±50 ms keeps 99 % of a 0.6 Hz turn's
    amplitude. Times of a sample: the middle of the interval it covers."""
    t = np.atleast_1d(np.asarray(t_s, float))
    tc = imu.t_s - 0.5 * imu.dt_s
    f, w = imu.specific_force_b, imu.angular_rate_b
    n = len(tc)
    lo = np.clip(np.searchsorted(tc, t - half_window_s, side="left"), 0, n - 1)
    hi = np.clip(np.searchsorted(tc, t + half_window_s, side="right"), 1, n)
    f_sum = np.zeros((len(t), 3))
    w_sum = np.zeros((len(t), 3))
    tw_sum = np.zeros((len(t), 3))
    tt_sum = np.zeros(len(t))
    tau_sum = np.zeros(len(t))
    count = np.maximum(hi - lo, 1)
    for o in range(int((hi - lo).max())):
        j = lo + o
        on = j < hi
        j = np.minimum(j, n - 1)
        tau = np.where(on, tc[j] - t, 0.0)
        fj, wj = f[j] * on[:, None], w[j] * on[:, None]
        f_sum += fj + np.cross(wj * tau[:, None], fj)          # Exp(ω τ) f ≈ f + ωτ × f
        w_sum += wj
        tw_sum += wj * tau[:, None]
        tt_sum += tau * tau
        tau_sum += tau
    # slope of ω against τ (centred: the window is cut at the ends of the record)
    tau_mean = tau_sum / count
    var = tt_sum / count - tau_mean**2
    slope = (tw_sum / count[:, None] - tau_mean[:, None] * w_sum / count[:, None]) / np.where(var > 0, var, np.inf)[:, None]
    return f_sum / count[:, None], slope


__all__ = ["ImuModelSettings", "ImuGapSettings", "ImuSaturationSettings", "ImuModel", "UnknownImu", "BiasProcess",
           "BIAS_PROCESSES", "bias_process", "imu_model", "repair_imu", "run_saturation", "unknown_imu", "filled_samples",
           "angular_rate_at", "kinematics_at", "KINEMATICS_HALF_WINDOW_S"]
