"""The car scenario (sim/drive.py) and the ADIS profiles: the drive's shape, recorded as the issue-19 car set is."""
from __future__ import annotations

import numpy as np
import pytest

from skinav_graph.core.errors import ConfigError
from skinav_graph.core.settings import from_mapping
from skinav_graph.models import strapdown
from skinav_graph.nav.rotations import attitude_error_n
from skinav_graph.sensors.profiles import DEG, IMU_PROFILES, imu_model
from skinav_graph.sim import SCENARIOS, SimulationSettings, simulate
from skinav_graph.sim.day import DaySimulationSettings

CAR = dict(start_in_motion=True, start_in_motion_after_s=20.0, final_stop=False, with_magnetometer=False,
           gnss_rate_hz=5.0, sensor_errors=False)


@pytest.fixture(scope="module")
def car():
    return simulate("car", seed=1, settings=from_mapping(SimulationSettings, CAR))


def test_the_drive_is_seven_minutes_in_motion_with_slow_turns(car):
    ref = car.reference
    t = ref.t_s
    assert "car" in SCENARIOS
    assert t[-1] == pytest.approx(437.0) and car.motion_start_s == 0.0
    assert np.diff(car.gnss.t_s).max() == pytest.approx(0.2)             # 5 Hz
    speed = np.linalg.norm(ref.vel_n[:, :2], axis=1)
    assert speed.min() > 6.5 and 27.0 < speed.max() < 28.5               # never at rest, town to highway
    psi = np.unwrap(np.arctan2(ref.vel_n[:, 1], ref.vel_n[:, 0]))
    a_lat = speed * np.gradient(psi, t)
    assert np.abs(a_lat).max() < 3.5                                     # a car's corners, not a ski turn
    turned = np.abs(np.diff(np.degrees(psi[::1000])))                    # heading changes 10 s apart
    assert (turned > 20.0).sum() >= 8
    eul = np.degrees(ref.euler_rad)
    assert np.abs(eul[:, 0]).max() < 3.0 and np.abs(eul[:, 1]).max() < 6.0
    assert len(car.gates) == 0 and car.metadata["truth"]["gate_count"] == 0
    assert car.metadata["faults"]["recording"]["speed_at_start_mps"] > 10.0


def test_the_error_free_imu_follows_the_drive(car):
    """The same acceptance as the ski scenarios (tests/integration/test_strapdown_consistency.py) over 437 s."""
    ref = car.reference
    p, v, R = strapdown.integrate(car.frame, car.imu_b, 0, ref.pos_n[0], ref.vel_n[0], ref.R_nb[0])
    assert np.linalg.norm(p - ref.pos_n, axis=1).max() < 3e-3
    assert np.linalg.norm(v - ref.vel_n, axis=1).max() < 2e-5
    assert np.degrees(np.linalg.norm(attitude_error_n(R, ref.R_nb), axis=1)).max() < 2e-6


def test_adis_profiles_hold_their_datasheet_turn_on_biases():
    raw, good = imu_model(IMU_PROFILES["adis16405"]), imu_model(IMU_PROFILES["adis16488"])
    assert np.allclose(raw.gyro_turn_on_bias_sigma, 3.0 * DEG) and np.allclose(raw.accel_turn_on_bias_sigma, 0.49, atol=0.01)
    assert np.allclose(good.gyro_turn_on_bias_sigma, 0.2 * DEG)
    assert raw.gyro_range == pytest.approx(300.0 * DEG) and good.gyro_range == pytest.approx(450.0 * DEG)


def test_ski_only_knobs_and_the_day_refuse_the_car():
    with pytest.raises(ConfigError, match="slope_deg.*ski scenarios"):
        simulate("car", settings=from_mapping(SimulationSettings, {**CAR, "slope_deg": 10.0}))
    with pytest.raises(ConfigError, match="turn_period_s"):
        simulate("car", settings=from_mapping(SimulationSettings, {**CAR, "turn_period_s": 2.0}))
    with pytest.raises(ConfigError, match="scenarios"):
        from_mapping(DaySimulationSettings, {"scenarios": ["car"]})
