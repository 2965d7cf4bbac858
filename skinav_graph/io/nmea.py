"""NMEA 0183 logs (GGA, RMC, VTG, GST, GSA, ZDA) into :class:`.GnssFixes`.

Sentences are parsed with ``pynmea2`` (a well-kept parser that validates the ``*hh`` checksum and knows the field
layout of each sentence type and talker), so this module only decides what the fields mean. Talkers GP, GN, GL, GA,
BD/GB and GQ/QZ are accepted; other standard sentences (GSV, GLL, TXT, ...) are ignored. Sentences with a valid
checksum that are not standard NMEA — proprietary ``$P...`` (``$PUBX``, ``$PQTM...``), vendor sentences outside
the talker + type scheme (Unicore ``$SNRSTAT``, ``$GYOACC``), unknown sentence types or the used types from
other talkers — are skipped in any mode and counted by address in the report (``ignored``).

Epochs
    Consecutive sentences with the same UTC time of day form one epoch; untimed sentences (VTG, GSA) belong to the
    epoch of the last time-tagged sentence before them (the order receivers emit: RMC, VTG, GGA, GSA, ..., GST).
    Sentences of several talkers for one epoch (a SiRFstarV writes ``$GPGGA`` and ``$GLGGA``) are merged into that
    epoch: the combined ``GN`` sentence is used when there is one, else the first, and the others are counted in
    the report. A second GGA/RMC/GST of the *same* talker with the time of the current epoch, or a time earlier
    than the previous epoch (other than a midnight rollover), raises :class:`.InputFileError` naming the line.
    Lines starting with ``#`` are comments (gpsd's logs carry a ``#`` header) and are skipped in any mode.
Position and quality
    From GGA: ellipsoidal height = altitude (MSL) + geoid separation; a GGA without the separation raises unless
    ``geoid_separation_m`` is configured. Fix quality maps to the RTKLIB flags: 4 RTK fixed → 1, 5 RTK float → 2,
    2 DGPS → 4, 1 single → 5, 3 PPS → 6 (as RTKLIB's own NMEA reader does); 0 invalid, 6 dead reckoning, 7 manual,
    8 simulation are skipped and counted.
Date and time
    The date comes from RMC (or ZDA); epochs without their own date take their neighbour's date, corrected for a
    midnight rollover. A log without any RMC/ZDA needs ``date`` (the UTC date of the first epoch) or raises.
    NMEA times are UTC and are converted to GPST with the leap-second table (``time_system: gpst`` for receivers
    configured to output GPS time). A leap second written as ``235960`` is handled.
Sigmas
    From GST (standard deviations of the latitude, longitude and altitude errors, m) when the epoch has one;
    otherwise from the dilution of precision times a user equivalent range error chosen by the fix quality:
    σ_N = σ_E = HDOP·UERE/√2 (HDOP scales the *horizontal* error, split evenly over two axes), σ_D = VDOP·UERE with
    VDOP from GSA, or ``vdop_over_hdop``·HDOP·UERE without GSA. These are coarse; prefer GST or a post-processed
    solution.
Velocity
    RMC (status A) or VTG speed over ground and true course give the horizontal velocity only. The vertical is not
    measured, so it is stored as NaN (with NaN sigma) rather than as a made-up zero with a large sigma: such fixes
    have ``GnssFixes.has_velocity == False`` and a solver that wants the horizontal part must use the per-axis
    ``np.isfinite(vel_n)``. Each horizontal component gets ``sigma_speed_mps`` (NMEA carries no velocity accuracy).
    Below ``low_speed_mps`` with no course (receivers leave the course empty when nearly static) the horizontal
    velocity is 0 with σ = hypot(sigma_speed_mps, speed); a missing course at speed gives no velocity.
Checksums
    A line that fails its checksum (or has none), and a broken sentence of a type this reader uses, raise by
    default (``strict: true``): a corrupted position is worse than a missing one, and a log full of them usually
    means the wrong file or baud rate. With ``strict: false`` such lines, and lines that are not NMEA at all, are
    skipped and counted in the ``ReadReport``. A last line cut mid-write (no line end) is dropped and
    reported in either mode.
"""
from __future__ import annotations

import dataclasses
import datetime as _dt
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..data.samples import GnssFixes
from ..core.errors import DataError, InputFileError
from ..core.settings import setting
from . import timesys
from ._common import ReadReport, check_increasing, parse_float, read_lines, require
from .textfile import tolerating_cut_line

KNOT_MPS = 1852.0 / 3600.0
TALKERS = ("GP", "GN", "GL", "GA", "BD", "GB", "GQ", "QZ")
# NMEA GGA fix quality → RTKLIB quality flag (None: not a usable position).
NMEA_TO_RTKLIB_QUALITY = {1: 5, 2: 4, 3: 6, 4: 1, 5: 2}
USED_SENTENCES = ("GGA", "RMC", "VTG", "GST", "GSA", "ZDA")


@dataclass(frozen=True)
class NmeaOptions:
    """How to read an NMEA 0183 log (``inputs.gnss`` options for ``format: nmea``)."""

    date: _dt.date | str | None = setting(None, doc="UTC date (YYYY-MM-DD) of the first epoch; only needed when "
                                                    "the log has no RMC or ZDA sentence")
    time_system: str = setting("utc", doc="time scale of the NMEA times (utc per the standard; gpst for receivers "
                                          "set to GPS time)", choices=timesys.TIME_SYSTEMS)
    strict: bool = setting(True, doc="raise on a checksum failure or a non-NMEA line; false: skip and count them")
    uere_fix_m: float = setting(0.02, doc="range error for RTK-fixed epochs without GST", unit="m",
                                range=(0.0, None), open_low=True)
    uere_float_m: float = setting(0.3, doc="range error for RTK-float epochs without GST", unit="m",
                                  range=(0.0, None), open_low=True)
    uere_dgps_m: float = setting(1.0, doc="range error for DGPS epochs without GST", unit="m",
                                 range=(0.0, None), open_low=True)
    uere_single_m: float = setting(3.0, doc="range error for single-point and PPS epochs without GST", unit="m",
                                   range=(0.0, None), open_low=True)
    vdop_over_hdop: float = setting(1.7, doc="VDOP/HDOP used when the epoch has no GSA", range=(0.5, 10.0))
    geoid_separation_m: float | None = setting(None, doc="geoid undulation N (m) used where GGA leaves its geoid "
                                                         "separation field empty (h = altitude + N)", unit="m")
    velocity: bool = setting(True, doc="read horizontal velocity from RMC/VTG")
    sigma_speed_mps: float = setting(0.1, doc="1-sigma of each horizontal velocity component", unit="m/s",
                                     range=(0.0, None), open_low=True)
    low_speed_mps: float = setting(0.5, doc="below this speed a missing course means 'static' (velocity 0)",
                                   unit="m/s", range=(0.0, None))

    def __post_init__(self) -> None:
        if self.date is not None:     # YAML gives a date unquoted and a string quoted: both mean the same
            try:
                object.__setattr__(self, "date", timesys.as_date(self.date))
            except DataError as err:
                raise ValueError(f"date: {err}") from None

    def uere_m(self, rtklib_quality: int) -> float:
        return {1: self.uere_fix_m, 2: self.uere_float_m, 4: self.uere_dgps_m}.get(rtklib_quality, self.uere_single_m)


@dataclass
class _Epoch:
    tod_s: float
    line: int
    gga: tuple | None = None        # (line, message)
    rmc: tuple | None = None
    vtg: tuple | None = None
    gst: tuple | None = None
    gsa: tuple | None = None
    date: _dt.date | None = None


def _field(msg, name: str) -> str:
    try:
        return msg.data[msg.name_to_idx[name]].strip()
    except (IndexError, KeyError):
        return ""


def _num(path, line: int, msg, name: str, what: str, *, required: bool = True) -> float | None:
    s = _field(msg, name)
    if s == "":
        if required:
            raise InputFileError(path, f"{msg.sentence_type}: {what} is empty", line=line)
        return None
    return parse_float(path, line, s, f"{msg.sentence_type}: {what}")


def _tod(path, line: int, msg) -> float | None:
    """UTC time of day (s) from an hhmmss.ss field; None if empty."""
    s = _field(msg, "timestamp")
    if s == "":
        return None
    try:
        hh, mm, ss = int(s[0:2]), int(s[2:4]), float(s[4:])
    except ValueError:
        raise InputFileError(path, f"{msg.sentence_type}: cannot parse the time {s!r} (hhmmss.ss)", line=line) from None
    if len(s) < 6 or not (0 <= hh <= 23 and 0 <= mm <= 59 and 0 <= ss < 61):
        raise InputFileError(path, f"{msg.sentence_type}: invalid time of day {s!r}", line=line)
    return hh * 3600.0 + mm * 60.0 + ss


def _latlon(path, line: int, msg) -> tuple[float, float]:
    out = []
    for key, dkey, deg_digits, pos, neg, lim in (("lat", "lat_dir", 2, "N", "S", 90), ("lon", "lon_dir", 3, "E", "W", 180)):
        s, d = _field(msg, key), _field(msg, dkey).upper()
        if s == "" or d not in (pos, neg):
            raise InputFileError(path, f"{msg.sentence_type}: {key} {s!r} {d!r} is missing or malformed", line=line)
        try:
            dot = s.index(".") if "." in s else len(s)
            deg = int(s[: dot - 2]) if dot > 2 else 0
            minutes = float(s[dot - 2:])
        except ValueError:
            raise InputFileError(path, f"{msg.sentence_type}: cannot parse {key} {s!r} (d{'d' * deg_digits}mm.mmm)",
                                 line=line) from None
        v = deg + minutes / 60.0
        if minutes >= 60 or v > lim:
            raise InputFileError(path, f"{msg.sentence_type}: {key} {s!r} out of range", line=line)
        out.append(-v if d == neg else v)
    return out[0], out[1]


def _parse_date(path, line: int, msg) -> _dt.date | None:
    if msg.sentence_type == "RMC":
        s = _field(msg, "datestamp")
        if s == "":
            return None
        try:
            d, m, y = int(s[0:2]), int(s[2:4]), int(s[4:6])
            return _dt.date(y + (2000 if y < 80 else 1900), m, d)
        except ValueError:
            raise InputFileError(path, f"RMC: invalid date {s!r} (ddmmyy)", line=line) from None
    s = [_field(msg, k) for k in ("day", "month", "year")]
    if "" in s:
        return None
    try:
        return _dt.date(int(s[2]), int(s[1]), int(s[0]))
    except ValueError:
        raise InputFileError(path, f"ZDA: invalid date {'-'.join(s[::-1])!r}", line=line) from None


def _checksum_problem(line: str) -> str | None:
    """None when the sentence carries a ``*hh`` checksum that matches (XOR of the characters between ``$`` and
    ``*``), else what is wrong."""
    star = line.rfind("*")
    if star < 1 or len(line) < star + 3:
        return "checksum missing"
    x = 0
    for c in line[1:star]:
        x ^= ord(c)
    given = line[star + 1:star + 3]
    try:
        ok = int(given, 16) == x
    except ValueError:
        ok = False
    return None if ok else f"checksum {given} in the sentence, {x:02X} computed"


def _foreign(line: str, known_types) -> str | None:
    """The address of a checksum-valid sentence this reader does not read (proprietary, vendor, unknown type,
    a used type from another talker), else None (a standard sentence: parsed, and a broken one raises)."""
    address = line[1:line.find(",")] if "," in line else line[1:line.rfind("*")]
    if address.startswith("P") or len(address) != 5 or not address.isalnum():
        return address
    talker, kind = address[:2], address[2:]
    if kind not in known_types or (kind in USED_SENTENCES and talker not in TALKERS):
        return address
    return None


def load_nmea(path: str | Path, options: NmeaOptions | None = None) -> tuple[GnssFixes, ReadReport]:
    """Read an NMEA log; returns the fixes and a report of what was skipped."""
    return tolerating_cut_line(path, lambda cut: _load(Path(path), options or NmeaOptions(), cut))


def _load(path: Path, opt: NmeaOptions, drop_cut_line: bool) -> tuple[GnssFixes, ReadReport]:
    pynmea2 = require("pynmea2", "nmea")
    known_types = pynmea2.TalkerSentence.sentence_types
    lines = read_lines(path, encoding="latin-1", drop_cut_line=drop_cut_line)
    rep = ReadReport(str(path))
    epochs: list[_Epoch] = []
    cur: _Epoch | None = None

    for i, raw in enumerate(lines):
        line = raw.strip()
        if not line:
            continue
        ln = i + 1
        if line.startswith("#"):       # comment lines (gpsd's logs start with a '#' header)
            continue
        rep.records += 1
        if not line.startswith(("$", "!")):
            if opt.strict:
                raise InputFileError(path, f"not an NMEA sentence (expected '$'): {line[:40]!r}", line=ln)
            rep.skip("non-NMEA lines")
            continue
        if line.startswith("$"):
            problem = _checksum_problem(line)
            if problem is not None:
                if opt.strict:
                    raise InputFileError(path, f"NMEA checksum failed ({problem}); use strict: false to skip such "
                                               "lines", line=ln)
                rep.skip("checksum failures")
                continue
            address = _foreign(line, known_types)
            if address is not None:
                rep.ignore(f"${address}")
                continue
        try:
            msg = pynmea2.parse(line, check=True)
        except pynmea2.ChecksumError as err:
            if opt.strict:
                why = err.args[0] if err.args else "checksum error"
                raise InputFileError(path, f"NMEA checksum failed ({why}); use strict: false to skip such lines",
                                     line=ln) from None
            rep.skip("checksum failures")
            continue
        except pynmea2.SentenceTypeError:
            continue   # a valid sentence of a type we do not use
        except (pynmea2.ParseError, ValueError, TypeError) as err:
            if opt.strict:
                why = err.args[0] if err.args else str(err)
                raise InputFileError(path, f"malformed NMEA sentence: {why}", line=ln) from None
            rep.skip("malformed sentences")
            continue
        if not isinstance(msg, pynmea2.TalkerSentence) or msg.talker not in TALKERS:
            continue
        kind = msg.sentence_type
        if kind not in USED_SENTENCES:
            continue
        if kind in ("VTG", "GSA"):
            if cur is not None and getattr(cur, kind.lower()) is None:
                setattr(cur, kind.lower(), (ln, msg))
            continue
        tod = _tod(path, ln, msg)
        if tod is None:
            rep.skip(f"{kind} without time")
            continue
        if cur is None or tod != cur.tod_s:
            if cur is not None and tod < cur.tod_s and cur.tod_s - tod < 43200.0:
                raise InputFileError(path, f"{kind} time {tod:.3f} s of day is earlier than the previous epoch "
                                           f"({cur.tod_s:.3f} s, line {cur.line}): duplicate or out-of-order "
                                           "timestamp", line=ln)
            cur = _Epoch(tod, ln)
            epochs.append(cur)
        slot = "zda" if kind == "ZDA" else kind.lower()
        if slot == "zda":
            d = _parse_date(path, ln, msg)
            if d is not None:
                cur.date = d
            continue
        if getattr(cur, slot) is not None:
            first = getattr(cur, slot)[1]
            if first.talker == msg.talker:
                raise InputFileError(path, f"second {kind} for the time {tod:.3f} s of day (first at line "
                                           f"{getattr(cur, slot)[0]}): duplicate timestamp", line=ln)
            # Multi-constellation receivers (SiRFstarV: $GPGGA and $GLGGA) write one sentence per talker for the
            # same epoch: one epoch, the combined (GN) sentence preferred, else the first.
            rep.skip(f"same-epoch {kind} of another talker (merged)")
            if msg.talker != "GN" or first.talker == "GN":
                continue
        setattr(cur, slot, (ln, msg))
        if kind == "RMC":
            d = _parse_date(path, ln, msg)
            if d is not None:
                cur.date = d

    if not epochs:
        raise InputFileError(path, "no GGA/RMC sentences found (is this an NMEA log?)")
    dates = _resolve_dates(path, epochs, opt.date)

    t_fields, lat, lon, h, sig, q, ns, vel, sdv, line_no = ([] for _ in range(10))
    for ep, day in zip(epochs, dates):
        if ep.gga is None:
            rep.skip("epochs without GGA")
            continue
        ln, g = ep.gga
        qual_s = _field(g, "gps_qual")
        try:
            qual = int(qual_s)
        except ValueError:
            raise InputFileError(path, f"GGA: fix quality {qual_s!r} is not an integer", line=ln) from None
        rq = NMEA_TO_RTKLIB_QUALITY.get(qual)
        if rq is None:
            rep.skip(f"GGA fix quality {qual} ({_QUALITY_NAMES.get(qual, 'unknown')})")
            continue
        la, lo = _latlon(path, ln, g)
        alt = _num(path, ln, g, "altitude", "altitude")
        sep = _num(path, ln, g, "geo_sep", "geoid separation", required=False)
        if sep is None:
            if opt.geoid_separation_m is None:
                raise InputFileError(path, "GGA: geoid separation is empty, so the ellipsoidal height is unknown; "
                                           "give geoid_separation_m (or the receiver's altitude is already "
                                           "ellipsoidal: then 0)", line=ln)
            sep = opt.geoid_separation_m
        s = _sigmas(path, ep, rq, opt)
        if s is None:
            rep.skip("epochs without GST and HDOP")
            continue
        nsat = _num(path, ln, g, "num_sats", "number of satellites", required=False)
        t_fields.append((day.year, day.month, day.day, ep.tod_s))
        lat.append(la)
        lon.append(lo)
        h.append(alt + sep)
        sig.append(s)
        q.append(rq)
        ns.append(-1 if nsat is None else int(nsat))
        v, sv = _velocity(path, ep, opt)
        vel.append(v)
        sdv.append(sv)
        line_no.append(ln)
    if not t_fields:
        raise InputFileError(path, f"no usable fixes ({rep.summary()})")

    tf = np.array(t_fields, float)
    tod = tf[:, 3]
    hh = np.floor(np.minimum(tod, 86399.0) / 3600.0)
    mm = np.floor((np.minimum(tod, 86399.0) - hh * 3600.0) / 60.0)
    ss = tod - hh * 3600.0 - mm * 60.0
    try:
        if timesys.is_gps_scale(opt.time_system):
            t = timesys.gpst_unix_from_calendar(tf[:, 0], tf[:, 1], tf[:, 2], hh, mm, ss)
        else:
            t = timesys.gpst_unix_from_utc_calendar(tf[:, 0], tf[:, 1], tf[:, 2], hh, mm, ss)
    except DataError as err:
        raise InputFileError(path, f"time: {err}") from None
    t = np.asarray(t, float)
    check_increasing(path, t, np.array(line_no), "GGA time (GPST Unix s)")
    vel_n = np.array(vel, float)
    sigma_vel_n = np.array(sdv, float)
    if not opt.velocity or not np.isfinite(vel_n).any():
        vel_n = sigma_vel_n = None
    ns_arr = np.array(ns)
    rep.used = len(t)
    try:
        fixes = GnssFixes(t, np.array(lat), np.array(lon), np.array(h), np.array(sig), np.array(q), vel_n,
                          sigma_vel_n, None if (ns_arr < 0).any() else ns_arr)
    except DataError as err:
        raise InputFileError(path, str(err)) from None
    return fixes, rep


def read_nmea(path: str | Path, options: NmeaOptions | None = None, **overrides) -> GnssFixes:
    """Read an NMEA log into :class:`.GnssFixes` (GPST Unix seconds); options may be overridden by keyword,
    e.g. ``read_nmea(p, date=datetime.date(2025, 8, 28), strict=False)``. Skipped epochs are logged."""
    opt = dataclasses.replace(options or NmeaOptions(), **overrides)
    fixes, rep = load_nmea(path, opt)
    rep.log()
    return fixes


_QUALITY_NAMES = {0: "invalid", 6: "dead reckoning", 7: "manual input", 8: "simulation"}


def _resolve_dates(path, epochs: list[_Epoch], date0: _dt.date | None) -> list[_dt.date]:
    """A UTC date for every epoch: its own, else a neighbour's corrected for a midnight rollover."""
    n = len(epochs)
    dates: list[_dt.date | None] = [e.date for e in epochs]
    known = [i for i in range(n) if dates[i] is not None]
    if not known:
        if date0 is None:
            raise InputFileError(path, "the log has no RMC or ZDA sentence with a date: give date (the UTC date of "
                                       "the first epoch, YYYY-MM-DD)")
        dates[0] = date0
        known = [0]
    one = _dt.timedelta(days=1)
    first = known[0]
    for i in range(first - 1, -1, -1):    # backwards before the first dated epoch
        d = dates[i + 1]
        dates[i] = d - one if epochs[i].tod_s - epochs[i + 1].tod_s > 43200.0 else d
    for i in range(first + 1, n):
        if dates[i] is None:
            d = dates[i - 1]
            dates[i] = d + one if epochs[i - 1].tod_s - epochs[i].tod_s > 43200.0 else d
    return dates   # type: ignore[return-value]


def _sigmas(path, ep: _Epoch, rq: int, opt: NmeaOptions) -> list[float] | None:
    if ep.gst is not None:
        ln, m = ep.gst
        s = [_num(path, ln, m, k, k.replace("_", " "), required=False)
             for k in ("std_dev_latitude", "std_dev_longitude", "std_dev_altitude")]
        if all(v is not None and v > 0 for v in s):
            return s   # type: ignore[return-value]
    ln, g = ep.gga
    hdop = _num(path, ln, g, "horizontal_dil", "HDOP", required=False)
    if hdop is None or hdop <= 0:
        return None
    uere = opt.uere_m(rq)
    vdop = None
    if ep.gsa is not None:
        vdop = _num(path, ep.gsa[0], ep.gsa[1], "vdop", "VDOP", required=False)
    if vdop is None or vdop <= 0:
        vdop = opt.vdop_over_hdop * hdop
    sh = hdop * uere / math.sqrt(2.0)
    return [sh, sh, vdop * uere]


def _velocity(path, ep: _Epoch, opt: NmeaOptions) -> tuple[list[float], list[float]]:
    nan3 = [math.nan] * 3
    speed = course = None
    if ep.rmc is not None and _field(ep.rmc[1], "status").upper() == "A":
        ln, m = ep.rmc
        kn = _num(path, ln, m, "spd_over_grnd", "speed over ground", required=False)
        speed = None if kn is None else kn * KNOT_MPS
        course = _num(path, ln, m, "true_course", "true course", required=False)
    if speed is None and ep.vtg is not None and _field(ep.vtg[1], "faa_mode").upper() != "N":
        ln, m = ep.vtg
        kn = _num(path, ln, m, "spd_over_grnd_kts", "speed (knots)", required=False)
        kmh = _num(path, ln, m, "spd_over_grnd_kmph", "speed (km/h)", required=False)
        speed = kn * KNOT_MPS if kn is not None else (kmh / 3.6 if kmh is not None else None)
        course = _num(path, ln, m, "true_track", "true track", required=False)
    if speed is None:
        return nan3, nan3
    if speed < 0:
        raise InputFileError(path, f"negative speed over ground {speed} m/s", line=(ep.rmc or ep.vtg)[0])
    s = opt.sigma_speed_mps
    if course is None:
        if speed >= opt.low_speed_mps:
            return nan3, nan3
        sh = math.hypot(s, speed)
        return [0.0, 0.0, math.nan], [sh, sh, math.nan]
    c = math.radians(course)
    return [speed * math.cos(c), speed * math.sin(c), math.nan], [s, s, math.nan]
