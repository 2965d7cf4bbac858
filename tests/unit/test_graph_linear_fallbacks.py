"""The graph's linear solves never end in an exception (issue 19): Cholesky, else QR where the system is nearly
indeterminate, else weak priors where it is indeterminate — each against numpy's least squares, and each named
in the notes that reach the quality verdict."""
from __future__ import annotations

import numpy as np
import pytest

gtsam = pytest.importorskip("gtsam")

from skinav_graph.solvers.graph.common import REGULARISATION_SIGMA, regularised, solve_linear  # noqa: E402


def _graph(blocks, n_keys, dim=2):
    """A linear graph of factors (key, A, b) with unit noise, the values (zeros) and the dense system."""
    g = gtsam.GaussianFactorGraph()
    unit = gtsam.noiseModel.Unit.Create
    values = gtsam.Values()
    for key in range(n_keys):
        values.insert(key, np.zeros(dim))
    rows = []
    for keys, As, b in blocks:
        if len(keys) == 1:
            g.add(gtsam.JacobianFactor(keys[0], As[0], b, unit(len(b))))
        else:
            g.add(gtsam.JacobianFactor(keys[0], As[0], keys[1], As[1], b, unit(len(b))))
        row = np.zeros((len(b), n_keys * dim))
        for key, A in zip(keys, As):
            row[:, key * dim:(key + 1) * dim] = A
        rows.append((row, b))
    A = np.vstack([r for r, _ in rows])
    b = np.concatenate([b for _, b in rows])
    return g, values, A, b


def _vec(sol, n_keys):
    return np.concatenate([sol.at(k) for k in range(n_keys)])


def test_a_well_posed_system_is_solved_by_cholesky_and_noted_nowhere():
    rng = np.random.default_rng(1)
    blocks = [((0,), [np.eye(2)], rng.normal(size=2)),
              ((0, 1), [rng.normal(size=(2, 2)), np.eye(2)], rng.normal(size=2)),
              ((1,), [rng.normal(size=(2, 2))], rng.normal(size=2))]
    g, values, A, b = _graph(blocks, 2)
    notes = set()
    x = _vec(solve_linear(g, values, notes), 2)
    assert np.allclose(x, np.linalg.lstsq(A, b, rcond=None)[0], atol=1e-9) and notes == set()


def test_a_nearly_indeterminate_system_falls_back_to_qr():
    """Two variables tied by a 1e6 weight (as the sensitivities' hold of the time offset is), each with a unit
    prior: the normal equations lose the priors to cancellation (Cholesky stops: indeterminate), QR keeps them —
    its solution is numpy's least-squares one."""
    w = 1e6
    g, values, A, b = _graph([((0,), [np.eye(2)], np.array([1.0, 2.0])),
                              ((0, 1), [w * np.eye(2), -w * np.eye(2)], np.zeros(2)),
                              ((1,), [np.eye(2)], np.array([3.0, -4.0]))], 2)
    with pytest.raises(RuntimeError):
        g.optimize()
    notes = set()
    x = _vec(solve_linear(g, values, notes, "sensitivities"), 2)
    assert notes == {"sensitivities_qr"}
    assert np.allclose(x, np.linalg.lstsq(A, b, rcond=None)[0], atol=1e-6)
    assert np.allclose(x, [2.0, -1.0, 2.0, -1.0], atol=1e-6)


def test_an_indeterminate_system_is_regularised_and_says_so():
    """A direction no factor constrains (the second axis of variable 1): Cholesky and QR both stop; the weak priors
    give it zero (their mean) and σ REGULARISATION_SIGMA, and the constrained parts keep their solution and
    covariance (to the priors' 1e-6 of information)."""
    P = np.diag([1.0, 0.0])
    g, values, _, _ = _graph([((0,), [2.0 * np.eye(2)], np.array([2.0, -4.0])),
                              ((0, 1), [-P, P], np.array([4.0, 0.0]))], 2)      # x1[0] = x0[0] + 4
    for fn in (lambda: g.optimize(), lambda: g.optimize(gtsam.EliminateQR)):
        with pytest.raises(RuntimeError):
            fn()
    notes = set()
    sol = solve_linear(g, values, notes, "marginals")
    assert notes == {"marginals_regularised"}
    assert np.allclose(sol.at(0), [1.0, -2.0], atol=1e-6) and np.allclose(sol.at(1), [5.0, 0.0], atol=1e-5)
    m = gtsam.Marginals(regularised(g, values), values)
    assert np.allclose(m.marginalCovariance(0), 0.25 * np.eye(2), rtol=1e-5)
    assert np.allclose(m.marginalCovariance(1), np.diag([1.25, REGULARISATION_SIGMA**2]), rtol=1e-5)
