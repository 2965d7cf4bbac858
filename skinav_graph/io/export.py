"""Trajectory exports: CSV (every sample, with 1-sigma columns), GPX 1.1 and KML (for maps and Google Earth),
and SRT / WebVTT subtitle tracks (time, speed and split every 0.1 s, for a video of the run).

Each writer takes the :class:`~skinav_graph.data.samples.Trajectory` (run time ``t_s`` and n-frame states), the run's
:class:`~skinav_graph.nav.earth.LocalFrame` and ``epoch_gpst_unix_s``, the absolute GPST Unix time of run time 0, and
writes its file atomically (:func:`skinav_graph.io.atomic.atomic_write_text`).

Heights: the trajectory's heights are ellipsoidal (WGS-84). GPX ``ele`` and KML ``absolute`` altitudes are read
by map tools and watches as heights above mean sea level, so by default they are written above the geoid,
H = h − N with N from EGM2008 (:mod:`skinav_graph.io.geoid`), and every file says so in its description;
``height: ellipsoidal`` writes h, ``geoid_separation_m`` replaces the model by a surveyed local N. The CSV has
both (``h_m`` ellipsoidal, ``h_geoid_m``).

Speeds: ``speed_3d_mps`` is |v| (along the path, what the skier's kinetic energy uses), ``ground_speed_mps`` the
horizontal |v_NE| (what GPX and map tools call speed); GPX carries the ground speed and says so.

Attitude sigmas: ``cov_nav`` holds the attitude error φ_n (R_true = Exp(φ_n) R_est). For Z-Y-X Euler angles
φ_n = E·δ(roll, pitch, heading) with E = [R_z(ψ)R_y(θ)e₁, R_z(ψ)e₂, e₃], so the Euler covariance is
E⁻¹ Σ_φ E⁻ᵀ (singular at ±90° pitch, where roll and heading are not separable; σ are then NaN).

Subtitles: one cue every ``subtitle_interval_s`` over the motion window: the elapsed time since the start (the
first gate crossed, else the motion start), the 3-D speed and the last gate passed with its split. A cue at run
time t is shown at video time t − ``video_offset_s``: the offset is the run time at the first frame of the video
(read it off a frame that shows a known moment, e.g. the start gate).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..data.samples import Gates, Trajectory
from ..nav.earth import LocalFrame
from ..core.errors import DataError, InputFileError
from ..nav.rotations import wrap_angle
from . import timesys
from ._common import read_lines
from .atomic import atomic_write_text
from .export_settings import ExportSettings
from . import geoid

GPX_NS = "http://www.topografix.com/GPX/1/1"
GPXTPX_NS = "http://www.garmin.com/xmlschemas/TrackPointExtension/v2"
KML_NS = "http://www.opengis.net/kml/2.2"
GX_NS = "http://www.google.com/kml/ext/2.2"


@dataclass(frozen=True)
class Heights:
    """What GPX/KML altitudes are: ``values_m`` per point and a ``label`` written into the files."""

    values_m: np.ndarray
    label: str


def export_heights(lat_deg, lon_deg, h_m, settings: ExportSettings) -> Heights:
    """Heights for GPX/KML by ``settings.height`` (module docstring)."""
    h = np.atleast_1d(np.asarray(h_m, float))
    if settings.height == "ellipsoidal":
        return Heights(h, "WGS-84 ellipsoidal height (not above sea level)")
    if settings.geoid_separation_m is not None:
        return Heights(h - settings.geoid_separation_m,
                       f"height above the geoid with the given undulation N = {settings.geoid_separation_m:g} m")
    n = np.atleast_1d(geoid.undulation_m(lat_deg, lon_deg))
    return Heights(h - n, f"height above the {geoid.MODEL_LABEL} (≈ above mean sea level), N = "
                          f"{float(np.median(n)):.2f} m here")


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


def _columns(traj: Trajectory, frame: LocalFrame, epoch_gpst_unix_s: float,
             geoid_height: bool) -> list[tuple[str, np.ndarray, int]]:
    """(name, values, decimals) of every CSV column but the UTC string."""
    lat, lon, h = frame.to_geodetic(traj.pos_n)
    v = traj.vel_n
    rph = np.degrees(traj.euler_rad)
    heading = np.degrees(wrap_angle(traj.euler_rad[:, 2])) % 360.0
    cols = [("t_run_s", traj.t_s, 6), ("gpst_unix_s", traj.t_s + epoch_gpst_unix_s, 6),
            ("lat_deg", np.asarray(lat), 9), ("lon_deg", np.asarray(lon), 9), ("h_m", np.asarray(h), 4)]
    if geoid_height:
        cols.append(("h_geoid_m", np.asarray(h) - geoid.undulation_m(lat, lon), 4))
    cols += [
            ("e_m", traj.pos_n[:, 1], 4), ("n_m", traj.pos_n[:, 0], 4), ("u_m", -traj.pos_n[:, 2], 4),
            ("vn_mps", v[:, 0], 4), ("ve_mps", v[:, 1], 4), ("vd_mps", v[:, 2], 4),
            ("speed_3d_mps", np.linalg.norm(v, axis=1), 4), ("ground_speed_mps", np.hypot(v[:, 0], v[:, 1]), 4),
            ("roll_deg", rph[:, 0], 4), ("pitch_deg", rph[:, 1], 4), ("heading_deg", heading, 4)]
    s = traj.sigma_nav
    if s is not None:
        se = np.degrees(euler_sigma_rad(traj))
        cols += [("sigma_n_m", s[:, 0], 5), ("sigma_e_m", s[:, 1], 5), ("sigma_d_m", s[:, 2], 5),
                 ("sigma_vn_mps", s[:, 3], 5), ("sigma_ve_mps", s[:, 4], 5), ("sigma_vd_mps", s[:, 5], 5),
                 ("sigma_roll_deg", se[:, 0], 5), ("sigma_pitch_deg", se[:, 1], 5),
                 ("sigma_heading_deg", se[:, 2], 5)]
    return cols


def write_trajectory_csv(path: str | Path, traj: Trajectory, frame: LocalFrame, epoch_gpst_unix_s: float, *,
                         geoid_height: bool = True) -> Path:
    """Every sample: run and GPST time, UTC ISO time, lat/lon/h (ellipsoidal) and h_geoid (above EGM2008, with
    ``geoid_height``), E/N/U in the n frame, vN/vE/vD, 3-D and ground speed, roll/pitch/heading (deg, heading in
    [0, 360)) and, with a covariance, the 1-sigma columns."""
    path = Path(path)
    cols = _columns(traj, frame, epoch_gpst_unix_s, geoid_height)
    utc = timesys.iso_utc_from_gpst_unix(traj.t_s + epoch_gpst_unix_s, decimals=3)
    names = [cols[0][0], cols[1][0], "utc_iso"] + [c[0] for c in cols[2:]]
    # One %-format per row (not per value): ~10x faster than formatting every number on its own.
    fmt = ",".join([f"%.{cols[0][2]}f", f"%.{cols[1][2]}f", "%s"] + [f"%.{d}f" for _, _, d in cols[2:]])
    values = [cols[0][1].tolist(), cols[1][1].tolist(), utc] + [np.asarray(v, float).tolist() for _, v, _ in cols[2:]]
    header = [f"# skinav_graph trajectory; n frame: NED at lat0_deg={frame.lat0_deg!r} lon0_deg={frame.lon0_deg!r} "
              f"h0_m={frame.h0_m!r} (WGS-84 ellipsoidal); run time 0 = GPST Unix {epoch_gpst_unix_s!r} s; h_m "
              "ellipsoidal" + (", h_geoid_m above the EGM2008 geoid" if geoid_height else "")
              + "; speed_3d_mps = |v|, ground_speed_mps = horizontal",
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


def _geodetic(traj: Trajectory, frame: LocalFrame, idx: np.ndarray, settings: ExportSettings):
    lat, lon, h = frame.to_geodetic(traj.pos_n[idx])
    lat, lon = np.atleast_1d(lat), np.atleast_1d(lon)
    return lat, lon, export_heights(lat, lon, h, settings)


def write_gpx(path: str | Path, traj: Trajectory, frame: LocalFrame, epoch_gpst_unix_s: float, *,
              name: str = "skinav_graph", settings: ExportSettings | None = None) -> Path:
    """A GPX 1.1 track: ``ele`` (above the geoid by default, said in the description), UTC ``time``, and
    ground speed (m/s) and course (deg) in the Garmin TrackPointExtension v2, decimated to ``rate_hz``."""
    from xml.sax.saxutils import escape      # here: it imports urllib and http (25 ms) for every command
    s = settings or ExportSettings()
    path = Path(path)
    idx = decimate_indices(traj.t_s, s.rate_hz)
    lat, lon, hts = _geodetic(traj, frame, idx, s)
    ele = hts.values_m
    v = traj.vel_n[idx]
    speed = np.hypot(v[:, 0], v[:, 1])
    course = np.degrees(np.arctan2(v[:, 1], v[:, 0])) % 360.0
    times = timesys.iso_utc_from_gpst_unix(traj.t_s[idx] + epoch_gpst_unix_s, decimals=3)
    desc = escape(f"skinav_graph trajectory; ele = {hts.label}; speed = ground speed (horizontal) in m/s; "
                  "time UTC")
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           f'<gpx version="1.1" creator="skinav_graph" xmlns="{GPX_NS}" xmlns:gpxtpx="{GPXTPX_NS}" '
           'xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" '
           f'xsi:schemaLocation="{GPX_NS} http://www.topografix.com/GPX/1/1/gpx.xsd">',
           f"  <metadata><name>{escape(name)}</name><desc>{desc}</desc><time>{times[0]}</time></metadata>",
           f"  <trk><name>{escape(name)}</name><desc>{desc}</desc><trkseg>"]
    for k in range(len(idx)):
        out.append(f'    <trkpt lat="{lat[k]:.9f}" lon="{lon[k]:.9f}"><ele>{ele[k]:.3f}</ele><time>{times[k]}</time>'
                   f"<extensions><gpxtpx:TrackPointExtension><gpxtpx:speed>{speed[k]:.3f}</gpxtpx:speed>"
                   f"<gpxtpx:course>{course[k]:.2f}</gpxtpx:course></gpxtpx:TrackPointExtension></extensions></trkpt>")
    out += ["  </trkseg></trk>", "</gpx>"]
    atomic_write_text(path, "\n".join(out) + "\n")
    return path


def write_kml(path: str | Path, traj: Trajectory, frame: LocalFrame, epoch_gpst_unix_s: float, *,
              name: str = "skinav_graph", gates: Gates | None = None, settings: ExportSettings | None = None) -> Path:
    """A KML document: a time-stamped ``gx:Track`` with ``altitudeMode`` absolute (heights as GPX, said in the
    description), optionally a LineString, and one placemark per gate."""
    from xml.sax.saxutils import escape
    s = settings or ExportSettings()
    path = Path(path)
    idx = decimate_indices(traj.t_s, s.rate_hz)
    lat, lon, hts = _geodetic(traj, frame, idx, s)
    alt = hts.values_m
    times = timesys.iso_utc_from_gpst_unix(traj.t_s[idx] + epoch_gpst_unix_s, decimals=3)
    out = ['<?xml version="1.0" encoding="UTF-8"?>', f'<kml xmlns="{KML_NS}" xmlns:gx="{GX_NS}">', "<Document>",
           f"  <name>{escape(name)}</name>", f"  <description>{escape('altitudes: ' + hts.label)}</description>",
           '  <Style id="track"><LineStyle><color>ff0000ff</color><width>3</width></LineStyle></Style>',
           f"  <Placemark><name>{escape(name)} track</name><styleUrl>#track</styleUrl>",
           "    <gx:Track><altitudeMode>absolute</altitudeMode>"]
    out += [f"      <when>{w}</when>" for w in times]
    out += [f"      <gx:coord>{lon[k]:.9f} {lat[k]:.9f} {alt[k]:.3f}</gx:coord>" for k in range(len(idx))]
    out += ["    </gx:Track>", "  </Placemark>"]
    if s.kml_linestring:
        coords = " ".join(f"{lon[k]:.9f},{lat[k]:.9f},{alt[k]:.3f}" for k in range(len(idx)))
        out += [f"  <Placemark><name>{escape(name)} line</name><styleUrl>#track</styleUrl>",
                f"    <LineString><altitudeMode>absolute</altitudeMode><coordinates>{coords}</coordinates>"
                "</LineString>", "  </Placemark>"]
    if gates is not None and len(gates):
        glat, glon, gh = frame.to_geodetic(gates.pos_n)
        glat, glon = np.atleast_1d(glat), np.atleast_1d(glon)
        gh = export_heights(glat, glon, gh, s).values_m
        out.append("  <Folder><name>Gates</name>")
        for k, gname in enumerate(gates.names):
            out.append(f"    <Placemark><name>{escape(gname)}</name><Point><altitudeMode>absolute</altitudeMode>"
                       f"<coordinates>{glon[k]:.9f},{glat[k]:.9f},{gh[k]:.3f}</coordinates></Point></Placemark>")
        out.append("  </Folder>")
    out += ["</Document>", "</kml>"]
    atomic_write_text(path, "\n".join(out) + "\n")
    return path


# ---- subtitles ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Cue:
    """One subtitle: shown from ``start_s`` to ``end_s`` of video time."""

    start_s: float
    end_s: float
    text: str


def subtitle_cues(traj: Trajectory, *, interval_s: float = 0.1, video_offset_s: float = 0.0,
                  window_s: tuple[float | None, float | None] | None = None,
                  gate_names: tuple[str, ...] = (), gate_t_s: np.ndarray | None = None) -> list[Cue]:
    """Cues every ``interval_s`` of run time inside ``window_s`` (module docstring); those before the first
    video frame are dropped."""
    t0 = traj.t_s[0] if window_s is None or window_s[0] is None else max(window_s[0], traj.t_s[0])
    t1 = traj.t_s[-1] if window_s is None or window_s[1] is None else min(window_s[1], traj.t_s[-1])
    if t1 <= t0:
        raise DataError(f"subtitles: empty window {t0:.2f}–{t1:.2f} s")
    n = int(np.floor((t1 - t0) / interval_s + 1e-9))
    t = t0 + interval_s * np.arange(n)
    speed = np.interp(t, traj.t_s, np.linalg.norm(traj.vel_n, axis=1)) * 3.6
    tg = np.asarray(gate_t_s if gate_t_s is not None else [], float)
    crossed = np.isfinite(tg)
    start = tg[crossed][0] if crossed.any() else t0
    names = [nm for nm, c in zip(gate_names, crossed) if c]
    tg = tg[crossed]
    cues = []
    for k, tk in enumerate(t):
        if tk - video_offset_s < 0.0:
            continue
        lines = [f"{tk - start:+.1f} s   {speed[k]:.1f} km/h (3-D)"]
        j = int(np.searchsorted(tg, tk, side="right")) - 1
        if j >= 0:
            lines.append(f"{names[j]}  {tg[j] - start:.2f} s")
        cues.append(Cue(tk - video_offset_s, tk - video_offset_s + interval_s, "\n".join(lines)))
    return cues


def _stamp(t_s: float, sep: str) -> str:
    ms = int(round(t_s * 1000.0))
    h, rem = divmod(ms, 3_600_000)
    m, rem = divmod(rem, 60_000)
    s, ms = divmod(rem, 1000)
    return f"{h:02d}:{m:02d}:{s:02d}{sep}{ms:03d}"


def write_srt(path: str | Path, cues: list[Cue]) -> Path:
    """SubRip: numbered cues, ``HH:MM:SS,mmm --> HH:MM:SS,mmm``."""
    body = [f"{i}\n{_stamp(c.start_s, ',')} --> {_stamp(c.end_s, ',')}\n{c.text}\n" for i, c in enumerate(cues, 1)]
    atomic_write_text(Path(path), "\n".join(body))
    return Path(path)


def write_vtt(path: str | Path, cues: list[Cue], note: str = "") -> Path:
    """WebVTT: ``WEBVTT`` header (and a NOTE), cues ``HH:MM:SS.mmm --> HH:MM:SS.mmm``."""
    head = "WEBVTT\n\n" + (f"NOTE {note}\n\n" if note else "")
    body = [f"{_stamp(c.start_s, '.')} --> {_stamp(c.end_s, '.')}\n{c.text}\n" for c in cues]
    atomic_write_text(Path(path), head + "\n".join(body))
    return Path(path)


def write_exports(folder: str | Path, name: str, traj: Trajectory, frame: LocalFrame, epoch_gpst_unix_s: float,
                  settings: ExportSettings | None = None, gates: Gates | None = None, *,
                  window_s: tuple[float | None, float | None] | None = None) -> list[Path]:
    """Write the files ``settings`` asks for as ``folder/<name>.csv|.gpx|.kml|.srt|.vtt``; returns their paths.
    ``window_s`` is the motion window the subtitles cover (default the whole trajectory)."""
    s = settings or ExportSettings()
    if not math.isfinite(epoch_gpst_unix_s) or epoch_gpst_unix_s < timesys.GPS_EPOCH_UNIX_S:
        raise DataError(f"epoch_gpst_unix_s {epoch_gpst_unix_s!r} is not an absolute GPST Unix time")
    folder = Path(folder)
    written = []
    if s.csv:
        written.append(write_trajectory_csv(folder / f"{name}.csv", traj, frame, epoch_gpst_unix_s,
                                            geoid_height=s.height == "geoid" and s.geoid_separation_m is None))
    if s.gpx:
        written.append(write_gpx(folder / f"{name}.gpx", traj, frame, epoch_gpst_unix_s, name=name, settings=s))
    if s.kml:
        written.append(write_kml(folder / f"{name}.kml", traj, frame, epoch_gpst_unix_s, name=name, gates=gates,
                                 settings=s))
    if s.subtitles:
        written += write_subtitles(folder, name, traj, s, gates=gates, window_s=window_s)
    return written


def write_subtitles(folder: str | Path, name: str, traj: Trajectory, settings: ExportSettings, *,
                    gates: Gates | None = None, window_s=None) -> list[Path]:
    """``<name>.srt`` and ``<name>.vtt`` with the same cues (:func:`subtitle_cues`)."""
    # lazy import: +21 ms of import time, paid only when this runs
    from ..evaluate.course import gate_splits
    names, tg = (), None
    if gates is not None and len(gates):
        try:
            tg = gate_splits(traj, gates).t_s
            names = gates.names
        except DataError:
            pass
    cues = subtitle_cues(traj, interval_s=settings.subtitle_interval_s, video_offset_s=settings.video_offset_s,
                         window_s=window_s, gate_names=names, gate_t_s=tg)
    folder = Path(folder)
    note = (f"skinav_graph {name}: elapsed time from the start, 3-D speed, last gate and its split; cue time = run "
            f"time - {settings.video_offset_s:g} s (video_offset_s)")
    return [write_srt(folder / f"{name}.srt", cues), write_vtt(folder / f"{name}.vtt", cues, note)]


EXPORT_KINDS = ("csv", "gpx", "kml")


def write_export(kind: str, path: str | Path, traj: Trajectory, run, settings: ExportSettings | None = None) -> Path:
    """One export of ``traj`` for the pipeline: ``kind`` csv, gpx or kml, with the frame, epoch and gates of
    ``run`` (a :class:`~skinav_graph.data.samples.Run` whose ``epoch_gpst_unix_s`` is set)."""
    s = settings or ExportSettings()
    epoch = getattr(run, "epoch_gpst_unix_s", None)
    if epoch is None or not math.isfinite(epoch) or epoch < timesys.GPS_EPOCH_UNIX_S:
        raise DataError(f"export {kind}: the run has no absolute epoch (epoch_gpst_unix_s = {epoch!r}); exports "
                        "need GPS time")
    if kind == "csv":
        return write_trajectory_csv(path, traj, run.frame, epoch,
                                    geoid_height=s.height == "geoid" and s.geoid_separation_m is None)
    if kind == "gpx":
        return write_gpx(path, traj, run.frame, epoch, name=run.name, settings=s)
    if kind == "kml":
        return write_kml(path, traj, run.frame, epoch, name=run.name, gates=run.gates, settings=s)
    raise DataError(f"unknown export kind {kind!r}; expected one of {', '.join(EXPORT_KINDS)}")
