"""Faults injected on request: what real loggers and receivers deliver besides the modelled sensor errors.

Each fault is declared by a settings class (a key of :class:`~skinav_graph.sim.simulate.SimulationSettings`) and applied by
a pure function here; :func:`~skinav_graph.sim.simulate` calls them and records in the run's metadata
(``metadata["faults"]``) what was injected, so that a run folder says it. Times of faults are seconds after the
motion start of the recording (its first sample when the recording starts in motion).

* IMU gaps (:class:`ImuGap`): rows removed from the IMU record (and optionally the magnetometer's). The sample
  after a gap keeps its own interval's value, as a logger that dropped rows delivers it.
* A stray stamp (:class:`StrayStamp`): one imu.csv row stamped far away (file level: the run in memory keeps the
  true stamp, the native writer puts the stray one into the file).
* GNSS position faults, velocities untouched and reported sigmas left as the receiver reports them:
  multipath bursts (:class:`MultipathBurst`, N consecutive fixes offset by X m), steps (:class:`GnssStep`, a
  sustained offset for T seconds) and gross fixes (:class:`GrossFix`, one fix moved by kilometres). A direction
  left out (``azimuth_deg: null``) is drawn from the fault's own random stream.
* The true magnetic field off WMM (:class:`MagFieldOffset`): declination, inclination and magnitude offsets of the
  simulator's true field from the WMM field that the solvers compute.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..core.settings import setting

DEG = np.pi / 180.0


@dataclass(frozen=True)
class ImuGap:
    start_s: float = setting(doc="start of the gap, after the motion start", unit="s", range=(-3600.0, 3600.0))
    duration_s: float = setting(doc="length of the gap: the IMU rows stamped inside (start, start + duration] are "
                                    "removed", unit="s", range=(0.0, 600.0), open_low=True)


@dataclass(frozen=True)
class StrayStamp:
    after_motion_s: float = setting(20.0, doc="the IMU row nearest to this time after the motion start gets the "
                                              "stray stamp", unit="s", range=(-3600.0, 3600.0))
    stamp_s: float = setting(1.0e7, doc="the stamp written into imu.csv for that row (run clock)", unit="s")


@dataclass(frozen=True)
class MultipathBurst:
    start_s: float = setting(doc="time of the first offset fix, after the motion start (the fix at or after it)",
                             unit="s", range=(-3600.0, 3600.0))
    fixes: int = setting(10, doc="number of consecutive fixes offset", range=(1, 100000))
    offset_m: float = setting(8.0, doc="size of the position offset", unit="m", range=(0.0, 1.0e7))
    azimuth_deg: float | None = setting(None, doc="horizontal direction of the offset (0 north, 90 east); null: "
                                                  "drawn at random", unit="deg", range=(-360.0, 360.0))
    elevation_deg: float = setting(0.0, doc="offset direction above the horizontal", unit="deg", range=(-90.0, 90.0))


@dataclass(frozen=True)
class GnssStep:
    start_s: float = setting(doc="start of the step, after the motion start", unit="s", range=(-3600.0, 3600.0))
    duration_s: float = setting(10.0, doc="how long the offset lasts: fixes in [start, start + duration)", unit="s",
                                range=(0.0, 36000.0), open_low=True)
    offset_m: float = setting(2.0, doc="size of the position offset", unit="m", range=(0.0, 1.0e7))
    azimuth_deg: float | None = setting(None, doc="horizontal direction of the offset (0 north, 90 east); null: "
                                                  "drawn at random", unit="deg", range=(-360.0, 360.0))
    elevation_deg: float = setting(0.0, doc="offset direction above the horizontal", unit="deg", range=(-90.0, 90.0))


@dataclass(frozen=True)
class GrossFix:
    at_s: float = setting(doc="the fix nearest to this time after the motion start is moved", unit="s",
                          range=(-3600.0, 3600.0))
    offset_m: float = setting(1000.0, doc="distance the fix is moved (1 km, 100 km, 1000 km, ...)", unit="m",
                              range=(0.0, 1.0e7))
    azimuth_deg: float | None = setting(None, doc="horizontal direction of the move (0 north, 90 east); null: "
                                                  "drawn at random", unit="deg", range=(-360.0, 360.0))
    elevation_deg: float = setting(0.0, doc="direction above the horizontal", unit="deg", range=(-90.0, 90.0))


@dataclass(frozen=True)
class MagFieldOffset:
    declination_deg: float = setting(0.0, doc="true declination minus WMM's", unit="deg", range=(-30.0, 30.0))
    inclination_deg: float = setting(0.0, doc="true inclination minus WMM's", unit="deg", range=(-30.0, 30.0))
    magnitude_uT: float = setting(0.0, doc="true total intensity minus WMM's", unit="µT", range=(-20.0, 20.0))


# The default true field when sensor errors are on: one 1-sigma of the WMM2025 error model at the default site
# (pygeomag's GeoMagUncertaintyResult for WMM2025 at 46.3° N 7.48° E: D 0.357°, I 0.20°, F 138 nT).
REALISTIC_FIELD_OFFSET = MagFieldOffset(declination_deg=0.36, inclination_deg=0.20, magnitude_uT=0.14)


# ---- IMU ------------------------------------------------------------------------------------------------------
def gap_mask(t_s: np.ndarray, gaps: tuple[ImuGap, ...], motion_start_s: float) -> tuple[np.ndarray, list[dict]]:
    """(keep mask, per-gap record) for samples stamped ``t_s``: rows inside (start, start + duration] go."""
    t = np.asarray(t_s, float)
    keep = np.ones(len(t), bool)
    info = []
    for g in gaps:
        a = motion_start_s + g.start_s
        b = a + g.duration_s
        inside = (t > a) & (t <= b)
        keep &= ~inside
        info.append(dict(start_s=float(a), end_s=float(b), rows_removed=int(inside.sum()),
                         last_kept_before_s=float(t[t <= a][-1]) if (t <= a).any() else None,
                         first_kept_after_s=float(t[t > b][0]) if (t > b).any() else None))
    return keep, info


def stray_stamp_row(t_s: np.ndarray, stray: StrayStamp, motion_start_s: float) -> dict:
    """Which row of the IMU record gets the stray stamp (``metadata["file_faults"]["imu_stray_stamp"]``)."""
    i = int(np.argmin(np.abs(np.asarray(t_s) - (motion_start_s + stray.after_motion_s))))
    return dict(index=i, true_t_s=float(t_s[i]), stamp_s=float(stray.stamp_s))


# ---- GNSS -----------------------------------------------------------------------------------------------------
def _direction_n(azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    """Unit vector (north, east, down) for an azimuth from north and an elevation above the horizontal."""
    az, el = azimuth_deg * DEG, elevation_deg * DEG
    return np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)])


def gnss_position_faults(t_s: np.ndarray, motion_start_s: float, bursts: tuple[MultipathBurst, ...],
                         steps: tuple[GnssStep, ...], gross: tuple[GrossFix, ...],
                         rng: Callable[[str], np.random.Generator]) -> tuple[np.ndarray, dict]:
    """(N, 3) n-frame offsets to add to the fix positions, and what was injected (epochs, offsets).

    Faults of one kind draw their missing directions from one stream, in the order given, so adding a burst
    never changes a step or a gross fix.
    """
    t = np.asarray(t_s, float)
    offset = np.zeros((len(t), 3))
    info: dict = {}

    def direction(fault, stream) -> np.ndarray:
        az = fault.azimuth_deg
        if az is None:
            az = float(stream.uniform(0.0, 360.0))
        return _direction_n(az, fault.elevation_deg)

    for kind, faults, stream_name in (("multipath_bursts", bursts, "gnss_multipath"),
                                      ("steps", steps, "gnss_steps"), ("gross_fixes", gross, "gnss_gross_fixes")):
        if not faults:
            continue
        stream = rng(stream_name)
        records = []
        for f in faults:
            u = direction(f, stream)
            if kind == "multipath_bursts":
                k0 = int(np.searchsorted(t, motion_start_s + f.start_s - 1e-9))
                idx = np.arange(k0, min(k0 + f.fixes, len(t)))
            elif kind == "steps":
                a = motion_start_s + f.start_s
                idx = np.flatnonzero((t >= a - 1e-9) & (t < a + f.duration_s - 1e-9))
            else:
                idx = np.array([int(np.argmin(np.abs(t - (motion_start_s + f.at_s))))])
            offset[idx] += f.offset_m * u
            records.append(dict(epochs=idx.tolist(), t_s=t[idx].tolist(), offset_n_m=(f.offset_m * u).tolist()))
        info[kind] = records
    return offset, info


# ---- magnetic field -------------------------------------------------------------------------------------------
def field_elements(field_n_uT: np.ndarray) -> tuple[float, float, float]:
    """(declination °, inclination °, total intensity µT) of a field vector (north, east, down)."""
    n, e, d = (float(x) for x in field_n_uT)
    return float(np.degrees(np.arctan2(e, n))), float(np.degrees(np.arctan2(d, np.hypot(n, e)))), \
        float(np.sqrt(n * n + e * e + d * d))


def offset_field(field_n_uT: np.ndarray, off: MagFieldOffset) -> np.ndarray:
    """The field vector whose declination, inclination and intensity are those of ``field_n_uT`` plus ``off``."""
    dec, inc, mag = field_elements(field_n_uT)
    D, I, F = (dec + off.declination_deg) * DEG, (inc + off.inclination_deg) * DEG, mag + off.magnitude_uT
    return F * np.array([np.cos(I) * np.cos(D), np.cos(I) * np.sin(D), np.sin(I)])


__all__ = ["ImuGap", "StrayStamp", "MultipathBurst", "GnssStep", "GrossFix", "MagFieldOffset",
           "REALISTIC_FIELD_OFFSET", "gap_mask", "stray_stamp_row", "gnss_position_faults", "field_elements",
           "offset_field"]
