"""Factor-graph smoothers (GTSAM): batch Levenberg–Marquardt, iSAM2 and a fixed-lag smoother.

Every solver is ``solve_*(run, settings, progress=None) -> SolverOutput`` with one solution named after it
(``graph_batch``, ``graph_isam2``, ``graph_fixed_lag``); :data:`SOLVERS` maps the names to the functions and
:class:`GraphSettings` (also :data:`SETTINGS_CLASS`) holds the options. See :mod:`.model` for the factors,
:mod:`.solvers` for the solving and :mod:`.output` for the full-rate output.
"""
from .model import GraphModel, InitialState, KeyframeStates
from .settings import GraphSettings, RobustSettings
from .solvers import SOLVERS, prepare, solve_batch, solve_fixed_lag, solve_isam2

SETTINGS_CLASS = GraphSettings
solve = solve_batch

__all__ = ["GraphSettings", "RobustSettings", "SETTINGS_CLASS", "SOLVERS", "solve", "solve_batch", "solve_isam2",
           "solve_fixed_lag", "prepare", "GraphModel", "InitialState", "KeyframeStates"]
