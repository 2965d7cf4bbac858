"""Settings that only the error-state EKF and RTS smoother have (``solve.ekf``); the sensor and measurement
models it shares with the factor graph are in ``model:`` (:mod:`skinav_graph.models`)."""
from __future__ import annotations

from dataclasses import dataclass

from ...core.settings import setting


@dataclass(frozen=True)
class EkfSettings:
    """Loosely coupled error-state EKF (paper Eq. 1–3) with a Rauch–Tung–Striebel smoother (Eq. 4)."""

    covariance_interval_s: float = setting(0.1, doc="while moving the covariance is propagated every this "
                                           "long (and at every GNSS fix; magnetometer samples wait for the next "
                                           "epoch); the state at every IMU sample", unit="s", range=(0.0, 1.0))
    zupt_interval_s: float = setting(0.5, doc="time between zero-velocity (and zero-rotation) updates in a static "
                                     "phase; they are also its covariance epochs", unit="s", range=(0.005, 10.0))
    max_consecutive_gnss_rejections: int = setting(5, doc="after this many GNSS positions rejected in a row "
                                                   "the next one is applied anyway, so that a diverged "
                                                   "filter can recover", range=(1, 1000))
    rts: bool = setting(True, doc="run the Rauch–Tung–Striebel smoother after the forward filter")
    realign_sigma_deg: float = setting(5.0, doc="at the end of a reconstructed IMU stretch (a bridged gap) whose "
                                       "predicted attitude 1-sigma exceeds this, the attitude is measured again "
                                       "from the GNSS velocity changes that follow (Wahba's problem, "
                                       "skinav_graph.models.realign): a first-order update cannot undo tens of degrees",
                                       unit="°", range=(0.1, 180.0))
    realign_window_s: float = setting(5.0, doc="GNSS velocities (and magnetometer samples) within this after the "
                                      "stretch, and before the next gap, are used for the "
                                      "re-alignment", unit="s", range=(1.0, 30.0))
    passes: int = setting(2, doc="forward-backward passes with a magnetometer: the first gates its samples on their "
                          "magnitude, each further one on the residuals at the previous smoothed solution (the "
                          "rule the factor graph applies between its passes), resuming the forward pass at the "
                          "first epoch whose rejections changed; stops early when none change", range=(1, 5))
