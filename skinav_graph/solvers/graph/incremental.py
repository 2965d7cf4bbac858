"""iSAM2 smoother (``graph_isam2``): keyframes added in time order, one update per GNSS epoch (and at least
every second) or per keyframe.

Each interval is preintegrated about the current bias estimate of its first keyframe and the new keyframe is
initialized by prediction from the current estimate; the estimate-dependent models (antenna lever-arm
velocity, magnetometer linearization and robust weight) are built at the predicted state when the keyframe
is added — within a fraction of a degree of the final attitude, where the linearization error is a few nT.
The part before the alignment keyframe (when the alignment is taken later than the first sample) goes in
with the first update. Raw GNSS (tight coupling, :mod:`.raw`): every raw epoch is an update; its satellites go in
at the prediction with the first-pass gate, and after the sweep the gate at the estimate replaces the factors of
the epochs where a satellite's weight changed (as the magnetometer blocks are re-gated). iSAM2 runs with QR
(Cholesky fails on these graphs: docs/architecture/gtsam.md); at the end a few
updates with forced relinearization finish the job, and the marginals come from iSAM2 itself.
"""
from __future__ import annotations

import dataclasses
import time

import gtsam
import numpy as np

from ...models.timing import recentred_at, solve_recentred
from ...problem.problem import Problem
from ...data.solution import SolverOutput
from . import common as C
from . import warm as W
from .noise import ANT, CLK, MAG_CAL, RAW_CAL, B, D, V, X
from .settings import GraphSettings
from .batch import solution_marginals, locate_offsets    # the same graph in batch: where are the clocks, the σ
from .raw import RawWeights


READ_BACK_S = 1.0
"""The newest keyframe's estimate is read back, as the base of the next prediction, at most once per this much data
(and not at all from a warm start; at every update with raw GNSS, whose clock prediction needs it): reading any
estimate back solves the whole Bayes tree again — the turn-on bias constant and the time offsets, linked to every
interval or fix, sit in the root clique and in every separator, so the wildfire never stops — which took 2/3 of
iSAM2's time at 5 Hz GNSS on a 7-minute drive. Between reads the prediction carries on from the last estimate."""


def solve_isam2(problem: Problem, settings: GraphSettings = GraphSettings(), progress=None,
                start: SolverOutput | None = None) -> SolverOutput:
    """iSAM2 smoother, one update per GNSS epoch or keyframe (solution ``graph_isam2``). With the time offsets
    estimated, the batch solves that locate them hand their solution on: the keyframes go into iSAM2 at it
    instead of at the prediction, so that iSAM2 hardly relinearizes. ``start``: this solver's solution of the
    same run with other GNSS exclusions or σ (:mod:`skinav_graph.solvers.robust`), solved again from it on the stamps it ended on."""
    warm = start.warm if start is not None and isinstance(start.warm, W.GraphWarm) else None
    if warm is not None:
        problem = recentred_at(problem, warm.applied_gnss_s, warm.applied_mag_s)
    return solve_recentred(lambda p, n, final, w: _solve_once(p, settings, progress, n, final, w), problem,
                           lambda p, n, final, w: locate_offsets(p, settings, n, w), warm=warm)


def _solve_once(problem: Problem, settings: GraphSettings, progress, recentred: int, final: bool = True,
                warm: W.GraphWarm | None = None) -> tuple[SolverOutput | None, tuple[float, float], W.GraphWarm]:
    """One solve; with ``final`` False for the time offsets only (no covariance, no output). ``warm``: a solution
    of (nearly) this problem, the initial value of every keyframe (instead of the prediction)."""
    timings = {"preintegration": 0.0, "build": 0.0, "optimize": 0.0}
    t0 = time.perf_counter()
    model = C.prepare(problem, settings)
    timings["prepare"] = time.perf_counter() - t0
    kf = model.kf
    K = len(kf)
    ka = model.k_align
    rg = model.raw
    isam = gtsam.ISAM2(C.isam2_params(settings, model.mag_cal_dim, None if rg is None else rg.cal_dim))
    st = C.initial_states(model)
    ws = warm_values = None
    if warm is not None:               # the keyframes' and the run's initial values, the magnetometer's too
        ws = W.warm_states(model, warm, st)
        warm_values = W.run_values(model, warm)
        st.mag_bias_b = None if ws.mag_bias_b is None else ws.mag_bias_b.copy()
        st.field_error_n, st.time_offset_mag_s = ws.field_error_n, ws.time_offset_mag_s
        for name in ("raw_ant_n", "raw_clock", "raw_cal"):
            setattr(st, name, getattr(ws, name))
    chain = C.Chain()
    # blocks averaged once with the alignment gyro bias (the warm start's biases when there is one): the
    # rotation inside an interval hardly depends on it
    blocks = C.mag_blocks(model, st if ws is None else ws)
    block_of_kf = {} if blocks is None else {int(k): q for q, k in enumerate(blocks.keyframe)}
    gate = None if blocks is None else model.mag_gate(blocks, st.mag_bias_b, st.field_error_n, first=True)
    pending = {"graph": gtsam.NonlinearFactorGraph(), "values": gtsam.Values(), "mag": []}
    mag_index: dict[int, int] = {}      # block -> iSAM2 index of its factor (the regating replaces them)
    used = np.zeros(0 if blocks is None else len(blocks.keyframe))    # the weight each block went in with
    n_updates = 0
    raw_index: dict[int, list[int]] = {}     # raw epoch -> iSAM2 indices of its measurement factors
    pending["raw"] = []
    raw_used = None if rg is None else RawWeights.zeros(len(rg.raw.sat))
    pending["vel"] = []
    vel_index: dict[int, int] = {}      # fix -> iSAM2 index of its velocity factor (refitted after the sweep)
    vel_at: dict[int, tuple] = {}       # fix -> (R_nb, gyro bias) its velocity factor was built at

    def add_keyframe(k: int, imu: list) -> None:
        g, v = pending["graph"], pending["values"]
        v.insert(X(k), st.pose(k))
        v.insert(V(k), st.vel_n[k])
        v.insert(B(k), st.bias(k))
        for f in imu:
            g.add(f)
        if k > 0:
            add_mag(k - 1)
        e = int(kf.raw_index[k]) if rg is not None else -1
        if e >= 0:                     # the raw epoch at the predicted state (its clock from the last estimate)
            rg.initialise(st, e, chain.last_raw)
        new = C.keyframe_measurements(model, k, st, chain, g, v, with_velocity=False)
        if ws is not None:
            W.take_points(v, new, ws, model)
        i = int(kf.gnss_index[k])
        if i >= 0 and model.fix_has_vel[i]:       # its lever-arm term at the predicted attitude: refitted later
            for f in C.gnss_dependent_factors(model, i, st):
                pending["vel"].append((i, g.size()))
                g.add(f)
            vel_at[i] = (st.R_nb[k].copy(), st.gyro_bias_b[k].copy())
        if e >= 0:
            add_raw(e)

    def add_raw(e: int) -> None:
        """The satellites of raw epoch e, gated at the predicted state by the first-pass rule."""
        w = rg.weights(st, first=True, epochs=[e])
        rows = np.arange(rg.raw.epoch_start[e], rg.raw.epoch_stop[e])
        raw_used.take(w, rows)
        for f in rg.dependent_factors(e, st, w):
            pending["raw"].append((e, pending["graph"].size()))
            pending["graph"].add(f)

    def add_mag(k: int) -> None:
        """The block of interval k (samples up to keyframe k+1) constrains X(k). During the sweep only the
        magnitude gate applies (the first-pass rule: a χ² gate at a predicted state can lock out a field the
        estimate has not found yet); the residual gates come with the final refit."""
        q = block_of_kf.get(k)
        if q is None or not gate[q]:
            return
        j = int(blocks.cell[q])
        d = st.mag_bias_b[j] if st.mag_bias_b is not None else np.zeros(3)
        if model.mag_estimate_bias:
            C.mag_cell(model, j, chain, pending["graph"], pending["values"], d)
        pending["mag"].append((q, pending["graph"].size()))
        pending["graph"].add(model.mag_factor(q, blocks, st.R_nb[k], d, 1.0, st.field_error_n))
        used[q] = 1.0

    last_read = [-np.inf]             # data time of the last estimate read back

    def update(k: int) -> None:
        nonlocal n_updates
        t1 = time.perf_counter()
        idx = isam.update(pending["graph"], pending["values"]).getNewFactorsIndices()
        mag_index.update((q, int(idx[pos])) for q, pos in pending["mag"])
        vel_index.update((i, int(idx[pos])) for i, pos in pending["vel"])
        pending["vel"] = []
        for e, pos in pending["raw"]:
            raw_index.setdefault(e, []).append(int(idx[pos]))
        pending["graph"], pending["values"], pending["mag"], pending["raw"] = (gtsam.NonlinearFactorGraph(),
                                                                               gtsam.Values(), [], [])
        n_updates += 1
        if ws is not None or (rg is None and kf.t_s[k] - last_read[0] < READ_BACK_S - 1e-6):
            timings["optimize"] += time.perf_counter() - t1
            return
        last_read[0] = kf.t_s[k]
        # the current estimate of the newest keyframe is the base of the next prediction
        pose = isam.calculateEstimatePose3(X(k))
        st.R_nb[k] = pose.rotation().matrix()
        st.pos_n[k] = pose.translation()
        st.vel_n[k] = isam.calculateEstimateVector(V(k))
        b = isam.calculateEstimateConstantBias(B(k))
        st.accel_bias_b[k], st.gyro_bias_b[k] = b.accelerometer(), b.gyroscope()
        if st.mag_bias_b is not None and chain.cells:
            j = max(chain.cells)
            st.mag_bias_b[j] = isam.calculateEstimateVector(D(j))
        if model.mag_cal_dim:
            dh, dtm = model.mag_cal_parts(isam.calculateEstimateVector(MAG_CAL))
            st.field_error_n = dh
            st.time_offset_mag_s = dtm
        if rg is not None and chain.last_raw is not None:    # the newest clock: the base of the next prediction
            e = chain.last_raw
            st.raw_clock[e] = isam.calculateEstimateVector(CLK(e))
            st.raw_ant_n[e] = isam.calculateEstimatePoint3(ANT(e))
            if rg.cal_dim:
                st.raw_cal = np.asarray(isam.calculateEstimateVector(RAW_CAL), float).copy()
        timings["optimize"] += time.perf_counter() - t1

    # 1) everything up to the alignment keyframe in one update (its prior sits at the end of that part)
    t1 = time.perf_counter()
    bias0 = st.bias(ka)
    pims0 = {i: model.preintegrate(i, bias0) for i in range(ka)}
    timings["preintegration"] += time.perf_counter() - t1
    t1 = time.perf_counter()
    if ws is None:
        C.backward_chain(model, st, pims0)
    else:
        _take(st, ws, range(ka + 1))
    for f in model.prior_factors() + model.calibration_priors():
        pending["graph"].add(f)
    for key, value in W.with_run_values(C.run_values(model), warm_values):
        pending["values"].insert(key, value)
    for k in range(ka + 1):
        add_keyframe(k, model.imu_factors(k - 1, pims0[k - 1]) if k > 0 else [])
    timings["build"] += time.perf_counter() - t1
    update(ka)
    last_update_t = kf.t_s[ka]
    step = C.every(K)
    # 2) forward, one keyframe at a time
    for k in range(ka + 1, K):
        i = k - 1
        t1 = time.perf_counter()
        pim = model.preintegrate(i, st.bias(i))
        timings["preintegration"] += time.perf_counter() - t1
        t1 = time.perf_counter()
        if ws is None:
            C.predict(pim, st, i)
        else:
            _take(st, ws, (k,))
        add_keyframe(k, model.imu_factors(i, pim))
        timings["build"] += time.perf_counter() - t1
        raw_epoch = rg is not None and kf.raw_index[k] >= 0
        if (settings.isam2_update == "keyframe" or kf.gnss_index[k] >= 0 or raw_epoch or kf.t_s[k] - last_update_t >= 1.0
                or k == K - 1):
            update(k)
            last_update_t = kf.t_s[k]
        if k % step == 0:
            C.report(progress, "optimize", k, K - 1)
    t1 = time.perf_counter()
    regated = 0
    for _ in range(settings.relinearize_passes - 1 if blocks is not None else 0):   # the batch's later passes
        if not _regate(model, isam, st, chain, blocks, mag_index, used, K):
            break
        regated += 1
    refits = 0
    for _ in range(settings.relinearize_passes - 1):
        if not _refit_velocity(model, isam, st, vel_index, vel_at, K):
            break
        refits += 1
    raw_regates = 0
    for _ in range(settings.relinearize_passes - 1 if rg is not None else 0):
        if not _regate_raw(model, isam, st, raw_index, raw_used, K):
            break
        raw_regates += 1
    for _ in range(settings.isam2_final_updates):
        isam.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), force_relinearize=True)
    timings["optimize"] += time.perf_counter() - t1
    C.report(progress, "optimize", K - 1, K - 1)

    t1 = time.perf_counter()
    est = isam.calculateEstimate()
    C.read_states(est, st, range(K))
    C.read_aux(model, est, st)
    handed = W.warm_of(model, st, est)
    if not final:
        return None, (st.time_offset_gnss_s, st.time_offset_mag_s), handed
    notes: set = set()          # the fallbacks of the marginals and the time offset's sensitivities
    if settings.covariance:
        # the covariance from the batch Marginals of iSAM2's own factors at its estimate (the batch solver's
        # rule, Cholesky -> QR -> regularised): iSAM2's Bayes tree, ordered for incremental updates, made a
        # marginal per keyframe cost up to seconds and gigabytes on a long drive (> 8 min, 3.4 GB; the batch
        # Marginals of the same graph: 1.4 s)
        cov, how = solution_marginals(isam.getFactorsUnsafe(), est, settings, range(K), model, st)
        first, *more = how.split("+")
        notes.update(([] if first == "cholesky" else [f"marginals_{first}"]) + more)
    else:
        cov = None
        C.calibration_marginals(model, isam, st)
    timings["marginals"] = time.perf_counter() - t1
    details = {"updates": n_updates, "isam2_update": settings.isam2_update, "mag_regates": regated,
               "velocity_refits": refits, "start": "prediction" if warm is None else "warm"}
    if rg is not None:
        details["raw_regates"] = raw_regates
    out = C.finish("graph_isam2", model, st, cov, blocks, timings, n_updates, True, tuple(sorted(notes)), details,
                   progress, recentred)
    return dataclasses.replace(out, warm=handed), (st.time_offset_gnss_s, st.time_offset_mag_s), handed


def _take(st, ws, ks) -> None:
    """Keyframes ``ks`` of ``st`` set to the warm start's ``ws``."""
    for k in ks:
        st.R_nb[k], st.pos_n[k], st.vel_n[k] = ws.R_nb[k], ws.pos_n[k], ws.vel_n[k]
        st.accel_bias_b[k], st.gyro_bias_b[k] = ws.accel_bias_b[k], ws.gyro_bias_b[k]


def _regate(model, isam: gtsam.ISAM2, st, chain: C.Chain, blocks, mag_index: dict, used: np.ndarray, K: int
            ) -> bool:
    """The magnetometer blocks' weights at the current estimate (the residual gates and robust weights of the
    shared rule — what the batch solver applies between its passes); the blocks whose weight changed much are
    replaced (only those: removing factors all over the Bayes tree would cost more than the sweep). Returns
    whether any changed."""
    est = isam.calculateEstimate()
    C.read_states(est, st, range(K))
    C.read_aux(model, est, st)
    w = C.mag_weights(model, st, blocks)
    change = np.flatnonzero(((w > 0) != (used > 0)) | (np.abs(w - used) > 0.25))
    if not change.size:
        return False
    graph, values, added = gtsam.NonlinearFactorGraph(), gtsam.Values(), []
    d = st.mag_bias_b
    for q in change:
        if w[q] <= 0.0:
            continue
        k, j = int(blocks.keyframe[q]), int(blocks.cell[q])
        dq = d[j] if d is not None else np.zeros(3)
        if model.mag_estimate_bias and j not in chain.cells:
            C.mag_cell(model, j, chain, graph, values, dq)
        added.append((int(q), graph.size()))
        graph.add(model.mag_factor(int(q), blocks, st.R_nb[k], dq, float(w[q]), st.field_error_n))
    remove = [mag_index.pop(int(q)) for q in change if int(q) in mag_index]
    idx = isam.update(graph, values, remove).getNewFactorsIndices()
    mag_index.update((q, int(idx[pos])) for q, pos in added)
    used[change] = w[change]
    return True


def _refit_velocity(model, isam: gtsam.ISAM2, st, vel_index: dict, vel_at: dict, K: int) -> bool:
    """The GNSS velocity factors whose lever-arm term (R (ω − b_g) × arm: metres per second in a slalom turn)
    was built at an attitude or gyro bias that the estimate has since left — the batch's threshold for another
    pass: 0.2°, 0.05 °/s — rebuilt at the estimate. A keyframe predicted across a long IMU gap is tens of degrees
    off when its fix goes in, and that factor would pull the solution for the rest of the run. Returns whether
    any changed."""
    est = isam.calculateEstimate()
    C.read_states(est, st, range(K))
    change = []
    for i, (R0, bg0) in vel_at.items():
        k = int(model.kf_of_fix[i])
        c = 0.5 * (np.trace(R0.T @ st.R_nb[k]) - 1.0)
        if (np.arccos(np.clip(c, -1.0, 1.0)) > np.radians(0.2)
                or np.abs(st.gyro_bias_b[k] - bg0).max() > np.radians(0.05)):
            change.append(i)
    if not change:
        return False
    graph, added = gtsam.NonlinearFactorGraph(), []
    for i in change:
        k = int(model.kf_of_fix[i])
        for f in C.gnss_dependent_factors(model, i, st):
            added.append((i, graph.size()))
            graph.add(f)
        vel_at[i] = (st.R_nb[k].copy(), st.gyro_bias_b[k].copy())
    remove = [vel_index.pop(i) for i in change if i in vel_index]
    idx = isam.update(graph, gtsam.Values(), remove).getNewFactorsIndices()
    vel_index.update((i, int(idx[pos])) for i, pos in added)
    return True


def _regate_raw(model, isam: gtsam.ISAM2, st, raw_index: dict, used: RawWeights, K: int) -> bool:
    """The satellites' weights at the current estimate (the gate at a solution and the robust kernel, what the
    batch solver applies between its passes); the measurement factors of the epochs where one changed are
    replaced, built at the estimate. Returns whether any changed."""
    rg = model.raw
    est = isam.calculateEstimate()
    C.read_states(est, st, range(K))
    C.read_aux(model, est, st)
    w = rg.weights(st, first=False)
    change = np.flatnonzero(w.epoch_changed(used, rg.raw.epoch_start, rg.raw.epoch_stop) & rg.in_graph)
    if not change.size:
        return False
    graph, added = gtsam.NonlinearFactorGraph(), []
    for e in change:
        for f in rg.dependent_factors(int(e), st, w):
            added.append((int(e), graph.size()))
            graph.add(f)
    remove = [i for e in change for i in raw_index.pop(int(e), [])]
    idx = isam.update(graph, gtsam.Values(), remove).getNewFactorsIndices()
    for e, pos in added:
        raw_index.setdefault(e, []).append(int(idx[pos]))
    rows = np.concatenate([np.arange(rg.raw.epoch_start[e], rg.raw.epoch_stop[e]) for e in change])
    used.take(w, rows)        # what the graph now holds
    return True


__all__ = ["solve_isam2"]
