"""The numpy SO(3) conversions of skinav_graph.nav.rotations against scipy's Rotation, which they replace on the
solve path (scipy is only imported here, in the test)."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from skinav_graph.nav import rotations as r


def _rotvecs(rng, n, angle):
    v = rng.standard_normal((n, 3))
    return v / np.linalg.norm(v, axis=1)[:, None] * angle * rng.uniform(0.5, 1.0, (n, 1))


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-4, 1e-3, 2e-3, 0.3, 2.0, 3.1, np.pi - 1e-9])
def test_exp_log_and_quaternions_agree_with_scipy(angle):
    rng = np.random.default_rng(7)
    v = _rotvecs(rng, 2000, angle)
    R = r.exp_so3(v)
    np.testing.assert_array_equal(R, Rotation.from_rotvec(v).as_matrix())   # the same steps: bit-identical
    np.testing.assert_allclose(r.log_so3(R), Rotation.from_matrix(R).as_rotvec(), rtol=0, atol=1e-15)
    q = r.quat_wxyz_from_R(R)
    xyzw = Rotation.from_matrix(R).as_quat()
    ref = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)
    np.testing.assert_allclose(q, np.where(ref[:, :1] < 0, -ref, ref), rtol=0, atol=1e-15)
    assert (q[:, 0] >= 0).all()
    q_scaled = 2.5 * q                                # not unit: normalised first
    np.testing.assert_allclose(r.R_from_quat_wxyz(q_scaled),
                               Rotation.from_quat(np.concatenate([q_scaled[:, 1:], q_scaled[:, :1]], 1)).as_matrix(),
                               rtol=0, atol=1e-15)


def test_round_trips_single_and_stacked_shapes():
    rng = np.random.default_rng(3)
    v = _rotvecs(rng, 24, 1.0).reshape(2, 4, 3, 3)
    R = r.exp_so3(v)
    assert R.shape == (2, 4, 3, 3, 3)
    np.testing.assert_allclose(r.log_so3(R), v, atol=1e-14)
    np.testing.assert_allclose(r.R_from_quat_wxyz(r.quat_wxyz_from_R(R)), R, atol=1e-15)
    one = np.array([0.1, -0.2, 0.3])
    assert r.exp_so3(one).shape == (3, 3) and r.log_so3(r.exp_so3(one)).shape == (3,)
    np.testing.assert_allclose(r.exp_so3(one), r.exp_so3_single(one), atol=1e-15)
    np.testing.assert_array_equal(r.exp_so3(np.zeros(3)), np.eye(3))
    np.testing.assert_array_equal(r.log_so3(np.eye(3)), np.zeros(3))


def _assert_within_ulp(actual, desired, ulps: int = 4):
    """Equal to a few units in the last place of values of order one: the same algorithm, whatever the other
    library's version rounds differently (scipy 1.17 differs from earlier releases by one ulp in some values)."""
    err = np.abs(np.asarray(actual) - np.asarray(desired))
    bound = ulps * np.spacing(np.maximum(np.abs(desired), 1.0))
    assert np.all(err <= bound), f"{int(np.sum(err > bound))} values differ by more than {ulps} ulp (max {err.max():.3g})"


def test_half_turns_and_nearly_orthogonal_matrices():
    for axis in np.eye(3):
        R = r.exp_so3(np.pi * axis)
        np.testing.assert_allclose(np.abs(r.log_so3(R)), np.pi * axis, atol=1e-12)
        np.testing.assert_allclose(r.log_so3(R), Rotation.from_matrix(R).as_rotvec(), atol=1e-15)
    rng = np.random.default_rng(11)
    R0 = r.exp_so3(_rotvecs(rng, 500, 2.0))
    for eps in (1e-13, 1e-11, 1e-8, 1e-4):      # a filter's drifting attitude; projected where scipy projects
        R = R0 + eps * rng.standard_normal(R0.shape)
        xyzw = Rotation.from_matrix(R).as_quat()
        ref = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)
        _assert_within_ulp(r.quat_wxyz_from_R(R), np.where(ref[:, :1] < 0, -ref, ref))
        _assert_within_ulp(r.log_so3(R), Rotation.from_matrix(R).as_rotvec())
    with pytest.raises(ValueError, match="determinant"):
        r.log_so3(-np.eye(3))
