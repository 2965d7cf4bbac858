"""Turn cycles and per-turn / per-section quantities on paths with known answers; σ by sampling."""
import numpy as np
import pytest

from skinav_graph.data.samples import Gates, Trajectory
from skinav_graph.core.errors import ConfigError, DataError
from skinav_graph.evaluate.course import STANDARD_GRAVITY_MPS2
from skinav_graph.evaluate.turns import QUANTITY_KEYS, TurnSettings, analyse_course, error_draws

Q_LEVEL = [1.0, 0.0, 0.0, 0.0]


def weave(v=15.0, amp_deg=25.0, period_s=3.2, t_end=20.0, rate=200.0, slope_rate=0.0, straight=None, cov=None):
    """Constant speed v, heading ψ = A sin(2π t / P) (north-bound weave); optionally a straight from
    straight[0] to straight[1] s (ψ frozen at 0) and a constant descent rate."""
    t = np.arange(0.0, t_end, 1.0 / rate)
    w = 2 * np.pi / period_s
    psi = np.radians(amp_deg) * np.sin(w * t)
    if straight is not None:      # s0 must be at ψ = 0 (a multiple of P/2); the weave restarts at s1
        s0, s1 = straight
        psi = np.where(t < s0, psi, np.where(t < s1, 0.0, np.radians(amp_deg) * np.sin(w * (t - s1))))
    vh = np.sqrt(v ** 2 - slope_rate ** 2)
    vel = np.column_stack([vh * np.cos(psi), vh * np.sin(psi), np.full_like(t, slope_rate)])
    pos = np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (vel[1:] + vel[:-1]) / rate, axis=0)])
    c = None if cov is None else np.broadcast_to(cov, (len(t), 9, 9))
    return Trajectory(t, pos, vel, np.tile(Q_LEVEL, (len(t), 1)), c)


def test_weave_turns_have_the_known_cuts_and_quantities():
    v, amp, P = 15.0, 25.0, 3.2
    a = analyse_course(weave(v, amp, P), settings=TurnSettings(smooth_s=0.0, sigma_draws=0))
    # κ = ψ'/v changes sign where cos(ωt) = 0: t = P/4 + k P/2; cycles between consecutive cuts
    cuts = P / 4 + np.arange(12) * P / 2
    cuts = cuts[cuts < 20.0 - 0.05]
    T = a.turns
    assert len(T) == len(cuts) - 1
    np.testing.assert_allclose(T.t_start_s, cuts[:-1], atol=2e-3)
    np.testing.assert_allclose(T.values["time_s"], P / 2, atol=3e-3)
    # the first cycle starts where ψ' turns negative: a left turn, then alternating
    assert list(T.direction[:3]) == [-1, 1, -1] and T.labels[0] == "T01 L" and T.labels[1] == "T02 R"
    w = 2 * np.pi / P
    r_min = v / (np.radians(amp) * w)
    np.testing.assert_allclose(T.values["min_radius_m"], r_min, rtol=2e-3)
    np.testing.assert_allclose(T.apex_t_s, T.t_start_s + P / 4, atol=0.01)     # turning hardest mid-cycle
    lat = v ** 2 / r_min / STANDARD_GRAVITY_MPS2
    np.testing.assert_allclose(T.values["peak_g_load"], np.hypot(1.0, lat), rtol=1e-3)
    np.testing.assert_allclose(T.values["peak_lean_deg"], np.degrees(np.arctan(lat)), rtol=1e-3)
    for k in ("entry_speed_mps", "exit_speed_mps", "min_speed_mps", "max_speed_mps"):
        np.testing.assert_allclose(T.values[k], v, rtol=1e-6)
    np.testing.assert_allclose(T.values["path_length_m"], v * P / 2, rtol=1e-3)
    np.testing.assert_allclose(T.values["energy_change_jpkg"], 0.0, atol=1e-6)       # flat, constant speed
    # turning while R < 30 m ⇔ |cos ωt| > v / (30 A ω): its share of a half period
    share = 2 * np.arccos(v / (30.0 * np.radians(amp) * w)) / np.pi
    np.testing.assert_allclose(T.values["turning_s"], share * P / 2, atol=0.01)
    np.testing.assert_allclose(T.values["turning_s"] + T.values["straight_s"], T.values["time_s"])
    assert T.sigma is None                                                            # no covariance


def test_descent_energy_and_rate():
    # 1.5 m/s down at constant speed: e = g h + v²/2 falls by g·1.5 per second
    a = analyse_course(weave(slope_rate=1.5), settings=TurnSettings(sigma_draws=0))
    np.testing.assert_allclose(a.turns.values["energy_change_jpkg"], -STANDARD_GRAVITY_MPS2 * 1.5 * 1.6, rtol=2e-3)
    np.testing.assert_allclose(a.turns.values["energy_rate_wpkg"], -STANDARD_GRAVITY_MPS2 * 1.5, rtol=2e-3)


def test_a_straight_between_turns_is_cut_in_its_middle_and_noise_makes_no_turn():
    # a left turn runs into a 4 s straight at ψ = 0 (from 4.8 s, where ψ = 0), then a right turn starts
    tr = weave(t_end=12.0, straight=(4.8, 8.8))
    rng = np.random.default_rng(2)
    noisy = Trajectory(tr.t_s, tr.pos_n, tr.vel_n + rng.normal(0, 0.01, tr.vel_n.shape), tr.quat_nb_wxyz)
    for traj in (tr, noisy):
        T = analyse_course(traj, settings=TurnSettings(sigma_draws=0)).turns
        k = int(np.argmax(T.values["time_s"]))
        # the straight is shared half and half by the turn before and the one after
        assert T.t_end_s[k] == pytest.approx(6.8, abs=0.05) or T.t_start_s[k] == pytest.approx(6.8, abs=0.05)
        assert len(T) == 5


def test_sections_and_run_time_between_gates():
    tr = weave(t_end=20.0)
    # gate lines across the mean (northward) course at known along-track positions
    t_g = np.array([2.0, 5.0, 9.0, 15.0])
    k = np.searchsorted(tr.t_s, t_g)
    gates = Gates(("A", "B", "C", "D"), np.column_stack([tr.pos_n[k, 0], np.full(4, 0.0), np.zeros(4)]))
    a = analyse_course(tr, gates, settings=TurnSettings(sigma_draws=0))
    S = a.sections
    assert S.labels == ("A–B", "B–C", "C–D")
    np.testing.assert_allclose(S.values["time_s"], np.diff(t_g), atol=0.01)
    assert a.run_time_s == pytest.approx(13.0, abs=0.01) and a.run_time_from == "A → D"
    np.testing.assert_allclose(S.values["entry_speed_mps"], 15.0, rtol=1e-6)
    assert a.top_speed_mps == pytest.approx(15.0)
    d = a.to_dict()
    assert d["sections"]["rows"][1]["label"] == "B–C" and "sigma_time_s" not in d["sections"]["rows"][1]
    assert set(QUANTITY_KEYS) <= set(d["turns"]["rows"][0])


@pytest.mark.slow
def test_sigma_by_sampling_follows_the_covariance():
    sv, sp = 0.05, 0.2
    cov = np.diag([sp ** 2] * 3 + [sv ** 2] * 3 + [1e-6] * 3)
    tr = weave(cov=cov, rate=100.0)
    s = TurnSettings(sigma_draws=200, seed=3)
    a = analyse_course(tr, settings=s)
    b = analyse_course(tr, settings=TurnSettings(sigma_draws=0))
    for k in QUANTITY_KEYS:        # the estimate itself is not moved by the draws
        np.testing.assert_array_equal(a.turns.values[k], b.turns.values[k])
    # a speed at one time: σ of the velocity along the direction of travel
    np.testing.assert_allclose(np.median(a.turns.sigma["entry_speed_mps"]), sv, rtol=0.2)
    # energy at a point: g σ_h and v σ_v; over a 1.6 s turn the slow height error mostly cancels
    assert 0.0 < np.median(a.turns.sigma["energy_change_jpkg"]) < np.hypot(STANDARD_GRAVITY_MPS2 * sp, 15 * sv) * 2
    again = analyse_course(tr, settings=s)                   # seeded
    np.testing.assert_array_equal(a.turns.sigma["time_s"], again.turns.sigma["time_s"])
    pos, vel = error_draws(tr, TurnSettings(sigma_draws=400, seed=1))
    d = vel[1:] - tr.vel_n
    np.testing.assert_allclose(d.std(axis=(0, 1)), sv, rtol=0.1)
    lag = int(round(1.0 / 0.01))                         # correlation e^-1 after the 1 s correlation time
    r = np.mean(d[:, lag:, 0] * d[:, :-lag, 0]) / sv ** 2
    assert r == pytest.approx(np.exp(-1.0), abs=0.08)


def test_too_short_a_window_and_inconsistent_radii_are_refused():
    with pytest.raises(DataError, match="at least 10 samples"):
        analyse_course(weave(), window_s=(1.0, 1.02))
    with pytest.raises(ConfigError, match="evaluation.turns.switch_radius_m.*above transition_radius_m"):
        analyse_course(weave(), settings=TurnSettings(switch_radius_m=2000.0, transition_radius_m=1000.0))
