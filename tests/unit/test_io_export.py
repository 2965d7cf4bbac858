"""Trajectory exports: CSV round trip, GPX/KML parsed back with ElementTree (heights above the EGM2008 geoid,
labelled), subtitle tracks parsed back, Euler sigmas against numerical Jacobians."""
from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from skinav_graph.data.samples import Gates, Trajectory, euler_deg
from skinav_graph.nav.earth import LocalFrame
from skinav_graph.core.errors import DataError
from skinav_graph.io import timesys
from skinav_graph.io import geoid
from skinav_graph.io.export import (ExportSettings, decimate_indices, euler_sigma_rad, read_trajectory_csv,
                                    subtitle_cues, write_export, write_exports, write_gpx, write_kml,
                                    write_trajectory_csv)
from skinav_graph.nav.rotations import R_from_euler, euler_from_R, exp_so3, quat_wxyz_from_R

FRAME = LocalFrame(46.3, 7.48, 2200.0)
EPOCH = timesys.gpst_unix_from_utc_calendar(2026, 2, 15, 10, 0, 0.0)
NS = {"gpx": "http://www.topografix.com/GPX/1/1", "tpx": "http://www.garmin.com/xmlschemas/TrackPointExtension/v2",
      "kml": "http://www.opengis.net/kml/2.2", "gx": "http://www.google.com/kml/ext/2.2"}


def ski_turns(n=2000, rate=100.0, with_cov=True) -> Trajectory:
    """20 s on a 30-m circle at 8 m/s going down 0.3 m/s, leaning into the turn."""
    t = np.arange(1, n + 1) / rate
    w = 8.0 / 30.0
    pos = np.column_stack([30 * np.sin(w * t), 30 * (1 - np.cos(w * t)), 0.3 * t])
    vel = np.column_stack([8 * np.cos(w * t), 8 * np.sin(w * t), np.full(n, 0.3)])
    rph = np.column_stack([np.full(n, np.radians(-25.0)), np.radians(5.0) * np.sin(t), w * t])
    q = quat_wxyz_from_R(R_from_euler(rph))
    cov = None
    if with_cov:
        s = np.column_stack([0.1 + 0.01 * t] * 3 + [np.full(n, v) for v in
                                                    (0.05, 0.05, 0.05, np.radians(0.5), np.radians(0.7), np.radians(2.0))])
        cov = np.zeros((n, 9, 9))
        cov[:, np.arange(9), np.arange(9)] = s ** 2
        cov[:, 6, 7] = cov[:, 7, 6] = 0.3 * s[:, 6] * s[:, 7]
    return Trajectory(t, pos, vel, q, cov)


def test_csv_round_trip(tmp_path):
    traj = ski_turns()
    p = write_trajectory_csv(tmp_path / "out" / "traj.csv", traj, FRAME, EPOCH)
    assert sorted(x.name for x in p.parent.iterdir()) == ["traj.csv"]      # written atomically, no leftovers
    c = read_trajectory_csv(p)
    assert len(c["t_run_s"]) == len(traj)
    np.testing.assert_allclose(c["t_run_s"], traj.t_s, atol=1e-6)
    np.testing.assert_allclose(c["gpst_unix_s"], traj.t_s + EPOCH, atol=1e-6)
    assert c["utc_iso"][0] == "2026-02-15T10:00:00.010Z"
    lat, lon, h = FRAME.to_geodetic(traj.pos_n)
    np.testing.assert_allclose(c["lat_deg"], lat, atol=1e-9)
    np.testing.assert_allclose(c["lon_deg"], lon, atol=1e-9)
    np.testing.assert_allclose(c["h_m"], h, atol=1e-4)
    np.testing.assert_allclose(np.column_stack([c["n_m"], c["e_m"], -c["u_m"]]), traj.pos_n, atol=1e-4)
    np.testing.assert_allclose(np.column_stack([c["vn_mps"], c["ve_mps"], c["vd_mps"]]), traj.vel_n, atol=1e-4)
    np.testing.assert_allclose(c["speed_3d_mps"], np.hypot(8.0, 0.3), atol=1e-4)
    np.testing.assert_allclose(c["h_geoid_m"], h - geoid.undulation_m(lat, lon), atol=1e-4)
    np.testing.assert_allclose(c["ground_speed_mps"], 8.0, atol=1e-4)
    e = euler_deg(traj)
    np.testing.assert_allclose(c["roll_deg"], e[:, 0], atol=1e-4)
    np.testing.assert_allclose(c["pitch_deg"], e[:, 1], atol=1e-4)
    np.testing.assert_allclose(c["heading_deg"], e[:, 2] % 360.0, atol=1e-4)
    assert (c["heading_deg"] >= 0).all() and (c["heading_deg"] < 360).all()
    np.testing.assert_allclose(c["sigma_n_m"], traj.sigma_nav[:, 0], atol=1e-5)
    np.testing.assert_allclose(c["sigma_vd_mps"], traj.sigma_nav[:, 5], atol=1e-5)
    np.testing.assert_allclose(c["sigma_heading_deg"], np.degrees(euler_sigma_rad(traj)[:, 2]), atol=1e-5)
    # Rebuilt from the file, the trajectory equals the original to the printed precision.
    back = Trajectory(c["t_run_s"], np.column_stack([c["n_m"], c["e_m"], -c["u_m"]]),
                      np.column_stack([c["vn_mps"], c["ve_mps"], c["vd_mps"]]),
                      quat_wxyz_from_R(R_from_euler(np.radians(np.column_stack(
                          [c["roll_deg"], c["pitch_deg"], c["heading_deg"]])))))
    assert back.equals(Trajectory(traj.t_s, traj.pos_n, traj.vel_n, traj.quat_nb_wxyz), atol=1e-4)
    # Without covariance there are no sigma columns.
    c2 = read_trajectory_csv(write_trajectory_csv(tmp_path / "b.csv", ski_turns(50, with_cov=False), FRAME, EPOCH))
    assert not any(k.startswith("sigma") for k in c2)


def test_euler_sigmas_match_a_numerical_jacobian():
    rng = np.random.default_rng(1)
    for rph_deg in ([-25.0, 5.0, 30.0], [60.0, -70.0, 200.0], [10.0, 85.0, -100.0]):
        R = R_from_euler(np.radians(rph_deg))
        J = np.zeros((3, 3))
        h = 1e-7
        for k in range(3):
            d = np.zeros(3)
            d[k] = h
            diff = euler_from_R(exp_so3(d) @ R) - euler_from_R(exp_so3(-d) @ R)
            J[:, k] = (diff + np.pi) % (2 * np.pi) - np.pi
        J /= 2 * h
        A = rng.normal(size=(3, 3)) * 0.01
        S = A @ A.T
        cov = np.zeros((1, 9, 9))
        cov[0, :6, :6] = np.eye(6)
        cov[0, 6:, 6:] = S
        one = Trajectory([0.0], np.zeros((1, 3)), np.zeros((1, 3)), quat_wxyz_from_R(R)[None], cov)
        np.testing.assert_allclose(euler_sigma_rad(one)[0], np.sqrt(np.diag(J @ S @ J.T)), rtol=1e-5)
    assert euler_sigma_rad(ski_turns(5, with_cov=False)) is None
    # At ±90° pitch roll and heading are not separable: NaN, not a huge number.
    cov = np.tile(np.eye(9) * 1e-4, (1, 1, 1))
    up = Trajectory([0.0], np.zeros((1, 3)), np.zeros((1, 3)),
                    quat_wxyz_from_R(R_from_euler(np.radians([0.0, 90.0, 0.0])))[None], cov)
    assert np.isnan(euler_sigma_rad(up)[0, [0, 2]]).all()


def test_decimation():
    t = np.arange(1, 2001) / 100.0
    idx = decimate_indices(t, 10.0)
    assert len(idx) == 200 and idx[0] == 0
    np.testing.assert_allclose(np.diff(t[idx]), 0.1, atol=1e-9)
    assert len(decimate_indices(t, 0.0)) == 2000
    assert len(decimate_indices(t, 1000.0)) == 2000


def test_gpx_parses_back(tmp_path):
    traj = ski_turns()
    p = write_gpx(tmp_path / "t.gpx", traj, FRAME, EPOCH, name="run <1>",
                  settings=ExportSettings(geoid_separation_m=48.0))
    root = ET.parse(p).getroot()
    assert root.tag == f"{{{NS['gpx']}}}gpx" and root.get("version") == "1.1"
    assert root.find("gpx:trk/gpx:name", NS).text == "run <1>"
    desc = root.find("gpx:metadata/gpx:desc", NS).text
    assert "above the geoid with the given undulation N = 48 m" in desc and "ground speed" in desc
    pts = root.findall("gpx:trk/gpx:trkseg/gpx:trkpt", NS)
    assert len(pts) == 200
    idx = decimate_indices(traj.t_s, 10.0)
    lat, lon, h = FRAME.to_geodetic(traj.pos_n[idx])
    np.testing.assert_allclose([float(x.get("lat")) for x in pts], lat, atol=1e-9)
    np.testing.assert_allclose([float(x.get("lon")) for x in pts], lon, atol=1e-9)
    np.testing.assert_allclose([float(x.find("gpx:ele", NS).text) for x in pts], h - 48.0, atol=1e-3)
    times = [x.find("gpx:time", NS).text for x in pts]
    assert times == timesys.iso_utc_from_gpst_unix(traj.t_s[idx] + EPOCH)
    assert all(s.endswith("Z") for s in times)
    speed = [float(x.find("gpx:extensions/tpx:TrackPointExtension/tpx:speed", NS).text) for x in pts]
    course = [float(x.find("gpx:extensions/tpx:TrackPointExtension/tpx:course", NS).text) for x in pts]
    np.testing.assert_allclose(speed, 8.0, atol=1e-3)
    v = traj.vel_n[idx]
    np.testing.assert_allclose(course, np.degrees(np.arctan2(v[:, 1], v[:, 0])) % 360, atol=0.01)


def test_kml_parses_back(tmp_path):
    traj = ski_turns()
    gates = Gates(("G1", "G2"), np.array([[10.0, 2.0, -3.0], [25.0, 10.0, -5.0]]))
    p = write_kml(tmp_path / "t.kml", traj, FRAME, EPOCH, gates=gates,
                  settings=ExportSettings(kml_linestring=True, rate_hz=5.0, height="ellipsoidal"))
    root = ET.parse(p).getroot()
    assert "WGS-84 ellipsoidal" in root.find("kml:Document/kml:description", NS).text
    track = root.find("kml:Document/kml:Placemark/gx:Track", NS)
    assert track.find("kml:altitudeMode", NS).text == "absolute"
    when = [w.text for w in track.findall("kml:when", NS)]
    coords = [c.text.split() for c in track.findall("gx:coord", NS)]
    assert len(when) == len(coords) == 100
    idx = decimate_indices(traj.t_s, 5.0)
    lat, lon, h = FRAME.to_geodetic(traj.pos_n[idx])
    np.testing.assert_allclose([float(c[0]) for c in coords], lon, atol=1e-9)
    np.testing.assert_allclose([float(c[1]) for c in coords], lat, atol=1e-9)
    np.testing.assert_allclose([float(c[2]) for c in coords], h, atol=1e-3)
    assert when[0] == "2026-02-15T10:00:00.010Z"
    line = root.find("kml:Document/kml:Placemark/kml:LineString", NS)
    assert line.find("kml:altitudeMode", NS).text == "absolute"
    assert len(line.find("kml:coordinates", NS).text.split()) == 100
    marks = root.findall("kml:Document/kml:Folder/kml:Placemark", NS)
    assert [m.find("kml:name", NS).text for m in marks] == ["G1", "G2"]
    glat, glon, gh = FRAME.to_geodetic(gates.pos_n[1])
    lon2, lat2, h2 = (float(x) for x in marks[1].find("kml:Point/kml:coordinates", NS).text.split(","))
    assert (lon2, lat2, h2) == pytest.approx((glon, glat, gh), abs=1e-3)   # 9 decimals, mm heights


def test_pipeline_entry_points(tmp_path, small_run):
    run = small_run
    traj = run.reference
    for kind in ("csv", "gpx", "kml"):
        p = write_export(kind, tmp_path / f"final.{kind}", traj, run)
        assert p.stat().st_size > 0
    ET.parse(tmp_path / "final.kml")
    files = write_exports(tmp_path / "exp", "final", traj, run.frame, run.epoch_gpst_unix_s,
                          ExportSettings(kml=False, rate_hz=0.0, subtitles=False))
    assert [f.name for f in files] == ["final.csv", "final.gpx"]
    assert len(ET.parse(files[1]).getroot().findall("gpx:trk/gpx:trkseg/gpx:trkpt", NS)) == len(traj)
    with pytest.raises(DataError, match="unknown export kind"):
        write_export("shp", tmp_path / "x", traj, run)
    with pytest.raises(DataError, match="no absolute epoch"):
        write_export("gpx", tmp_path / "x.gpx", traj, run.replace(epoch_gpst_unix_s=None))


def test_gpx_heights_above_the_egm2008_geoid_by_default(tmp_path):
    traj = ski_turns(300)
    root = ET.parse(write_gpx(tmp_path / "g.gpx", traj, FRAME, EPOCH)).getroot()
    pts = root.findall("gpx:trk/gpx:trkseg/gpx:trkpt", NS)
    idx = decimate_indices(traj.t_s, 10.0)
    lat, lon, h = FRAME.to_geodetic(traj.pos_n[idx])
    n = geoid.undulation_m(lat, lon)
    # Crans-Montana: EGM2008 puts the geoid ~52 m above the ellipsoid
    assert 50.0 < float(n.mean()) < 55.0
    np.testing.assert_allclose([float(x.find("gpx:ele", NS).text) for x in pts], h - n, atol=1e-3)
    assert "EGM2008" in root.find("gpx:metadata/gpx:desc", NS).text


def test_geoid_grid_nodes_bilinear_and_the_seam():
    import netCDF4
    with netCDF4.Dataset(geoid.grid_path()) as ds:
        v = ds.variables["geoid_h"]
        node = float(v[1050, 180])                    # lat 90 − 1050·2.5′ = 46.25°, lon 180·2.5′ = 7.5°
        corner = np.array(v[1050:1052, 180:182], float)
        seam = float(v[2160, 0])                      # equator, lon 0 = 360
    assert float(geoid.undulation_m(46.25, 7.5)) == pytest.approx(node, abs=1e-9)
    mid = float(geoid.undulation_m(46.25 - 1.25 / 60, 7.5 + 1.25 / 60))   # the middle of a grid cell
    assert mid == pytest.approx(corner.mean(), abs=1e-6)
    assert float(geoid.undulation_m(0.0, 0.0)) == pytest.approx(seam, abs=1e-9)
    both = geoid.undulation_m([0.0, 0.0, 0.0], [-0.02, 0.0, 359.98])  # one window across the 0/360 seam
    assert both[0] == pytest.approx(both[2], abs=1e-9) and abs(both[0] - both[1]) < 0.05


def _parse_subtitles(text: str, vtt: bool) -> list[tuple[float, float, str]]:
    """(start s, end s, text) of every cue, read back independently of the writer."""
    def sec(stamp):
        h, m, rest = stamp.replace(",", ".").split(":")
        return int(h) * 3600 + int(m) * 60 + float(rest)
    blocks = [b for b in text.strip().split("\n\n") if b.strip()]
    if vtt:
        assert blocks[0] == "WEBVTT"
        blocks = [b for b in blocks[1:] if not b.startswith("NOTE")]
    out = []
    for i, b in enumerate(blocks, 1):
        lines = b.split("\n")
        if not vtt:
            assert lines[0] == str(i)
            lines = lines[1:]
        a, z = lines[0].split(" --> ")
        out.append((sec(a), sec(z), "\n".join(lines[1:])))
    return out


def test_subtitles_every_tenth_of_a_second_with_speed_split_and_video_offset(tmp_path):
    traj = ski_turns(2000)                   # 0.01–20 s at 8.0056 m/s (3-D)
    gates = Gates(("G1", "G2"), np.array([traj.pos_n[500], traj.pos_n[1500]]) + [0.0, 0.0, 0.0])
    settings = ExportSettings(csv=False, gpx=False, kml=False, video_offset_s=4.0)
    files = write_exports(tmp_path, "run", traj, FRAME, EPOCH, settings, gates, window_s=(2.0, 18.0))
    assert [f.name for f in files] == ["run.srt", "run.vtt"]
    srt = _parse_subtitles(files[0].read_text(encoding="utf-8"), vtt=False)
    vtt = _parse_subtitles(files[1].read_text(encoding="utf-8"), vtt=True)
    # 2–18 s every 0.1 s; run time 2.0–3.9 s is before the first video frame (run time 4.0 s): dropped
    assert srt == vtt and len(srt) == 140
    starts = np.array([c[0] for c in srt])
    np.testing.assert_allclose(starts, np.arange(140) * 0.1, atol=1e-3)
    t_g1, t_g2 = traj.t_s[500], traj.t_s[1500]     # G1 is the start: elapsed time counts from its crossing
    assert srt[0][2] == f"{4.0 - t_g1:+.1f} s   {np.hypot(8.0, 0.3) * 3.6:.1f} km/h (3-D)"   # no gate passed yet
    after_g1 = [c for c in srt if c[0] + 4.0 > t_g1 + 0.01][0][2].split("\n")
    assert after_g1[1] == "G1  0.00 s"
    after_g2 = [c for c in srt if c[0] + 4.0 > t_g2 + 0.01][0][2].split("\n")
    assert after_g2[1] == f"G2  {t_g2 - t_g1:.2f} s"
    # without an offset every cue of the window is kept
    assert len(subtitle_cues(traj, window_s=(2.0, 18.0))) == 160
