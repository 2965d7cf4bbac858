"""What the sky left a tightly coupled solve (pure numpy; the report and the Rerun recording draw it): the satellites
used per raw GNSS epoch with the epochs that had none filled in, the stretches with fewer than a receiver needs for
its own fix, the simulator's masked sections, and every satellite's track across the sky with what the solver did
with it at each epoch.

Counts come from the solver's raw GNSS innovations only (:class:`~skinav_graph.data.solution.SatelliteUse`), so
they are the same for every solver family; the tracks need the run's raw observations (azimuth and elevation,
:class:`~skinav_graph.data.observations.GnssObservations`) and are None without them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..data.samples import Run
from ..data.solution import SatelliteUse, SolverOutput

FIX_MIN_SATELLITES = 4          # a receiver makes no fix of its own from fewer: three coordinates and a clock
NOT_USED, USED, REJECTED, PARTLY_REJECTED = 0, 1, 2, 3     # SatelliteUse.status


@dataclass(frozen=True)
class SkyWindow:
    """A span of run time [start_s, end_s) where the sky was masked: ``kind`` "section" (the simulator's masked
    section, ``keep`` satellites kept, None: all the mask and walls left) or "few" (fewer than
    ``FIX_MIN_SATELLITES`` satellites used by the solver)."""

    start_s: float
    end_s: float
    kind: str
    keep: int | None = None

    def contains(self, t_s) -> np.ndarray:
        t = np.asarray(t_s)
        return (t >= self.start_s) & (t < self.end_s)

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s


def satellite_use_by_solver(outputs: dict[str, SolverOutput]) -> dict[str, SatelliteUse]:
    """solver -> SatelliteUse, the tightly coupled solvers only (empty when loosely coupled)."""
    out = {}
    for name, o in outputs.items():
        use = o.satellite_use()
        if use is not None:
            out[name] = use
    return out


def epoch_step_s(t_s: np.ndarray) -> float:
    """The raw epochs' nominal interval (median step; 1 s with fewer than two epochs)."""
    return float(np.median(np.diff(t_s))) if len(t_s) > 1 else 1.0


def counts_with_gaps(use: SatelliteUse) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t_s, used, rejected) per epoch with the epochs missing from the solve's innovations (no satellite at all,
    e.g. a section that keeps none) filled in as zeros at the nominal epoch step."""
    t, used, rej = use.t_s, use.used, use.rejected
    if len(t) < 2:
        return t, used, rej
    dt = epoch_step_s(t)
    fill = [np.arange(a + dt, b - 0.5 * dt, dt) for a, b in zip(t[:-1], t[1:]) if b - a > 1.5 * dt]
    if not fill:
        return t, used, rej
    extra = np.concatenate(fill)
    tt = np.concatenate([t, extra])
    order = np.argsort(tt, kind="stable")
    zeros = np.zeros(len(extra), int)
    return tt[order], np.concatenate([used, zeros])[order], np.concatenate([rej, zeros])[order]


def few_satellite_windows(use: SatelliteUse, below: int = FIX_MIN_SATELLITES) -> tuple[SkyWindow, ...]:
    """The stretches of consecutive epochs where the solver used fewer than ``below`` satellites (epochs without
    any counted as zero), each up to the next epoch."""
    t, used, _ = counts_with_gaps(use)
    if not len(t):
        return ()
    dt = epoch_step_s(t)
    few = used < below
    out, i = [], 0
    while i < len(t):
        if not few[i]:
            i += 1
            continue
        j = i
        while j + 1 < len(t) and few[j + 1]:
            j += 1
        end = t[j + 1] if j + 1 < len(t) else t[j] + dt
        out.append(SkyWindow(float(t[i]), float(end), "few"))
        i = j + 1
    return tuple(out)


def masked_sections(run: Run) -> tuple[SkyWindow, ...]:
    """The simulator's masked sections (``run.metadata["faults"]["sky"]["masked_sections"]``, :mod:`skinav_graph.sim.sky`):
    the configured window where recorded, else the first fix inside it and its number of fixes at the fix interval."""
    sky = (run.metadata.get("faults") or {}).get("sky") or {}
    out = []
    for sec in sky.get("masked_sections") or ():
        w = sec.get("window_s")
        if w is not None:
            a, b = float(w[0]), float(w[1])
        elif sec.get("start_s") is not None and sec.get("fixes"):
            a = float(sec["start_s"])
            b = a + int(sec["fixes"]) * epoch_step_s(run.gnss.t_s)
        else:
            continue
        if b > a:
            out.append(SkyWindow(a, b, "section", sec.get("keep_satellites")))
    return tuple(out)


@dataclass(frozen=True)
class SkyTracks:
    """One row per satellite and raw epoch of the run's observations (several signals of a satellite: one row),
    on the run clock, with what the solver did with it (``NOT_USED``, ``USED``, ``REJECTED``,
    ``PARTLY_REJECTED``)."""

    t_s: np.ndarray
    sat: np.ndarray
    system: np.ndarray
    azimuth_deg: np.ndarray
    elevation_deg: np.ndarray
    status: np.ndarray

    def __len__(self) -> int:
        return len(self.t_s)

    @property
    def satellites(self) -> tuple[str, ...]:
        return tuple(sorted(set(self.sat.tolist()), key=satellite_order))


def satellite_order(sat: str) -> tuple[int, int]:
    """Sort key of a satellite id: GPS, Galileo, BeiDou, GLONASS, QZSS, then by number."""
    return ("GECRJ".find(sat[:1]) % 6, int(sat[1:]) if sat[1:].isdigit() else 0)


def sky_tracks(run: Run, use: SatelliteUse | None) -> SkyTracks | None:
    """The satellites' azimuth/elevation tracks of ``run.gnss_raw`` with ``use``'s status (all ``NOT_USED``
    without one); None when the run has no raw observations."""
    obs = run.gnss_raw
    if obs is None or not len(obs):
        return None
    t = np.asarray(obs.t_s, float) - (run.epoch_gpst_unix_s or 0.0)
    key = np.round(t * 1e3).astype(np.int64)
    order = np.lexsort((obs.sat, key))
    keep = np.ones(len(order), bool)
    keep[1:] = (key[order][1:] != key[order][:-1]) | (obs.sat[order][1:] != obs.sat[order][:-1])
    i = order[keep]
    i = i[np.argsort(t[i], kind="stable")]
    status = np.zeros(len(i), int) if use is None else use.status(t[i], obs.sat[i])
    return SkyTracks(t[i], obs.sat[i], obs.system[i], np.degrees(obs.azimuth_rad[i]) % 360.0,
                     np.degrees(obs.elevation_rad[i]), status)


__all__ = ["FIX_MIN_SATELLITES", "NOT_USED", "USED", "REJECTED", "PARTLY_REJECTED", "SkyWindow", "SkyTracks", "satellite_use_by_solver",
           "counts_with_gaps", "few_satellite_windows", "masked_sections", "sky_tracks",
           "satellite_order", "epoch_step_s"]
