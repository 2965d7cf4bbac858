"""Acceptance test of the foundation: the simulator and the strapdown agree on what an IMU sample means.

The simulator's error-free IMU, integrated by :func:`skinav_graph.models.strapdown.integrate` from the true
initial state over the *whole* run (static phase, push-off, turns or jump, stop: ~4 minutes), must follow the
truth. Measured (maximum errors over the run; the position error is the strapdown's own trapezoid, dt²/12·Δa):
giant slalom 100 Hz 0.13 mm / 2.6e-8 m/s / 3.5e-9°, downhill 100 Hz 0.17 mm / 1.3e-7 m/s / 1.0e-8°,
slalom 100 Hz 0.19 mm / 4.1e-8 m/s / 2.9e-9°, downhill 200 Hz with a mounting rotation 0.04 mm / 6.9e-8 m/s /
5.2e-9°; a giant slalom recorded in motion (no static phase, no final stop) with a 20 ms IMU clock offset and a
98 Hz true rate, integrated from the true state at the true sample times, 0.13 mm / 2.7e-8 m/s / 3.8e-9°.
The asserted tolerances keep a margin of ~10×. A one-sample timing shift must break it.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from skinav_graph.models import strapdown
from skinav_graph.data.samples import ImuSamples
from skinav_graph.nav.rotations import attitude_error_n
from skinav_graph.sim import SimulationSettings, build_truth, simulate

EXACT = SimulationSettings(sensor_errors=False)
POS_TOL_M = 3e-3
VEL_TOL_MPS = 2e-6
ATT_TOL_DEG = 2e-7


def _errors(run, imu=None):
    ref = run.reference
    imu = run.imu_b if imu is None else imu
    p, v, R = strapdown.integrate(run.frame, imu, 0, ref.pos_n[0], ref.vel_n[0], ref.R_nb[0])
    return (np.linalg.norm(p - ref.pos_n, axis=1), np.linalg.norm(v - ref.vel_n, axis=1),
            np.degrees(np.linalg.norm(attitude_error_n(R, ref.R_nb), axis=1)))


@pytest.fixture(scope="module")
def gs_exact():
    return simulate("giant_slalom", seed=1, settings=EXACT)


@pytest.mark.parametrize("scenario", ["giant_slalom", "downhill", "slalom"])
def test_error_free_imu_follows_the_truth_over_the_whole_run(scenario, gs_exact):
    run = gs_exact if scenario == "giant_slalom" else simulate(scenario, seed=1, settings=EXACT)
    assert run.imu.t_s[-1] > 200.0                              # static + motion + stop: ~4 min
    ep, ev, ea = _errors(run)
    assert ep.max() < POS_TOL_M
    assert ev.max() < VEL_TOL_MPS
    assert ea.max() < ATT_TOL_DEG
    assert ep[-1] < 1e-4                                       # back at rest the trapezoid error vanishes


def test_one_sample_timing_shift_breaks_consistency(gs_exact):
    imu = gs_exact.imu_b
    late = ImuSamples(imu.t_s, np.vstack([imu.specific_force_b[1:], imu.specific_force_b[-1:]]),
                      np.vstack([imu.angular_rate_b[1:], imu.angular_rate_b[-1:]]))
    ep, ev, ea = _errors(gs_exact, late)
    assert ep.max() > 0.1 and ev.max() > 0.05 and ea.max() > 0.5     # 0.18 m, 0.15 m/s, 1.8° measured


def test_consistency_holds_at_200_hz_with_a_mounting_rotation():
    """Two spline pieces per IMU interval instead of four, and sensor axes rotated from the body."""
    s = dataclasses.replace(EXACT, static_duration_s=60.0, imu_rate_hz=200.0, imu_mounting_rpy_deg=(10.0, 5.0, -90.0))
    run = simulate("downhill", seed=1, settings=s)
    assert not np.allclose(run.R_body_imu, np.eye(3))
    ep, ev, ea = _errors(run)
    assert ep.max() < POS_TOL_M and ev.max() < VEL_TOL_MPS and ea.max() < ATT_TOL_DEG


def test_consistency_holds_in_motion_with_a_clock_offset_and_another_rate():
    """The IMU measures over its true intervals (stamps − offset): integrated there it follows the truth; read on
    the stamps (GPS time) it does not — the offset is a real fault."""
    s = dataclasses.replace(EXACT, start_in_motion=True, final_stop=False, imu_time_offset_s=0.02,
                            imu_true_rate_hz=98.0)
    run = simulate("giant_slalom", seed=1, settings=s)
    truth, _ = build_truth("giant_slalom", s)
    t_true = run.imu.t_s - 0.02
    assert np.linalg.norm(truth.vel_n(t_true[0])) > 10.0
    p, v, R = strapdown.integrate(run.frame, run.imu_b, 0, truth.pos_n(t_true[0]), truth.vel_n(t_true[0]),
                                  truth.R_nb(t_true[0]))
    assert np.linalg.norm(p - truth.pos_n(t_true), axis=1).max() < POS_TOL_M
    assert np.linalg.norm(v - truth.vel_n(t_true), axis=1).max() < VEL_TOL_MPS
    assert np.degrees(np.linalg.norm(attitude_error_n(R, truth.R_nb(t_true)), axis=1)).max() < ATT_TOL_DEG
    ref = run.reference                                   # the truth on GPS time: 20 ms apart at 16 m/s
    assert np.linalg.norm(v - ref.vel_n, axis=1).max() > 0.1
