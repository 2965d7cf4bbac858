"""Settings of the factor-graph solvers (one dataclass shared by graph_batch, graph_isam2, graph_fixed_lag)."""
from __future__ import annotations

from dataclasses import dataclass

from ..alignment import AlignmentSettings
from ..settings import setting

KERNELS = ("none", "huber", "cauchy")


@dataclass(frozen=True)
class RobustSettings:
    """A robust kernel for one measurement type; ``threshold`` is in units of the measurement sigma."""

    kernel: str = setting("huber", doc="robust loss applied to the whitened residual", choices=KERNELS)
    threshold: float = setting(2.0, doc="kernel width in sigmas (Huber: quadratic inside, linear outside)",
                               unit="sigma", range=(0.1, 100.0))


@dataclass(frozen=True)
class GraphSettings:
    """Factor-graph smoother: keyframes, measurement models, robust kernels, optimizer and output."""

    keyframe_interval_s: float = setting(
        1.0, doc="spacing of the regular keyframes; every GNSS epoch is a keyframe as well. 0.1, 0.2, 0.5 and "
        "1 s gave the same accuracy on simulated giant slaloms (1 s slightly the best with the magnetometer, "
        "whose blocks then hold 20 samples), 1 s is the fastest", unit="s", range=(0.01, 10.0))
    bias_model: str = setting(
        "random_walk", doc="IMU bias process between keyframes: random_walk (density from the in-run "
        "Gauss-Markov sigma and time constant, as CombinedImuFactor) or gauss_markov (exact first-order "
        "Gauss-Markov about the alignment bias)", choices=("random_walk", "gauss_markov"))
    gnss_pos_error: str = setting(
        "gauss_markov", doc="GNSS position error model: gauss_markov (one correlated error state per epoch "
        "with the GNSS profile's sigma and time constant, plus the white part) or white",
        choices=("gauss_markov", "white"))
    use_gnss_velocity: bool = setting(True, doc="use GNSS velocities where the fixes carry them")
    use_magnetometer: bool = setting(True, doc="use the magnetometer (when the run has one)")
    mag_bias: str = setting(
        "estimate", doc="magnetometer disturbance d_m of Eq. 3: estimate (Gauss-Markov states on a coarse "
        "grid) or none (d_m = 0; its sigma is added to the measurement noise)", choices=("estimate", "none"))
    mag_sigma_floor_uT: float = setting(0.2, doc="added (in quadrature) to the averaged magnetometer noise of "
                                        "a keyframe: unmodelled small disturbances, soft-iron and gyro "
                                        "scale-factor errors", unit="µT", range=(0.0, 100.0))
    mag_floor_correlation_s: float = setting(0.5, doc="time over which the floor's errors are correlated: "
                                             "keyframe blocks shorter than this share it", unit="s",
                                             range=(0.0, 100.0))
    mag_norm_gate_uT: float = setting(1.0, doc="a magnetometer block whose field magnitude differs from the "
                                      "reference by more than this is dropped with its neighbours (local "
                                      "anomalies)", unit="µT", range=(0.0, 1000.0), open_low=True)
    mag_gate_sigma: float = setting(5.0, doc="a magnetometer block whose residual (Mahalanobis distance) at the "
                                    "current estimate exceeds this is dropped with its neighbours", unit="sigma",
                                    range=(1.0, 1e6))
    mag_bias_interval_s: float = setting(10.0, doc="spacing of the magnetometer disturbance states", unit="s",
                                         range=(0.5, 3600.0))
    zupt: bool = setting(True, doc="zero-velocity and zero-rotation factors between keyframes of detected "
                         "static phases")
    zupt_sigma_mps: float = setting(0.01, doc="1-sigma of the zero-velocity factor", unit="m/s",
                                    range=(1e-4, 10.0), open_low=True)
    zero_rotation_sigma_dps: float = setting(0.05, doc="1-sigma per second of static time of the "
                                             "zero-rotation factor between static keyframes", unit="deg/sqrt(s)",
                                             range=(1e-4, 100.0))
    vibration_model: str = setting(
        "bounded", doc="how the IMU profile's band-limited vibration enters: bounded (it shakes velocity and "
        "attitude by a stationary amount but does not random-walk them: left out of the IMU factors, added to "
        "the output covariance), band_limited (its exact variance over each keyframe interval, as independent "
        "per-interval noise) or white (effective_noise_density: white noise of the same variance)",
        choices=("bounded", "band_limited", "white"))
    scale_factor_noise: bool = setting(True, doc="treat the profile's (unestimated) scale-factor errors as noise "
                                       "of each increment: σ_s × the integrated |rate| (and |specific force|)")
    scale_factor_correlation_s: float = setting(1.0, doc="correlation time given to the scale-factor noise "
                                                "(about half a turn)", unit="s", range=(0.01, 100.0))
    local_gravity: bool = setting(True, doc="normal gravity at each keyframe (direction and magnitude) instead "
                                  "of the origin's")
    earth_rate: bool = setting(True, doc="Earth rotation (Coriolis and attitude) in the preintegration")
    integration_sigma: float = setting(1e-3, doc="position integration noise of the preintegration "
                                       "(numerical regularization, DESIGN section 4)", unit="m/sqrt(s)",
                                       range=(0.0, 1.0))
    robust_gnss_pos: RobustSettings = setting(default_factory=RobustSettings,
                                              doc="robust kernel of the GNSS position factors")
    robust_gnss_vel: RobustSettings = setting(default_factory=RobustSettings,
                                              doc="robust kernel of the GNSS velocity factors")
    robust_mag: RobustSettings = setting(default_factory=RobustSettings,
                                         doc="robust kernel of the magnetometer factors")
    max_iterations: int = setting(50, doc="Levenberg-Marquardt iteration limit per pass", range=(1, 1000))
    linear_solver: str = setting("auto", doc="linear solver of Levenberg-Marquardt: auto (multifrontal "
                                 "Cholesky, QR if it fails), cholesky or qr", choices=("auto", "cholesky", "qr"))
    relative_error_tol: float = setting(1e-5, doc="Levenberg-Marquardt relative error decrease to stop",
                                        range=(0.0, 1.0))
    relinearize_passes: int = setting(3, doc="batch passes; after the first, the estimate-dependent models "
                                      "(antenna velocity lever arm, magnetometer linearization) are rebuilt "
                                      "at the solution", range=(1, 5))
    isam2_update: str = setting("gnss_epoch", doc="when iSAM2 and the fixed-lag smoother update: at every "
                                "GNSS epoch (and at least every second) or at every keyframe",
                                choices=("gnss_epoch", "keyframe"))
    isam2_relinearize_threshold: float = setting(0.05, doc="iSAM2 relinearizes a position or velocity that moved "
                                                 "more than this", unit="m, m/s", range=(0.0, 10.0))
    isam2_relinearize_rotation_rad: float = setting(0.002, doc="iSAM2 relinearizes an attitude that turned more "
                                                    "than this (0.1°: the heading is weakly observable)",
                                                    unit="rad", range=(0.0, 1.0))
    isam2_relinearize_skip: int = setting(5, doc="iSAM2 checks for relinearization every this many updates",
                                          range=(1, 1000))
    isam2_final_updates: int = setting(2, doc="extra iSAM2 updates without new data at the end, to finish "
                                       "relinearizing", range=(0, 20))
    fixed_lag_s: float = setting(60.0, doc="graph_fixed_lag: data after a chunk solved with it (every kept "
                                 "keyframe is smoothed with at least this much of the future)", unit="s",
                                 range=(1.0, 1e6))
    chunk_s: float = setting(120.0, doc="graph_fixed_lag: keyframes kept from each chunk; memory grows with "
                             "chunk_s + fixed_lag_s, not with the run", unit="s", range=(5.0, 1e6))
    covariance: bool = setting(True, doc="compute marginal covariances (cov_nav, sigma_bias)")
    alignment: AlignmentSettings = setting(default_factory=AlignmentSettings,
                                           doc="static detection and initial alignment (shared module)")


__all__ = ["GraphSettings", "RobustSettings", "KERNELS"]
