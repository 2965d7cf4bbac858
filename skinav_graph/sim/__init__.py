"""Ski-run simulator with exact truth (pure core: no file I/O).

    from skinav_graph.sim import simulate, SimulationSettings, SCENARIOS
    run = simulate("giant_slalom", seed=1, settings=SimulationSettings())

Modules: :mod:`.course` (scenario geometry and motion design), :mod:`.truth` (quintic-spline truth, exact
IMU increments), :mod:`.imu`, :mod:`.magnetometer`, :mod:`.gnss` (sensor error synthesis) and
:mod:`.simulate` (settings, random streams, assembly of the :class:`~skinav_graph.data.samples.Run`).
"""
from .raw_gnss import RawGnssSettings
from .sky import SkySettings
from .simulate import SCENARIOS, OriginSettings, SimulationSettings, build_truth, simulate, simulate_with_raw_truth

__all__ = ["simulate", "simulate_with_raw_truth", "build_truth", "SimulationSettings", "OriginSettings",
           "SkySettings", "RawGnssSettings", "SCENARIOS"]
