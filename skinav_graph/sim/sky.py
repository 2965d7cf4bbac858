"""What the antenna sees of the sky along the course: elevation mask, slope walls, forest sections (pure arrays).

Inputs are the satellites' elevation and azimuth seen from the antenna at every GNSS epoch, (T, S) arrays (NaN
where a satellite has no orbit), the epochs on the run clock and the course direction. :func:`sky_visibility`
returns which satellites the receiver tracks at each epoch and how strongly their signals are attenuated
(:class:`SkySettings` is the ``sky:`` section of the simulation settings):

* elevation mask: below ``elevation_mask_deg`` no satellite is tracked;
* a slope wall (:class:`SlopeWall`): the terrain on one side of the course hides the satellites of an azimuth
  sector, given relative to the course direction (the fall-line heading: 90° is the right of a skier going
  down the fall line), up to an elevation; optionally only for a time window;
* a masked section (:class:`MaskedSection`, a forest, a gully): for a time window only the ``keep_satellites``
  highest satellites among those the mask and walls leave stay tracked (``null``: all of them), with their
  C/N0 lowered by ``cn0_drop_db`` and their pseudorange noise and multipath multiplied by ``noise_scale``.

:func:`dop` gives the dilution of precision of a set of lines of sight, for the receiver's own fix
(:mod:`.receiver_fix`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.errors import ConfigError
from ..core.settings import setting

DEG = np.pi / 180.0
RELATIVE_TO = ("motion_start", "run_start")
SYSTEM_CHOICES = ("G", "E", "C")      # the systems of the simulated constellation (sim/constellation.py)


@dataclass(frozen=True)
class SlopeWall:
    azimuth_from_deg: float = setting(30.0, doc="start of the hidden azimuth sector, clockwise from the course "
                                                "direction (the fall-line heading; 90 = the right side going down)",
                                      unit="deg", range=(-360.0, 360.0))
    azimuth_to_deg: float = setting(150.0, doc="end of the hidden sector, from the course direction as well: the "
                                              "sector runs clockwise from azimuth_from_deg to this", unit="deg",
                                    range=(-360.0, 720.0))
    elevation_deg: float = setting(35.0, doc="the wall hides the satellites of the sector below this elevation",
                                   unit="deg", range=(0.0, 90.0))
    start_s: float | None = setting(None, doc="the wall begins here (null: over the whole recording)", unit="s",
                                    range=(-3600.0, 3600.0))
    duration_s: float | None = setting(None, doc="how long the wall lasts (null: to the end)", unit="s",
                                       range=(0.0, 36000.0), open_low=True)
    relative_to: str = setting("motion_start", doc="what start_s counts from", choices=RELATIVE_TO)


@dataclass(frozen=True)
class MaskedSection:
    start_s: float = setting(doc="start of the section", unit="s", range=(-3600.0, 3600.0))
    duration_s: float = setting(15.0, doc="length of the section: epochs in [start, start + duration)", unit="s",
                                range=(0.0, 36000.0), open_low=True)
    keep_satellites: int | None = setting(None, doc="the receiver keeps only this many satellites, the highest "
                                                    "(0 = none; null = all the mask and walls leave)",
                                          range=(0, 200))
    relative_to: str = setting("motion_start", doc="what start_s counts from", choices=RELATIVE_TO)
    cn0_drop_db: float = setting(8.0, doc="C/N0 loss of the kept signals (foliage attenuation)", unit="dB",
                                 range=(0.0, 40.0))
    noise_scale: float = setting(2.0, doc="pseudorange white noise and multipath of the kept signals are this "
                                          "many times larger (on top of the C/N0 loss)", range=(1.0, 100.0))


@dataclass(frozen=True)
class SkySettings:
    elevation_mask_deg: float = setting(5.0, doc="the receiver tracks no satellite below this elevation",
                                        unit="deg", range=(0.0, 60.0))
    systems: tuple[str, ...] = setting(SYSTEM_CHOICES, doc="constellations the receiver tracks (its fix and raw "
                                                           "measurements)", choices=SYSTEM_CHOICES)
    sky_anchor_s: float = setting(0.0, doc="run time at which the sky over the run's meridian is the walk "
                                           "log's at 2025-08-28 17:31:00 GPST (sim/constellation.py)", unit="s",
                                  range=(-7200.0, 7200.0))
    walls: tuple[SlopeWall, ...] = setting((), doc="slope walls hiding an azimuth sector relative to the course "
                                                   "direction up to an elevation")
    masked_sections: tuple[MaskedSection, ...] = setting((), doc="forest sections: only the k highest satellites "
                                                                 "stay, attenuated")
    fix_min_satellites: int = setting(4, doc="the receiver makes no fix with fewer tracked satellites",
                                      range=(4, 20))
    fix_degraded_below: int = setting(6, doc="a fix from fewer tracked satellites carries a bias", range=(4, 40))
    fix_bias_m: float = setting(1.0, doc="horizontal bias of such fixes, times their HDOP ratio to the open sky "
                                         "(the 4 highest of 17 satellites: ×6.7); the reported sigmas leave it out",
                                unit="m", range=(0.0, 100.0))



@dataclass(frozen=True)
class Visibility:
    """Per epoch and satellite: tracked, and the section effects (epochs outside any section: 0 dB, scale 1)."""

    tracked: np.ndarray            # (T, S) bool
    open_sky: np.ndarray           # (T, S) bool: above the elevation mask, walls and sections ignored
    section: np.ndarray            # (T,) int: index of the masked section the epoch lies in, -1 none
    cn0_drop_db: np.ndarray        # (T,)
    noise_scale: np.ndarray        # (T,)


def _window(t0: float, duration: float | None, t_s: np.ndarray) -> np.ndarray:
    end = np.inf if duration is None else t0 + duration
    return (t_s >= t0 - 1e-9) & (t_s < end - 1e-9)


def _start(relative_to: str, start_s: float | None, motion_start_s: float) -> float:
    base = motion_start_s if relative_to == "motion_start" else 0.0
    return -np.inf if start_s is None else base + start_s


def in_sector(az_rad: np.ndarray, from_rad: float, to_rad: float) -> np.ndarray:
    """Azimuths inside the clockwise sector [from, to] (a width of 360° or more covers everything)."""
    width = to_rad - from_rad
    if width >= 2.0 * np.pi:
        return np.ones(np.shape(az_rad), bool)
    return np.mod(az_rad - from_rad, 2.0 * np.pi) <= np.mod(width, 2.0 * np.pi) + 1e-12


def section_windows(sections: tuple[MaskedSection, ...], motion_start_s: float, t_end_s: float | None = None,
                    key_path: str = "sky") -> list[tuple[float, float]]:
    """[start, end) of each masked section on the run clock. Raises ConfigError for sections that overlap or,
    with ``t_end_s``, lie outside the recording [0, t_end]."""
    out = []
    for i, s in enumerate(sections):
        a = _start(s.relative_to, s.start_s, motion_start_s)
        b = a + s.duration_s
        if t_end_s is not None and (a < 0.0 or b > t_end_s):
            raise ConfigError(f"[{a:.3f}, {b:.3f}] s lies outside the recording [0.000, {t_end_s:.3f}] s (times are "
                              f"after the {s.relative_to.replace('_', ' ')})", key_path=f"{key_path}.masked_sections[{i}]")
        for j, (a0, b0) in enumerate(out):
            if a < b0 and a0 < b:
                raise ConfigError(f"masked section {i} overlaps section {j}", key_path=f"{key_path}.masked_sections[{i}]")
        out.append((a, b))
    return out


def sky_visibility(t_s: np.ndarray, el_rad: np.ndarray, az_rad: np.ndarray, course_heading_rad: float,
                   elevation_mask_deg: float, walls: tuple[SlopeWall, ...], sections: tuple[MaskedSection, ...],
                   motion_start_s: float, key_path: str = "sky") -> Visibility:
    """Which satellites the receiver tracks at each epoch (see the module doc). Raises ConfigError for
    overlapping masked sections."""
    t = np.asarray(t_s, float)
    el = np.asarray(el_rad, float)
    az = np.asarray(az_rad, float)
    with np.errstate(invalid="ignore"):
        open_sky = np.isfinite(el) & (el >= elevation_mask_deg * DEG)
    tracked = open_sky.copy()
    for w in walls:
        active = _window(_start(w.relative_to, w.start_s, motion_start_s), w.duration_s, t)
        a0 = course_heading_rad + w.azimuth_from_deg * DEG
        hidden = in_sector(az, a0, a0 + (w.azimuth_to_deg - w.azimuth_from_deg) * DEG)
        with np.errstate(invalid="ignore"):
            hidden &= el < w.elevation_deg * DEG
        tracked &= ~(hidden & active[:, None])
    section = np.full(len(t), -1)
    drop = np.zeros(len(t))
    scale = np.ones(len(t))
    windows = section_windows(sections, motion_start_s, key_path=key_path)
    for i, (s, (a, b)) in enumerate(zip(sections, windows)):
        inside = _window(a, b - a, t)
        section[inside] = i
        drop[inside] = s.cn0_drop_db
        scale[inside] = s.noise_scale
        if s.keep_satellites is None:
            continue
        rows = np.flatnonzero(inside)
        if rows.size == 0:
            continue
        score = np.where(tracked[rows], el[rows], -np.inf)
        order = np.argsort(-score, axis=1, kind="stable")        # highest first
        keep = np.zeros_like(tracked[rows])
        k = min(s.keep_satellites, el.shape[1])
        np.put_along_axis(keep, order[:, :k], True, axis=1)
        tracked[rows] &= keep
    return Visibility(tracked, open_sky, section, drop, scale)


def dop(los_n: np.ndarray) -> tuple[float, float, float]:
    """(HDOP, VDOP, PDOP) of unit lines of sight (n, 3) from receiver to satellites (any local NED frame), one
    receiver clock; inf with fewer than 4 satellites or a singular geometry."""
    u = np.asarray(los_n, float).reshape(-1, 3)
    if len(u) < 4:
        return np.inf, np.inf, np.inf
    G = np.column_stack([-u, np.ones(len(u))])
    try:
        Q = np.linalg.inv(G.T @ G)
    except np.linalg.LinAlgError:
        return np.inf, np.inf, np.inf
    if not np.isfinite(Q).all() or min(Q[0, 0], Q[1, 1], Q[2, 2]) <= 0:
        return np.inf, np.inf, np.inf
    return float(np.sqrt(Q[0, 0] + Q[1, 1])), float(np.sqrt(Q[2, 2])), float(np.sqrt(np.trace(Q[:3, :3])))


def los_n(el_rad: np.ndarray, az_rad: np.ndarray) -> np.ndarray:
    """Unit vectors (north, east, down) towards satellites at elevation / azimuth, batched."""
    el, az = np.asarray(el_rad, float), np.asarray(az_rad, float)
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)], axis=-1)


__all__ = ["SlopeWall", "MaskedSection", "SkySettings", "SYSTEM_CHOICES", "Visibility", "section_windows", "sky_visibility", "in_sector", "dop", "los_n", "RELATIVE_TO"]
