"""RTKLIB .pos reader: the real walk excerpt and hand-made variants (formats, time systems, malformed files)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pymap3d
import pytest

from skinav_graph.core.errors import InputFileError
from skinav_graph.io import timesys
from skinav_graph.io.rtklib import read_rtklib_pos
from helpers.paths import TEST_DATA

DATA = TEST_DATA
EXCERPT = DATA / "walk_gnss_excerpt.pos"
HEAD_VEL = ("%  GPST            latitude(deg) longitude(deg) height(m) Q  ns  sdn(m) sde(m) sdu(m) sdne(m) sdeu(m) "
            "sdun(m) age(s) ratio vn(m/s) ve(m/s) vu(m/s) sdvn sdve sdvu sdvne sdveu sdvun")
HEAD = ("%  GPST            latitude(deg) longitude(deg) height(m)   Q  ns   sdn(m)   sde(m)   sdu(m)  sdne(m)  "
        "sdeu(m)  sdun(m) age(s)  ratio")


def row(t="2025/08/28 17:30:39.749", lat=40.0966916, lon=-105.1471665, h=1601.435, q=1, ns=25,
        sd=(0.0099, 0.0099, 0.01), vel=None):
    s = f"{t} {lat:.9f} {lon:.9f} {h:.4f} {q} {ns} {sd[0]} {sd[1]} {sd[2]} 0.0000 0.0000 0.0000 0.0 0.0"
    if vel is not None:
        v, sv = vel
        s += f" {v[0]} {v[1]} {v[2]} {sv[0]} {sv[1]} {sv[2]} 0.0 0.0 0.0"
    return s


def write(tmp_path: Path, lines, name="g.pos") -> Path:
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


def test_real_excerpt():
    g = read_rtklib_pos(EXCERPT)
    assert len(g) == 80
    assert g.t_s[0] == pytest.approx(timesys.gpst_unix_from_calendar(2025, 8, 28, 17, 30, 49.749), abs=1e-6)
    np.testing.assert_allclose(np.diff(g.t_s), 0.25, atol=1.5e-3)
    assert set(np.unique(g.quality)) == {1, 2}
    assert (g.quality == 2).sum() == 4                 # epochs 53..56 of the file are float
    assert g.num_sats.min() >= 23 and g.num_sats[0] == 25
    # Line 2 of the file: sdn 0.0098995 sde 0.0098995 sdu 0.0100000, vn 0.002 ve 0.003 vu -0.005 (up positive).
    lines = EXCERPT.read_text().splitlines()
    f = lines[1].split()
    np.testing.assert_allclose(g.sigma_pos_n[0], [float(f[7]), float(f[8]), float(f[9])])
    np.testing.assert_allclose(g.vel_n[0], [float(f[15]), float(f[16]), -float(f[17])])
    np.testing.assert_allclose(g.sigma_vel_n[0], [float(f[18]), float(f[19]), float(f[20])])
    assert g.lat_deg[0] == float(f[2]) and g.height_m[0] == float(f[4])
    assert g.has_velocity.all()
    # The walk's heights are above the geoid (see tests/data/README.md): the documented correction.
    h = read_rtklib_pos(EXCERPT, geoid_separation_m=-21.387)
    np.testing.assert_allclose(h.height_m, g.height_m - 21.387)


def test_utc_header_and_override_shift_by_the_leap_seconds(tmp_path):
    rows = [row("2025/08/28 17:30:21.749"), row("2025/08/28 17:30:21.999")]
    gps = read_rtklib_pos(write(tmp_path, [HEAD] + rows, "a.pos"))
    utc = read_rtklib_pos(write(tmp_path, [HEAD.replace("GPST", "UTC ")] + rows, "b.pos"))
    np.testing.assert_allclose(utc.t_s - gps.t_s, 18.0)
    forced = read_rtklib_pos(write(tmp_path, [HEAD] + rows, "c.pos"), time_system="utc")
    np.testing.assert_allclose(forced.t_s, utc.t_s)
    jst = read_rtklib_pos(write(tmp_path, [HEAD.replace("GPST", "JST ")] + [row("2025/08/29 02:30:21.749")], "d.pos"))
    assert jst.t_s[0] == pytest.approx(utc.t_s[0], abs=1e-6)


def test_week_tow_time_format(tmp_path):
    rows = [row("2381 408639.749"), row("2381 408639.999")]
    g = read_rtklib_pos(write(tmp_path, [HEAD] + rows))
    assert g.t_s[0] == pytest.approx(timesys.gpst_unix_from_calendar(2025, 8, 28, 17, 30, 39.749), abs=1e-6)
    # Across the end of the week.
    g2 = read_rtklib_pos(write(tmp_path, [HEAD, row("2380 604799.750"), row("2381 0.000")], "w.pos"))
    assert np.diff(g2.t_s)[0] == pytest.approx(0.25, abs=1e-6)


def test_ecef_format_matches_llh(tmp_path):
    lat, lon, h = 40.0966916, -105.1471665, 1580.05
    x, y, z = pymap3d.geodetic2ecef(lat, lon, h)
    # A covariance diagonal in NED (σ_N 0.02, σ_E 0.03, σ_D 0.05) rotated to ECEF and written as RTKLIB does.
    from skinav_graph.nav.earth import R_en
    R = R_en(np.radians(lat), np.radians(lon))
    C = R @ np.diag([0.02, 0.03, 0.05]) ** 2 @ R.T
    ss = lambda c: np.sign(c) * np.sqrt(abs(c))
    vn = np.array([1.0, -2.0, 0.5])
    ve = R @ vn
    Cv = R @ np.diag([0.1, 0.2, 0.3]) ** 2 @ R.T
    head = ("%  GPST                  x-ecef(m)      y-ecef(m)      z-ecef(m)   Q  ns   sdx(m)   sdy(m)   sdz(m)  "
            "sdxy(m)  sdyz(m)  sdzx(m) age(s)  ratio vx(m/s) vy(m/s) vz(m/s) sdvx sdvy sdvz sdvxy sdvyz sdvzx")
    line = (f"2025/08/28 17:30:39.749 {x:.4f} {y:.4f} {z:.4f} 2 9 {np.sqrt(C[0, 0]):.7f} {np.sqrt(C[1, 1]):.7f} "
            f"{np.sqrt(C[2, 2]):.7f} {ss(C[0, 1]):.7f} {ss(C[1, 2]):.7f} {ss(C[2, 0]):.7f} 0.0 0.0 "
            f"{ve[0]:.6f} {ve[1]:.6f} {ve[2]:.6f} {np.sqrt(Cv[0, 0]):.7f} {np.sqrt(Cv[1, 1]):.7f} "
            f"{np.sqrt(Cv[2, 2]):.7f} {ss(Cv[0, 1]):.7f} {ss(Cv[1, 2]):.7f} {ss(Cv[2, 0]):.7f}")
    g = read_rtklib_pos(write(tmp_path, [head, line]))
    assert g.lat_deg[0] == pytest.approx(lat, abs=1e-9) and g.lon_deg[0] == pytest.approx(lon, abs=1e-9)
    assert g.height_m[0] == pytest.approx(h, abs=1e-3)
    np.testing.assert_allclose(g.sigma_pos_n[0], [0.02, 0.03, 0.05], atol=2e-6)
    np.testing.assert_allclose(g.vel_n[0], vn, atol=2e-6)
    np.testing.assert_allclose(g.sigma_vel_n[0], [0.1, 0.2, 0.3], atol=2e-6)


def test_dms_and_comma_separated(tmp_path):
    head = HEAD.replace("latitude(deg) longitude(deg)", "latitude(d'\") longitude(d'\")").replace("sdun(m)", "sdue(m)")
    g = read_rtklib_pos(write(tmp_path, [head, "2025/08/28 17:30:39.749  40 05 48.08976 -105 08 49.79940 1601.4 1 "
                                               "25 0.01 0.01 0.02 0 0 0 0 0",
                                         "2025/08/28 17:30:40.000  -0 30 00.00000 0 30 00.0 1601.4 1 25 0.01 0.01 "
                                         "0.02 0 0 0 0 0"]))
    assert g.lat_deg[0] == pytest.approx(40 + 5 / 60 + 48.08976 / 3600, abs=1e-12)
    assert g.lon_deg[0] == pytest.approx(-(105 + 8 / 60 + 49.7994 / 3600), abs=1e-12)
    assert g.lat_deg[1] == pytest.approx(-0.5) and g.lon_deg[1] == pytest.approx(0.5)
    comma = HEAD.replace(" ", ",").replace(",,", ",")
    g2 = read_rtklib_pos(write(tmp_path, [comma, row().replace(" ", ",").replace(",17:", " 17:")], "c.pos"))
    assert g2.lat_deg[0] == pytest.approx(40.0966916)


def test_velocity_columns_optional_and_zero_sigma_means_missing(tmp_path):
    g = read_rtklib_pos(write(tmp_path, [HEAD, row()], "a.pos"))
    assert g.vel_n is None and g.sigma_vel_n is None
    rows = [row(vel=((1.0, 2.0, 0.5), (0.05, 0.05, 0.08))),
            row("2025/08/28 17:30:40.000", vel=((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))]
    g = read_rtklib_pos(write(tmp_path, [HEAD_VEL] + rows, "b.pos"))
    np.testing.assert_allclose(g.vel_n[0], [1.0, 2.0, -0.5])
    assert np.isnan(g.vel_n[1]).all() and np.isnan(g.sigma_vel_n[1]).all()
    assert list(g.has_velocity) == [True, False]


def test_geodetic_heights_need_the_geoid_separation(tmp_path):
    lines = ["% (lat/lon/height=WGS84/geodetic,Q=1:fix,2:float,3:sbas,4:dgps,5:single,6:ppp,ns=# of satellites)",
             HEAD, row(h=1601.435)]
    p = write(tmp_path, lines)
    with pytest.raises(InputFileError, match="above the geoid.*geoid_separation_m"):
        read_rtklib_pos(p)
    assert read_rtklib_pos(p, geoid_separation_m=-21.387).height_m[0] == pytest.approx(1580.048)
    tokyo = write(tmp_path, [lines[0].replace("WGS84", "Tokyo"), HEAD, row()], "t.pos")
    with pytest.raises(InputFileError, match="datum 'Tokyo'") as e:
        read_rtklib_pos(tokyo)
    assert e.value.line == 1


def test_enu_is_refused(tmp_path):
    head = ("%  GPST          e-baseline(m)  n-baseline(m)  u-baseline(m)   Q  ns   sde(m)   sdn(m)   sdu(m)  "
            "sden(m)  sdnu(m)  sdue(m) age(s)  ratio")
    with pytest.raises(InputFileError, match="ENU baseline") as e:
        read_rtklib_pos(write(tmp_path, [head, "2025/08/28 17:30:39.749 1 2 3 1 9 0.01 0.01 0.01 0 0 0 0 0"]))
    assert e.value.line == 1


@pytest.mark.parametrize("lines, match, line", [
    ([HEAD], "no solution lines", None),
    ([row()], "no RTKLIB column header", None),
    ([HEAD, row(), row("2025/08/28 17:30:40.000") + " 7"], r"expected 15 columns as in the column header, got 16", 3),
    ([HEAD, row(), row("2025/08/28 17:30:40.000").replace("1601.4350", "1601.4350x")],
     r"height\(m\): cannot parse '1601.4350x'", 3),
    ([HEAD, row(), row("2025/08/28 17:30:40.000").replace("1601.4350", "nan")], r"height\(m\): value nan is not finite", 3),
    ([HEAD, row("2025/08/28 17:30:40.000"), row("2025/08/28 17:30:39.750")], "out of order.*line 2", 3),
    ([HEAD, row(), row()], "duplicate.*line 2", 3),
    ([HEAD, row(q=0)], "Q: quality flag 0", 2),
    ([HEAD, row(sd=(0.01, -0.01, 0.01))], "every row has a negative position sigma", 2),
    ([HEAD, row("2025/13/28 17:30:39.749")], "cannot parse the time", 2),
    ([HEAD, row(lat=140.0)], "out of range", 2),
    ([HEAD, row("1975/08/28 17:30:39.749")], "before the GPS epoch", 2),
    ([HEAD.replace("GPST", "TAI ")], "unknown time system 'TAI'", 1),
])
def test_malformed_files_name_file_and_line(tmp_path, lines, match, line):
    p = write(tmp_path, lines)
    with pytest.raises(InputFileError, match=match) as e:
        read_rtklib_pos(p)
    assert str(p) in str(e.value)
    assert e.value.line == line


def test_missing_and_empty_files(tmp_path):
    with pytest.raises(InputFileError, match="file not found"):
        read_rtklib_pos(tmp_path / "nope.pos")
    (tmp_path / "empty.pos").write_text("  \n")
    with pytest.raises(InputFileError, match="file is empty"):
        read_rtklib_pos(tmp_path / "empty.pos")


def test_zero_sigmas_take_the_typical_sigma_of_the_quality_or_a_configured_one(tmp_path, caplog):
    from skinav_graph.io.readers import read_gnss
    from skinav_graph.io.rtklib import QUALITY_SIGMA_M, load_rtklib_pos
    t = [f"2025/08/28 17:30:{s:06.3f}" for s in (40.0, 40.25, 40.5, 40.75, 41.0)]
    lines = [HEAD, row(t[0], q=1, sd=(0.0, 0.0, 0.0)), row(t[1], q=2, sd=(0.0, 0.0, 0.0)), row(t[2]),
             row(t[3], q=5, sd=(0.0, 0.0, 0.0)), row(t[4], q=1, sd=(0.01, -0.01, 0.02))]
    p = write(tmp_path, lines)
    g, rep = load_rtklib_pos(p)
    assert len(g) == 4 and rep.skipped == {"rows with negative position sigmas": 1}
    hv = lambda q: [QUALITY_SIGMA_M[q][0]] * 2 + [QUALITY_SIGMA_M[q][1]]
    assert g.sigma_pos_n.tolist() == [hv(1), hv(2), [0.0099, 0.0099, 0.01], hv(5)]
    assert rep.notes == ["3 rows with zero sigmas given the typical sigma of their quality flag (horizontal/"
                         "vertical: 1 Q=1 fix 0.02/0.04 m, 1 Q=2 float 0.25/0.5 m, 1 Q=5 single 2.5/5 m)"]
    # inputs.gnss.options.zero_sigma: one value in metres; the note reaches the log as a warning
    with caplog.at_level("WARNING", logger="skinav_graph.io"):
        g = read_gnss(p, "rtklib_pos", {"zero_sigma": 0.3})
    assert g.sigma_pos_n[[0, 1, 3]].tolist() == [[0.3] * 3] * 3 and g.sigma_pos_n[2].tolist() == [0.0099, 0.0099, 0.01]
    assert "3 rows with zero sigmas given 0.3 m (zero_sigma)" in caplog.text and str(p) in caplog.text


def test_reference_without_sigmas_and_ecef_rows_without_sigmas(tmp_path):
    from skinav_graph.io.rtklib import QUALITY_SIGMA_M, load_rtklib_pos
    # a reference trajectory written without sigmas (all 0) reads: every row gets its quality's sigma
    lines = [HEAD] + [row(f"2025/08/28 17:30:{40 + 0.2 * k:06.3f}", sd=(0.0, 0.0, 0.0)) for k in range(5)]
    g, rep = load_rtklib_pos(write(tmp_path, lines, "ref.pos"))
    assert len(g) == 5 and not rep.skipped and (g.sigma_pos_n == [0.02, 0.02, 0.04]).all()
    # ECEF axes do not map to north/east/down one by one: a row with any zero sigma gets the whole NED row
    head = ("%  GPST                  x-ecef(m)      y-ecef(m)      z-ecef(m)   Q  ns   sdx(m)   sdy(m)   sdz(m)  "
            "sdxy(m)  sdyz(m)  sdzx(m) age(s)  ratio")
    x, y, z = pymap3d.geodetic2ecef(40.0966916, -105.1471665, 1580.0)
    ecef = lambda t, sd: f"{t} {x:.4f} {y:.4f} {z:.4f} 2 12 {sd[0]} {sd[1]} {sd[2]} 0 0 0 0 0"
    g, rep = load_rtklib_pos(write(tmp_path, [head, ecef("2025/08/28 17:30:40.000", (0.05, 0.0, 0.06)),
                                              ecef("2025/08/28 17:30:40.200", (0.05, 0.05, 0.05))], "x.pos"))
    h, v = QUALITY_SIGMA_M[2]
    assert g.sigma_pos_n[0].tolist() == [h, h, v]
    np.testing.assert_allclose(g.sigma_pos_n[1], [0.05] * 3, rtol=1e-12)   # isotropic: unchanged by the rotation
