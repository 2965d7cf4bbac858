"""The ``model:`` section of run.yaml: how every estimator models the sensors and measurements.

It gathers the settings of the model layer (:mod:`skinav_graph.models`) with those of the static detection and the
alignment (:mod:`.alignment`), which :mod:`~skinav_graph.problem.problem` runs once per run before any solver.
"""
from __future__ import annotations

from dataclasses import dataclass

from ..core.settings import setting
from ..models import (GnssModelSettings, ImuModelSettings, MagModelSettings, StaticModelSettings,
                      TimeOffsetSettings)
from ..models.raw_gnss_settings import RawGnssModelSettings
from .alignment import AlignmentSettings


@dataclass(frozen=True)
class ModelSettings:
    """How every estimator models the sensors and measurements (the ``model:`` section of run.yaml)."""

    imu: ImuModelSettings = setting(default_factory=ImuModelSettings, doc="IMU noise and bias processes")
    gnss: GnssModelSettings = setting(default_factory=GnssModelSettings, doc="GNSS position and velocity")
    raw_gnss: RawGnssModelSettings = setting(default_factory=RawGnssModelSettings,
                                             doc="raw GNSS pseudoranges and range rates (tight coupling)")
    mag: MagModelSettings = setting(default_factory=MagModelSettings, doc="magnetometer (Eq. 3)")
    static: StaticModelSettings = setting(default_factory=StaticModelSettings,
                                          doc="zero velocity and zero rotation in static phases")
    alignment: AlignmentSettings = setting(default_factory=AlignmentSettings,
                                           doc="static detection and the initial state")
    time_offset: TimeOffsetSettings = setting(default_factory=TimeOffsetSettings,
                                              doc="time offsets between the sensors' clocks (estimated)")
