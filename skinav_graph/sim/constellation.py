"""The simulator's satellites: the real broadcast ephemerides of the shared walk log, moved to a simulated run.

The package ships ``data/walk_0827.nav`` (RINEX 3.04, written once by ``scripts/make_sim_nav.py`` with pyrtklib5
from the u-blox log of rtklibexplorer/GNSS_IMU, BSD-3, see ``data/NOTICE``): 27 ephemerides of 18 satellites
(GPS G10 G23 G27 G32, Galileo E07 E08 E13 E14 E26 E29 E33, BeiDou MEO C11 C21 C22 C34 C42 C43 C44), decoded
on 2025-08-28 around 17:31 GPST over Boulder, Colorado.

A simulated run happens at another place and time (default 46.3° N 7.48° E, 2026-02-15 10:00 GPST). The scheme
(:func:`moved_constellation`): every ephemeris is *re-epoched* by the whole time shift T between the run and the
walk (toe, toc and the transmission time move by T; the week numbers and seconds of week follow, BeiDou on BDT)
and the constellation is *rotated about the Earth axis* by Δλ = λ_run − λ_walk (the right ascension of each
orbital plane, OMG0, absorbs Δλ plus the Earth rotation that the change of the seconds of week brings). The
result is an exact Keplerian broadcast ephemeris again, whose Earth-fixed orbits are those of the walk turned by
Δλ and delayed by T:

    r'_ecef(t + T) = R_z(Δλ) r_ecef(t)        (positions, velocities; clocks: dt'(t + T) = dt(t))

so that at run time ``anchor`` the sky over the run's meridian equals the walk's sky at 17:31:00 GPST over
Boulder's meridian: the same satellites at the same azimuths and elevations up to the latitude difference (46.3°
vs 40.1° N: the sky is the walk's seen from 690 km further north). The orbits are valid Earth orbits (gravity
is nearly axially symmetric, the rotation changes no orbital element but the node), and the clocks keep their
real polynomials. What is *not* real: the satellites were not there on the run's date; nothing in a solver can
tell. The moved ephemerides are written beside the observations of a simulated run, with header comments
that say all this (RINEX keeps 12 digits: the orbits a reader computes from the file are the simulator's to
< 0.1 mm).
"""
from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass
from pathlib import Path

import pyrtklib5 as rtk

from ..core.errors import ConfigError
from ..nav.satellites import sat_id

WALK_NAV = Path(__file__).resolve().parent / "data" / "walk_0827.nav"
WALK_SITE_LAT_LON_H = (40.0967, -105.147, 1580.0)     # Boulder CO, ellipsoidal height ~ 1601 m MSL − 21.4 m
WALK_SKY_GPST = _dt.datetime(2025, 8, 28, 17, 31, 0)  # the walk instant whose sky a moved constellation shows
# Earth rotation rates of the broadcast orbit models (IS-GPS-200, Galileo OS SIS ICD, BeiDou ICD), as RTKLIB uses
OMEGA_E_RADPS = {"G": 7.2921151467e-5, "E": 7.2921151467e-5, "C": 7.292115e-5}


def gpst_unix(when: _dt.datetime) -> float:
    return (when - _dt.datetime(1970, 1, 1)).total_seconds()


def read_nav(path: str | Path):
    """A RINEX navigation file (here: the packaged one) -> pyrtklib5 nav_t (its ephemerides in ``nav.eph[0:n]``)."""
    nav, obs, sta = rtk.nav_t(), rtk.obs_t(), rtk.sta_t()
    if rtk.readrnx(str(path), 0, "", obs, nav, sta) != 1 or nav.n == 0:
        raise ConfigError(f"{path}: no ephemeris could be read from this navigation file", key_path="sky")
    return nav


@dataclass(frozen=True)
class ConstellationMove:
    """How a run's constellation was made from the walk's: ``shift_s`` T, ``rotation_deg`` Δλ (see module doc)."""

    shift_s: float
    rotation_deg: float
    anchor_run_s: float

    def comments(self) -> tuple[str, ...]:
        return ("SIMULATED: real broadcast ephemerides of 2025-08-28",
                "(walk log of rtklibexplorer/GNSS_IMU, BSD-3) moved by",
                f"skinav_graph: re-epoched by {self.shift_s:.3f} s and",
                f"rotated about the Earth axis by {self.rotation_deg:.6f} deg")


def _sow(t, system: str) -> tuple[int, float]:
    """(week, seconds of week) of a GPST gtime_t on the system's own time scale (BeiDou: BDT)."""
    week = rtk.Arr1Dint(1)
    if system == "C":
        sow = rtk.time2bdt(rtk.gpst2bdt(t), week)
    else:
        sow = rtk.time2gpst(t, week)
    return int(week[0]), float(sow)


def moved_constellation(nav, shift_s: float, rotation_rad: float):
    """Re-epoch every ephemeris of ``nav`` by ``shift_s`` and rotate its orbit about the Earth axis by
    ``rotation_rad`` (east positive), in place; returns ``nav``. GEO BeiDou satellites are refused (their orbit
    model carries an extra frame rotation; the walk has none)."""
    for i in range(nav.n):
        e = nav.eph[i]
        sid = sat_id(e.sat)
        system = sid[:1]
        if system not in OMEGA_E_RADPS:
            raise ConfigError(f"satellite {sid or e.sat}: only GPS, Galileo and BeiDou orbits can be moved",
                              key_path="sky")
        if system == "C" and (int(sid[1:]) <= 5 or int(sid[1:]) >= 59):
            raise ConfigError(f"satellite {sid}: a BeiDou GEO orbit cannot be moved", key_path="sky")
        old_toes = float(e.toes)
        toe = rtk.timeadd(e.toe, shift_s)
        week, toes = _sow(toe, system)
        e.toe = toe
        e.toc = rtk.timeadd(e.toc, shift_s)
        e.ttr = rtk.timeadd(e.ttr, shift_s)
        e.week = week
        e.toes = toes
        # Ω_k = OMG0 + (Ω̇ − ω_e) t_k − ω_e toes: the node in the Earth-fixed frame turns by Δλ when OMG0 takes
        # Δλ plus ω_e times the change of the seconds of week.
        omg0 = e.OMG0 + rotation_rad + OMEGA_E_RADPS[system] * (toes - old_toes)
        e.OMG0 = math.remainder(omg0, 2.0 * math.pi)
    return nav


def run_constellation(epoch_gpst_unix_s: float, lon_deg: float, anchor_run_s: float = 0.0):
    """(nav_t, move): the walk's ephemerides moved so that at run time ``anchor_run_s`` (run clock, 0 =
    ``epoch_gpst_unix_s``) the sky over longitude ``lon_deg`` is the walk's at ``WALK_SKY_GPST``."""
    shift = epoch_gpst_unix_s + anchor_run_s - gpst_unix(WALK_SKY_GPST)
    rot = math.remainder(math.radians(lon_deg - WALK_SITE_LAT_LON_H[1]), 2.0 * math.pi)
    nav = moved_constellation(read_nav(WALK_NAV), shift, rot)
    return nav, ConstellationMove(shift_s=shift, rotation_deg=math.degrees(rot), anchor_run_s=anchor_run_s)


__all__ = ["WALK_NAV", "WALK_SKY_GPST", "WALK_SITE_LAT_LON_H", "ConstellationMove", "read_nav",
           "moved_constellation", "run_constellation", "gpst_unix"]
