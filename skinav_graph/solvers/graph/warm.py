"""Warm starts: what one graph solve hands the next, so that a solve after the first starts from a solution.

Three places solve a run again (:func:`skinav_graph.models.timing.solve_recentred` on stamps shifted by the time
offsets found, the robust restart, the post-fit loop of :mod:`skinav_graph.solvers.robust`), each time on nearly
the problem just solved. A :class:`GraphWarm` keeps the solution (the keyframe states and the run's variables)
with the clock it was solved on; :func:`warm_states` maps it onto the keyframes of the next problem. Keyframes are
defined on the IMU clock (a grid of samples and every GNSS epoch), so on stamps shifted by Δ = (shift applied
now) − (shift applied then) the keyframe at IMU time τ is the one at τ + Δ of the solution: position by the cubic
Hermite through the neighbouring keyframes' positions and velocities (exact for a constant acceleration), velocity
and biases linearly, attitude by SLERP. The residual time offsets lose the shift; the GNSS error points, antenna
velocities and magnetometer cells keep their values (they belong to the fixes and to run time).
"""
from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from ...nav.rotations import R_from_quat_wxyz, quat_wxyz_from_R, slerp_attitude
from .model import GraphModel, KeyframeStates
from .noise import MAG_CAL, OFFSET_GNSS, TURN_ON


@dataclass(frozen=True, eq=False)
class GraphWarm:
    """A graph solution and the clock it was solved on."""

    t_s: np.ndarray              # (K,) its keyframe times (IMU clock of the problem solved)
    applied_gnss_s: float        # the shifts that problem's stamps carried (models.timing)
    applied_mag_s: float
    states: KeyframeStates
    turn_on: np.ndarray | None   # (6,) the turn-on bias constant, accel then gyro
    mag_cal: np.ndarray | None   # MAG_CAL as solved (field error, magnetometer offset)


def warm_of(model: GraphModel, st: KeyframeStates, values: gtsam.Values | None) -> GraphWarm:
    """The warm start that the solution ``st`` (run variables from ``values``, the last solve's) gives."""
    tm = model.problem.timing
    turn_on = mag_cal = None
    if values is not None and values.exists(TURN_ON):
        b = values.atConstantBias(TURN_ON)
        turn_on = np.concatenate([b.accelerometer(), b.gyroscope()])
    if values is not None and values.exists(MAG_CAL):
        mag_cal = np.asarray(values.atVector(MAG_CAL), float).copy()
    return GraphWarm(model.kf.t_s.copy(), 0.0 if tm is None else tm.applied_gnss_s,
                     0.0 if tm is None else tm.applied_mag_s, st.copy(), turn_on, mag_cal)


def _shift(model: GraphModel, warm: GraphWarm) -> tuple[float, float]:
    tm = model.problem.timing
    if tm is None:
        return 0.0, 0.0
    return tm.applied_gnss_s - warm.applied_gnss_s, tm.applied_mag_s - warm.applied_mag_s


def warm_states(model: GraphModel, warm: GraphWarm, base: KeyframeStates) -> KeyframeStates:
    """``base`` (the model's initial states) with every keyframe and run state taken from ``warm`` (module
    docstring): the initial values of a solve that starts from that solution."""
    step, step_mag = _shift(model, warm)
    old, t_old = warm.states, warm.t_s
    tq = np.clip(model.kf.t_s + step, t_old[0], t_old[-1])
    i = np.clip(np.searchsorted(t_old, tq) - 1, 0, len(t_old) - 2)
    h = t_old[i + 1] - t_old[i]
    s = np.where(h > 0, (tq - t_old[i]) / np.where(h > 0, h, 1.0), 0.0)[:, None]
    p0, p1, v0, v1 = old.pos_n[i], old.pos_n[i + 1], old.vel_n[i], old.vel_n[i + 1]
    hh = h[:, None]
    st = base.copy()
    st.pos_n[:] = ((2 * s**3 - 3 * s**2 + 1) * p0 + (s**3 - 2 * s**2 + s) * hh * v0
                   + (-2 * s**3 + 3 * s**2) * p1 + (s**3 - s**2) * hh * v1)
    st.vel_n[:] = (1 - s) * v0 + s * v1
    st.accel_bias_b[:] = (1 - s) * old.accel_bias_b[i] + s * old.accel_bias_b[i + 1]
    st.gyro_bias_b[:] = (1 - s) * old.gyro_bias_b[i] + s * old.gyro_bias_b[i + 1]
    st.R_nb[:] = R_from_quat_wxyz(slerp_attitude(t_old, quat_wxyz_from_R(old.R_nb), tq))
    if st.mag_bias_b is not None and old.mag_bias_b is not None:
        n = min(len(st.mag_bias_b), len(old.mag_bias_b))
        st.mag_bias_b[:n] = old.mag_bias_b[:n]
    if old.gnss_z_n is not None and len(old.gnss_z_n) == len(model.gnss_model):
        st.gnss_z_n = old.gnss_z_n.copy()       # the fixes' antenna points: GPS time, the same with any shift
    for name in ("raw_ant_n", "raw_clock", "raw_cal"):      # raw GNSS epochs: GPS time, as the fixes
        a, b = getattr(old, name), getattr(st, name)
        if a is not None and b is not None and a.shape == b.shape:
            setattr(st, name, a.copy())
    if st.field_error_n is not None and old.field_error_n is not None:
        st.field_error_n = old.field_error_n.copy()
    st.time_offset_gnss_s = old.time_offset_gnss_s - step
    st.time_offset_mag_s = old.time_offset_mag_s - step_mag
    return st


def take_points(values: gtsam.Values, keys, st: KeyframeStates, model: GraphModel) -> None:
    """The per-fix variables among the new ``keys`` at the warm states ``st`` instead of the prediction: the GNSS
    error points Z(i) as solved (``st.gnss_z_n``), and with the time offset estimated the arm L(i) = a + c δt and
    the velocity point U(i) = v + a_ant δt that its links ask at the warm residual offset δt (a solution's
    offset moves them by centimetres, which the tight links would otherwise take iterations to undo)."""
    dt = st.time_offset_gnss_s if model.estimate_offset_gnss else 0.0
    for key in keys:
        sym = gtsam.Symbol(key)
        c, i = sym.chr(), int(sym.index())
        if c == ord("z") and st.gnss_z_n is not None and np.isfinite(st.gnss_z_n[i]).all():
            values.update(key, np.asarray(st.gnss_z_n[i], float))
        elif c in (ord("l"), ord("u")) and dt != 0.0 and model.kf_of_fix[i] >= 0:
            k = int(model.kf_of_fix[i])
            R, v, ba, bg = st.R_nb[k], st.vel_n[k], st.accel_bias_b[k], st.gyro_bias_b[k]
            if c == ord("l"):
                values.update(key, model.arm_b + R.T @ (v + model.antenna_rate_term(k, R, bg)) * dt)
            else:
                values.update(key, v + model.antenna_acceleration(k, R, v, ba, bg) * dt)


def run_values(model: GraphModel, warm: GraphWarm) -> dict[int, object]:
    """Initial values of the run's variables from ``warm``: the turn-on constant, the residual time offsets less
    the shift since, the magnetometer calibration."""
    step, step_mag = _shift(model, warm)
    out: dict[int, object] = {}
    if warm.turn_on is not None and model.bias.has_constant:
        out[TURN_ON] = gtsam.imuBias.ConstantBias(warm.turn_on[:3], warm.turn_on[3:])
    if model.estimate_offset_gnss:
        out[OFFSET_GNSS] = np.array([warm.states.time_offset_gnss_s - step])
    if model.mag_cal_dim and warm.mag_cal is not None and len(warm.mag_cal) == model.mag_cal_dim:
        cal = warm.mag_cal.copy()
        if model.estimate_offset_mag:
            cal[-1] -= step_mag
        out[MAG_CAL] = cal
    return out


def with_run_values(pairs: list[tuple[int, object]], warm_values: dict[int, object] | None) -> list[tuple[int, object]]:
    """The (key, initial value) pairs of the run's variables, those of ``warm_values`` instead where given."""
    if not warm_values:
        return pairs
    return [(key, warm_values.get(key, value)) for key, value in pairs]


__all__ = ["GraphWarm", "warm_of", "warm_states", "run_values", "with_run_values", "take_points"]
