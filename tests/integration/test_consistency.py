"""Honest uncertainty and one model: both solver families on the same seeded runs of both scenarios.

Pooled over seeds (one run holds few independent samples of the slow errors): the mean NEES of ekf_rts and
graph_batch inside the two-sided 95 % bounds for that many runs, RMS(error/σ) of every component in
[0.7, 1.3]; and with GNSS throughout the two solvers — given the same models — agree within 10 % in the RMS of
every component (within 15 % for the heading, the component the local magnetic anomalies of the simulation
affect, which the EKF can only gate sample by sample while the graph gates whole keyframe blocks).
"""
from __future__ import annotations

import numpy as np
import pytest

from skinav_graph.evaluate import ERROR_KEYS, evaluate, pool
from skinav_graph.problem.problem import prepare_problem
from skinav_graph.sim import SimulationSettings, simulate
from skinav_graph.solvers.registry import settings_class, solver_function

SEEDS = (1, 2, 3, 4, 5, 6, 7, 8)
SOLVERS = ("graph_batch", "ekf_rts")
SHORT = SimulationSettings(static_duration_s=60.0, end_static_s=3.0)


@pytest.fixture(scope="module", params=["giant_slalom", "downhill"])
def pooled(request):
    evs = {n: [] for n in SOLVERS}
    for seed in SEEDS:
        run = simulate(request.param, seed=seed, settings=SHORT)
        problem = prepare_problem(run)
        for name in SOLVERS:
            out = solver_function(name)(problem, settings_class(name)())
            evs[name].append(evaluate(out.trajectory, run.reference, estimate_boresight=False,
                                      motion_window=(run.motion_start_s, run.motion_end_s)))
    return request.param, {n: pool(e) for n, e in evs.items()}


@pytest.mark.parametrize("solver", SOLVERS)
def test_reported_sigma_is_honest(pooled, solver):
    scenario, p = pooled
    c = p[solver]
    print(scenario, solver, "RMS(e/σ)", np.round(c.norm_rms, 2), "NEES", round(c.mean_nees, 2), c.nees_bounds)
    assert c.nees_in_bounds, (scenario, solver, c.mean_nees, c.nees_bounds)
    assert c.norm_rms_within(0.7, 1.3), (scenario, solver, dict(zip(ERROR_KEYS, np.round(c.norm_rms, 2))))


def test_graph_and_smoother_agree_with_the_same_model(pooled):
    scenario, p = pooled
    ratio = p["ekf_rts"].rms / p["graph_batch"].rms
    print(scenario, "RMS ekf_rts / graph_batch", dict(zip(ERROR_KEYS, np.round(ratio, 3))))
    tol = np.full(9, 0.10)
    tol[8] = 0.15
    assert np.all(np.abs(ratio - 1.0) <= tol), dict(zip(ERROR_KEYS, np.round(ratio, 3)))
