"""Reader dispatch (formats and options from run.yaml) and the loader reading the real excerpts end to end."""
from __future__ import annotations

import shutil

import numpy as np
import pytest

from skinav_graph.app.config import GnssInput, load_config
from skinav_graph.core.errors import ConfigError
from skinav_graph.io import readers
from skinav_graph.app.loader import load_run
from helpers.paths import TEST_DATA

DATA = TEST_DATA


def test_gnss_dispatch_and_option_errors():
    pos = readers.read_gnss(DATA / "walk_gnss_excerpt.pos", "rtklib_pos", {"geoid_separation_m": -21.387})
    ubx = readers.read_gnss(DATA / "walk_gnss_excerpt.ubx", GnssInput(file="x", format="ubx"))
    np.testing.assert_allclose(pos.height_m, ubx.height_m, atol=1.5e-3)
    no_rmc = readers.read_gnss(DATA / "walk_gnss_excerpt.nmea", GnssInput(file="x", format="nmea", date="2025-08-28"))
    assert len(no_rmc) == 80
    utc = readers.read_gnss(DATA / "walk_gnss_excerpt.pos", GnssInput(file="x", format="rtklib_pos", time_system="utc"))
    np.testing.assert_allclose(utc.t_s - pos.t_s, 18.0)
    with pytest.raises(ConfigError, match=r"key 'inputs.gnss.format': unknown format 'pos'"):
        readers.read_gnss(DATA / "walk_gnss_excerpt.pos", "pos")
    with pytest.raises(ConfigError, match=r"key 'inputs.gnss.options.uere_singel_m': .* did you mean 'uere_single_m'"):
        readers.read_gnss(DATA / "walk_gnss_excerpt.nmea", "nmea", {"uere_singel_m": 2.0})
    with pytest.raises(ConfigError, match=r"key 'inputs.gnss.date': date is only used by format nmea"):
        readers.read_gnss(DATA / "walk_gnss_excerpt.pos", GnssInput(file="x", format="rtklib_pos", date="2025-08-28"))
    with pytest.raises(ConfigError, match=r"key 'inputs.gnss.time_system': UBX NAV-PVT"):
        readers.read_gnss(DATA / "walk_gnss_excerpt.ubx", GnssInput(file="x", format="ubx", time_system="utc"))
    with pytest.raises(ConfigError, match="unknown sensor kind"):
        readers.read_sensor_csv("baro", DATA / "walk_imu_excerpt.csv")


@pytest.mark.parametrize("gnss_file, fmt", [("walk_gnss_excerpt.pos", "rtklib_pos"),
                                            ("walk_gnss_excerpt.ubx", "ubx"), ("walk_gnss_excerpt.nmea", "nmea")])
def test_loader_builds_a_run_from_the_real_excerpts(tmp_path, gnss_file, fmt):
    for f in (gnss_file, "walk_imu_excerpt.csv"):
        shutil.copy(DATA / f, tmp_path / f)
    # The IMU excerpt spans the first 2 s of the log; move the GNSS excerpt (10 s later) onto it for the loader.
    (tmp_path / "run.yaml").write_text(f"""
name: walk
inputs:
  imu: {{file: walk_imu_excerpt.csv, format: csv, mapping: {{preset: gpst_unix_g_dps}}}}
  gnss: {{file: {gnss_file}, format: {fmt}, time_offset_s: -10.0}}
sensors:
  imu: {{profile: consumer_mems}}
model: {{time_offset: {{coarse: {{search: false}}}}}}    # one logger's clock: the fixes are cut to the IMU at load
""")
    cfg = load_config(tmp_path / "run.yaml")
    run = load_run(cfg, tmp_path / "run.yaml")
    assert run.epoch_gpst_unix_s == 1756402240.0          # floor of the first IMU stamp (GPST Unix s)
    assert run.imu.t_s[0] == pytest.approx(0.961 + 0.003, abs=1e-4)   # instantaneous → interval midpoint
    assert 5 <= len(run.gnss) <= 9
    assert run.gnss.t_s[0] >= run.imu.t_s[0]
    np.testing.assert_allclose(np.median(np.linalg.norm(run.imu.specific_force_b, axis=1)), 1.011 * 9.80665,
                               rtol=2e-3)
