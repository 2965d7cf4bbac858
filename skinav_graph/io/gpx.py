"""GPX tracks as phone apps export them -> :class:`~skinav_graph.data.samples.GnssFixes` (GPST Unix seconds).

Parsed with gpxpy (GPX 1.0 and 1.1). Per point: latitude, longitude, UTC ``<time>`` (converted to GPS time
with the leap seconds), the height from ``<ele>`` — or from ``<geoidheight>`` for apps that put the elevation
there (SkiApp PRO; option ``elevation``) — and, where given, the dilution of precision (``<pdop>``, else
``<hdop>``/``<vdop>``) for the sigmas. Speed and course come from GPX 1.0 ``<speed>``/``<course>``, the Garmin
TrackPointExtension (``speed``, ``course``), or the non-standard ``<speedMetric>``/``<courseDeg>`` children
that some apps write directly inside ``<trkpt>``; gpxpy does not keep those, so a second pass with the standard
library's ElementTree reads them. Each track's ``<name>``, ``<type>`` and point range are kept: a labelled
day (the app's own segmentation) can be compared with ours.

Heights in GPX are above sea level: ``geoid_separation_m`` (N) makes them ellipsoidal (h = H + N). A point
that repeats the previous one exactly (same time and position, as apps write at track boundaries) is dropped
and counted; any other non-increasing time raises, naming the track and point.
"""
from __future__ import annotations

import io
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..data.samples import GnssFixes
from ..core.errors import DataError, InputFileError
from ..core.settings import setting
from ._common import ReadReport, read_bytes, require
from .timesys import gpst_unix_from_unix_utc


@dataclass(frozen=True)
class GpxOptions:
    elevation: str = setting("auto", choices=("auto", "ele", "geoidheight"),
                             doc="height element: ele, geoidheight (SkiApp PRO writes the elevation there), or auto "
                                 "(ele where present, else geoidheight)")
    geoid_separation_m: float = setting(0.0, unit="m", range=(-150.0, 150.0),
                                        doc="geoid undulation N added to every height (GPX heights are above sea level)")
    uere_m: float = setting(3.0, unit="m", range=(0.01, 100.0),
                            doc="range error of a phone fix: sigma = DOP x UERE (horizontal per axis / sqrt 2)")
    default_sigma_m: float = setting(5.0, unit="m", range=(0.01, 1000.0),
                                     doc="horizontal 1-sigma of points without a DOP (vertical: 1.7 x this)")
    sigma_speed_mps: float = setting(0.3, unit="m/s", range=(0.0, 100.0), open_low=True,
                                     doc="1-sigma of each horizontal velocity component from speed and course")


@dataclass(frozen=True)
class GpxTrackInfo:
    """One ``<trk>``: its name, number and type (the app's label) and its points ``[i0, i1)`` in the fixes."""

    name: str
    number: int | None
    type: str
    i0: int
    i1: int


@dataclass(frozen=True, eq=False)
class GpxRecording:
    fixes: GnssFixes               # absolute GPST Unix seconds
    speed_mps: np.ndarray | None   # (N,) receiver (Doppler) speed over ground, where the file has it for every point
    tracks: tuple[GpxTrackInfo, ...]
    report: ReadReport


_TRACKPOINT_EXT = ("speed", "course")


def _local(tag: str) -> str:
    return tag.rsplit("}", 1)[-1]


def _extra_fields(data: bytes, path: Path) -> list[dict]:
    """Per ``<trkpt>`` in document order: speed and course children that gpxpy drops (non-standard or in extensions)."""
    out = []
    try:
        for _, el in ET.iterparse(io.BytesIO(data), events=("end",)):
            if _local(el.tag) != "trkpt":
                continue
            d = {}
            for child in el.iter():
                name = _local(child.tag)
                if name in ("speedMetric", "speed") and child.text:
                    d.setdefault("speed", child.text)
                elif name in ("courseDeg", "course") and child.text:
                    d.setdefault("course", child.text)
            out.append(d)
            el.clear()
    except ET.ParseError as err:
        raise InputFileError(path, f"not valid XML: {err}", line=err.position[0]) from None
    return out


def read_gpx(path: str | Path, options: GpxOptions | None = None) -> GpxRecording:
    path = Path(path)
    o = options or GpxOptions()
    gpxpy = require("gpxpy", "gpx")
    data = read_bytes(path)
    try:
        doc = gpxpy.parse(data.decode("utf-8"))
    except UnicodeDecodeError as err:
        raise InputFileError(path, f"not UTF-8 text: {err}") from None
    except Exception as err:           # gpxpy raises GPXException / GPXXMLSyntaxException with the parser's words
        raise InputFileError(path, f"not a readable GPX file: {err}") from None
    extras = _extra_fields(data, path)
    report = ReadReport(str(path))
    rows, tracks, k = [], [], 0
    for ti, trk in enumerate(doc.tracks):
        i0 = len(rows)
        for seg in trk.segments:
            for pi, p in enumerate(seg.points):
                ex = extras[k] if k < len(extras) else {}
                k += 1
                report.records += 1
                where = f"track {ti + 1} ({trk.name or 'unnamed'}), point {pi + 1}"
                if p.time is None:
                    raise InputFileError(path, f"{where}: no <time>")
                if p.time.tzinfo is None:
                    raise InputFileError(path, f"{where}: <time> {p.time.isoformat()} has no time zone (expected UTC, 'Z')")
                h = p.elevation if o.elevation == "ele" or (o.elevation == "auto" and p.elevation is not None) \
                    else p.geoid_height
                if h is None:
                    raise InputFileError(path, f"{where}: no height (<ele> or <geoidheight>; see the elevation option)")
                speed = p.speed if p.speed is not None else _num(ex.get("speed"), path, where, "speed")
                course = p.course if p.course is not None else _num(ex.get("course"), path, where, "course")
                dop = p.position_dilution or p.horizontal_dilution
                rows.append((p.time.timestamp(), p.latitude, p.longitude, h + o.geoid_separation_m,
                             np.nan if dop is None else float(dop), np.nan if speed is None else float(speed),
                             np.nan if course is None else float(course), (ti, pi)))
        tracks.append([trk.name or "", trk.number, trk.type or "", i0, len(rows)])
    if not rows:
        raise InputFileError(path, "no track points (<trkpt>)")
    keep = [0]
    for i in range(1, len(rows)):
        a, b = rows[keep[-1]], rows[i]
        if b[0] > a[0]:
            keep.append(i)
        elif b[0] == a[0] and b[1:4] == a[1:4]:
            report.skip("repeated points")
        else:
            ti, pi = b[7]
            raise InputFileError(path, f"track {ti + 1}, point {pi + 1}: time {_iso(b[0])} is not after the "
                                       f"previous point's {_iso(a[0])}; times must increase")
    new_index = np.searchsorted(np.array(keep), np.arange(len(rows) + 1))
    infos = tuple(GpxTrackInfo(n, num, typ, int(new_index[i0]), int(new_index[i1])) for n, num, typ, i0, i1 in tracks)
    arr = np.array([r[:7] for r in rows], float)[keep]
    t_unix, lat, lon, h, dop, speed, course = arr.T
    sig_h = np.where(np.isfinite(dop), dop * o.uere_m / np.sqrt(2.0), o.default_sigma_m)
    sigma = np.column_stack([sig_h, sig_h, 1.7 * np.sqrt(2.0) * sig_h])
    vel = svel = None
    have = np.isfinite(speed) & np.isfinite(course)
    if have.any():
        c = np.radians(course)
        vel = np.column_stack([speed * np.cos(c), speed * np.sin(c), np.full(len(speed), np.nan)])
        vel[~have] = np.nan
        svel = np.where(np.isfinite(vel), o.sigma_speed_mps, np.nan)
    try:
        fixes = GnssFixes(gpst_unix_from_unix_utc(t_unix), lat, lon, h, sigma, np.full(len(lat), 5),
                          vel, svel)
    except DataError as err:
        raise InputFileError(path, str(err)) from None
    report.used = len(fixes)
    return GpxRecording(fixes, speed if np.isfinite(speed).all() else None, infos, report)


def _num(text, path, where, what):
    if text is None:
        return None
    try:
        return float(text)
    except ValueError:
        raise InputFileError(path, f"{where}: cannot read {what} {text!r} as a number") from None


def _iso(t_unix: float) -> str:
    import datetime as _dt
    return _dt.datetime.fromtimestamp(t_unix, _dt.timezone.utc).isoformat().replace("+00:00", "Z")


__all__ = ["GpxOptions", "GpxRecording", "GpxTrackInfo", "read_gpx"]
