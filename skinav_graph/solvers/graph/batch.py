"""Batch Levenberg–Marquardt over the whole run (``graph_batch``) or over overlapping chunks
(``graph_fixed_lag``).

A chunk solves keyframes [k0, k1) and keeps [k0, s); s < k1 leaves ``fixed_lag_s`` of later data in the
solve, so every kept keyframe is smoothed with at least that much future. The next chunk starts at s with
the *marginal* of the factors before s on its boundary variables — pose, velocity and bias at s, the last
GNSS error state, the current magnetometer disturbance cell, the last raw GNSS epoch's clock — as a linear
prior (what a fixed-lag smoother does when it marginalizes): nothing is counted twice and memory is bounded by
one chunk. One chunk over the whole run is the full batch solution.

Per chunk: initial values by dead reckoning with position/velocity reset to GNSS at its epochs (backwards
from the alignment for the part before it), LM (multifrontal Cholesky, QR when it fails), then, if the
attitude moved or the robust kernel down-weights magnetometer blocks, another pass with the
estimate-dependent models (antenna lever-arm velocity, magnetometer linearization and weights) rebuilt at
the solution. Marginals from ``Marginals``, or from iSAM2 with QR where its Cholesky fails (docs/architecture/gtsam.md).
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import gtsam
import numpy as np

from ...core.errors import ConfigError, SolverError
from ...models.timing import recentred_at, solve_recentred
from ...problem.problem import Problem
from ...data.solution import SolverOutput
from . import common as C
from . import warm as W
from .model import GraphModel, KeyframeStates
from .noise import ANT, CLK, TURN_ON, B, D, V, X, Z
from .raw import MOVED_M
from .settings import GraphSettings
from ..quality import STATUSES, Check, Quality, assess


@dataclass
class _Carry:
    """What a chunk hands to the next: the prior on the boundary variables and the chain bookkeeping."""

    prior: list
    values: gtsam.Values          # linearization point of the prior (the boundary variables)
    chain: C.Chain
    solved_until: int             # keyframes before this one have values from a solve


@dataclass
class _Split:
    """Factors of a chunk, split at keyframe s (the part before s is marginalized for the next chunk)."""

    s: int
    before: list = field(default_factory=list)
    after: list = field(default_factory=list)

    def add(self, k: int, f) -> None:
        (self.before if k < self.s else self.after).append(f)

    def extend(self, k: int, fs) -> None:
        (self.before if k < self.s else self.after).extend(fs)


class _Collector:
    """A NonlinearFactorGraph-like sink that files each factor under the keyframe being built."""

    def __init__(self, split: _Split):
        self.split = split
        self.k = 0

    def add(self, f) -> None:
        self.split.add(self.k, f)


def _lm_params(s: GraphSettings, linear_solver: str) -> gtsam.LevenbergMarquardtParams:
    p = gtsam.LevenbergMarquardtParams()
    p.setLinearSolverType(linear_solver)
    p.setMaxIterations(s.max_iterations)
    p.setRelativeErrorTol(s.relative_error_tol)
    p.setAbsoluteErrorTol(0.0)
    return p


class _PoorStart(Exception):
    """The first pass from dead reckoning did not converge within ``first_attempt_iterations``."""

    def __init__(self, iterations: int):
        super().__init__(iterations)
        self.iterations = iterations


def _optimize(graph, values, s: GraphSettings, cap: int | None = None):
    """Levenberg–Marquardt; with ``linear_solver: auto`` multifrontal Cholesky first (about twice as fast) and
    QR when Cholesky fails or does not converge (it can reject every low-damping step: docs/architecture/gtsam.md).
    ``cap``: a lower iteration limit, at which the start is taken for poor and QR is not tried (only when Cholesky
    fails)."""
    order = {"auto": ["MULTIFRONTAL_CHOLESKY", "MULTIFRONTAL_QR"], "cholesky": ["MULTIFRONTAL_CHOLESKY"],
             "qr": ["MULTIFRONTAL_QR"]}[s.linear_solver]
    limit = s.max_iterations if cap is None else min(cap, s.max_iterations)
    if limit != s.max_iterations:
        s = dataclasses.replace(s, max_iterations=limit)
    last_err = None
    for n, solver in enumerate(order):
        opt = gtsam.LevenbergMarquardtOptimizer(graph, values, _lm_params(s, solver))
        try:
            result = opt.optimize()
        except RuntimeError as err:
            last_err = err
            continue
        if opt.iterations() < limit or n == len(order) - 1 or cap is not None:
            return result, int(opt.iterations()), float(opt.error()), solver
    raise SolverError(f"graph: optimization failed: {last_err}")


def _needs_another_pass(before: KeyframeStates, after: KeyframeStates, ks, weights, new_weights,
                        raw_weights=None, new_raw_weights=None) -> bool:
    """Rebuild the estimate-dependent models only if the attitude moved enough to matter (the magnetometer
    linearization error is ½|δθ|²|h|: 0.2° gives 0.3 nT), the gyro bias changed (it rotates the averaged
    magnetometer samples), the magnetometer time offset moved the samples by more than a millisecond, the
    magnetometer weights (gate, robust kernel) changed, or — raw GNSS — a satellite's weight changed or an antenna
    moved by more than :data:`~.raw.MOVED_M` (the lines of sight)."""
    if abs(after.time_offset_mag_s - before.time_offset_mag_s) > 1e-3:
        return True
    if new_raw_weights is not None:
        if new_raw_weights.changed(raw_weights):
            return True
        d = np.linalg.norm(after.raw_ant_n - before.raw_ant_n, axis=1)
        if np.nanmax(d, initial=0.0) > MOVED_M:
            return True
    dR = np.einsum("kji,kjl->kil", before.R_nb[ks], after.R_nb[ks])
    ang = np.arccos(np.clip(0.5 * (np.trace(dR, axis1=1, axis2=2) - 1.0), -1.0, 1.0))
    if ang.max() > np.radians(0.2):
        return True
    if np.abs(after.gyro_bias_b[ks] - before.gyro_bias_b[ks]).max() > np.radians(0.05):
        return True
    if weights is None or new_weights is None:
        return False
    if new_weights.shape != weights.shape:        # the magnetometer offset moved samples across keyframes
        return True
    return bool(np.abs(new_weights - weights).max() > 1e-3)


def _raw_dim(model: GraphModel) -> int | None:
    """RAW_CAL's dimension, None without raw GNSS (:func:`.common.isam2_params`)."""
    return None if model.raw is None else model.raw.cal_dim


def solution_marginals(graph, values, s: GraphSettings, ks, model: GraphModel, st: KeyframeStates):
    """Joint marginals of the keyframes ``ks`` (and the calibration constants' into ``st``), and how they were
    found: ``cholesky`` (``Marginals``); ``isam2_qr`` where Cholesky finds the system indeterminate (QR copes
    with the nearly indeterminate); ``regularised`` (weak priors on every variable, ``common.regularised``) where
    QR does too — never an exception. The fallbacks of the time offset's sensitivities follow, '+'-joined."""
    extra = C.marginal_keys(model)
    notes: set = set()
    try:
        source, how = gtsam.Marginals(graph, values), "cholesky"
        out = C.joint_marginals(source, ks, extra, graph, values, notes)
    except RuntimeError:
        try:
            source, how = gtsam.ISAM2(C.isam2_params(s, model.mag_cal_dim, _raw_dim(model))), "isam2_qr"
            source.update(graph, values)
            out = C.joint_marginals(source, ks, extra, graph, values, notes)
        except RuntimeError:
            source, how = gtsam.Marginals(C.regularised(graph.linearize(values), values), values), "regularised"
            out = C.joint_marginals(source, ks, extra, graph, values, notes)
    C.calibration_marginals(model, source, st)
    rg = model.raw
    if rg is not None:            # the receiver clock at the raw epochs of these keyframes
        for e in rg.epochs[np.isin(rg.kf_of_epoch[rg.epochs], np.asarray(list(ks), np.int64))]:
            st.raw_clock_cov[e] = source.marginalCovariance(CLK(int(e)))
    return out, "+".join([how] + sorted(notes))


class _ChunkSolver:
    """Solves the run chunk by chunk (one chunk = the full batch)."""

    def __init__(self, model: GraphModel, progress, start: KeyframeStates | None = None, cap: int | None = None,
                 warm: W.GraphWarm | None = None, settings: GraphSettings | None = None):
        self.model = model
        self.s = model.s if settings is None else settings      # a solve for the offsets only: no covariance
        self.progress = progress
        K = len(model.kf)
        if warm is not None:                     # a solution of (nearly) this problem
            start = W.warm_states(model, warm, C.initial_states(model))
        self.st = C.initial_states(model) if start is None else start
        self.preset = start is not None          # initial values given for every keyframe (a first pass)
        self.cap = cap                           # the first pass from dead reckoning: its iteration limit
        self.solved = warm is not None           # the initial values are a solution: the robust weights apply
        self.run_values = None if warm is None else W.run_values(model, warm)
        self.result = None                       # the last chunk's solution (its run variables hand on)
        n_x = 15 + len(C.marginal_keys(model))
        self.cov = np.empty((K, n_x, n_x)) if self.s.covariance else None
        self.timings = {"preintegration": 0.0, "build": 0.0, "optimize": 0.0, "marginals": 0.0}
        self.info = {"iterations": [], "linear_solver": [], "marginals": []}
        self.blocks = None

    def _initial(self, k0: int, k1: int, carry: _Carry | None) -> dict:
        """Preintegrate the chunk's intervals about the current bias estimates and fill in the initial values
        of the keyframes not solved before (dead reckoning with GNSS resets)."""
        m, st = self.model, self.st
        t0 = time.perf_counter()
        start = m.k_align if carry is None else carry.solved_until - 1
        if not self.preset:
            st.accel_bias_b[start + 1:k1] = st.accel_bias_b[start]
            st.gyro_bias_b[start + 1:k1] = st.gyro_bias_b[start]
        pims = {i: m.preintegrate(i, st.bias(i)) for i in range(k0, k1 - 1)}
        self.timings["preintegration"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        if not self.preset:
            if carry is None:
                C.backward_chain(m, st, pims)
            C.forward_chain(m, st, pims, start, k1)
        C.raw_initial(m, st, k0, k1)
        self.timings["build"] += time.perf_counter() - t0
        return pims

    def _fixed_factors(self, pims, k0: int, k1: int, s: int, carry: _Carry | None, blocks):
        """Estimate-independent factors split at s, the chunk's values, and the chain at its end."""
        m, st = self.model, self.st
        split = _Split(s)
        values = gtsam.Values()
        if carry is None:
            split.extend(k0, m.prior_factors() + m.calibration_priors())
            chain = C.Chain()
            for key, value in W.with_run_values(C.run_values(m), self.run_values):
                values.insert(key, value)
        else:
            split.extend(k0, carry.prior)
            chain = C.Chain(carry.chain.last_fix, set(carry.chain.cells), carry.chain.last_raw)
            for key in carry.values.keys():
                c = gtsam.Symbol(key).chr()
                if c in (ord("z"), ord("d"), ord("o"), ord("f"), ord("k"), ord("g")):
                    values.insert(key, carry.values.atVector(key))
                elif c == ord("c"):
                    values.insert(key, carry.values.atConstantBias(key))
                elif c == ord("a"):
                    values.insert(key, carry.values.atPoint3(key))
        for k in range(k0, k1):
            values.insert(X(k), st.pose(k))
            values.insert(V(k), st.vel_n[k])
            values.insert(B(k), st.bias(k))
        for i in range(k0, k1 - 1):
            split.extend(i, m.imu_factors(i, pims[i]))
        sink = _Collector(split)
        for k in range(k0, k1):
            sink.k = k
            new = C.keyframe_measurements(m, k, st, chain, sink, values, with_velocity=False)
            if self.solved:
                W.take_points(values, new, st, m)
        if blocks is not None and m.mag_estimate_bias:
            for q in range(len(blocks.keyframe)):
                j = int(blocks.cell[q])
                if j not in chain.cells:
                    sink.k = int(blocks.keyframe[q])
                    C.mag_cell(m, j, chain, sink, values, st.mag_bias_b[j])
        return split, values, chain

    def _dependent_factors(self, s: int, k0: int, k1: int, blocks, weights, raw_weights=None) -> _Split:
        """GNSS velocity (lever-arm term), raw GNSS (pseudorange, range rate) and magnetometer factors at the
        current states."""
        m, st = self.model, self.st
        dep = _Split(s)
        for k in range(k0, k1):
            i = int(m.kf.gnss_index[k])
            if i >= 0:
                dep.extend(k, C.gnss_dependent_factors(m, i, st))
        if raw_weights is not None:
            rg = m.raw
            for e in _raw_epochs(m, k0, k1):
                dep.extend(int(rg.kf_of_epoch[e]), rg.dependent_factors(int(e), st, raw_weights))
        if blocks is not None:
            d = st.mag_bias_b
            for q in range(len(blocks.keyframe)):
                k = int(blocks.keyframe[q])
                dq = d[blocks.cell[q]] if d is not None else np.zeros(3)
                w = 1.0 if weights is None else float(weights[q])
                if w > 0.0:
                    dep.add(k, m.mag_factor(q, blocks, st.R_nb[k], dq, w, st.field_error_n))
        return dep

    def solve_chunk(self, k0: int, k1: int, s: int, carry: _Carry | None) -> _Carry | None:
        m, st, cfg = self.model, self.st, self.s
        pims = self._initial(k0, k1, carry)
        t0 = time.perf_counter()
        blocks = C.mag_blocks(m, st, k0, k1)
        split, values, chain = self._fixed_factors(pims, k0, k1, s, carry, blocks)
        fixed = gtsam.NonlinearFactorGraph()
        for f in split.before + split.after:
            fixed.add(f)
        weights = C.mag_weights(m, st, blocks, robust=self.solved)
        raw_eps = _raw_epochs(m, k0, k1)
        raw_weights = None if m.raw is None else m.raw.weights(st, first=not self.solved, epochs=raw_eps)
        ks = list(range(k0, k1))
        self.timings["build"] += time.perf_counter() - t0
        its, solvers = [], []
        for npass in range(cfg.relinearize_passes):
            t0 = time.perf_counter()
            dep = self._dependent_factors(s, k0, k1, blocks, weights, raw_weights)
            graph = gtsam.NonlinearFactorGraph(fixed)
            for f in dep.before + dep.after:
                graph.add(f)
            self.timings["build"] += time.perf_counter() - t0
            t0 = time.perf_counter()
            cap = self.cap if npass == 0 else None
            result, n_it, err, solver = _optimize(graph, values, cfg, cap)
            self.timings["optimize"] += time.perf_counter() - t0
            if cap is not None and n_it >= cap:
                raise _PoorStart(n_it)
            its.append(n_it)
            solvers.append(solver)
            previous = st.copy()
            C.read_states(result, st, ks)
            C.read_aux(m, result, st)
            if npass + 1 == cfg.relinearize_passes:
                break
            t0 = time.perf_counter()
            new_blocks = C.mag_blocks(m, st, k0, k1)
            new_weights = C.mag_weights(m, st, new_blocks)
            new_raw = None if m.raw is None else m.raw.weights(st, first=False, epochs=raw_eps)
            self.timings["build"] += time.perf_counter() - t0
            if not _needs_another_pass(previous, st, ks, weights, new_weights, raw_weights, new_raw):
                break
            blocks, weights, raw_weights, values = new_blocks, new_weights, new_raw, result
        self.info["iterations"].append(its)
        self.info["linear_solver"].append(solvers)
        self.info["final_error"] = err
        self.blocks = blocks
        self.result = result
        if self.cov is not None:
            t0 = time.perf_counter()
            cov, how = solution_marginals(graph, result, cfg, range(k0, s), m, st)
            self.cov[k0:s] = cov
            self.info["marginals"].append(how)
            self.timings["marginals"] += time.perf_counter() - t0
        if s >= k1:
            return None
        t0 = time.perf_counter()
        out = self._boundary(split, dep, result, s, _chain_before(m, chain, s, blocks), k1)
        self.timings["marginals"] += time.perf_counter() - t0
        return out

    def _boundary(self, split: _Split, dep: _Split, result: gtsam.Values, s: int, chain: C.Chain,
                  k1: int) -> _Carry:
        """The marginal of the factors before s on the boundary variables, as a linear prior."""
        m = self.model
        keys = [X(s), V(s), B(s)]
        if m.bias.has_constant:
            keys.append(TURN_ON)
        if m.use_gm and chain.last_fix is not None:
            keys.append(Z(chain.last_fix))
        if m.mag_estimate_bias and chain.cells:
            keys.append(D(max(chain.cells)))
        if chain.last_raw is not None:          # its antenna too: the next chunk's first carrier difference needs it
            keys += [CLK(chain.last_raw), ANT(chain.last_raw)]
        keys += m.calibration_keys()           # the run's constants: every chunk refines them
        before = gtsam.NonlinearFactorGraph()
        for f in split.before + dep.before:
            before.add(f)
        lin = before.linearize(result)
        try:
            marg = lin.marginal(keys)
        except RuntimeError:
            marg = lin.marginal(keys, gtsam.EliminateQR)
        point = gtsam.Values()
        for key in keys:
            c = gtsam.Symbol(key).chr()
            if c == ord("x"):
                point.insert(key, result.atPose3(key))
            elif c in (ord("b"), ord("c")):
                point.insert(key, result.atConstantBias(key))
            elif c == ord("a"):               # the last raw epoch's antenna
                point.insert(key, result.atPoint3(key))
            else:
                point.insert(key, result.atVector(key))
        conv = gtsam.LinearContainerFactor.ConvertLinearGraph(marg, point)
        prior = [conv.at(n) for n in range(conv.size())]
        return _Carry(prior=prior, values=point, chain=chain, solved_until=k1)


def _chain_before(model: GraphModel, chain: C.Chain, s: int, blocks) -> C.Chain:
    """The chain as it stands at keyframe s: the last fix, the disturbance cells and the last raw epoch before s."""
    fixes = model.used_fixes[model.kf_of_fix[model.used_fixes] < s]
    last = int(fixes[-1]) if fixes.size else None
    cells = set()
    if blocks is not None and model.mag_estimate_bias:
        before = blocks.cell[blocks.keyframe < s]
        if before.size:
            cells = {c for c in chain.cells if c <= int(before.max())}
    raw = _raw_epochs(model, 0, s)
    return C.Chain(last, cells, int(raw[-1]) if len(raw) else None)


def _raw_epochs(model: GraphModel, k0: int, k1: int) -> np.ndarray:
    """The raw GNSS epochs at keyframes k0 .. k1-1 (none without raw GNSS)."""
    rg = model.raw
    if rg is None:
        return np.zeros(0, np.int64)
    k = rg.kf_of_epoch[rg.epochs]
    return rg.epochs[(k >= k0) & (k < k1)]


def _chunks(model: GraphModel, chunk_s: float | None, lag_s: float) -> list[tuple[int, int, int]]:
    """(k0, k1, s) of every chunk; ``chunk_s`` None gives one chunk over the whole run."""
    t = model.kf.t_s
    K = len(t)
    if chunk_s is None:
        return [(0, K, K)]
    out = []
    k0 = 0
    while True:
        s = int(np.searchsorted(t, t[k0] + chunk_s))
        if k0 == 0:
            s = max(s, model.k_align + 1)
        k1 = int(np.searchsorted(t, t[min(s, K - 1)] + lag_s))
        if s >= K or k1 >= K:
            out.append((k0, K, K))
            return out
        out.append((k0, k1, s))
        k0 = s


def _solve(name: str, problem: Problem, settings: GraphSettings, progress, chunk_s: float | None,
           model: GraphModel | None = None, start=None, fallbacks_in: tuple[str, ...] = (), cap: int | None = None,
           warm: W.GraphWarm | None = None) -> SolverOutput:
    """Solved, and solved again on shifted stamps while the time offsets need it (:func:`solve_recentred`).
    ``model`` (prepared for ``problem``) is used for the solves of ``problem``; the first solve starts from
    ``warm`` (a solution), else from ``start`` (a trajectory: the robust first pass), else from dead reckoning
    with the iteration limit ``cap`` on its first pass (beyond it: :class:`_PoorStart`); every later solve from
    the one before (:mod:`.warm`)."""
    def once(p: Problem, n: int, final: bool, w):
        m = model if p is problem else None
        fresh = w is None                   # the first solve, from scratch
        return _solve_once(name, p, settings, progress, chunk_s, n, final, m, start if fresh else None,
                           fallbacks_in, w, cap if fresh else None)
    return solve_recentred(once, problem, warm=warm)


def _solve_once(name: str, problem: Problem, settings: GraphSettings, progress, chunk_s: float | None,
                recentred: int, final: bool = True, model: GraphModel | None = None, start=None,
                fallbacks_in: tuple[str, ...] = (), warm: W.GraphWarm | None = None, cap: int | None = None
                ) -> tuple[SolverOutput | None, tuple[float, float], W.GraphWarm]:
    """One solve; with ``final`` False for the time offsets only (no covariance, no output). Returns the output,
    the residual offsets and the solution as a warm start of the next solve."""
    if not final:
        settings = dataclasses.replace(settings, covariance=False)
    t0 = time.perf_counter()
    model = C.prepare(problem, settings) if model is None else model
    start = None if start is None or warm is not None else C.states_from_trajectory(model, start)
    prep = time.perf_counter() - t0
    solver = _ChunkSolver(model, progress, start, cap, warm, settings)
    chunks = _chunks(model, chunk_s, settings.fixed_lag_s)
    carry = None
    offsets_kf = np.zeros(len(model.kf))      # the IMU–GNSS offset each keyframe was finalized with
    field_kf = np.zeros((len(model.kf), 3))   # ... and the local field error (its magnetometer residuals)
    for n, (k0, k1, s) in enumerate(chunks):
        carry = solver.solve_chunk(k0, k1, s, carry)
        offsets_kf[k0:s] = solver.st.time_offset_gnss_s
        if solver.st.field_error_n is not None:
            field_kf[k0:s] = solver.st.field_error_n
        C.report(progress, "optimize", n + 1, len(chunks))
    if len(chunks) > 1 and model.estimate_offset_gnss:
        solver.st.offsets_kf = offsets_kf
    if len(chunks) > 1 and solver.st.field_error_n is not None:
        solver.st.field_kf = field_kf
    timings = {"prepare": prep, **solver.timings}
    info = solver.info
    its = [i for chunk in info["iterations"] for i in chunk]
    solvers = [x for chunk in info["linear_solver"] for x in chunk]
    fallbacks = set(fallbacks_in)
    if settings.linear_solver == "auto" and "MULTIFRONTAL_QR" in solvers:
        fallbacks.add("qr")
    for how in info["marginals"]:        # e.g. "isam2_qr+sensitivities_qr"
        first, *notes = how.split("+")
        fallbacks.update(([] if first == "cholesky" else [f"marginals_{first}"]) + notes)
    details = {"passes": [len(c) for c in info["iterations"]], "iterations_per_pass": info["iterations"],
               "final_error": info.get("final_error"), "chunks": len(chunks),
               "start": "warm" if warm is not None else "first_pass" if start is not None else "dead_reckoning"}
    if chunk_s is not None:
        details.update(chunk_s=chunk_s, fixed_lag_s=settings.fixed_lag_s)
    converged = all(i < settings.max_iterations for i in its)
    blocks = solver.blocks if len(chunks) == 1 else None
    st = solver.st
    handed = W.warm_of(model, st, solver.result)
    if not final:
        return None, (st.time_offset_gnss_s, st.time_offset_mag_s), handed
    out = C.finish(name, model, st, solver.cov, blocks, timings, sum(its), converged, tuple(sorted(fallbacks)), details,
                   progress, recentred)
    return dataclasses.replace(out, warm=handed), (st.time_offset_gnss_s, st.time_offset_mag_s), handed


def locate_offsets(problem: Problem, settings: GraphSettings, recentred: int, warm: W.GraphWarm | None = None
                   ) -> tuple[None, tuple[float, float], W.GraphWarm]:
    """The time offsets of the graph solved in batch (no covariance, no output): how the incremental solver finds
    its linearization point for them. From ``warm`` when given, else from dead reckoning — from the EKF's forward
    pass when that start is poor (as ``_solve_checked``)."""
    if warm is not None:
        return _solve_once("graph_batch", problem, settings, None, None, recentred, False, warm=warm)
    try:
        return _solve_once("graph_batch", problem, settings, None, None, recentred, False,
                           cap=settings.first_attempt_iterations)
    except _PoorStart:
        return _solve_once("graph_batch", problem, settings, None, None, recentred, False,
                           start=_forward_filter(problem))


def solve_batch(problem: Problem, settings: GraphSettings = GraphSettings(), progress=None,
                start: SolverOutput | None = None) -> SolverOutput:
    """Batch Levenberg–Marquardt smoother over the whole run (solution ``graph_batch``); see
    ``_solve_checked`` for its start, the robust restart and ``start``."""
    return _solve_checked("graph_batch", problem, settings, progress, None, start)


def solve_fixed_lag(problem: Problem, settings: GraphSettings = GraphSettings(), progress=None,
                    start: SolverOutput | None = None) -> SolverOutput:
    """Chunked fixed-lag smoother (solution ``graph_fixed_lag``): chunks of ``chunk_s`` solved together with
    the following ``fixed_lag_s``, the past marginalized into a prior; memory bounded by one chunk."""
    if settings.fixed_lag_s < 4.0 * settings.keyframe_interval_s:
        raise ConfigError(f"must be at least 4 keyframe intervals ({4.0 * settings.keyframe_interval_s} s), "
                          f"got {settings.fixed_lag_s}", key_path="solve.graph.fixed_lag_s")
    return _solve_checked("graph_fixed_lag", problem, settings, progress, settings.chunk_s, start)


def _poor_start(iterations: int, cap: int) -> Quality:
    """The verdict of a first attempt stopped at ``cap`` iterations of its first pass."""
    return Quality("failed", (Check("convergence", "failed", float(iterations), f"below {cap} iterations",
                                    f"the first pass from dead reckoning did not converge in {cap} iterations"),))


def _solve_checked(name: str, problem: Problem, settings: GraphSettings, progress, chunk_s,
                   start: SolverOutput | None = None) -> SolverOutput:
    """Solve, judge, and if need be solve again from a robust first pass.

    The solve starts from dead reckoning with the GNSS fixes as resets, which is fast and right for almost every
    run. Levenberg–Marquardt can still settle in a wrong minimum, or run out of iterations, when that start is
    poor (no static phase, large turn-on biases: the dead-reckoned attitude drifts by tens of degrees): a first
    pass that needs more than ``first_attempt_iterations`` stops there, and the quality verdict of a result
    (:mod:`skinav_graph.solvers.quality`) tells the rest; either is solved again from the EKF's forward filter,
    which estimates the biases as it goes and gates measurement by measurement. That solution is kept if its
    verdict is not worse (``fallbacks`` then names ``robust_restart`` and ``details.first_attempt`` keeps the
    first verdict). The time of the first attempt is in the timings as ``robust_first_attempt``, the forward
    filter's as ``robust_first_pass``.

    ``start``: this solver's solution of the same run with other GNSS exclusions or σ (:mod:`..robust`): solved
    again from it, on the stamps it ended on — no first attempt, no locating the time offsets from scratch —
    and only when that fails its verdict from the beginning, as above."""
    model = C.prepare(problem, settings)
    if start is not None and isinstance(start.warm, W.GraphWarm):
        w = start.warm
        p = recentred_at(problem, w.applied_gnss_s, w.applied_mag_s)
        carried = tuple(f for f in start.stats.fallbacks if f == "robust_restart")
        out = _solve(name, p, settings, progress, chunk_s, model=model if p is problem else None,
                     fallbacks_in=carried, warm=w)
        q = assess(out, problem.screened_gnss_t_s(), problem.static_gnss_t_s())
        if not q.failed:
            first = start.stats.details.get("first_attempt")
            details = dict(out.stats.details, **({"first_attempt": first} if first else {}))
            return dataclasses.replace(out, quality=q, stats=dataclasses.replace(out.stats, details=details))
    t0 = time.perf_counter()
    cap = settings.first_attempt_iterations
    try:
        out = _solve(name, problem, settings, progress, chunk_s, model=model, cap=cap)
    except _PoorStart as poor:
        out, q = None, _poor_start(poor.iterations, cap)
    else:
        q = assess(out, problem.screened_gnss_t_s(), problem.static_gnss_t_s())
        if not q.failed:
            return dataclasses.replace(out, quality=q)
    first_attempt = time.perf_counter() - t0
    C.report(progress, "robust restart", 0, 1)
    t0 = time.perf_counter()
    first = _forward_filter(problem)
    first_pass = time.perf_counter() - t0
    again = _solve(name, problem, settings, progress, chunk_s, model=model, start=first,
                   fallbacks_in=("robust_restart",))
    q2 = assess(again, problem.screened_gnss_t_s(), problem.static_gnss_t_s())
    again.timings_s.update(robust_first_attempt=first_attempt, robust_first_pass=first_pass)
    if out is None and q2.failed:
        # the restart failed too: the first attempt with its whole iteration budget, as a last resort
        t0 = time.perf_counter()
        out = _solve(name, problem, settings, progress, chunk_s, model=model)
        q = assess(out, problem.screened_gnss_t_s(), problem.static_gnss_t_s())
        out.timings_s["robust_first_attempt"] = first_attempt + time.perf_counter() - t0
    if out is None or STATUSES.index(q2.verdict) <= STATUSES.index(q.verdict):
        details = dict(again.stats.details, first_attempt=q.to_dict())
        return dataclasses.replace(again, quality=q2, stats=dataclasses.replace(again.stats, details=details))
    return dataclasses.replace(out, quality=q)


def _forward_filter(problem: Problem):
    """The EKF's forward solution of ``problem`` (the robust first pass)."""
    # lazy import: +24 ms of import time, paid only when this runs
    from ..ekf import EkfSettings, solve as ekf_solve
    return ekf_solve(problem, EkfSettings(rts=False)).solutions["ekf_forward"]


__all__ = ["solve_batch", "solve_fixed_lag", "locate_offsets"]
