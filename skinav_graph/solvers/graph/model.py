"""The measurement models of the factor graph, prepared once per run, and the factories of every factor.

State layout (the layout of GTSAM's ImuFactor family): per keyframe k a pose ``X(k)`` (Pose3, body→n;
tangent: body-frame rotation then body-frame translation), a velocity ``V(k)`` (n frame) and an IMU bias
``B(k)`` (accelerometer then gyro, measured = true + bias). Per GNSS fix i with the correlated error model a
lever arm ``L(i)`` (held at the configured arm by a tight prior) and the antenna-plus-white-noise point
``Z(i)``; per magnetometer grid cell j a body-frame field disturbance ``D(j)``; with the bias process
``turn_on_plus_gauss_markov`` one turn-on constant ``TURN_ON`` (a ConstantBias) for the run.

Every noise and process comes from the shared models (:mod:`skinav_graph.models`), the initial state, its prior
and the static phases from :class:`skinav_graph.problem.problem.Problem` — the same the EKF uses.

Factors and why they look the way they do:

* IMU: ``GalileanImuFactor`` (5-way, Pose3 + velocity keys) on Galilean preintegration, which integrates the
  piecewise-constant samples exactly; a keyframe can fall between two samples (pieces), so GNSS epochs need no
  interpolation. Gravity is the normal gravity at the interval (direction and magnitude) and Earth rate
  enters through ``setOmegaCoriolis`` — the n frame is Earth-fixed, so there is no transport rate. The noise
  of each interval is the shared IMU model's: white noise plus the unestimated scale-factor errors; the
  band-limited vibration shakes but does not random-walk the state, so it goes to the output covariance.
* Bias: the shared bias process. Random walk: ``BetweenFactorConstantBias``; Gauss–Markov: the exact
  transition b_j = φ b_i + w as a linear factor (the bias is a vector space, so it is exact); turn-on constant
  plus Gauss–Markov: b_j − c = φ (b_i − c) + w with the constant c = ``TURN_ON``, likewise exact, and c tied to
  the alignment's bias by the split of its prior (c = (1 − W) b + η, as the EKF splits its states).
* GNSS position, white: ``GPSFactorArm`` (p + R·arm − gps). Correlated (Gauss–Markov e plus white w):
  ``ReferenceFrameFactor(L, X, Z)`` makes Z = p + R·L + w with the white σ (and the robust kernel), and the
  error e = gps − Z follows e_j = φ e_i + n as an exact linear factor on (Z_i, Z_j) — all C++ factors.
* GNSS velocity: ``PriorFactorVector`` on V(k) — exactly the n-frame velocity difference — of the antenna
  velocity minus R̂(ω̂ × arm), the lever-arm term evaluated at the current attitude and gyro rate (the
  batch solver rebuilds it at its solution once).
* Magnetometer (Eq. 3: m_b = Rᵀ h_n + d_b + noise): every sample is rotated into the body frame of the
  preceding keyframe with the gyro and averaged, m̄ = Rᵀh + M d with M the mean rotation. With the disturbance
  estimated, m̄ is a linear factor on (X(k), D(j)) around the current attitude — exact in d, first order in
  the attitude (the error of the linearization is ½|δθ|²|h|: 7 nT at 1°) — and rebuilt at the batch
  solution; robust kernels act by reweighting it from the previous residual. Its variance is the shared
  model's for an average (white noise over the count, the fast disturbance averaged over the block); blocks
  whose field magnitude is off (local anomalies are invisible to the attitude but not to |m|) or whose residual
  exceeds the χ² gate are dropped with their neighbours. Without the disturbance state, the built-in
  ``MagPoseFactorPose3``.
* Static phases: zero velocity (``PriorFactorVector``) and zero rotation (``BetweenFactorPose3``).
* Time offsets (:mod:`skinav_graph.models.timing`): the scalar ``OFFSET_GNSS`` (Vector1) with its prior. The
  IMU–GNSS offset δt enters linearly: as an extra lever arm on L(i) — the antenna at IMU time t + δt is
  p + R (a + R̂ᵀ v̂_ant δt), so the tight prior on L(i) becomes the linear factor L(i) − R̂ᵀ v̂_ant δt = a (white
  GNSS: ``GPSFactorArmCalib`` on X and L) — and through a velocity point U(i), the IMU's velocity δt later: the
  GNSS velocity factor (its lever-arm term rebuilt at every pass, the robust kernel on the measurement) sits on
  U(i) instead of V(k), tied by the linear factor U(i) − V(k) − â_ant δt = 0. Both links are exact in their
  variables; their coefficients (multiplied by a residual offset of milliseconds) are taken at the initial
  estimate (batch: dead reckoning reset to the fixes; iSAM2: the prediction).
* Raw GNSS, tightly coupled (``model.gnss.coupling: tight``): every satellite's pseudorange and range rate
  with the receiver clock, the inter-system biases and the fixes' frame offset — :mod:`.raw`. The fixes are then
  measurements only where :meth:`~skinav_graph.problem.problem.Problem.fixes_as_measurements` says so (as the
  EKF's); the others still reset the initial values.
* The magnetometer's calibration ``MAG_CAL``: the local field's difference from WMM δh_n
  (:mod:`skinav_graph.models.magnetometer`) and the magnetometer–IMU offset δt_m, one vector with their priors.
  Each block's linear factor gets the columns R̂ᵀ for δh_n and −∂m̄/∂δt_m for δt_m (every sample is turned by
  ω δ̂t_m before it is averaged, at the current estimate), and the magnitude gate uses |h_n + δĥ_n|.
"""
from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from ...nav.chi2 import chi2_quantile
from ...core.errors import SolverError
from ...models.imu import angular_rate_at, kinematics_at
from ...models.magnetometer import with_neighbours
from ...problem.problem import Problem
from ...nav.rotations import exp_so3, skew
from ...sensors.profiles import gauss_markov_discrete
from .keyframes import Keyframes, build_keyframes
from .motion import PieceMotion, interval_of_piece
from .noise import (MAG_CAL, OFFSET_GNSS, TURN_ON, B, D, L, U, V, X, Z, diagonal, gaussian, linear_factor,
                    robust, robust_weight)
from .raw import RawGraph
from .settings import GraphSettings

_ARM_PRIOR_SIGMA_M = 1e-4    # holds L(i) at the lever arm: far below any GNSS noise
_LINK_SIGMA_MPS = 1e-4       # ties U(i) to the keyframe velocity: far below any GNSS velocity noise


@dataclass
class KeyframeStates:
    """Keyframe estimates as arrays (the linearization point the estimate-dependent factors are built at)."""

    R_nb: np.ndarray       # (K, 3, 3)
    pos_n: np.ndarray      # (K, 3)
    vel_n: np.ndarray      # (K, 3)
    accel_bias_b: np.ndarray   # (K, 3)
    gyro_bias_b: np.ndarray    # (K, 3)
    mag_bias_b: np.ndarray | None = None   # (J, 3) magnetometer disturbance per grid cell
    gnss_z_n: np.ndarray | None = None     # (N_fix, 3) antenna + white noise points Z(i), NaN where unused
    time_offset_gnss_s: float = 0.0        # OFFSET_GNSS
    time_offset_mag_s: float = 0.0         # MAG_CAL's time offset
    field_error_n: np.ndarray | None = None   # (3,) MAG_CAL's field error, when estimated
    offset_bound_hit: bool = False         # a time offset was held at the model's bound
    offsets_kf: np.ndarray | None = None   # (K,) the offset each keyframe was finalized with (chunked solves)
    field_kf: np.ndarray | None = None     # (K, 3) the field error each keyframe was finalized with (chunked)
    calibration_cov: dict | None = None    # key -> marginal covariance of the calibration constants
    raw_ant_n: np.ndarray | None = None    # (E, 3) antenna at every raw GNSS epoch (ANT), NaN where none yet
    raw_clock: np.ndarray | None = None    # (E, 2) receiver clock (b m, d m/s) at every raw epoch (CLK)
    raw_cal: np.ndarray | None = None      # RAW_CAL: inter-system biases, frame offset
    raw_clock_cov: np.ndarray | None = None   # (E, 2, 2) marginal covariance of the clock

    def pose(self, k: int) -> gtsam.Pose3:
        return gtsam.Pose3(gtsam.Rot3(self.R_nb[k]), self.pos_n[k])

    def bias(self, k: int) -> gtsam.imuBias.ConstantBias:
        return gtsam.imuBias.ConstantBias(self.accel_bias_b[k], self.gyro_bias_b[k])

    def copy(self) -> "KeyframeStates":
        c = lambda a: None if a is None else a.copy()
        return KeyframeStates(self.R_nb.copy(), self.pos_n.copy(), self.vel_n.copy(), self.accel_bias_b.copy(),
                              self.gyro_bias_b.copy(), c(self.mag_bias_b), c(self.gnss_z_n), self.time_offset_gnss_s,
                              self.time_offset_mag_s, c(self.field_error_n), self.offset_bound_hit,
                              offsets_kf=c(self.offsets_kf), field_kf=c(self.field_kf),
                              calibration_cov=None if self.calibration_cov is None else dict(self.calibration_cov),
                              raw_ant_n=c(self.raw_ant_n), raw_clock=c(self.raw_clock), raw_cal=c(self.raw_cal),
                              raw_clock_cov=c(self.raw_clock_cov))


@dataclass(frozen=True, eq=False)
class MagBlocks:
    """Magnetometer samples averaged per keyframe (in the keyframe's body frame): m̄ = Rᵀh + M d + noise."""

    keyframe: np.ndarray   # (Q,) keyframe index of each block
    mean_b_uT: np.ndarray  # (Q, 3)
    M: np.ndarray          # (Q, 3, 3) mean rotation from the keyframe body frame to the sample body frames
    count: np.ndarray      # (Q,)
    cell: np.ndarray       # (Q,) disturbance grid cell
    sigma_uT: np.ndarray | None = None   # (Q,) σ per axis of each mean (GraphModel.mag_sigma), computed once
    dmean_dt: np.ndarray | None = None   # (Q, 3) ∂m̄/∂δt_m: the mean's change with the magnetometer time offset
    offset_s: float = 0.0                # the magnetometer time offset the samples were averaged at


class GraphModel:
    """Measurement models of one run for the graph: keyframes, preintegration parameters, GNSS, magnetometer,
    static phases — all from the shared models of ``problem``."""

    def __init__(self, problem: Problem, settings: GraphSettings):
        run = problem.run
        self.problem = problem
        self.run = run
        self.s = settings
        self.alignment = al = problem.alignment
        self.frame = run.frame
        self.imu = run.imu_b
        self.gnss_model = problem.gnss
        self.arm_b = problem.gnss.lever_arm_b_m
        self.gnss_pos_n = problem.gnss.antenna_pos_n
        t0 = float(self.imu.t_s[al.index])
        # keyframes also at the edges of every reconstructed IMU stretch (a bridged gap, a clipped peak), so that
        # each is an interval of its own with the shared model's inflated preintegration noise
        edges = tuple(self.imu.t_s[problem.imu.unknown_edges()].tolist())
        self.kf: Keyframes = build_keyframes(self.imu, problem.gnss.t_s, settings.keyframe_interval_s, (t0,) + edges,
                                             raw_t_s=None if problem.raw is None else problem.raw.t_s)
        K = len(self.kf)
        if K < 2:
            raise SolverError("the IMU record is too short for two keyframes")
        self.k_align = int(np.searchsorted(self.kf.t_s, t0))
        self.kf_of_fix = self.kf.keyframe_of_gnss(len(problem.gnss))
        self.interval_of_piece = interval_of_piece(self.kf)

        self.bias = problem.imu.bias
        self._bias_floor = 1e-6 * self.bias.total_sigma() + 1e-12
        self._piece_f = self.imu.specific_force_b[self.kf.piece_sample]
        self._piece_w = self.imu.angular_rate_b[self.kf.piece_sample]
        self._piece_dt = self.kf.piece_dt.tolist()
        self._init_imu_noise()

        # Gravity per interval at the approximate position (GNSS track; the alignment position without it).
        self.approx_pos_n = self._approx_positions()
        self.gravity_n = self.frame.gravity_n(0.5 * (self.approx_pos_n[:-1] + self.approx_pos_n[1:]))
        self.omega_ie_n = self.frame.earth_rate_n

        self._imu_at_keyframes()
        self._init_gnss()
        self._init_static(problem.static_mask)
        self._init_mag()
        tm = problem.timing
        self.estimate_offset_gnss = tm is not None and tm.estimate_gnss
        self.estimate_offset_mag = tm is not None and tm.estimate_mag and self.mag is not None
        self.estimate_field = self.mag is not None and self.mag.estimate_field
        self.raw: RawGraph | None = None if problem.raw is None else RawGraph(self, problem.raw)

    # ---- preparation -----------------------------------------------------------------------------------
    def _init_imu_noise(self) -> None:
        """Noise densities² of each keyframe interval's preintegration (``_acc_var``, ``_gyr_var``: (K-1, 3)):
        the shared IMU model's white noise plus the scale-factor noise of the interval's samples."""
        kf = self.kf
        first = kf.piece_sample[kf.piece_start[:-1]]
        last = kf.piece_sample[np.maximum(kf.piece_start[1:] - 1, kf.piece_start[:-1])]
        self._acc_var, self._gyr_var = self.problem.imu.interval_densities2(self.imu, first, last + 1)
        self._int_cov = np.eye(3) * max(self.s.integration_sigma, 1e-9) ** 2
        # intervals over reconstructed samples (their own intervals: keyframes at the edges)
        unknown = np.zeros(len(self.imu), bool)
        for a, b in ([] if self.problem.imu.unknown is None else self.problem.imu.unknown.spans):
            unknown[a:b + 1] = True
        self.unknown_interval = np.zeros(len(kf) - 1, bool)
        np.logical_or.at(self.unknown_interval, self.interval_of_piece, unknown[kf.piece_sample])

    def _approx_positions(self) -> np.ndarray:
        t = self.kf.t_s
        ok = self.gnss_model.position_ok
        if ok.sum() >= 2:
            g = self.gnss_pos_n[ok]
            return np.stack([np.interp(t, self.gnss_model.t_s[ok], g[:, a]) for a in range(3)], axis=1)
        return np.broadcast_to(self.alignment.pos_n, (len(t), 3)).copy()

    def _init_gnss(self) -> None:
        g = self.gnss_model
        self.fix_sigma_total = g.fix_sigma_n
        self.fix_sigma_white = g.white_sigma_n
        self.gm_sigma = g.gm_sigma_n
        self.gm_tau = g.gm_tau_s
        self.use_gm = g.use_gm
        # tightly coupled, only some fixes (or none) are measurements (Problem.fixes_as_measurements, the EKF's rule)
        measured = self.problem.fixes_as_measurements()
        self.fix_has_vel = g.has_velocity & measured
        # a missing velocity axis (NMEA: horizontal only) gets a σ that carries no information
        self.fix_vel_sigma = np.where(g.vel_axes, np.nan_to_num(g.vel_sigma_n, nan=1.0), 1e6)
        self.in_span = np.flatnonzero((self.kf_of_fix >= 0) & measured)         # residuals are reported for these
        self.used_fixes = self.in_span[g.position_ok[self.in_span]]             # the screened ones are not used
        self.fix_pos_used = g.position_ok & measured
        gp = g.settings.gate_probability
        self.gnss_gate = {k: chi2_quantile(gp, k) for k in (1, 2, 3)}

    def _init_static(self, static_mask) -> None:
        K = len(self.kf)
        st = self.problem.settings.static
        mask = np.asarray(static_mask, bool)
        static_kf = mask[self.kf.sample_index]
        moving_piece = ~mask[self.kf.piece_sample]
        moving_interval = np.zeros(K - 1, bool)
        np.logical_or.at(moving_interval, self.interval_of_piece, moving_piece)
        static_interval = ~moving_interval & static_kf[:-1] & static_kf[1:]
        self.static_kf = static_kf if st.zupt else np.zeros(K, bool)
        self.static_interval = static_interval if st.zero_rotation else np.zeros(K - 1, bool)
        self.zupt_sigma = st.zupt_sigma_mps
        self.rotation_sigma = st.rotation_sigma_rad_rtsec

    def _init_mag(self) -> None:
        s, p = self.s, self.problem
        self.mag_blocks_possible = False
        self.mag_estimate_bias = False
        self.n_mag_cells = 0
        self.mag_reason = p.mag_status
        self.mag = p.mag
        if p.mag is None:
            return
        self.h_n = p.mag.field_n_uT
        self.mag_res_sigma = p.mag.slow_sigma_uT
        self.mag_res_tau = p.mag.slow_tau_s
        self.mag_estimate_bias = p.mag.estimate_slow
        self.mag_gate_nis = chi2_quantile(p.mag.settings.gate_probability, 3)
        mag = self.run.mag_b
        tk = self.kf.t_s
        t = mag.t_s
        ok = (t > tk[0]) & (t <= tk[-1])
        self._mag_t = t[ok]
        self._mag_b = mag.field_b_uT[ok]
        # the piece containing each sample and its keyframe interval
        self._mag_piece = np.searchsorted(self.kf.piece_end_t_s, self._mag_t, side="left")
        self._mag_interval = self.interval_of_piece[self._mag_piece]
        self.n_mag_cells = int((tk[-1] - tk[0]) // s.mag_disturbance_interval_s) + 1
        self.mag_blocks_possible = self._mag_t.size > 0

    def mag_average(self, motion: PieceMotion, R_nb_kf: np.ndarray, offset_s: float = 0.0) -> MagBlocks | None:
        """Average the magnetometer samples per keyframe interval, rotated into the keyframe body frame, for
        the intervals that ``motion`` covers; each sample taken at IMU time t + ``offset_s`` (the magnetometer
        time offset at its current estimate).

        The body turns relative to n by C(τ) = Exp(−R_kᵀ ω_ie τ) ΔR(τ), ΔR the gyro (inertial) rotation, so
        the keyframe attitude estimates ``R_nb_kf`` (K, 3, 3) enter only through the Earth-rate term. The
        derivative of a rotated sample C m with the offset is C (ω × m) − R_kᵀ ω_ie × C m, ω the instantaneous rate.
        """
        if not self.mag_blocks_possible:
            return None
        a, b = motion.offset, motion.offset + len(motion.tau_s)
        piece, interval = self._mag_piece, self._mag_interval
        t_all = self._mag_t
        if offset_s != 0.0:
            t_all = np.clip(t_all + offset_s, self.kf.t_s[0] + 1e-9, self.kf.t_s[-1])
            piece = np.searchsorted(self.kf.piece_end_t_s, t_all, side="left")
            interval = self.interval_of_piece[piece]
        sel = (piece >= a) & (piece < b)
        if not sel.any():
            return None
        p = piece[sel]
        iv = interval[sel]
        t = t_all[sel]
        q = p - a
        tau0 = motion.tau_s[q] - self.kf.piece_dt[p]             # piece begin, from the interval start
        dt_in = t - (self.kf.piece_end_t_s[p] - self.kf.piece_dt[p])
        Rs = motion.dR_start[q] @ exp_so3(motion.w_b[q] * dt_in[:, None])
        w_ie_b = np.einsum("qji,j->qi", R_nb_kf[iv], self.omega_ie_n)
        Rs = exp_so3(-w_ie_b * (tau0 + dt_in)[:, None]) @ Rs
        m_b = self._mag_b[sel]
        rotated = np.einsum("qij,qj->qi", Rs, m_b)
        kfi, inv, count = np.unique(iv, return_inverse=True, return_counts=True)
        mean = np.zeros((kfi.size, 3))
        Msum = np.zeros((kfi.size, 3, 3))
        np.add.at(mean, inv, rotated)
        np.add.at(Msum, inv, Rs)
        mean /= count[:, None]
        Msum /= count[:, None, None]
        dmean = None
        if self.estimate_offset_mag:
            dmean = np.zeros((kfi.size, 3))
            # the instantaneous rate at the sample (a sample sits on an IMU stamp, where the piecewise rate jumps)
            raw = self.imu.angular_rate_b
            mid = self.imu.t_s - 0.5 * self.imu.dt_s
            w_inst = np.column_stack([np.interp(t, mid, raw[:, a]) for a in range(3)])
            w_inst -= raw[self.kf.piece_sample[p]] - motion.w_b[q]          # the interval's bias
            np.add.at(dmean, inv, np.einsum("qij,qj->qi", Rs, np.cross(w_inst, m_b)) - np.cross(w_ie_b, rotated))
            dmean /= count[:, None]
        cell = ((self.kf.t_s[kfi] - self.kf.t_s[0]) // self.s.mag_disturbance_interval_s).astype(np.int64)
        return MagBlocks(keyframe=kfi, mean_b_uT=mean, M=Msum, count=count, cell=np.minimum(cell, self.n_mag_cells - 1),
                         sigma_uT=self._mag_block_sigma(kfi, count), dmean_dt=dmean, offset_s=float(offset_s))

    # ---- IMU -------------------------------------------------------------------------------------------
    def preint_params(self, i: int) -> gtsam.PreintegrationParams:
        """Parameters of interval i (keyframe i to i+1)."""
        p = gtsam.PreintegrationParams(self.gravity_n[i])
        p.setAccelerometerCovariance(np.diag(self._acc_var[i]))
        p.setGyroscopeCovariance(np.diag(self._gyr_var[i]))
        p.setIntegrationCovariance(self._int_cov)
        p.setOmegaCoriolis(self.omega_ie_n)
        return p

    def preintegrate(self, i: int, bias: gtsam.imuBias.ConstantBias) -> gtsam.PreintegratedImuMeasurementsG:
        """Galilean preintegration of interval i (keyframe i to i+1) about ``bias``."""
        pim = gtsam.PreintegratedImuMeasurementsG(self.preint_params(i), bias)
        a, b = int(self.kf.piece_start[i]), int(self.kf.piece_start[i + 1])
        for f, w, dt in zip(self._piece_f[a:b], self._piece_w[a:b], self._piece_dt[a:b]):
            pim.integrateMeasurement(f, w, dt)
        return pim

    def imu_factors(self, i: int, pim) -> list:
        """IMU factor and bias process factor of interval i."""
        out = [gtsam.GalileanImuFactor(X(i), V(i), X(i + 1), V(i + 1), B(i), pim)]
        dt = float(self.kf.t_s[i + 1] - self.kf.t_s[i])
        phi, sw = self.bias.transition(dt)
        sig = np.maximum(sw, self._bias_floor)
        if self.bias.kind == "random_walk":
            out.append(gtsam.BetweenFactorConstantBias(B(i), B(i + 1), gtsam.imuBias.ConstantBias(), diagonal(sig)))
        else:
            # b_j - φ b_i - (1 - φ) c = w (c = 0 for the plain Gauss–Markov process): linear, hence exact
            blocks = [(B(i), -np.diag(phi)), (B(i + 1), np.eye(6))]
            if self.bias.has_constant:
                blocks.append((TURN_ON, -np.diag(1.0 - phi)))
            out.append(linear_factor(blocks, np.zeros(6), sig, self._zero_bias_linpoint()))
        if self.static_interval[i]:
            out.extend(self._zero_rotation(i, dt))
        return out

    def _zero_bias_linpoint(self) -> gtsam.Values:
        """Zero biases at every keyframe (and the turn-on constant): the linearization point of the bias process
        factors. One Values for all of them, built once: a LinearContainerFactor copies the values of its own keys
        only, and inserting a ConstantBias costs ~60 µs in the Python wrapper (overload resolution)."""
        v = getattr(self, "_zero_biases", None)
        if v is None:
            v = gtsam.Values()
            zero = gtsam.imuBias.ConstantBias()
            for k in range(len(self.kf)):
                v.insert(B(k), zero)
            if self.bias.has_constant:
                v.insert(TURN_ON, zero)
            self._zero_biases = v
        return v

    def _zero_rotation(self, i: int, dt: float) -> list:
        sr = self.rotation_sigma * np.sqrt(dt)
        st = self.zupt_sigma * dt + 1e-4
        return [gtsam.BetweenFactorPose3(X(i), X(i + 1), gtsam.Pose3(), diagonal([sr] * 3 + [st] * 3))]

    # ---- priors ----------------------------------------------------------------------------------------
    def prior_factors(self) -> list:
        """The alignment as a prior at its keyframe, with the problem's prior covariance (widened where the
        graph sees the alignment's data again; tilt correlated with the horizontal accelerometer bias in a
        static alignment): one linear factor on (X, V, B) around the alignment state, its error the whitened
        local coordinates — exactly what a PriorFactor with that covariance computes. With the turn-on
        constant, a second factor ties it to the bias: c = (1 − W) b + η with W = σ_g²/(σ_c² + σ_g²) — the
        constant's share of the aligned total bias, the split the EKF makes of its states."""
        al, k = self.alignment, self.k_align
        R = al.R_nb
        pose0 = gtsam.Pose3(gtsam.Rot3(R), al.pos_n)
        bias0 = gtsam.imuBias.ConstantBias(al.accel_bias_b, al.gyro_bias_b)
        # nav errors (δp_n, δv_n, φ_n, δb) = T (θ_b, δp_b, δv_n, δb): see output.gtsam_to_nav
        T = np.zeros((15, 15))
        T[0:3, 3:6] = R
        T[3:6, 6:9] = np.eye(3)
        T[6:9, 0:3] = R
        T[9:15, 9:15] = np.eye(6)
        C = self.problem.prior_covariance()
        C[9:15, 9:15] += np.diag(self._bias_floor**2)
        cov_g = T.T @ C @ T                 # T is orthogonal
        cov_g = 0.5 * (cov_g + cov_g.T)
        lam, U = np.linalg.eigh(cov_g)
        lam = np.maximum(lam, 1e-18 + 1e-12 * lam.max())
        W = (U / np.sqrt(lam)).T            # W cov_g Wᵀ = I
        lin = gtsam.Values()
        lin.insert(X(k), pose0)
        lin.insert(V(k), al.vel_n)
        lin.insert(B(k), bias0)
        out = [linear_factor([(X(k), W[:, 0:6]), (V(k), W[:, 6:9]), (B(k), W[:, 9:15])], np.zeros(15),
                             np.ones(15), lin)]
        if self.bias.has_constant:
            lin = gtsam.Values()
            lin.insert(B(k), bias0)
            lin.insert(TURN_ON, self.turn_on_initial())
            w = self._turn_on_share()
            sig_eta = np.sqrt(self.bias.evolving_sigma**2 * (1.0 - w)) + self._bias_floor
            out.append(linear_factor([(TURN_ON, np.eye(6)), (B(k), -np.diag(1.0 - w))], np.zeros(6), sig_eta, lin))
        return out

    @property
    def mag_cal_dim(self) -> int:
        """Length of MAG_CAL: δh_n (3) if the field is estimated, then δt_m (1) if the offset is (0: none)."""
        return 3 * self.estimate_field + self.estimate_offset_mag

    def mag_cal_vector(self, dh_n: np.ndarray | None, offset_s: float) -> np.ndarray:
        """MAG_CAL's value from its parts."""
        parts = ([np.asarray(dh_n if dh_n is not None else np.zeros(3), float)] if self.estimate_field else [])
        return np.concatenate(parts + ([np.array([offset_s], float)] if self.estimate_offset_mag else []))

    def mag_cal_parts(self, v: np.ndarray) -> tuple[np.ndarray | None, float]:
        """(δh_n or None, δt_m) of a MAG_CAL value."""
        v = np.asarray(v, float)
        return (v[:3].copy() if self.estimate_field else None), (float(v[-1]) if self.estimate_offset_mag else 0.0)

    def calibration_values(self) -> list[tuple[int, np.ndarray]]:
        """The run's calibration variables and their initial values (the residual offsets start at 0)."""
        out = []
        if self.estimate_offset_gnss:
            out.append((OFFSET_GNSS, np.zeros(1)))
        if self.mag_cal_dim:
            out.append((MAG_CAL, np.zeros(self.mag_cal_dim)))
        if self.raw is not None:
            out.extend(self.raw.run_values())
        return out

    def calibration_priors(self) -> list:
        """Priors of the time offsets and the local field error (the shared models')."""
        tm, out = self.problem.timing, []
        if self.estimate_offset_gnss:
            out.append(gtsam.PriorFactorVector(OFFSET_GNSS, np.zeros(1), diagonal([tm.gnss_sigma_s])))
        if self.mag_cal_dim:
            n = self.mag_cal_dim
            cov = np.zeros((n, n))
            if self.estimate_field:
                cov[:3, :3] = self.mag.field_error_cov_n
            if self.estimate_offset_mag:
                cov[-1, -1] = tm.mag_sigma_s**2
            out.append(gtsam.PriorFactorVector(MAG_CAL, np.zeros(n), gaussian(cov)))
        if self.raw is not None:
            out.extend(self.raw.run_priors())
        return out

    def calibration_keys(self) -> list[int]:
        return [key for key, _ in self.calibration_values()]

    def _turn_on_share(self) -> np.ndarray:
        """W = σ_g²/(σ_c² + σ_g²): the evolving part's share of the total bias variance."""
        var_c, var_g = self.bias.turn_on_sigma**2, self.bias.evolving_sigma**2
        tot = var_c + var_g
        return np.where(tot > 0, var_g / np.where(tot > 0, tot, 1.0), 0.0)

    def turn_on_initial(self) -> gtsam.imuBias.ConstantBias:
        """Initial value of the turn-on constant: its share (1 − W) of the aligned bias."""
        b = (1.0 - self._turn_on_share()) * np.concatenate([self.alignment.accel_bias_b, self.alignment.gyro_bias_b])
        return gtsam.imuBias.ConstantBias(b[:3], b[3:])

    # ---- GNSS ------------------------------------------------------------------------------------------
    def gnss_pos_factors(self, i: int, prev: int | None) -> tuple[list, list[tuple[int, object]]]:
        """Factors and new (key, value) pairs of fix i; ``prev`` is the previous fix of the error chain, or None
        to start a new chain (first fix, or the previous one is no longer in the graph)."""
        k = int(self.kf_of_fix[i])
        g = self.gnss_pos_n[i]
        if not self.use_gm:
            if self.estimate_offset_gnss:       # the arm L(i) carries the offset (gnss_arm_factor)
                return [gtsam.GPSFactorArmCalib(X(k), L(i), g, robust(diagonal(self.fix_sigma_total[i]), self.s))], \
                    [(L(i), self.arm_b.copy())]
            return [gtsam.GPSFactorArm(X(k), g, self.arm_b, robust(diagonal(self.fix_sigma_total[i]), self.s))], []
        # L(i) is held at the arm by a tight prior, or tied to the offset by gnss_link_factors
        out = [] if self.estimate_offset_gnss else [gtsam.PriorFactorPoint3(L(i), self.arm_b,
                                                                             diagonal([_ARM_PRIOR_SIGMA_M] * 3))]
        out.append(gtsam.ReferenceFrameFactorPoint3Pose3(L(i), X(k), Z(i), robust(diagonal(self.fix_sigma_white[i]),
                                                                                   self.s)))
        if prev is None:
            out.append(gtsam.PriorFactorPoint3(Z(i), g, diagonal(self.gm_sigma)))
        else:
            dt = float(self.gnss_model.t_s[i] - self.gnss_model.t_s[prev])
            phi, sw = self.gnss_model.gm_transition(dt)
            rhs = -(g - phi * self.gnss_pos_n[prev])      # e_i - φ e_prev with e = gps - Z
            lin = gtsam.Values()
            lin.insert(Z(i), np.zeros(3))
            lin.insert(Z(prev), np.zeros(3))
            out.append(linear_factor([(Z(i), -np.eye(3)), (Z(prev), np.diag(phi))], rhs, np.maximum(sw, 1e-6), lin))
        return out, [(L(i), self.arm_b.copy()), (Z(i), None)]

    def _imu_at_keyframes(self) -> None:
        """The gyro at every keyframe time (interpolated between the samples' interval midpoints, as
        :func:`skinav_graph.models.angular_rate_at`), the mean specific force and ω̇ around it, once — they do not
        depend on the estimate."""
        t = self.kf.t_s
        imu = self.imu
        self._w_kf = angular_rate_at(imu, t)
        self._f_kf, self._wdot_kf = kinematics_at(imu, t)

    def body_rate(self, k: int, R_nb: np.ndarray, gyro_bias_b: np.ndarray) -> np.ndarray:
        """ω_nb in the body frame at keyframe k's time (the gyro interpolated, bias and Earth rate removed)."""
        return self._w_kf[k] - gyro_bias_b - R_nb.T @ self.omega_ie_n

    def antenna_rate_term(self, k: int, R_nb: np.ndarray, gyro_bias_b: np.ndarray) -> np.ndarray:
        """R (ω_nb × arm): antenna minus IMU velocity at keyframe k (the shared GNSS model's lever-arm term at
        the rate interpolated to the keyframe time)."""
        return self.gnss_model.lever_arm_velocity(R_nb, self.body_rate(k, R_nb, gyro_bias_b))

    def antenna_acceleration(self, k: int, R_nb: np.ndarray, vel_n: np.ndarray, accel_bias_b: np.ndarray,
                             gyro_bias_b: np.ndarray) -> np.ndarray:
        """The antenna's acceleration at keyframe k: the IMU's R (f − b_a) + g − 2 ω_ie × v with the lever arm's
        R (ω̇ × a + ω × (ω × a)), f and ω̇ over ±50 ms (:func:`skinav_graph.models.imu.kinematics_at`)."""
        f = self._f_kf[k] - accel_bias_b
        k_g = min(k, len(self.gravity_n) - 1)
        a_n = R_nb @ f + self.gravity_n[k_g] - 2.0 * np.cross(self.omega_ie_n, vel_n)
        return self.gnss_model.antenna_acceleration(a_n, R_nb, self.body_rate(k, R_nb, gyro_bias_b), self._wdot_kf[k])

    def fix_velocity_term(self, i: int, R_nb: np.ndarray, gyro_bias_b: np.ndarray) -> np.ndarray:
        """Fix i's measured velocity minus the IMU's at its keyframe: the lever arm's R (ω × a), or the
        interval average's terms (``model.gnss.velocity_time_tag``; :meth:`skinav_graph.models.gnss.GnssModel.velocity_term`)."""
        k = int(self.kf_of_fix[i])
        if self.gnss_model.interval is None:
            return self.antenna_rate_term(k, R_nb, gyro_bias_b)
        return self.gnss_model.velocity_term(i, R_nb, self.body_rate(k, R_nb, gyro_bias_b))

    def fix_velocity_rate(self, i: int, R_nb: np.ndarray, vel_n: np.ndarray, accel_bias_b: np.ndarray,
                          gyro_bias_b: np.ndarray) -> np.ndarray:
        """∂(fix i's measured velocity)/∂δt: the antenna's acceleration at its keyframe, or its mean over the
        interval of an interval-averaged velocity."""
        k = int(self.kf_of_fix[i])
        a = self.antenna_acceleration(k, R_nb, vel_n, accel_bias_b, gyro_bias_b)
        return self.gnss_model.velocity_rate(i, R_nb, a)

    def gnss_vel_factor(self, i: int, R_nb: np.ndarray, gyro_bias_b: np.ndarray):
        if not self.fix_has_vel[i]:
            return None
        k = int(self.kf_of_fix[i])
        meas = getattr(self, "_vel_meas", None)
        if meas is None:               # the measured velocities (missing axes 0) and their noise, once for all passes
            g = self.gnss_model
            axes = g.vel_axes                      # a property: isfinite of every fix
            meas = self._vel_meas = (np.where(axes, np.nan_to_num(g.vel_n), 0.0), axes, {})
        noise = meas[2].get(i)
        if noise is None:
            noise = meas[2][i] = robust(diagonal(self.fix_vel_sigma[i]), self.s)
        v = meas[0][i] - np.where(meas[1][i], self.fix_velocity_term(i, R_nb, gyro_bias_b), 0.0)
        # with the time offset: on U(i), the IMU's velocity δt later (gnss_link_factors ties it to V(k))
        return gtsam.PriorFactorVector(U(i) if self.estimate_offset_gnss else V(k), v, noise)

    def gnss_link_factors(self, i: int, st: "KeyframeStates", position: bool = True, velocity: bool = True) -> list:
        """The IMU–GNSS time offset's links of fix i, the coefficients at the estimates ``st``:
        L(i) − R̂ᵀ v̂_ant δt = a and U(i) − V(k) − â_ant δt = 0 (U(i): the IMU's velocity δt later; the lever-arm
        velocity R̂(ω̂ × a) stays in the velocity factor, rebuilt at every pass since it turns with the attitude) —
        linear, exact in L, U, V and δt. ``position``/``velocity``: which of the two (a screened position keeps
        its velocity)."""
        if not self.estimate_offset_gnss or self.kf_of_fix[i] < 0:
            return []
        k = int(self.kf_of_fix[i])
        R, v, bg = st.R_nb[k], st.vel_n[k], st.gyro_bias_b[k]
        out = []
        if position:                              # L(i) is in both position models when the offset is estimated
            out.extend(self.arm_offset_link(L(i), k, st))
        if velocity and self.fix_has_vel[i]:
            a_ant = self.fix_velocity_rate(i, R, v, st.accel_bias_b[k], bg)
            lin = gtsam.Values()
            lin.insert(U(i), v.copy())
            lin.insert(V(k), v.copy())
            lin.insert(OFFSET_GNSS, np.zeros(1))
            out.append(linear_factor([(U(i), np.eye(3)), (V(k), -np.eye(3)), (OFFSET_GNSS, -a_ant[:, None])],
                                     np.zeros(3), np.full(3, _LINK_SIGMA_MPS), lin))
        return out

    def arm_offset_link(self, key: int, k: int, st: "KeyframeStates") -> list:
        """The lever-arm point ``key`` of an antenna at keyframe k carrying the IMU–GNSS time offset:
        L − R̂ᵀ v̂_ant δt = a (the antenna δt later), linear, the coefficient at the estimates ``st``."""
        R, v, bg = st.R_nb[k], st.vel_n[k], st.gyro_bias_b[k]
        lin = gtsam.Values()
        lin.insert(key, self.arm_b.copy())
        lin.insert(OFFSET_GNSS, np.zeros(1))
        c = R.T @ (v + self.antenna_rate_term(k, R, bg))
        return [linear_factor([(key, np.eye(3)), (OFFSET_GNSS, -c[:, None])], np.zeros(3),
                              np.full(3, _ARM_PRIOR_SIGMA_M), lin)]

    def gnss_velocity_values(self, i: int, st: "KeyframeStates") -> list[tuple[int, np.ndarray]]:
        """The velocity point U(i) of a fix with velocity (time offset estimated), at the estimate."""
        if not (self.estimate_offset_gnss and self.fix_has_vel[i]):
            return []
        return [(U(i), st.vel_n[int(self.kf_of_fix[i])].copy())]

    # ---- static ----------------------------------------------------------------------------------------
    def zupt_factor(self, k: int):
        if not self.static_kf[k]:
            return None
        return gtsam.PriorFactorVector(V(k), np.zeros(3), diagonal([self.zupt_sigma] * 3))

    # ---- magnetometer ----------------------------------------------------------------------------------
    def mag_sigma(self, q: int, blocks: MagBlocks) -> np.ndarray:
        """σ of block q's mean (shared model: white noise over the count, the fast disturbance averaged over
        the block's span, the slow one when it is not estimated)."""
        if blocks.sigma_uT is not None:
            return np.full(3, blocks.sigma_uT[q])
        return np.full(3, self._mag_block_sigma(blocks.keyframe[q:q + 1], blocks.count[q:q + 1])[0])

    def _mag_block_sigma(self, keyframe: np.ndarray, count: np.ndarray) -> np.ndarray:
        k = np.asarray(keyframe, np.int64)
        span = self.kf.t_s[np.minimum(k + 1, len(self.kf) - 1)] - self.kf.t_s[k]
        return np.sqrt(self.mag.block_variance(count, span))

    @property
    def mag_linear(self) -> bool:
        """The magnetometer factors are linear factors (a disturbance, field or time offset state is estimated);
        else the built-in MagPoseFactorPose3."""
        return self.mag_estimate_bias or self.estimate_field or self.estimate_offset_mag

    def mag_factor(self, q: int, blocks: MagBlocks, R_nb: np.ndarray, d_b: np.ndarray, weight: float = 1.0,
                   dh_n: np.ndarray | None = None):
        """Factor of magnetometer block q linearized at attitude ``R_nb`` (and disturbance ``d_b``, field error
        ``dh_n``; the block was averaged at the current magnetometer time offset)."""
        k = int(blocks.keyframe[q])
        sig = self.mag_sigma(q, blocks)
        if not self.mag_linear:
            h = float(np.linalg.norm(self.h_n))
            return gtsam.MagPoseFactorPose3(X(k), blocks.mean_b_uT[q], h, self.h_n / h, np.zeros(3),
                                            robust(diagonal(sig), self.s))
        hb = self.mag.predicted(R_nb, dh_n=dh_n)
        # e(δθ, δd, δh, δt) = Exp(-δθ)Rᵀ(h + δh) + M(d + δd) - m̄(δt) ≈ [Rᵀh]× δθ + M δd + Rᵀ δh - ∂m̄/∂t δt
        #                     - (m̄ - Rᵀh - M d)
        A_x = np.zeros((3, 6))
        A_x[:, 0:3] = skew(hb)
        rhs = blocks.mean_b_uT[q] - hb
        lin = gtsam.Values()
        lin.insert(X(k), gtsam.Pose3(gtsam.Rot3(R_nb), np.zeros(3)))
        cols = [(X(k), A_x)]
        if self.mag_estimate_bias:
            j = int(blocks.cell[q])
            rhs = rhs - blocks.M[q] @ d_b
            lin.insert(D(j), np.asarray(d_b, float))
            cols.append((D(j), blocks.M[q]))
        if self.mag_cal_dim:
            # linearized at the current estimates: the block was averaged at offset blocks.offset_s
            lin.insert(MAG_CAL, self.mag_cal_vector(dh_n, blocks.offset_s))
            A = ([self.mag.field_jacobian(R_nb)] if self.estimate_field else []) + \
                ([-blocks.dmean_dt[q][:, None]] if self.estimate_offset_mag else [])
            cols.append((MAG_CAL, np.hstack(A)))
        return linear_factor(cols, rhs, sig / np.sqrt(max(weight, 1e-6)), lin)

    def mag_residual(self, q: int, blocks: MagBlocks, R_nb: np.ndarray, d_b: np.ndarray,
                     dh_n: np.ndarray | None = None) -> np.ndarray:
        """m̄ − (Rᵀ(h + δh) + M d) of block q."""
        return blocks.mean_b_uT[q] - self.mag.predicted(R_nb, dh_n=dh_n) - blocks.M[q] @ d_b

    def mag_nis(self, q: int, blocks: MagBlocks, R_nb: np.ndarray, d_b: np.ndarray,
                dh_n: np.ndarray | None = None) -> float:
        """Normalised residual squared of block q at (R_nb, d_b, δh)."""
        return float(np.sum((self.mag_residual(q, blocks, R_nb, d_b, dh_n) / self.mag_sigma(q, blocks)) ** 2))

    def mag_weight(self, q: int, blocks: MagBlocks, R_nb: np.ndarray, d_b: np.ndarray,
                   dh_n: np.ndarray | None = None) -> float:
        """IRLS weight of the robust kernel; 0 beyond the χ² gate of the shared model."""
        nis = self.mag_nis(q, blocks, R_nb, d_b, dh_n)
        if nis > self.mag_gate_nis:
            return 0.0
        return float(robust_weight(np.sqrt(nis), self.s))

    def block_neighbours(self, blocks: MagBlocks, bad: np.ndarray) -> np.ndarray:
        """``bad`` grown to the blocks within ``reject_neighbours_s`` of a bad one (an anomaly's tails)."""
        span = self.mag.settings.reject_neighbours_s + 0.5 * self.s.keyframe_interval_s
        return with_neighbours(bad, self.kf.t_s[blocks.keyframe], span)

    def mag_gate(self, blocks: MagBlocks, d_cells: np.ndarray | None, dh_n: np.ndarray | None = None,
                 first: bool = False) -> np.ndarray:
        """(Q,) bool: the block's field magnitude |m̄ − M d| is within the shared model's norm gate of
        |h_n + δĥ_n| (``first``: before any estimate, the wider first-pass gate of the shared model).

        The magnitude does not depend on the attitude, so local anomalies (lifts, pylons) are found before
        any estimate exists; the neighbours of a rejected block go too (the anomaly's tails).
        """
        d = np.zeros((len(blocks.keyframe), 3)) if d_cells is None else d_cells[blocks.cell]
        m = blocks.mean_b_uT - np.einsum("qij,qj->qi", blocks.M, d)
        return ~self.block_neighbours(blocks, ~self.mag.magnitude_ok(m, dh_n, first))

    def mag_bias_prior(self, j: int) -> list:
        """Stationary prior of disturbance cell j (a chain start)."""
        return [gtsam.PriorFactorVector(D(j), np.zeros(3), diagonal([self.mag_res_sigma] * 3))]

    def mag_bias_factors(self, j: int) -> list:
        """Prior of cell 0 or the Gauss–Markov transition from cell j-1 to j."""
        if not self.mag_estimate_bias:
            return []
        if j == 0:
            return self.mag_bias_prior(0)
        phi, sw = gauss_markov_discrete(np.full(3, self.mag_res_sigma), np.full(3, self.mag_res_tau),
                                        self.s.mag_disturbance_interval_s)
        lin = gtsam.Values()
        lin.insert(D(j - 1), np.zeros(3))
        lin.insert(D(j), np.zeros(3))
        return [linear_factor([(D(j - 1), -np.diag(phi)), (D(j), np.eye(3))], np.zeros(3), np.maximum(sw, 1e-9), lin)]


__all__ = ["GraphModel", "KeyframeStates", "MagBlocks"]
