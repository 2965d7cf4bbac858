"""Standing still as every estimator models it: zero velocity and zero rotation in the detected static phases.

The static phases are detected once per run (:func:`skinav_graph.problem.alignment.detect_static`, in the problem
set-up) and handed to every solver. While static:

* zero velocity: v_n = 0 with σ ``zupt_sigma_mps`` (a skier standing in the start house still sways by
  millimetres per second);
* zero rotation: the body does not turn relative to the Earth, up to a sway that random-walks the attitude by
  ``rotation_sigma_dps_rtsec`` per √s. Together with the gyro noise this measures the gyro bias: over a span
  Δt the mean measured rate is Rᵀω_ie + b_g with variance (gyro white density² + sway²)/Δt — the EKF applies
  it in that form, the factor graph as a zero relative rotation between static keyframes beside its IMU factor.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from ..core.settings import setting


@dataclass(frozen=True)
class StaticModelSettings:
    """Zero-velocity and zero-rotation updates in static phases (``model.static``)."""

    zupt: bool = setting(True, doc="zero-velocity updates in the static phases detected from the IMU")
    zupt_sigma_mps: float = setting(0.01, doc="1-sigma of a zero-velocity update", unit="m/s",
                                    range=(1e-5, 10.0))
    zero_rotation: bool = setting(True, doc="zero-rotation updates in the static phases (they measure the gyro "
                                  "bias)")
    rotation_sigma_dps_rtsec: float = setting(0.05, doc="how much the body may turn while standing, as a random "
                                              "walk of the attitude", unit="°/√s", range=(1e-5, 100.0))

    @property
    def rotation_sigma_rad_rtsec(self) -> float:
        return math.radians(self.rotation_sigma_dps_rtsec)


__all__ = ["StaticModelSettings"]
