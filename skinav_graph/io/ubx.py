"""u-blox UBX logs: NAV-PVT navigation solutions into :class:`GnssFixes`.

Framing and decoding use ``pyubx2`` (it frames UBX, NMEA and RTCM3 in one stream, so binary RTCM payloads and the
NMEA text of a mixed log are stepped over correctly); only NAV-PVT (class 0x01, id 0x07) is decoded. Its checksum is
verified here on the raw bytes so that a corrupted message is reported with its byte offset (raise by default;
``strict: false`` skips and counts it). Stray bytes (a log that starts in the middle of a message) are skipped.

Fields (u-blox interface description, UBX-NAV-PVT)
    * position: ``lat``, ``lon`` (1e-7 deg, i.e. ≈1.1 cm resolution) and ``height`` (above the ellipsoid, mm).
      ``hMSL`` is not used.
    * sigmas: ``hAcc`` is u-blox's horizontal accuracy estimate, taken as the 1-sigma of the horizontal error
      vector, split evenly: σ_N = σ_E = hAcc/√2; σ_D = ``vAcc``.
    * velocity: ``velN, velE, velD`` (mm/s, NED). ``sAcc`` (speed accuracy estimate) is spread like hAcc:
      σ = sAcc/√2 on each axis (conservative if sAcc were a 3-D figure; it is what the shared RTKLIB files derived
      from this receiver show).
    * quality: ``carrSoln`` 2 (fixed ambiguities) → 1 fix, 1 (float) → 2 float, otherwise ``diffSoln`` → 4 DGPS,
      else 5 single. ``numSV`` → ``num_sats``.
    * time: GPS time of week ``iTOW`` (ms) with the GPS week derived from the UTC date in the same message (via the
      leap-second table, choosing the week that puts iTOW nearest to it, so week rollovers are handled). When the
      UTC time is fully resolved (``validDate``, ``validTime``, ``fullyResolved``) the precise instant
      UTC + ``nano`` is used instead of the millisecond-rounded iTOW (u-blox: iTOW tags the epoch but is not an
      accurate time; the two differ by < 0.5 ms); if they disagree by more than 10 ms the leap-second table is
      stale and the reader raises.
    * validity: epochs without a valid UTC date/time, without ``gnssFixOk``, with ``fixType`` other than 3 (3-D) or
      4 (GNSS + dead reckoning), with ``invalidLlh`` or a zero accuracy estimate are skipped and counted.
"""
from __future__ import annotations

import dataclasses
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..data import QUALITY_DGPS, QUALITY_FIX, QUALITY_FLOAT, QUALITY_SINGLE, GnssFixes
from ..errors import DataError, InputFileError
from ..settings import setting
from . import timesys
from ._common import ReadReport, read_bytes, require

NAV_PVT_ID = 0x0107
_MAX_ITOW_DISAGREEMENT_S = 0.01


@dataclass(frozen=True)
class UbxOptions:
    """How to read a u-blox UBX log (``inputs.gnss`` options for ``format: ubx``)."""

    strict: bool = setting(True, doc="raise on a NAV-PVT checksum or decoding failure; false: skip and count")
    velocity: bool = setting(True, doc="read velN/velE/velD with sAcc")


def _checksum_ok(raw: bytes) -> bool:
    a = b = 0
    for byte in raw[2:-2]:
        a = (a + byte) & 0xFF
        b = (b + a) & 0xFF
    return raw[-2] == a and raw[-1] == b


def load_ubx(path: str | Path, options: UbxOptions | None = None) -> tuple[GnssFixes, ReadReport]:
    """Read the NAV-PVT messages of a UBX log; returns the fixes and a report of what was skipped."""
    pyubx2 = require("pyubx2", "ubx")
    UBX_PROTOCOL, VALNONE, UBXReader = pyubx2.UBX_PROTOCOL, pyubx2.VALNONE, pyubx2.UBXReader
    opt = options or UbxOptions()
    path = Path(path)
    data = read_bytes(path)
    stream = io.BytesIO(data)
    rep = ReadReport(str(path))
    stray: list[int] = []
    # Checksums are checked below on the raw bytes (exact offsets); the reader's own errors are framing noise.
    reader = UBXReader(stream, protfilter=UBX_PROTOCOL, msgfilter=(NAV_PVT_ID,), validate=VALNONE, quitonerror=1,
                       errorhandler=lambda err: stray.append(stream.tell()))
    rows, where = [], []
    k = 0
    for raw, msg in reader:
        if msg is None:
            continue
        k += 1
        rep.records += 1
        offset = stream.tell() - len(raw)
        context = f"NAV-PVT message #{k} at byte offset {offset}"
        if not _checksum_ok(raw):
            if opt.strict:
                raise InputFileError(path, f"{context}: checksum mismatch (corrupted message; use strict: false to "
                                           "skip it)")
            rep.skip("NAV-PVT with a bad checksum")
            continue
        try:
            r = _pvt_row(msg)
        except (AttributeError, TypeError, ValueError) as err:
            if opt.strict:
                raise InputFileError(path, f"{context}: cannot decode ({err})") from None
            rep.skip("undecodable NAV-PVT")
            continue
        reason = _invalid_reason(r)
        if reason:
            rep.skip(reason)
            continue
        rows.append(r)
        where.append(context)
    if stray:
        rep.skip("stray byte sequences", len(stray))
    if rep.records == 0:
        raise InputFileError(path, "no UBX NAV-PVT message found (enable UBX-NAV-PVT output on the receiver)")
    if not rows:
        raise InputFileError(path, f"no valid NAV-PVT epoch ({rep.summary()})")

    a = {key: np.array([r[key] for r in rows]) for key in rows[0]}
    utc_ok = a["fullyResolved"].astype(bool)
    try:
        minute = timesys.gpst_unix_from_utc_calendar(a["year"], a["month"], a["day"], a["hour"], a["min"],
                                                     np.zeros(len(rows)))
    except DataError as err:
        raise InputFileError(path, f"NAV-PVT UTC date: {err}") from None
    t_utc = np.asarray(minute, float) + a["second"] + a["nano"] * 1e-9
    t_itow = np.asarray(timesys.gpst_unix_from_tow_near(a["iTOW"] * 1e-3, t_utc), float)
    gap = np.abs(t_utc - t_itow)
    bad = utc_ok & (gap > _MAX_ITOW_DISAGREEMENT_S)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputFileError(path, f"{where[i]}: UTC time (+ leap seconds from the table) and GPS time of week "
                                   f"disagree by {gap[i]:.3f} s: the leap-second table in skinav_graph.io.timesys "
                                   "may be out of date")
    t = np.where(utc_ok, t_utc, t_itow)

    quality = np.where(a["carrSoln"] == 2, QUALITY_FIX,
                       np.where(a["carrSoln"] == 1, QUALITY_FLOAT,
                                np.where(a["diffSoln"] == 1, QUALITY_DGPS, QUALITY_SINGLE)))
    sh = a["hAcc"] * 1e-3 / np.sqrt(2.0)
    sigma_pos_n = np.column_stack([sh, sh, a["vAcc"] * 1e-3])
    vel_n = sigma_vel_n = None
    if opt.velocity:
        vel_n = np.column_stack([a["velN"], a["velE"], a["velD"]]) * 1e-3
        sv = a["sAcc"] * 1e-3 / np.sqrt(2.0)
        sigma_vel_n = np.column_stack([sv, sv, sv])
        none = sv <= 0
        vel_n[none] = np.nan
        sigma_vel_n[none] = np.nan
    back = np.flatnonzero(~(np.diff(t) > 0))
    if back.size:
        i = int(back[0]) + 1
        raise InputFileError(path, f"{where[i]}: time {t[i]!r} does not follow {t[i - 1]!r} ({where[i - 1]}): "
                                   "duplicate or out-of-order epoch; times must increase strictly")
    rep.used = len(t)
    try:
        fixes = GnssFixes(t, a["lat"], a["lon"], a["height"] * 1e-3, sigma_pos_n, quality, vel_n, sigma_vel_n,
                          a["numSV"].astype(np.int64))
    except DataError as err:
        raise InputFileError(path, str(err)) from None
    return fixes, rep


def read_ubx(path: str | Path, options: UbxOptions | None = None, **overrides) -> GnssFixes:
    """Read the NAV-PVT epochs of a UBX log into :class:`GnssFixes` (GPST Unix seconds); skips are logged."""
    opt = dataclasses.replace(options or UbxOptions(), **overrides)
    fixes, rep = load_ubx(path, opt)
    rep.log()
    return fixes


_PVT_FIELDS = ("iTOW", "year", "month", "day", "hour", "min", "second", "nano", "validDate", "validTime",
               "fullyResolved", "fixType", "gnssFixOk", "diffSoln", "carrSoln", "numSV", "lon", "lat", "height",
               "hAcc", "vAcc", "velN", "velE", "velD", "sAcc", "invalidLlh")


def _pvt_row(msg) -> dict:
    return {k: (getattr(msg, k) if k != "invalidLlh" else getattr(msg, k, 0)) for k in _PVT_FIELDS}


def _invalid_reason(r: dict) -> str:
    if not (r["validDate"] and r["validTime"]):
        return "epochs without a valid UTC date/time"
    if not r["gnssFixOk"] or r["fixType"] not in (3, 4):
        return f"epochs without a 3-D fix (fixType {r['fixType']}, gnssFixOk {r['gnssFixOk']})"
    if r["invalidLlh"]:
        return "epochs flagged invalidLlh"
    if r["hAcc"] <= 0 or r["vAcc"] <= 0:
        return "epochs with a zero accuracy estimate"
    return ""
