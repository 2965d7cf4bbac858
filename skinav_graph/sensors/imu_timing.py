"""IMU timing faults, detected on the time stamps alone (core: no I/O).

Loggers lose rows (a full buffer, a radio link, a card write stall) and clocks run at another rate than the
datasheet says. :func:`imu_timing` finds

* gaps: intervals longer than ``gap_factor`` times the nominal interval (1 / ``sensors.imu.rate_hz``), each as
  an :class:`ImuGap` (last stamp before, first stamp after, samples missing at the nominal rate);
* the measured rate (1 / median interval) and whether it differs from the nominal one by more than
  ``rate_tolerance`` (relative).

:func:`stamp_outliers` finds stamps far outside the others (a corrupted row stamped 1e7 s in a 200 s file),
which the readers report as read errors naming the line. The result sits on :attr:`skinav_graph.data.samples.Run.imu_timing`
so that the solvers and every output read the same facts: ``run.imu_timing.gaps`` is a tuple of
``(start_s, end_s, missing_samples)`` records.

The gap is measured against the configured interval, or against the measured one when the two rates disagree
(a stream at half the configured rate would otherwise be one gap per sample). The rate itself never enters the
solvers' models: noise densities are applied over each sample's actual interval.

:func:`bridge_gaps` fills each gap with its missing samples so that the solvers see the gap as what it is —
motion nobody measured — rather than the first sample after it held for the whole gap (the interval-end
convention would otherwise stretch that sample over the gap, although it covers only its own interval). The
missing samples are spaced evenly and take the values of the best of a few local polynomial fits to the
samples on both sides (``GAP_RULES``: the straight line between the neighbours, lines and quadratics fitted
to 5–20 samples per side). Which fit is best, and how far off it is, the run's own signal says: every rule
bridges "virtual gaps" of the same length placed at every sample within ``window_s`` of the gap (where the
samples are there), and per sensor axis the rule with the smallest RMS error of the mean over the gap wins;
that RMS is the 1-sigma the solvers give the gap (:mod:`skinav_graph.models.imu`). Around a turn-rich stretch
of a giant slalom (seed 1) the best rule misses the mean roll rate over a 0.5 s gap by 4 °/s RMS and over a
2 s gap by 30 °/s; at rest by the noise alone.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

DEFAULT_GAP_FACTOR = 1.5
DEFAULT_RATE_TOLERANCE = 0.02
OUTLIER_MIN_MARGIN_S = 600.0


class ImuGap(NamedTuple):
    """Samples missing between two stamps: ``start_s`` is the last stamp before, ``end_s`` the first after."""

    start_s: float
    end_s: float
    missing_samples: int

    @property
    def length_s(self) -> float:
        return self.end_s - self.start_s


@dataclass(frozen=True)
class ImuTiming:
    """What the stamps of one IMU recording say about its timing (see the module docstring)."""

    samples: int
    nominal_rate_hz: float | None        # configured (sensors.imu.rate_hz); None: not known
    measured_rate_hz: float              # 1 / median interval
    gap_factor: float
    rate_tolerance: float
    gaps: tuple[ImuGap, ...] = ()
    bridges: tuple["GapBridge", ...] = ()   # how each gap was bridged (set with the problem, bridge_gaps)
    held: bool = False                      # the gaps were not bridged: the first sample after each is held over it

    @property
    def missing_samples(self) -> int:
        return int(sum(g.missing_samples for g in self.gaps))

    @property
    def rate_mismatch(self) -> bool:
        if self.nominal_rate_hz is None:
            return False
        return abs(self.measured_rate_hz / self.nominal_rate_hz - 1.0) > self.rate_tolerance

    @property
    def ok(self) -> bool:
        return not self.gaps and not self.rate_mismatch

    def describe(self) -> list[str]:
        """One line per finding, for the printout and the report ([] when the timing is clean)."""
        out = []
        if self.rate_mismatch:
            out.append(f"IMU rate {self.measured_rate_hz:.3f} Hz measured, {self.nominal_rate_hz:g} Hz configured "
                       f"(sensors.imu.rate_hz): the stamps and the configured rate disagree by "
                       f"{100 * (self.measured_rate_hz / self.nominal_rate_hz - 1):+.1f} %; gaps are measured "
                       f"against the measured interval, the noise models use each sample's actual interval")
        for g in self.gaps:
            what = self.treatment(g)
            out.append(f"IMU gap at {g.start_s:.3f} s: {g.length_s:.3f} s without samples "
                       f"({g.missing_samples} missing)" + (f"; {what}" if what else ""))
        return out

    def treatment(self, gap: ImuGap) -> str:
        """What the solvers did about ``gap`` ("" when the run has not been prepared for solving)."""
        for b in self.bridges:
            if b.gap == gap:
                return b.describe()
        return "the first sample after it is held over the gap (model.imu.gaps.bridge: false)" if self.held else ""

    def as_dict(self) -> dict:
        bridged = {b.gap: b for b in self.bridges}
        return {"samples": self.samples, "nominal_rate_hz": self.nominal_rate_hz,
                "measured_rate_hz": self.measured_rate_hz, "rate_mismatch": self.rate_mismatch,
                "gap_factor": self.gap_factor, "missing_samples": self.missing_samples,
                "gaps": [{"start_s": g.start_s, "end_s": g.end_s, "length_s": g.length_s,
                          "missing_samples": g.missing_samples,
                          "bridged": bridged[g].as_dict() if g in bridged else None,
                          "held": self.held} for g in self.gaps]}


def imu_timing(t_s: np.ndarray, nominal_rate_hz: float | None = None, *, gap_factor: float = DEFAULT_GAP_FACTOR,
               rate_tolerance: float = DEFAULT_RATE_TOLERANCE) -> ImuTiming:
    """Gaps and rate of strictly increasing stamps ``t_s`` (s) against the nominal rate (Hz)."""
    t = np.asarray(t_s, float)
    dt = np.diff(t)
    measured = float(1.0 / np.median(dt)) if dt.size else float("nan")
    out = ImuTiming(len(t), nominal_rate_hz, measured, gap_factor, rate_tolerance)
    nominal_dt = 1.0 / nominal_rate_hz if nominal_rate_hz and not out.rate_mismatch else 1.0 / measured
    idx = np.flatnonzero(dt > gap_factor * nominal_dt)
    gaps = tuple(ImuGap(float(t[i]), float(t[i + 1]), max(int(round(dt[i] / nominal_dt)) - 1, 1)) for i in idx)
    return replace(out, gaps=gaps)


def stamp_outliers(t_s: np.ndarray) -> np.ndarray:
    """Indices of stamps far outside the others: farther from the bulk (1st to 99th percentile) than the bulk
    is long, and at least ``OUTLIER_MIN_MARGIN_S``. Order is not assumed."""
    t = np.asarray(t_s, float)
    if t.size < 3:
        return np.zeros(0, np.int64)
    lo = np.percentile(t, 1.0, method="higher")       # 'higher'/'lower': one wild stamp never sets the bulk
    hi = np.percentile(t, 99.0, method="lower")
    margin = max(hi - lo, OUTLIER_MIN_MARGIN_S)
    return np.flatnonzero((t < lo - margin) | (t > hi + margin))


# ---- bridging ------------------------------------------------------------------------------------------------
# (samples per side, polynomial degree) of the candidate fits; (1, 1) is the straight line between the neighbours
GAP_RULES = ((1, 1), (10, 1), (20, 1), (5, 2), (10, 2), (20, 2))
DEFAULT_GAP_WINDOW_S = 10.0
MIN_TRIALS = 20
_SENSORS = ("accel", "gyro")


def rule_name(rule: tuple[int, int]) -> str:
    k, d = rule
    if rule == (1, 1):
        return "line between the neighbours"
    return f"{('line', 'quadratic')[d - 1]} fit to {k} samples per side"


class GapBridge(NamedTuple):
    """How one gap was bridged: ``count`` samples from index ``first`` of the bridged record, per sensor and
    axis the rule (index into ``GAP_RULES``) and the 1-sigma of the mean over the gap (SI) from ``trials``
    virtual gaps (0: too few samples around; σ is then the spread of the whole record)."""

    gap: ImuGap
    first: int
    count: int
    accel_rule: tuple[int, int, int]
    gyro_rule: tuple[int, int, int]
    accel_sigma: tuple[float, float, float]      # m/s²
    gyro_sigma: tuple[float, float, float]       # rad/s
    trials: int

    @property
    def unknown_s(self) -> float:
        """Time the filled samples cover: the gap less the interval of the first real sample after it."""
        return self.gap.length_s * self.count / (self.count + 1)

    def describe(self) -> str:
        rules = sorted({GAP_RULES[r] for r in self.accel_rule + self.gyro_rule})
        src = (f"{self.trials} virtual gaps of that length around it" if self.trials
               else "the spread of the whole record (too few samples around it)")
        return (f"bridged with {self.count} samples ({'; '.join(rule_name(r) for r in rules)}), modelled as "
                f"unknown: 1-sigma of the mean over the gap {_fmt3(self.accel_sigma, 1.0)} m/s², "
                f"{_fmt3(self.gyro_sigma, 180.0 / np.pi)} °/s (x, y, z; from {src})")

    def as_dict(self) -> dict:
        return {"samples_filled": self.count, "unknown_s": self.unknown_s, "trials": self.trials,
                "accel_rule": [rule_name(GAP_RULES[r]) for r in self.accel_rule],
                "gyro_rule": [rule_name(GAP_RULES[r]) for r in self.gyro_rule],
                "accel_sigma_mps2": list(self.accel_sigma),
                "gyro_sigma_dps": [float(np.degrees(v)) for v in self.gyro_sigma]}


def _fmt3(v, k: float) -> str:
    return "/".join(f"{x * k:.3g}" for x in v)


@dataclass(frozen=True, eq=False)
class BridgedImu:
    """An IMU record with its gaps filled (sensor axes). ``source[j]`` is the index of sample j in the original
    record, -1 for a filled one."""

    t_s: np.ndarray
    specific_force: np.ndarray
    angular_rate: np.ndarray
    source: np.ndarray
    bridges: tuple[GapBridge, ...]

    @property
    def filled(self) -> np.ndarray:
        return self.source < 0


def _rule_weights(rule: tuple[int, int], m: int) -> np.ndarray:
    """(m, 2k) weights giving the fitted values at the m missing samples from k known samples on each side."""
    k, d = rule
    u_known = np.concatenate([np.arange(-k + 1, 1), np.arange(m + 1, m + k + 1)]) / (m + 1.0)
    u_in = np.arange(1, m + 1) / (m + 1.0)
    V = np.vander(u_known, d + 1)
    return np.vander(u_in, d + 1) @ np.linalg.pinv(V)


def _neighbours(a, m: int, k: int) -> np.ndarray:
    """Indices of k known samples on each side of virtual gap positions ``a`` in a complete record (the m samples
    a+1 .. a+m taken as missing)."""
    a = np.atleast_1d(a)
    off = np.concatenate([np.arange(-k + 1, 1), np.arange(m + 1, m + k + 1)])
    return a[:, None] + off[None, :]


def _select(x: np.ndarray, m: int, rules: list[int], trials: np.ndarray) -> tuple[list[int], list[float]]:
    """Per axis, the rule with the smallest RMS error of the mean on the virtual gaps ``trials`` and that RMS."""
    c = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(x, axis=0)])
    true_mean = (c[trials + m + 1] - c[trials + 1]) / m
    rms = []
    for r in rules:
        w = _rule_weights(GAP_RULES[r], m).mean(axis=0)
        pred = np.einsum("pk,pka->pa", np.broadcast_to(w, (trials.size, w.size)),
                         x[_neighbours(trials, m, GAP_RULES[r][0])])
        rms.append(np.sqrt(np.mean((pred - true_mean) ** 2, axis=0)))
    rms = np.array(rms)                                   # (rules, 3)
    best = np.argmin(rms, axis=0)
    return [rules[i] for i in best], [float(rms[i, ax]) for ax, i in enumerate(best)]


def bridge_gaps(t_s: np.ndarray, specific_force: np.ndarray, angular_rate: np.ndarray, gaps: tuple[ImuGap, ...],
                window_s: float = DEFAULT_GAP_WINDOW_S) -> BridgedImu:
    """Fill every gap of ``gaps`` (found in ``t_s``) with its missing samples, by the rules of the module
    docstring: (N, 3) sensor-axis specific force (m/s²) and angular rate (rad/s) in, the bridged record out."""
    t = np.asarray(t_s, float)
    x = {"accel": np.asarray(specific_force, float), "gyro": np.asarray(angular_rate, float)}
    n = len(t)
    starts = np.searchsorted(t, [g.start_s for g in gaps])
    gap_interval = np.zeros(max(n - 1, 0), bool)
    gap_interval[starts] = True
    cum_gap = np.concatenate([[0], np.cumsum(gap_interval)])
    kmax = max(k for k, _ in GAP_RULES)
    pieces_t, pieces_f, pieces_w, pieces_src, bridges = [], [], [], [], []
    prev, offset = 0, 0
    for g, a in zip(gaps, starts.tolist()):
        b, m = a + 1, int(g.missing_samples)
        # the rules whose neighbours are all there (no other gap, inside the record)
        lo = int(starts[starts < a].max()) + 1 if (starts < a).any() else 0
        hi = int(starts[starts > a].min()) if (starts > a).any() else n - 1
        rules = [i for i, (k, _) in enumerate(GAP_RULES) if a - k + 1 >= lo and b + k - 1 <= hi] or [0]
        # virtual gaps: every position whose whole span (kmax each side) is free of gaps, within the window
        cand = np.arange(kmax - 1, n - m - kmax)
        span_ok = cum_gap[cand + m + kmax] - cum_gap[cand - kmax + 1] == 0 if cand.size else cand.astype(bool)
        cand = cand[span_ok]
        near = cand[np.abs(t[cand] - t[a]) <= window_s]
        trials = near if near.size >= MIN_TRIALS else cand
        fill = {}
        rule_of, sigma_of = {}, {}
        for sensor, xs in x.items():
            if trials.size >= MIN_TRIALS:
                rule_of[sensor], sigma_of[sensor] = _select(xs, m, rules, trials)
            else:
                rule_of[sensor], sigma_of[sensor] = [0, 0, 0], [float(v) for v in np.std(xs, axis=0)]
            vals = np.empty((m, 3))
            for ax in range(3):
                r = GAP_RULES[rule_of[sensor][ax]]
                known = np.concatenate([np.arange(a - r[0] + 1, a + 1), np.arange(b, b + r[0])])
                vals[:, ax] = _rule_weights(r, m) @ xs[known, ax]
            fill[sensor] = vals
        tt = t[a] + (t[b] - t[a]) * np.arange(1, m + 1) / (m + 1.0)
        pieces_t += [t[prev:b], tt]
        pieces_f += [x["accel"][prev:b], fill["accel"]]
        pieces_w += [x["gyro"][prev:b], fill["gyro"]]
        pieces_src += [np.arange(prev, b), np.full(m, -1)]
        offset += b - prev
        bridges.append(GapBridge(g, offset, m, tuple(rule_of["accel"]), tuple(rule_of["gyro"]),
                                 tuple(sigma_of["accel"]), tuple(sigma_of["gyro"]),
                                 int(trials.size) if trials.size >= MIN_TRIALS else 0))
        offset += m
        prev = b
    pieces_t.append(t[prev:])
    pieces_f.append(x["accel"][prev:])
    pieces_w.append(x["gyro"][prev:])
    pieces_src.append(np.arange(prev, n))
    return BridgedImu(np.concatenate(pieces_t), np.concatenate(pieces_f), np.concatenate(pieces_w),
                      np.concatenate(pieces_src).astype(np.int64), tuple(bridges))


__all__ = ["ImuGap", "ImuTiming", "imu_timing", "stamp_outliers", "DEFAULT_GAP_FACTOR", "DEFAULT_RATE_TOLERANCE",
           "GapBridge", "BridgedImu", "bridge_gaps", "GAP_RULES", "DEFAULT_GAP_WINDOW_S", "rule_name"]
