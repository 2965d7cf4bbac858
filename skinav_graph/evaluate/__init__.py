"""Evaluation core (no file I/O, no plotting): align a solution to a reference in time and body frame,
error series with their 1-sigma, the metrics of metrics.json (RMS, maxima, outage maxima, NEES), sparse
position-only scoring, course metrics (gate splits, speed, turn radius, g-load, lean) and the turn and
section analysis for coaches.

Modules: :mod:`.align` (interpolation, time offset, boresight), :mod:`.metrics` (error series and statistics),
:mod:`.scoring` (:func:`.scoring.evaluate`), :mod:`.points` (:func:`.points.evaluate_points`), :mod:`.course`, :mod:`.turns`,
:mod:`.consistency` (statistics pooled over many runs: are the σ honest?).
"""
from .align import estimate_boresight, estimate_time_offset, interpolate_trajectory
from .consistency import PooledConsistency, pool
from .course import (CourseKinematics, GateSplits, course_directions_ne, course_kinematics, gate_splits,
                     path_distance_m)
from .metrics import ERROR_KEYS, ERROR_UNITS, ErrorSeries, error_sigma
from .points import POINT_KEYS, PointEvaluation, PointReference, evaluate_points, point_reference
from .scoring import Evaluation, evaluate, evaluate_solutions, evaluation_options
from .turns import CourseAnalysis, PhaseTable, TurnSettings, analyse_course, analyse_run

__all__ = ["ERROR_KEYS", "ERROR_UNITS", "POINT_KEYS", "CourseAnalysis", "CourseKinematics", "ErrorSeries",
           "Evaluation", "GateSplits", "PhaseTable", "PointEvaluation", "PooledConsistency", "TurnSettings",
           "analyse_course", "analyse_run", "course_directions_ne", "course_kinematics", "error_sigma", "pool",
           "estimate_boresight", "estimate_time_offset", "evaluate", "evaluate_points", "point_reference", "PointReference", "evaluate_solutions",
           "evaluation_options", "gate_splits", "interpolate_trajectory", "path_distance_m"]
