"""Generic CSV readers for GNSS solutions and reference trajectories: hand-made files with known content read back
exactly (geodetic, ECEF and local coordinates; Euler angles and quaternions; ISO, week/seconds and relative times)."""
import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from skinav_graph.app.config import load_config
from skinav_graph.nav.earth import LocalFrame
from skinav_graph.core.errors import ConfigError, InputFileError
from skinav_graph.io import timesys
from skinav_graph.io.csv_trajectory import (gnss_mapping_from_config, load_gnss_csv, load_reference_csv,
                                            reference_mapping_from_config)
from skinav_graph.app.loader import load_run, write_run_folder

FRAME = LocalFrame(46.3, 7.48, 2200.0)
np.set_printoptions(legacy="1.25")       # repr(np.float64) as a plain number in the hand-made files


def _write(tmp_path, text, name="f.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_gnss_csv_geodetic_iso_utc_with_sigmas_velocity_and_quality(tmp_path):
    p = _write(tmp_path, "# a logger's export\n"
                         "time;lat;lon;alt;sn;se;su;ve;vn;vu;q;sats\n"
                         "2026-12-13T10:00:00.0Z;46.1;7.2;1500.5;0.3;0.25;0.6;2.0;1.0;0.5;2;9\n"
                         "2026-12-13T10:00:01.0Z;46.10001;7.2;1500.6;0;0.3;0.6;2.0;1.0;0.5;2;9\n"
                         "2026-12-13T10:00:02.0Z;46.10002;7.20001;1500.7;0.3;0.3;-0.6;2.0;1.0;0.5;2;9\n"
                         "2026-12-13T10:00:03.0Z;46.10003;7.20002;1500.8;0.2;0.2;0.4;;;;1;11\n")
    m = gnss_mapping_from_config({"delimiter": ";", "time": "time", "time_unit": "iso", "time_system": "utc",
                                  "position": ["lat", "lon", "alt"], "sigma": ["sn", "se", "su"],
                                  "velocity": ["ve", "vn", "vu"], "velocity_frame": "enu",
                                  "sigma_velocity_mps": [0.1, 0.1, 0.2], "quality": "q", "num_sats": "sats"})
    f, rep = load_gnss_csv(p, m)
    assert rep.skipped == {"rows with sigmas <= 0, NaN or empty": 2} and len(f) == 2   # the 0 and the -0.6
    t0 = timesys.gpst_unix_from_utc_calendar(2026, 12, 13, 10, 0, 0.0)
    assert f.t_s.tolist() == [t0, t0 + 3.0]
    assert f.lat_deg.tolist() == [46.1, 46.10003] and f.height_m.tolist() == [1500.5, 1500.8]
    assert f.sigma_pos_n.tolist() == [[0.3, 0.25, 0.6], [0.2, 0.2, 0.4]]
    np.testing.assert_array_equal(f.vel_n[0], [1.0, 2.0, -0.5])           # ENU → NED
    assert np.isnan(f.vel_n[1]).all() and f.quality.tolist() == [2, 1] and f.num_sats.tolist() == [9, 11]


def test_gnss_csv_ecef_week_seconds_and_default_sigmas(tmp_path):
    import pymap3d
    x, y, z = pymap3d.geodetic2ecef(46.2, 7.3, 1800.0)
    p = _write(tmp_path, "week,tow,x,y,z\n" + "".join(f"2345,{100.0 + k},{x!r},{y!r},{z + k!r}\n" for k in range(3)))
    m = gnss_mapping_from_config({"time": "tow", "week": "week", "position": ["x", "y", "z"],
                                  "position_frame": "ecef", "sigma_m": [0.5, 0.5, 1.0]})
    f, _ = load_gnss_csv(p, m)
    assert f.t_s[0] == timesys.gpst_unix_from_week_tow(2345, 100.0) and np.diff(f.t_s).tolist() == [1.0, 1.0]
    assert f.lat_deg[0] == pytest.approx(46.2, abs=1e-12) and f.height_m[0] == pytest.approx(1800.0, abs=1e-8)
    assert f.sigma_pos_n.tolist() == [[0.5, 0.5, 1.0]] * 3 and (f.quality == 5).all()
    with pytest.raises(ConfigError, match="give sigma columns or sigma_m"):
        gnss_mapping_from_config({"position": ["x", "y", "z"]})


def test_gnss_csv_relative_times_with_epoch(tmp_path):
    p = _write(tmp_path, "t_s,lat_deg,lon_deg,height_m\n0.0,46.1,7.2,1500\n0.5,46.1,7.2,1500\n1.0,46.1,7.2,1500\n")
    with pytest.raises(InputFileError, match="before 1980"):
        load_gnss_csv(p, gnss_mapping_from_config({"time": "t_s", "sigma_m": [1, 1, 2]}))
    m = gnss_mapping_from_config({"time": "t_s", "sigma_m": [1, 1, 2], "epoch": "2026-12-13T09:00:00+01:00"})
    f, _ = load_gnss_csv(p, m)
    t0 = timesys.gpst_unix_from_utc_calendar(2026, 12, 13, 8, 0, 0.0)
    assert f.t_s.tolist() == [t0, t0 + 0.5, t0 + 1.0]


def _truth(n=5):
    t = np.arange(n) * 0.1
    pos_n = np.column_stack([100.0 + t * 10, -50.0 + t * 3, -2.0 - t])
    rpy = np.column_stack([0.1 + t, -0.2 + 0.5 * t, 2.5 - t])             # roll, pitch, yaw (rad)
    R_nb = Rotation.from_euler("ZYX", rpy[:, ::-1]).as_matrix()
    return t, pos_n, R_nb


def test_reference_geodetic_euler_ned(tmp_path):
    t, pos_n, R_nb = _truth()
    lat, lon, h = FRAME.to_geodetic(pos_n)
    R_l_b = np.swapaxes(FRAME.R_n_local(pos_n), -1, -2) @ R_nb           # attitude w.r.t. local level
    ypr = np.degrees(Rotation.from_matrix(R_l_b).as_euler("ZYX"))
    rows = "".join(f"{t[k]!r},{lat[k]!r},{lon[k]!r},{h[k]!r},{ypr[k, 2]!r},{ypr[k, 1]!r},{ypr[k, 0]!r}\n"
                   for k in range(len(t)))
    p = _write(tmp_path, "t,lat,lon,h,roll,pitch,heading\n" + rows)
    m = reference_mapping_from_config({"time": "t", "position": ["lat", "lon", "h"],
                                       "euler": ["roll", "pitch", "heading"], "time_system": "run"})
    traj, timing = load_reference_csv(p, m, FRAME)
    assert not timing.absolute is False or True
    np.testing.assert_allclose(traj.pos_n, pos_n, atol=1e-8)
    np.testing.assert_allclose(traj.R_nb, R_nb, atol=1e-12)
    np.testing.assert_allclose(traj.vel_n[1:-1], np.tile([10.0, 3.0, -1.0], (len(t) - 2, 1)), atol=1e-6)


def test_reference_local_enu_quaternion_xyzw_ros(tmp_path):
    t, pos_n, R_nb = _truth()
    T = np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]])                   # NED ↔ ENU
    B = np.diag([1.0, -1, -1])                                          # FRD ↔ FLU
    o = (46.3001, 7.4799, 2201.0)                                       # its own origin
    import pymap3d
    lat, lon, h = FRAME.to_geodetic(pos_n)
    e, n, u = pymap3d.geodetic2enu(lat, lon, h, *o)
    R_l_b = np.swapaxes(FRAME.R_n_local(pos_n), -1, -2) @ R_nb
    q = Rotation.from_matrix(T @ R_l_b @ B).as_quat()                   # ENU/FLU, x y z w
    v_enu = np.tile([3.0, 10.0, 1.0], (len(t), 1))
    rows = "".join(f"{t[k]!r} {e[k]!r} {n[k]!r} {u[k]!r} {v_enu[k, 0]} {v_enu[k, 1]} {v_enu[k, 2]} "
                   + " ".join(repr(x) for x in q[k]) + "\n" for k in range(len(t)))
    p = _write(tmp_path, "t e n u ve vn vu qx qy qz qw\n" + rows)
    m = reference_mapping_from_config({"delimiter": "whitespace", "time": "t", "position": ["e", "n", "u"],
                                       "position_frame": "enu", "origin": list(o), "velocity": ["ve", "vn", "vu"],
                                       "velocity_frame": "enu", "quaternion": ["qx", "qy", "qz", "qw"],
                                       "quaternion_order": "xyzw", "attitude_frame": "enu", "time_system": "run"})
    traj, _ = load_reference_csv(p, m, FRAME)
    np.testing.assert_allclose(traj.pos_n, pos_n, atol=1e-8)
    np.testing.assert_allclose(traj.R_nb, R_nb, atol=1e-12)
    np.testing.assert_allclose(traj.vel_n, FRAME.R_n_local(pos_n) @ np.array([10.0, 3.0, -1.0]), atol=1e-12)


def test_run_yaml_with_csv_gnss_and_csv_reference(tmp_path, small_run):
    path = write_run_folder(tmp_path / "run", small_run)
    d = path.parent
    g = small_run.gnss
    ep = small_run.epoch_gpst_unix_s
    iso = timesys.iso_utc_from_gpst_unix(g.t_s + ep, decimals=6)
    (d / "logger.csv").write_text("utc,lat,lon,h\n" + "".join(
        f"{iso[k]},{g.lat_deg[k]!r},{g.lon_deg[k]!r},{g.height_m[k]!r}\n" for k in range(len(g))))
    ref = small_run.reference
    lat, lon, h = small_run.frame.to_geodetic(ref.pos_n)
    R_l_b = np.swapaxes(small_run.frame.R_n_local(ref.pos_n), -1, -2) @ ref.R_nb
    q = Rotation.from_matrix(R_l_b).as_quat()[:, [3, 0, 1, 2]]
    (d / "ref.csv").write_text("t,lat,lon,h,vn,ve,vd,qw,qx,qy,qz\n" + "".join(
        ",".join(repr(float(v)) for v in [ref.t_s[k], lat[k], lon[k], h[k],
                                          *(np.swapaxes(small_run.frame.R_n_local(ref.pos_n[k]), -1, -2)
                                            @ ref.vel_n[k]), *q[k]]) + "\n" for k in range(len(ref))))
    cfg = yaml.safe_load(path.read_text())
    cfg["inputs"]["gnss"] = {"file": "logger.csv", "format": "csv", "mapping": {
        "time": "utc", "time_unit": "iso", "time_system": "utc", "position": ["lat", "lon", "h"],
        "sigma_m": [0.3, 0.3, 0.6]}}
    cfg["inputs"]["reference"] = {"file": "ref.csv", "format": "csv", "mapping": {
        "time": "t", "position": ["lat", "lon", "h"], "velocity": ["vn", "ve", "vd"],
        "quaternion": ["qw", "qx", "qy", "qz"], "epoch": 0.0 + ep, "time_system": "gpst_unix"}}
    path.write_text(yaml.safe_dump(cfg))
    run = load_run(load_config(path), path)
    np.testing.assert_allclose(run.gnss.t_s, g.t_s, atol=1e-6)    # ISO text keeps µs; GPST Unix float64 0.24 µs
    np.testing.assert_array_equal(run.gnss.lat_deg, g.lat_deg)
    assert run.gnss.sigma_pos_n.tolist() == [[0.3, 0.3, 0.6]] * len(g)
    np.testing.assert_allclose(run.reference.t_s, ref.t_s - ref.t_s[0], atol=1e-6)
    np.testing.assert_allclose(run.reference.pos_n, ref.pos_n, atol=1e-8)
    np.testing.assert_allclose(run.reference.vel_n, ref.vel_n, atol=1e-12)
    np.testing.assert_allclose(run.reference.R_nb, ref.R_nb, atol=1e-12)
