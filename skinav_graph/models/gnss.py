"""GNSS position and velocity as every estimator models them (loosely coupled: fixes, not ranges).

Position of the antenna: p_ant = p + R_nb a_b + e + w, with a_b the lever arm (body frame), e a
time-correlated error (first-order Gauss–Markov per NED axis: σ, τ of the GNSS profile — an L1 float solution
wanders by decimetres over tens of seconds, and treating that as white noise makes outage results look too
good) and w white noise: the part of the receiver's per-fix σ that the correlated part does not explain,
σ_w² = max(σ_fix² − σ_GM², σ_white²) with σ_white the profile's white floor. With ``correlated_error: white``
the whole per-fix σ is white.

Velocity of the antenna: v_ant = v + R_nb (ω_nb × a_b) + w_v, ω_nb = ω_ib − R_nbᵀ ω_ie the body rate
relative to the Earth-fixed n frame, taken at the fix time (:func:`.imu.angular_rate_at`). Each axis is
available on its own (an NMEA fix carries horizontal velocity only): missing axes carry no information.

With an IMU–GNSS time offset δt (:mod:`.timing`: the fix of GPS time t is the state at IMU time t + δt), to
first order: antenna position p + R a + v_ant δt, velocity v_ant + a_ant δt, with the antenna acceleration
a_ant = a + R (ω̇ × a_b + ω × (ω × a_b)) (:meth:`GnssModel.antenna_acceleration`; a is the IMU's).

Jacobians are with respect to the navigation error state of the covariances (δp_n, δv_n, φ_n with
R_true = Exp(φ_n) R_est, δb_g) so that each solver maps them into its own parameterisation once; the tests
check them numerically.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..data.samples import Run
from ..nav.rotations import cross3, exp_so3_single, skew
from ..sensors.screening import GnssScreening, ScreeningSettings, screen_gnss
from ..sensors.profiles import gauss_markov_discrete
from ..core.settings import setting

CORRELATED_ERRORS = ("gauss_markov", "white")
VELOCITY_TIME_TAGS = ("instantaneous", "interval_average")


@dataclass(frozen=True)
class GnssModelSettings:
    """How the estimators model the GNSS fixes (``model.gnss``)."""

    correlated_error: str = setting("gauss_markov", choices=CORRELATED_ERRORS,
                                    doc="time-correlated position error: gauss_markov (σ and τ of the GNSS "
                                    "profile, estimated with the trajectory; only the rest of each fix's σ is "
                                    "white) or white (the fix σ as white noise)")
    use_velocity: bool = setting(True, doc="use the GNSS velocities where the fixes carry them (per axis)")
    velocity_time_tag: str = setting("instantaneous", choices=VELOCITY_TIME_TAGS,
                                     doc="what a fix's velocity is: instantaneous (the antenna's velocity at the fix "
                                         "time: Doppler-based receivers) or interval_average (its mean over the "
                                         "interval since the previous fix: receivers that difference their "
                                         "positions or filter over the epoch; at 1 Hz in a giant slalom the two "
                                         "differ by metres per second)")
    gate_probability: float = setting(0.9999, doc="a GNSS position or velocity whose normalised residual "
                                      "squared exceeds this χ² quantile (3 degrees of freedom, fewer for "
                                      "partial velocities) is rejected and recorded as such",
                                      range=(0.5, 1.0 - 1e-12))
    screening: ScreeningSettings = setting(default_factory=ScreeningSettings,
                                           doc="gross fixes, bursts and steps found before solving "
                                           "(skinav_graph.sensors.screening)")
    coupling: str = setting("auto", choices=("auto", "loose", "tight"),
                            doc="loose: the receiver's fixes (positions, velocities); tight: the raw pseudoranges "
                                "and range rates of every satellite (inputs.gnss_raw; model.raw_gnss), the fixes "
                                "then only for the alignment unless model.raw_gnss.with_fixes; auto: tight where "
                                "the run has raw measurements, else loose")


@dataclass(frozen=True, eq=False)
class GnssModel:
    """The GNSS measurement model of one run (fixes in the n frame)."""

    settings: GnssModelSettings
    t_s: np.ndarray                 # (N,)
    antenna_pos_n: np.ndarray       # (N, 3) measured antenna positions
    white_sigma_n: np.ndarray       # (N, 3) white part of each fix's σ
    fix_sigma_n: np.ndarray         # (N, 3) the fix σ (scaled), correlated and white together
    gm_sigma_n: np.ndarray          # (3,) σ of the correlated error (zeros when not modelled)
    gm_tau_s: float
    vel_n: np.ndarray               # (N, 3) measured antenna velocity, NaN where an axis is missing or unused
    vel_sigma_n: np.ndarray         # (N, 3) its σ (NaN where missing)
    lever_arm_b_m: np.ndarray       # (3,)
    screening: GnssScreening        # which fixes passed the screening; the positions that did not are not used
    interval: "IntervalAverage | None" = None    # velocity_time_tag interval_average: the IMU over each interval

    @property
    def position_ok(self) -> np.ndarray:
        """(N,) bool: the position passed the screening (the solvers use it; the others are recorded rejected)."""
        return self.screening.position_ok

    @property
    def use_gm(self) -> bool:
        return bool(np.all(self.gm_sigma_n > 0))

    @property
    def vel_axes(self) -> np.ndarray:
        """(N, 3) bool: the velocity component is measured."""
        return np.isfinite(self.vel_n)

    @property
    def has_velocity(self) -> np.ndarray:
        """(N,) bool: at least one velocity component is measured."""
        return self.vel_axes.any(axis=1)

    def __len__(self) -> int:
        return len(self.t_s)

    def gm_transition(self, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(φ, σ_w) of the correlated error between two fixes ``dt_s`` apart (exact)."""
        return gauss_markov_discrete(self.gm_sigma_n, np.full(3, self.gm_tau_s), abs(dt_s))

    # ---- measurement functions and Jacobians -------------------------------------------------------------
    def predicted_position(self, pos_n: np.ndarray, R_nb: np.ndarray) -> np.ndarray:
        """Antenna position p + R a (without the correlated error)."""
        return np.asarray(pos_n) + np.asarray(R_nb) @ self.lever_arm_b_m

    def lever_arm_velocity(self, R_nb: np.ndarray, omega_nb_b: np.ndarray) -> np.ndarray:
        """R (ω_nb × a): antenna minus IMU velocity."""
        w = np.asarray(omega_nb_b, float)
        c = cross3(w, self.lever_arm_b_m) if w.ndim == 1 else np.cross(w, self.lever_arm_b_m)   # np.cross: ~50 µs
        return np.asarray(R_nb) @ c

    def antenna_velocity(self, vel_n: np.ndarray, R_nb: np.ndarray, omega_nb_b: np.ndarray) -> np.ndarray:
        """v + R (ω_nb × a): the antenna's velocity (∂ antenna position / ∂δt)."""
        return np.asarray(vel_n) + self.lever_arm_velocity(R_nb, omega_nb_b)

    def antenna_acceleration(self, accel_n: np.ndarray, R_nb: np.ndarray, omega_nb_b: np.ndarray,
                             omega_dot_b: np.ndarray) -> np.ndarray:
        """a + R (ω̇ × a_b + ω × (ω × a_b)): the antenna's acceleration (∂ antenna velocity / ∂δt), from the IMU's
        acceleration ``accel_n`` and the body rate and its derivative."""
        arm = self.lever_arm_b_m
        w = np.asarray(omega_nb_b)
        return np.asarray(accel_n) + np.asarray(R_nb) @ (np.cross(omega_dot_b, arm) + np.cross(w, np.cross(w, arm)))

    # ---- the velocity as the receiver reports it (velocity_time_tag) -------------------------------------------
    def velocity_term(self, i: int, R_nb: np.ndarray, omega_nb_b: np.ndarray) -> np.ndarray:
        """The measured velocity of fix i minus the IMU's velocity at the fix time: instantaneous, the lever arm's
        R (ω × a); interval-averaged, the mean of the antenna's velocity over the interval minus the velocity at
        its end, R (ā − W) − g Δt/2 (:class:`IntervalAverage`)."""
        if self.interval is None:
            return self.lever_arm_velocity(R_nb, omega_nb_b)
        iv = self.interval
        return np.asarray(R_nb) @ iv.rotating_b[i] - iv.gravity_n[i] * (0.5 * iv.dt_s[i])

    def velocity_term_jacobian(self, i: int, R_nb: np.ndarray, omega_nb_b: np.ndarray
                               ) -> tuple[np.ndarray, np.ndarray]:
        """((3, 3) ∂/∂φ_n, (3, 3) ∂/∂δb_g) of :meth:`velocity_term` (the interval's gyro-carried terms are taken at
        the measured rates: their bias dependence is second order)."""
        R = np.asarray(R_nb)
        if self.interval is None:
            return -skew(self.lever_arm_velocity(R, omega_nb_b)), R @ skew(self.lever_arm_b_m)
        return -skew(R @ self.interval.rotating_b[i]), np.zeros((3, 3))

    def velocity_rate(self, i: int, R_nb: np.ndarray, antenna_accel_n: np.ndarray) -> np.ndarray:
        """∂(measured velocity)/∂δt of fix i: the antenna's acceleration at the fix time, or, interval-averaged,
        its mean over the interval, R m̄ + g."""
        if self.interval is None:
            return np.asarray(antenna_accel_n)
        return np.asarray(R_nb) @ self.interval.mean_force_b[i] + self.interval.gravity_n[i]

    def position_jacobian(self, R_nb: np.ndarray) -> np.ndarray:
        """(3, 9) ∂(p + R a)/∂(δp_n, δv_n, φ_n)."""
        H = np.zeros((3, 9))
        H[:, 0:3] = np.eye(3)
        H[:, 6:9] = -skew(np.asarray(R_nb) @ self.lever_arm_b_m)
        return H

    def velocity_jacobian(self, R_nb: np.ndarray, omega_nb_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """((3, 9) ∂(v + R(ω × a))/∂(δp_n, δv_n, φ_n), (3, 3) ∂/∂δb_g) with ω = ω_meas − b_g − Rᵀ ω_ie."""
        R = np.asarray(R_nb)
        H = np.zeros((3, 9))
        H[:, 3:6] = np.eye(3)
        H[:, 6:9] = -skew(self.lever_arm_velocity(R, omega_nb_b))
        return H, R @ skew(self.lever_arm_b_m)


@dataclass(frozen=True, eq=False)
class IntervalAverage:
    """What an interval-averaged velocity needs of the IMU, per fix i (body frame at the fix time t₁, the interval
    [t₀, t₁] since the previous fix, Q(u) = R(t₁)ᵀ R(u) carried back by the gyro):

    * the mean velocity (1/Δt) ∫ v = v(t₁) − (1/Δt) ∫ a(u) (u − t₀) du = v(t₁) − R(t₁) W − g Δt/2 with
      W = (1/Δt) ∫ Q(u) f(u) (u − t₀) du, and the lever arm's mean (R(t₁) a − R(t₀) a)/Δt = R(t₁) ā with
      ā = (a − Q(t₀) a)/Δt: ``rotating_b`` = ā − W;
    * its rate with the time offset, the mean antenna acceleration R(t₁) m̄ + g with
      m̄ = (1/Δt) ∫ Q f du + ((ω₁ × a) − Q(t₀)(ω₀ × a))/Δt (``mean_force_b``).

    Exact but for the Coriolis term (1e-3 m/s² at 20 m/s) and the gyro bias in Q (first order)."""

    dt_s: np.ndarray              # (N,)
    rotating_b: np.ndarray        # (N, 3)
    mean_force_b: np.ndarray      # (N, 3)
    gravity_n: np.ndarray         # (N, 3)


def interval_average(imu_b, t_s: np.ndarray, lever_arm_b_m: np.ndarray, gravity_n: np.ndarray) -> IntervalAverage:
    """:class:`IntervalAverage` of fixes at ``t_s`` from the body-frame IMU record ``imu_b`` (samples constant over
    (t_{j−1}, t_j]); the first fix's interval is the median one; fixes whose interval the IMU does not cover get
    NaN (their velocity is then not used)."""
    t = np.asarray(t_s, float)
    n = len(t)
    step = float(np.median(np.diff(t))) if n > 1 else 1.0
    t0s = np.concatenate([[t[0] - step], t[:-1]]) if n else t
    ts = imu_b.t_s
    start = ts - imu_b.dt_s
    w_all, f_all = imu_b.angular_rate_b, imu_b.specific_force_b
    arm = np.asarray(lever_arm_b_m, float)
    rot = np.full((n, 3), np.nan)
    mean = np.full((n, 3), np.nan)
    for i in range(n):
        t0, t1 = t0s[i], t[i]
        if t1 - t0 > 2.5 * step or t0 < start[0] or t1 > ts[-1]:
            continue
        j1 = int(np.searchsorted(ts, t1 - 1e-9))          # the sample covering t1
        j0 = int(np.searchsorted(ts, t0 + 1e-9))          # the sample covering t0
        Q = np.eye(3)
        W = np.zeros(3)
        M = np.zeros(3)
        for j in range(j1, j0 - 1, -1):                   # backwards from t1
            a, b = max(start[j], t0), min(ts[j], t1)
            if b <= a:
                continue
            w = w_all[j]
            half = exp_so3_single(-w * (0.5 * (b - a)))
            Qm = Q @ half                                 # Q at the middle of the piece
            W += Qm @ f_all[j] * (b - a) * (0.5 * (a + b) - t0)
            M += Qm @ f_all[j] * (b - a)
            Q = Qm @ half
        dt = t1 - t0
        w1, w0 = w_all[min(j1, len(ts) - 1)], w_all[j0]
        rot[i] = (arm - Q @ arm) / dt - W / dt
        mean[i] = M / dt + (np.cross(w1, arm) - Q @ np.cross(w0, arm)) / dt
    return IntervalAverage(t - t0s, rot, mean, np.asarray(gravity_n, float))


def gnss_model(run: Run, settings: GnssModelSettings = GnssModelSettings()) -> GnssModel:
    """The shared GNSS model of ``run``'s (kept) fixes."""
    g, gm = run.gnss, run.gnss_model
    scale = gm.sigma_scale
    fix_sigma = g.sigma_pos_n * scale
    if settings.correlated_error == "gauss_markov" and np.isfinite(gm.pos_tau_s) and gm.pos_tau_s > 0:
        gm_sigma = scale * np.array([gm.pos_sigma_h_m, gm.pos_sigma_h_m, gm.pos_sigma_v_m])
        if not np.all(gm_sigma > 0):
            gm_sigma = np.zeros(3)
    else:
        gm_sigma = np.zeros(3)
    white_floor = scale * np.array([gm.pos_white_h_m, gm.pos_white_h_m, gm.pos_white_v_m])
    white = np.sqrt(np.maximum(fix_sigma**2 - gm_sigma**2, white_floor**2))
    n = len(g)
    pos = run.gnss_pos_n
    screening = screen_gnss(g.t_s, pos, fix_sigma, g.vel_n, g.sigma_vel_n, settings.screening)
    if settings.use_velocity and g.vel_n is not None:
        vel = np.array(g.vel_n, float)
        vel_sigma = np.array(g.sigma_vel_n, float) * scale
        vel[~screening.velocity_ok] = np.nan          # a screened velocity is not measured
        vel_sigma[~screening.velocity_ok] = np.nan
    else:
        vel = np.full((n, 3), np.nan)
        vel_sigma = np.full((n, 3), np.nan)
    interval = None
    if settings.velocity_time_tag == "interval_average" and np.isfinite(vel).any():
        interval = interval_average(run.imu_b, g.t_s, run.lever_arm_b_m, run.frame.gravity_n(pos))
        lost = ~np.isfinite(interval.rotating_b).all(axis=1)     # the IMU does not cover the interval
        vel[lost] = np.nan
        vel_sigma[lost] = np.nan
    return GnssModel(settings=settings, t_s=g.t_s, antenna_pos_n=pos, white_sigma_n=np.maximum(white, 1e-3),
                     fix_sigma_n=fix_sigma, gm_sigma_n=gm_sigma, gm_tau_s=float(gm.pos_tau_s), vel_n=vel,
                     vel_sigma_n=vel_sigma, lever_arm_b_m=np.asarray(run.lever_arm_b_m, float), screening=screening,
                     interval=interval)


__all__ = ["GnssModelSettings", "GnssModel", "gnss_model", "CORRELATED_ERRORS", "VELOCITY_TIME_TAGS", "IntervalAverage",
           "interval_average"]
