"""The one registry of solvers: name -> where its ``solve`` lives, its settings class and run.yaml section.

Every solver is ``solve(problem, settings, progress=None) -> SolverOutput`` (:mod:`skinav_graph.problem.problem`,
:mod:`skinav_graph.data.solution`). Modules are imported only when a solver is used, so that commands that do not
solve (info, view, the configuration check) do not pay for GTSAM.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass

from ..core.errors import ConfigError


@dataclass(frozen=True)
class SolverSpec:
    name: str
    module: str
    function: str
    settings_class: str
    section: str            # run.yaml: solve.<section>
    doc: str


_SPECS = (
    SolverSpec("graph_batch", "skinav_graph.solvers.graph", "solve_batch", "GraphSettings", "graph",
               "factor graph, batch Levenberg–Marquardt over the whole run"),
    SolverSpec("graph_isam2", "skinav_graph.solvers.graph", "solve_isam2", "GraphSettings", "graph",
               "factor graph, incremental (iSAM2), one update per GNSS epoch"),
    SolverSpec("graph_fixed_lag", "skinav_graph.solvers.graph", "solve_fixed_lag", "GraphSettings", "graph",
               "factor graph in overlapping chunks with marginal priors (bounded memory for long recordings)"),
    SolverSpec("ekf_rts", "skinav_graph.solvers.ekf", "solve", "EkfSettings", "ekf",
               "error-state EKF and Rauch–Tung–Striebel smoother (the paper's method)"),
)
SOLVERS: dict[str, SolverSpec] = {s.name: s for s in _SPECS}
SOLVER_NAMES: tuple[str, ...] = tuple(SOLVERS)


def spec(name: str, key_path: str = "solve.solvers") -> SolverSpec:
    if name not in SOLVERS:
        raise ConfigError(f"unknown solver {name!r}; known: {', '.join(SOLVERS)}", key_path=key_path)
    return SOLVERS[name]


def solver_function(name: str):
    s = spec(name)
    return getattr(importlib.import_module(s.module), s.function)


def settings_class(name: str):
    s = spec(name)
    return getattr(importlib.import_module(s.module), s.settings_class)


def run_solver(name: str, problem, settings=None, progress=None):
    """Solve ``problem`` with solver ``name`` (default settings unless given), excluding the GNSS fixes its own
    solution rejects (:mod:`skinav_graph.solvers.robust`), and attach the quality verdict (:mod:`skinav_graph.solvers.quality`)
    — the one call every command goes through."""
    import dataclasses
    import time

    # lazy import: +285 ms of import time, paid only when this runs
    from . import robust
    # lazy import: +283 ms of import time, paid only when this runs
    from .quality import assess, gnss_fit_ratio
    t0 = time.perf_counter()
    out = robust.solve(solver_function(name), problem, settings_class(name)() if settings is None else settings,
                       progress)
    out.timings_s.setdefault("total", time.perf_counter() - t0)
    # the verdict again with the residuals' size against the receiver's own σ (solvers.quality: gnss_pos fit)
    g = problem.gnss
    fit = None
    if problem.fixes_used and len(g):
        fit = gnss_fit_ratio(out, g.t_s, robust.postfit_gnss_residuals(problem, out.trajectory), g.fix_sigma_n,
                             problem.base_position_ok if problem.base_position_ok is not None else g.position_ok)
    return dataclasses.replace(out, quality=assess(out, problem.screened_gnss_t_s(), problem.static_gnss_t_s(),
                                                   gnss_fit=fit))


__all__ = ["SOLVERS", "SOLVER_NAMES", "SolverSpec", "spec", "solver_function", "settings_class", "run_solver"]
