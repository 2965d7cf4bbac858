"""Classic loosely coupled error-state EKF with a Rauch–Tung–Striebel smoother (the paper's method, Eq. 1–4).

``solve(run, settings, progress)`` aligns (:mod:`skinav_graph.alignment`), runs the forward filter
(:mod:`.filter`: strapdown of :mod:`skinav_graph.strapdown` at every IMU sample, covariance every
``covariance_interval_s`` and at every measurement, GNSS position/velocity with the lever arm, magnetometer
with the disturbance state of Eq. 3, zero-velocity and zero-rate updates in static phases, chi-square gating,
Joseph-form updates) and the smoother (:mod:`.smoother`), and returns full-rate ``ekf_forward`` and
``ekf_rts`` trajectories. The error model is documented in :mod:`.model`.
"""
from .settings import BIAS_MODELS, EkfSettings
from .solver import SETTINGS_CLASS, initial_state, solve

__all__ = ["solve", "EkfSettings", "SETTINGS_CLASS", "BIAS_MODELS", "initial_state"]
