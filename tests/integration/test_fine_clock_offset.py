"""The fine IMU–GNSS offset on synchronous records of an independent generator (tests/helpers/independent_sim.py):
its truth followed exactly by the strapdown, the offset found at zero within its σ, and the GNSS velocity's time
tag (model.gnss.velocity_time_tag) — a receiver's interval-averaged velocities taken as instantaneous put the
offset half an epoch off and the solution far off, which the verdict says."""
from __future__ import annotations

import numpy as np
import pytest

from skinav_graph.core.settings import from_mapping
from skinav_graph.evaluate import evaluate
from skinav_graph.models import strapdown
from skinav_graph.nav.rotations import R_from_quat_wxyz, attitude_error_n
from skinav_graph.problem.problem import prepare_problem
from skinav_graph.problem.settings import ModelSettings
from skinav_graph.solvers.registry import run_solver

from helpers.independent_sim import independent_run


def test_the_independent_truth_is_followed_by_the_strapdown():
    run = independent_run(1, "mems", errors=False)
    ref = run.reference
    R = R_from_quat_wxyz(ref.quat_nb_wxyz)
    p, v, Rs = strapdown.integrate(run.frame, run.imu, 0, ref.pos_n[0], ref.vel_n[0], R[0])
    assert np.linalg.norm(p - ref.pos_n, axis=1).max() < 0.1                   # 3.6 cm over 120 s measured
    assert np.linalg.norm(v - ref.vel_n, axis=1).max() < 2e-3                  # 0.5 mm/s
    assert np.degrees(np.linalg.norm(attitude_error_n(Rs, R), axis=1)).max() < 1e-6
    eul = np.degrees(ref.euler_rad)
    assert eul[:, 0].max() > 45 and eul[:, 1].min() < -40                      # a skier's lean and forward pitch


def _solve(run, tag, estimate=True, solver="graph_batch"):
    model = from_mapping(ModelSettings, {"time_offset": {"estimate": estimate}, "gnss": {"velocity_time_tag": tag}})
    out = run_solver(solver, prepare_problem(run, model))
    rms = evaluate(out.trajectory, run.reference, estimate_boresight=False,
                   motion_window=(run.motion_start_s, run.motion_end_s)).metrics["rms"]
    return out, rms


@pytest.mark.parametrize("tag", ["instantaneous", "interval_average"])
def test_the_offset_of_synchronous_clocks_is_found_at_zero(tag):
    run = independent_run(3, "mems", velocity_time_tag=tag)
    out, rms = _solve(run, tag)
    cal = out.stats.calibration
    assert abs(cal.time_offset_gnss_s) < 3.0 * cal.time_offset_gnss_sigma_s < 0.003, cal.describe()
    held, rms_held = _solve(run, tag, estimate=False)
    att = lambda r: np.sqrt(r["roll"] ** 2 + r["pitch"] ** 2 + r["heading"] ** 2)
    assert att(rms) < 1.2 * att(rms_held) and out.quality.verdict != "failed"


def test_averaged_velocities_taken_as_instantaneous_put_the_offset_half_an_epoch_off():
    run = independent_run(3, "mems", velocity_time_tag="interval_average")
    out, rms = _solve(run, "instantaneous")
    cal = out.stats.calibration
    # towards −Δt/2 (0.5 s at 1 Hz: graph_batch −0.39 s, ekf_rts −0.12 s after its three recentrings), tens of σ
    assert cal.time_offset_gnss_s < -0.1 and abs(cal.time_offset_gnss_s) > 20 * cal.time_offset_gnss_sigma_s
    right, rms_right = _solve(run, "interval_average")
    assert rms["roll"] > 3 * rms_right["roll"], (rms, rms_right)
