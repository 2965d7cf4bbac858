"""``simulate(scenario, seed, settings) -> Run``: a ski run with exact truth and synthetic sensors.

Pipeline: the scenario's course design (:mod:`~skinav_graph.sim.course`) is sampled on a truth grid that subdivides every
IMU interval into equal pieces of at most 2.5 ms; quintic splines through it are the truth
(:mod:`.truth`); IMU increments are integrated exactly from it and turned into the data model's constant
rates; sensor errors (:mod:`~skinav_graph.sim.imu`, :mod:`~skinav_graph.sim.magnetometer`, :mod:`~skinav_graph.sim.gnss`) are drawn from one random stream per
error source, ``default_rng(SeedSequence([seed, stream_id]))``, so switching one source on or off never
reshuffles another. The trajectory depends on the scenario and the settings only; the seed draws the
sensor errors (and the places of the magnetic anomalies).

Clocks: the run clock is GPS time, 0 at the first IMU stamp. The course is designed on its own clock (static phase
from 0); a recording that starts in motion begins ``start_in_motion_after_s`` after the push-off, and the design is
shifted so that its first sample is run time 0. An IMU whose clock is late by ``imu_time_offset_s`` and runs fast by
``imu_clock_drift_ppm`` stamps k / rate what it measured over the interval ending at GPS time
(k / rate − offset) / (1 + drift), so the truth grid subdivides those true intervals (the increments stay exact); an
offset beyond ±1 s moves the stamps by its whole seconds on top (:func:`clock_offset_parts`). The reference
trajectory is the truth at the stamps k / rate read as GPS times.
Faults (:mod:`.faults`) are applied last and recorded in ``metadata["faults"]``.
"""
from __future__ import annotations

import dataclasses
import datetime as _dt
import difflib
import math
from dataclasses import dataclass

import numpy as np

from ..data.samples import Gates, ImuSamples, Run, Trajectory
from ..nav.earth import LocalFrame, reference_field_n_uT
from ..core.errors import ConfigError
from ..nav.rotations import R_from_euler, quat_wxyz_from_R
from ..sensors.profiles import DEG, GNSS_PROFILES, IMU_PROFILES, MAG_PROFILES
from ..core.settings import from_mapping, setting, to_mapping
from ..sensors.settings import GnssSensorSettings, ImuSensorSettings, MagSensorSettings
from .course import PLANS as SKI_PLANS, CourseDesign, design_course
from .drive import PLANS as DRIVE_PLANS, DrivePlan, design_drive
from .faults import (REALISTIC_FIELD_OFFSET, GnssStep, GrossFix, ImuGap, MagFieldOffset, MultipathBurst, StrayStamp,
                     field_elements, gap_mask, gnss_position_faults, offset_field, stray_stamp_row)
from ..nav.satellites import Constellation
from .constellation import run_constellation
from .gnss import antenna_pos_vel_n, synthesize_gnss
from .imu import add_imu_errors, saturate
from .magnetometer import synthesize_mag
from .raw_gnss import RawGnssSettings, RawGnssTruth, satellites_for, sky_track, synthesize_raw, visibility
from .receiver_fix import masked_fixes
from .sky import SkySettings, section_windows
from .truth import TruthTrajectory, imu_increments, rates_from_increments

PLANS = {**SKI_PLANS, **{k: (p, None) for k, p in DRIVE_PLANS.items()}}   # name -> (plan, nominal slope)
SCENARIOS: tuple[str, ...] = tuple(PLANS)
SKI_SCENARIOS: tuple[str, ...] = tuple(SKI_PLANS)

MAX_TRUTH_STEP_S = 0.0025
GNSS_QUALITY = {"l1_float": 2, "l1l2_reference": 1, "rtk_fix": 1}

# One random stream per error source (the ids are part of the reproducibility contract: never renumber).
STREAMS = {
    "accel_scale_factor": 1, "accel_turn_on_bias": 2, "accel_in_run_bias": 3, "accel_white_noise": 4,
    "accel_vibration": 5, "gyro_scale_factor": 6, "gyro_turn_on_bias": 7, "gyro_in_run_bias": 8,
    "gyro_white_noise": 9, "gyro_vibration": 10, "mag_disturbances": 11, "mag_soft_iron": 12,
    "mag_hard_iron": 13, "mag_residual_drift": 14, "mag_white_noise": 15, "mag_calibration_error": 16,
    "gnss_pos_correlated": 17, "gnss_pos_white": 18, "gnss_outliers": 19, "gnss_vel_white": 20,
    "gnss_multipath": 21, "gnss_steps": 22, "gnss_gross_fixes": 23,
    "raw_clock": 24, "raw_isb": 25, "raw_cn0": 26, "raw_iono": 27, "raw_tropo": 28, "raw_multipath": 29,
    "raw_pseudorange_white": 30, "raw_doppler_white": 31, "raw_carrier_white": 32, "raw_ephemeris": 33,
    "raw_ambiguities": 34, "raw_cycle_slips": 35, "raw_half_cycles": 36, "sky_fix_bias": 37,
    "day_queue_jitter": 38,
}


@dataclass(frozen=True)
class OriginSettings:
    lat_deg: float = setting(46.30, doc="latitude of the run origin (the IMU at the start)", unit="deg",
                             range=(-89.0, 89.0))
    lon_deg: float = setting(7.48, doc="longitude of the run origin (default: Crans-Montana, Valais)", unit="deg",
                             range=(-180.0, 360.0))
    height_m: float = setting(2200.0, doc="ellipsoidal height of the origin (top of the course)", unit="m",
                              range=(-400.0, 8000.0))


@dataclass(frozen=True)
class SimulationSettings:
    """Everything ``simulate`` needs besides the scenario name and the seed."""

    origin: OriginSettings = setting(default_factory=OriginSettings, doc="run origin = n-frame origin")
    date: str = setting("2026-02-15", doc="date of the run, ISO YYYY-MM-DD (magnetic reference field)")
    start_time_gpst: str = setting("10:00:00", doc="GPS time of day of run time 0, HH:MM:SS (sets epoch_gpst_unix_s)")
    static_duration_s: float = setting(150.0, doc="standing still before the start (alignment)", unit="s",
                                       range=(60.0, 300.0))
    end_static_s: float = setting(10.0, doc="standing still after the stop", unit="s", range=(2.0, 120.0))
    imu_profile: str = setting("mti_class", doc="IMU error profile", choices=tuple(IMU_PROFILES))
    mag_profile: str = setting("mti_mag", doc="magnetometer error profile", choices=tuple(MAG_PROFILES))
    gnss_profile: str = setting("l1_float", doc="GNSS error profile", choices=tuple(GNSS_PROFILES))
    imu_rate_hz: float | None = setting(None, doc="IMU rate; null = the profile's", unit="Hz", range=(20.0, 2000.0))
    mag_rate_hz: float | None = setting(None, doc="magnetometer rate; null = the profile's", unit="Hz",
                                        range=(1.0, 1000.0))
    gnss_rate_hz: float | None = setting(None, doc="GNSS rate; null = the profile's", unit="Hz", range=(0.1, 100.0))
    sensor_errors: bool = setting(True, doc="false: error-free IMU, magnetometer and GNSS (sigmas stay the "
                                            "profile's)")
    lever_arm_b_m: tuple[float, float, float] = setting((-0.15, 0.0, -0.35), doc="GNSS antenna position in the "
                                                        "body frame (backpack: behind and above the IMU)", unit="m")
    imu_mounting_rpy_deg: tuple[float, float, float] = setting((0.0, 0.0, 0.0), doc="IMU (and magnetometer) "
                                                               "axes relative to the body frame, roll-pitch-yaw; "
                                                               "R_body_imu = R(rpy)", unit="deg")
    gnss_outliers: bool = setting(False, doc="add GNSS position outliers")
    gnss_outlier_probability: float = setting(0.02, doc="probability of an outlier per epoch when gnss_outliers",
                                              range=(0.0, 0.5))
    with_magnetometer: bool = setting(True, doc="simulate the magnetometer")
    slope_deg: float | None = setting(None, doc="main slope of the course; null = the scenario's (GS 22°, "
                                                "downhill 18° mean, slalom 23°; every slope of the profile "
                                                "scales with it, the jump stays)",
                                      unit="deg", range=(8.0, 35.0))
    fall_line_heading_deg: float = setting(160.0, doc="heading of the fall line", unit="deg", range=(-360.0, 360.0))
    speed_scale: float = setting(1.0, doc="scales every speed of the scenario", range=(0.6, 1.3))
    turn_period_s: float | None = setting(None, doc="mean time between turns; null = the scenario's (GS 1.6 s, "
                                                    "downhill 4.8 s, slalom 0.9 s). The heading swing stays, so "
                                                    "lean and body rates grow as turns get shorter", unit="s",
                                          range=(0.7, 8.0))
    terrain_bump_scale: float = setting(1.0, doc="scales the heights of the terrain rolls (0 = none)",
                                        range=(0.0, 3.0))
    jump_landing_s: float = setting(0.4, doc="downhill: duration of the landing impact pulse (shorter = harder)",
                                    unit="s", range=(0.1, 1.0))
    # ---- faults (off by default) and sensor-model overrides; each is recorded in metadata["faults"] ----
    start_in_motion: bool = setting(False, doc="the recording starts during the run, start_in_motion_after_s after "
                                               "the push-off: no static phase (the alignment must work in motion)")
    start_in_motion_after_s: float = setting(8.0, doc="start_in_motion: time after the push-off of the first "
                                                      "sample", unit="s", range=(0.5, 40.0))
    final_stop: bool = setting(True, doc="false: the recording ends where the stop begins, still at speed")
    turn_on_bias_gyro_dps: tuple[float, float, float] | None = setting(
        None, doc="the gyro turn-on bias itself, sensor axes (e.g. 3 °/s), instead of a draw from the profile's "
                  "sigma; the run's sensor model gets the larger of the profile's sigma and the value's size per axis",
        unit="°/s",
        range=(-100.0, 100.0))
    turn_on_bias_accel_mps2: tuple[float, float, float] | None = setting(
        None, doc="the accelerometer turn-on bias itself, sensor axes (e.g. 0.5 m/s²), as turn_on_bias_gyro_dps",
        unit="m/s²", range=(-10.0, 10.0))
    imu_overrides: dict | None = setting(None, doc="IMU profile overrides, the keys of run.yaml sensors.imu "
                                                   "(e.g. {gyro_range_dps: 150} lowers the range): the simulated "
                                                   "unit and the sensor model written with the run")
    mag_overrides: dict | None = setting(None, doc="magnetometer profile overrides, the keys of run.yaml sensors.mag "
                                                   "(e.g. {disturbance_count: 5, disturbance_amplitude_uT: 5})")
    gnss_overrides: dict | None = setting(None, doc="GNSS profile overrides, the keys of run.yaml sensors.gnss "
                                                    "(e.g. {pos_sigma_h_m: 1.0, pos_tau_s: 60})")
    imu_saturation: bool | None = setting(None, doc="clip the IMU samples at the range (exactly ±gyro_range_dps, "
                                                    "±accel_range_mps2); null: with sensor errors only")
    imu_time_offset_s: float = setting(0.0, doc="IMU stamps minus GPS time at run time 0: the IMU clock is late by "
                                                "this (a logging latency, or a logger on its own clock: up to an "
                                                "hour); the truth stays on GPS time. Undone by "
                                                "inputs.imu.time_offset_s = −this (without drift)", unit="s",
                                       range=(-3600.0, 3600.0))
    imu_clock_drift_ppm: float = setting(0.0, doc="rate error of the IMU logger's clock (its crystal: 20–100 ppm "
                                                  "is usual): the sample stamped τ was taken at GPS time "
                                                  "t = (τ − imu_time_offset_s) / (1 + ppm·1e-6); the unit samples "
                                                  "at its nominal rate on its own clock", unit="ppm",
                                         range=(-1000.0, 1000.0))
    mag_time_offset_s: float = setting(0.0, doc="magnetometer stamps minus IMU stamps of the same instant",
                                       unit="s", range=(-1.0, 1.0))
    imu_true_rate_hz: float | None = setting(None, doc="the rate the IMU really samples at, while the run's sensor "
                                                       "model keeps the nominal one (imu_rate_hz or the profile's): a "
                                                       "rate mismatch", unit="Hz", range=(20.0, 2000.0))
    imu_gaps: tuple[ImuGap, ...] = setting((), doc="lost IMU rows: gaps removed from the IMU record")
    imu_gaps_in_mag: bool = setting(False, doc="remove the magnetometer samples inside the IMU gaps too")
    imu_stray_stamp: StrayStamp | None = setting(None, doc="one absurd time stamp written into imu.csv (file level: "
                                                           "the run in memory keeps the true one)")
    gnss_correlated_error_scale: float = setting(1.0, doc="the time-correlated GNSS position error is this many times "
                                                          "the profile's while the reported sigmas stay the "
                                                          "profile's (a receiver optimistic about slow errors)",
                                                 range=(0.0, 100.0))
    gnss_multipath_bursts: tuple[MultipathBurst, ...] = setting(
        (), doc="N consecutive fixes offset by X m (positions only; velocities and reported sigmas untouched)")
    gnss_steps: tuple[GnssStep, ...] = setting((), doc="sustained position offsets for T seconds")
    gnss_gross_fixes: tuple[GrossFix, ...] = setting((), doc="single fixes moved by kilometres")
    gnss_velocity_time_tag: str = setting("instantaneous", choices=("instantaneous", "interval_average"),
                                          doc="the receiver's velocities: the antenna's at the epoch (Doppler), or its "
                                              "mean over the interval since the previous epoch (position "
                                              "differences; solve with model.gnss.velocity_time_tag alike)")
    mag_field_offset: MagFieldOffset | None = setting(
        None, doc="the simulator's true magnetic field minus WMM (declination, inclination, intensity); null: "
                  "the WMM2025 error model's 1-sigma (+0.36°, +0.20°, +0.14 µT) with sensor errors, WMM exactly "
                  "without")
    # ---- the sky and raw GNSS (off by default) ----
    sky: SkySettings | None = setting(None, doc="the sky the antenna sees (real satellites, elevation mask, slope "
                                                "walls, forest sections) and the receiver's own fixes under it; "
                                                "null: open sky, fixes as the profile makes them",
                                      omit_if_none=True)
    raw_gnss: RawGnssSettings | None = setting(None, doc="simulate raw measurements (pseudorange, Doppler, carrier, "
                                                         "C/N0) of the tracked satellites, written as RINEX 3 "
                                                         "observation + navigation files; null: none",
                                                omit_if_none=True)


def random_streams(seed: int):
    """``rng(name)``: a fresh generator for one error source of ``STREAMS``, independent of the others."""
    def rng(name: str) -> np.random.Generator:
        return np.random.default_rng(np.random.SeedSequence([seed, STREAMS[name]]))
    return rng


def _check_inputs(scenario, seed, settings) -> tuple[SimulationSettings, _dt.date, float]:
    if scenario not in PLANS:
        close = difflib.get_close_matches(str(scenario), SCENARIOS, n=1, cutoff=0.0)
        raise ConfigError(f"unknown scenario {scenario!r}; did you mean '{close[0]}'? "
                          f"(scenarios: {', '.join(SCENARIOS)})", key_path="scenario")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"seed must be a non-negative integer, got {seed!r}", key_path="seed")
    if not isinstance(settings, SimulationSettings):
        raise ConfigError(f"expected SimulationSettings, got {type(settings).__name__}", key_path="simulation")
    # Round trip through the checked loader: settings built in code get the same type and range checks.
    settings = from_mapping(SimulationSettings, to_mapping(settings))
    try:
        date = _dt.date.fromisoformat(settings.date)
    except ValueError:
        raise ConfigError(f"expected an ISO date YYYY-MM-DD, got {settings.date!r}", key_path="date") from None
    try:
        tod = _dt.time.fromisoformat(settings.start_time_gpst)
    except ValueError:
        raise ConfigError(f"expected a time of day HH:MM:SS, got {settings.start_time_gpst!r}",
                          key_path="start_time_gpst") from None
    # Seconds since 1970 on the GPS scale: the GPS calendar reading, without leap seconds.
    epoch = (_dt.datetime.combine(date, tod.replace(tzinfo=None)) - _dt.datetime(1970, 1, 1)).total_seconds()
    return settings, date, epoch


def _plan_for(scenario: str, settings: SimulationSettings):
    plan, nominal_slope = PLANS[scenario]
    if isinstance(plan, DrivePlan):
        for key in ("slope_deg", "turn_period_s"):
            if getattr(settings, key) is not None:
                raise ConfigError(f"applies to the ski scenarios, not to {scenario!r}", key_path=key)
        return plan, 1.0
    if settings.turn_period_s is not None:
        k = settings.turn_period_s / plan.turn_period_s
        plan = dataclasses.replace(plan, turn_period_s=settings.turn_period_s,
                                   turn_period_var_s=plan.turn_period_var_s * k)
    slope_scale = 1.0 if settings.slope_deg is None else settings.slope_deg / nominal_slope
    return plan, slope_scale


@dataclass(frozen=True, eq=False)
class _Timeline:
    """The recording on the run clock and the truth grid under it."""

    t_true: np.ndarray      # true (GPS) times of IMU stamps k = -i0 .. : (k / rate − offset) / (1 + drift)
    i0: int                 # index in t_true of the first recorded sample (stamp 0)
    n: int                  # recorded IMU samples (before gaps)
    rate_hz: float
    t_grid: np.ndarray      # truth knots: every interval of t_true in m equal pieces
    m: int
    shift_s: float          # design clock minus run clock

    @property
    def stamps(self) -> np.ndarray:
        return np.arange(self.n) / self.rate_hz


def _timeline(rate_hz: float, design_duration_s: float, record_s: tuple[float, float], offset_s: float,
              drift: float = 0.0) -> _Timeline:
    """IMU stamps k / rate from the recording start, and the truth grid over the whole design (static from
    design time 0, so the splines start and end at rest) subdividing the true sample intervals. ``offset_s`` is
    the sub-second part of the IMU's clock offset (:func:`clock_offset_parts`), ``drift`` its rate error."""
    i0 = int(round(record_s[0] * rate_hz))
    shift = i0 / rate_hz
    n = int(math.floor((record_s[1] - shift) * rate_hz + 1e-9)) + 1
    k_last = max(int(math.floor((design_duration_s - shift) * rate_hz + 1e-9)), n - 1)
    t_true = (np.arange(-i0, k_last + 1) / rate_hz - offset_s) / (1.0 + drift)
    m = max(1, int(math.ceil((1.0 / rate_hz) / MAX_TRUTH_STEP_S - 1e-9)))
    dt = np.diff(t_true)
    sub = t_true[:-1, None] + dt[:, None] * (np.arange(m) / m)[None, :]
    return _Timeline(t_true, i0, n, rate_hz, np.concatenate([sub.ravel(), t_true[-1:]]), m, shift)


def clock_offset_parts(offset_s: float) -> tuple[float, float]:
    """(whole seconds, remainder) of an IMU clock offset: offsets within ±1 s are simulated as they are (the truth
    grid subdivides the true sample intervals); a larger one as the stamps of a run simulated with the remainder
    (|·| ≤ 0.5 s) moved by whole seconds — the same physics, while the truth (its static phases around the course)
    covers the true times of the samples."""
    if abs(offset_s) <= 1.0:
        return 0.0, float(offset_s)
    whole = float(round(offset_s))
    return whole, float(offset_s - whole)


def _floats(x):
    """Plain-Python (YAML-ready) copy of numbers and arrays."""
    if isinstance(x, dict):
        return {k: _floats(v) for k, v in x.items()}
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, (list, tuple)):
        return [_floats(v) for v in x]
    return x


def _truth_summary(design, t_imu: np.ndarray, ref: Trajectory, f_b: np.ndarray, w_b: np.ndarray,
                   motion_s: tuple[float, float], gate_times_s: np.ndarray) -> dict:
    ms, me = motion_s
    stop = min(float(design.info["stop_start_s"]), float(t_imu[-1]))
    course = (t_imu >= ms + 10.0) & (t_imu <= stop)
    if not course.any():
        course = (t_imu >= ms) & (t_imu <= me)
    speed = np.linalg.norm(ref.vel_n, axis=1)
    eul = np.degrees(ref.euler_rad)
    step = np.linalg.norm(np.diff(ref.pos_n, axis=0), axis=1)
    gt = np.asarray(gate_times_s, float)
    gates = design.gates.pos_n[np.isin(design.gate_times_s, gt)]
    spacing = np.linalg.norm(np.diff(gates, axis=0), axis=1) if len(gates) > 1 else np.zeros(0)
    rate_dps = np.degrees(np.linalg.norm(w_b, axis=1))
    # Peak body rate of every turn (gate to gate): what a gyro range has to hold.
    peaks = [rate_dps[(t_imu >= a) & (t_imu < b)].max() for a, b in zip(gt[:-1], gt[1:])
             if ((t_imu >= a) & (t_imu < b)).any()]
    out = dict(
        motion_start_s=ms, motion_end_s=me, stop_start_s=stop, duration_s=float(t_imu[-1]),
        speed_max_mps=float(speed.max()), speed_mean_course_mps=float(speed[course].mean()),
        distance_m=float(step.sum()), vertical_drop_m=float(ref.pos_n[-1, 2] - ref.pos_n[0, 2]),
        roll_range_deg=[float(eul[course, 0].min()), float(eul[course, 0].max())],
        pitch_range_deg=[float(eul[course, 1].min()), float(eul[course, 1].max())],
        gate_count=len(gates), gate_spacing_median_m=float(np.median(spacing)) if len(spacing) else None,
        turn_period_median_s=float(np.median(np.diff(gt))) if len(gt) > 1 else None,
        gate_times_s=gt,
        specific_force_max_mps2=float(np.linalg.norm(f_b, axis=1).max()),
        angular_rate_max_dps=float(rate_dps.max()),
        turn_peak_rate_dps=[float(np.min(peaks)), float(np.median(peaks)), float(np.max(peaks))] if peaks else None,
    )
    if design.info.get("jump"):
        j = dict(design.info["jump"])
        f = np.linalg.norm(f_b, axis=1)
        flight = (t_imu > j["takeoff_s"] + 0.1) & (t_imu < j["landing_s"])
        landing = (t_imu >= j["landing_s"]) & (t_imu <= j["landing_end_s"])
        j.update(flight_specific_force_max_mps2=float(f[flight].max()) if flight.any() else None,
                 landing_specific_force_peak_mps2=float(f[landing].max()) if landing.any() else None)
        out["jump"] = j
    return _floats(out)


def _truth(scenario: str, settings: SimulationSettings, frame: LocalFrame, imu_rate_hz: float
           ) -> tuple[_Timeline, TruthTrajectory, CourseDesign]:
    plan, slope_scale = _plan_for(scenario, settings)
    static = settings.static_duration_s
    duration = static + plan.motion_s + settings.end_static_s
    start = static + settings.start_in_motion_after_s if settings.start_in_motion else 0.0
    end = duration if settings.final_stop else static + plan.motion_s - plan.stop_s
    if end - start < 10.0:
        raise ConfigError(f"the recording would last {end - start:.1f} s (< 10 s): start it earlier",
                          key_path="start_in_motion_after_s")
    tl = _timeline(imu_rate_hz, duration, (start, end), clock_offset_parts(settings.imu_time_offset_s)[1],
                   settings.imu_clock_drift_ppm * 1e-6)
    # Designed on the run clock: the design's static phase ends at static − shift (negative in motion).
    if isinstance(plan, DrivePlan):         # the start heading is the fall line's setting
        design = design_drive(plan, tl.t_grid, static - tl.shift_s, settings.fall_line_heading_deg,
                              speed_scale=settings.speed_scale, bump_scale=settings.terrain_bump_scale)
    else:
        design = design_course(plan, tl.t_grid, static - tl.shift_s, settings.fall_line_heading_deg,
                               slope_scale=slope_scale, speed_scale=settings.speed_scale,
                               bump_scale=settings.terrain_bump_scale, landing_blend_s=settings.jump_landing_s)
    return tl, TruthTrajectory(frame, tl.t_grid, design.pos_n, design.euler_rad), design


def sensor_models(settings: SimulationSettings, key_path: str = "", file: str | None = None):
    """(IMU model as written with the run, magnetometer model or None, GNSS model): profile + overrides.
    Raises ConfigError naming ``key_path.imu_overrides.<key>`` for a bad override.

    The one place that reads run.yaml's sensor keys (sensors.settings.*SensorSettings) for the simulator."""
    models = []
    prefix = f"{key_path}." if key_path else ""
    for kind, cls, profile, over in (("imu", ImuSensorSettings, settings.imu_profile, settings.imu_overrides),
                                     ("mag", MagSensorSettings, settings.mag_profile, settings.mag_overrides),
                                     ("gnss", GnssSensorSettings, settings.gnss_profile, settings.gnss_overrides)):
        if over and "profile" in over:
            raise ConfigError(f"give the profile as {kind}_profile", key_path=f"{prefix}{kind}_overrides.profile",
                              file=file)
        models.append(from_mapping(cls, {"profile": profile, **(over or {})}, key_path=f"{prefix}{kind}_overrides",
                                   file=file).model())
    imu_m, mag_m, gnss_m = models
    if settings.imu_rate_hz is not None:
        imu_m = dataclasses.replace(imu_m, rate_hz=float(settings.imu_rate_hz))
    for key, bias, unit in (("gyro_turn_on_bias_sigma", settings.turn_on_bias_gyro_dps, DEG),
                            ("accel_turn_on_bias_sigma", settings.turn_on_bias_accel_mps2, 1.0)):
        if bias is not None:   # a datasheet's "up to": the model is told the size of the bias it will meet
            sigma = np.maximum(getattr(imu_m, key), np.abs(np.asarray(bias, float)) * unit)
            imu_m = dataclasses.replace(imu_m, **{key: tuple(float(x) for x in sigma)})
    gnss_m = dataclasses.replace(gnss_m, outlier_probability=settings.gnss_outlier_probability
                                 if settings.gnss_outliers else 0.0)
    if settings.gnss_rate_hz is not None:
        gnss_m = dataclasses.replace(gnss_m, rate_hz=float(settings.gnss_rate_hz))
    if not settings.with_magnetometer:
        mag_m = None
    elif settings.mag_rate_hz is not None:
        mag_m = dataclasses.replace(mag_m, rate_hz=float(settings.mag_rate_hz))
    return imu_m, mag_m, gnss_m


def build_truth(scenario: str, settings: SimulationSettings | None = None) -> tuple[TruthTrajectory, CourseDesign]:
    """The smooth truth and course design that :func:`simulate` uses (same scenario and settings, same run
    clock), for evaluating the truth at arbitrary times."""
    settings, _, _ = _check_inputs(scenario, 0, SimulationSettings() if settings is None else settings)
    frame = LocalFrame(settings.origin.lat_deg, settings.origin.lon_deg, settings.origin.height_m)
    imu_m = sensor_models(settings)[0]
    _, truth, design = _truth(scenario, settings, frame, settings.imu_true_rate_hz or imu_m.rate_hz)
    return truth, design


def _epochs(rate_hz: float, t_end_s: float) -> np.ndarray:
    """Sample times k / rate on the run clock from 0 to ``t_end_s``."""
    return np.arange(int(np.floor(t_end_s * rate_hz + 1e-9)) + 1) / rate_hz


def _check_window(key: str, t0: float, t1: float, first: float, last: float) -> None:
    if t0 < first or t1 > last:
        raise ConfigError(f"[{t0:.3f}, {t1:.3f}] s lies outside the recording [{first:.3f}, {last:.3f}] s (times are "
                          "after the motion start)", key_path=key)


def _imu(settings: SimulationSettings, tl: _Timeline, truth: TruthTrajectory, imu_m, rate: float,
         R_body_imu: np.ndarray, motion_start: float, rng) -> tuple[ImuSamples, Trajectory, tuple, dict, dict]:
    """(IMU record, reference, exact body-frame (f_b, ω_b), faults, sensor truth): exact samples over the true
    intervals, sensor axes, errors, clipping, gaps."""
    faults: dict = {}
    sensor_truth: dict = {}
    t_imu = tl.stamps
    first = tl.i0 - 1 if tl.i0 > 0 else 0                 # the interval of stamp 0 starts at the sample before
    t_true = tl.t_true[first:tl.i0 + tl.n]
    dtheta, dv = imu_increments(truth, t_true, tl.m)
    dt = np.diff(t_true) if first < tl.i0 else np.concatenate([[t_true[1] - t_true[0]], np.diff(t_true)])
    f_b, w_b = rates_from_increments(dtheta[tl.i0 - first:], dv[tl.i0 - first:], dt)
    f_s, w_s = f_b @ R_body_imu, w_b @ R_body_imu        # x_s = R_body_imuᵀ x_b, row-wise
    vel_ref = truth.vel_n(t_imu)
    turn_on = {k: None if v is None else np.asarray(v, float) * u
               for k, v, u in (("gyro", settings.turn_on_bias_gyro_dps, DEG),
                               ("accel", settings.turn_on_bias_accel_mps2, 1.0))}
    if settings.sensor_errors:
        err = add_imu_errors(dataclasses.replace(imu_m, rate_hz=rate), f_s, w_s, np.linalg.norm(vel_ref, axis=1), rng,
                             turn_on=turn_on, clip=False)
        f_s, w_s = err["accel"]["measured"], err["gyro"]["measured"]
        accel_bias_s, gyro_bias_s = err["accel"]["bias"], err["gyro"]["bias"]
        sensor_truth = {f"{k}_{q}": err[k][q] for k in ("accel", "gyro") for q in ("scale_factor", "turn_on_bias")}
    else:     # error-free, but an explicit turn-on bias is still applied
        accel_bias_s, gyro_bias_s = (np.zeros((len(t_imu), 3)) + (0.0 if turn_on[k] is None else turn_on[k])
                                     for k in ("accel", "gyro"))
        f_s, w_s = f_s + accel_bias_s, w_s + gyro_bias_s
    if any(v is not None for v in turn_on.values()):
        faults["turn_on_bias"] = {f"{k}_sensor_axes": turn_on[k] for k in ("gyro", "accel")}
    if settings.sensor_errors if settings.imu_saturation is None else settings.imu_saturation:
        f_s, sat_a = saturate(f_s, imu_m.accel_range)
        w_s, sat_g = saturate(w_s, imu_m.gyro_range)
        sat = dict(accel_range_mps2=imu_m.accel_range, gyro_range_dps=float(np.degrees(imu_m.gyro_range)),
                   accel_clipped_samples=sat_a.sum(axis=0), gyro_clipped_samples=sat_g.sum(axis=0),
                   accel_clipped_rows=int(sat_a.any(axis=1).sum()), gyro_clipped_rows=int(sat_g.any(axis=1).sum()))
        if sat["accel_clipped_rows"] or sat["gyro_clipped_rows"]:
            faults["saturation"] = sat
        if sensor_truth:
            sensor_truth.update(accel_saturated_samples=sat["accel_clipped_rows"],
                                gyro_saturated_samples=sat["gyro_clipped_rows"])
    reference = Trajectory(t_imu, truth.pos_n(t_imu), vel_ref, quat_wxyz_from_R(truth.R_nb(t_imu)),
                           accel_bias_b=accel_bias_s @ R_body_imu.T, gyro_bias_b=gyro_bias_s @ R_body_imu.T)
    if settings.imu_time_offset_s or settings.mag_time_offset_s or settings.imu_clock_drift_ppm:
        faults["time_offsets"] = dict(imu_minus_gps_s=settings.imu_time_offset_s,
                                      mag_minus_imu_s=settings.mag_time_offset_s,
                                      undo_with_inputs_time_offset_s=dict(
                                          imu=-settings.imu_time_offset_s,
                                          mag=-(settings.imu_time_offset_s + settings.mag_time_offset_s)))
        if settings.imu_clock_drift_ppm:
            faults["time_offsets"].update(imu_clock_drift_ppm=settings.imu_clock_drift_ppm,
                                          gps_time_of_imu_stamp="(stamp - imu_minus_gps_s) / (1 + ppm * 1e-6)")
    if settings.imu_true_rate_hz is not None:
        faults["imu_rate"] = dict(nominal_hz=imu_m.rate_hz, true_hz=rate)
    # Lost rows.
    keep = np.ones(len(t_imu), bool)
    for i, g in enumerate(settings.imu_gaps):
        a = motion_start + g.start_s
        _check_window(f"imu_gaps[{i}]", a, a + g.duration_s, 0.0, float(t_imu[-1]))
    if settings.imu_gaps:
        keep, faults["imu_gaps"] = gap_mask(t_imu, settings.imu_gaps, motion_start)
        if keep.sum() < 2:
            raise ConfigError("the gaps leave fewer than 2 IMU samples", key_path="imu_gaps")
    return ImuSamples(t_imu[keep], f_s[keep], w_s[keep]), reference, (f_b, w_b), faults, sensor_truth


def _magnetometer(settings: SimulationSettings, mag_m, truth: TruthTrajectory, field_wmm_n: np.ndarray,
                  R_body_imu: np.ndarray, motion_s: tuple[float, float], t_end: float, rng):
    """(samples, calibration, true field, faults, sensor truth); the true field is WMM off by mag_field_offset."""
    off = settings.mag_field_offset
    if off is None:
        off = REALISTIC_FIELD_OFFSET if settings.sensor_errors else MagFieldOffset()
    true_field_n = field_wmm_n if off == MagFieldOffset() else offset_field(field_wmm_n, off)
    if mag_m is None:
        return None, None, true_field_n, {}, {}
    mag, mag_cal, minfo = synthesize_mag(mag_m, truth, true_field_n, R_body_imu, motion_s, settings.sensor_errors,
                                         rng, t_s=_epochs(mag_m.rate_hz, t_end),
                                         time_offset_s=clock_offset_parts(settings.imu_time_offset_s)[1]
                                         + settings.mag_time_offset_s, clock_drift=settings.imu_clock_drift_ppm * 1e-6)
    faults: dict = {}
    if settings.imu_gaps and settings.imu_gaps_in_mag:
        keep, _ = gap_mask(mag.t_s, settings.imu_gaps, motion_s[0])
        faults["mag_gaps_rows_removed"] = int((~keep).sum())
        mag = mag.select(keep)
    sensor_truth = {}
    if settings.sensor_errors:
        sensor_truth = {k: minfo[k] for k in ("soft_iron_E", "hard_iron_uT", "calibration_hard_error_uT",
                                              "calibration_soft_error", "disturbance_centres_n",
                                              "disturbance_amplitudes_uT")}
    (dec, inc, f), (dec0, inc0, f0) = field_elements(true_field_n), field_elements(field_wmm_n)
    faults["mag_field"] = dict(wmm_n_uT=field_wmm_n, true_n_uT=true_field_n, declination_offset_deg=dec - dec0,
                               inclination_offset_deg=inc - inc0, magnitude_offset_uT=f - f0)
    return mag, mag_cal, true_field_n, faults, sensor_truth


def _gnss(settings: SimulationSettings, gnss_m, truth: TruthTrajectory, frame: LocalFrame, motion_start: float,
          t_end: float, rng):
    """(fixes, faults, sensor truth): the receiver's errors, then the position faults (reported sigmas as the
    receiver reports them)."""
    t_gnss = _epochs(gnss_m.rate_hz, t_end)
    for key, items in (("gnss_multipath_bursts", settings.gnss_multipath_bursts), ("gnss_steps", settings.gnss_steps)):
        for i, f in enumerate(items):
            a = motion_start + f.start_s
            _check_window(f"{key}[{i}]", a, a + getattr(f, "duration_s", 0.0), 0.0, t_end)
    for i, f in enumerate(settings.gnss_gross_fixes):
        _check_window(f"gnss_gross_fixes[{i}]", motion_start + f.at_s, motion_start + f.at_s, 0.0, t_end)
    pos_fault, info = gnss_position_faults(t_gnss, motion_start, settings.gnss_multipath_bursts, settings.gnss_steps,
                                           settings.gnss_gross_fixes, rng)
    gnss, ginfo = synthesize_gnss(gnss_m, truth, frame, np.asarray(settings.lever_arm_b_m),
                                  GNSS_QUALITY.get(settings.gnss_profile, 2), settings.sensor_errors, rng,
                                  t_s=t_gnss, pos_offset_n=pos_fault,
                                  correlated_scale=settings.gnss_correlated_error_scale,
                                  velocity_time_tag=settings.gnss_velocity_time_tag)
    if settings.gnss_correlated_error_scale != 1.0:
        info["correlated_error_scale"] = settings.gnss_correlated_error_scale
    if settings.gnss_velocity_time_tag != "instantaneous":
        info["velocity_time_tag"] = settings.gnss_velocity_time_tag
    sensor_truth = dict(outlier_epochs=ginfo["outlier_epochs"]) if settings.sensor_errors else {}
    return gnss, ({"gnss": info} if info else {}), sensor_truth


def simulate(scenario: str, seed: int = 0, settings: SimulationSettings | None = None) -> Run:
    """Simulate one ski run. Raises ConfigError for an unknown scenario, a bad seed or bad settings."""
    return simulate_with_raw_truth(scenario, seed, settings)[0]


def simulate_with_raw_truth(scenario: str, seed: int = 0, settings: SimulationSettings | None = None
                            ) -> tuple[Run, RawGnssTruth | None]:
    """:func:`simulate`, and what went into its raw GNSS measurements (clock, biases, errors per row; None
    without ``raw_gnss``)."""
    settings, date, epoch = _check_inputs(scenario, seed, SimulationSettings() if settings is None else settings)
    seed = int(seed)
    rng = random_streams(seed)
    frame = LocalFrame(settings.origin.lat_deg, settings.origin.lon_deg, settings.origin.height_m)
    imu_m, mag_m, gnss_m = sensor_models(settings)
    rate = float(settings.imu_true_rate_hz or imu_m.rate_hz)        # what the unit really does

    # Truth and the recording.
    tl, truth, design = _truth(scenario, settings, frame, rate)
    t_imu = tl.stamps
    t_end = float(t_imu[-1])
    motion = (max(float(design.info["motion_start_s"]), 0.0), min(float(design.info["motion_end_s"]), t_end))
    faults: dict = {}
    if settings.start_in_motion or not settings.final_stop:
        faults["recording"] = dict(start_in_motion=settings.start_in_motion, final_stop=settings.final_stop,
                                   design_motion_start_s=float(design.info["motion_start_s"]),
                                   speed_at_start_mps=float(np.linalg.norm(truth.vel_n(0.0))),
                                   speed_at_end_mps=float(np.linalg.norm(truth.vel_n(t_end))))
    R_body_imu = R_from_euler(np.radians(settings.imu_mounting_rpy_deg))
    if np.allclose(settings.imu_mounting_rpy_deg, 0.0):
        R_body_imu = np.eye(3)

    if settings.sky is not None:          # bad sections fail before the sensors are simulated
        section_windows(settings.sky.masked_sections, motion[0], t_end)
    imu, reference, (f_b, w_b), imu_faults, imu_truth = _imu(settings, tl, truth, imu_m, rate, R_body_imu, motion[0],
                                                            rng)
    file_faults = {}
    if settings.imu_stray_stamp is not None:
        file_faults["imu_stray_stamp"] = stray_stamp_row(imu.t_s, settings.imu_stray_stamp, motion[0])
        imu_faults["imu_stray_stamp"] = file_faults["imu_stray_stamp"]
    field_n = reference_field_n_uT(frame.lat0_deg, frame.lon0_deg, frame.h0_m, date)
    mag, mag_cal, true_field_n, mag_faults, mag_truth = _magnetometer(settings, mag_m, truth, field_n, R_body_imu,
                                                                      motion, t_end, rng)
    whole_s = clock_offset_parts(settings.imu_time_offset_s)[0]
    if whole_s:       # a logger on its own clock: the whole seconds of its offset move every stamp it writes
        imu = imu.shifted(whole_s)
        mag = None if mag is None else mag.shifted(whole_s)
        if "imu_stray_stamp" in file_faults:
            file_faults["imu_stray_stamp"]["true_t_s"] += whole_s
    gnss, gnss_faults, gnss_truth = _gnss(settings, gnss_m, truth, frame, motion[0], t_end, rng)
    faults.update(**imu_faults, **mag_faults, **gnss_faults)
    raw_obs = constellation = raw_truth = None
    raw_meta: dict = {}
    if settings.sky is not None or settings.raw_gnss is not None:
        gnss, constellation, raw_obs, faults["sky"], raw_meta, raw_truth = _sky_and_raw(settings, gnss, gnss_m.rate_hz, truth,
                                                                             frame, epoch, motion[0], t_end, rng)
    sensor_truth = {k: v for k, v in (("imu", imu_truth), ("mag", mag_truth), ("gnss", gnss_truth)) if v}

    gates, gate_times = design.gates, design.gate_times_s
    inside = (gate_times >= 0.0) & (gate_times <= t_end)
    if not inside.all():
        gates = Gates(tuple(n for n, k in zip(gates.names, inside) if k), gates.pos_n[inside])
    metadata = dict(
        simulated=True, simulator="skinav_graph.sim", scenario=scenario, seed=seed,
        # every stamp on the truth's clock unless an offset was injected (models.timing: nothing to estimate)
        synchronous_clocks=not (settings.imu_time_offset_s or settings.mag_time_offset_s
                                or settings.imu_clock_drift_ppm),
        profiles=dict(imu=settings.imu_profile, mag=settings.mag_profile, gnss=settings.gnss_profile),
        imu_profile=settings.imu_profile,
        mag_profile=settings.mag_profile if mag_m is not None else None, gnss_profile=settings.gnss_profile,
        sensor_errors=settings.sensor_errors, gnss_outliers=settings.gnss_outliers,
        with_magnetometer=settings.with_magnetometer, settings=to_mapping(settings),
        reference_field_n_uT=_floats(field_n), true_field_n_uT=_floats(true_field_n),
        truth=_truth_summary(design, t_imu, reference, f_b, w_b, motion, gate_times[inside]),
        sensor_truth=_floats(sensor_truth), faults=_floats(faults),
    )
    if file_faults:
        metadata["file_faults"] = _floats(file_faults)
    if raw_meta:
        metadata["raw_gnss"] = _floats(raw_meta)
    return Run(name=f"{scenario}_seed{seed}", frame=frame, imu=imu, gnss=gnss, imu_model=imu_m, gnss_model=gnss_m,
               mag=mag, mag_model=mag_m, mag_calibration=mag_cal, lever_arm_b_m=np.asarray(settings.lever_arm_b_m),
               R_body_imu=R_body_imu, reference=reference, gates=gates, motion_start_s=motion[0],
               motion_end_s=motion[1], date=date, epoch_gpst_unix_s=epoch, metadata=metadata, gnss_raw=raw_obs,
               gnss_nav=constellation), raw_truth


def _sky_and_raw(settings: SimulationSettings, gnss, gnss_rate_hz: float, truth: TruthTrajectory, frame: LocalFrame,
                 epoch: float, motion_start: float, t_end: float, rng):
    """(fixes under the sky, Constellation, raw observations or None, faults record, raw_gnss metadata, raw truth): the
    walk's constellation moved to the run (:mod:`.constellation`), the sky along the course (:mod:`.sky`), the
    receiver's own fixes under it (:mod:`.receiver_fix`) and the raw measurements (:mod:`.raw_gnss`)."""
    sky = settings.sky if settings.sky is not None else SkySettings()
    nav, move = run_constellation(epoch, frame.lon0_deg, sky.sky_anchor_s)
    constellation = Constellation.from_nav(nav, source="simulated sky: the walk_0827 ephemerides moved to the run")
    heading = math.radians(settings.fall_line_heading_deg)
    lever = np.asarray(settings.lever_arm_b_m, float)
    sats = satellites_for(constellation, sky.systems)
    track = sky_track(constellation, truth, frame, lever, epoch, gnss.t_s, sats)
    vis = visibility(track, sky, heading, motion_start)
    pos_n, vel_n = antenna_pos_vel_n(truth, gnss.t_s, lever)
    fixes, finfo = masked_fixes(gnss, pos_n, vel_n, frame, vis, track.el_rad, track.az_rad, np.ones(len(sats), bool),
                                min_satellites=sky.fix_min_satellites, degraded_below=sky.fix_degraded_below,
                                bias_m=sky.fix_bias_m, errors=settings.sensor_errors, rng=rng("sky_fix_bias"))
    tracked = vis.tracked.sum(axis=1)
    record = dict(constellation=dict(source="sim/data/walk_0827.nav", shift_s=move.shift_s,
                                     rotation_deg=move.rotation_deg, anchor_run_s=move.anchor_run_s,
                                     nav_comments=list(move.comments()),
                                     satellites=[x for x, ok in zip(sats, track.ok.any(axis=0)) if ok]),
                  fixes=dict(missing=len(finfo["missing_epochs"]), degraded=len(finfo["degraded_epochs"]),
                             biased=len(finfo["biased_epochs"]), max_hdop_ratio=finfo["max_hdop_ratio"],
                             tracked_satellites_min_median_max=[int(tracked.min()), float(np.median(tracked)),
                                                                int(tracked.max())] if len(tracked) else None))
    sections = []
    for i, sec in enumerate(sky.masked_sections):
        inside = vis.section == i
        a = (motion_start if sec.relative_to == "motion_start" else 0.0) + sec.start_s
        # window_s: the section as configured, on the run clock (the report draws it on the course map)
        sections.append(dict(start_s=float(gnss.t_s[inside][0]) if inside.any() else None,
                             window_s=[float(a), float(a + sec.duration_s)],
                             fixes=int(inside.sum()), keep_satellites=sec.keep_satellites,
                             fixes_missing=int(np.isin(np.flatnonzero(inside), finfo["missing_epochs"]).sum())))
    if sections:
        record["masked_sections"] = sections
    if settings.raw_gnss is None:
        return fixes, constellation, None, record, {}, None
    raw = settings.raw_gnss
    t_raw = _epochs(raw.rate_hz or gnss_rate_hz, t_end)
    obs, rt = synthesize_raw(constellation, truth, frame, lever, epoch, t_raw, sky, raw, heading, motion_start,
                             settings.sensor_errors, rng)
    meta = dict(epochs=len(t_raw), rows=len(obs), rate_hz=float(raw.rate_hz or gnss_rate_hz),
                signals={k: v for k, v in obs.signal_counts().items()},
                clock=dict(initial_bias_s=float(rt.clock_bias_s[0]), initial_drift_sps=float(rt.clock_drift_sps[0]),
                           steps=rt.clock_steps),
                inter_system_bias_m=rt.inter_system_bias_m, cycle_slips=rt.slips,
                arcs=int(rt.arc.max()) if len(rt.arc) else 0)
    return fixes, constellation, obs, record, meta, rt


__all__ = ["simulate", "simulate_with_raw_truth", "build_truth", "clock_offset_parts", "random_streams", "sensor_models",
           "SimulationSettings", "OriginSettings", "SCENARIOS", "SKI_SCENARIOS", "STREAMS"]
