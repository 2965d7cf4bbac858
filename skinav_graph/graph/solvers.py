"""Solving the graph: batch Levenberg–Marquardt, iSAM2, and a fixed-lag smoother with bounded memory.

All three build the same factors (:mod:`skinav_graph.graph.model`) and hand the same keyframe states and
joint marginals to :func:`skinav_graph.graph.output.full_rate`, so they return one output type.

* ``graph_batch``: initial values by dead reckoning between keyframes with position/velocity reset to GNSS
  at its epochs (and backwards from the alignment epoch for the part before it), LM with multifrontal QR
  (Cholesky fails on these graphs, DESIGN §4), then ``relinearize_passes - 1`` more passes with the
  estimate-dependent models (antenna lever-arm velocity, magnetometer linearization and robust weights)
  rebuilt at the solution. Marginals from ``Marginals`` or, if its Cholesky fails, from iSAM2 with QR.
* ``graph_isam2``: keyframes added in time order, each preintegrated about the current bias estimate and
  initialized by prediction from the current estimate; one iSAM2 update per GNSS epoch (or keyframe).
* ``graph_fixed_lag``: the same through ``IncrementalFixedLagSmoother``; a keyframe's estimate and joint
  marginal are taken just before it leaves the window, so memory is bounded by the window.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import gtsam
import numpy as np

from ..data import Run
from ..errors import ConfigError, SolverError
from ..solution import SolverOutput
from .model import GraphModel, InitialState, KeyframeStates, MagBlocks
from .motion import piece_motion
from .noise import B, D, L, V, X, Z
from .output import full_rate, innovations
from .settings import GraphSettings


# ---- preparation ---------------------------------------------------------------------------------------
def prepare(run: Run, settings: GraphSettings, initial: InitialState | None = None,
            static_mask: np.ndarray | None = None) -> GraphModel:
    """The graph model of ``run``; the initial state comes from the static alignment unless given."""
    if initial is None:
        from ..alignment import align   # shared with the EKF
        al = align(run, settings=settings.alignment)
        initial = InitialState.from_alignment(al)
        if static_mask is None:
            static_mask = np.asarray(al.static_mask, bool)
    return GraphModel(run, settings, initial, static_mask)


def _report(progress, stage: str, done: float, total: float) -> None:
    if progress is not None:
        progress(stage, float(done), float(total))


def _every(total: int) -> int:
    return max(1, total // 50)


def _empty_states(K: int) -> KeyframeStates:
    return KeyframeStates(np.tile(np.eye(3), (K, 1, 1)), np.zeros((K, 3)), np.zeros((K, 3)), np.zeros((K, 3)),
                          np.zeros((K, 3)))


def _gnss_reset(model: GraphModel, st: KeyframeStates, k: int) -> None:
    """Replace the position (and velocity) of keyframe k by the GNSS fix at it, minus the lever arm."""
    i = int(model.kf.gnss_index[k])
    if i < 0:
        return
    R = st.R_nb[k]
    st.pos_n[k] = model.gnss_pos_n[i] - R @ model.arm_b
    if model.fix_has_vel[i]:
        st.vel_n[k] = model.gnss.vel_n[i] - model.antenna_rate_term(k, R, st.gyro_bias_b[k])


def _set_alignment(model: GraphModel, st: KeyframeStates) -> None:
    ini, ka = model.initial, model.k_align
    st.R_nb[ka], st.pos_n[ka], st.vel_n[ka] = ini.R_nb, ini.pos_n, ini.vel_n
    st.accel_bias_b[:] = ini.accel_bias_b
    st.gyro_bias_b[:] = ini.gyro_bias_b


def _backward_chain(model: GraphModel, st: KeyframeStates, pims: dict) -> None:
    """Initial values before the alignment keyframe: the alignment state carried backwards by the IMU."""
    for k in range(model.k_align - 1, -1, -1):
        pim = pims[k]
        dt = pim.deltaTij()
        Rk = st.R_nb[k + 1] @ pim.deltaRij().matrix().T
        vk = st.vel_n[k + 1] - model.gravity_n[k] * dt - Rk @ pim.deltaVij()
        pk = st.pos_n[k + 1] - vk * dt - 0.5 * model.gravity_n[k] * dt * dt - Rk @ pim.deltaPij()
        st.R_nb[k], st.vel_n[k], st.pos_n[k] = Rk, vk, pk
        if model.static_kf[k]:
            st.vel_n[k] = 0.0
        _gnss_reset(model, st, k)


def _predict(pim, st: KeyframeStates, i: int) -> None:
    """Keyframe i+1 from keyframe i by the preintegration (gravity and Coriolis of the interval)."""
    ns = pim.predict(gtsam.NavState(gtsam.Rot3(st.R_nb[i]), st.pos_n[i], st.vel_n[i]), st.bias(i))
    st.R_nb[i + 1] = ns.attitude().matrix()
    st.pos_n[i + 1] = ns.position()
    st.vel_n[i + 1] = ns.velocity()
    st.accel_bias_b[i + 1] = st.accel_bias_b[i]
    st.gyro_bias_b[i + 1] = st.gyro_bias_b[i]


def _mag_blocks(model: GraphModel, st: KeyframeStates) -> MagBlocks | None:
    if not hasattr(model, "_mag_t"):
        return None
    mo = piece_motion(model.kf, model.imu.specific_force_b, model.imu.angular_rate_b,
                      st.accel_bias_b[:-1], st.gyro_bias_b[:-1])
    return model.mag_average(mo, st.R_nb)


def _zero_mag_bias(model: GraphModel) -> np.ndarray | None:
    if getattr(model, "mag_estimate_bias", False):
        return np.zeros((model.n_mag_cells, 3))
    return None


def _read_states(model: GraphModel, values: gtsam.Values, into: KeyframeStates, ks=None) -> None:
    for k in (range(len(model.kf)) if ks is None else ks):
        pose = values.atPose3(X(k))
        into.R_nb[k] = pose.rotation().matrix()
        into.pos_n[k] = pose.translation()
        into.vel_n[k] = values.atVector(V(k))
        b = values.atConstantBias(B(k))
        into.accel_bias_b[k] = b.accelerometer()
        into.gyro_bias_b[k] = b.gyroscope()


def _read_aux(model: GraphModel, values: gtsam.Values, into: KeyframeStates) -> None:
    if into.mag_bias_b is not None:
        for j in range(model.n_mag_cells):
            if values.exists(D(j)):
                into.mag_bias_b[j] = values.atVector(D(j))
    if model.use_gm:
        if into.gnss_z_n is None:
            into.gnss_z_n = np.full((len(model.gnss), 3), np.nan)
        for i in model.used_fixes:
            if values.exists(Z(int(i))):
                into.gnss_z_n[i] = values.atPoint3(Z(int(i)))


def _lm_params(s: GraphSettings) -> gtsam.LevenbergMarquardtParams:
    p = gtsam.LevenbergMarquardtParams()
    p.setLinearSolverType("MULTIFRONTAL_QR")
    p.setMaxIterations(s.max_iterations)
    p.setRelativeErrorTol(s.relative_error_tol)
    p.setAbsoluteErrorTol(0.0)
    return p


def _isam2_params(s: GraphSettings) -> gtsam.ISAM2Params:
    p = gtsam.ISAM2Params()
    p.setFactorization("QR")
    p.setRelinearizeThreshold(s.isam2_relinearize_threshold)
    p.relinearizeSkip = 1
    return p


def _nav_keys(k: int) -> list[int]:
    return [X(k), V(k), B(k)]


def _joint_marginals(source, ks) -> np.ndarray:
    out = np.empty((len(ks), 15, 15))
    for n, k in enumerate(ks):
        out[n] = source.jointMarginalCovariance(_nav_keys(int(k))).fullMatrix()
    return out


# ---- measurement factors shared by all solvers -----------------------------------------------------------
@dataclass
class _Chain:
    """Bookkeeping of the incremental chains (GNSS error states, magnetometer disturbance cells)."""

    last_fix: int | None = None
    cells: set = field(default_factory=set)


def _keyframe_measurements(model: GraphModel, k: int, st: KeyframeStates, chain: _Chain, graph, values,
                           alive=lambda key: True) -> list[int]:
    """GNSS and zero-velocity factors at keyframe k (and the new GNSS values). Returns new keys."""
    new = []
    z = model.zupt_factor(k)
    if z is not None:
        graph.add(z)
    i = int(model.kf.gnss_index[k])
    if i >= 0:
        prev = chain.last_fix
        if prev is not None and not alive(Z(prev)):
            prev = None
        fs, vals = model.gnss_pos_factors(i, prev)
        for f in fs:
            graph.add(f)
        for key, val in vals:
            if val is None:        # Z(i): the predicted antenna position
                val = st.pos_n[k] + st.R_nb[k] @ model.arm_b
            values.insert(key, np.asarray(val, float))
            new.append(key)
        chain.last_fix = i
        fv = model.gnss_vel_factor(i, st.R_nb[k], st.gyro_bias_b[k])
        if fv is not None:
            graph.add(fv)
    return new


def _mag_cell(model: GraphModel, j: int, chain: _Chain, graph, values, d_value: np.ndarray,
              alive=lambda key: True) -> list[int]:
    """Create disturbance cell j (and the cells before it not yet created) with their process factors."""
    new = []
    for c in range(max(chain.cells) + 1 if chain.cells else 0, j + 1):
        linked = c > 0 and (c - 1) in chain.cells and alive(D(c - 1))
        for f in (model.mag_bias_factors(c) if linked or c == 0 else model.mag_bias_prior(c)):
            graph.add(f)
        values.insert(D(c), np.asarray(d_value if c == j else np.zeros(3), float))
        chain.cells.add(c)
        new.append(D(c))
    return new


# ---- batch -----------------------------------------------------------------------------------------------
def _batch_graph(model: GraphModel, pims: list, st: KeyframeStates, blocks: MagBlocks | None,
                 weights: np.ndarray | None):
    """The whole graph and its values at ``st``."""
    K = len(model.kf)
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    for f in model.prior_factors():
        graph.add(f)
    for k in range(K):
        values.insert(X(k), st.pose(k))
        values.insert(V(k), st.vel_n[k])
        values.insert(B(k), st.bias(k))
    for i in range(K - 1):
        for f in model.imu_factors(i, pims[i]):
            graph.add(f)
    chain = _Chain()
    for k in range(K):
        _keyframe_measurements(model, k, st, chain, graph, values)
    if st.gnss_z_n is not None:   # later passes start the error states at their estimates
        for i in model.used_fixes:
            if values.exists(Z(int(i))) and np.isfinite(st.gnss_z_n[i]).all():
                values.update(Z(int(i)), st.gnss_z_n[i])
    if blocks is not None:
        d = st.mag_bias_b
        if model.mag_estimate_bias:
            _mag_cell(model, model.n_mag_cells - 1, chain, graph, values, np.zeros(3))
            for j in range(model.n_mag_cells):
                values.update(D(j), d[j])
        for q in range(len(blocks.keyframe)):
            k = int(blocks.keyframe[q])
            dq = d[blocks.cell[q]] if d is not None else np.zeros(3)
            graph.add(model.mag_factor(q, blocks, st.R_nb[k], dq, 1.0 if weights is None else float(weights[q])))
    return graph, values


def _initial_batch_states(model: GraphModel, progress) -> tuple[KeyframeStates, list]:
    K = len(model.kf)
    st = _empty_states(K)
    _set_alignment(model, st)
    st.mag_bias_b = _zero_mag_bias(model)
    bias = st.bias(model.k_align)
    pims = []
    every = _every(K)
    for i in range(K - 1):
        pims.append(model.preintegrate(i, bias))
        if i % every == 0:
            _report(progress, "preintegration", i, K - 1)
    _report(progress, "preintegration", K - 1, K - 1)
    _backward_chain(model, st, {i: pims[i] for i in range(model.k_align)})
    for i in range(model.k_align, K - 1):
        _predict(pims[i], st, i)
        if model.static_kf[i + 1]:
            st.vel_n[i + 1] = 0.0
        _gnss_reset(model, st, i + 1)
    return st, pims


def _mag_weights(model: GraphModel, st: KeyframeStates, blocks: MagBlocks | None) -> np.ndarray | None:
    if blocks is None or not model.mag_estimate_bias or model.s.robust_mag.kernel == "none":
        return None
    d = st.mag_bias_b
    return np.array([model.mag_weight(q, blocks, st.R_nb[blocks.keyframe[q]], d[blocks.cell[q]])
                     for q in range(len(blocks.keyframe))])


def _finish(name: str, model: GraphModel, st: KeyframeStates, cov: np.ndarray | None, blocks, timings, info,
            progress) -> SolverOutput:
    t0 = time.perf_counter()
    _report(progress, "output", 0, 1)
    traj = full_rate(model, st, cov)
    inn = innovations(model, st, blocks)
    timings["output"] = time.perf_counter() - t0
    _report(progress, "output", 1, 1)
    info = dict(info)
    info.update(keyframes=len(model.kf), keyframe_interval_s=model.s.keyframe_interval_s,
                gnss_fixes_used=int(model.used_fixes.size), alignment_method=model.initial.method,
                gnss_pos_error_model="gauss_markov" if model.use_gm else "white",
                magnetometer=("used" if blocks is not None else model.mag_reason or "no samples"),
                static_keyframes=int(model.static_kf.sum()))
    for x in inn:
        info[f"rejected_{x.kind}"] = int((~x.accepted).sum())
    return SolverOutput(solver=name, solutions={name: traj}, final=name, innovations=inn, timings_s=timings,
                        info=info)


def solve_batch(run: Run, settings: GraphSettings = GraphSettings(), progress=None, *,
                initial: InitialState | None = None, static_mask: np.ndarray | None = None) -> SolverOutput:
    """Batch Levenberg–Marquardt smoother (solution ``graph_batch``)."""
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    model = prepare(run, settings, initial, static_mask)
    timings["prepare"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    st, pims = _initial_batch_states(model, progress)
    timings["preintegration"] = time.perf_counter() - t0
    iterations = []
    errors = []
    blocks = None
    timings["build"] = timings["optimize"] = 0.0
    graph = result = None
    for npass in range(settings.relinearize_passes):
        t0 = time.perf_counter()
        blocks = _mag_blocks(model, st)
        weights = _mag_weights(model, st, blocks) if npass > 0 else None
        graph, values = _batch_graph(model, pims, st, blocks, weights)
        timings["build"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        opt = gtsam.LevenbergMarquardtOptimizer(graph, values, _lm_params(settings))
        try:
            result = opt.optimize()
        except RuntimeError as err:
            raise SolverError(f"graph_batch: optimization failed: {err}") from None
        timings["optimize"] += time.perf_counter() - t0
        iterations.append(int(opt.iterations()))
        errors.append(float(opt.error()))
        _read_states(model, result, st)
        _read_aux(model, result, st)
        _report(progress, "optimize", npass + 1, settings.relinearize_passes)
    cov = None
    info = {"iterations": iterations, "final_error": errors[-1]}
    if settings.covariance:
        t0 = time.perf_counter()
        try:
            marg = gtsam.Marginals(graph, result)
            info["marginals"] = "cholesky"
        except RuntimeError:
            marg = gtsam.ISAM2(_isam2_params(settings))
            marg.update(graph, result)
            info["marginals"] = "isam2_qr"
        cov = _joint_marginals(marg, range(len(model.kf)))
        timings["marginals"] = time.perf_counter() - t0
    return _finish("graph_batch", model, st, cov, blocks, timings, info, progress)


# ---- incremental (iSAM2, fixed lag) ------------------------------------------------------------------------
class _Incremental:
    """Keyframes in time order through iSAM2 or the fixed-lag smoother."""

    def __init__(self, model: GraphModel, lag_s: float | None):
        self.model = model
        self.s = model.s
        self.lag = lag_s
        p = _isam2_params(self.s)
        if lag_s is None:
            self.isam = gtsam.ISAM2(p)
            self.smoother = None
        else:
            self.smoother = gtsam.IncrementalFixedLagSmoother(lag_s, p)
            self.isam = None
        self.graph = gtsam.NonlinearFactorGraph()
        self.values = gtsam.Values()
        self.stamps: dict[int, float] = {}
        self.key_time: dict[int, float] = {}   # every key alive in the smoother, with its timestamp
        self.latest = -np.inf
        self.now = -np.inf        # time of the keyframe being added
        self.updates = 0

    def alive(self, key: int) -> bool:
        """The key is in the window and stays there through the next update (at most ~1 s away)."""
        if self.lag is None:
            return True
        tk = self.key_time.get(key, self.stamps.get(key))
        return tk is not None and tk >= self.now - self.lag + 1.0 + self.s.keyframe_interval_s

    def stamp(self, key: int, t: float) -> None:
        self.stamps[key] = float(t)

    def flush(self, t_now: float) -> None:
        if self.graph.size() == 0 and self.values.size() == 0:
            return
        if self.smoother is None:
            self.isam.update(self.graph, self.values)
        else:
            ts = gtsam.FixedLagSmootherKeyTimestampMap()
            for key, t in self.stamps.items():
                ts.insert((key, t))
            self.smoother.update(self.graph, self.values, ts)
            self.key_time.update(self.stamps)
            self.latest = max(self.latest, t_now)
            cutoff = self.latest - self.lag
            for key in [k for k, t in self.key_time.items() if t < cutoff]:
                del self.key_time[key]
        self.updates += 1
        self.graph = gtsam.NonlinearFactorGraph()
        self.values = gtsam.Values()
        self.stamps = {}

    def isam2(self) -> gtsam.ISAM2:
        return self.isam if self.smoother is None else self.smoother.getISAM2()

    def estimate(self) -> gtsam.Values:
        return self.isam.calculateEstimate() if self.smoother is None else self.smoother.calculateEstimate()


def _solve_incremental(name: str, run: Run, settings: GraphSettings, progress, lag_s: float | None,
                       initial, static_mask) -> SolverOutput:
    timings: dict[str, float] = {"preintegration": 0.0, "build": 0.0, "optimize": 0.0}
    t0 = time.perf_counter()
    model = prepare(run, settings, initial, static_mask)
    timings["prepare"] = time.perf_counter() - t0
    if lag_s is not None and lag_s < 4.0 * settings.keyframe_interval_s:
        raise ConfigError(f"fixed_lag_s ({lag_s}) must be at least 4 keyframe intervals "
                          f"({4.0 * settings.keyframe_interval_s} s)", key_path="fixed_lag_s")
    kf = model.kf
    K = len(kf)
    ka = model.k_align
    inc = _Incremental(model, lag_s)
    st = _empty_states(K)
    _set_alignment(model, st)
    st.mag_bias_b = _zero_mag_bias(model)
    chain = _Chain()
    # magnetometer blocks are averaged once with the alignment gyro bias (the rotation inside an interval
    # hardly depends on the bias estimate)
    blocks = _mag_blocks(model, st)
    block_of_kf = {}
    if blocks is not None:
        block_of_kf = {int(k): q for q, k in enumerate(blocks.keyframe)}
    fixed_lag_out: dict[int, tuple] = {}
    have_cov = settings.covariance

    def add_keyframe_values(k: int) -> None:
        inc.values.insert(X(k), st.pose(k))
        inc.values.insert(V(k), st.vel_n[k])
        inc.values.insert(B(k), st.bias(k))
        for key in (X(k), V(k), B(k)):
            inc.stamp(key, kf.t_s[k])

    def add_measurements(k: int) -> None:
        for key in _keyframe_measurements(model, k, st, chain, inc.graph, inc.values, inc.alive):
            inc.stamp(key, kf.t_s[k])

    def add_mag(k: int) -> None:
        """The block of interval k (its samples up to keyframe k+1) attaches to X(k)."""
        q = block_of_kf.get(k)
        if q is None:
            return
        j = int(blocks.cell[q])
        d = st.mag_bias_b[j] if st.mag_bias_b is not None else np.zeros(3)
        if model.mag_estimate_bias:
            t_use = kf.t_s[min(k + 1, K - 1)]
            for key in _mag_cell(model, j, chain, inc.graph, inc.values, d, inc.alive):
                inc.stamp(key, t_use)
            inc.stamp(D(j), t_use)
        w = model.mag_weight(q, blocks, st.R_nb[k], d) if model.mag_estimate_bias else 1.0
        inc.graph.add(model.mag_factor(q, blocks, st.R_nb[k], d, w))

    def harvest(ks) -> None:
        """Fixed lag: keep estimate and joint marginal of keyframes about to leave the window."""
        if not ks:
            return
        est = inc.estimate()
        part = _empty_states(len(ks))
        for n, k in enumerate(ks):
            pose = est.atPose3(X(k))
            b = est.atConstantBias(B(k))
            cov = (inc.isam2().jointMarginalCovariance(_nav_keys(k)).fullMatrix() if have_cov else None)
            z = None
            i = int(kf.gnss_index[k])
            if model.use_gm and i >= 0 and est.exists(Z(i)):
                z = est.atPoint3(Z(i))
            fixed_lag_out[k] = (pose.rotation().matrix(), pose.translation(), est.atVector(V(k)),
                                b.accelerometer(), b.gyroscope(), cov, z)
        if st.mag_bias_b is not None:
            for j in list(chain.cells):
                if est.exists(D(j)):
                    st.mag_bias_b[j] = est.atVector(D(j))

    def refresh(k: int) -> None:
        """Current estimate of keyframe k (the base of the next prediction and linearizations)."""
        if inc.smoother is None:
            pose = inc.isam.calculateEstimatePose3(X(k))
            v = inc.isam.calculateEstimateVector(V(k))
            b = inc.isam.calculateEstimateConstantBias(B(k))
        else:
            pose = inc.smoother.calculateEstimatePose3(X(k))
            v = inc.smoother.calculateEstimateVector(V(k))
            b = inc.smoother.calculateEstimateConstantBias(B(k))
        st.R_nb[k] = pose.rotation().matrix()
        st.pos_n[k] = pose.translation()
        st.vel_n[k] = v
        st.accel_bias_b[k] = b.accelerometer()
        st.gyro_bias_b[k] = b.gyroscope()
        if st.mag_bias_b is not None and chain.cells and inc.alive(D(max(chain.cells))):
            j = max(chain.cells)
            st.mag_bias_b[j] = (inc.isam.calculateEstimateVector(D(j)) if inc.smoother is None
                                else inc.smoother.calculateEstimateVector(D(j)))

    next_out = [0]    # keyframes leave the window in time order

    def update(k: int) -> None:
        t1 = time.perf_counter()
        if lag_s is not None:
            stop = int(np.searchsorted(kf.t_s, kf.t_s[k] - lag_s, side="left"))
            harvest(list(range(next_out[0], stop)))
            next_out[0] = max(next_out[0], stop)
        inc.flush(kf.t_s[k])
        refresh(k)
        timings["optimize"] += time.perf_counter() - t1

    # 1) everything up to the alignment keyframe in one update (the prior sits at its end)
    t1 = time.perf_counter()
    bias0 = st.bias(ka)
    pims0 = {i: model.preintegrate(i, bias0) for i in range(ka)}
    timings["preintegration"] += time.perf_counter() - t1
    t1 = time.perf_counter()
    _backward_chain(model, st, pims0)
    for f in model.prior_factors():
        inc.graph.add(f)
    for k in range(ka + 1):
        inc.now = kf.t_s[k]
        add_keyframe_values(k)
        if k > 0:
            for f in model.imu_factors(k - 1, pims0[k - 1]):
                inc.graph.add(f)
            add_mag(k - 1)
        add_measurements(k)
    timings["build"] += time.perf_counter() - t1
    update(ka)
    last_update_t = kf.t_s[ka]
    every = _every(K)
    # 2) forward, one keyframe at a time
    for k in range(ka + 1, K):
        i = k - 1
        t1 = time.perf_counter()
        pim = model.preintegrate(i, st.bias(i))
        timings["preintegration"] += time.perf_counter() - t1
        t1 = time.perf_counter()
        _predict(pim, st, i)
        inc.now = kf.t_s[k]
        add_keyframe_values(k)
        for f in model.imu_factors(i, pim):
            inc.graph.add(f)
        add_mag(i)
        add_measurements(k)
        timings["build"] += time.perf_counter() - t1
        due = (settings.isam2_update == "keyframe" or kf.gnss_index[k] >= 0
               or kf.t_s[k] - last_update_t >= 1.0 or k == K - 1)
        if due:
            update(k)
            last_update_t = kf.t_s[k]
        if k % every == 0:
            _report(progress, "optimize", k, K - 1)
    t1 = time.perf_counter()
    for _ in range(settings.isam2_final_updates):
        if inc.smoother is None:
            inc.isam.update()
        else:
            inc.smoother.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), gtsam.FixedLagSmootherKeyTimestampMap())
    timings["optimize"] += time.perf_counter() - t1
    _report(progress, "optimize", K - 1, K - 1)

    # 3) final estimates and marginals
    t1 = time.perf_counter()
    est = inc.estimate()
    remaining = [k for k in range(K) if k not in fixed_lag_out]
    _read_states(model, est, st, remaining)
    _read_aux(model, est, st)
    cov = np.empty((K, 15, 15)) if have_cov else None
    if have_cov and remaining:
        cov[remaining] = _joint_marginals(inc.isam2(), remaining)
    for k, (R, p, v, ba, bg, c, z) in fixed_lag_out.items():
        st.R_nb[k], st.pos_n[k], st.vel_n[k], st.accel_bias_b[k], st.gyro_bias_b[k] = R, p, v, ba, bg
        if have_cov:
            cov[k] = c
        i = int(kf.gnss_index[k])
        if z is not None and st.gnss_z_n is not None:
            st.gnss_z_n[i] = z
    timings["marginals"] = time.perf_counter() - t1
    info = {"updates": inc.updates, "isam2_update": settings.isam2_update}
    if lag_s is not None:
        info["fixed_lag_s"] = lag_s
    return _finish(name, model, st, cov, blocks, timings, info, progress)


def solve_isam2(run: Run, settings: GraphSettings = GraphSettings(), progress=None, *,
                initial: InitialState | None = None, static_mask: np.ndarray | None = None) -> SolverOutput:
    """iSAM2 smoother, one update per GNSS epoch or keyframe (solution ``graph_isam2``)."""
    return _solve_incremental("graph_isam2", run, settings, progress, None, initial, static_mask)


def solve_fixed_lag(run: Run, settings: GraphSettings = GraphSettings(), progress=None, *,
                    initial: InitialState | None = None, static_mask: np.ndarray | None = None) -> SolverOutput:
    """Fixed-lag smoother with a window of ``fixed_lag_s`` (solution ``graph_fixed_lag``): bounded memory."""
    return _solve_incremental("graph_fixed_lag", run, settings, progress, settings.fixed_lag_s, initial,
                              static_mask)


SOLVERS = {"graph_batch": solve_batch, "graph_isam2": solve_isam2, "graph_fixed_lag": solve_fixed_lag}

__all__ = ["prepare", "solve_batch", "solve_isam2", "solve_fixed_lag", "SOLVERS"]
