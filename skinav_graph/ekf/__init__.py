"""Classic loosely coupled error-state EKF with a Rauch–Tung–Striebel smoother (the paper's method, Eq. 1–4).

``solve(run, settings, progress)`` returns a :class:`~skinav_graph.solution.SolverOutput` with the full-rate
solutions ``ekf_forward`` and ``ekf_rts`` (final), the forward innovations (gnss_pos, gnss_vel, mag, zupt; the
rejected ones with ``accepted = False``), timings and counts.

How it works
    * alignment: :func:`skinav_graph.alignment.align` (shared with the factor graph) gives the initial state,
      used as the linearisation point; where the filter re-observes the same data (GNSS, zero-velocity
      updates over the static phase, the magnetometer) its prior is widened so nothing counts twice
      (:func:`.solver.initial_state`);
    * strapdown: the local-level mechanization of :mod:`skinav_graph.strapdown` at every IMU sample
      (scalar arithmetic, ~12 µs a sample);
    * error state (:mod:`.model`, 36 states by default): position, velocity, attitude φ (R_true = Exp(φ) R),
      accelerometer and gyro biases as turn-on constant + Gauss–Markov (or the paper's single GM),
      scale factors, the magnetic disturbance d_m of Eq. 3 and a fast one for local anomalies, and the
      time-correlated GNSS position error;
    * covariance: Φ = I + A + A²/2 + A³/6 from the interval's specific-force increment and mean attitude,
      Q_d by the second-order series with the GM diagonals exact, every 0.1 s while moving and at each
      zero-velocity update (0.5 s) at rest;
    * updates (:mod:`.filter`): all measurements of an epoch stacked into one update, each gated on its own
      chi-square NIS, Joseph form, closed-loop feedback; magnetometer samples applied at the next epoch with
      the attitude carried over the lag;
    * smoother (:mod:`.smoother`): error-state RTS over the stored epochs, interpolated to the IMU samples;
      samples before the initial epoch (alignment in motion) come from the strapdown run backwards.
"""
from .settings import BIAS_MODELS, EkfSettings
from .solver import SETTINGS_CLASS, initial_state, solve

__all__ = ["solve", "EkfSettings", "SETTINGS_CLASS", "BIAS_MODELS", "initial_state"]
