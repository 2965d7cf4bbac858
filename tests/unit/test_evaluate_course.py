"""Gate split times and course kinematics on paths with known answers."""
import numpy as np
import pytest

from skinav_graph.data.samples import Gates, Trajectory
from skinav_graph.core.errors import DataError
from skinav_graph.evaluate import course_directions_ne, course_kinematics, gate_splits, path_distance_m
from skinav_graph.evaluate.course import STANDARD_GRAVITY_MPS2

Q_LEVEL = [1.0, 0.0, 0.0, 0.0]


def _path(t, pos, vel):
    return Trajectory(t, pos, vel, np.tile(Q_LEVEL, (len(t), 1)))


def _straight(speed=12.0, east_m=2.0, heading_deg=0.0, t_end=10.0):
    t = np.arange(0.0, t_end, 0.01)
    u = np.array([np.cos(np.radians(heading_deg)), np.sin(np.radians(heading_deg)), 0.0])
    right = np.array([-u[1], u[0], 0.0])
    pos = t[:, None] * speed * u + east_m * right + np.array([0.0, 0.0, 0.0])
    return _path(t, pos, np.tile(speed * u, (len(t), 1))), u, right


@pytest.mark.parametrize("heading_deg", [0.0, 37.0, -120.0])
def test_split_times_on_a_straight_constant_speed_path(heading_deg):
    traj, u, right = _straight(heading_deg=heading_deg)
    along = np.array([20.0, 45.5, 80.0, 200.0])          # the last gate is never reached
    gates = Gates(("G1", "G2", "G3", "G4"), along[:, None] * u)
    s = gate_splits(traj, gates)
    np.testing.assert_allclose(s.t_s[:3], along[:3] / 12.0, atol=1e-12)
    assert np.isnan(s.t_s[3]) and np.isnan(s.speed_mps[3])
    np.testing.assert_allclose(s.split_s[:3], (along[:3] - 20.0) / 12.0, atol=1e-12)
    np.testing.assert_allclose(s.section_s[1:3], np.diff(along[:3]) / 12.0, atol=1e-12)
    np.testing.assert_allclose(s.speed_mps[:3], 12.0)
    np.testing.assert_allclose(s.lateral_m[:3], 2.0, atol=1e-9)   # the path runs 2 m right of the gates
    d = s.to_dict()["gates"]
    assert d[0]["name"] == "G1" and np.isnan(d[3]["t_s"]) and d[2]["split_s"] == pytest.approx(5.0)


def test_zigzag_gates_use_the_averaged_course_direction():
    # slalom gates alternating ±3 m about a northward line: every gate line is perpendicular to north
    n = np.arange(1, 7) * 15.0
    gates = np.column_stack([n, 3.0 * (-1.0) ** np.arange(6), np.zeros(6)])
    np.testing.assert_allclose(course_directions_ne(gates), np.tile([1.0, 0.0], (6, 1)), atol=1e-12)
    traj, _, _ = _straight(east_m=0.0)
    s = gate_splits(traj, Gates(tuple("abcdef"), gates))
    np.testing.assert_allclose(s.t_s, n / 12.0, atol=1e-12)
    np.testing.assert_allclose(s.lateral_m, -gates[:, 1], atol=1e-9)


def test_gate_order_and_lateral_limit():
    # an S-shaped path crosses the east-facing line of a gate twice; order and distance pick the right one
    t = np.arange(0.0, 20.0, 0.01)
    pos = np.column_stack([10.0 * t, 8.0 * np.sin(0.5 * t), 0 * t])
    vel = np.column_stack([np.full_like(t, 10.0), 4.0 * np.cos(0.5 * t), 0 * t])
    traj = _path(t, pos, vel)
    dirs = np.tile([1.0, 0.0], (2, 1))
    s = gate_splits(traj, Gates(("a", "b"), [[50.0, 0.0, 0.0], [120.0, 0.0, 0.0]]), directions_ne=dirs)
    np.testing.assert_allclose(s.t_s, [5.0, 12.0], atol=1e-12)
    far = gate_splits(traj, Gates(("a", "b"), [[50.0, 0.0, 0.0], [120.0, 0.0, 0.0]]), directions_ne=dirs,
                      max_lateral_m=1.0)
    assert np.isnan(far.t_s).all()                       # crossed 7.7 m and 2.2 m from the gates


def test_single_gate_uses_the_direction_of_travel():
    traj, u, _ = _straight(heading_deg=60.0, east_m=0.0)
    s = gate_splits(traj, Gates(("finish",), [60.0 * u]))
    assert s.t_s[0] == pytest.approx(5.0, abs=1e-12) and s.split_s[0] == 0.0
    with pytest.raises(DataError, match="directions_ne"):
        gate_splits(traj, Gates(("a", "b"), [[1.0, 0, 0], [2.0, 0, 0]]), directions_ne=np.ones((3, 2)))


@pytest.mark.parametrize("turn", [+1.0, -1.0])
def test_circle_gives_radius_g_load_and_lean(turn):
    R_m, v = 20.0, 15.0
    w = v / R_m
    t = np.arange(0.0, 8.0, 0.01)
    # start northward; turn=+1 curves to the east (a right turn seen from above in NED)
    pos = np.column_stack([R_m * np.sin(w * t), turn * R_m * (1 - np.cos(w * t)), np.zeros_like(t)])
    vel = np.column_stack([v * np.cos(w * t), turn * v * np.sin(w * t), np.zeros_like(t)])
    k = course_kinematics(_path(t, pos, vel))
    lateral_g = v ** 2 / R_m / STANDARD_GRAVITY_MPS2
    np.testing.assert_allclose(k.turn_radius_m, R_m, rtol=1e-4)
    np.testing.assert_allclose(k.g_load, np.hypot(1.0, lateral_g), rtol=1e-4)
    np.testing.assert_allclose(k.lean_deg, turn * np.degrees(np.arctan(lateral_g)), rtol=1e-4)
    np.testing.assert_allclose(k.distance_m[-1], v * t[-1], rtol=1e-4)   # chords of a circle
    np.testing.assert_allclose(k.speed_at_distance([30.0, 60.0]), v)


def test_straight_descent_and_rest():
    t = np.arange(0.0, 5.0, 0.01)
    a = 2.0                                              # accelerating straight down a 30° slope
    u = np.array([np.cos(np.radians(30)), 0.0, np.sin(np.radians(30))])
    traj = _path(t, 0.5 * a * t[:, None] ** 2 * u, a * t[:, None] * u)
    k = course_kinematics(traj, smooth_s=0.1)
    fast = k.speed_mps >= 1.0                           # min_speed_mps default
    np.testing.assert_allclose(k.accel_n, np.tile(a * u, (len(t), 1)), atol=1e-9)
    np.testing.assert_allclose(k.distance_m, 0.5 * a * t ** 2, atol=1e-9)
    assert np.isinf(k.turn_radius_m[fast]).all() and np.isnan(k.turn_radius_m[~fast]).all()
    fast_h = k.speed_mps * np.cos(np.radians(30)) >= 1.0  # lean needs horizontal travel
    np.testing.assert_allclose(k.lean_deg[fast_h], 0.0, atol=1e-9)
    assert np.isnan(k.lean_deg[~fast_h]).all()
    expected_g = np.linalg.norm(a * u - [0, 0, STANDARD_GRAVITY_MPS2]) / STANDARD_GRAVITY_MPS2
    np.testing.assert_allclose(k.g_load, expected_g, rtol=1e-12)
    np.testing.assert_allclose(path_distance_m(traj.pos_n, horizontal=True), k.distance_m * np.cos(np.radians(30)))
    rest = course_kinematics(_path(t, np.zeros((len(t), 3)), np.zeros((len(t), 3))))
    np.testing.assert_allclose(rest.g_load, 1.0)
    assert np.isnan(rest.lean_deg).all() and np.isnan(rest.turn_radius_m).all()
