"""The measurement models of the factor graph, prepared once per run, and the factories of every factor.

State layout (the layout of GTSAM's ImuFactor family): per keyframe k a pose ``X(k)`` (Pose3, body→n;
tangent: body-frame rotation then body-frame translation), a velocity ``V(k)`` (n frame) and an IMU bias
``B(k)`` (accelerometer then gyro, measured = true + bias). Per GNSS fix i with the correlated error model a
lever arm ``L(i)`` (held at the configured arm by a tight prior) and the antenna-plus-white-noise point
``Z(i)``; per magnetometer grid cell j a body-frame field disturbance ``D(j)``.

Factors and why they look the way they do:

* IMU: ``GalileanImuFactor`` (5-way, Pose3 + velocity keys) on Galilean preintegration, which integrates the
  piecewise-constant samples exactly; a keyframe can fall between two samples (pieces), so GNSS epochs need no
  interpolation. Gravity is the normal gravity at the interval (direction and magnitude) and Earth rate
  enters through ``setOmegaCoriolis`` — the n frame is Earth-fixed, so there is no transport rate. The noise
  of each interval is the profile's white noise plus the unestimated scale-factor errors; the band-limited
  vibration shakes but does not random-walk the state, so it goes to the output covariance instead
  (:meth:`GraphModel._init_imu_noise`).
* Bias: ``BetweenFactorConstantBias`` (random walk) or the exact first-order Gauss–Markov transition
  b_j − μ = φ (b_i − μ) + w as a linear factor (the bias is a vector space, so it is exact).
* GNSS position, white: ``GPSFactorArm`` (p + R·arm − gps). Correlated (Gauss–Markov e plus white w):
  ``ReferenceFrameFactor``(L, X, Z) makes Z = p + R·L + w with the white σ (and the robust kernel), and the
  error e = gps − Z follows e_j = φ e_i + n as an exact linear factor on (Z_i, Z_j) — all C++ factors.
* GNSS velocity: ``PriorFactorVector`` on V(k) — exactly the n-frame velocity difference — of the antenna
  velocity minus R̂(ω̂ × arm), the lever-arm term evaluated at the current attitude and gyro rate (the
  batch solver rebuilds it at its solution once).
* Magnetometer (Eq. 3: m_b = Rᵀ h_n + d_b + noise): every sample is rotated into the body frame of the
  preceding keyframe with the gyro and averaged, m̄ = Rᵀh + M d with M the mean rotation. With the disturbance
  estimated, m̄ is a linear factor on (X(k), D(j)) around the current attitude — exact in d, first order in
  the attitude (the error of the linearization is ½|δθ|²|h|: 7 nT at 1°) — and rebuilt at the batch
  solution; robust kernels act by reweighting it from the previous residual. Its sigma has a floor for what
  the model leaves out; blocks whose field magnitude is off (local anomalies are invisible to the attitude
  but not to |m|) or whose residual exceeds a gate are dropped with their neighbours. Without the
  disturbance state, the built-in ``MagPoseFactorPose3``.
* Static phases: zero velocity (``PriorFactorVector``) and zero rotation (``BetweenFactorPose3``).
"""
from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from ..data import Run
from ..earth import reference_field_n_uT
from ..errors import SolverError
from ..rotations import cross3, exp_so3, skew
from ..sensors import gauss_markov_discrete, random_walk_density
from .keyframes import Keyframes, build_keyframes
from .motion import PieceMotion, interval_of_piece
from .noise import B, D, L, V, X, Z, diagonal, gaussian, linear_factor, robust, robust_weight
from .settings import GraphSettings

_ARM_PRIOR_SIGMA_M = 1e-4    # holds L(i) at the lever arm: far below any GNSS noise


def _vec3(x) -> np.ndarray:
    """Sensor-model values may be one number for all three axes."""
    return np.broadcast_to(np.asarray(x, float), (3,)).copy()


@dataclass(frozen=True)
class InitialState:
    """What the graph needs from the static alignment (see :mod:`skinav_graph.alignment`)."""

    index: int
    t_s: float
    pos_n: np.ndarray
    vel_n: np.ndarray
    R_nb: np.ndarray
    accel_bias_b: np.ndarray
    gyro_bias_b: np.ndarray
    cov_nav0: np.ndarray
    sigma_bias0: np.ndarray
    cov0: np.ndarray | None = None     # (15, 15) of (pos, vel, φ, accel bias, gyro bias), with correlations
    method: str = ""

    @classmethod
    def from_alignment(cls, al) -> "InitialState":
        return cls(index=int(al.index), t_s=float(al.t_s), pos_n=np.asarray(al.pos_n, float),
                   vel_n=np.asarray(al.vel_n, float), R_nb=np.asarray(al.R_nb, float),
                   accel_bias_b=np.asarray(al.accel_bias_b, float), gyro_bias_b=np.asarray(al.gyro_bias_b, float),
                   cov_nav0=np.asarray(al.cov_nav0, float), sigma_bias0=np.asarray(al.sigma_bias0, float),
                   cov0=None if getattr(al, "cov0", None) is None else np.asarray(al.cov0, float),
                   method=str(getattr(al, "method", "")))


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

    def pose(self, k: int) -> gtsam.Pose3:
        return gtsam.Pose3(gtsam.Rot3(self.R_nb[k]), self.pos_n[k])

    def bias(self, k: int) -> gtsam.imuBias.ConstantBias:
        return gtsam.imuBias.ConstantBias(self.accel_bias_b[k], self.gyro_bias_b[k])

    def copy(self) -> "KeyframeStates":
        c = lambda a: None if a is None else a.copy()
        return KeyframeStates(self.R_nb.copy(), self.pos_n.copy(), self.vel_n.copy(), self.accel_bias_b.copy(),
                              self.gyro_bias_b.copy(), c(self.mag_bias_b), c(self.gnss_z_n))


@dataclass(frozen=True, eq=False)
class MagBlocks:
    """Magnetometer samples averaged per keyframe (in the keyframe's body frame): m̄ = Rᵀh + M d + noise."""

    keyframe: np.ndarray   # (Q,) keyframe index of each block
    mean_b_uT: np.ndarray  # (Q, 3)
    M: np.ndarray          # (Q, 3, 3) mean rotation from the keyframe body frame to the sample body frames
    count: np.ndarray      # (Q,)
    cell: np.ndarray       # (Q,) disturbance grid cell


class GraphModel:
    """Measurement models of one run: keyframes, preintegration parameters, GNSS, magnetometer, static phases."""

    def __init__(self, run: Run, settings: GraphSettings, initial: InitialState, static_mask: np.ndarray | None):
        self.run = run
        self.s = settings
        self.initial = initial
        self.frame = run.frame
        self.imu = run.imu_b
        self.arm_b = np.asarray(run.lever_arm_b_m, float)
        self.gnss = run.gnss
        self.gnss_pos_n = run.gnss_pos_n
        t0 = float(self.imu.t_s[initial.index])
        self.kf: Keyframes = build_keyframes(self.imu, self.gnss.t_s, settings.keyframe_interval_s, (t0,))
        K = len(self.kf)
        if K < 2:
            raise SolverError("the IMU record is too short for two keyframes")
        self.k_align = int(np.searchsorted(self.kf.t_s, t0))
        self.kf_of_fix = self.kf.keyframe_of_gnss(len(self.gnss))
        self.interval_of_piece = interval_of_piece(self.kf)

        # Bias processes from the sensor profile.
        m = run.imu_model
        self.accel_nd, self.gyro_nd = (_vec3(x) for x in m.effective_noise_density())
        self.accel_bias_sigma = _vec3(m.accel_bias_sigma)
        self.accel_bias_tau = _vec3(m.accel_bias_tau_s)
        self.gyro_bias_sigma = _vec3(m.gyro_bias_sigma)
        self.gyro_bias_tau = _vec3(m.gyro_bias_tau_s)
        tot_a, tot_g = (_vec3(x) for x in m.total_bias_sigma())
        self._bias_floor = 1e-6 * np.concatenate([tot_a, tot_g]) + 1e-12
        self.bias_mean = np.concatenate([initial.accel_bias_b, initial.gyro_bias_b])

        self._rate_centres = self.imu.t_s - 0.5 * self.imu.dt_s
        self._piece_f = self.imu.specific_force_b[self.kf.piece_sample]
        self._piece_w = self.imu.angular_rate_b[self.kf.piece_sample]
        self._piece_dt = self.kf.piece_dt.tolist()
        self._init_imu_noise()

        # Gravity per interval at the approximate position (GNSS track; the alignment position without it).
        self.approx_pos_n = self._approx_positions()
        mid = 0.5 * (self.approx_pos_n[:-1] + self.approx_pos_n[1:])
        if settings.local_gravity:
            self.gravity_n = self.frame.gravity_n(mid)
        else:
            self.gravity_n = np.broadcast_to(self.frame.gravity0_n, (K - 1, 3)).copy()
        self.omega_ie_n = self.frame.earth_rate_n if settings.earth_rate else np.zeros(3)

        self._init_gnss()
        self._init_static(static_mask)
        self._init_mag()

    # ---- preparation -----------------------------------------------------------------------------------
    def _init_imu_noise(self) -> None:
        """Noise densities of each keyframe interval's preintegration (``_acc_var``, ``_gyr_var``: (K-1, 3)).

        White noise from the profile; the band-limited ski vibration by ``vibration_model`` — ``bounded``
        (default): it shakes velocity and attitude by a stationary σ_V but its increments telescope, so it
        stays out of the IMU factors and σ_V is added to the output covariance; ``band_limited``: its exact
        variance over each interval as independent per-interval noise; ``white``: effective_noise_density —
        and the unestimated scale-factor errors s·(x − x̄) as white noise with their variance over a
        correlation time T_c, density² = (σ_s |x − x̄|)² T_c (the mean x̄ — gravity, for the accelerometer —
        makes a constant error the bias takes up), so neither depends on the keyframe spacing.
        """
        m, s, kf = self.run.imu_model, self.s, self.kf
        K = len(kf)
        dt_int = np.diff(kf.t_s)
        self.vib_sigma_v = np.zeros(3)
        self.vib_sigma_theta = np.zeros(3)
        self.accel_white_nd = _vec3(m.accel_noise_density)
        self.gyro_white_nd = _vec3(m.gyro_noise_density)
        acc = np.broadcast_to(self.accel_white_nd**2, (K - 1, 3)).copy()
        gyr = np.broadcast_to(self.gyro_white_nd**2, (K - 1, 3)).copy()
        if s.vibration_model == "bounded":
            va, vg = m.vibration_increment_sigma(np.array([10.0]))     # √2 σ_V for intervals ≫ 1/f_low
            self.vib_sigma_v = np.full(3, va[0] / np.sqrt(2.0))
            self.vib_sigma_theta = np.full(3, vg[0] / np.sqrt(2.0))
        elif s.vibration_model == "band_limited":
            va, vg = m.vibration_increment_sigma(dt_int)
            acc += (va**2 / dt_int)[:, None]
            gyr += (vg**2 / dt_int)[:, None]
        else:
            self.accel_white_nd, self.gyro_white_nd = self.accel_nd, self.gyro_nd
            acc[:] = self.accel_nd**2
            gyr[:] = self.gyro_nd**2
        if s.scale_factor_noise:
            starts = kf.piece_start[:-1]
            for raw, var, sf in ((self._piece_f, acc, m.accel_scale_factor_sigma),
                                 (self._piece_w, gyr, m.gyro_scale_factor_sigma)):
                dev2 = (raw - np.average(raw, axis=0, weights=kf.piece_dt)) ** 2 * kf.piece_dt[:, None]
                var += sf**2 * s.scale_factor_correlation_s * np.add.reduceat(dev2, starts, axis=0) / dt_int[:, None]
        self._acc_var, self._gyr_var = acc, gyr
        self._int_cov = np.eye(3) * max(s.integration_sigma, 1e-9) ** 2

    def _approx_positions(self) -> np.ndarray:
        t = self.kf.t_s
        if len(self.gnss) >= 2:
            g = self.gnss_pos_n
            return np.stack([np.interp(t, self.gnss.t_s, g[:, a]) for a in range(3)], axis=1)
        return np.broadcast_to(self.initial.pos_n, (len(t), 3)).copy()

    def _init_gnss(self) -> None:
        s, gm = self.s, self.run.gnss_model
        scale = gm.sigma_scale
        sig = self.gnss.sigma_pos_n * scale
        self.fix_sigma_total = sig
        self.gm_sigma = np.array([gm.pos_sigma_h_m, gm.pos_sigma_h_m, gm.pos_sigma_v_m]) * scale
        white_model = np.array([gm.pos_white_h_m, gm.pos_white_h_m, gm.pos_white_v_m]) * scale
        # The fix sigma is the correlated and the white part together; the white part is what is left over.
        white = np.sqrt(np.maximum(sig**2 - self.gm_sigma**2, white_model**2))
        self.fix_sigma_white = np.maximum(white, 1e-3)
        self.gm_tau = float(gm.pos_tau_s)
        self.use_gm = s.gnss_pos_error == "gauss_markov" and np.all(self.gm_sigma > 0) and np.isfinite(self.gm_tau)
        hv = self.gnss.has_velocity if (s.use_gnss_velocity and self.gnss.vel_n is not None) else np.zeros(len(self.gnss), bool)
        self.fix_has_vel = hv
        self.fix_vel_sigma = None if self.gnss.sigma_vel_n is None else self.gnss.sigma_vel_n * scale
        self.used_fixes = np.flatnonzero(self.kf_of_fix >= 0)

    def _init_static(self, static_mask) -> None:
        K = len(self.kf)
        self.static_kf = np.zeros(K, bool)
        self.static_interval = np.zeros(K - 1, bool)
        if static_mask is None or not self.s.zupt:
            return
        mask = np.asarray(static_mask, bool)
        self.static_kf = mask[self.kf.sample_index]
        moving_piece = ~mask[self.kf.piece_sample]
        moving_interval = np.zeros(K - 1, bool)
        np.logical_or.at(moving_interval, self.interval_of_piece, moving_piece)
        self.static_interval = ~moving_interval & self.static_kf[:-1] & self.static_kf[1:]

    def _init_mag(self) -> None:
        run, s = self.run, self.s
        self.mag_blocks_possible = False
        self.mag_estimate_bias = False
        self.n_mag_cells = 0
        self.mag_reason = ""
        mag = run.mag_b
        if not s.use_magnetometer or mag is None or run.mag_model is None:
            self.mag_reason = "off" if not s.use_magnetometer else "no magnetometer"
            return
        if run.date is None:
            self.mag_reason = "no date for the reference field"
            return
        f = self.frame
        self.h_n = reference_field_n_uT(f.lat0_deg, f.lon0_deg, f.h0_m, run.date)
        self.mag_noise = float(run.mag_model.noise_sigma_uT)
        self.mag_res_sigma = float(run.mag_model.residual_bias_sigma_uT)
        self.mag_res_tau = float(run.mag_model.residual_bias_tau_s)
        self.mag_estimate_bias = s.mag_bias == "estimate" and self.mag_res_sigma > 0
        tk = self.kf.t_s
        t = mag.t_s
        ok = (t > tk[0]) & (t <= tk[-1])
        self._mag_t = t[ok]
        self._mag_b = mag.field_b_uT[ok]
        # the piece containing each sample and its keyframe interval
        self._mag_piece = np.searchsorted(self.kf.piece_end_t_s, self._mag_t, side="left")
        self._mag_interval = self.interval_of_piece[self._mag_piece]
        self.n_mag_cells = int((tk[-1] - tk[0]) // s.mag_bias_interval_s) + 1
        self.mag_blocks_possible = self._mag_t.size > 0

    def mag_average(self, motion: PieceMotion, R_nb_kf: np.ndarray) -> MagBlocks | None:
        """Average the magnetometer samples per keyframe interval, rotated into the keyframe body frame, for
        the intervals that ``motion`` covers.

        The body turns relative to n by C(τ) = Exp(−R_kᵀ ω_ie τ) ΔR(τ), ΔR the gyro (inertial) rotation, so
        the keyframe attitude estimates ``R_nb_kf`` (K, 3, 3) enter only through the Earth-rate term.
        """
        if not self.mag_blocks_possible:
            return None
        a, b = motion.offset, motion.offset + len(motion.tau_s)
        sel = (self._mag_piece >= a) & (self._mag_piece < b)
        if not sel.any():
            return None
        p = self._mag_piece[sel]
        iv = self._mag_interval[sel]
        t = self._mag_t[sel]
        q = p - a
        tau0 = motion.tau_s[q] - self.kf.piece_dt[p]             # piece begin, from the interval start
        dt_in = t - (self.kf.piece_end_t_s[p] - self.kf.piece_dt[p])
        Rs = motion.dR_start[q] @ exp_so3(motion.w_b[q] * dt_in[:, None])
        w_ie_b = np.einsum("qji,j->qi", R_nb_kf[iv], self.omega_ie_n)
        Rs = exp_so3(-w_ie_b * (tau0 + dt_in)[:, None]) @ Rs
        rotated = np.einsum("qij,qj->qi", Rs, self._mag_b[sel])
        kfi, inv, count = np.unique(iv, return_inverse=True, return_counts=True)
        mean = np.zeros((kfi.size, 3))
        Msum = np.zeros((kfi.size, 3, 3))
        np.add.at(mean, inv, rotated)
        np.add.at(Msum, inv, Rs)
        mean /= count[:, None]
        Msum /= count[:, None, None]
        cell = ((self.kf.t_s[kfi] - self.kf.t_s[0]) // self.s.mag_bias_interval_s).astype(np.int64)
        return MagBlocks(keyframe=kfi, mean_b_uT=mean, M=Msum, count=count, cell=np.minimum(cell, self.n_mag_cells - 1))

    # ---- IMU -------------------------------------------------------------------------------------------
    def preint_params(self, i: int) -> gtsam.PreintegrationParams:
        """Parameters of interval i (keyframe i to i+1)."""
        p = gtsam.PreintegrationParams(self.gravity_n[i])
        p.setAccelerometerCovariance(np.diag(self._acc_var[i]))
        p.setGyroscopeCovariance(np.diag(self._gyr_var[i]))
        p.setIntegrationCovariance(self._int_cov)
        if self.s.earth_rate:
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
        if self.s.bias_model == "random_walk":
            q = np.concatenate([random_walk_density(self.accel_bias_sigma, self.accel_bias_tau),
                                random_walk_density(self.gyro_bias_sigma, self.gyro_bias_tau)])
            sig = np.maximum(q * np.sqrt(dt), self._bias_floor)
            out.append(gtsam.BetweenFactorConstantBias(B(i), B(i + 1), gtsam.imuBias.ConstantBias(), diagonal(sig)))
        else:
            phi_a, sw_a = gauss_markov_discrete(self.accel_bias_sigma, self.accel_bias_tau, dt)
            phi_g, sw_g = gauss_markov_discrete(self.gyro_bias_sigma, self.gyro_bias_tau, dt)
            phi = np.concatenate([phi_a, phi_g])
            sig = np.maximum(np.concatenate([sw_a, sw_g]), self._bias_floor)
            # b_j - φ b_i = (1 - φ) μ + w, linear in the zero-linearized biases
            out.append(linear_factor([(B(i), -np.diag(phi)), (B(i + 1), np.eye(6))], (1.0 - phi) * self.bias_mean,
                                     sig, self._zero_bias_linpoint(i)))
        if self.static_interval[i]:
            out.extend(self._zero_rotation(i, dt))
        return out

    def _zero_bias_linpoint(self, i: int) -> gtsam.Values:
        v = gtsam.Values()
        v.insert(B(i), gtsam.imuBias.ConstantBias())
        v.insert(B(i + 1), gtsam.imuBias.ConstantBias())
        return v

    def _zero_rotation(self, i: int, dt: float) -> list:
        sr = np.radians(self.s.zero_rotation_sigma_dps) * np.sqrt(dt)
        st = self.s.zupt_sigma_mps * dt + 1e-4
        return [gtsam.BetweenFactorPose3(X(i), X(i + 1), gtsam.Pose3(), diagonal([sr] * 3 + [st] * 3))]

    # ---- priors ----------------------------------------------------------------------------------------
    def prior_factors(self) -> list:
        """The alignment as a prior at its keyframe.

        With the alignment's full 15x15 covariance (tilt correlated with the horizontal accelerometer bias in a
        static alignment) it is one linear factor on (X, V, B) around the alignment state: its error is the
        whitened local coordinates, exactly what a PriorFactor with that covariance computes. Otherwise three
        separate priors from cov_nav0 and sigma_bias0.
        """
        ini, k = self.initial, self.k_align
        R = ini.R_nb
        pose0 = gtsam.Pose3(gtsam.Rot3(R), ini.pos_n)
        bias0 = gtsam.imuBias.ConstantBias(ini.accel_bias_b, ini.gyro_bias_b)
        # nav errors (δp_n, δv_n, φ_n, δb) = T (θ_b, δp_b, δv_n, δb): see output.gtsam_to_nav
        T = np.zeros((15, 15))
        T[0:3, 3:6] = R
        T[3:6, 6:9] = np.eye(3)
        T[6:9, 0:3] = R
        T[9:15, 9:15] = np.eye(6)
        if ini.cov0 is not None:
            C = ini.cov0.copy()
            C[9:15, 9:15] += np.diag(self._bias_floor**2)
            Ti = T.T                    # T is orthogonal
            cov_g = Ti @ C @ Ti.T
            cov_g = 0.5 * (cov_g + cov_g.T)
            lam, U = np.linalg.eigh(cov_g)
            lam = np.maximum(lam, 1e-18 + 1e-12 * lam.max())
            W = (U / np.sqrt(lam)).T      # W cov_g Wᵀ = I
            lin = gtsam.Values()
            lin.insert(X(k), pose0)
            lin.insert(V(k), ini.vel_n)
            lin.insert(B(k), bias0)
            return [linear_factor([(X(k), W[:, 0:6]), (V(k), W[:, 6:9]), (B(k), W[:, 9:15])], np.zeros(15),
                                  np.ones(15), lin)]
        C = ini.cov_nav0
        Tp = T[:9, :9].T                  # (δp, δv, φ) -> (θ_b, δp_b, δv)
        cov9 = Tp @ C @ Tp.T
        return [gtsam.PriorFactorPose3(X(k), pose0, gaussian(cov9[0:6, 0:6])),
                gtsam.PriorFactorVector(V(k), ini.vel_n, gaussian(cov9[6:9, 6:9])),
                gtsam.PriorFactorConstantBias(B(k), bias0, diagonal(np.maximum(ini.sigma_bias0, self._bias_floor)))]

    # ---- GNSS ------------------------------------------------------------------------------------------
    def gnss_pos_factors(self, i: int, prev: int | None) -> tuple[list, list[tuple[int, object]]]:
        """Factors and new (key, value) pairs of fix i; ``prev`` is the previous fix of the error chain, or None
        to start a new chain (first fix, or the previous one is no longer in the graph)."""
        k = int(self.kf_of_fix[i])
        g = self.gnss_pos_n[i]
        rs = self.s.robust_gnss_pos
        if not self.use_gm:
            return [gtsam.GPSFactorArm(X(k), g, self.arm_b, robust(diagonal(self.fix_sigma_total[i]), rs))], []
        out = [gtsam.PriorFactorPoint3(L(i), self.arm_b, diagonal([_ARM_PRIOR_SIGMA_M] * 3)),
               gtsam.ReferenceFrameFactorPoint3Pose3(L(i), X(k), Z(i), robust(diagonal(self.fix_sigma_white[i]), rs))]
        if prev is None:
            out.append(gtsam.PriorFactorPoint3(Z(i), g, diagonal(self.gm_sigma)))
        else:
            dt = float(self.gnss.t_s[i] - self.gnss.t_s[prev])
            phi, sw = gauss_markov_discrete(self.gm_sigma, np.full(3, self.gm_tau), dt)
            rhs = -(g - phi * self.gnss_pos_n[prev])      # e_i - φ e_prev with e = gps - Z
            lin = gtsam.Values()
            lin.insert(Z(i), np.zeros(3))
            lin.insert(Z(prev), np.zeros(3))
            out.append(linear_factor([(Z(i), -np.eye(3)), (Z(prev), np.diag(phi))], rhs, np.maximum(sw, 1e-6), lin))
        return out, [(L(i), self.arm_b.copy()), (Z(i), None)]

    def rate_at(self, t: float) -> np.ndarray:
        """Instantaneous ω_ib at time t: the samples are interval means, so interpolate between their centres
        (at ski-racing angular accelerations the covering sample alone is off by ~0.05 rad/s)."""
        tc, w = self._rate_centres, self.imu.angular_rate_b
        j = int(np.clip(np.searchsorted(tc, t), 1, len(tc) - 1))
        a = float(np.clip((t - tc[j - 1]) / (tc[j] - tc[j - 1]), 0.0, 1.0))
        return (1.0 - a) * w[j - 1] + a * w[j]

    def antenna_rate_term(self, k: int, R_nb: np.ndarray, gyro_bias_b: np.ndarray) -> np.ndarray:
        """R (ω_nb × arm): antenna minus IMU velocity at keyframe k."""
        w = self.rate_at(float(self.kf.t_s[k])) - gyro_bias_b - R_nb.T @ self.omega_ie_n
        return R_nb @ cross3(w, self.arm_b)

    def gnss_vel_factor(self, i: int, R_nb: np.ndarray, gyro_bias_b: np.ndarray):
        if not self.fix_has_vel[i]:
            return None
        k = int(self.kf_of_fix[i])
        v = self.gnss.vel_n[i] - self.antenna_rate_term(k, R_nb, gyro_bias_b)
        return gtsam.PriorFactorVector(V(k), v, robust(diagonal(self.fix_vel_sigma[i]), self.s.robust_gnss_vel))

    # ---- static ----------------------------------------------------------------------------------------
    def zupt_factor(self, k: int):
        if not self.static_kf[k]:
            return None
        return gtsam.PriorFactorVector(V(k), np.zeros(3), diagonal([self.s.zupt_sigma_mps] * 3))

    # ---- magnetometer ----------------------------------------------------------------------------------
    def mag_sigma(self, q: int, blocks: MagBlocks) -> np.ndarray:
        """White noise averaged over the block, with the floor for what the model leaves out; the floor is
        correlated over ``mag_floor_correlation_s``, so shorter blocks are not independent of each other and
        each gets it inflated by sqrt(correlation / block length)."""
        k = int(blocks.keyframe[q])
        span = float(self.kf.t_s[min(k + 1, len(self.kf) - 1)] - self.kf.t_s[k])
        floor = self.s.mag_sigma_floor_uT * np.sqrt(max(1.0, self.s.mag_floor_correlation_s / max(span, 1e-6)))
        s = np.hypot(self.mag_noise / np.sqrt(blocks.count[q]), floor)
        if not self.mag_estimate_bias:
            s = np.hypot(s, self.mag_res_sigma)
        return np.full(3, s)

    def mag_factor(self, q: int, blocks: MagBlocks, R_nb: np.ndarray, d_b: np.ndarray, weight: float = 1.0):
        """Factor of magnetometer block q linearized at attitude ``R_nb`` (and disturbance ``d_b``)."""
        k = int(blocks.keyframe[q])
        sig = self.mag_sigma(q, blocks)
        if not self.mag_estimate_bias:
            h = float(np.linalg.norm(self.h_n))
            return gtsam.MagPoseFactorPose3(X(k), blocks.mean_b_uT[q], h, self.h_n / h, np.zeros(3),
                                            robust(diagonal(sig), self.s.robust_mag))
        j = int(blocks.cell[q])
        hb = R_nb.T @ self.h_n
        # e(δθ, δd) = Exp(-δθ)Rᵀh + M(d + δd) - m̄ ≈ [Rᵀh]× δθ + M δd - (m̄ - Rᵀh - M d)
        A_x = np.zeros((3, 6))
        A_x[:, 0:3] = skew(hb)
        rhs = blocks.mean_b_uT[q] - hb - blocks.M[q] @ d_b
        lin = gtsam.Values()
        lin.insert(X(k), gtsam.Pose3(gtsam.Rot3(R_nb), np.zeros(3)))
        lin.insert(D(j), np.asarray(d_b, float))
        return linear_factor([(X(k), A_x), (D(j), blocks.M[q])], rhs, sig / np.sqrt(max(weight, 1e-6)), lin)

    def mag_residual(self, q: int, blocks: MagBlocks, R_nb: np.ndarray, d_b: np.ndarray) -> np.ndarray:
        """m̄ − (Rᵀh + M d) of block q."""
        return blocks.mean_b_uT[q] - R_nb.T @ self.h_n - blocks.M[q] @ d_b

    def mag_distance(self, q: int, blocks: MagBlocks, R_nb: np.ndarray, d_b: np.ndarray) -> float:
        """Mahalanobis distance of block q's residual at (R_nb, d_b)."""
        return float(np.linalg.norm(self.mag_residual(q, blocks, R_nb, d_b) / self.mag_sigma(q, blocks)))

    def mag_weight(self, q: int, blocks: MagBlocks, R_nb: np.ndarray, d_b: np.ndarray) -> float:
        """IRLS weight of the robust kernel; 0 beyond ``mag_gate_sigma``."""
        dist = self.mag_distance(q, blocks, R_nb, d_b)
        if dist > self.s.mag_gate_sigma:
            return 0.0
        return float(robust_weight(dist, self.s.robust_mag))

    def mag_gate(self, blocks: MagBlocks, d_cells: np.ndarray | None) -> np.ndarray:
        """(Q,) bool: the block's field magnitude |m̄ − M d| is within ``mag_norm_gate_uT`` of |h_n|.

        The magnitude does not depend on the attitude, so local anomalies (lifts, pylons) are found before
        any estimate exists; the neighbours of a rejected block go too (the anomaly's tails).
        """
        d = np.zeros((len(blocks.keyframe), 3)) if d_cells is None else d_cells[blocks.cell]
        m = blocks.mean_b_uT - np.einsum("qij,qj->qi", blocks.M, d)
        bad = np.abs(np.linalg.norm(m, axis=1) - np.linalg.norm(self.h_n)) > self.s.mag_norm_gate_uT
        near = bad.copy()
        adjacent = np.diff(blocks.keyframe) == 1
        near[1:] |= bad[:-1] & adjacent
        near[:-1] |= bad[1:] & adjacent
        return ~near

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
                                        self.s.mag_bias_interval_s)
        lin = gtsam.Values()
        lin.insert(D(j - 1), np.zeros(3))
        lin.insert(D(j), np.zeros(3))
        return [linear_factor([(D(j - 1), -np.diag(phi)), (D(j), np.eye(3))], np.zeros(3), np.maximum(sw, 1e-9), lin)]


__all__ = ["GraphModel", "InitialState", "KeyframeStates", "MagBlocks"]
