"""Closed-form ski-like trajectories for the evaluation tests (exact positions, velocities, attitudes)."""
from __future__ import annotations

import numpy as np

from skinav_graph.data.samples import Trajectory
from skinav_graph.nav.rotations import R_from_euler, quat_wxyz_from_R

V_NORTH = 15.0            # m/s down the fall line
TURN_AMP_M, TURN_W = 6.0, 2 * np.pi / 2.5    # ±6 m turns every 2.5 s


def truth(t: np.ndarray):
    """pos_n, vel_n, R_nb of a slalom-like run: constant northward speed, sinusoidal turns, descending."""
    t = np.asarray(t, float)
    pos = np.column_stack([V_NORTH * t, TURN_AMP_M * np.sin(TURN_W * t), 0.3 * V_NORTH * t + 0.5 * np.cos(0.7 * t)])
    vel = np.column_stack([np.full_like(t, V_NORTH), TURN_AMP_M * TURN_W * np.cos(TURN_W * t),
                           0.3 * V_NORTH - 0.35 * np.sin(0.7 * t)])
    rph = np.column_stack([0.8 * np.sin(TURN_W * t + 0.3), -0.25 + 0.1 * np.cos(0.9 * t),
                           np.arctan2(vel[:, 1], vel[:, 0]) + 0.05 * np.sin(1.3 * t)])
    return pos, vel, R_from_euler(rph)


def trajectory(t: np.ndarray, cov_nav=None) -> Trajectory:
    pos, vel, R = truth(t)
    return Trajectory(t, pos, vel, quat_wxyz_from_R(R), cov_nav)


def from_arrays(t, pos, vel, R, cov_nav=None) -> Trajectory:
    return Trajectory(t, pos, vel, quat_wxyz_from_R(R), cov_nav)


def random_covariances(rng, n, scale):
    """(n, 9, 9) strongly correlated covariances with 1-sigma ``scale`` (9,) in cov_nav order."""
    scale = np.asarray(scale, float)
    A = rng.normal(size=(n, 9, 4))                    # low-rank part shared across blocks -> correlations
    C = A @ np.swapaxes(A, 1, 2) + 0.2 * np.eye(9)
    d = np.sqrt(np.diagonal(C, axis1=1, axis2=2))
    C = C / d[:, :, None] / d[:, None, :]
    return C * scale[:, None] * scale[None, :]
