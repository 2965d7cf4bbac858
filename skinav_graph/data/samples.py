"""The one data model every part of skinav_graph uses.

Arrays are validated when a container is built (shape, finite values, strictly increasing time) and are
stored read-only, so no stage can mutate another stage's input. Units are SI (magnetic field in µT) and
frames are in the names: ``_b`` body (forward-right-down after the mounting rotation), ``_n`` the run's
navigation frame (north-east-down tangent plane at the origin, see :class:`skinav_graph.nav.earth.LocalFrame`).

IMU sample convention
    Sample ``j`` at time ``t_s[j]`` holds the *constant* specific force and angular rate over the interval
    ``(t_s[j-1], t_s[j]]`` that reproduce that interval's velocity and attitude increments exactly. This is
    what a strapdown-integrating MEMS unit (e.g. Xsens SDI output Δv, Δq divided by the interval) delivers,
    what the simulator writes, and what the strapdown of :mod:`skinav_graph.models.strapdown` and GTSAM's
    Galilean preintegration integrate exactly. The interval of the first sample is assumed to have the
    length of the second.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from ..nav.earth import LocalFrame
from ..core.errors import DataError
from ..sensors.imu_timing import ImuTiming
from ..sensors.saturation import Saturation
from ..nav.rotations import R_from_quat_wxyz, euler_from_R
from ..sensors.profiles import GnssErrorModel, ImuErrorModel, MagErrorModel


def _array(name: str, owner: str, value: Any, shape: tuple, *, allow_nan: bool = False,
           dtype=float) -> np.ndarray:
    """Validate and freeze an array. ``shape`` uses -1 for the sample axis and ``None`` for free axes."""
    a = np.array(value, dtype=dtype, copy=True)
    if a.ndim != len(shape) or any(s not in (-1, None) and s != d for s, d in zip(shape, a.shape)):
        want = "(" + ", ".join("N" if s == -1 else "*" if s is None else str(s) for s in shape) + ")"
        raise DataError(f"{owner}.{name}: expected shape {want}, got {a.shape}")
    if dtype is float and not allow_nan:
        bad = ~np.isfinite(a)
        if bad.any():
            idx = np.argwhere(bad)[0]
            raise DataError(f"{owner}.{name}: non-finite value {float(a[tuple(idx)])} at index {tuple(int(i) for i in idx)}")
    a.setflags(write=False)
    return a


def _times(owner: str, t_s: Any) -> np.ndarray:
    t = _array("t_s", owner, t_s, (-1,))
    if t.size == 0:
        raise DataError(f"{owner}.t_s: no samples")
    dt = np.diff(t)
    if (dt <= 0).any():
        i = int(np.argmax(dt <= 0))
        kind = "duplicate" if dt[i] == 0 else "decreasing"
        raise DataError(f"{owner}.t_s: time must increase strictly; {kind} time at index {i + 1} "
                        f"({t[i + 1]!r} after {t[i]!r})")
    return t


def _same_length(owner: str, n: int, **arrays: np.ndarray | None) -> None:
    for name, a in arrays.items():
        if a is not None and a.shape[0] != n:
            raise DataError(f"{owner}.{name}: {a.shape[0]} rows but t_s has {n}")


def _replace_frozen(obj, **changes):
    return dataclasses.replace(obj, **changes)


@dataclass(frozen=True, eq=False)
class ImuSamples:
    """IMU samples in the body frame (see the module docstring for the interval convention)."""

    t_s: np.ndarray
    specific_force_b: np.ndarray   # m/s², (N, 3)
    angular_rate_b: np.ndarray     # rad/s, (N, 3), ω_ib (includes Earth rate)

    def __post_init__(self) -> None:
        o = "ImuSamples"
        object.__setattr__(self, "t_s", _times(o, self.t_s))
        object.__setattr__(self, "specific_force_b", _array("specific_force_b", o, self.specific_force_b, (-1, 3)))
        object.__setattr__(self, "angular_rate_b", _array("angular_rate_b", o, self.angular_rate_b, (-1, 3)))
        _same_length(o, len(self.t_s), specific_force_b=self.specific_force_b, angular_rate_b=self.angular_rate_b)
        if len(self.t_s) < 2:
            raise DataError(f"{o}.t_s: at least 2 samples are needed, got {len(self.t_s)}")

    def __len__(self) -> int:
        return len(self.t_s)

    @cached_property
    def dt_s(self) -> np.ndarray:
        """Length of the interval each sample covers, (N,)."""
        d = np.diff(self.t_s)
        out = np.concatenate([d[:1], d])
        out.setflags(write=False)
        return out

    def rotated(self, R_b_sensor: np.ndarray) -> "ImuSamples":
        """The same samples expressed in another frame: x_b = R_b_sensor @ x_sensor."""
        R = np.asarray(R_b_sensor, float)
        return ImuSamples(self.t_s, self.specific_force_b @ R.T, self.angular_rate_b @ R.T)

    def slice(self, start: int, stop: int) -> "ImuSamples":
        return ImuSamples(self.t_s[start:stop], self.specific_force_b[start:stop], self.angular_rate_b[start:stop])

    def shifted(self, offset_s: float) -> "ImuSamples":
        return ImuSamples(self.t_s + offset_s, self.specific_force_b, self.angular_rate_b)

    def equals(self, other: "ImuSamples", **tol) -> bool:
        return _all_close(self, other, ("t_s", "specific_force_b", "angular_rate_b"), **tol)


@dataclass(frozen=True, eq=False)
class MagSamples:
    """Magnetometer samples in the body frame, µT, each taken at ``t_s`` (instantaneous)."""

    t_s: np.ndarray
    field_b_uT: np.ndarray   # (N, 3)

    def __post_init__(self) -> None:
        o = "MagSamples"
        object.__setattr__(self, "t_s", _times(o, self.t_s))
        object.__setattr__(self, "field_b_uT", _array("field_b_uT", o, self.field_b_uT, (-1, 3)))
        _same_length(o, len(self.t_s), field_b_uT=self.field_b_uT)

    def __len__(self) -> int:
        return len(self.t_s)

    def rotated(self, R_b_sensor: np.ndarray) -> "MagSamples":
        return MagSamples(self.t_s, self.field_b_uT @ np.asarray(R_b_sensor, float).T)

    def shifted(self, offset_s: float) -> "MagSamples":
        return MagSamples(self.t_s + offset_s, self.field_b_uT)

    def select(self, mask: np.ndarray) -> "MagSamples":
        return MagSamples(self.t_s[mask], self.field_b_uT[mask])

    def equals(self, other: "MagSamples", **tol) -> bool:
        return _all_close(self, other, ("t_s", "field_b_uT"), **tol)


@dataclass(frozen=True, eq=False)
class MagCalibration:
    """Hard- and soft-iron calibration of a magnetometer: calibrated = soft_iron @ (raw - hard_iron_uT).

    The paper corrects these before the filter; what the calibration misses is left to the solvers'
    disturbance state d_m (Eq. 3).
    """

    hard_iron_uT: np.ndarray = field(default_factory=lambda: np.zeros(3))
    soft_iron: np.ndarray = field(default_factory=lambda: np.eye(3))

    def __post_init__(self) -> None:
        object.__setattr__(self, "hard_iron_uT", _array("hard_iron_uT", "MagCalibration", self.hard_iron_uT, (3,)))
        S = _array("soft_iron", "MagCalibration", self.soft_iron, (3, 3))
        if abs(np.linalg.det(S)) < 1e-6:
            raise DataError("MagCalibration.soft_iron: matrix is singular")
        object.__setattr__(self, "soft_iron", S)

    def apply(self, mag: "MagSamples") -> "MagSamples":
        return MagSamples(mag.t_s, (mag.field_b_uT - self.hard_iron_uT) @ self.soft_iron.T)

    def equals(self, other: "MagCalibration", **tol) -> bool:
        return _all_close(self, other, ("hard_iron_uT", "soft_iron"), **tol)


# RTKLIB quality flags, which every reader maps to.
QUALITY_FIX, QUALITY_FLOAT, QUALITY_SBAS, QUALITY_DGPS, QUALITY_SINGLE, QUALITY_PPP = 1, 2, 3, 4, 5, 6
QUALITY_NAMES = {1: "fix", 2: "float", 3: "sbas", 4: "dgps", 5: "single", 6: "ppp"}


@dataclass(frozen=True, eq=False)
class GnssFixes:
    """Post-processed GNSS antenna positions (geodetic) and velocities (NED) with per-fix 1-sigma values.

    ``vel_n`` and ``sigma_vel_n`` are ``None`` when the source has no velocities; rows of NaN in both mark
    individual fixes without velocity. ``quality`` uses the RTKLIB flags (1 fix, 2 float, 4 DGPS, 5 single).
    """

    t_s: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    height_m: np.ndarray             # ellipsoidal
    sigma_pos_n: np.ndarray          # (N, 3) north, east, down 1-sigma, m
    quality: np.ndarray              # (N,) int
    vel_n: np.ndarray | None = None          # (N, 3) m/s
    sigma_vel_n: np.ndarray | None = None    # (N, 3) m/s
    num_sats: np.ndarray | None = None       # (N,) int

    def __post_init__(self) -> None:
        o = "GnssFixes"
        object.__setattr__(self, "t_s", _times(o, self.t_s))
        n = len(self.t_s)
        for name in ("lat_deg", "lon_deg", "height_m"):
            object.__setattr__(self, name, _array(name, o, getattr(self, name), (-1,)))
        object.__setattr__(self, "sigma_pos_n", _array("sigma_pos_n", o, self.sigma_pos_n, (-1, 3)))
        object.__setattr__(self, "quality", _array("quality", o, self.quality, (-1,), dtype=np.int64))
        if (self.vel_n is None) != (self.sigma_vel_n is None):
            raise DataError(f"{o}: vel_n and sigma_vel_n must be given together")
        if self.vel_n is not None:
            object.__setattr__(self, "vel_n", _array("vel_n", o, self.vel_n, (-1, 3), allow_nan=True))
            object.__setattr__(self, "sigma_vel_n", _array("sigma_vel_n", o, self.sigma_vel_n, (-1, 3), allow_nan=True))
            if not np.array_equal(~np.isfinite(self.vel_n), ~np.isfinite(self.sigma_vel_n)):
                raise DataError(f"{o}: vel_n and sigma_vel_n must be missing (NaN) on the same fixes")
            if (np.isinf(self.vel_n)).any():
                raise DataError(f"{o}.vel_n: infinite value")
        if self.num_sats is not None:
            object.__setattr__(self, "num_sats", _array("num_sats", o, self.num_sats, (-1,), dtype=np.int64))
        _same_length(o, n, lat_deg=self.lat_deg, lon_deg=self.lon_deg, height_m=self.height_m,
                     sigma_pos_n=self.sigma_pos_n, quality=self.quality, vel_n=self.vel_n,
                     sigma_vel_n=self.sigma_vel_n, num_sats=self.num_sats)
        if (self.sigma_pos_n <= 0).any():
            raise DataError(f"{o}.sigma_pos_n: sigmas must be positive, got {self.sigma_pos_n.min()}")
        if self.sigma_vel_n is not None and (self.sigma_vel_n[np.isfinite(self.sigma_vel_n)] <= 0).any():
            raise DataError(f"{o}.sigma_vel_n: sigmas must be positive")
        if (np.abs(self.lat_deg) > 90).any() or (np.abs(self.lon_deg) > 360).any():
            raise DataError(f"{o}: latitude/longitude out of range (degrees expected)")

    def __len__(self) -> int:
        return len(self.t_s)

    @property
    def has_velocity(self) -> np.ndarray:
        """(N,) bool: the fix carries a velocity."""
        if self.vel_n is None:
            return np.zeros(len(self), bool)
        return np.isfinite(self.vel_n).all(axis=1)

    def pos_n(self, frame: LocalFrame) -> np.ndarray:
        """Antenna positions in the run's n frame, (N, 3)."""
        return frame.to_n(self.lat_deg, self.lon_deg, self.height_m)

    def select(self, mask: np.ndarray) -> "GnssFixes":
        m = np.asarray(mask)
        opt = lambda a: None if a is None else a[m]
        return GnssFixes(self.t_s[m], self.lat_deg[m], self.lon_deg[m], self.height_m[m], self.sigma_pos_n[m],
                         self.quality[m], opt(self.vel_n), opt(self.sigma_vel_n), opt(self.num_sats))

    def shifted(self, offset_s: float) -> "GnssFixes":
        return _replace_frozen(self, t_s=self.t_s + offset_s)

    def merged(self, other: "GnssFixes") -> "GnssFixes":
        """Both sets of fixes in one, sorted by time (e.g. kept and withheld fixes back together)."""
        cat = lambda a, b: None if a is None or b is None else np.concatenate([a, b])
        cols = [cat(getattr(self, n), getattr(other, n)) for n in
                ("t_s", "lat_deg", "lon_deg", "height_m", "sigma_pos_n", "quality", "vel_n", "sigma_vel_n", "num_sats")]
        order = np.argsort(cols[0], kind="stable")
        return GnssFixes(*[None if c is None else c[order] for c in cols])

    def equals(self, other: "GnssFixes", **tol) -> bool:
        return _all_close(self, other, ("t_s", "lat_deg", "lon_deg", "height_m", "sigma_pos_n", "quality",
                                        "vel_n", "sigma_vel_n", "num_sats"), **tol)


# Order of the 9 navigation error states in Trajectory.cov_nav: position NED (m), velocity NED (m/s),
# attitude error φ_n (rad) with R_true = Exp(φ_n) R_est.
NAV_STATE_NAMES = ("pn", "pe", "pd", "vn", "ve", "vd", "phin", "phie", "phid")


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Position, velocity and attitude of the body frame over time, optionally with uncertainty and biases.

    ``cov_nav`` (N, 9, 9) is the covariance of (position_n, velocity_n, φ_n), see ``NAV_STATE_NAMES``.
    ``accel_bias_b``/``gyro_bias_b`` are the estimated sensor biases (measured = true + bias), with their
    1-sigma in ``sigma_bias`` (N, 6: accel xyz then gyro xyz).
    """

    t_s: np.ndarray
    pos_n: np.ndarray           # (N, 3) m
    vel_n: np.ndarray           # (N, 3) m/s
    quat_nb_wxyz: np.ndarray    # (N, 4)
    cov_nav: np.ndarray | None = None
    accel_bias_b: np.ndarray | None = None
    gyro_bias_b: np.ndarray | None = None
    sigma_bias: np.ndarray | None = None

    def __post_init__(self) -> None:
        o = "Trajectory"
        object.__setattr__(self, "t_s", _times(o, self.t_s))
        object.__setattr__(self, "pos_n", _array("pos_n", o, self.pos_n, (-1, 3)))
        object.__setattr__(self, "vel_n", _array("vel_n", o, self.vel_n, (-1, 3)))
        q = np.array(self.quat_nb_wxyz, dtype=float)
        if q.ndim == 2 and q.shape[1] == 4 and np.isfinite(q).all():
            norm = np.linalg.norm(q, axis=1)
            if (np.abs(norm - 1.0) > 1e-6).any():
                i = int(np.argmax(np.abs(norm - 1.0)))
                raise DataError(f"{o}.quat_nb_wxyz: quaternion {i} has norm {norm[i]:.6f}, expected 1")
            if (np.abs(norm - 1.0) > 1e-12).any():   # leave unit quaternions bit-identical
                q = q / norm[:, None]
        object.__setattr__(self, "quat_nb_wxyz", _array("quat_nb_wxyz", o, q, (-1, 4)))
        for name, shape in (("cov_nav", (-1, 9, 9)), ("accel_bias_b", (-1, 3)), ("gyro_bias_b", (-1, 3)),
                            ("sigma_bias", (-1, 6))):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, _array(name, o, v, shape))
        _same_length(o, len(self.t_s), pos_n=self.pos_n, vel_n=self.vel_n, quat_nb_wxyz=self.quat_nb_wxyz,
                     cov_nav=self.cov_nav, accel_bias_b=self.accel_bias_b, gyro_bias_b=self.gyro_bias_b,
                     sigma_bias=self.sigma_bias)

    def __len__(self) -> int:
        return len(self.t_s)

    @cached_property
    def R_nb(self) -> np.ndarray:
        return R_from_quat_wxyz(self.quat_nb_wxyz)

    @cached_property
    def euler_rad(self) -> np.ndarray:
        """(N, 3) roll, pitch, heading in radians."""
        return euler_from_R(self.R_nb)

    @property
    def sigma_nav(self) -> np.ndarray | None:
        """(N, 9) 1-sigma of the navigation states, or None."""
        if self.cov_nav is None:
            return None
        return np.sqrt(np.maximum(np.diagonal(self.cov_nav, axis1=1, axis2=2), 0.0))

    def shifted(self, offset_s: float) -> "Trajectory":
        return self if offset_s == 0 else _replace_frozen(self, t_s=self.t_s + offset_s)

    def select(self, mask) -> "Trajectory":
        opt = lambda a: None if a is None else a[mask]
        return Trajectory(self.t_s[mask], self.pos_n[mask], self.vel_n[mask], self.quat_nb_wxyz[mask],
                          opt(self.cov_nav), opt(self.accel_bias_b), opt(self.gyro_bias_b), opt(self.sigma_bias))

    def equals(self, other: "Trajectory", **tol) -> bool:
        return _all_close(self, other, ("t_s", "pos_n", "vel_n", "quat_nb_wxyz", "cov_nav", "accel_bias_b",
                                        "gyro_bias_b", "sigma_bias"), **tol)


@dataclass(frozen=True, eq=False)
class Gates:
    """Course gates (turning poles) in the n frame, in the order the skier passes them."""

    names: tuple[str, ...]
    pos_n: np.ndarray   # (G, 3)

    def __post_init__(self) -> None:
        object.__setattr__(self, "names", tuple(str(n) for n in self.names))
        object.__setattr__(self, "pos_n", _array("pos_n", "Gates", self.pos_n, (-1, 3)))
        if len(self.names) != len(self.pos_n):
            raise DataError(f"Gates: {len(self.names)} names but {len(self.pos_n)} positions")
        if len(set(self.names)) != len(self.names):
            raise DataError("Gates: gate names must be unique")

    def __len__(self) -> int:
        return len(self.names)

    def equals(self, other: "Gates", **tol) -> bool:
        return self.names == other.names and _all_close(self, other, ("pos_n",), **tol)


@dataclass(frozen=True)
class OutageWindow:
    """A span of run time [start_s, end_s) in which GNSS fixes are withheld from the solvers."""

    start_s: float
    end_s: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.start_s) and np.isfinite(self.end_s) and self.end_s > self.start_s):
            raise DataError(f"OutageWindow: need start < end, got [{self.start_s}, {self.end_s})")

    def contains(self, t_s: np.ndarray) -> np.ndarray:
        t = np.asarray(t_s)
        return (t >= self.start_s) & (t < self.end_s)

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s


@dataclass(frozen=True, eq=False)
class Run:
    """Everything a solver needs about one recording, and what evaluation needs beside it.

    ``imu`` and ``mag`` are in the *sensor* axes as recorded; ``R_body_imu`` maps them to the body frame
    (use :attr:`imu_b` / :attr:`mag_b`). ``lever_arm_b_m`` is the GNSS antenna position relative to the IMU,
    in the body frame. ``gnss`` holds the fixes the solvers may use; fixes withheld by outage windows are in
    ``gnss_withheld`` for evaluation. ``reference`` is a reference trajectory (position, velocity, attitude);
    ``reference_points`` a reference of antenna positions only (a reference receiver's solution file, whose
    sigmas are not used). ``motion_start_s`` is the end of the static phase and ``motion_end_s`` the final stop, where known; the
    evaluation scores the motion part between them. ``imu_timing`` (:class:`~skinav_graph.sensors.imu_timing.ImuTiming`)
    lists the IMU gaps and the measured rate, set once by the loader or the pipeline's preparation, and how the
    problem set-up bridged each gap; ``imu_saturation`` (:class:`~skinav_graph.sensors.saturation.Saturation`) the
    saturated IMU samples and their reconstruction (:func:`skinav_graph.models.imu.repair_imu`: the run a
    :class:`~skinav_graph.problem.problem.Problem` holds has its IMU record repaired, gaps filled and peaks rebuilt).
    """

    name: str
    frame: LocalFrame
    imu: ImuSamples
    gnss: GnssFixes
    imu_model: ImuErrorModel
    gnss_model: GnssErrorModel
    mag: MagSamples | None = None
    mag_model: MagErrorModel | None = None
    mag_calibration: MagCalibration | None = None
    lever_arm_b_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    R_body_imu: np.ndarray = field(default_factory=lambda: np.eye(3))
    reference: Trajectory | None = None
    reference_points: GnssFixes | None = None   # a position-only reference (antenna positions, e.g. an RTKLIB .pos)
    gates: Gates | None = None
    outages: tuple[OutageWindow, ...] = ()
    gnss_withheld: GnssFixes | None = None
    motion_start_s: float | None = None
    motion_end_s: float | None = None
    date: Any = None                      # datetime.date of the run (for the magnetic reference field)
    epoch_gpst_unix_s: float | None = None  # absolute GPS time of run time 0 (seconds since 1970, GPS scale)
    metadata: dict = field(default_factory=dict)
    imu_timing: ImuTiming | None = None     # gaps and rate of the IMU stamps (skinav_graph.sensors.imu_timing), once per run
    imu_saturation: Saturation | None = None  # saturated IMU samples (skinav_graph.sensors.saturation), set with the problem
    # Raw GNSS (typed Any: data.observations imports this module): GnssObservations with t_s in GPST Unix seconds
    # (not the run clock: the satellite side needs absolute time), and the nav.satellites.Constellation of their
    # broadcast ephemerides.
    gnss_raw: Any = None
    gnss_nav: Any = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "lever_arm_b_m", _array("lever_arm_b_m", "Run", self.lever_arm_b_m, (3,)))
        R = _array("R_body_imu", "Run", self.R_body_imu, (3, 3))
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise DataError("Run.R_body_imu: not a proper rotation matrix (orthonormal, det +1)")
        object.__setattr__(self, "R_body_imu", R)
        if (self.mag is None) != (self.mag_model is None) and self.mag is not None:
            raise DataError("Run: magnetometer samples need a magnetometer error model (mag_model)")
        object.__setattr__(self, "outages", tuple(self.outages))

    @cached_property
    def imu_b(self) -> ImuSamples:
        """IMU samples in the body frame."""
        if np.array_equal(self.R_body_imu, np.eye(3)):
            return self.imu
        return self.imu.rotated(self.R_body_imu)

    @cached_property
    def mag_b(self) -> MagSamples | None:
        """Calibrated magnetometer samples in the body frame."""
        if self.mag is None:
            return None
        mag = self.mag if self.mag_calibration is None else self.mag_calibration.apply(self.mag)
        if np.array_equal(self.R_body_imu, np.eye(3)):
            return mag
        return mag.rotated(self.R_body_imu)

    @cached_property
    def gnss_pos_n(self) -> np.ndarray:
        return self.gnss.pos_n(self.frame)

    def replace(self, **changes) -> "Run":
        return dataclasses.replace(self, **changes)

    def equals(self, other: "Run", **tol) -> bool:
        def eq_opt(a, b):
            if a is None or b is None:
                return a is None and b is None
            return a.equals(b, **tol)
        return (self.name == other.name and self.frame == other.frame and self.imu.equals(other.imu, **tol)
                and self.gnss.equals(other.gnss, **tol) and eq_opt(self.mag, other.mag)
                and _models_close(self.imu_model, other.imu_model)
                and _models_close(self.gnss_model, other.gnss_model)
                and _models_close(self.mag_model, other.mag_model)
                and eq_opt(self.mag_calibration, other.mag_calibration)
                and np.allclose(self.lever_arm_b_m, other.lever_arm_b_m, **tol)
                and np.allclose(self.R_body_imu, other.R_body_imu, **tol)
                and eq_opt(self.reference, other.reference) and eq_opt(self.reference_points, other.reference_points)
                and eq_opt(self.gates, other.gates)
                and self.outages == other.outages and eq_opt(self.gnss_withheld, other.gnss_withheld)
                and self.motion_start_s == other.motion_start_s and self.motion_end_s == other.motion_end_s
                and self.date == other.date and self.epoch_gpst_unix_s == other.epoch_gpst_unix_s)


def _models_close(a, b) -> bool:
    """Sensor models equal up to the float rounding of a unit conversion round trip."""
    if a is None or b is None:
        return a is None and b is None
    if type(a) is not type(b):
        return False
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, (int, float, tuple)) and not isinstance(x, bool):
            if not np.allclose(np.asarray(x, float), np.asarray(y, float), rtol=1e-12, atol=0.0):
                return False
        elif x != y:
            return False
    return True


def _all_close(a, b, names, rtol: float = 0.0, atol: float = 0.0) -> bool:
    for n in names:
        x, y = getattr(a, n), getattr(b, n)
        if x is None or y is None:
            if not (x is None and y is None):
                return False
            continue
        if x.shape != y.shape or not np.allclose(x, y, rtol=rtol, atol=atol, equal_nan=True):
            return False
    return True


def apply_outages(gnss: GnssFixes, outages: tuple[OutageWindow, ...]) -> tuple[GnssFixes, GnssFixes | None]:
    """Split fixes into (kept for the solvers, withheld inside outage windows)."""
    inside = np.zeros(len(gnss), bool)
    for w in outages:
        inside |= w.contains(gnss.t_s)
    if not inside.any():
        return gnss, None
    if inside.all():
        raise DataError("the outage windows withhold every GNSS fix; at least one must remain")
    return gnss.select(~inside), gnss.select(inside)


def euler_deg(traj: Trajectory) -> np.ndarray:
    """(N, 3) roll, pitch, heading in degrees."""
    return np.degrees(traj.euler_rad)
