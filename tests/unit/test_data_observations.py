"""data.observations: validation, structure, and noise-free raw measurements giving back the receiver.

Noise-free pseudoranges and range rates are made along a known receiver track with the walk log's broadcast
ephemerides (tests/data/raw_gnss/walk_raw_excerpt.nav); building the observations from them (satellite side,
corrections, single-point solutions) and solving must recover the track and the clocks.
"""

import numpy as np
import pyrtklib5 as rtk
import pytest

from skinav_graph.core.errors import DataError
from skinav_graph.data.observations import GnssObservations, observations_with_satellites
from skinav_graph.nav import satellites as S
from helpers.paths import TEST_DATA

NAV = TEST_DATA / "raw_gnss" / "walk_raw_excerpt.nav"
T0 = 1756402250.0
SITE = np.array([-1276963.4, -4717218.6, 4087225.9])
CLOCK_S = {"G": -1.54e-3, "E": -1.54e-3 + 12e-9, "C": -1.54e-3 - 30e-9}     # one clock per constellation
DRIFT_SPS = 2.4e-7


@pytest.fixture(scope="module")
def con():
    nav, obs, sta = rtk.nav_t(), rtk.obs_t(), rtk.sta_t()
    assert rtk.readrnx(str(NAV), 0, "", obs, nav, sta) == 1
    return S.Constellation.from_nav(nav)


def _truth(t):
    """A receiver walking east at 1.5 m/s from SITE (ECEF), and its velocity."""
    lat, lon, _ = S._geodetic_rad(SITE)
    east = np.array([-np.sin(lon), np.cos(lon), 0.0])
    return SITE + np.outer(t - T0, 1.5 * east), np.broadcast_to(1.5 * east, (len(t), 3))


def _measurements(con, n_epochs=8, dt=0.25):
    """Noise-free rows: every satellite with an ephemeris, two signals each where the system has two."""
    sigs = {"G": ("1C", "2X"), "E": ("1X", "5X"), "C": ("5X",)}
    rows = []
    for k in range(n_epochs):
        t_true = T0 + k * dt
        pos, vel = _truth(np.array([t_true]))
        for sid in con.sats:
            if sid == "E14":
                continue
            for sig in sigs[sid[0]]:
                rows.append((t_true, sid, sig, pos[0], vel[0]))
    t_true = np.array([r[0] for r in rows])
    sat = np.array([r[1] for r in rows])
    sig = np.array([r[2] for r in rows])
    pos = np.array([r[3] for r in rows])
    vel = np.array([r[4] for r in rows])
    st, tau = con.at_reception(t_true, sat, pos, sig)
    dt_r = np.array([CLOCK_S[s[0]] for s in sat]) + DRIFT_SPS * (t_true - T0)
    rng = np.linalg.norm(st.pos_ecef_m - pos, axis=1)
    u = (st.pos_ecef_m - pos) / rng[:, None]
    el, az = S.elevation_azimuth(pos, st.pos_ecef_m)
    freq = np.array([S.signal_frequency_hz(s[0], g) for s, g in zip(sat, sig)])
    iono = con.ionosphere_m(t_true, sat, freq, pos, el, az)
    tropo = S.saastamoinen_delay_m(pos, el)
    pr = rng + S.C_MPS * (dt_r - st.clock_s) + iono + tropo
    rr = np.einsum("ij,ij->i", u, st.vel_ecef_mps - vel) + S.C_MPS * (DRIFT_SPS - st.clock_drift_sps)
    lam = S.C_MPS / freq
    t_rcv = t_true + CLOCK_S["G"] + DRIFT_SPS * (t_true - T0)   # stamped on the receiver's (GPS) clock
    m = len(t_rcv)
    return dict(t_s=t_rcv, sat=sat, signal=sig, pseudorange_m=pr, range_rate_mps=rr,
                carrier_m=np.full(m, np.nan), wavelength_m=lam, cn0_dbhz=np.full(m, 45.0),
                lock_s=np.full(m, 10.0), slip=np.zeros(m, bool)), (t_true, pos, st)


def test_noise_free_measurements_give_back_the_receiver_and_its_clocks(con):
    meas, (t_true, pos, st_true) = _measurements(con)
    obs, spp, kept = observations_with_satellites(con, **meas, spp_options={"systems": ("G", "E", "C")})
    assert kept.all() and len(obs) == len(meas["t_s"])
    assert spp.ok.all()
    t_ep, start, _ = obs.epochs()
    true_pos = pos[start]
    assert np.max(np.linalg.norm(spp.pos_ecef_m - true_pos, axis=1)) < 0.01
    for j, s in enumerate(spp.systems):
        want = CLOCK_S[s] + DRIFT_SPS * (t_ep - CLOCK_S["G"] - T0)
        np.testing.assert_allclose(spp.clock_m[:, j] / S.C_MPS, want, rtol=0, atol=3e-11)
    # the satellite side is the truth's (the receiver located by the SPP, its clock from it)
    np.testing.assert_allclose(obs.sat_pos_ecef_m, st_true.pos_ecef_m, rtol=0, atol=3e-3)
    # velocity and clock drift from the range rates
    np.testing.assert_allclose(spp.vel_ecef_mps, _truth(t_ep)[1], atol=2e-3)
    np.testing.assert_allclose(spp.clock_drift_mps, S.C_MPS * DRIFT_SPS, atol=2e-3)
    assert np.all(spp.residual_rms_m < 0.01) and np.all(spp.doppler_rms_mps < 0.005)


def test_corrections_at_the_single_point_fix_match_those_at_the_truth(con):
    """Where the receiver is given, the corrections are evaluated there; the SPP-located ones agree to mm."""
    meas, (t_true, pos, _) = _measurements(con, n_epochs=2)
    located, _, _ = observations_with_satellites(con, **meas)
    given, spp, _ = observations_with_satellites(con, **meas, rcv_ecef_m=pos, rcv_clock_s=CLOCK_S["G"])
    assert spp is None
    np.testing.assert_allclose(located.iono_m, given.iono_m, atol=1e-3)
    np.testing.assert_allclose(located.tropo_m, given.tropo_m, atol=1e-3)
    np.testing.assert_allclose(located.elevation_rad, given.elevation_rad, atol=1e-8)
    assert np.all(given.tropo_m > 1.8) and np.all(given.iono_m > 0.5)


def test_structure_and_selection(con):
    meas, _ = _measurements(con, n_epochs=3)
    obs, _, _ = observations_with_satellites(con, **meas)
    t, start, stop = obs.epochs()
    assert len(t) == 3 == obs.n_epochs
    assert obs.satellites_per_epoch().tolist() == [17, 17, 17]
    assert obs.signals_per_epoch().tolist() == [27, 27, 27]
    assert obs.signal_counts() == {"G": {"1C": 12, "2X": 12}, "E": {"1X": 18, "5X": 18}, "C": {"5X": 21}}
    assert obs.systems == ("G", "E", "C")
    assert obs.epoch_index.tolist() == [0] * 27 + [1] * 27 + [2] * 27
    gps = obs.select(obs.system == "G")
    assert len(gps) == 24 and gps.systems == ("G",)
    assert len(obs.between(t[1], t[2])) == 54
    np.testing.assert_allclose(obs.corrected_pseudorange_m,
                               obs.pseudorange_m + S.C_MPS * obs.sat_clock_s - obs.iono_m - obs.tropo_m)
    with pytest.raises(ValueError):
        obs.pseudorange_m[0] = 1.0                     # read-only


def _one_row(**over):
    kw = dict(t_s=[T0], sat=["G10"], system=["G"], signal=["1C"], pseudorange_m=[2.2e7], range_rate_mps=[np.nan],
              carrier_m=[np.nan], wavelength_m=[0.19], cn0_dbhz=[45.0], lock_s=[np.nan], slip=[False],
              sat_pos_ecef_m=[[1.5e7, 1.5e7, 1.5e7]], sat_vel_ecef_mps=[[0.0, 0.0, 0.0]], sat_clock_s=[1e-4],
              sat_clock_drift_sps=[0.0], sat_var_m2=[5.76], iono_m=[3.0], tropo_m=[2.0], elevation_rad=[0.5],
              azimuth_rad=[1.0])
    kw.update(over)
    return GnssObservations(**kw)


@pytest.mark.parametrize("over,match", [
    (dict(t_s=[np.nan]), "t_s: non-finite"),
    (dict(pseudorange_m=[np.inf]), "pseudorange_m: non-finite"),
    (dict(carrier_m=[np.inf]), "carrier_m: infinite"),
    (dict(sat=["X10"], system=["X"]), "sat: 'X10' is not a satellite id"),
    (dict(system=["E"]), "system: row 0 says 'E' for satellite 'G10'"),
    (dict(signal=["L1"]), "signal: 'L1' is not a RINEX 3 signal code"),
    (dict(wavelength_m=[0.0]), "wavelength_m: must be > 0"),
    (dict(sat_pos_ecef_m=[[6.4e6, 0.0, 0.0]]), "6400 km from the Earth's centre"),
    (dict(sat_pos_ecef_m=[1.5e7, 1.5e7, 1.5e7]), r"sat_pos_ecef_m: expected shape \(1, 3\)"),
    (dict(slip=[0]), "slip: expected a boolean array"),
    (dict(elevation_rad=[0.5, 0.6]), r"elevation_rad: expected shape \(1\)"),
])
def test_bad_arrays_raise_naming_the_field(over, match):
    with pytest.raises(DataError, match=match):
        _one_row(**over)


def test_unsorted_times_and_duplicate_signals_are_refused():
    two = dict(sat=["G10", "G10"], system=["G", "G"], signal=["1C", "1C"], pseudorange_m=[2.2e7] * 2,
               range_rate_mps=[0.0] * 2, carrier_m=[0.0] * 2, wavelength_m=[0.19] * 2, cn0_dbhz=[40.0] * 2,
               lock_s=[1.0] * 2, slip=[False] * 2, sat_pos_ecef_m=[[1.5e7] * 3] * 2, sat_vel_ecef_mps=[[0.0] * 3] * 2,
               sat_clock_s=[0.0] * 2, sat_clock_drift_sps=[0.0] * 2, sat_var_m2=[1.0] * 2, iono_m=[0.0] * 2,
               tropo_m=[0.0] * 2, elevation_rad=[0.5] * 2, azimuth_rad=[0.0] * 2)
    with pytest.raises(DataError, match=r"sorted by time; row 1"):
        _one_row(t_s=[T0 + 1, T0], **two)
    with pytest.raises(DataError, match="G10/1C appears twice in the epoch"):
        _one_row(t_s=[T0, T0], **two)
    assert len(_one_row(t_s=[T0, T0 + 0.25], **two).epochs()[0]) == 2


def test_without_any_located_epoch_the_builder_says_why(con):
    meas, _ = _measurements(con, n_epochs=1)
    keep = np.isin(meas["sat"], ["G10", "G23", "E07"])        # 3 satellites, 2 systems: no fix
    few = {k: np.asarray(v)[keep] for k, v in meas.items()}
    with pytest.raises(DataError, match="no epoch has a single-point solution"):
        observations_with_satellites(con, **few, source="few.ubx")
