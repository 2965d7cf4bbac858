"""The Xsens MT Manager presets read every real export in tests/data/xsens_exports (copies of
../shared/data/xsens_exports): SampleTimeFine when filled, else the 16-bit PacketCounter at the preamble's rate or
sensors.imu.rate_hz; empty/NaN fields ignored; rows without data skipped and counted; counter jumps are gaps."""

from pathlib import Path

import numpy as np
import pytest

from skinav_graph.core.errors import InputFileError
from skinav_graph.sensors.imu_timing import ImuGap, imu_timing
from skinav_graph.io.csv_imu import imu_mapping_from_config, load_imu_csv, load_mag_csv, mag_mapping_from_config
from helpers.paths import TEST_DATA

DATA = TEST_DATA / "xsens_exports"
IMU = imu_mapping_from_config("xsens_mt_manager")
MAG = mag_mapping_from_config({"preset": "xsens_mt_manager", "mag_au_norm_uT": 48.9})


def test_2022_comma_export_without_rate_needs_one():
    f = DATA / "MT2022_ACC_GYRO_ROT_MAT_COMMA_00B42D4B.txt"
    with pytest.raises(InputFileError, match=r"line 13: time column 'SampleTimeFine' is absent or empty and the "
                                             r"counter 'PacketCounter' needs the sample rate: the preamble states "
                                             r"none; set sensors.imu.rate_hz"):
        load_imu_csv(f, IMU)
    imu, tm = load_imu_csv(f, IMU, rate_hz=100.0)
    assert (tm.source, tm.absolute, tm.rate_hz, tm.skipped_rows) == ("PacketCounter", False, 100.0, 0)
    np.testing.assert_array_equal(imu.t_s, np.arange(51400, 51405) / 100.0)
    assert imu.specific_force_b[0].tolist() == [0.074225, -0.040975, 9.922524]
    assert imu.angular_rate_b[4].tolist() == [0.002574, 0.006178, -0.001358]


def test_2022_tab_export_with_nan_in_the_first_row():
    imu, tm = load_imu_csv(DATA / "MT2022_ACC_GYRO_ROT_ALL_TAB_NAN_00B42D4B.txt", IMU, rate_hz=100.0)
    assert tm.skipped_rows == 1 and len(imu) == 4              # Acc_X is NaN in the first row
    np.testing.assert_array_equal(imu.t_s, np.arange(51401, 51405) / 100.0)
    assert imu.specific_force_b[0].tolist() == [0.057993, 0.007234, 9.938693]


def test_older_export_with_empty_time_fields_and_rate_in_the_preamble():
    imu, tm = load_imu_csv(DATA / "MT46_01-000_00B42D4D.txt", IMU)             # '// Update Rate: 100.0Hz'
    assert (tm.source, tm.rate_hz) == ("PacketCounter", 100.0)
    np.testing.assert_array_equal(imu.t_s, np.arange(4097, 4102) / 100.0)
    assert imu.specific_force_b[0].tolist() == [9.645108, 0.128211, -1.834658]


def test_2019_export_without_sample_time_fine_column():
    f = DATA / "MT_01200454_000-000_00B40DE4.txt"
    imu, tm = load_imu_csv(f, IMU, rate_hz=100.0)
    np.testing.assert_array_equal(imu.t_s, np.arange(3027, 3031) / 100.0)
    assert imu.angular_rate_b[0].tolist() == [0.370528, -0.113409, 0.276881]
    mag, mtm = load_mag_csv(f, MAG, rate_hz=100.0)
    np.testing.assert_allclose(mag.field_b_uT[0], np.array([-0.835693, -0.422607, -0.119629]) * 48.9, rtol=1e-15)
    np.testing.assert_array_equal(mag.t_s, imu.t_s)


def test_long_older_export_with_empty_utc_and_magnetometer():
    f = DATA / "MT_012005D6_031-000_00B421AF.txt"
    imu, tm = load_imu_csv(f, IMU)
    assert len(imu) == 3369 and tm.source == "PacketCounter" and not tm.absolute
    assert imu.t_s[0] == 35.83 and imu.specific_force_b[0].tolist() == [3.030769, 5.254238, -7.714005]
    timing = imu_timing(imu.t_s, 100.0)
    assert timing.measured_rate_hz == pytest.approx(100.0) and not timing.rate_mismatch
    assert timing.gaps == ()                                    # no lost packet in this recording
    mag, _ = load_mag_csv(f, MAG)
    assert mag.field_b_uT[0].tolist() == pytest.approx([-0.045410 * 48.9, -0.266113 * 48.9, 0.897217 * 48.9])


def test_counter_wrap_and_lost_packets_become_a_gap(tmp_path):
    counters = [65533, 65534, 65535, 0, 1, 5, 6]              # wraps at 2^16, then 3 packets lost (2, 3, 4)
    rows = "\n".join(f"{c:05d}\t\t0.1\t0.2\t9.8\t0.01\t0.02\t0.03" for c in counters)
    f = tmp_path / "mt.txt"
    f.write_text("// Update Rate: 100.0Hz\nPacketCounter\tSampleTimeFine\tAcc_X\tAcc_Y\tAcc_Z\tGyr_X\tGyr_Y\tGyr_Z\n"
                 + rows + "\n")
    imu, _ = load_imu_csv(f, IMU)
    np.testing.assert_allclose(imu.t_s, np.array([65533, 65534, 65535, 65536, 65537, 65541, 65542]) / 100.0,
                               rtol=0, atol=1e-9)
    gaps = imu_timing(imu.t_s, 100.0).gaps
    assert len(gaps) == 1 and gaps[0].missing_samples == 3
    assert gaps[0].start_s == pytest.approx(655.37) and gaps[0].end_s == pytest.approx(655.41)
    assert isinstance(gaps[0], ImuGap)


def test_relative_export_beside_absolute_gnss_is_placed_for_the_clock_alignment(tmp_path):
    """No epoch: the export's first sample goes to the first fix and the offset is searched over every placement
    overlapping the GNSS (skinav_graph.problem.clock_alignment, when the run is prepared); with the search off the
    epoch is needed, as before."""
    import shutil
    import yaml
    from skinav_graph.app.config import load_config
    from skinav_graph.core.errors import ConfigError
    from skinav_graph.app.loader import load_run
    shutil.copy(DATA / "MT46_01-000_00B42D4D.txt", tmp_path / "mt.txt")
    shutil.copy(DATA.parent / "walk_gnss_excerpt.pos", tmp_path / "g.pos")
    cfg = {"name": "x", "inputs": {"imu": {"file": "mt.txt", "format": "csv", "mapping": "xsens_mt_manager"},
                                   "gnss": {"file": "g.pos", "format": "rtklib_pos"}}}
    (tmp_path / "run.yaml").write_text(yaml.safe_dump(cfg))
    run = load_run(load_config(tmp_path / "run.yaml"), tmp_path / "run.yaml")
    assert run.imu.t_s[0] == pytest.approx(run.gnss.t_s[0]) and run.epoch_gpst_unix_s == np.floor(run.epoch_gpst_unix_s)
    lo, hi = run.metadata["clock_search_s"]
    assert lo == pytest.approx(run.imu.t_s[0] - run.gnss.t_s[-1]) and hi == pytest.approx(run.imu.t_s[-1] - run.gnss.t_s[0])
    cfg["model"] = {"time_offset": {"coarse": {"search": False}}}
    (tmp_path / "run.yaml").write_text(yaml.safe_dump(cfg))
    with pytest.raises(ConfigError, match=r"key 'inputs.imu.mapping.epoch': the times of this file are relative"):
        load_run(load_config(tmp_path / "run.yaml"), tmp_path / "run.yaml")


def _as_space_export(src: Path, dst: Path, delim: str) -> Path:
    """An export written with MT Manager's space delimiter: the same rows, an empty field (NaN in the 2022
    exports, nothing in the older ones) is nothing between two delimiters — a run of spaces."""
    lines = src.read_text().splitlines()
    out = [ln if ln.startswith("//") else " ".join("" if f == "NaN" else f for f in ln.split(delim)) for ln in lines]
    dst.write_text("\n".join(out) + "\n")
    return dst


@pytest.mark.parametrize("name, delim, rate", [("MT2022_ACC_GYRO_ROT_MAT_COMMA_00B42D4B.txt", ",", 100.0),
                                               ("MT_012005D6_031-000_00B421AF.txt", "\t", None),
                                               ("MT46_01-000_00B42D4D.txt", "\t", None)])
def test_space_delimited_exports_read_like_the_original(tmp_path, name, delim, rate):
    f = _as_space_export(DATA / name, tmp_path / "space.txt", delim)
    assert "      " in f.read_text()                 # the empty fields collapsed into runs of spaces
    want, tw = load_imu_csv(DATA / name, IMU, rate_hz=rate)
    got, tg = load_imu_csv(f, IMU, rate_hz=rate)
    assert got.equals(want, rtol=0, atol=0) and (tg.source, tg.rate_hz) == (tw.source, tw.rate_hz)
    if "Mag_X" in f.read_text():
        assert load_mag_csv(f, MAG)[0].equals(load_mag_csv(DATA / name, MAG)[0], rtol=0, atol=0)


def test_space_delimited_export_padded_into_columns_reads_by_position(tmp_path):
    # A fixed-width variant: every value padded to its header name's width, empty fields all blanks.
    lines = (DATA / "MT46_01-000_00B42D4D.txt").read_text().splitlines()
    names = lines[4].split("\t")
    width = [max(len(n), 10) for n in names]
    pad = lambda fields: "  ".join(f.rjust(w) for f, w in zip(fields, width))
    f = tmp_path / "fixed.txt"
    f.write_text("\n".join(lines[:4] + [pad(names)] + [pad(ln.split("\t")) for ln in lines[5:]]) + "\n")
    got, _ = load_imu_csv(f, IMU)
    assert got.equals(load_imu_csv(DATA / "MT46_01-000_00B42D4D.txt", IMU)[0], rtol=0, atol=0)
    # a value under no header name (between two columns) is not guessed: the count mismatch is reported
    bad = f.read_text().splitlines()
    bad[5] = bad[5][:14] + "7" + bad[5][15:]        # a digit in the gap between PacketCounter and SampleTimeFine
    f.write_text("\n".join(bad) + "\n")
    with pytest.raises(InputFileError, match=r"line 6: expected 16 fields as in the header, got 12"):
        load_imu_csv(f, IMU)
