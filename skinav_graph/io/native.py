"""The native run folder: ``run.yaml`` plus CSV files whose headers carry units.

=================  ===========================================================================================
file               columns
=================  ===========================================================================================
``imu.csv``        t_s, specific_force_{x,y,z}_mps2, angular_rate_{x,y,z}_radps — sensor axes; sample j holds the
                   constant rates over (t[j-1], t[j]]
``mag.csv``        t_s, field_{x,y,z}_uT — sensor axes, raw (before the hard/soft-iron calibration), instantaneous
``gnss.csv``       t_s, lat_deg, lon_deg, height_m (ellipsoidal), sigma_{n,e,d}_m, vel_{n,e,d}_mps,
                   sigma_v{n,e,d}_mps (nan where a fix has no velocity), quality (RTKLIB flag), num_sats
``reference.csv``  trajectory: t_s, pos_{n,e,d}_m, vel_{n,e,d}_mps, quat_nb_{w,x,y,z}, optionally
                   accel_bias_{x,y,z}_mps2, gyro_bias_{x,y,z}_radps, and 1-sigma columns
``gates.csv``      name, pos_{n,e,d}_m
=================  ===========================================================================================

Times are seconds on the run clock (run time 0 = ``epoch_gpst_unix_s`` of run.yaml). Positions ``pos_*`` are in
the n frame (NED tangent plane at ``origin``). Values are written with shortest round-trip precision, so a
folder reads back to identical arrays.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..data.samples import NAV_STATE_NAMES, Gates, GnssFixes, ImuSamples, MagSamples, Trajectory
from ..core.errors import InputFileError
from ..nav.rotations import euler_from_R
from ._common import check_accel_unit, check_gyro_unit, check_interval, check_mag_unit
from .tables import format_table, read_table, table_bytes

IMU_COLUMNS = ("t_s", "specific_force_x_mps2", "specific_force_y_mps2", "specific_force_z_mps2",
               "angular_rate_x_radps", "angular_rate_y_radps", "angular_rate_z_radps")
MAG_COLUMNS = ("t_s", "field_x_uT", "field_y_uT", "field_z_uT")
GNSS_COLUMNS = ("t_s", "lat_deg", "lon_deg", "height_m", "sigma_n_m", "sigma_e_m", "sigma_d_m",
                "vel_n_mps", "vel_e_mps", "vel_d_mps", "sigma_vn_mps", "sigma_ve_mps", "sigma_vd_mps",
                "quality", "num_sats")
TRAJ_COLUMNS = ("t_s", "pos_n_m", "pos_e_m", "pos_d_m", "vel_n_mps", "vel_e_mps", "vel_d_mps",
                "quat_nb_w", "quat_nb_x", "quat_nb_y", "quat_nb_z")
TRAJ_EULER_COLUMNS = ("roll_deg", "pitch_deg", "heading_deg")
TRAJ_SIGMA_COLUMNS = ("sigma_pn_m", "sigma_pe_m", "sigma_pd_m", "sigma_vn_mps", "sigma_ve_mps", "sigma_vd_mps",
                      "sigma_phin_rad", "sigma_phie_rad", "sigma_phid_rad")
TRAJ_BIAS_COLUMNS = ("accel_bias_x_mps2", "accel_bias_y_mps2", "accel_bias_z_mps2",
                     "gyro_bias_x_radps", "gyro_bias_y_radps", "gyro_bias_z_radps")
TRAJ_BIAS_SIGMA_COLUMNS = tuple("sigma_" + c for c in TRAJ_BIAS_COLUMNS)
GATES_COLUMNS = ("name", "pos_n_m", "pos_e_m", "pos_d_m")
assert len(TRAJ_SIGMA_COLUMNS) == len(NAV_STATE_NAMES)


def _cols(table: dict, names) -> np.ndarray:
    return np.column_stack([table[n] for n in names])


# ---- IMU, magnetometer, GNSS ---------------------------------------------------------------------------------
def format_imu(imu: ImuSamples, t_s: np.ndarray | None = None) -> str:
    """``t_s``: stamps written instead of ``imu.t_s`` (the simulator's stray-stamp fault, a file-level fault)."""
    data = np.column_stack([imu.t_s if t_s is None else t_s, imu.specific_force_b, imu.angular_rate_b])
    return format_table(IMU_COLUMNS, data, ["skinav_graph imu v1",
                                            "sample j: constant specific force and angular rate over (t[j-1], t[j]]; sensor axes"])


def read_imu(path: str | Path) -> ImuSamples:
    """Native IMU file, with the unit plausibility checks of the csv mappings (m/s², rad/s, seconds)."""
    t = read_table(path, IMU_COLUMNS, kind="IMU")
    f, w = _cols(t, IMU_COLUMNS[1:4]), _cols(t, IMU_COLUMNS[4:7])
    hl = t["_header_line"]
    check_interval(path, hl, "t_s", "s", t["t_s"], "IMU")
    check_accel_unit(path, hl, IMU_COLUMNS[1:4], "m/s2", f, f)
    check_gyro_unit(path, hl, IMU_COLUMNS[4:7], "rad/s", w)
    return ImuSamples(t["t_s"], f, w)


def format_mag(mag: MagSamples) -> str:
    return format_table(MAG_COLUMNS, np.column_stack([mag.t_s, mag.field_b_uT]),
                        ["skinav_graph magnetometer v1", "raw field in the sensor axes, instantaneous samples"])


def read_mag(path: str | Path) -> MagSamples:
    """Native magnetometer file, with the unit plausibility checks of the csv mappings (µT, seconds)."""
    t = read_table(path, MAG_COLUMNS, kind="magnetometer")
    b = _cols(t, MAG_COLUMNS[1:])
    check_interval(path, t["_header_line"], "t_s", "s", t["t_s"], "magnetometer")
    check_mag_unit(path, t["_header_line"], MAG_COLUMNS[1:], "uT", b, b)
    return MagSamples(t["t_s"], b)


def format_gnss(g: GnssFixes) -> str:
    n = len(g)
    vel = g.vel_n if g.vel_n is not None else np.full((n, 3), np.nan)
    svel = g.sigma_vel_n if g.sigma_vel_n is not None else np.full((n, 3), np.nan)
    ns = g.num_sats if g.num_sats is not None else np.full(n, -1)
    data = np.column_stack([g.t_s, g.lat_deg, g.lon_deg, g.height_m, g.sigma_pos_n, vel, svel, g.quality, ns])
    return format_table(GNSS_COLUMNS, data, ["skinav_graph gnss v1",
                                             "antenna positions (ellipsoidal height), NED velocities, 1-sigma; "
                                             "quality = RTKLIB flag (1 fix, 2 float, 4 dgps, 5 single); num_sats -1 = unknown"],
                        int_columns=("quality", "num_sats"))


def read_gnss(path: str | Path) -> GnssFixes:
    vel_cols = GNSS_COLUMNS[7:13]
    t = read_table(path, GNSS_COLUMNS, kind="GNSS", nan_ok=vel_cols)
    vel, svel = _cols(t, vel_cols[:3]), _cols(t, vel_cols[3:])
    for name, col in (("quality", t["quality"]), ("num_sats", t["num_sats"])):
        if (col != np.round(col)).any():
            i = int(np.argmax(col != np.round(col)))
            raise InputFileError(path, f"column {name}: expected an integer, got {col[i]!r}", line=int(t["_line"][i]))
    if not np.array_equal(np.isnan(vel), np.isnan(svel)) or (np.isnan(vel).any(axis=1) != np.isnan(vel).all(axis=1)).any():
        i = int(np.argmax((np.isnan(vel) != np.isnan(svel)).any(axis=1) | (np.isnan(vel).any(axis=1) != np.isnan(vel).all(axis=1))))
        raise InputFileError(path, "velocity and its sigmas must be all given or all nan on a row",
                             line=int(t["_line"][i]))
    sig = _cols(t, GNSS_COLUMNS[4:7])
    for cols, values in ((GNSS_COLUMNS[4:7], sig), (GNSS_COLUMNS[10:13], svel)):
        bad = (values <= 0).any(axis=1)       # NaN compares False: rows without velocity pass
        if bad.any():
            i = int(np.argmax(bad))
            j = int(np.argmax(values[i] <= 0))
            raise InputFileError(path, f"column {cols[j]}: sigma {float(values[i, j])!r} must be positive",
                                 line=int(t["_line"][i]))
    none_vel = np.isnan(vel).all()
    ns = t["num_sats"].astype(np.int64)
    return GnssFixes(t["t_s"], t["lat_deg"], t["lon_deg"], t["height_m"], _cols(t, GNSS_COLUMNS[4:7]),
                     t["quality"].astype(np.int64), None if none_vel else vel, None if none_vel else svel,
                     None if (ns < 0).all() else ns)


# ---- trajectories ------------------------------------------------------------------------------------------
# Output precision of solutions (0.1 mm, 0.01 mm/s, 1e-10 in quaternions, 1 µs): far below any error of
# interest, and 4x faster to write than the exact round-trip form used for input data.
_OUTPUT_FORMATS = {"t_s": "%.6f", "pos": "%.5f", "vel": "%.5f", "quat": "%.10f", "euler": "%.5f",
                   "sigma": "%.5g", "bias": "%.6g"}


def format_trajectory(traj: Trajectory, comments=("skinav_graph trajectory v1",), with_euler: bool = False,
                      exact: bool = True) -> str:
    """Trajectory table. ``exact`` writes shortest round-trip floats (input data); otherwise output precision."""
    return trajectory_bytes(traj, comments, with_euler, exact).decode("utf-8")


def trajectory_bytes(traj: Trajectory, comments=("skinav_graph trajectory v1",), with_euler: bool = False,
                     exact: bool = True) -> bytes:
    """The UTF-8 bytes of :func:`format_trajectory`'s text, for writing a file without decoding the table and
    encoding it again (two copies of a solution's ~8 MB)."""
    cols = list(TRAJ_COLUMNS)
    parts = [traj.t_s, traj.pos_n, traj.vel_n, traj.quat_nb_wxyz]
    kinds = ["t_s"] + ["pos"] * 3 + ["vel"] * 3 + ["quat"] * 4
    if with_euler:
        cols += TRAJ_EULER_COLUMNS
        parts.append(np.degrees(euler_from_R(traj.R_nb)))
        kinds += ["euler"] * 3
    if traj.cov_nav is not None:
        cols += TRAJ_SIGMA_COLUMNS
        parts.append(traj.sigma_nav)
        kinds += ["sigma"] * 9
    if traj.accel_bias_b is not None and traj.gyro_bias_b is not None:
        cols += TRAJ_BIAS_COLUMNS
        parts += [traj.accel_bias_b, traj.gyro_bias_b]
        kinds += ["bias"] * 6
    if traj.sigma_bias is not None:
        cols += TRAJ_BIAS_SIGMA_COLUMNS
        parts.append(traj.sigma_bias)
        kinds += ["sigma"] * 6
    notes = list(comments) + ["n frame: NED tangent plane at the run origin; quat_nb maps body to n; "
                              "sigma_phi*: attitude error phi_n with R_true = Exp(phi_n) R_est"]
    formats = None if exact else [_OUTPUT_FORMATS[k] for k in kinds]
    return table_bytes(cols, np.column_stack(parts), notes, formats=formats)


def read_trajectory(path: str | Path) -> Trajectory:
    optional = TRAJ_EULER_COLUMNS + TRAJ_SIGMA_COLUMNS + TRAJ_BIAS_COLUMNS + TRAJ_BIAS_SIGMA_COLUMNS
    t = read_table(path, TRAJ_COLUMNS + optional, kind="trajectory", optional=optional)
    q = _cols(t, TRAJ_COLUMNS[7:11])
    cov = None
    if all(c in t for c in TRAJ_SIGMA_COLUMNS):
        s = _cols(t, TRAJ_SIGMA_COLUMNS)
        cov = np.einsum("ki,ij->kij", s**2, np.eye(9))   # files carry sigmas only: diagonal covariance
    ab = gb = sb = None
    if all(c in t for c in TRAJ_BIAS_COLUMNS):
        ab, gb = _cols(t, TRAJ_BIAS_COLUMNS[:3]), _cols(t, TRAJ_BIAS_COLUMNS[3:])
    if all(c in t for c in TRAJ_BIAS_SIGMA_COLUMNS):
        sb = _cols(t, TRAJ_BIAS_SIGMA_COLUMNS)
    norm = np.linalg.norm(q, axis=1)
    if (np.abs(norm - 1) > 1e-6).any():
        i = int(np.argmax(np.abs(norm - 1)))
        raise InputFileError(path, f"quaternion has norm {norm[i]:.6f}, expected 1", line=int(t["_line"][i]))
    return Trajectory(t["t_s"], _cols(t, TRAJ_COLUMNS[1:4]), _cols(t, TRAJ_COLUMNS[4:7]), q, cov, ab, gb, sb)


# ---- gates -------------------------------------------------------------------------------------------------
def format_gates(g: Gates) -> str:
    lines = ["# skinav_graph gates v1", "# gate poles in the order passed, n frame", ",".join(GATES_COLUMNS)]
    for name, p in zip(g.names, g.pos_n.tolist()):
        if "," in name:
            raise ValueError(f"gate name {name!r} contains a comma")
        lines.append(",".join([name] + [repr(v) for v in p]))
    return "\n".join(lines) + "\n"


def read_gates(path: str | Path) -> Gates:
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        raise InputFileError(path, "gates file not found") from None
    rows = [(i + 1, ln) for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith("#")]
    if not rows or [c.strip() for c in rows[0][1].split(",")] != list(GATES_COLUMNS):
        raise InputFileError(path, f"expected the header {','.join(GATES_COLUMNS)}", line=rows[0][0] if rows else None)
    names, pos = [], []
    for no, ln in rows[1:]:
        f = [x.strip() for x in ln.split(",")]
        if len(f) != 4:
            raise InputFileError(path, f"expected 4 comma-separated values, found {len(f)}", line=no)
        try:
            p = [float(x) for x in f[1:]]
        except ValueError:
            raise InputFileError(path, f"cannot read the position {f[1:]} as numbers", line=no) from None
        if not np.isfinite(p).all():
            raise InputFileError(path, "non-finite gate position", line=no)
        names.append(f[0])
        pos.append(p)
    if len(set(names)) != len(names):
        raise InputFileError(path, "gate names must be unique")
    return Gates(tuple(names), np.array(pos).reshape(-1, 3))

