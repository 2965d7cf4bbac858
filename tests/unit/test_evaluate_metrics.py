"""Error series and metrics of evaluate(): known errors give known RMS/maxima, heading wrap, windowed maxima,
NEES and normalized errors for errors drawn from the stated covariance, the metrics.json layout, bad input."""
import json

import numpy as np
import pytest
from scipy.stats import chi2

from skinav_graph.data.samples import OutageWindow, Trajectory
from skinav_graph.core.errors import DataError
from skinav_graph.evaluate import ERROR_KEYS, evaluate
from skinav_graph.evaluate.metrics import nees
from skinav_graph.nav.rotations import R_from_euler, exp_so3, quat_wxyz_from_R
from helpers.evaluate_cases import from_arrays, random_covariances, trajectory, truth


def _level(t, heading_deg):
    R = R_from_euler(np.column_stack([np.zeros_like(t), np.zeros_like(t), np.radians(heading_deg) + 0 * t]))
    return Trajectory(t, np.zeros((len(t), 3)), np.zeros((len(t), 3)), quat_wxyz_from_R(R))


def test_sinusoidal_position_error_gives_rms_a_over_root2_and_max_a():
    A = 0.8
    t = np.arange(0, 1000) * 0.01                     # 10 s = 5 full periods of a 0.5 Hz error
    pos, vel, R = truth(t)
    err = A * np.sin(2 * np.pi * 0.5 * t)
    sol_pos = pos.copy()
    sol_pos[:, 1] += err                              # east
    sol_pos[:, 2] += 0.3                              # 0.3 m deeper: h error −0.3
    ev = evaluate(from_arrays(t, sol_pos, vel, R), from_arrays(t, pos, vel, R), estimate_boresight=False)
    m = ev.metrics
    assert m["rms"]["e"] == pytest.approx(A / np.sqrt(2), abs=1e-12)
    assert m["max"]["e"] == pytest.approx(A, abs=1e-12)
    np.testing.assert_allclose(ev.errors["h"], -0.3, atol=1e-12)
    np.testing.assert_allclose(ev.errors["e"], err, atol=1e-12)
    assert m["rms"]["h"] == pytest.approx(0.3, abs=1e-12)
    for k in ("n", "ve", "vn", "vd", "roll", "pitch", "heading"):
        assert m["rms"][k] < 1e-12 and m["max"][k] < 1e-12
    assert m["samples"] == 1000 and m["window_s"] == [0.0, pytest.approx(9.99)]


def test_velocity_error_columns_and_motion_window():
    t = np.arange(0, 2001) * 0.01
    pos, vel, R = truth(t)
    sol_vel = vel + np.array([0.1, -0.2, 0.05])       # N, E, D
    sol_vel[t > 15.0] += 5.0                          # outside the window: must not count
    ev = evaluate(from_arrays(t, pos, sol_vel, R), from_arrays(t, pos, vel, R), motion_window=(2.0, 15.0),
                  estimate_boresight=False)
    m = ev.metrics
    assert (m["rms"]["vn"], m["rms"]["ve"], m["rms"]["vd"]) == pytest.approx((0.1, 0.2, 0.05), abs=1e-12)
    assert m["max"]["vn"] == pytest.approx(0.1, abs=1e-12)
    assert m["window_s"] == [pytest.approx(2.0), pytest.approx(15.0)] and m["samples"] == 1301
    assert ev.in_window.sum() == 1301 and len(ev.errors) == len(t)


@pytest.mark.parametrize("ref_deg, sol_deg, expected", [(359.0, 1.0, 2.0), (1.0, 359.0, -2.0),
                                                        (-179.0, 179.0, -2.0), (179.5, -179.5, 1.0)])
def test_heading_error_wraps_around(ref_deg, sol_deg, expected):
    t = np.arange(0.0, 1.0, 0.1)
    ev = evaluate(_level(t, sol_deg), _level(t, ref_deg), estimate_boresight=False)
    np.testing.assert_allclose(ev.errors["heading"], expected, atol=1e-9)
    assert ev.metrics["max"]["heading"] == pytest.approx(abs(expected), abs=1e-9)


def test_windowed_maxima():
    t = np.arange(0, 4001) * 0.01                     # 40 s
    pos, vel, R = truth(t)
    sol = pos.copy()
    sol[(t >= 10) & (t < 15), 1] += 3.0               # inside the first outage
    sol[(t >= 20) & (t < 22), 0] -= 1.5               # inside the second (north)
    sol[np.argmin(np.abs(t - 30.0)), 1] += 5.0        # outside both
    windows = (OutageWindow(10.0, 15.0), OutageWindow(20.0, 22.0))
    ev = evaluate(from_arrays(t, sol, vel, R), from_arrays(t, pos, vel, R), windows=windows,
                  estimate_boresight=False)
    m = ev.metrics
    assert m["max"]["e"] == pytest.approx(5.0) and m["outage_max"]["e"] == pytest.approx(3.0)
    assert m["outage_max"]["n"] == pytest.approx(1.5) and m["max"]["n"] == pytest.approx(1.5)
    # a window without samples in the overlap has no maximum
    far = evaluate(from_arrays(t, sol, vel, R), from_arrays(t, pos, vel, R), windows=(OutageWindow(50.0, 55.0),),
                   estimate_boresight=False)
    assert np.isnan(far.metrics["outage_max"]["e"])


def test_imu_gaps_are_scored_apart_and_kept_in_the_nees():
    t = np.arange(0, 4001) * 0.01                     # 40 s
    pos, vel, R = truth(t)
    sol = pos.copy()
    gap = (t > 20.0) & (t < 22.0)                     # no IMU samples: the motion was not measured
    sol[gap, 1] += 4.0
    sol[np.argmin(np.abs(t - 30.0)), 1] += 0.5        # outside the gap
    P = np.broadcast_to(np.diag([1.0] * 9), (len(t), 9, 9)).copy()
    ev = evaluate(from_arrays(t, sol, vel, R, P), from_arrays(t, pos, vel, R), unmeasured=((20.0, 22.0),),
                  estimate_boresight=False)
    m = ev.metrics
    assert m["max"]["e"] == pytest.approx(0.5) and m["imu_gap_max"]["e"] == pytest.approx(4.0)
    assert m["rms"]["e"] == pytest.approx(np.sqrt(0.25 / (len(t) - gap.sum())))
    assert m["nees"]["mean"] == pytest.approx((gap.sum() * 16.0 + 0.25) / len(t))   # the gap counts here
    assert "imu_gap_max" not in evaluate(from_arrays(t, sol, vel, R), from_arrays(t, pos, vel, R),
                                         estimate_boresight=False).metrics


def _random_covariances(rng, n):
    """Strongly correlated 9x9 covariances: pos ~0.3 m, vel ~0.1 m/s, attitude ~0.5 deg."""
    return random_covariances(rng, n, [0.3, 0.3, 0.5, 0.1, 0.1, 0.15] + [np.radians(0.5)] * 3)


def _perturbed(t, P, rng):
    """Reference = truth; solution = truth ⊖ δ with δ ~ N(0, P) in the cov_nav convention."""
    pos, vel, R = truth(t)
    delta = (np.linalg.cholesky(P) @ rng.normal(size=(len(t), 9, 1)))[..., 0]
    R_sol = np.swapaxes(exp_so3(delta[:, 6:]), 1, 2) @ R        # R_true = Exp(φ) R_est
    return from_arrays(t, pos - delta[:, :3], vel - delta[:, 3:6], R_sol, P), from_arrays(t, pos, vel, R)


def test_nees_and_normalized_errors_match_the_stated_covariance():
    rng = np.random.default_rng(20240601)
    t = np.arange(0, 4000) * 0.01
    P = _random_covariances(rng, len(t))
    sol, ref = _perturbed(t, P, rng)
    m = evaluate(sol, ref, estimate_boresight=False).metrics
    n = len(t)
    lo, hi = chi2.ppf([0.0005, 0.9995], 9 * n) / n      # mean of n χ²(9) samples
    assert m["nees"]["dof"] == 9 and lo < m["nees"]["mean"] < hi
    assert abs(m["nees"]["fraction_in_95"] - 0.95) < 4 * np.sqrt(0.95 * 0.05 / n)
    zlo, zhi = np.sqrt(chi2.ppf([0.0005, 0.9995], n) / n)
    for k in ERROR_KEYS:                                 # attitude sigmas through the Euler Jacobian
        assert zlo < m["norm_rms"][k] < zhi, (k, m["norm_rms"][k])
    # a covariance 4x too small is caught: NEES ≈ 36
    over = evaluate(Trajectory(sol.t_s, sol.pos_n, sol.vel_n, sol.quat_nb_wxyz, P / 4), ref,
                    estimate_boresight=False).metrics
    assert 4 * lo < over["nees"]["mean"] < 4 * hi and over["norm_rms"]["e"] > 1.9


def test_nees_detects_a_wrong_sign_of_the_cross_covariance():
    rng = np.random.default_rng(5)
    t = np.arange(0, 3000) * 0.01
    P = _random_covariances(rng, len(t))
    sol, ref = _perturbed(t, P, rng)
    flip = np.diag([1.0] * 6 + [-1.0] * 3)               # the same errors, pos/att correlations negated
    wrong = Trajectory(sol.t_s, sol.pos_n, sol.vel_n, sol.quat_nb_wxyz, flip @ P @ flip)
    good = evaluate(sol, ref, estimate_boresight=False).metrics["nees"]["mean"]
    bad = evaluate(wrong, ref, estimate_boresight=False).metrics["nees"]["mean"]
    assert abs(good - 9) < 0.5 and bad > 12


def test_reference_covariance_can_be_included():
    rng = np.random.default_rng(8)
    t = np.arange(0, 3000) * 0.01
    P = _random_covariances(rng, len(t))
    sol, ref = _perturbed(t, P / 2, rng)                 # errors drawn from P/2 ...
    sol = Trajectory(sol.t_s, sol.pos_n, sol.vel_n, sol.quat_nb_wxyz, P / 4)   # ... solution claims P/4
    ref = Trajectory(ref.t_s, ref.pos_n, ref.vel_n, ref.quat_nb_wxyz, P / 4)   # reference carries the rest
    alone = evaluate(sol, ref, estimate_boresight=False).metrics["nees"]["mean"]
    both = evaluate(sol, ref, estimate_boresight=False, include_reference_covariance=True).metrics["nees"]["mean"]
    assert abs(alone - 18) < 1.5 and abs(both - 9) < 0.75


def test_metrics_layout_is_stable_and_json_ready():
    t = np.arange(0, 500) * 0.01
    ev = evaluate(trajectory(t, np.tile(np.eye(9) * 0.01, (len(t), 1, 1))), trajectory(t),
                  windows=(OutageWindow(1.0, 2.0),))
    m = json.loads(json.dumps(ev.metrics))
    assert list(m) == ["rms", "max", "outage_max", "norm_rms", "nees", "boresight_deg", "time_offset_s",
                       "samples", "window_s"]
    for group in ("rms", "max", "outage_max", "norm_rms"):
        assert list(m[group]) == list(ERROR_KEYS)
    assert set(m["nees"]) == {"mean", "dof", "fraction_in_95", "bounds_95", "consistent"}
    assert m["nees"]["mean"] == pytest.approx(0.0, abs=1e-9) and m["time_offset_s"] == 0.0
    assert ev.errors.values.shape == (500, 9) and ev.errors.sigma.shape == (500, 9)
    np.testing.assert_allclose(ev.errors.sigma[:, :6], 0.1)
    # without covariance and windows: no outage_max, consistency entries are null
    bare = evaluate(trajectory(t), trajectory(t)).metrics
    assert "outage_max" not in bare and bare["nees"]["dof"] == 9
    assert np.isnan(bare["nees"]["mean"]) and np.isnan(bare["nees"]["fraction_in_95"])
    assert all(np.isnan(v) for v in bare["norm_rms"].values())
    assert all(type(v) is float for g in ("rms", "max", "norm_rms") for v in bare[g].values())


def test_only_the_overlap_is_scored():
    ref = trajectory(np.arange(0, 1001) * 0.01)           # 0..10 s
    sol = trajectory(np.arange(0, 1501) * 0.01 + 5.0)     # 5..20 s
    ev = evaluate(sol, ref)
    assert ev.metrics["samples"] == 501 and ev.metrics["window_s"] == [5.0, pytest.approx(10.0)]
    assert ev.metrics["max"]["e"] < 1e-9
    np.testing.assert_allclose(ev.position_error_at([6.0, 7.5]), 0.0, atol=1e-9)


def test_bad_input_raises_data_error():
    a, b = trajectory(np.arange(0, 100) * 0.01), trajectory(np.arange(0, 100) * 0.01 + 5.0)
    with pytest.raises(DataError, match="overlap"):
        evaluate(a, b)
    with pytest.raises(DataError, match="motion window"):
        evaluate(a, a, motion_window=(3.0, 4.0))
    with pytest.raises(DataError, match="start < end"):
        evaluate(a, a, motion_window=(0.5, 0.2))
    with pytest.raises(DataError, match="interpolation method"):
        evaluate(a, a, interpolation="quadratic")


def test_singular_covariance_uses_the_pseudo_inverse():
    rng = np.random.default_rng(9)
    sig = np.array([0.3, 0.2, 0.5, 0.1, 0.1, 0.2, 0.01, 0.01, 0.0])    # heading error held exactly
    d = rng.normal(size=(5, 9)) * sig
    P = np.tile(np.diag(sig ** 2), (5, 1, 1))
    expected = np.sum((d[:, :8] / sig[:8]) ** 2, axis=1)
    np.testing.assert_allclose(nees(d, P), expected, rtol=1e-10)
    R = exp_so3(rng.normal(size=3))                                    # the same in rotated coordinates
    Q = np.eye(9)
    Q[6:, 6:] = R
    np.testing.assert_allclose(nees(d @ Q.T, Q @ P @ Q.T), expected, rtol=1e-8)
    P_full = P + np.diag([0.0] * 8 + [1e-4])
    np.testing.assert_allclose(nees(d, P_full), expected, rtol=1e-10)  # regular (Cholesky) path agrees


def test_open_ended_motion_window():
    t = np.arange(0, 2000) * 0.01
    m = evaluate(trajectory(t), trajectory(t), motion_window=(5.0, None)).metrics
    assert m["window_s"] == [pytest.approx(5.0), pytest.approx(19.99)] and m["samples"] == 1500
    m = evaluate(trajectory(t), trajectory(t), motion_window=(None, 5.0)).metrics
    assert m["window_s"] == [0.0, pytest.approx(5.0)] and m["samples"] == 501
