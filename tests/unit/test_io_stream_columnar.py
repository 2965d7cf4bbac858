"""Chunked native tables (io.stream) and Parquet solution files (io.columnar): exact round trips, windows, errors."""
from __future__ import annotations

import numpy as np
import pytest

from helpers.small_runs import make_small_run
from skinav_graph.data.samples import Trajectory
from skinav_graph.core.errors import InputFileError
from skinav_graph.io import native
from skinav_graph.io.columnar import read_solution, trajectory_parquet_bytes
from skinav_graph.io.stream import TableWriter, iter_table, read_windows


def _imu_file(path, n=5000, chunks=7, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(1, n + 1) * 0.01
    f, w = rng.normal(size=(n, 3)) * 3, rng.normal(size=(n, 3)) * 1e-3
    with TableWriter(path, native.IMU_COLUMNS, ["skinav_graph imu v1"]) as wr:
        for part in np.array_split(np.arange(n), chunks):
            wr.append(t[part], f[part], w[part])
    return t, f, w


def test_chunked_writer_reads_back_exactly_with_the_native_reader(tmp_path):
    t, f, w = _imu_file(tmp_path / "imu.csv")
    imu = native.read_imu(tmp_path / "imu.csv")
    assert np.array_equal(imu.t_s, t) and np.array_equal(imu.specific_force_b, f) and np.array_equal(imu.angular_rate_b, w)


def test_windows_cut_in_one_pass_equal_slices(tmp_path):
    t, f, _ = _imu_file(tmp_path / "imu.csv")
    windows = [(0.5, 3.2), (3.2, 3.2), (10.0, 20.0), (45.0, 99.0)]
    got = dict(read_windows(tmp_path / "imu.csv", native.IMU_COLUMNS, windows, kind="IMU", batch_bytes=20_000))
    assert sorted(got) == [0, 1, 2, 3]
    for k, (a, b) in enumerate(windows):
        m = (t >= a) & (t <= b)
        assert np.array_equal(got[k]["t_s"], t[m])
        assert np.array_equal(got[k]["specific_force_y_mps2"], f[m, 1])


def test_streamed_errors_name_the_line_across_batches(tmp_path):
    _imu_file(tmp_path / "imu.csv")
    lines = (tmp_path / "imu.csv").read_text().splitlines()
    lines[3001] = lines[3000]                     # a duplicate stamp far past the first batch
    (tmp_path / "bad.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(InputFileError, match=r"bad.csv, line 3002: duplicate time stamp"):
        list(iter_table(tmp_path / "bad.csv", native.IMU_COLUMNS, kind="IMU", batch_bytes=20_000))
    lines = (tmp_path / "imu.csv").read_text().splitlines()
    lines[0:2] = ["t_s,specific_force_x_mps2"]
    (tmp_path / "hdr.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(InputFileError, match="missing column"):
        list(iter_table(tmp_path / "hdr.csv", native.IMU_COLUMNS, kind="IMU"))


def _solution() -> Trajectory:
    ref = make_small_run().reference
    rng = np.random.default_rng(3)
    sig = np.abs(rng.normal(size=(len(ref), 9))) + 0.01
    return Trajectory(ref.t_s, ref.pos_n, ref.vel_n, ref.quat_nb_wxyz, np.einsum("ki,ij->kij", sig**2, np.eye(9)),
                      ref.accel_bias_b, ref.gyro_bias_b, np.abs(rng.normal(size=(len(ref), 6))))


def test_parquet_solution_round_trips_bit_for_bit(tmp_path):
    traj = _solution()
    (tmp_path / "s.parquet").write_bytes(trajectory_parquet_bytes(traj))
    back = read_solution(tmp_path / "s.parquet")
    assert back.equals(traj)                        # exact: rtol = atol = 0
    assert (tmp_path / "s.parquet").stat().st_size < len(native.format_trajectory(traj, with_euler=True, exact=False))


def test_csv_solution_round_trips_at_its_precision(tmp_path):
    traj = _solution()
    text = native.format_trajectory(traj, ("x",), with_euler=True, exact=False)
    (tmp_path / "s.csv").write_text(text)
    back = read_solution(tmp_path / "s.csv")
    assert back.equals(traj, rtol=2e-4, atol=6e-5) and not back.equals(traj)   # 0.1 mm, 1e-10, 5 significant digits
    (tmp_path / "s2.csv").write_text(native.format_trajectory(back, ("x",), with_euler=True, exact=False))
    again = read_solution(tmp_path / "s2.csv")                         # a fixed point, up to the quaternion
    assert np.array_equal(again.pos_n, back.pos_n) and np.array_equal(again.sigma_nav, back.sigma_nav)
    assert again.equals(back, atol=2e-10)                              # renormalisation of the 10 decimals


def test_bad_parquet_names_the_file(tmp_path):
    (tmp_path / "s.parquet").write_bytes(b"not parquet")
    with pytest.raises(InputFileError, match="s.parquet: not a readable Parquet file"):
        read_solution(tmp_path / "s.parquet")
