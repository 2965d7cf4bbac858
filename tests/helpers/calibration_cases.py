"""Simulated runs with the calibration errors real loggers have, injected explicitly (until the simulator's
fault injection lands): clock offsets between the sensors and a true magnetic field off the WMM reference.
Short static phases keep the seeded tests fast."""
from __future__ import annotations

import functools

import numpy as np

from skinav_graph.data.samples import MagSamples
from skinav_graph.nav.rotations import exp_so3
from skinav_graph.sim import SimulationSettings, simulate

SHORT = SimulationSettings(static_duration_s=60.0, end_static_s=3.0)


@functools.lru_cache(maxsize=8)
def short_run(scenario: str, seed: int):
    return simulate(scenario, seed=seed, settings=SHORT)


def with_time_offset(run, imu_gnss_s: float = 0.0, mag_imu_s: float = 0.0):
    """``run`` as a logger with clock offsets records it: the IMU's stamps late against GPS time by
    ``imu_gnss_s`` (the magnetometer rides on the IMU's clock), the magnetometer sample stamped t taken at IMU
    time t + ``mag_imu_s``; the clocks are no longer declared synchronous."""
    mag = None if run.mag is None else run.mag.shifted(imu_gnss_s - mag_imu_s)
    return run.replace(imu=run.imu.shifted(imu_gnss_s), mag=mag,
                       metadata={**run.metadata, "synchronous_clocks": False})


def field_off_wmm(h_n: np.ndarray, declination_deg: float = 0.0, inclination_deg: float = 0.0,
                  magnitude_uT: float = 0.0) -> np.ndarray:
    """The field ``h_n`` (NED) turned by these declination and inclination changes and scaled by the magnitude
    change."""
    h = exp_so3(np.array([0.0, 0.0, np.radians(declination_deg)])) @ np.asarray(h_n, float)
    axis = np.cross(h, [0.0, 0.0, 1.0])          # horizontal, perpendicular to h: turns it in its vertical plane
    h = exp_so3(axis / np.linalg.norm(axis) * np.radians(inclination_deg)) @ h
    return h * (np.linalg.norm(h_n) + magnitude_uT) / np.linalg.norm(h)


def with_true_field(run, h_true_n: np.ndarray):
    """``run`` with its magnetometer seeing ``h_true_n`` instead of the true field it was simulated with (the
    simulator's default is off WMM already: ``true_field_n_uT``): R_nbᵀ δh added to every (calibrated,
    body-frame) sample, R_nb the reference attitude at the sample."""
    mb, ref = run.mag_b, run.reference
    j = np.clip(np.searchsorted(ref.t_s, mb.t_s - 1e-9), 0, len(ref.t_s) - 1)   # samples lie on the IMU grid
    simulated = run.metadata.get("true_field_n_uT", run.metadata["reference_field_n_uT"])
    dh = np.asarray(h_true_n, float) - np.asarray(simulated, float)
    field = mb.field_b_uT + np.einsum("kji,j->ki", ref.R_nb[j], dh)
    assert np.allclose(run.R_body_imu, np.eye(3))
    return run.replace(mag=MagSamples(mb.t_s, field), mag_calibration=None)


__all__ = ["SHORT", "short_run", "with_time_offset", "field_off_wmm", "with_true_field"]
