"""EKF + RTS on simulated giant-slalom runs: exactness, consistency, gating, outages, magnetometer off."""
import dataclasses
import math

import numpy as np
import pytest

from skinav_graph.data.samples import OutageWindow, apply_outages
from skinav_graph.solvers.ekf import EkfSettings
from skinav_graph.solvers.ekf import solve as ekf_solve
from skinav_graph.core.errors import ConfigError
from skinav_graph.problem.settings import ModelSettings
from skinav_graph.problem.problem import prepare_problem
from skinav_graph.nav.rotations import attitude_error_n
from skinav_graph.core.settings import from_mapping
from skinav_graph.sim import SimulationSettings, simulate
from skinav_graph.sim.faults import MagFieldOffset

from helpers.synthetic_runs import constant_attitude_run

SEEDS = (1, 2, 3)


def solve(run, settings=EkfSettings(), model: dict | None = None, progress=None):
    """ekf_rts on ``run`` with the shared models (``model``: overrides as in run.yaml's model: section)."""
    return ekf_solve(prepare_problem(run, from_mapping(ModelSettings, model or {})), settings, progress)


def _motion(run):
    t = run.reference.t_s
    return (t >= run.motion_start_s) & (t <= run.motion_end_s)


def _errors(run, traj):
    ref = run.reference
    return np.hstack([traj.pos_n - ref.pos_n, traj.vel_n - ref.vel_n, attitude_error_n(traj.R_nb, ref.R_nb)])


@pytest.fixture(scope="module")
def noisy():
    out = []
    for seed in SEEDS:
        # WMM as the true field: these check the modelled errors; the simulator's default true field is off WMM by
        # the WMM error model, which the EKF does not model yet (issue 12, item 2)
        run = simulate("giant_slalom", seed=seed, settings=SimulationSettings(mag_field_offset=MagFieldOffset()))
        out.append((run, solve(run)))
    return out


def test_noise_free_run_recovers_the_truth():
    run = simulate("giant_slalom", seed=1, settings=SimulationSettings(sensor_errors=False))
    res = solve(run)
    assert set(res.solutions) == {"ekf_forward", "ekf_rts"} and res.final == "ekf_rts"
    m = _motion(run)
    for name, traj in res.solutions.items():
        assert np.array_equal(traj.t_s, run.imu.t_s)
        e = np.abs(_errors(run, traj)[m]).max(axis=0)
        # measured: ~0.2 mm, 0.2 mm/s, 1e-4 deg; the bounds leave room for the approximations of Φ
        assert e[:3].max() < 2e-3 and e[3:6].max() < 2e-3 and np.degrees(e[6:]).max() < 2e-3, (name, e)
        assert np.abs(traj.accel_bias_b[m] - run.reference.accel_bias_b[m]).max() < 1e-3
        assert np.abs(traj.gyro_bias_b[m] - run.reference.gyro_bias_b[m]).max() < 1e-5
    assert res.stats.alignment_method == "static_mag"
    counts = res.measurement_counts()
    assert counts["gnss_pos"]["rejected"] == 0 and counts["mag"]["rejected"] == 0


def test_noisy_runs_are_consistent_and_smoothing_helps(noisy):
    """Pooled over seeds 1-3: RMS(error/σ) of each of the 9 components (pos N,E,D, vel N,E,D, φ_n N,E,D —
    attitude as the n-frame error angle of the cov_nav convention) in [0.5, 1.5], for the smoother and the
    forward filter; the smoother's RMS error below the forward filter's in every component.

    Pooled because the GNSS position error is a Gauss–Markov process with τ = 30 s: a 60 s run holds only
    two or three independent realisations of it, so one run's RMS(error/σ) scatters by ±40 %."""
    z2 = {"ekf_forward": [], "ekf_rts": []}
    se = {"ekf_forward": [], "ekf_rts": []}
    for run, res in noisy:
        m = _motion(run)
        for name, traj in res.solutions.items():
            e = _errors(run, traj)[m]
            z2[name].append((e / traj.sigma_nav[m]) ** 2)
            se[name].append(e**2)
    z = {k: np.sqrt(np.concatenate(v).mean(axis=0)) for k, v in z2.items()}
    rms = {k: np.sqrt(np.concatenate(v).mean(axis=0)) for k, v in se.items()}
    print("RMS(e/σ) rts", np.round(z["ekf_rts"], 2), "forward", np.round(z["ekf_forward"], 2))
    for name in z:
        assert np.all((z[name] > 0.5) & (z[name] < 1.5)), (name, z[name])
    assert np.all(rms["ekf_rts"] < rms["ekf_forward"]), (rms["ekf_rts"], rms["ekf_forward"])
    # accuracy at the paper's level or better (its Table 4: 0.27/0.23/0.51 m, 0.19/0.17/0.24 m/s, 2.5-3.2°)
    assert np.all(rms["ekf_rts"][:3] < 0.5) and np.all(rms["ekf_rts"][3:6] < 0.1)
    assert np.all(np.degrees(rms["ekf_rts"][6:]) < 0.5)


def test_gnss_innovations_match_their_predicted_covariance(noisy):
    for run, res in noisy:
        for kind in ("gnss_pos", "gnss_vel"):
            inn = res.innovations_of(kind)
            assert len(inn) >= len(run.gnss) - 1 and inn.accepted.all()
            # mean NIS of a 3-dof innovation: 3; with the GM error modelled the epochs are correlated, so the
            # bounds are wider than the 99 % chi-square bounds of independent epochs ([2.6, 3.4] here)
            assert 2.2 < inn.nis.mean() < 3.8, (kind, inn.nis.mean())
            assert np.allclose(inn.residual.shape, (len(inn), 3))
        mag = res.innovations_of("mag")
        # below 3 by design: the fast-disturbance state covers anomaly fringes absent most of the time
        assert 0.5 < mag.nis[mag.accepted].mean() < 3.5
        assert res.innovations_of("zupt") is not None and len(res.innovations_of("zupt")) > 300   # 2 Hz over 160 s
        assert res.stats.alignment_method == "static_mag"


def test_gating_rejects_an_injected_outlier_and_records_it(noisy):
    run, res = noisy[0]
    g = run.gnss
    k = int(np.searchsorted(g.t_s, run.motion_start_s + 25.0))
    pos = run.gnss_pos_n.copy()
    pos[k, 0] += 30.0
    lat, lon, h = run.frame.to_geodetic(pos)
    bad = dataclasses.replace(g, lat_deg=lat, lon_deg=lon, height_m=h)
    res_bad = solve(run.replace(gnss=bad))
    inn = res_bad.innovations_of("gnss_pos")
    i = int(np.argmin(np.abs(inn.t_s - g.t_s[k])))
    assert not inn.accepted[i] and inn.residual[i, 0] > 29.0 and inn.nis[i] > 1000
    assert inn.accepted.sum() == len(inn) - 1
    assert res_bad.measurement_counts()["gnss_pos"]["rejected"] == 1
    # the velocity of that fix is untouched and still used; the solution is the same as without the outlier
    d = np.abs(res_bad.trajectory.pos_n - res.trajectory.pos_n).max()
    assert d < 0.05, d


def test_ten_second_outage_after_the_start(noisy):
    run, res = noisy[0]
    t0 = run.motion_start_s + 10.0
    window = OutageWindow(t0, t0 + 10.0)
    kept, withheld = apply_outages(run.gnss, (window,))
    res_out = solve(run.replace(gnss=kept, outages=(window,), gnss_withheld=withheld))
    t = run.reference.t_s
    inside = window.contains(t)
    e_rts = _errors(run, res_out.solutions["ekf_rts"])
    e_fwd = _errors(run, res_out.solutions["ekf_forward"])
    max_rts = np.abs(e_rts[inside, :3]).max()
    max_fwd = np.abs(e_fwd[inside, :3]).max()
    print(f"10 s outage: max position error forward {max_fwd:.2f} m, rts {max_rts:.2f} m")
    assert max_rts < 1.0 and max_rts < max_fwd
    fwd = res_out.solutions["ekf_forward"]
    sig = fwd.sigma_nav[inside, :3]
    assert np.all(sig[-1] > 1.5 * sig[0])                     # the forward sigma grows through the gap
    # one sample of errors correlated over the whole gap (seed 1 enters it with a 2σ vertical velocity error:
    # 2.8σ in height at its end with WMM taken as exact, 4.3σ with the local field estimated; pooled over 8 seeds
    # the forward filter's RMS(error/σ) is 0.9–1.2 in every component either way)
    assert np.all(np.abs(e_fwd[inside, :3][-1]) < 4.5 * sig[-1]), (e_fwd[inside, :3][-1], sig[-1])
    z = np.sqrt(((e_rts[inside] / res_out.solutions["ekf_rts"].sigma_nav[inside]) ** 2).mean(axis=0))
    assert np.all(z[:6] < 2.0), z


def test_magnetometer_off(noisy):
    run, res = noisy[0]
    for variant in (run.replace(mag=None, mag_model=None, mag_calibration=None),):
        r = solve(variant)
        assert r.stats.magnetometer == "no magnetometer" and r.innovations_of("mag") is None
        m = _motion(run)
        e = _errors(run, r.trajectory)[m]
        z = np.sqrt(((e / r.trajectory.sigma_nav[m]) ** 2).mean(axis=0))
        assert np.degrees(np.sqrt((e[:, 6:] ** 2).mean(axis=0))).max() < 0.5
        assert np.all(z < 1.8), z
    # without any magnetometer the heading comes from the GNSS course
    assert r.stats.alignment_method == "static_course"


def test_alignment_in_motion_propagates_back_to_the_first_sample():
    """No static phase: the initial state is at the first GNSS epoch faster than 1.5 m/s, the samples before
    it come from the strapdown run backwards from the (smoothed) initial state."""
    c = math.radians(30.0)
    a = np.array([math.cos(c), math.sin(c), 0.05])
    run, tr = constant_attitude_run(rpy_deg=(3.0, -4.0, 30.0), with_mag=False, static_s=0.0, accel_s=20.0,
                                    accel_n=a, v0_n=0.8 * a / np.linalg.norm(a[:2]))
    res = solve(run)
    assert res.stats.alignment_method == "gnss_course" and res.stats.details["pre_alignment_samples"] == 100
    for traj in res.solutions.values():
        assert len(traj) == len(run.imu)
        dp = np.abs(traj.pos_n - tr["pos_n"]).max()
        dv = np.abs(traj.vel_n - tr["vel_n"]).max()
        da = np.degrees(np.abs(attitude_error_n(traj.R_nb, np.broadcast_to(tr["R_nb"], traj.R_nb.shape))).max())
        assert dp < 0.02 and dv < 0.01 and da < 0.1, (dp, dv, da)
        s = traj.sigma_nav
        assert np.all(np.isfinite(s)) and s[0, 0] >= s[100, 0]      # sigma grows backwards from the start


def test_settings_are_validated():
    with pytest.raises(ConfigError, match="did you mean 'covariance_interval_s'"):
        from_mapping(EkfSettings, {"covariance_interval": 0.2}, key_path="solve.ekf")
    with pytest.raises(ConfigError, match="solve.ekf.bias_model"):       # a model setting, not the EKF's
        from_mapping(EkfSettings, {"bias_model": "random_walk"}, key_path="solve.ekf")
    s = from_mapping(EkfSettings, {"rts": False, "zupt_interval_s": 1.0})
    assert s.rts is False and s.zupt_interval_s == 1.0


def test_progress_info_and_the_single_gauss_markov_bias_model():
    c = math.radians(40.0)
    run, tr = constant_attitude_run(rpy_deg=(2.0, 5.0, 40.0), static_s=20.0, accel_s=10.0,
                                    accel_n=(math.cos(c), math.sin(c), 0.1), seed=5)
    calls = []
    res = solve(run, model={"imu": {"bias_process": "gauss_markov"}}, progress=lambda *a: calls.append(a))
    stages = {c[0] for c in calls}
    assert stages == {"forward", "smoother"}
    assert all(sum(1 for c in calls if c[0] == st) <= 100 for st in stages)
    assert all(0.0 <= d <= tot for _, d, tot in calls)
    import json
    json.dumps(res.stats.to_dict())
    assert res.stats.details["states"][9:15] == ["bax", "bay", "baz", "bgx", "bgy", "bgz"]
    assert set(res.timings_s) >= {"forward", "smoother"}
    e = np.abs(res.trajectory.pos_n - tr["pos_n"]).max()
    assert e < 0.5


def test_horizontal_only_gnss_velocity_and_missing_date():
    """NMEA-like fixes (vertical velocity NaN) still give horizontal velocity updates; a magnetometer without
    the run date is refused with a readable error."""
    c = math.radians(40.0)
    run, tr = constant_attitude_run(rpy_deg=(2.0, 5.0, 40.0), static_s=20.0, accel_s=10.0,
                                    accel_n=(math.cos(c), math.sin(c), 0.1))
    g = run.gnss
    vel = g.vel_n.copy()
    vel[:, 2] = np.nan
    sig = g.sigma_vel_n.copy()
    sig[:, 2] = np.nan
    res = solve(run.replace(gnss=dataclasses.replace(g, vel_n=vel, sigma_vel_n=sig)))
    inn = res.innovations_of("gnss_vel")
    assert len(inn) == len(g) and np.all(inn.residual[:, 2] == 0.0) and np.all(inn.sigma[:, 2] > 1e3)
    assert np.abs(res.trajectory.vel_n - tr["vel_n"]).max() < 1e-3
    from skinav_graph.core.errors import SolverError
    with pytest.raises(SolverError, match="date"):
        solve(run.replace(date=None))
    assert solve(run.replace(date=None, mag=None, mag_model=None, mag_calibration=None)).final == "ekf_rts"


def test_sensor_models_without_some_error_terms():
    """Zero sigmas drop their states (no prior and no noise would make the covariance singular)."""
    c = math.radians(40.0)
    run, tr = constant_attitude_run(rpy_deg=(2.0, 5.0, 40.0), static_s=20.0, accel_s=10.0,
                                    accel_n=(math.cos(c), math.sin(c), 0.1), seed=2)
    m = dataclasses.replace(run.imu_model, accel_turn_on_bias_sigma=(0.0, 0.0, 0.0), gyro_bias_sigma=(0.0, 0.0, 0.0),
                            accel_scale_factor_sigma=0.0, gyro_scale_factor_sigma=0.0,
                            accel_bias_sigma=(0.003, 0.003, 0.0))
    res = solve(run.replace(imu_model=m))
    names = res.stats.details["states"]
    assert "ba_cx" not in names and "bg_gmx" not in names and "ba_gmz" in names
    assert np.abs(res.trajectory.pos_n - tr["pos_n"]).max() < 0.5
