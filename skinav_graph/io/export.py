"""Trajectory exports: CSV (every sample, with 1-sigma columns), GPX 1.1 and KML (for maps and Google Earth).

Each writer takes the :class:`~skinav_graph.data.Trajectory` (run time ``t_s`` and n-frame states), the run's
:class:`~skinav_graph.earth.LocalFrame` and ``epoch_gpst_unix_s``, the absolute GPST Unix time of run time 0, and
writes its file atomically (:func:`skinav_graph.io.atomic.atomic_write_text`).

Heights: the trajectory's heights are ellipsoidal (WGS-84). GPX ``ele`` and KML ``absolute`` altitudes are read
by most tools as heights above mean sea level; pass ``geoid_separation_m`` (the undulation N at the site, e.g.
the geoid separation a receiver writes in GGA) to write h − N instead. The CSV always has the ellipsoidal h.

Attitude sigmas: ``cov_nav`` holds the attitude error φ_n (R_true = Exp(φ_n) R_est). For Z-Y-X Euler angles
φ_n = E·δ(roll, pitch, heading) with E = [R_z(ψ)R_y(θ)e₁, R_z(ψ)e₂, e₃], so the Euler covariance is
E⁻¹ Σ_φ E⁻ᵀ (singular at ±90° pitch, where roll and heading are not separable; σ are then NaN).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import escape

import numpy as np

from ..data import Gates, Trajectory
from ..earth import LocalFrame
from ..errors import DataError, InputFileError
from ..rotations import wrap_angle
from ..settings import setting
from . import timesys
from ._common import read_lines
from .atomic import atomic_write_text

GPX_NS = "http://www.topografix.com/GPX/1/1"
GPXTPX_NS = "http://www.garmin.com/xmlschemas/TrackPointExtension/v2"
KML_NS = "http://www.opengis.net/kml/2.2"
GX_NS = "http://www.google.com/kml/ext/2.2"


@dataclass(frozen=True)
class ExportSettings:
    """Which trajectory files to write (``outputs.export``)."""

    csv: bool = setting(True, doc="write <name>.csv with every sample and 1-sigma columns")
    gpx: bool = setting(True, doc="write <name>.gpx (GPX 1.1 track)")
    kml: bool = setting(True, doc="write <name>.kml (gx:Track, plus gate placemarks)")
    rate_hz: float = setting(10.0, doc="GPX/KML point rate (decimated from the solution; 0 = every sample)",
                             unit="Hz", range=(0.0, None))
    geoid_separation_m: float = setting(0.0, doc="geoid undulation N at the site: GPX/KML heights are written as "
                                                 "h − N (above the geoid, as map tools expect)", unit="m")
    kml_linestring: bool = setting(False, doc="KML: also add a plain LineString (for tools without gx:Track)")


def euler_sigma_rad(traj: Trajectory) -> np.ndarray | None:
    """(N, 3) 1-sigma of roll, pitch, heading (rad) from the φ_n block of ``cov_nav``, or None."""
    if traj.cov_nav is None:
        return None
    rph = traj.euler_rad
    sy, cy = np.sin(rph[:, 2]), np.cos(rph[:, 2])       # heading ψ
    sp, cp = np.sin(rph[:, 1]), np.cos(rph[:, 1])       # pitch θ
    n = len(traj)
    E = np.zeros((n, 3, 3))
    E[:, :, 0] = np.column_stack([cy * cp, sy * cp, -sp])   # R_z(ψ) R_y(θ) e1
    E[:, :, 1] = np.column_stack([-sy, cy, np.zeros(n)])    # R_z(ψ) e2
    E[:, 2, 2] = 1.0                                        # e3
    out = np.full((n, 3), np.nan)
    ok = np.abs(cp) > 1e-6
    if ok.any():
        Einv = np.linalg.inv(E[ok])
        P = Einv @ traj.cov_nav[ok][:, 6:9, 6:9] @ np.swapaxes(Einv, 1, 2)
        out[ok] = np.sqrt(np.maximum(np.diagonal(P, axis1=1, axis2=2), 0.0))
    return out


def _columns(traj: Trajectory, frame: LocalFrame, epoch_gpst_unix_s: float) -> list[tuple[str, np.ndarray, int]]:
    """(name, values, decimals) of every CSV column but the UTC string."""
    lat, lon, h = frame.to_geodetic(traj.pos_n)
    v = traj.vel_n
    rph = np.degrees(traj.euler_rad)
    heading = np.degrees(wrap_angle(traj.euler_rad[:, 2])) % 360.0
    cols = [("t_run_s", traj.t_s, 6), ("gpst_unix_s", traj.t_s + epoch_gpst_unix_s, 6),
            ("lat_deg", np.asarray(lat), 9), ("lon_deg", np.asarray(lon), 9), ("h_m", np.asarray(h), 4),
            ("e_m", traj.pos_n[:, 1], 4), ("n_m", traj.pos_n[:, 0], 4), ("u_m", -traj.pos_n[:, 2], 4),
            ("vn_mps", v[:, 0], 4), ("ve_mps", v[:, 1], 4), ("vd_mps", v[:, 2], 4),
            ("speed_mps", np.linalg.norm(v, axis=1), 4), ("ground_speed_mps", np.hypot(v[:, 0], v[:, 1]), 4),
            ("roll_deg", rph[:, 0], 4), ("pitch_deg", rph[:, 1], 4), ("heading_deg", heading, 4)]
    s = traj.sigma_nav
    if s is not None:
        se = np.degrees(euler_sigma_rad(traj))
        cols += [("sigma_n_m", s[:, 0], 5), ("sigma_e_m", s[:, 1], 5), ("sigma_d_m", s[:, 2], 5),
                 ("sigma_vn_mps", s[:, 3], 5), ("sigma_ve_mps", s[:, 4], 5), ("sigma_vd_mps", s[:, 5], 5),
                 ("sigma_roll_deg", se[:, 0], 5), ("sigma_pitch_deg", se[:, 1], 5),
                 ("sigma_heading_deg", se[:, 2], 5)]
    return cols


def write_trajectory_csv(path: str | Path, traj: Trajectory, frame: LocalFrame, epoch_gpst_unix_s: float) -> Path:
    """Every sample: run and GPST time, UTC ISO time, lat/lon/h, E/N/U in the n frame, vN/vE/vD, speeds,
    roll/pitch/heading (deg, heading in [0, 360)) and, with a covariance, the 1-sigma columns."""
    path = Path(path)
    cols = _columns(traj, frame, epoch_gpst_unix_s)
    utc = timesys.iso_utc_from_gpst_unix(traj.t_s + epoch_gpst_unix_s, decimals=3)
    names = [cols[0][0], cols[1][0], "utc_iso"] + [c[0] for c in cols[2:]]
    # One %-format per row (not per value): ~10x faster than formatting every number on its own.
    fmt = ",".join([f"%.{cols[0][2]}f", f"%.{cols[1][2]}f", "%s"] + [f"%.{d}f" for _, _, d in cols[2:]])
    values = [cols[0][1].tolist(), cols[1][1].tolist(), utc] + [np.asarray(v, float).tolist() for _, v, _ in cols[2:]]
    header = [f"# skinav_graph trajectory; n frame: NED at lat0_deg={frame.lat0_deg!r} lon0_deg={frame.lon0_deg!r} "
              f"h0_m={frame.h0_m!r} (WGS-84 ellipsoidal); run time 0 = GPST Unix {epoch_gpst_unix_s!r} s",
              ",".join(names)]
    body = [fmt % row for row in zip(*values)]
    atomic_write_text(path, "\n".join(header + body) + "\n")
    return path


def read_trajectory_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Columns of a file written by :func:`write_trajectory_csv` (``utc_iso`` as a string array)."""
    lines = [ln for ln in read_lines(path) if ln.strip() and not ln.startswith("#")]
    if len(lines) < 2:
        raise InputFileError(path, "no trajectory rows")
    names = lines[0].split(",")
    rows = [ln.split(",") for ln in lines[1:]]
    out: dict[str, np.ndarray] = {}
    for j, name in enumerate(names):
        col = [r[j] for r in rows]
        out[name] = np.array(col) if name == "utc_iso" else np.array(col, float)
    return out


def decimate_indices(t_s: np.ndarray, rate_hz: float) -> np.ndarray:
    """Indices of the first sample in each 1/rate_hz bin from the first sample (all samples if rate_hz <= 0)."""
    t = np.asarray(t_s, float)
    if rate_hz <= 0 or len(t) == 0:
        return np.arange(len(t))
    bins = np.floor((t - t[0]) * rate_hz + 1e-9).astype(np.int64)
    return np.flatnonzero(np.concatenate([[True], np.diff(bins) > 0]))


def _geodetic(traj: Trajectory, frame: LocalFrame, idx: np.ndarray, geoid_separation_m: float):
    lat, lon, h = frame.to_geodetic(traj.pos_n[idx])
    return np.atleast_1d(lat), np.atleast_1d(lon), np.atleast_1d(h) - geoid_separation_m


def write_gpx(path: str | Path, traj: Trajectory, frame: LocalFrame, epoch_gpst_unix_s: float, *,
              rate_hz: float = 10.0, name: str = "skinav_graph", geoid_separation_m: float = 0.0) -> Path:
    """A GPX 1.1 track: ``ele``, UTC ``time``, and ground speed (m/s) and course (deg) in the Garmin
    TrackPointExtension v2, decimated to ``rate_hz`` (0 = every sample)."""
    path = Path(path)
    idx = decimate_indices(traj.t_s, rate_hz)
    lat, lon, ele = _geodetic(traj, frame, idx, geoid_separation_m)
    v = traj.vel_n[idx]
    speed = np.hypot(v[:, 0], v[:, 1])
    course = np.degrees(np.arctan2(v[:, 1], v[:, 0])) % 360.0
    times = timesys.iso_utc_from_gpst_unix(traj.t_s[idx] + epoch_gpst_unix_s, decimals=3)
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           f'<gpx version="1.1" creator="skinav_graph" xmlns="{GPX_NS}" xmlns:gpxtpx="{GPXTPX_NS}" '
           'xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" '
           f'xsi:schemaLocation="{GPX_NS} http://www.topografix.com/GPX/1/1/gpx.xsd">',
           f"  <metadata><name>{escape(name)}</name><time>{times[0]}</time></metadata>",
           f"  <trk><name>{escape(name)}</name><trkseg>"]
    for k in range(len(idx)):
        out.append(f'    <trkpt lat="{lat[k]:.9f}" lon="{lon[k]:.9f}"><ele>{ele[k]:.3f}</ele><time>{times[k]}</time>'
                   f"<extensions><gpxtpx:TrackPointExtension><gpxtpx:speed>{speed[k]:.3f}</gpxtpx:speed>"
                   f"<gpxtpx:course>{course[k]:.2f}</gpxtpx:course></gpxtpx:TrackPointExtension></extensions></trkpt>")
    out += ["  </trkseg></trk>", "</gpx>"]
    atomic_write_text(path, "\n".join(out) + "\n")
    return path


def write_kml(path: str | Path, traj: Trajectory, frame: LocalFrame, epoch_gpst_unix_s: float, *,
              rate_hz: float = 10.0, name: str = "skinav_graph", gates: Gates | None = None,
              geoid_separation_m: float = 0.0, linestring: bool = False) -> Path:
    """A KML document: a time-stamped ``gx:Track`` with ``altitudeMode`` absolute, optionally a LineString, and one
    placemark per gate."""
    path = Path(path)
    idx = decimate_indices(traj.t_s, rate_hz)
    lat, lon, alt = _geodetic(traj, frame, idx, geoid_separation_m)
    times = timesys.iso_utc_from_gpst_unix(traj.t_s[idx] + epoch_gpst_unix_s, decimals=3)
    out = ['<?xml version="1.0" encoding="UTF-8"?>', f'<kml xmlns="{KML_NS}" xmlns:gx="{GX_NS}">', "<Document>",
           f"  <name>{escape(name)}</name>",
           '  <Style id="track"><LineStyle><color>ff0000ff</color><width>3</width></LineStyle></Style>',
           f"  <Placemark><name>{escape(name)} track</name><styleUrl>#track</styleUrl>",
           "    <gx:Track><altitudeMode>absolute</altitudeMode>"]
    out += [f"      <when>{w}</when>" for w in times]
    out += [f"      <gx:coord>{lon[k]:.9f} {lat[k]:.9f} {alt[k]:.3f}</gx:coord>" for k in range(len(idx))]
    out += ["    </gx:Track>", "  </Placemark>"]
    if linestring:
        coords = " ".join(f"{lon[k]:.9f},{lat[k]:.9f},{alt[k]:.3f}" for k in range(len(idx)))
        out += [f"  <Placemark><name>{escape(name)} line</name><styleUrl>#track</styleUrl>",
                f"    <LineString><altitudeMode>absolute</altitudeMode><coordinates>{coords}</coordinates>"
                "</LineString>", "  </Placemark>"]
    if gates is not None and len(gates):
        glat, glon, gh = frame.to_geodetic(gates.pos_n)
        glat, glon, gh = np.atleast_1d(glat), np.atleast_1d(glon), np.atleast_1d(gh) - geoid_separation_m
        out.append("  <Folder><name>Gates</name>")
        for k, gname in enumerate(gates.names):
            out.append(f"    <Placemark><name>{escape(gname)}</name><Point><altitudeMode>absolute</altitudeMode>"
                       f"<coordinates>{glon[k]:.9f},{glat[k]:.9f},{gh[k]:.3f}</coordinates></Point></Placemark>")
        out.append("  </Folder>")
    out += ["</Document>", "</kml>"]
    atomic_write_text(path, "\n".join(out) + "\n")
    return path


def write_exports(folder: str | Path, name: str, traj: Trajectory, frame: LocalFrame, epoch_gpst_unix_s: float,
                  settings: ExportSettings | None = None, gates: Gates | None = None) -> list[Path]:
    """Write the files ``settings`` asks for as ``folder/<name>.csv|.gpx|.kml``; returns their paths."""
    s = settings or ExportSettings()
    if not math.isfinite(epoch_gpst_unix_s) or epoch_gpst_unix_s < timesys.GPS_EPOCH_UNIX_S:
        raise DataError(f"epoch_gpst_unix_s {epoch_gpst_unix_s!r} is not an absolute GPST Unix time")
    folder = Path(folder)
    written = []
    if s.csv:
        written.append(write_trajectory_csv(folder / f"{name}.csv", traj, frame, epoch_gpst_unix_s))
    if s.gpx:
        written.append(write_gpx(folder / f"{name}.gpx", traj, frame, epoch_gpst_unix_s, rate_hz=s.rate_hz, name=name,
                                 geoid_separation_m=s.geoid_separation_m))
    if s.kml:
        written.append(write_kml(folder / f"{name}.kml", traj, frame, epoch_gpst_unix_s, rate_hz=s.rate_hz, name=name,
                                 gates=gates, geoid_separation_m=s.geoid_separation_m, linestring=s.kml_linestring))
    return written


EXPORT_KINDS = ("csv", "gpx", "kml")


def write_export(kind: str, path: str | Path, traj: Trajectory, run, settings: ExportSettings | None = None) -> Path:
    """One export of ``traj`` for the pipeline: ``kind`` csv, gpx or kml, with the frame, epoch and gates of
    ``run`` (a :class:`~skinav_graph.data.Run` whose ``epoch_gpst_unix_s`` is set)."""
    s = settings or ExportSettings()
    epoch = getattr(run, "epoch_gpst_unix_s", None)
    if epoch is None or not math.isfinite(epoch) or epoch < timesys.GPS_EPOCH_UNIX_S:
        raise DataError(f"export {kind}: the run has no absolute epoch (epoch_gpst_unix_s = {epoch!r}); exports "
                        "need GPS time")
    if kind == "csv":
        return write_trajectory_csv(path, traj, run.frame, epoch)
    if kind == "gpx":
        return write_gpx(path, traj, run.frame, epoch, rate_hz=s.rate_hz, name=run.name,
                         geoid_separation_m=s.geoid_separation_m)
    if kind == "kml":
        return write_kml(path, traj, run.frame, epoch, rate_hz=s.rate_hz, name=run.name, gates=run.gates,
                         geoid_separation_m=s.geoid_separation_m, linestring=s.kml_linestring)
    raise DataError(f"unknown export kind {kind!r}; expected one of {', '.join(EXPORT_KINDS)}")
