"""Generic CSV readers for GNSS solutions and reference trajectories, driven by a column mapping.

The mappings extend the IMU's table layout (:class:`~skinav_graph.io.csv_imu.CsvLayout`: delimiter, comments,
header, time column with its unit and time system — numbers, ISO 8601 text (``time_unit: iso``), GPS week +
seconds of week (``week``) — relative stamps with ``epoch``, offsets) by the geometry:

Position
    ``position`` names three columns in ``position_frame``: ``geodetic`` (latitude, longitude in ``angle_unit``,
    height in m; ``geoid_separation_m`` N turns heights above the geoid into ellipsoidal ones, h = H + N),
    ``ecef`` (x, y, z, m, WGS-84), or local ``ned`` / ``enu`` coordinates (m) about ``origin`` (lat, lon, h;
    a reference trajectory without ``origin`` is taken to be about the run's origin).
Velocity (optional)
    ``velocity``: three columns in ``velocity_frame`` ``ned``, ``enu`` or ``ecef`` (m/s); empty or NaN fields mean
    no velocity for that row.
Sigmas (GNSS)
    ``sigma``: three columns along the position axes (geodetic: north, east, vertical; ecef: x, y, z, rotated to
    NED and reduced to the diagonal; ned/enu: their axes), or two (horizontal per axis, vertical); without them
    ``sigma_m`` (north, east, down) is used for every fix. **Rule for unusable sigmas**: a row whose position sigma
    is 0, negative, NaN or empty is skipped and counted in the read report (logged); a velocity with such a sigma
    is dropped from its fix. ``sigma_velocity`` / ``sigma_velocity_mps`` likewise.
Attitude (reference)
    ``euler``: roll, pitch, yaw columns (``angle_unit``) composed in ``euler_sequence`` (scipy notation: upper case
    intrinsic, lower case extrinsic; ``ZYX`` = R = Rz(yaw)·Ry(pitch)·Rx(roll), the aerospace convention), or
    ``quaternion``: four columns in ``quaternion_order`` ``wxyz`` or ``xyzw``, mapping body to navigation frame.
    ``attitude_frame`` ``ned`` means a north-east-down navigation frame with a forward-right-down body (this
    program's convention); ``enu`` means east-north-up with a forward-left-up body (ROS REP 103). Attitudes are
    read as local-level at each point and rotated into the run's tangent plane.

Reference trajectories without velocity columns get velocities from the positions by central differences.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..data.samples import QUALITY_SINGLE, GnssFixes, Trajectory
from ..nav.earth import R_en, LocalFrame
from ..core.errors import ConfigError, DataError, InputFileError
from ..core.settings import setting
from ._common import ReadReport
from .textfile import tolerating_cut_line
from .csv_imu import CsvLayout, CsvTiming, _mapping_from_config, _open, _times
from ..nav.rotations import quat_wxyz_from_R

# ENU → NED for vectors, and FRD → FLU for body vectors (x_flu = B x_frd).
_T_NED_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_B_FLU_FRD = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class CsvPositionLayout(CsvLayout):
    """Table layout plus position columns, shared by the GNSS and reference mappings."""

    position: tuple[str, ...] = setting(("lat_deg", "lon_deg", "height_m"), doc="three position columns in "
                                                                               "position_frame")
    position_frame: str = setting("geodetic", doc="what the position columns hold",
                                  choices=("geodetic", "ecef", "ned", "enu"))
    angle_unit: str = setting("deg", doc="unit of latitude/longitude and Euler angles", choices=("deg", "rad"))
    origin: tuple[float, float, float] | None = setting(None, doc="latitude (deg), longitude (deg), ellipsoidal "
                                                                  "height (m) of the local ned/enu coordinates",
                                                        length=3)
    geoid_separation_m: float | None = setting(None, doc="geoid undulation N added to geodetic heights above the "
                                                         "geoid (h = H + N)", unit="m")
    velocity: tuple[str, ...] = setting((), doc="three velocity columns in velocity_frame (optional)")
    velocity_frame: str = setting("ned", doc="frame of the velocity columns", choices=("ned", "enu", "ecef"))

    def _check_position(self) -> None:
        self._check_layout()
        if len(self.position) != 3:
            raise ConfigError(f"expected 3 position columns, got {len(self.position)}", key_path="position")
        if self.velocity and len(self.velocity) != 3:
            raise ConfigError(f"expected 3 velocity columns, got {len(self.velocity)}", key_path="velocity")


@dataclass(frozen=True)
class CsvGnssMapping(CsvPositionLayout):
    """Columns and units of a GNSS solution table (``inputs.gnss.mapping`` for ``format: csv``)."""

    sigma: tuple[str, ...] = setting((), doc="position sigma columns: 3 along the position axes, or 2 "
                                             "(horizontal per axis, vertical)")
    sigma_m: tuple[float, float, float] | None = setting(None, doc="sigmas (north, east, down) for every fix when "
                                                                   "there are no sigma columns", unit="m", length=3)
    sigma_velocity: tuple[str, ...] = setting((), doc="velocity sigma columns (3 along the velocity axes, or 2)")
    sigma_velocity_mps: tuple[float, float, float] | None = setting(None, doc="velocity sigmas (N, E, D) when there "
                                                                              "are no velocity sigma columns",
                                                                    unit="m/s", length=3)
    quality: str = setting("", doc="column of RTKLIB quality flags (1 fix, 2 float, 4 dgps, 5 single)")
    default_quality: int = setting(QUALITY_SINGLE, doc="quality of every fix without a quality column",
                                   range=(1, 6))
    num_sats: str = setting("", doc="column of satellite counts (optional)")

    def __post_init__(self) -> None:
        self._check_position()
        if not self.sigma and self.sigma_m is None:
            raise ConfigError("give sigma columns or sigma_m (the sigmas of every fix): fixes must be weighted",
                              key_path="sigma")
        if self.sigma and len(self.sigma) not in (2, 3):
            raise ConfigError(f"expected 2 or 3 sigma columns, got {len(self.sigma)}", key_path="sigma")
        if self.velocity and not self.sigma_velocity and self.sigma_velocity_mps is None:
            raise ConfigError("velocity needs sigma_velocity columns or sigma_velocity_mps", key_path="velocity")
        for name, v in (("sigma_m", self.sigma_m), ("sigma_velocity_mps", self.sigma_velocity_mps)):
            if v is not None and min(v) <= 0:
                raise ConfigError(f"sigmas must be positive, got {list(v)}", key_path=name)


@dataclass(frozen=True)
class CsvReferenceMapping(CsvPositionLayout):
    """Columns and units of a reference trajectory table (``inputs.reference.mapping`` for ``format: csv``)."""

    euler: tuple[str, ...] = setting((), doc="roll, pitch, yaw columns (angle_unit), composed in euler_sequence")
    euler_sequence: str = setting("ZYX", doc="axis sequence of the Euler angles (scipy: upper case intrinsic, "
                                             "lower case extrinsic); ZYX = Rz(yaw) Ry(pitch) Rx(roll)")
    quaternion: tuple[str, ...] = setting((), doc="four quaternion columns (body to navigation frame)")
    quaternion_order: str = setting("wxyz", doc="order of the quaternion columns", choices=("wxyz", "xyzw"))
    attitude_frame: str = setting("ned", doc="ned: north-east-down with a forward-right-down body; enu: "
                                             "east-north-up with a forward-left-up body (ROS)", choices=("ned", "enu"))

    def __post_init__(self) -> None:
        self._check_position()
        if bool(self.euler) == bool(self.quaternion):
            raise ConfigError("give exactly one of euler (roll, pitch, yaw columns) and quaternion", key_path="euler")
        if self.euler and len(self.euler) != 3:
            raise ConfigError(f"expected 3 Euler columns (roll, pitch, yaw), got {len(self.euler)}", key_path="euler")
        if self.quaternion and len(self.quaternion) != 4:
            raise ConfigError(f"expected 4 quaternion columns, got {len(self.quaternion)}", key_path="quaternion")
        seq = self.euler_sequence
        if len(seq) != 3 or not (seq.isupper() or seq.islower()) or sorted(seq.upper()) != ["X", "Y", "Z"]:
            raise ConfigError(f"expected a sequence of the three axes such as ZYX or zyx, got {seq!r}",
                              key_path="euler_sequence")


def gnss_mapping_from_config(data, key_path: str = "mapping", file: str | None = None) -> CsvGnssMapping:
    """:class:`CsvGnssMapping` from run.yaml (a mapping of fields)."""
    return _mapping_from_config(CsvGnssMapping, {}, data, key_path, file)


def reference_mapping_from_config(data, key_path: str = "mapping", file: str | None = None) -> CsvReferenceMapping:
    """:class:`CsvReferenceMapping` from run.yaml (a mapping of fields)."""
    return _mapping_from_config(CsvReferenceMapping, {}, data, key_path, file)


# ---- geometry ---------------------------------------------------------------------------------------------------
def _geodetic(tab, m: CsvPositionLayout, frame: LocalFrame | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    import pymap3d
    p = tab.numbers([tab.index(c, "position") for c in m.position], list(m.position))
    if m.position_frame == "geodetic":
        lat, lon = (np.degrees(p[:, k]) if m.angle_unit == "rad" else p[:, k] for k in (0, 1))
        bad = (np.abs(lat) > 90) | (np.abs(lon) > 360)
        if bad.any():
            k = int(np.argmax(bad))
            raise InputFileError(tab.path, f"latitude/longitude {p[k, 0]!r}, {p[k, 1]!r} out of range for "
                                           f"angle_unit {m.angle_unit}", line=int(tab.line_no[k]))
        h = p[:, 2] + (m.geoid_separation_m or 0.0)
        return lat, lon, h
    if m.position_frame == "ecef":
        return tuple(np.asarray(v, float) for v in pymap3d.ecef2geodetic(p[:, 0], p[:, 1], p[:, 2]))
    if m.origin is not None:
        o = m.origin
    elif frame is not None:
        o = (frame.lat0_deg, frame.lon0_deg, frame.h0_m)
    else:
        raise InputFileError(tab.path, f"local {m.position_frame} positions need the origin (lat, lon, h) they are "
                                       "relative to: set origin in the mapping", line=tab.header_line)
    f = pymap3d.ned2geodetic if m.position_frame == "ned" else pymap3d.enu2geodetic
    return tuple(np.asarray(v, float) for v in f(p[:, 0], p[:, 1], p[:, 2], *o))


def _to_local_ned(v: np.ndarray, kind: str, lat_deg: np.ndarray, lon_deg: np.ndarray) -> np.ndarray:
    """Vectors given in ``kind`` (ned, enu, ecef) → local-level NED at each point."""
    if kind == "ned":
        return v
    if kind == "enu":
        return v @ _T_NED_ENU.T
    R_ne = np.swapaxes(R_en(np.radians(lat_deg), np.radians(lon_deg)), -1, -2)
    return np.einsum("nij,nj->ni", R_ne, v)


def _sigmas_ned(s: np.ndarray, kind: str, lat_deg, lon_deg) -> np.ndarray:
    """Per-axis sigmas along ``kind`` axes → NED sigmas (ECEF: rotated as a diagonal covariance, diagonal kept)."""
    if s.shape[1] == 2:
        return np.column_stack([s[:, 0], s[:, 0], s[:, 1]])
    if kind in ("geodetic", "ned"):
        return np.abs(s)
    if kind == "enu":
        return np.abs(s[:, [1, 0, 2]])
    R_ne = np.swapaxes(R_en(np.radians(lat_deg), np.radians(lon_deg)), -1, -2)
    cov = np.einsum("nij,nj,nkj->nik", R_ne, s ** 2, R_ne)
    return np.sqrt(np.diagonal(cov, axis1=1, axis2=2))


def _optional(tab, cols) -> np.ndarray:
    return tab.numbers([tab.index(c, "column") for c in cols], list(cols), empty_is_nan=True)


# ---- readers ----------------------------------------------------------------------------------------------------
def load_gnss_csv(path: str | Path, mapping: CsvGnssMapping) -> tuple[GnssFixes, ReadReport]:
    """GNSS fixes (GPST Unix seconds) from a CSV file, and the report of skipped rows (a last line cut mid-write
    is dropped and reported)."""
    return tolerating_cut_line(path, lambda cut: _load_gnss(Path(path), mapping, cut))


def _load_gnss(path: Path, m: CsvGnssMapping, drop_cut_line: bool) -> tuple[GnssFixes, ReadReport]:
    tab, _ = _open(path, m, [(c, "position") for c in m.position], drop_cut_line)
    t, timing = _times(tab, m, "GNSS")
    if not timing.absolute:
        raise InputFileError(path, "GNSS times must be absolute: declare the absolute time of the first row with "
                                   "epoch", line=tab.header_line)
    lat, lon, h = _geodetic(tab, m, None)
    n = len(t)
    rep = ReadReport(str(path), records=n)
    if m.sigma:
        sig = _sigmas_ned(_optional(tab, m.sigma), m.position_frame, lat, lon)
    else:
        sig = np.tile(np.asarray(m.sigma_m, float), (n, 1))
    keep = (np.isfinite(sig) & (sig > 0)).all(axis=1)
    if m.sigma:                             # a negative sigma is unusable too (abs() above hid its sign)
        keep &= (np.nan_to_num(_optional(tab, m.sigma), nan=-1.0) > 0).all(axis=1)
    if not keep.all():
        rep.skip("rows with sigmas <= 0, NaN or empty", int((~keep).sum()))
    if not keep.any():
        raise InputFileError(path, f"no row has usable position sigmas ({', '.join(m.sigma)} > 0)",
                             line=int(tab.line_no[0]))
    vel = svel = None
    if m.velocity:
        vel = _to_local_ned(_optional(tab, m.velocity), m.velocity_frame, lat, lon)
        if m.sigma_velocity:
            raw_sv = _optional(tab, m.sigma_velocity)
            svel = _sigmas_ned(raw_sv, m.velocity_frame, lat, lon)
            svel[~(np.nan_to_num(raw_sv, nan=-1.0) > 0).all(axis=1)] = np.nan
        else:
            svel = np.tile(np.asarray(m.sigma_velocity_mps, float), (n, 1))
        none = ~(np.isfinite(vel).all(axis=1) & np.isfinite(svel).all(axis=1))
        dropped = none & np.isfinite(vel).all(axis=1)
        if dropped.any():
            rep.skip("velocities with sigmas <= 0, NaN or empty", int(dropped.sum()))
        vel[none] = np.nan
        svel[none] = np.nan
    q = np.full(n, m.default_quality, np.int64)
    if m.quality:
        qv = tab.numbers([tab.index(m.quality, "quality")], [m.quality])[:, 0]
        bad = (qv != np.round(qv)) | (qv < 1) | (qv > 6)
        if bad.any():
            k = int(np.argmax(bad))
            raise InputFileError(path, f"column {m.quality!r}: quality {qv[k]:g} is not an RTKLIB flag 1..6",
                                 line=int(tab.line_no[k]))
        q = qv.astype(np.int64)
    ns = None
    if m.num_sats:
        ns = tab.numbers([tab.index(m.num_sats, "num_sats")], [m.num_sats])[:, 0].astype(np.int64)
    rep.used = int(keep.sum())
    opt = lambda a: None if a is None else a[keep]
    try:
        return GnssFixes(t[keep], lat[keep], lon[keep], h[keep], sig[keep], q[keep], opt(vel), opt(svel),
                         opt(ns)), rep
    except DataError as err:
        raise InputFileError(path, str(err)) from None


def read_gnss_csv(path: str | Path, mapping: CsvGnssMapping) -> GnssFixes:
    fixes, rep = load_gnss_csv(path, mapping)
    rep.log()
    return fixes


def load_reference_csv(path: str | Path, mapping: CsvReferenceMapping, frame: LocalFrame
                       ) -> tuple[Trajectory, CsvTiming]:
    """A reference trajectory in the run frame ``frame`` from a CSV file, and how its times were made
    (absolute GPST Unix seconds, or relative: then on the run clock). A last line cut mid-write is dropped with
    a warning."""
    return tolerating_cut_line(path, lambda cut: _load_reference(Path(path), mapping, frame, cut))


def _load_reference(path: Path, m: CsvReferenceMapping, frame: LocalFrame, drop_cut_line: bool
                    ) -> tuple[Trajectory, CsvTiming]:
    from scipy.spatial.transform import Rotation
    att_cols = m.euler or m.quaternion
    tab, _ = _open(path, m, [(c, "position") for c in m.position] + [(c, "attitude") for c in att_cols],
                   drop_cut_line)
    t, timing = _times(tab, m, "reference")
    lat, lon, h = _geodetic(tab, m, frame)
    pos_n = frame.to_n(lat, lon, h)
    R_n_l = frame.R_n_local(pos_n)                     # local-level NED at each point → run frame
    if m.euler:
        a = tab.numbers([tab.index(c, "euler") for c in m.euler], list(m.euler))
        a = np.radians(a) if m.angle_unit == "deg" else a
        by_axis = {"X": a[:, 0], "Y": a[:, 1], "Z": a[:, 2]}
        R = Rotation.from_euler(m.euler_sequence, np.column_stack([by_axis[c.upper()] for c in m.euler_sequence]))
    else:
        q = tab.numbers([tab.index(c, "quaternion") for c in m.quaternion], list(m.quaternion))
        norm = np.linalg.norm(q, axis=1)
        if (np.abs(norm - 1) > 1e-3).any():
            k = int(np.argmax(np.abs(norm - 1)))
            raise InputFileError(path, f"quaternion has norm {norm[k]:.6f}, expected 1", line=int(tab.line_no[k]))
        xyzw = q[:, [1, 2, 3, 0]] if m.quaternion_order == "wxyz" else q
        R = Rotation.from_quat(xyzw)
    R_l_b = R.as_matrix()
    if m.attitude_frame == "enu":                      # ENU/FLU → NED/FRD
        R_l_b = _T_NED_ENU @ R_l_b @ _B_FLU_FRD
    R_nb = R_n_l @ R_l_b
    if m.velocity:
        v_l = _to_local_ned(tab.numbers([tab.index(c, "velocity") for c in m.velocity], list(m.velocity)),
                            m.velocity_frame, lat, lon)
        vel_n = np.einsum("nij,nj->ni", R_n_l, v_l)
    else:
        vel_n = np.gradient(pos_n, t, axis=0) if len(t) > 1 else np.zeros_like(pos_n)
    try:
        return Trajectory(t, pos_n, vel_n, quat_wxyz_from_R(R_nb)), timing
    except DataError as err:
        raise InputFileError(path, str(err)) from None


__all__ = ["CsvGnssMapping", "CsvReferenceMapping", "gnss_mapping_from_config", "reference_mapping_from_config",
           "load_gnss_csv", "read_gnss_csv", "load_reference_csv"]
