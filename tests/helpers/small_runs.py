"""Small hand-made runs (no simulator needed) for data-model and I/O tests, and made statistics."""
from __future__ import annotations

import datetime as dt

import numpy as np

from skinav_graph.sensors import profiles as sensors
from skinav_graph.data.samples import Gates, GnssFixes, ImuSamples, MagCalibration, MagSamples, Run, Trajectory
from skinav_graph.nav.earth import LocalFrame
from skinav_graph.nav.rotations import R_from_euler, quat_wxyz_from_R


def make_small_run(seed: int = 0, n_imu: int = 500, with_mag: bool = True) -> Run:
    """A short, physically loose but fully populated Run for I/O and validation tests."""
    rng = np.random.default_rng(seed)
    frame = LocalFrame(46.3, 7.48, 2200.0)
    t = np.arange(1, n_imu + 1) * 0.01
    imu = ImuSamples(t, rng.normal(size=(n_imu, 3)) + [0, 0, -9.81], rng.normal(size=(n_imu, 3)) * 0.1)
    tg = np.arange(1, int(t[-1]) + 1, 1.0)
    pos = np.column_stack([tg * 2.0, tg * 0.5, -tg * 0.3])
    lat, lon, h = frame.to_geodetic(pos)
    vel = np.tile([2.0, 0.5, 0.3], (len(tg), 1))
    vel[1] = np.nan      # one fix without velocity
    svel = np.where(np.isnan(vel), np.nan, 0.1)
    gnss = GnssFixes(tg, lat, lon, h, np.tile([0.3, 0.3, 0.6], (len(tg), 1)), np.full(len(tg), 2), vel, svel,
                     np.full(len(tg), 9))
    mag = MagSamples(t[::5], rng.normal(size=(len(t[::5]), 3)) * 0.2 + [22.0, 1.3, 42.6]) if with_mag else None
    R = R_from_euler(np.column_stack([np.sin(t), 0.1 * t, t]))
    ref = Trajectory(t, rng.normal(size=(n_imu, 3)), rng.normal(size=(n_imu, 3)), quat_wxyz_from_R(R),
                     accel_bias_b=np.full((n_imu, 3), 0.01), gyro_bias_b=np.full((n_imu, 3), 1e-3))
    gates = Gates(("G1", "G2"), np.array([[10.0, 2.0, -3.0], [35.0, -2.0, -10.0]]))
    return Run(
        name="small", frame=frame, imu=imu, gnss=gnss,
        imu_model=sensors.imu_model(sensors.IMU_PROFILES["mti_class"]),
        gnss_model=sensors.gnss_model(sensors.GNSS_PROFILES["l1_float"]),
        mag=mag, mag_model=sensors.mag_model(sensors.MAG_PROFILES["mti_mag"]) if with_mag else None,
        mag_calibration=MagCalibration(np.array([1.0, -2.0, 0.5]), np.eye(3) * 1.01) if with_mag else None,
        lever_arm_b_m=np.array([-0.15, 0.0, -0.35]), R_body_imu=R_from_euler(np.radians([0.0, 0.0, 90.0])),
        reference=ref, gates=gates, motion_start_s=1.0, motion_end_s=4.5, date=dt.date(2026, 2, 15),
        epoch_gpst_unix_s=1771149600.0, metadata={"scenario": "hand-made", "seed": seed})


def made_stats(**details):
    """Statistics for hand-made solver outputs (report, recording and output tests)."""
    from skinav_graph.data.solution import SolverStats
    return SolverStats(alignment_method="static_mag", heading_source="magnetometer", magnetometer="used",
                       iterations=4, converged=True, details=details)
