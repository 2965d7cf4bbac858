"""Temporal calibration: the constant time offsets between the sensors' clocks, as every estimator models them.

Two offsets, both random constants estimated with the trajectory (``model.time_offset``; by default for every
run that does not declare synchronous clocks — the simulator declares them for the runs it draws without an
offset, a real logger's recording never does):

* δt_gnss, IMU against GNSS (GPS time): the IMU's clock reads *late* by δt_gnss — the IMU sample stamped τ
  was taken at GPS time τ − δt_gnss (a logging latency), so the GNSS fix of GPS time t measures the state at
  IMU time t + δt_gnss. To first order (:mod:`~skinav_graph.models.gnss`) the antenna position becomes p + R a + v_ant δt and its
  velocity v_ant + a_ant δt (v_ant, a_ant the antenna's velocity and acceleration). A file is corrected by
  ``inputs.imu.time_offset_s = −δt_gnss`` (the drive set's −0.125 s is δt_gnss = +0.125 s).
* δt_mag, magnetometer against IMU: the magnetometer sample stamped t_m was taken at IMU time t_m + δt_mag, so
  the body has turned by ω δt_mag from the attitude at t_m (:mod:`~skinav_graph.models.magnetometer`). Zero for a unit whose
  magnetometer shares the IMU's clock and sampling (``mag_sigma_s: 0`` says so and estimates nothing).

The solvers run on the IMU's clock; their output is stamped on GPS time, t = τ − δt̂_gnss
(:func:`restamp`), and the offset's uncertainty is carried into the output covariance: a state x seen σ_δt
too early or too late is off by ẋ σ_δt (0.17° of attitude at 3 rad/s per millisecond), which the covariance
of the IMU-clock trajectory does not contain — with the cross-covariance of the offset and the state, which
each solver keeps (the EKF's offset state, the graph's joint marginals).

Separate loggers are seconds to hours apart and drift: before any of this, the offset is found from the motion
both sensors see and the stamps corrected by it (:mod:`skinav_graph.problem.clock_alignment`, ``coarse`` below),
so the estimate here only ever sees the remainder.

The first-order models are accurate while the residual offset is small (the antenna accelerates by ~30 m/s²
in a ski turn: ½ a δt² is 6 mm at 20 ms, 0.15 m at 100 ms). When a solution finds |δt̂| above
``recentre_s``, the solver shifts the run's IMU and magnetometer stamps by the estimate (:func:`shifted_run`)
and solves again, estimating the remainder about zero (:func:`needs_recentring`); the reported offset is the
sum.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from ..data.samples import Run, Trajectory
from ..nav.rotations import log_so3, slerp_attitude
from ..core.settings import setting


@dataclass(frozen=True)
class CoarseClockSettings:
    """How the clocks of separate loggers are first put together (``model.time_offset.coarse``;
    :mod:`skinav_graph.problem.clock_alignment`): the offset searched over ``range_s`` from the turns both
    sensors see, the clock's rate error where the record is long enough, before the fine estimate."""

    search: str | bool = setting("auto", choices=("auto", True, False),
                                 doc="find the IMU–GNSS clock offset (and the logger's drift) from the motion both "
                                     "sensors see before solving: true, false (the stamps are within the fine "
                                     "estimate's reach, max_abs_s), or auto — whenever the offsets are estimated "
                                     "(estimate true, or auto on a recording that does not declare synchronous "
                                     "clocks)")
    range_s: float = setting(3600.0, doc="offsets searched: within ± this of the stamps as read (an IMU file with "
                                         "times relative to its start: every placement that overlaps the GNSS; "
                                         "the day command: the whole day)", unit="s", range=(1.0, 86400.0))
    min_speed_mps: float = setting(1.0, doc="the GNSS course is used where the horizontal speed exceeds this (and "
                                            "five times its σ)", unit="m/s", range=(0.1, 20.0))
    course_from: str = setting("auto", choices=("auto", "position", "velocity"),
                               doc="the GNSS course from central differences of the positions (time-symmetric: "
                                   "receivers often report velocities averaged over the epoch or filtered, which "
                                   "delays them), from the receiver's velocities, or auto: positions when their "
                                   "horizontal σ are at most 0.5 m, else velocities")
    min_turning_deg: float = setting(360.0, doc="total GNSS course change needed (sum of |Δcourse| above "
                                                "min_speed_mps): less is too little motion to align", unit="deg",
                                     range=(10.0, 1e6))
    min_correlation: float = setting(0.5, doc="the IMU's turn rate must match the GNSS course rate at least this "
                                              "well (normalised correlation) at the offset found",
                                     range=(0.05, 0.99))
    ambiguity_ratio: float = setting(0.5, doc="another offset that explains the turns with at least this fraction "
                                              "of the best one's strength (explained over unexplained variance, "
                                              "r²/(1 − r²)) makes the alignment ambiguous: it stops and names both",
                                     range=(0.05, 0.99))
    drift_ppm: float | None = setting(None, doc="the IMU logger's clock rate error when known (its stamps run fast "
                                                "by this); null: estimated where the motion spans drift_min_span_s",
                                      unit="ppm", range=(-1000.0, 1000.0))
    drift_min_span_s: float = setting(1200.0, doc="the drift is estimated when the aligned stretches of motion "
                                                  "span at least this (a day of runs); a shorter record is "
                                                  "aligned by one offset", unit="s", range=(60.0, 86400.0))


@dataclass(frozen=True)
class TimeOffsetSettings:
    """How the estimators model the sensors' time offsets (``model.time_offset``)."""

    estimate: str | bool = setting("auto", choices=("auto", True, False),
                                   doc="estimate the IMU–GNSS time offset (and the magnetometer–IMU offset) with "
                                   "its σ: true, false (the stamps are taken as synchronous), or auto — true "
                                   "unless the run declares synchronous clocks (metadata.synchronous_clocks: a "
                                   "simulation that injected no offset); real recordings are estimated")
    gnss_sigma_s: float = setting(0.1, doc="prior 1-sigma of the IMU–GNSS offset (logging latencies of real "
                                  "loggers are tens to hundreds of milliseconds)", unit="s", range=(0.0, 2.0),
                                  open_low=True)
    mag_sigma_s: float = setting(0.02, doc="prior 1-sigma of the magnetometer–IMU offset (about a magnetometer "
                                 "sample interval; 0: the magnetometer shares the IMU's clock, nothing is "
                                 "estimated)", unit="s", range=(0.0, 1.0))
    max_abs_s: float = setting(0.5, doc="bound on either estimate: beyond it the offset is held at the bound and "
                               "the solver reports the fallback 'time_offset_bound'", unit="s", range=(0.0, 10.0),
                               open_low=True)
    recentre_s: float = setting(0.005, doc="a solution whose offset exceeds this is solved again on stamps shifted "
                                "by it, so that the first-order models only see the remainder", unit="s",
                                range=(0.0, 10.0), open_low=True)
    coarse: CoarseClockSettings = setting(default_factory=CoarseClockSettings,
                                          doc="the clock offset of separate loggers found first, over seconds to "
                                              "hours, and the logger's drift")


@dataclass(frozen=True, eq=False)
class TimeOffsetModel:
    """The time offsets of one run: which are estimated, their priors, and the shift already applied."""

    settings: TimeOffsetSettings
    gnss_sigma_s: float          # 0: not estimated
    mag_sigma_s: float           # 0: not estimated (no magnetometer, or synchronous)
    applied_gnss_s: float = 0.0  # the run's IMU (and magnetometer) stamps were already shifted by −this
    applied_mag_s: float = 0.0   # the magnetometer's stamps were already shifted by +this

    @property
    def estimate_gnss(self) -> bool:
        return self.gnss_sigma_s > 0

    @property
    def estimate_mag(self) -> bool:
        return self.mag_sigma_s > 0

    @property
    def bound_s(self) -> float:
        return self.settings.max_abs_s

    def clip(self, value_s: float, mag: bool = False) -> tuple[float, bool]:
        """(residual offset ``value_s`` held so that the total — with the shift already applied — stays within
        the bound, whether it had to be)."""
        b, applied = self.bound_s, (self.applied_mag_s if mag else self.applied_gnss_s)
        total = applied + value_s
        return float(np.clip(total, -b, b) - applied), bool(abs(total) > b + 1e-12)


def estimates_offsets(settings: TimeOffsetSettings, run: Run) -> bool:
    """Whether the offsets of ``run`` are estimated: ``estimate`` true, or auto and the run does not declare
    synchronous clocks (a simulator knows its stamps share the truth's clock; a logger never does)."""
    if settings.estimate == "auto":
        return not bool(run.metadata.get("synchronous_clocks", False))
    return bool(settings.estimate)


def time_offset_model(settings: TimeOffsetSettings, run: Run, has_mag: bool) -> TimeOffsetModel:
    if not estimates_offsets(settings, run):
        return TimeOffsetModel(settings, 0.0, 0.0)
    return TimeOffsetModel(settings, float(settings.gnss_sigma_s), float(settings.mag_sigma_s) if has_mag else 0.0)


def shifted_run(run: Run, gnss_offset_s: float, mag_offset_s: float) -> Run:
    """``run`` on the clock the offsets say: IMU and magnetometer stamps − δt_gnss (the magnetometer rides on
    the IMU's clock), the magnetometer's stamps + δt_mag on top."""
    imu = run.imu.shifted(-gnss_offset_s)
    mag = None if run.mag is None else run.mag.shifted(mag_offset_s - gnss_offset_s)
    return run.replace(imu=imu, mag=mag)


def needs_recentring(model: TimeOffsetModel, gnss_offset_s: float, mag_offset_s: float) -> bool:
    """The residual offsets are too large for the first-order models: solve again about them."""
    r = model.settings.recentre_s
    return (model.estimate_gnss and abs(gnss_offset_s) > r) or (model.estimate_mag and abs(mag_offset_s) > r)


def recentred(model: TimeOffsetModel, gnss_offset_s: float, mag_offset_s: float) -> TimeOffsetModel:
    """The model after the run was shifted by these (residual) offsets."""
    return replace(model, applied_gnss_s=model.applied_gnss_s + gnss_offset_s,
                   applied_mag_s=model.applied_mag_s + mag_offset_s)


MAX_RECENTRING = 3      # solves again on shifted stamps at most this often


def next_shift(history: list[tuple[float, float]]) -> float:
    """The IMU–GNSS shift to solve at next, from the (shift applied, residual found) of the solves so far: the
    residual itself after one solve; after two, where the line through the last two crosses zero (the secant
    step) — on real recordings the residual can come out at only ~70 % of the remaining offset (unmodelled
    IMU errors take a share of it), and plain steps would need many solves. A slope outside [0.3, 1.5] (noise)
    falls back to the plain step."""
    a1, r1 = history[-1]
    if len(history) >= 2:
        a0, r0 = history[-2]
        if a1 != a0:
            gain = (r0 - r1) / (a1 - a0)
            if 0.3 <= gain <= 1.5:
                return a1 + r1 / gain
    return a1 + r1


def solve_recentred(solve_once, problem, locate=None, warm=None):
    """``solve_once(problem, n, final, warm) -> (output, (residual IMU–GNSS offset, residual magnetometer offset),
    warm)``: solved, the offsets first. With offsets estimated, the problem is solved for them only (``final``
    False: no covariance, no output); while the residuals exceed ``recentre_s`` it is shifted by the offsets found
    (:func:`next_shift`, at most ``MAX_RECENTRING`` times) and solved for them again, then once in full on the
    last shift. Each solve hands the next what it solved (``warm``, the solver's own: initial values a graph maps
    to its keyframes on the shifted stamps, a filter's forward pass that the full solve of the same problem
    takes over), so that the solves after the first start from a solution, not from scratch. ``locate`` (same
    signature), when given, finds the offsets instead, for a solver whose own solve is slow with the offsets
    estimated (iSAM2 re-eliminates the offset, linked to every fix, at every update); its ``warm`` goes to the
    full solve too. ``warm``: what the first solve starts from (a solution of this problem with other GNSS
    exclusions: :mod:`skinav_graph.solvers.robust`; see :func:`recentred_at`). The time before the full solve
    is in the output's timings as ``recentring`` (the offsets found) and the number of shifts in its
    calibration (``recentred``)."""
    estimating = problem.timing is not None and (problem.timing.estimate_gnss or problem.timing.estimate_mag)
    if not estimating:
        return solve_once(problem, 0, True, warm)[0]
    t0 = time.perf_counter()
    start = problem.coarse_start_s() if warm is None else None
    if start is not None:           # the coarse alignment's offset, recorded but not applied: begin there
        problem = problem.recentred(start, 0.0)
    find = solve_once if locate is None else locate
    _, est, warm = find(problem, 0, False, warm)
    n = 0
    history = []
    while n < MAX_RECENTRING and needs_recentring(problem.timing, *est):
        tm = problem.timing
        history.append((tm.applied_gnss_s, est[0]))
        step = tm.clip(next_shift(history) - tm.applied_gnss_s)[0]      # never beyond the bound
        problem = problem.recentred(step, est[1])
        n += 1
        _, est, warm = find(problem, n, False, warm)
    spent = time.perf_counter() - t0
    out = solve_once(problem, n, True, warm)[0]
    out.timings_s["recentring"] = spent
    return out


def recentred_at(problem, applied_gnss_s: float, applied_mag_s: float):
    """``problem`` on stamps that carry these shifts (those of the last solve of a solution of it: solving again
    from that solution starts where it ended, not from the recorded stamps)."""
    tm = problem.timing
    if tm is None or (applied_gnss_s == tm.applied_gnss_s and applied_mag_s == tm.applied_mag_s):
        return problem
    return problem.recentred(applied_gnss_s - tm.applied_gnss_s, applied_mag_s - tm.applied_mag_s)


def state_rates(traj: Trajectory) -> np.ndarray:
    """(N, 9) time derivative of (position, velocity, attitude φ_n) along ``traj``: velocity, acceleration and
    the n-frame angular rate, by central differences of the trajectory itself (what a clock error moves)."""
    t = traj.t_s
    acc = np.gradient(traj.vel_n, t, axis=0)
    R = traj.R_nb
    dphi = log_so3(R[1:] @ np.swapaxes(R[:-1], 1, 2)) / np.diff(t)[:, None]      # n-frame rate per interval
    w = np.empty((len(t), 3))
    w[0], w[-1] = dphi[0], dphi[-1]
    w[1:-1] = 0.5 * (dphi[1:] + dphi[:-1])
    return np.concatenate([traj.vel_n, acc, w], axis=1)


def restamp(traj: Trajectory, offset_s: float, variance_s2: float | np.ndarray = 0.0,
            cross_n: np.ndarray | None = None, offsets_s: np.ndarray | None = None) -> Trajectory:
    """The IMU-clock trajectory ``traj`` stamped on GPS time (t − δt̂), with the offset's uncertainty in its
    covariance. The state shown at GPS time t is the estimate's at IMU time t + δt̂, so its error is
    e_x + ẋ e_δt and cov += ẋ σ² ẋᵀ + c ẋᵀ + ẋ cᵀ, with ``variance_s2`` σ² of the offset (scalar or per sample)
    and ``cross_n`` (N, 9) c = E[e_x e_δt], the covariance of the navigation error with the offset's. The cross
    term matters: where the offset is not observable (no acceleration) the GNSS still fixes the position at GPS
    time, and the trajectory's errors on the IMU clock absorb the offset (c ≈ −ẋ σ²).

    ``offsets_s`` (N,): the offset each sample was estimated with, where it evolved along the run (a forward
    filter's estimate at each epoch, a chunked smoother's per chunk). The states agree with those, so the sample
    shown at GPS time τ − δt̂ is the trajectory's at IMU time τ + (δt_τ − δt̂), interpolated (linearly, the
    attitude by SLERP: :func:`skinav_graph.nav.rotations.slerp_attitude`); ``variance_s2`` and ``cross_n`` are
    then those of the per-sample estimates."""
    if offset_s == 0.0 and np.all(np.asarray(variance_s2) == 0.0) and offsets_s is None:
        return traj
    if offsets_s is not None and np.any(np.asarray(offsets_s) != offset_s):
        t = traj.t_s
        tq = np.clip(t + np.asarray(offsets_s, float) - offset_s, t[0], t[-1])
        lin = lambda a: None if a is None else np.stack(
            [np.interp(tq, t, c) for c in a.reshape(len(t), -1).T], axis=1).reshape(a.shape)
        traj = Trajectory(t, lin(traj.pos_n), lin(traj.vel_n), slerp_attitude(t, traj.quat_nb_wxyz, tq),
                          lin(traj.cov_nav), traj.accel_bias_b, traj.gyro_bias_b, traj.sigma_bias)
    cov = traj.cov_nav
    if cov is not None:
        xd = state_rates(traj)
        var = np.broadcast_to(np.asarray(variance_s2, float), (len(traj),))
        cov = cov + np.einsum("ni,nj->nij", xd, xd) * var[:, None, None]
        if cross_n is not None:
            cx = np.einsum("ni,nj->nij", np.asarray(cross_n, float), xd)
            cov = cov + cx + np.swapaxes(cx, 1, 2)
    return Trajectory(traj.t_s - offset_s, traj.pos_n, traj.vel_n, traj.quat_nb_wxyz, cov, traj.accel_bias_b,
                      traj.gyro_bias_b, traj.sigma_bias)


__all__ = ["TimeOffsetSettings", "CoarseClockSettings", "TimeOffsetModel", "time_offset_model", "estimates_offsets",
           "shifted_run", "needs_recentring", "recentred", "state_rates", "restamp", "solve_recentred", "next_shift",
           "MAX_RECENTRING", "recentred_at"]
