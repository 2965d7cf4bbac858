"""CSV IMU / magnetometer readers: the real excerpt, an MT Manager-style export, increments, unit mistakes and
malformed files."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from skinav_graph.core.errors import ConfigError, InputFileError
from skinav_graph.io import timesys
from skinav_graph.io.csv_imu import (IMU_MAPPING_PRESETS, CsvImuMapping, CsvMagMapping, imu_mapping_from_config,
                                     mag_mapping_from_config, load_imu_csv, read_imu_csv, read_mag_csv)
from skinav_graph.nav.rotations import exp_so3, quat_wxyz_from_R
from skinav_graph.core.settings import to_mapping
from helpers.paths import TEST_DATA

DATA = TEST_DATA
EXCERPT = DATA / "walk_imu_excerpt.csv"
G = 9.80665
RAW = CsvImuMapping()   # the shared sets' header, interval_end


def write(tmp_path: Path, lines, name="imu.csv") -> Path:
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


def table(t, a, w, header="gpst_unix_s,acc_x_g,acc_y_g,acc_z_g,gyro_x_dps,gyro_y_dps,gyro_z_dps"):
    return [header] + [f"{ti:.4f},{x[0]:.6f},{x[1]:.6f},{x[2]:.6f},{y[0]:.6f},{y[1]:.6f},{y[2]:.6f}"
                       for ti, x, y in zip(t, a, w)]


def test_real_excerpt_units_and_times():
    raw = np.loadtxt(EXCERPT, delimiter=",", skiprows=1)
    imu = read_imu_csv(EXCERPT, RAW)
    assert len(imu) == 300
    np.testing.assert_array_equal(imu.t_s, raw[:, 0])                 # already GPST Unix seconds
    np.testing.assert_allclose(imu.specific_force_b, raw[:, 1:4] * G)
    np.testing.assert_allclose(imu.angular_rate_b, np.radians(raw[:, 4:7]))
    assert np.median(np.linalg.norm(imu.specific_force_b, axis=1)) == pytest.approx(1.011 * G, rel=2e-3)
    # The preset treats the consumer-MEMS register reads as instantaneous: stamps move to the interval midpoints.
    inst = read_imu_csv(EXCERPT, IMU_MAPPING_PRESETS["gpst_unix_g_dps"])
    np.testing.assert_allclose(inst.t_s[:-1], 0.5 * (raw[:-1, 0] + raw[1:, 0]))
    assert inst.t_s[-1] == pytest.approx(raw[-1, 0] + 0.5 * (raw[-1, 0] - raw[-2, 0]))
    np.testing.assert_array_equal(inst.specific_force_b, imu.specific_force_b)
    shifted = read_imu_csv(EXCERPT, CsvImuMapping(time_offset_s=-0.125))
    np.testing.assert_allclose(shifted.t_s, imu.t_s - 0.125)


def _xsens_export(n=200, wrap_at=120, first_valid=10):
    """An MT Manager-style export: '//' preamble, tabs, SampleTimeFine wrapping, UTC_* columns (empty at first)."""
    rate = 100.0
    stf = (np.arange(n) - wrap_at) * 100 % 2 ** 32             # 10 kHz ticks, wraps between rows wrap_at-1, wrap_at
    utc0 = timesys.gpst_unix_from_utc_calendar(2026, 2, 15, 10, 0, 0.0) - 18.0   # POSIX of 10:00:00 UTC
    t_utc = utc0 + np.arange(n) / rate
    k = np.arange(n)[:, None]
    acc = np.array([0.1, -0.2, 9.81]) + 0.01 * np.sin(k * [0.1, 0.2, 0.3])
    gyr = 0.5 * np.sin(k * [0.05, 0.07, 0.11])                        # rad/s
    mag = np.array([0.40, 0.05, 0.90]) + 0.001 * k                    # a.u.
    head = ["// General information:", "//  MT Manager version: 2022.2.0", "// Coordinate system: ENU",
            "\t".join(["PacketCounter", "SampleTimeFine", "UTC_Nano", "UTC_Year", "UTC_Month", "UTC_Day", "UTC_Hour",
                       "UTC_Minute", "UTC_Second", "UTC_Valid", "Acc_X", "Acc_Y", "Acc_Z", "Gyr_X", "Gyr_Y", "Gyr_Z",
                       "Mag_X", "Mag_Y", "Mag_Z", "Roll"])]
    rows = []
    for i in range(n):
        y, mo, d, hh, mi, ss = timesys.calendar_from_gpst_unix(t_utc[i])   # POSIX seconds read as a calendar
        if i < first_valid:
            utc = [""] * 7 + [""]
        else:
            sec = int(ss)
            utc = [str(int(round((ss - sec) * 1e9))), str(y), str(mo), str(d), str(hh), str(mi), str(sec), "7"]
        rows.append("\t".join([f"{i:05d}", str(int(stf[i]))] + utc + [f"{v:.6f}" for v in acc[i]] +
                              [f"{v:.6f}" for v in gyr[i]] + [f"{v:.6f}" for v in mag[i]] + ["NaN"]))
    return head + rows, t_utc + 18.0, acc, gyr, mag


def test_xsens_mt_manager_export(tmp_path):
    lines, t_gpst, acc, gyr, mag = _xsens_export()
    p = write(tmp_path, lines, "mt.txt")
    imu = read_imu_csv(p, IMU_MAPPING_PRESETS["xsens_mt_manager"])
    np.testing.assert_allclose(imu.t_s, t_gpst, atol=2e-6)          # unwrapped counter + median UTC anchor
    np.testing.assert_allclose(imu.specific_force_b, acc, atol=1e-6)
    np.testing.assert_allclose(imu.angular_rate_b, gyr, atol=1e-6)
    m = read_mag_csv(p, mag_mapping_from_config({"preset": "xsens_mt_manager", "mag_au_norm_uT": 48.0}))
    np.testing.assert_allclose(m.field_b_uT, mag * 48.0, atol=1e-4)
    np.testing.assert_allclose(m.t_s, t_gpst, atol=2e-6)
    # Without the UTC columns the counter is device time (relative), offset as asked.
    rel = read_imu_csv(p, imu_mapping_from_config({"preset": "xsens_mt_manager", "utc_columns": [], "utc_valid": "",
                                                   "time_offset_s": 5.0}))
    np.testing.assert_allclose(np.diff(rel.t_s), 0.01, atol=1e-9)
    assert rel.t_s[0] == pytest.approx(5.0 + (2 ** 32 - 120 * 100) * 1e-4)
    # No valid UTC row at all: the preset keeps device time (relative); utc_required makes it an error.
    lines2, *_ = _xsens_export(n=20, first_valid=20)
    p2 = write(tmp_path, lines2, "mt2.txt")
    rel2, timing = load_imu_csv(p2, IMU_MAPPING_PRESETS["xsens_mt_manager"])
    assert not timing.absolute and timing.source == "SampleTimeFine"
    assert rel2.t_s[0] == pytest.approx((2 ** 32 - 120 * 100) * 1e-4)
    with pytest.raises(InputFileError, match="no row has a valid UTC time"):
        read_imu_csv(p2, imu_mapping_from_config({"preset": "xsens_mt_manager", "utc_required": True}))


def test_increments_become_rates(tmp_path):
    n, dt = 50, 0.01
    t = 1.75e9 + dt * np.arange(1, n + 1)
    rng = np.random.default_rng(3)
    w = rng.normal(size=(n, 3)) * 2.0          # rad/s, up to ~6 rad/s
    f = rng.normal(size=(n, 3)) + [0, 0, -9.8]
    q = quat_wxyz_from_R(exp_so3(w * dt))
    dv = f * dt
    head = "t\tdq_W\tdq_X\tdq_Y\tdq_Z\tdv[1]\tdv[2]\tdv[3]"
    rows = [f"{t[i]:.6f}\t" + "\t".join(f"{v:.12f}" for v in (*q[i], *dv[i])) for i in range(n)]
    p = write(tmp_path, [head] + rows, "inc.txt")
    m = imu_mapping_from_config({"preset": "xsens_mt_manager_increments", "comment": "#", "time": "t",
                                 "time_unit": "s", "time_system": "gpst_unix", "utc_columns": [], "utc_valid": ""})
    imu = read_imu_csv(p, m)
    # Increments are divided by intervals of stamps near 1.75e9 s, which float64 holds to ±0.24 µs (2.4e-5 of 10 ms).
    np.testing.assert_allclose(imu.angular_rate_b, w, rtol=5e-5, atol=1e-8)
    np.testing.assert_allclose(imu.specific_force_b, f, rtol=5e-5, atol=1e-8)
    np.testing.assert_allclose(imu.angular_rate_b * imu.dt_s[:, None], w * dt, atol=1e-10)   # the increment is kept
    # Angle increments in degrees, whitespace-separated, headerless with positional names.
    rows = [f"{t[i]:.6f} " + " ".join(f"{v:.10f}" for v in (*np.degrees(w[i] * dt), *dv[i])) for i in range(n)]
    p2 = write(tmp_path, rows, "inc2.txt")
    m2 = CsvImuMapping(delimiter="whitespace", header=False, time="1", accel=(), gyro=(),
                       delta_angle=("2", "3", "4"), delta_angle_unit="deg", delta_v=("5", "6", "7"))
    imu2 = read_imu_csv(p2, m2)
    np.testing.assert_allclose(imu2.angular_rate_b, w, rtol=5e-5, atol=1e-7)
    m3 = CsvImuMapping(delimiter="whitespace", header=False, column_names=("t", "a", "b", "c", "x", "y", "z"),
                       time="t", accel=(), gyro=(), delta_angle=("a", "b", "c"), delta_angle_unit="deg",
                       delta_v=("x", "y", "z"))
    np.testing.assert_allclose(read_imu_csv(p2, m3).specific_force_b, f, rtol=5e-5, atol=1e-7)


def test_unit_mistakes_are_named(tmp_path):
    with pytest.raises(InputFileError, match=r"accel columns acc_x_g, acc_y_g, acc_z_g declared m/s2: median "
                                             r"specific-force norm 1.01 m/s² .* look like g") as e:
        read_imu_csv(EXCERPT, CsvImuMapping(accel_unit="m/s2"))
    assert e.value.line == 1
    n = 400
    t = 1.75e9 + 0.01 * np.arange(n)
    k = np.arange(n)[:, None]
    acc_ms2 = np.array([0.2, 0.1, 9.8]) + 0.0 * k
    w_dps = 120.0 * np.sin(0.05 * k + [0.0, 1.0, 2.0])
    p = write(tmp_path, table(t, acc_ms2, w_dps))
    with pytest.raises(InputFileError, match=r"declared g: median specific-force norm 96.1 m/s² .* look like m/s2"):
        read_imu_csv(p, RAW)
    with pytest.raises(InputFileError, match=r"gyro column gyro_\w_dps declared rad/s: .* exceed 10 rad/s .* look "
                                             r"like deg/s"):
        read_imu_csv(p, CsvImuMapping(accel_unit="m/s2", gyro_unit="rad/s"))
    ok = read_imu_csv(p, CsvImuMapping(accel_unit="m/s2"))
    np.testing.assert_allclose(ok.angular_rate_b, np.radians(np.round(w_dps, 6)), atol=1e-9)
    assert read_imu_csv(p, CsvImuMapping(check_units=False)).specific_force_b[0, 2] == pytest.approx(9.8 * G)
    # Time in milliseconds declared as seconds.
    pm = write(tmp_path, table(t * 1000.0 - 1.7e12, acc_ms2, w_dps), "ms.csv")
    with pytest.raises(InputFileError, match=r"declared s: median IMU sample interval 10 s is implausible; the "
                                             r"numbers look like ms"):
        read_imu_csv(pm, CsvImuMapping(accel_unit="m/s2", time_offset_s=1.7e9))
    # Magnetic field in nT declared as µT.
    mag_nt = [f"{ti:.3f},{20000.0:.1f},{1000.0:.1f},{45000.0:.1f}" for ti in t[:50]]
    pn = write(tmp_path, ["t,mx,my,mz"] + mag_nt, "mag.csv")
    with pytest.raises(InputFileError, match=r"mag columns mx, my, mz declared uT: median field norm 4.93e\+04 µT .* "
                                             r"look like nT"):
        read_mag_csv(pn, CsvMagMapping(time="t", mag=("mx", "my", "mz")))
    m = read_mag_csv(pn, CsvMagMapping(time="t", mag=("mx", "my", "mz"), mag_unit="nT"))
    np.testing.assert_allclose(m.field_b_uT[0], [20.0, 1.0, 45.0])
    g = read_mag_csv(write(tmp_path, ["t,mx,my,mz"] + [f"{ti:.3f},0.2,0.01,0.45" for ti in t[:50]], "g.csv"),
                     CsvMagMapping(time="t", mag=("mx", "my", "mz"), mag_unit="gauss"))
    np.testing.assert_allclose(g.field_b_uT[0], [20.0, 1.0, 45.0])


def test_relative_times_need_an_offset(tmp_path):
    t = 0.01 * np.arange(1, 101)
    p = write(tmp_path, table(t, np.tile([0, 0, 1.0], (100, 1)), np.zeros((100, 3))))
    with pytest.raises(InputFileError, match="before 1980 .* relative times need epoch") as e:
        read_imu_csv(p, RAW)
    assert e.value.line == 2
    imu = read_imu_csv(p, CsvImuMapping(time_offset_s=1.75e9))
    assert imu.t_s[0] == pytest.approx(1.75e9 + 0.01)
    # the declared absolute start of the recording: the first row is at the epoch (UTC here, + 18 leap seconds)
    ep = read_imu_csv(p, imu_mapping_from_config({"epoch": "2026-12-13T10:15:00.25", "time_system": "utc"}))
    start = timesys.gpst_unix_from_utc_calendar(2026, 12, 13, 10, 15, 0.25)
    assert ep.t_s[0] == start and ep.t_s[-1] == pytest.approx(start + 0.99, abs=1e-9)
    import datetime as _d
    ep2 = read_imu_csv(p, imu_mapping_from_config({"epoch": _d.datetime(2026, 12, 13, 11, 15, 0, 250000,
                                                                          tzinfo=_d.timezone(_d.timedelta(hours=1)))}))
    np.testing.assert_array_equal(ep2.t_s, ep.t_s)        # an explicit offset is UTC whatever time_system says
    gps = read_imu_csv(p, imu_mapping_from_config({"epoch": "2026-12-13T10:15:00.25", "time_system": "gpst"}))
    assert ep.t_s[0] - gps.t_s[0] == pytest.approx(18.0)
    # POSIX UTC and GPS-epoch seconds.
    pu = write(tmp_path, table(1.75e9 + t, np.tile([0, 0, 1.0], (100, 1)), np.zeros((100, 3))), "utc.csv")
    u = read_imu_csv(pu, CsvImuMapping(time_system="unix_utc"))
    np.testing.assert_allclose(u.t_s - imu.t_s, 18.0, atol=1e-6)
    ms = write(tmp_path, table(1.40e12 + 10.0 * np.arange(100), np.tile([0, 0, 1.0], (100, 1)), np.zeros((100, 3)),
                               header="t_ms,ax,ay,az,gx,gy,gz"), "ms.csv")
    g = read_imu_csv(ms, CsvImuMapping(time="t_ms", time_unit="ms", time_system="gpst", accel=("ax", "ay", "az"),
                                       gyro=("gx", "gy", "gz")))
    assert g.t_s[0] == pytest.approx(1.40e9 + timesys.GPS_EPOCH_UNIX_S)


def _good_rows(n=5):
    return table(1.75e9 + 0.01 * np.arange(n), np.tile([0.0, 0.0, 1.0], (n, 1)), np.zeros((n, 3)))


@pytest.mark.parametrize("edit, match, line", [
    (lambda L: L[:3] + [L[3] + ",7"] + L[4:], "expected 7 fields as in the header, got 8", 4),
    (lambda L: L[:3] + [L[3].replace("0.000000", "0.0x0", 1)] + L[4:], "column 'acc_x_g': cannot parse '0.0x0' as a number", 4),
    (lambda L: L[:3] + [L[3].replace("1.000000", "nan", 1)] + L[4:], "column 'acc_z_g': value 'nan' is not a finite number", 4),
    (lambda L: L[:3] + [L[3].replace("1.000000", "", 1)] + L[4:], "column 'acc_z_g': cannot parse an empty field", 4),
    (lambda L: L[:3] + [L[4], L[3]] + L[5:], "is out of order .*previous time .* at line 4", 5),
    (lambda L: L[:4] + [L[3]] + L[5:], "is duplicate", 5),
    (lambda L: [L[0].replace("acc_z_g", "acc_zz_g")] + L[1:], "accel column 'acc_z_g' not found; did you mean "
                                                              "'acc_zz_g'", 1),
    (lambda L: L[:1], "no data lines after the header", None),
    (lambda L: ["# only a comment"], "no header line", None),
])
def test_malformed_tables_name_the_line(tmp_path, edit, match, line):
    lines = edit(_good_rows())
    p = write(tmp_path, lines)
    with pytest.raises(InputFileError, match=match) as e:
        read_imu_csv(p, RAW)
    assert e.value.line == line and str(p) in str(e.value)


def test_comments_blank_lines_and_unused_bad_columns(tmp_path):
    lines = _good_rows(6)
    lines = ["# logger v1", lines[0].replace(",gyro_z_dps", ",gyro_z_dps,status"), "",
             *[ln + ",ok" for ln in lines[1:4]], "# pause", *[ln + ",NaN" for ln in lines[4:]]]
    imu = read_imu_csv(write(tmp_path, lines), RAW)
    assert len(imu) == 6
    with pytest.raises(InputFileError, match="file not found"):
        read_imu_csv(tmp_path / "missing.csv", RAW)
    (tmp_path / "empty.csv").write_text("")
    with pytest.raises(InputFileError, match="file is empty"):
        read_imu_csv(tmp_path / "empty.csv", RAW)


def test_mappings_from_run_yaml():
    import yaml
    text = """
preset: gpst_unix_g_dps
time_offset_s: -0.125
"""
    m = imu_mapping_from_config(yaml.safe_load(text), "inputs.imu.mapping", "run.yaml")
    assert m.time_offset_s == -0.125 and m.sample_time == "instantaneous" and m.accel_unit == "g"
    assert imu_mapping_from_config("xsens_mt_manager").gyro_unit == "rad/s"
    full = imu_mapping_from_config(to_mapping(m))
    assert full == m
    with pytest.raises(ConfigError, match=r"run.yaml: key 'inputs.imu.mapping.accel_units': unknown key "
                                          r"'accel_units'; did you mean 'accel_unit'\?"):
        imu_mapping_from_config({"accel_units": "g"}, "inputs.imu.mapping", "run.yaml")
    with pytest.raises(ConfigError, match=r"key 'inputs.imu.mapping.gyro_unit': expected one of deg/s, rad/s, got "
                                          r"'dps'"):
        imu_mapping_from_config({"gyro_unit": "dps"}, "inputs.imu.mapping", "run.yaml")
    with pytest.raises(ConfigError, match=r"key 'inputs.imu.mapping.sample_time': increments cover the interval"):
        imu_mapping_from_config({"preset": "xsens_mt_manager_increments", "sample_time": "instantaneous"},
                                "inputs.imu.mapping")
    with pytest.raises(ConfigError, match=r"key 'm.accel': expected 3 column names"):
        imu_mapping_from_config({"accel": ["a", "b"]}, "m")
    with pytest.raises(ConfigError, match=r"key 'inputs.mag.mapping.mag_au_norm_uT': mag_unit au"):
        mag_mapping_from_config("xsens_mt_manager", "inputs.mag.mapping")
    with pytest.raises(ConfigError, match="delimiter must be one character"):
        CsvImuMapping(delimiter=";;")
    assert math.isclose(CsvImuMapping().g_mps2, G)
