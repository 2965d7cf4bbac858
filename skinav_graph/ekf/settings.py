"""Settings of the error-state EKF and RTS smoother."""
from __future__ import annotations

from dataclasses import dataclass

from ..alignment import AlignmentSettings
from ..settings import setting

BIAS_MODELS = ("constant_plus_gauss_markov", "gauss_markov")


@dataclass(frozen=True)
class EkfSettings:
    """Loosely coupled error-state EKF (paper Eq. 1–3) with a Rauch–Tung–Striebel smoother (Eq. 4)."""

    gate_probability: float = setting(0.9999, doc="chi-square gate: a GNSS position or velocity whose "
                                      "normalised innovation squared exceeds this quantile is rejected (and "
                                      "recorded with accepted = false)", range=(0.5, 1.0 - 1e-12))
    max_consecutive_gnss_rejections: int = setting(5, doc="after this many GNSS positions rejected in a row "
                                                   "the next one is applied anyway, so that a diverged "
                                                   "filter can recover", range=(1, 1000))
    mag_gate_probability: float = setting(0.999, doc="chi-square gate of a magnetometer sample (local "
                                          "anomalies near lifts, pylons or snow guns are what it catches)",
                                          range=(0.5, 1.0 - 1e-12))
    mag_rejection_hold_s: float = setting(1.0, doc="after a rejected magnetometer sample, the samples of the "
                                          "next this long are rejected too: an anomaly's fringes pass the gate "
                                          "but still bias the attitude", unit="s", range=(0.0, 60.0))
    use_magnetometer: bool = setting(True, doc="apply magnetometer updates (Eq. 3) when the run has one")
    estimate_mag_disturbance: bool = setting(True, doc="estimate the body-frame magnetic disturbance d_m of "
                                             "Eq. 3 as a Gauss–Markov state (σ, τ from the magnetometer "
                                             "model); if false its σ is added to the white noise")
    mag_fast_disturbance_sigma_uT: float = setting(0.5, doc="sigma of the fast body-frame magnetic disturbance "
                                                   "state (0: none)", unit="µT", range=(0.0, 100.0))
    mag_fast_disturbance_tau_s: float = setting(1.0, doc="its correlation time (≈ anomaly size / speed)",
                                                unit="s", range=(0.01, 1000.0))
    mag_sigma_scale: float = setting(1.0, doc="multiplies the magnetometer white-noise sigma",
                                     range=(0.01, 1000.0))
    use_gnss_velocity: bool = setting(True, doc="apply GNSS velocity updates where the fixes carry velocity")
    model_gnss_correlated_error: bool = setting(True, doc="estimate the time-correlated GNSS position error "
                                                "as a Gauss–Markov state per axis (σ, τ from the GNSS model) "
                                                "and treat only the white part as measurement noise")
    gnss_sigma_scale: float = setting(1.0, doc="multiplies the per-fix GNSS sigmas (on top of the model's "
                                      "sigma_scale)", range=(0.01, 1000.0))
    bias_model: str = setting("constant_plus_gauss_markov", choices=BIAS_MODELS,
                              doc="inertial sensor biases: a random constant (turn-on) plus a first-order "
                              "Gauss–Markov part per axis, as the sensor model draws them (12 states), or one "
                              "Gauss–Markov state per axis with the total sigma (paper Eq. 2, 6 states)")
    estimate_scale_factors: bool = setting(True, doc="estimate accelerometer and gyro scale-factor errors "
                                           "(random constants, sigma from the IMU model; 6 states)")
    zupt: bool = setting(True, doc="zero-velocity (and, with zaru, zero-angular-rate) updates in the static "
                         "phases detected from the IMU")
    zupt_sigma_mps: float = setting(0.01, doc="1-sigma of a zero-velocity update", unit="m/s",
                                    range=(1e-5, 10.0))
    zupt_interval_s: float = setting(0.5, doc="time between zero-velocity updates in a static phase (they are "
                                     "also its covariance epochs)", unit="s", range=(0.005, 10.0))
    zaru: bool = setting(True, doc="in static phases also measure the gyro bias: the mean angular rate over "
                         "each zupt interval equals the Earth rate")
    covariance_interval_s: float = setting(0.1, doc="while moving the covariance is propagated every this "
                                           "long (and at every GNSS fix; magnetometer samples wait for the next "
                                           "epoch); the state at every IMU sample", unit="s", range=(0.0, 1.0))
    process_noise_scale: float = setting(1.0, doc="multiplies every process-noise density (inflation)",
                                         range=(0.01, 1000.0))
    position_prior_sigma_m: float = setting(2.0, doc="lower bound of the initial position sigma (the filter "
                                            "processes the GNSS fixes the alignment averaged)", unit="m",
                                            range=(1e-3, 1e4))
    velocity_prior_sigma_mps: float = setting(0.5, doc="lower bound of the initial velocity sigma", unit="m/s",
                                              range=(1e-4, 100.0))
    heading_prior_sigma_deg: float = setting(10.0, doc="when the magnetometer updates re-use the samples the "
                                             "alignment took its heading from, the heading prior is widened "
                                             "to this so that they are not counted twice", unit="°",
                                             range=(0.1, 90.0))
    tilt_prior_sigma_deg: float = setting(1.0, doc="likewise for roll/pitch with zero-velocity updates over "
                                          "the same static phase", unit="°", range=(0.01, 45.0))
    rts: bool = setting(True, doc="run the Rauch–Tung–Striebel smoother after the forward filter")
    alignment: AlignmentSettings = setting(default_factory=AlignmentSettings,
                                           doc="static detection and initial alignment")
