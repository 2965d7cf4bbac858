"""IMU timing faults: gaps, rate mismatch and wild stamps are found, put on the Run and named in the outputs."""
import numpy as np
import pytest
import yaml

from skinav_graph.app.config import load_config
from skinav_graph.core.errors import InputFileError
from skinav_graph.sensors.imu_timing import ImuGap, imu_timing, stamp_outliers
from skinav_graph.io import native
from skinav_graph.app.loader import load_run, write_run_folder
from skinav_graph.app.outputs import summary
from skinav_graph.report.document import Document
from skinav_graph.report.single import imu_timing_section


def _stamps_with_gaps(rate=100.0, n=20000, gaps=((5000, 30), (12000, 50), (15000, 200))):
    t = np.arange(n) / rate
    drop = np.zeros(n, bool)
    for start, count in gaps:
        drop[start:start + count] = True
    return t[~drop]


def test_gaps_are_found_with_start_length_and_missing_samples():
    t = _stamps_with_gaps()                     # 0.3 s, 0.5 s and 2 s removed
    tm = imu_timing(t, 100.0)
    assert tm.gaps == (ImuGap(49.99, 50.3, 30), ImuGap(119.99, 120.5, 50), ImuGap(149.99, 152.0, 200))
    assert [round(g.length_s, 9) for g in tm.gaps] == [0.31, 0.51, 2.01]
    assert tm.missing_samples == 280 and not tm.rate_mismatch and not tm.ok
    assert tm.measured_rate_hz == pytest.approx(100.0)
    assert "IMU gap at 119.990 s: 0.510 s without samples (50 missing)" in "\n".join(tm.describe())
    # one lost sample is a gap at the default factor 1.5; a jittery but complete stream is not
    assert len(imu_timing(np.delete(np.arange(100) / 100.0, 40), 100.0).gaps) == 1
    jitter = np.arange(1000) / 100.0 + np.random.default_rng(1).uniform(-2e-3, 2e-3, 1000)
    assert imu_timing(jitter, 100.0).ok
    assert imu_timing(t, 100.0, gap_factor=60.0).gaps == (ImuGap(149.99, 152.0, 200),)


def test_rate_mismatch_with_the_configured_rate():
    t = np.arange(2000) / 125.0
    tm = imu_timing(t, 100.0)
    assert tm.rate_mismatch and tm.gaps == ()          # measured against the configured interval: no gaps
    assert tm.measured_rate_hz == pytest.approx(125.0)
    assert "IMU rate 125.000 Hz measured, 100 Hz configured" in tm.describe()[0]
    assert not imu_timing(np.arange(2000) / 101.0, 100.0).rate_mismatch     # inside the 2 % tolerance
    assert imu_timing(t, None).ok                       # nothing configured: measured rate only


def test_stamp_far_outside_the_others():
    t = np.arange(20000) / 100.0
    assert stamp_outliers(t).size == 0
    t[-1] = 1e7
    assert stamp_outliers(t).tolist() == [19999]
    t2 = np.arange(50) * 0.01
    t2[0] = -5e6
    assert stamp_outliers(t2).tolist() == [0]


def _native_imu_with(tmp_path, small_run, edit):
    d = write_run_folder(tmp_path / "run", small_run).parent
    lines = (d / "imu.csv").read_text().splitlines()
    edit(lines)
    (d / "imu.csv").write_text("\n".join(lines) + "\n")
    return d


def test_wild_stamp_in_native_imu_is_a_read_error_naming_the_line(tmp_path, small_run):
    def last_row_1e7(lines):
        f = lines[-1].split(",")
        lines[-1] = ",".join(["1e7"] + f[1:])
    d = _native_imu_with(tmp_path, small_run, last_row_1e7)
    n = len((d / "imu.csv").read_text().splitlines())
    with pytest.raises(InputFileError, match=rf"imu.csv, line {n}: time stamp 10000000.0 is far outside the others"):
        native.read_imu(d / "imu.csv")


def test_wild_stamp_in_the_middle_names_its_own_line(tmp_path, small_run):
    def row_1e7(lines):
        f = lines[100].split(",")
        lines[100] = ",".join(["1e7"] + f[1:])
    d = _native_imu_with(tmp_path, small_run, row_1e7)
    with pytest.raises(InputFileError, match=r"imu.csv, line 101: time stamp 10000000.0 is far outside"):
        native.read_imu(d / "imu.csv")


def test_loaded_run_carries_its_timing_and_outputs_name_it(tmp_path, small_run):
    keep = np.ones(len(small_run.imu), bool)
    keep[200:250] = False                                   # 0.5 s of rows lost
    imu = small_run.imu
    run = small_run.replace(imu=type(imu)(imu.t_s[keep], imu.specific_force_b[keep], imu.angular_rate_b[keep]))
    path = write_run_folder(tmp_path / "run", run)
    cfg = yaml.safe_load(path.read_text())
    cfg["inputs"]["imu"]["timing"] = {"gap_factor": 3.0}
    path.write_text(yaml.safe_dump(cfg))
    back = load_run(load_config(path), path)
    assert back.imu_timing.nominal_rate_hz == 100.0 and back.imu_timing.gap_factor == 3.0
    assert back.imu_timing.gaps == (ImuGap(imu.t_s[199], imu.t_s[250], 50),)
    s = summary(back, {}, {})["run"]["imu_timing"]
    assert s["gaps"] == [{"start_s": imu.t_s[199], "end_s": imu.t_s[250], "length_s": imu.t_s[250] - imu.t_s[199],
                          "missing_samples": 50, "bridged": None, "held": False}]   # not prepared for solving
    assert s["missing_samples"] == 50 and s["rate_mismatch"] is False
    doc = Document("r")
    imu_timing_section(doc, back)
    md = doc.to_markdown("figs")
    assert "IMU timing faults" in md and "| 2.000 | 2.510 | 0.510 | 50 |" in md.replace("  ", " ")
    clean = Document("r")
    imu_timing_section(clean, load_run(load_config(write_run_folder(tmp_path / "r2", small_run)),
                                       tmp_path / "r2" / "run.yaml"))
    assert "IMU timing" not in clean.to_markdown("figs")


def test_info_prints_the_gaps(tmp_path, small_run, capsys):
    from skinav_graph.cli import main
    imu = small_run.imu
    keep = np.r_[0:300, 330:len(imu)]
    run = small_run.replace(imu=type(imu)(imu.t_s[keep], imu.specific_force_b[keep], imu.angular_rate_b[keep]))
    path = write_run_folder(tmp_path / "run", run)
    assert main(["info", str(path)]) == 0
    assert "IMU gap at 3.000 s: 0.310 s without samples (30 missing)" in capsys.readouterr().out


def test_wild_stamp_in_a_csv_imu_names_its_line(tmp_path):
    from skinav_graph.io.csv_imu import CsvImuMapping, read_imu_csv
    t = 1.75e9 + np.arange(300) * 0.01
    t[-1] = 1.76e9                                          # a corrupted last row, 115 days later
    rows = "".join(f"{v!r},0.0,0.0,1.0,0.0,0.0,0.0\n" for v in t.tolist())
    p = tmp_path / "imu.csv"
    p.write_text("gpst_unix_s,acc_x_g,acc_y_g,acc_z_g,gyro_x_dps,gyro_y_dps,gyro_z_dps\n" + rows)
    with pytest.raises(InputFileError, match=r"imu.csv, line 301: time \(gpst_unix_s\) 1760000000.0 is far outside"):
        read_imu_csv(p, CsvImuMapping())
