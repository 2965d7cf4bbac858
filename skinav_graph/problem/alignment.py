"""Static detection and initial alignment, shared by the EKF and the factor graph.

Static detection (:func:`detect_static`): a sample is at rest when the window of ``window_s`` centred on it
has a small spread of specific force and angular rate (root of the summed per-axis variances of the signals
averaged over ``smooth_s``, so that noise and engine or ski vibration do not count as motion). The half
window on each side keeps the first moving samples out of the static phase, where a zero-velocity update
would hurt. Runs shorter than ``min_duration_s`` are dropped.

Alignment (:func:`align`) gives the initial state and its honest covariance, by one of three methods:

``static_mag``
    an initial static phase and a magnetometer: roll/pitch from the mean specific force, heading from the
    levelled mean magnetic field and the WMM declination, gyro bias = static mean of ω_ib minus the Earth
    rate resolved in the body frame, the accelerometer bias along the gravity axis from the specific-force
    magnitude against normal gravity (the two horizontal components are indistinguishable from tilt and
    stay at their prior; their correlation with roll/pitch is in :attr:`Alignment.cov0`). Position = mean of
    the GNSS fixes over the static phase minus the rotated lever arm; velocity zero.
``static_course``
    a static phase without magnetometer: as above, but the heading is found at the first GNSS epoch moving
    faster than ``course_min_speed_mps``. The static attitude is carried there by the bias-corrected gyros
    (:func:`skinav_graph.models.strapdown.body_attitudes`) and the heading of the static phase is chosen so that the
    carried heading equals the GNSS course; this is iterated because the Earth-rate part of the gyro bias
    depends on the heading. The initial state stays at the start of the static phase.
``gnss_course``
    no static phase: the state is taken at the first moving GNSS epoch; heading from the course, roll/pitch
    from the specific force averaged over ``moving_window_s`` (each sample rotated into the body frame of the
    epoch with the gyros) against the GNSS-derived acceleration minus gravity; biases at their priors.

Heading from the course assumes the body x axis points along the direction of travel, within
``course_heading_offset_sigma_deg``.

Sigma values: tilt from the accelerometer-bias prior (σ_a/g) and the averaging noise; heading from the
magnetometer noise, its residual bias (MagErrorModel.residual_bias_sigma_uT), the declination error and the
tilt coupling (Z/H), or from the course (GNSS velocity noise / speed, body-vs-course offset, gyro drift while
moving before that epoch); gyro bias from the white noise over the static span and the in-run drift.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..data.samples import ImuSamples, Run
from ..nav.earth import normal_gravity_mps2, reference_field_n_uT
from ..core.errors import DataError, SolverError
from ..nav.rotations import R_from_euler, euler_from_R
from ..sensors.profiles import gauss_markov_mean_variance
from ..core.settings import setting
from ..nav.signals import moving_mean
from ..models.strapdown import body_attitudes

DEG = math.pi / 180.0
STATIC_VELOCITY_SIGMA_MPS = 0.01     # a skier standing in the start house sways by about a centimetre per second

# ------------------------------------------------------------------------------------------------- settings


@dataclass(frozen=True)
class AlignmentSettings:
    """How the static phases are found and how the initial state is set."""

    static_window_s: float = setting(1.0, doc="window over which the IMU spread is measured for static "
                                     "detection", unit="s", range=(0.05, 30.0))
    static_accel_std_mps2: float = setting(0.1, doc="a window is static when the spread of the specific "
                                           "force (root of the summed per-axis variances) is below this",
                                           unit="m/s²", range=(0.0, 10.0), open_low=True)
    static_gyro_std_dps: float = setting(1.5, doc="... and the spread of the angular rate is below this",
                                         unit="°/s", range=(0.0, 100.0), open_low=True)
    static_smooth_s: float = setting(0.1, doc="the IMU signals are averaged over this before their spread is "
                                     "measured (removes noise and vibration)", unit="s", range=(0.0, 10.0))
    static_min_duration_s: float = setting(2.0, doc="static runs shorter than this are ignored", unit="s",
                                           range=(0.0, 600.0))
    max_static_start_s: float = setting(10.0, doc="the initial static phase must begin within this time of "
                                        "the first IMU sample, else the alignment is done in motion",
                                        unit="s", range=(0.0, 3600.0))
    use_magnetometer: bool = setting(True, doc="take the static heading from the magnetometer when there is one")
    course_min_speed_mps: float = setting(1.5, doc="GNSS speed above which the course gives the heading",
                                          unit="m/s", range=(0.1, 100.0))
    course_heading_offset_sigma_deg: float = setting(5.0, doc="1-sigma angle between the body x axis and the "
                                                     "direction of travel", unit="°", range=(0.0, 90.0))
    declination_sigma_deg: float = setting(0.8, doc="1-sigma error of the WMM declination at the site (WMM: ~0.4° in the open; crustal fields in the mountains add as much again)",
                                           unit="°", range=(0.0, 30.0))
    gravity_sigma_mps2: float = setting(0.003, doc="1-sigma error of normal gravity against true gravity "
                                        "(anomalies in mountains), limits the vertical accelerometer bias",
                                        unit="m/s²", range=(0.0, 1.0))
    static_max_gnss_speed_mps: float = setting(0.5, doc="a detected static run is discarded when a GNSS fix "
                                               "inside it moves faster than this (uniform motion looks "
                                               "static to an IMU)", unit="m/s", range=(0.0, 100.0),
                                               open_low=True)
    moving_window_s: float = setting(2.0, doc="averaging window for roll/pitch when aligning in motion",
                                     unit="s", range=(0.1, 20.0))
    moving_tilt_sigma_floor_deg: float = setting(1.0, doc="lower bound of the roll/pitch sigma when aligning "
                                                 "in motion (unmodelled acceleration changes)", unit="°",
                                                 range=(0.0, 45.0))
    prior_position_sigma_m: float = setting(2.0, doc="lower bound of the initial position sigma the solvers "
                                            "start from: they see the GNSS fixes the alignment averaged again",
                                            unit="m", range=(1e-3, 1e4))
    prior_velocity_sigma_mps: float = setting(0.5, doc="lower bound of the initial velocity sigma (the GNSS "
                                              "velocities are seen again)", unit="m/s", range=(1e-4, 100.0))
    prior_tilt_sigma_deg: float = setting(1.0, doc="roll/pitch sigma the solvers start from when zero-velocity "
                                          "updates re-use the static phase the tilt was levelled on", unit="°",
                                          range=(0.01, 45.0))
    prior_heading_sigma_deg: float = setting(10.0, doc="heading sigma the solvers start from when the "
                                             "magnetometer samples the heading came from are used again",
                                             unit="°", range=(0.1, 90.0))


# ------------------------------------------------------------------------------------------------- result


@dataclass(frozen=True, eq=False)
class Alignment:
    """The initial state at IMU sample ``index``.

    ``cov_nav0`` is 9x9 in the cov_nav convention (pos_n, vel_n, φ_n with R_true = Exp(φ_n) R_est),
    ``sigma_bias0`` the 1-sigma of (accel xyz, gyro xyz) and ``cov0`` the full 15x15 covariance of
    (pos, vel, φ, accel bias, gyro bias) with the tilt/accelerometer-bias correlation of a static alignment.
    Bias convention: measured = true + bias.
    """

    index: int
    t_s: float
    pos_n: np.ndarray
    vel_n: np.ndarray
    R_nb: np.ndarray
    gyro_bias_b: np.ndarray
    accel_bias_b: np.ndarray
    cov_nav0: np.ndarray
    sigma_bias0: np.ndarray
    cov0: np.ndarray
    static_mask: np.ndarray
    method: str                      # "static_mag", "static_course", "gnss_course"
    heading_source: str              # "magnetometer", "gnss_course"
    static_interval: tuple[int, int] | None = None   # [start, stop) of the static phase used
    info: dict = field(default_factory=dict)

    @property
    def euler_rad(self) -> np.ndarray:
        return euler_from_R(self.R_nb)

    def solver_prior(self, settings: "AlignmentSettings", bias_sigma: np.ndarray, *, zupt: bool,
                     zero_rotation: bool, uses_mag: bool) -> np.ndarray:
        """(15, 15) prior covariance of (pos, vel, φ, accel bias, gyro bias) at the alignment epoch for a solver
        that will see the alignment's data again, so that nothing is counted twice.

        The alignment averaged GNSS fixes, levelled on a static phase, took its heading from magnetometer
        samples and its biases from the static mean rates: where the solver re-observes those (GNSS always, the
        static phase through zero-velocity and zero-rotation updates, the magnetometer samples) the prior falls
        back to the floors of ``settings`` (``bias_sigma``: the sensor model's total bias σ, accel then gyro)
        and those correlations are dropped. The alignment estimates stay the linearisation point."""
        C = self.cov0.copy()
        s = settings
        static = self.static_interval is not None

        def widen(idx, var=None):
            for i in idx:
                keep = C[i, i]
                C[i, :] = 0.0
                C[:, i] = 0.0
                C[i, i] = keep if var is None else max(keep, var)

        widen(range(0, 3), s.prior_position_sigma_m**2)
        widen(range(3, 6), s.prior_velocity_sigma_mps**2)
        if static and zupt:
            widen((6, 7), math.radians(s.prior_tilt_sigma_deg) ** 2)
            widen(range(9, 12))
            C[9:12, 9:12] = np.diag(bias_sigma[:3] ** 2)
        if static and zero_rotation:
            widen(range(12, 15))
            C[12:15, 12:15] = np.diag(bias_sigma[3:] ** 2)
        if self.heading_source == "magnetometer" and uses_mag:
            widen((8,), math.radians(s.prior_heading_sigma_deg) ** 2)
        return 0.5 * (C + C.T)


# ------------------------------------------------------------------------------------------------- static detection


def _window_spread(x: np.ndarray, w: int) -> np.ndarray:
    """sqrt(sum of per-axis variances) over every window [i, i+w), i = 0 .. N-w, via cumulative sums."""
    x = x - x.mean(axis=0)          # centre first: keeps E[x²] - E[x]² well conditioned
    c1 = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(x, axis=0)])
    c2 = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(x * x, axis=0)])
    m1 = (c1[w:] - c1[:-w]) / w
    m2 = (c2[w:] - c2[:-w]) / w
    return np.sqrt(np.maximum(m2 - m1 * m1, 0.0).sum(axis=1))


def detect_static(imu_b: ImuSamples, *, window_s: float = 1.0, accel_std_mps2: float = 0.1,
                  gyro_std_radps: float = 1.5 * DEG, min_duration_s: float = 2.0,
                  smooth_s: float = 0.1) -> np.ndarray:
    """(N,) bool, True where the unit is at rest (see the module docstring).

    The signals are first averaged over ``smooth_s`` (a moving mean): white noise and vibration (an idling
    engine: 2.7 °/s raw, 0.3 °/s averaged over 0.1 s) are not motion."""
    if window_s <= 0 or accel_std_mps2 <= 0 or gyro_std_radps <= 0 or min_duration_s < 0 or smooth_s < 0:
        raise DataError("detect_static: window, thresholds must be positive, min_duration and smooth_s "
                        "non-negative")
    n = len(imu_b)
    dt = float(np.median(np.diff(imu_b.t_s)))
    w = int(min(n, max(2, round(window_s / dt))))
    k = max(1, int(round(smooth_s / dt)))
    f = moving_mean(imu_b.specific_force_b, k, axis=0) if k > 1 else imu_b.specific_force_b
    g = moving_mean(imu_b.angular_rate_b, k, axis=0) if k > 1 else imu_b.angular_rate_b
    quiet = (_window_spread(f, w) < accel_std_mps2) & (_window_spread(g, w) < gyro_std_radps)
    # sample j is static iff the window centred on it is quiet: half a window of margin on each side
    start = np.clip(np.arange(n) - w // 2, 0, n - w)
    mask = quiet[start]
    for a, b in static_intervals(mask, imu_b.t_s):
        if imu_b.t_s[b - 1] - imu_b.t_s[a] < min_duration_s:
            mask[a:b] = False
    return mask


def static_intervals(static_mask: np.ndarray, t_s: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index ranges of the runs of True in ``static_mask``, split where the time stamps jump
    by more than five nominal sample intervals (a data gap is not a proof of rest)."""
    m = np.asarray(static_mask, bool)
    t = np.asarray(t_s, float)
    if m.shape != t.shape:
        raise DataError(f"static_intervals: mask has {m.shape} samples but t_s has {t.shape}")
    if len(m) == 0:
        return []
    brk = np.zeros(len(m), bool)
    if len(t) > 1:
        d = np.diff(t)
        brk[1:] = d > 5.0 * np.median(d)
    edges = np.diff(np.concatenate([[0], m.astype(np.int8), [0]]))
    starts = list(np.flatnonzero(edges == 1))
    stops = list(np.flatnonzero(edges == -1))
    out = []
    for a, b in zip(starts, stops):
        cuts = [a] + [int(k) for k in np.flatnonzero(brk[a + 1:b]) + a + 1] + [b]
        out.extend((int(c0), int(c1)) for c0, c1 in zip(cuts[:-1], cuts[1:]) if c1 > c0)
    return out


def veto_moving_gnss(static_mask: np.ndarray, run: Run, max_speed_mps: float) -> np.ndarray:
    """``static_mask`` without the static runs during which a GNSS fix moves faster than ``max_speed_mps``
    (horizontal speed; a unit in uniform motion looks static to its IMU)."""
    mask = np.array(static_mask, bool)
    t = run.imu_b.t_s
    vel, _ = gnss_velocity_n(run)
    speed = np.hypot(vel[:, 0], vel[:, 1])
    tg = run.gnss.t_s
    for a, b in static_intervals(mask, t):
        inside = (tg >= t[a]) & (tg <= t[b - 1]) & np.isfinite(speed)
        if (speed[inside] > max_speed_mps).any():
            mask[a:b] = False
    return mask


# ------------------------------------------------------------------------------------------------- helpers


def gnss_velocity_n(run: Run) -> tuple[np.ndarray, np.ndarray]:
    """GNSS antenna velocity and its 1-sigma per fix, (M, 3) each: the receiver's where it gives one, else
    central differences of the positions (sigma from the position sigmas)."""
    g = run.gnss
    pos = run.gnss_pos_n
    t = g.t_s
    m = len(t)
    vel = np.full((m, 3), np.nan)
    sig = np.full((m, 3), np.nan)
    if m >= 2:
        i0 = np.clip(np.arange(m) - 1, 0, m - 1)
        i1 = np.clip(np.arange(m) + 1, 0, m - 1)
        i0[0], i1[-1] = 0, m - 1
        dt = t[i1] - t[i0]
        vel = (pos[i1] - pos[i0]) / dt[:, None]
        sig = np.sqrt(g.sigma_pos_n[i1] ** 2 + g.sigma_pos_n[i0] ** 2) / dt[:, None]
    if g.vel_n is not None:
        have = g.has_velocity
        vel[have] = g.vel_n[have]
        sig[have] = g.sigma_vel_n[have]
    return vel, sig


def _level(f_b: np.ndarray, heading: float = 0.0) -> np.ndarray:
    """R_nb with the body's mean specific force pointing up (static leveling) and the given heading."""
    roll = math.atan2(-f_b[1], -f_b[2])
    pitch = math.atan2(f_b[0], math.hypot(f_b[1], f_b[2]))
    return R_from_euler(np.array([roll, pitch, heading]))


def _with_heading(R_nb: np.ndarray, heading: float) -> np.ndarray:
    e = euler_from_R(R_nb)
    return R_from_euler(np.array([e[0], e[1], heading]))


def _heading_from_mag(R_level: np.ndarray, mag_b_mean: np.ndarray, h_n: np.ndarray) -> float:
    """Heading that turns the levelled mean field onto the reference field's horizontal direction."""
    m = R_level @ mag_b_mean           # n-like frame with heading 0
    return math.atan2(h_n[1], h_n[0]) - math.atan2(m[1], m[0])


def _stationary_gnss(run: Run, t0: float, t1: float, R_nb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """IMU position = mean antenna position over [t0, t1] minus the rotated lever arm, and its variance."""
    g = run.gnss
    sel = (g.t_s >= t0) & (g.t_s <= t1)
    if not sel.any():
        k = int(np.argmin(np.abs(g.t_s - 0.5 * (t0 + t1))))
        sel = np.zeros(len(g), bool)
        sel[k] = True
    pos = run.gnss_pos_n[sel].mean(axis=0) - R_nb @ run.lever_arm_b_m
    gm = run.gnss_model
    scale = gm.sigma_scale
    corr = scale * np.array([gm.pos_sigma_h_m, gm.pos_sigma_h_m, gm.pos_sigma_v_m])
    white_model = scale * np.array([gm.pos_white_h_m, gm.pos_white_h_m, gm.pos_white_v_m])
    fix_var = (scale * g.sigma_pos_n[sel]) ** 2
    white_var = np.maximum(fix_var - corr**2, white_model**2)     # what the receiver reports beyond the GM part
    n = int(sel.sum())
    var = gauss_markov_mean_variance(corr, gm.pos_tau_s, max(t1 - t0, 1e-3)) + white_var.mean(axis=0) / n
    return pos, var


def _static_tilt_bias_cov(R_nb: np.ndarray, g: float, sigma_ba: np.ndarray, sigma_f_mean: np.ndarray,
                          sigma_g: float) -> np.ndarray:
    """Joint covariance of (φ_N, φ_E, δb_a xyz) of a static leveling with the vertical bias estimated.

    Sources: the true bias b (prior σ_ba per body axis), the noise n of the mean specific force and the error
    δg of normal gravity. With β = R_nb (b + n): φ_N = β_E / g, φ_E = -β_N / g, and the estimated bias is
    b̂ = (β_D - δg) R_bn e_D, so δb = b - b̂.
    """
    R = R_nb
    e_d_b = R.T @ np.array([0.0, 0.0, 1.0])
    A = np.zeros((5, 7))                     # rows φ_N, φ_E, δb (3); cols b (3), n (3), δg
    A[0, 0:3] = R[1] / g
    A[0, 3:6] = R[1] / g
    A[1, 0:3] = -R[0] / g
    A[1, 3:6] = -R[0] / g
    A[2:5, 0:3] = np.eye(3) - np.outer(e_d_b, R[2])
    A[2:5, 3:6] = -np.outer(e_d_b, R[2])
    A[2:5, 6] = e_d_b
    S = np.diag(np.concatenate([np.asarray(sigma_ba, float) ** 2, np.asarray(sigma_f_mean, float) ** 2,
                                [sigma_g**2]]))
    return A @ S @ A.T


# ------------------------------------------------------------------------------------------------- align


def align(run: Run, *, static_mask: np.ndarray | None = None,
          settings: AlignmentSettings = AlignmentSettings()) -> Alignment:
    """Initial state and covariance of ``run`` (see the module docstring for the methods)."""
    s = settings
    imu = run.imu_b
    t = imu.t_s
    if static_mask is None:
        static_mask = detect_static(imu, window_s=s.static_window_s, accel_std_mps2=s.static_accel_std_mps2,
                                    gyro_std_radps=s.static_gyro_std_dps * DEG,
                                    min_duration_s=s.static_min_duration_s, smooth_s=s.static_smooth_s)
        static_mask = veto_moving_gnss(static_mask, run, s.static_max_gnss_speed_mps)
    static_mask = np.asarray(static_mask, bool)
    if static_mask.shape != t.shape:
        raise DataError(f"align: static_mask has {static_mask.shape} samples, the IMU {t.shape}")
    static_mask = static_mask.copy()
    static_mask.setflags(write=False)
    intervals = [iv for iv in static_intervals(static_mask, t) if t[iv[0]] - t[0] <= s.max_static_start_s]
    use_mag = s.use_magnetometer and run.mag_b is not None and run.mag_model is not None
    if use_mag and run.date is None:
        raise SolverError("the magnetometer heading needs the date of the run for the WMM declination: give "
                          "'date' in run.yaml or switch the magnetometer off")
    if intervals:
        a, b = intervals[0]
        mag_sel = None
        if use_mag:
            mag_sel = (run.mag_b.t_s >= t[a]) & (run.mag_b.t_s <= t[b - 1])
            if mag_sel.sum() < 3:
                mag_sel = None
        return _align_static(run, static_mask, (a, b), mag_sel, s)
    return _align_moving(run, static_mask, s)


def _vec3(x) -> np.ndarray:
    """Per-axis model values may be given as one number for all three axes."""
    return np.broadcast_to(np.asarray(x, float), (3,)).copy()


def _imu_sigmas(run: Run):
    m = run.imu_model
    sa_total, sg_total = m.total_bias_sigma()
    return _vec3(m.accel_noise_density), _vec3(m.gyro_noise_density), _vec3(sa_total), _vec3(sg_total)


def _first_moving_epoch(run: Run, after_s: float, s: AlignmentSettings) -> tuple[int, np.ndarray, np.ndarray]:
    vel, sig = gnss_velocity_n(run)
    speed = np.hypot(vel[:, 0], vel[:, 1])
    cand = np.flatnonzero((run.gnss.t_s > after_s) & np.isfinite(speed) & (speed > s.course_min_speed_mps)
                          & (run.gnss.t_s >= run.imu_b.t_s[0]) & (run.gnss.t_s <= run.imu_b.t_s[-1]))
    if len(cand) == 0:
        raise SolverError(
            f"cannot initialise the heading: no magnetometer and the GNSS horizontal speed never exceeds "
            f"course_min_speed_mps = {s.course_min_speed_mps} m/s after t = {after_s:.1f} s")
    k = int(cand[0])
    return k, vel[k], sig[k]


def _course_sigma(vel: np.ndarray, sig: np.ndarray, s: AlignmentSettings) -> float:
    speed = math.hypot(vel[0], vel[1])
    return math.hypot(math.hypot(sig[0], sig[1]) / math.sqrt(2.0) / speed, s.course_heading_offset_sigma_deg * DEG)


def _align_static(run: Run, static_mask: np.ndarray, interval: tuple[int, int], mag_sel,
                  s: AlignmentSettings) -> Alignment:
    imu = run.imu_b
    t = imu.t_s
    a, b = interval
    frame = run.frame
    duration = float(t[b - 1] - t[a])
    f_mean = imu.specific_force_b[a:b].mean(axis=0)
    w_mean = imu.angular_rate_b[a:b].mean(axis=0)
    acc_nd, gyr_nd, sa_total, sg_total = _imu_sigmas(run)
    rate = 1.0 / float(np.median(imu.dt_s[a:b]))
    g_model = float(normal_gravity_mps2(frame.lat0_rad, frame.h0_m))
    w_ie_n = frame.earth_rate_n
    R_level = _level(f_mean)
    info: dict = {"static_duration_s": duration}

    # gyro bias: white noise over the span plus the in-run drift between the span's mean and its start
    m = run.imu_model
    gm_frac = np.minimum(1.0, duration / _vec3(m.gyro_bias_tau_s))
    sigma_bg = np.sqrt(gyr_nd**2 / max(duration, 1.0 / rate) + _vec3(m.gyro_bias_sigma) ** 2 * gm_frac)

    if mag_sel is not None:
        method, source = "static_mag", "magnetometer"
        h_n = reference_field_n_uT(frame.lat0_deg, frame.lon0_deg, frame.h0_m, run.date)
        mag_mean = run.mag_b.field_b_uT[mag_sel].mean(axis=0)
        heading = _heading_from_mag(R_level, mag_mean, h_n)
        mm = run.mag_model
        H = math.hypot(h_n[0], h_n[1])
        n_mag = int(mag_sel.sum())
        sigma_tilt_est = float(np.hypot(sa_total[0], sa_total[1]).max() / g_model) / math.sqrt(2.0)
        sigma_heading = math.sqrt((mm.noise_sigma_uT**2 / n_mag + mm.residual_bias_sigma_uT**2) / H**2
                                  + (s.declination_sigma_deg * DEG) ** 2
                                  + (abs(h_n[2]) / H * sigma_tilt_est) ** 2)
        info.update(mag_samples=n_mag, reference_field_n_uT=[float(x) for x in h_n],
                    declination_deg=math.degrees(math.atan2(h_n[1], h_n[0])))
        R0 = _with_heading(R_level, heading)
    else:
        method, source = "static_course", "gnss_course"
        k, vel_c, sig_c = _first_moving_epoch(run, float(t[b - 1]), s)
        t_c = float(run.gnss.t_s[k])
        j_c = int(np.clip(np.searchsorted(t, t_c), 1, len(t) - 1))
        course = math.atan2(vel_c[1], vel_c[0])
        heading = 0.0
        for _ in range(4):           # the Earth-rate part of the gyro bias depends on the heading
            R0 = _with_heading(R_level, heading)
            bg = w_mean - R0.T @ w_ie_n
            R_c = body_attitudes(imu, a, j_c + 1, R0, bg, w_ie_n)[-1]
            carried = float(euler_from_R(R_c)[2])
            d = math.remainder(course - carried, 2.0 * math.pi)
            heading += d
            if abs(d) < 1e-9:
                break
        moving_s = t_c - float(t[b - 1])
        sigma_heading = math.hypot(_course_sigma(vel_c, sig_c, s), float(np.linalg.norm(sigma_bg)) * moving_s)
        info.update(course_epoch_t_s=t_c, course_deg=math.degrees(course),
                    course_speed_mps=float(math.hypot(vel_c[0], vel_c[1])), moving_before_course_s=moving_s)
        R0 = _with_heading(R_level, heading)

    gyro_bias = w_mean - R0.T @ w_ie_n
    # Vertical accelerometer bias from |f| against normal gravity; the horizontal ones alias with tilt.
    f_norm = float(np.linalg.norm(f_mean))
    u_b = f_mean / f_norm
    accel_bias = (f_norm - g_model) * u_b
    sigma_f_mean = acc_nd / math.sqrt(max(duration, 1.0 / rate))
    sigma_g = math.hypot(s.gravity_sigma_mps2, m.accel_scale_factor_sigma * g_model)
    C_tb = _static_tilt_bias_cov(R0, g_model, sa_total, sigma_f_mean, sigma_g)

    pos, pos_var = _stationary_gnss(run, float(t[a]), float(t[b - 1]), R0)
    cov0 = np.zeros((15, 15))
    cov0[0:3, 0:3] = np.diag(pos_var)
    cov0[3:6, 3:6] = np.eye(3) * STATIC_VELOCITY_SIGMA_MPS**2
    idx = [6, 7, 9, 10, 11]                       # φ_N, φ_E, accel bias xyz
    cov0[np.ix_(idx, idx)] = C_tb
    cov0[8, 8] = sigma_heading**2
    cov0[12:15, 12:15] = np.diag(sigma_bg**2)
    info.update(static_interval_s=[float(t[a]), float(t[b - 1])], gyro_bias_dps=list(np.degrees(gyro_bias)))
    return _result(run, a, pos, np.zeros(3), R0, gyro_bias, accel_bias, cov0, static_mask, method, source,
                   (a, b), info)


def _align_moving(run: Run, static_mask: np.ndarray, s: AlignmentSettings) -> Alignment:
    imu = run.imu_b
    t = imu.t_s
    frame = run.frame
    acc_nd, gyr_nd, sa_total, sg_total = _imu_sigmas(run)
    k, vel_c, sig_c = _first_moving_epoch(run, -math.inf, s)
    g = run.gnss
    t_c = float(g.t_s[k])
    j = int(np.clip(np.searchsorted(t, t_c), 0, len(t) - 1))
    if j > 0 and abs(t[j - 1] - t_c) < abs(t[j] - t_c):
        j -= 1
    course = math.atan2(vel_c[1], vel_c[0])
    vel_all, sig_all = gnss_velocity_n(run)

    # GNSS acceleration over the window from a straight-line fit of the velocities.
    half = 0.5 * s.moving_window_s
    sel = np.flatnonzero((g.t_s >= t_c - half - 1e-9) & (g.t_s <= t_c + half + 1e-9) & np.isfinite(vel_all).all(1))
    if len(sel) >= 2 and np.ptp(g.t_s[sel]) > 0:
        tt = g.t_s[sel] - t_c
        acc_n = np.polyfit(tt, vel_all[sel], 1)[0]
        sigma_acc = float(np.sqrt((sig_all[sel] ** 2).mean()) / math.sqrt(max((tt**2).sum(), 1e-6)))
        t_lo, t_hi = float(g.t_s[sel].min()), float(g.t_s[sel].max())
    else:
        acc_n = np.zeros(3)
        sigma_acc = 2.0
        t_lo, t_hi = t_c - half, t_c + half
    # specific force over the same window, each sample rotated into the body frame at sample j
    i0 = int(np.searchsorted(t, t_lo))
    i1 = int(np.searchsorted(t, t_hi, side="right"))
    i0, i1 = min(i0, j), max(i1, j + 1)
    R_rel_fwd = body_attitudes(imu, j, i1, np.eye(3), np.zeros(3), np.zeros(3))      # b(j) <- b(i)
    f_sum = (R_rel_fwd @ imu.specific_force_b[j:i1, :, None])[..., 0].sum(axis=0)
    if i0 < j:
        R_rel_back = body_attitudes(imu, i0, j + 1, np.eye(3), np.zeros(3), np.zeros(3))
        R_j_from_i = np.swapaxes(R_rel_back[-1], 0, 1) @ R_rel_back[:-1]           # b(j) <- b(i), i < j
        f_sum += (R_j_from_i @ imu.specific_force_b[i0:j, :, None])[..., 0].sum(axis=0)
    f_b = f_sum / (i1 - i0)
    pos_ant = run.gnss_pos_n[k]
    g_n = frame.gravity_n(pos_ant)
    u_n = acc_n + 2.0 * np.cross(frame.earth_rate_n, vel_c) - g_n        # = R_nb f_b
    Rz = R_from_euler(np.array([0.0, 0.0, course]))
    w = Rz.T @ u_n
    roll, pitch = _roll_pitch_matching(f_b, w)
    R0 = R_from_euler(np.array([roll, pitch, course]))
    g0 = float(np.linalg.norm(g_n))
    sigma_tilt = math.sqrt((sigma_acc / g0) ** 2 + (float(np.max(sa_total)) / g0) ** 2
                           + (s.moving_tilt_sigma_floor_deg * DEG) ** 2)
    sigma_heading = _course_sigma(vel_c, sig_c, s)
    omega_b = imu.angular_rate_b[min(j + 1, len(t) - 1)]
    arm = run.lever_arm_b_m
    pos = pos_ant - R0 @ arm + vel_c * (t[j] - t_c)
    vel = vel_c - R0 @ np.cross(omega_b, arm)
    cov0 = np.zeros((15, 15))
    cov0[0:3, 0:3] = np.diag((g.sigma_pos_n[k] * run.gnss_model.sigma_scale) ** 2 + (np.abs(vel_c) * 0.01) ** 2)
    cov0[3:6, 3:6] = np.diag(sig_c**2 + (np.linalg.norm(arm) * float(np.max(sg_total))) ** 2)
    cov0[6, 6] = cov0[7, 7] = sigma_tilt**2
    cov0[8, 8] = sigma_heading**2
    cov0[9:12, 9:12] = np.diag(sa_total**2)
    cov0[12:15, 12:15] = np.diag(sg_total**2)
    info = {"course_epoch_t_s": t_c, "course_deg": math.degrees(course),
            "course_speed_mps": float(math.hypot(vel_c[0], vel_c[1])), "gnss_accel_n": list(acc_n)}
    return _result(run, j, pos, vel, R0, np.zeros(3), np.zeros(3), cov0, static_mask, "gnss_course",
                   "gnss_course", None, info)


def _roll_pitch_matching(f_b: np.ndarray, w: np.ndarray, iterations: int = 20) -> tuple[float, float]:
    """Roll and pitch with Ry(pitch) Rx(roll) f̂ = ŵ (directions), Gauss–Newton from static leveling."""
    u = f_b / np.linalg.norm(f_b)
    v = w / np.linalg.norm(w)
    x = np.array([math.atan2(-f_b[1], -f_b[2]), math.atan2(f_b[0], math.hypot(f_b[1], f_b[2]))])
    # leveling assumes v = down; rotate the start towards the actual direction
    for _ in range(iterations):
        def res(p):
            return R_from_euler(np.array([p[0], p[1], 0.0])) @ u - v
        r = res(x)
        J = np.empty((3, 2))
        for i in range(2):
            d = np.zeros(2)
            d[i] = 1e-7
            J[:, i] = (res(x + d) - r) / 1e-7
        step, *_ = np.linalg.lstsq(J, -r, rcond=None)
        x = x + step
        if np.linalg.norm(step) < 1e-12:
            break
    return float(x[0]), float(x[1])


def _result(run, index, pos, vel, R0, gyro_bias, accel_bias, cov0, static_mask, method, source, interval, info):
    cov0 = 0.5 * (cov0 + cov0.T)
    return Alignment(index=int(index), t_s=float(run.imu_b.t_s[index]), pos_n=np.asarray(pos, float),
                     vel_n=np.asarray(vel, float), R_nb=np.asarray(R0, float),
                     gyro_bias_b=np.asarray(gyro_bias, float), accel_bias_b=np.asarray(accel_bias, float),
                     cov_nav0=cov0[:9, :9].copy(), sigma_bias0=np.sqrt(np.diag(cov0)[9:15]), cov0=cov0,
                     static_mask=static_mask, method=method, heading_source=source, static_interval=interval,
                     info=info)


__all__ = ["AlignmentSettings", "Alignment", "detect_static", "static_intervals", "veto_moving_gnss", "align",
           "gnss_velocity_n"]
