"""A magnetometer that never hurts (skinav_graph.models.magnetometer): the local field's difference from WMM
estimated by both solver families, local anomalies gated by one rule."""
from __future__ import annotations

import numpy as np
import pytest

from skinav_graph.evaluate import evaluate
from skinav_graph.problem.settings import ModelSettings
from skinav_graph.models.magnetometer import field_error_covariance, screen_samples
from skinav_graph.problem.problem import prepare_problem
from skinav_graph.core.settings import from_mapping
from skinav_graph.solvers.registry import settings_class, solver_function

from helpers.calibration_cases import field_off_wmm, short_run, with_true_field

H_N = np.array([22.16, 1.27, 42.48])          # WMM at the simulator's origin, µT NED


def _mag_model(settings=None):
    run = short_run("giant_slalom", 1)
    return prepare_problem(run, from_mapping(ModelSettings, settings or {})).mag


def test_field_error_prior_is_the_declination_inclination_and_magnitude_sigma():
    mag = _mag_model()
    h = mag.field_n_uT
    assert np.abs(h - H_N).max() < 0.01
    C = field_error_covariance(h, 0.8, 0.5, 0.4)
    s = mag.field_summary(np.zeros(3), C)
    assert s["declination_sigma_deg"] == pytest.approx(0.8, rel=1e-6)
    assert s["inclination_sigma_deg"] == pytest.approx(0.5, rel=1e-6)
    assert s["magnitude_sigma_uT"] == pytest.approx(0.4, rel=1e-6)
    # the declination error moves the field east, horizontally: its σ there is |H| σ_D
    H = np.hypot(*h[:2])
    east = np.array([-h[1], h[0], 0.0]) / H
    assert np.sqrt(east @ C @ east) == pytest.approx(H * np.radians(0.8), rel=1e-3)
    assert np.all(np.linalg.eigvalsh(C) > 0)


def test_field_summary_reads_a_known_field_back():
    mag = _mag_model()
    h = mag.field_n_uT
    s = mag.field_summary(field_off_wmm(h, 0.5, -0.3, 0.4) - h, None)
    assert s["declination_deg"] == pytest.approx(0.5, abs=1e-6)
    assert s["inclination_deg"] == pytest.approx(-0.3, abs=1e-6)
    assert s["magnitude_uT"] == pytest.approx(0.4, abs=1e-9)
    assert "declination_sigma_deg" not in s


def test_the_settings_make_the_model():
    assert _mag_model().estimate_field
    none = _mag_model({"mag": {"field_error": "none"}})
    assert not none.estimate_field and none.field_error_cov_n is None
    tight = _mag_model({"alignment": {"declination_sigma_deg": 0.2}, "mag": {"inclination_sigma_deg": 0.1,
                                                                             "magnitude_sigma_uT": 0.05}})
    s = tight.field_summary(np.zeros(3), tight.field_error_cov_n)
    assert (round(s["declination_sigma_deg"], 6), round(s["inclination_sigma_deg"], 6),
            round(s["magnitude_sigma_uT"], 6)) == (0.2, 0.1, 0.05)


def test_screening_one_rule_for_magnitude_and_residuals():
    """20 Hz samples of a body at rest: an anomaly along the field (its magnitude shows it) is rejected by the
    magnitude gate before any estimate, one across the field (|m| hardly changes) only by the χ² gate on the
    residuals; the samples within reject_neighbours_s (1 s) of a rejected one go with it. Before any estimate
    the gate is wider by what is not known yet (the slow disturbance and the field's magnitude)."""
    mag = _mag_model()
    t = np.arange(0.0, 40.0, 0.05)
    h_b = np.tile(mag.field_n_uT, (len(t), 1))            # body frame = n frame
    along = (t > 10.0) & (t < 11.0)
    across = (t > 25.0) & (t < 26.0)
    u = np.cross(mag.field_n_uT, [0.0, 0.0, 1.0])
    m = h_b.copy()
    m[along] += 3.0 * mag.field_n_uT / np.linalg.norm(mag.field_n_uT)
    m[across] += 1.5 * u / np.linalg.norm(u)
    first = screen_samples(mag, t, m)
    rejected = t[~first]
    # the 1-s means pass the first gate (2.41 µT) where 80 % of the window holds the anomaly, then ±1 s
    assert 9.0 < rejected.min() < 9.5 and 11.5 < rejected.max() < 12.0 and np.all(np.diff(rejected) < 0.06)
    assert first[across].all()                         # |m| changed by 0.03 µT: invisible to the magnitude
    residual = m - h_b                                 # at the true attitude, no disturbance
    later = screen_samples(mag, t, m, np.zeros((len(t), 3)), np.zeros(3), residual)
    assert not later[along].any() and not later[across].any()
    assert later[(t < 8.0) | ((t > 13.0) & (t < 23.0)) | (t > 28.0)].all()
    # a constant magnitude offset of 1.5 µT (a disturbance not estimated yet) passes the first, wider gate only
    offset = h_b * (1.0 + 1.5 / np.linalg.norm(mag.field_n_uT))
    assert mag.first_gate_uT == pytest.approx(1.0 + 2.0 * np.hypot(0.5, 0.5))
    assert screen_samples(mag, t, offset).all()
    assert not screen_samples(mag, t, offset, np.zeros((len(t), 3)), np.zeros(3)).any()


def _attitude_rms(run, name, model=None):
    problem = prepare_problem(run, from_mapping(ModelSettings, model or {}))
    out = solver_function(name)(problem, settings_class(name)())
    ev = evaluate(out.trajectory, run.reference, estimate_boresight=False,
                  motion_window=(run.motion_start_s, run.motion_end_s))
    return np.array([ev.metrics["rms"][k] for k in ("roll", "pitch", "heading")]), out


@pytest.mark.parametrize("scenario, declination_deg, inclination_deg, magnitude_uT",
                         [("giant_slalom", 0.5, 0.0, 0.5), ("downhill", 0.0, 0.5, -0.5)])
def test_the_magnetometer_never_hurts_with_the_field_off_wmm(scenario, declination_deg, inclination_deg,
                                                          magnitude_uT):
    """The true field 0.5° and 0.5 µT off WMM (the declination on the giant slalom, the inclination on the
    downhill), simulated anomalies included: for both solvers, every attitude RMS pooled over two seeds with the
    magnetometer is at most the one without (the paper's Table 3 direction), and the estimated local field
    differs from the true one by less than 3σ."""
    rms = {}
    for name in ("graph_batch", "ekf_rts"):
        with_mag, without = [], []
        for seed in (1, 2):
            run = short_run(scenario, seed)
            h_true = field_off_wmm(np.array(run.metadata["reference_field_n_uT"]), declination_deg, inclination_deg,
                                   magnitude_uT)
            r, out = _attitude_rms(with_true_field(run, h_true), name)
            with_mag.append(r)
            lf = out.stats.calibration.local_field
            for key, true in (("declination", declination_deg), ("inclination", inclination_deg),
                              ("magnitude", magnitude_uT)):
                unit = "uT" if key == "magnitude" else "deg"
                assert abs(lf[f"{key}_{unit}"] - true) < 3.0 * lf[f"{key}_sigma_{unit}"], (name, seed, key, lf)
            without.append(_attitude_rms(run.replace(mag=None, mag_model=None, mag_calibration=None), name)[0])
        rms[name] = (np.sqrt(np.mean(np.square(with_mag), axis=0)), np.sqrt(np.mean(np.square(without), axis=0)))
        assert np.all(rms[name][0] <= rms[name][1]), (name, rms[name])
