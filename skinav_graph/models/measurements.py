"""The measurement objects: every sensor's residual, Jacobian, noise and gate at a nominal state, one object each.

The navlie habit (its ``MeasurementModel``): a measurement type is written once, here, and the estimators
consume a list of them. Each object is built from the shared models of the run
(:mod:`~skinav_graph.models.gnss`, :mod:`~skinav_graph.models.magnetometer`, :mod:`.static`, the IMU model and the timing) and answers, at a covariance epoch of the error-state filter, with
the :class:`Group` s (ν = z − h(x̂), H = ∂h/∂δx in the error state of :mod:`.error_state`, the noise variances
and the χ² gate) of the measurements that fall there. Adding a measurement type means a class here and its
place in ``FILTER_MEASUREMENTS``; the filter loop (:mod:`skinav_graph.solvers.ekf.filter`) knows no sensor.
The factor graph (:mod:`skinav_graph.solvers.graph`) builds its factors from the same shared models (the same
measured values, noise, lever arm and gates), as GTSAM's built-in factors at C++ speed.

The residual functions (``*_residual``) are the models' mathematics on the nominal state tuple; the objects add
the events (which IMU sample a measurement is applied at), the noise and the gate. One numerical-Jacobian test
(tests/unit/test_measurement_jacobians.py) checks every residual against finite differences of
:func:`.error_state.apply_correction`.

What an object reads of the filter (``ctx``, the :class:`~skinav_graph.solvers.ekf.filter.ForwardFilter`): the
problem, the filter settings (``s``), the error-state layout (``model``), the IMU sample times (``t``,
``t_list``, ``dt_list``), the first sample (``start``), the bias-corrected ``rate_at(j, off)``, the origin
(``lat0``, ``lon0``), the static spans and the counters it keeps between epochs (``tally``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymap3d import geodetic2ecef

from ..nav.chi2 import chi2_quantile
from ..nav.earth import OMEGA_IE_RADPS, R_en, normal_gravity_scalar, radii_of_curvature_scalar as radii
from ..nav.rotations import log_so3, skew as skew3
from .error_state import ErrorModel, R_of, bias_of, n_to_l_angle, rotate_n_to_l, sensor_correction
from .imu import kinematics_at
from .realign import MAX_SIGMA_DEG, realign


@dataclass
class Group:
    """One measurement of an epoch: innovation ν = z − h(x̂), its Jacobian, noise variances and gate.

    ``gate`` is the NIS above which it is rejected (None: never; −1: always — a magnetometer sample the shared
    gates rejected before the pass); ``record`` False for what has no innovation series (zero rotation).
    Groups have 3 components (a vector sensor) or 1 (one satellite's pseudorange or range rate)."""

    kind: str
    t_s: float
    nu: np.ndarray          # (k,)
    H: np.ndarray           # (k, n)
    r: np.ndarray           # (k,) noise variance per component
    gate: float | None
    record: bool = True
    forced_gate: float | None = None   # applied despite this gate (a GNSS fix after too many rejections)
    screened: bool = False  # rejected before solving (skinav_graph.sensors.screening)
    label: str | None = None   # what the group is of, where a kind has many at once (a satellite id)


def nearest_sample(t: np.ndarray, ts: np.ndarray) -> np.ndarray:
    """Index of the IMU sample nearest each time of ``ts``."""
    j = np.clip(np.searchsorted(t, ts), 1, len(t) - 1)
    return np.where(np.abs(t[j - 1] - ts) <= np.abs(t[j] - ts), j - 1, j)


# ------------------------------------------------------------------------------------------------- residuals
# Each returns (ν, H) with ν = z - h(x̂) and H = ∂h/∂δx, so that ν ≈ H δx + noise. The navigation columns come
# from the shared models (:mod:`skinav_graph.models`), evaluated in the local-level frame at the nominal state.


def gnss_pos_residual(x: tuple, xb: np.ndarray, m: ErrorModel, gnss, dt_off: float,
                      lat_m: float, lon_m: float, h_m: float, omega_b: np.ndarray | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Antenna position at IMU time t_j + dt_off (+ δt_g, the time offset state): p + R_lb a + v dt (+ e_g),
    with the lever arm's turn R_lb (ω × a) dt when the offset is estimated (``omega_b``: the bias-corrected
    ω_lb at the fix); ``gnss`` the shared :class:`~skinav_graph.models.gnss.GnssModel`."""
    lat, lon, h = x[0], x[1], x[2]
    RM, RN = radii(lat)
    R = R_of(x)
    H = np.zeros((3, m.n))
    H[:, :9] = gnss.position_jacobian(R)
    dt = dt_off + m.nominal(xb, m.dtg)
    ra = R @ gnss.lever_arm_b_m
    nu = np.array([(lat_m - lat) * (RM + h) - x[3] * dt, (lon_m - lon) * (RN + h) * math.cos(lat) - x[4] * dt,
                   -(h_m - h) - x[5] * dt]) - ra
    H[0, 3] = H[1, 4] = H[2, 5] = dt
    if m.dtg is not None:
        w = np.zeros(3) if omega_b is None else np.asarray(omega_b, float)
        arm_v = gnss.lever_arm_velocity(R, w)
        nu -= arm_v * dt
        H[:, 6:9] -= skew3(arm_v * dt)
        Hb = R @ skew3(gnss.lever_arm_b_m) * dt          # ∂(R (ω × a))/∂b_g with ω = ω_meas − b_g
        for i in m.bg:
            H[:, i:i + 3] += Hb
        H[:, m.dtg] = np.array(x[3:6]) + arm_v
    if m.eg is not None:
        nu -= xb[m.eg:m.eg + 3]
        H[0, m.eg] = H[1, m.eg + 1] = H[2, m.eg + 2] = 1.0
    return nu, H


def gnss_vel_residual(x: tuple, m: ErrorModel, gnss, omega_ib_b: np.ndarray, w_il_l: np.ndarray,
                      accel_l: np.ndarray, dt_off: float, vel_meas_l: np.ndarray, xb: np.ndarray | None = None,
                      omega_dot_b: np.ndarray | None = None, accel_ant_l: np.ndarray | None = None,
                      fix: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Antenna velocity v + R_lb (ω_lb × a) at the fix time (+ acceleration × dt_off); ``omega_ib_b`` the
    bias-corrected gyro rate at the fix time. With the time offset state δt_g (nominal in ``xb``) the antenna
    acceleration a_ant (from the IMU's acceleration ``accel_ant_l``, default ``accel_l``, and ``omega_dot_b``)
    carries it: + a_ant δt_g. An interval-averaged velocity (``model.gnss.velocity_time_tag``; ``fix`` its index)
    is the antenna's mean over the interval: v + R (ā − W) − g Δt/2, its rate the mean antenna acceleration
    (:class:`~skinav_graph.models.gnss.IntervalAverage`)."""
    R = R_of(x)
    omega = omega_ib_b - R.T @ w_il_l
    H = np.zeros((3, m.n))
    averaged = fix is not None and getattr(gnss, "interval", None) is not None
    if averaged:
        H[:, 3:6] = np.eye(3)
        H[:, 6:9], Hb = gnss.velocity_term_jacobian(fix, R, omega)
        term = gnss.velocity_term(fix, R, omega)
    else:
        H[:, :9], Hb = gnss.velocity_jacobian(R, omega)
        term = gnss.lever_arm_velocity(R, omega)
    nu = vel_meas_l - (np.array(x[3:6]) + term + accel_l * dt_off)
    for i in m.bg:
        H[:, i:i + 3] = Hb
    if m.dtg is not None:
        wd = np.zeros(3) if omega_dot_b is None else np.asarray(omega_dot_b, float)
        a_ant = gnss.antenna_acceleration(accel_l if accel_ant_l is None else accel_ant_l, R, omega, wd)
        dtg = m.nominal(xb, m.dtg)
        if averaged:
            a_ant = gnss.velocity_rate(fix, R, a_ant)
            nu -= a_ant * dtg
            H[:, m.dtg] = a_ant
            H[:, 6:9] -= skew3((a_ant - gnss.interval.gravity_n[fix]) * dtg)
            return nu, H
        nu -= a_ant * dtg
        H[:, m.dtg] = a_ant
        # the lever arm's part R (ω̇ × a + ω × (ω × a)) δt turns with φ and depends on b_g through ω
        arm = gnss.lever_arm_b_m
        c = np.cross(wd, arm) + np.cross(omega, np.cross(omega, arm))
        H[:, 6:9] -= skew3(R @ c * dtg)
        Hc = R @ (skew3(np.cross(omega, arm)) + skew3(omega) @ skew3(arm)) * dtg
        for i in m.bg:
            H[:, i:i + 3] += Hc
    return nu, H


def mag_residual(x: tuple, xb: np.ndarray, m: ErrorModel, h_l: tuple, field_b: np.ndarray,
                 omega_b: tuple, dt_off: float, lag_s: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 3: z = R_lbᵀ (h_l + δh) + d_m + d_f, with ``x`` the nominal state at the IMU sample nearest the mag
    sample and the body turned by ω dt to the mag sample's time (dt = dt_off + δt_m, the time offset state).
    ``h_l`` is the reference field; the nominal δh is added here. ``lag_s`` > 0 when the update is applied to the error state of a
    later epoch: φ then was φ_epoch + R_lb δb_g lag (φ̇ = -R_lb δb_g).
    Scalar arithmetic (20 Hz hot path); the attitude block is the shared model's R_lbᵀ [h×]
    (:meth:`skinav_graph.models.magnetometer.MagModel.attitude_jacobian`, checked by the tests)."""
    if m.dtm is not None:
        dt_off = dt_off + float(xb[m.dtm])
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = x[6:15]
    hx, hy, hz = h_l
    if m.dh is not None:          # the local field: the reference plus its estimated error (n ≈ l to 1e-4 rad)
        hx, hy, hz = hx + xb[m.dh], hy + xb[m.dh + 1], hz + xb[m.dh + 2]
    bx = r00 * hx + r10 * hy + r20 * hz           # R_lbᵀ h_l
    by = r01 * hx + r11 * hy + r21 * hz
    bz = r02 * hx + r12 * hy + r22 * hz
    ox, oy, oz = omega_b[0] * dt_off, omega_b[1] * dt_off, omega_b[2] * dt_off
    px, py, pz = bx - (oy * bz - oz * by), by - (oz * bx - ox * bz), bz - (ox * by - oy * bx)
    # R_lbᵀ [h×]
    a00, a01, a02 = r10 * hz - r20 * hy, r20 * hx - r00 * hz, r00 * hy - r10 * hx
    a10, a11, a12 = r11 * hz - r21 * hy, r21 * hx - r01 * hz, r01 * hy - r11 * hx
    a20, a21, a22 = r12 * hz - r22 * hy, r22 * hx - r02 * hz, r02 * hy - r12 * hx
    H = np.zeros((3, m.n))
    H[:, 6:9] = np.array(((a00, a01, a02), (a10, a11, a12), (a20, a21, a22)))
    if lag_s != 0.0:
        L = lag_s
        Hb = np.array(((L * (a00 * r00 + a01 * r10 + a02 * r20), L * (a00 * r01 + a01 * r11 + a02 * r21),
                        L * (a00 * r02 + a01 * r12 + a02 * r22)),
                       (L * (a10 * r00 + a11 * r10 + a12 * r20), L * (a10 * r01 + a11 * r11 + a12 * r21),
                        L * (a10 * r02 + a11 * r12 + a12 * r22)),
                       (L * (a20 * r00 + a21 * r10 + a22 * r20), L * (a20 * r01 + a21 * r11 + a22 * r21),
                        L * (a20 * r02 + a21 * r12 + a22 * r22))))
        for i in m.bg:
            H[:, i:i + 3] = Hb
    # ν = m − pred − d_m − d_f: scalar subtractions in the order the vector ones made them (the same doubles)
    n0, n1, n2 = field_b[0] - px, field_b[1] - py, field_b[2] - pz
    for i in (m.dm, m.dmf):
        if i is not None:
            d0, d1, d2 = xb[i:i + 3].tolist()
            n0, n1, n2 = n0 - d0, n1 - d1, n2 - d2
            H[0, i] = H[1, i + 1] = H[2, i + 2] = 1.0
    nu = np.array((n0, n1, n2))
    if m.dh is not None:          # ∂/∂δh = Exp(-ω dt) R_lbᵀ (first order, as the prediction)
        Rt = np.array(((r00, r10, r20), (r01, r11, r21), (r02, r12, r22)))
        H[:, m.dh:m.dh + 3] = Rt - np.array(((0.0, -oz, oy), (oz, 0.0, -ox), (-oy, ox, 0.0))) @ Rt   # [ω dt×]
    if m.dtm is not None:         # the body turned by ω dt: ∂pred/∂δt_m = -ω × (R_lbᵀ h)
        w = omega_b
        H[:, m.dtm] = (-(w[1] * bz - w[2] * by), -(w[2] * bx - w[0] * bz), -(w[0] * by - w[1] * bx))
    if dt_off != 0.0:
        # pred = Exp(-ω dt_off) R_lbᵀ h: its φ columns turn with it, and ω carries the gyro bias
        Wt = np.array(((0.0, -oz, oy), (oz, 0.0, -ox), (-oy, ox, 0.0)))          # [ω dt_off×]
        H[:, 6:9] -= Wt @ H[:, 6:9]
        Hw = np.array(((0.0, -bz, by), (bz, 0.0, -bx), (-by, bx, 0.0))) * (-dt_off)   # ∂pred/∂ω = [hb×] dt_off, ∂ω/∂b = -I
        for i in m.bg:
            H[:, i:i + 3] += Hw
    return nu, H


def zupt_residual(x: tuple, m: ErrorModel) -> tuple[np.ndarray, np.ndarray]:
    H = np.zeros((3, m.n))
    H[0, 3] = H[1, 4] = H[2, 5] = 1.0
    return np.array((-x[3], -x[4], -x[5])), H


def zaru_residual(x: tuple, xb: np.ndarray, m: ErrorModel, w_ie_l: np.ndarray, omega_mean_b: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """At rest the mean measured rate is the Earth rate in the body frame plus the gyro bias."""
    R = R_of(x)
    H = np.zeros((3, m.n))
    for i in m.bg:
        H[0, i] = H[1, i + 1] = H[2, i + 2] = 1.0
    return omega_mean_b - (R.T @ w_ie_l + bias_of(xb, m.bg)), H


def antenna_ecef(x: tuple, arm_b: np.ndarray, dt_s: float, off_l: np.ndarray | None = None,
                 arm_v_l: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(antenna ECEF position, R_el = the local-level NED → ECEF rotation, R_lb a) at IMU time + ``dt_s``: the
    antenna moved by its velocity (v, plus the lever arm's R_lb (ω × a) ``arm_v_l`` where given), with the fixes'
    frame offset ``off_l`` added (the pseudoranges' frame = the fixes' + offset)."""
    lat, lon, h = x[0], x[1], x[2]
    R_el = R_en(lat, lon)
    ra = R_of(x) @ arm_b
    v = np.array(x[3:6]) if arm_v_l is None else np.array(x[3:6]) + arm_v_l
    d_l = ra + v * dt_s
    if off_l is not None:
        d_l = d_l + off_l
    return np.array(geodetic2ecef(lat, lon, h, deg=False)) + R_el @ d_l, R_el, ra


def pseudorange_residual(x: tuple, xb: np.ndarray, m: ErrorModel, raw, rows, dt_s: float,
                         omega_b: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ρ_c − (|r_sat − r_ant| + b + isb_s) of ``rows`` of the raw model (:class:`~.raw_gnss.RawGnssModel`), the
    antenna at IMU time + ``dt_s`` (+ δt_g, the time offset state); returns (ν, H, u_e the lines of sight, ECEF).
    With the time offset estimated, ``omega_b`` (the bias-corrected rate) turns the lever arm over the offset, as
    :func:`gnss_pos_residual` does."""
    off = xb[m.off:m.off + 3] if m.off is not None else None
    dt = dt_s + m.nominal(xb, m.dtg)
    R = R_of(x)
    arm = raw.lever_arm_b_m
    arm_v = R @ np.cross(omega_b, arm) if (m.dtg is not None and omega_b is not None) else None
    r_ant, R_el, ra = antenna_ecef(x, arm, dt, off, arm_v)
    rng, u_e, _ = raw.predict(rows, r_ant)
    u_l = u_e @ R_el                                   # rows of u_lᵀ = u_eᵀ R_el
    clock = np.concatenate([[0.0], [xb[i] for i in m.isb]])[raw.system_index[rows]] + xb[m.clk]
    if m.sat_bias is not None:
        slots = m.sat_bias + raw.sat_index[rows]
        clock = clock + xb[slots]
    nu = raw.pseudorange_m[rows] - (rng + clock)
    H = np.zeros((len(rows), m.n))
    H[:, 0:3] = -u_l
    H[:, 3:6] = -u_l * dt
    H[:, 6:9] = u_l @ skew3(ra)                        # δ(R a) = −[(R a)×] φ
    H[:, m.clk] = 1.0
    for k, i in enumerate(m.isb):
        H[:, i] = raw.system_index[rows] == k + 1
    if m.off is not None:
        H[:, m.off:m.off + 3] = -u_l
    if m.sat_bias is not None:
        H[np.arange(len(rows)), slots] = 1.0
    if m.dtg is not None:
        v_ant = np.array(x[3:6])
        if arm_v is not None:
            v_ant = v_ant + arm_v
            H[:, 6:9] += u_l @ skew3(arm_v * dt)
            Hb = -(u_l @ (R @ skew3(arm) * dt))        # ∂(R (ω × a))/∂b_g dt with ω = ω_meas − b_g
            for i in m.bg:
                H[:, i:i + 3] = Hb
        H[:, m.dtg] = -(u_l @ v_ant)
    return nu, H, u_e


def range_rate_residual(x: tuple, xb: np.ndarray, m: ErrorModel, raw, rows, omega_b: np.ndarray,
                        u_e: np.ndarray | None = None, dt_s: float = 0.0, accel_l: np.ndarray | None = None
                        ) -> tuple[np.ndarray, np.ndarray]:
    """ρ̇_c − (u · (v_sat − v_ant) + d) of ``rows``: the antenna velocity v + a dt + R_lb (ω × a) at IMU time +
    ``dt_s`` (``accel_l`` the IMU's acceleration there: a skier's 20 m/s² over half a sample interval is 0.05 m/s),
    with ``omega_b`` the bias-corrected body rate (ω_lb ≈ ω_ib: the frame's own turn, ~1e-4 rad/s, moves an arm by
    µm/s). The lines of sight ``u_e`` (computed when not given) are held: they turn by |v_sat|/range ≈ 4e-5 per
    metre of position."""
    R = R_of(x)
    arm = raw.lever_arm_b_m
    w_arm = R @ np.cross(omega_b, arm)
    R_el = R_en(x[0], x[1])
    if u_e is None:
        off = xb[m.off:m.off + 3] if m.off is not None else None
        r_ant = antenna_ecef(x, arm, dt_s + m.nominal(xb, m.dtg), off)[0]
        u_e = raw.predict(rows, r_ant)[1]
    u_l = u_e @ R_el
    v = np.array(x[3:6]) if accel_l is None else np.array(x[3:6]) + accel_l * dt_s
    v_e = R_el @ (v + w_arm)
    rr = np.einsum("ij,ij->i", u_e, raw.sat_vel_ecef_mps[rows] - v_e)
    nu = raw.range_rate_mps[rows] - (rr + xb[m.clk + 1])
    H = np.zeros((len(rows), m.n))
    H[:, 3:6] = -u_l
    H[:, 6:9] = u_l @ skew3(w_arm)
    Hb = -(u_l @ (R @ skew3(arm)))                      # ω = ω_m − b_g: ∂(ω × a)/∂b_g = [a×]
    for i in m.bg:
        H[:, i:i + 3] = Hb
    H[:, m.clk + 1] = 1.0
    return nu, H


def carrier_residual(x: tuple, x_prev: tuple, xb: np.ndarray, m: ErrorModel, raw, rows, dt_s: float,
                     dt_prev_s: float, disp_l: np.ndarray, interval_s: float,
                     force_moment_l: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Δφ_c − (|r_sat − A| − |r_sat' − A'| + b − b') of ``rows``: the carrier's time difference from the previous
    raw epoch (primed) to this one. A is the antenna at IMU time + ``dt_s`` (state ``x``), A' the antenna then:
    A minus the nominal displacement ``disp_l`` (∫v dt between the two IMU samples, l frame) and the lever arm's
    turn (``x_prev`` the state at the earlier sample, ``dt_prev_s`` its epoch's offset); b' is the clock clone
    ``clk_prev``. The error of A' is that of A less ∫δv dt: δv Δt (``interval_s``) less ∫(s − t') δa(s) ds,
    δa = −[f×]δφ − R δb_a, which with ``force_moment_l`` F = ∫(s − t') f(s) ds (l frame, m) is −[F×]δφ −
    R δb_a Δt²/2 — in a slalom turn (f ~ 20 m/s²) the attitude error's share is millimetres over half a second,
    the size of the carrier's noise. The error state then is taken as the one now (δφ, δv, δb; its own change
    over a second is below that), the motion itself is the strapdown's."""
    dtg = m.nominal(xb, m.dtg)
    arm = raw.lever_arm_b_m
    r_ant, R_el, ra = antenna_ecef(x, arm, dt_s + dtg)
    ra_p = R_of(x_prev) @ arm
    v, v_p = np.array(x[3:6]), np.array(x_prev[3:6])
    r_prev = r_ant - R_el @ (disp_l + v * (dt_s + dtg) - v_p * (dt_prev_s + dtg) + ra - ra_p)
    d, u_e, u_p = raw.predict_carrier_delta(rows, r_ant, r_prev)
    ul, ul_p = u_e @ R_el, u_p @ R_el
    nu = raw.carrier_delta_m[rows] - (d + xb[m.clk] - xb[m.clk_prev])
    H = np.zeros((len(rows), m.n))
    H[:, 0:3] = -(ul - ul_p)
    # δv moves A by δv (dt + δt_g), A' by δv (dt' + δt_g) and less δv Δt (the displacement's error)
    H[:, 3:6] = -ul * (dt_s + dtg) - ul_p * (interval_s - dt_prev_s - dtg)
    H[:, 6:9] = ul @ skew3(ra) - ul_p @ skew3(ra_p)
    if force_moment_l is not None:
        H[:, 6:9] -= ul_p @ skew3(np.asarray(force_moment_l, float))
        Hb = -0.5 * interval_s ** 2 * (ul_p @ R_of(x))
        for i in m.ba:
            H[:, i:i + 3] = Hb
    H[:, m.clk] = 1.0
    H[:, m.clk_prev] = -1.0
    if m.dtg is not None:
        H[:, m.dtg] = -(ul @ v - ul_p @ v_p)
    return nu, H


# ------------------------------------------------------------------------------------------------- objects
class FilterMeasurement:
    """One measurement type as the error-state filter consumes it (the base: no events, no groups)."""

    kind = ""

    @staticmethod
    def used(problem) -> bool:
        """Whether the run has this measurement at all."""
        return True

    def event_samples(self) -> set[int]:
        """IMU samples that must be covariance epochs (where this measurement is applied)."""
        return set()

    def groups(self, ctx, j: int, x: tuple, x_prev: tuple, P: np.ndarray, xb: np.ndarray, ba: np.ndarray,
               bg: np.ndarray, states: list) -> list[Group]:
        """The measurements applied at epoch sample ``j`` (``x`` the predicted nominal state, ``x_prev`` the one
        a sample earlier, ``P`` the predicted covariance, ``xb`` the other states' nominal values, ``ba``/``bg``
        the bias corrections, ``states`` the nominal states since the start)."""
        return []

    def recorded(self, ctx, gr: Group, nis: float, accepted: bool, applied: bool | None) -> None:
        """Called after the filter recorded one of this object's groups (counters kept between epochs)."""


def _gnss_events(ctx, velocity: bool) -> dict[int, list[tuple[int, float]]]:
    """{IMU sample: [(fix index, dt_off)]}: each GNSS fix (with a velocity, if ``velocity``) at the IMU sample
    nearest its stamp, ``dt_off`` its time after that sample; a fix at the initial sample goes one later."""
    p, t, start, n = ctx.problem, ctx.t, ctx.start, len(ctx.t)
    half = 0.5 * float(np.median(np.diff(t)))
    g = p.gnss
    sel = np.flatnonzero((g.t_s >= t[start] - half) & (g.t_s <= t[-1] + half) & p.fixes_as_measurements())
    has_vel = g.has_velocity
    ev: dict[int, list] = {}
    for i, j in zip(sel, nearest_sample(t, g.t_s[sel])):
        if j < start:
            continue
        if j == start:          # the filter starts after the initial epoch: take it one sample later
            j = min(start + 1, n - 1)
        if velocity and not has_vel[i]:
            continue
        ev.setdefault(int(j), []).append((int(i), float(g.t_s[i] - t[j])))
    return ev


class GnssPosition(FilterMeasurement):
    """The antenna position of each fix (:func:`gnss_pos_residual`), gated on its 3-dof NIS; a fix screened
    before solving is recorded, never applied; after ``max_consecutive_gnss_rejections`` rejections in a row
    the next fix is applied despite its gate (the track would be lost otherwise) and flagged."""

    kind = "gnss_pos"

    @staticmethod
    def used(problem) -> bool:
        return problem.fixes_used

    def __init__(self, ctx):
        p, m = ctx.problem, ctx.model
        g = p.gnss
        self.events = _gnss_events(ctx, velocity=False)
        self.lat = np.radians(p.run.gnss.lat_deg).tolist()
        self.lon = np.radians(p.run.gnss.lon_deg).tolist()
        self.h = p.run.gnss.height_m.tolist()
        self.var = (g.white_sigma_n if m.eg is not None else g.fix_sigma_n) ** 2
        self.gate = chi2_quantile(g.settings.gate_probability, 3)
        self.max_rejects = ctx.s.max_consecutive_gnss_rejections

    def event_samples(self) -> set[int]:
        return set(self.events)

    def groups(self, ctx, j, x, x_prev, P, xb, ba, bg, states):
        out = []
        tj = ctx.t_list[j]
        gnss = ctx.problem.gnss
        m = ctx.model
        dtg = m.nominal(xb, m.dtg)          # the fix is the state at IMU time t_j + dt_off + δt_g
        for i, dt_off in self.events.get(j, ()):
            omega = np.asarray(ctx.rate_at(j, dt_off + dtg)) - bg if m.dtg is not None else None
            nu, H = gnss_pos_residual(x, xb, m, gnss, dt_off, self.lat[i], self.lon[i], self.h[i], omega)
            if not gnss.position_ok[i]:       # screened before solving: recorded, never applied
                out.append(Group(self.kind, tj + dt_off, nu, H, self.var[i], -1.0, screened=True))
                continue
            forced = ctx.tally["consecutive_rejects"] >= self.max_rejects
            out.append(Group(self.kind, tj + dt_off, nu, H, self.var[i], None if forced else self.gate,
                             forced_gate=self.gate if forced else None))
        return out

    def recorded(self, ctx, gr, nis, accepted, applied):
        if gr.screened:
            return
        if gr.forced_gate is not None and nis > gr.forced_gate:
            ctx.tally["gnss_pos_forced"] += 1
        ok = accepted if applied is None else applied
        ctx.tally["consecutive_rejects"] = 0 if ok else ctx.tally["consecutive_rejects"] + 1


class GnssVelocity(FilterMeasurement):
    """The antenna velocity of each fix that has one (:func:`gnss_vel_residual`), on the axes it measures (a
    partial velocity has fewer degrees of freedom and its own gate)."""

    kind = "gnss_vel"

    @staticmethod
    def used(problem) -> bool:
        return problem.fixes_used

    def __init__(self, ctx):
        p, m = ctx.problem, ctx.model
        g = p.gnss
        self.events = _gnss_events(ctx, velocity=True)
        self.axes = g.vel_axes
        self.var = np.where(self.axes, np.nan_to_num(g.vel_sigma_n, nan=1.0) ** 2, 1e8)
        self.gates = {k: chi2_quantile(g.settings.gate_probability, k) for k in (1, 2, 3)}
        if m.dtg is not None:      # the IMU around every fix, for the offset's coefficient (at the fix time)
            self.f_mean, self.omega_dot = kinematics_at(ctx.imu, g.t_s)

    def event_samples(self) -> set[int]:
        return set(self.events)

    def groups(self, ctx, j, x, x_prev, P, xb, ba_, bg, states):
        out = []
        tj = ctx.t_list[j]
        gnss = ctx.problem.gnss
        m = ctx.model
        dtg = m.nominal(xb, m.dtg)
        for i, dt_off in self.events.get(j, ()):
            theta = n_to_l_angle(x[0], x[1], ctx.lat0, ctx.lon0)
            have = self.axes[i]
            v_l = rotate_n_to_l(np.where(have, gnss.vel_n[i], 0.0), theta)
            sl, cl = math.sin(x[0]), math.cos(x[0])
            RM, RN = radii(x[0])
            w_il = np.array([OMEGA_IE_RADPS * cl + x[4] / (RN + x[2]), -x[3] / (RM + x[2]),
                             -OMEGA_IE_RADPS * sl - x[4] * sl / cl / (RN + x[2])])
            accel_l = np.array([x[3] - x_prev[3], x[4] - x_prev[4], x[5] - x_prev[5]]) / ctx.dt_list[j]
            omega = np.asarray(ctx.rate_at(j, dt_off + dtg)) - bg
            omega_dot = accel_ant = None
            if m.dtg is not None:
                # the offset's coefficient, the antenna acceleration: from the IMU averaged over ±50 ms (one
                # sample's noise and vibration would make the offset look observable where nothing moves)
                f_mean, omega_dot = self.f_mean[i], self.omega_dot[i]
                R = R_of(x)
                ba = sensor_correction(xb, m)[0]
                w_ie_l = np.array([OMEGA_IE_RADPS * cl, 0.0, -OMEGA_IE_RADPS * sl])
                accel_ant = (R @ (f_mean - ba) + np.array([0.0, 0.0, normal_gravity_scalar(x[0], x[2])])
                             - np.cross(w_il + w_ie_l, np.array(x[3:6])))
            nu, H = gnss_vel_residual(x, m, gnss, omega, w_il, accel_l, dt_off, v_l, xb, omega_dot, accel_ant, fix=i)
            if not have.all():      # e.g. NMEA: horizontal only; the missing axis carries no information
                nu = np.where(have, nu, 0.0)
            out.append(Group(self.kind, tj + dt_off, nu, H, self.var[i], self.gates[int(have.sum())]))
        return out


def _static_samples(ctx) -> tuple[list[int], int]:
    """The IMU samples of the static phases where zero velocity / zero rotation apply (every
    ``zupt_interval_s``), and that interval in samples."""
    t = ctx.t
    dt = float(np.median(np.diff(t)))
    m = max(1, int(round(ctx.s.zupt_interval_s / dt)))
    return [j for a, b in ctx.static_spans for j in range(max(a, ctx.start) + m, b, m)], m


class ZeroVelocity(FilterMeasurement):
    """Zero velocity in the static phases (:func:`zupt_residual`), never gated."""

    kind = "zupt"

    @staticmethod
    def used(problem) -> bool:
        return problem.settings.static.zupt

    def __init__(self, ctx):
        self.samples = set(_static_samples(ctx)[0])
        self.r = np.full(3, ctx.problem.settings.static.zupt_sigma_mps**2)

    def event_samples(self) -> set[int]:
        return self.samples

    def groups(self, ctx, j, x, x_prev, P, xb, ba, bg, states):
        if j not in self.samples:
            return []
        nu, H = zupt_residual(x, ctx.model)
        return [Group(self.kind, ctx.t_list[j], nu, H, self.r, None)]


class ZeroRotation(FilterMeasurement):
    """At rest the mean measured rate over the interval is the Earth rate plus the gyro bias
    (:func:`zaru_residual`); no innovation series (counted)."""

    kind = "zaru"

    @staticmethod
    def used(problem) -> bool:
        return problem.settings.static.zero_rotation

    def __init__(self, ctx):
        t, w = ctx.t, ctx.imu.angular_rate_b
        samples, m = _static_samples(ctx)
        self.mean = {j: (w[j - m + 1:j + 1].mean(axis=0), float(t[j] - t[j - m])) for j in samples}
        st = ctx.problem.settings.static
        self.density2 = ctx.problem.imu.gyro_white_density**2 + st.rotation_sigma_rad_rtsec**2

    def event_samples(self) -> set[int]:
        return set(self.mean)

    def groups(self, ctx, j, x, x_prev, P, xb, ba, bg, states):
        if j not in self.mean:
            return []
        w_mean, span = self.mean[j]
        sl, cl = math.sin(x[0]), math.cos(x[0])
        w_ie_l = np.array([OMEGA_IE_RADPS * cl, 0.0, -OMEGA_IE_RADPS * sl])
        nu, H = zaru_residual(x, xb, ctx.model, w_ie_l, w_mean)
        return [Group(self.kind, ctx.t_list[j], nu, H, self.density2 / span, None, record=False)]


class Magnetometer(FilterMeasurement):
    """Eq. 3 for every magnetometer sample (:func:`mag_residual`). Samples do not make epochs: a sample is
    linearised at the nominal state of its own IMU sample and applied at the next epoch, the attitude error
    carried over the lag by the gyro-bias coupling. Which samples are used is decided before the pass
    (``ctx.mag_accept``, the shared model's gates): the rest are recorded as rejected. The next sample to apply
    is the counter ``tally["mag_pointer"]`` (kept with the filter's history, so that a pass can resume)."""

    kind = "mag"

    @staticmethod
    def used(problem) -> bool:
        return problem.mag is not None

    def __init__(self, ctx):
        p = ctx.problem
        t, start = ctx.t, ctx.start
        half = 0.5 * float(np.median(np.diff(t)))
        mt = p.run.mag_b.t_s
        sel = np.flatnonzero((mt >= t[start] - half) & (mt <= t[-1] + half))
        js = nearest_sample(t, mt[sel])
        keep = js >= start
        self.ev = np.column_stack([js[keep], sel[keep], mt[sel[keep]] - t[js[keep]]])
        mm = p.mag
        self.h_n = mm.field_n_uT
        v = mm.sample_variance()
        self.r = np.array((v, v, v))
        field = p.run.mag_b.field_b_uT
        accept = np.ones(len(field), bool) if ctx.mag_accept is None else np.asarray(ctx.mag_accept, bool)
        self.ok = accept.tolist()
        self.field = field.tolist()
        self.j = self.ev[:, 0].astype(np.int64).tolist()
        self.i = self.ev[:, 1].astype(np.int64).tolist()
        self.off = self.ev[:, 2].tolist()

    def groups(self, ctx, j, x, x_prev, P, xb, ba, bg, states):
        """The magnetometer samples up to sample j, each linearised at its own sample's nominal state."""
        out = []
        mp = ctx.tally["mag_pointer"]
        if mp >= len(self.j) or self.j[mp] > j:
            return out
        m = ctx.model
        theta = n_to_l_angle(x[0], x[1], ctx.lat0, ctx.lon0)
        h_l = tuple(rotate_n_to_l(self.h_n, theta).tolist())       # mag_residual adds the estimated δh
        dtm = m.nominal(xb, m.dtm)
        tj = ctx.t_list[j]
        bgx, bgy, bgz = bg.tolist()
        while mp < len(self.j) and self.j[mp] <= j:
            js, im, dt_off = self.j[mp], self.i[mp], self.off[mp]
            xs = x if js == j else states[js - ctx.start]
            wq = ctx.rate_at(js, dt_off + dtm)
            nu, H = mag_residual(xs, xb, m, h_l, self.field[im], (wq[0] - bgx, wq[1] - bgy, wq[2] - bgz), dt_off,
                                 tj - ctx.t_list[js])
            tm = ctx.t_list[js] + dt_off
            out.append(Group(self.kind, tm, nu, H, self.r, None if self.ok[im] else -1.0))
            mp += 1
        ctx.tally["mag_pointer"] = mp
        return out


class Realignment(FilterMeasurement):
    """After a reconstructed IMU stretch (a bridged gap, a clipped peak) whose predicted attitude σ exceeds
    ``realign_sigma_deg``, the attitude measured again from the GNSS velocity changes of the next seconds
    (:func:`.realign.realign`, with the magnetometer's mean where it is undisturbed): a direct measurement of φ
    in the eigen-axes of its covariance, exact at any size, where the GNSS updates alone would act on a
    linearisation tens of degrees off. No innovation series (counted)."""

    kind = "realign"

    def __init__(self, ctx):
        u = ctx.problem.imu.unknown
        self.at = set() if u is None else {b for _, b in u.spans}
        # a re-alignment window ends before the next gap (its samples are not measurements; a clipped peak's
        # reconstruction is close enough to pass through)
        tm = ctx.problem.run.imu_timing
        self.gap_starts = np.array(sorted(b.first for b in (tm.bridges if tm is not None else ())), dtype=np.int64)

    def window_end(self, ctx, j: int) -> float:
        """End of the window after epoch sample j: ``realign_window_s`` later, or the last sample before the next
        gap (its samples are not measurements)."""
        nxt = self.gap_starts[self.gap_starts > j]
        return min(ctx.t_list[j] + ctx.s.realign_window_s, ctx.t_list[int(nxt[0]) - 1] if nxt.size else math.inf)

    def field(self, ctx, j: int, x: tuple, P: np.ndarray, xb: np.ndarray) -> tuple | None:
        """The magnetometer samples of the window (disturbance estimate removed) and the variance of their mean,
        or None (no magnetometer, or a local anomaly: the mean's magnitude is off)."""
        mm = ctx.problem.mag
        if mm is None:
            return None
        mt = ctx.problem.run.mag_b.t_s
        tj = ctx.t_list[j]
        t_end = self.window_end(ctx, j)
        sel = (mt > tj) & (mt <= t_end)
        n = int(sel.sum())
        if n < 3:
            return None
        d_hat, d_var = np.zeros(3), 0.0
        for i in (ctx.model.dm, ctx.model.dmf):
            if i is not None:
                d_hat = d_hat + xb[i:i + 3]
                d_var += float(np.mean(np.diag(P[i:i + 3, i:i + 3])))
        m = ctx.problem.run.mag_b.field_b_uT[sel] - d_hat
        if not mm.magnitude_ok(m.mean(axis=0)[None])[0]:
            return None
        theta = n_to_l_angle(x[0], x[1], ctx.lat0, ctx.lon0)
        var = float(mm.block_variance(n, min(t_end - tj, ctx.s.realign_window_s))) + d_var
        return mt[sel], m, rotate_n_to_l(mm.field_n_uT, theta), var

    def groups(self, ctx, j, x, x_prev, P, xb, ba, bg, states):
        if j not in self.at:
            return []
        if math.degrees(math.sqrt(max(np.linalg.eigvalsh(P[6:9, 6:9])[-1], 0.0))) <= ctx.s.realign_sigma_deg:
            return []
        g = ctx.problem.gnss
        tj = ctx.t_list[j]
        t_end = self.window_end(ctx, j)
        sel = np.flatnonzero((g.t_s > tj) & (g.t_s <= t_end) & g.has_velocity & g.vel_axes.all(axis=1))
        if sel.size < 3:
            return []
        theta = n_to_l_angle(x[0], x[1], ctx.lat0, ctx.lon0)
        vel_l = np.array([rotate_n_to_l(g.vel_n[i], theta) for i in sel])
        R = R_of(x)
        imu = ctx.imu
        est = realign(ctx.t, imu.specific_force_b - ba, imu.angular_rate_b - bg, j, g.t_s[sel], vel_l,
                      g.vel_sigma_n[sel], np.array([0.0, 0.0, normal_gravity_scalar(x[0], x[2])]),
                      g.lever_arm_b_m, R, self.field(ctx, j, x, P, xb))
        if est is None:
            return []
        lam, V = np.linalg.eigh(0.5 * (est.cov_phi + est.cov_phi.T))
        keep = np.sqrt(lam) <= math.radians(MAX_SIGMA_DEG)      # a straight measures the tilt towards it only
        if not keep.any():
            return []
        H = np.zeros((3, ctx.model.n))
        H[:, 6:9] = np.where(keep[:, None], V.T, 0.0)
        nu = np.where(keep, V.T @ log_so3(est.R_lb @ R.T), 0.0)
        return [Group(self.kind, tj, nu, H, np.where(keep, lam, 1.0), None, record=False)]


def _raw_events(ctx) -> dict[int, list[tuple[int, float]]]:
    """{IMU sample: [(raw epoch index, dt_off)]}: each raw GNSS epoch at the IMU sample nearest it."""
    raw, t, start, n = ctx.problem.raw, ctx.t, ctx.start, len(ctx.t)
    half = 0.5 * float(np.median(np.diff(t)))
    sel = np.flatnonzero((raw.t_s >= t[start] - half) & (raw.t_s <= t[-1] + half))
    ev: dict[int, list] = {}
    for e, j in zip(sel, nearest_sample(t, raw.t_s[sel])):
        if j < start:
            continue
        j = max(int(j), min(start + 1, n - 1))
        ev.setdefault(j, []).append((int(e), float(raw.t_s[e] - t[j])))
    return ev


class _PerSatellite(FilterMeasurement):
    """A raw GNSS measurement of every satellite at each raw epoch, one 1-dof group per satellite gated on its own
    NIS: a multipath burst or a wrong ephemeris on one satellite is rejected there and the others stay. A
    subclass names its values, variances and gate in the raw model and evaluates its residual."""

    values = variances = gate = ""            # RawGnssModel attribute names

    def __init__(self, ctx):
        self.events = _raw_events(ctx)

    def event_samples(self) -> set[int]:
        return set(self.events)

    def residual(self, ctx, j, x, x_prev, xb, bg, rows, dt_off) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def groups(self, ctx, j, x, x_prev, P, xb, ba, bg, states):
        raw = ctx.problem.raw
        z, var, gate = getattr(raw, self.values), getattr(raw, self.variances), getattr(raw, self.gate)
        out = []
        for e, dt_off in self.events.get(j, ()):
            rows = np.array([r for r in raw.rows(e) if math.isfinite(z[r])], int)
            if not rows.size:
                continue
            nu, H = self.residual(ctx, j, x, x_prev, xb, bg, rows, dt_off)
            t = ctx.t_list[j] + dt_off
            out.extend(Group(self.kind, t, nu[q:q + 1], H[q:q + 1], var[r:r + 1], gate, label=str(raw.sat[r]))
                       for q, r in enumerate(rows))
        return out


class Pseudorange(_PerSatellite):
    """Each satellite's corrected pseudorange (:func:`pseudorange_residual`)."""

    kind, values, variances, gate = "pseudorange", "pseudorange_m", "var_pr_m2", "gate_pr"

    @staticmethod
    def used(problem) -> bool:
        return problem.raw is not None and problem.raw.use_pseudorange

    def residual(self, ctx, j, x, x_prev, xb, bg, rows, dt_off):
        m = ctx.model
        omega = (np.asarray(ctx.rate_at(j, dt_off + m.nominal(xb, m.dtg))) - bg) if m.dtg is not None else None
        return pseudorange_residual(x, xb, m, ctx.problem.raw, rows, dt_off, omega)[:2]


class RangeRate(_PerSatellite):
    """Each satellite's corrected range rate, the Doppler (:func:`range_rate_residual`): the velocity and the
    receiver clock's drift."""

    kind, values, variances, gate = "range_rate", "range_rate_mps", "var_rr_m2ps2", "gate_rr"

    @staticmethod
    def used(problem) -> bool:
        return problem.raw is not None and problem.raw.settings.use_range_rate

    def residual(self, ctx, j, x, x_prev, xb, bg, rows, dt_off):
        m = ctx.model
        omega = np.asarray(ctx.rate_at(j, dt_off + m.nominal(xb, m.dtg))) - bg
        accel_l = np.array([x[3] - x_prev[3], x[4] - x_prev[4], x[5] - x_prev[5]]) / ctx.dt_list[j]
        return range_rate_residual(x, xb, m, ctx.problem.raw, rows, omega, dt_s=dt_off, accel_l=accel_l)


class Carrier(FilterMeasurement):
    """Each satellite's carrier, time-differenced from the previous raw epoch of its unbroken arc
    (:func:`carrier_residual`): the change of range to millimetres, a precise velocity. The receiver clock's
    increment over the interval is b − b' (the clone ``clk_prev``); a cycle slip the receiver did not flag is
    screened first on the epoch's residuals with their median (the clock increment) taken out, against the noise
    and the predicted velocity's share of S — the shared first-pass rule, as the graph's — then gated on its NIS."""

    kind = "carrier"

    @staticmethod
    def used(problem) -> bool:
        return problem.raw is not None and bool(np.isfinite(problem.raw.carrier_delta_m).any())

    def __init__(self, ctx):
        self.events = _raw_events(ctx)
        self.at = {e: (j, off) for j, evs in self.events.items() for e, off in evs}

    def event_samples(self) -> set[int]:
        return set(self.events)

    def groups(self, ctx, j, x, x_prev, P, xb, ba, bg, states):
        raw, m = ctx.problem.raw, ctx.model
        z = raw.carrier_delta_m
        out = []
        for e, dt_off in self.events.get(j, ()):
            rows = np.array([r for r in raw.rows(e) if math.isfinite(z[r])], int)
            if not rows.size:
                continue
            p = int(raw.carrier_prev_epoch[rows[0]])
            if p not in self.at or not ctx.start <= self.at[p][0] < j:
                continue
            j_p, dt_p = self.at[p]
            seg = np.array([st[3:6] for st in states[j_p - ctx.start:]] + [x[3:6]], float)
            dts = np.asarray(ctx.dt_list[j_p + 1:j + 1], float)
            disp = (0.5 * (seg[:-1] + seg[1:]) * dts[:, None]).sum(axis=0)
            dt_ep = float(raw.t_s[e] - raw.t_s[p])
            # ∫(s − t') f ds = v Δt − ∫v ds − g Δt²/2 (by parts, f = v̇ − g; the Coriolis term is µm)
            g_l = np.array([0.0, 0.0, normal_gravity_scalar(x[0], x[2])])
            moment = seg[-1] * dt_ep - disp - 0.5 * dt_ep ** 2 * g_l
            nu, H = carrier_residual(x, states[j_p - ctx.start], xb, m, raw, rows, dt_off, dt_p, disp, dt_ep,
                                     moment)
            var = raw.var_cp_m2[rows]
            gate = np.full(rows.size, raw.gate_cp)
            if rows.size >= 2:
                Hn = H.copy()
                Hn[:, [m.clk, m.clk_prev]] = 0.0
                s_pred = np.einsum("ij,jk,ik->i", Hn, P, Hn)
                gate[(nu - np.median(nu)) ** 2 / (var + s_pred) > raw.gate_cp] = -1.0
            t = ctx.t_list[j] + dt_off
            out.extend(Group(self.kind, t, nu[q:q + 1], H[q:q + 1], var[q:q + 1], float(gate[q]),
                             label=str(raw.sat[r])) for q, r in enumerate(rows))
        return out


# The error-state filter's measurements, in the order each epoch applies them. A new measurement type is a class
# above and its place here.
FILTER_MEASUREMENTS: tuple[type[FilterMeasurement], ...] = (
    Realignment, ZeroVelocity, ZeroRotation, GnssPosition, GnssVelocity, Magnetometer, Pseudorange, RangeRate, Carrier)


def filter_measurements(ctx) -> list[FilterMeasurement]:
    """The measurement objects of the filter ``ctx``'s run, in application order."""
    return [cls(ctx) for cls in FILTER_MEASUREMENTS if cls.used(ctx.problem)]
