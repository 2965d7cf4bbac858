"""The simulator's sky and raw GNSS: the moved walk constellation, noise-free measurements that give back the
geometry and the receiver clock, carrier arcs and slips, masked sections and the receiver's own fixes, RINEX
files that read back, and seeded noise with its configured sigma."""
from __future__ import annotations

import datetime as dt
import math

import numpy as np
import pyrtklib5 as rtk
import pytest

from skinav_graph.core.errors import ConfigError
from skinav_graph.core.settings import from_mapping
from skinav_graph.io.rinex_write import format_rinex_obs, write_rinex_nav
from skinav_graph.nav import satellites as S
from skinav_graph.nav.earth import LocalFrame
from skinav_graph.sim import RawGnssSettings, SimulationSettings, SkySettings, simulate, simulate_with_raw_truth
from skinav_graph.sim.constellation import (WALK_NAV, WALK_SITE_LAT_LON_H, WALK_SKY_GPST, gpst_unix, read_nav,
                                            run_constellation)
from skinav_graph.sim.raw_gnss import ClockJump, CycleSlip, ReceiverClockSettings, receiver_clock
from skinav_graph.sim.sky import MaskedSection, SlopeWall, dop, in_sector, los_n

pytestmark = pytest.mark.slow      # simulations and real recordings: seconds each

C = S.C_MPS
SHORT = dict(static_duration_s=60.0)
# Noise-free, with a requested slip, a requested clock step and a clock that crosses +0.5 ms (a u-blox 1 ms step)
EXACT = SimulationSettings(**SHORT, sensor_errors=False, sky=SkySettings(), raw_gnss=RawGnssSettings(
    half_cycle_s=2.0, cycle_slips=(CycleSlip(at_s=20.0, satellite="G10", cycles=-9),),
    clock=ReceiverClockSettings(initial_bias_s=0.4995e-3, initial_drift_sps=2e-7,
                                jumps=(ClockJump(at_s=40.0, step_ms=-1.0),))))
MASKED = SimulationSettings(**SHORT, sky=SkySettings(masked_sections=(
    MaskedSection(start_s=10.0, duration_s=15.0, keep_satellites=3),
    MaskedSection(start_s=30.0, duration_s=10.0, keep_satellites=5),
    MaskedSection(start_s=45.0, duration_s=5.0, keep_satellites=0))), raw_gnss=RawGnssSettings())


@pytest.fixture(scope="module")
def exact():
    return simulate_with_raw_truth("giant_slalom", seed=4, settings=EXACT)


@pytest.fixture(scope="module")
def noisy():
    return simulate_with_raw_truth("giant_slalom", seed=5, settings=SimulationSettings(
        **SHORT, sky=SkySettings(), raw_gnss=RawGnssSettings(rate_hz=5.0)))


@pytest.fixture(scope="module")
def masked():
    return simulate_with_raw_truth("giant_slalom", seed=6, settings=MASKED)


def _rx(nav, t_unix, e):
    g = rtk.gtime_t()
    g.time, g.sec = int(math.floor(t_unix)), t_unix - math.floor(t_unix)
    rs, dts, var = rtk.Arr1Ddouble(3), rtk.Arr1Ddouble(1), rtk.Arr1Ddouble(1)
    rtk.eph2pos(g, e, rs, dts, var)
    return np.array([rs[0], rs[1], rs[2]]), dts[0]


# ---- the constellation -------------------------------------------------------------------------------------
def test_moved_constellation_is_the_walks_turned_and_delayed_through_a_rinex_file(tmp_path):
    epoch = gpst_unix(dt.datetime(2026, 2, 15, 10, 0, 0))
    nav, move = run_constellation(epoch, 7.48)
    assert move.shift_s == epoch - gpst_unix(WALK_SKY_GPST)
    assert move.rotation_deg == pytest.approx(7.48 - WALK_SITE_LAT_LON_H[1])
    write_rinex_nav(tmp_path / "moved.nav", nav, move.comments(), date="20260215 100000")
    back = read_nav(tmp_path / "moved.nav")
    walk = read_nav(WALK_NAV)
    assert back.n == walk.n == 27
    a = math.radians(move.rotation_deg)
    Rz = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])
    t0 = gpst_unix(WALK_SKY_GPST)
    worst_m, worst_clock_s = 0.0, 0.0
    for i in range(walk.n):
        for dt_s in (-1800.0, 0.0, 3600.0):
            p0, c0 = _rx(walk.eph[i], t0 + dt_s, walk.eph[i])
            p1, c1 = _rx(back.eph[i], t0 + move.shift_s + dt_s, back.eph[i])
            worst_m = max(worst_m, float(np.linalg.norm(Rz @ p0 - p1)))
            worst_clock_s = max(worst_clock_s, abs(c1 - c0))
    assert worst_m < 1e-4 and worst_clock_s < 1e-15
    head = (tmp_path / "moved.nav").read_text().splitlines()[:8]
    assert any("SIMULATED" in ln and ln.endswith("COMMENT") for ln in head)


def test_the_run_sky_has_the_walk_satellites_high_enough():
    """Over the default origin at run time 0 the sky is the walk's seen from 6° further north: the 17 healthy
    satellites (E14 is flagged unhealthy in the walk's ephemerides) all above 10°."""
    epoch = gpst_unix(dt.datetime(2026, 2, 15, 10, 0, 0))
    nav, _ = run_constellation(epoch, 7.48)
    con = S.Constellation.from_nav(nav)
    site = LocalFrame(46.3, 7.48, 2200.0).ecef0_m
    sats = np.array(con.sats)
    st, _ = con.at_reception(np.full(len(sats), epoch), sats, site)
    el, _ = S.elevation_azimuth(site, np.where(st.ok[:, None], st.pos_ecef_m, site + 2e7))
    assert st.ok.sum() == 17 and "E14" not in sats[st.ok]
    assert (np.degrees(el[st.ok]) > 10.0).sum() >= 8
    assert (np.degrees(el[st.ok]) > 10.0).sum() == 17
    # the same sky as the walk's where the latitude is the walk's
    walk = S.Constellation.from_nav(read_nav(WALK_NAV))
    boulder = LocalFrame(*WALK_SITE_LAT_LON_H).ecef0_m
    here = LocalFrame(WALK_SITE_LAT_LON_H[0], 7.48, WALK_SITE_LAT_LON_H[2]).ecef0_m
    s0, _ = walk.at_reception(np.full(len(sats), gpst_unix(WALK_SKY_GPST)), sats, boulder)
    e0, a0 = S.elevation_azimuth(boulder, np.where(s0.ok[:, None], s0.pos_ecef_m, boulder + 2e7))
    s1, _ = con.at_reception(np.full(len(sats), epoch), sats, here)
    e1, a1 = S.elevation_azimuth(here, np.where(s1.ok[:, None], s1.pos_ecef_m, here + 2e7))
    np.testing.assert_allclose(e1[st.ok], e0[st.ok], atol=1e-7)
    np.testing.assert_allclose(np.angle(np.exp(1j * (a1 - a0)))[st.ok], 0.0, atol=1e-7)


# ---- noise-free measurements -------------------------------------------------------------------------------
def test_noise_free_pseudorange_is_range_plus_receiver_clock(exact):
    run, rt = exact
    o = run.gnss_raw
    ei = o.epoch_index
    rng = np.linalg.norm(o.sat_pos_ecef_m - rt.rcv_ecef_m, axis=1)
    isb = np.array([rt.inter_system_bias_m[s] for s in o.system])
    res = o.corrected_pseudorange_m - rng - C * rt.clock_bias_s[ei] - isb
    assert np.abs(res).max() < 1e-3
    # the clock crossed +0.5 ms (a 1 ms step back) and was stepped on request
    steps = rt.clock_steps
    assert [s["requested"] for s in steps].count(True) == 1 and [s["requested"] for s in steps].count(False) >= 1
    assert np.abs(rt.clock_bias_s).max() <= 0.5e-3
    jump = np.abs(np.diff(rt.clock_bias_s)).max()
    assert jump == pytest.approx(1e-3, abs=1e-6)
    assert set(rt.inter_system_bias_m) == {"G", "E", "C"} and rt.inter_system_bias_m["G"] == 0.0


def test_noise_free_range_rate_is_the_truth_velocity_projected(exact):
    """ρ̇ exact (light time, rotating frame) from the truth antenna velocity and the reader's satellite velocity."""
    run, rt = exact
    o = run.gnss_raw
    ei = o.epoch_index
    los = o.sat_pos_ecef_m - rt.rcv_ecef_m
    u = los / np.linalg.norm(los, axis=1)[:, None]
    p, vs = o.sat_pos_ecef_m, o.sat_vel_ecef_mps
    rho_dot = (np.einsum("ij,ij->i", u, vs - rt.rcv_vel_ecef_mps)
               / (1.0 + (np.einsum("ij,ij->i", u, vs) - S.OMEGA_IE_RADPS * (u[:, 0] * p[:, 1] - u[:, 1] * p[:, 0])) / C))
    res = o.corrected_range_rate_mps - C * rt.clock_drift_sps[ei] - rt.atmosphere_rate_mps - rho_dot
    assert np.abs(res).max() < 1e-3
    assert np.abs(rt.atmosphere_rate_mps).max() < 0.05                  # the atmosphere's rates: mm/s to cm/s
    assert np.linalg.norm(rt.rcv_vel_ecef_mps, axis=1).max() > 15.0      # the skier moves


def test_carrier_minus_pseudorange_is_constant_along_an_arc_and_jumps_at_a_slip(exact):
    run, rt = exact
    o = run.gnss_raw
    d = o.carrier_m - o.pseudorange_m + 2.0 * o.iono_m                   # = λ(N + h) without noise
    np.testing.assert_allclose(d, o.wavelength_m * rt.ambiguity_cycles, rtol=0, atol=1e-5)
    t_run = o.t_s - run.epoch_gpst_unix_s
    slip_t = run.motion_start_s + 20.0
    for sat in np.unique(o.sat):
        rows = np.flatnonzero((o.sat == sat) & ~o.slip)                 # flagged rows: arc starts, half cycles
        assert len(np.unique(rt.arc[rows])) == 1                         # open sky: one arc per satellite
        n = np.round(d[rows] / o.wavelength_m[rows] - np.round(d[rows[0]] / o.wavelength_m[rows[0]]))
        if sat == "G10":
            after = t_run[rows] >= slip_t - 1e-9
            assert (n[after] == -9).all() and (n[~after] == 0).all()
            np.testing.assert_allclose(np.diff(d[rows])[np.diff(after.astype(int)) == 0], 0.0, atol=1e-5)
            at = np.flatnonzero((o.sat == "G10") & (np.abs(t_run - slip_t) < 1e-9))
            assert o.slip[at].all() and (o.lock_s[at] == 0.0).all()
        else:
            np.testing.assert_allclose(d[rows], d[rows[0]], atol=1e-5)
    # the half cycle: flagged at the start of each arc, then resolved (removed)
    first = np.flatnonzero(o.lock_s == 0.0)
    assert o.slip[first].all()
    halves = np.abs(np.round(2 * rt.ambiguity_cycles) / 2 - np.round(rt.ambiguity_cycles)) == 0.5
    assert halves.any() and o.slip[halves].all()


def test_a_slip_on_a_satellite_not_tracked_or_unknown_is_refused():
    with pytest.raises(ConfigError, match="'G01' is not in the simulated constellation") as e:
        simulate("giant_slalom", seed=1, settings=SimulationSettings(**SHORT, raw_gnss=RawGnssSettings(
            cycle_slips=(CycleSlip(at_s=5.0, satellite="G01"),))))
    assert e.value.key_path == "raw_gnss.cycle_slips[0].satellite"


def test_receiver_clock_steps_and_statistics():
    t = np.arange(0.0, 600.0, 1.0)
    s = ReceiverClockSettings(initial_bias_s=0.0, initial_drift_sps=0.0, millisecond_jumps=False)
    ends = np.array([receiver_clock(t, s, 0.0, np.random.default_rng(i))[0][-1] for i in range(400)])
    # random walk FM dominates over 600 s: var(bias) = q1 T + q2 T³/3
    q1, q2 = s.h0 / 2, 2 * np.pi**2 * s.h_minus2
    want = math.sqrt(q1 * 600 + q2 * 600**3 / 3)
    assert np.std(ends) == pytest.approx(want, rel=0.15)
    b, _, steps = receiver_clock(t, ReceiverClockSettings(initial_bias_s=0.4e-3, initial_drift_sps=1e-6, h0=0.0,
                                                          h_minus2=0.0), 0.0, np.random.default_rng(0))
    assert np.abs(b).max() <= 0.5e-3 and len(steps) == 1 and steps[0]["step_s"] == -1e-3
    assert steps[0]["t_s"] == pytest.approx(100.0, abs=1.0)


# ---- the sky along the course -----------------------------------------------------------------------------
def test_masked_sections_keep_exactly_the_k_highest_and_the_receiver_fix_follows(masked):
    run, rt = masked
    o = run.gnss_raw
    counts = rt.tracked.sum(axis=1)
    el = np.full(rt.tracked.shape, np.nan)
    el[o.epoch_index, [rt.sats.index(s) for s in o.sat]] = o.elevation_rad
    for i, k in enumerate((3, 5, 0)):
        inside = rt.section == i
        assert inside.sum() == (15, 10, 5)[i] and (counts[inside] == k).all()
    open_ = rt.section < 0
    assert (counts[open_] == 17).all()
    # the kept satellites are the highest of the open sky's at that epoch
    ref = simulate_with_raw_truth("giant_slalom", seed=6, settings=SimulationSettings(
        **SHORT, sky=SkySettings(), raw_gnss=RawGnssSettings()))[0].gnss_raw
    ref_el = np.full(rt.tracked.shape, np.nan)
    ref_el[ref.epoch_index, [rt.sats.index(s) for s in ref.sat]] = ref.elevation_rad
    for e in np.flatnonzero(rt.section == 0):
        kept = np.flatnonzero(rt.tracked[e])
        best = np.argsort(-np.nan_to_num(ref_el[e], nan=-9.0))[:3]
        assert set(kept) == set(best)
    # epochs of the raw record: none in the k = 0 section, k rows elsewhere in the sections
    t_obs = o.t_s - run.epoch_gpst_unix_s
    ms = run.motion_start_s
    assert not ((t_obs >= ms + 45.0 - 1e-9) & (t_obs < ms + 50.0 - 1e-9)).any()
    # the receiver's own fixes: none below 4 satellites, degraded (larger sigma) with 5, num_sats set
    g = run.gnss
    tg = g.t_s
    in3 = (tg >= ms + 10.0 - 1e-9) & (tg < ms + 25.0 - 1e-9)
    in5 = (tg >= ms + 30.0 - 1e-9) & (tg < ms + 40.0 - 1e-9)
    in0 = (tg >= ms + 45.0 - 1e-9) & (tg < ms + 50.0 - 1e-9)
    assert not in3.any() and not in0.any()
    assert in5.sum() == 10 and (g.num_sats[in5] == 5).all() and (g.num_sats[~in5] == 17).all()
    assert (g.sigma_pos_n[in5] > g.sigma_pos_n[~in5][0] * 1.05).all()
    assert run.metadata["faults"]["sky"]["fixes"]["missing"] == 20
    secs = run.metadata["faults"]["sky"]["masked_sections"]
    assert [s["fixes_missing"] for s in secs] == [15, 0, 5]
    # a new arc (new ambiguity, flagged) after the section for the satellites it hid
    first_after = np.flatnonzero(np.isclose(t_obs, ms + 25.0))
    lost = [s for s in o.sat[first_after] if s not in set(o.sat[np.isclose(t_obs, ms + 24.0)])]
    assert lost and all(o.slip[first_after][o.sat[first_after] == s].all() for s in lost)


def test_slope_wall_hides_its_sector_below_its_elevation():
    wall = SlopeWall(azimuth_from_deg=30.0, azimuth_to_deg=150.0, elevation_deg=40.0)
    run, rt = simulate_with_raw_truth("giant_slalom", seed=7, settings=SimulationSettings(
        **SHORT, sensor_errors=False, sky=SkySettings(walls=(wall,)), raw_gnss=RawGnssSettings()))
    o = run.gnss_raw
    rel = np.mod(o.azimuth_rad - math.radians(run.metadata["settings"]["fall_line_heading_deg"]), 2 * np.pi)
    in_sec = (rel >= math.radians(30.0)) & (rel <= math.radians(150.0))
    assert not (in_sec & (o.elevation_rad < math.radians(40.0))).any()
    assert (in_sec & (o.elevation_rad >= math.radians(40.0))).any()
    assert rt.tracked.sum(axis=1).min() < 17
    assert in_sector(np.radians([350.0, 10.0, 25.0]), math.radians(340.0), math.radians(380.0)).tolist() == \
        [True, True, False]


def test_dop_of_a_known_geometry():
    el = np.radians([90.0, 30.0, 30.0, 30.0, 30.0])
    az = np.radians([0.0, 0.0, 90.0, 180.0, 270.0])
    h, v, p = dop(los_n(el, az))
    # symmetric: HDOP² = 2/(4 cos² 30°/2) ... from the normal matrix by hand
    G = np.column_stack([-los_n(el, az), np.ones(5)])
    Q = np.linalg.inv(G.T @ G)
    assert h == pytest.approx(math.sqrt(Q[0, 0] + Q[1, 1])) and v == pytest.approx(math.sqrt(Q[2, 2]))
    assert dop(los_n(el[:3], az[:3]))[0] == math.inf


def test_overlapping_sections_and_sections_outside_the_recording_are_refused():
    two = (MaskedSection(start_s=10.0, duration_s=10.0, keep_satellites=2),
           MaskedSection(start_s=15.0, duration_s=10.0, keep_satellites=2))
    with pytest.raises(ConfigError, match="overlaps section 0") as e:
        simulate("giant_slalom", seed=1, settings=SimulationSettings(**SHORT, sky=SkySettings(masked_sections=two)))
    assert e.value.key_path == "sky.masked_sections[1]"
    with pytest.raises(ConfigError, match="outside the recording"):
        simulate("giant_slalom", seed=1, settings=SimulationSettings(**SHORT, sky=SkySettings(
            masked_sections=(MaskedSection(start_s=500.0, keep_satellites=2),))))


def test_off_by_default_and_settings_from_a_mapping():
    run = simulate("giant_slalom", seed=1, settings=SimulationSettings(**SHORT))
    assert run.gnss_raw is None and run.gnss.num_sats is None
    assert "sky" not in run.metadata["settings"] and "raw_gnss" not in run.metadata["settings"]
    s = from_mapping(SimulationSettings, {"sky": {"masked_sections": [
        {"start_s": 20, "duration_s": 15, "keep_satellites": 3, "relative_to": "motion_start"}]}, "raw_gnss": {}})
    assert s.sky.masked_sections[0].keep_satellites == 3 and s.raw_gnss == RawGnssSettings()
    with pytest.raises(ConfigError, match="keep_satellites") as e:
        from_mapping(SimulationSettings, {"sky": {"masked_sections": [{"start_s": 1, "keep_satellites": -1}]}})
    assert e.value.key_path == "sky.masked_sections[0].keep_satellites"


# ---- noise ----------------------------------------------------------------------------------------------
def test_seeded_noise_matches_its_configured_sigmas(noisy):
    run, rt = noisy
    o = run.gnss_raw
    s = RawGnssSettings()
    ei = o.epoch_index
    rng = np.linalg.norm(o.sat_pos_ecef_m - rt.rcv_ecef_m, axis=1)
    isb = np.array([rt.inter_system_bias_m[x] for x in o.system])
    res = o.corrected_pseudorange_m - rng - C * rt.clock_bias_s[ei] - isb
    # the residual is exactly the sum of the error sources the simulator reports
    np.testing.assert_allclose(res, rt.pseudorange_noise_m + rt.multipath_m + rt.iono_error_m + rt.tropo_error_m
                               + rt.ephemeris_range_error_m, atol=1e-3)
    factor = rt.pseudorange_sigma_m / s.pseudorange_sigma_m              # C/N0 scaling of each row
    np.testing.assert_allclose(factor, 10 ** ((s.cn0_reference_dbhz - o.cn0_dbhz) / 20), rtol=1e-9)
    assert np.std(rt.pseudorange_noise_m / rt.pseudorange_sigma_m) == pytest.approx(1.0, rel=0.10)
    assert np.std(rt.multipath_m / (s.multipath_sigma_m * factor)) == pytest.approx(1.0, rel=0.10)
    # Doppler and carrier noise: residuals about the noise-free parts
    d_amb = o.carrier_m - o.pseudorange_m + 2 * (o.iono_m + rt.iono_error_m) - o.wavelength_m * rt.ambiguity_cycles
    # the carrier's multipath is the pseudorange's reflections at the carrier's σ
    carrier_noise = d_amb + rt.pseudorange_noise_m + rt.multipath_m * (1.0 - s.carrier_multipath_sigma_m
                                                                        / s.multipath_sigma_m)
    assert np.std(carrier_noise / (s.carrier_sigma_m * factor)) == pytest.approx(1.0, rel=0.10)
    rr_noise = (o.corrected_range_rate_mps - C * rt.clock_drift_sps[ei] - rt.atmosphere_rate_mps - rt.range_rate_mps)
    assert np.std(rr_noise / (s.doppler_sigma_mps * factor)) == pytest.approx(1.0, rel=0.10)
    # the satellites' orbit and clock errors: constant per satellite, of the size of the broadcast URA
    per_sat = [np.ptp(rt.ephemeris_range_error_m[o.sat == x]) for x in np.unique(o.sat)]
    assert max(per_sat) < 0.5 and np.abs(rt.ephemeris_range_error_m).max() > 0.1
    assert 20.0 < o.cn0_dbhz.min() and o.cn0_dbhz.max() < 52.0


def test_same_seed_same_measurements(noisy):
    run, _ = noisy
    again = simulate("giant_slalom", seed=5, settings=SimulationSettings(
        **SHORT, sky=SkySettings(), raw_gnss=RawGnssSettings(rate_hz=5.0)))
    np.testing.assert_array_equal(again.gnss_raw.pseudorange_m, run.gnss_raw.pseudorange_m)
    np.testing.assert_array_equal(again.gnss_raw.carrier_m, run.gnss_raw.carrier_m)


# ---- RINEX ----------------------------------------------------------------------------------------------
def test_rinex_observation_file_reads_back_within_its_precision(exact, tmp_path):
    """RTKLIB's own RINEX reader (pyrtklib5 readrnx) gets the rows back: pseudorange to 1 mm, carrier to 0.001
    cycle, Doppler to 0.001 Hz, C/N0 to 0.001 dB-Hz, the loss-of-lock and half-cycle flags."""
    run, _ = exact
    o = run.gnss_raw
    path = tmp_path / "raw.obs"
    path.write_text(format_rinex_obs(o, approx_ecef_m=run.frame.ecef0_m), encoding="ascii")
    obs, nav, sta = rtk.obs_t(), rtk.nav_t(), rtk.sta_t()
    assert rtk.readrnx(str(path), 0, "", obs, nav, sta) == 1
    assert obs.n == len(o)
    rows = {}
    for i in range(obs.n):
        d = obs.data[i]
        rows[(round(d.time.time + d.time.sec, 3), S.sat_id(d.sat))] = (d.P[0], d.L[0], d.D[0], d.SNR[0], d.LLI[0])
    got = np.array([rows[(round(t, 3), s)] for t, s in zip(o.t_s.tolist(), o.sat.tolist())])
    np.testing.assert_allclose(got[:, 0], o.pseudorange_m, atol=5.0001e-4, rtol=0)
    np.testing.assert_allclose(got[:, 1], o.cycles, atol=5.0001e-4, rtol=0)
    np.testing.assert_allclose(got[:, 2], -o.range_rate_mps / o.wavelength_m, atol=1e-3, rtol=0)  # float32 inside
    np.testing.assert_allclose(got[:, 3], o.cn0_dbhz, atol=1e-3, rtol=0)
    lli = got[:, 4].astype(int)
    assert ((lli != 0) == o.slip).all()
    assert ((lli & 1) != 0).sum() == (o.slip & (o.lock_s == 0)).sum() and ((lli & 2) != 0).any()


def test_the_run_folder_rinex_pair_reads_back_through_the_raw_reader(exact, tmp_path):
    """io.raw_gnss.load_rinex (the reader a user's RINEX goes through: RTKLIB decoding, receiver located by its
    single-point solutions) gives the simulated rows back: the measurements within the file's precision, the
    satellite side and corrections to millimetres, the receiver and its clock from the noise-free pseudoranges."""
    from skinav_graph.app.loader import RAW_NAV_FILE, RAW_OBS_FILE, write_run_folder
    from skinav_graph.io.raw_gnss import load_rinex
    run, rt = exact
    o = run.gnss_raw
    write_run_folder(tmp_path / "run", run, command="test")
    back = load_rinex(tmp_path / "run" / RAW_OBS_FILE, [tmp_path / "run" / RAW_NAV_FILE])
    b = back.observations
    assert len(b) == len(o)
    np.testing.assert_array_equal(b.t_s, o.t_s)
    np.testing.assert_array_equal(b.sat, o.sat)
    np.testing.assert_array_equal(b.signal, o.signal)
    np.testing.assert_array_equal(b.slip, o.slip)
    np.testing.assert_allclose(b.pseudorange_m, o.pseudorange_m, atol=5.0001e-4, rtol=0)
    np.testing.assert_allclose(b.cycles, o.cycles, atol=5.0001e-4, rtol=0)
    np.testing.assert_allclose(b.range_rate_mps, o.range_rate_mps, atol=1e-3 * 0.2, rtol=0)
    np.testing.assert_allclose(b.cn0_dbhz, o.cn0_dbhz, atol=1e-3, rtol=0)
    np.testing.assert_allclose(b.wavelength_m, o.wavelength_m, rtol=1e-12)
    np.testing.assert_allclose(b.sat_pos_ecef_m, o.sat_pos_ecef_m, atol=2e-3, rtol=0)
    np.testing.assert_allclose(b.sat_clock_s * C, o.sat_clock_s * C, atol=1e-3, rtol=0)
    np.testing.assert_allclose(b.iono_m, o.iono_m, atol=2e-3, rtol=0)
    np.testing.assert_allclose(b.tropo_m, o.tropo_m, atol=2e-3, rtol=0)
    # the reader's single-point solution finds the simulated antenna and clock
    t_ep, start, _ = b.epochs()
    spp = back.spp
    assert spp.ok.all()
    assert np.linalg.norm(spp.pos_ecef_m - rt.rcv_ecef_m[start], axis=1).max() < 0.02
    np.testing.assert_allclose(spp.receiver_clock_s(), rt.clock_bias_s, atol=1e-10, rtol=0)


@pytest.mark.slow
def test_simulate_command_with_sky_and_raw_settings_writes_a_loadable_folder(tmp_path):
    from skinav_graph.app.config import load_config
    from skinav_graph.app.loader import load_run
    from skinav_graph.cli import main
    settings = tmp_path / "sky.yaml"
    settings.write_text("static_duration_s: 60\n"
                        "sky:\n  masked_sections:\n"
                        "    - {start_s: 20, duration_s: 15, keep_satellites: 2, relative_to: motion_start}\n"
                        "raw_gnss: {rate_hz: 2}\n", encoding="utf-8")
    out = tmp_path / "run"
    assert main(["simulate", "--scenario", "giant_slalom", "--seed", "2", "--settings", str(settings), "--out",
                 str(out), "--quiet"]) == 0
    assert {"gnss.csv", "gnss_raw.obs", "gnss_raw.nav", "run.yaml"} <= {p.name for p in out.iterdir()}
    cfg = load_config(out / "run.yaml")
    run = load_run(cfg, out / "run.yaml")
    ms = run.motion_start_s
    inside = (run.gnss.t_s >= ms + 20 - 1e-9) & (run.gnss.t_s < ms + 35 - 1e-9)
    assert not inside.any() and len(run.gnss) > 100                  # the receiver made no fix with 2 satellites
    assert cfg.metadata["raw_gnss"]["files"] == {"obs": "gnss_raw.obs", "nav": "gnss_raw.nav"}
    from skinav_graph.io.raw_gnss import load_rinex
    raw = load_rinex(out / "gnss_raw.obs", [out / "gnss_raw.nav"]).observations
    t = raw.t_s - run.epoch_gpst_unix_s
    sec = (t >= ms + 20 - 1e-9) & (t < ms + 35 - 1e-9)
    assert (raw.satellites_per_epoch()[np.unique(raw.epoch_index[sec])] == 2).all()
    assert raw.n_epochs == int(run.imu.t_s[-1] * 2) + 1
