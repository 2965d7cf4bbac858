"""The forward pass: strapdown at every IMU sample, covariance at every covariance epoch, closed-loop updates.

Covariance epochs are every ``covariance_interval_s`` while moving, at every zero-velocity update while at
rest, at every GNSS fix (each processed at the IMU sample nearest its time stamp, the offset taken into the
model) and at the last sample.
At an epoch the transition Φ over the interval since the previous epoch is built from the interval's
specific-force increment and mean attitude (:class:`.model.Transition`), P⁻ = Φ P⁺ Φᵀ + Q_d, then all the
epoch's measurements are stacked into one update linearised at the predicted nominal state: each group
(a GNSS position, a GNSS velocity, one magnetometer sample, ...) is gated on its own chi-square NIS from
its block of S, the accepted ones are applied together in Joseph form, and the estimate is fed back into
the nominal state (closed loop: the error state is zero after every epoch).

Magnetometer samples do not make epochs: a sample is linearised at the nominal state of its own IMU sample
(stored) and applied at the next epoch, with the attitude error carried over the lag by the gyro-bias
coupling φ(t_m) = φ(t_e) + R_lb δb_g (t_e - t_m) (the white gyro noise over ≤ 0.1 s is ~0.01° and ignored).

The history keeps, per epoch, P⁺, P⁻, Φ and the total correction, which is what the RTS smoother needs.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2

from ..alignment import Alignment, static_intervals
from ..data import Run
from ..earth import OMEGA_IE_RADPS, reference_field_n_uT
from ..strapdown import from_n, state_tuple, step_tuple
from . import model as mdl
from .model import ErrorModel, Transition
from .settings import EkfSettings


@dataclass
class ForwardHistory:
    """What the forward pass leaves for the smoother and the output."""

    start: int                         # IMU index of the initial state
    states: np.ndarray                 # (N - start, 15) nominal state after the updates at each sample
    epoch_index: np.ndarray            # (E,) IMU sample index of each covariance epoch (epoch 0 = start)
    P_plus: np.ndarray                 # (E, n, n) after the updates
    P_minus: np.ndarray                # (E, n, n) before them (epoch 0: the prior)
    Phi: np.ndarray                    # (E, n, n) transition from the previous epoch (epoch 0: identity)
    dx: np.ndarray                     # (E, n) correction applied at the epoch
    xb: np.ndarray                     # (E, n) nominal bias/d_m/e_g states after the epoch's updates
    innovations: dict = field(default_factory=dict)   # kind -> dict of lists
    counts: dict = field(default_factory=dict)


def _nis3(s00: float, s01: float, s02: float, s11: float, s12: float, s22: float,
          n0: float, n1: float, n2: float) -> float:
    """νᵀ S⁻¹ ν for a symmetric 3x3 S (cofactors; ~30x faster than numpy.linalg on one small block)."""
    c00 = s11 * s22 - s12 * s12
    c01 = s02 * s12 - s01 * s22
    c02 = s01 * s12 - s02 * s11
    c11 = s00 * s22 - s02 * s02
    c12 = s01 * s02 - s00 * s12
    c22 = s00 * s11 - s01 * s01
    det = s00 * c00 + s01 * c01 + s02 * c02
    return (n0 * (c00 * n0 + c01 * n1 + c02 * n2) + n1 * (c01 * n0 + c11 * n1 + c12 * n2)
            + n2 * (c02 * n0 + c12 * n1 + c22 * n2)) / det


def _events(run: Run, al: Alignment, settings: EkfSettings, use_mag: bool, start: int):
    """Measurement events: {j: [(kind, i, dt_off), ...]} for the epoch samples (GNSS, zero velocity), the
    magnetometer samples as (sample index, mag index, dt_off) sorted by sample, and the ZARU mean rates."""
    t = run.imu_b.t_s
    n = len(t)
    ev: dict[int, list] = {}

    def nearest(ts: np.ndarray) -> np.ndarray:
        j = np.clip(np.searchsorted(t, ts), 1, n - 1)
        return np.where(np.abs(t[j - 1] - ts) <= np.abs(t[j] - ts), j - 1, j)

    half = 0.5 * float(np.median(np.diff(t)))
    g = run.gnss
    sel = np.flatnonzero((g.t_s >= t[start] - half) & (g.t_s <= t[-1] + half))
    for i, j in zip(sel, nearest(g.t_s[sel])):
        if j < start:
            continue
        if j == start:          # the filter starts after the initial epoch: take it one sample later
            j = min(start + 1, n - 1)
        ev.setdefault(int(j), []).append(("gnss_pos", int(i), float(g.t_s[i] - t[j])))
        if settings.use_gnss_velocity and g.vel_n is not None and np.isfinite(g.vel_n[i]).any():
            ev[int(j)].append(("gnss_vel", int(i), float(g.t_s[i] - t[j])))
    mag = np.zeros((0, 3))
    if use_mag:
        mt = run.mag_b.t_s
        sel = np.flatnonzero((mt >= t[start] - half) & (mt <= t[-1] + half))
        js = nearest(mt[sel])
        keep = js >= start
        mag = np.column_stack([js[keep], sel[keep], mt[sel[keep]] - t[js[keep]]])
    zaru_mean = {}
    if settings.zupt:
        dt = float(np.median(np.diff(t)))
        m = max(1, int(round(settings.zupt_interval_s / dt)))
        w = run.imu_b.angular_rate_b
        for a, b in static_intervals(al.static_mask, t):
            for j in range(max(a, start) + m, b, m):
                ev.setdefault(j, []).insert(0, ("zupt", -1, 0.0))
                if settings.zaru:
                    zaru_mean[j] = (w[j - m + 1:j + 1].mean(axis=0), float(t[j] - t[j - m]))
    return ev, mag, zaru_mean


def forward(run: Run, al: Alignment, settings: EkfSettings, model: ErrorModel, P0: np.ndarray, xb0: np.ndarray,
            use_mag: bool, progress=None) -> ForwardHistory:
    imu = run.imu_b
    frame = run.frame
    t = imu.t_s
    N = len(t)
    start = al.index
    n = model.n
    ev, mag_ev, zaru_mean = _events(run, al, settings, use_mag, start)
    dt_med = float(np.median(np.diff(t)))
    k_cov = max(1, int(round(settings.covariance_interval_s / dt_med)))
    regular = np.arange(start + k_cov, N, k_cov)
    if settings.zupt:
        # at rest the zero-velocity epochs suffice: nothing turns or accelerates between them
        still = np.zeros(N, bool)
        for a, b in static_intervals(al.static_mask, t):
            still[a:b] = True
        regular = regular[~still[regular]]
    epoch_set = set(regular.tolist()) | set(ev) | {N - 1}   # the last sample closes the history
    epoch_set.discard(start)
    epochs = np.array([start] + sorted(j for j in epoch_set if start < j < N), dtype=np.int64)
    E = len(epochs)
    P_plus = np.empty((E, n, n))
    P_minus = np.empty((E, n, n))
    Phi_h = np.empty((E, n, n))
    dx_h = np.zeros((E, n))
    xb_h = np.empty((E, n))

    # measurement constants
    lat0, lon0 = frame.lat0_rad, frame.lon0_rad
    arm = np.asarray(run.lever_arm_b_m, float)
    g = run.gnss
    gscale = run.gnss_model.sigma_scale * settings.gnss_sigma_scale
    gnss_lat = np.radians(g.lat_deg).tolist()
    gnss_lon = np.radians(g.lon_deg).tolist()
    gnss_h = g.height_m.tolist()
    gnss_var = (g.sigma_pos_n * gscale) ** 2
    if model.eg is not None:
        gm = run.gnss_model
        white_model = gscale * np.array([gm.pos_white_h_m, gm.pos_white_h_m, gm.pos_white_v_m])
        gnss_var = np.maximum(gnss_var - model.gnss_gm_sigma**2, np.maximum(white_model, 1e-3) ** 2)
    gvel_var = gvel_have = None
    if g.vel_n is not None:
        gvel_have = np.isfinite(g.vel_n)
        gvel_var = np.where(gvel_have, (np.nan_to_num(g.sigma_vel_n, nan=1.0) * gscale) ** 2, 1e8)
    h_n = np.zeros(3)
    mag_var = 0.0
    mag_field = np.zeros((0, 3))
    if use_mag:
        mm = run.mag_model
        h_n = reference_field_n_uT(frame.lat0_deg, frame.lon0_deg, frame.h0_m, run.date)
        mag_var = (mm.noise_sigma_uT * settings.mag_sigma_scale) ** 2
        if model.dm is None:
            mag_var += mm.residual_bias_sigma_uT**2
        mag_field = run.mag_b.field_b_uT
    mag_list = mag_field.tolist()
    mag_r = (mag_var, mag_var, mag_var)
    mag_j = mag_ev[:, 0].astype(np.int64).tolist()
    mag_i = mag_ev[:, 1].astype(np.int64).tolist()
    mag_off = mag_ev[:, 2].tolist()
    n_mag = len(mag_j)
    zupt_var = settings.zupt_sigma_mps**2
    gyr_white = mdl.vec3(run.imu_model.gyro_noise_density) ** 2
    gate3 = float(chi2.ppf(settings.gate_probability, 3))
    gate_mag = float(chi2.ppf(settings.mag_gate_probability, 3))
    mag_hold_until = -math.inf
    innov = {k: {"t": [], "res": [], "sig": [], "nis": [], "acc": []} for k in ("gnss_pos", "gnss_vel", "mag", "zupt")}
    counts = {"gnss_pos": 0, "gnss_vel": 0, "mag": 0, "zupt": 0, "zaru": 0, "gnss_pos_rejected": 0,
              "gnss_vel_rejected": 0, "mag_rejected": 0, "gnss_pos_forced": 0}
    consecutive_rejects = 0
    I_n = np.eye(n)

    # initial state
    x = state_tuple(from_n(frame, al.pos_n, al.vel_n, al.R_nb))
    xb = xb0.copy()
    P = P0.copy()
    P_plus[0] = P
    P_minus[0] = P
    Phi_h[0] = I_n
    xb_h[0] = xb
    f_list = imu.specific_force_b.tolist()
    w_list = imu.angular_rate_b.tolist()
    dt_list = imu.dt_s.tolist()
    t_list = t.tolist()
    transition = Transition(model)

    def rate_at(jj: int, off: float) -> tuple[float, float, float]:
        """Measured angular rate at t[jj] + off: sample jj is the mean over (t[jj-1], t[jj]], so interpolate
        linearly between the interval midpoints (the sample's own rate would be off by ω̇ dt/2)."""
        tq = t_list[jj] + off
        if jj + 1 < N and tq >= t_list[jj + 1] - 0.5 * dt_list[jj + 1]:
            lo = jj + 1
        elif tq >= t_list[jj] - 0.5 * dt_list[jj]:
            lo = jj
        else:
            lo = jj - 1
        lo = min(max(lo, 1), N - 2)
        m0 = t_list[lo] - 0.5 * dt_list[lo]
        m1 = t_list[lo + 1] - 0.5 * dt_list[lo + 1]
        a = (tq - m0) / (m1 - m0)
        w0, w1 = w_list[lo], w_list[lo + 1]
        return (w0[0] + a * (w1[0] - w0[0]), w0[1] + a * (w1[1] - w0[1]), w0[2] + a * (w1[2] - w0[2]))

    decay = np.ones(n)
    gm_idx = np.flatnonzero(model.inv_tau > 0)
    states = [x]
    e = 1
    next_epoch = int(epochs[1]) if E > 1 else N
    t_prev_epoch = t_list[start]
    R_prev = mdl.R_of(x)
    dV0 = dV1 = dV2 = 0.0
    ba, ka, bg, kg = mdl.sensor_correction(xb, model)
    bax, bay, baz = ba.tolist()
    kax, kay, kaz = ka.tolist()
    bgx, bgy, bgz = bg.tolist()
    kgx, kgy, kgz = kg.tolist()
    F0 = F1 = F2 = W0 = W1 = W2 = 0.0        # ∫ f_b dt, ∫ ω_b dt over the covariance interval
    mp = 0                                   # next magnetometer event (those at the start go to epoch 1)
    prog_every = max(1, (N - start) // 50)
    for j in range(start + 1, N):
        fj = f_list[j]
        wj = w_list[j]
        x_prev = x
        dtj = dt_list[j]
        fx, fy, fz = (fj[0] - bax) * kax, (fj[1] - bay) * kay, (fj[2] - baz) * kaz
        wx, wy, wz = (wj[0] - bgx) * kgx, (wj[1] - bgy) * kgy, (wj[2] - bgz) * kgz
        x, dv = step_tuple(x, fx, fy, fz, wx, wy, wz, dtj)
        dV0 += dv[0]
        dV1 += dv[1]
        dV2 += dv[2]
        F0 += fx * dtj
        F1 += fy * dtj
        F2 += fz * dtj
        W0 += wx * dtj
        W1 += wy * dtj
        W2 += wz * dtj
        if j == next_epoch:
            # ---- covariance propagation over the interval since the previous epoch
            tj = t_list[j]
            dt_int = tj - t_prev_epoch
            R_now = mdl.R_of(x)
            Phi, Qd = transition(dt_int, 0.5 * (R_prev + R_now), (dV0, dV1, dV2), x[0], x[2], x[3:6],
                                 (F0, F1, F2), (W0, W1, W2))
            P = Phi @ P @ Phi.T + Qd
            decay[gm_idx] = np.exp(-model.inv_tau[gm_idx] * dt_int)
            xb = xb * decay
            Phi_h[e] = Phi
            P_minus[e] = P

            # ---- measurement groups of this epoch, all linearised at the predicted nominal state
            groups = []          # (kind, t, nu, H, R_diag, gate)
            for kind, i, dt_off in ev.get(j, ()):
                if kind == "gnss_pos":
                    nu, H = mdl.gnss_pos_residual(x, xb, model, arm, dt_off, gnss_lat[i], gnss_lon[i], gnss_h[i])
                    gate = None if consecutive_rejects >= settings.max_consecutive_gnss_rejections else gate3
                    groups.append((kind, tj + dt_off, nu, H, gnss_var[i], gate))
                elif kind == "gnss_vel":
                    theta = mdl.n_to_l_angle(x[0], x[1], lat0, lon0)
                    have = gvel_have[i]
                    v_l = mdl.rotate_n_to_l(np.where(have, g.vel_n[i], 0.0), theta)
                    sl, cl = math.sin(x[0]), math.cos(x[0])
                    RM, RN = mdl.radii(x[0])
                    w_il = np.array([OMEGA_IE_RADPS * cl + x[4] / (RN + x[2]), -x[3] / (RM + x[2]),
                                     -OMEGA_IE_RADPS * sl - x[4] * sl / cl / (RN + x[2])])
                    accel_l = np.array([x[3] - x_prev[3], x[4] - x_prev[4], x[5] - x_prev[5]]) / dt_list[j]
                    wq = rate_at(j, dt_off)
                    omega = np.array(((wq[0] - bgx) * kgx, (wq[1] - bgy) * kgy, (wq[2] - bgz) * kgz))
                    nu, H = mdl.gnss_vel_residual(x, xb, model, arm, omega, w_il, accel_l, dt_off, v_l,
                                                  (kgx, kgy, kgz))
                    if not have.all():      # e.g. NMEA: horizontal only; the missing axis carries no information
                        nu = np.where(have, nu, 0.0)
                    groups.append((kind, tj + dt_off, nu, H, gvel_var[i], gate3))
                else:   # zero velocity (+ zero angular rate)
                    nu, H = mdl.zupt_residual(x, model)
                    groups.append(("zupt", tj, nu, H, (zupt_var, zupt_var, zupt_var), None))
                    if j in zaru_mean:
                        w_mean, span = zaru_mean[j]
                        sl, cl = math.sin(x[0]), math.cos(x[0])
                        w_ie_l = np.array([OMEGA_IE_RADPS * cl, 0.0, -OMEGA_IE_RADPS * sl])
                        nu, H = mdl.zaru_residual(x, xb, model, w_ie_l, w_mean)
                        groups.append(("zaru", tj, nu, H, gyr_white / span, None))
            if mp < n_mag and mag_j[mp] <= j:
                theta = mdl.n_to_l_angle(x[0], x[1], lat0, lon0)
                h_l = tuple(mdl.rotate_n_to_l(h_n, theta).tolist())
                while mp < n_mag and mag_j[mp] <= j:
                    js, im, dt_off = mag_j[mp], mag_i[mp], mag_off[mp]
                    xs = x if js == j else states[js - start]
                    wq = rate_at(js, dt_off)
                    nu, H = mdl.mag_residual(xs, xb, model, h_l, mag_list[im],
                                             ((wq[0] - bgx) * kgx, (wq[1] - bgy) * kgy, (wq[2] - bgz) * kgz),
                                             dt_off, tj - t_list[js], (kgx, kgy, kgz))
                    tm = t_list[js] + dt_off
                    groups.append(("mag", tm, nu, H, mag_r, -1.0 if tm < mag_hold_until else gate_mag))
                    mp += 1
            dx_tot = np.zeros(n)
            if groups:
                H_all = np.vstack([gr[3] for gr in groups])
                nu_all = np.concatenate([gr[2] for gr in groups])
                r_all = np.concatenate([np.asarray(gr[4], float) for gr in groups])
                M = P @ H_all.T
                S = H_all @ M
                S.flat[::len(r_all) + 1] += r_all
                ng = len(groups)
                Sl = S.tolist()
                nis = []
                for q in range(ng):          # each group's own NIS from its 3x3 block of S (scalar, fast)
                    b = 3 * q
                    r0, r1, r2 = Sl[b], Sl[b + 1], Sl[b + 2]
                    nis.append(_nis3(r0[b], r0[b + 1], r0[b + 2], r1[b + 1], r1[b + 2], r2[b + 2],
                                     nu_all[b], nu_all[b + 1], nu_all[b + 2]))
                sig = np.sqrt(S.diagonal()).reshape(ng, 3)
                ok = np.ones(ng, bool)
                for q, gr in enumerate(groups):
                    kind = gr[0]
                    if gr[5] is not None and nis[q] > gr[5]:
                        ok[q] = False
                        if kind == "mag" and gr[5] >= 0.0:
                            mag_hold_until = gr[1] + settings.mag_rejection_hold_s
                    if kind == "zaru":
                        counts["zaru"] += 1
                        continue
                    counts[kind] += 1
                    d = innov[kind]
                    d["t"].append(gr[1])
                    d["res"].append(gr[2])
                    d["sig"].append(sig[q])
                    d["nis"].append(nis[q])
                    d["acc"].append(bool(ok[q]))
                    if kind == "gnss_pos":
                        if gr[5] is None and nis[q] > gate3:
                            counts["gnss_pos_forced"] += 1
                        consecutive_rejects = 0 if ok[q] else consecutive_rejects + 1
                    if not ok[q]:
                        counts[kind + "_rejected"] += 1
                if not ok.all():
                    rows = np.repeat(ok, 3)
                    S = S[np.ix_(rows, rows)]
                    M = M[:, rows]
                    nu_all = nu_all[rows]
                if len(nu_all):
                    K = M @ np.linalg.inv(S)
                    dx_tot = K @ nu_all
                    # Joseph form (I-KH) P (I-KH)ᵀ + K R Kᵀ, expanded with M = P Hᵀ: O(n² m) instead of O(n³)
                    KMt = K @ M.T
                    P = P - KMt - KMt.T + (K @ S) @ K.T
                    P = 0.5 * (P + P.T)
                    x, xb = mdl.apply_correction(x, xb, dx_tot)
            P_plus[e] = P
            dx_h[e] = dx_tot
            xb_h[e] = xb
            ba, ka, bg, kg = mdl.sensor_correction(xb, model)
            bax, bay, baz = ba.tolist()
            kax, kay, kaz = ka.tolist()
            bgx, bgy, bgz = bg.tolist()
            kgx, kgy, kgz = kg.tolist()
            F0 = F1 = F2 = W0 = W1 = W2 = 0.0
            t_prev_epoch = tj
            R_prev = mdl.R_of(x)
            dV0 = dV1 = dV2 = 0.0
            e += 1
            next_epoch = int(epochs[e]) if e < E else N
        states.append(x)
        if progress is not None and (j - start) % prog_every == 0:
            progress("forward", float(j - start), float(N - 1 - start))
    return ForwardHistory(start=start, states=np.array(states), epoch_index=epochs, P_plus=P_plus,
                          P_minus=P_minus, Phi=Phi_h, dx=dx_h, xb=xb_h, innovations=innov, counts=counts)
