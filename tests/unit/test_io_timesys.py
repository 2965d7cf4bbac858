"""Time systems: GPS week/TOW, GPST calendar, UTC with leap seconds, week rollover."""
from __future__ import annotations

import datetime as dt

import numpy as np
import pytest

from skinav_graph.core.errors import DataError
from skinav_graph.io import timesys as ts


def posix(*args) -> float:
    return dt.datetime(*args, tzinfo=dt.timezone.utc).timestamp()


def test_gps_epoch_and_week_tow_round_trip():
    assert ts.gpst_unix_from_calendar(1980, 1, 6) == ts.GPS_EPOCH_UNIX_S == 315964800.0
    # The walk set: 2025-08-28 17:30:39.749 GPST is in GPS week 2381 (FORMAT.md), Thursday → tow 4 days + 17.5 h.
    t = ts.gpst_unix_from_calendar(2025, 8, 28, 17, 30, 39.749)
    week, tow = ts.week_tow_from_gpst_unix(t)
    assert week == 2381
    assert tow == pytest.approx(4 * 86400 + 17 * 3600 + 30 * 60 + 39.749, abs=1e-6)
    assert ts.gpst_unix_from_week_tow(week, tow) == pytest.approx(t, abs=1e-6)
    y, mo, d, h, mi, s = ts.calendar_from_gpst_unix(t)
    assert (y, mo, d, h, mi) == (2025, 8, 28, 17, 30) and s == pytest.approx(39.749, abs=1e-6)
    # Vectorised, across a month and a year end.
    tt = ts.gpst_unix_from_calendar(np.array([2024, 2024, 2025]), np.array([2, 12, 1]), np.array([29, 31, 1]),
                                    np.array([23, 23, 0]), np.array([59, 59, 0]), np.array([59.5, 59.5, 0.25]))
    expect = [posix(2024, 2, 29, 23, 59, 59) + 0.5, posix(2024, 12, 31, 23, 59, 59) + 0.5, posix(2025, 1, 1) + 0.25]
    np.testing.assert_allclose(tt, expect, atol=1e-6)


def test_leap_second_table_offsets():
    assert ts.leap_seconds_at_unix_utc(posix(1980, 1, 6)) == 0.0
    assert ts.leap_seconds_at_unix_utc(posix(1981, 6, 30, 23, 59, 59)) == 0.0
    assert ts.leap_seconds_at_unix_utc(posix(1981, 7, 1)) == 1.0
    assert ts.leap_seconds_at_unix_utc(posix(2016, 12, 31, 23, 59, 59)) == 17.0
    assert ts.leap_seconds_at_unix_utc(posix(2017, 1, 1)) == 18.0
    assert ts.leap_seconds_at_unix_utc(posix(2025, 8, 28)) == 18.0
    assert ts.LEAP_SECONDS[-1] == ((2017, 1, 1), 18) and len(ts.LEAP_SECONDS) == 18


def test_utc_calendar_across_the_2016_leap_second():
    before = ts.gpst_unix_from_utc_calendar(2016, 12, 31, 23, 59, 59.5)
    leap = ts.gpst_unix_from_utc_calendar(2016, 12, 31, 23, 59, 60.5)
    after = ts.gpst_unix_from_utc_calendar(2017, 1, 1, 0, 0, 0.5)
    # Three UTC labels one second apart each: GPS time runs on through the inserted second.
    assert leap - before == pytest.approx(1.0, abs=1e-9)
    assert after - leap == pytest.approx(1.0, abs=1e-9)
    assert after == pytest.approx(posix(2017, 1, 1) + 0.5 + 18.0, abs=1e-9)
    assert before == pytest.approx(posix(2016, 12, 31, 23, 59, 59) + 0.5 + 17.0, abs=1e-9)
    # ISO strings keep the inserted second distinct; POSIX cannot, so it maps it onto the next day's first second.
    assert ts.iso_utc_from_gpst_unix([before, leap, after]) == [
        "2016-12-31T23:59:59.500Z", "2016-12-31T23:59:60.500Z", "2017-01-01T00:00:00.500Z"]
    assert ts.unix_utc_from_gpst_unix(leap) == pytest.approx(posix(2017, 1, 1) + 0.5)
    # The first leap second (1981-06-30) too.
    first = ts.gpst_unix_from_utc_calendar(1981, 6, 30, 23, 59, 60.25)
    assert ts.iso_utc_from_gpst_unix(first, decimals=2) == "1981-06-30T23:59:60.25Z"


def test_posix_utc_round_trip_and_iso_truncation():
    u = np.array([posix(1999, 8, 21, 23, 59, 59), posix(2012, 6, 30, 12), posix(2025, 8, 28, 17, 30, 21) + 0.749])
    g = ts.gpst_unix_from_unix_utc(u)
    np.testing.assert_allclose(g - u, [13.0, 15.0, 18.0])
    np.testing.assert_allclose(ts.unix_utc_from_gpst_unix(g), u, atol=1e-9)
    # Truncation to the printed resolution (never rounds up into the next second).
    t = ts.gpst_unix_from_utc_calendar(2025, 8, 28, 17, 30, 59.9996)
    assert ts.iso_utc_from_gpst_unix(t) == "2025-08-28T17:30:59.999Z"
    assert ts.iso_utc_from_gpst_unix(t, decimals=0) == "2025-08-28T17:30:59Z"


def test_before_gps_epoch_and_bad_leap_second_raise():
    with pytest.raises(DataError, match="before the GPS epoch"):
        ts.gpst_unix_from_unix_utc(posix(1979, 12, 31))
    with pytest.raises(DataError, match="before the GPS epoch"):
        ts.gpst_unix_from_utc_calendar(1975, 5, 1, 12, 0, 0)
    with pytest.raises(DataError, match="without an inserted leap second"):
        ts.gpst_unix_from_utc_calendar(2018, 12, 31, 23, 59, 60.2)
    with pytest.raises(DataError, match=r"seconds must be in \[0, 60\)"):
        ts.gpst_unix_from_calendar(2018, 12, 31, 23, 59, 60.2)
    with pytest.raises(DataError, match="invalid calendar date"):
        ts.gpst_unix_from_calendar(2018, 13, 1)


def test_week_rollover_and_tow_resolution():
    # End of GPS week 2380 → start of week 2381 (Saturday/Sunday midnight GPST).
    end = ts.gpst_unix_from_week_tow(2380, 604799.75)
    assert ts.week_tow_from_gpst_unix(end) == (2380, pytest.approx(604799.75))
    start = ts.gpst_unix_from_week_tow(2381, 0.0)
    assert start - end == pytest.approx(0.25)
    # A bare TOW of 0.0 s resolved near a time just before the week end belongs to the next week, and vice versa.
    assert ts.gpst_unix_from_tow_near(0.0, end) == pytest.approx(start)
    assert ts.gpst_unix_from_tow_near(604799.75, start + 0.1) == pytest.approx(end)
    np.testing.assert_allclose(ts.gpst_unix_from_tow_near(np.array([604799.5, 0.5]), np.array([end, end])),
                               [end - 0.25, start + 0.5])
    # 10-bit week numbers: the 2019-04-07 rollover (week 2048 is broadcast as 0).
    near = ts.gpst_unix_from_calendar(2019, 4, 8)
    assert ts.full_week_from_truncated(0, near) == 2048
    assert ts.full_week_from_truncated(1023, near) == 2047
    assert ts.full_week_from_truncated(333, ts.gpst_unix_from_calendar(2025, 8, 28)) == 2381
    assert ts.full_week_from_truncated(1023, ts.gpst_unix_from_calendar(1999, 8, 20)) == 1023
    with pytest.raises(DataError):
        ts.full_week_from_truncated(1024, near)


def test_numeric_time_systems():
    g = ts.gpst_unix_from_calendar(2025, 8, 28, 17, 30, 39.749)
    np.testing.assert_allclose(ts.gpst_unix_from_numeric([g], "gpst_unix"), [g])
    np.testing.assert_allclose(ts.gpst_unix_from_numeric([g - ts.GPS_EPOCH_UNIX_S], "gpst"), [g])
    np.testing.assert_allclose(ts.gpst_unix_from_numeric([g - 18.0], "unix_utc"), [g])
    np.testing.assert_allclose(ts.gpst_unix_from_numeric([g - 18.0], "utc"), [g])
    assert ts.is_gps_scale("gpst") and not ts.is_gps_scale("unix_utc")
    with pytest.raises(DataError, match="unknown time system"):
        ts.gpst_unix_from_numeric([1.0], "tai")
    with pytest.raises(DataError, match="GPS seconds must be >= 0"):
        ts.gpst_unix_from_numeric([-1.0], "gpst")
