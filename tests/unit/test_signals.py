"""skinav_graph.nav.signals (moving mean, first-order recursion) against the scipy filters they replace."""
import numpy as np
import pytest
from scipy.ndimage import uniform_filter1d
from scipy.signal import lfilter

from skinav_graph.nav.signals import ar1, moving_mean

# against another library: a few ulp, never bits (the same steps round differently with another build or CPU)
ULP4 = 4 * np.finfo(float).eps


@pytest.mark.parametrize("mode", ["nearest", "reflect"])
@pytest.mark.parametrize("size", [2, 3, 10, 31, 499, 500, 1200])
def test_moving_mean_is_scipys_uniform_filter(size, mode):
    x = np.random.default_rng(size).standard_normal((500, 3)) * 3.0 + 9.8
    np.testing.assert_allclose(moving_mean(x, size, axis=0, mode=mode),
                               uniform_filter1d(x, size, axis=0, mode=mode), rtol=ULP4, atol=ULP4)


def test_moving_mean_along_a_middle_axis_and_known_values():
    x = np.random.default_rng(1).standard_normal((4, 300, 3))
    np.testing.assert_allclose(moving_mean(x, 11, axis=-2), uniform_filter1d(x, 11, axis=-2, mode="nearest"),
                               rtol=ULP4, atol=ULP4)
    np.testing.assert_allclose(moving_mean(np.array([0.0, 3.0, 6.0, 9.0]), 3), [1.0, 3.0, 6.0, 8.0])
    np.testing.assert_array_equal(moving_mean(x, 1), x)
    with pytest.raises(ValueError, match="size"):
        moving_mean(x, 0)
    with pytest.raises(ValueError, match="mode"):
        moving_mean(x, 3, mode="wrap")


@pytest.mark.parametrize("rho", [0.0, 0.3, np.exp(-0.01), np.exp(-0.01 / 30.0), 0.999999])
def test_ar1_matches_lfilter(rho):
    w = np.random.default_rng(5).standard_normal((6, 5000))
    g = np.sqrt(1.0 - rho**2)
    expected = lfilter([g], [1.0, -rho], w[:, 1:], axis=1, zi=rho * w[:, :1])[0]
    np.testing.assert_allclose(ar1(w[:, 1:], rho, g, w[:, 0], axis=1), expected, rtol=0, atol=1e-12)


def test_ar1_recursion_by_hand_and_bad_rho():
    y = ar1(np.array([1.0, 0.0, 0.0, 2.0]), 0.5, 2.0, 4.0)
    np.testing.assert_allclose(y, [4.0, 2.0, 1.0, 4.5])      # 2·1 + 0.5·4, 0.5·4, 0.5·2, 2·2 + 0.5·1
    with pytest.raises(ValueError, match="rho"):
        ar1(np.zeros(3), 1.0, 1.0)
