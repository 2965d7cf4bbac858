"""IMU saturation: samples at the sensor's range, found on the samples alone, and their peaks reconstructed.

A MEMS gyro or accelerometer reports at most its range: a slalom turn whose roll rate reaches 400 °/s on a
±300 °/s gyro reads as a flat top at 300 °/s, and a solver that takes it as measured loses the rotation above
the range. :func:`detect_saturation` finds such samples per sensor axis (the IMU's own axes, where the clipping
happens) by two rules:

* the range is known (``sensors.imu.gyro_range_dps`` / ``accel_range_mps2`` or the profile's): a sample is
  saturated when ``|x| >= (1 - margin) * range`` — the margin (1 % by default) takes a device whose clip level
  sits slightly below its nominal range — unless the axis reads beyond ``(1 + margin) * range`` on that side:
  then the sensor does not clip at the configured range there (a note says so) and only flat tops count;
* whatever the range: a run of at least ``flat_samples`` identical values at the record's extreme of an axis
  (its largest or smallest value) is a flat top: the axis is saturated at that level on that side, with the
  same margin. Levels below ``MIN_GYRO_RANGE_RADPS`` / ``MIN_ACCEL_RANGE_MPS2`` (no real sensor range is
  smaller) are not taken, so quantised values at rest never count.

Contiguous saturated samples of one axis form a :class:`ClippedStretch`. :func:`reconstruct_peaks` then treats
each stretch as unknown above what was read and reconstructs it with stated physical assumptions: inside a
stretch the true signal has one peak (a turn's body-rate or acceleration peak does not oscillate within tens of
milliseconds), and it lies below one of two bounds drawn from the unclipped samples on each side — the tangent
lines at the edges (a concave peak, what the top of a peak is when the range is near it) or lines rising and
falling as fast as the steeper of the two flanks (a fast rise and a slow convex decay, what a range far below
the peak cuts: the simulated slalom clipped at 120 °/s). The quadratic that fits those samples is the smoothest
peak; the reconstruction goes a third of the way from it to the upper bound, and since the true mean excess
over the stretch lies between 0 and the bound's, its 1-sigma is a third of the larger distance to either end
(3σ spans the whole bracket), combined with the fit's own noise. Measured on the simulated giant slaloms
clipped at 100–150 °/s: the reconstructed mean excess is off by 0.4–0.85 σ RMS, at most 1.8 σ; on the slalom
clipped at 120 °/s (roll-rate peaks of 350–390 °/s) 1.1 σ, where the concave bound alone missed half the
excess. Both solvers inflate the clipped axes' noise by
that σ (:mod:`skinav_graph.models.imu`). Core: no I/O.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

SENSORS = ("accel", "gyro")
DEFAULT_MARGIN = 0.01
DEFAULT_FLAT_SAMPLES = 3
DEFAULT_FIT_SAMPLES = 5
MIN_GYRO_RANGE_RADPS = math.radians(50.0)
MIN_ACCEL_RANGE_MPS2 = 15.0
_UNITS = {"accel": ("m/s²", 1.0), "gyro": ("°/s", 180.0 / math.pi)}
_AXES = "xyz"


class ClippedStretch(NamedTuple):
    """Samples ``start:stop`` of one sensor axis at the range ``level`` (signed, SI), found by ``rule``
    ("range" or "flat_top"). After :func:`reconstruct_peaks`: the reconstructed mean excess above the level
    and its 1-sigma (SI; NaN before)."""

    sensor: str
    axis: int
    start: int
    stop: int
    level: float
    rule: str
    excess_mean: float = math.nan
    excess_sigma: float = math.nan

    @property
    def samples(self) -> int:
        return self.stop - self.start


@dataclass(frozen=True, eq=False)
class Saturation:
    """Saturated samples of one IMU record (sensor axes) and the rule that found them."""

    t_s: np.ndarray                      # (N,) sample times, for the spans
    accel_mask: np.ndarray               # (N, 3) bool
    gyro_mask: np.ndarray                # (N, 3) bool
    stretches: tuple[ClippedStretch, ...]
    accel_range: float | None            # configured ranges (None: not known)
    gyro_range: float | None
    margin: float = DEFAULT_MARGIN
    flat_samples: int = DEFAULT_FLAT_SAMPLES
    treated: bool = False                # the stretches were reconstructed and are modelled as unknown
    prepared: bool = False               # set up for solving (treated, or taken as measured when not)
    notes: tuple[str, ...] = field(default=())

    def mask(self, sensor: str) -> np.ndarray:
        return self.accel_mask if sensor == "accel" else self.gyro_mask

    @property
    def samples(self) -> int:
        """IMU samples with at least one saturated axis."""
        return int((self.accel_mask.any(axis=1) | self.gyro_mask.any(axis=1)).sum())

    @property
    def ok(self) -> bool:
        return not self.stretches

    def _span(self, st: list[ClippedStretch]) -> tuple[float, float]:
        return float(self.t_s[min(s.start for s in st)]), float(self.t_s[max(s.stop for s in st) - 1])

    def summary(self) -> dict:
        """Per sensor: saturated samples, stretches, time span, per-axis counts, levels, largest excess σ."""
        out = {}
        for sensor in SENSORS:
            st = [s for s in self.stretches if s.sensor == sensor]
            if not st:
                continue
            m = self.mask(sensor)
            unit, k = _UNITS[sensor]
            t0, t1 = self._span(st)
            out[sensor] = {
                "samples": int(m.any(axis=1).sum()), "stretches": len(st), "start_s": t0, "end_s": t1,
                "axes": {_AXES[a]: int(m[:, a].sum()) for a in range(3) if m[:, a].any()},
                "levels": sorted({round(s.level * k, 6) for s in st}), "unit": unit,
                "rules": sorted({s.rule for s in st}),
                "max_excess_mean": _nanmax([s.excess_mean * k for s in st]),
                "max_excess_sigma": _nanmax([s.excess_sigma * k for s in st])}
        return out

    def describe(self) -> list[str]:
        """One line per saturated sensor, for the printout and the report ([] when nothing is saturated)."""
        lines = []
        for sensor, d in self.summary().items():
            unit = d["unit"]
            axes = ", ".join(f"{a} {n}" for a, n in d["axes"].items())
            levels = "/".join(f"{v:+.4g}" for v in d["levels"])
            rule = (f"range {levels} {unit} (margin {100 * self.margin:g} %)" if d["rules"] == ["range"]
                    else f"flat tops at {levels} {unit}")
            if self.treated:
                what = (f"; peaks reconstructed and treated as unknown (mean excess up to "
                        f"{d['max_excess_mean']:.3g} {unit}, its 1-sigma up to {d['max_excess_sigma']:.3g} {unit})")
            else:
                what = "; taken as measured (model.imu.saturation.treat: false)" if self.prepared else ""
            lines.append(f"IMU {sensor} saturated: {d['samples']} samples ({axes}) in {d['stretches']} stretches "
                         f"from {d['start_s']:.3f} to {d['end_s']:.3f} s at {rule}{what}")
        return lines + list(self.notes)

    def as_dict(self) -> dict:
        return {"samples": self.samples, "treated": self.treated, "prepared": self.prepared, "margin": self.margin,
                "flat_samples": self.flat_samples, "accel_range_mps2": self.accel_range,
                "gyro_range_dps": None if self.gyro_range is None else math.degrees(self.gyro_range),
                "sensors": self.summary(),
                "stretches": [{"sensor": s.sensor, "axis": _AXES[s.axis], "start_s": float(self.t_s[s.start]),
                               "end_s": float(self.t_s[s.stop - 1]), "samples": s.samples,
                               "level": s.level * _UNITS[s.sensor][1], "rule": s.rule,
                               "excess_mean": s.excess_mean * _UNITS[s.sensor][1],
                               "excess_sigma": s.excess_sigma * _UNITS[s.sensor][1]} for s in self.stretches]}


def _nanmax(values) -> float:
    v = [x for x in values if np.isfinite(x)]
    return float(max(v)) if v else math.nan


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(starts, stops) of the True runs of a 1-D bool array."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def _axis_levels(x: np.ndarray, rng: float | None, min_level: float, flat_samples: int, margin: float
                 ) -> tuple[list[tuple[float, str]], list[float]]:
    """Signed clip levels of one axis — ±range when known, and the flat tops at the extremes — and the signed
    extremes beyond the range (the sensor did not clip at the configured range on that side)."""
    levels: list[tuple[float, str]] = []
    beyond: list[float] = []
    if rng is not None and np.isfinite(rng):
        for lv, ext in ((float(rng), float(x.max())), (-float(rng), float(x.min()))):
            if math.copysign(1.0, lv) * ext > (1.0 + margin) * abs(lv):
                beyond.append(ext)
            else:
                levels.append((lv, "range"))
    for ext in (float(x.max()), float(x.min())):
        if abs(ext) < min_level or any(np.sign(lv) == np.sign(ext) for lv, _ in levels):
            continue
        starts, stops = _runs(x == ext)
        if starts.size and int((stops - starts).max()) >= flat_samples:
            levels.append((ext, "flat_top"))
    return levels, beyond


def detect_saturation(t_s: np.ndarray, specific_force: np.ndarray, angular_rate: np.ndarray, *,
                      accel_range: float | None = None, gyro_range: float | None = None,
                      margin: float = DEFAULT_MARGIN, flat_samples: int = DEFAULT_FLAT_SAMPLES) -> Saturation:
    """Saturated samples of (N, 3) sensor-axis specific force (m/s²) and angular rate (rad/s) by the rules of
    the module docstring; ranges in SI (None or inf: not known)."""
    t = np.asarray(t_s, float)
    masks, stretches, notes = {}, [], []
    for sensor, x, rng, min_level in (("accel", specific_force, accel_range, MIN_ACCEL_RANGE_MPS2),
                                      ("gyro", angular_rate, gyro_range, MIN_GYRO_RANGE_RADPS)):
        x = np.asarray(x, float)
        m = np.zeros(x.shape, bool)
        unit, k = _UNITS[sensor]
        for a in range(3):
            levels, beyond = _axis_levels(x[:, a], rng, min_level, flat_samples, margin)
            for ext in beyond:
                notes.append(f"IMU {sensor} {_AXES[a]}: values up to {ext * k:+.4g} {unit}, beyond the configured "
                             f"range ±{rng * k:.4g} {unit}: the sensor does not clip there (only flat tops count)")
            for level, rule in levels:
                hit = np.sign(level) * x[:, a] >= (1.0 - margin) * abs(level)
                m[:, a] |= hit
                stretches += [ClippedStretch(sensor, a, int(i), int(j), level, rule) for i, j in zip(*_runs(hit))]
        masks[sensor] = m
    stretches.sort(key=lambda s: (s.start, SENSORS.index(s.sensor), s.axis))
    finite = lambda r: None if r is None or not np.isfinite(r) else float(r)   # noqa: E731
    return Saturation(t, masks["accel"], masks["gyro"], tuple(stretches), finite(accel_range), finite(gyro_range),
                      margin, flat_samples, notes=tuple(notes))


def _fit(u: np.ndarray, y: np.ndarray, deg: int):
    """Least-squares polynomial (numpy.polynomial) and its residual standard deviation."""
    p = np.polynomial.Polynomial.fit(u, y, deg)
    dof = max(len(u) - deg - 1, 1)
    return p, float(np.sqrt(np.sum((p(u) - y) ** 2) / dof))


def reconstruct_peaks(sat: Saturation, specific_force: np.ndarray, angular_rate: np.ndarray,
                      fit_samples: int = DEFAULT_FIT_SAMPLES) -> tuple[np.ndarray, np.ndarray, Saturation]:
    """(specific force, angular rate, saturation with excess and σ per stretch): copies of the (N, 3) sensor-axis
    signals with every clipped stretch replaced by its peak reconstruction (module docstring).

    The fit uses up to ``fit_samples`` unsaturated samples on each side (fewer at the record's ends or next to
    another stretch). With one side only, the tangent line of that side bounds the peak; with none, the
    excess is taken as unknown up to half the level (σ = level/4) and the level is kept."""
    out = {"accel": np.array(specific_force, float), "gyro": np.array(angular_rate, float)}
    done = []
    for s in sat.stretches:
        x = out[s.sensor][:, s.axis]
        free = ~sat.mask(s.sensor)[:, s.axis]
        n = len(x)
        left = np.arange(max(s.start - fit_samples, 0), s.start)
        left = left[free[left]][-fit_samples:] if left.size else left
        if left.size and left[-1] != s.start - 1:
            left = left[:0]
        right = np.arange(s.stop, min(s.stop + fit_samples, n))
        right = right[free[right]] if right.size else right
        if right.size and right[0] != s.stop:
            right = right[:0]
        sign = math.copysign(1.0, s.level)
        meas = sign * x[s.start:s.stop]          # what was read: the level, or just below it inside the margin
        u_in = np.arange(s.start, s.stop, dtype=float)
        noise = 0.0
        tangents, steep, slope = [], [], 0.0
        for side, edge, direction in ((left, s.start - 1.0, 1.0), (right, float(s.stop), -1.0)):
            if side.size >= 2:
                line, r = _fit(side.astype(float), sign * x[side], 1)
                tangents.append(line(u_in))
                steep.append((edge, float(line(edge)), direction))
                slope = max(slope, direction * float(line(edge + 1.0) - line(edge)))
                noise = max(noise, r)
        if left.size >= 2 and right.size >= 2:
            u = np.concatenate([left, right]).astype(float)
            quad, r = _fit(u, sign * x[np.concatenate([left, right])], 2)
            noise = max(noise, r)
            recon = np.maximum(quad(u_in), meas)
        else:
            recon = meas.copy()
        if tangents:
            # concave: below both tangents; or rising and falling as fast as the steeper flank (a fast rise and a
            # slow, convex decay when the range is far below the peak)
            fast = np.min(np.stack([v + slope * d * (u_in - e) for e, v, d in steep]), axis=0)
            bound = np.maximum(np.maximum(np.min(np.stack(tangents), axis=0), fast), recon)
            recon = recon + (bound - recon) / 3.0
            excess, upper = float(np.mean(recon - meas)), float(np.mean(bound - meas))
            sigma = max(upper - excess, excess) / 3.0
        else:
            excess, sigma = 0.0, 0.25 * abs(s.level)
        sigma = math.hypot(sigma, noise / math.sqrt(max(left.size + right.size, 1)))
        x[s.start:s.stop] = sign * recon
        done.append(s._replace(excess_mean=excess, excess_sigma=sigma))
    return out["accel"], out["gyro"], replace(sat, stretches=tuple(done), treated=True, prepared=True)


__all__ = ["Saturation", "ClippedStretch", "detect_saturation", "reconstruct_peaks", "DEFAULT_MARGIN",
           "DEFAULT_FLAT_SAMPLES", "DEFAULT_FIT_SAMPLES", "MIN_GYRO_RANGE_RADPS", "MIN_ACCEL_RANGE_MPS2"]
