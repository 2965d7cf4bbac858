"""Segmentation of a GNSS track into descents, lift rides, walking and standing (hand-made tracks)."""
from __future__ import annotations

import numpy as np
import pytest

from skinav_graph.app.day.facts import run_facts
from skinav_graph.app.day.segments import SegmentSettings, segment_track
from skinav_graph.data.samples import Gates
from skinav_graph.core.errors import DataError

# (kind, duration s, horizontal speed m/s, height rate m/s): a small day at 1 Hz
PLAN = [("standing", 60, 0.0, 0.0), ("descent", 90, 10.0, -3.0), ("walking", 40, 1.2, 0.0),
        ("standing", 50, 0.0, 0.0), ("lift", 300, 4.0, 1.0), ("walking", 30, 1.0, 0.0),
        ("standing", 40, 0.0, 0.0), ("descent", 120, 8.0, -2.5), ("standing", 60, 0.0, 0.0)]


def track(noise_m: float, seed: int = 0):
    """Positions along a heading that turns slowly (turns of a descent), with white noise of noise_m."""
    rng = np.random.default_rng(seed)
    t_edges = np.cumsum([0] + [d for _, d, _, _ in PLAN])
    t = np.arange(0.0, t_edges[-1] + 0.5, 1.0)
    k = np.minimum(np.searchsorted(t_edges, t, side="right") - 1, len(PLAN) - 1)
    v_h = np.array([PLAN[i][2] for i in k])
    v_u = np.array([PLAN[i][3] for i in k])
    psi = 0.4 * np.sin(2 * np.pi * t / 8.0) * np.array([PLAN[i][0] == "descent" for i in k])
    pos = np.zeros((len(t), 3))
    pos[1:, 0] = np.cumsum(v_h[:-1] * np.cos(psi[:-1]))
    pos[1:, 1] = np.cumsum(v_h[:-1] * np.sin(psi[:-1]))
    pos[1:, 2] = -np.cumsum(v_u[:-1])
    speed = v_h + rng.normal(0, 0.1, len(t)).clip(-0.1, 0.1) * (v_h > 0)
    return t, pos + rng.normal(0, noise_m, pos.shape), np.abs(speed), t_edges


@pytest.mark.parametrize("with_speed", [True, False])
def test_phone_grade_track_is_split_into_the_planned_segments(with_speed):
    t, pos, speed, edges = track(noise_m=2.0)
    segs = segment_track(t, pos, speed_mps=speed if with_speed else None)
    kinds = [s.kind for s in segs]
    assert kinds == [p[0] for p in PLAN]
    for s, (k, _, _, _), a, b in zip(segs, PLAN, edges[:-1], edges[1:]):
        if k == "descent":                  # sharp edges: where the speed crosses 1.5 m/s
            tol = 2.0 if with_speed else 3.0
            assert abs(s.start_s - a) <= tol and abs(s.end_s - b) <= tol
        else:
            assert abs(s.start_s - a) <= 12.0


def test_segments_cover_the_track_in_order():
    t, pos, speed, _ = track(noise_m=3.0, seed=4)
    segs = segment_track(t, pos, speed_mps=speed)
    assert segs[0].i0 == 0 and segs[-1].i1 == len(t)
    assert all(a.i1 == b.i0 for a, b in zip(segs, segs[1:]))
    assert sum(s.kind == "descent" for s in segs) == 2


def test_a_short_stop_inside_a_run_does_not_split_it():
    t, pos, speed, edges = track(noise_m=0.5)
    # stop 40 s in the middle of the first descent: freeze the position and the speed there
    a = int(edges[1]) + 40
    frozen = pos.copy()
    frozen[a:a + 40] = pos[a]
    frozen[a + 40:] -= pos[a + 40] - pos[a]
    sp = speed.copy()
    sp[a:a + 40] = 0.0
    segs = segment_track(t, frozen, speed_mps=sp)
    assert sum(s.kind == "descent" for s in segs) == 2
    strict = SegmentSettings(descent_merge_gap_s=5.0)
    assert sum(s.kind == "descent" for s in segment_track(t, frozen, strict, speed_mps=sp)) == 3


def test_imu_activity_tells_walking_in_place_from_standing():
    t, pos, speed, edges = track(noise_m=0.3)
    activity = np.full(len(t), 0.05)
    shaking = (t >= edges[3]) & (t < edges[4])          # the second standing phase: stamping feet
    activity[shaking] = 2.0
    segs = segment_track(t, pos, speed_mps=speed, activity_mps2=activity)
    kinds = [s.kind for s in segs]
    assert "standing" not in [s.kind for s in segs if s.start_s >= edges[3] - 12 and s.end_s <= edges[4] + 12]
    assert kinds.count("descent") == 2 and kinds.count("lift") == 1


def test_bad_tracks_raise():
    t, pos, _, _ = track(0.0)
    with pytest.raises(DataError, match="increase strictly"):
        segment_track(t[::-1], pos)
    with pytest.raises(DataError, match="non-finite"):
        segment_track(t, np.where(np.arange(len(t))[:, None] == 5, np.nan, pos))
    with pytest.raises(DataError, match=r"\(N, 3\)"):
        segment_track(t, pos[:, :2])


def test_run_facts_of_a_straight_descent():
    t = np.arange(0.0, 61.0)
    pos = np.column_stack([10.0 * t, np.zeros_like(t), 3.0 * t])        # 10 m/s north, 3 m/s down
    vel = np.tile([10.0, 0.0, 3.0], (len(t), 1))
    gates = Gates(("A", "B"), np.array([[100.5, 1.0, 30.0], [400.5, -1.0, 120.0]]))
    f = run_facts(t, pos, vel, start_s=5.0, end_s=55.0, gates=gates)
    assert f.start_s == 5.0 and f.duration_s == 50.0
    assert f.vertical_drop_m == pytest.approx(150.0)
    assert f.top_speed_mps == pytest.approx(np.hypot(10.0, 3.0))
    assert f.distance_m == pytest.approx(50.0 * np.hypot(10.0, 3.0))
    assert f.gates_crossed == 2 and f.gate_time_s == pytest.approx(30.0, abs=0.01)
