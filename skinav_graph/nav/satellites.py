"""Broadcast GNSS satellites and the signal path, computed by pyrtklib5 (the RTKLIB demo5 binding).

What a tightly coupled model needs from the sky, for one signal of one satellite received at one epoch:

* :class:`Constellation` holds the broadcast ephemerides (a pyrtklib5 ``nav_t``, filled by a reader in ``io``:
  this module reads no files) and gives the satellite position, velocity and clock at a transmission time
  (:meth:`Constellation.states`: RTKLIB's ``eph2pos``, the relativistic clock correction included, velocity and
  clock drift by RTKLIB's 1 ms difference), the group delay of a signal from the broadcast TGD/BGD
  (:meth:`Constellation.group_delay_s`), the transmission time from a pseudorange
  (:meth:`Constellation.satellite_side`) or from a receiver position (:meth:`Constellation.at_reception`, what
  a simulator needs), the broadcast ionosphere parameters and the validity window of every satellite.
* :func:`sagnac_rotate` turns a satellite state at transmission into the Earth-fixed frame at reception (the
  Earth turns ~30 m under a signal's 70 ms flight), so that a model needs only ``|r_sat − r_rcv|``.
* :func:`elevation_azimuth`, :func:`klobuchar_delay_m` (GPS, Galileo, QZSS: RTKLIB's ``ionmodel``),
  :func:`beidou_klobuchar_delay_m` (BeiDou's own variant of the broadcast model, BDS-SIS-ICD-B1I §5.2.4.7:
  geographic latitude and a 375 km shell; RTKLIB has none), :func:`saastamoinen_delay_m` (RTKLIB's
  ``tropmodel``, standard atmosphere).
* :func:`single_point_solution`: a weighted least-squares position per epoch with one receiver clock per
  constellation (and a velocity with a common clock drift from the Doppler range rates); the readers use it
  for the approximate positions at which the corrections are evaluated, and as a quality check of a log.
  :func:`residuals_at` gives the raw residuals at a reference track (only the clocks estimated).

Times are GPST Unix seconds (:mod:`skinav_graph.io.timesys`), ECEF is WGS-84 (RTKLIB's), satellites are named
by their RINEX 3 ids ('G05', 'E11', 'C23'), signals by their RINEX 3 codes ('1C', '5Q', ...).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import pymap3d
import pyrtklib5 as _rtk

from ..core.errors import DataError
from .earth import OMEGA_IE_RADPS, R_en

C_MPS = 299792458.0
FREQ_L1_HZ = 1575.42e6
FREQ_B1I_HZ = 1561.098e6

SYSTEM_LETTERS = ("G", "R", "E", "C", "J")
_SYS_CODE = {"G": _rtk.SYS_GPS, "R": _rtk.SYS_GLO, "E": _rtk.SYS_GAL, "C": _rtk.SYS_CMP, "J": _rtk.SYS_QZS}
_SYS_LETTER = {v: k for k, v in _SYS_CODE.items()}
# How far from its reference time (toe) RTKLIB accepts a broadcast ephemeris.
_MAX_DTOE_S = {"G": _rtk.MAXDTOE + 1.0, "E": _rtk.MAXDTOE_GAL, "C": _rtk.MAXDTOE_CMP + 1.0,
               "J": _rtk.MAXDTOE_QZS + 1.0}
SUPPORTED_SYSTEMS = ("G", "E", "C", "J")      # GLONASS (FDMA, its own ephemerides) is not handled yet
# Galileo ephemeris kinds in RTKLIB's eph_t.code: bit 9 = I/NAV (clock for E1/E5b), bit 8 = F/NAV (E1/E5a).
_GAL_INAV, _GAL_FNAV = 1 << 9, 1 << 8
_FD_DT_S = 1e-3                               # RTKLIB's step for the velocity and clock drift


def system_of(sat) -> np.ndarray:
    """The system letter of satellite id(s) ('G05' -> 'G')."""
    return np.asarray([s[0] for s in np.atleast_1d(np.asarray(sat, str))], dtype="<U1")


def sat_number(sat_id: str) -> int:
    """RTKLIB's satellite number of a RINEX 3 id, 0 if RTKLIB does not know it (e.g. BeiDou above C46)."""
    return int(_rtk.satid2no(str(sat_id)))


def sat_id(sat_no: int) -> str:
    """RINEX 3 id of an RTKLIB satellite number ('' for 0 or SBAS)."""
    prn = _rtk.Arr1Dint(1)
    sys = _rtk.satsys(int(sat_no), prn)
    letter = _SYS_LETTER.get(sys)
    return f"{letter}{prn[0]:02d}" if letter else ""


def signal_frequency_hz(system: str, signal: str, glonass_channel: int = 0) -> float:
    """Carrier frequency of a RINEX 3 signal code of a system (RTKLIB's code2freq); 0 if unknown."""
    code = _rtk.obs2code(str(signal))
    if code == 0 or system not in _SYS_CODE:
        return 0.0
    return float(_rtk.code2freq(_SYS_CODE[system], code, int(glonass_channel)))


def _gtime(t_gpst_unix_s: float):
    g = _rtk.gtime_t()
    whole = math.floor(t_gpst_unix_s)
    g.time = int(whole)
    g.sec = float(t_gpst_unix_s - whole)
    return g


def _unix(g) -> float:
    return float(g.time) + float(g.sec)


class SatelliteStates(NamedTuple):
    """Satellite states per row (unpacks as the tuple of :meth:`Constellation.states`)."""

    pos_ecef_m: np.ndarray          # (M, 3)
    vel_ecef_mps: np.ndarray        # (M, 3)
    clock_s: np.ndarray             # (M,) satellite clock offset (relativistic term included; + group delay if asked)
    clock_drift_sps: np.ndarray     # (M,)
    var_m2: np.ndarray              # (M,) broadcast orbit/clock variance (URA, SISA)
    ok: np.ndarray                  # (M,) bool: an ephemeris of a healthy satellite covers the time


@dataclass
class _SatRecords:
    toe_s: np.ndarray               # GPST Unix reference times of the satellite's ephemerides
    eph: list                       # pyrtklib5 eph_t (references into the Constellation's nav_t)
    kind: np.ndarray                # Galileo: 1 I/NAV, 2 F/NAV only; others 0


@dataclass
class Constellation:
    """Broadcast ephemerides of the satellites a log or navigation file provides.

    ``nav`` is a pyrtklib5 ``nav_t`` (kept alive here: the ephemeris records are references into it);
    ``ion_params`` maps a system letter to its 8 broadcast Klobuchar coefficients (α0..α3 in s, s/semicircle..,
    β0..β3 in s, s/semicircle..) and ``ion_source`` says where each came from (``"broadcast"`` or the fallback
    used); ``source`` names the file(s); ``beidou_ionosphere`` chooses the model of BeiDou rows: ``"beidou"``
    (BeiDou's D1/D2 coefficients and model), ``"gps"`` (GPS's Klobuchar), or ``"auto"``: BeiDou's where the
    receiver is in the regional service area its D1/D2 coefficients are fitted for (longitude 55°E–180°E),
    GPS's elsewhere (on the walk in Colorado BeiDou's give 13–27 m at B2a where the dual-frequency GPS and
    Galileo measurements and GPS's model say 4–8 m: BeiDou's residuals 9.0 m RMS with them, 2.5 m with GPS's).
    Build one with :meth:`from_nav`.
    """

    nav: object
    ion_params: dict = field(default_factory=dict)
    ion_source: dict = field(default_factory=dict)
    source: str = ""
    beidou_ionosphere: str = "auto"
    _records: dict = field(default_factory=dict, repr=False)
    _more: tuple = field(default=(), repr=False)              # further nav_t the records point into

    @classmethod
    def from_nav(cls, nav, *more, ion_params: dict | None = None, ion_source: dict | None = None,
                 source: str = "") -> "Constellation":
        """Index the GPS/Galileo/BeiDou/QZSS ephemerides of one or more pyrtklib5 ``nav_t`` (a log's and a
        navigation file's, say; GLONASS and SBAS records are ignored). ``nav`` is the first; all are kept alive.
        Without ``ion_params``, the GPS and BeiDou Klobuchar coefficients of the first ``nav_t`` that has
        non-zero ones are taken (``ion_source`` then says ``"broadcast"``)."""
        navs = (nav,) + tuple(more)
        by_sat: dict[str, list] = {}
        for nv in navs:
            for i in range(int(nv.n)):
                e = nv.eph[i]
                if e.sat <= 0:
                    continue
                sid = sat_id(e.sat)
                if not sid or sid[0] not in SUPPORTED_SYSTEMS:
                    continue
                kind = 0
                if sid[0] == "E":
                    kind = 1 if e.code & _GAL_INAV else 2
                by_sat.setdefault(sid, []).append((_unix(e.toe), kind, e))
        records = {}
        for sid, rows in sorted(by_sat.items()):
            rows.sort(key=lambda r: (r[0], r[1]))
            records[sid] = _SatRecords(np.array([r[0] for r in rows]), [r[2] for r in rows],
                                       np.array([r[1] for r in rows], int))
        params, where = dict(ion_params or {}), dict(ion_source or {})
        if ion_params is None:
            for letter, attr in (("G", "ion_gps"), ("C", "ion_cmp")):
                for nv in navs:
                    vals = np.array(list(getattr(nv, attr)), float)
                    if np.any(vals != 0.0) and np.isfinite(vals).all():
                        params[letter], where[letter] = vals, "broadcast"
                        break
        return cls(nav=nav, ion_params=params, ion_source=where, source=source, _records=records,
                   _more=tuple(more))

    # -- what it covers ------------------------------------------------------------------------------------
    @property
    def sats(self) -> tuple[str, ...]:
        """Satellite ids with at least one broadcast ephemeris, sorted."""
        return tuple(self._records)

    def covers(self, sat) -> np.ndarray:
        """Per id: whether any ephemeris of that satellite is held."""
        return np.array([s in self._records for s in np.atleast_1d(np.asarray(sat, str))], bool)

    @property
    def validity_s(self) -> dict[str, tuple[tuple[float, float], ...]]:
        """Per satellite, the GPST Unix intervals its ephemerides cover (toe ± RTKLIB's maximum age), merged."""
        out = {}
        for sid, rec in self._records.items():
            tmax = _MAX_DTOE_S[sid[0]]
            spans = sorted(zip(rec.toe_s - tmax, rec.toe_s + tmax))
            merged = [list(spans[0])]
            for a, b in spans[1:]:
                if a <= merged[-1][1]:
                    merged[-1][1] = max(merged[-1][1], b)
                else:
                    merged.append([a, b])
            out[sid] = tuple((float(a), float(b)) for a, b in merged)
        return out

    def ephemeris_count(self) -> dict[str, int]:
        """Satellites with an ephemeris per system letter."""
        out: dict[str, int] = {}
        for sid in self._records:
            out[sid[0]] = out.get(sid[0], 0) + 1
        return out

    # -- satellite states ----------------------------------------------------------------------------------
    def _select(self, sid: str, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(record index per time, usable) for satellite ``sid``: the nearest toe within the maximum age;
        Galileo prefers I/NAV (the clock of E1/E5b, the one its BGDs refer to) and falls back on F/NAV."""
        rec = self._records.get(sid)
        if rec is None:
            return np.zeros(t.shape, int), np.zeros(t.shape, bool)
        dt = np.abs(t[:, None] - rec.toe_s[None, :])
        dt[:, :] = np.where(dt <= _MAX_DTOE_S[sid[0]], dt, np.inf)
        if sid[0] == "E":
            inav = np.where(rec.kind[None, :] == 1, dt, np.inf)
            has = np.isfinite(inav).any(axis=1)
            dt = np.where(has[:, None], inav, dt)
        idx = np.argmin(dt, axis=1)
        return idx, np.isfinite(dt[np.arange(len(t)), idx])

    def states(self, t_tx_gpst_unix_s, sat, signal=None) -> SatelliteStates:
        """Satellite states at transmission times, one per row (vectorised over rows).

        ``t_tx_gpst_unix_s`` (M,) GPST of transmission (not corrected for the Earth's rotation: the states are
        in the ECEF frame *at transmission*; see :func:`sagnac_rotate`), ``sat`` (M,) ids. ``clock_s`` is the
        broadcast clock offset with RTKLIB's relativistic correction (−2√(μa)·e·sin E / c²); with ``signal``
        ((M,) RINEX codes) it also includes the broadcast group delay of each row's signal
        (:meth:`group_delay_s`), i.e. the clock to apply to that signal's pseudorange. Rows without a usable
        ephemeris, of an unhealthy satellite or an unsupported system have ``ok`` False and NaN states.
        """
        t = np.atleast_1d(np.asarray(t_tx_gpst_unix_s, float))
        sats = np.atleast_1d(np.asarray(sat, str))
        if sats.shape != t.shape:
            raise DataError(f"states: {t.shape[0]} times but {sats.shape[0]} satellite ids")
        m = t.shape[0]
        pos = np.full((m, 3), np.nan)
        vel = np.full((m, 3), np.nan)
        clk = np.full(m, np.nan)
        drift = np.full(m, np.nan)
        var = np.full(m, np.nan)
        ok = np.zeros(m, bool)
        rs, dts, v = _rtk.Arr1Ddouble(3), _rtk.Arr1Ddouble(1), _rtk.Arr1Ddouble(1)
        rs2, dts2, v2 = _rtk.Arr1Ddouble(3), _rtk.Arr1Ddouble(1), _rtk.Arr1Ddouble(1)
        g = _rtk.gtime_t()
        eph2pos = _rtk.eph2pos
        whole_s = np.floor(t)
        frac_s = (t - whole_s).tolist()
        whole_i = whole_s.astype(np.int64).tolist() if m else []
        sigs = None if signal is None else np.broadcast_to(np.asarray(signal, str), (m,))
        for sid in np.unique(sats):
            rows = np.flatnonzero(sats == sid)
            if not np.isfinite(t[rows]).all():
                raise DataError(f"states: non-finite transmission time for {sid}")
            idx, usable = self._select(sid, t[rows])
            rec = self._records.get(sid)
            for r, k, good in zip(rows.tolist(), idx.tolist(), usable.tolist()):
                if not good:
                    continue
                e = rec.eph[k]
                if e.svh != 0:
                    continue
                g.time = whole_i[r]
                g.sec = frac_s[r]
                eph2pos(g, e, rs, dts, v)
                g.sec = frac_s[r] + _FD_DT_S     # added to the fraction: a float GPST Unix time resolves 0.24 µs
                eph2pos(g, e, rs2, dts2, v2)
                pos[r] = (rs[0], rs[1], rs[2])
                vel[r] = (rs2[0], rs2[1], rs2[2])
                clk[r] = dts[0]
                drift[r] = dts2[0]
                var[r] = v[0]
                ok[r] = True
        vel = (vel - pos) / _FD_DT_S
        drift = (drift - clk) / _FD_DT_S
        if sigs is not None:
            clk = clk - np.where(ok, np.nan_to_num(self.group_delay_s(t, sats, sigs)), 0.0)
        return SatelliteStates(pos, vel, clk, drift, var, ok)

    def group_delay_s(self, t_gpst_unix_s, sat, signal) -> np.ndarray:
        """Broadcast group delay (s) of each row's signal, to be *subtracted* from the broadcast clock.

        GPS/QZSS: γ·TGD with γ = (f_L1/f)² (L2, L5 without their CNAV inter-signal corrections, which the LNAV
        message does not carry: a few decimetres at most). Galileo (I/NAV clock, E1/E5b): BGD(E1,E5b) for E1,
        γ_E5b·BGD(E1,E5b) for E5b, BGD(E1,E5b) + (γ_E5a − 1)·BGD(E1,E5a) for E5a (the F/NAV clock's E5a made
        relative to the I/NAV one); with only an F/NAV ephemeris the roles of E5a and E5b swap. BeiDou (D1/D2
        clock, B3I): 0 for B3I, TGD1 for B1I, TGD2 for B2I; B1C and B2a need B-CNAV TGDs, which D1/D2 do not
        carry: 0 (a satellite-dependent bias of a few ns; see the README's raw-GNSS notes). NaN without an
        ephemeris.
        """
        t = np.atleast_1d(np.asarray(t_gpst_unix_s, float))
        sats = np.atleast_1d(np.asarray(sat, str))
        sigs = np.broadcast_to(np.asarray(signal, str), sats.shape)
        out = np.full(t.shape, np.nan)
        for sid in np.unique(sats):
            rows = np.flatnonzero(sats == sid)
            idx, usable = self._select(sid, t[rows])
            rec = self._records.get(sid)
            for r, k, good in zip(rows.tolist(), idx.tolist(), usable.tolist()):
                if good:
                    out[r] = _group_delay(sid[0], str(sigs[r]), rec.eph[k], int(rec.kind[k]))
        return out

    def satellite_side(self, t_rx_s, sat, pseudorange_m, signal=None, rcv_clock_s=0.0) -> tuple:
        """(states rotated into the ECEF frame at reception, travel_time_s) from pseudoranges (RTKLIB's way).

        ``t_rx_s`` is the receiver's epoch on its own clock. The transmission time t_rx − P/c − dt_sat does
        not depend on the receiver clock (it cancels in the pseudorange); the travel time, which sets the
        Earth-rotation angle, does: τ = t_rx − dt_rcv − t_tx with ``rcv_clock_s`` the receiver clock's offset
        from GPST (per row or scalar, e.g. from :func:`single_point_solution`; leaving it 0 with a receiver
        1 ms off rotates the satellite ω·1 ms·ρ_xy ≈ 1.5 m too far).
        """
        t_rx = np.atleast_1d(np.asarray(t_rx_s, float))
        t_sv = t_rx - np.asarray(pseudorange_m, float) / C_MPS
        first = self.states(t_sv, sat)
        t_tx = t_sv - np.where(first.ok, first.clock_s, 0.0)
        st = self.states(t_tx, sat, signal)
        tau = (t_rx - t_tx) - np.broadcast_to(np.asarray(rcv_clock_s, float), t_rx.shape)
        pos, vel = sagnac_rotate(st.pos_ecef_m, st.vel_ecef_mps, tau)
        return SatelliteStates(pos, vel, st.clock_s, st.clock_drift_sps, st.var_m2, st.ok), tau

    def at_reception(self, t_rx_gpst_unix_s, sat, rcv_ecef_m, signal=None, iterations: int = 3) -> tuple:
        """(states rotated into the ECEF frame at reception, travel_time_s) for a receiver at ``rcv_ecef_m``
        ((M, 3) or (3,)) receiving at true GPST ``t_rx_gpst_unix_s``: the light-time equation solved by
        iteration (3 passes converge to < 1 µm). What a simulator uses to place satellites along a run."""
        t_rx = np.atleast_1d(np.asarray(t_rx_gpst_unix_s, float))
        r_rcv = np.broadcast_to(np.asarray(rcv_ecef_m, float), t_rx.shape + (3,))
        tau = np.full(t_rx.shape, 0.075)
        for _ in range(max(1, iterations)):
            st = self.states(t_rx - tau, sat, signal)
            pos, vel = sagnac_rotate(st.pos_ecef_m, st.vel_ecef_mps, tau)
            tau = np.where(st.ok, np.linalg.norm(pos - r_rcv, axis=1) / C_MPS, tau)
        st = self.states(t_rx - tau, sat, signal)
        pos, vel = sagnac_rotate(st.pos_ecef_m, st.vel_ecef_mps, tau)
        return SatelliteStates(pos, vel, st.clock_s, st.clock_drift_sps, st.var_m2, st.ok), tau

    # -- signal path ---------------------------------------------------------------------------------------
    def ionosphere_m(self, t_gpst_unix_s, sat, frequency_hz, rcv_ecef_m, elevation_rad, azimuth_rad):
        """Broadcast ionospheric delay (m, positive: it lengthens the pseudorange) per row at the row's signal
        frequency: the Klobuchar model with the GPS coefficients (``ion_params['G']``; RTKLIB's default ones if
        none are held), BeiDou rows with BeiDou's model and coefficients where ``beidou_ionosphere`` says so."""
        t = np.atleast_1d(np.asarray(t_gpst_unix_s, float))
        sys = system_of(sat)
        out = np.zeros(t.shape)
        bds = sys == "C"
        f = np.broadcast_to(np.asarray(frequency_hz, float), t.shape)
        r = np.broadcast_to(np.asarray(rcv_ecef_m, float), t.shape + (3,))
        el = np.broadcast_to(np.asarray(elevation_rad, float), t.shape)
        az = np.broadcast_to(np.asarray(azimuth_rad, float), t.shape)
        if (~bds).any():
            out[~bds] = klobuchar_delay_m(t[~bds], r[~bds], el[~bds], az[~bds], self.ion_params.get("G"), f[~bds])
        if bds.any():
            own = self.beidou_model_rows(r[bds])
            rows = np.flatnonzero(bds)
            if (~own).any():           # GPS's Klobuchar stands in (see ion_source and beidou_ionosphere)
                g = rows[~own]
                out[g] = klobuchar_delay_m(t[g], r[g], el[g], az[g], self.ion_params.get("G"), f[g])
            if own.any():
                b = rows[own]
                out[b] = beidou_klobuchar_delay_m(t[b], r[b], el[b], az[b], self.ion_params["C"], f[b])
        return out

    def beidou_model_rows(self, rcv_ecef_m) -> np.ndarray:
        """(M,) whether BeiDou rows received at ``rcv_ecef_m`` use BeiDou's own model (see the class doc)."""
        r = np.atleast_2d(np.asarray(rcv_ecef_m, float))
        if "C" not in self.ion_params or self.beidou_ionosphere == "gps":
            return np.zeros(len(r), bool)
        if self.beidou_ionosphere == "beidou":
            return np.ones(len(r), bool)
        if self.beidou_ionosphere != "auto":
            raise DataError(f"beidou_ionosphere must be auto, beidou or gps, not {self.beidou_ionosphere!r}")
        lon = np.degrees(np.arctan2(r[:, 1], r[:, 0]))
        return (lon >= 55.0) & (lon <= 180.0)


def _group_delay(system: str, signal: str, e, kind: int) -> float:
    band = signal[:1]
    if system in ("G", "J"):
        f = signal_frequency_hz(system, signal)
        return float(e.tgd[0]) * (FREQ_L1_HZ / f) ** 2 if f > 0 else 0.0
    if system == "E":
        bgd_a, bgd_b = float(e.tgd[0]), float(e.tgd[1])
        ga = (FREQ_L1_HZ / 1176.45e6) ** 2
        gb = (FREQ_L1_HZ / 1207.14e6) ** 2
        if kind == 2:                       # F/NAV clock: E1/E5a
            return {"1": bgd_a, "5": ga * bgd_a, "7": bgd_a + (gb - 1.0) * bgd_b}.get(band, bgd_a)
        return {"1": bgd_b, "7": gb * bgd_b, "5": bgd_b + (ga - 1.0) * bgd_a}.get(band, bgd_b)
    if system == "C":
        if signal == "2I" or signal == "2Q" or signal == "2X":
            return float(e.tgd[0])
        if band == "7" and signal[1:] in ("I", "Q", "X"):
            return float(e.tgd[1])
        return 0.0
    return 0.0


def sagnac_rotate(pos_ecef_m, vel_ecef_mps, travel_time_s) -> tuple[np.ndarray, np.ndarray]:
    """Satellite position and velocity in the ECEF frame at transmission → the ECEF frame at reception.

    The Earth turns by θ = ω_e·τ during the flight τ: a vector fixed in inertial space has, in the later
    frame, coordinates rotated by −θ about z. ``pos`` (M, 3) or (3,), ``travel_time_s`` (M,) or scalar.
    """
    p = np.asarray(pos_ecef_m, float)
    v = np.asarray(vel_ecef_mps, float)
    th = OMEGA_IE_RADPS * np.asarray(travel_time_s, float)
    c, s = np.cos(th), np.sin(th)

    def rot(x):
        out = np.array(x, float, copy=True)
        out[..., 0] = c * x[..., 0] + s * x[..., 1]
        out[..., 1] = -s * x[..., 0] + c * x[..., 1]
        return out

    return rot(p), rot(v)


def _geodetic_rad(rcv_ecef_m):
    r = np.asarray(rcv_ecef_m, float)
    lat, lon, h = pymap3d.ecef2geodetic(r[..., 0], r[..., 1], r[..., 2], deg=False)
    shape = r.shape[:-1]                     # pymap3d squeezes length-1 arrays
    return (np.reshape(np.asarray(lat, float), shape), np.reshape(np.asarray(lon, float), shape),
            np.reshape(np.asarray(h, float), shape))


def elevation_azimuth(rcv_ecef_m, sat_ecef_m) -> tuple[np.ndarray, np.ndarray]:
    """Elevation and azimuth (rad; azimuth from north through east in [0, 2π)) of satellites seen from
    receivers, WGS-84 geodetic vertical; arrays (M, 3) or (3,) broadcast against each other."""
    r = np.asarray(rcv_ecef_m, float)
    s = np.asarray(sat_ecef_m, float)
    r, s = np.broadcast_arrays(r, s)
    lat, lon, _ = _geodetic_rad(r)
    los_e = s - r
    los_n = np.einsum("...ji,...j->...i", R_en(lat, lon), los_e)      # NED components
    horiz = np.hypot(los_n[..., 0], los_n[..., 1])
    el = np.arctan2(-los_n[..., 2], horiz)
    az = np.mod(np.arctan2(los_n[..., 1], los_n[..., 0]), 2.0 * np.pi)
    return el, az


def _per_row(t, rcv_ecef_m, elevation_rad, azimuth_rad):
    t = np.atleast_1d(np.asarray(t, float))
    r = np.broadcast_to(np.asarray(rcv_ecef_m, float), t.shape + (3,))
    el = np.broadcast_to(np.asarray(elevation_rad, float), t.shape)
    az = np.broadcast_to(np.asarray(azimuth_rad, float), t.shape)
    lat, lon, h = _geodetic_rad(r)
    return t, el, az, lat, lon, h


def klobuchar_delay_m(t_gpst_unix_s, rcv_ecef_m, elevation_rad, azimuth_rad, ion_params=None,
                      frequency_hz=FREQ_L1_HZ) -> np.ndarray:
    """Klobuchar ionospheric delay (m) per row (RTKLIB ``ionmodel``), scaled from L1 to ``frequency_hz``
    by (f_L1/f)². ``ion_params``: the 8 broadcast coefficients (None or zeros: RTKLIB's default set)."""
    t, el, az, lat, lon, h = _per_row(t_gpst_unix_s, rcv_ecef_m, elevation_rad, azimuth_rad)
    f = np.broadcast_to(np.asarray(frequency_hz, float), t.shape)
    ion = _rtk.Arr1Ddouble(8)
    for i, a in enumerate(np.zeros(8) if ion_params is None else np.asarray(ion_params, float)):
        ion[i] = float(a)
    pos, azel = _rtk.Arr1Ddouble(3), _rtk.Arr1Ddouble(2)
    out = np.zeros(t.shape)
    for i in range(t.shape[0]):
        if not (np.isfinite(el[i]) and el[i] > 0.0):
            continue
        pos[0], pos[1], pos[2] = float(lat[i]), float(lon[i]), float(h[i])
        azel[0], azel[1] = float(az[i]), float(el[i])
        out[i] = _rtk.ionmodel(_gtime(float(t[i])), ion, pos, azel)
    return out * (FREQ_L1_HZ / f) ** 2


BDT_MINUS_GPST_S = -14.0
_BDS_SHELL_M = 375e3
_BDS_RE_M = 6378e3


def beidou_klobuchar_delay_m(t_gpst_unix_s, rcv_ecef_m, elevation_rad, azimuth_rad, ion_params,
                             frequency_hz=FREQ_B1I_HZ) -> np.ndarray:
    """BeiDou's broadcast ionospheric model (BDS-SIS-ICD-B1I §5.2.4.7) per row, in m at ``frequency_hz``.

    Vertical delay 5 ns + A2·cos(2π(t − 50400)/A4) by day at the pierce point (375 km shell), with A2, A4
    polynomials of its *geographic* latitude (semicircles) and t the local time there (BDT); mapped by
    1/√(1 − (R/(R+h)·cos E)²); given for B1I, scaled by (f_B1I/f)².
    """
    t, el, az, lat, lon, _ = _per_row(t_gpst_unix_s, rcv_ecef_m, elevation_rad, azimuth_rad)
    p = np.asarray(ion_params, float)
    if p.shape != (8,):
        raise DataError(f"BeiDou ionosphere parameters: expected 8 coefficients, got shape {p.shape}")
    f = np.broadcast_to(np.asarray(frequency_hz, float), t.shape)
    valid = np.isfinite(el) & (el > 0.0)
    e = np.where(valid, el, 0.5)
    k = _BDS_RE_M / (_BDS_RE_M + _BDS_SHELL_M) * np.cos(e)
    psi = np.pi / 2.0 - e - np.arcsin(k)
    lat_ipp = np.arcsin(np.sin(lat) * np.cos(psi) + np.cos(lat) * np.sin(psi) * np.cos(az))
    lon_ipp = lon + np.arcsin(np.sin(psi) * np.sin(az) / np.cos(lat_ipp))
    phi = np.abs(lat_ipp / np.pi)                                   # semicircles
    a2 = np.maximum(p[0] + phi * (p[1] + phi * (p[2] + phi * p[3])), 0.0)
    a4 = np.clip(p[4] + phi * (p[5] + phi * (p[6] + phi * p[7])), 72000.0, 172800.0)
    bdt_sod = np.mod(t + BDT_MINUS_GPST_S, 86400.0)
    local = np.mod(bdt_sod + lon_ipp * 43200.0 / np.pi, 86400.0)
    x = local - 50400.0
    vert_s = np.where(np.abs(x) < a4 / 4.0, 5e-9 + a2 * np.cos(2.0 * np.pi * x / a4), 5e-9)
    slant_m = C_MPS * vert_s / np.sqrt(1.0 - k * k)
    return np.where(valid, slant_m * (FREQ_B1I_HZ / f) ** 2, 0.0)


def saastamoinen_delay_m(rcv_ecef_m, elevation_rad, humidity: float = 0.7) -> np.ndarray:
    """Saastamoinen tropospheric delay (m) per row (RTKLIB ``tropmodel``: standard atmosphere at the
    receiver's height, relative humidity ``humidity``; ~2.4 m at the zenith at sea level, ~1.9 m at 1,600 m)."""
    el = np.atleast_1d(np.asarray(elevation_rad, float))
    r = np.broadcast_to(np.asarray(rcv_ecef_m, float), el.shape + (3,))
    lat, lon, h = _geodetic_rad(r)
    pos, azel = _rtk.Arr1Ddouble(3), _rtk.Arr1Ddouble(2)
    g = _gtime(1.0e9)                         # Saastamoinen with a standard atmosphere does not use the time
    out = np.zeros(el.shape)
    for i in range(el.shape[0]):
        if not (np.isfinite(el[i]) and el[i] > 0.0):
            continue
        pos[0], pos[1], pos[2] = float(lat[i]), float(lon[i]), float(h[i])
        azel[0], azel[1] = 0.0, float(el[i])
        out[i] = _rtk.tropmodel(g, pos, azel, float(humidity))
    return out


# -- single-point solution --------------------------------------------------------------------------------
# Default choice of the one signal per satellite the single-point solution uses: frequency bands in order.
DEFAULT_BAND_ORDER = {"G": "125", "E": "1576", "C": "261578", "J": "125", "R": "123"}


@dataclass(frozen=True)
class SinglePointSolution:
    """Per-epoch least-squares fixes (one row per epoch of the observations, NaN where none).

    ``clock_m`` (E, S): c·(receiver clock − GPST) per system of ``systems``, seen through that system's signals
    (inter-system biases included). ``vel_ecef_mps`` and ``clock_drift_mps`` from the Doppler range rates.
    ``n_sats`` satellites used, ``residual_rms_m`` / ``doppler_rms_mps`` the RMS of their post-fit residuals,
    ``pdop``; ``ok``: solved with at least one redundant satellite and converged. ``cov_pos_ecef_m2`` and
    ``cov_vel_ecef_m2ps2`` (E, 3, 3): the weighted least squares' covariance scaled by the a-posteriori variance
    factor where it exceeds 1 (the weights are a priori σ: 0.3 m + 0.3 m / sin E for code, 0.1 m/s / sin E for
    Doppler; biases common to an epoch, e.g. of the broadcast ionosphere, are not in it).
    """

    t_s: np.ndarray
    pos_ecef_m: np.ndarray
    clock_m: np.ndarray
    systems: tuple[str, ...]
    vel_ecef_mps: np.ndarray
    clock_drift_mps: np.ndarray
    n_sats: np.ndarray
    residual_rms_m: np.ndarray
    doppler_rms_mps: np.ndarray
    pdop: np.ndarray
    ok: np.ndarray
    cov_pos_ecef_m2: np.ndarray | None = None
    cov_vel_ecef_m2ps2: np.ndarray | None = None

    def receiver_clock_s(self) -> np.ndarray:
        """(E,) the receiver clock offset from GPST (s): the first system's clock (GPS when present)."""
        c = self.clock_m[:, 0] if self.clock_m.shape[1] else np.full(len(self.t_s), np.nan)
        return c / C_MPS

    def clock_s_per_row(self, epoch_index: np.ndarray, system: np.ndarray) -> np.ndarray:
        """Each observation row's receiver clock offset (s) from its own system's clock (NaN if absent)."""
        out = np.full(len(epoch_index), np.nan)
        for j, s in enumerate(self.systems):
            sel = system == s
            out[sel] = self.clock_m[epoch_index[sel], j] / C_MPS
        return out


def choose_signals(system, signal, preference: dict | None = None) -> np.ndarray:
    """Rank of each row's signal in the preference of its system (0 best; 999 if not listed).

    ``preference`` maps a system letter to a sequence of RINEX codes ('1C', '5Q') or band digits ('1', '5');
    absent systems use ``DEFAULT_BAND_ORDER``.
    """
    system = np.asarray(system, str)
    signal = np.asarray(signal, str)
    if system.size == 0:
        return np.zeros(0, int)
    pairs, inverse = np.unique(np.char.add(system, signal), return_inverse=True)
    ranks = np.full(len(pairs), 999, int)
    for i, pair in enumerate(pairs.tolist()):
        s, sig = pair[0], pair[1:]
        for k, item in enumerate((preference or {}).get(s, DEFAULT_BAND_ORDER.get(s, ""))):
            if sig == item or (len(item) == 1 and sig[:1] == item):
                ranks[i] = k
                break
    return ranks[inverse.reshape(-1)]


def single_point_solution(obs, *, systems=None, elevation_mask_deg: float = 10.0, signals: dict | None = None,
                          max_iterations: int = 10, outlier_sigma: float = 5.0,
                          initial_ecef_m=None, velocity: bool = True) -> SinglePointSolution:
    """Weighted least-squares fix per epoch of ``obs`` (a
    :class:`~skinav_graph.data.observations.GnssObservations`, or any object with its fields: nav sits below data and does not import it).

    One pseudorange per satellite (the best-ranked signal, :func:`choose_signals`), corrected by the rows'
    satellite clock, ionosphere and troposphere (``obs.corrected_pseudorange_m``); unknowns: position and one
    clock per constellation present. Weights as RTKLIB's: σ² = 0.3² + 0.3²/sin²E + σ²_sat + (0.5·iono)² +
    (0.3/(sin E + 0.1))² (rows without an elevation yet: σ = 1 m, no mask). Satellites below
    ``elevation_mask_deg`` are not used; the worst residual beyond ``outlier_sigma``·σ is dropped while a
    redundant satellite remains. The velocity and a common clock drift come from the corrected range rates of
    the same satellites (``velocity`` False skips them). The first epoch starts from ``initial_ecef_m``
    (default the Earth's centre), later ones from the previous fix.
    """
    system = np.asarray(obs.system, str)
    sats = np.asarray(obs.sat, str)
    if systems is None:
        systems = tuple(s for s in SYSTEM_LETTERS if (system == s).any())
    systems = tuple(systems)
    t_ep, start, stop = obs.epochs()
    n_ep, n_sys = len(t_ep), len(systems)
    out_pos = np.full((n_ep, 3), np.nan)
    out_clk = np.full((n_ep, n_sys), np.nan)
    out_vel = np.full((n_ep, 3), np.nan)
    out_drift = np.full(n_ep, np.nan)
    n_used = np.zeros(n_ep, int)
    res_rms = np.full(n_ep, np.nan)
    dop_rms = np.full(n_ep, np.nan)
    pdop = np.full(n_ep, np.nan)
    ok = np.zeros(n_ep, bool)
    cov_pos = np.full((n_ep, 3, 3), np.nan)
    cov_vel = np.full((n_ep, 3, 3), np.nan)

    pr = np.asarray(obs.corrected_pseudorange_m, float)
    rr = np.asarray(obs.corrected_range_rate_mps, float)
    el_all = np.asarray(obs.elevation_rad, float)
    var_sat = np.asarray(obs.sat_var_m2, float)
    iono = np.asarray(obs.iono_m, float)
    spos = np.asarray(obs.sat_pos_ecef_m, float)
    svel = np.asarray(obs.sat_vel_ecef_mps, float)
    rank = choose_signals(system, np.asarray(obs.signal, str), preference=signals)
    in_sys = np.isin(system, systems)
    mask_rad = math.radians(elevation_mask_deg)
    x = np.zeros(3) if initial_ecef_m is None else np.asarray(initial_ecef_m, float).copy()

    for e in range(n_ep):
        a, b = int(start[e]), int(stop[e])
        rows = np.arange(a, b)
        rows = rows[in_sys[a:b] & np.isfinite(pr[a:b]) & (rank[a:b] < 999)]
        if rows.size == 0:
            continue
        # one row per satellite: the best-ranked signal
        order = np.lexsort((rank[rows], sats[rows]))
        rows = rows[order]
        first = np.ones(rows.size, bool)
        first[1:] = sats[rows][1:] != sats[rows][:-1]
        rows = rows[first]
        el = el_all[rows]
        known = np.isfinite(el)
        rows = rows[~known | (el >= mask_rad)]
        if rows.size < 4:
            continue
        sol = _solve_epoch(x, rows, pr, spos, system, systems, el_all, var_sat, iono, max_iterations,
                           outlier_sigma)
        if sol is None:
            continue
        x_new, clk, used, rms, dop, converged, cov_pos[e] = sol
        out_pos[e] = x_new
        out_clk[e] = clk
        n_used[e] = used.size
        res_rms[e] = rms
        pdop[e] = dop
        ok[e] = converged and used.size > 3 + np.isfinite(clk).sum()
        if converged:
            x = x_new
        if converged and velocity:
            v = _solve_velocity(x_new, used, rr, spos, svel, el_all)
            if v is not None:
                out_vel[e], out_drift[e], dop_rms[e], cov_vel[e] = v
    return SinglePointSolution(np.asarray(t_ep, float), out_pos, out_clk, systems, out_vel, out_drift, n_used,
                               res_rms, dop_rms, pdop, ok, cov_pos, cov_vel)


def _sigma2(rows, el_all, var_sat, iono):
    el = el_all[rows]
    s = np.sin(np.where(np.isfinite(el), np.maximum(el, 0.05), np.nan))
    var = 0.09 + 0.09 / s ** 2 + np.nan_to_num(var_sat[rows]) + (0.5 * iono[rows]) ** 2 + (0.3 / (s + 0.1)) ** 2
    return np.where(np.isfinite(var), var, 1.0)


def _solve_epoch(x0, rows, pr, spos, system, systems, el_all, var_sat, iono, max_iterations, outlier_sigma):
    x = x0.copy()
    clk = np.zeros(len(systems))
    rows = rows.copy()
    converged = False
    for _pass in range(rows.size):
        sys_idx = np.array([systems.index(s) for s in system[rows]])
        present = np.unique(sys_idx)
        w = 1.0 / np.sqrt(_sigma2(rows, el_all, var_sat, iono))
        converged = False
        for _ in range(max_iterations):
            los = spos[rows] - x
            rng = np.linalg.norm(los, axis=1)
            u = los / rng[:, None]
            H = np.zeros((rows.size, 3 + present.size))
            H[:, :3] = -u
            for j, s in enumerate(present):
                H[sys_idx == s, 3 + j] = 1.0
            res = pr[rows] - (rng + clk[sys_idx])
            if rows.size < H.shape[1]:
                return None
            dx, *_ = np.linalg.lstsq(H * w[:, None], res * w, rcond=None)
            x = x + dx[:3]
            for j, s in enumerate(present):
                clk[s] += dx[3 + j]
            if np.linalg.norm(dx[:3]) < 1e-4:
                converged = True
                break
        los = spos[rows] - x
        rng = np.linalg.norm(los, axis=1)
        res = pr[rows] - (rng + clk[sys_idx])
        norm_res = np.abs(res) * w
        redundant = rows.size - (3 + present.size)
        if converged and redundant >= 2 and norm_res.max() > outlier_sigma:
            rows = np.delete(rows, int(np.argmax(norm_res)))
            continue
        break
    if rows.size < 4:
        return None
    clk_out = np.full(len(systems), np.nan)
    clk_out[present] = clk[present]
    try:
        Q = np.linalg.inv(H.T @ H)
        dop = float(np.sqrt(np.trace(Q[:3, :3])))
        Hw = H * w[:, None]
        dof = rows.size - H.shape[1]
        factor = max(1.0, float(np.sum((w * res) ** 2)) / dof) if dof > 0 else 1.0
        cov = np.linalg.inv(Hw.T @ Hw)[:3, :3] * factor
    except np.linalg.LinAlgError:
        dop, cov = float("nan"), np.full((3, 3), np.nan)
    return x, clk_out, rows, float(np.sqrt(np.mean(res ** 2))), dop, converged, cov


def _solve_velocity(x, rows, rr, spos, svel, el_all):
    rows = rows[np.isfinite(rr[rows])]
    if rows.size < 5:
        return None
    los = spos[rows] - x
    u = los / np.linalg.norm(los, axis=1)[:, None]
    # range rate = u·(v_sat − v_rcv) + c·drift_rcv  →  −u·v_rcv + c·drift = rr − u·v_sat
    H = np.hstack([-u, np.ones((rows.size, 1))])
    y = rr[rows] - np.einsum("ij,ij->i", u, svel[rows])
    el = el_all[rows]
    w = np.where(np.isfinite(el), np.sin(np.maximum(np.nan_to_num(el, nan=1.0), 0.05)), 1.0) / 0.1
    Hw = H * w[:, None]
    sol, *_ = np.linalg.lstsq(Hw, y * w, rcond=None)
    res = y - H @ sol
    factor = max(1.0, float(np.sum((w * res) ** 2)) / (rows.size - 4))
    try:
        cov = np.linalg.inv(Hw.T @ Hw)[:3, :3] * factor
    except np.linalg.LinAlgError:
        cov = np.full((3, 3), np.nan)
    return sol[:3], float(sol[3]), float(np.sqrt(np.mean(res ** 2))), cov


def residuals_at(obs, pos_ecef_m, vel_ecef_mps=None, *, elevation_mask_deg: float = 10.0,
                 signals: dict | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Post-fit residuals of the rows at given receiver positions (and velocities), one per epoch of ``obs``.

    Only the clocks are estimated: per epoch, one receiver clock per constellation (the weighted mean of its
    satellites' corrected pseudorange minus range) and one clock drift (the mean of the range-rate misfits).
    Rows used: the best-ranked signal of each satellite (:func:`choose_signals`) at or above the mask.
    Returns (pseudorange residual (M,), range-rate residual (M,), used (M,) bool), NaN on rows not used or where
    ``pos``/``vel`` is NaN — the check of a log's raw measurements against a reference trajectory.
    """
    t_ep, start, stop = obs.epochs()
    pos = np.asarray(pos_ecef_m, float)
    if pos.shape != (len(t_ep), 3):
        raise DataError(f"residuals_at: expected one position per epoch ({len(t_ep)}, 3), got {pos.shape}")
    vel = None if vel_ecef_mps is None else np.asarray(vel_ecef_mps, float)
    ei = np.repeat(np.arange(len(t_ep)), stop - start)
    sats = np.asarray(obs.sat, str)
    system = np.asarray(obs.system, str)
    rank = choose_signals(system, np.asarray(obs.signal, str), preference=signals)
    # the best-ranked row of each satellite in each epoch
    order = np.lexsort((rank, sats, ei))
    first = np.r_[True, (sats[order][1:] != sats[order][:-1]) | (ei[order][1:] != ei[order][:-1])]
    used = np.zeros(len(sats), bool)
    used[order[first]] = True
    used &= (rank < 999) & (np.asarray(obs.elevation_rad) >= math.radians(elevation_mask_deg))
    used &= np.isfinite(pos[ei]).all(axis=1)
    spos = np.asarray(obs.sat_pos_ecef_m, float)
    los = spos - pos[ei]
    rng = np.linalg.norm(los, axis=1)
    misfit = np.asarray(obs.corrected_pseudorange_m, float) - rng
    w = 1.0 / _sigma2(np.arange(len(sats)), np.asarray(obs.elevation_rad, float), np.asarray(obs.sat_var_m2),
                      np.asarray(obs.iono_m))
    pr_res = np.full(len(sats), np.nan)
    rr_res = np.full(len(sats), np.nan)
    key = ei * 8 + np.searchsorted(np.array(SYSTEM_LETTERS), system) if len(sats) else ei
    for k in np.unique(key[used]):
        sel = used & (key == k)
        if sel.sum() < 2:
            continue                                   # a lone satellite of its system only fixes its clock
        clock = np.sum(w[sel] * misfit[sel]) / np.sum(w[sel])
        pr_res[sel] = misfit[sel] - clock
    if vel is not None:
        u = los / rng[:, None]
        rr = np.asarray(obs.corrected_range_rate_mps, float) - np.einsum(
            "ij,ij->i", u, np.asarray(obs.sat_vel_ecef_mps, float) - vel[ei])
        ok = used & np.isfinite(rr)
        for e in np.unique(ei[ok]):
            sel = ok & (ei == e)
            if sel.sum() >= 2:
                rr_res[sel] = rr[sel] - rr[sel].mean()
    return pr_res, rr_res, used
