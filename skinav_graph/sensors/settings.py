"""The ``sensors:`` section of run.yaml (and of ``simulate --settings``): each sensor is a named error profile
(:mod:`.profiles`) plus overrides in datasheet units. The simulator draws from these models; the solvers' model
layer turns them into noise (:mod:`skinav_graph.models`)."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from ..core.settings import setting
from . import profiles as sensors


def _override(doc: str, unit: str = "", range=(0, None)):
    return setting(None, doc=doc + " (default: the profile's)", unit=unit, range=range)


@dataclass(frozen=True)
class ImuSensorSettings:
    profile: str = setting("mti_class", doc="named IMU error profile", choices=tuple(sensors.IMU_PROFILES))
    rate_hz: float | None = _override("nominal sample rate", "Hz", (1, 10000))
    gyro_noise_dps_rthz: tuple[float, float, float] | None = _override("gyro white noise density", "°/s/√Hz")
    accel_noise_mps2_rthz: tuple[float, float, float] | None = _override("accelerometer white noise density", "m/s²/√Hz")
    gyro_turn_on_bias_dps: tuple[float, float, float] | None = _override("gyro turn-on bias 1-sigma", "°/s")
    accel_turn_on_bias_mps2: tuple[float, float, float] | None = _override("accelerometer turn-on bias 1-sigma", "m/s²")
    gyro_bias_instability_dph: tuple[float, float, float] | None = _override("gyro in-run Gauss–Markov bias sigma", "°/h")
    gyro_bias_tau_s: tuple[float, float, float] | None = _override("gyro bias correlation time", "s", (1e-3, None))
    accel_bias_instability_mps2: tuple[float, float, float] | None = _override("accelerometer in-run Gauss–Markov bias sigma", "m/s²")
    accel_bias_tau_s: tuple[float, float, float] | None = _override("accelerometer bias correlation time", "s", (1e-3, None))
    gyro_scale_factor_ppm: float | None = _override("gyro scale-factor error 1-sigma", "ppm")
    accel_scale_factor_ppm: float | None = _override("accelerometer scale-factor error 1-sigma", "ppm")
    gyro_range_dps: float | None = _override("gyro measurement range (saturation)", "°/s", (1, None))
    accel_range_mps2: float | None = _override("accelerometer measurement range (saturation)", "m/s²", (1, None))
    vibration_accel_mps2_rms: float | None = _override("ski vibration, accelerometer RMS", "m/s²")
    vibration_gyro_dps_rms: float | None = _override("ski vibration, gyro RMS", "°/s")
    vibration_band_hz: tuple[float, float] | None = setting(None, doc="vibration band (default: the profile's)",
                                                           unit="Hz", length=2)

    def model(self) -> sensors.ImuErrorModel:
        return sensors.imu_model(merged_profile(self, sensors.IMU_PROFILES))


@dataclass(frozen=True)
class MagSensorSettings:
    profile: str = setting("mti_mag", doc="named magnetometer error profile", choices=tuple(sensors.MAG_PROFILES))
    rate_hz: float | None = _override("nominal sample rate", "Hz", (0.1, 1000))
    noise_sigma_uT: float | None = _override("white noise 1-sigma", "µT")
    hard_iron_sigma_uT: float | None = _override("hard iron 1-sigma before calibration (simulator)", "µT")
    soft_iron_sigma: float | None = _override("soft iron 1-sigma per element before calibration (simulator)")
    residual_bias_sigma_uT: float | None = _override("residual disturbance d_m after calibration, Gauss–Markov sigma", "µT")
    residual_bias_tau_s: float | None = _override("residual disturbance correlation time", "s", (1e-3, None))
    disturbance_amplitude_uT: float | None = _override("local anomalies along the course (simulator)", "µT")
    disturbance_count: int | None = _override("number of local anomalies (simulator)")
    disturbance_length_m: float | None = _override("extent of a local anomaly (simulator)", "m")

    def model(self) -> sensors.MagErrorModel:
        return sensors.mag_model(merged_profile(self, sensors.MAG_PROFILES))


@dataclass(frozen=True)
class GnssSensorSettings:
    profile: str = setting("l1_float", doc="named GNSS error profile", choices=tuple(sensors.GNSS_PROFILES))
    rate_hz: float | None = _override("nominal fix rate", "Hz", (0.01, 100))
    pos_sigma_h_m: float | None = _override("correlated horizontal position error per axis", "m")
    pos_sigma_v_m: float | None = _override("correlated vertical position error", "m")
    pos_tau_s: float | None = _override("position error correlation time", "s", (1e-3, None))
    pos_white_h_m: float | None = _override("white horizontal position error per axis", "m")
    pos_white_v_m: float | None = _override("white vertical position error", "m")
    vel_sigma_h_mps: float | None = _override("horizontal velocity noise", "m/s")
    vel_sigma_v_mps: float | None = _override("vertical velocity noise", "m/s")
    outlier_probability: float | None = setting(None, doc="probability of an outlier fix (simulator)", range=(0, 1))
    outlier_sigma_m: float | None = _override("outlier size 1-sigma (simulator)", "m")
    sigma_scale: float | None = _override("factor applied to every per-fix sigma by the solvers", "", (1e-3, 1e3))

    def model(self) -> sensors.GnssErrorModel:
        return sensors.gnss_model(merged_profile(self, sensors.GNSS_PROFILES))


def merged_profile(obj, profiles: dict) -> dict:
    values = dict(profiles[obj.profile])
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if f.name != "profile" and v is not None:
            if isinstance(v, tuple):   # per-axis values: one number when the axes agree
                v = v[0] if len(set(v)) == 1 and f.name != "vibration_band_hz" else list(v)
            values[f.name] = v
    return values


@dataclass(frozen=True)
class Sensors:
    imu: ImuSensorSettings = setting(default_factory=ImuSensorSettings, doc="IMU error model")
    mag: MagSensorSettings = setting(default_factory=MagSensorSettings, doc="magnetometer error model")
    gnss: GnssSensorSettings = setting(default_factory=GnssSensorSettings, doc="GNSS error model")
