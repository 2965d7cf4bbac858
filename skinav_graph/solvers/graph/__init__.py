"""Factor-graph smoothers (GTSAM): batch Levenberg–Marquardt, iSAM2 and a chunked fixed-lag smoother.

Every solver is ``solve_*(problem, settings, progress=None) -> SolverOutput`` with one solution named after it
(``graph_batch``, ``graph_isam2``, ``graph_fixed_lag``; registered in :mod:`skinav_graph.solvers.registry`);
:class:`.GraphSettings` holds the options only the graph has, the models come from the problem. :mod:`.model` says which factors the
graph has and why, :mod:`.batch` and :mod:`.incremental` how it is solved, :mod:`.output` how the full-rate
trajectory and its covariance are made, :mod:`.raw` the raw GNSS factors of tight coupling.
"""
from .batch import solve_batch, solve_fixed_lag
from .common import prepare
from .incremental import solve_isam2
from .model import GraphModel, KeyframeStates
from .settings import GraphSettings

__all__ = ["GraphSettings", "solve_batch", "solve_isam2", "solve_fixed_lag", "prepare", "GraphModel",
           "KeyframeStates"]
