"""``solve(problem, settings, progress) -> SolverOutput``: forward EKF, RTS smoother, full-rate output."""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np

from ...data.samples import Trajectory
from ...nav.earth import R_en, radii_of_curvature_m
from ...models.magnetometer import screen_samples
from ...models.timing import recentred_at, restamp, solve_recentred
from ...problem.problem import Problem
from ...nav.rotations import exp_so3, quat_wxyz_from_R
from ...data.solution import ReceiverClock, Innovations, SolverOutput, SolverStats
from ...models.strapdown import step_tuple
from .filter import ForwardHistory, forward
from ...models.error_state import ErrorModel, R_of, apply_correction, sensor_correction
from .model import Transition, make_model
from .settings import EkfSettings
from .smoother import rts


def initial_state(problem: Problem, model: ErrorModel) -> tuple[np.ndarray, np.ndarray]:
    """Prior covariance P0 (n, n) and nominal bias/d_m/e_g vector xb0 (n,) from the alignment.

    The alignment estimates are the linearisation point and its covariance, widened where the filter sees the
    same data again (:meth:`skinav_graph.problem.problem.Problem.prior_covariance`), the prior. A total bias
    s = c + g is split between the turn-on constant and the Gauss–Markov part in proportion to their prior
    variances (g = W s + η, W = Σ_g (Σ_c + Σ_g)⁻¹), which keeps P0 positive definite.
    """
    C = problem.prior_covariance()   # (p, v, φ, b_a, b_g); the n and l frames coincide at the origin to ~1e-4 rad
    al = problem.alignment
    n = model.n
    cons = model.prior_sigma ** 2
    s_hat = np.concatenate([al.accel_bias_b, al.gyro_bias_b])
    M = np.zeros((n, 15))          # (nav, b_a, b_g) -> filter states
    M[:9, :9] = np.eye(9)
    noise = np.zeros((n, n))
    xb = np.zeros(n)
    for blocks, col in ((model.ba, 9), (model.bg, 12)):
        if not blocks:           # a bias-free sensor model: nothing to carry over
            continue
        if len(blocks) == 1:
            M[blocks[0]:blocks[0] + 3, col:col + 3] = np.eye(3)
            xb[blocks[0]:blocks[0] + 3] = s_hat[col - 9:col - 6]
            continue
        ic, ig = blocks
        var_g = cons[ig:ig + 3]
        tot = cons[ic:ic + 3] + var_g
        W = np.where(tot > 0, var_g / np.where(tot > 0, tot, 1.0), 0.0)
        M[ic:ic + 3, col:col + 3] = np.diag(1.0 - W)
        M[ig:ig + 3, col:col + 3] = np.diag(W)
        eta = np.diag(var_g - W * var_g)
        noise[ic:ic + 3, ic:ic + 3] += eta
        noise[ig:ig + 3, ig:ig + 3] += eta
        noise[ic:ic + 3, ig:ig + 3] -= eta
        noise[ig:ig + 3, ic:ic + 3] -= eta
        xb[ic:ic + 3] = (1.0 - W) * s_hat[col - 9:col - 6]
        xb[ig:ig + 3] = W * s_hat[col - 9:col - 6]
    P = M @ C @ M.T + noise
    # a sensor axis the profile gives no bias at all keeps the block's small floor (a zero would be singular)
    for blocks in (model.ba, model.bg):
        for i in blocks:
            for k in range(i, i + 3):
                P[k, k] = max(P[k, k], (1e-3 * cons[k] ** 0.5) ** 2)
    for blk in (model.dm, model.dmf, model.eg):
        if blk is not None:
            P[blk:blk + 3, blk:blk + 3] = np.diag(cons[blk:blk + 3])
    if model.dh is not None:
        P[model.dh:model.dh + 3, model.dh:model.dh + 3] = model.dh_prior
    for i in (model.dtg, model.dtm):
        if i is not None:
            P[i, i] = cons[i]
    if model.clk is not None:         # the receiver clock from the single-point fixes, back to the first epoch
        raw = problem.raw
        for i in (model.clk, model.clk + 1, *model.isb):
            P[i, i] = cons[i]
        xb[model.clk] = raw.clock_bias0_m - raw.clock_drift0_mps * (raw.t_s[0] - float(problem.run.imu_b.t_s[al.index]))
        xb[model.clk + 1] = raw.clock_drift0_mps
        for k, i in enumerate(model.isb):
            xb[i] = raw.isb0_m[k]
        if model.clk_prev is not None:     # the clone is the clock itself until the first raw epoch copies it
            c, q = model.clk, model.clk_prev
            P[q, :], P[:, q] = P[c, :], P[:, c]
            P[q, q] = P[c, c]
            xb[q] = xb[c]
    if model.off is not None:
        P[model.off:model.off + 3, model.off:model.off + 3] = np.diag(cons[model.off:model.off + 3])
    if model.sat_bias is not None:
        for i in range(model.sat_bias, model.sat_bias + len(problem.raw.satellites)):
            P[i, i] = cons[i]
    return 0.5 * (P + P.T), xb


def _back_propagate(problem: Problem, model: ErrorModel, x0: tuple, xb: np.ndarray, P0: np.ndarray, start: int,
                    k_cov: int) -> tuple[np.ndarray, np.ndarray]:
    """States (start, 15) and covariances (start, n, n) before the initial epoch, by the strapdown run
    backwards in time (a step with -dt is the exact inverse of a step; see strapdown.step_tuple) and the
    covariance predicted backwards with Φ(-Δt) and the process noise of |Δt|."""
    imu = problem.run.imu_b
    ba, bg = sensor_correction(xb, model)
    f = (imu.specific_force_b[:start + 1] - ba).tolist()
    w = (imu.angular_rate_b[:start + 1] - bg).tolist()
    dt = imu.dt_s[:start + 1].tolist()
    states = np.empty((start, 15))
    covs = np.empty((start, model.n, model.n))
    transition = Transition(model)
    x = x0
    P = P0.copy()
    R_prev = R_of(x)
    dV = np.zeros(3)
    t_acc = 0.0
    qa, qg = problem.imu.interval_densities2(imu, np.array([1]), np.array([start + 1]))
    for j in range(start, 0, -1):
        x, dv = step_tuple(x, *f[j], *w[j], -dt[j])
        dV += dv
        t_acc += dt[j]
        if (start - j + 1) % k_cov == 0 or j == 1:
            R_now = R_of(x)
            Phi, Qd = transition(-t_acc, 0.5 * (R_prev + R_now), dV, x[0], x[2], x[3:6], qa[0], qg[0])
            P = Phi @ P @ Phi.T + Qd
            R_prev, dV, t_acc = R_now, np.zeros(3), 0.0
        states[j - 1] = x
        covs[j - 1] = P
    return states, covs


def _trajectory(problem: Problem, model: ErrorModel, h: ForwardHistory, err_epoch: np.ndarray | None,
                P_epoch: np.ndarray, P_next: np.ndarray, k_cov: int, offset_s: float = 0.0,
                chunk: int = 65536) -> Trajectory:
    """Full-rate trajectory in the n frame: the nominal states moved by the (interpolated) errors.

    ``err_epoch`` (E, n) are errors at the epochs (None: forward filter, zero); ``P_epoch``/``P_next`` the
    covariances at each epoch and at the end of the interval that follows it. The covariances are assembled
    in chunks of samples so that long recordings do not need several full-length temporaries. The vibration's
    bounded shake (shared IMU model) is added to the velocity and attitude covariance. With the IMU–GNSS time
    offset state, the trajectory is stamped on GPS time by ``offset_s`` with the offset's variance and its
    cross-covariance with the navigation states (:func:`skinav_graph.models.timing.restamp`)."""
    run = problem.run
    t = run.imu_b.t_s
    N = len(t)
    s = h.start
    ep = h.epoch_index
    E = len(ep)
    idx = np.arange(s, N)
    e0 = np.searchsorted(ep, idx, side="right") - 1
    e1 = np.minimum(e0 + 1, E - 1)
    span = t[ep[e1]] - t[ep[e0]]
    w = np.where(span > 0, (t[idx] - t[ep[e0]]) / np.where(span > 0, span, 1.0), 0.0)
    if err_epoch is None:
        err = np.zeros((len(idx), 15))
    else:
        err15 = _nav15(model, err_epoch)          # per epoch, then per sample (the same sums, E instead of N)
        ahead = err15[e1] + np.where((e1 > e0)[:, None], _nav15(model, h.dx)[e1], 0.0)
        err = (1.0 - w)[:, None] * err15[e0] + w[:, None] * ahead
    biases = _nav15(model, h.xb)[e0, 9:] + err[:, 9:]
    Bv0 = _bias_variance(model, P_epoch)
    Bv1 = _bias_variance(model, P_next)
    bias_var = (1.0 - w)[:, None] * Bv0[e0] + w[:, None] * Bv1[e1]
    states = h.states
    covs_pre = None
    if s > 0:
        dx0 = np.zeros(model.n) if err_epoch is None else err_epoch[0]
        x0c, xb0c = apply_correction(tuple(states[0]), h.xb[0].copy(), dx0)
        pre_states, covs_pre = _back_propagate(problem, model, x0c, xb0c, P_epoch[0].copy(), s, k_cov)
        states = np.vstack([pre_states, states])
        err = np.vstack([np.zeros((s, 15)), err])
        bias_var = np.vstack([_bias_variance(model, covs_pre), bias_var])
        biases = np.vstack([np.repeat(_nav15(model, xb0c)[None, 9:], s, axis=0), biases])
    # apply the navigation errors to the nominal states (vectorised apply_correction)
    lat, lon, hgt = states[:, 0], states[:, 1], states[:, 2]
    RM, RN = radii_of_curvature_m(lat)
    lat_c = lat + err[:, 0] / (RM + hgt)
    lon_c = lon + err[:, 1] / ((RN + hgt) * np.cos(lat))
    h_c = hgt - err[:, 2]
    vel_l = states[:, 3:6] + err[:, 3:6]
    R_lb = exp_so3(err[:, 6:9]) @ states[:, 6:15].reshape(-1, 3, 3)
    frame = run.frame
    pos_n = frame.to_n(np.degrees(lat_c), np.degrees(lon_c), h_c)
    R_nl = frame.R_en0.T @ R_en(lat_c, lon_c)
    # covariance of (pos, vel, φ) rotated from the local-level frame to n, chunk by chunk
    cov_n = np.empty((N, 9, 9))
    C0 = P_epoch[:, :9, :9]
    C1 = P_next[:, :9, :9]
    if covs_pre is not None:
        cov_n[:s] = covs_pre[:, :9, :9]
    for a in range(0, len(idx), chunk):
        b = min(len(idx), a + chunk)
        wc = w[a:b, None, None]
        out = cov_n[s + a:s + b]                 # (1 − w) C0 + w C1, in place: 4 fewer temporaries of (N, 9, 9)
        np.take(C0, e0[a:b], axis=0, out=out)
        out *= 1.0 - wc
        part = C1[e1[a:b]]
        part *= wc
        out += part
    cross = var_dt = None
    i = model.dtg
    if i is not None:              # the offset's variance and its covariance with the navigation states
        cross = np.empty((N, 9))
        var_dt = np.empty(N)
        if covs_pre is not None:
            cross[:s], var_dt[:s] = covs_pre[:, :9, i], covs_pre[:, i, i]
        cross[s:] = (1.0 - w)[:, None] * P_epoch[e0, :9, i] + w[:, None] * P_next[e1, :9, i]
        var_dt[s:] = (1.0 - w) * P_epoch[e0, i, i] + w * P_next[e1, i, i]
    for a in range(0, N, chunk):
        b = min(N, a + chunk)
        B = np.zeros((b - a, 9, 9))
        for k in range(3):
            B[:, 3 * k:3 * k + 3, 3 * k:3 * k + 3] = R_nl[a:b]
        c = B @ cov_n[a:b] @ np.swapaxes(B, 1, 2)
        cov_n[a:b] = 0.5 * (c + np.swapaxes(c, 1, 2))
        if cross is not None:
            cross[a:b] = np.einsum("kij,kj->ki", B, cross[a:b])
    imu = problem.imu
    cov_n[:, 3:6, 3:6] += np.diag(imu.vibration_sigma_v_mps**2)
    cov_n[:, 6:9, 6:9] += np.diag(imu.vibration_sigma_theta_rad**2)
    traj = Trajectory(t_s=t, pos_n=pos_n, vel_n=np.einsum("kij,kj->ki", R_nl, vel_l),
                      quat_nb_wxyz=quat_wxyz_from_R(R_nl @ R_lb), cov_nav=cov_n,
                      accel_bias_b=biases[:, 0:3], gyro_bias_b=biases[:, 3:6],
                      sigma_bias=np.sqrt(np.maximum(bias_var, 0.0)))
    if i is None:
        return traj
    per_sample = None
    if err_epoch is None:          # the forward filter: each epoch's states went with that epoch's estimate
        per_sample = np.concatenate([np.full(s, h.xb[0, i]), h.xb[e0, i]])
    return restamp(traj, offset_s, np.maximum(var_dt, 0.0), cross, per_sample)


def _nav15(model: ErrorModel, x: np.ndarray) -> np.ndarray:
    """(..., 15) navigation errors and accel/gyro biases of error-state vectors (..., n): the bias blocks summed
    (x @ [I 0; Tᵀ] without the matrix product: the same sums)."""
    parts = [x[..., :9]]
    for blocks in (model.ba, model.bg):
        b = x[..., blocks[0]:blocks[0] + 3]
        for i in blocks[1:]:
            b = b + x[..., i:i + 3]
        parts.append(b)
    return np.concatenate(parts, axis=-1)


def _bias_variance(model: ErrorModel, P: np.ndarray) -> np.ndarray:
    """(E, 6) variances of the accel and gyro bias errors, diag(T P Tᵀ) (T = ``model.bias_map()``): the sum of
    the blocks' variances and covariances per axis."""
    out = []
    for blocks in (model.ba, model.bg):
        for k in range(3):
            idx = [i + k for i in blocks]
            acc = None
            for p in idx:
                for q in idx:
                    acc = P[:, p, q] if acc is None else acc + P[:, p, q]
            out.append(acc)
    return np.stack(out, axis=1)


def _innovations(h: ForwardHistory) -> tuple[Innovations, ...]:
    out = []
    for kind, d in h.innovations.items():
        if d["t"]:
            out.append(Innovations(kind, np.array(d["t"]), np.array(d["res"]), np.array(d["sig"]),
                                   np.array(d["nis"]), np.array(d["acc"], bool),
                                   label=np.array(d["label"]) if "label" in d else None))
    return tuple(out)


@dataclass(frozen=True)
class EkfWarm:
    """What an EKF solution hands a solve of the same run again: the shifts its stamps ended on."""

    applied_gnss_s: float
    applied_mag_s: float


def solve(problem: Problem, settings: EkfSettings = EkfSettings(), progress=None,
          start: SolverOutput | None = None) -> SolverOutput:
    """Error-state EKF (forward) and RTS smoother over ``problem``; solutions ``ekf_forward`` and ``ekf_rts``.

    With an estimated time offset too large for the first-order models (:mod:`skinav_graph.models.timing`), the
    run is solved again on stamps shifted by it. ``start``: an EKF solution of the same run with other GNSS
    exclusions or σ (:mod:`skinav_graph.solvers.robust`): solved on the stamps it ended on."""
    if start is not None and isinstance(start.warm, EkfWarm):
        problem = recentred_at(problem, start.warm.applied_gnss_s, start.warm.applied_mag_s)
    return solve_recentred(lambda p, n, final, warm: _solve_once(p, settings, progress, n, final, warm), problem)


def _first_epoch_of(h: ForwardHistory, mag_index: np.ndarray) -> int:
    """The first epoch at which any of the magnetometer samples ``mag_index`` (run.mag_b) is applied (the
    epoch at or after its IMU sample)."""
    ev = h.mag_ev
    sel = np.isin(ev[:, 1].astype(np.int64), mag_index)
    if not sel.any():
        return len(h.epoch_index)
    return int(np.searchsorted(h.epoch_index, int(ev[sel, 0].min()), side="left"))


def _regate(problem: Problem, model: ErrorModel, h: ForwardHistory, e_s: np.ndarray, accept: np.ndarray
            ) -> np.ndarray:
    """The magnetometer samples the shared gates accept at the smoothed solution (:func:`screen_samples` with the
    residuals R m − (h + δh) − R d_slow in the n frame, the smoothed slow disturbance and field error); samples
    the filter never saw keep their decision."""
    mag, mb = problem.mag, problem.run.mag_b
    ev = h.mag_ev
    if not len(ev):
        return accept
    js, im, off = ev[:, 0].astype(np.int64), ev[:, 1].astype(np.int64), ev[:, 2]
    ep = h.epoch_index
    t = problem.run.imu_b.t_s
    e0 = np.clip(np.searchsorted(ep, js, side="right") - 1, 0, len(ep) - 1)
    e1 = np.minimum(e0 + 1, len(ep) - 1)
    span = t[ep[e1]] - t[ep[e0]]
    w = np.where(span > 0, (t[js] - t[ep[e0]]) / np.where(span > 0, span, 1.0), 0.0)[:, None]
    err = (1.0 - w) * e_s[e0] + w * (e_s[e1] + np.where((e1 > e0)[:, None], h.dx[e1], 0.0))   # as _trajectory
    xb = h.xb[e0] + err
    R = exp_so3(err[:, 6:9]) @ h.states[js - h.start, 6:15].reshape(-1, 3, 3)
    bg = np.zeros((len(js), 3))
    for i in model.bg:
        bg += xb[:, i:i + 3]
    dtm = xb[:, model.dtm] if model.dtm is not None else 0.0
    omega = problem.run.imu_b.angular_rate_b[js] - bg
    R = R @ exp_so3(omega * (off + dtm)[:, None])            # the body at the sample's time
    d = xb[:, model.dm:model.dm + 3] if model.dm is not None else np.zeros((len(js), 3))
    dh = xb[-1, model.dh:model.dh + 3] if model.dh is not None else None      # a constant: its last estimate
    m_b = mb.field_b_uT[im]
    r_n = np.einsum("kij,kj->ki", R, m_b - d) - mag.local_field(dh)
    out = accept.copy()
    out[im] = screen_samples(mag, mb.t_s[im], m_b, d, np.zeros(3) if dh is None else dh, r_n)
    return out


RELINEARIZE_Z = 4.0                       # the forward pass strayed this many σ from the smoothed solution
RELINEARIZE_START = (math.radians(5.0), math.radians(1.0))   # ... and its start by this attitude or gyro bias
RELINEARIZE_PASSES = 2


def _linearization_poor(model: ErrorModel, h: ForwardHistory, e_s: np.ndarray, P_s: np.ndarray) -> bool:
    """Whether the forward pass was linearized far from the solution: the smoothed correction e_s of the
    attitude and the biases, normalised by its covariance P⁺ − Pˢ (the smoothed minus the filtered estimate:
    z ~ N(0, 1) per component for a filter linearized where it should be), has a 99th percentile over the epochs
    beyond :data:`RELINEARIZE_Z`, and the start itself moves by more than :data:`RELINEARIZE_START` (5° of attitude
    or 1 °/s of gyro bias: what a linearization error needs; an inconsistency of the model itself, which a second
    pass cannot mend, leaves the start where it was — 0.02–3° on the real walk and drive)."""
    d = _nav15(model, e_s)
    if (np.linalg.norm(d[0, 6:9]) <= RELINEARIZE_START[0]
            and np.linalg.norm(d[0, 12:15]) <= RELINEARIZE_START[1]):
        return False
    var_f = np.concatenate([np.diagonal(h.P_plus[:, 6:9, 6:9], axis1=1, axis2=2), _bias_variance(model, h.P_plus)], 1)
    var_s = np.concatenate([np.diagonal(P_s[:, 6:9, 6:9], axis1=1, axis2=2), _bias_variance(model, P_s)], 1)
    var = np.maximum(var_f - var_s, 1e-6 * var_f + 1e-30)
    return bool(np.percentile(np.abs(d[:, 6:]) / np.sqrt(var), 99.0, axis=0).max() > RELINEARIZE_Z)


def _smoothed_start(problem: Problem, model: ErrorModel, h: ForwardHistory, e_s: np.ndarray) -> Problem:
    """``problem`` with its initial state (the alignment's attitude, position, velocity and biases) moved to the
    smoothed one; its covariance stays the alignment's."""
    x0, xb0 = apply_correction(tuple(h.states[0]), h.xb[0].copy(), e_s[0])
    lat, lon, hgt = x0[0], x0[1], x0[2]
    frame = problem.run.frame
    R_nl = frame.R_en0.T @ R_en(lat, lon)
    b = _nav15(model, xb0)[9:]
    al = dataclasses.replace(problem.alignment, pos_n=np.asarray(frame.to_n(math.degrees(lat), math.degrees(lon), hgt)),
                             vel_n=R_nl @ np.asarray(x0[3:6]), R_nb=R_nl @ np.asarray(x0[6:15]).reshape(3, 3),
                             accel_bias_b=b[:3].copy(), gyro_bias_b=b[3:].copy())
    return dataclasses.replace(problem, alignment=al)


def _relinearized(problem: Problem, settings: EkfSettings, model: ErrorModel, progress, accept, P0, xb0,
                  h: ForwardHistory, timings: dict):
    """The forward pass ``h``, filtered again from the smoothed initial state while its linearization was poor.

    The filter linearizes about its own estimate, which right after a poor start (no static phase, turn-on biases
    of degrees per second: the in-motion alignment's tilt holds the accelerometer bias, metres per second² of it,
    and the gyro bias turns the heading by degrees a second) is far from the solution: its covariance then
    shrinks faster than its errors — on a 7-minute car drive with an ADIS16405's raw biases the smoothed pitch
    error was 2–4× its σ, the same run started at the true state 1.0–1.2×. When the smoothed correction exceeds
    :data:`RELINEARIZE_Z` times its own σ and the start moved far (:func:`_linearization_poor`), the pass is run
    again from the smoothed initial state with the alignment's covariance unchanged (the prior's mean moves to a
    value the data gave; its effect on the solution is Pˢ P₀⁻¹ times the move — nil where the data determine the
    state, as they do here), at most :data:`RELINEARIZE_PASSES` times. Returns (problem as solved, P0, xb0,
    history, its smoothing, passes again)."""
    again = 0
    while True:
        t0 = time.perf_counter()
        e_s, P_s = rts(h, progress)
        timings["smoother"] = timings.get("smoother", 0.0) + time.perf_counter() - t0
        if again >= RELINEARIZE_PASSES or not _linearization_poor(model, h, e_s, P_s):
            return problem, P0, xb0, h, (e_s, P_s), again
        t0 = time.perf_counter()
        problem = _smoothed_start(problem, model, h, e_s)
        P0, xb0 = initial_state(problem, model)
        h = forward(problem, settings, model, P0, xb0, progress, accept)
        timings["forward_relinearized"] = timings.get("forward_relinearized", 0.0) + time.perf_counter() - t0
        again += 1


def _offsets(model: ErrorModel, h: ForwardHistory, P_last: np.ndarray) -> tuple[tuple | None, tuple | None]:
    """(value, σ) of the time offset states at the end of the run (random constants: the smoothed value is the
    final filtered one)."""
    out = []
    for i in (model.dtg, model.dtm):
        out.append(None if i is None else (float(h.xb[-1, i]), float(np.sqrt(max(P_last[i, i], 0.0)))))
    return out[0], out[1]


def _solve_once(problem: Problem, settings: EkfSettings, progress, recentred: int, final: bool = True,
                warm: tuple | None = None) -> tuple[SolverOutput | None, tuple[float, float], tuple]:
    """One solve; with ``final`` False only the forward pass, for the time offsets (random constants: the final
    filtered value is the smoothed one). The third value hands the forward pass on: ``warm`` of the same problem
    (the time offsets found and nothing to shift) is taken over instead of filtering again."""
    mag = problem.mag
    timings: dict[str, float] = {}
    if warm is not None and warm[0] is problem:      # its time is the recentring's (models.timing)
        _, model, P0, xb0, accept, h = warm
    else:
        t0 = time.perf_counter()
        model = make_model(problem)
        P0, xb0 = initial_state(problem, model)
        timings["prepare"] = time.perf_counter() - t0
        t1 = time.perf_counter()
        accept = None if mag is None else screen_samples(mag, problem.run.mag_b.t_s, problem.run.mag_b.field_b_uT)
        h = forward(problem, settings, model, P0, xb0, progress, accept)
        timings["forward"] = time.perf_counter() - t1
    if not final:
        g, m = _offsets(model, h, h.P_plus[-1])
        return None, (0.0 if g is None else g[0], 0.0 if m is None else m[0]), (problem, model, P0, xb0, accept, h)
    problem, P0, xb0, h, smoothed, relinearized = _relinearized(problem, settings, model, progress, accept, P0, xb0, h,
                                                                timings)
    passes = 1
    while mag is not None and settings.rts and passes < settings.passes:
        t3 = time.perf_counter()
        if smoothed is None:                             # the filtered covariances stay: the pass resumes on them
            smoothed = rts(h, progress)
        timings["smoother"] = timings.get("smoother", 0.0) + time.perf_counter() - t3
        t1 = time.perf_counter()
        new = _regate(problem, model, h, smoothed[0], accept)
        changed = np.flatnonzero(new != accept)
        if not changed.size:
            break
        first = _first_epoch_of(h, changed)
        h = forward(problem, settings, model, P0, xb0, progress, new, resume=h, from_epoch=first)
        timings["forward"] = timings.get("forward", 0.0) + time.perf_counter() - t1
        timings.setdefault("resumed_from_s", float(problem.run.imu_b.t_s[h.epoch_index[min(first, len(h.epoch_index) - 1)]]))
        accept, smoothed = new, None
        passes += 1
    dt_med = float(np.median(np.diff(problem.run.imu_b.t_s)))
    k_cov = max(1, int(round(settings.covariance_interval_s / dt_med)))
    t2 = time.perf_counter()
    P_last = h.P_plus[-1].copy()
    gnss_off, mag_off = _offsets(model, h, P_last)
    # the output on GPS time: the IMU clock minus the offset (the forward solution, too, with the final value)
    off = 0.0 if gnss_off is None else gnss_off[0]
    P_next = np.concatenate([h.P_minus[1:], h.P_plus[-1:]])
    solutions = {"ekf_forward": _trajectory(problem, model, h, None, h.P_plus, P_next, k_cov, off)}
    timings["output_forward"] = time.perf_counter() - t2
    final = "ekf_forward"
    if settings.rts:
        t3 = time.perf_counter()
        # the forward output is already written: smooth in place unless the last pass was smoothed already
        e_s, P_s = rts(h, progress, in_place=True) if smoothed is None else smoothed
        timings["smoother"] = timings.get("smoother", 0.0) + time.perf_counter() - t3
        t4 = time.perf_counter()
        solutions["ekf_rts"] = _trajectory(problem, model, h, e_s, P_s, P_s, k_cov, off)
        timings["output_rts"] = time.perf_counter() - t4
        final = "ekf_rts"
    al = problem.alignment
    details = {"states": list(model.names), "covariance_epochs": int(len(h.epoch_index)), "passes": passes,
               "covariance_interval_samples": k_cov, "pre_alignment_samples": int(al.index),
               "zero_rotation_updates": int(h.counts["zaru"])}
    if relinearized:
        details["relinearized_start"] = relinearized
    if model.dm is not None:
        details["mag_disturbance_final_uT"] = [float(v) for v in h.xb[-1, model.dm:model.dm + 3]]
    if h.counts["realign"]:
        details["attitude_realignments"] = int(h.counts["realign"])
    forced = int(h.counts["gnss_pos_forced"])
    if forced:
        details["gnss_pos_forced"] = forced
    field = None
    if model.dh is not None:
        b = slice(model.dh, model.dh + 3)
        field = (h.xb[-1, b].copy(), P_last[b, b])
    bound_hit = bool(h.counts.get("time_offset_bound", 0))
    fallbacks = (("forced_gnss",) if forced else ()) + (("time_offset_bound",) if bound_hit else ())
    stats = SolverStats(alignment_method=al.method, heading_source=al.heading_source,
                        magnetometer=problem.mag_status, iterations=1 + recentred, converged=True,
                        fallbacks=fallbacks, state_dimension=model.n, details=details,
                        calibration=problem.calibration(gnss_off, mag_off, field, bound_hit, recentred))
    clock = None
    if model.clk is not None:
        clock = _receiver_clock(problem, model, h, e_s, P_s) if settings.rts else \
            _receiver_clock(problem, model, h, np.zeros_like(h.dx), h.P_plus)
    tm = problem.timing
    out = SolverOutput(solver="ekf_rts", solutions=solutions, final=final, stats=stats,
                       innovations=_innovations(h), timings_s=timings, clock=clock,
                       warm=None if tm is None else EkfWarm(tm.applied_gnss_s, tm.applied_mag_s))
    return out, (0.0 if gnss_off is None else gnss_off[0], 0.0 if mag_off is None else mag_off[0]), None


def _receiver_clock(problem: Problem, model: ErrorModel, h: ForwardHistory, e_s: np.ndarray, P: np.ndarray
                    ) -> ReceiverClock:
    """The (smoothed) receiver clock at the raw epochs, from the covariance epochs around them (linear)."""
    raw = problem.raw
    t_ep = problem.run.imu_b.t_s[h.epoch_index]
    t = raw.t_s[(raw.t_s >= t_ep[0]) & (raw.t_s <= t_ep[-1])]
    i, d = model.clk, model.clk + 1

    def at(k: int, var: bool = False):
        v = P[:, k, k] if var else h.xb[:, k] + e_s[:, k]
        return np.interp(t, t_ep, v)

    last = len(t_ep) - 1
    isb = np.array([h.xb[last, k] + e_s[last, k] for k in model.isb])
    isb_sig = np.sqrt(np.maximum([P[last, k, k] for k in model.isb], 0.0)) if model.isb else np.zeros(0)
    off = off_sig = None
    if model.off is not None:
        b = slice(model.off, model.off + 3)
        off = h.xb[last, b] + e_s[last, b]
        off_sig = np.sqrt(np.maximum(np.diag(P[last, b, b]), 0.0))
    return ReceiverClock(t_s=t, bias_m=at(i), bias_sigma_m=np.sqrt(np.maximum(at(i, True), 0.0)), drift_mps=at(d),
                         drift_sigma_mps=np.sqrt(np.maximum(at(d, True), 0.0)), systems=raw.systems, isb_m=isb,
                         isb_sigma_m=isb_sig, jumps=raw.clock_jumps, frame_offset_n_m=off, frame_offset_sigma_m=off_sig)


SETTINGS_CLASS = EkfSettings
