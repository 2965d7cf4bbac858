"""A car drive: the design of the ``car`` scenario, sampled on the truth grid like a ski course (:mod:`~skinav_graph.sim.course`).

Not a ski run: the hard case of a long record for the solvers' cost and the level alignment — minutes of driving
with few, slow heading changes, small roll and pitch, and accelerations of ~1–3 m/s², where the horizontal
accelerometer bias and the tilt are told apart only by the turns. Recorded as the issue's car set is with
``start_in_motion: true, final_stop: false`` (no static phase) and 5 Hz GNSS.

Motion (τ = t − static_duration_s, the time since moving off; the static phase before it is standing still)
    * speed: C∞ steps (:func:`.course.ramp`) between cruising speeds of 6–25 m/s, slower into every turn;
    * heading: the start heading plus C∞ turns (Δψ over a duration: corners of 90°, bends, a roundabout) and a
      small lane-keeping wander;
    * road: a grade profile along the distance driven (tanh steps of the :class:`.course.Terrain` slope, ±6 %)
      with gentle undulations, the IMU at a constant height above it.

Attitude (body = the car, forward-right-down)
    heading = direction of travel; roll = a small mounting roll − the body roll outwards in a turn
    (``ROLL_PER_G``·a_lat/g); pitch = −grade along the travel + a mounting pitch + the squat/dive of the body under
    the longitudinal acceleration (``PITCH_PER_G``·a_long/g).

Scenario (defaults)
    car   467 s of motion; recorded with start_in_motion_after_s 20 and final_stop false: 437 s (7.3 min), 7.1 km,
          speeds 7–28 m/s, 11 turns (|a_lat| up to 3.1 m/s², |a_long| up to 4 m/s²), pitch −4.8…+2.3°,
          roll −0.1…+1.7°.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..data.samples import Gates
from .course import DEG, G_MPS2, CourseDesign, Terrain, _antiderivative, _derivative, ramp

ROLL_PER_G = 0.05            # body roll (rad) per g of lateral acceleration, outwards
PITCH_PER_G = 0.02           # squat (nose up) per g of forward acceleration, dive when braking


@dataclass(frozen=True)
class DrivePlan:
    """Shape of a drive (times τ in s since moving off, angles in degrees, grades in %)."""

    motion_s: float
    speed_steps: tuple[tuple[float, float, float], ...]     # (τ_start, Δv m/s, ramp s)
    turns: tuple[tuple[float, float, float], ...]           # (τ_start, Δψ deg, duration s)
    grades: tuple[tuple[float, float, float], ...]          # (τ_anchor, grade % after it, tanh width m)
    undulations: tuple[tuple[float, float, float], ...]     # (τ_anchor, height m, length m)
    stop_s: float
    wander_deg: float = 1.0
    wander_period_s: float = 17.0
    mount_roll_deg: float = 0.8
    mount_pitch_deg: float = -1.5


def design_drive(plan: DrivePlan, t: np.ndarray, static_s: float, start_heading_deg: float,
                 slope_scale: float = 1.0, speed_scale: float = 1.0, bump_scale: float = 1.0) -> CourseDesign:
    """Sample the drive on the grid ``t`` (run clock, s); standing still until ``static_s``. ``slope_scale`` scales
    the grades, ``speed_scale`` the speeds, ``bump_scale`` the road's undulations."""
    tau = t - static_s
    T_end = plan.motion_s
    stop_start = T_end - plan.stop_s
    v = np.zeros_like(tau)
    for t0, dv, d in plan.speed_steps:
        v += dv * ramp(tau, t0, d)
    v *= speed_scale * (1.0 - ramp(tau, stop_start, plan.stop_s))
    psi = np.full_like(tau, start_heading_deg * DEG)
    for t0, dpsi, d in plan.turns:
        psi += dpsi * DEG * ramp(tau, t0, d)
    moving = ramp(tau, 0.0, 5.0)
    psi += plan.wander_deg * DEG * moving * np.sin(2.0 * np.pi * tau / plan.wander_period_s)

    N = _antiderivative(t, v * np.cos(psi))
    E = _antiderivative(t, v * np.sin(psi))
    s = _antiderivative(t, v)                          # distance driven: the road's coordinate

    def s_at(tau_anchor: float) -> float:
        return float(np.interp(tau_anchor, tau, s))

    steps, prev = [], 0.0
    for ta, grade, L in plan.grades:
        tan_a = -slope_scale * grade / 100.0          # uphill (positive grade): the depth decreases
        steps.append((s_at(ta), tan_a - prev, L))
        prev = tan_a
    bumps = tuple((s_at(ta), 0.0, -bump_scale * h, L, 1e6) for ta, h, L in plan.undulations)
    road = Terrain(0.0, tuple(steps), bumps)
    D = road.depth(s, 0.0) - float(road.depth(0.0, 0.0))
    grade_dir, _ = road.gradient(s, 0.0)                # dD/ds along the travel

    a_lat = v * _derivative(t, psi)
    a_long = _derivative(t, v)
    roll = plan.mount_roll_deg * DEG - np.arctan(ROLL_PER_G * a_lat / G_MPS2)
    pitch = plan.mount_pitch_deg * DEG - np.arctan(grade_dir) + np.arctan(PITCH_PER_G * a_long / G_MPS2)
    pos_n = np.stack([N, E, D], axis=-1)
    euler = np.stack([roll, pitch, psi], axis=-1)
    info = dict(motion_start_s=float(static_s), motion_end_s=float(static_s + T_end),
                stop_start_s=float(static_s + stop_start), jump=None)
    return CourseDesign(t, pos_n, euler, Gates((), np.zeros((0, 3))), np.zeros(0), road, info)


# A 7-minute town-and-country drive: speed changes and turns paired (slower into a corner), grades of ±6 %.
CAR = DrivePlan(
    motion_s=467.0,
    speed_steps=((0.0, 12.0, 8.0), (30.0, 4.0, 6.0), (46.0, -9.0, 6.0), (62.0, 9.0, 8.0), (95.0, 7.0, 10.0),
                 (134.0, -16.0, 8.0), (158.0, 16.0, 10.0), (190.0, 5.0, 10.0), (233.0, -21.0, 12.0),
                 (262.0, 10.0, 8.0), (300.0, -5.0, 6.0), (318.0, 5.0, 6.0), (340.0, -10.0, 6.0),
                 (362.0, 14.0, 10.0), (398.0, -14.0, 8.0), (420.0, 10.0, 6.0)),
    turns=((22.0, 15.0, 8.0), (54.0, 90.0, 7.0), (110.0, -35.0, 12.0), (146.0, -90.0, 8.0), (200.0, 25.0, 14.0),
           (248.0, 120.0, 10.0), (275.0, -40.0, 10.0), (306.0, 60.0, 9.0), (351.0, -90.0, 7.0),
           (380.0, 30.0, 12.0), (411.0, 90.0, 8.0)),
    grades=((0.0, 0.0, 10.0), (40.0, 4.0, 40.0), (85.0, -2.0, 60.0), (130.0, 6.0, 50.0), (175.0, 0.0, 60.0),
            (215.0, -5.0, 60.0), (270.0, 2.0, 40.0), (330.0, -3.0, 50.0), (390.0, 1.0, 40.0)),
    undulations=((70.0, 0.4, 25.0), (120.0, -0.3, 20.0), (185.0, 0.5, 30.0), (228.0, 0.3, 25.0),
                 (290.0, -0.4, 25.0), (370.0, 0.3, 20.0), (440.0, 0.2, 20.0)),
    stop_s=10.0,
)

PLANS: dict[str, DrivePlan] = {"car": CAR}

__all__ = ["DrivePlan", "design_drive", "CAR", "PLANS"]
