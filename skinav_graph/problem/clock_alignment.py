"""Coarse clock alignment of separate loggers: the IMU–GNSS offset over seconds to hours, and the logger's drift.

An IMU logger on its own clock (an Xsens export without valid UTC, a microcontroller counting milliseconds since
power-on) and a GNSS receiver on GPS time disagree by seconds to hours, and the logger's crystal drifts by
20–100 ppm (0.07–0.36 s an hour). The fine estimate of :mod:`skinav_graph.models.timing` is a first-order model of
a few tens of milliseconds; this module brings the stamps within its reach, from the motion both sensors see:

* the GNSS course changes — the course ψ = atan2(v_E, v_N) of consecutive fixes moving faster than
  ``min_speed_mps``, its change Δψ over each epoch interval (the receiver's view of the turn rate, integrated);
* the IMU's turn rate about its apparent vertical, r = ω_b · u_b with u_b = −f̄_b/|f̄_b| the direction of the
  specific force averaged over ``BIN_S``. A skier balances so that the specific force runs along the body
  (lean) axis; u is tilted from the vertical by the lean φ about the direction of travel, so ω·u = ψ̇ cos φ — the
  turn rate with its sign, whatever the attitude and the mounting. Attitude-free, no solver needed.

The offset δ (the IMU stamp minus GPS time, the IMU late by δ) is found coarse to fine:

1. *Envelope*: |r| and |ψ̇| smoothed over ``ENVELOPE_S``, cross-correlated by FFT over the whole search
   range on a ``COARSE_BIN_S`` grid — where the motion is, tolerant to seconds of drift over a day.
2. *Turns*: the signed rates cross-correlated in each stretch of motion (a run of a day) within
   ±(``TURN_SEARCH_S`` + 300 ppm of its distance from the envelope's centre) of the envelope's offset. The
   score is normalised by the GNSS course energy of the stretch and the IMU's turn energy over it (≤ 1; a
   placement that explains only part of the turns, or puts IMU turns where the GNSS goes straight, scores less).
3. *Least squares* around that peak: Δψ_k = s ∫ r dτ over the epoch interval moved by δ (s ≈ cos φ), δ on a
   millisecond grid, its σ from the curvature of the residual sum of squares.

Every stage checks itself: too little motion (less than ``min_turning_deg`` of course change above the minimum
speed), a best correlation below ``min_correlation``, or a second placement whose correlation reaches
``ambiguity_ratio`` of the best (periodic turns; two similar runs) stop with :class:`ClockAlignmentError`, one
line naming the candidates and what to configure — never a guess.

Where the aligned stretches of motion span ``drift_min_span_s`` (a day of runs), the offsets of the stretches
are fitted by a line δ(t) = offset + drift·t (t the GPS run time; stretches more than max(5σ, 50 ms) off the line
are left out and reported); a shorter record is aligned as one stretch with one offset. The logger's stamps
τ = (1 + drift) t + offset then go back to GPS time by :meth:`ClockAlignment.gps_time`.

No barometer input exists in the data model; a logged barometric height would be matched against the GNSS
height the same way (envelope then least squares) — not implemented.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ..core.errors import ConfigError, InputFileError
from ..data.samples import GnssFixes, ImuSamples, Run
from ..models.timing import CoarseClockSettings, TimeOffsetSettings
from ..nav.earth import LocalFrame
from ..sensors.screening import ScreeningSettings, screen_gnss

BIN_S = 0.02               # IMU turn-rate bins: fine enough for the least squares (millisecond offsets)
COARSE_BIN_S = 0.1         # the correlation grid
ENVELOPE_S = 5.0           # smoothing of |rate| for the whole-range search
TURN_SEARCH_S = 4.0        # the signed-rate search around the envelope's offset
DRIFT_ALLOWANCE = 3e-4     # the signed-rate search widens by this (300 ppm) of the distance from the centre
STRETCH_GAP_S = 30.0       # stretches of motion are separated by at least this without GNSS course
STRETCH_MAX_S = 600.0      # a longer continuous stretch is cut (a drive): the drift needs several
STRETCH_MIN_TURN_RAD = math.pi
STRETCH_MIN_INTERVALS = 10
MODEL_SIGMA_S = 0.1        # the body's heading is not the path's course: a skier's antenna course leads by
                           # ~ 30–50 ms (lever arm), a walker's head and hands turn 0.1–0.4 s before the path
ACCEL_SEARCH_S = 0.6       # the acceleration's least squares around the turns' offset
ACCEL_MODEL_SIGMA_S = 0.01  # what the IMU's vertical (±2°) and the bins leave in the acceleration's offset
KEY = "model.time_offset.coarse"


class ClockAlignmentError(ConfigError):
    """The clocks could not be aligned from the data: too little motion, or an ambiguous alignment. Names the
    candidates (``candidates``: (offset s, correlation) pairs) and the keys to set."""

    def __init__(self, message: str, *, key_path: str = KEY, candidates: tuple = (), file=None):
        super().__init__(message, key_path=key_path, file=file)
        self.candidates = tuple(candidates)


# ---- the signals ----------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ImuTurnSignal:
    """The IMU's turn rate about its apparent vertical in ``BIN_S`` bins of its own clock: bin b covers
    [(first_bin + b)·bin_s, (first_bin + b + 1)·bin_s); NaN where the bin holds no sample."""

    bin_s: float
    first_bin: int
    turn_rate: np.ndarray      # rad/s
    force_i: np.ndarray | None = None   # (n, 3) the antenna's specific force in the gyro-carried frame i, m/s²
    down_i: np.ndarray | None = None    # (n, 3) the vertical (down) in frame i
    lead_s: float = 0.0        # the samples' content lies this much before their stamps (interval-end: dt/2)

    def __len__(self) -> int:
        return len(self.turn_rate)

    @property
    def span_s(self) -> tuple[float, float]:
        return self.first_bin * self.bin_s, (self.first_bin + len(self)) * self.bin_s

    def edges(self) -> np.ndarray:
        """Bin edges on the IMU clock, at the time the bins' content stands for."""
        return (self.first_bin + np.arange(len(self) + 1)) * self.bin_s - self.lead_s

    def cumulative(self) -> tuple[np.ndarray, np.ndarray]:
        """(bin edges on the IMU clock, ∫ r dτ at them); empty bins count as no turn."""
        return self.edges(), np.concatenate([[0.0], np.cumsum(np.nan_to_num(self.turn_rate) * self.bin_s)])

    def double_integral(self) -> tuple[np.ndarray, np.ndarray]:
        """(bin edges, ∫∫ f_i at them (n + 1, 3)): its second divided difference over three epochs is the mean
        specific force over them with the same weights as the second difference of the positions."""
        f = np.nan_to_num(self.force_i) * self.bin_s
        F = np.vstack([np.zeros((1, 3)), np.cumsum(f, axis=0)])          # ∫ f at the edges
        # ∫ F: trapezoid per bin (F linear within a bin)
        F2 = np.vstack([np.zeros((1, 3)), np.cumsum(0.5 * (F[1:] + F[:-1]) * self.bin_s, axis=0)])
        return self.edges(), F2

    def smoothed(self, width_s: float) -> "ImuTurnSignal":
        """The rate averaged over a centred window of ``width_s`` (empty bins left out)."""
        k = max(1, int(round(width_s / self.bin_s)))
        have = np.isfinite(self.turn_rate)
        c = np.concatenate([[0.0], np.cumsum(np.where(have, self.turn_rate, 0.0))])
        m = np.concatenate([[0], np.cumsum(have)])
        n = len(self)
        lo = np.clip(np.arange(n) - k // 2, 0, n)
        hi = np.clip(lo + k, 0, n)
        with np.errstate(invalid="ignore", divide="ignore"):
            r = (c[hi] - c[lo]) / (m[hi] - m[lo])
        r[~have] = np.nan
        return dataclasses.replace(self, turn_rate=r)

    def coarse(self, bin_s: float = COARSE_BIN_S) -> tuple[int, np.ndarray]:
        """(first bin, mean rate per bin) on a grid of ``bin_s`` (a whole multiple of :attr:`bin_s`)."""
        k = max(1, int(round(bin_s / self.bin_s)))
        b0 = self.first_bin // k
        pad_front = self.first_bin - b0 * k
        x = np.concatenate([np.full(pad_front, np.nan), self.turn_rate])
        x = np.concatenate([x, np.full((-len(x)) % k, np.nan)]).reshape(-1, k)
        cnt = np.isfinite(x).sum(axis=1)
        with np.errstate(invalid="ignore"):
            mean = np.where(cnt > 0, np.nansum(x, axis=1) / np.maximum(cnt, 1), 0.0)
        return b0, mean


class TurnSignalAccumulator:
    """Builds an :class:`ImuTurnSignal` from IMU samples given in time-ordered batches (a day streamed from its
    file): per-bin sums of specific force and angular rate, the turn rate formed at the end
    (:func:`heading_rate`). ``R_body_imu`` turns sensor axes into the body frame (forward-right-down)."""

    def __init__(self, bin_s: float = BIN_S, R_body_imu: np.ndarray | None = None,
                 lever_arm_b_m: np.ndarray | None = None, interval_end: bool = True):
        self.bin_s = bin_s
        self.R = None if R_body_imu is None or np.array_equal(R_body_imu, np.eye(3)) else np.asarray(R_body_imu)
        self.arm = np.zeros(3) if lever_arm_b_m is None else np.asarray(lever_arm_b_m, float)
        self.interval_end = interval_end
        self.dt: list[float] = []
        self.parts: list[tuple[int, np.ndarray]] = []

    def add(self, t_s: np.ndarray, specific_force: np.ndarray, angular_rate: np.ndarray) -> None:
        t = np.asarray(t_s, float)
        if not len(t):
            return
        if self.R is not None:
            specific_force, angular_rate = specific_force @ self.R.T, angular_rate @ self.R.T
        if len(t) > 1:
            self.dt.append(float(np.median(np.diff(t))))
        b = np.floor(t / self.bin_s).astype(np.int64)
        b0 = int(b[0])
        n = int(b[-1]) - b0 + 1
        idx = b - b0
        sums = np.zeros((n, 7))
        sums[:, 6] = np.bincount(idx, minlength=n)
        for j in range(3):
            sums[:, j] = np.bincount(idx, specific_force[:, j], minlength=n)
            sums[:, 3 + j] = np.bincount(idx, angular_rate[:, j], minlength=n)
        self.parts.append((b0, sums))

    def result(self) -> ImuTurnSignal:
        if not self.parts:
            raise ClockAlignmentError("no IMU samples to align the clocks with", key_path="inputs.imu")
        b0 = min(p[0] for p in self.parts)
        b1 = max(p[0] + len(p[1]) for p in self.parts)
        sums = np.zeros((b1 - b0, 7))
        for b, s in self.parts:
            sums[b - b0:b - b0 + len(s)] += s
        cnt = sums[:, 6]
        with np.errstate(invalid="ignore", divide="ignore"):
            f = sums[:, 0:3] / cnt[:, None]
            w = np.where(cnt[:, None] > 0, sums[:, 3:6] / np.maximum(cnt, 1)[:, None], 0.0)
        r, f_i, down = body_signals(f, w, self.bin_s, self.arm)
        r[cnt == 0] = np.nan
        f_i[cnt == 0] = np.nan
        lead = 0.5 * float(np.median(self.dt)) if self.dt and self.interval_end else 0.0
        return ImuTurnSignal(self.bin_s, b0, r, f_i, down, lead)


def _prefix_products(R: np.ndarray) -> np.ndarray:
    """R_0 R_1 … R_i for every i (Hillis–Steele scan: log₂ n vectorised steps instead of n Python ones)."""
    P = R.copy()
    k = 1
    while k < len(P):
        P[k:] = np.einsum("nij,njk->nik", P[:-k], P[k:])
        k *= 2
    return P


def heading_rate(f_b: np.ndarray, w_b: np.ndarray, bin_s: float, vertical_s: float = 10.0) -> np.ndarray:
    """The turn rate of :func:`body_signals` alone."""
    return body_signals(f_b, w_b, bin_s, np.zeros(3), vertical_s)[0]


def body_signals(f_b: np.ndarray, w_b: np.ndarray, bin_s: float, lever_arm_b_m: np.ndarray,
                 vertical_s: float = 10.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rate of the azimuth of the body's forward axis about the vertical (n,) rad/s, clockwise from above as the
    GNSS course; the antenna's specific force in frame i (n, 3); the vertical (down) in frame i (n, 3)) from bin
    means of specific force ``f_b`` (NaN: no sample) and angular rate ``w_b``, body axes.

    The body is turned by the gyro alone into one frame i (bin-level strapdown: exp(ω Δ) chained; the gyro's
    bias only turns frame i slowly); the vertical in frame i is the mean specific force over ``vertical_s`` —
    the centripetal accelerations of the turns average out. The azimuth of the forward axis projected on the
    horizontal is the Euler heading whatever the roll and pitch (x_b = R_z(ψ) R_y(θ) e₁), so its rate is the
    heading rate ψ̇ — not the vertical component of ω, which holds the roll rate times sin θ (a tucked
    downhill skier: θ ≈ −50°, roll changing with every turn), a quarter-turn phase error."""
    n = len(f_b)
    rot = np.asarray(w_b, float) * bin_s
    angle = np.linalg.norm(rot, axis=1)
    K = np.zeros((n, 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -rot[:, 2], rot[:, 1], -rot[:, 0]
    K = K - np.swapaxes(K, 1, 2)
    with np.errstate(invalid="ignore", divide="ignore"):
        a = np.where(angle > 1e-12, np.sin(angle) / angle, 1.0)
        b = np.where(angle > 1e-12, (1.0 - np.cos(angle)) / angle**2, 0.5)
    R = np.eye(3)[None] + a[:, None, None] * K + b[:, None, None] * (K @ K)
    P = _prefix_products(R)
    f_i = np.einsum("nij,nj->ni", P, f_b)
    have = np.isfinite(f_i).all(axis=1)
    c = np.cumsum(np.where(have[:, None], f_i, 0.0), axis=0)
    c = np.vstack([np.zeros((1, 3)), c])
    k = np.cumsum(have)
    k = np.concatenate([[0], k])
    half = max(1, int(round(0.5 * vertical_s / bin_s)))
    lo = np.clip(np.arange(n) - half, 0, n)
    hi = np.clip(np.arange(n) + half + 1, 0, n)
    mean = (c[hi] - c[lo]) / np.maximum(k[hi] - k[lo], 1)[:, None]
    down = -mean / np.maximum(np.linalg.norm(mean, axis=1, keepdims=True), 1e-12)
    x = P[:, :, 0]
    w_i = np.einsum("nij,nj->ni", P, w_b)
    xdot = np.cross(w_i, x)
    proj = lambda v: v - np.einsum("ni,ni->n", v, down)[:, None] * down
    xp, xdp = proj(x), proj(xdot)
    rate = np.einsum("ni,ni->n", np.cross(xp, xdp), down) / np.maximum(np.einsum("ni,ni->n", xp, xp), 0.05)
    # the antenna's specific force: f + ω̇ × a + ω × (ω × a) (body frame), in frame i
    arm = np.asarray(lever_arm_b_m, float)
    if np.any(arm):
        wdot = np.gradient(np.asarray(w_b, float), bin_s, axis=0)
        f_ant = f_b + np.cross(wdot, arm) + np.cross(w_b, np.cross(w_b, arm))
        f_i = np.einsum("nij,nj->ni", P, f_ant)
    return rate, f_i, down


def imu_turn_signal(imu_b: ImuSamples, bin_s: float = BIN_S, lever_arm_b_m: np.ndarray | None = None
                    ) -> ImuTurnSignal:
    """The signals of ``imu_b`` (body axes: forward-right-down; the antenna at ``lever_arm_b_m``)."""
    acc = TurnSignalAccumulator(bin_s, lever_arm_b_m=lever_arm_b_m)
    acc.add(imu_b.t_s, imu_b.specific_force_b, imu_b.angular_rate_b)
    return acc.result()


@dataclass(frozen=True, eq=False)
class GnssCourse:
    """The GNSS course changes: Δψ over the epoch intervals [t0, t1] (GPS run time) where both fixes move. A course
    from central differences of the positions is that of the mean velocity over ±one epoch: ``smoothing_s`` (the
    span, 0 for the receiver's own velocities) says so, and the IMU's turn rate is smoothed alike."""

    t0_s: np.ndarray
    t1_s: np.ndarray
    dpsi_rad: np.ndarray
    span_s: tuple[float, float]          # the GNSS record (first and last fix)
    epoch_interval_s: float              # median interval between fixes
    smoothing_s: float = 0.0
    source: str = "velocity"             # velocity: the receiver's; position: central differences of the fixes

    def __len__(self) -> int:
        return len(self.t0_s)

    @property
    def turning_rad(self) -> float:
        return float(np.abs(self.dpsi_rad).sum())

    def select(self, mask: np.ndarray) -> "GnssCourse":
        return dataclasses.replace(self, t0_s=self.t0_s[mask], t1_s=self.t1_s[mask], dpsi_rad=self.dpsi_rad[mask])


POSITION_COURSE_MAX_SIGMA_M = 0.5     # auto: fixes this precise give the course by central differences


def gnss_course(gnss: GnssFixes, frame: LocalFrame, min_speed_mps: float, source: str = "auto") -> GnssCourse:
    """The course changes of ``gnss``. ``source``: ``position`` — central differences of the fixes (time-symmetric,
    whatever the receiver does to its velocities: many report them averaged over the epoch or filtered, which
    delays their course); ``velocity`` — the fixes' horizontal velocities (positions where a fix has none);
    ``auto`` — positions when their horizontal σ are at most ``POSITION_COURSE_MAX_SIGMA_M`` (RTK, float),
    else velocities (a phone's metres of position noise). A fix counts where its horizontal speed exceeds
    ``min_speed_mps`` and five times its σ."""
    t = gnss.t_s
    n = len(t)
    pos = gnss.pos_n(frame)
    sig_h = np.sqrt(np.mean(gnss.sigma_pos_n[:, :2] ** 2, axis=1)) if n else np.zeros(0)
    if source == "auto":
        source = "position" if (gnss.vel_n is None or (n and np.median(sig_h) <= POSITION_COURSE_MAX_SIGMA_M)) \
            else "velocity"
    v = np.full((n, 2), np.nan)
    sig = np.full(n, np.nan)
    if source == "velocity" and gnss.vel_n is not None:
        v = gnss.vel_n[:, :2].copy()
        sig = np.sqrt(np.nanmean(gnss.sigma_vel_n[:, :2] ** 2, axis=1)) if n else sig
    missing = ~np.isfinite(v).all(axis=1)
    dt = np.diff(t)
    step = float(np.median(dt)) if len(dt) else 1.0
    if missing.any() and n >= 3:
        span = np.full(n, np.nan)
        span[1:-1] = t[2:] - t[:-2]
        dp = np.full((n, 2), np.nan)
        dp[1:-1] = pos[2:, :2] - pos[:-2, :2]
        ok = missing & np.isfinite(span) & (span < 5.0 * step)
        v[ok] = dp[ok] / span[ok, None]
        sig[ok] = sig_h[ok] * math.sqrt(2.0) / span[ok]
    speed = np.hypot(v[:, 0], v[:, 1])
    moving = np.isfinite(speed) & (speed > min_speed_mps) & ~(np.nan_to_num(sig, nan=0.0) * 5.0 > speed)
    psi = np.arctan2(v[:, 1], v[:, 0])
    ok = moving[1:] & moving[:-1] & (dt > 0) & (dt < 2.5 * step)
    d = (psi[1:] - psi[:-1] + np.pi) % (2.0 * np.pi) - np.pi
    smoothing = 2.0 * step if n and missing.mean() > 0.5 else 0.0
    return GnssCourse(t[:-1][ok], t[1:][ok], d[ok], (float(t[0]), float(t[-1])) if n else (0.0, 0.0), step,
                      smoothing, "position" if smoothing else "velocity")


ACCELERATION_MAX_SIGMA_M = 1.0    # fixes this precise give the acceleration by second differences


@dataclass(frozen=True, eq=False)
class GnssAcceleration:
    """The antenna's specific force from the fixes' second divided differences: at epoch k, the mean of a − g over
    [t_{k−1}, t_{k+1}] weighted by the triangle of the difference (what the IMU's double integral gives over the
    same three epochs). n frame (NED), m/s²."""

    t_s: np.ndarray             # (M, 3) the three epochs of each difference
    force_n: np.ndarray         # (M, 3)

    def __len__(self) -> int:
        return len(self.t_s)

    def select(self, mask: np.ndarray) -> "GnssAcceleration":
        return GnssAcceleration(self.t_s[mask], self.force_n[mask])


def gnss_acceleration(gnss: GnssFixes, frame: LocalFrame, min_speed_mps: float) -> GnssAcceleration | None:
    """The specific force of the fixes (positions only: no velocity time tag to assume), at the epochs where the
    antenna moves faster than ``min_speed_mps`` and the three fixes are evenly spaced; None when the fixes are too
    coarse for it (horizontal σ above ``ACCELERATION_MAX_SIGMA_M``: metres of noise over a second squared)."""
    t = gnss.t_s
    n = len(t)
    if n < 5 or np.median(np.sqrt(np.mean(gnss.sigma_pos_n[:, :2] ** 2, axis=1))) > ACCELERATION_MAX_SIGMA_M:
        return None
    p = gnss.pos_n(frame)
    d0, d1 = t[1:-1] - t[:-2], t[2:] - t[1:-1]
    step = float(np.median(np.diff(t)))
    a = 2.0 * ((p[2:] - p[1:-1]) / d1[:, None] - (p[1:-1] - p[:-2]) / d0[:, None]) / (d0 + d1)[:, None]
    speed = np.linalg.norm(p[2:, :2] - p[:-2, :2], axis=1) / (d0 + d1)
    ok = (d0 > 0) & (d1 > 0) & (d0 < 1.5 * step) & (d1 < 1.5 * step) & (np.abs(d0 - d1) < 0.25 * step) \
        & (speed > min_speed_mps)
    f = a - frame.gravity_n(p[1:-1])
    tt = np.column_stack([t[:-2], t[1:-1], t[2:]])
    return GnssAcceleration(tt[ok], f[ok])


def _second_difference(edges: np.ndarray, F2: np.ndarray, t3: np.ndarray) -> np.ndarray:
    """(M, 3) second divided difference of the double integral at the epochs ``t3`` (M, 3)."""
    v = np.stack([np.stack([np.interp(t3[:, j], edges, F2[:, c]) for c in range(3)], axis=1) for j in range(3)])
    d0, d1 = t3[:, 1] - t3[:, 0], t3[:, 2] - t3[:, 1]
    return 2.0 * ((v[2] - v[1]) / d1[:, None] - (v[1] - v[0]) / d0[:, None]) / (d0 + d1)[:, None]


def _acceleration_least_squares(acc: GnssAcceleration, signal: ImuTurnSignal, centre_s: float, half_width_s: float,
                                step_s: float = 0.005) -> tuple[float, float, float] | None:
    """(offset, σ, correlation) that best fit the antenna's specific force — its horizontal size and its vertical
    part, each with a constant (an accelerometer bias, the gravity model) — of the IMU, carried by the gyro, to
    the fixes' second differences, δ on a grid of ``step_s`` within ``centre_s`` ± ``half_width_s``. None when
    too few epochs are covered. Behaviour-free: no body heading, no velocity time tag."""
    if acc is None or len(acc) < 8 or signal.force_i is None:
        return None
    edges, F2 = signal.double_integral()
    fn = acc.force_n
    gh = np.linalg.norm(fn[:, :2], axis=1)
    gv = fn[:, 2]
    tc = (signal.first_bin + np.arange(len(signal)) + 0.5) * signal.bin_s - signal.lead_s
    deltas = centre_s + np.arange(-half_width_s, half_width_s + step_s / 2, step_s)

    def fit(dl):
        t3 = acc.t_s + dl
        m = (t3[:, 0] >= edges[0]) & (t3[:, 2] <= edges[-1])
        if m.sum() < 8:
            return None
        S = _second_difference(edges, F2, t3[m])
        d = np.stack([np.interp(t3[m, 1], tc, signal.down_i[:, c]) for c in range(3)], axis=1)
        sv = np.einsum("ni,ni->n", S, d)
        sh = np.linalg.norm(S - sv[:, None] * d, axis=1)
        rh, rv = gh[m] - sh, gv[m] - sv
        rh, rv = rh - rh.mean(), rv - rv.mean()
        return m, sh, sv, float(rh @ rh + rv @ rv + 1e4 * (~m).sum())

    ssr = np.full(len(deltas), np.inf)
    for i, dl in enumerate(deltas):
        r = fit(dl)
        if r is not None:
            ssr[i] = r[3]
    i = int(np.argmin(ssr))
    if not np.isfinite(ssr[i]):
        return None
    best, curv = float(deltas[i]), float("nan")
    if 0 < i < len(deltas) - 1 and np.isfinite(ssr[i - 1]) and np.isfinite(ssr[i + 1]):
        a, b, c = ssr[i - 1], ssr[i], ssr[i + 1]
        den = a - 2 * b + c
        if den > 0:
            best = float(deltas[i] + 0.5 * step_s * (a - c) / den)
            curv = den / step_s**2
    if i in (0, len(deltas) - 1):        # at the edge of the window: not a minimum
        return None
    m, sh, sv, ssr_best = fit(best)
    dof = max(2 * int(m.sum()) - 3, 1)
    sigma = math.sqrt(2.0 * (ssr_best / dof) / curv) if np.isfinite(curv) and curv > 0 else step_s
    x = np.concatenate([gh[m] - gh[m].mean(), gv[m] - gv[m].mean()])
    y = np.concatenate([sh - sh.mean(), sv - sv.mean()])
    corr = float(x @ y / math.sqrt(max(float(x @ x) * float(y @ y), 1e-300)))
    return best, float(max(sigma, 1e-4)), corr


# ---- the result -----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Stretch:
    """One stretch of motion aligned on its own: its GPS time span, offset, σ, correlation and fitted gain."""

    t0_s: float
    t1_s: float
    offset_s: float
    sigma_s: float
    correlation: float
    gain: float
    used: bool = True           # in the drift fit
    signal: str = "turns"       # the last stage: turns (heading rate against course) or acceleration

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class ClockAlignment:
    """The IMU logger's clock against GPS time: its stamp τ of GPS run time t is (1 + drift·1e-6) t + offset."""

    offset_s: float
    offset_sigma_s: float
    drift_ppm: float
    drift_sigma_ppm: float          # NaN: not estimated (drift_ppm is then the configured value, 0 by default)
    correlation: float              # of the turn rates at the offset (the stretches' mean)
    envelope_offset_s: float        # stage 1
    runner_up: tuple[float, float] | None   # the best other placement (offset, correlation) of stage 1
    search_s: tuple[float, float]
    stretches: tuple[Stretch, ...]
    turning_deg: float
    source: str = "coarse"          # coarse: found here; day: found on the whole day's recording
    applied: bool = True            # the stamps were corrected by it (not when the fine estimate reaches it alone)
    course: str = "position"        # the GNSS course from the fixes' positions or the receiver's velocities
    note: str = ""

    @property
    def drift_estimated(self) -> bool:
        return bool(np.isfinite(self.drift_sigma_ppm))

    def gps_time(self, stamps_s) -> np.ndarray:
        """GPS run time of IMU stamps: (τ − offset) / (1 + drift·1e-6)."""
        return (np.asarray(stamps_s, float) - self.offset_s) / (1.0 + self.drift_ppm * 1e-6)

    def stamp(self, t_s) -> np.ndarray:
        """The IMU stamp of GPS run time ``t_s``."""
        return (1.0 + self.drift_ppm * 1e-6) * np.asarray(t_s, float) + self.offset_s

    def offset_at(self, t_s: float) -> float:
        """δ(t) = τ − t at GPS run time ``t_s``."""
        return float(self.offset_s + self.drift_ppm * 1e-6 * t_s)

    def describe(self) -> str:
        drift = (f", drift {self.drift_ppm:+.1f} ± {self.drift_sigma_ppm:.1f} ppm" if self.drift_estimated else
                 (f", drift {self.drift_ppm:+.1f} ppm (configured)" if self.drift_ppm else ""))
        signals = sorted({s.signal for s in self.stretches})
        text = (f"IMU clock {self.offset_s:+.3f} ± {self.offset_sigma_s:.3f} s against GPS time{drift} "
                f"(correlation {self.correlation:.2f}, {len(self.stretches)} stretch"
                f"{'es' if len(self.stretches) != 1 else ''} of motion, {' and '.join(signals)})")
        if self.note:
            return f"IMU clock: {self.note} (correlation {self.correlation:.2f})"
        return text if self.applied else text + "; within the fine estimate's reach: the stamps kept as read"

    def offset_applied_at(self, t_s: float) -> float:
        """δ(t) the stamps were corrected by (0 when not applied)."""
        return self.offset_at(t_s) if self.applied else 0.0

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["stretches"] = [s.to_dict() for s in self.stretches]
        d["runner_up"] = None if self.runner_up is None else list(self.runner_up)
        d["search_s"] = list(self.search_s)
        d["drift_estimated"] = self.drift_estimated
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "ClockAlignment":
        d = dict(d)
        d.pop("drift_estimated", None)
        d["stretches"] = tuple(Stretch(**s) for s in d.get("stretches", ()))
        d["runner_up"] = None if d.get("runner_up") is None else tuple(d["runner_up"])
        d["search_s"] = tuple(d["search_s"])
        return cls(**d)


# ---- correlation ----------------------------------------------------------------------------------------------
def _correlate(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """c[m + len(a) − 1] = Σ_i a[i] b[i + m] for m = −(len(a) − 1) … len(b) − 1 (by FFT)."""
    n = len(a) + len(b) - 1
    size = 1 << max(1, (n - 1).bit_length())
    fa = np.fft.rfft(a, size)
    fb = np.fft.rfft(b, size)
    c = np.fft.irfft(np.conj(fa) * fb, size)
    # c[m] for m ≥ 0 at index m, negative m wrapped to the end
    return np.concatenate([c[size - (len(a) - 1):], c[:len(b)]]) if len(a) > 1 else c[:len(b)]


def _box(x: np.ndarray, width: int) -> np.ndarray:
    if width <= 1:
        return x
    k = np.ones(width) / width
    return np.convolve(x, k, mode="same")


def _centred_box(x: np.ndarray, width: int) -> np.ndarray:
    """Mean over ``width`` bins centred on each bin (an even width: the half bin after it)."""
    if width <= 1:
        return x
    c = np.concatenate([[0.0], np.cumsum(x)])
    n = len(x)
    lo = np.clip(np.arange(n) - width // 2, 0, n)
    hi = np.clip(lo + width, 0, n)
    return (c[hi] - c[lo]) / width


def _gnss_rate_grid(course: GnssCourse, b0: int, n: int, bin_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(rate, covered) on bins b0 … b0 + n − 1 of ``bin_s`` (GPS run time): each bin takes the course rate of
    the interval covering its centre."""
    tc = (b0 + np.arange(n) + 0.5) * bin_s
    k = np.searchsorted(course.t0_s, tc, side="right") - 1
    inside = (k >= 0) & (tc < course.t1_s[np.clip(k, 0, len(course) - 1)])
    rate = np.zeros(n)
    kk = k[inside]
    rate[inside] = course.dpsi_rad[kk] / (course.t1_s[kk] - course.t0_s[kk])
    return rate, inside


def _gnss_impulses(course: GnssCourse, b0: int, n: int, bin_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(Δψ at the bin of each interval's midpoint, which bins hold one) on bins b0 … b0 + n − 1: correlated with
    the IMU rate averaged over one epoch interval (centred), this is Σ_k Δψ_k · mean r over interval k moved by
    the offset — the receiver's own view of the turns, without the interpolation of a rate grid."""
    mid = 0.5 * (course.t0_s + course.t1_s)
    k = np.clip(np.floor(mid / bin_s).astype(np.int64) - b0, 0, n - 1)
    g = np.bincount(k, course.dpsi_rad, minlength=n)[:n]
    sup = np.bincount(k, minlength=n)[:n] > 0
    return g, sup


def _scores(g: np.ndarray, support: np.ndarray, y: np.ndarray, floor: float = 0.0) -> np.ndarray:
    """Pearson correlation of ``g`` with ``y`` over ``support`` (the GNSS record) at every relative placement
    (index m + len(g) − 1 for y moved by m bins; y is zero beyond its record). Means are taken out: a constant
    floor (a gyro bias, a plateau of motion) correlates with nothing; ``floor`` (the size of an IMU signal that
    means nothing) is added to y's spread, so that a placement over the IMU's quiet part or beyond its record
    cannot match by scale alone."""
    sup = support.astype(float)
    n = float(sup.sum())
    sgy = _correlate(g * sup, y)
    sy = _correlate(sup, y)
    syy = _correlate(sup, y * y)
    sg, sgg = float(np.sum(g * sup)), float(np.sum(g * g * sup))
    var_g = sgg - sg * sg / n
    var_y = syy - sy * sy / n + n * floor**2
    with np.errstate(invalid="ignore", divide="ignore"):
        s = (sgy - sg * sy / n) / np.sqrt(var_g * np.maximum(var_y, 1e-300))
    s[~np.isfinite(s) | (var_y <= 1e-9 * max(var_g, 1e-300))] = 0.0
    return s


def _peaks(score: np.ndarray, lags_s: np.ndarray) -> tuple[int, float, int | None, float]:
    """(index of the best, its score, index of the best outside the best's lobe or None, its score). The lobe
    is the contiguous stretch around the best where the score stays above half of it."""
    i = int(np.argmax(score))
    best = float(score[i])
    lo, hi = i, i
    half = 0.5 * best
    while lo > 0 and score[lo - 1] > half:
        lo -= 1
    while hi < len(score) - 1 and score[hi + 1] > half:
        hi += 1
    rest = score.copy()
    rest[lo:hi + 1] = -np.inf
    # a second candidate must be a local peak of its own, not the lobe's flank
    if not np.isfinite(rest).any():
        return i, best, None, float("nan")
    j = int(np.argmax(rest))
    return i, best, j, float(rest[j])


def strength(r: float) -> float:
    """How strongly a placement explains the GNSS turns: explained over unexplained variance, r² / (1 − r²).
    Two placements are compared by it, not by r: near r = 1 a side lobe at one turn cycle (r 0.90 against 0.98
    with the regular turns of a course) leaves five times the residual of the true placement."""
    r = min(max(float(r), 0.0), 0.999999)
    return r * r / (1.0 - r * r)


def _similar(best: float, second: float, ratio: float) -> bool:
    return np.isfinite(second) and second > 0 and strength(second) >= ratio * strength(best)


def _fmt(offset_s: float) -> str:
    a = abs(offset_s)
    if a >= 120.0:
        return f"{offset_s:+.1f} s ({'+' if offset_s >= 0 else '−'}{int(a // 60)} min {a % 60:04.1f} s)"
    return f"{offset_s:+.2f} s"


def _what_to_set(within_s: float) -> str:
    return (f"give the IMU's offset to within ±{within_s:.1f} s (inputs.imu.time_offset_s = − the IMU's lateness, "
            f"or the epoch of a device-relative file) and narrow {KEY}.range_s to a few seconds, or set "
            f"{KEY}.search: false if the clocks are within {0.5:.1f} s already")


# ---- the search -----------------------------------------------------------------------------------------------
def _stretches(course: GnssCourse) -> list[np.ndarray]:
    """Index arrays of the course intervals of each stretch of motion (gaps ≥ :data:`STRETCH_GAP_S` part them,
    longer ones are cut at :data:`STRETCH_MAX_S`)."""
    if not len(course):
        return []
    gap = course.t0_s[1:] - course.t1_s[:-1] >= STRETCH_GAP_S
    out, start = [], 0
    for k in list(np.flatnonzero(gap) + 1) + [len(course)]:
        idx = np.arange(start, k)
        t0 = course.t0_s[idx[0]]
        while len(idx):
            cut = idx[course.t1_s[idx] - t0 <= STRETCH_MAX_S]
            cut = cut if len(cut) else idx[:1]
            out.append(cut)
            idx = idx[len(cut):]
            if len(idx):
                t0 = course.t0_s[idx[0]]
        start = k
    return out


def _regress(d: np.ndarray, dy: np.ndarray, dt: np.ndarray) -> tuple[float, float, np.ndarray]:
    """(gain, rate offset, residuals) of d = s·dy + c·dt (c: the gyro bias about the vertical)."""
    A = np.column_stack([dy, dt])
    x, *_ = np.linalg.lstsq(A, d, rcond=None)
    return float(x[0]), float(x[1]), d - A @ x


def _least_squares(course: GnssCourse, idx: np.ndarray, edges: np.ndarray, Y: np.ndarray, centre_s: float,
                   half_width_s: float, step_s: float = 0.002) -> tuple[float, float, float, float]:
    """(offset, σ, correlation, gain) of Δψ_k = s ∫ r dτ + c Δt_k over [t0_k + δ, t1_k + δ] for the intervals
    ``idx``, δ searched on a grid of ``step_s`` within ``centre_s`` ± ``half_width_s``; σ from the curvature of
    the residual sum of squares (the residuals' own scatter as their σ)."""
    t0, t1, d = course.t0_s[idx], course.t1_s[idx], course.dpsi_rad[idx]
    deltas = centre_s + np.arange(-half_width_s, half_width_s + step_s / 2, step_s)
    inside = lambda dl: (t0 + dl >= edges[0]) & (t1 + dl <= edges[-1])

    def fit(dl):
        m = inside(dl)
        if m.sum() < 5:
            return None
        dy = np.interp(t1[m] + dl, edges, Y) - np.interp(t0[m] + dl, edges, Y)
        if float(dy @ dy) <= 0:
            return None
        s, _, res = _regress(d[m], dy, t1[m] - t0[m])
        # the intervals the IMU does not cover at this δ count as unexplained
        return m, dy, s, float(res @ res + np.sum(d[~m] ** 2))

    ssr = np.full(len(deltas), np.inf)
    for i, dl in enumerate(deltas):
        r = fit(dl)
        if r is not None:
            ssr[i] = r[3]
    i = int(np.argmin(ssr))
    if not np.isfinite(ssr[i]):
        return centre_s, float("inf"), 0.0, 0.0
    best = deltas[i]
    curv = float("nan")
    if 0 < i < len(deltas) - 1 and np.isfinite(ssr[i - 1]) and np.isfinite(ssr[i + 1]):
        a, b, c = ssr[i - 1], ssr[i], ssr[i + 1]
        den = a - 2 * b + c
        if den > 0:
            best = deltas[i] + 0.5 * step_s * (a - c) / den
            curv = den / step_s**2
    m, dy, s, ssr_best = fit(best)
    dof = max(int(m.sum()) - 3, 1)
    sigma = math.sqrt(2.0 * (ssr_best / dof) / curv) if np.isfinite(curv) and curv > 0 else step_s
    corr = float(dy @ d[m]) / math.sqrt(max(float(dy @ dy) * float(d[m] @ d[m]), 1e-300))
    return float(best), float(max(sigma, 1e-4)), corr, s


def find_clock_alignment(signal: ImuTurnSignal, course: GnssCourse, settings: CoarseClockSettings,
                         search_s: tuple[float, float], acceleration: GnssAcceleration | None = None
                         ) -> ClockAlignment:
    """The IMU's clock against GPS time from its ``signal`` and the GNSS ``course`` (and ``acceleration``, the
    fixes' specific force, for the last stage where the fixes are precise enough), the offset within ``search_s``
    (IMU stamp minus GPS time). Raises :class:`ClockAlignmentError` (module docstring)."""
    need = math.radians(settings.min_turning_deg)
    have = course.turning_rad
    if have < need or len(course) < STRETCH_MIN_INTERVALS:
        raise ClockAlignmentError(
            f"too little motion to align the IMU's clock with the GNSS: the fixes turn by {math.degrees(have):.0f}° "
            f"in {len(course)} epoch intervals above {settings.min_speed_mps:g} m/s ({settings.min_turning_deg:g}° "
            f"needed, {KEY}.min_turning_deg); {_what_to_set(0.5)}", key_path=f"{KEY}.min_turning_deg")
    h = COARSE_BIN_S
    # GNSS grid over its record, IMU grid over its own
    g_b0 = int(math.floor(course.span_s[0] / h))
    g_n = int(math.ceil(course.span_s[1] / h)) - g_b0 + 1
    g, covered = _gnss_rate_grid(course, g_b0, g_n, h)
    support = np.ones(g_n, bool)
    if course.smoothing_s > 0:      # a course of the mean velocity over ±one epoch: the IMU's rate alike
        signal = signal.smoothed(course.smoothing_s)
    y_b0, y = signal.coarse(h)
    box = max(1, int(round(course.epoch_interval_s / h)))
    y_int = _centred_box(y, box)                       # the IMU's mean rate over an epoch interval
    y = _box(y, box)                                   # the IMU seen through the GNSS's epoch intervals
    floor = 0.1 * float(np.percentile(np.abs(y), 95)) if len(y) else 0.0
    lag_bins = np.arange(-(g_n - 1), len(y)) + (y_b0 - g_b0)      # IMU bin − GNSS bin at each placement
    lags = lag_bins * h
    in_range = (lags >= search_s[0] - 1e-9) & (lags <= search_s[1] + 1e-9)
    if not in_range.any():
        raise ClockAlignmentError(f"the IMU and GNSS records cannot overlap within the offsets searched "
                                  f"[{search_s[0]:.0f}, {search_s[1]:.0f}] s", key_path=f"{KEY}.range_s")
    # 1. envelope
    env_w = max(1, int(round(ENVELOPE_S / h)))
    eg = _box(np.abs(g), env_w)
    ey = _box(np.abs(y), env_w)
    env = _scores(eg, support, ey, 0.1 * float(np.percentile(ey, 95)))
    env = np.where(in_range, env, -np.inf)
    i, best, j, second = _peaks(env, lags)
    # the stamps as read are the user's claim: where the turns fit about as well there as at the envelope's
    # offset, search there (a record in motion from start to end has no envelope to speak of)
    near_stamps = search_s[0] <= 0.0 <= search_s[1] and _stamps_fit(course, y_int, y_b0, h, floor, float(lags[i]),
                                                                      settings.ambiguity_ratio)
    if near_stamps:
        i = int(np.argmin(np.abs(lags)))
        j = None
    if j is not None and _similar(best, second, settings.ambiguity_ratio):
        raise ClockAlignmentError(
            f"the IMU–GNSS clock offset is ambiguous: the motion fits with the IMU late by {_fmt(lags[i])} "
            f"(envelope correlation {best:.2f}) and by {_fmt(lags[j])} ({second:.2f}); {_what_to_set(abs(lags[i] - lags[j]) / 2)}",
            key_path=f"{KEY}.range_s", candidates=((float(lags[i]), best), (float(lags[j]), second)))
    env_offset = float(lags[i])
    runner = None if j is None else (float(lags[j]), float(second))
    # 2. + 3. each stretch of motion
    edges, Y = signal.cumulative()
    parts = [p for p in _stretches(course) if len(p) >= STRETCH_MIN_INTERVALS
             and float(np.abs(course.dpsi_rad[p]).sum()) >= STRETCH_MIN_TURN_RAD]
    span = (course.t0_s[parts[0][0]], course.t1_s[parts[-1][-1]]) if parts else course.span_s
    long_record = span[1] - span[0] >= settings.drift_min_span_s and len(parts) >= 2
    if not long_record:
        parts = [np.arange(len(course))]
    centre_t = 0.5 * (span[0] + span[1])
    stretches: list[Stretch] = []
    ambiguous: list[tuple] = []
    for p in parts:
        t_a, t_b = float(course.t0_s[p[0]]), float(course.t1_s[p[-1]])
        sub = course.select(p)
        sb0 = int(math.floor(t_a / h))
        sn = int(math.ceil(t_b / h)) - sb0 + 1
        gs, sup = _gnss_impulses(sub, sb0, sn, h)
        sc = _scores(gs, sup, y_int, floor)
        sl = (np.arange(-(sn - 1), len(y)) + (y_b0 - sb0)) * h
        tol = TURN_SEARCH_S + DRIFT_ALLOWANCE * abs(0.5 * (t_a + t_b) - centre_t)
        window = (np.abs(sl - env_offset) <= tol) & (sl >= search_s[0] - tol) & (sl <= search_s[1] + tol)
        if not window.any():
            continue
        sc = np.where(window, sc, -np.inf)
        a, sa, b, sbv = _peaks(sc, sl)
        if sa < settings.min_correlation:
            ambiguous.append(("weak", t_a, t_b, float(sl[a]), sa, None, None))
            continue
        if b is not None and _similar(sa, sbv, settings.ambiguity_ratio):
            ambiguous.append(("ambiguous", t_a, t_b, float(sl[a]), sa, float(sl[b]), sbv))
            continue
        off, sig, corr, gain = _least_squares(course, p, edges, Y, float(sl[a]), 1.5 * h)
        fit = None
        if acceleration is not None:
            inside = (acceleration.t_s[:, 0] >= t_a - 1e-9) & (acceleration.t_s[:, 2] <= t_b + 1e-9)
            fit = _acceleration_least_squares(acceleration.select(inside), signal, off, ACCEL_SEARCH_S)
        if fit is not None and fit[2] >= settings.min_correlation:
            stretches.append(Stretch(t_a, t_b, fit[0], math.hypot(fit[1], ACCEL_MODEL_SIGMA_S), fit[2], 1.0,
                                     signal="acceleration"))
        else:
            stretches.append(Stretch(t_a, t_b, off, math.hypot(sig, MODEL_SIGMA_S), corr, gain))
    if not stretches and near_stamps:
        # nothing decides near the stamps as read (turns faster than the fixes, side lobes one turn away): they
        # are kept, and the fine estimate takes the offset within its reach
        return ClockAlignment(0.0, TURN_SEARCH_S, 0.0, float("nan"), max([x[4] for x in ambiguous], default=0.0),
                              env_offset, runner, tuple(search_s), (), float(math.degrees(have)), applied=False,
                              course=course.source, note="no placement fits the turns better than the stamps as "
                                                         "read: kept for the fine estimate")
    if not stretches:
        kind, t_a, t_b, oa, sa, ob, sbv = max(ambiguous, key=lambda x: x[4]) if ambiguous else (
            "weak", *span, env_offset, 0.0, None, None)
        if kind == "ambiguous":
            raise ClockAlignmentError(
                f"the IMU–GNSS clock offset is ambiguous: the turns fit with the IMU late by {_fmt(oa)} (correlation "
                f"{sa:.2f}) and by {_fmt(ob)} ({sbv:.2f}); {_what_to_set(abs(oa - ob) / 2)}",
                key_path=f"{KEY}.range_s", candidates=((oa, sa), (ob, sbv)))
        raise ClockAlignmentError(
            f"the IMU's turn rate does not match the GNSS course changes at any offset searched (best correlation "
            f"{sa:.2f} with the IMU late by {_fmt(oa)}; {settings.min_correlation:g} needed, "
            f"{KEY}.min_correlation): is the IMU from this recording? {_what_to_set(0.5)}",
            key_path=f"{KEY}.min_correlation", candidates=((oa, sa),))
    offset, sigma, drift, drift_sigma, stretches = _fit_line(stretches, settings, long_record)
    corr = float(np.mean([s.correlation for s in stretches if s.used]))
    return ClockAlignment(offset, sigma, drift, drift_sigma, corr, env_offset, runner, tuple(search_s),
                          tuple(stretches), float(math.degrees(have)), course=course.source)


def _stamps_fit(course: GnssCourse, y_int: np.ndarray, y_b0: int, h: float, floor: float, elsewhere_s: float,
                ratio: float) -> bool:
    """Whether the signed turns of the whole record fit within ``TURN_SEARCH_S`` of the stamps as read about
    as well (``ratio`` of the strength) as within it of ``elsewhere_s``."""
    b0 = int(math.floor(course.t0_s[0] / h))
    n = int(math.ceil(course.t1_s[-1] / h)) - b0 + 1
    gs, sup = _gnss_impulses(course, b0, n, h)
    sc = _scores(gs, sup, y_int, floor)
    sl = (np.arange(-(n - 1), len(y_int)) + (y_b0 - b0)) * h
    at = lambda c: float(np.max(np.where(np.abs(sl - c) <= TURN_SEARCH_S, sc, -np.inf), initial=-np.inf))
    s0, s1 = at(0.0), at(elsewhere_s)
    return np.isfinite(s0) and s0 > 0 and (s1 <= s0 or _similar(s1, s0, ratio))


def _fit_line(stretches: list[Stretch], settings: CoarseClockSettings, long_record: bool):
    """(offset at t = 0, σ, drift ppm, σ ppm or NaN, stretches marked used): the weighted line through the
    stretches' offsets when the record is long, else their offset (a fixed configured drift taken out)."""
    t = np.array([0.5 * (s.t0_s + s.t1_s) for s in stretches])
    d = np.array([s.offset_s for s in stretches])
    sig = np.array([max(s.sigma_s, 1e-3) for s in stretches])
    fixed = settings.drift_ppm
    used = np.ones(len(t), bool)
    if fixed is not None or not long_record or len(t) < 2:
        rate = 0.0 if fixed is None else fixed * 1e-6
        for _ in range(3):
            w = used / sig**2
            a = float(np.sum(w * (d - rate * t)) / np.sum(w))
            r = d - rate * t - a
            new = np.abs(r) <= np.maximum(5.0 * sig, 0.05)
            if new.sum() == 0 or np.array_equal(new, used):
                break
            used = new
        w = used / sig**2
        sa = math.sqrt(1.0 / float(np.sum(w)))
        return (a, sa, 0.0 if fixed is None else float(fixed), float("nan"),
                [dataclasses.replace(s, used=bool(u)) for s, u in zip(stretches, used)])
    for _ in range(5):
        w = used / sig**2
        A = np.column_stack([np.ones(len(t)), t])
        N = A.T @ (A * w[:, None])
        x = np.linalg.solve(N, A.T @ (w * d))
        r = d - A @ x
        new = np.abs(r) <= np.maximum(5.0 * sig, 0.05)
        if new.sum() < 2 or np.array_equal(new, used):
            break
        used = new
    w = used / sig**2
    A = np.column_stack([np.ones(len(t)), t])
    N = A.T @ (A * w[:, None])
    x = np.linalg.solve(N, A.T @ (w * d))
    r = (d - A @ x)[used]
    dof = max(int(used.sum()) - 2, 1)
    scale = max(1.0, math.sqrt(float(np.sum(r**2 / sig[used] ** 2)) / dof)) if used.sum() > 2 else 1.0
    C = np.linalg.inv(N) * scale**2
    return (float(x[0]), float(math.sqrt(C[0, 0])), float(x[1] * 1e6), float(math.sqrt(C[1, 1]) * 1e6),
            [dataclasses.replace(s, used=bool(u)) for s, u in zip(stretches, used)])


# ---- a run ----------------------------------------------------------------------------------------------------
METADATA_KEY = "clock_alignment"
SEARCH_KEY = "clock_search_s"      # the loader's search range (its stamps' origin is known there)


def overlapping(gnss: GnssFixes, imu: ImuSamples, source="the GNSS") -> np.ndarray:
    """(N,) the fixes inside the IMU record; fewer than 2 raise :class:`~skinav_graph.core.errors.InputFileError`
    naming ``source`` (the GNSS file) and both spans."""
    t0, t1 = imu.t_s[0], imu.t_s[-1]
    inside = (gnss.t_s >= t0) & (gnss.t_s <= t1)
    if inside.sum() == 1:
        k = int(np.argmax(inside))
        raise InputFileError(source, f"only one GNSS fix (at {gnss.t_s[k]:.3f} s on the run clock) lies inside the "
                                     f"IMU times [{t0:.3f}, {t1:.3f}] s, of {len(gnss)} fixes in [{gnss.t_s[0]:.3f}, "
                                     f"{gnss.t_s[-1]:.3f}] s; at least 2 are needed to solve")
    if inside.sum() < 2:
        raise InputFileError(source, f"GNSS times [{gnss.t_s[0]:.3f}, {gnss.t_s[-1]:.3f}] s do not overlap the IMU "
                                     f"times [{t0:.3f}, {t1:.3f}] s on the run clock; check the time systems (UTC vs "
                                     "GPS time differ by 18 s) and time_offset_s")
    return inside


def searches(settings: TimeOffsetSettings, metadata: dict) -> bool:
    """Whether the coarse alignment runs on a recording with this ``metadata``: ``coarse.search`` true, or auto
    while the offsets are estimated (``estimate`` true, or auto without ``synchronous_clocks``: see
    :func:`skinav_graph.models.timing.estimates_offsets`) — and not when it ran already (a run cut from an
    aligned day carries the day's alignment in its metadata)."""
    if METADATA_KEY in metadata:
        return False
    s = settings.coarse.search
    if s == "auto":
        if settings.estimate == "auto":
            return not bool(metadata.get("synchronous_clocks", False))
        return bool(settings.estimate)
    return bool(s)


def default_search(settings: CoarseClockSettings, imu_span_s: tuple[float, float],
                   gnss_span_s: tuple[float, float], relative: bool = False) -> tuple[float, float]:
    """The offsets searched: ± ``range_s``; for an IMU whose stamps are relative to its own start (placed at the
    first fix by the loader), every offset that makes the records overlap."""
    if relative:
        return (imu_span_s[0] - gnss_span_s[1], imu_span_s[1] - gnss_span_s[0])
    return (-settings.range_s, settings.range_s)


def course_of(gnss: GnssFixes, frame: LocalFrame, settings: CoarseClockSettings) -> GnssCourse:
    """The GNSS course as ``course_from`` says; auto falls back to the receiver's velocities where the positions'
    differences show too little turning (turns faster than the fixes resolve: a slalom at 1 Hz)."""
    course = gnss_course(gnss, frame, settings.min_speed_mps, settings.course_from)
    if (settings.course_from == "auto" and course.source == "position" and gnss.vel_n is not None
            and course.turning_rad < math.radians(settings.min_turning_deg)):
        course = gnss_course(gnss, frame, settings.min_speed_mps, "velocity")
    return course


def screened_fixes(gnss: GnssFixes, frame: LocalFrame, screening: ScreeningSettings | None = None) -> GnssFixes:
    """The fixes that pass the GNSS screening (:func:`skinav_graph.sensors.screening.screen_gnss`): a gross fix or
    a burst differenced into a course or an acceleration would be a turn or a jolt that never was."""
    sc = screen_gnss(gnss.t_s, gnss.pos_n(frame), gnss.sigma_pos_n, gnss.vel_n, gnss.sigma_vel_n,
                     screening or ScreeningSettings())
    return gnss.select(sc.position_ok & sc.velocity_ok)


def align_clocks(imu_b: ImuSamples, gnss: GnssFixes, frame: LocalFrame, settings: CoarseClockSettings,
                 search_s: tuple[float, float] | None = None, lever_arm_b_m: np.ndarray | None = None,
                 screening: ScreeningSettings | None = None) -> ClockAlignment:
    """The alignment of ``imu_b`` (body axes, its own clock) with ``gnss`` (GPS run time, the antenna at
    ``lever_arm_b_m``), on the fixes that pass the screening."""
    gnss = screened_fixes(gnss, frame, screening)
    course = course_of(gnss, frame, settings)
    if search_s is None:
        search_s = (-settings.range_s, settings.range_s)
    return find_clock_alignment(imu_turn_signal(imu_b, lever_arm_b_m=lever_arm_b_m), course, settings, search_s,
                                gnss_acceleration(gnss, frame, settings.min_speed_mps))


def apply_alignment(run: Run, alignment: ClockAlignment) -> Run:
    """``run`` with its IMU and magnetometer stamps on GPS time (the magnetometer rides on the IMU's clock) and
    the alignment in ``metadata["clock_alignment"]``; the clocks stay not synchronous: the fine estimate
    (:mod:`skinav_graph.models.timing`) takes the remainder."""
    imu = ImuSamples(alignment.gps_time(run.imu.t_s), run.imu.specific_force_b, run.imu.angular_rate_b)
    mag = run.mag
    if mag is not None:
        mag = dataclasses.replace(mag, t_s=alignment.gps_time(mag.t_s))
    meta = {**run.metadata, METADATA_KEY: alignment.to_dict(), "synchronous_clocks": False}
    return run.replace(imu=imu, mag=mag, metadata=meta, imu_timing=None)


def align_run(run: Run, settings: TimeOffsetSettings, search_s: tuple[float, float] | None = None,
              screening: ScreeningSettings | None = None) -> Run:
    """``run`` with its clocks aligned (:func:`searches` says whether) and its fixes cut to the IMU record;
    unchanged otherwise. The search range: ``search_s``, else the loader's (``metadata["clock_search_s"]``), else
    ± ``range_s``."""
    if not searches(settings, run.metadata):
        return run
    if search_s is None and SEARCH_KEY in run.metadata:
        search_s = tuple(run.metadata[SEARCH_KEY])
    a = align_clocks(run.imu_b, run.gnss, run.frame, settings.coarse, search_s, run.lever_arm_b_m, screening)
    t_mid = 0.5 * (float(run.gnss.t_s[0]) + float(run.gnss.t_s[-1]))
    if not a.drift_estimated and a.drift_ppm == 0.0 and abs(a.offset_at(t_mid)) <= fine_reach_s(settings):
        # within the fine estimate's reach: the stamps stay as read, the alignment is recorded as a check
        a = dataclasses.replace(a, applied=False)
        return run.replace(metadata={**run.metadata, METADATA_KEY: a.to_dict()})
    aligned = apply_alignment(run, a)
    return aligned.replace(gnss=run.gnss.select(overlapping(run.gnss, aligned.imu)))


def fine_reach_s(settings: TimeOffsetSettings) -> float:
    """An offset the fine estimate takes on alone (half its bound: its first-order model recentred a few times)."""
    return 0.5 * settings.max_abs_s


__all__ = ["ClockAlignment", "ClockAlignmentError", "ImuTurnSignal", "TurnSignalAccumulator", "GnssCourse", "Stretch",
           "imu_turn_signal", "gnss_course", "course_of", "screened_fixes", "gnss_acceleration", "GnssAcceleration", "find_clock_alignment", "align_clocks", "apply_alignment", "align_run",
           "searches", "default_search", "overlapping", "METADATA_KEY", "SEARCH_KEY", "BIN_S", "COARSE_BIN_S"]
