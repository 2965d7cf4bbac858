"""io.raw_gnss: u-blox RXM-RAWX/SFRBX and RINEX 3 obs + nav into GnssObservations, checked against the RTK track.

CI data (tests/data/raw_gnss, cut from the walk log, BSD-3): a RINEX 3.04 obs + nav pair and a UBX excerpt.
The whole walk log (../shared/data/walk_rtklib) is used where present: 536 epochs, its 18 ephemerides, and the
single-point solution and raw residuals against its RTK .pos.
"""

from pathlib import Path

import numpy as np
import pymap3d
import pytest
from pyubx2 import UBX_PROTOCOL, UBXReader

from skinav_graph.core.errors import ConfigError, InputFileError
from skinav_graph.io.raw_gnss import (RawGnssOptions, load_constellation, load_rinex, load_ubx_raw, read_rinex,
                                     write_rinex_from_ubx)
from skinav_graph.io.rtklib import read_rtklib_pos
from skinav_graph.io.ubx import read_ubx
from skinav_graph.nav import satellites as S
from skinav_graph.nav.earth import R_en
from helpers.paths import SHARED_DATA, TEST_DATA

pytestmark = pytest.mark.slow      # simulations and real recordings: seconds each

RAW = TEST_DATA / "raw_gnss"
OBS, NAV, UBX = RAW / "walk_raw_excerpt.obs", RAW / "walk_raw_excerpt.nav", RAW / "walk_raw_excerpt.ubx"
WALK = SHARED_DATA / "walk_rtklib" if (SHARED_DATA / "walk_rtklib" / "gnss_1730.ubx").exists() else None
needs_walk = pytest.mark.skipif(WALK is None, reason="the real walk log (../shared/data) is not on this machine")
GEOID_M = -21.387                     # the .pos heights are above the geoid


def _vs_rtk(spp, pos_file, quality=1):
    """SPP − RTK (NED at the first fix) at the RTK epochs of ``quality``, and the RTK ECEF positions/velocities."""
    fx = read_rtklib_pos(pos_file, geoid_separation_m=GEOID_M)
    j = np.clip(np.searchsorted(fx.t_s, spp.t_s), 1, len(fx.t_s) - 1)
    j = np.where(np.abs(fx.t_s[j - 1] - spp.t_s) < np.abs(fx.t_s[j] - spp.t_s), j - 1, j)
    near = np.abs(fx.t_s[j] - spp.t_s) < 0.01           # RTKLIB stamps GPST, the receiver its own clock (1.5 ms)
    rtk = np.column_stack(pymap3d.geodetic2ecef(fx.lat_deg[j], fx.lon_deg[j], fx.height_m[j]))
    R = R_en(np.radians(fx.lat_deg[0]), np.radians(fx.lon_deg[0]))
    d_ned = (spp.pos_ecef_m - rtk) @ R
    sel = near & (fx.quality[j] == quality) & spp.ok
    vel = fx.vel_n[j] @ R.T
    return d_ned, sel, rtk, vel, R


# -- RINEX (CI) -----------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def rinex():
    return load_rinex(OBS, [NAV])


def test_rinex_excerpt_decodes(rinex):
    obs, rep = rinex.observations, rinex.report
    assert obs.n_epochs == 19 and rep.epochs == 19
    assert obs.satellites_per_epoch().tolist() == [16] * 19
    assert obs.signal_counts() == {"G": {"1C": 76, "2X": 76, "5X": 76}, "E": {"1X": 106, "5X": 114},
                                   "C": {"5X": 114}}
    assert rinex.constellation.ephemeris_count() == {"C": 7, "E": 7, "G": 4}
    assert rep.sats_without_ephemeris == ("C36", "C45", "E19", "G08", "G18", "G24")
    assert rep.dropped["rows without an ephemeris"] == 202
    assert rep.dropped["rows of unhealthy or expired ephemerides"] == 35          # E14: F/NAV E5a unhealthy
    assert rep.decoded_sats_per_epoch == (22, 22.0, 23)
    assert np.isnan(obs.lock_s).all()                                               # RINEX has no lock time
    assert np.isfinite(obs.range_rate_mps).all() and 0.9 < np.isfinite(obs.carrier_m).mean() < 1.0
    # carrier in metres = λ · cycles, range rate = −λ · Doppler: the carrier's change follows the range rate
    g10 = (obs.sat == "G10") & (obs.signal == "1C")
    dcar = np.diff(obs.carrier_m[g10]) / np.diff(obs.t_s[g10])
    mid = 0.5 * (obs.range_rate_mps[g10][1:] + obs.range_rate_mps[g10][:-1])
    np.testing.assert_allclose(dcar, mid, atol=0.5)                 # a hand-held antenna: 0.4 m/s of jitter
    assert abs(np.mean(dcar - mid)) < 0.1 and abs(np.mean(mid)) > 100
    np.testing.assert_allclose(obs.wavelength_m[g10], S.C_MPS / 1575.42e6)
    # RINEX 3 from RTKLIB carries no GPS (and no BeiDou) Klobuchar coefficients: RTKLIB's defaults stand in
    assert rinex.constellation.ion_params == {}
    assert rinex.constellation.ion_source["C"] == "as GPS (no BeiDou coefficients)"


def test_rinex_single_point_solution_against_the_rtk_excerpt(rinex):
    spp = rinex.spp
    assert spp.ok.all() and (spp.n_sats == 16).all() and spp.systems == ("G", "E", "C")
    d_ned, sel, rtk, vel, R = _vs_rtk(spp, TEST_DATA / "walk_gnss_excerpt.pos")
    assert sel.sum() >= 15
    off = d_ned[sel].mean(axis=0)
    # the RTK base's coordinates were approximate: a constant offset of ~(N 6, E 6, D −2.5) m
    assert np.hypot(off[0], off[1]) == pytest.approx(8.5, abs=1.5)
    scatter = np.hypot(*(d_ned[sel, :2] - off[:2]).T)
    assert np.sqrt(np.mean(scatter ** 2)) < 1.5
    pr, rr, used = S.residuals_at(rinex.observations, np.where(sel[:, None], rtk + R @ off, np.nan),
                                  np.where(sel[:, None], vel, np.nan))
    assert np.sqrt(np.nanmean(pr ** 2)) < 3.0
    assert np.sqrt(np.nanmean(rr ** 2)) < 0.5


def test_rinex_bad_inputs(tmp_path):
    with pytest.raises(InputFileError, match="missing.obs: file not found"):
        load_rinex(tmp_path / "missing.obs", [NAV])
    with pytest.raises(InputFileError, match="missing.nav: file not found"):
        load_rinex(OBS, [tmp_path / "missing.nav"])
    with pytest.raises(ConfigError, match="needs the navigation file"):
        load_rinex(OBS, [])
    with pytest.raises(InputFileError, match="walk_raw_excerpt.nav, line 1: a RINEX navigation file where an "
                                             "observation file was expected"):
        load_rinex(NAV, [NAV])
    with pytest.raises(InputFileError, match="walk_raw_excerpt.obs, line 1: a RINEX observation file where a "
                                             "navigation file was expected"):
        load_rinex(OBS, [OBS])
    junk = tmp_path / "junk.obs"
    junk.write_text("this is not RINEX\n")
    with pytest.raises(InputFileError, match="junk.obs, line 1: not a RINEX file"):
        load_rinex(junk, [NAV])
    empty = tmp_path / "empty.nav"
    empty.write_text("")
    with pytest.raises(InputFileError, match="empty.nav: file is empty"):
        load_rinex(OBS, [empty])
    header_only = tmp_path / "header_only.nav"
    lines = NAV.read_text().splitlines(keepends=True)
    header_only.write_text("".join(lines[: next(i for i, ln in enumerate(lines) if "END OF HEADER" in ln) + 1]))
    with pytest.raises(InputFileError, match="header_only.nav: no GPS/Galileo/BeiDou/QZSS ephemeris"):
        load_rinex(OBS, [header_only])
    # a navigation file with BeiDou only, for GPS observations: nothing to place the satellites with
    body = lines[: next(i for i, ln in enumerate(lines) if "END OF HEADER" in ln) + 1]
    start = next(i for i, ln in enumerate(lines) if ln.startswith("C21"))
    bds = tmp_path / "bds_only.nav"
    bds.write_text("".join(body + lines[start:start + 8]))
    with pytest.raises(InputFileError, match="walk_raw_excerpt.obs: no broadcast ephemeris for any observed "
                                             "satellite"):
        load_rinex(OBS, [bds], RawGnssOptions(systems=("G",)))


def test_a_navigation_file_alone_gives_a_constellation():
    con = load_constellation(NAV)
    assert con.ephemeris_count() == {"C": 7, "E": 7, "G": 4} and con.source == str(NAV)
    st, tau = con.at_reception(np.full(2, 1756402250.0), ["G10", "E07"], [-1276963.4, -4717218.6, 4087225.9])
    assert st.ok.all() and np.all((tau > 0.06) & (tau < 0.1))
    with pytest.raises(InputFileError, match="walk_raw_excerpt.obs, line 1: a RINEX observation file where a "
                                             "navigation file was expected"):
        load_constellation([OBS])


@pytest.mark.parametrize("opts,key,match", [
    (dict(systems=("R",)), "systems", "GLONASS is not supported yet"),
    (dict(systems=("G", "X")), "systems", "unknown or unsupported system 'X'"),
    (dict(signals={"G": ["L1"]}), "signals.G", "'L1' is not a signal code of system G"),
    (dict(signals={"E": ["1C"]}, systems=("G",)), "signals.E", "system 'E' is not among systems"),
    (dict(spp_systems=("C",), systems=("G", "E")), "spp_systems", "'C' is not among systems"),
])
def test_bad_options_name_the_key(opts, key, match):
    with pytest.raises(ConfigError, match=match) as err:
        load_rinex(OBS, [NAV], RawGnssOptions(**opts))
    assert err.value.key_path == f"inputs.gnss.options.{key}"


def test_signal_and_system_selection(tmp_path):
    obs, con = read_rinex(OBS, [NAV], RawGnssOptions(systems=("G", "E"), signals={"G": ["1C"], "E": ["5"]}))
    assert obs.signal_counts() == {"G": {"1C": 76}, "E": {"5X": 114}}
    assert set(con.sats) >= {"G10", "E07"}
    hard = load_rinex(OBS, [NAV], RawGnssOptions(elevation_floor_deg=30.0, min_cn0_dbhz=40.0))
    assert hard.observations.elevation_rad.min() >= np.radians(30.0)
    assert hard.observations.cn0_dbhz.min() >= 40.0
    assert sum(hard.report.dropped.values()) > sum(load_rinex(OBS, [NAV]).report.dropped.values())


# -- u-blox (CI excerpt) --------------------------------------------------------------------------------------
def test_ubx_excerpt_decodes_and_keeps_its_nav_pvt():
    r = load_ubx_raw(UBX)
    assert r.observations.n_epochs == 8
    assert r.constellation.ephemeris_count() == {"C": 7, "E": 7, "G": 2}
    assert r.report.messages["observation epochs"] == 8
    assert r.spp.ok.all()
    assert np.all(r.observations.lock_s <= 64.5)        # u-blox lock time, saturating at 64.5 s
    fixes = read_ubx(UBX)                               # the receiver's own solution, from the same file
    assert len(fixes.t_s) == 8
    np.testing.assert_allclose(fixes.t_s, r.observations.epochs()[0], atol=0.01)
    llh = np.column_stack(pymap3d.ecef2geodetic(*r.spp.pos_ecef_m.T))
    pvt = np.column_stack([fixes.lat_deg, fixes.lon_deg, fixes.height_m])
    d_ned = (np.column_stack(pymap3d.geodetic2ecef(*llh.T)) - np.column_stack(pymap3d.geodetic2ecef(*pvt.T))) @ \
        R_en(np.radians(pvt[0, 0]), np.radians(pvt[0, 1]))
    # NAV-PVT is the receiver's RTK against the same approximate base as the .pos: the same ~8.5 m offset
    off = d_ned[:, :2].mean(axis=0)
    assert np.hypot(*off) == pytest.approx(8.5, abs=1.5)
    assert np.max(np.hypot(*(d_ned[:, :2] - off).T)) < 1.5


def test_ubx_bad_inputs(tmp_path):
    with pytest.raises(InputFileError, match="nowhere.ubx: file not found"):
        load_ubx_raw(tmp_path / "nowhere.ubx")
    with pytest.raises(InputFileError, match="walk_gnss_excerpt.ubx: no UBX RXM-RAWX observation in the log"):
        load_ubx_raw(TEST_DATA / "walk_gnss_excerpt.ubx")
    # RAWX without any SFRBX: no ephemeris
    no_sfrbx = tmp_path / "no_sfrbx.ubx"
    with open(UBX, "rb") as fh:
        no_sfrbx.write_bytes(b"".join(raw for raw, msg in UBXReader(fh, protfilter=UBX_PROTOCOL)
                                      if msg is not None and msg.identity != "RXM-SFRBX"))
    with pytest.raises(InputFileError, match="no_sfrbx.ubx: no broadcast ephemeris in the log"):
        load_ubx_raw(no_sfrbx)
    # ... unless a RINEX navigation file gives them
    r = load_ubx_raw(no_sfrbx, nav_files=[NAV])
    assert r.observations.n_epochs == 8 and r.constellation.ephemeris_count() == {"C": 7, "E": 7, "G": 4}
    with pytest.raises(InputFileError, match="is a directory"):
        load_ubx_raw(tmp_path)


# -- the whole walk log (where present) -----------------------------------------------------------------------
@pytest.fixture(scope="module")
def walk():
    return load_ubx_raw(WALK / "gnss_1730.ubx")


@needs_walk
def test_walk_log_decodes(walk):
    obs, rep, con = walk.observations, walk.report, walk.constellation
    assert rep.messages["observation epochs"] == 536 and obs.n_epochs == 536
    assert con.ephemeris_count() == {"G": 4, "E": 7, "C": 7}
    lo, med, hi = rep.decoded_sats_per_epoch
    assert 21 <= lo <= med <= hi <= 26         # G+E+C RTKLIB keeps (27-31 logged: + 3 SBAS, B3I/B1C-only ones)
    assert obs.satellites_per_epoch().min() >= 14
    assert np.isfinite(obs.range_rate_mps).all()
    assert 0.9 < np.isfinite(obs.carrier_m).mean() < 1.0
    assert 100 < obs.slip.sum() < 2000
    assert set(rep.sats_without_ephemeris) == {"C36", "C45", "E19", "G02", "G08", "G15", "G18", "G24"}
    # the ubx excerpt is a part of it: the same rows, the same numbers
    part = load_ubx_raw(UBX).observations
    whole = obs.between(part.t_s[0], part.t_s[-1])
    assert whole.signal_counts().keys() >= part.signal_counts().keys()
    key = {k: i for i, k in enumerate(zip(whole.t_s, whole.sat, whole.signal))}
    j = np.array([key[k] for k in zip(part.t_s, part.sat, part.signal)])
    np.testing.assert_array_equal(part.pseudorange_m, whole.pseudorange_m[j])
    np.testing.assert_allclose(part.sat_pos_ecef_m, whole.sat_pos_ecef_m[j], atol=1e-3)


@needs_walk
def test_walk_single_point_solution_against_rtk(walk):
    """The issue's facts: SPP 8.6 m horizontal RMS from the RTK fixes, almost all a constant offset (the RTK
    base's coordinates were approximate), ~1.5 m scatter; raw residuals at the RTK track after that offset:
    pseudorange ~2 m RMS, Doppler ~0.2 m/s."""
    spp = walk.spp
    assert spp.ok.all() and spp.n_sats.min() >= 14
    d_ned, sel, rtk, vel, R = _vs_rtk(spp, WALK / "gnss_1730_sf.pos")
    assert sel.sum() == 349
    h = np.hypot(d_ned[sel, 0], d_ned[sel, 1])
    assert np.sqrt(np.mean(h ** 2)) == pytest.approx(8.6, abs=1.0)
    off = d_ned[sel].mean(axis=0)
    # E, N: RTKLIB's pntpos (G+E) +6.35, +5.67 m; ours +6.0, +6.0 with G+E, +6.0, +6.6 with G+E+C (BeiDou B2a
    # carries a group delay D1 does not broadcast)
    assert off[1] == pytest.approx(6.35, abs=1.0) and off[0] == pytest.approx(5.67, abs=1.5)
    scatter = np.hypot(*(d_ned[sel, :2] - off[:2]).T)
    assert np.sqrt(np.mean(scatter ** 2)) < 3.0
    pr, rr, used = S.residuals_at(walk.observations, np.where(sel[:, None], rtk + R @ off, np.nan),
                                  np.where(sel[:, None], vel, np.nan))
    assert np.sqrt(np.nanmean(pr ** 2)) < 3.0
    assert np.sqrt(np.nanmean(pr[walk.observations.system == "G"] ** 2)) < 1.0
    assert np.sqrt(np.nanmean(rr ** 2)) < 0.5


@needs_walk
def test_rinex_written_from_the_log_reads_back_as_the_log(walk, tmp_path):
    t0, t1 = walk.observations.t_s[0] + 20.0, walk.observations.t_s[0] + 25.0
    o, n = write_rinex_from_ubx(WALK / "gnss_1730.ubx", tmp_path / "w.obs", tmp_path / "w.nav",
                                start_gpst_unix_s=t0, end_gpst_unix_s=t1)
    back = load_rinex(o, [n]).observations
    ref = walk.observations.between(back.t_s[0], back.t_s[-1])
    assert len(back) == len(ref) and back.n_epochs == 20
    key = {k: i for i, k in enumerate(zip(np.round(ref.t_s, 4), ref.sat, ref.signal))}
    j = np.array([key[k] for k in zip(np.round(back.t_s, 4), back.sat, back.signal)])
    np.testing.assert_allclose(back.pseudorange_m, ref.pseudorange_m[j], atol=1e-3)   # RINEX: 1 mm
    np.testing.assert_allclose(back.carrier_m, ref.carrier_m[j], atol=1e-3)
    np.testing.assert_allclose(back.sat_pos_ecef_m, ref.sat_pos_ecef_m[j], atol=2e-3)


# -- run.yaml and info ----------------------------------------------------------------------------------------
def _run_folder(tmp_path, gnss: dict, shift_imu_s: float = 10.0) -> Path:
    """A run.yaml naming the RINEX excerpt (or ``gnss``) and the IMU excerpt moved onto its time span."""
    import shutil

    import yaml
    lines = (TEST_DATA / "walk_imu_excerpt.csv").read_text().splitlines()
    rows = [lines[0]] + [",".join([f"{float(r.split(',')[0]) + shift_imu_s:.6f}"] + r.split(",")[1:])
                         for r in lines[1:]]
    (tmp_path / "imu.csv").write_text("\n".join(rows) + "\n")
    for f in (OBS, NAV, UBX):
        shutil.copy(f, tmp_path / f.name)
    # one receiver-logger pair on GPS time: no coarse clock search, the fixes cut to the 2 s of IMU at load
    cfg = {"name": "raw", "inputs": {"gnss": gnss, "imu": {"file": "imu.csv", "format": "csv",
                                                           "mapping": {"preset": "gpst_unix_g_dps"}}},
           "model": {"time_offset": {"coarse": {"search": False}}}}
    (tmp_path / "run.yaml").write_text(yaml.safe_dump(cfg))
    return tmp_path / "run.yaml"


def test_run_yaml_takes_the_raw_formats(tmp_path):
    from skinav_graph.app.config import load_config
    from skinav_graph.app.loader import load_raw_gnss, load_run
    from skinav_graph.io.raw_gnss_options import SYSTEMS
    assert SYSTEMS == S.SUPPORTED_SYSTEMS
    path = _run_folder(tmp_path, {"file": OBS.name, "format": "rinex", "nav": [NAV.name],
                                  "options": {"systems": ["G", "E"], "signals": {"G": ["1C"]},
                                              "elevation_mask_deg": 15}})
    cfg = load_config(path)
    assert cfg.inputs.gnss.nav_files == (NAV.name,)
    raw = load_raw_gnss(cfg, path)
    assert raw.observations.systems == ("G", "E") and raw.options.elevation_mask_deg == 15.0
    assert raw.observations.signal_counts()["G"] == {"1C": 76}
    run = load_run(cfg, path)                      # the loose pipeline gets the single-point fixes
    assert len(run.gnss) == 8 and (run.gnss.quality == 5).all()     # within the 2 s of IMU
    assert np.all(run.gnss.sigma_pos_n > 0.3) and np.all(run.gnss.sigma_pos_n < 10)
    assert load_raw_gnss(cfg, path) is raw         # decoded once


@pytest.mark.parametrize("gnss,key,match", [
    ({"file": "walk_raw_excerpt.obs", "format": "rinex"}, "inputs.gnss.nav", "needs the RINEX navigation file"),
    ({"file": "walk_raw_excerpt.ubx", "format": "ubx", "nav": "walk_raw_excerpt.nav"}, "inputs.gnss.nav",
     "navigation files are read by the raw formats"),
    ({"file": "walk_raw_excerpt.ubx", "format": "ubx_raw", "options": {"systems": ["R"]}},
     "inputs.gnss.options.systems", "GLONASS is not supported yet"),
    ({"file": "walk_raw_excerpt.ubx", "format": "ubx_raw", "options": {"signals": {"G": ["L1C"]}}},
     "inputs.gnss.options.signals.G", "'L1C' is not a signal code"),
    ({"file": "walk_raw_excerpt.ubx", "format": "ubx_raw", "options": {"elevation_mask": 10}},
     "inputs.gnss.options.elevation_mask", "did you mean 'elevation_mask_deg'"),
])
def test_run_yaml_raw_mistakes_name_the_key(tmp_path, gnss, key, match):
    from skinav_graph.app.config import load_config
    with pytest.raises(ConfigError, match=match) as err:
        load_config(_run_folder(tmp_path, gnss))
    assert err.value.key_path == key and err.value.file.endswith("run.yaml")


def test_raw_time_system_is_refused_when_read(tmp_path):
    from skinav_graph.app.config import load_config
    from skinav_graph.app.loader import load_run
    path = _run_folder(tmp_path, {"file": UBX.name, "format": "ubx_raw", "time_system": "utc"})
    with pytest.raises(ConfigError, match="carries GPS time in its measurements: time_system does not apply"):
        load_run(load_config(path), path)


def test_info_reports_the_raw_measurements(tmp_path, capsys):
    from skinav_graph.cli import main
    path = _run_folder(tmp_path, {"file": OBS.name, "format": "rinex", "nav": NAV.name})
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "GNSS 8 fixes" in out and "single-point solution of the raw measurements (format rinex)" in out
    assert "raw GNSS" in out and "19 epochs over 4.5 s, 4.0 Hz" in out
    assert "satellites per epoch: min 16, median 16, max 16 with a usable ephemeris (decoded 22/22/23)" in out
    assert "signals (rows): G 1C 76, 2X 76, 5X 76; E 1X 106, 5X 114; C 5X 114" in out
    assert "carrier 9" in out and "Doppler 100.0 %" in out and "slips (loss of lock or half-cycle) 13" in out
    assert "ephemerides: 18 satellites (C 7, E 7, G 4); observed without one: C36, C45, E19, G08, G18, G24; " \
           "unhealthy or expired: E14" in out
    assert "single-point solution (G+E+C, mask 10°): 19 of 19 epochs, 16-16 satellites" in out


@needs_walk
def test_info_on_the_walk_log(tmp_path, capsys):
    import yaml

    from skinav_graph.cli import main
    cfg = {"name": "walk_raw", "inputs": {
        "gnss": {"file": str(WALK / "gnss_1730.ubx"), "format": "ubx_raw"},
        "imu": {"file": str(WALK / "imu_1730_gpst_raw.csv"), "format": "csv", "mapping": {"preset": "gpst_unix_g_dps"}}}}
    (tmp_path / "run.yaml").write_text(yaml.safe_dump(cfg))
    assert main(["info", str(tmp_path / "run.yaml")]) == 0
    out = capsys.readouterr().out
    assert "536 epochs over 133.8 s, 4.0 Hz" in out and "ephemerides: 18 satellites (C 7, E 7, G 4)" in out
    assert "536 of 536 epochs" in out


def test_inputs_gnss_raw_beside_fixes(tmp_path):
    """Fixes from one source (inputs.gnss, here the RINEX file's own single-point fixes stand in for any) and raw
    measurements from another file (inputs.gnss_raw: the u-blox excerpt)."""
    from skinav_graph.app.config import load_config
    from skinav_graph.app.loader import input_paths, load_raw_gnss
    import yaml
    path = _run_folder(tmp_path, {"file": OBS.name, "format": "rinex", "nav": NAV.name})
    cfg_map = yaml.safe_load(path.read_text())
    cfg_map["inputs"]["gnss_raw"] = {"file": UBX.name, "format": "ubx_raw", "nav": [NAV.name],
                                     "options": {"systems": ["G", "E"]}}
    path.write_text(yaml.safe_dump(cfg_map))
    cfg = load_config(path)
    raw = load_raw_gnss(cfg, path)
    assert raw.report.file.endswith("walk_raw_excerpt.ubx") and raw.observations.systems == ("G", "E")
    assert raw.constellation.ephemeris_count() == {"C": 7, "E": 7, "G": 4}      # log's + the navigation file's
    assert {p.name for p in input_paths(cfg, path)} >= {OBS.name, NAV.name, UBX.name}
    cfg_map["inputs"]["gnss_raw"] = {"file": OBS.name, "format": "rinex"}
    path.write_text(yaml.safe_dump(cfg_map))
    with pytest.raises(ConfigError, match="needs the RINEX navigation file") as err:
        load_config(path)
    assert err.value.key_path == "inputs.gnss_raw.nav"
    cfg_map["inputs"]["gnss_raw"] = {"file": UBX.name, "format": "ubx", "nav": NAV.name}
    path.write_text(yaml.safe_dump(cfg_map))
    with pytest.raises(ConfigError, match="expected one of ubx_raw, rinex") as err:
        load_config(path)
    assert err.value.key_path == "inputs.gnss_raw.format"
    cfg_map["inputs"]["gnss_raw"] = {"file": UBX.name, "options": {"min_cn0": 30}}
    path.write_text(yaml.safe_dump(cfg_map))
    with pytest.raises(ConfigError, match="did you mean 'min_cn0_dbhz'") as err:
        load_config(path)
    assert err.value.key_path == "inputs.gnss_raw.options.min_cn0"
