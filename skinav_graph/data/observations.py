"""Raw GNSS observations: one row per satellite signal per epoch, with the satellite side computed at the edge.

:class:`GnssObservations` holds flat arrays (M rows), grouped by epoch and sorted by time. The measurement side
is what the receiver logged; the satellite side is what :mod:`skinav_graph.nav.satellites` computed for the
row when the file was read (or the simulator made it), so that a measurement model needs no ephemeris:

* ``sat_pos_ecef_m`` is the satellite at its transmission time, **rotated into the ECEF frame at reception**
  (the Earth's rotation during the ~70 ms flight applied): the geometric range is ``|sat_pos − r_rcv|``.
* ``sat_clock_s`` includes the relativistic correction and the broadcast group delay of the row's signal, so
  ``corrected_pseudorange_m = pseudorange + c·sat_clock − iono − tropo`` ≈ ``|sat_pos − r_rcv| + c·dt_rcv``
  (``dt_rcv`` one receiver clock per constellation: inter-system biases are the model's), and
  ``corrected_range_rate_mps = range_rate + c·sat_clock_drift`` ≈ ``u·(sat_vel − v_rcv) + c·ḋt_rcv`` with u the
  unit vector receiver → satellite (the rotation of the frame during the flight is neglected there: ≤ 6 mm/s).
* ``iono_m`` (broadcast model, scaled to the signal's frequency), ``tropo_m`` (Saastamoinen), ``elevation_rad``
  and ``azimuth_rad`` are evaluated at an approximate receiver position per epoch — the reader's single-point
  solution. These corrections change by millimetres per metre of position error (the mapping functions vary
  slowly with elevation, which moves by ~1.6e-7 rad per metre), so a fix a few metres off is exact enough; a
  model that knows its position far better may recompute them, it needs not.

Times are GPST Unix seconds (:mod:`skinav_graph.io.timesys`); ``t_s`` is the receiver's epoch on its own clock
(the true reception instant is ``t_s − dt_rcv``: the receiver clock, milliseconds on a u-blox, displaces a
moving antenna by v·dt_rcv). ``range_rate_mps = −λ·Doppler`` (positive when the satellite recedes), ``carrier_m
= λ·cycles``, both NaN where the receiver marked them invalid; ``lock_s`` NaN where unknown; ``slip`` is the
receiver's loss-of-lock indicator or an unresolved half-cycle ambiguity on that row's carrier.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ..core.errors import DataError
from ..nav import satellites as nav_sat
from ..nav.satellites import C_MPS
from .samples import _array

SYSTEMS = ("G", "E", "C", "R", "J")
_SAT_RE = re.compile(r"^[GECRJ]\d\d$")
_SIGNAL_RE = re.compile(r"^\d[A-Z]$")


def _strings(name: str, value, m: int, pattern: re.Pattern, what: str) -> np.ndarray:
    a = np.array(value, dtype=str, copy=True)
    if a.shape != (m,):
        raise DataError(f"GnssObservations.{name}: expected shape ({m},), got {a.shape}")
    if m:
        uniq = np.unique(a)
        bad = [u for u in uniq.tolist() if not pattern.match(u)]
        if bad:
            raise DataError(f"GnssObservations.{name}: {bad[0]!r} is not {what}")
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class GnssObservations:
    """Raw GNSS measurements with their satellite side; M rows, grouped by epoch, sorted by time.

    See the module docstring for the conventions. Build with arrays (any array-likes): validated here (shape,
    finite where required, time sorted, one row per satellite and signal in an epoch) and stored read-only.
    """

    t_s: np.ndarray                   # (M,) receiver epoch, GPST Unix s
    sat: np.ndarray                   # (M,) 'G05', 'E11', 'C23'
    system: np.ndarray                # (M,) 'G', 'E', 'C', 'R', 'J'
    signal: np.ndarray                # (M,) RINEX 3 code: '1C', '5Q', ...
    pseudorange_m: np.ndarray         # (M,)
    range_rate_mps: np.ndarray        # (M,) −λ·Doppler, NaN invalid
    carrier_m: np.ndarray             # (M,) λ·cycles, NaN invalid
    wavelength_m: np.ndarray          # (M,)
    cn0_dbhz: np.ndarray              # (M,)
    lock_s: np.ndarray                # (M,) NaN unknown
    slip: np.ndarray                  # (M,) bool
    sat_pos_ecef_m: np.ndarray        # (M, 3) at transmission, in the ECEF frame at reception
    sat_vel_ecef_mps: np.ndarray      # (M, 3)
    sat_clock_s: np.ndarray           # (M,) incl. relativity and the signal's group delay
    sat_clock_drift_sps: np.ndarray   # (M,)
    sat_var_m2: np.ndarray            # (M,) broadcast orbit + clock variance (URA / SISA)
    iono_m: np.ndarray                # (M,) broadcast ionosphere at the signal's frequency
    tropo_m: np.ndarray               # (M,) Saastamoinen
    elevation_rad: np.ndarray         # (M,)
    azimuth_rad: np.ndarray           # (M,)
    source: str = ""                  # the file(s) or simulation the rows came from, for messages

    def __post_init__(self) -> None:
        own = "GnssObservations"
        t = _array("t_s", own, self.t_s, (-1,))
        m = t.shape[0]
        if m and (np.diff(t) < 0).any():
            i = int(np.argmax(np.diff(t) < 0)) + 1
            raise DataError(f"{own}.t_s: rows must be sorted by time; row {i} ({float(t[i])!r}) after {float(t[i - 1])!r}")
        set_ = object.__setattr__
        set_(self, "t_s", t)
        sat = _strings("sat", self.sat, m, _SAT_RE, "a satellite id like 'G05' (systems G, E, C, R, J)")
        set_(self, "sat", sat)
        sys_ = _strings("system", self.system, m, re.compile(r"^[GECRJ]$"), "a system letter G, E, C, R or J")
        if m and (sys_ != sat.astype("<U1")).any():
            i = int(np.argmax(sys_ != sat.astype("<U1")))
            raise DataError(f"{own}.system: row {i} says {str(sys_[i])!r} for satellite {str(sat[i])!r}")
        set_(self, "system", sys_)
        set_(self, "signal", _strings("signal", self.signal, m, _SIGNAL_RE, "a RINEX 3 signal code like '1C'"))
        for name, nan_ok in (("pseudorange_m", False), ("range_rate_mps", True), ("carrier_m", True),
                             ("wavelength_m", False), ("cn0_dbhz", False), ("lock_s", True),
                             ("sat_clock_s", False), ("sat_clock_drift_sps", False), ("sat_var_m2", False),
                             ("iono_m", False), ("tropo_m", False), ("elevation_rad", False),
                             ("azimuth_rad", False)):
            a = _array(name, own, getattr(self, name), (m,), allow_nan=nan_ok)
            if nan_ok and np.isinf(a).any():
                raise DataError(f"{own}.{name}: infinite value at row {int(np.argmax(np.isinf(a)))}")
            set_(self, name, a)
        for name in ("sat_pos_ecef_m", "sat_vel_ecef_mps"):
            set_(self, name, _array(name, own, getattr(self, name), (m, 3)))
        slip = np.array(self.slip, copy=True)
        if slip.shape != (m,) or slip.dtype != bool:
            raise DataError(f"{own}.slip: expected a boolean array of shape ({m},), got {slip.dtype} {slip.shape}")
        slip.setflags(write=False)
        set_(self, "slip", slip)
        if m and (self.wavelength_m <= 0).any():
            raise DataError(f"{own}.wavelength_m: must be > 0 (row {int(np.argmax(self.wavelength_m <= 0))})")
        if m and (self.sat_var_m2 < 0).any():
            raise DataError(f"{own}.sat_var_m2: must be >= 0 (row {int(np.argmax(self.sat_var_m2 < 0))})")
        if m:
            radius = np.linalg.norm(self.sat_pos_ecef_m, axis=1)
            if (radius < 1.0e7).any():
                i = int(np.argmax(radius < 1.0e7))
                raise DataError(f"{own}.sat_pos_ecef_m: row {i} is {radius[i] / 1e3:.0f} km from the Earth's "
                                f"centre; a GNSS satellite orbits 19,000-42,000 km out (units? frame?)")
            key = np.char.add(np.char.add(self.sat, "/"), self.signal)
            ei = self.epoch_index
            order = np.lexsort((key, ei))
            k, e = key[order], ei[order]
            dup = np.flatnonzero((k[1:] == k[:-1]) & (e[1:] == e[:-1]))
            if dup.size:
                raise DataError(f"{own}: {k[dup[0]]} appears twice in the epoch at t = {float(t[order[dup[0]]])!r}")

    # -- structure -----------------------------------------------------------------------------------------
    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def epochs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t (E,), start (E,), stop (E,)): the distinct epochs and each one's row range [start, stop)."""
        return self._epochs

    @cached_property
    def _epochs(self):
        if not len(self):
            z = np.zeros(0, int)
            return np.zeros(0), z, z
        start = np.flatnonzero(np.r_[True, np.diff(self.t_s) > 0])
        stop = np.r_[start[1:], len(self)]
        out = (self.t_s[start].copy(), start, stop)
        for a in out:
            a.setflags(write=False)
        return out

    @cached_property
    def epoch_index(self) -> np.ndarray:
        """(M,) index of each row's epoch in :meth:`epochs`."""
        _, start, stop = self.epochs()
        idx = np.repeat(np.arange(len(start)), stop - start)
        idx.setflags(write=False)
        return idx

    @property
    def n_epochs(self) -> int:
        return int(len(self.epochs()[0]))

    @property
    def systems(self) -> tuple[str, ...]:
        """The systems present, in the order G, E, C, R, J."""
        present = set(np.unique(self.system).tolist())
        return tuple(s for s in SYSTEMS if s in present)

    def satellites_per_epoch(self) -> np.ndarray:
        """(E,) distinct satellites in each epoch."""
        _, start, stop = self.epochs()
        return np.array([len(np.unique(self.sat[a:b])) for a, b in zip(start, stop)], int)

    def signals_per_epoch(self) -> np.ndarray:
        """(E,) rows (satellite signals) in each epoch."""
        _, start, stop = self.epochs()
        return (stop - start).astype(int)

    def signal_counts(self) -> dict[str, dict[str, int]]:
        """Rows per system and signal code, e.g. {'G': {'1C': 2100, '2X': 2050}}."""
        out: dict[str, dict[str, int]] = {}
        keys, counts = np.unique(np.char.add(self.system, self.signal), return_counts=True)
        for k, c in zip(keys.tolist(), counts.tolist()):
            out.setdefault(k[0], {})[k[1:]] = int(c)
        return {s: out[s] for s in SYSTEMS if s in out}

    def select(self, mask) -> "GnssObservations":
        """The rows where ``mask`` (bool (M,) or integer indices, kept in time order) holds."""
        idx = np.asarray(mask)
        if idx.dtype == bool:
            if idx.shape != (len(self),):
                raise DataError(f"GnssObservations.select: mask of shape {idx.shape} for {len(self)} rows")
            idx = np.flatnonzero(idx)
        else:
            idx = np.sort(idx.astype(int))
        kw = {f: getattr(self, f)[idx] for f in _ROW_FIELDS}
        return GnssObservations(**kw, source=self.source)

    def keep_highest_within(self, spans, k: int) -> "GnssObservations":
        """The rows, except that inside the time spans ``spans`` ((start, end) pairs, the rows' time system) only
        the ``k`` satellites of highest elevation of each epoch keep theirs: the sky of a forest section or under
        a slope wall, for outage experiments with raw measurements."""
        keep = np.ones(len(self), bool)
        inside = np.zeros(len(self), bool)
        for a, b in spans:
            inside |= (self.t_s >= a) & (self.t_s <= b)
        t_ep, start, stop = self.epochs()
        for e in range(len(t_ep)):
            a, b = int(start[e]), int(stop[e])
            if not inside[a]:
                continue
            el = np.nan_to_num(self.elevation_rad[a:b], nan=-np.inf)
            best: dict[str, float] = {}
            for s_, v in zip(self.sat[a:b].tolist(), el.tolist()):
                best[s_] = max(best.get(s_, -np.inf), v)
            top = set(sorted(best, key=lambda s_: -best[s_])[:k])
            keep[a:b] = [s_ in top for s_ in self.sat[a:b].tolist()]
        return self.select(keep)

    def between(self, t0_s: float, t1_s: float) -> "GnssObservations":
        """The epochs with t0 <= t <= t1."""
        return self.select((self.t_s >= t0_s) & (self.t_s <= t1_s))

    # -- derived measurements ------------------------------------------------------------------------------
    @property
    def corrected_pseudorange_m(self) -> np.ndarray:
        """pseudorange + c·sat_clock − iono − tropo ≈ |sat_pos − r_rcv| + c·dt_rcv(system)."""
        return self.pseudorange_m + C_MPS * self.sat_clock_s - self.iono_m - self.tropo_m

    @property
    def corrected_range_rate_mps(self) -> np.ndarray:
        """range rate + c·sat_clock_drift ≈ u·(sat_vel − v_rcv) + c·ḋt_rcv (NaN where the Doppler was invalid)."""
        return self.range_rate_mps + C_MPS * self.sat_clock_drift_sps

    @property
    def corrected_carrier_m(self) -> np.ndarray:
        """carrier + c·sat_clock + iono − tropo ≈ |sat_pos − r_rcv| + c·dt_rcv(system) + λN (the ionosphere advances
        the carrier as much as it delays the code; NaN where the carrier was invalid)."""
        return self.carrier_m + C_MPS * self.sat_clock_s + self.iono_m - self.tropo_m

    @property
    def cycles(self) -> np.ndarray:
        """The carrier phase in cycles (NaN where invalid)."""
        return self.carrier_m / self.wavelength_m

    @property
    def frequency_hz(self) -> np.ndarray:
        return C_MPS / self.wavelength_m


_ROW_FIELDS = tuple(f for f in GnssObservations.__dataclass_fields__ if f != "source")


def observations_with_satellites(constellation, *, t_s, sat, signal, pseudorange_m, range_rate_mps, carrier_m,
                                 wavelength_m, cn0_dbhz, lock_s, slip, rcv_ecef_m=None, rcv_clock_s=None,
                                 spp_options: dict | None = None, source: str = ""):
    """Measurement rows (sorted by time) + broadcast ephemerides → (:class:`GnssObservations`, spp, kept).

    The satellite side of every row comes from ``constellation`` (a
    :class:`~skinav_graph.nav.satellites.Constellation`): the transmission time from the pseudorange (once per satellite and epoch, from its first
    signal: the others differ by nanoseconds of flight), the state rotated into the frame at reception, the clock
    with each signal's group delay; then elevation, azimuth, ionosphere and troposphere at the receiver.
    Rows whose satellite has no usable ephemeris (none, expired, unhealthy) are dropped: ``kept`` (M,) says which
    remain.

    ``rcv_ecef_m`` ((M, 3) per row) and ``rcv_clock_s`` ((M,), the receiver clock's offset from GPST, which sets
    the Earth-rotation angle) give the receiver where it is known (a simulator's truth). Without them the
    receiver is located by :func:`~skinav_graph.nav.satellites.single_point_solution` (``spp_options``: its
    keyword arguments): a first fix without atmosphere nor receiver clock; the satellite side again with that
    fix's clock (the Earth-rotation angle) and the corrections at it; a second fix; the corrections at the second
    fix; a third fix, returned as ``spp`` (None when the receiver was given). Epochs without a fix take the fix
    of the nearest epoch with one.
    """
    t = np.asarray(t_s, float)
    sats = np.asarray(sat, str)
    sig = np.asarray(signal, str)
    pr = np.asarray(pseudorange_m, float)
    m = t.shape[0]
    # one transmission time per (epoch, satellite): the first row of each
    key_change = np.r_[True, (t[1:] != t[:-1]) | (sats[1:] != sats[:-1])] if m else np.zeros(0, bool)
    if m and not _grouped(t, sats):
        raise DataError(f"{source or 'raw GNSS rows'}: the signals of a satellite must be adjacent within "
                        f"an epoch")
    first = np.flatnonzero(key_change)
    owner = np.cumsum(key_change) - 1
    system = sats.astype("<U1")
    gd_all = constellation.group_delay_s(t, sats, sig)
    freq = nav_sat.C_MPS / np.asarray(wavelength_m, float)
    base = dict(t_s=t, sat=sats, system=system, signal=sig, pseudorange_m=pr, range_rate_mps=range_rate_mps,
                carrier_m=carrier_m, wavelength_m=wavelength_m, cn0_dbhz=cn0_dbhz, lock_s=lock_s, slip=slip)

    def satellite_side(clock_rows):
        st, tau = constellation.satellite_side(t[first], sats[first], pr[first],
                                               rcv_clock_s=clock_rows[first])
        return st, tau

    def build(st, pos_rows, located: bool):
        ok = st.ok[owner] & np.isfinite(gd_all)
        pos = st.pos_ecef_m[owner]
        clock = st.clock_s[owner] - np.nan_to_num(gd_all)
        if located:
            el, az = nav_sat.elevation_azimuth(pos_rows, np.where(ok[:, None], pos, pos_rows + 2.0e7))
            iono = constellation.ionosphere_m(t, sats, freq, pos_rows, el, az)
            tropo = nav_sat.saastamoinen_delay_m(pos_rows, el)
        else:                                  # not yet located: no atmosphere, everything at the zenith
            el, az = np.full(m, np.pi / 2), np.zeros(m)
            iono, tropo = np.zeros(m), np.zeros(m)
        kw = {k: np.asarray(v)[ok] for k, v in base.items()}
        obs = GnssObservations(**kw, sat_pos_ecef_m=pos[ok], sat_vel_ecef_mps=st.vel_ecef_mps[owner][ok],
                               sat_clock_s=clock[ok], sat_clock_drift_sps=st.clock_drift_sps[owner][ok],
                               sat_var_m2=st.var_m2[owner][ok], iono_m=iono[ok], tropo_m=tropo[ok],
                               elevation_rad=el[ok], azimuth_rad=az[ok], source=source)
        return obs, ok

    if rcv_ecef_m is not None:
        pos_rows = np.broadcast_to(np.asarray(rcv_ecef_m, float), (m, 3))
        clk = np.zeros(m) if rcv_clock_s is None else np.broadcast_to(np.asarray(rcv_clock_s, float), (m,))
        st, _ = satellite_side(clk)
        obs, ok = build(st, pos_rows, True)
        return obs, None, ok

    opts = dict(spp_options or {})
    st, _ = satellite_side(np.zeros(m))
    obs, ok = build(st, None, False)
    spp = nav_sat.single_point_solution(obs, **opts, velocity=False)   # metres off: no atmosphere, no clock
    pos_rows, clk_rows = _per_row_fix(spp, t, source)
    st, _ = satellite_side(clk_rows)
    obs, ok = build(st, pos_rows, True)
    spp = nav_sat.single_point_solution(obs, **opts, velocity=False)
    pos_rows, _ = _per_row_fix(spp, t, source)
    obs, ok = build(st, pos_rows, True)
    spp = nav_sat.single_point_solution(obs, **opts)
    return obs, spp, ok


def _grouped(t: np.ndarray, sats: np.ndarray) -> bool:
    """Whether each satellite's rows are contiguous within every epoch."""
    change = np.r_[True, (t[1:] != t[:-1]) | (sats[1:] != sats[:-1])]
    epoch = np.cumsum(np.r_[True, t[1:] != t[:-1]])
    pairs = np.char.add(np.char.add(epoch.astype(str), "/"), sats)[change]
    return len(np.unique(pairs)) == len(pairs)


def _per_row_fix(spp, t_rows: np.ndarray, source: str) -> tuple[np.ndarray, np.ndarray]:
    """Each row's receiver position and clock from the fix of its epoch, or of the nearest epoch with one."""
    clock_m = spp.clock_m[:, 0].copy() if spp.clock_m.shape[1] else np.full(len(spp.t_s), np.nan)
    for j in range(1, spp.clock_m.shape[1]):          # the first constellation's clock where present
        clock_m = np.where(np.isfinite(clock_m), clock_m, spp.clock_m[:, j])
    good = np.flatnonzero(np.isfinite(spp.pos_ecef_m).all(axis=1) & np.isfinite(clock_m))
    if good.size == 0:
        raise DataError(f"{source or 'raw GNSS'}: no epoch has a single-point solution (too few satellites with "
                        f"ephemerides?), so the receiver cannot be located for the corrections")
    t_fix = spp.t_s[good]
    j = np.clip(np.searchsorted(t_fix, t_rows), 1, len(t_fix) - 1) if len(t_fix) > 1 else np.zeros(len(t_rows), int)
    if len(t_fix) > 1:
        j = np.where(np.abs(t_fix[j - 1] - t_rows) <= np.abs(t_fix[j] - t_rows), j - 1, j)
    k = good[j]
    return spp.pos_ecef_m[k], clock_m[k] / C_MPS
