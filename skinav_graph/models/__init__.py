"""The model layer: one description of the sensors and measurements that every estimator consumes.

The navlie habit: the models are written once and serve the EKF + RTS smoother, the factor-graph solvers
(batch, iSAM2, fixed-lag) and the tests alike, so a comparison of the solvers compares solvers, not models.

* :mod:`.imu` — white noise, bias processes (turn-on constant + Gauss–Markov, Gauss–Markov, random walk),
  unestimated scale factors as increment noise, vibration as a bounded shake; the angular rate at any time;
* :mod:`.gnss` — antenna position and velocity with the lever arm and its ω × r term, the white and the
  time-correlated (Gauss–Markov) parts of the position error, per-axis velocity availability, the gate;
* :mod:`.magnetometer` — Eq. 3 with a slow (calibration residual) and a fast disturbance, the local field's
  difference from WMM, the gates;
* :mod:`.static` — zero velocity and zero rotation in the static phases;
* :mod:`.timing` — the IMU–GNSS and magnetometer–IMU time offsets, the output on GPS time;
* :mod:`.strapdown` — the strapdown mechanization (the process model of both families);
* :mod:`.error_state` — the error state of the navigation solution and the nominal state it corrects;
* :mod:`.measurements` — the measurement objects: each sensor's residual, Jacobian, noise and gate at a state
  (GNSS position and velocity, magnetometer, zero velocity, zero rotation, the attitude re-measured after a
  long IMU gap (:mod:`.realign`)), the list every estimator consumes.

The ``model:`` section of run.yaml (:class:`skinav_graph.problem.settings.ModelSettings`) gathers their settings. The sensor *profiles* (what the sensors are, also
what the simulator draws) stay in :mod:`skinav_graph.sensors.profiles`; this layer says how estimators treat them.
:mod:`skinav_graph.problem.problem` builds all of it once per run, with the static detection and the alignment.
"""
from __future__ import annotations

from .gnss import GnssModel, GnssModelSettings, gnss_model
from .imu import BiasProcess, ImuModel, ImuModelSettings, angular_rate_at, imu_model
from .magnetometer import MagModel, MagModelSettings, mag_model
from .static import StaticModelSettings
from .timing import TimeOffsetModel, TimeOffsetSettings, time_offset_model


__all__ = ["ImuModelSettings", "GnssModelSettings", "MagModelSettings", "StaticModelSettings",
           "TimeOffsetSettings", "ImuModel", "GnssModel", "MagModel", "TimeOffsetModel", "BiasProcess", "imu_model",
           "gnss_model", "mag_model", "time_offset_model", "angular_rate_at"]
