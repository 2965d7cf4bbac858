"""Factor-graph smoothers (GTSAM): batch Levenberg–Marquardt, iSAM2 and a chunked fixed-lag smoother.

Every solver is ``solve_*(run, settings, progress=None) -> SolverOutput`` with one solution named after it
(``graph_batch``, ``graph_isam2``, ``graph_fixed_lag``); :data:`SOLVERS` maps the names to the functions and
:class:`GraphSettings` (also :data:`SETTINGS_CLASS`) holds the options. :mod:`.model` says which factors the
graph has and why, :mod:`.batch` and :mod:`.incremental` how it is solved, :mod:`.output` how the full-rate
trajectory and its covariance are made.
"""
from .batch import solve_batch, solve_fixed_lag
from .common import prepare
from .incremental import solve_isam2
from .model import GraphModel, InitialState, KeyframeStates
from .settings import GraphSettings, RobustSettings

SETTINGS_CLASS = GraphSettings
SOLVERS = {"graph_batch": solve_batch, "graph_isam2": solve_isam2, "graph_fixed_lag": solve_fixed_lag}
solve = solve_batch

__all__ = ["GraphSettings", "RobustSettings", "SETTINGS_CLASS", "SOLVERS", "solve", "solve_batch", "solve_isam2",
           "solve_fixed_lag", "prepare", "GraphModel", "InitialState", "KeyframeStates"]
