"""The forward pass: strapdown at every IMU sample, covariance at every covariance epoch, closed-loop updates.

Covariance epochs are every ``covariance_interval_s`` while moving, at every zero-velocity update while at
rest, at every GNSS fix (each processed at the IMU sample nearest its time stamp, the offset taken into the
model), at both edges of every reconstructed IMU stretch (a bridged gap, a clipped peak: the shared IMU
model's unknown samples) and at the last sample. At an epoch:

1. predict: the transition Φ over the interval since the previous epoch from the interval's specific-force
   increment and mean attitude (:class:`.model.Transition`), with the interval's process noise from the
   shared IMU model (white noise plus the unestimated scale factors), P⁻ = Φ P⁺ Φᵀ + Q_d;
2. measure: each measurement object of the run (:mod:`skinav_graph.models.measurements`: re-alignment, zero
   velocity, zero rotation, GNSS position, GNSS velocity, magnetometer — the filter knows none of them) gives
   the :class:`~skinav_graph.models.measurements.Group` s (ν, H, R, gate) of the epoch, linearised at the
   predicted nominal state;
3. update: every group is gated on its own χ² NIS from its block of S (the shared models' rule), the accepted
   ones are applied together in Joseph form, and the estimate is fed back into the nominal state (closed loop:
   the error state is zero after every epoch).

After a reconstructed stretch whose predicted attitude σ exceeds ``realign_sigma_deg`` (a long IMU gap in a
turn: tens of degrees), the attitude is measured again from the GNSS velocity changes of the next seconds
(:class:`skinav_graph.models.measurements.Realignment`): an update exact in φ at any
size, where the GNSS updates alone would act on a linearisation tens of degrees off.

Magnetometer samples do not make epochs: a sample is linearised at the nominal state of its own IMU sample
(stored) and applied at the next epoch, with the attitude error carried over the lag by the gyro-bias
coupling φ(t_m) = φ(t_e) + R_lb δb_g (t_e - t_m) (the white gyro noise over ≤ 0.1 s is ~0.01° and ignored).
Which magnetometer samples are used is decided before the pass (``mag_accept``, the shared model's gates of
:mod:`skinav_graph.models.magnetometer`, from the samples' magnitudes or from the residuals at a smoothed
solution): the pass applies them and records the rest as rejected. A pass can resume from any epoch of an
earlier one (:meth:`ForwardFilter.run` with ``resume``): the epochs before it are copied, not recomputed.

The IMU loop is scalar arithmetic (:func:`skinav_graph.models.strapdown.step_tuple`, ~12 µs a sample) and stays in
:meth:`ForwardFilter.run`; everything per epoch is in methods. The history keeps, per epoch, P⁺, P⁻, Φ and the
correction, which is what the RTS smoother needs.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from itertools import chain

import numpy as np

from ...models.error_state import ErrorModel, R_of, apply_correction, sensor_correction
from ...models.measurements import Group, filter_measurements
from ...models.strapdown import from_n, state_tuple, step_tuple
from ...problem.alignment import static_intervals
from ...problem.problem import Problem
from .model import Transition
from .settings import EkfSettings

RECORDED_KINDS = ("gnss_pos", "gnss_vel", "mag", "zupt")
RAW_KINDS = ("pseudorange", "range_rate", "carrier")      # recorded where the run is tightly coupled
# what the measurement objects count (``tally``): reported in the counts ...
COUNTED = ("zaru", "gnss_pos_forced", "realign")
# ... and kept between epochs (a pass resumed from an epoch restores them)
TALLY = COUNTED + ("consecutive_rejects", "mag_pointer")
# the counters kept after every epoch (``book``): the recorded innovations per kind, the tally, the offset bound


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
    book: np.ndarray | None = None     # (E, kinds + tally + 1) the filter's counters after each epoch (to resume)
    mag_ev: np.ndarray | None = None   # (M, 3) magnetometer events: IMU sample index, run.mag_b index, dt_off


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


class ForwardFilter:
    """The forward EKF over one problem; :meth:`run` returns the :class:`ForwardHistory`."""

    def __init__(self, problem: Problem, settings: EkfSettings, model: ErrorModel, P0: np.ndarray,
                 xb0: np.ndarray, mag_accept: np.ndarray | None = None):
        self.problem, self.s, self.model = problem, settings, model
        run = problem.run
        self.imu = run.imu_b
        self.t = self.imu.t_s
        self.start = problem.alignment.index
        self.P0, self.xb0 = P0, xb0
        self.mag_accept = mag_accept
        self.t_list = self.t.tolist()
        self.w_list = self.imu.angular_rate_b.tolist()
        self.dt_list = self.imu.dt_s.tolist()
        self.lat0, self.lon0 = run.frame.lat0_rad, run.frame.lon0_rad
        self.transition = Transition(model)
        self.static_spans = static_intervals(problem.static_mask, self.t)
        self.measurements = filter_measurements(self)
        self.by_kind = {mm.kind: mm for mm in self.measurements}
        # the samples after whose updates the clock clone takes the clock: the carrier's epochs (the model has
        # the clone exactly when the run has carrier differences)
        self.clone_after = self.by_kind["carrier"].event_samples() if model.clk_prev is not None else set()
        mag = self.by_kind.get("mag")
        self.mag_ev = mag.ev if mag is not None else np.zeros((0, 3))
        self._epochs()
        self.kinds = RECORDED_KINDS + (RAW_KINDS if any(k in self.by_kind for k in RAW_KINDS) else ())
        self.innov = {k: {"t": [], "res": [], "sig": [], "nis": [], "acc": []} for k in self.kinds}
        self.tally = dict.fromkeys(TALLY, 0)
        self.offset_bound_hit = False

    # ---- set-up --------------------------------------------------------------------------------------------
    def _epochs(self) -> None:
        t, start, N = self.t, self.start, len(self.t)
        dt_med = float(np.median(np.diff(t)))
        self.k_cov = max(1, int(round(self.s.covariance_interval_s / dt_med)))
        regular = np.arange(start + self.k_cov, N, self.k_cov)
        if self.static_spans and (self.problem.settings.static.zupt or self.problem.settings.static.zero_rotation):
            # at rest the static epochs suffice: nothing turns or accelerates between them
            still = np.zeros(N, bool)
            for a, b in self.static_spans:
                still[a:b] = True
            regular = regular[~still[regular]]
        epoch_set = set(regular.tolist()) | {N - 1}                     # the last sample closes the history
        for mm in self.measurements:
            epoch_set |= mm.event_samples()
        # reconstructed IMU stretches (gaps, clipped peaks) are intervals of their own: their inflated noise
        # stays on them
        epoch_set |= set(self.problem.imu.unknown_edges().tolist())
        epoch_set.discard(start)
        self.epochs = np.array([start] + sorted(j for j in epoch_set if start < j < N), dtype=np.int64)
        # process noise density² of each epoch's interval: samples (e_prev, e]
        e = self.epochs
        qa, qg = self.problem.imu.interval_densities2(self.imu, e[:-1] + 1, e[1:] + 1)
        self.q_accel = np.vstack([qa[:1], qa]) if len(qa) else np.zeros((1, 3))
        self.q_gyro = np.vstack([qg[:1], qg]) if len(qg) else np.zeros((1, 3))

    # ---- helpers ---------------------------------------------------------------------------------------------
    def rate_at(self, jj: int, off: float) -> tuple[float, float, float]:
        """Measured angular rate at t[jj] + off: sample jj is the mean over (t[jj-1], t[jj]], so interpolate
        linearly between the interval midpoints (the sample's own rate would be off by ω̇ dt/2)."""
        t_list, dt_list, w_list, N = self.t_list, self.dt_list, self.w_list, len(self.t_list)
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

    def _bound_offsets(self, xb: np.ndarray) -> None:
        """Hold the time offsets within the model's bound (a diverging estimate is reported, not followed)."""
        tm = self.problem.timing
        for i, mag in ((self.model.dtg, False), (self.model.dtm, True)):
            if i is not None:
                xb[i], hit = tm.clip(xb[i], mag)
                self.offset_bound_hit |= hit

    # ---- the update ------------------------------------------------------------------------------------------
    def _update(self, P: np.ndarray, groups: list[Group]) -> tuple[np.ndarray, np.ndarray | None]:
        """Gate every group on its own NIS, apply the accepted ones together (Joseph form); record them.
        Returns (P⁺, correction or None)."""
        H_all = np.vstack([gr.H for gr in groups])
        nu_all = np.concatenate([gr.nu for gr in groups])
        r_all = np.concatenate([np.asarray(gr.r, float) for gr in groups])
        M = P @ H_all.T
        S = H_all @ M
        S.flat[::len(r_all) + 1] += r_all
        Sl = S.tolist()
        ok = np.ones(len(groups), bool)
        sig = np.sqrt(S.diagonal())
        dims = [len(gr.nu) for gr in groups]
        b = 0
        for q, gr in enumerate(groups):
            d = dims[q]
            if d == 3:
                r0, r1, r2 = Sl[b], Sl[b + 1], Sl[b + 2]
                nis = _nis3(r0[b], r0[b + 1], r0[b + 2], r1[b + 1], r1[b + 2], r2[b + 2],
                            nu_all[b], nu_all[b + 1], nu_all[b + 2])
            elif d == 1:                  # one satellite's pseudorange or range rate
                nis = nu_all[b] * nu_all[b] / Sl[b][b]
            else:
                nis = float(nu_all[b:b + d] @ np.linalg.solve(S[b:b + d, b:b + d], nu_all[b:b + d]))
            if gr.gate is not None and nis > gr.gate:
                ok[q] = False
            # the flag follows the rule (NIS within the gate); a forced fix is applied but flagged rejected
            accepted = bool(ok[q]) and not (gr.forced_gate is not None and nis > gr.forced_gate)
            self._record(gr, nu_all[b:b + d], sig[b:b + d], nis, accepted, applied=bool(ok[q]))
            b += d
        if not ok.all():
            rows = np.repeat(ok, dims)
            S = S[np.ix_(rows, rows)]
            M = M[:, rows]
            nu_all = nu_all[rows]
        if not len(nu_all):
            return P, None
        K = M @ np.linalg.inv(S)
        # Joseph form (I-KH) P (I-KH)ᵀ + K R Kᵀ, expanded with M = P Hᵀ: O(n² m) instead of O(n³)
        KMt = K @ M.T
        P = P - KMt - KMt.T + (K @ S) @ K.T
        return 0.5 * (P + P.T), K @ nu_all

    def _record(self, gr: Group, nu: np.ndarray, sig: np.ndarray, nis: float, accepted: bool,
                applied: bool | None = None) -> None:
        if not gr.record:
            self.tally[gr.kind] += 1
            return
        d = self.innov[gr.kind]
        d["t"].append(gr.t_s)
        d["res"].append(nu)
        d["sig"].append(sig)
        d["nis"].append(nis)
        d["acc"].append(accepted)
        if gr.label is not None:
            d.setdefault("label", []).append(gr.label)
        self.by_kind[gr.kind].recorded(self, gr, nis, accepted, applied)

    def _book(self) -> list[int]:
        return ([len(self.innov[k]["t"]) for k in self.kinds] + [self.tally[k] for k in TALLY]
                + [int(self.offset_bound_hit)])

    def _restore(self, h: ForwardHistory, e: int) -> None:
        """The counters and innovation records as they stood after epoch e of ``h``."""
        b = h.book[e]
        for q, k in enumerate(self.kinds):
            self.innov[k] = {name: list(vals[:int(b[q])]) for name, vals in h.innovations[k].items()}
        nk = len(self.kinds)
        self.tally = {k: int(b[nk + q]) for q, k in enumerate(TALLY)}
        self.offset_bound_hit = bool(b[nk + len(TALLY)])

    def _counts(self) -> dict:
        c = {}
        for k in self.kinds:
            acc = self.innov[k]["acc"]
            c[k], c[k + "_rejected"] = len(acc), len(acc) - int(sum(acc))
        c.update({k: self.tally[k] for k in COUNTED}, time_offset_bound=int(self.offset_bound_hit))
        return c



    # ---- the loop --------------------------------------------------------------------------------------------
    def run(self, progress=None, resume: ForwardHistory | None = None, from_epoch: int = 1) -> ForwardHistory:
        """The pass; with ``resume`` (an earlier pass over the same epochs) it starts after epoch
        ``from_epoch`` - 1 of that pass, whose filtered covariances (``P_plus``) must still be the filter's."""
        model, start, epochs = self.model, self.start, self.epochs
        n, N, E = model.n, len(self.t), len(epochs)
        book = np.zeros((E, len(self.kinds) + len(TALLY) + 1), np.int64)
        f_list, w_list, dt_list, t_list = self.imu.specific_force_b.tolist(), self.w_list, self.dt_list, self.t_list
        decay = np.ones(n)
        gm_idx = np.flatnonzero(model.inv_tau > 0)
        if resume is None or from_epoch <= 1:
            P_plus = np.empty((E, n, n))
            P_minus = np.empty((E, n, n))
            Phi_h = np.empty((E, n, n))
            dx_h = np.zeros((E, n))
            xb_h = np.empty((E, n))
            al = self.problem.alignment
            x = state_tuple(from_n(self.problem.run.frame, al.pos_n, al.vel_n, al.R_nb))
            xb = self.xb0.copy()
            P = self.P0.copy()
            P_plus[0] = P_minus[0] = P
            Phi_h[0] = np.eye(n)
            xb_h[0] = xb
            states = [x]
            self.tally["mag_pointer"] = 0        # next magnetometer event (those at the start go to epoch 1)
            book[0] = self._book()
            e = 1
        else:
            e = min(from_epoch, E)
            P_plus, P_minus, Phi_h = resume.P_plus.copy(), resume.P_minus.copy(), resume.Phi.copy()
            dx_h, xb_h = resume.dx.copy(), resume.xb.copy()
            dx_h[e:] = 0.0                       # an epoch without updates has no correction
            book[:e] = resume.book[:e]
            self._restore(resume, e - 1)
            j0 = int(epochs[e - 1])
            # the earlier states as lists (read by index only, like tuples); the one the pass goes on from a tuple
            states = resume.states[:j0 - start + 1].tolist()
            states[-1] = x = tuple(states[-1])
            xb = xb_h[e - 1].copy()
            P = P_plus[e - 1].copy()
        next_epoch = int(epochs[e]) if e < E else N
        t_prev_epoch = t_list[int(epochs[e - 1])]
        j_first = int(epochs[e - 1]) + 1
        R_prev = R_of(x)
        dV0 = dV1 = dV2 = 0.0
        ba, bg = sensor_correction(xb, model)
        bax, bay, baz = ba.tolist()
        bgx, bgy, bgz = bg.tolist()
        prog_every = max(1, (N - start) // 50)
        for j in range(j_first, N):
            fj = f_list[j]
            wj = w_list[j]
            x_prev = x
            x, dv = step_tuple(x, fj[0] - bax, fj[1] - bay, fj[2] - baz, wj[0] - bgx, wj[1] - bgy, wj[2] - bgz,
                               dt_list[j])
            dV0 += dv[0]
            dV1 += dv[1]
            dV2 += dv[2]
            if j == next_epoch:
                tj = t_list[j]
                dt_int = tj - t_prev_epoch
                R_now = R_of(x)
                Phi, Qd = self.transition(dt_int, 0.5 * (R_prev + R_now), (dV0, dV1, dV2), x[0], x[2], x[3:6],
                                          self.q_accel[e], self.q_gyro[e])
                if int(epochs[e - 1]) in self.clone_after:    # clone := clock at the last epoch: Φ T
                    c, q = model.clk, model.clk_prev
                    Phi[:, c] += Phi[:, q]
                    Phi[:, q] = 0.0
                    xb[q] = xb[c]
                P = Phi @ P @ Phi.T + Qd
                decay[gm_idx] = np.exp(-model.inv_tau[gm_idx] * dt_int)
                xb = xb * decay
                for i_to, i_from in model.couplings:       # the clock bias integrates its drift
                    xb[i_to] += xb[i_from] * dt_int
                Phi_h[e] = Phi
                P_minus[e] = P
                # a re-alignment first, alone: the epoch's other measurements are linearised at the attitude it
                # gives (a GNSS velocity's lever-arm term R (ω × arm) is metres per second in a slalom turn, and
                # at the attitude a 2 s gap left, tens of degrees off, it put ~2 m/s of error into the velocity)
                dx_all = None
                realigned = [gr for mm in self.measurements if mm.kind == "realign"
                             for gr in mm.groups(self, j, x, x_prev, P, xb, ba, bg, states)]
                if realigned:
                    P, dx_all = self._update(P, realigned)
                    if dx_all is not None:
                        x, xb = apply_correction(x, xb, dx_all)
                        self._bound_offsets(xb)
                        ba, bg = sensor_correction(xb, model)
                groups = [gr for mm in self.measurements if mm.kind != "realign"
                          for gr in mm.groups(self, j, x, x_prev, P, xb, ba, bg, states)]
                dx = None
                if groups:
                    P, dx = self._update(P, groups)
                if dx is not None:
                    x, xb = apply_correction(x, xb, dx)
                    self._bound_offsets(xb)
                if dx is not None or dx_all is not None:
                    dx_h[e] = (0.0 if dx is None else dx) + (0.0 if dx_all is None else dx_all)
                P_plus[e] = P
                xb_h[e] = xb
                ba, bg = sensor_correction(xb, model)
                bax, bay, baz = ba.tolist()
                bgx, bgy, bgz = bg.tolist()
                t_prev_epoch = tj
                R_prev = R_of(x)
                dV0 = dV1 = dV2 = 0.0
                book[e] = self._book()
                e += 1
                next_epoch = int(epochs[e]) if e < E else N
            states.append(x)
            if progress is not None and (j - start) % prog_every == 0:
                progress("forward", float(j - start), float(N - 1 - start))
        flat = np.fromiter(chain.from_iterable(states), float, count=15 * len(states))   # np.array(states), 2x faster
        return ForwardHistory(start=start, states=flat.reshape(len(states), 15), epoch_index=epochs, P_plus=P_plus,
                              P_minus=P_minus, Phi=Phi_h, dx=dx_h, xb=xb_h, innovations=self.innov,
                              counts=self._counts(), book=book, mag_ev=self.mag_ev)


def forward(problem: Problem, settings: EkfSettings, model: ErrorModel, P0: np.ndarray, xb0: np.ndarray,
            progress=None, mag_accept: np.ndarray | None = None, resume: ForwardHistory | None = None,
            from_epoch: int = 1) -> ForwardHistory:
    """The forward pass of :class:`ForwardFilter` (resumed from ``from_epoch`` of ``resume`` if given)."""
    return ForwardFilter(problem, settings, model, P0, xb0, mag_accept).run(progress, resume, from_epoch)
