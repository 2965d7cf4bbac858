"""The native run folder is written whole and reads back to the same arrays; bad files name file and line."""
import os

import numpy as np
import pytest

from skinav_graph.app.config import load_config
from skinav_graph.core.errors import InputFileError
from skinav_graph.io import native
from skinav_graph.app.loader import load_run, write_run_folder


def test_run_folder_round_trip_is_exact(small_run, tmp_path):
    path = write_run_folder(tmp_path / "run", small_run)
    back = load_run(load_config(path), path)
    assert back.equals(small_run)                       # exact: shortest round-trip float text
    assert back.gnss.vel_n is not None and np.isnan(back.gnss.vel_n[1]).all()
    # and writing what was read gives the same files byte for byte
    path2 = write_run_folder(tmp_path / "run2", back)
    for name in ("imu.csv", "gnss.csv", "mag.csv", "reference.csv", "gates.csv"):
        assert (path.parent / name).read_bytes() == (path2.parent / name).read_bytes(), name


def test_run_folder_without_magnetometer(tmp_path):
    from helpers.small_runs import make_small_run
    run = make_small_run(with_mag=False)
    path = write_run_folder(tmp_path / "run", run)
    assert not (path.parent / "mag.csv").exists()
    assert load_run(load_config(path), path).equals(run)


def test_withheld_fixes_are_written_back_with_their_windows(small_run, tmp_path):
    from skinav_graph.data.samples import OutageWindow, apply_outages
    kept, withheld = apply_outages(small_run.gnss, (OutageWindow(1.5, 3.5),))
    run = small_run.replace(gnss=kept, gnss_withheld=withheld, outages=(OutageWindow(1.5, 3.5),))
    path = write_run_folder(tmp_path / "run", run)
    cfg = load_config(path)
    assert cfg.scenario.outages[0].relative_to == "run_start"
    assert load_run(cfg, path).gnss.equals(small_run.gnss)


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_malformed_lines_name_file_and_line(tmp_path):
    head = "# c\n" + ",".join(native.IMU_COLUMNS) + "\n"
    p = _write(tmp_path, "imu.csv", head + "0.01,0,0,-9.8,0,0,0\n0.02,0,0,x,0,0,0\n")
    with pytest.raises(InputFileError, match=r"imu.csv, line 4: column specific_force_z_mps2: cannot read 'x'"):
        native.read_imu(p)
    p = _write(tmp_path, "imu.csv", head + "0.01,0,0,-9.8,0,0,0\n0.02,0,0,0,0\n")
    with pytest.raises(InputFileError, match=r"line 4: expected 7 comma-separated values, found 5"):
        native.read_imu(p)
    p = _write(tmp_path, "imu.csv", head + "0.01,0,0,-9.8,0,0,0\n0.01,0,0,-9.8,0,0,0\n")
    with pytest.raises(InputFileError, match=r"line 4: duplicate time stamp"):
        native.read_imu(p)
    p = _write(tmp_path, "imu.csv", head + "0.02,0,0,-9.8,0,0,0\n0.01,0,0,-9.8,0,0,0\n")
    with pytest.raises(InputFileError, match=r"line 4: decreasing time stamp"):
        native.read_imu(p)
    p = _write(tmp_path, "imu.csv", head + "0.01,0,0,nan,0,0,0\n0.02,0,0,0,0,0,0\n")
    with pytest.raises(InputFileError, match=r"line 3: column specific_force_z_mps2: non-finite value nan"):
        native.read_imu(p)
    p = _write(tmp_path, "imu.csv", "t_s,fx_g,fy_g,fz_g,wx,wy,wz\n0.01,0,0,1,0,0,0\n")
    with pytest.raises(InputFileError, match=r"line 1: missing column\(s\) specific_force_x_mps2"):
        native.read_imu(p)
    with pytest.raises(InputFileError, match=r"nothere.csv: IMU file not found"):
        native.read_imu(tmp_path / "nothere.csv")
    p = _write(tmp_path, "empty.csv", "# only a comment\n")
    with pytest.raises(InputFileError, match=r"empty IMU file"):
        native.read_imu(p)


def test_missing_data_file_named_in_loader(small_run, tmp_path):
    path = write_run_folder(tmp_path / "run", small_run)
    os.remove(path.parent / "gnss.csv")
    with pytest.raises(InputFileError, match=r"gnss.csv: file not found \(from inputs.gnss.file in run.yaml\)"):
        load_run(load_config(path), path)


def test_gnss_not_overlapping_imu_mentions_time_systems(small_run, tmp_path):
    # declared synchronous: checked at load (separate loggers' records need not overlap before their alignment)
    run = small_run.replace(gnss=small_run.gnss.shifted(100.0), metadata={**small_run.metadata, "synchronous_clocks": True})
    path = write_run_folder(tmp_path / "run", run)
    with pytest.raises(InputFileError, match="UTC vs GPS time"):
        load_run(load_config(path), path)


def test_failed_write_leaves_nothing(small_run, tmp_path, monkeypatch):
    def boom(*a, **k):
        raise RuntimeError("disk full")
    monkeypatch.setattr(native, "format_gates", boom)
    with pytest.raises(RuntimeError):
        write_run_folder(tmp_path / "run", small_run)
    assert list(tmp_path.iterdir()) == []
