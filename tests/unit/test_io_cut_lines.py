"""A recording whose last line was cut mid-write (the logger lost power): every line-based reader reads the
complete lines and drops the cut one with a warning naming file and line; any other malformed line, and a
malformed last line that was written whole (it has its line end), still stop the read."""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from skinav_graph.core.errors import InputFileError
from skinav_graph.io import native
from skinav_graph.io.csv_imu import imu_mapping_from_config, load_imu_csv, load_mag_csv, mag_mapping_from_config
from skinav_graph.io.csv_trajectory import (gnss_mapping_from_config, load_gnss_csv, load_reference_csv,
                                            reference_mapping_from_config)
from skinav_graph.app.loader import write_run_folder
from skinav_graph.io.nmea import NmeaOptions, load_nmea
from skinav_graph.io.rtklib import load_rtklib_pos
from skinav_graph.io.stream import iter_table
from skinav_graph.nav.earth import LocalFrame
from helpers.paths import TEST_DATA

DATA = TEST_DATA
XSENS = DATA / "xsens_exports"
GPST_G_DPS = imu_mapping_from_config("gpst_unix_g_dps")


def cut(src: Path, dst: Path, keep: float = 0.5, pad: bytes = b"") -> tuple[Path, int]:
    """``src`` cut inside its last line (``keep`` of its characters left), plus ``pad`` (a file system's NUL
    bytes); returns the file and the number of the cut line."""
    data = src.read_bytes().rstrip(b"\r\n")
    start = data.rfind(b"\n") + 1
    dst.write_bytes(data[: start + max(1, int((len(data) - start) * keep))] + pad)
    return dst, data.count(b"\n") + 1


def whole_but_last(src: Path, dst: Path) -> Path:
    """``src`` without its last line: what the cut file must read as."""
    data = src.read_bytes().rstrip(b"\r\n")
    dst.write_bytes(data[: data.rfind(b"\n") + 1])
    return dst


def assert_warned(caplog, path: Path, line: int) -> None:
    msgs = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert any(str(path) in m and f"line {line} dropped: the file ends inside it" in m for m in msgs), msgs


def test_csv_imu_cut_last_line(tmp_path, caplog):
    src = DATA / "walk_imu_excerpt.csv"
    p, n = cut(src, tmp_path / "imu.csv")
    with caplog.at_level(logging.WARNING, logger="skinav_graph.io"):
        got, _ = load_imu_csv(p, GPST_G_DPS)
    assert n == 301
    assert_warned(caplog, p, 301)
    # the sample-time midpoints of an instantaneous record: the last kept sample is the same as in the complete
    # file without its last line
    want, _ = load_imu_csv(whole_but_last(src, tmp_path / "w.csv"), GPST_G_DPS)
    assert got.equals(want, rtol=0, atol=0) and len(got) == 299


def test_malformed_lines_that_are_not_a_cut_still_raise(tmp_path):
    src = (DATA / "walk_imu_excerpt.csv").read_text().splitlines()
    short = src[-1][: len(src[-1]) // 2]
    # the same short last line, written whole (with its line end): not a cut, it still stops the read
    (tmp_path / "a.csv").write_text("\n".join(src[:-1] + [short]) + "\n")
    with pytest.raises(InputFileError, match=r"a.csv, line 301: expected 7 fields as in the header, got 3"):
        load_imu_csv(tmp_path / "a.csv", GPST_G_DPS)
    # a malformed line before a cut last line: the first bad line stops the read, as before
    (tmp_path / "b.csv").write_text("\n".join(src[:100] + [src[100][:20]] + src[101:-1] + [short]))
    with pytest.raises(InputFileError, match=r"b.csv, line 101: expected 7 fields"):
        load_imu_csv(tmp_path / "b.csv", GPST_G_DPS)
    # a cut inside the last number still reads as a number: it cannot be told from a complete line and is kept
    (tmp_path / "c.csv").write_text("\n".join(src[:-1] + [src[-1][:-2]]))
    assert len(load_imu_csv(tmp_path / "c.csv", GPST_G_DPS)[0]) == 300


def test_nul_padding_after_the_cut_line(tmp_path, caplog):
    p, n = cut(DATA / "walk_imu_excerpt.csv", tmp_path / "imu.csv", pad=b"\x00" * 4096)
    with caplog.at_level(logging.WARNING, logger="skinav_graph.io"):
        assert len(load_imu_csv(p, GPST_G_DPS)[0]) == 299
    assert_warned(caplog, p, n)


def test_xsens_export_imu_and_magnetometer_cut_last_line(tmp_path, caplog):
    src = XSENS / "MT_012005D6_031-000_00B421AF.txt"
    p, n = cut(src, tmp_path / "mt.txt", keep=0.3)
    imu_map = imu_mapping_from_config("xsens_mt_manager")
    mag_map = mag_mapping_from_config({"preset": "xsens_mt_manager", "mag_au_norm_uT": 48.9})
    with caplog.at_level(logging.WARNING, logger="skinav_graph.io"):
        imu, _ = load_imu_csv(p, imu_map)
        mag, _ = load_mag_csv(p, mag_map)
    assert_warned(caplog, p, n)
    w = whole_but_last(src, tmp_path / "w.txt")
    assert len(imu) == 3368 and imu.equals(load_imu_csv(w, imu_map)[0], rtol=0, atol=0)
    assert mag.equals(load_mag_csv(w, mag_map)[0], rtol=0, atol=0)


def test_rtklib_pos_cut_last_line_is_in_the_read_report(tmp_path):
    src = DATA / "walk_gnss_excerpt.pos"
    p, n = cut(src, tmp_path / "g.pos")
    g, rep = load_rtklib_pos(p)
    assert len(g) == 79 and rep.records == 80 and rep.skipped == {"incomplete last line (cut mid-write)": 1}
    assert rep.notes[0].startswith(f"line {n} dropped: the file ends inside it") and "expected 24 columns" in rep.notes[0]
    assert g.equals(load_rtklib_pos(whole_but_last(src, tmp_path / "w.pos"))[0], rtol=0, atol=0)


def test_nmea_cut_last_sentence(tmp_path):
    src = DATA / "walk_gnss_excerpt.nmea"
    lines = src.read_text().splitlines()
    # cut inside a GGA: that epoch loses its position
    k = max(i for i, ln in enumerate(lines) if ln.startswith("$GNGGA"))
    (tmp_path / "src.nmea").write_text("\n".join(lines[: k + 1]) + "\n")
    p, n = cut(tmp_path / "src.nmea", tmp_path / "g.nmea", keep=0.6)
    for strict in (True, False):
        g, rep = load_nmea(p, NmeaOptions(strict=strict))
        assert len(g) == 79 and rep.skipped["incomplete last line (cut mid-write)" if strict else "checksum failures"]
    g, rep = load_nmea(p)
    assert f"line {n} dropped" in rep.summary() and "checksum missing" in rep.summary()


def test_gnss_and_reference_csv_cut_last_line(tmp_path, caplog):
    rows = [f"{1_766_000_000 + k}.0,46.3{k:04d},7.48,2200.{k},{k * 0.01:.2f},0.5,-0.1,1,0,0,0" for k in range(6)]
    text = "t,lat,lon,h,vn,ve,vd,qw,qx,qy,qz\n" + "\n".join(rows)
    (tmp_path / "r.csv").write_text(text[:-9])                 # cut inside the quaternion of the last row
    g, rep = load_gnss_csv(tmp_path / "r.csv", gnss_mapping_from_config(
        {"time": "t", "position": ["lat", "lon", "h"], "sigma_m": [0.5, 0.5, 1.0]}))
    assert len(g) == 5 and rep.skipped == {"incomplete last line (cut mid-write)": 1}
    assert rep.notes[0].startswith("line 7 dropped")
    with caplog.at_level(logging.WARNING, logger="skinav_graph.io"):
        ref, _ = load_reference_csv(tmp_path / "r.csv", reference_mapping_from_config(
            {"time": "t", "position": ["lat", "lon", "h"], "velocity": ["vn", "ve", "vd"],
             "quaternion": ["qw", "qx", "qy", "qz"]}), LocalFrame(46.3, 7.48, 2200.0))
    assert len(ref) == 5
    assert_warned(caplog, tmp_path / "r.csv", 7)


def test_native_tables_and_streamed_tables_cut_last_line(tmp_path, caplog, small_run):
    folder = write_run_folder(tmp_path / "run", small_run).parent
    cut_line = {}
    for name, reader, n_rows in (("imu.csv", native.read_imu, len(small_run.imu)),
                                 ("gnss.csv", native.read_gnss, len(small_run.gnss))):
        p, n = cut(folder / name, tmp_path / name, keep=0.4)
        cut_line[name] = n
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="skinav_graph.io"):
            got = reader(p)
        assert len(got) == n_rows - 1
        assert_warned(caplog, p, n)
    want = native.read_imu(folder / "imu.csv")
    assert native.read_imu(tmp_path / "imu.csv").equals(
        type(want)(want.t_s[:-1], want.specific_force_b[:-1], want.angular_rate_b[:-1]), rtol=0, atol=0)
    # streamed in small batches (a day's recording): the same rows, the same warning
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="skinav_graph.io"):
        t = np.concatenate([b["t_s"] for b in iter_table(tmp_path / "imu.csv", native.IMU_COLUMNS, kind="IMU",
                                                         batch_bytes=4096)])
    np.testing.assert_array_equal(t, want.t_s[:-1])
    assert_warned(caplog, tmp_path / "imu.csv", cut_line["imu.csv"])
    # a malformed complete line in a stream still stops it
    lines = (folder / "imu.csv").read_text().splitlines()
    lines[-1] = lines[-1][:10]
    (tmp_path / "bad.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(InputFileError, match="malformed IMU table"):
        list(iter_table(tmp_path / "bad.csv", native.IMU_COLUMNS, kind="IMU", batch_bytes=4096))
