"""The data model validates what it is given and never lets its arrays be changed."""
import numpy as np
import pytest

from skinav_graph.data.samples import GnssFixes, ImuSamples, MagSamples, OutageWindow, Trajectory, apply_outages
from skinav_graph.core.errors import DataError


def _imu(t, n=None):
    n = len(t) if n is None else n
    return ImuSamples(t, np.zeros((n, 3)), np.zeros((n, 3)))


def test_times_must_increase_strictly():
    with pytest.raises(DataError, match=r"duplicate time at index 2"):
        _imu([0.0, 0.01, 0.01, 0.03])
    with pytest.raises(DataError, match=r"decreasing time at index 1"):
        _imu([0.0, -0.01, 0.02])


def test_shapes_and_nan_are_rejected_with_the_field_name():
    with pytest.raises(DataError, match=r"ImuSamples.specific_force_b: expected shape \(N, 3\), got \(4, 2\)"):
        ImuSamples(np.arange(4.0), np.zeros((4, 2)), np.zeros((4, 3)))
    f = np.zeros((4, 3))
    f[2, 1] = np.nan
    with pytest.raises(DataError, match=r"specific_force_b: non-finite value nan at index \(2, 1\)"):
        ImuSamples(np.arange(4.0), f, np.zeros((4, 3)))
    with pytest.raises(DataError, match=r"3 rows but t_s has 4"):
        MagSamples(np.arange(4.0), np.zeros((3, 3)))


def test_arrays_are_read_only_copies():
    f = np.zeros((3, 3))
    imu = ImuSamples(np.arange(3.0), f, np.zeros((3, 3)))
    f[0, 0] = 5.0
    assert imu.specific_force_b[0, 0] == 0.0
    with pytest.raises(ValueError):
        imu.specific_force_b[0, 0] = 1.0


def test_interval_lengths_follow_the_sample_convention():
    imu = _imu([0.0, 0.01, 0.03, 0.04])
    np.testing.assert_allclose(imu.dt_s, [0.01, 0.01, 0.02, 0.01])


def test_gnss_velocity_nan_rows_must_match_their_sigmas():
    t = np.arange(3.0)
    vel = np.zeros((3, 3))
    vel[1] = np.nan
    good = GnssFixes(t, np.full(3, 46.0), np.full(3, 7.0), np.full(3, 2000.0), np.ones((3, 3)), np.full(3, 2),
                     vel, np.where(np.isnan(vel), np.nan, 0.1))
    assert good.has_velocity.tolist() == [True, False, True]
    with pytest.raises(DataError, match="missing \\(NaN\\) on the same fixes"):
        GnssFixes(t, np.full(3, 46.0), np.full(3, 7.0), np.full(3, 2000.0), np.ones((3, 3)), np.full(3, 2),
                  vel, np.full((3, 3), 0.1))
    with pytest.raises(DataError, match="sigmas must be positive"):
        GnssFixes(t, np.full(3, 46.0), np.full(3, 7.0), np.full(3, 2000.0), np.zeros((3, 3)), np.full(3, 2))


def test_quaternions_must_be_unit():
    with pytest.raises(DataError, match="norm 2.000000, expected 1"):
        Trajectory([0.0], np.zeros((1, 3)), np.zeros((1, 3)), [[2.0, 0, 0, 0]])


def test_outages_withhold_fixes_and_keep_them(small_run):
    kept, withheld = apply_outages(small_run.gnss, (OutageWindow(1.5, 3.5),))
    assert withheld.t_s.tolist() == [2.0, 3.0]
    assert kept.t_s.tolist() == [1.0, 4.0, 5.0]
    merged = kept.merged(withheld)
    assert merged.equals(small_run.gnss)
    with pytest.raises(DataError, match="withhold every GNSS fix"):
        apply_outages(small_run.gnss, (OutageWindow(0.0, 10.0),))
    with pytest.raises(DataError, match="need start < end"):
        OutageWindow(3.0, 3.0)


def test_run_applies_calibration_and_mounting(small_run):
    raw = small_run.mag.field_b_uT[0]
    cal = small_run.mag_calibration.soft_iron @ (raw - small_run.mag_calibration.hard_iron_uT)
    np.testing.assert_allclose(small_run.mag_b.field_b_uT[0], small_run.R_body_imu @ cal)
    np.testing.assert_allclose(small_run.imu_b.angular_rate_b[3], small_run.R_body_imu @ small_run.imu.angular_rate_b[3])
    with pytest.raises(DataError, match="not a proper rotation"):
        small_run.replace(R_body_imu=np.diag([1.0, 1.0, -1.0]))
