"""u-blox UBX logs: NAV-PVT navigation solutions (or NAV-SOL with NAV-POSECEF/NAV-VELECEF) into :class:`.GnssFixes`.

Framing and decoding use ``pyubx2`` (it frames UBX, NMEA and RTCM3 in one stream, so binary RTCM payloads and the
NMEA text of a mixed log are stepped over correctly); only the navigation solutions are decoded: NAV-PVT (class
0x01, id 0x07) when the log has it, else NAV-SOL (0x06) with NAV-POSECEF (0x01) and NAV-VELECEF (0x11), which
M8-class receivers configured for the older messages write instead (a NEO-M8T timing log, for instance). Checksums
are verified here on the raw bytes so that a corrupted message is reported with its byte offset (raise by default;
``strict: false`` skips and counts it). Stray bytes (a log that starts in the middle of a message) are skipped.

Fields of NAV-PVT (u-blox interface description, UBX-NAV-PVT)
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
Fields of NAV-SOL, NAV-POSECEF, NAV-VELECEF (one epoch: the messages with the same ``iTOW``, written together)
    * time: GPS week ``week`` and ``iTOW`` (ms) + ``fTOW`` (ns, the fraction of the millisecond): GPS time
      directly, no leap seconds involved; epochs without ``wknSet`` and ``towSet`` are skipped and counted.
    * position: ECEF ``ecefX/Y/Z`` (cm) of NAV-POSECEF, or of NAV-SOL when the epoch has no NAV-POSECEF, converted
      to geodetic WGS-84 (pymap3d; ellipsoidal height).
    * sigmas: ``pAcc`` is a 3-D accuracy (cm): split over the axes with σ_D = ``pacc_vertical_over_horizontal`` ·
      σ_N, σ_N = σ_E, σ_N² + σ_E² + σ_D² = pAcc² (GNSS vertical errors are typically 1.5–2× the horizontal).
    * velocity: ``ecefVX/VY/VZ`` (cm/s) of NAV-VELECEF (or NAV-SOL) rotated to NED, σ = ``sAcc``/√2 on each axis
      as for NAV-PVT; sAcc 0 means no velocity.
    * quality and validity from NAV-SOL: ``gpsFix`` 3 or 4 and ``gpsfixOK`` needed (else skipped and counted),
      ``diffSoln`` → 4 DGPS, else 5 single (NAV-SOL carries no carrier-phase solution); ``numSV``.
      NAV-POSECEF/VELECEF epochs without a NAV-SOL (no fix type, no week) are skipped and counted.
"""
from __future__ import annotations

import dataclasses
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pymap3d

from ..data.samples import QUALITY_DGPS, QUALITY_FIX, QUALITY_FLOAT, QUALITY_SINGLE, GnssFixes
from ..nav.earth import R_en
from ..core.errors import DataError, InputFileError
from ..core.settings import setting
from . import timesys
from ._common import ReadReport, read_bytes, require

NAV_PVT_ID, NAV_SOL_ID, NAV_POSECEF_ID, NAV_VELECEF_ID = 0x0107, 0x0106, 0x0101, 0x0111
_NAV_NAMES = {NAV_PVT_ID: "NAV-PVT", NAV_SOL_ID: "NAV-SOL", NAV_POSECEF_ID: "NAV-POSECEF",
              NAV_VELECEF_ID: "NAV-VELECEF"}
_MAX_ITOW_DISAGREEMENT_S = 0.01


@dataclass(frozen=True)
class UbxOptions:
    """How to read a u-blox UBX log (``inputs.gnss`` options for ``format: ubx``)."""

    strict: bool = setting(True, doc="raise on a NAV-PVT/NAV-SOL checksum or decoding failure; false: skip and "
                                     "count")
    velocity: bool = setting(True, doc="read the velocities (velN/velE/velD, or ECEF) with sAcc")
    pacc_vertical_over_horizontal: float = setting(1.7, doc="NAV-SOL/NAV-POSECEF: sigma down over sigma north "
                                                            "used to split the 3-D accuracy pAcc over the axes",
                                                   range=(0.5, 5.0))


def _checksum_ok(raw: bytes) -> bool:
    a = b = 0
    for byte in raw[2:-2]:
        a = (a + byte) & 0xFF
        b = (b + a) & 0xFF
    return raw[-2] == a and raw[-1] == b


def load_ubx(path: str | Path, options: UbxOptions | None = None) -> tuple[GnssFixes, ReadReport]:
    """Read the NAV-PVT messages of a UBX log (or, without them, NAV-SOL with NAV-POSECEF/NAV-VELECEF); returns
    the fixes and a report of what was skipped."""
    opt = options or UbxOptions()
    path = Path(path)
    rep = ReadReport(str(path))
    seq = _nav_messages(path, opt, rep)
    kinds = {name for name, _, _ in seq}
    if "NAV-PVT" in kinds or "NAV-PVT with a bad checksum" in rep.skipped:
        for name in sorted(kinds - {"NAV-PVT"}):
            rep.ignore(name, sum(1 for n, _, _ in seq if n == name))
        return _from_pvt(path, [(c, m) for n, c, m in seq if n == "NAV-PVT"], rep, opt)
    if "NAV-SOL" in kinds or "NAV-SOL with a bad checksum" in rep.skipped:
        return _from_sol(path, seq, rep, opt)
    if kinds:
        raise InputFileError(path, f"no UBX NAV-PVT message found, nor NAV-SOL: {' and '.join(sorted(kinds))} carry "
                                   "no fix type and no GPS week (enable UBX-NAV-PVT, or NAV-SOL, on the receiver)")
    raise InputFileError(path, "no UBX NAV-PVT message found (enable UBX-NAV-PVT output on the receiver; M8-class "
                               "receivers: NAV-SOL with NAV-POSECEF/NAV-VELECEF)")


def _nav_messages(path: Path, opt: UbxOptions, rep: ReadReport) -> list[tuple[str, str, object]]:
    """(name, context for messages, decoded message) of the navigation messages in stream order, checksums
    verified; records counts NAV-PVT and NAV-SOL (the epoch messages)."""
    pyubx2 = require("pyubx2", "ubx")
    data = read_bytes(path)
    stream = io.BytesIO(data)
    stray: list[int] = []
    # Checksums are checked below on the raw bytes (exact offsets); the reader's own errors are framing noise.
    reader = pyubx2.UBXReader(stream, protfilter=pyubx2.UBX_PROTOCOL, msgfilter=tuple(_NAV_NAMES),
                              validate=pyubx2.VALNONE, quitonerror=1,
                              errorhandler=lambda err: stray.append(stream.tell()))
    seq, count = [], {}
    for raw, msg in reader:
        if msg is None:
            continue
        name = _NAV_NAMES[(raw[2] << 8) | raw[3]]
        count[name] = count.get(name, 0) + 1
        if name in ("NAV-PVT", "NAV-SOL"):
            rep.records += 1
        context = f"{name} message #{count[name]} at byte offset {stream.tell() - len(raw)}"
        if not _checksum_ok(raw):
            if opt.strict:
                raise InputFileError(path, f"{context}: checksum mismatch (corrupted message; use strict: false to "
                                           "skip it)")
            rep.skip(f"{name} with a bad checksum")
            continue
        seq.append((name, context, msg))
    if stray:
        rep.skip("stray byte sequences", len(stray))
    return seq


def _from_pvt(path: Path, msgs: list[tuple[str, object]], rep: ReadReport, opt: UbxOptions
              ) -> tuple[GnssFixes, ReadReport]:
    rows, where = [], []
    for context, msg in msgs:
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
    return _fixes(path, rep, where, t, a["lat"], a["lon"], a["height"] * 1e-3, sigma_pos_n, quality, vel_n,
                  sigma_vel_n, a["numSV"])


def _fixes(path: Path, rep: ReadReport, where: list[str], t, lat, lon, h, sigma_pos_n, quality, vel_n, sigma_vel_n,
           num_sats) -> tuple[GnssFixes, ReadReport]:
    back = np.flatnonzero(~(np.diff(t) > 0))
    if back.size:
        i = int(back[0]) + 1
        raise InputFileError(path, f"{where[i]}: time {t[i]!r} does not follow {t[i - 1]!r} ({where[i - 1]}): "
                                   "duplicate or out-of-order epoch; times must increase strictly")
    rep.used = len(t)
    try:
        fixes = GnssFixes(t, lat, lon, h, sigma_pos_n, quality, vel_n, sigma_vel_n, np.asarray(num_sats, np.int64))
    except DataError as err:
        raise InputFileError(path, str(err)) from None
    return fixes, rep


def _from_sol(path: Path, seq: list[tuple[str, str, object]], rep: ReadReport, opt: UbxOptions
              ) -> tuple[GnssFixes, ReadReport]:
    """Epochs of NAV-SOL, with the NAV-POSECEF / NAV-VELECEF of the same iTOW (the receiver writes an epoch's
    messages together: a new iTOW, or a second message of a kind, starts the next epoch)."""
    epochs: list[dict] = []
    for name, context, msg in seq:
        try:
            itow = int(msg.iTOW)
        except (AttributeError, TypeError, ValueError) as err:
            if opt.strict:
                raise InputFileError(path, f"{context}: cannot decode ({err})") from None
            rep.skip(f"undecodable {name}")
            continue
        if not epochs or epochs[-1]["iTOW"] != itow or name in epochs[-1]:
            epochs.append({"iTOW": itow})
        epochs[-1][name] = (context, msg)
    rows, where = [], []
    orphans = 0
    for ep in epochs:
        if "NAV-SOL" not in ep:
            orphans += 1
            continue
        context, sol = ep["NAV-SOL"]
        try:
            r = {k: getattr(sol, k) for k in _SOL_FIELDS}
            pos = ep.get("NAV-POSECEF", ep["NAV-SOL"])[1]
            vel = ep.get("NAV-VELECEF", ep["NAV-SOL"])[1]
            r.update({k: getattr(pos, k) for k in ("ecefX", "ecefY", "ecefZ", "pAcc")})
            r.update({k: getattr(vel, k) for k in ("ecefVX", "ecefVY", "ecefVZ", "sAcc")})
        except (AttributeError, TypeError, ValueError) as err:
            if opt.strict:
                raise InputFileError(path, f"{context}: cannot decode ({err})") from None
            rep.skip("undecodable NAV-SOL")
            continue
        reason = _sol_invalid_reason(r)
        if reason:
            rep.skip(reason)
            continue
        rows.append(r)
        where.append(context)
    if orphans:
        rep.skip("NAV-POSECEF/VELECEF epochs without NAV-SOL (no fix type, no GPS week)", orphans)
    if not rows:
        raise InputFileError(path, f"no valid NAV-SOL epoch ({rep.summary()})")
    a = {key: np.array([r[key] for r in rows]) for key in rows[0]}
    t = np.asarray(timesys.gpst_unix_from_week_tow(a["week"], a["iTOW"] * 1e-3 + a["fTOW"] * 1e-9), float)
    ecef = np.column_stack([a["ecefX"], a["ecefY"], a["ecefZ"]]) * 1e-2
    lat, lon, h = pymap3d.ecef2geodetic(ecef[:, 0], ecef[:, 1], ecef[:, 2])
    k = opt.pacc_vertical_over_horizontal
    sn = a["pAcc"] * 1e-2 / np.sqrt(2.0 + k * k)
    sigma_pos_n = np.column_stack([sn, sn, k * sn])
    quality = np.where(a["diffSoln"] == 1, QUALITY_DGPS, QUALITY_SINGLE)
    vel_n = sigma_vel_n = None
    if opt.velocity:
        R_ne = np.swapaxes(R_en(np.radians(lat), np.radians(lon)), -1, -2)
        v_e = np.column_stack([a["ecefVX"], a["ecefVY"], a["ecefVZ"]]) * 1e-2
        vel_n = np.einsum("nij,nj->ni", R_ne, v_e)
        sv = a["sAcc"] * 1e-2 / np.sqrt(2.0)
        sigma_vel_n = np.column_stack([sv, sv, sv])
        none = sv <= 0
        vel_n[none] = np.nan
        sigma_vel_n[none] = np.nan
    return _fixes(path, rep, where, t, np.asarray(lat, float), np.asarray(lon, float), np.asarray(h, float),
                  sigma_pos_n, quality, vel_n, sigma_vel_n, a["numSV"])


def read_ubx(path: str | Path, options: UbxOptions | None = None, **overrides) -> GnssFixes:
    """Read the NAV-PVT (or NAV-SOL) epochs of a UBX log into :class:`.GnssFixes` (GPST Unix seconds); skips are
    logged."""
    opt = dataclasses.replace(options or UbxOptions(), **overrides)
    fixes, rep = load_ubx(path, opt)
    rep.log()
    return fixes


_PVT_FIELDS = ("iTOW", "year", "month", "day", "hour", "min", "second", "nano", "validDate", "validTime",
               "fullyResolved", "fixType", "gnssFixOk", "diffSoln", "carrSoln", "numSV", "lon", "lat", "height",
               "hAcc", "vAcc", "velN", "velE", "velD", "sAcc", "invalidLlh")


def _pvt_row(msg) -> dict:
    return {k: (getattr(msg, k) if k != "invalidLlh" else getattr(msg, k, 0)) for k in _PVT_FIELDS}


_SOL_FIELDS = ("iTOW", "fTOW", "week", "gpsFix", "gpsfixOK", "diffSoln", "wknSet", "towSet", "numSV")


def _sol_invalid_reason(r: dict) -> str:
    if not (r["wknSet"] and r["towSet"]):
        return "epochs without a valid GPS week/time (wknSet, towSet)"
    if not r["gpsfixOK"] or r["gpsFix"] not in (3, 4):
        return f"epochs without a 3-D fix (gpsFix {r['gpsFix']}, gpsfixOK {r['gpsfixOK']})"
    if r["pAcc"] <= 0:
        return "epochs with a zero accuracy estimate"
    return ""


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
