"""RTKLIB solution files (``.pos``, as written by RTKPOST/RNX2RTKP/RTKNAVI and the demo5 fork).

The last ``%`` header line before the data names the columns, e.g.::

    %  GPST          latitude(deg) longitude(deg)  height(m)   Q  ns   sdn(m) ... ratio  vn(m/s) ve(m/s) vu(m/s) sdvn ...

* Time: ``GPST``, ``UTC`` or ``JST`` (UTC + 9 h) from the header, written as ``yyyy/mm/dd hh:mm:ss.sss`` or as GPS
  week and seconds of week; converted to GPST Unix seconds (:mod:`skinav_graph.io.timesys`).
* Position: latitude/longitude in degrees or in degrees-minutes-seconds (``latitude(d'")``), or ECEF x/y/z
  (converted with pymap3d, WGS-84). ENU baselines are refused (they need the base position and are not a
  geodetic solution). Heights must be ellipsoidal: a header saying ``height=.../geodetic`` (above the geoid) is
  refused unless ``geoid_separation_m`` (the undulation N, h = H + N) is given; the same argument fixes files whose
  heights are known to be above the geoid without saying so.
* Sigmas: ``sdn, sde, sdu`` become ``sigma_pos_n`` (north, east, down). A sigma of 0 means "not estimated":
  RTKLIB's rnx2rtkp writes zeros on many kinematic rows, fixed solutions among them, RTKLIB-EX on degenerate
  ones, and a reference trajectory may have none at all. Such rows are kept; their zero sigmas are replaced by
  the typical sigma of the row's quality flag (:data:`QUALITY_SIGMA_M`, ``zero_sigma: quality``, the default)
  or by one configured value in metres (``zero_sigma: 0.5``); in ECEF files (axes x, y, z) the row's whole
  NED sigma is replaced. The read report says how many rows got which sigma. A row with a negative sigma is
  skipped and counted; a velocity with a sigma <= 0 (not all zero) is dropped from its fix. RTKLIB also writes the cross terms
  ``sdne, sdeu, sdun`` as signed square roots of the covariances (sign(c)·√|c|); :class:`.GnssFixes` keeps
  per-axis sigmas only, so they are read, checked and dropped (ECEF covariances are rotated to NED in full first,
  then reduced to the diagonal).
* Velocity: ``vn, ve, vu`` (up positive) become ``vel_n = (vn, ve, −vu)`` with ``sdvn, sdve, sdvu``; without velocity
  columns ``vel_n`` is None. Rows whose velocity sigmas are all zero (RTKLIB writes zeros when it did not estimate
  the velocity) become NaN rows: no velocity for that fix.
* Quality ``Q`` (1 fix, 2 float, 3 sbas, 4 dgps, 5 single, 6 ppp) is kept as is; ``ns`` is the satellite count.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..data.samples import QUALITY_NAMES, GnssFixes
from ..nav.earth import R_en
from ..core.errors import ConfigError, DataError, InputFileError
from . import timesys
from ._common import ReadReport, check_increasing, parse_float, parse_int, read_lines
from .textfile import tolerating_cut_line

#: Typical 1-sigma per axis (horizontal, vertical; m) of a solution by RTKLIB quality flag, given to rows whose
#: sigmas are 0 (not estimated). RTK fixed: 1–2 cm horizontal, about twice that vertical; float: decimetres (the
#: l1_float sensor profile's 0.25/0.5 m); SBAS and DGPS: sub-metre to metre-level code solutions; single point:
#: a few metres; PPP: decimetres once converged. Conservative rather than optimistic: a row without its own
#: sigma should not pull the solution harder than a typical row of its quality.
QUALITY_SIGMA_M: dict[int, tuple[float, float]] = {
    1: (0.02, 0.04),     # fix
    2: (0.25, 0.5),      # float
    3: (1.0, 2.0),       # sbas
    4: (0.7, 1.5),       # dgps
    5: (2.5, 5.0),       # single
    6: (0.15, 0.3),      # ppp
}

_POSITION_KINDS = {"latitude(deg)": "llh", "latitude(d'\")": "dms", "x-ecef(m)": "xyz", "e-baseline(m)": "enu"}


def _tokens(line: str) -> list[str]:
    # RTKLIB separates fields by spaces or by a configured separator (commonly ','); the date and the time of day
    # are always separated by a space.
    return line.replace(",", " ").split()


def _parse_header(path: Path, lines: list[str]):
    """(index of the column header line, time label, column names, position kind, height kind)."""
    col_idx = None
    height_kind = "ellipsoidal"
    for i, line in enumerate(lines):
        if not line.startswith("%"):
            if line.strip():
                break   # header ends at the first data line
            continue
        body = line[1:]
        if "lat/lon/height=" in body:
            spec = body.split("lat/lon/height=", 1)[1].split(",", 1)[0]
            datum, _, hk = spec.partition("/")
            if datum.strip().upper() != "WGS84":
                raise InputFileError(path, f"datum {datum.strip()!r} is not supported (WGS84 expected)", line=i + 1)
            height_kind = hk.strip().lower() or "ellipsoidal"
        if any(k in body for k in _POSITION_KINDS) and " Q" in f" {body}".replace(",", " "):
            col_idx = i
    if col_idx is None:
        raise InputFileError(path, "no RTKLIB column header found (a '%' line such as '%  GPST  latitude(deg) "
                                   "longitude(deg) height(m) Q ns ...'); it tells the time system and the columns "
                                   "(enable the output header in RTKPOST)")
    toks = _tokens(lines[col_idx][1:])
    time_label = toks[0].upper() if toks else ""
    if time_label not in ("GPST", "UTC", "JST"):
        raise InputFileError(path, f"unknown time system {toks[0] if toks else ''!r} in the column header "
                                   "(GPST, UTC or JST expected)", line=col_idx + 1)
    names = toks[1:]
    kind = next(v for k, v in _POSITION_KINDS.items() if k in names)
    return col_idx, time_label, names, kind, height_kind


def _row_time_fields(path: Path, ln: int, a: str, b: str) -> tuple:
    """(year, month, day, hour, minute, second) of a calendar stamp, or (week, tow) — plain Python, fast."""
    try:
        if "/" in a:
            y, mo, d = (int(x) for x in a.split("/"))
            hh, mm, ss = b.split(":")
            if y < 100:
                y += 2000 if y < 80 else 1900
            f = (y, mo, d, int(hh), int(mm), float(ss))
            if not (1 <= mo <= 12 and 1 <= d <= 31 and 0 <= f[3] <= 23 and 0 <= f[4] <= 59 and 0 <= f[5] < 61):
                raise ValueError
            return f
        week = parse_int(path, ln, a, "GPS week")
        tow = parse_float(path, ln, b, "seconds of week")
        if week < 0 or not 0 <= tow < timesys.SECONDS_PER_WEEK:
            raise InputFileError(path, f"GPS week {a} / seconds of week {b}: expected week >= 0 and seconds in "
                                       "[0, 604800)", line=ln)
        return (week, tow)
    except InputFileError:
        raise
    except ValueError:
        raise InputFileError(path, f"cannot parse the time {a} {b!r} (expected yyyy/mm/dd hh:mm:ss.sss or GPS "
                                   "week and seconds of week)", line=ln) from None


def _times_gpst_unix(fields: list[tuple], scale_gps: bool, jst: bool) -> np.ndarray:
    """Vectorised conversion of the parsed stamps to GPST Unix seconds (raises DataError)."""
    if len(fields[0]) == 2:
        w = np.array([f[0] for f in fields], float)
        tow = np.array([f[1] for f in fields], float)
        t = timesys.gpst_unix_from_week_tow(w, tow)   # seconds on the header's scale
        if scale_gps:
            return t
        return np.asarray(timesys.gpst_unix_from_unix_utc(t - (9 * 3600.0 if jst else 0.0)), float)
    cols = [np.array([f[k] for f in fields]) for k in range(6)]
    if scale_gps:
        return np.asarray(timesys.gpst_unix_from_calendar(*cols), float)
    if jst:   # JST = UTC + 9 h: shift the calendar back, then apply the leap seconds of that UTC instant
        local = timesys.gpst_unix_from_calendar(*cols[:5], np.minimum(cols[5], 59.999999)) - 9 * 3600.0
        cols = list(timesys.calendar_from_gpst_unix(local))
    return np.asarray(timesys.gpst_unix_from_utc_calendar(*cols), float)


def _name_at(names: list[str], widths: list[int], j: int) -> str:
    """Header name of data token j (0 and 1 are the time)."""
    if j < 2:
        return "time"
    k = 2
    for n, w in zip(names, widths):
        if j < k + w:
            return n
        k += w
    return f"column {j + 1}"


def _signed_square(v: np.ndarray) -> np.ndarray:
    return np.sign(v) * v * v


def read_rtklib_pos(path: str | Path, *, time_system: str | None = None,
                    geoid_separation_m: float | None = None, zero_sigma: str | float = "quality") -> GnssFixes:
    """Read an RTKLIB ``.pos`` solution file into :class:`.GnssFixes` (times in GPST Unix seconds).

    ``time_system`` overrides the header's time label (``gpst``/``gpst_unix`` = GPS scale, ``utc``/``unix_utc`` =
    UTC scale). ``geoid_separation_m`` is added to every height when the file holds heights above the geoid.
    ``zero_sigma``: what a sigma of 0 becomes — ``"quality"`` (:data:`QUALITY_SIGMA_M`) or a value in metres.
    Skipped rows and replaced sigmas are logged.
    """
    fixes, rep = load_rtklib_pos(path, time_system=time_system, geoid_separation_m=geoid_separation_m,
                                 zero_sigma=zero_sigma)
    rep.log()
    return fixes


def load_rtklib_pos(path: str | Path, *, time_system: str | None = None, geoid_separation_m: float | None = None,
                    zero_sigma: str | float = "quality", reference: bool = False) -> tuple[GnssFixes, ReadReport]:
    """:func:`read_rtklib_pos` with the report of what was kept, skipped and replaced. A last line cut mid-write
    is dropped and reported (:func:`~skinav_graph.io.textfile.tolerating_cut_line`). ``reference``: the file is
    a reference whose sigmas are not used, so rows without them are not worth a note."""
    if not (zero_sigma == "quality" or (isinstance(zero_sigma, (int, float)) and not isinstance(zero_sigma, bool)
                                        and zero_sigma > 0)):
        raise ConfigError(f"expected 'quality' or a sigma in metres > 0, got {zero_sigma!r}", key_path="zero_sigma")
    return tolerating_cut_line(path, lambda cut: _load(Path(path), time_system, geoid_separation_m, zero_sigma,
                                                       reference, cut))


def _load(path: Path, time_system, geoid_separation_m, zero_sigma, reference: bool, drop_cut_line: bool
          ) -> tuple[GnssFixes, ReadReport]:
    lines = read_lines(path, drop_cut_line=drop_cut_line)
    col_idx, time_label, names, kind, height_kind = _parse_header(path, lines)
    if kind == "enu":
        raise InputFileError(path, "ENU baseline solutions are not supported: export lat/lon/height (or x/y/z-ecef)",
                             line=col_idx + 1)
    if height_kind not in ("ellipsoidal", "geodetic"):
        raise InputFileError(path, f"unknown height type {height_kind!r} (ellipsoidal expected)")
    if height_kind == "geodetic" and geoid_separation_m is None:
        raise InputFileError(path, "heights are above the geoid (header says 'geodetic'); ellipsoidal heights are "
                                   "needed: re-export with ellipsoidal height or give geoid_separation_m")
    if time_system is None:
        scale_gps, jst = time_label == "GPST", time_label == "JST"
    else:
        try:
            scale_gps, jst = timesys.is_gps_scale(time_system), False
        except DataError as err:
            raise InputFileError(path, str(err)) from None

    # Each name is one data column, except degree-minute-second latitude/longitude (3 each); the time takes 2.
    widths = [3 if (kind == "dms" and n.startswith(("latitude", "longitude"))) else 1 for n in names]
    n_expected = 2 + sum(widths)
    starts = np.concatenate([[2], 2 + np.cumsum(widths)[:-1]]).astype(int)
    col = {n: int(s) for n, s in zip(names, starts)}

    def need(*cols):
        missing = [c for c in cols if c not in col]
        if missing:
            raise InputFileError(path, f"column header lacks {', '.join(missing)}", line=col_idx + 1)

    if kind in ("llh", "dms"):
        lat_key = "latitude(deg)" if kind == "llh" else "latitude(d'\")"
        lon_key = "longitude(deg)" if kind == "llh" else "longitude(d'\")"
        need(lat_key, lon_key, "height(m)", "Q")
        sd_keys = ("sdn(m)", "sde(m)", "sdu(m)")
        vel_keys = ("vn(m/s)", "ve(m/s)", "vu(m/s)")
        sdv_keys = ("sdvn", "sdve", "sdvu")
    else:
        need("x-ecef(m)", "y-ecef(m)", "z-ecef(m)", "Q")
        sd_keys = ("sdx(m)", "sdy(m)", "sdz(m)")
        vel_keys = ("vx(m/s)", "vy(m/s)", "vz(m/s)")
        sdv_keys = ("sdvx", "sdvy", "sdvz")
    need(*sd_keys)
    cross_keys = ("sdne(m)", "sdeu(m)", "sdun(m)") if kind != "xyz" else ("sdxy(m)", "sdyz(m)", "sdzx(m)")
    has_cross = all(k in col for k in cross_keys)
    has_vel = all(k in col for k in vel_keys)
    if has_vel:
        need(*sdv_keys)
    vcross_keys = ("sdvxy", "sdvyz", "sdvzx") if kind == "xyz" else ("sdvne", "sdveu", "sdvun")
    has_vcross = has_vel and all(k in col for k in vcross_keys)

    # Pass 1 (plain Python, per line): column count and the time stamp fields.
    t, num_text, line_no = [], [], []
    for i in range(col_idx + 1, len(lines)):
        raw = lines[i]
        if not raw.strip() or raw.startswith("%"):
            continue
        ln = i + 1
        toks = _tokens(raw)
        if len(toks) != n_expected:
            raise InputFileError(path, f"expected {n_expected} columns as in the column header, got {len(toks)}",
                                 line=ln)
        tf = _row_time_fields(path, ln, toks[0], toks[1])
        if t and len(tf) != len(t[0]):
            raise InputFileError(path, "time format changes between calendar and GPS week/seconds", line=ln)
        t.append(tf)
        num_text.append(" ".join(toks[2:]))
        line_no.append(ln)
    if not t:
        raise InputFileError(path, "no solution lines after the header")
    line_no = np.array(line_no)
    # Pass 2 (numpy): every other column is a number.
    try:
        num = np.loadtxt(num_text, ndmin=2)
    except ValueError:
        for k, text in enumerate(num_text):   # locate and name the bad field
            for j, tok in enumerate(text.split()):
                parse_float(path, int(line_no[k]), tok, _name_at(names, widths, j + 2))
        raise InputFileError(path, "unparsable numbers") from None
    bad = ~np.isfinite(num)
    if bad.any():
        k, j = (int(x) for x in np.argwhere(bad)[0])
        raise InputFileError(path, f"{_name_at(names, widths, j + 2)}: value {float(num[k, j])} is not finite",
                             line=int(line_no[k]))
    C = lambda key, k=0: num[:, col[key] + k - 2]

    def first_bad(mask, message):
        if mask.any():
            k = int(np.flatnonzero(mask)[0])
            raise InputFileError(path, message(k), line=int(line_no[k]))

    try:
        t = _times_gpst_unix(t, scale_gps, jst)
    except DataError as err:
        # Find the offending line (rare: a second 60 outside a leap second, a date before 1980).
        for k, f in enumerate(t):
            try:
                _times_gpst_unix([f], scale_gps, jst)
            except DataError as e1:
                raise InputFileError(path, f"time: {e1}", line=int(line_no[k])) from None
        raise InputFileError(path, f"time: {err}") from None
    check_increasing(path, t, line_no)

    if kind == "llh":
        pos = np.column_stack([C("latitude(deg)"), C("longitude(deg)"), C("height(m)")])
    elif kind == "dms":
        def dms(key):
            d, m, sec = C(key), C(key, 1), C(key, 2)
            neg = np.array([text.split()[col[key] - 2].startswith("-") for text in num_text])   # "-0 30 00"
            return np.where(neg, -1.0, 1.0) * (np.abs(d) + m / 60.0 + sec / 3600.0)
        pos = np.column_stack([dms("latitude(d'\")"), dms("longitude(d'\")"), C("height(m)")])
    else:
        pos = np.column_stack([C("x-ecef(m)"), C("y-ecef(m)"), C("z-ecef(m)")])
    if kind != "xyz":
        first_bad((np.abs(pos[:, 0]) > 90) | (np.abs(pos[:, 1]) > 360),
                  lambda k: f"latitude/longitude {pos[k, 0]}, {pos[k, 1]} out of range (degrees expected)")
    q = C("Q")
    first_bad((q != np.round(q)) | (q < 1) | (q > 6),
              lambda k: f"Q: quality flag {q[k]:g} is not one of 1..6 (1 fix, 2 float, 3 sbas, 4 dgps, 5 single, "
                        "6 ppp)")
    ns = C("ns") if "ns" in col else None
    if ns is not None:
        first_bad((ns != np.round(ns)) | (ns < 0), lambda k: f"ns: expected a satellite count, got {ns[k]:g}")
    sd = np.column_stack([C(k) for k in sd_keys])
    rep = ReadReport(str(path), records=len(line_no))
    # A negative sigma is no sigma at all (a corrupted row): skipped and counted. A zero sigma is "not estimated"
    # (rnx2rtkp kinematic rows, RTKLIB-EX degenerate rows, references without sigmas): replaced below.
    keep = ~(sd < 0).any(axis=1)
    if not keep.all():
        rep.skip("rows with negative position sigmas", int((~keep).sum()))
    if not keep.any():
        raise InputFileError(path, "every row has a negative position sigma (sdn, sde, sdu)", line=int(line_no[0]))
    zero_sd = (sd == 0) & keep[:, None]
    cross = np.column_stack([C(k) for k in cross_keys]) if has_cross else np.zeros_like(sd)
    if has_vel:
        v = np.column_stack([C(k) for k in vel_keys])
        sv = np.column_stack([C(k) for k in sdv_keys])
        zero = (sv == 0).all(axis=1)
        unusable = ~zero & (sv <= 0).any(axis=1)
        if unusable.any():              # same rule for velocities: that fix keeps its position, not its velocity
            rep.skip("velocities with sigmas <= 0", int(unusable.sum()))
            zero |= unusable
        vcross = np.column_stack([C(k) for k in vcross_keys]) if has_vcross else np.zeros_like(sv)

    if kind == "xyz":
        import pymap3d
        lat, lon, h = pymap3d.ecef2geodetic(pos[:, 0], pos[:, 1], pos[:, 2])
        R_ne = np.swapaxes(R_en(np.radians(lat), np.radians(lon)), -1, -2)
        cov = _cov_from_sd(sd, cross)
        sigma_pos_n = np.sqrt(np.diagonal(R_ne @ cov @ np.swapaxes(R_ne, -1, -2), axis1=1, axis2=2))
        zero_sd = np.repeat(zero_sd.any(axis=1, keepdims=True), 3, axis=1)   # ECEF axes: the whole NED row
    else:
        lat, lon, h = pos[:, 0], pos[:, 1], pos[:, 2]
        sigma_pos_n = sd.copy()   # sdn, sde, sdu → north, east, down (a sigma does not change sign)
    if zero_sd.any():
        sigma_pos_n[zero_sd] = _replacement_sigmas(q, zero_sigma)[zero_sd]
        if not reference:
            rep.notes.append(_zero_sigma_note(q, zero_sd.any(axis=1), zero_sigma))
    if geoid_separation_m is not None:
        h = h + float(geoid_separation_m)

    vel_n = sigma_vel_n = None
    if has_vel:
        if kind == "xyz":
            vel_n = np.einsum("nij,nj->ni", R_ne, v)
            vc = _cov_from_sd(sv, vcross)
            sigma_vel_n = np.sqrt(np.diagonal(R_ne @ vc @ np.swapaxes(R_ne, -1, -2), axis1=1, axis2=2))
        else:
            vel_n = np.column_stack([v[:, 0], v[:, 1], -v[:, 2]])   # vu up-positive → vD
            sigma_vel_n = sv.copy()
        vel_n[zero] = np.nan
        sigma_vel_n[zero] = np.nan
    opt = lambda a: None if a is None else a[keep]
    rep.used = int(keep.sum())
    try:
        return GnssFixes(t[keep], lat[keep], lon[keep], h[keep], sigma_pos_n[keep], q[keep].astype(np.int64),
                         opt(vel_n), opt(sigma_vel_n), None if ns is None else ns[keep].astype(np.int64)), rep
    except DataError as err:
        raise InputFileError(path, str(err)) from None


def _replacement_sigmas(q: np.ndarray, zero_sigma) -> np.ndarray:
    """(N, 3) north, east, down sigmas for rows without their own: by quality flag, or one configured value."""
    if zero_sigma == "quality":
        hv = np.array([QUALITY_SIGMA_M[int(k)] for k in q])
        return hv[:, [0, 0, 1]]
    return np.full((len(q), 3), float(zero_sigma))


def _zero_sigma_note(q: np.ndarray, rows: np.ndarray, zero_sigma) -> str:
    n = int(rows.sum())
    if zero_sigma != "quality":
        return f"{n} rows with zero sigmas given {float(zero_sigma):g} m (zero_sigma)"
    parts = []
    for k in sorted(set(q[rows].astype(int).tolist())):
        h, v = QUALITY_SIGMA_M[k]
        parts.append(f"{int((q[rows] == k).sum())} Q={k} {QUALITY_NAMES[k]} {h:g}/{v:g} m")
    return f"{n} rows with zero sigmas given the typical sigma of their quality flag (horizontal/vertical: " \
           f"{', '.join(parts)})"


def _cov_from_sd(sd: np.ndarray, cross: np.ndarray) -> np.ndarray:
    """(N, 3, 3) covariance from RTKLIB sigmas and signed-root cross terms (xy, yz, zx)."""
    n = len(sd)
    c = np.zeros((n, 3, 3))
    c[:, 0, 0], c[:, 1, 1], c[:, 2, 2] = sd[:, 0] ** 2, sd[:, 1] ** 2, sd[:, 2] ** 2
    xy, yz, zx = (_signed_square(cross[:, k]) for k in range(3))
    c[:, 0, 1] = c[:, 1, 0] = xy
    c[:, 1, 2] = c[:, 2, 1] = yz
    c[:, 2, 0] = c[:, 0, 2] = zx
    return c
