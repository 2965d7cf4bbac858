"""Position-only scoring against sparse reference points (withheld RTK-fixed epochs), with a lever arm."""
import json

import numpy as np
import pytest
from scipy.stats import chi2

from skinav_graph.data.samples import OutageWindow, Trajectory
from skinav_graph.core.errors import DataError
from skinav_graph.evaluate import evaluate_points
from skinav_graph.nav.rotations import exp_so3
from helpers.evaluate_cases import from_arrays, random_covariances, trajectory, truth

ARM_B = np.array([-0.3, 0.1, -0.6])       # antenna behind and above the IMU (backpack)


def _antenna(t):
    pos, _, R = truth(t)
    return pos + R @ ARM_B


def test_noise_free_antenna_points_are_recovered_through_the_lever_arm():
    sol = trajectory(np.arange(0, 3001) * 0.01)
    t_ref = np.arange(0.37, 30.0, 1.0)                     # off the solution grid
    ev = evaluate_points(sol, t_ref, _antenna(t_ref), lever_arm_b_m=ARM_B)
    assert ev.metrics["max"]["3d"] < 1e-4 and ev.metrics["samples"] == len(t_ref)
    # without the lever arm the error is exactly the arm, rotated
    no_arm = evaluate_points(sol, t_ref, _antenna(t_ref))
    _, _, R = truth(t_ref)
    arm_n = R @ ARM_B
    np.testing.assert_allclose(no_arm.errors_enh, -np.column_stack([arm_n[:, 1], arm_n[:, 0], -arm_n[:, 2]]),
                               atol=1e-4)


def test_known_offset_gives_known_metrics_and_drops_points_outside():
    sol = trajectory(np.arange(0, 2001) * 0.01)             # 0..20 s
    t_ref = np.arange(0.5, 25.0, 1.0)                       # 25 points, 5 beyond the solution
    shift_ned = np.array([-0.4, 0.3, -1.2])                 # reference 0.4 m south, 0.3 m east, 1.2 m up
    windows = (OutageWindow(5.0, 10.0),)
    ev = evaluate_points(sol, t_ref, _antenna(t_ref) + shift_ned, lever_arm_b_m=ARM_B, windows=windows)
    m = json.loads(json.dumps(ev.metrics))
    np.testing.assert_allclose(ev.errors_enh, np.tile([-0.3, 0.4, -1.2], (20, 1)), atol=1e-4)
    assert m["rms"]["horizontal"] == pytest.approx(0.5, abs=1e-4)
    assert m["max"]["3d"] == pytest.approx(1.3, abs=1e-4)
    assert m["outage_max"]["h"] == pytest.approx(1.2, abs=1e-4)
    assert m["samples"] == 20 and m["dropped"] == 5 and m["window_s"] == [0.5, 19.5]
    assert m["nees"]["dof"] == 3 and np.isnan(m["nees"]["mean"]) and np.isnan(m["nees"]["fraction_in_95"])


def test_point_nees_includes_the_attitude_through_the_lever_arm():
    rng = np.random.default_rng(17)
    t = np.arange(0.0, 4000.0, 1.0)                         # one sample per "epoch"
    pos, vel, R = truth(t)
    arm = np.array([0.0, 0.0, -2.0])                        # a long arm makes attitude matter
    P = random_covariances(rng, len(t), [0.05] * 3 + [0.1] * 3 + [np.radians(3.0)] * 3)
    delta = (np.linalg.cholesky(P) @ rng.normal(size=(len(t), 9, 1)))[..., 0]
    R_sol = np.swapaxes(exp_so3(delta[:, 6:]), 1, 2) @ R
    sol = from_arrays(t, pos - delta[:, :3], vel, R_sol, P)
    ant = pos + R @ arm
    ev = evaluate_points(sol, t, ant, lever_arm_b_m=arm, interpolation="linear")
    n = len(t)
    lo, hi = chi2.ppf([0.0005, 0.9995], 3 * n) / n
    assert lo < ev.metrics["nees"]["mean"] < hi
    zlo, zhi = np.sqrt(chi2.ppf([0.0005, 0.9995], n) / n)
    for k in ("e", "n", "h"):
        assert zlo < ev.metrics["norm_rms"][k] < zhi
    # ignoring the attitude's share (position covariance only) overstates the error
    P_pos = P.copy()
    P_pos[:, 6:, :] = 0.0
    P_pos[:, :, 6:] = 0.0
    P_pos[:, 6:, 6:] = np.eye(3) * 1e-18
    only_pos = evaluate_points(Trajectory(t, sol.pos_n, vel, sol.quat_nb_wxyz, P_pos), t, ant, lever_arm_b_m=arm,
                               interpolation="linear")
    assert only_pos.metrics["nees"]["mean"] > 2 * hi
    # the sign of the lever-arm Jacobian matters: negated position/attitude correlations are inconsistent
    flip = np.diag([1.0] * 6 + [-1.0] * 3)
    flipped = evaluate_points(Trajectory(t, sol.pos_n, vel, sol.quat_nb_wxyz, flip @ P @ flip), t, ant,
                              lever_arm_b_m=arm, interpolation="linear")
    assert flipped.metrics["nees"]["mean"] > 2 * hi


def test_bad_points_raise():
    sol = trajectory(np.arange(0, 101) * 0.01)
    with pytest.raises(DataError, match=r"\(M, 3\)"):
        evaluate_points(sol, [0.1, 0.2], np.zeros((3, 3)))
    with pytest.raises(DataError, match="increase strictly"):
        evaluate_points(sol, [0.2, 0.1], np.zeros((2, 3)))
    with pytest.raises(DataError, match="no reference point"):
        evaluate_points(sol, [5.0, 6.0], np.zeros((2, 3)))
    with pytest.raises(DataError, match="lever_arm_b_m"):
        evaluate_points(sol, [0.1, 0.2], np.zeros((2, 3)), lever_arm_b_m=[1.0, 2.0])
