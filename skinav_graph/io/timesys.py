"""Time systems, handled explicitly and in one place.

Every reader returns absolute times as **GPST Unix seconds**: seconds since 1970-01-01T00:00:00 counted on the
GPS time scale (no leap seconds), so the GPS epoch 1980-01-06T00:00:00 is ``GPS_EPOCH_UNIX_S = 315964800.0`` and
``t = GPS_EPOCH_UNIX_S + 604800·week + tow``. This is the convention of the IMU files in the shared data sets.

Conversions provided here:

* GPS week + seconds of week ↔ GPST Unix (:func:`gpst_unix_from_week_tow`, :func:`week_tow_from_gpst_unix`),
  including the choice of the week nearest a reference time (:func:`gpst_unix_from_tow_near`, for receivers that
  send only a time of week) and 10-bit week rollover (:func:`full_week_from_truncated`).
* Calendar date-time on the GPS scale ↔ GPST Unix (:func:`gpst_unix_from_calendar`,
  :func:`calendar_from_gpst_unix`).
* UTC ↔ GPST with the leap-second table (``LEAP_SECONDS``, GPS − UTC = 18 s since 2017-01-01):
  POSIX-UTC seconds (:func:`gpst_unix_from_unix_utc`, :func:`unix_utc_from_gpst_unix`), and UTC calendar fields
  including the inserted second 23:59:60 (:func:`gpst_unix_from_utc_calendar`, :func:`iso_utc_from_gpst_unix`).
  Times before the GPS epoch raise :class:`~skinav_graph.core.errors.DataError`.
* Numeric time columns in a declared system (``TIME_SYSTEMS``, :func:`gpst_unix_from_numeric`).

POSIX (Unix) UTC time cannot represent an inserted leap second: the POSIX value of 23:59:60.x equals that of the
following 00:00:00.x. :func:`unix_utc_from_gpst_unix` therefore maps the leap second onto the first second of the
next day, while the calendar functions (:func:`gpst_unix_from_utc_calendar`, :func:`iso_utc_from_gpst_unix`) keep
it distinct. **The table must be extended when the IERS announces a new leap second** (none is scheduled as of
2025); :func:`skinav_graph.io.ubx.read_ubx` detects a stale table by comparing the receiver's UTC with its GPS
time of week.
"""
from __future__ import annotations

import datetime as _dt

import numpy as np

from ..core.errors import ConfigError, DataError

GPS_EPOCH_UNIX_S = 315964800.0          # 1980-01-06T00:00:00 (GPS = UTC then) in Unix seconds
SECONDS_PER_WEEK = 604800.0
SECONDS_PER_DAY = 86400.0

# (UTC date from which the offset applies, GPS − UTC in seconds). Source: IERS Bulletin C / USNO tai-utc;
# GPS − UTC = (TAI − UTC) − 19 s.
LEAP_SECONDS: tuple[tuple[tuple[int, int, int], int], ...] = (
    ((1981, 7, 1), 1), ((1982, 7, 1), 2), ((1983, 7, 1), 3), ((1985, 7, 1), 4), ((1988, 1, 1), 5),
    ((1990, 1, 1), 6), ((1991, 1, 1), 7), ((1992, 7, 1), 8), ((1993, 7, 1), 9), ((1994, 7, 1), 10),
    ((1996, 1, 1), 11), ((1997, 7, 1), 12), ((1999, 1, 1), 13), ((2006, 1, 1), 14), ((2009, 1, 1), 15),
    ((2012, 7, 1), 16), ((2015, 7, 1), 17), ((2017, 1, 1), 18),
)

# How a *numeric* time column is to be read (see gpst_unix_from_numeric). For calendar stamps (RTKLIB date/time,
# NMEA) only the scale matters: gpst/gpst_unix mean the GPS scale, utc/unix_utc the UTC scale.
TIME_SYSTEMS = ("gpst_unix", "gpst", "unix_utc", "utc")
TIME_SYSTEM_DOC = ("time system of the stamps: gpst_unix = GPS scale counted from 1970-01-01 (GPS time written as "
                   "Unix seconds); gpst = GPS scale counted from the GPS epoch 1980-01-06 (or GPST calendar); "
                   "unix_utc = POSIX UTC seconds; utc = UTC (calendar, or POSIX seconds for numbers)")


def _days_from_civil(y, m, d):
    """Days since 1970-01-01 of a proleptic Gregorian date (vectorised integer arithmetic)."""
    y = np.asarray(y, np.int64) - (np.asarray(m, np.int64) <= 2)
    m = np.asarray(m, np.int64)
    d = np.asarray(d, np.int64)
    era = np.floor_divide(y, 400)
    yoe = y - era * 400
    mp = (m + 9) % 12
    doy = (153 * mp + 2) // 5 + d - 1
    doe = yoe * 365 + yoe // 4 - yoe // 100 + doy
    return era * 146097 + doe - 719468


def _civil_from_days(z):
    """Inverse of :func:`_days_from_civil`: (year, month, day) arrays."""
    z = np.asarray(z, np.int64) + 719468
    era = np.floor_divide(z, 146097)
    doe = z - era * 146097
    yoe = (doe - doe // 1460 + doe // 36524 - doe // 146096) // 365
    y = yoe + era * 400
    doy = doe - (365 * yoe + yoe // 4 - yoe // 100)
    mp = (5 * doy + 2) // 153
    d = doy - (153 * mp + 2) // 5 + 1
    m = np.where(mp < 10, mp + 3, mp - 9)
    return y + (m <= 2), m, d


_LEAP_UTC_UNIX = np.array([float(_days_from_civil(*ymd)) * SECONDS_PER_DAY for ymd, _ in LEAP_SECONDS])
_LEAP_OFFSET = np.array([float(off) for _, off in LEAP_SECONDS])
# GPST Unix instants at which each new offset starts (the end of the inserted second).
_LEAP_GPST_UNIX = _LEAP_UTC_UNIX + _LEAP_OFFSET


def _check_not_before_gps_epoch(t, what: str) -> None:
    t = np.asarray(t, float)
    if t.size and np.nanmin(t) < GPS_EPOCH_UNIX_S:
        bad = float(np.nanmin(t))
        raise DataError(f"{what} {bad!r} is before the GPS epoch 1980-01-06: the leap-second table starts there "
                        f"(wrong time unit or time system?)")


def leap_seconds_at_unix_utc(t_unix_utc):
    """GPS − UTC (s) in force at POSIX-UTC time(s) ``t_unix_utc``."""
    t = np.asarray(t_unix_utc, float)
    _check_not_before_gps_epoch(t, "UTC time")
    idx = np.searchsorted(_LEAP_UTC_UNIX, t, side="right") - 1
    out = np.where(idx >= 0, _LEAP_OFFSET[np.maximum(idx, 0)], 0.0)
    return out if out.ndim else float(out)


def gpst_unix_from_unix_utc(t_unix_utc):
    """POSIX-UTC seconds → GPST Unix seconds (adds the leap seconds in force)."""
    t = np.asarray(t_unix_utc, float)
    out = t + leap_seconds_at_unix_utc(t)
    return out if np.ndim(out) else float(out)


def unix_utc_from_gpst_unix(t_gpst_unix):
    """GPST Unix seconds → POSIX-UTC seconds. An inserted leap second maps onto the next day's first second."""
    g = np.asarray(t_gpst_unix, float)
    _check_not_before_gps_epoch(g, "GPS time")
    idx = np.searchsorted(_LEAP_GPST_UNIX, g, side="right") - 1
    off = np.where(idx >= 0, _LEAP_OFFSET[np.maximum(idx, 0)], 0.0)
    out = g - off
    return out if out.ndim else float(out)


def gpst_unix_from_week_tow(week, tow_s):
    """Full GPS week number and seconds of week → GPST Unix seconds (tow outside [0, 604800) is allowed)."""
    w = np.asarray(week, float)
    if np.any(w < 0):
        raise DataError(f"GPS week must be >= 0, got {np.min(w)}")
    out = GPS_EPOCH_UNIX_S + w * SECONDS_PER_WEEK + np.asarray(tow_s, float)
    return out if np.ndim(out) else float(out)


def week_tow_from_gpst_unix(t_gpst_unix):
    """GPST Unix seconds → (full GPS week, seconds of week in [0, 604800))."""
    s = np.asarray(t_gpst_unix, float) - GPS_EPOCH_UNIX_S
    week = np.floor(s / SECONDS_PER_WEEK)
    tow = s - week * SECONDS_PER_WEEK
    if np.ndim(week):
        return week.astype(np.int64), tow
    return int(week), float(tow)


def gpst_unix_from_tow_near(tow_s, near_gpst_unix):
    """The GPST Unix time with seconds of week ``tow_s`` closest to ``near_gpst_unix``.

    Resolves the week for receivers that send only a time of week, across the end-of-week rollover.
    """
    tow = np.asarray(tow_s, float)
    near = np.asarray(near_gpst_unix, float)
    week = np.round((near - GPS_EPOCH_UNIX_S - tow) / SECONDS_PER_WEEK)
    out = GPS_EPOCH_UNIX_S + week * SECONDS_PER_WEEK + tow
    return out if np.ndim(out) else float(out)


def full_week_from_truncated(week_mod, near_gpst_unix, bits: int = 10):
    """Full GPS week from a week number modulo 2**bits (10-bit rollovers 1999-08-22 and 2019-04-07).

    Chooses the rollover count that puts the week nearest to the week of ``near_gpst_unix``.
    """
    n = 1 << bits
    wm = np.asarray(week_mod, np.int64)
    if np.any((wm < 0) | (wm >= n)):
        raise DataError(f"truncated GPS week must be in [0, {n}), got {wm}")
    ref_week, _ = week_tow_from_gpst_unix(near_gpst_unix)
    k = np.round((np.asarray(ref_week, float) - wm) / n).astype(np.int64)
    out = wm + k * n
    return out if out.ndim else int(out)


def _calendar_seconds(year, month, day, hour, minute, second):
    y, mo, d = (np.asarray(v) for v in (year, month, day))
    if np.any((mo < 1) | (mo > 12)) or np.any((d < 1) | (d > 31)):
        raise DataError(f"invalid calendar date {year}-{month}-{day}")
    h, mi = np.asarray(hour, float), np.asarray(minute, float)
    if np.any((h < 0) | (h > 23)) or np.any((mi < 0) | (mi > 59)):
        raise DataError(f"invalid time of day {hour}:{minute}")
    days = _days_from_civil(y, mo, d).astype(float)
    return days * SECONDS_PER_DAY + h * 3600.0 + mi * 60.0, np.asarray(second, float)


def gpst_unix_from_calendar(year, month, day, hour=0, minute=0, second=0.0):
    """A calendar date-time written on the GPS scale (e.g. RTKLIB "GPST" stamps) → GPST Unix seconds."""
    base, s = _calendar_seconds(year, month, day, hour, minute, second)
    if np.any((s < 0) | (s >= 60)):
        raise DataError(f"seconds must be in [0, 60) on the GPS scale, got {second}")
    out = base + s
    _check_not_before_gps_epoch(out, "GPS time")
    return out if np.ndim(out) else float(out)


def gpst_unix_from_utc_calendar(year, month, day, hour=0, minute=0, second=0.0):
    """UTC calendar fields → GPST Unix seconds; ``second`` in [60, 61) is accepted only in a leap second.

    The offset is taken at the start of the minute, so 23:59:60.5 on a leap day gets the old offset and lands
    exactly one second before 00:00:00.5 of the next day plus the new offset.
    """
    minute_start, s = _calendar_seconds(year, month, day, hour, minute, second)
    if np.any((s < 0) | (s >= 61)):
        raise DataError(f"UTC seconds must be in [0, 61), got {second}")
    leap = s >= 60
    if np.any(leap):
        ends = np.asarray(minute_start, float)[leap] + 60.0
        if not np.isin(ends, _LEAP_UTC_UNIX).all():
            raise DataError("UTC second 60 on a minute without an inserted leap second")
    off = leap_seconds_at_unix_utc(minute_start)
    out = minute_start + s + off
    return out if np.ndim(out) else float(out)


def calendar_from_gpst_unix(t_gpst_unix):
    """GPST Unix seconds → (year, month, day, hour, minute, second) on the GPS scale (arrays or scalars)."""
    t = np.asarray(t_gpst_unix, float)
    days = np.floor(t / SECONDS_PER_DAY)
    sod = t - days * SECONDS_PER_DAY
    y, mo, d = _civil_from_days(days.astype(np.int64))
    h = np.floor(sod / 3600.0)
    mi = np.floor((sod - h * 3600.0) / 60.0)
    s = sod - h * 3600.0 - mi * 60.0
    parts = (y, mo, d, h.astype(np.int64), mi.astype(np.int64), s)
    if t.ndim:
        return parts
    return tuple(int(p) for p in parts[:5]) + (float(s),)


def _in_leap_second(g: np.ndarray) -> np.ndarray:
    """(N,) index of the leap second containing each GPST instant, or -1."""
    k = np.searchsorted(_LEAP_GPST_UNIX, g, side="right")   # first transition after g
    k = np.minimum(k, len(_LEAP_GPST_UNIX) - 1)
    inside = (g >= _LEAP_GPST_UNIX[k] - 1.0) & (g < _LEAP_GPST_UNIX[k])
    return np.where(inside, k, -1)


def iso_utc_from_gpst_unix(t_gpst_unix, decimals: int = 3) -> list[str] | str:
    """GPST Unix seconds → ISO-8601 UTC strings ``YYYY-MM-DDTHH:MM:SS.sssZ`` (23:59:60.x inside a leap second)."""
    if not 0 <= decimals <= 6:
        raise DataError(f"decimals must be in [0, 6], got {decimals}")
    g = np.atleast_1d(np.asarray(t_gpst_unix, float))
    _check_not_before_gps_epoch(g, "GPS time")
    scale = 10 ** decimals
    leap_k = _in_leap_second(g)
    u = unix_utc_from_gpst_unix(g)
    # Inside a leap second write the instant as 23:59:59 + (1 + fraction) of the day that ends there.
    inside = leap_k >= 0
    u = np.where(inside, u - 1.0, u)
    # Truncate to the printed resolution (as RTKLIB does), after rounding to 0.5 µs against float noise.
    ticks = np.floor((u + 5e-7) * scale).astype(np.int64)
    if inside.any():
        last = np.round(_LEAP_UTC_UNIX[leap_k[inside]] * scale).astype(np.int64) - 1
        ticks[inside] = np.minimum(ticks[inside], last)
    secs, frac = np.divmod(ticks, scale)
    days, sod = np.divmod(secs, 86400)
    y, mo, d = _civil_from_days(days)
    hh, rem = np.divmod(sod, 3600)
    mm, ss = np.divmod(rem, 60)
    ss = ss + inside          # 23:59:59 + 1 → 23:59:60 inside a leap second
    fmt = "%04d-%02d-%02dT%02d:%02d:%02d" + (f".%0{decimals}dZ" if decimals else "Z")
    cols = [y, mo, d, hh, mm, ss] + ([frac] if decimals else [])
    out = [fmt % row for row in zip(*(c.tolist() for c in cols))]
    return out if np.ndim(t_gpst_unix) else out[0]


def gpst_unix_from_numeric(values, time_system: str):
    """Numbers of a time column in ``time_system`` (see ``TIME_SYSTEMS``) → GPST Unix seconds.

    gpst_unix: identity. gpst: seconds since the GPS epoch 1980-01-06 (continuous GPS seconds). unix_utc and utc:
    POSIX UTC seconds (the leap seconds in force are added).
    """
    v = np.asarray(values, float)
    if time_system == "gpst_unix":
        return v
    if time_system == "gpst":
        if v.size and np.nanmin(v) < 0:
            raise DataError(f"GPS seconds must be >= 0, got {np.nanmin(v)!r}")
        return v + GPS_EPOCH_UNIX_S
    if time_system in ("unix_utc", "utc"):
        return np.asarray(gpst_unix_from_unix_utc(v), float)
    raise DataError(f"unknown time system {time_system!r}; expected one of {', '.join(TIME_SYSTEMS)}")


def is_gps_scale(time_system: str) -> bool:
    """True for the GPS-scale systems (gpst, gpst_unix), False for UTC ones; raises for anything else."""
    if time_system in ("gpst", "gpst_unix"):
        return True
    if time_system in ("utc", "unix_utc"):
        return False
    raise DataError(f"unknown time system {time_system!r}; expected one of {', '.join(TIME_SYSTEMS)}")


def as_date(value) -> _dt.date:
    """A calendar date from a YAML date (``date: 2026-12-13`` unquoted) or a ``YYYY-MM-DD`` string."""
    if isinstance(value, _dt.datetime):
        raise DataError(f"expected a date YYYY-MM-DD, got the date-time {value.isoformat()!r}")
    if isinstance(value, _dt.date):
        return value
    try:
        return _dt.date.fromisoformat(str(value).strip())
    except ValueError:
        raise DataError(f"expected a date YYYY-MM-DD, got {value!r}") from None


def gpst_unix_from_instant(value, time_system: str) -> float:
    """An absolute instant → GPST Unix seconds: a YAML date-time or ISO 8601 text (``2026-12-13T10:15:00.5``,
    an offset such as ``+01:00`` or ``Z`` is honoured) read on the scale of ``time_system`` (UTC for utc/unix_utc,
    GPS for gpst/gpst_unix; an explicit offset means UTC), or a number in ``time_system`` (see
    :func:`gpst_unix_from_numeric`)."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(gpst_unix_from_numeric(float(value), time_system))
    if isinstance(value, _dt.date) and not isinstance(value, _dt.datetime):
        value = _dt.datetime(value.year, value.month, value.day)
    if not isinstance(value, _dt.datetime):
        text = str(value).strip()
        try:
            value = _dt.datetime.fromisoformat(text.replace("Z", "+00:00"))
        except ValueError:
            raise DataError(f"expected a date-time such as 2026-12-13T10:15:00 (ISO 8601) or a number, got "
                            f"{text!r}") from None
    gps = is_gps_scale(time_system)
    if value.tzinfo is not None:
        value = value.astimezone(_dt.timezone.utc).replace(tzinfo=None)
        gps = False
    sec = value.second + value.microsecond * 1e-6
    if gps:
        return float(gpst_unix_from_calendar(value.year, value.month, value.day, value.hour, value.minute, sec))
    return float(gpst_unix_from_utc_calendar(value.year, value.month, value.day, value.hour, value.minute, sec))


def parse_date(value, key_path: str, file: str | None = None) -> _dt.date:
    """A date from YAML (``2026-12-13`` unquoted is a date, quoted a string): both are accepted."""
    try:
        return as_date(value)
    except DataError as err:
        raise ConfigError(str(err), key_path=key_path, file=file) from None
