"""Raw GNSS in the factor graph, tightly coupled: every satellite's pseudorange and range rate with the receiver
clock — the shared model of :mod:`skinav_graph.models.raw_gnss` (its corrected measurements, noise, clock process
and gates, the ones the EKF uses) as GTSAM factors.

Variables. Every raw epoch e is a keyframe k(e) of its own (:mod:`.keyframes`: placed as the GNSS fixes are; a raw
epoch at a fix's time shares its keyframe) and has

* ``ANT(e)``: the antenna position at the epoch (n frame, the fixes' frame), A = p + R·L exactly by
  ``ReferenceFrameFactorPoint3Pose3``(ARM(e), X(k), ANT(e)) (C++, nonlinear), ``ARM(e)`` the lever arm held at the
  arm by a tight prior or, with the IMU–GNSS time offset estimated, tied to it as a fix's arm is
  (L − R̂ᵀ v̂_ant δt = a: the antenna δt later);
* ``CLK(e)``: the receiver clock (b m, d m/s) — a prior at the first epoch (the single-point clock, σ
  ``CLOCK_BIAS_PRIOR_M`` and ``CLOCK_DRIFT_PRIOR_MPS`` as the EKF's) and
  between consecutive epochs the two-state process b' = b + d Δt + w_b, d' = d + w_d with the model's exact (Φ, Q)
  (``RawGnssModel.clock_process``), a linear factor and so exact;

and the run ``RAW_CAL`` = (the inter-system bias of every further constellation (m), the frame offset o of the
fixes (n frame, m) when estimated), with priors (the single-point ISB, σ ``inter_system_sigma_m``; 0, σ
``frame_offset_sigma_m``) — the EKF's states ``isb_*`` and ``off``: the pseudoranges' frame = the fixes' + o.

Measurements: one linear factor per epoch and kind, a row per satellite, rebuilt at the estimate at every batch
pass (iSAM2: at the prediction, and again at the end where a satellite's weight changed):

* pseudorange ρ = |r_sat − r_e(A + o)| + b + isb_s on (ANT, CLK, RAW_CAL): exact in the clock and RAW_CAL; in A
  the line of sight is held at the estimate, which errs by |δA|² sin²/(2ρ) — 0.25 mm for 100 m;
* range rate ρ̇ = u·(v_sat − R_en0 v_ant) + d with v_ant = V + R(ω × a) (+ a_ant δt) on (V(k), CLK[, OFFSET_GNSS]):
  exact in V and d; the lever-arm velocity at the estimate (as the GNSS velocity factor's) and the line of sight
  held (as the EKF's, and GTSAM's DopplerFactorArm).

Why not GTSAM's PseudorangeFactorArm / DopplerFactorArm: their clock is one bias in seconds per factor — no
inter-system bias, no frame offset and no drift state (DopplerFactorArm takes the drift as the difference of two
biases over dt, which the two-state model is not) — and PseudorangeFactor adds the Sagnac term, which the
model's satellite positions, in the ECEF frame at reception, already carry (tests/unit/test_graph_raw.py measures
both).

Rejection, per satellite, by the rule every measurement has: the χ² 1-dof gate of ``model.gnss.gate_probability``
(``RawGnssModel.gate_pr`` / ``gate_rr``), with the graph's robust kernel — as IRLS weights of the rows (the
magnetometer's way: a linear factor carries no kernel). The first pass gates the residuals at the initial state
with each epoch's median (the clock) taken out and the variance widened by the initial state's error
(``PREFIT_PR_M``, ``PREFIT_RR_MPS``: gross errors only — a wrong ephemeris, a multipath burst of tens of
metres); every later pass gates the residuals at the previous solution and weights the rest by the kernel. The
post-fit residuals are the Innovations ``pseudorange`` and ``range_rate``, labelled with the satellite and
accepted where their NIS is within the gate (the rule of every other innovation of the graph).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import gtsam
import numpy as np

from ...data.solution import Innovations, ReceiverClock
from ...models.raw_gnss_settings import CLOCK_BIAS_PRIOR_M, CLOCK_DRIFT_PRIOR_MPS
from .noise import ANT, ARM, CLK, OFFSET_GNSS, RAW_CAL, V, X, diagonal, linear_factor, robust_weight

if TYPE_CHECKING:
    from ...models.raw_gnss import RawGnssModel

ARM_SIGMA_M = 1e-4        # holds ARM(e) at the lever arm (as a fix's L(i))
ANTENNA_SIGMA_M = 1e-3    # A(e) = p + R L(e): far below any pseudorange noise
# the first pass's allowance for the error of the initial state (dead reckoning between fix resets, a predicted
# state): its gate is for gross errors, the later passes gate at a solution
PREFIT_PR_M = 10.0
PREFIT_RR_MPS = 1.0
PREFIT_CP_MPS = 1.0       # of a carrier's time difference, per second of its interval (a velocity error)
MOVED_M = 10.0            # an antenna estimate that moved more than this relinearizes the lines of sight


@dataclass
class RawWeights:
    """IRLS weight of every row of the raw model (0: rejected or not measured): pseudorange, range rate and the
    carrier's time difference."""

    pr: np.ndarray
    rr: np.ndarray
    cp: np.ndarray

    @classmethod
    def zeros(cls, m: int) -> "RawWeights":
        return cls(np.zeros(m), np.zeros(m), np.zeros(m))

    def take(self, other: "RawWeights", rows: np.ndarray) -> None:
        """These rows' weights from ``other`` (what the graph now holds)."""
        for a, b in zip(self.kinds(), other.kinds()):
            a[rows] = b[rows]

    def kinds(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.pr, self.rr, self.cp

    def changed(self, other: "RawWeights | None", tol: float = 1e-3) -> bool:
        if other is None:
            return True
        return any(np.abs(a - b).max(initial=0.0) > tol for a, b in zip(self.kinds(), other.kinds()))

    def epoch_changed(self, other: "RawWeights", starts: np.ndarray, stops: np.ndarray) -> np.ndarray:
        """(E,) bool: epochs where a row was accepted in one and not the other or its weight moved by > 0.25 (the
        magnetometer's rule for replacing a factor in iSAM2)."""
        out = np.zeros(len(starts), bool)
        for w, u in zip(self.kinds(), other.kinds()):
            bad = ((w > 0) != (u > 0)) | (np.abs(w - u) > 0.25)
            cum = np.concatenate([[0], np.cumsum(bad)])
            out |= cum[stops] > cum[starts]
        return out


class RawGraph:
    """The raw GNSS part of one run's graph: keys, initial values, factors, weights, residuals, the clock output."""

    def __init__(self, model, raw: "RawGnssModel"):
        self.model = model
        self.raw = raw
        E = len(raw)
        self.E = E
        self.kf_of_epoch = model.kf.keyframe_of_raw(E)
        self.epochs = np.flatnonzero(self.kf_of_epoch >= 0)          # in the graph, in time order
        self.R_en0 = model.frame.R_en0
        self.ecef0 = np.asarray(model.frame.ecef0_m, float)
        self.arm_b = np.asarray(raw.lever_arm_b_m, float)
        self.sig_pr = np.sqrt(raw.var_pr_m2)
        self.sig_rr = np.sqrt(raw.var_rr_m2ps2)
        self.has_pr = np.isfinite(raw.pseudorange_m) & bool(raw.use_pseudorange)
        self.has_rr = np.isfinite(raw.range_rate_mps)
        self.epoch_of_row = raw.epoch_of_row
        self.sig_cp = np.sqrt(raw.var_cp_m2)
        self.dt_cp = np.full(len(raw.sat), np.nan)     # the carrier difference's interval (s)
        has_prev = raw.carrier_prev_row >= 0
        self.dt_cp[has_prev] = raw.t_s[self.epoch_of_row[has_prev]] - raw.t_s[raw.carrier_prev_epoch[has_prev]]
        self.n_isb = raw.n_isb
        self.offset = bool(raw.estimate_frame_offset)
        rs = raw.settings
        # the slowly varying error of each satellite (the EKF's Gauss-Markov sat_* states): a run's constant here,
        # its correlation time (600 s by default) being longer than a run
        self.n_sat = len(raw.satellites) if (rs.satellite_bias_sigma_m > 0 and raw.use_pseudorange) else 0
        self.cal_dim = self.n_isb + 3 * self.offset + self.n_sat
        self.isb_rows = np.zeros((len(raw.sat), self.n_isb + self.n_sat))
        for k in range(self.n_isb):
            self.isb_rows[:, k] = raw.system_index == k + 1
        if self.n_sat:
            self.isb_rows[np.arange(len(raw.sat)), self.n_isb + raw.sat_index] = 1.0
        self.cal_prior_sigma = np.concatenate([np.full(self.n_isb, rs.inter_system_sigma_m),
                                               np.full(3 * self.offset, rs.frame_offset_sigma_m),
                                               np.full(self.n_sat, rs.satellite_bias_sigma_m)])
        self.in_graph = np.zeros(E, bool)
        self.in_graph[self.epochs] = True
        self.row_in_graph = self.in_graph[self.epoch_of_row]
        # a carrier difference needs both of its epochs in the graph
        self.has_cp = np.isfinite(raw.carrier_delta_m) & has_prev
        self.has_cp[has_prev] &= self.row_in_graph[raw.carrier_prev_row[has_prev]]

    # ---- geometry: the shared model's prediction -------------------------------------------------------------
    def cal_parts(self, cal: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
        """(inter-system bias of every system (S,), 0 for the reference; the frame offset (3,) or None)."""
        cal = np.zeros(self.cal_dim) if cal is None else np.asarray(cal, float)
        isb = np.concatenate([[0.0], cal[:self.n_isb]])
        return isb, (cal[self.n_isb:self.n_isb + 3] if self.offset else None)

    def satellite_errors(self, cal: np.ndarray | None) -> np.ndarray:
        """(satellites,) the per-satellite pseudorange errors (zeros without them)."""
        if not self.n_sat or cal is None:
            return np.zeros(len(self.raw.satellites))
        return np.asarray(cal, float)[self.n_isb + 3 * self.offset:]

    def ecef(self, ant_n: np.ndarray, cal: np.ndarray | None) -> np.ndarray:
        """ECEF position of antenna positions ``ant_n`` (..., 3) of the fixes' frame, the frame offset added."""
        off = self.cal_parts(cal)[1]
        d = ant_n if off is None else ant_n + off
        return self.ecef0 + d @ self.R_en0.T

    def pseudorange_model(self, rows, ant_n, clock, cal) -> tuple[np.ndarray, np.ndarray]:
        """(predicted pseudorange ρ = |r_sat − r_ant| + b + isb_s, lines of sight in n) of ``rows``; ``ant_n`` and
        ``clock`` per row (m, 3) / (m, 2) or one for all."""
        rng, u_e, _ = self.raw.predict(rows, self.ecef(ant_n, cal))
        isb = self.cal_parts(cal)[0]
        clock = np.atleast_2d(clock)
        sat = self.satellite_errors(cal)[self.raw.sat_index[rows]]
        return rng + clock[:, 0] + isb[self.raw.system_index[rows]] + sat, u_e @ self.R_en0

    def range_rate_model(self, rows, ant_n, vel_ant_n, clock, cal) -> tuple[np.ndarray, np.ndarray]:
        """(predicted range rate u·(v_sat − v_ant) + d, lines of sight in n) of ``rows``."""
        _, u_e, rr = self.raw.predict(rows, self.ecef(ant_n, cal), np.asarray(vel_ant_n, float) @ self.R_en0.T)
        return rr + np.atleast_2d(clock)[:, 1], u_e @ self.R_en0

    def carrier_model(self, rows, ant_n, ant_prev_n, clock, clock_prev, cal) -> tuple[np.ndarray, np.ndarray,
                                                                                     np.ndarray]:
        """(predicted carrier difference |r_sat − r_ant| − |r_sat' − r_ant'| + b − b', lines of sight in n now and
        at the previous epoch (primed)) of ``rows``; per row or one for all, as :meth:`pseudorange_model`. The
        ambiguity, the inter-system and per-satellite biases and the frame offset's own size cancel."""
        d, u_e, u_p = self.raw.predict_carrier_delta(rows, self.ecef(ant_n, cal), self.ecef(ant_prev_n, cal))
        return (d + np.atleast_2d(clock)[:, 0] - np.atleast_2d(clock_prev)[:, 0], u_e @ self.R_en0,
                u_p @ self.R_en0)

    # ---- states at a keyframe ---------------------------------------------------------------------------------
    def antenna_velocity(self, k: int, st) -> tuple[np.ndarray, np.ndarray | None]:
        """(antenna velocity at keyframe k at the IMU time + the offset estimate, the antenna acceleration or None
        without the offset): V + R (ω × a) + a_ant δt."""
        m = self.model
        R, v, bg = st.R_nb[k], st.vel_n[k], st.gyro_bias_b[k]
        vel = v + m.antenna_rate_term(k, R, bg)
        if not m.estimate_offset_gnss:
            return vel, None
        a_ant = m.antenna_acceleration(k, R, v, st.accel_bias_b[k], bg)
        return vel + a_ant * st.time_offset_gnss_s, a_ant

    def antenna_from_pose(self, k: int, st) -> np.ndarray:
        """p + R a at keyframe k (+ the antenna velocity × the offset estimate)."""
        m = self.model
        ant = st.pos_n[k] + st.R_nb[k] @ self.arm_b
        if m.estimate_offset_gnss:
            ant = ant + st.time_offset_gnss_s * (st.vel_n[k] + m.antenna_rate_term(k, st.R_nb[k], st.gyro_bias_b[k]))
        return ant

    def cal_initial(self) -> np.ndarray:
        return np.concatenate([np.asarray(self.raw.isb0_m, float)[:self.n_isb], np.zeros(3 * self.offset),
                               np.zeros(self.n_sat)])

    def clock_prior_mean(self, e: int) -> np.ndarray:
        raw = self.raw
        return np.array([raw.clock_bias0_m + raw.clock_drift0_mps * (raw.t_s[e] - raw.t_s[0]), raw.clock_drift0_mps])

    def initialise(self, st, e: int, prev: int | None) -> None:
        """Initial antenna and clock of epoch e from the keyframe state: the clock propagated from the previous
        epoch (or the single-point prior), then each part set to the median of the epoch's residuals where it has
        measurements (a clock that wandered is found again)."""
        k = int(self.kf_of_epoch[e])
        ant = self.antenna_from_pose(k, st)
        st.raw_ant_n[e] = ant
        if prev is None or not np.isfinite(st.raw_clock[prev]).all():
            clock = self.clock_prior_mean(e)
        else:
            Phi, _ = self.raw.clock_process(float(self.raw.t_s[e] - self.raw.t_s[prev]))
            clock = Phi @ st.raw_clock[prev]
        rows = np.arange(self.raw.epoch_start[e], self.raw.epoch_stop[e])
        pr = rows[self.has_pr[rows]]
        if pr.size:
            h, _ = self.pseudorange_model(pr, ant, np.zeros(2), st.raw_cal)
            clock[0] = float(np.median(self.raw.pseudorange_m[pr] - h))
        rr = rows[self.has_rr[rows]]
        if rr.size:
            h, _ = self.range_rate_model(rr, ant, self.antenna_velocity(k, st)[0], np.zeros(2), st.raw_cal)
            clock[1] = float(np.median(self.raw.range_rate_mps[rr] - h))
        st.raw_clock[e] = clock

    # ---- factors ----------------------------------------------------------------------------------------------
    def run_values(self) -> list[tuple[int, np.ndarray]]:
        return [(RAW_CAL, self.cal_initial())] if self.cal_dim else []

    def run_priors(self) -> list:
        if not self.cal_dim:
            return []
        return [gtsam.PriorFactorVector(RAW_CAL, self.cal_initial(), diagonal(self.cal_prior_sigma))]

    def fixed_factors(self, e: int, prev: int | None, st) -> tuple[list, list[tuple[int, np.ndarray]]]:
        """The estimate-independent factors of epoch e and its new (key, value) pairs: the arm (prior, or the time
        offset's link), the antenna point, the clock's prior (first epoch, ``prev`` None) or process from epoch
        ``prev``."""
        m = self.model
        k = int(self.kf_of_epoch[e])
        out = []
        if m.estimate_offset_gnss:
            out.extend(m.arm_offset_link(ARM(e), k, st))
        else:
            out.append(gtsam.PriorFactorPoint3(ARM(e), self.arm_b, diagonal([ARM_SIGMA_M] * 3)))
        out.append(gtsam.ReferenceFrameFactorPoint3Pose3(ARM(e), X(k), ANT(e), diagonal([ANTENNA_SIGMA_M] * 3)))
        if prev is None:
            out.append(gtsam.PriorFactorVector(CLK(e), self.clock_prior_mean(e),
                                               diagonal([CLOCK_BIAS_PRIOR_M, CLOCK_DRIFT_PRIOR_MPS])))
        else:
            out.append(self.clock_process_factor(prev, e))
        vals = [(ARM(e), self.arm_b.copy()), (ANT(e), st.raw_ant_n[e].copy()), (CLK(e), st.raw_clock[e].copy())]
        return out, vals

    def clock_process_factor(self, a: int, b: int):
        """W (K_b − Φ K_a) = w, W Q Wᵀ = I: the two-state clock from epoch a to b, exact (linear)."""
        Phi, Q = self.raw.clock_process(float(self.raw.t_s[b] - self.raw.t_s[a]))
        W = np.linalg.inv(np.linalg.cholesky(Q))
        lin = gtsam.Values()
        lin.insert(CLK(a), np.zeros(2))
        lin.insert(CLK(b), np.zeros(2))
        return linear_factor([(CLK(a), -W @ Phi), (CLK(b), W)], np.zeros(2), np.ones(2), lin)

    def rows_of(self, e: int, has: np.ndarray, w: np.ndarray) -> np.ndarray:
        rows = np.arange(self.raw.epoch_start[e], self.raw.epoch_stop[e])
        return rows[has[rows] & (w[rows] > 0)]

    def pseudorange_factor(self, e: int, st, w: np.ndarray):
        """The pseudoranges of epoch e with weight > 0, linearized at the estimate (None: none)."""
        rows = self.rows_of(e, self.has_pr, w)
        if not rows.size:
            return None
        ant, clock, cal = st.raw_ant_n[e], st.raw_clock[e], st.raw_cal
        h, u_n = self.pseudorange_model(rows, ant, clock, cal)
        rhs = self.raw.pseudorange_m[rows] - h
        A_clk = np.zeros((rows.size, 2))
        A_clk[:, 0] = 1.0
        lin = gtsam.Values()
        lin.insert(ANT(e), np.asarray(ant, float))
        lin.insert(CLK(e), np.asarray(clock, float))
        blocks = [(ANT(e), -u_n), (CLK(e), A_clk)]
        if self.cal_dim:
            lin.insert(RAW_CAL, np.asarray(cal, float))
            isb_rows = self.isb_rows[rows]
            A_cal = np.hstack([isb_rows[:, :self.n_isb]] + ([-u_n] if self.offset else []) + [isb_rows[:, self.n_isb:]])
            blocks.append((RAW_CAL, A_cal))
        return linear_factor(blocks, rhs, self.sig_pr[rows] / np.sqrt(w[rows]), lin)

    def range_rate_factor(self, e: int, st, w: np.ndarray):
        """The range rates of epoch e with weight > 0, linearized at the estimate (None: none)."""
        rows = self.rows_of(e, self.has_rr, w)
        if not rows.size:
            return None
        k = int(self.kf_of_epoch[e])
        vel, a_ant = self.antenna_velocity(k, st)
        clock = st.raw_clock[e]
        h, u_n = self.range_rate_model(rows, st.raw_ant_n[e], vel, clock, st.raw_cal)
        rhs = self.raw.range_rate_mps[rows] - h
        A_clk = np.zeros((rows.size, 2))
        A_clk[:, 1] = 1.0
        lin = gtsam.Values()
        lin.insert(V(k), np.asarray(st.vel_n[k], float))
        lin.insert(CLK(e), np.asarray(clock, float))
        blocks = [(V(k), -u_n), (CLK(e), A_clk)]
        if a_ant is not None:
            lin.insert(OFFSET_GNSS, np.array([st.time_offset_gnss_s]))
            blocks.append((OFFSET_GNSS, -(u_n @ a_ant)[:, None]))
        return linear_factor(blocks, rhs, self.sig_rr[rows] / np.sqrt(w[rows]), lin)

    def carrier_factor(self, e: int, st, w: np.ndarray):
        """The carrier differences from the previous epoch p to epoch e with weight > 0 on (ANT(e), ANT(p), CLK(e),
        CLK(p)), linearized at the estimate (None: none)."""
        rows = self.rows_of(e, self.has_cp, w)
        if not rows.size:
            return None
        p = int(self.raw.carrier_prev_epoch[rows[0]])
        h, u_e, u_p = self.carrier_model(rows, st.raw_ant_n[e], st.raw_ant_n[p], st.raw_clock[e], st.raw_clock[p],
                                         st.raw_cal)
        rhs = self.raw.carrier_delta_m[rows] - h
        A_clk = np.zeros((rows.size, 2))
        A_clk[:, 0] = 1.0
        lin = gtsam.Values()
        for key, val in ((ANT(e), st.raw_ant_n[e]), (ANT(p), st.raw_ant_n[p]), (CLK(e), st.raw_clock[e]),
                         (CLK(p), st.raw_clock[p])):
            lin.insert(key, np.asarray(val, float))
        blocks = [(ANT(e), -u_e), (ANT(p), u_p), (CLK(e), A_clk), (CLK(p), -A_clk)]
        return linear_factor(blocks, rhs, self.sig_cp[rows] / np.sqrt(w[rows]), lin)

    def dependent_factors(self, e: int, st, w: RawWeights) -> list:
        return [f for f in (self.pseudorange_factor(e, st, w.pr), self.range_rate_factor(e, st, w.rr),
                            self.carrier_factor(e, st, w.cp)) if f is not None]

    # ---- residuals, weights, innovations ------------------------------------------------------------------
    def residuals(self, st, epochs=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(M,) post-fit residuals z − h of the pseudoranges, range rates and carrier differences at ``st`` (NaN:
        not measured, or not an epoch of ``epochs``, default every epoch in the graph with an estimate)."""
        raw = self.raw
        M = len(raw.sat)
        r_pr, r_rr, r_cp = np.full(M, np.nan), np.full(M, np.nan), np.full(M, np.nan)
        eps = self.epochs if epochs is None else np.asarray(epochs, np.int64)
        eps = eps[np.isfinite(st.raw_clock[eps]).all(axis=1)] if len(eps) else eps
        if not len(eps):
            return r_pr, r_rr, r_cp
        rows = np.concatenate([np.arange(raw.epoch_start[e], raw.epoch_stop[e]) for e in eps])
        er = self.epoch_of_row[rows]
        vel = np.zeros((self.E, 3))
        for e in eps:
            vel[e] = self.antenna_velocity(int(self.kf_of_epoch[e]), st)[0]
        ant, clock = st.raw_ant_n[er], st.raw_clock[er]
        for has, z, out in ((self.has_pr, raw.pseudorange_m, r_pr), (self.has_rr, raw.range_rate_mps, r_rr)):
            q = has[rows]
            if not q.any():
                continue
            if out is r_pr:
                h, _ = self.pseudorange_model(rows[q], ant[q], clock[q], st.raw_cal)
            else:
                h, _ = self.range_rate_model(rows[q], ant[q], vel[er[q]], clock[q], st.raw_cal)
            out[rows[q]] = z[rows[q]] - h
        q = self.has_cp[rows]
        if q.any():
            rq = rows[q]
            pe = raw.carrier_prev_epoch[rq]
            ok = np.isfinite(st.raw_clock[pe]).all(axis=1)
            rq, pe = rq[ok], pe[ok]
            if rq.size:
                h, _, _ = self.carrier_model(rq, st.raw_ant_n[self.epoch_of_row[rq]], st.raw_ant_n[pe],
                                             st.raw_clock[self.epoch_of_row[rq]], st.raw_clock[pe], st.raw_cal)
                r_cp[rq] = raw.carrier_delta_m[rq] - h
        return r_pr, r_rr, r_cp

    def weights(self, st, first: bool, epochs=None) -> RawWeights:
        """IRLS weights of every row at ``st``: ``first``, the prefit gate (the epoch's median residual taken out,
        the variance widened by the initial state's error); else the gate at a solution and the robust kernel."""
        raw = self.raw
        r_pr, r_rr, r_cp = self.residuals(st, epochs)
        out = []
        for r, sig, gate, allow in ((r_pr, self.sig_pr, raw.gate_pr, PREFIT_PR_M),
                                    (r_rr, self.sig_rr, raw.gate_rr, PREFIT_RR_MPS),
                                    (r_cp, self.sig_cp, raw.gate_cp, PREFIT_CP_MPS * np.nan_to_num(self.dt_cp))):
            have = np.isfinite(r)
            w = np.zeros(len(r))
            if first:
                c = np.zeros(len(r))
                for e in np.unique(self.epoch_of_row[have]):
                    rows = np.arange(raw.epoch_start[e], raw.epoch_stop[e])
                    rows = rows[have[rows]]
                    c[rows] = np.median(r[rows])
                nis = (r - c) ** 2 / (sig ** 2 + allow ** 2)
                w[have] = (nis[have] <= gate).astype(float)
            else:
                nis = (r / sig) ** 2
                w[have] = np.where(nis[have] > gate, 0.0, robust_weight(np.sqrt(nis[have]), self.model.s))
            out.append(w)
        return RawWeights(out[0], out[1], out[2])

    def innovations(self, st) -> tuple[Innovations, ...]:
        """Post-fit residuals of every satellite at every epoch in the graph (labelled with the satellite),
        accepted where the NIS is within the shared gate."""
        raw = self.raw
        out = []
        for kind, r, sig, gate in zip(("pseudorange", "range_rate", "carrier"), self.residuals(st),
                                      (self.sig_pr, self.sig_rr, self.sig_cp), (raw.gate_pr, raw.gate_rr, raw.gate_cp)):
            sel = np.flatnonzero(np.isfinite(r))
            if not sel.size:
                continue
            nis = (r[sel] / sig[sel]) ** 2
            out.append(Innovations(kind, raw.t_s[self.epoch_of_row[sel]], r[sel][:, None], sig[sel][:, None], nis,
                                   nis <= gate, label=np.asarray(raw.sat[sel]).astype(str)))
        return tuple(out)

    def receiver_clock(self, st) -> ReceiverClock:
        """The receiver clock at the raw epochs of the graph with its marginal σ, the inter-system biases and the
        frame offset (:class:`~skinav_graph.data.solution.ReceiverClock`, as the EKF reports it)."""
        raw = self.raw
        eps = self.epochs
        cov = st.raw_clock_cov[eps] if st.raw_clock_cov is not None else np.full((len(eps), 2, 2), np.nan)
        cal_cov = (st.calibration_cov or {}).get(RAW_CAL)
        var = np.full(self.cal_dim, np.nan) if cal_cov is None else np.diagonal(np.atleast_2d(cal_cov)).copy()
        sig = np.sqrt(np.maximum(var, 0.0))
        cal = st.raw_cal if st.raw_cal is not None else self.cal_initial()
        off = off_sig = None
        if self.offset:
            off, off_sig = cal[self.n_isb:self.n_isb + 3].copy(), sig[self.n_isb:self.n_isb + 3]
        return ReceiverClock(t_s=raw.t_s[eps], bias_m=st.raw_clock[eps, 0],
                             bias_sigma_m=np.sqrt(np.maximum(cov[:, 0, 0], 0.0)), drift_mps=st.raw_clock[eps, 1],
                             drift_sigma_mps=np.sqrt(np.maximum(cov[:, 1, 1], 0.0)), systems=raw.systems,
                             isb_m=cal[:self.n_isb].copy(), isb_sigma_m=sig[:self.n_isb], jumps=raw.clock_jumps,
                             frame_offset_n_m=off, frame_offset_sigma_m=off_sig)


__all__ = ["RawGraph", "RawWeights", "PREFIT_PR_M", "PREFIT_RR_MPS", "PREFIT_CP_MPS", "ARM_SIGMA_M", "ANTENNA_SIGMA_M"]
