"""nav.satellites: broadcast states against RTKLIB's own satpos, the signal path against RTKLIB's models.

The ephemerides are those of the walk log (tests/data/raw_gnss/walk_raw_excerpt.nav, written from
../shared/data/walk_rtklib/gnss_1730.ubx by pyrtklib5's convrnx), read here with pyrtklib5's readrnx.
"""

import numpy as np
import pyrtklib5 as rtk
import pytest

from skinav_graph.nav.earth import OMEGA_IE_RADPS
from skinav_graph.core.errors import DataError
from skinav_graph.nav import satellites as S
from helpers.paths import TEST_DATA

NAV = TEST_DATA / "raw_gnss" / "walk_raw_excerpt.nav"
T0 = 1756402250.0                                   # 2025-08-28 17:30:50 GPST, inside the walk
SITE = np.array([-1276963.4, -4717218.6, 4087225.9])  # the walk's single-point position (ECEF, m)


@pytest.fixture(scope="module")
def nav():
    nav, obs, sta = rtk.nav_t(), rtk.obs_t(), rtk.sta_t()
    assert rtk.readrnx(str(NAV), 0, "", obs, nav, sta) == 1
    return nav


@pytest.fixture(scope="module")
def con(nav):
    return S.Constellation.from_nav(nav, source=str(NAV))


def test_the_walk_logs_ephemerides_are_indexed(con):
    assert con.ephemeris_count() == {"C": 7, "E": 7, "G": 4}
    assert len(con.sats) == 18
    (start, end), = con.validity_s["G10"]
    assert end - start == pytest.approx(2 * 7201.0)       # RTKLIB's GPS window: toe ± (MAXDTOE + 1 s)
    assert start < T0 < end
    assert con.covers(["G10", "G01", "C21"]).tolist() == [True, False, True]


def test_states_equal_rtklib_satpos(con, nav):
    """Orbit, velocity and clock are RTKLIB's own: the same doubles as its satpos (GPS, BeiDou; Galileo's
    position — RTKLIB may pick the F/NAV clock where we take I/NAV's, whose BGDs we apply)."""
    sats = np.array(con.sats)
    st = con.states(np.full(len(sats), T0), sats)
    rs, dts, var, svh = rtk.Arr1Ddouble(6), rtk.Arr1Ddouble(2), rtk.Arr1Ddouble(1), rtk.Arr1Dint(1)
    for i, sid in enumerate(sats):
        g = S._gtime(T0)
        assert rtk.satpos(g, g, S.sat_number(sid), rtk.EPHOPT_BRDC, nav, rs, dts, var, svh) == 1
        if svh[0] != 0:
            assert not st.ok[i] and np.isnan(st.pos_ecef_m[i]).all()
            continue
        assert st.ok[i]
        np.testing.assert_allclose(st.pos_ecef_m[i], list(rs)[:3], rtol=0, atol=1e-6)
        np.testing.assert_allclose(st.vel_ecef_mps[i], list(rs)[3:], rtol=0, atol=1e-6)
        assert st.var_m2[i] == var[0]
        if sid[0] != "E":
            assert st.clock_s[i] == pytest.approx(dts[0], abs=1e-15)
            assert st.clock_drift_sps[i] == pytest.approx(dts[1], abs=1e-17)
    assert st.ok.sum() == 17                               # E14's only ephemeris (F/NAV) flags it unhealthy
    assert not st.ok[list(sats).index("E14")]


def test_gps_orbits_look_like_gps_orbits(con):
    sats = np.array([s for s in con.sats if s[0] == "G"])
    t = np.full(len(sats), T0)
    a, b = con.states(t, sats), con.states(t + 1.0, sats)
    radius = np.linalg.norm(a.pos_ecef_m, axis=1)
    assert np.all(np.abs(radius - 26_560e3) < 300e3)
    # inertial speed (ECEF velocity + ω × r) of a GPS satellite: 3.87 km/s
    w = np.array([0.0, 0.0, OMEGA_IE_RADPS])
    v_inertial = a.vel_ecef_mps + np.cross(w, a.pos_ecef_m)
    assert np.all(np.abs(np.linalg.norm(v_inertial, axis=1) - 3.87e3) < 0.05e3)
    # the velocity is the derivative of the positions: a central difference over ±0.5 s agrees to 1 mm/s
    c, d = con.states(t + 0.5, sats), con.states(t - 0.5, sats)
    np.testing.assert_allclose((c.pos_ecef_m - d.pos_ecef_m), a.vel_ecef_mps, atol=1e-3)
    assert np.all(np.abs(np.linalg.norm(b.pos_ecef_m - a.pos_ecef_m, axis=1) - np.linalg.norm(a.vel_ecef_mps,
                                                                                                axis=1)) < 1.0)


def test_states_flags_rows_without_ephemeris_and_rejects_bad_input(con):
    st = con.states([T0, T0, T0 + 30 * 86400.0], ["G10", "G01", "G10"])
    assert st.ok.tolist() == [True, False, False]
    assert np.isnan(st.pos_ecef_m[1:]).all()
    with pytest.raises(DataError, match="2 times but 1 satellite"):
        con.states([T0, T0], ["G10"])


def test_group_delays_follow_the_broadcast_tgd(con, nav):
    sats = ["G10", "G10", "G10", "C21", "C21", "E07", "E07"]
    sigs = ["1C", "2X", "5X", "6I", "2I", "1X", "5X"]
    gd = con.group_delay_s(np.full(7, T0), sats, sigs)
    g = (S.FREQ_L1_HZ / 1227.6e6) ** 2
    assert gd[1] == pytest.approx(g * gd[0]) and gd[2] == pytest.approx((1575.42 / 1176.45) ** 2 * gd[0])
    assert gd[3] == 0.0                                    # B3I: the D1 clock's own signal
    st_plain = con.states(np.full(7, T0), sats)
    st_sig = con.states(np.full(7, T0), sats, sigs)
    np.testing.assert_allclose(st_plain.clock_s - st_sig.clock_s, gd, atol=1e-18)
    assert np.all(np.abs(gd) < 50e-9)


def test_sagnac_rotation_is_rtklibs_range_correction():
    sat = np.array([15_600e3, 7_540e3, 20_140e3])
    tau = np.linalg.norm(sat - SITE) / S.C_MPS
    pos, vel = S.sagnac_rotate(sat, np.array([100.0, -2000.0, 3000.0]), tau)
    # the satellite moves by ω τ ρ_xy (~ 100 m at GPS radius), its range changes by RTKLIB's Sagnac term
    assert np.linalg.norm(pos - sat) == pytest.approx(OMEGA_IE_RADPS * tau * np.hypot(sat[0], sat[1]), rel=1e-6)
    e = rtk.Arr1Ddouble(3)
    rs, rr = rtk.Arr1Ddouble(6), rtk.Arr1Ddouble(3)
    for i in range(3):
        rs[i], rr[i] = float(sat[i]), float(SITE[i])
    rtk_range = rtk.geodist(rs, rr, e)
    assert np.linalg.norm(pos - SITE) == pytest.approx(rtk_range, abs=2e-3)
    assert 10.0 < abs(rtk_range - np.linalg.norm(sat - SITE)) < 40.0
    assert np.linalg.norm(vel) == pytest.approx(np.linalg.norm([100.0, -2000.0, 3000.0]))


def test_elevation_azimuth_equal_rtklib_satazel(con):
    sats = np.array(con.sats)
    st = con.states(np.full(len(sats), T0), sats)
    ok = st.ok
    el, az = S.elevation_azimuth(SITE, st.pos_ecef_m[ok])
    pos, e, azel = rtk.Arr1Ddouble(3), rtk.Arr1Ddouble(3), rtk.Arr1Ddouble(2)
    rr = rtk.Arr1Ddouble(3)
    for i in range(3):
        rr[i] = float(SITE[i])
    rtk.ecef2pos(rr, pos)
    for k, p in enumerate(st.pos_ecef_m[ok]):
        u = (p - SITE) / np.linalg.norm(p - SITE)
        for i in range(3):
            e[i] = float(u[i])
        rtk.satazel(pos, e, azel)
        assert el[k] == pytest.approx(azel[1], abs=1e-9)
        if azel[1] < 1.5:
            assert az[k] == pytest.approx(azel[0] % (2 * np.pi), abs=1e-9)
    assert (el > np.radians(10)).sum() >= 10               # a well-filled sky over the walk


def test_troposphere_saastamoinen():
    sea = np.array([6378137.0, 0.0, 0.0])
    zenith = S.saastamoinen_delay_m(sea, np.pi / 2)[0]
    assert 2.3 < zenith < 2.5
    assert S.saastamoinen_delay_m(sea, np.pi / 2, humidity=0.0)[0] == pytest.approx(2.3, abs=0.02)  # dry part
    at30 = S.saastamoinen_delay_m(sea, np.radians(30.0))[0]
    assert at30 / zenith == pytest.approx(2.0, rel=0.02)                     # ≈ 1/sin E
    assert S.saastamoinen_delay_m(SITE, np.pi / 2)[0] < 0.85 * zenith        # 1,580 m up: less air
    assert S.saastamoinen_delay_m(sea, -0.1)[0] == 0.0


def test_klobuchar_is_rtklibs_ionmodel_scaled_by_frequency():
    params = np.array([1.1e-8, 7.5e-9, -6.0e-8, 6.0e-8, 9.0e4, 1.6e4, -2.0e5, 1.2e5])
    ion = rtk.Arr1Ddouble(8)
    for i, a in enumerate(params):
        ion[i] = float(a)
    pos, azel = rtk.Arr1Ddouble(3), rtk.Arr1Ddouble(2)
    lat, lon, h = S._geodetic_rad(SITE)
    pos[0], pos[1], pos[2] = float(lat), float(lon), float(h)
    azel[0], azel[1] = 1.0, 0.6
    ref = rtk.ionmodel(S._gtime(T0), ion, pos, azel)
    l1 = S.klobuchar_delay_m(T0, SITE, 0.6, 1.0, params)[0]
    l5 = S.klobuchar_delay_m(T0, SITE, 0.6, 1.0, params, 1176.45e6)[0]
    assert l1 == pytest.approx(ref, rel=1e-12) and 0.5 < l1 < 30
    assert l5 / l1 == pytest.approx((1575.42 / 1176.45) ** 2)


def test_beidou_broadcast_model():
    """Night: the 5 ns floor times the obliquity; the 14:00 local-time peak at the pierce point: 5 ns + A2."""
    p = np.array([3.26e-8, 2.09e-7, -1.73e-6, 2.62e-6, 129024.0, -376832.0, 2752512.0, -1900544.0])
    equator = np.array([6378137.0, 0.0, 0.0])          # lon 0: local time = BDT time of day at the zenith
    day0 = 1756339200.0 + 14.0                           # 2025-08-28 00:00 BDT, as GPST (BDT = GPST − 14 s)
    night = S.beidou_klobuchar_delay_m(day0 + 2 * 3600, equator, np.pi / 2, 0.0, p)[0]
    assert night == pytest.approx(S.C_MPS * 5e-9, rel=1e-9)
    peak = S.beidou_klobuchar_delay_m(day0 + 14 * 3600, equator, np.pi / 2, 0.0, p)[0]
    assert peak == pytest.approx(S.C_MPS * (5e-9 + p[0]), rel=1e-9)     # |φ| = 0 at the equator: A2 = α0
    low = S.beidou_klobuchar_delay_m(day0 + 2 * 3600, equator, np.radians(10.0), 0.0, p)[0]
    k = 6378.0 / (6378.0 + 375.0) * np.cos(np.radians(10.0))
    assert low == pytest.approx(night / np.sqrt(1 - k * k), rel=1e-9)
    b3 = S.beidou_klobuchar_delay_m(day0 + 2 * 3600, equator, np.pi / 2, 0.0, p, 1268.52e6)[0]
    assert b3 / night == pytest.approx((1561.098 / 1268.52) ** 2)


def test_at_reception_solves_the_light_time_and_satellite_side_inverts_it(con):
    sats = np.array([s for s in con.sats if s != "E14"])
    t_rx = np.full(len(sats), T0)
    st, tau = con.at_reception(t_rx, sats, SITE)
    assert st.ok.all()
    rng = np.linalg.norm(st.pos_ecef_m - SITE, axis=1)
    np.testing.assert_allclose(rng / S.C_MPS, tau, rtol=0, atol=1e-12)
    assert np.all((tau > 0.064) & (tau < 0.095))
    # a pseudorange made of that geometry and the clocks gives back the same satellite states
    rcv_clock_s = -1.54e-3
    pr = rng + S.C_MPS * (rcv_clock_s - st.clock_s)
    st2, tau2 = con.satellite_side(t_rx + rcv_clock_s, sats, pr, rcv_clock_s=rcv_clock_s)
    # float GPST Unix seconds resolve 0.24 µs: 1 mm of orbit, 0.5 µs of travel time
    np.testing.assert_allclose(st2.pos_ecef_m, st.pos_ecef_m, rtol=0, atol=2e-3)
    np.testing.assert_allclose(tau2, tau, rtol=0, atol=5e-7)
    # the receiver clock enters only the Earth-rotation angle: ignoring 1.54 ms turns each satellite ω·dt·ρ_xy
    st3, _ = con.satellite_side(t_rx + rcv_clock_s, sats, pr)
    moved = np.linalg.norm(st3.pos_ecef_m - st.pos_ecef_m, axis=1)
    rho_xy = np.hypot(st.pos_ecef_m[:, 0], st.pos_ecef_m[:, 1])
    np.testing.assert_allclose(moved, OMEGA_IE_RADPS * abs(rcv_clock_s) * rho_xy, rtol=1e-3, atol=2e-3)
