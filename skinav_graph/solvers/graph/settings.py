"""Settings that only the factor-graph solvers have (``solve.graph``; one dataclass shared by graph_batch,
graph_isam2, graph_fixed_lag). The sensor and measurement models they share with the EKF are in ``model:``
(:mod:`skinav_graph.models`)."""
from __future__ import annotations

from dataclasses import dataclass

from ...core.settings import setting

KERNELS = ("none", "huber", "cauchy")


@dataclass(frozen=True)
class GraphSettings:
    """Factor-graph smoother: keyframes, robust kernel, optimizer, incremental and fixed-lag solving, output."""

    keyframe_interval_s: float = setting(
        1.0, doc="spacing of the regular keyframes; every GNSS epoch is a keyframe as well. 0.1, 0.2, 0.5 and "
        "1 s gave the same accuracy on simulated giant slaloms (1 s slightly the best with the magnetometer, "
        "whose blocks then hold 20 samples), 1 s is the fastest", unit="s", range=(0.01, 10.0))
    mag_disturbance_interval_s: float = setting(10.0, doc="spacing of the slow magnetometer disturbance states "
                                                "(model.mag.disturbance: estimate)", unit="s", range=(0.5, 3600.0))
    robust_kernel: str = setting("huber", choices=KERNELS, doc="robust loss on the GNSS and magnetometer factors "
                                 "(applied to the whitened residual norm)")
    robust_threshold_sigma: float = setting(2.0, doc="kernel width as a Mahalanobis distance (Huber: quadratic "
                                            "inside, linear outside)", unit="sigma", range=(0.1, 100.0))
    integration_sigma: float = setting(1e-3, doc="position integration noise of the preintegration (numerical "
                                       "regularization: a tiny value slows Levenberg–Marquardt, 1e-3 does not)",
                                       unit="m/sqrt(s)", range=(0.0, 1.0))
    max_iterations: int = setting(50, doc="Levenberg-Marquardt iteration limit per pass", range=(1, 1000))
    first_attempt_iterations: int = setting(
        15, doc="graph_batch, graph_fixed_lag: iterations the first pass from dead reckoning may take; a start that "
        "needs more is poor (no static phase, large turn-on biases: the dead-reckoned attitude drifts by tens of "
        "degrees) and the solve starts again from the EKF's forward pass (clean runs take 3–10; a poor start "
        "given 30 spent 16 s of a 437 s drive's 32 s before the restart)", range=(1, 1000))
    linear_solver: str = setting("auto", doc="linear solver of Levenberg-Marquardt: auto (multifrontal "
                                 "Cholesky, QR if it fails), cholesky or qr", choices=("auto", "cholesky", "qr"))
    relative_error_tol: float = setting(1e-5, doc="Levenberg-Marquardt relative error decrease to stop",
                                        range=(0.0, 1.0))
    relinearize_passes: int = setting(3, doc="batch passes; after the first, the estimate-dependent models "
                                      "(antenna velocity lever arm, magnetometer linearization, gates) are rebuilt "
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


__all__ = ["GraphSettings", "KERNELS"]
