"""Writing raw GNSS as RINEX 3.04: observation files from :class:`~skinav_graph.data.observations.GnssObservations`
(text written here, following the RINEX 3.04 format description) and navigation files from a pyrtklib5 ``nav_t``
(header and records written by pyrtklib5, RTKLIB demo5).

Observation files carry, per satellite signal, the pseudorange C (m, F14.3: 1 mm), the carrier phase L (cycles,
0.001 cycle), the Doppler D (Hz, 0.001 Hz; D = −range rate / λ) and the C/N0 S (dB-Hz), with the loss-of-lock
indicator of the carrier: bit 0 where the row's lock restarted (a new arc or a cycle slip: ``lock_s == 0``), bit 1
where the row is flagged otherwise (an unresolved half cycle). Epoch time tags are the rows' ``t_s`` (receiver
clock, GPS time). Only what a reader of such a file gets back is written: the satellite side of the rows is
recomputed from the navigation file.
"""
from __future__ import annotations

import datetime as _dt
import math
import os
import tempfile
from pathlib import Path

import numpy as np
import pyrtklib5 as _rtk

from ..data.observations import GnssObservations
from ..nav.satellites import sat_id

_GPST0 = _dt.datetime(1970, 1, 1)
_SYSTEM_ORDER = ("G", "R", "E", "C", "J")


def _label(text: str, label: str) -> str:
    return f"{text[:60]:<60}{label}"


def _calendar(t_gpst_unix_s: float) -> tuple[int, int, int, int, int, float]:
    whole = math.floor(t_gpst_unix_s + 5e-8)           # the 0.1 µs the epoch line holds
    when = _GPST0 + _dt.timedelta(seconds=whole)
    return when.year, when.month, when.day, when.hour, when.minute, when.second + (t_gpst_unix_s - whole)


def _num(x: float) -> str:
    return f"{x:14.3f}" if np.isfinite(x) else " " * 14


def format_rinex_obs(obs: GnssObservations, *, marker: str = "SIMULATED", approx_ecef_m=None,
                     comments: tuple[str, ...] = (), program: str = "skinav_graph", date: str = "") -> str:
    """RINEX 3.04 observation file text of ``obs`` (see the module doc). ``date`` ('YYYYMMDD HHMMSS') goes into
    the program line (the file's first epoch if empty), so that the same rows always give the same bytes."""
    systems = [s for s in _SYSTEM_ORDER if s in obs.systems]
    signals = {s: sorted(np.unique(obs.signal[obs.system == s]).tolist()) for s in systems}
    types = {s: [f"{k}{sig}" for sig in signals[s] for k in "CLDS"] for s in systems}
    t_ep, start, stop = obs.epochs()
    y, mo, d, h, mi, sec = _calendar(float(t_ep[0])) if len(t_ep) else (1980, 1, 6, 0, 0, 0.0)
    if not date:
        date = f"{y:04d}{mo:02d}{d:02d} {h:02d}{mi:02d}{int(sec):02d}"
    head = [_label(f"{3.04:9.2f}{'':11}{'OBSERVATION DATA':<20}{'M' if len(systems) > 1 else systems[0]:<20}",
                   "RINEX VERSION / TYPE"),
            _label(f"{program:<20}{'':<20}{date + ' GPS':<20}", "PGM / RUN BY / DATE")]
    head += [_label(c, "COMMENT") for c in comments]
    head += [_label(marker, "MARKER NAME"), _label("NON_GEODETIC", "MARKER TYPE"),
             _label(f"{'':<20}{'':<40}", "OBSERVER / AGENCY"), _label(f"{'':<20}{'':<20}{'':<20}", "REC # / TYPE / VERS"),
             _label(f"{'':<20}{'':<20}", "ANT # / TYPE")]
    xyz = np.zeros(3) if approx_ecef_m is None else np.asarray(approx_ecef_m, float)
    head += [_label(f"{xyz[0]:14.4f}{xyz[1]:14.4f}{xyz[2]:14.4f}", "APPROX POSITION XYZ"),
             _label(f"{0.0:14.4f}{0.0:14.4f}{0.0:14.4f}", "ANTENNA: DELTA H/E/N")]
    for s in systems:
        codes = types[s]
        for i in range(0, len(codes), 13):
            first = f"{s}  {len(codes):3d}" if i == 0 else " " * 6
            head.append(_label(first + "".join(f" {c}" for c in codes[i:i + 13]), "SYS / # / OBS TYPES"))
    head.append(_label("DBHZ", "SIGNAL STRENGTH UNIT"))
    if len(t_ep) > 1:
        head.append(_label(f"{float(np.median(np.diff(t_ep))):10.3f}", "INTERVAL"))
    for tt, label in ((t_ep[0], "TIME OF FIRST OBS"), (t_ep[-1], "TIME OF LAST OBS")) if len(t_ep) else ():
        y, mo, d, h, mi, sec = _calendar(float(tt))
        head.append(_label(f"{y:6d}{mo:6d}{d:6d}{h:6d}{mi:6d}{sec:13.7f}{'':5}GPS", label))
    for s in systems:
        for sig in signals[s]:
            head.append(_label(f"{s} L{sig} {0.0:8.5f}", "SYS / PHASE SHIFT"))
    head += [_label(f"{0:3d}", "GLONASS SLOT / FRQ #"), _label("", "GLONASS COD/PHS/BIS"), _label("", "END OF HEADER")]

    cycles = obs.cycles
    doppler = -obs.range_rate_mps / obs.wavelength_m
    lli = np.where(obs.slip & (obs.lock_s == 0.0), 1, np.where(obs.slip, 2, 0))
    body = []
    sys_rank = {s: i for i, s in enumerate(_SYSTEM_ORDER)}
    for e, (a, b) in enumerate(zip(start.tolist(), stop.tolist())):
        rows = np.arange(a, b)
        sats = sorted(set(obs.sat[a:b].tolist()), key=lambda x: (sys_rank[x[0]], x))
        y, mo, d, h, mi, sec = _calendar(float(t_ep[e]))
        body.append(f"> {y:4d} {mo:02d} {d:02d} {h:02d} {mi:02d}{sec:11.7f}  0{len(sats):3d}")
        for sid in sats:
            mine = rows[obs.sat[a:b] == sid]
            by_sig = {str(obs.signal[i]): i for i in mine.tolist()}
            fields = []
            for code in types[sid[0]]:
                i = by_sig.get(code[1:])
                if i is None:
                    fields.append(" " * 16)
                    continue
                kind = code[0]
                if kind == "C":
                    fields.append(_num(obs.pseudorange_m[i]) + "  ")
                elif kind == "L":
                    flag = str(int(lli[i])) if lli[i] and np.isfinite(cycles[i]) else " "
                    fields.append(_num(cycles[i]) + flag + " ")
                elif kind == "D":
                    fields.append(_num(doppler[i]) + "  ")
                else:
                    fields.append(_num(obs.cn0_dbhz[i]) + "  ")
            body.append((sid + "".join(fields)).rstrip())
    return "\n".join(head + body) + "\n"


def write_rinex_nav(path: str | Path, nav, comments: tuple[str, ...] = (), date: str = "") -> None:
    """RINEX 3.04 navigation file of the GPS/Galileo/BeiDou ephemerides of a pyrtklib5 ``nav_t`` (pyrtklib5
    writes header and records); the program line gets ``program skinav_graph`` and ``date`` ('YYYYMMDD HHMMSS',
    GPS), the COMMENT lines are ``comments``, so that the same ephemerides always give the same bytes."""
    opt = _rtk.rnxopt_t()
    opt.rnxver = 304
    opt.navsys = _rtk.SYS_GPS | _rtk.SYS_GAL | _rtk.SYS_CMP
    opt.outiono = 1
    fd, tmp = tempfile.mkstemp(suffix=".nav")
    os.close(fd)
    try:
        fw = _rtk.FileWrapper(tmp, "w")
        _rtk.outrnxnavh(fw, opt, nav)
        for i in range(int(nav.n)):
            if sat_id(nav.eph[i].sat)[:1] in ("G", "E", "C"):
                _rtk.outrnxnavb(fw, opt, nav.eph[i])
        del fw                                    # closes the C FILE
        text = Path(tmp).read_text(encoding="ascii")
    finally:
        os.unlink(tmp)
    out = []
    for ln in text.splitlines():
        label = ln[60:].rstrip()
        if label == "PGM / RUN BY / DATE":
            out.append(_label(f"{'skinav_graph':<20}{'':<20}{date + ' GPS':<20}", label))
            out.extend(_label(c, "COMMENT") for c in comments)
        elif label != "COMMENT":
            out.append(ln)
    Path(path).write_text("\n".join(out) + "\n", encoding="ascii")


__all__ = ["format_rinex_obs", "write_rinex_nav"]
