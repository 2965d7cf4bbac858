"""From optimized keyframes to the full-rate trajectory, its covariance and the post-fit residuals.

States between keyframes are propagated from the preceding keyframe with its estimated bias, by the same
exact piecewise-constant integration as the preintegration (:mod:`skinav_graph.solvers.graph.motion`); the
mismatch at the next keyframe (the IMU factor's residual) is spread over the interval so the trajectory is
continuous: linearly, except position and velocity over reconstructed IMU samples (bridge of white
acceleration noise). The covariance at a keyframe is its joint marginal (pose, velocity, bias),
converted from GTSAM's tangent spaces to the cov_nav convention, and between keyframes it is propagated
forward with the error-state model of the strapdown (position, velocity, φ_n, accelerometer and gyro bias)
and the IMU noise; this ignores the information of the next keyframe, so it is slightly conservative in the
middle of an interval.
"""
from __future__ import annotations

import numpy as np

from ...data.samples import Trajectory
from ...nav.rotations import exp_so3, log_so3, quat_wxyz_from_R, skew
from ...data.solution import Innovations
from .model import GraphModel, KeyframeStates, MagBlocks
from .motion import piece_motion


def gtsam_to_nav(R_nb: np.ndarray) -> np.ndarray:
    """(K, 15, 15) Jacobians from GTSAM's (θ_b, δp_b, δv_n, δb_a, δb_g) to (δp_n, δv_n, φ_n, δb_a, δb_g)."""
    K = R_nb.shape[0]
    T = np.zeros((K, 15, 15))
    T[:, 0:3, 3:6] = R_nb
    T[:, 3:6, 6:9] = np.eye(3)
    T[:, 6:9, 0:3] = R_nb
    T[:, 9:15, 9:15] = np.eye(6)
    return T


def full_rate(model: GraphModel, st: KeyframeStates, cov_gtsam: np.ndarray | None
              ) -> tuple[Trajectory, np.ndarray | None, np.ndarray | None]:
    """Trajectory at every IMU sample from keyframe states and (optionally) their (K, 15 [+ 1], ...) joint
    marginals in GTSAM's ordering [X(k) (rotation, translation), V(k), B(k) (accel, gyro)] [, the IMU–GNSS time
    offset]; with the offset, also its variance (N,) and its covariance with the navigation states (N, 9) at
    every sample (else None, None)."""
    kf = model.kf
    imu = model.imu
    n = len(imu)
    mo = piece_motion(kf, imu.specific_force_b, imu.angular_rate_b, st.accel_bias_b[:-1], st.gyro_bias_b[:-1])
    iv = model.interval_of_piece
    tau = mo.tau_s
    g = model.gravity_n[iv]
    w_ie = model.omega_ie_n
    Ri = st.R_nb[iv]
    vi = st.vel_n[iv]
    pi = st.pos_n[iv]
    cor = np.cross(np.broadcast_to(w_ie, vi.shape), vi)
    R = exp_so3(-w_ie[None, :] * tau[:, None]) @ Ri @ mo.dR
    v = vi + g * tau[:, None] - 2.0 * cor * tau[:, None] + np.einsum("pij,pj->pi", Ri, mo.dv_b)
    p = pi + vi * tau[:, None] + 0.5 * g * (tau**2)[:, None] - cor * (tau**2)[:, None] + np.einsum("pij,pj->pi", Ri, mo.dp_b)

    # Spread the closure mismatch at the next keyframe linearly over the interval — except over reconstructed
    # IMU samples (a bridged gap, a clipped peak), where the mismatch is large: there position and velocity
    # follow the bridge of white acceleration noise, so that the position correction is the integral of the
    # velocity correction.
    last = kf.piece_start[1:] - 1
    dt_int = np.diff(kf.t_s)
    d_p = st.pos_n[1:] - p[last]
    d_v = st.vel_n[1:] - v[last]
    d_phi = log_so3(st.R_nb[1:] @ np.swapaxes(R[last], 1, 2))
    frac = (tau / dt_int[iv])[:, None]
    p = p + frac * d_p[iv]
    v = v + frac * d_v[iv]
    unknown = np.flatnonzero(model.unknown_interval[iv])
    if unknown.size:
        (kpp, kpv), (kvp, kvv) = _acceleration_bridge(tau[unknown], dt_int[iv[unknown]])
        ivu, fu = iv[unknown], frac[unknown]
        p[unknown] += kpp[:, None] * d_p[ivu] + kpv[:, None] * d_v[ivu] - fu * d_p[ivu]
        v[unknown] += kvp[:, None] * d_p[ivu] + kvv[:, None] * d_v[ivu] - fu * d_v[ivu]
    R = exp_so3(frac * d_phi[iv]) @ R

    sel = np.flatnonzero(kf.piece_end_is_sample)
    idx = kf.piece_sample[sel]
    pos = np.empty((n, 3))
    vel = np.empty((n, 3))
    Rs = np.empty((n, 3, 3))
    ba = np.empty((n, 3))
    bg = np.empty((n, 3))
    pos[0], vel[0], Rs[0] = st.pos_n[0], st.vel_n[0], st.R_nb[0]
    ba[0], bg[0] = st.accel_bias_b[0], st.gyro_bias_b[0]
    pos[idx], vel[idx], Rs[idx] = p[sel], v[sel], R[sel]
    ba[idx], bg[idx] = st.accel_bias_b[iv[sel]], st.gyro_bias_b[iv[sel]]

    cov = sig_b = var_t = cross = None
    if cov_gtsam is not None:
        n_x = cov_gtsam.shape[1]
        T = np.zeros((len(st.R_nb), n_x, n_x))
        T[:, :15, :15] = gtsam_to_nav(st.R_nb)
        T[:, 15:, 15:] = np.eye(n_x - 15)
        P_kf = T @ cov_gtsam @ np.swapaxes(T, 1, 2)
        cov = np.empty((n, 9, 9))
        var_b = np.empty((n, 6))
        cov[0] = P_kf[0, :9, :9]
        var_b[0] = np.diagonal(P_kf[0, 9:15, 9:15])
        if n_x > 15:                   # the time offset: constant, its covariance with the state is carried
            var_t = np.empty(n)
            cross = np.empty((n, 9))
            var_t[0], cross[0] = P_kf[0, 15, 15], P_kf[0, :9, 15]
        _propagate_cov(model, st, mo, P_kf, cov, var_b, cross, var_t)
        sig_b = np.sqrt(np.maximum(var_b, 0.0))
        # the vibration shakes velocity and attitude by a bounded amount the keyframe states do not follow
        cov[:, 3:6, 3:6] += np.diag(model.problem.imu.vibration_sigma_v_mps**2)
        cov[:, 6:9, 6:9] += np.diag(model.problem.imu.vibration_sigma_theta_rad**2)
    traj = Trajectory(t_s=imu.t_s, pos_n=pos, vel_n=vel, quat_nb_wxyz=quat_wxyz_from_R(Rs), cov_nav=cov,
                      accel_bias_b=ba, gyro_bias_b=bg, sigma_bias=sig_b)
    return traj, var_t, cross


def _acceleration_bridge(tau: np.ndarray, T: np.ndarray):
    """Gains K(τ) with (δp, δv)(τ) = K(τ) (δp, δv)(T) for white acceleration noise started at zero at τ = 0
    and known at T: K = Q(τ) Φ(T − τ)ᵀ Q(T)⁻¹ with Q(t) = [[t³/3, t²/2], [t²/2, t]] and Φ(s) = [[1, s], [0, 1]]
    (the noise density cancels). K(0) = 0, K(T) = I."""
    T = np.where(T > 0, T, 1.0)
    s = T - tau
    a11, a12, a21, a22 = tau**3 / 3 + s * tau**2 / 2, tau**2 / 2, tau**2 / 2 + s * tau, tau
    c = 12.0 / T**4
    i11, i12, i22 = c * T, -c * T**2 / 2, c * T**3 / 3
    return ((a11 * i11 + a12 * i12, a11 * i12 + a12 * i22), (a21 * i11 + a22 * i12, a21 * i12 + a22 * i22))


def _propagate_cov(model: GraphModel, st: KeyframeStates, mo, P_kf: np.ndarray, cov: np.ndarray,
                   var_b: np.ndarray, cross: np.ndarray | None = None, var_t: np.ndarray | None = None,
                   block: int = 512) -> None:
    """Covariance at every IMU sample after the first, propagated from its interval's keyframe with the
    error-state model and the interval's IMU noise densities (those of the IMU factor), written into
    ``cov`` (n, 9, 9, symmetrized) and ``var_b`` (n, 6); with a time offset (``P_kf`` 16 × 16) its covariance
    with the state, propagated alike (the offset does not move), into ``cross`` (n, 9) and ``var_t`` (n,).

    The intervals go ``block`` at a time; inside a block the loop runs over the position in the interval, numpy
    over the intervals, with every per-piece factor (attitude, F blocks, noise) computed before the loop and
    the full-block arrays updated in place while every interval of the block is still running."""
    kf = model.kf
    nint = len(kf) - 1
    qi = max(model.s.integration_sigma, 1e-9) ** 2
    q_bias = model.bias.driving_density2()
    for b0 in range(0, nint, block):
        _propagate_block(model, st, mo, P_kf, cov, var_b, cross, var_t, b0, min(b0 + block, nint), qi, q_bias)


def _propagate_block(model, st, mo, P_kf, cov, var_b, cross, var_t, b0: int, b1: int, qi: float,
                     q_bias: np.ndarray) -> None:
    kf = model.kf
    first = kf.piece_start[b0:b1]
    count = kf.piece_start[b0 + 1:b1 + 1] - first
    a, b = int(kf.piece_start[b0]), int(kf.piece_start[b1])       # the pieces of the block
    qba, qbg = q_bias[:3], q_bias[3:]
    ends = kf.piece_end_is_sample
    eye3 = np.eye(3)
    iv = model.interval_of_piece[a:b]
    h_all = kf.piece_dt[a:b]
    Rn_all = st.R_nb[iv] @ mo.dR_start[a - mo.offset:b - mo.offset]       # attitude at the start of each piece
    fn_all = np.einsum("kij,kj->ki", Rn_all, mo.f_b[a - mo.offset:b - mo.offset])
    S_all = -skew(fn_all) * h_all[:, None, None]
    M_all = -Rn_all * h_all[:, None, None]
    Qv_all = (Rn_all * model._acc_var[iv][:, None, :]) @ np.swapaxes(Rn_all, 1, 2) * h_all[:, None, None]
    Qg_all = (Rn_all * model._gyr_var[iv][:, None, :]) @ np.swapaxes(Rn_all, 1, 2) * h_all[:, None, None]
    n = b1 - b0
    cur = P_kf[b0:b1, :15, :15].copy()
    cur_x = P_kf[b0:b1, :15, 15].copy() if cross is not None else None
    F_all = np.broadcast_to(np.eye(15), (n, 15, 15)).copy()      # identity and zero blocks stay
    # the products go into buffers reused every step: allocating them afresh was 3x slower (freed memory
    # goes back to the OS and is page-faulted in again)
    FP, nxt = np.empty_like(cur), np.empty_like(cur)
    for m in range(int(count.max()) if n else 0):
        act = np.flatnonzero(count > m)
        full = act.size == n
        idx = first[act] + m - a                                  # pieces, relative to the block's first
        h = h_all[idx]
        if full:
            F = F_all
        else:
            F = np.broadcast_to(np.eye(15), (act.size, 15, 15)).copy()
        F[:, 0:3, 3:6] = eye3 * h[:, None, None]
        F[:, 3:6, 6:9] = S_all[idx]
        F[:, 3:6, 9:12] = M_all[idx]
        F[:, 6:9, 12:15] = M_all[idx]
        if full:
            np.matmul(np.matmul(F, cur, out=FP), np.swapaxes(F, 1, 2), out=nxt)
            Pm = nxt
        else:
            Pm = F @ cur[act] @ np.swapaxes(F, 1, 2)
        Pm[:, 0:3, 0:3] += eye3 * (qi * h)[:, None, None]
        Pm[:, 3:6, 3:6] += Qv_all[idx]
        Pm[:, 6:9, 6:9] += Qg_all[idx]
        Pm[:, 9:12, 9:12] += np.diag(qba)[None] * h[:, None, None]
        Pm[:, 12:15, 12:15] += np.diag(qbg)[None] * h[:, None, None]
        if full:
            cur, nxt = Pm, cur
        else:
            cur[act] = Pm
        out = ends[idx + a]
        j = kf.piece_sample[idx[out] + a]
        P9 = Pm[out, :9, :9]
        cov[j] = 0.5 * (P9 + np.swapaxes(P9, 1, 2))
        var_b[j] = np.diagonal(Pm[out, 9:, 9:], axis1=1, axis2=2)
        if cur_x is not None:
            cur_x[act] = np.einsum("kij,kj->ki", F, cur_x[act])
            cross[j] = cur_x[act][out, :9]
            var_t[j] = P_kf[b0 + act[out], 15, 15]


# ---- post-fit residuals ------------------------------------------------------------------------------------
def innovations(model: GraphModel, st: KeyframeStates, blocks: MagBlocks | None) -> tuple[Innovations, ...]:
    """Post-fit residuals (measured − predicted) with the measurement sigmas of the shared models.

    One rule for the accept flag, the models': a measurement is rejected when its normalised residual squared
    exceeds the χ² gate of its model (for a partial GNSS velocity with its number of components); a GNSS
    position also when the screening flagged it (it was not used); a magnetometer block also when its field
    magnitude fails the norm gate (with its neighbours)."""
    out = []
    fixes = model.in_span
    g = model.gnss_model
    def offset_at(kf: np.ndarray) -> np.ndarray:
        """(n, 1) the IMU–GNSS offset keyframes ``kf`` were solved with (chunked: each chunk's own estimate)."""
        if not model.estimate_offset_gnss:
            return np.zeros((len(kf), 1))
        if st.offsets_kf is not None:
            return st.offsets_kf[kf][:, None]
        return np.full((len(kf), 1), st.time_offset_gnss_s)

    if fixes.size:
        k = model.kf_of_fix[fixes]
        pred = g.predicted_position(st.pos_n[k], st.R_nb[k])
        if model.estimate_offset_gnss:          # the antenna at IMU time t + δt
            pred = pred + offset_at(k) * np.array([st.vel_n[kk] + model.antenna_rate_term(int(kk), st.R_nb[kk],
                                                                                         st.gyro_bias_b[kk])
                                                   for kk in k])
        r = model.gnss_pos_n[fixes] - pred
        sig = model.fix_sigma_total[fixes]
        nis = np.sum((r / sig) ** 2, axis=1)
        out.append(Innovations("gnss_pos", g.t_s[fixes], r, sig, nis,
                               (nis <= model.gnss_gate[3]) & g.position_ok[fixes]))
        hv = fixes[model.fix_has_vel[fixes]]
        if hv.size:
            kv = model.kf_of_fix[hv]
            arm_v = np.array([model.fix_velocity_term(int(i), st.R_nb[kk], st.gyro_bias_b[kk]) for i, kk in zip(hv, kv)])
            if model.estimate_offset_gnss:
                arm_v = arm_v + offset_at(kv) * np.array([model.fix_velocity_rate(int(i), st.R_nb[kk], st.vel_n[kk],
                                                                                  st.accel_bias_b[kk],
                                                                                  st.gyro_bias_b[kk])
                                                          for i, kk in zip(hv, kv)])
            axes = g.vel_axes[hv]
            rv = np.where(axes, g.vel_n[hv] - (st.vel_n[kv] + arm_v), np.nan)
            sv = np.where(axes, g.vel_sigma_n[hv], np.nan)
            nis_v = np.nansum((rv / sv) ** 2, axis=1)
            gate = np.array([model.gnss_gate[int(n)] for n in axes.sum(axis=1)])
            out.append(Innovations("gnss_vel", g.t_s[hv], np.nan_to_num(rv), np.nan_to_num(sv, nan=np.inf), nis_v,
                                   nis_v <= gate))
    if blocks is not None and len(blocks.keyframe):
        d = st.mag_bias_b if st.mag_bias_b is not None else np.zeros((model.n_mag_cells, 3))
        # chunked: each block at the field error its chunk was solved with (the next chunk's would misfit the
        # first chunk's disturbance cells, which absorbed the difference: residuals 2× their σ on a right solution)
        field = (lambda q: st.field_kf[blocks.keyframe[q]]) if st.field_kf is not None else (lambda q: st.field_error_n)
        rm = np.array([model.mag_residual(q, blocks, st.R_nb[blocks.keyframe[q]], d[blocks.cell[q]], field(q))
                       for q in range(len(blocks.keyframe))])
        sm = np.array([model.mag_sigma(q, blocks) for q in range(len(blocks.keyframe))])
        nis_m = np.sum((rm / sm) ** 2, axis=1)
        ok = (model.mag_gate(blocks, st.mag_bias_b, st.field_error_n)
              & ~model.block_neighbours(blocks, nis_m > model.mag_gate_nis))
        out.append(Innovations("mag", model.kf.t_s[blocks.keyframe], rm, sm, nis_m, ok))
    zk = np.flatnonzero(model.static_kf)
    if zk.size:
        rz = -st.vel_n[zk]
        sz = np.full_like(rz, model.zupt_sigma)
        out.append(Innovations("zupt", model.kf.t_s[zk], rz, sz, np.sum((rz / sz) ** 2, axis=1),
                               np.ones(zk.size, bool)))
    return tuple(out)


__all__ = ["full_rate", "innovations", "gtsam_to_nav"]
