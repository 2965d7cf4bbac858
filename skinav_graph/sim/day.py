"""A simulated training day: several runs with walks, lift queues, lift rides and standing between them, as one
long recording on one clock with one IMU, one magnetometer and one GNSS receiver (pure core: no file I/O).

The day is a chain of *pieces* that meet at rest with identical poses, so the truth is smooth across them:

* ``run``: a scenario of :mod:`skinav_graph.sim.course` (its own truth: standing at the start for
  ``top_wait_s``, the run, the stop and ``end_static_s``), always from the same start (the n-frame origin);
* ``walk``: turn on the spot towards the goal, walk there at ``walk_speed_mps`` (with a 1.8 Hz vertical bob of the
  steps), turn to the final heading;
* ``lift``: the same kind of move along the straight cable from the bottom station (``walk_m`` beyond the end
  of the run) to the top station (``walk_m`` behind the start), climbing at ``lift_speed_mps`` (4–5 m/s: a
  detachable chairlift);
* ``stand``: no motion at all — the lift queue (``queue_s``) and the pauses that stretch the day to
  ``duration_h``; its IMU samples are the closed form (specific force −g, Earth rate), no spline needed.

Moving pieces are truths of :class:`~skinav_graph.sim.truth.TruthTrajectory` (quintic splines through a design
sampled on the usual grid) with exact IMU increments, like a single run. Sensor errors run continuously over the
whole day: one scale factor and turn-on bias per axis, the Gauss–Markov in-run biases and the GNSS correlated
error carried from piece to piece, white noise from one stream per source (ids of ``STREAMS``),
ski vibration growing with speed. The magnetometer has hard and soft iron, the slow residual drift and noise,
but no local anomalies (they belong to a course). Memory is bounded by the longest piece: :meth:`SimulatedDay.chunks`
yields one piece after the other, and moving pieces longer than ``chunk_s`` are split at rest points.

The ground truth of the segmentation is :attr:`SimulatedDay.runs`: for every run, the day-clock times of
push-off and stop (the scenario's motion start and end).
"""
from __future__ import annotations

import dataclasses
import datetime as _dt
import math
from dataclasses import dataclass
from typing import Iterator

import numpy as np
from scipy.signal import lfilter

from ..data.samples import Gates, MagCalibration
from ..nav.earth import LocalFrame, reference_field_n_uT
from ..core.errors import ConfigError
from ..nav.rotations import R_from_euler
from ..sensors.profiles import (GNSS_PROFILES, IMU_PROFILES, MAG_PROFILES, gauss_markov_discrete, gnss_model,
                                imu_model, mag_model)
from ..core.settings import from_mapping, setting, to_mapping
from .course import ramp
from .gnss import antenna_pos_vel_n
from .imu import VIBRATION_REFERENCE_SPEED_MPS, band_limited_noise
from .simulate import GNSS_QUALITY, MAX_TRUTH_STEP_S, SKI_SCENARIOS, STREAMS, SimulationSettings, build_truth
from .truth import TruthTrajectory, imu_increments, rates_from_increments
from ..nav.rotations import quat_wxyz_from_R

WALK_BOB_M, WALK_STEP_HZ = 0.03, 1.8     # vertical bob of walking steps (~3.8 m/s² peak): IMU activity
TURN_S, HOLD_S, RAMP_S = 4.0, 1.0, 3.0   # turning on the spot, rest at each end of a move, speed ramps


@dataclass(frozen=True)
class DaySimulationSettings:
    runs: int = setting(4, doc="number of runs", range=(1, 200))
    scenarios: tuple[str, ...] = setting(("giant_slalom",), doc="scenarios of the runs, cycled", choices=SKI_SCENARIOS)
    duration_h: float | None = setting(None, unit="h", range=(0.05, 24.0),
                                       doc="length of the day; standing pauses at the start are stretched to reach "
                                           "it (null: no pauses)")
    top_wait_s: float = setting(60.0, unit="s", range=(60.0, 300.0), doc="standing at the start before each run")
    queue_s: float = setting(45.0, unit="s", range=(0.0, 3600.0), doc="standing in the lift queue")
    queue_jitter_s: float = setting(0.0, unit="s", range=(0.0, 3600.0),
                                    doc="each queue lasts queue_s plus a uniform draw within ± this (seeded): "
                                        "the runs of a real day do not follow one another like clockwork")
    walk_m: float = setting(25.0, unit="m", range=(2.0, 500.0),
                            doc="walk from the end of a run to the lift, and from the lift to the start")
    walk_speed_mps: float = setting(1.2, unit="m/s", range=(0.3, 2.5), doc="walking speed")
    lift_speed_mps: float = setting(4.5, unit="m/s", range=(1.0, 7.0), doc="speed along the lift cable")
    chunk_s: float = setting(600.0, unit="s", range=(60.0, 7200.0),
                             doc="longest piece generated at once (memory bound)")
    with_reference: bool = setting(True, doc="carry the true trajectory (reference.csv)")
    simulation: SimulationSettings = setting(default_factory=SimulationSettings,
                                             doc="sensors, origin, date, start time and run shape (as simulate "
                                                 "--settings; static_duration_s is top_wait_s here)")


@dataclass(frozen=True)
class DayRunTruth:
    index: int
    scenario: str
    start_s: float        # push-off, day clock
    end_s: float          # stop
    piece_start_s: float  # the run piece (static wait included)
    piece_end_s: float


@dataclass(frozen=True, eq=False)
class DayChunk:
    """Samples of one piece: IMU over (t_prev, t_last] (the first chunk includes its first sample), the
    magnetometer and GNSS epochs in the same span, and the reference at the IMU samples' true times ``t_s`` (GPS
    day clock). ``imu_t_s`` and ``mag_t_s`` are the stamps the IMU logger writes: ``t_s`` itself unless the
    simulation gives its clock an offset or a drift (:meth:`SimulatedDay.imu_stamps`)."""

    kind: str
    t_s: np.ndarray
    imu_t_s: np.ndarray
    specific_force_s: np.ndarray
    angular_rate_s: np.ndarray
    mag_t_s: np.ndarray
    mag_field_s_uT: np.ndarray
    gnss_t_s: np.ndarray
    gnss_pos_n: np.ndarray
    gnss_vel_n: np.ndarray
    ref_pos_n: np.ndarray | None
    ref_vel_n: np.ndarray | None
    ref_quat_nb_wxyz: np.ndarray | None
    ref_accel_bias_b: np.ndarray | None
    ref_gyro_bias_b: np.ndarray | None


class _Static:
    """Truth of standing still at one pose (the TruthTrajectory interface the synthesis uses)."""

    def __init__(self, frame: LocalFrame, t0: float, t1: float, pos_n, euler_rad):
        self.frame, self.t_first, self.t_last = frame, t0, t1
        self.p, self.e = np.asarray(pos_n, float), np.asarray(euler_rad, float)
        self.R = R_from_euler(self.e)

    def _n(self, t):
        return np.shape(np.asarray(t, float))

    def pos_n(self, t):
        return np.broadcast_to(self.p, self._n(t) + (3,)).copy()

    def vel_n(self, t):
        return np.zeros(self._n(t) + (3,))

    def euler_rad(self, t):
        return np.broadcast_to(self.e, self._n(t) + (3,)).copy()

    def R_nb(self, t):
        return np.broadcast_to(self.R, self._n(t) + (3, 3)).copy()

    def omega_nb_b(self, t):
        return np.zeros(self._n(t) + (3,))


@dataclass
class _Piece:
    kind: str
    truth: object          # TruthTrajectory or _Static, on the piece's local clock from 0
    n: int                 # IMU intervals in the piece
    m: int                 # truth pieces per IMU interval (moving pieces)
    end_pos_n: np.ndarray
    end_euler: np.ndarray


def _wrap(a):
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def _pieces_per_interval(rate_hz: float) -> int:
    return max(1, int(math.ceil((1.0 / rate_hz) / MAX_TRUTH_STEP_S - 1e-9)))


def _move_timing(e0, p0, p1, e1, speed_mps, rate_hz) -> dict:
    """Headings and times of a move (cheap: the plan needs them before any sample exists)."""
    d = np.asarray(p1, float) - np.asarray(p0, float)
    dist = float(np.linalg.norm(d))
    psi_travel = math.atan2(d[1], d[0]) if np.hypot(d[0], d[1]) > 1e-6 else float(e0[2])
    psi_a = float(e0[2]) + _wrap(psi_travel - e0[2])
    psi_b = psi_a + _wrap(float(e1[2]) - psi_a)
    t_move0 = HOLD_S + TURN_S
    T_move = dist / speed_mps + RAMP_S
    t_turn1 = t_move0 + T_move
    n = int(math.ceil((t_turn1 + TURN_S + HOLD_S) * rate_hz))
    return dict(d=d, dist=dist, psi_a=psi_a, psi_b=psi_b, t_move0=t_move0, T_move=T_move, t_turn1=t_turn1, n=n,
                end_euler=np.array([e1[0], e1[1], psi_b], float))


def _move(frame, rate_hz, p0, e0, p1, e1, speed_mps, *, bob: bool, standing_rp) -> _Piece:
    """Turn towards p1, travel there on a straight line, turn to e1; at rest at both ends."""
    g = _move_timing(e0, p0, p1, e1, speed_mps, rate_hz)
    d, dist, psi_a, psi_b, n = g["d"], g["dist"], g["psi_a"], g["psi_b"], g["n"]
    t_move0, T_move, t_turn1 = g["t_move0"], g["T_move"], g["t_turn1"]
    m = _pieces_per_interval(rate_hz)
    t_imu = np.arange(n + 1) / rate_hz
    t = np.concatenate([(t_imu[:-1, None] + (np.arange(m) / m)[None, :] / rate_hz).ravel(), t_imu[-1:]])
    v = ramp(t, t_move0, RAMP_S) - ramp(t, t_move0 + T_move - RAMP_S, RAMP_S)
    s = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
    s = s / s[-1] * dist if s[-1] > 0 else s
    pos = np.asarray(p0, float) + (s / max(dist, 1e-12))[:, None] * d
    if bob:
        pos[:, 2] += WALK_BOB_M * np.sin(2 * np.pi * WALK_STEP_HZ * (t - t_move0)) * v
    a, b = ramp(t, HOLD_S, TURN_S), ramp(t, t_turn1, TURN_S)
    rp = (np.asarray(e0[:2])[None, :] * (1 - a)[:, None] + np.asarray(standing_rp)[None, :] * (a - b)[:, None]
          + np.asarray(e1[:2])[None, :] * b[:, None])
    heading = float(e0[2]) + (psi_a - e0[2]) * a + (psi_b - psi_a) * b
    euler = np.column_stack([rp, heading])
    pos[-1], euler[-1] = p1, g["end_euler"]
    return _Piece("walk" if bob else "lift", TruthTrajectory(frame, t, pos, euler), n, m,
                  np.asarray(p1, float), euler[-1].copy())


class _Errors:
    """Sensor errors that continue from piece to piece (one unit, one day)."""

    def __init__(self, seed: int, imu_m, mag_m, gnss_m, field_n_uT, enabled: bool):
        self.g = {name: np.random.default_rng(np.random.SeedSequence([seed, sid])) for name, sid in STREAMS.items()}
        self.imu_m, self.mag_m, self.gnss_m, self.enabled = imu_m, mag_m, gnss_m, enabled
        self.state: dict[str, np.ndarray | None] = {}
        m = imu_m
        self.imu = {}
        for kind, ton, sf in (("accel", m.accel_turn_on_bias_sigma, m.accel_scale_factor_sigma),
                              ("gyro", m.gyro_turn_on_bias_sigma, m.gyro_scale_factor_sigma)):
            scale = sf * self.g[f"{kind}_scale_factor"].standard_normal(3)
            turn_on = np.broadcast_to(np.asarray(ton, float), (3,)) * self.g[f"{kind}_turn_on_bias"].standard_normal(3)
            self.imu[kind] = (scale, turn_on) if enabled else (np.zeros(3), np.zeros(3))
        self.calibration = MagCalibration()
        if mag_m is not None and enabled:
            self.E = mag_m.soft_iron_sigma * self.g["mag_soft_iron"].standard_normal((3, 3))
            self.hard = mag_m.hard_iron_sigma_uT * self.g["mag_hard_iron"].standard_normal(3)
            sig_r = mag_m.residual_bias_sigma_uT
            dh = sig_r / np.sqrt(2.0) * self.g["mag_calibration_error"].standard_normal(3)
            dS = (0.1 * sig_r / max(float(np.linalg.norm(field_n_uT)), 1e-9)
                  * self.g["mag_calibration_error"].standard_normal((3, 3)))
            self.calibration = MagCalibration(self.hard + dh, np.linalg.inv(np.eye(3) + self.E) @ (np.eye(3) + dS))

    def gauss_markov(self, name: str, n: int, sigma, tau_s, dt_s: float) -> np.ndarray:
        """(n, k) Gauss–Markov samples continuing the stream's last value (stationary start on first use)."""
        sigma = np.atleast_1d(np.asarray(sigma, float))
        tau = np.broadcast_to(np.atleast_1d(np.asarray(tau_s, float)), sigma.shape)
        phi, sigma_w = gauss_markov_discrete(sigma, tau, dt_s)
        z = self.g[name].standard_normal((n, sigma.size))
        last = self.state.get(name)
        out = np.empty((n, sigma.size))
        for i in range(sigma.size):
            x = sigma_w[i] * z[:, i]
            if last is None:
                x[0] = sigma[i] * z[0, i]
                out[:, i] = lfilter([1.0], [1.0, -phi[i]], x)
            else:
                out[:, i] = lfilter([1.0], [1.0, -phi[i]], x, zi=[phi[i] * last[i]])[0]
        if n:
            self.state[name] = out[-1].copy()
        return out

    def imu_samples(self, f_s, w_s, speed_mps):
        """(measured accel, measured gyro, accel bias, gyro bias) in the sensor axes."""
        m, n = self.imu_m, len(f_s)
        if not self.enabled:
            z = np.zeros((n, 3))
            return f_s, w_s, z, z
        out = []
        for kind, true, noise_d, gm_s, gm_t, rms, lim in (
                ("accel", f_s, m.accel_noise_density, m.accel_bias_sigma, m.accel_bias_tau_s, m.vibration_accel_rms,
                 m.accel_range),
                ("gyro", w_s, m.gyro_noise_density, m.gyro_bias_sigma, m.gyro_bias_tau_s, m.vibration_gyro_rms,
                 m.gyro_range)):
            noise_d, gm_s, gm_t = (np.broadcast_to(np.asarray(x, float), (3,)) for x in (noise_d, gm_s, gm_t))
            scale, turn_on = self.imu[kind]
            in_run = self.gauss_markov(f"{kind}_in_run_bias", n, gm_s, gm_t, 1.0 / m.rate_hz)
            white = noise_d * np.sqrt(m.rate_hz) * self.g[f"{kind}_white_noise"].standard_normal((n, 3))
            if np.any(speed_mps > 0):
                vib = (rms * (speed_mps / VIBRATION_REFERENCE_SPEED_MPS)[:, None]
                       * band_limited_noise(self.g[f"{kind}_vibration"], n, m.rate_hz, m.vibration_band_hz))
            else:
                vib = 0.0
            meas = np.clip((1.0 + scale) * (true + vib) + turn_on + in_run + white, -lim, lim)
            out += [meas, turn_on + in_run]
        return out[0], out[2], out[1], out[3]

    def mag_samples(self, h_s):
        m, n = self.mag_m, len(h_s)
        if not self.enabled:
            return h_s
        drift = self.gauss_markov("mag_residual_drift", n, np.full(3, m.residual_bias_sigma_uT / np.sqrt(2.0)),
                                  m.residual_bias_tau_s, 1.0 / m.rate_hz)
        white = m.noise_sigma_uT * self.g["mag_white_noise"].standard_normal((n, 3))
        return h_s @ (np.eye(3) + self.E).T + self.hard + drift + white

    def gnss_errors(self, n: int):
        g = self.gnss_m
        if not self.enabled:
            return np.zeros((n, 3)), np.zeros((n, 3))
        sh, sv = g.pos_sigma_h_m, g.pos_sigma_v_m
        corr = self.gauss_markov("gnss_pos_correlated", n, [sh, sh, sv], g.pos_tau_s, 1.0 / g.rate_hz)
        white = np.array([g.pos_white_h_m, g.pos_white_h_m, g.pos_white_v_m]) * self.g["gnss_pos_white"].standard_normal((n, 3))
        vel = g.reported_sigma_vel_n() * self.g["gnss_vel_white"].standard_normal((n, 3))
        return corr + white, vel


@dataclass(frozen=True, eq=False)
class SimulatedDay:
    """What the day is, before its samples: frame, models, calibration, gates, the runs' true times."""

    settings: DaySimulationSettings
    seed: int
    frame: LocalFrame
    date: _dt.date
    epoch_gpst_unix_s: float
    imu_model: object
    mag_model: object | None
    gnss_model: object
    gnss_quality: int
    R_body_imu: np.ndarray
    lever_arm_b_m: np.ndarray
    mag_calibration: MagCalibration | None
    gates: Gates | None
    runs: tuple[DayRunTruth, ...]
    duration_s: float
    _plan: tuple = ()

    @property
    def synchronous_clocks(self) -> bool:
        sim = self.settings.simulation
        return not (sim.imu_time_offset_s or sim.imu_clock_drift_ppm)

    def imu_stamps(self, t_s: np.ndarray) -> np.ndarray:
        """The IMU logger's stamps of the GPS day times ``t_s``: τ = (1 + drift) t + offset (the magnetometer
        rides on the IMU's clock). Its samples stay evenly spaced in GPS time: the 1e-4-level difference in the
        interval lengths is far below the IMU's scale-factor errors."""
        sim = self.settings.simulation
        if self.synchronous_clocks:
            return t_s
        return (1.0 + sim.imu_clock_drift_ppm * 1e-6) * np.asarray(t_s, float) + sim.imu_time_offset_s

    def chunks(self) -> Iterator[DayChunk]:
        """The day's samples, one piece after the other (bounded memory)."""
        s = self.settings
        field_n = reference_field_n_uT(self.frame.lat0_deg, self.frame.lon0_deg, self.frame.h0_m, self.date)
        err = _Errors(self.seed, self.imu_model, self.mag_model, self.gnss_model, field_n, s.simulation.sensor_errors)
        rate = self.imu_model.rate_hz
        j0 = 0                      # day IMU sample index where the piece starts
        for k, build in enumerate(self._plan):
            for piece in _split(build(), self.frame, rate, s.chunk_s):
                yield _synthesize(piece, j0, k == 0 and j0 == 0, self, err, field_n, s.with_reference)
                j0 += piece.n


def _split(piece: _Piece, frame, rate_hz: float, chunk_s: float) -> Iterator[_Piece]:
    """Standing pieces longer than chunk_s in parts (moving pieces are bounded by design)."""
    if isinstance(piece.truth, _Static) and piece.n > chunk_s * rate_hz:
        left = piece.n
        while left > 0:
            n = min(left, int(chunk_s * rate_hz))
            yield _Piece("stand", _Static(frame, 0.0, n / rate_hz, piece.truth.p, piece.truth.e), n, 1,
                         piece.end_pos_n, piece.end_euler)
            left -= n
    else:
        yield piece


def _synthesize(piece: _Piece, j0: int, include_first: bool, day: SimulatedDay, err: _Errors, field_n, with_ref
                ) -> DayChunk:
    rate = day.imu_model.rate_hz
    t_loc = np.arange(piece.n + 1) / rate
    tr = piece.truth
    R_bi = day.R_body_imu
    if isinstance(tr, _Static):      # closed form: constant specific force and Earth rate
        R = tr.R
        f_b = np.broadcast_to(R.T @ (-day.frame.gravity_n(tr.p[None, :])[0]), (len(t_loc), 3))
        w_b = np.broadcast_to(R.T @ day.frame.earth_rate_n, (len(t_loc), 3))
        speed = np.zeros(len(t_loc))
    else:
        dtheta, dv = imu_increments(tr, t_loc, piece.m)
        dt = np.full(len(t_loc), 1.0 / rate)
        f_b, w_b = rates_from_increments(dtheta, dv, dt)
        speed = np.linalg.norm(tr.vel_n(t_loc), axis=1)
    sl = slice(0, None) if include_first else slice(1, None)
    t_loc, f_b, w_b, speed = t_loc[sl], np.asarray(f_b)[sl], np.asarray(w_b)[sl], speed[sl]
    f_m, w_m, ba, bg = err.imu_samples(f_b @ R_bi, w_b @ R_bi, speed)
    t0_day = j0 / rate
    t_day = t0_day + t_loc
    span = (t0_day - (1e-9 if include_first else -1e-9), t0_day + piece.n / rate + 1e-9)

    def epochs(rate_x):
        k0 = math.ceil(span[0] * rate_x - 1e-9) if include_first else math.floor(span[0] * rate_x + 1e-9) + 1
        k1 = math.floor(span[1] * rate_x + 1e-9)
        return np.arange(k0, k1 + 1) / rate_x

    tm = epochs(day.mag_model.rate_hz) if day.mag_model is not None else np.zeros(0)
    tm = tm[tm <= t0_day + piece.n / rate + 1e-9]
    h = np.zeros((0, 3))
    if day.mag_model is not None and len(tm):
        R_nb = tr.R_nb(tm - t0_day)
        h_s = np.einsum("nji,j->ni", R_nb, field_n) @ R_bi
        h = err.mag_samples(h_s)
    tg = epochs(day.gnss_model.rate_hz)
    tg = tg[tg <= t0_day + piece.n / rate + 1e-9]
    pos_g = vel_g = np.zeros((0, 3))
    if len(tg):
        pos_g, vel_g = antenna_pos_vel_n(tr, tg - t0_day, day.lever_arm_b_m)
        dp, dvv = err.gnss_errors(len(tg))
        pos_g, vel_g = pos_g + dp, vel_g + dvv
    ref = (None,) * 5
    if with_ref:
        ref = (tr.pos_n(t_loc), tr.vel_n(t_loc), quat_wxyz_from_R(tr.R_nb(t_loc)), ba @ R_bi.T, bg @ R_bi.T)
    return DayChunk(piece.kind, t_day, day.imu_stamps(t_day), f_m, w_m, day.imu_stamps(tm), h, tg, pos_g, vel_g, *ref)


def simulate_day(settings: DaySimulationSettings | None = None, seed: int = 0) -> SimulatedDay:
    """Plan a simulated day (the samples come from :meth:`SimulatedDay.chunks`)."""
    s = from_mapping(DaySimulationSettings, to_mapping(settings or DaySimulationSettings()))
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"seed must be a non-negative integer, got {seed!r}", key_path="seed")
    if not s.scenarios:
        raise ConfigError("at least one scenario is needed", key_path="scenarios")
    sim = dataclasses.replace(s.simulation, static_duration_s=s.top_wait_s)
    date = _dt.date.fromisoformat(sim.date)
    tod = _dt.time.fromisoformat(sim.start_time_gpst)
    epoch = (_dt.datetime.combine(date, tod) - _dt.datetime(1970, 1, 1)).total_seconds()
    frame = LocalFrame(sim.origin.lat_deg, sim.origin.lon_deg, sim.origin.height_m)
    imu_m = imu_model(IMU_PROFILES[sim.imu_profile])
    if sim.imu_rate_hz is not None:
        imu_m = dataclasses.replace(imu_m, rate_hz=float(sim.imu_rate_hz))
    gnss_m = dataclasses.replace(gnss_model(GNSS_PROFILES[sim.gnss_profile]), outlier_probability=0.0)
    if sim.gnss_rate_hz is not None:
        gnss_m = dataclasses.replace(gnss_m, rate_hz=float(sim.gnss_rate_hz))
    mag_m = None
    if sim.with_magnetometer:
        mag_m = mag_model(MAG_PROFILES[sim.mag_profile])
        if sim.mag_rate_hz is not None:
            mag_m = dataclasses.replace(mag_m, rate_hz=float(sim.mag_rate_hz))
    rate = imu_m.rate_hz
    R_bi = np.eye(3) if np.allclose(sim.imu_mounting_rpy_deg, 0.0) else R_from_euler(np.radians(sim.imu_mounting_rpy_deg))

    truths = {sc: build_truth(sc, sim) for sc in dict.fromkeys(s.scenarios)}
    runs_of_day = [s.scenarios[i % len(s.scenarios)] for i in range(s.runs)]
    psi_f = math.radians(sim.fall_line_heading_deg)
    top = np.array([-s.walk_m * math.cos(psi_f), -s.walk_m * math.sin(psi_f), 0.0])

    def n_of(tr):
        return int(round(tr.t_last * rate))

    def run_piece(sc):
        tr, _ = truths[sc]
        e_end = tr.euler_rad(tr.t_last)
        return lambda: _Piece("run", tr, n_of(tr), _pieces_per_interval(rate), tr.pos_n(tr.t_last), e_end)

    # Plan: run, walk to the lift, queue, lift, walk to the start, pause; durations known before the samples.
    plan, kinds, durations = [], [], []
    standing_rp = None
    jitter = np.random.default_rng(np.random.SeedSequence([int(seed), STREAMS["day_queue_jitter"]]))
    for i, sc in enumerate(runs_of_day):
        tr, design = truths[sc]
        e0, p_end, e_end = tr.euler_rad(0.0), tr.pos_n(tr.t_last), tr.euler_rad(tr.t_last)
        standing_rp = e0[:2]
        plan.append(run_piece(sc)); kinds.append(("run", sc)); durations.append(n_of(tr) / rate)
        if i == len(runs_of_day) - 1:
            break
        bottom = p_end + s.walk_m * np.array([math.cos(e_end[2]), math.sin(e_end[2]), 0.0])
        nxt = truths[runs_of_day[i + 1]][0]
        e_next = nxt.euler_rad(0.0)
        e_face = np.array([standing_rp[0], standing_rp[1], 0.0])
        legs = [(p_end, e_end, bottom, "walk"), (bottom, None, top, "lift"), (top, None, nxt.pos_n(0.0), "walk")]
        e_prev = e_end
        for a, _, b, kind in legs:
            e_to = e_next if b is legs[-1][2] and kind == "walk" else _facing(a, b, e_face, e_prev)
            speed = s.lift_speed_mps if kind == "lift" else s.walk_speed_mps
            g = _move_timing(e_prev, a, b, e_to, speed, rate)     # the samples are built lazily, piece by piece
            plan.append(lambda a=a, e0=e_prev, b=b, e1=e_to, v=speed, bob=kind == "walk", rp=standing_rp:
                        _move(frame, rate, a, e0, b, e1, v, bob=bob, standing_rp=rp))
            kinds.append((kind, None)); durations.append(g["n"] / rate)
            e_prev = g["end_euler"]
            if kind == "walk" and a is p_end:      # the lift queue
                queue = s.queue_s + (jitter.uniform(-1.0, 1.0) * s.queue_jitter_s if s.queue_jitter_s else 0.0)
                nq = int(round(max(queue, 0.0) * rate))
                if nq > 0:
                    plan.append(lambda p=b, e=e_prev, nq=nq: _Piece("stand", _Static(frame, 0.0, nq / rate, p, e),
                                                                    nq, 1, p, e))
                    kinds.append(("stand", None)); durations.append(nq / rate)
    total = sum(durations)
    if s.duration_h is not None:
        extra = s.duration_h * 3600.0 - total
        if extra < 0:
            raise ConfigError(f"{s.runs} runs need {total / 3600:.2f} h; give more hours or fewer runs",
                              key_path="duration_h")
        pause_n = int(round(extra / s.runs * rate))
        out_plan, out_kinds, out_dur = [], [], []
        for b, kd, d in zip(plan, kinds, durations):
            if kd[0] == "run" and pause_n > 0:      # the pause before each run, standing at the start
                tr = truths[kd[1]][0]
                p0, e0 = tr.pos_n(0.0), tr.euler_rad(0.0)
                out_plan.append(lambda p0=p0, e0=e0: _Piece("stand", _Static(frame, 0.0, pause_n / rate, p0, e0),
                                                            pause_n, 1, p0, e0))
                out_kinds.append(("stand", None)); out_dur.append(pause_n / rate)
            out_plan.append(b); out_kinds.append(kd); out_dur.append(d)
        plan, kinds, durations = out_plan, out_kinds, out_dur
    runs, t = [], 0.0
    for kd, d in zip(kinds, durations):
        if kd[0] == "run":
            info = truths[kd[1]][1].info
            runs.append(DayRunTruth(len(runs), kd[1], t + info["motion_start_s"], t + info["motion_end_s"], t, t + d))
        t += d
    calib = _Errors(int(seed), imu_m, mag_m, gnss_m,
                    reference_field_n_uT(frame.lat0_deg, frame.lon0_deg, frame.h0_m, date),
                    sim.sensor_errors).calibration if mag_m is not None else None
    gates = truths[s.scenarios[0]][1].gates
    return SimulatedDay(s, int(seed), frame, date, epoch, imu_m, mag_m, gnss_m, GNSS_QUALITY.get(sim.gnss_profile, 2),
                        R_bi, np.asarray(sim.lever_arm_b_m, float), calib, gates, tuple(runs), t, tuple(plan))


def _facing(a, b, e_face, e_prev):
    """Attitude at the end of a move from a to b: standing roll/pitch, heading of the travel."""
    d = np.asarray(b) - np.asarray(a)
    psi = math.atan2(d[1], d[0])
    return np.array([e_face[0], e_face[1], float(e_prev[2]) + _wrap(psi - e_prev[2])])


__all__ = ["DaySimulationSettings", "SimulatedDay", "DayChunk", "DayRunTruth", "simulate_day"]
