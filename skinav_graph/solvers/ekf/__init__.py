"""Classic loosely coupled error-state EKF with a Rauch–Tung–Striebel smoother (the paper's method, Eq. 1–4).

``solve(problem, settings, progress)`` returns a :class:`~skinav_graph.data.solution.SolverOutput` with the full-rate
solutions ``ekf_forward`` and ``ekf_rts`` (final), the forward innovations (gnss_pos, gnss_vel, mag, zupt; the
rejected ones with ``accepted = False``), timings and the common statistics.

How it works
    * models: the shared sensor and measurement models of :mod:`skinav_graph.models` (the same the factor graph
      uses), the static phases and the alignment of :mod:`skinav_graph.problem.problem`; the alignment estimates are the
      linearisation point, its widened covariance the prior (:func:`.solver.initial_state`);
    * strapdown: the local-level mechanization of :mod:`skinav_graph.models.strapdown` at every IMU sample
      (scalar arithmetic, ~12 µs a sample);
    * error state (:mod:`.model`): position, velocity, attitude φ (R_true = Exp(φ) R), the bias states of the
      shared bias process, the magnetic disturbances of Eq. 3 (slow and fast) and the time-correlated GNSS
      position error;
    * covariance: Φ = I + A + A²/2 + A³/6 from the interval's specific-force increment and mean attitude,
      Q_d by the second-order series with the GM diagonals exact, every 0.1 s while moving and at each
      zero-velocity update (0.5 s) at rest;
    * updates (:mod:`.filter`): all measurements of an epoch stacked into one update, each gated on its own
      χ² NIS (the models' gates), Joseph form, closed-loop feedback; magnetometer samples applied at the next
      epoch with the attitude carried over the lag;
    * smoother (:mod:`.smoother`): error-state RTS over the stored epochs, interpolated to the IMU samples;
      samples before the initial epoch (alignment in motion) come from the strapdown run backwards.
"""
from .settings import EkfSettings
from .solver import SETTINGS_CLASS, initial_state, solve

__all__ = ["solve", "EkfSettings", "SETTINGS_CLASS", "initial_state"]
