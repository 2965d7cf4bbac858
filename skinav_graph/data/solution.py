"""What a solver returns: named trajectories, the measurement innovations and run statistics.

Every solver (``ekf_rts``, ``graph_batch``, ``graph_isam2``, ...) is a function ``Run -> SolverOutput``;
nothing downstream (evaluation, files, reports, Rerun) knows which solver made it.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .samples import Trajectory, _array, _times
from ..core.errors import DataError

# Measurement kinds that solvers report innovations for.
INNOVATION_KINDS = ("gnss_pos", "gnss_vel", "mag", "zupt", "pseudorange", "range_rate", "carrier")
# Component names and units of each kind (GNSS and ZUPT in n = N, E, D; the magnetometer in the body frame; a
# raw GNSS measurement is one number per satellite, ``label`` naming it).
INNOVATION_AXES = {"gnss_pos": ("n", "e", "d"), "gnss_vel": ("n", "e", "d"), "mag": ("x", "y", "z"),
                   "zupt": ("n", "e", "d"), "pseudorange": ("r",), "range_rate": ("r",),
                   "carrier": ("r",)}
INNOVATION_UNITS = {"gnss_pos": "m", "gnss_vel": "m/s", "mag": "uT", "zupt": "m/s", "pseudorange": "m",
                    "range_rate": "m/s", "carrier": "m"}


@dataclass(frozen=True, eq=False)
class Innovations:
    """Innovations (measured − predicted) of one measurement kind, with their predicted 1-sigma.

    For a filter ``sigma`` is sqrt(diag(S)) of the innovation covariance and ``nis`` is νᵀS⁻¹ν; for a
    smoother they are the post-fit residuals and their whitened squared norm. ``accepted`` is False where
    a gate rejected the measurement (rejected measurements are recorded, never dropped silently).
    Components are in the n frame (N, E, D) for GNSS and the body frame for the magnetometer.
    """

    kind: str
    t_s: np.ndarray
    residual: np.ndarray     # (M, k)
    sigma: np.ndarray        # (M, k)
    nis: np.ndarray          # (M,)
    accepted: np.ndarray     # (M,) bool
    label: np.ndarray | None = None   # (M,) str: the satellite of each row (raw GNSS kinds)

    def __post_init__(self) -> None:
        if self.kind not in INNOVATION_KINDS:
            raise DataError(f"Innovations.kind: expected one of {INNOVATION_KINDS}, got {self.kind!r}")
        o = f"Innovations[{self.kind}]"
        object.__setattr__(self, "t_s", _array("t_s", o, self.t_s, (-1,)))
        object.__setattr__(self, "residual", _array("residual", o, self.residual, (-1, None)))
        object.__setattr__(self, "sigma", _array("sigma", o, self.sigma, (-1, None)))
        object.__setattr__(self, "nis", _array("nis", o, self.nis, (-1,)))
        object.__setattr__(self, "accepted", _array("accepted", o, self.accepted, (-1,), dtype=bool))
        n = len(self.t_s)
        for name in ("residual", "sigma", "nis", "accepted"):
            if getattr(self, name).shape[0] != n:
                raise DataError(f"{o}.{name}: {getattr(self, name).shape[0]} rows but t_s has {n}")
        if self.label is not None:
            object.__setattr__(self, "label", np.asarray(self.label, str))
            if self.label.shape != (n,):
                raise DataError(f"{o}.label: expected ({n},), got {self.label.shape}")
        if self.residual.shape != self.sigma.shape:
            raise DataError(f"{o}: residual {self.residual.shape} and sigma {self.sigma.shape} differ in shape")

    def __len__(self) -> int:
        return len(self.t_s)


@dataclass(frozen=True)
class Calibration:
    """What a solver estimated of the sensors' calibration, with 1-sigma, under the same names for every solver
    (summary.json ``stats.calibration``, the solve printout, the report). None where it was not estimated.

    ``time_offset_gnss_s``: the IMU's clock reads late against GPS time by this (correct a file by
    ``inputs.imu.time_offset_s = −value``); ``time_offset_mag_s``: the magnetometer sample stamped t was taken at
    IMU time t + value (:mod:`skinav_graph.models.timing`). ``local_field``: the local magnetic field against the
    reference model (declination, inclination, magnitude differences with σ, and the field in NED;
    :meth:`skinav_graph.models.magnetometer.MagModel.field_summary`). ``recentred``: how often the solver solved again on
    stamps shifted by a large offset; ``bound_hit``: an offset was held at ``model.time_offset.max_abs_s``."""

    time_offset_gnss_s: float | None = None
    time_offset_gnss_sigma_s: float | None = None
    time_offset_mag_s: float | None = None
    time_offset_mag_sigma_s: float | None = None
    local_field: dict | None = None
    recentred: int = 0
    bound_hit: bool = False

    def to_dict(self) -> dict:
        f = lambda v: None if v is None else float(v)
        return {"time_offset_gnss_s": f(self.time_offset_gnss_s),
                "time_offset_gnss_sigma_s": f(self.time_offset_gnss_sigma_s),
                "time_offset_mag_s": f(self.time_offset_mag_s),
                "time_offset_mag_sigma_s": f(self.time_offset_mag_sigma_s),
                "local_field": None if self.local_field is None else dict(self.local_field),
                "recentred": int(self.recentred), "bound_hit": bool(self.bound_hit)}

    def describe(self) -> str:
        """One line for the printout ("" when nothing was estimated)."""
        parts = []
        if self.time_offset_gnss_s is not None:
            parts.append(f"IMU late against GNSS by {1e3 * self.time_offset_gnss_s:+.1f} ± "
                         f"{1e3 * self.time_offset_gnss_sigma_s:.1f} ms")
        if self.time_offset_mag_s is not None:
            parts.append(f"magnetometer against IMU {1e3 * self.time_offset_mag_s:+.1f} ± "
                         f"{1e3 * self.time_offset_mag_sigma_s:.1f} ms")
        lf = self.local_field
        if lf is not None and "declination_sigma_deg" in lf:
            parts.append(f"local field against WMM: declination {lf['declination_deg']:+.2f} ± "
                         f"{lf['declination_sigma_deg']:.2f}°, inclination {lf['inclination_deg']:+.2f} ± "
                         f"{lf['inclination_sigma_deg']:.2f}°, magnitude {lf['magnitude_uT']:+.2f} ± "
                         f"{lf['magnitude_sigma_uT']:.2f} µT")
        if self.bound_hit:
            parts.append("a time offset reached its bound (model.time_offset.max_abs_s)")
        return "; ".join(parts)


@dataclass(frozen=True)
class SolverStats:
    """The statistics every solver reports, under the same names (summary.json ``stats``, printout, report).

    ``iterations`` counts the optimizer's iterations over all passes (1 for a filter, which makes one forward
    and one backward pass); ``converged`` is False when an iteration limit stopped it; ``fallbacks`` names what
    had to be done differently from the plan (e.g. ``"qr"``: QR where Cholesky failed; ``"forced_gnss"``: a
    GNSS fix applied despite its gate after too many rejections). ``calibration`` holds the estimated time
    offsets and local magnetic field (:class:`Calibration`). ``details`` holds what only one solver has
    (keyframes, chunks, covariance epochs). Measurement counts come from the residuals
    (:meth:`SolverOutput.measurement_counts`), not from here, so they cannot disagree with them."""

    alignment_method: str
    heading_source: str
    magnetometer: str                 # "used" or why not
    iterations: int
    converged: bool
    fallbacks: tuple[str, ...] = ()
    state_dimension: int = 0
    details: dict = field(default_factory=dict)
    calibration: Calibration = field(default_factory=Calibration)

    def to_dict(self) -> dict:
        return {"alignment_method": self.alignment_method, "heading_source": self.heading_source,
                "magnetometer": self.magnetometer, "iterations": int(self.iterations),
                "converged": bool(self.converged), "fallbacks": list(self.fallbacks),
                "state_dimension": int(self.state_dimension), "calibration": self.calibration.to_dict(),
                "details": dict(self.details)}


def innovation_definition(solver: str) -> tuple[str, str]:
    """(what the residuals of ``solver`` are, what their sigma is): filters report innovations before the
    update with σ = sqrt(diag(S)), S = H P Hᵀ + R; smoothers (the factor graphs) post-fit residuals at the
    solution with σ = the measurement's own 1-sigma (sqrt(diag(R))), so their spread is below σ."""
    if solver.startswith("graph"):
        return "post-fit residual", "σ_meas"
    return "innovation", "√S"


@dataclass(frozen=True, eq=False)
class ReceiverClock:
    """A tightly coupled solver's receiver clock at the raw GNSS epochs it used (:mod:`skinav_graph.models.raw_gnss`):
    bias b (m, c·(receiver clock − GPS time) as the reference constellation sees it) and drift d (m/s), with 1σ;
    the inter-system bias of each further constellation (m, with σ; ``systems[0]`` is the reference), the clock
    jumps taken out of the pseudoranges before solving (time, step in m), and the frame offset of the fixes from
    the pseudoranges' frame (n frame NED, m, with σ) where it was estimated."""

    t_s: np.ndarray
    bias_m: np.ndarray
    bias_sigma_m: np.ndarray
    drift_mps: np.ndarray
    drift_sigma_mps: np.ndarray
    systems: tuple[str, ...] = ()
    isb_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    isb_sigma_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    jumps: tuple[tuple[float, float], ...] = ()
    frame_offset_n_m: np.ndarray | None = None
    frame_offset_sigma_m: np.ndarray | None = None

    def __post_init__(self) -> None:
        o = "ReceiverClock"
        t = _array("t_s", o, self.t_s, (-1,))
        object.__setattr__(self, "t_s", t)
        for name in ("bias_m", "bias_sigma_m", "drift_mps", "drift_sigma_mps"):
            object.__setattr__(self, name, _array(name, o, getattr(self, name), (len(t),)))

    def summary(self) -> dict:
        """What summary.json and the printout show: the clock's span and drift, the inter-system biases, jumps,
        the frame offset."""
        out = {"epochs": int(len(self.t_s)), "drift_mean_mps": float(np.mean(self.drift_mps)) if len(self.t_s) else None,
               "bias_first_m": float(self.bias_m[0]) if len(self.t_s) else None,
               "bias_last_m": float(self.bias_m[-1]) if len(self.t_s) else None,
               "inter_system_bias_m": {s: [float(v), float(e)] for s, v, e in
                                       zip(self.systems[1:], self.isb_m, self.isb_sigma_m)},
               "clock_jumps": [[float(t), float(v)] for t, v in self.jumps]}
        if self.frame_offset_n_m is not None:
            out["frame_offset_n_m"] = [float(v) for v in self.frame_offset_n_m]
            out["frame_offset_sigma_m"] = [float(v) for v in self.frame_offset_sigma_m]
        return out

    def describe(self, biases: bool = True) -> str:
        """One line: the mean drift (m/s and ns/s), the inter-system biases and frame offset (``biases``), jumps."""
        if not len(self.t_s):
            return "no receiver clock estimate"
        d = float(np.mean(self.drift_mps))
        parts = [f"receiver clock drift {d:+.3f} m/s ({d / C_LIGHT_MPS * 1e9:+.1f} ns/s)"]
        if biases and len(self.isb_m):
            parts.append("inter-system bias " + ", ".join(f"{s} {v:+.2f} ± {e:.2f} m" for s, v, e in
                                                          zip(self.systems[1:], self.isb_m, self.isb_sigma_m)))
        if self.jumps:
            parts.append(f"{len(self.jumps)} clock jump(s) taken out")
        if biases and self.frame_offset_n_m is not None:
            parts.append("frame offset N/E/D " + "/".join(f"{v:+.2f}" for v in self.frame_offset_n_m) + " ± "
                         + "/".join(f"{v:.2f}" for v in self.frame_offset_sigma_m) + " m")
        return "; ".join(parts)


# the clock in metres is c times the clock in seconds (nav.satellites.C_MPS, not imported here: it loads pyrtklib5)
C_LIGHT_MPS = 299792458.0
# the innovation kinds whose rows are one satellite each (carrier: its time difference from the previous epoch)
RAW_GNSS_KINDS = ("pseudorange", "range_rate", "carrier")


@dataclass(frozen=True, eq=False)
class SatelliteUse:
    """Which satellites a tightly coupled solver used at each raw GNSS epoch, read from its raw GNSS innovations
    (kinds ``RAW_GNSS_KINDS``, ``label`` = satellite), whichever solver made them: a satellite counts as
    *used* at an epoch when at least one of its measurements there was accepted, as *rejected* when every one it
    had there was rejected (by the filter's gate or the graph's robust kernel). ``counts`` holds, per satellite
    and kind, the measurements used and rejected (summary.json, the report's satellite table)."""

    t_s: np.ndarray                 # (E,) the epochs with raw measurements, run clock
    used: np.ndarray                # (E,) int: satellites used
    rejected: np.ndarray            # (E,) int: satellites whose every measurement was rejected
    satellites: tuple[str, ...]     # every satellite with a raw measurement, sorted
    counts: dict                    # {sat: {kind: {"used": n, "rejected": n}}}
    epochs_used: dict               # {sat: epochs at which it was used}
    _status: dict = field(default_factory=dict, repr=False)   # (epoch key, sat) -> status (see status())

    @staticmethod
    def _key(t_s) -> np.ndarray:
        return np.round(np.asarray(t_s, float) * 1e3).astype(np.int64)       # the epochs of a kind to the ms

    @classmethod
    def from_output(cls, out: "SolverOutput") -> "SatelliteUse | None":
        """None when the output has no labelled raw GNSS innovations (a loosely coupled solve)."""
        parts = [inn for inn in out.innovations if inn.kind in RAW_GNSS_KINDS and inn.label is not None and len(inn)]
        if not parts:
            return None
        key = np.concatenate([cls._key(inn.t_s) for inn in parts])
        sat = np.concatenate([inn.label for inn in parts])
        acc = np.concatenate([inn.accepted for inn in parts])
        t = np.concatenate([inn.t_s for inn in parts])
        sats, si = np.unique(sat, return_inverse=True)
        keys, first, ei = np.unique(key, return_index=True, return_inverse=True)
        pair = ei * len(sats) + si
        pairs, pi = np.unique(pair, return_inverse=True)
        any_acc = np.zeros(len(pairs), bool)
        np.logical_or.at(any_acc, pi, acc)
        any_rej = np.zeros(len(pairs), bool)
        np.logical_or.at(any_rej, pi, ~acc)
        pe = pairs // len(sats)
        used = np.bincount(pe[any_acc], minlength=len(keys))
        rejected = np.bincount(pe[~any_acc], minlength=len(keys))
        counts = {str(s): {} for s in sats}
        for inn in parts:
            for s_ in np.unique(inn.label):
                m = inn.label == s_
                counts[str(s_)][inn.kind] = {"used": int(inn.accepted[m].sum()), "rejected": int((~inn.accepted[m]).sum())}
        code = np.where(any_acc, np.where(any_rej, 3, 1), 2)
        status = {(int(keys[p // len(sats)]), str(sats[p % len(sats)])): int(c) for p, c in zip(pairs, code)}
        per_sat = np.bincount((pairs % len(sats))[any_acc], minlength=len(sats))
        return cls(t[first], used, rejected, tuple(str(s) for s in sats), counts,
                   {str(s): int(n) for s, n in zip(sats, per_sat)}, status)

    def status(self, t_s, sat) -> np.ndarray:
        """(N,) int of query rows (times on the run clock, satellites): 0 not used (no measurement of it in the
        solve: below a mask, not tracked, an epoch left out), 1 used, 2 rejected (every measurement of it there),
        3 used with one of its measurements rejected (e.g. the range rate, not the pseudorange)."""
        return np.array([self._status.get((k, str(s)), 0) for k, s in zip(self._key(t_s).tolist(), np.asarray(sat).tolist())],
                        int)

    def rejected_total(self) -> dict[str, int]:
        """{kind: measurements rejected} over every satellite."""
        out: dict[str, int] = {}
        for per in self.counts.values():
            for kind, c in per.items():
                out[kind] = out.get(kind, 0) + c["rejected"]
        return out

    def summary(self) -> dict:
        """What summary.json shows: epochs, satellites used per epoch (min, median, max), rejections per kind and
        per satellite."""
        return {"epochs": int(len(self.t_s)),
                "satellites_used_per_epoch": {"min": int(self.used.min()), "median": float(np.median(self.used)),
                                              "max": int(self.used.max())},
                "epochs_below_4_satellites": int((self.used < 4).sum()),
                "rejected": self.rejected_total(),
                "per_satellite": {s: {"epochs_used": self.epochs_used[s], **{k: dict(c) for k, c in per.items()}}
                                  for s, per in self.counts.items()}}

    def describe(self) -> str:
        """One line for the printout: satellites per epoch and the rejections (which satellites)."""
        tot = {k: sum(per[k]["used"] + per[k]["rejected"] for per in self.counts.values() if k in per)
               for k in RAW_GNSS_KINDS}
        rej = self.rejected_total()
        worst = sorted(((sum(c["rejected"] for c in per.values()), s) for s, per in self.counts.items()), reverse=True)
        worst = [f"{s} {n}" for n, s in worst if n][:4]
        few = int((self.used < 4).sum())
        return (f"satellites used per epoch {int(self.used.min())}–{int(self.used.max())} (median "
                f"{np.median(self.used):g}) over {len(self.t_s)} epochs" + (f", {few} below 4" if few else "")
                + "; rejected " + ", ".join(f"{k.replace('_', ' ')} {rej.get(k, 0)}/{tot[k]}" for k in RAW_GNSS_KINDS if tot[k])
                + (f" (most: {', '.join(worst)})" if worst else ""))


@dataclass(frozen=True, eq=False)
class SolverOutput:
    """One solver's result. ``solutions`` maps names that appear in metrics.json (e.g. ``ekf_forward``,
    ``ekf_rts``) to full-rate trajectories; ``final`` names the solver's best one."""

    solver: str
    solutions: dict[str, Trajectory]
    final: str
    stats: SolverStats
    innovations: tuple[Innovations, ...] = ()
    timings_s: dict[str, float] = field(default_factory=dict)
    quality: object = None           # skinav_graph.solvers.quality.Quality, set by solvers.run_solver
    clock: ReceiverClock | None = None   # tightly coupled: the receiver clock estimates
    # what the solver hands a solve of the same run again (skinav_graph.solvers.robust): its own, never written
    warm: object = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.final not in self.solutions:
            raise DataError(f"SolverOutput: final solution {self.final!r} is not among {list(self.solutions)}")

    @property
    def trajectory(self) -> Trajectory:
        return self.solutions[self.final]

    def innovations_of(self, kind: str) -> Innovations | None:
        for inn in self.innovations:
            if inn.kind == kind:
                return inn
        return None

    def satellite_use(self) -> SatelliteUse | None:
        """The satellites used and rejected per raw GNSS epoch (None when loosely coupled)."""
        return SatelliteUse.from_output(self)

    def measurement_counts(self) -> dict[str, dict[str, int]]:
        """{kind: {"used": accepted, "rejected": rejected}} from the residuals, for every kind reported."""
        return {inn.kind: {"used": int(inn.accepted.sum()), "rejected": int((~inn.accepted).sum())}
                for inn in self.innovations}

__all__ = ["Innovations", "ReceiverClock", "SatelliteUse", "RAW_GNSS_KINDS", "SolverOutput", "SolverStats", "Calibration", "innovation_definition", "INNOVATION_KINDS", "INNOVATION_AXES",
           "INNOVATION_UNITS", "_times"]
