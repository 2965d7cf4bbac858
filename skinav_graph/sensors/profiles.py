"""Sensor error models and named profiles, shared by the simulator and both solvers.

Each model is a frozen dataclass in SI units. Profiles and ``run.yaml`` speak the units of datasheets
(°/s/√Hz, °/h, ppm, µT); ``IMU_FIELDS`` and friends say, once, how each such key maps to the SI field,
and :func:`gauss_markov_discrete` is the one place where a first-order Gauss–Markov process (σ, T) becomes
what a discrete-time solver needs.

Profile sources::

    mti_class       Xsens MTi (2007-era, as in Waegli & Skaloud 2008): gyro 0.05 °/s/√Hz, turn-on bias up to
                    ~1 °/s (0.83 °/s seen in the paper, Fig. 9), in-run 10–20 °/h with T = 100–300 s, ±300 °/s;
                    accel 0.002–0.004 m/s²/√Hz, turn-on 0.02–0.05 m/s², in-run 0.002–0.005 m/s², ±50 m/s²
                    (Xsens MTi/MTx user manual, ch. 2 "Specifications").
    ln200           Northrop Grumman LN-200 tactical IMU datasheet: 0.07 °/√h ARW, 1 °/h bias, 0.03 m/s/√h VRW,
                    300 µg bias — the paper's reference IMU.
    consumer_mems   phone/u-blox-kit grade (rtklibexplorer GNSS_IMU configs: gyro 0.0038 °/s/√Hz,
                    accel 70 µg/√Hz, with larger biases), for the real data sets.
    adis16405       Analog Devices ADIS16405 datasheet (rev. B): gyro ±300 °/s, 0.05 °/s/√Hz, initial bias error
                    ±3 °/s (1σ), in-run stability 0.007 °/s; accel ±18 g, 0.5 mg/√Hz, initial bias error ±50 mg,
                    in-run 0.2 mg — the raw MEMS unit of car data sets (turn-on biases as it leaves the box).
    adis16488       ADIS16488A datasheet: gyro ±450 °/s, ARW 0.26 °/√h (0.0059 °/s/√Hz output noise), initial bias
                    ±0.2 °/s, in-run 5.1 °/h; accel ±18 g, 0.063 mg/√Hz, initial bias ±16 mg, in-run 0.1 mg.
                    Both with the car's vibration (0.3 m/s², 0.2 °/s RMS) and no scale-factor error drawn.
    l1_float        L1 post-processed carrier-phase float GPS (Waegli & Skaloud 2008): 0.2–0.5 m horizontal,
                    0.5–1 m vertical, correlated over 10–100 s; velocity 0.05–0.2 m/s; 1 Hz as in the paper.
    l1l2_reference  dual-frequency fixed reference GPS (Javad in the paper): 2–5 cm.
    rtk_fix         u-blox RTK fixed solutions of the real data sets (~1 cm).
    mti_mag         Xsens MTi magnetometer: ~0.5 mGauss/√Hz noise density (≈0.2 µT at 20 Hz), hard and soft iron
                    of the unit and the backpack before calibration, residuals after it.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

DEG = np.pi / 180.0
DPH = DEG / 3600.0               # °/h in rad/s
G0_MPS2 = 9.80665                # standard gravity, for 'g' and 'µg' units


def gauss_markov_discrete(sigma: np.ndarray, tau_s: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """First-order Gauss–Markov b' = -b/T + w as b_{k+1} = φ b_k + w_k.

    Returns (φ, σ_w) with φ = exp(-dt/T) and σ_w = σ·sqrt(1 - φ²), exact for any dt, so the process keeps
    its stationary standard deviation σ. ``tau_s = inf`` gives a random constant (φ = 1, σ_w = 0).
    """
    sigma = np.asarray(sigma, float)
    tau = np.asarray(tau_s, float)
    phi = np.where(np.isinf(tau), 1.0, np.exp(-dt_s / np.where(np.isinf(tau), 1.0, tau)))
    return phi, sigma * np.sqrt(np.maximum(1.0 - phi**2, 0.0))


def gauss_markov_mean_variance(sigma, tau_s, span_s) -> np.ndarray:
    """Variance of the time average over ``span_s`` of a first-order Gauss–Markov process (σ, T):
    σ² · 2(x − 1 + e^(−x))/x² with x = span/T — σ² for short spans, σ²·2T/span for long ones (a random
    constant, T = inf, keeps σ²). Broadcasts over its arguments."""
    sigma = np.asarray(sigma, float)
    tau = np.asarray(tau_s, float)
    x = np.maximum(np.asarray(span_s, float), 0.0) / np.where(np.isfinite(tau), tau, 1.0)
    x = np.where(np.isfinite(tau), x, 0.0)
    small = x < 1e-4
    xs = np.where(small, 1.0, x)
    return sigma**2 * np.where(small, 1.0 - x / 3.0, 2.0 * (xs - 1.0 + np.exp(-xs)) / xs**2)


def random_walk_density(sigma: np.ndarray, tau_s: np.ndarray) -> np.ndarray:
    """Driving-noise density sqrt(2σ²/T) of a Gauss–Markov process: the random walk that matches it for dt ≪ T."""
    return np.sqrt(2.0 * np.asarray(sigma, float) ** 2 / np.asarray(tau_s, float))


def _vec3(x) -> tuple[float, float, float]:
    a = np.broadcast_to(np.asarray(x, float), (3,))
    return (float(a[0]), float(a[1]), float(a[2]))


@dataclass(frozen=True)
class ImuErrorModel:
    """MEMS/tactical IMU errors, SI, per axis (x, y, z of the body frame)."""

    rate_hz: float
    gyro_noise_density: tuple[float, float, float]         # rad/s/√Hz (angle random walk)
    accel_noise_density: tuple[float, float, float]        # m/s²/√Hz (velocity random walk)
    gyro_turn_on_bias_sigma: tuple[float, float, float]    # rad/s, random constant per run
    accel_turn_on_bias_sigma: tuple[float, float, float]   # m/s²
    gyro_bias_sigma: tuple[float, float, float]            # rad/s, in-run Gauss–Markov σ
    gyro_bias_tau_s: tuple[float, float, float]
    accel_bias_sigma: tuple[float, float, float]           # m/s²
    accel_bias_tau_s: tuple[float, float, float]
    gyro_scale_factor_sigma: float = 0.0                   # dimensionless (1e-6 = 1 ppm)
    accel_scale_factor_sigma: float = 0.0
    gyro_range: float = np.inf                             # rad/s, saturation
    accel_range: float = np.inf                            # m/s²
    vibration_accel_rms: float = 0.0                       # m/s² RMS in the vibration band
    vibration_gyro_rms: float = 0.0                        # rad/s RMS
    vibration_band_hz: tuple[float, float] = (5.0, 50.0)

    def __post_init__(self) -> None:
        # per-axis fields are always 3-tuples; a scalar applies to every axis
        for f in dataclasses.fields(self):
            if f.type in ("tuple[float, float, float]", tuple[float, float, float]):
                object.__setattr__(self, f.name, _vec3(getattr(self, f.name)))
        object.__setattr__(self, "vibration_band_hz", tuple(float(x) for x in self.vibration_band_hz))

    def effective_noise_density(self) -> tuple[np.ndarray, np.ndarray]:
        """(accel, gyro) white-noise densities a solver should assume, including ski vibration.

        Vibration is band-limited (5–50 Hz) and not modelled by the solvers; over an interval it acts like
        extra white noise of the same variance spread over the band: density² += rms² / bandwidth.
        """
        lo, hi = self.vibration_band_hz
        bw = max(hi - lo, 1e-9)
        a = np.sqrt(np.asarray(self.accel_noise_density) ** 2 + self.vibration_accel_rms**2 / bw)
        g = np.sqrt(np.asarray(self.gyro_noise_density) ** 2 + self.vibration_gyro_rms**2 / bw)
        return a, g

    def vibration_increment_sigma(self, dt_s) -> tuple[np.ndarray, np.ndarray]:
        """(Δv σ in m/s, Δθ σ in rad) that the band-limited vibration adds to an increment over ``dt_s``.

        For a flat spectrum rms²/bandwidth over the band, Var = ∫ PSD(f) (sin(πfΔt)/(πf))² df: rms·Δt for
        short intervals, and bounded for intervals longer than 1/f_low — the vibration shakes the velocity and
        attitude but does not random-walk them, which a white-noise density (effective_noise_density) says it
        does. Per axis; ``dt_s`` may be an array.
        """
        lo, hi = self.vibration_band_hz
        dt = np.atleast_1d(np.asarray(dt_s, float))
        if hi <= lo or (self.vibration_accel_rms == 0 and self.vibration_gyro_rms == 0):
            return np.zeros(dt.shape), np.zeros(dt.shape)
        f = np.linspace(lo, hi, 512)
        kernel = (np.sin(np.pi * f[None, :] * dt[:, None]) / (np.pi * f[None, :])) ** 2
        unit = np.sqrt(np.trapezoid(kernel, f, axis=1) / (hi - lo))
        return self.vibration_accel_rms * unit, self.vibration_gyro_rms * unit

    def total_bias_sigma(self) -> tuple[np.ndarray, np.ndarray]:
        """(accel, gyro) 1-sigma of the whole bias, turn-on and in-run together."""
        a = np.hypot(self.accel_turn_on_bias_sigma, self.accel_bias_sigma)
        g = np.hypot(self.gyro_turn_on_bias_sigma, self.gyro_bias_sigma)
        return a, g


@dataclass(frozen=True)
class MagErrorModel:
    """Magnetometer errors, µT. ``hard_iron``/``soft_iron`` are what the simulator applies; ``residual_*`` are
    what remains after the configured calibration and is what a solver should assume for its disturbance
    state d_m (Eq. 3)."""

    rate_hz: float
    noise_sigma_uT: float
    hard_iron_sigma_uT: float = 0.0        # per axis, before calibration (simulator)
    soft_iron_sigma: float = 0.0           # relative, per matrix element (simulator)
    residual_bias_sigma_uT: float = 0.5    # after calibration: Gauss–Markov σ of d_m
    residual_bias_tau_s: float = 600.0
    disturbance_amplitude_uT: float = 0.0  # local anomalies along the course (lifts, pylons, snow guns)
    disturbance_count: int = 0
    disturbance_length_m: float = 20.0


@dataclass(frozen=True)
class GnssErrorModel:
    """GNSS position and velocity errors. Position error = Gauss–Markov (σ, T) per axis + white part."""

    rate_hz: float
    pos_sigma_h_m: float            # correlated part, per horizontal axis
    pos_sigma_v_m: float            # correlated part, vertical
    pos_tau_s: float
    pos_white_h_m: float = 0.0
    pos_white_v_m: float = 0.0
    vel_sigma_h_mps: float = 0.1
    vel_sigma_v_mps: float = 0.2
    outlier_probability: float = 0.0
    outlier_sigma_m: float = 10.0
    sigma_scale: float = 1.0        # the solver multiplies the per-fix sigmas by this

    def reported_sigma_pos_n(self) -> np.ndarray:
        """1-sigma NED a receiver of this grade reports per fix (correlated and white parts together)."""
        h = float(np.hypot(self.pos_sigma_h_m, self.pos_white_h_m))
        v = float(np.hypot(self.pos_sigma_v_m, self.pos_white_v_m))
        return np.array([h, h, v])

    def reported_sigma_vel_n(self) -> np.ndarray:
        return np.array([self.vel_sigma_h_mps, self.vel_sigma_h_mps, self.vel_sigma_v_mps])


# ---- datasheet units -> SI ------------------------------------------------------------------------------
# config key: (SI field, factor from the config unit to SI, unit shown in messages)
IMU_FIELDS: dict[str, tuple[str, float, str]] = {
    "rate_hz": ("rate_hz", 1.0, "Hz"),
    "gyro_noise_dps_rthz": ("gyro_noise_density", DEG, "°/s/√Hz"),
    "accel_noise_mps2_rthz": ("accel_noise_density", 1.0, "m/s²/√Hz"),
    "gyro_turn_on_bias_dps": ("gyro_turn_on_bias_sigma", DEG, "°/s"),
    "accel_turn_on_bias_mps2": ("accel_turn_on_bias_sigma", 1.0, "m/s²"),
    "gyro_bias_instability_dph": ("gyro_bias_sigma", DPH, "°/h"),
    "gyro_bias_tau_s": ("gyro_bias_tau_s", 1.0, "s"),
    "accel_bias_instability_mps2": ("accel_bias_sigma", 1.0, "m/s²"),
    "accel_bias_tau_s": ("accel_bias_tau_s", 1.0, "s"),
    "gyro_scale_factor_ppm": ("gyro_scale_factor_sigma", 1e-6, "ppm"),
    "accel_scale_factor_ppm": ("accel_scale_factor_sigma", 1e-6, "ppm"),
    "gyro_range_dps": ("gyro_range", DEG, "°/s"),
    "accel_range_mps2": ("accel_range", 1.0, "m/s²"),
    "vibration_accel_mps2_rms": ("vibration_accel_rms", 1.0, "m/s²"),
    "vibration_gyro_dps_rms": ("vibration_gyro_rms", DEG, "°/s"),
    "vibration_band_hz": ("vibration_band_hz", 1.0, "Hz"),
}
MAG_FIELDS: dict[str, tuple[str, float, str]] = {
    f.name: (f.name, 1.0, "") for f in dataclasses.fields(MagErrorModel)
}
GNSS_FIELDS: dict[str, tuple[str, float, str]] = {
    f.name: (f.name, 1.0, "") for f in dataclasses.fields(GnssErrorModel)
}

# Profiles in datasheet units (the keys above). Per-axis values may be given as [x, y, z].
IMU_PROFILES: dict[str, dict] = {
    "mti_class": dict(
        rate_hz=100.0, gyro_noise_dps_rthz=0.05, accel_noise_mps2_rthz=0.003,
        gyro_turn_on_bias_dps=0.5, accel_turn_on_bias_mps2=0.03,
        gyro_bias_instability_dph=15.0, gyro_bias_tau_s=200.0,
        accel_bias_instability_mps2=0.003, accel_bias_tau_s=200.0,
        gyro_scale_factor_ppm=500.0, accel_scale_factor_ppm=500.0,
        gyro_range_dps=300.0, accel_range_mps2=50.0,
        vibration_accel_mps2_rms=0.5, vibration_gyro_dps_rms=0.5, vibration_band_hz=[5.0, 50.0]),
    "ln200": dict(
        rate_hz=200.0, gyro_noise_dps_rthz=0.07 / 60.0, accel_noise_mps2_rthz=0.03 / 60.0,
        gyro_turn_on_bias_dps=1.0 / 3600.0, accel_turn_on_bias_mps2=300e-6 * G0_MPS2,
        gyro_bias_instability_dph=0.35, gyro_bias_tau_s=3600.0,
        accel_bias_instability_mps2=50e-6 * G0_MPS2, accel_bias_tau_s=3600.0,
        gyro_scale_factor_ppm=100.0, accel_scale_factor_ppm=300.0,
        gyro_range_dps=1000.0, accel_range_mps2=40.0 * G0_MPS2,
        vibration_accel_mps2_rms=0.5, vibration_gyro_dps_rms=0.1, vibration_band_hz=[5.0, 50.0]),
    "consumer_mems": dict(
        rate_hz=100.0, gyro_noise_dps_rthz=0.0038, accel_noise_mps2_rthz=70e-6 * G0_MPS2,
        gyro_turn_on_bias_dps=0.5, accel_turn_on_bias_mps2=0.1,
        gyro_bias_instability_dph=30.0, gyro_bias_tau_s=300.0,
        accel_bias_instability_mps2=0.01, accel_bias_tau_s=300.0,
        gyro_scale_factor_ppm=0.0, accel_scale_factor_ppm=0.0,
        gyro_range_dps=2000.0, accel_range_mps2=16.0 * G0_MPS2,
        vibration_accel_mps2_rms=0.0, vibration_gyro_dps_rms=0.0, vibration_band_hz=[5.0, 50.0]),
    "adis16405": dict(
        rate_hz=100.0, gyro_noise_dps_rthz=0.05, accel_noise_mps2_rthz=0.5e-3 * G0_MPS2,
        gyro_turn_on_bias_dps=3.0, accel_turn_on_bias_mps2=50e-3 * G0_MPS2,
        gyro_bias_instability_dph=25.2, gyro_bias_tau_s=100.0,
        accel_bias_instability_mps2=0.2e-3 * G0_MPS2, accel_bias_tau_s=100.0,
        gyro_scale_factor_ppm=0.0, accel_scale_factor_ppm=0.0,
        gyro_range_dps=300.0, accel_range_mps2=18.0 * G0_MPS2,
        vibration_accel_mps2_rms=0.3, vibration_gyro_dps_rms=0.2, vibration_band_hz=[5.0, 50.0]),
    "adis16488": dict(
        rate_hz=100.0, gyro_noise_dps_rthz=0.0059, accel_noise_mps2_rthz=0.063e-3 * G0_MPS2,
        gyro_turn_on_bias_dps=0.2, accel_turn_on_bias_mps2=16e-3 * G0_MPS2,
        gyro_bias_instability_dph=5.1, gyro_bias_tau_s=100.0,
        accel_bias_instability_mps2=0.1e-3 * G0_MPS2, accel_bias_tau_s=100.0,
        gyro_scale_factor_ppm=0.0, accel_scale_factor_ppm=0.0,
        gyro_range_dps=450.0, accel_range_mps2=18.0 * G0_MPS2,
        vibration_accel_mps2_rms=0.3, vibration_gyro_dps_rms=0.2, vibration_band_hz=[5.0, 50.0]),
}
MAG_PROFILES: dict[str, dict] = {
    "mti_mag": dict(rate_hz=20.0, noise_sigma_uT=0.2, hard_iron_sigma_uT=5.0, soft_iron_sigma=0.03,
                    residual_bias_sigma_uT=0.5, residual_bias_tau_s=600.0,
                    disturbance_amplitude_uT=3.0, disturbance_count=2, disturbance_length_m=20.0),
}
GNSS_PROFILES: dict[str, dict] = {
    "l1_float": dict(rate_hz=1.0, pos_sigma_h_m=0.25, pos_sigma_v_m=0.5, pos_tau_s=30.0,
                     pos_white_h_m=0.05, pos_white_v_m=0.1, vel_sigma_h_mps=0.1, vel_sigma_v_mps=0.2,
                     outlier_probability=0.0, outlier_sigma_m=10.0, sigma_scale=1.0),
    "l1l2_reference": dict(rate_hz=5.0, pos_sigma_h_m=0.02, pos_sigma_v_m=0.04, pos_tau_s=60.0,
                           pos_white_h_m=0.005, pos_white_v_m=0.01, vel_sigma_h_mps=0.02, vel_sigma_v_mps=0.04,
                           outlier_probability=0.0, outlier_sigma_m=10.0, sigma_scale=1.0),
    "rtk_fix": dict(rate_hz=4.0, pos_sigma_h_m=0.01, pos_sigma_v_m=0.02, pos_tau_s=60.0,
                    pos_white_h_m=0.005, pos_white_v_m=0.01, vel_sigma_h_mps=0.05, vel_sigma_v_mps=0.08,
                    outlier_probability=0.0, outlier_sigma_m=10.0, sigma_scale=1.0),
}


def _build(cls, fields_map: dict, values: dict):
    kwargs = {}
    for key, v in values.items():
        name, factor, _ = fields_map[key]
        if isinstance(v, (list, tuple)):
            v = tuple(float(x) * factor for x in v)
        elif isinstance(v, (int, float)) and not isinstance(v, bool) and factor != 1.0:
            v = float(v) * factor
        kwargs[name] = v
    return cls(**kwargs)


def imu_model(values: dict) -> ImuErrorModel:
    """An IMU model from datasheet-unit values (complete: a profile merged with overrides)."""
    return _build(ImuErrorModel, IMU_FIELDS, values)


def mag_model(values: dict) -> MagErrorModel:
    return _build(MagErrorModel, MAG_FIELDS, values)


def gnss_model(values: dict) -> GnssErrorModel:
    return _build(GnssErrorModel, GNSS_FIELDS, values)


def imu_model_to_units(m: ImuErrorModel) -> dict:
    """Inverse of :func:`imu_model`: datasheet-unit values, as written into run.yaml."""
    out = {}
    tidy = lambda x: float(f"{x:.12g}")   # 500.00000000000006 ppm -> 500.0: the conversion's rounding, not data
    for key, (name, factor, _) in IMU_FIELDS.items():
        v = getattr(m, name)
        if isinstance(v, tuple):
            vals = [tidy(float(x) / factor) for x in v]
            out[key] = vals[0] if len(set(vals)) == 1 and key != "vibration_band_hz" else vals
        else:
            out[key] = tidy(float(v) / factor)
    return out


def plain_model_to_units(m) -> dict:
    return {f.name: getattr(m, f.name) for f in dataclasses.fields(m)}
