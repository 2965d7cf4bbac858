"""What the batch and the incremental solvers share: preparation, initial values, the per-keyframe
measurement factors, reading estimates back, and the final assembly of the :class:`.SolverOutput`."""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import gtsam
import numpy as np

from ...models.timing import restamp
from ...problem.problem import Problem
from ...data.solution import SolverOutput, SolverStats
from .model import GraphModel, KeyframeStates, MagBlocks
from .motion import piece_motion
from .noise import ANT, CLK, MAG_CAL, OFFSET_GNSS, RAW_CAL, TURN_ON, B, D, V, X, Z
from .output import full_rate, innovations
from .settings import GraphSettings


def prepare(problem: Problem, settings: GraphSettings) -> GraphModel:
    """The graph model of ``problem`` (its shared models, alignment and static phases)."""
    return GraphModel(problem, settings)


def run_values(model: GraphModel) -> list[tuple[int, object]]:
    """Variables of the whole run that go in with the prior: the turn-on bias constant and the calibration
    constants (time offsets, local field error)."""
    out = [(TURN_ON, model.turn_on_initial())] if model.bias.has_constant else []
    return out + model.calibration_values()


def report(progress, stage: str, done: float, total: float) -> None:
    if progress is not None:
        progress(stage, float(done), float(total))


def every(total: int) -> int:
    """Report progress about 50 times per stage."""
    return max(1, total // 50)


def empty_states(K: int) -> KeyframeStates:
    return KeyframeStates(np.tile(np.eye(3), (K, 1, 1)), np.zeros((K, 3)), np.zeros((K, 3)), np.zeros((K, 3)),
                          np.zeros((K, 3)))


def initial_states(model: GraphModel) -> KeyframeStates:
    """States with the alignment at its keyframe and its biases everywhere (the rest is filled by chains)."""
    st = empty_states(len(model.kf))
    ini, ka = model.alignment, model.k_align
    st.R_nb[ka], st.pos_n[ka], st.vel_n[ka] = ini.R_nb, ini.pos_n, ini.vel_n
    st.accel_bias_b[:] = ini.accel_bias_b
    st.gyro_bias_b[:] = ini.gyro_bias_b
    st.mag_bias_b = np.zeros((model.n_mag_cells, 3)) if model.mag_estimate_bias else None
    st.field_error_n = np.zeros(3) if model.estimate_field else None
    if model.raw is not None:
        E = model.raw.E
        st.raw_ant_n = np.full((E, 3), np.nan)
        st.raw_clock = np.full((E, 2), np.nan)
        st.raw_cal = model.raw.cal_initial()
        st.raw_clock_cov = np.full((E, 2, 2), np.nan)
    return st


def raw_initial(model: GraphModel, st: KeyframeStates, k0: int, k1: int, redo: bool = False) -> None:
    """Initial antenna and clock of the raw epochs at keyframes k0 .. k1-1 not initialized yet (all with ``redo``),
    from the keyframe states (:meth:`.raw.RawGraph.initialise`)."""
    rg = model.raw
    if rg is None:
        return
    prev = None
    for e in rg.epochs:
        k = int(rg.kf_of_epoch[e])
        if k >= k1:
            break
        if k >= k0 and (redo or not np.isfinite(st.raw_clock[e]).all()):
            rg.initialise(st, int(e), prev)
        prev = int(e)


def states_from_trajectory(model: GraphModel, traj) -> KeyframeStates:
    """Initial values of every keyframe from a full-rate trajectory with biases (a first pass: the EKF's forward
    filter), at the IMU sample at or after each keyframe time."""
    st = initial_states(model)
    j = model.kf.sample_index
    st.R_nb[:] = traj.R_nb[j]
    st.pos_n[:] = traj.pos_n[j]
    st.vel_n[:] = traj.vel_n[j]
    if traj.accel_bias_b is not None:
        st.accel_bias_b[:] = traj.accel_bias_b[j]
        st.gyro_bias_b[:] = traj.gyro_bias_b[j]
    return st


def gnss_reset(model: GraphModel, st: KeyframeStates, k: int) -> None:
    """Replace the position (and velocity) of keyframe k by the GNSS fix at it, minus the lever arm."""
    i = int(model.kf.gnss_index[k])
    if i < 0 or not model.gnss_model.position_ok[i]:
        return
    R = st.R_nb[k]
    st.pos_n[k] = model.gnss_pos_n[i] - R @ model.arm_b
    if model.gnss_model.vel_axes[i].all():
        st.vel_n[k] = model.gnss_model.vel_n[i] - model.fix_velocity_term(i, R, st.gyro_bias_b[k])


def backward_chain(model: GraphModel, st: KeyframeStates, pims: dict) -> None:
    """Initial values before the alignment keyframe: the alignment state carried backwards by the IMU."""
    for k in range(model.k_align - 1, -1, -1):
        pim = pims[k]
        dt = pim.deltaTij()
        g = model.gravity_n[k]
        Rk = st.R_nb[k + 1] @ pim.deltaRij().matrix().T
        vk = st.vel_n[k + 1] - g * dt - Rk @ pim.deltaVij()
        pk = st.pos_n[k + 1] - vk * dt - 0.5 * g * dt * dt - Rk @ pim.deltaPij()
        st.R_nb[k], st.vel_n[k], st.pos_n[k] = Rk, vk, pk
        if model.static_kf[k]:
            st.vel_n[k] = 0.0
        gnss_reset(model, st, k)


def predict(pim, st: KeyframeStates, i: int) -> None:
    """Keyframe i+1 from keyframe i by the preintegration (gravity and Coriolis of the interval)."""
    ns = pim.predict(gtsam.NavState(gtsam.Rot3(st.R_nb[i]), st.pos_n[i], st.vel_n[i]), st.bias(i))
    st.R_nb[i + 1] = ns.attitude().matrix()
    st.pos_n[i + 1] = ns.position()
    st.vel_n[i + 1] = ns.velocity()
    st.accel_bias_b[i + 1] = st.accel_bias_b[i]
    st.gyro_bias_b[i + 1] = st.gyro_bias_b[i]


def forward_chain(model: GraphModel, st: KeyframeStates, pims: dict, k0: int, k1: int) -> None:
    """Dead reckoning from keyframe k0 to k1-1 with position/velocity reset to GNSS at its epochs."""
    for i in range(k0, k1 - 1):
        predict(pims[i], st, i)
        if model.static_kf[i + 1]:
            st.vel_n[i + 1] = 0.0
        gnss_reset(model, st, i + 1)


def mag_blocks(model: GraphModel, st: KeyframeStates, k0: int = 0, k1: int | None = None) -> MagBlocks | None:
    """Magnetometer blocks of the keyframe intervals k0 .. k1-1, rotated with the biases of ``st``."""
    if not model.mag_blocks_possible:
        return None
    mo = piece_motion(model.kf, model.imu.specific_force_b, model.imu.angular_rate_b,
                      st.accel_bias_b[:-1], st.gyro_bias_b[:-1], k0, k1, rotation_only=True)
    return model.mag_average(mo, st.R_nb, st.time_offset_mag_s)


def mag_weights(model: GraphModel, st: KeyframeStates, blocks: MagBlocks | None,
                robust: bool = True) -> np.ndarray | None:
    """Weights of the magnetometer blocks: 0 where the magnitude gate rejects them, else the IRLS weight of
    the robust kernel at their residual at ``st`` (1 with ``robust`` False, e.g. before any solution)."""
    if blocks is None:
        return None
    w = model.mag_gate(blocks, st.mag_bias_b, st.field_error_n, first=not robust).astype(float)
    if robust and model.mag_linear:
        d = st.mag_bias_b if st.mag_bias_b is not None else np.zeros((model.n_mag_cells, 3))
        w *= np.array([model.mag_weight(q, blocks, st.R_nb[blocks.keyframe[q]], d[blocks.cell[q]], st.field_error_n)
                       for q in range(len(blocks.keyframe))])
        w[model.block_neighbours(blocks, w == 0.0)] = 0.0      # the tails of a rejected anomaly go with it
    return w


def read_states(values: gtsam.Values, into: KeyframeStates, ks) -> None:
    for k in ks:
        pose = values.atPose3(X(k))
        into.R_nb[k] = pose.rotation().matrix()
        into.pos_n[k] = pose.translation()
        into.vel_n[k] = values.atVector(V(k))
        b = values.atConstantBias(B(k))
        into.accel_bias_b[k] = b.accelerometer()
        into.gyro_bias_b[k] = b.gyroscope()


def read_aux(model: GraphModel, values: gtsam.Values, into: KeyframeStates, fixes=None, cells=None) -> None:
    """Magnetometer disturbances, GNSS error points and the calibration constants present in ``values`` (the
    time offsets held within the model's bound)."""
    tm = model.problem.timing
    if values.exists(OFFSET_GNSS):
        into.time_offset_gnss_s, hit = tm.clip(float(values.atVector(OFFSET_GNSS)[0]))
        into.offset_bound_hit |= hit
    if values.exists(MAG_CAL):
        dh, dtm = model.mag_cal_parts(values.atVector(MAG_CAL))
        if dh is not None:
            into.field_error_n = dh
        if model.estimate_offset_mag:
            into.time_offset_mag_s, hit = tm.clip(dtm, mag=True)
            into.offset_bound_hit |= hit
    if into.mag_bias_b is not None:
        for j in (range(model.n_mag_cells) if cells is None else cells):
            if values.exists(D(j)):
                into.mag_bias_b[j] = values.atVector(D(j))
    rg = model.raw
    if rg is not None:
        if values.exists(RAW_CAL):
            into.raw_cal = np.asarray(values.atVector(RAW_CAL), float).copy()
        for e in rg.epochs:
            if values.exists(ANT(int(e))):     # (a chunk's carried clock comes without its antenna)
                into.raw_clock[e] = values.atVector(CLK(int(e)))
                into.raw_ant_n[e] = values.atPoint3(ANT(int(e)))
    if model.use_gm:
        if into.gnss_z_n is None:
            into.gnss_z_n = np.full((len(model.gnss_model), 3), np.nan)
        for i in (model.used_fixes if fixes is None else fixes):
            if values.exists(Z(int(i))):
                into.gnss_z_n[i] = values.atPoint3(Z(int(i)))


def isam2_params(s: GraphSettings, mag_cal_dim: int = 0, raw_cal_dim: int | None = None) -> gtsam.ISAM2Params:
    """QR (Cholesky fails on these graphs: docs/architecture/gtsam.md). Relinearization thresholds per variable kind: the
    attitude is what the nonlinear factors are sensitive to; biases, GNSS and magnetometer states enter
    linearly (exact linear factors) and never need it."""
    p = gtsam.ISAM2Params()
    p.setFactorization("QR")
    th = gtsam.ISAM2ThresholdMap()
    th.insert(("x", np.array([s.isam2_relinearize_rotation_rad] * 3 + [s.isam2_relinearize_threshold] * 3)))
    th.insert(("v", np.full(3, s.isam2_relinearize_threshold)))
    th.insert(("b", np.full(6, 1.0)))
    th.insert(("c", np.full(6, 1.0)))
    for c in "lzdu":
        th.insert((c, np.full(3, 1.0)))
    th.insert(("o", np.full(1, 1.0)))
    if mag_cal_dim:
        th.insert(("f", np.full(mag_cal_dim, 1.0)))
    if raw_cal_dim is not None:        # raw GNSS (raw_cal_dim None: none): antenna, arm, clock and RAW_CAL
        for c in "ar":
            th.insert((c, np.full(3, 1.0)))
        th.insert(("k", np.full(2, 1.0)))
        if raw_cal_dim:
            th.insert(("g", np.full(raw_cal_dim, 1.0)))
    p.setRelinearizeThreshold(th)
    p.relinearizeSkip = s.isam2_relinearize_skip
    p.enablePartialRelinearizationCheck = True
    return p


def nav_keys(k: int) -> list[int]:
    return [X(k), V(k), B(k)]


def calibration_marginals(model: GraphModel, source, st: KeyframeStates) -> None:
    """Covariances of the calibration constants from ``Marginals`` or ``ISAM2`` into ``st.calibration_cov``."""
    st.calibration_cov = {key: np.atleast_2d(source.marginalCovariance(key)) for key in model.calibration_keys()}


def marginal_keys(model: GraphModel) -> list[int]:
    """The run's variables whose covariance with every keyframe's state the output needs: the IMU–GNSS time
    offset (the trajectory is stamped on GPS time with it)."""
    return [OFFSET_GNSS] if model.estimate_offset_gnss else []


def joint_marginals(source, ks, extra=(), graph=None, values=None, notes: set | None = None) -> np.ndarray:
    """(len(ks), 15 + e, 15 + e) joint marginal covariances of (X, V, B[, extra]) from ``Marginals`` or
    ``ISAM2``; ``extra`` (at most one scalar run variable, the time offset) needs the ``graph`` and ``values``
    of the solution: its covariance with every keyframe state is its variance times the keyframe's
    sensitivity to it (:func:`sensitivities`) — a joint marginal with a variable linked to every fix would cost
    20 ms a keyframe. ``notes`` collects the fallbacks the sensitivities needed."""
    n_x = 15 + len(extra)
    out = np.zeros((len(ks), n_x, n_x))
    for n, k in enumerate(ks):
        out[n, :15, :15] = source.jointMarginalCovariance(nav_keys(int(k))).fullMatrix()
    if extra:
        (key,) = extra
        var = float(np.atleast_2d(source.marginalCovariance(key))[0, 0])
        out[:, :15, 15] = out[:, 15, :15] = sensitivities(graph, values, key, ks, notes) * var
        out[:, 15, 15] = var
    return out


# The weak prior of a regularised solve: a direction nothing constrains gets a σ of 1000 (metres, radians, m/s):
# "unknown" in every output, where Cholesky and QR give up.
REGULARISATION_SIGMA = 1.0e3


def regularised(lin: gtsam.GaussianFactorGraph, values: gtsam.Values) -> gtsam.GaussianFactorGraph:
    """``lin`` (linearized at ``values``) with a weak zero-mean prior on every variable (Tikhonov)."""
    g = lin.clone()
    zero = values.zeroVectors()
    unit = {}
    for key in values.keys():
        dim = zero.at(key).size
        if dim not in unit:
            unit[dim] = gtsam.noiseModel.Unit.Create(dim)
        g.add(gtsam.JacobianFactor(key, np.eye(dim) / REGULARISATION_SIGMA, np.zeros(dim), unit[dim]))
    return g


def solve_linear(lin: gtsam.GaussianFactorGraph, values: gtsam.Values, notes: set | None = None,
                 name: str = "linear") -> gtsam.VectorValues:
    """The least-squares solution of ``lin``: Cholesky; QR where Cholesky finds the system (nearly)
    indeterminate (its pivots too small: the solution of a run without a static phase or magnetometer, its
    heading weakly observed at the start); with weak priors (:func:`regularised`) where QR does too. The
    fallback taken goes into ``notes`` as ``<name>_qr`` or ``<name>_regularised``."""
    notes = set() if notes is None else notes
    try:
        return lin.optimize()
    except RuntimeError:
        pass
    try:
        out = lin.optimize(gtsam.EliminateQR)
        notes.add(f"{name}_qr")
        return out
    except RuntimeError:
        notes.add(f"{name}_regularised")
        return regularised(lin, values).optimize(gtsam.EliminateQR)


def sensitivities(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, key: int, ks,
                  notes: set | None = None) -> np.ndarray:
    """(len(ks), 15) ∂(X, V, B tangent of keyframe k)/∂(scalar variable ``key``) of the solution: the change of
    the linearized least-squares solution when the variable is held 1 ms away (exact for the linear problem;
    with the Gaussian posterior, Cov(x_k, o) = this × Var(o)). Solved by :func:`solve_linear` (its fallbacks
    into ``notes`` as ``sensitivities_qr`` / ``sensitivities_regularised``)."""
    lin = graph.linearize(values)
    unit = gtsam.noiseModel.Unit.Create(1)
    sol = []
    for eps in (0.0, 1e-3):
        g = lin.clone()
        g.add(gtsam.JacobianFactor(key, np.array([[1e6]]), np.array([eps * 1e6]), unit))
        sol.append(solve_linear(g, values, notes, "sensitivities"))
    out = np.empty((len(ks), 15))
    for n, k in enumerate(ks):
        k = int(k)
        out[n] = np.concatenate([sol[1].at(X(k)) - sol[0].at(X(k)), sol[1].at(V(k)) - sol[0].at(V(k)),
                                 sol[1].at(B(k)) - sol[0].at(B(k))]) / 1e-3
    return out


@dataclass
class Chain:
    """Bookkeeping of the chains across keyframes: the last GNSS fix (its error state links to the next),
    the magnetometer disturbance cells created so far and the last raw GNSS epoch (its clock links to the next)."""

    last_fix: int | None = None
    cells: set = field(default_factory=set)
    last_raw: int | None = None


def keyframe_measurements(model: GraphModel, k: int, st: KeyframeStates, chain: Chain, graph, values,
                          alive=lambda key: True, with_velocity: bool = True) -> list[int]:
    """GNSS and zero-velocity factors at keyframe k, and the new GNSS values. Returns the new keys."""
    new = []
    z = model.zupt_factor(k)
    if z is not None:
        graph.add(z)
    i = int(model.kf.gnss_index[k])
    if i >= 0 and model.fix_pos_used[i]:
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
        # the offset's position link, once: its coefficient (the antenna's velocity, multiplied by a residual
        # offset of milliseconds) barely moves between passes, and rebuilding it for every fix of a 4 Hz receiver
        # on every pass would cost seconds
        for f in model.gnss_link_factors(i, st, velocity=False):
            graph.add(f)
    if i >= 0 and model.fix_has_vel[i]:          # a screened position keeps its (Doppler) velocity
        for key, val in model.gnss_velocity_values(i, st):
            values.insert(key, np.asarray(val, float))
            new.append(key)
        for f in model.gnss_link_factors(i, st, position=False):
            graph.add(f)
        if with_velocity:
            for f in gnss_dependent_factors(model, i, st):
                graph.add(f)
    e = int(model.kf.raw_index[k]) if model.raw is not None else -1
    if e >= 0:                                   # a raw GNSS epoch: arm, antenna, clock (its measurements: raw.py)
        prev = chain.last_raw
        if prev is not None and not alive(CLK(prev)):
            prev = None
        fs, vals = model.raw.fixed_factors(e, prev, st)
        for f in fs:
            graph.add(f)
        for key, val in vals:
            values.insert(key, np.asarray(val, float))
            new.append(key)
        chain.last_raw = e
    return new


def gnss_dependent_factors(model: GraphModel, i: int, st: KeyframeStates) -> list:
    """The estimate-dependent factors of fix i: its velocity, with the lever-arm term at the estimate."""
    k = int(model.kf_of_fix[i])
    fv = model.gnss_vel_factor(i, st.R_nb[k], st.gyro_bias_b[k])
    return [] if fv is None else [fv]


def mag_cell(model: GraphModel, j: int, chain: Chain, graph, values, d_value: np.ndarray,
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


def calibration(model: GraphModel, st: KeyframeStates, recentred: int):
    """The solver's :class:`~skinav_graph.data.solution.Calibration` from the estimates and their marginals."""
    cc = st.calibration_cov or {}
    sig = lambda key: float(np.sqrt(max(cc[key][0, 0], 0.0))) if key in cc else float("nan")
    g = (st.time_offset_gnss_s, sig(OFFSET_GNSS)) if model.estimate_offset_gnss else None
    cal = cc.get(MAG_CAL)
    m = f = None
    if model.estimate_offset_mag:
        m = (st.time_offset_mag_s, float(np.sqrt(max(cal[-1, -1], 0.0))) if cal is not None else float("nan"))
    if model.estimate_field:
        f = (st.field_error_n, None if cal is None else cal[:3, :3])
    return model.problem.calibration(g, m, f, st.offset_bound_hit, recentred)


def finish(name: str, model: GraphModel, st: KeyframeStates, cov: np.ndarray | None, blocks, timings,
           iterations: int, converged: bool, fallbacks: tuple[str, ...], details: dict, progress,
           recentred: int = 0) -> SolverOutput:
    """Full-rate output (on GPS time: the IMU clock minus the time offset), residuals and the common
    statistics."""
    t0 = time.perf_counter()
    report(progress, "output", 0, 1)
    traj, var_t, cross = full_rate(model, st, cov)
    cal = calibration(model, st, recentred)
    if cal.time_offset_gnss_s is not None:
        per_sample = None
        if st.offsets_kf is not None:      # chunked: each chunk's keyframes went with its estimate
            k = np.clip(np.searchsorted(model.kf.t_s, model.imu.t_s, side="right") - 1, 0, len(model.kf) - 1)
            per_sample = st.offsets_kf[k]
        traj = restamp(traj, st.time_offset_gnss_s, 0.0 if var_t is None else np.maximum(var_t, 0.0), cross,
                       per_sample)
    if st.offset_bound_hit:
        fallbacks = tuple(sorted(set(fallbacks) | {"time_offset_bound"}))
    if blocks is None and model.mag_blocks_possible:
        blocks = mag_blocks(model, st)
    inn = innovations(model, st, blocks)
    clock = None
    if model.raw is not None:
        inn = inn + model.raw.innovations(st)
        clock = model.raw.receiver_clock(st)
    timings["output"] = time.perf_counter() - t0
    report(progress, "output", 1, 1)
    al = model.alignment
    details = dict(details)
    details.update(keyframes=len(model.kf), keyframe_interval_s=model.s.keyframe_interval_s,
                   gnss_fixes_used=int(model.used_fixes.size),
                   gnss_pos_error_model="gauss_markov" if model.use_gm else "white",
                   static_keyframes=int(model.static_kf.sum()))
    if model.raw is not None:
        details.update(coupling="tight", **{k: v for k, v in _raw_counts(inn).items()},
                       raw_epochs=int(len(model.raw.epochs)))
    magnetometer = ("used" if model.mag_blocks_possible else model.mag_reason if model.mag is None
                    else "no samples in the keyframe span")
    stats = SolverStats(alignment_method=al.method, heading_source=al.heading_source, magnetometer=magnetometer,
                        iterations=int(iterations), converged=bool(converged), fallbacks=tuple(fallbacks),
                        state_dimension=15 * len(model.kf), details=details, calibration=cal)
    return SolverOutput(solver=name, solutions={name: traj}, final=name, stats=stats, innovations=inn,
                        timings_s=timings, clock=clock)


def _raw_counts(inn) -> dict:
    """Satellite measurements used and rejected, by kind."""
    out = {}
    for i in inn:
        if i.kind in ("pseudorange", "range_rate"):
            out[f"{i.kind}_measurements"] = int(len(i))
            out[f"{i.kind}_rejected"] = int((~i.accepted).sum())
    return out
