"""GNSS files as real receivers and tools write them: comment lines, several constellations per epoch, unusable
sigmas, option dates as strings or YAML dates; and the native file's and the loader's messages."""
import datetime as dt

import numpy as np
import pytest
import yaml

from skinav_graph.app.config import load_config
from skinav_graph.core.errors import ConfigError, InputFileError
from skinav_graph.io import timesys
from skinav_graph.app.loader import load_run, write_run_folder
from skinav_graph.io.native import read_gnss
from skinav_graph.io.nmea import NmeaOptions, load_nmea
from skinav_graph.io.readers import gnss_options_from_config, read_gnss as read_any_gnss
from skinav_graph.io.rtklib import QUALITY_SIGMA_M, load_rtklib_pos
from helpers.paths import TEST_DATA

DATA = TEST_DATA / "gnss_receivers"


def test_gpsd_log_with_comment_header_reads_in_strict_mode():
    fixes, rep = load_nmea(DATA / "gpsd_bu353_glonass_excerpt.nmea")          # strict: true (the default)
    assert len(fixes) == 2 and rep.skipped == {"epochs without GGA": 1}     # 08:14:03 has RMC only
    # 08:14:04 UTC on 2014-05-26 (date from GNRMC/GPZDA), + 16 leap seconds
    assert fixes.t_s[0] == timesys.gpst_unix_from_utc_calendar(2014, 5, 26, 8, 14, 4.0)
    assert fixes.lat_deg[0] == pytest.approx(55 + 41.1939 / 60, abs=1e-12)
    assert fixes.height_m.tolist() == pytest.approx([66.1 + 14.5, 66.0 + 14.5])


def test_same_epoch_gga_of_several_constellations_is_one_epoch():
    fixes, rep = load_nmea(DATA / "sirfstarv_gp_gl_same_epoch.nmea")
    assert len(fixes) == 3 and rep.skipped == {"same-epoch GGA of another talker (merged)": 3}
    assert fixes.num_sats.tolist() == [6, 6, 6]                 # the first (GP) sentence, not the GL one
    assert np.diff(fixes.t_s).tolist() == [1.0, 1.0]


def test_combined_gn_sentence_is_preferred_and_same_talker_twice_still_raises(tmp_path):
    import functools
    s = lambda b: f"${b}*{functools.reduce(lambda a, c: a ^ ord(c), b, 0):02X}"
    gp = s("GPGGA,120000.00,4616.2000,N,00728.8000,E,1,05,1.5,500.0,M,48.0,M,,")
    gn = s("GNGGA,120000.00,4616.2100,N,00728.8000,E,1,14,0.7,500.0,M,48.0,M,,")
    p = tmp_path / "a.nmea"
    p.write_text("\n".join([gp, gn]) + "\n")
    fixes, _ = load_nmea(p, NmeaOptions(date=dt.date(2026, 2, 15)))
    assert fixes.num_sats.tolist() == [14] and fixes.lat_deg[0] == pytest.approx(46 + 16.21 / 60)
    p.write_text("\n".join([gp, gp]) + "\n")
    with pytest.raises(InputFileError, match="line 2: second GGA for the time"):
        load_nmea(p, NmeaOptions(date=dt.date(2026, 2, 15)))


def test_rows_with_zero_sigmas_are_kept_with_the_sigma_of_their_quality():
    fixes, rep = load_rtklib_pos(DATA / "rtklib_ex_zero_sigma.pos")
    assert len(fixes) == 3 and not rep.skipped and rep.records == 3
    h, v = QUALITY_SIGMA_M[2]                              # the degenerate row is float (Q 2)
    # only the zero sigmas are replaced: the row keeps its own 99.18 m vertical sigma
    assert fixes.sigma_pos_n.tolist() == [[0.0102, 0.0089, 0.0243], [h, h, 99.18], [0.0104, 0.0091, 0.0247]]
    assert rep.notes == ["1 rows with zero sigmas given the typical sigma of their quality flag "
                         "(horizontal/vertical: 1 Q=2 float 0.25/0.5 m)"]
    assert fixes.t_s[1] - fixes.t_s[0] == pytest.approx(0.2)


def test_option_dates_as_strings_or_yaml_dates(tmp_path):
    as_text = gnss_options_from_config("nmea", {"date": "2020-01-01"})
    as_date = gnss_options_from_config("nmea", yaml.safe_load("date: 2020-01-01"))
    assert as_text.date == as_date.date == dt.date(2020, 1, 1)
    with pytest.raises(ConfigError, match=r"inputs.gnss.options.*expected a date YYYY-MM-DD, got '2020-02-30'"):
        gnss_options_from_config("nmea", {"date": "2020-02-30"})
    # inputs.gnss.date and the run date, unquoted in run.yaml
    import functools
    body = "GPGGA,120000.00,4616.2000,N,00728.8000,E,1,05,1.5,500.0,M,48.0,M,,"
    log = tmp_path / "g.nmea"
    log.write_text(f"${body}*{functools.reduce(lambda a, c: a ^ ord(c), body, 0):02X}\n")

    class Spec:
        format, time_system, date, options = "nmea", None, dt.date(2020, 1, 1), None
    fixes = read_any_gnss(log, Spec())
    assert fixes.t_s[0] == timesys.gpst_unix_from_utc_calendar(2020, 1, 1, 12, 0, 0.0)


def test_run_yaml_takes_unquoted_dates_and_large_time_offsets(small_run, tmp_path):
    path = write_run_folder(tmp_path / "run", small_run)
    text = path.read_text().replace("date: '2026-02-15'", "date: 2026-02-15")
    assert "date: 2026-02-15\n" in text
    cfg = yaml.safe_load(text)
    cfg["inputs"]["gnss"]["time_offset_s"] = 0.0
    cfg["inputs"]["imu"]["time_offset_s"] = 7200.0          # beyond the old ±3600 s limit
    cfg["inputs"]["mag"]["time_offset_s"] = 7200.0
    cfg["epoch_gpst_unix_s"] = small_run.epoch_gpst_unix_s
    path.write_text(yaml.safe_dump(cfg).replace("date: '2026-02-15'", "date: 2026-02-15"))
    loaded = load_config(path)
    assert loaded.run_date() == dt.date(2026, 2, 15)
    assert loaded.inputs.imu.time_offset_s == 7200.0


def _native(tmp_path, run, edit, name="gnss.csv"):
    d = write_run_folder(tmp_path / "run", run).parent
    lines = (d / name).read_text().splitlines()
    edit(lines)
    (d / name).write_text("\n".join(lines) + "\n")
    return d


def test_negative_sigma_in_native_gnss_names_file_line_and_column(tmp_path, small_run):
    def neg(lines):
        f = lines[4].split(",")
        f[5] = "-0.3"
        lines[4] = ",".join(f)
    d = _native(tmp_path, small_run, neg)
    with pytest.raises(InputFileError, match=r"gnss.csv, line 5: column sigma_e_m: sigma -0.3 must be positive"):
        read_gnss(d / "gnss.csv")


def test_one_fix_inside_the_imu_span_is_said_so(tmp_path, small_run):
    g = small_run.gnss
    run = small_run.replace(gnss=g.select(np.r_[0:1]).shifted(0.0).merged(g.select(np.r_[1:len(g)]).shifted(100.0)),
                            metadata={**small_run.metadata, "synchronous_clocks": True})   # else aligned when prepared
    path = write_run_folder(tmp_path / "run", run)
    with pytest.raises(InputFileError, match=r"only one GNSS fix \(at 1.000 s on the run clock\) lies inside the "
                                             r"IMU times \[0.010, 5.000\] s, of 5 fixes in \[1.000, 105.000\] s; at least 2"):
        load_run(load_config(path), path)


def test_a_fix_1000_km_off_reaches_the_solvers_unchanged(tmp_path, small_run):
    g = small_run.gnss
    lat = g.lat_deg.copy()
    lat[2] += 1000e3 / 111.2e3                                      # ≈ 1000 km north
    run = small_run.replace(gnss=type(g)(g.t_s, lat, g.lon_deg, g.height_m, g.sigma_pos_n, g.quality, g.vel_n,
                                         g.sigma_vel_n, g.num_sats))
    path = write_run_folder(tmp_path / "run", run)
    back = load_run(load_config(path), path)
    assert back.gnss.lat_deg.tolist() == lat.tolist()
    assert back.gnss_pos_n[2, 0] == pytest.approx(1000e3, rel=0.01)
