"""Raw GNSS measurements: u-blox RXM-RAWX + RXM-SFRBX logs and RINEX 3 observation + navigation files.

Everything is decoded by pyrtklib5 (the RTKLIB demo5 binding): the UBX frames (``input_ubxf``: RAWX
observations with RTKLIB's lock-time and half-cycle handling, SFRBX navigation frames into ephemerides, the BeiDou
D1 ionosphere coefficients by ``decode_bds_d1``), RINEX files (``readrnx``), and RINEX output (``convrnx``).
The satellite side of every row is computed by :func:`skinav_graph.data.observations.observations_with_satellites`
(:mod:`skinav_graph.nav.satellites`); the receiver is located by single-point solutions for the corrections.

What is kept, per row (one satellite signal of one epoch):

* rows with a pseudorange, of the configured ``systems`` and ``signals``, whose satellite has a usable broadcast
  ephemeris (others are counted in the report: ``info`` shows the coverage), at or above ``elevation_floor_deg``
  (default 0°: only satellites below the horizon are dropped) and ``min_cn0_dbhz``. The elevation *mask*
  (``elevation_mask_deg``, default 10°) is a model option: the rows stay, the single-point solution here and the
  tightly coupled models apply it, and C/N0 stays for the models' weighting.
* ``slip`` = RTKLIB's loss-of-lock indicator (u-blox: lock time reset or shorter than the previous epoch's) or
  its unresolved half-cycle flag; ``lock_s`` the u-blox lock time (it saturates at 64.5 s), NaN from RINEX.
  The carrier is NaN where u-blox marked it invalid, the Doppler where it is absent.

RTKLIB as compiled in pyrtklib5 keeps three frequency slots per system (NFREQ = 3, no extra slots) and BeiDou up
to C46: from a u-blox F9 log it keeps GPS L1 C/A, L2C, L5; Galileo E1, E5a (E5b when tracked); BeiDou B1I, B2I
or B2a; it drops BeiDou B3I and B1C and Galileo E6, and BeiDou satellites above C46 (the walk log: 24–28
GPS/Galileo/BeiDou satellites an epoch logged, 22–25 decoded; 16 of them with a healthy ephemeris, 28–30
signals kept an epoch).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pymap3d
import pyrtklib5 as _rtk

from ..core.errors import ConfigError, DataError, InputFileError
from ..data.observations import GnssObservations, observations_with_satellites
from ..data.samples import QUALITY_SINGLE, GnssFixes
from ..nav import satellites as nav_sat
from ..nav.earth import R_en
from ..nav.satellites import Constellation, SinglePointSolution
from .raw_gnss_options import RawGnssOptions

log = logging.getLogger("skinav_graph.io")

_LLI_SLIP = int(_rtk.LLI_SLIP)
_LLI_HALFC = int(_rtk.LLI_HALFC)
_N_SLOTS = int(_rtk.NFREQ) + int(_rtk.NEXOBS)
_SYS_MASK = {"G": _rtk.SYS_GPS, "E": _rtk.SYS_GAL, "C": _rtk.SYS_CMP, "J": _rtk.SYS_QZS}


@dataclass
class RawGnssReport:
    """What a raw reader decoded, kept and dropped: for the log and ``info``."""

    file: str
    epochs: int = 0                                   # observation epochs decoded
    rows_decoded: int = 0                             # satellite signals with a pseudorange
    rows_kept: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    sats_seen: tuple[str, ...] = ()                   # of the kept systems
    decoded_sats_per_epoch: tuple = ()                # (min, median, max) satellites with a pseudorange, kept
                                                      # systems, before the ephemeris and health checks
    sats_without_ephemeris: tuple[str, ...] = ()
    sats_unusable: tuple[str, ...] = ()               # an ephemeris, but unhealthy or expired at every row
    messages: dict[str, int] = field(default_factory=dict)   # decoder events (UBX)
    ion_source: dict[str, str] = field(default_factory=dict)

    def drop(self, reason: str, n: int) -> None:
        if n:
            self.dropped[reason] = self.dropped.get(reason, 0) + int(n)

    def summary(self) -> str:
        s = f"{self.file}: {self.epochs} epochs, {self.rows_kept} of {self.rows_decoded} signal rows kept"
        if self.dropped:
            s += "; dropped " + ", ".join(f"{n} {why}" for why, n in sorted(self.dropped.items()))
        if self.sats_without_ephemeris:
            s += f"; no ephemeris for {', '.join(self.sats_without_ephemeris)}"
        return s


@dataclass(frozen=True)
class RawGnss:
    """A raw reader's result: the observations, the ephemerides, the single-point solution, the report."""

    observations: GnssObservations
    constellation: Constellation
    spp: SinglePointSolution
    report: RawGnssReport
    options: RawGnssOptions | None = None


# -- options ------------------------------------------------------------------------------------------------
def _check_options(opt: RawGnssOptions, where: str) -> dict:
    """The signal preference of validated options (ConfigError naming the option): syntax, then whether RTKLIB
    knows each signal of its system."""
    prefs = opt.check(where)
    for s, codes in prefs.items():
        for c in codes:
            if len(c) == 2 and nav_sat.signal_frequency_hz(s, c) <= 0:
                raise ConfigError(f"{c!r} is not a signal code of system {s} (e.g. 1C, 2L, 5Q, or a band 1, 5)",
                                  key_path=f"{where}.signals.{s}")
    return prefs


# -- file checks ----------------------------------------------------------------------------------------------
def _existing_file(path) -> Path:
    p = Path(path)
    if not p.exists():
        raise InputFileError(p, "file not found")
    if p.is_dir():
        raise InputFileError(p, "is a directory, expected a file")
    if p.stat().st_size == 0:
        raise InputFileError(p, "file is empty")
    return p


def _check_rinex_header(path: Path, kind: str) -> None:
    """The first line must carry RINEX's 'RINEX VERSION / TYPE' label; ``kind`` 'O' observation or 'N' nav."""
    with open(path, "rb") as fh:
        first = fh.readline(200).decode("ascii", "replace")
    if "RINEX VERSION / TYPE" not in first:
        raise InputFileError(path, "not a RINEX file: the first line has no 'RINEX VERSION / TYPE' label",
                             line=1)
    try:
        version = float(first[:9])
    except ValueError:
        raise InputFileError(path, f"unreadable RINEX version {first[:9].strip()!r}", line=1) from None
    ftype = first[20:21]
    if kind == "O" and ftype != "O":
        raise InputFileError(path, f"a RINEX {'navigation' if ftype in 'NGHLJICQ' else repr(ftype)} file where an "
                                   "observation file was expected", line=1)
    if kind == "N" and ftype not in "NGHLJICQ":
        raise InputFileError(path, "a RINEX observation file where a navigation file was expected" if ftype == "O"
                             else f"not a RINEX navigation file (type {ftype!r})", line=1)
    if version < 3.0 and kind == "O":
        raise InputFileError(path, f"RINEX {version:.2f}: observation files of version 3 or later are read "
                                   "(RINEX 2 signal codes are ambiguous)", line=1)


# -- extraction from pyrtklib5 observations -------------------------------------------------------------------
class _Rows:
    """Measurement rows gathered from pyrtklib5 obsd_t records."""

    def __init__(self, systems, prefs):
        self.systems = set(systems)
        self.prefs = prefs
        self.cols = {k: [] for k in ("t", "sat", "sig", "P", "D", "L", "lam", "snr", "lock", "lli")}
        self.decoded = 0
        self.other_system = 0
        self.unknown_signal = 0
        self.seen: set[str] = set()
        self._ids: dict[int, str] = {}
        self._sigs: dict = {}

    def add_epoch(self, data, n: int, lockt=None) -> None:
        c = self.cols
        ids, sigs = self._ids, self._sigs
        for i in range(n):
            d = data[i]
            no = d.sat
            sid = ids.get(no)
            if sid is None:
                sid = ids[no] = nav_sat.sat_id(no)
            t = float(d.time.time) + float(d.time.sec)
            P, code = d.P, d.code
            kept_system = bool(sid) and sid[0] in self.systems
            for j in range(_N_SLOTS):
                cj = code[j]
                if cj == 0 or P[j] == 0.0:
                    continue
                self.decoded += 1
                if not kept_system:
                    self.other_system += 1
                    continue
                self.seen.add(sid)
                key = (sid[0], cj)
                sig_lam = sigs.get(key)
                if sig_lam is None:
                    sig_lam = sigs[key] = self._signal(sid[0], cj)
                if sig_lam is False:
                    self.unknown_signal += 1
                    continue
                c["t"].append(t)
                c["sat"].append(sid)
                c["sig"].append(sig_lam[0])
                c["P"].append(P[j])
                c["L"].append(d.L[j])
                c["D"].append(d.D[j])
                c["lam"].append(sig_lam[1])
                c["snr"].append(d.SNR[j])
                c["lock"].append(np.nan if lockt is None else lockt[no - 1, j])
                c["lli"].append(d.LLI[j])

    def _signal(self, system: str, code: int):
        """(RINEX code, wavelength) of an RTKLIB code of a system, or False when not kept or unknown."""
        sig = _rtk.code2obs(code)
        pref = self.prefs.get(system)
        if pref is not None and not any(sig == p or (len(p) == 1 and sig[0] == p) for p in pref):
            return False
        f = nav_sat.signal_frequency_hz(system, sig)
        return (sig, nav_sat.C_MPS / f) if f > 0 else False

    def arrays(self) -> dict:
        a = {k: np.asarray(v) for k, v in self.cols.items()}
        if not len(a["t"]):
            return a
        rank = nav_sat.choose_signals(a["sat"].astype("<U1"), a["sig"], preference=self.prefs)
        order = np.lexsort((rank, a["sat"], a["t"]))       # by time, satellite, preferred signal first
        return {k: v[order] for k, v in a.items()}


def _assemble(rows: _Rows, constellation: Constellation, opt: RawGnssOptions, report: RawGnssReport,
              source: str) -> RawGnss:
    report.rows_decoded = rows.decoded
    report.drop("rows of other systems", rows.other_system)
    report.drop("rows of unselected or unknown signals", rows.unknown_signal)
    report.sats_seen = tuple(sorted(rows.seen))
    report.sats_without_ephemeris = tuple(s for s in report.sats_seen if not constellation.covers(s)[0])
    a = rows.arrays()
    if not len(a.get("t", ())):
        raise InputFileError(source, f"no pseudorange of the systems {', '.join(opt.systems)} in the file")
    per_epoch = _sats_per_epoch(a["t"], a["sat"])
    report.decoded_sats_per_epoch = (int(per_epoch.min()), float(np.median(per_epoch)), int(per_epoch.max()))
    # exact duplicates (the same satellite, signal and epoch twice) keep their first row
    key = np.char.add(np.char.add(a["t"].astype(str), a["sat"]), a["sig"])
    _, first = np.unique(key, return_index=True)
    keep = np.zeros(len(key), bool)
    keep[first] = True
    report.drop("duplicate rows", int((~keep).sum()))
    cn0_ok = a["snr"] >= opt.min_cn0_dbhz
    report.drop(f"rows below {opt.min_cn0_dbhz:g} dB-Hz", int((keep & ~cn0_ok).sum()))
    keep &= cn0_ok
    covered = constellation.covers(a["sat"])
    report.drop("rows without an ephemeris", int((keep & ~covered).sum()))
    keep &= covered
    a = {k: v[keep] for k, v in a.items()}
    if not len(a["t"]):
        raise InputFileError(source, "no broadcast ephemeris for any observed satellite "
                                     f"(observed: {', '.join(report.sats_seen) or 'none'}; ephemerides: "
                                     f"{', '.join(constellation.sats) or 'none'}): the log needs RXM-SFRBX, or "
                                     "give a RINEX navigation file (inputs.gnss.nav)")
    m = len(a["t"])
    L, D = a["L"].astype(float), a["D"].astype(float)
    lam = a["lam"]
    lli = a["lli"].astype(int)
    spp_opts = {"systems": tuple(s for s in nav_sat.SYSTEM_LETTERS if s in (opt.spp_systems or opt.systems)),
                "elevation_mask_deg": opt.elevation_mask_deg, "signals": rows.prefs or None}
    try:
        obs, spp, kept = observations_with_satellites(
            constellation, t_s=a["t"], sat=a["sat"], signal=a["sig"], pseudorange_m=a["P"],
            range_rate_mps=np.where(D != 0.0, -lam * D, np.nan), carrier_m=np.where(L != 0.0, lam * L, np.nan),
            wavelength_m=lam, cn0_dbhz=a["snr"].astype(float), lock_s=a["lock"].astype(float),
            slip=(lli & (_LLI_SLIP | _LLI_HALFC)) != 0, spp_options=spp_opts, source=source)
    except DataError as err:
        raise InputFileError(source, str(err)) from None
    report.drop("rows of unhealthy or expired ephemerides", int((~kept).sum()))
    report.sats_unusable = tuple(sorted(set(a["sat"][~kept].tolist()) - set(a["sat"][kept].tolist())))
    floor = obs.elevation_rad >= np.radians(opt.elevation_floor_deg)
    if not floor.all():
        report.drop(f"rows below {opt.elevation_floor_deg:g}° elevation", int((~floor).sum()))
        obs = obs.select(floor)
    report.rows_kept = len(obs)
    report.epochs = obs.n_epochs
    report.ion_source = dict(constellation.ion_source)
    if "C" in constellation.ion_params and (obs.system == "C").any():
        fixed = spp.pos_ecef_m[np.isfinite(spp.pos_ecef_m).all(axis=1)]
        own = constellation.beidou_model_rows(np.median(fixed, axis=0)) if len(fixed) else [True]
        if not own[0]:
            report.ion_source["C"] = (f"as GPS (BeiDou's coefficients held; beidou_ionosphere "
                                      f"{constellation.beidou_ionosphere}: outside their service area)")
    return RawGnss(obs, constellation, spp, report, opt)


def _sats_per_epoch(t: np.ndarray, sats: np.ndarray) -> np.ndarray:
    """Distinct satellites per distinct time (rows sorted by time)."""
    new_epoch = np.r_[True, t[1:] != t[:-1]]
    new_sat = new_epoch | np.r_[True, sats[1:] != sats[:-1]]
    return np.add.reduceat(new_sat.astype(int), np.flatnonzero(new_epoch))


# -- u-blox ---------------------------------------------------------------------------------------------------
_UBX_EVENTS = {1: "observation epochs", 2: "ephemerides", 3: "SBAS messages", 9: "ionosphere/UTC parameters",
               -1: "messages RTKLIB could not decode"}


def _decode_ubx(path: Path, systems, prefs):
    raw = _rtk.raw_t()
    if _rtk.init_raw(raw, _rtk.STRFMT_UBX) != 1:
        raise InputFileError(path, "pyrtklib5 could not initialise its u-blox decoder")
    fw = _rtk.FileWrapper(str(path), "rb")
    rows = _Rows(systems, prefs)
    events: dict[int, int] = {}
    bds_ion: list[tuple] = []
    buf = getattr(_rtk, "Arr1Dunsigned char")(380)
    while True:
        r = _rtk.input_ubxf(raw, fw)
        if r == -2:                                    # end of file
            break
        events[r] = events.get(r, 0) + 1
        if r == 1:
            rows.add_epoch(raw.obs.data, raw.obs.n, raw.lockt)
        elif r == 2 and "C" in systems:
            ion = _bds_ionosphere(raw, buf)
            if ion is not None:
                bds_ion.append(ion)
    return raw, rows, events, bds_ion


def _bds_ionosphere(raw, buf):
    """BeiDou D1 Klobuchar coefficients of the subframes that just gave an ephemeris (RTKLIB's u-blox decoder
    stores BeiDou's ephemeris but not its ionosphere: decode_bds_d1 reads it from the same subframes)."""
    sat = int(raw.ephsat)
    prn = _rtk.Arr1Dint(1)
    if _rtk.satsys(sat, prn) != _rtk.SYS_CMP or prn[0] <= 5:       # C01-C05 are GEOs with D2 frames
        return None
    sub = raw.subfrm
    for j in range(380):
        buf[j] = sub[sat - 1, j]
    eph, ion, utc = _rtk.eph_t(), _rtk.Arr1Ddouble(8), _rtk.Arr1Ddouble(8)
    _rtk.decode_bds_d1(buf, eph, ion, utc)
    vals = tuple(float(x) for x in ion)
    return vals if any(vals) and all(np.isfinite(vals)) else None


def load_ubx_raw(path, options: RawGnssOptions | None = None, nav_files=(), *,
                 key_path: str = "inputs.gnss.options") -> RawGnss:
    """Read a u-blox log's RXM-RAWX observations and RXM-SFRBX ephemerides (and optional RINEX navigation
    files) into :class:`RawGnss`. The log's NAV-PVT solution is read by :func:`skinav_graph.io.ubx.read_ubx`."""
    opt = options or RawGnssOptions()
    prefs = _check_options(opt, key_path)
    path = _existing_file(path)
    navs = [_read_rinex_nav(_existing_file(f)) for f in nav_files]
    raw, rows, events, bds_ion = _decode_ubx(path, opt.systems, prefs)
    report = RawGnssReport(str(path), messages={_UBX_EVENTS.get(k, f"event {k}"): v for k, v in events.items()})
    if not events.get(1):
        raise InputFileError(path, "no UBX RXM-RAWX observation in the log (enable RXM-RAWX and RXM-SFRBX "
                                   "output on the receiver; a NAV-PVT solution is read with format: ubx)")
    ion_params, ion_source = _ionosphere(raw.nav, navs, bds_ion)
    con = Constellation.from_nav(raw.nav, *navs, ion_params=ion_params, ion_source=ion_source,
                                 source=", ".join([str(path)] + [str(f) for f in nav_files]))
    con.beidou_ionosphere = opt.beidou_ionosphere
    con._more = con._more + (raw,)                     # raw_t owns the log's nav_t: keep it alive with it
    if not con.sats and not navs:
        raise InputFileError(path, "no broadcast ephemeris in the log (RXM-SFRBX missing?): enable RXM-SFRBX "
                                   "output, or give a RINEX navigation file (inputs.gnss.nav)")
    return _assemble(rows, con, opt, report, str(path))


def _ionosphere(nav, more, bds_ion):
    """Broadcast Klobuchar coefficients per system and where they came from."""
    params, source = {}, {}
    for nv in (nav,) + tuple(more):
        g = np.array(list(nv.ion_gps), float)
        if "G" not in params and np.any(g != 0.0):
            params["G"] = g
        c = np.array(list(nv.ion_cmp), float)
        if "C" not in params and np.any(c != 0.0):
            params["C"] = c
    if "C" not in params and bds_ion:
        vals, counts = np.unique(np.array(bds_ion), axis=0, return_counts=True)
        params["C"] = vals[int(np.argmax(counts))]
    source["G"] = source["E"] = ("Klobuchar, broadcast GPS coefficients" if "G" in params else
                                 "Klobuchar, RTKLIB's default coefficients (no GPS ionosphere page in the data)")
    source["C"] = "BeiDou's model, broadcast coefficients" if "C" in params else "as GPS (no BeiDou coefficients)"
    return params, source


# -- RINEX ----------------------------------------------------------------------------------------------------
def _read_rinex_nav(path: Path):
    _check_rinex_header(path, "N")
    nav, obs, sta = _rtk.nav_t(), _rtk.obs_t(), _rtk.sta_t()
    if _rtk.readrnx(str(path), 0, "", obs, nav, sta) != 1 or nav.n == 0:
        raise InputFileError(path, "no GPS/Galileo/BeiDou/QZSS ephemeris in this RINEX navigation file (pyrtklib5's "
                                   "readrnx read none: no record, or an unreadable header)")
    return nav


def load_constellation(nav_files, *, beidou_ionosphere: str = "auto") -> Constellation:
    """The broadcast ephemerides (and Klobuchar coefficients) of RINEX navigation file(s), e.g. for a simulator
    placing satellites along a simulated run (sim sits below io: the app reads, the simulator takes this)."""
    if isinstance(nav_files, (str, Path)):
        nav_files = [nav_files]
    if not nav_files:
        raise ConfigError("no RINEX navigation file given")
    navs = [_read_rinex_nav(_existing_file(f)) for f in nav_files]
    params, source = _ionosphere(navs[0], navs[1:], [])
    con = Constellation.from_nav(*navs, ion_params=params, ion_source=source,
                                 source=", ".join(str(f) for f in nav_files))
    con.beidou_ionosphere = beidou_ionosphere
    return con


def load_rinex(obs_path, nav_files, options: RawGnssOptions | None = None, *,
               key_path: str = "inputs.gnss.options") -> RawGnss:
    """Read a RINEX 3 observation file with its RINEX navigation file(s) into :class:`RawGnss`."""
    opt = options or RawGnssOptions()
    prefs = _check_options(opt, key_path)
    obs_path = _existing_file(obs_path)
    if isinstance(nav_files, (str, Path)):
        nav_files = [nav_files]
    if not nav_files:
        raise ConfigError("format rinex needs the navigation file(s) of the observations", key_path="inputs.gnss.nav")
    navs = [_read_rinex_nav(_existing_file(f)) for f in nav_files]
    _check_rinex_header(obs_path, "O")
    rnx_obs, nav_dummy, sta = _rtk.obs_t(), _rtk.nav_t(), _rtk.sta_t()
    if _rtk.readrnx(str(obs_path), 0, "", rnx_obs, nav_dummy, sta) != 1 or rnx_obs.n == 0:
        raise InputFileError(obs_path, "pyrtklib5 read no observation from this RINEX file (unreadable header or "
                                       "no epoch)")
    _rtk.sortobs(rnx_obs)
    rows = _Rows(opt.systems, prefs)
    rows.add_epoch(rnx_obs.data, rnx_obs.n)
    report = RawGnssReport(str(obs_path))
    ion_params, ion_source = _ionosphere(navs[0], navs[1:], [])
    con = Constellation.from_nav(*navs, ion_params=ion_params, ion_source=ion_source,
                                 source=", ".join(str(f) for f in nav_files))
    con.beidou_ionosphere = opt.beidou_ionosphere
    return _assemble(rows, con, opt, report, str(obs_path))


def read_ubx_raw(path, options: RawGnssOptions | None = None, nav_files=()) -> tuple[GnssObservations,
                                                                                     Constellation]:
    """(observations, constellation) of a u-blox log (see :func:`load_ubx_raw`); the summary is logged."""
    out = load_ubx_raw(path, options, nav_files)
    (log.warning if out.report.sats_without_ephemeris else log.info)(out.report.summary())
    return out.observations, out.constellation


def read_rinex(obs_path, nav_files, options: RawGnssOptions | None = None) -> tuple[GnssObservations,
                                                                                   Constellation]:
    """(observations, constellation) of RINEX 3 observation + navigation files (see :func:`load_rinex`)."""
    out = load_rinex(obs_path, nav_files, options)
    (log.warning if out.report.sats_without_ephemeris else log.info)(out.report.summary())
    return out.observations, out.constellation


# -- summary for info ----------------------------------------------------------------------------------------
def describe(raw: RawGnss) -> list[str]:
    """Lines for ``info``: epochs, satellites per epoch, signals, valid measurements, slips, ephemeris coverage,
    the ionosphere used and the single-point solution's fit."""
    obs, rep, con, spp = raw.observations, raw.report, raw.constellation, raw.spp
    t, _, _ = obs.epochs()
    dur = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    rate = f", {(len(t) - 1) / dur:.1f} Hz" if dur > 0 else ""
    n_sat = obs.satellites_per_epoch()
    lines = [f"raw GNSS {rep.file}: {obs.n_epochs} epochs over {dur:.1f} s{rate}, {len(obs)} signal rows "
             f"({', '.join(obs.systems)})"]
    dec = rep.decoded_sats_per_epoch
    lines.append(f"  satellites per epoch: min {n_sat.min()}, median {np.median(n_sat):g}, max {n_sat.max()} "
                 f"with a usable ephemeris (decoded {dec[0]}/{dec[1]:g}/{dec[2]}); signals per epoch "
                 f"{obs.signals_per_epoch().min()}-{obs.signals_per_epoch().max()}")
    sig = "; ".join(f"{s} " + ", ".join(f"{k} {v}" for k, v in d.items()) for s, d in obs.signal_counts().items())
    lines.append(f"  signals (rows): {sig}")
    m = max(len(obs), 1)
    lines.append(f"  valid: pseudorange 100 %, carrier {100 * np.isfinite(obs.carrier_m).sum() / m:.1f} %, Doppler "
                 f"{100 * np.isfinite(obs.range_rate_mps).sum() / m:.1f} %; slips (loss of lock or half-cycle) "
                 f"{int(obs.slip.sum())} ({100 * obs.slip.sum() / m:.1f} % of rows)")
    counts = con.ephemeris_count()
    cov = f"  ephemerides: {len(con.sats)} satellites (" + ", ".join(f"{k} {v}" for k, v in counts.items()) + ")"
    if rep.sats_without_ephemeris:
        cov += f"; observed without one: {', '.join(rep.sats_without_ephemeris)}"
    if rep.sats_unusable:
        cov += f"; unhealthy or expired: {', '.join(rep.sats_unusable)}"
    lines.append(cov)
    groups: dict[str, list[str]] = {}
    for k in ("G", "E", "C", "J"):
        if k in rep.ion_source and (k in obs.systems or k in ("G",)):
            groups.setdefault(rep.ion_source[k], []).append(k)
    lines.append("  ionosphere: " + "; ".join(f"{', '.join(ks)}: {v}" for v, ks in groups.items()))
    if rep.dropped:
        lines.append("  dropped: " + ", ".join(f"{n} {why}" for why, n in sorted(rep.dropped.items())))
    ok = spp.ok
    if ok.any():
        mask = raw.options.elevation_mask_deg if raw.options is not None else 10.0
        lines.append(f"  single-point solution ({'+'.join(spp.systems)}, mask {mask:g}°): {int(ok.sum())} of "
                     f"{len(ok)} epochs, {spp.n_sats[ok].min()}-{spp.n_sats[ok].max()} satellites, residual RMS "
                     f"median {np.median(spp.residual_rms_m[ok]):.2f} m (max {spp.residual_rms_m[ok].max():.2f}), "
                     f"Doppler {np.nanmedian(spp.doppler_rms_mps[ok]):.3f} m/s, PDOP median "
                     f"{np.median(spp.pdop[ok]):.2f}")
    else:
        lines.append("  single-point solution: no epoch")
    return lines


# -- the single-point solution as fixes ------------------------------------------------------------------------
def spp_fixes(spp: SinglePointSolution) -> GnssFixes:
    """The single-point solution as :class:`.GnssFixes` (quality 5, single): the epochs with a fix, σ per NED
    axis from its covariance (:class:`~skinav_graph.nav.satellites.SinglePointSolution`), velocities from the
    Doppler fit. What a loosely coupled solve of a raw-only input uses, and what ``info`` compares."""
    good = spp.ok & np.isfinite(spp.pos_ecef_m).all(axis=1)
    if not good.any():
        raise DataError("no epoch has a single-point solution")
    p = spp.pos_ecef_m[good]
    lat, lon, h = pymap3d.ecef2geodetic(p[:, 0], p[:, 1], p[:, 2])
    lat, lon, h = (np.atleast_1d(np.asarray(a, float)) for a in (lat, lon, h))
    R = R_en(np.radians(lat), np.radians(lon))                    # NED -> ECEF per fix
    cov_n = np.einsum("nji,njk,nkl->nil", R, spp.cov_pos_ecef_m2[good], R)
    sigma_pos_n = np.sqrt(np.maximum(np.diagonal(cov_n, axis1=1, axis2=2), 0.0))
    vel_n = np.einsum("nji,nj->ni", R, spp.vel_ecef_mps[good])
    cov_v = np.einsum("nji,njk,nkl->nil", R, spp.cov_vel_ecef_m2ps2[good], R)
    sigma_vel_n = np.sqrt(np.maximum(np.diagonal(cov_v, axis1=1, axis2=2), 0.0))
    no_vel = ~(np.isfinite(vel_n).all(axis=1) & np.isfinite(sigma_vel_n).all(axis=1))
    vel_n[no_vel] = np.nan
    sigma_vel_n[no_vel] = np.nan
    return GnssFixes(spp.t_s[good], lat, lon, h, sigma_pos_n, np.full(int(good.sum()), QUALITY_SINGLE),
                     vel_n, sigma_vel_n, spp.n_sats[good].astype(np.int64))


# -- RINEX output ---------------------------------------------------------------------------------------------
def write_rinex_from_ubx(ubx_path, obs_path, nav_path, *, systems=("G", "E", "C", "J"), start_gpst_unix_s=None,
                         end_gpst_unix_s=None) -> tuple[Path, Path]:
    """RINEX 3.04 observation and (mixed) navigation files of a u-blox log, written by pyrtklib5's convrnx
    (RTKLIB's convbin; its three frequency slots, see the module docstring). The navigation file holds every
    ephemeris of the log; the observations can be cut to [start, end] (GPST Unix s)."""
    src = _existing_file(ubx_path)
    bad = [s for s in systems if s not in _SYS_MASK]
    if bad:
        raise ConfigError(f"unknown system {bad[0]!r}: expected some of {', '.join(_SYS_MASK)}")
    obs_path, nav_path = Path(obs_path), Path(nav_path)

    def opts(cut: bool):
        o = _rtk.rnxopt_t()
        o.rnxver, o.obstype, o.freqtype = 304, _rtk.OBSTYPE_ALL, _rtk.FREQTYPE_ALL
        o.navsys = int(np.bitwise_or.reduce([int(_SYS_MASK[s]) for s in systems]))
        o.tint, o.ttol, o.sep_nav, o.outiono, o.outtime = 0.0, 0.005, 0, 1, 1
        if cut and start_gpst_unix_s is not None:
            o.ts = nav_sat._gtime(float(start_gpst_unix_s))
        if cut and end_gpst_unix_s is not None:
            o.te = nav_sat._gtime(float(end_gpst_unix_s))
        return o

    for p in (obs_path, nav_path):
        p.parent.mkdir(parents=True, exist_ok=True)
    cut = start_gpst_unix_s is not None or end_gpst_unix_s is not None
    # with a time window convrnx also drops the ephemerides received outside it: the navigation file is
    # written from the whole log in a second pass
    ok = _rtk.convrnx(_rtk.STRFMT_UBX, opts(True), str(src), [str(obs_path), "" if cut else str(nav_path)]
                      + [""] * 7)
    if cut and ok == 1:
        ok = _rtk.convrnx(_rtk.STRFMT_UBX, opts(False), str(src), ["", str(nav_path)] + [""] * 7)
    if ok != 1 or not obs_path.exists() or not nav_path.exists():
        raise InputFileError(src, "pyrtklib5's convrnx wrote no RINEX (no RXM-RAWX/RXM-SFRBX in the window?)")
    return obs_path, nav_path


__all__ = ["RawGnss", "RawGnssOptions", "RawGnssReport", "load_constellation", "load_rinex", "load_ubx_raw", "read_rinex",
           "read_ubx_raw", "describe", "spp_fixes", "write_rinex_from_ubx"]
