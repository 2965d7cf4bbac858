"""Solution files in a columnar binary format (Apache Parquet via pyarrow), for long recordings.

Same columns as the CSV solution files of :func:`skinav_graph.io.native.format_trajectory` (``t_s``,
``pos_*``, ``vel_*``, ``quat_nb_*``, ``roll_deg``/``pitch_deg``/``heading_deg``, sigmas, biases), float64,
compressed (zstd), the comment lines kept in the file's metadata. Unlike the CSV files, which carry output
precision (0.1 mm, 1e-10 in quaternions), Parquet holds the float64 values exactly: a solution reads back bit
for bit. :func:`read_solution` reads either kind.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..data.samples import Trajectory
from ..core.errors import InputFileError
from ..nav.rotations import euler_from_R
from . import native


def trajectory_columns(traj: Trajectory, with_euler: bool = True) -> dict[str, np.ndarray]:
    cols = {"t_s": traj.t_s}
    for j, c in enumerate(native.TRAJ_COLUMNS[1:4]):
        cols[c] = traj.pos_n[:, j]
    for j, c in enumerate(native.TRAJ_COLUMNS[4:7]):
        cols[c] = traj.vel_n[:, j]
    for j, c in enumerate(native.TRAJ_COLUMNS[7:11]):
        cols[c] = traj.quat_nb_wxyz[:, j]
    if with_euler:
        e = np.degrees(euler_from_R(traj.R_nb))
        for j, c in enumerate(native.TRAJ_EULER_COLUMNS):
            cols[c] = e[:, j]
    if traj.cov_nav is not None:
        s = traj.sigma_nav
        for j, c in enumerate(native.TRAJ_SIGMA_COLUMNS):
            cols[c] = s[:, j]
    if traj.accel_bias_b is not None and traj.gyro_bias_b is not None:
        b = np.column_stack([traj.accel_bias_b, traj.gyro_bias_b])
        for j, c in enumerate(native.TRAJ_BIAS_COLUMNS):
            cols[c] = b[:, j]
    if traj.sigma_bias is not None:
        for j, c in enumerate(native.TRAJ_BIAS_SIGMA_COLUMNS):
            cols[c] = traj.sigma_bias[:, j]
    return cols


def trajectory_parquet_bytes(traj: Trajectory, comments=("skinav_graph trajectory v1",)) -> bytes:
    import pyarrow as pa
    import pyarrow.parquet as pq
    table = pa.table({k: np.ascontiguousarray(v, dtype=float) for k, v in trajectory_columns(traj).items()})
    table = table.replace_schema_metadata({"skinav_graph": "\n".join(comments)})
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink, compression="zstd")
    return sink.getvalue().to_pybytes()


def read_trajectory_parquet(path: str | Path) -> Trajectory:
    import pyarrow as pa
    import pyarrow.parquet as pq
    path = Path(path)
    try:
        table = pq.read_table(path)
    except FileNotFoundError:
        raise InputFileError(path, "solution file not found") from None
    except (pa.ArrowInvalid, OSError) as err:
        raise InputFileError(path, f"not a readable Parquet file: {err}") from None
    cols = {n: table.column(n).to_numpy() for n in table.column_names}
    missing = [c for c in native.TRAJ_COLUMNS if c not in cols]
    if missing:
        raise InputFileError(path, f"missing column(s) {', '.join(missing)}; expected {', '.join(native.TRAJ_COLUMNS)}")
    known = set(native.TRAJ_COLUMNS + native.TRAJ_EULER_COLUMNS + native.TRAJ_SIGMA_COLUMNS
                + native.TRAJ_BIAS_COLUMNS + native.TRAJ_BIAS_SIGMA_COLUMNS)
    unknown = [c for c in cols if c not in known]
    if unknown:
        raise InputFileError(path, f"unexpected column(s) {', '.join(unknown)}")
    stack = lambda names: np.column_stack([cols[c] for c in names]) if all(c in cols for c in names) else None
    s = stack(native.TRAJ_SIGMA_COLUMNS)
    cov = None if s is None else np.einsum("ki,ij->kij", s**2, np.eye(9))   # sigmas only: diagonal, as in CSV
    bias = stack(native.TRAJ_BIAS_COLUMNS)
    try:
        return Trajectory(cols["t_s"], stack(native.TRAJ_COLUMNS[1:4]), stack(native.TRAJ_COLUMNS[4:7]),
                          stack(native.TRAJ_COLUMNS[7:11]), cov, None if bias is None else bias[:, :3],
                          None if bias is None else bias[:, 3:], stack(native.TRAJ_BIAS_SIGMA_COLUMNS))
    except Exception as err:          # DataError from validation: name the file
        raise InputFileError(path, str(err)) from None


def read_solution(path: str | Path) -> Trajectory:
    """A solution file of a solve output folder: ``.parquet`` or ``.csv``."""
    path = Path(path)
    if path.suffix == ".parquet":
        return read_trajectory_parquet(path)
    return native.read_trajectory(path)


__all__ = ["trajectory_columns", "trajectory_parquet_bytes", "read_trajectory_parquet", "read_solution"]
