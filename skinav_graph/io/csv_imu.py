"""Generic delimited-text (CSV) readers for IMU and magnetometer samples, driven by a column mapping.

A mapping (:class:`CsvImuMapping`, :class:`CsvMagMapping`; frozen settings, loadable from run.yaml with
:func:`imu_mapping_from_config` / :func:`mag_mapping_from_config`) says how the table is laid out (delimiter,
comment prefix, header or positional names), which columns hold time and data and in which declared units.
Samples are returned in the *sensor* axes (the mounting rotation is applied by :class:`~skinav_graph.data.samples.Run`),
in SI units, with times in GPST Unix seconds.

Time
    ``time_unit`` s, ms, us, ns, or ``sample_time_fine`` (Xsens SampleTimeFine: 10 kHz ticks of the device clock,
    a 32-bit counter that wraps every 4.97 days; the wrap is undone). ``time_system`` says what the numbers count
    (``skinav_graph.io.timesys.TIME_SYSTEMS``). SampleTimeFine is a device clock: it becomes absolute through
    ``utc_columns`` (Xsens UTC_Year … UTC_Nano; rows whose ``utc_valid`` flags lack bit 0x04 "UTC valid" are not
    used) as counter + median(UTC − counter), or stays relative to power-on (+ ``time_offset_s``) without them.
    ``time_offset_s`` is added last (a logging latency such as −0.125 s).
Sample-time convention
    ``interval_end`` (the convention of :mod:`skinav_graph.data.samples`): sample j holds the mean specific force and rate
    over (t[j−1], t[j]], as integrating units deliver (Xsens: its Acc/Gyr outputs come from the strapdown
    integration and its inverse, MTi User Manual MT0605P §4.9.3). ``instantaneous``: the value was measured at
    t[j] (register reads of a consumer MEMS chip); the sample is taken to cover the interval around that instant,
    from the midpoint with the previous stamp to the midpoint with the next, so its stamp moves to
    (t[j] + t[j+1]) / 2 (the last one by half the previous interval). Increments (Δv, Δθ) are always
    ``interval_end`` and are divided by their interval (the first by the second's length).
Units
    accel ``g`` (× ``g_mps2``, standard gravity by default) or ``m/s2``; gyro ``deg/s`` or ``rad/s``; Δv in m/s;
    Δθ ``rad``, ``deg`` or ``quat_wxyz`` (4 columns, Xsens dq/OriInc); magnetic field ``uT``, ``gauss``, ``nT`` or
    ``au`` (Xsens normalised units: 1 = the field strength where the magnetic calibration was done, declared in
    ``mag_au_norm_uT``).
Plausibility (``check_units``)
    The median specific-force norm must be 3–30 m/s² (≈ 9.8 on Earth), a gyro column with more than 1 % of
    |values| above 10 rad/s is in deg/s, the median field norm must be 5–200 µT, and the median interval
    0.1 ms – 0.5 s (IMU) or – 2 s (magnetometer). A violation raises :class:`.InputFileError` naming the column and
    the unit the numbers look like.
Space delimiter
    With a space delimiter (``auto`` on a header without tab, comma or semicolon, ``whitespace``) an empty field
    is a run of spaces (MT Manager writes nothing between two delimiters): when the fields of a line do not match
    the header, single spaces separate the fields; a table padded into columns is read by the header's column
    positions (each value under the name it overlaps).
Errors
    Missing/empty file, a line with a different number of fields than the header, an unparsable number, NaN/inf in a
    used column, unsorted or duplicate times: :class:`.InputFileError` with the 1-based line. Unused columns are
    not parsed (MT Manager writes NaN or nothing in columns it has no data for). A last line cut mid-write (no
    line end: the logger lost power) is dropped with a warning naming file and line.
"""
from __future__ import annotations

import dataclasses
import difflib
import datetime as _dt
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..data.samples import ImuSamples, MagSamples
from ..core.errors import ConfigError, DataError, InputFileError
from ..core.settings import from_mapping, setting, to_mapping
from . import timesys
from ._common import (_TIME_SCALE_S, check_accel_unit, check_gyro_unit, check_increasing, check_interval,
                      check_mag_unit, read_lines)
from .textfile import tolerating_cut_line

STANDARD_GRAVITY_MPS2 = 9.80665
_STF_WRAP = 2 ** 32
_UTC_VALID_BIT = 0x04


@dataclass(frozen=True)
class CsvLayout:
    """Table layout and time columns shared by the IMU and magnetometer mappings."""

    delimiter: str = setting(",", doc="field separator: one character (',', ';', '\\t', ...), 'whitespace', or "
                                      "'auto' (tab, comma or semicolon, whichever the header line holds)")
    comment: str = setting("#", doc="lines starting with this prefix are ignored ('//' for MT Manager exports)")
    skip_lines: int = setting(0, doc="lines skipped at the top before anything else", range=(0, None))
    header: bool = setting(True, doc="the first non-comment line names the columns")
    column_names: tuple[str, ...] = setting((), doc="names for the columns of a file without header (replaces "
                                                    "the header if there is one)")
    time: str = setting("gpst_unix_s", doc="time column: a name, or the 1-based column number as text ('1')")
    time_unit: str = setting("s", doc="unit of the time column (iso: ISO 8601 date-time text, on the scale of "
                                      "time_system; an offset such as Z means UTC)",
                             choices=tuple(_TIME_SCALE_S) + ("iso",))
    week: str = setting("", doc="GPS week column: the time column then holds seconds of week (GPS scale)")
    time_system: str = setting("gpst_unix", doc=timesys.TIME_SYSTEM_DOC + "; run = seconds on the run clock "
                                                "(run time 0 = epoch_gpst_unix_s), as in the native files",
                               choices=timesys.TIME_SYSTEMS + ("run",))
    utc_columns: tuple[str, ...] = setting((), doc="for sample_time_fine: UTC year, month, day, hour, minute, "
                                                   "second, nanosecond columns that make the counter absolute")
    utc_valid: str = setting("", doc="column of UTC validity flags (Xsens UTC_Valid; bit 0x04 = UTC valid)")
    time_offset_s: float = setting(0.0, doc="added to every time stamp (e.g. a logging latency)", unit="s")
    epoch: _dt.datetime | float | str | None = setting(
        None, doc="absolute time of the first row, for relative stamps (time since the start of the recording, a "
                  "device counter): an ISO 8601 date-time on the scale of time_system (UTC for utc/unix_utc, GPS "
                  "for gpst/gpst_unix; an offset such as +01:00 or Z means UTC) or a number in time_system")
    counter: str = setting("", doc="packet-counter column that gives the time when the time column is absent or "
                                   "empty (Xsens PacketCounter; a jump is lost samples)")
    counter_bits: int = setting(16, doc="width of the counter (it wraps at 2^bits)", range=(8, 64))
    rate_hz: float | None = setting(None, doc="sample rate for counter time (default: the preamble's 'Update "
                                              "Rate', else sensors.imu.rate_hz)", unit="Hz", range=(0.0, None),
                                    open_low=True)
    utc_required: bool = setting(True, doc="false: without a valid UTC row the sample_time_fine counter stays "
                                           "device-relative instead of raising")
    skip_incomplete_rows: bool = setting(False, doc="skip and count rows whose data fields are empty or NaN "
                                                    "(MT Manager writes such rows) instead of raising")
    check_units: bool = setting(True, doc="check that the values are plausible for the declared units")

    def _check_layout(self) -> None:
        if self.delimiter not in ("whitespace", "auto") and len(self.delimiter) != 1:
            raise ConfigError(f"delimiter must be one character, 'whitespace' or 'auto', got {self.delimiter!r}",
                              key_path="delimiter")
        if self.utc_columns and len(self.utc_columns) != 7:
            raise ConfigError("utc_columns needs 7 names (year, month, day, hour, minute, second, nanosecond), "
                              f"got {len(self.utc_columns)}", key_path="utc_columns")
        if self.utc_columns and self.time_unit != "sample_time_fine":
            raise ConfigError("utc_columns anchor a sample_time_fine counter; set time_unit: sample_time_fine",
                              key_path="utc_columns")
        if self.utc_valid and not self.utc_columns:
            raise ConfigError("utc_valid needs utc_columns", key_path="utc_valid")


@dataclass(frozen=True)
class CsvImuMapping(CsvLayout):
    """Columns and units of an IMU table (``inputs.imu.mapping`` for ``format: csv``)."""

    accel: tuple[str, ...] = setting(("acc_x_g", "acc_y_g", "acc_z_g"), doc="specific force x, y, z columns "
                                                                            "(empty when delta_v is used)")
    accel_unit: str = setting("g", doc="unit of the accel columns", choices=("g", "m/s2"))
    gyro: tuple[str, ...] = setting(("gyro_x_dps", "gyro_y_dps", "gyro_z_dps"), doc="angular rate x, y, z columns "
                                                                                     "(empty when delta_angle is used)")
    gyro_unit: str = setting("deg/s", doc="unit of the gyro columns", choices=("deg/s", "rad/s"))
    delta_v: tuple[str, ...] = setting((), doc="velocity increment x, y, z columns in m/s (instead of accel)")
    delta_angle: tuple[str, ...] = setting((), doc="angle increment columns: x, y, z, or w, x, y, z for "
                                                   "quat_wxyz (instead of gyro)")
    delta_angle_unit: str = setting("rad", doc="unit of delta_angle", choices=("rad", "deg", "quat_wxyz"))
    sample_time: str = setting("interval_end", doc="what a stamp means: interval_end (sample covers the interval "
                                                    "ending at the stamp) or instantaneous (measured at the stamp)",
                               choices=("interval_end", "instantaneous"))
    g_mps2: float = setting(STANDARD_GRAVITY_MPS2, doc="value of 1 g for accel_unit g", unit="m/s²",
                            range=(9.7, 9.9))

    def __post_init__(self) -> None:
        self._check_layout()
        for name, cols, inc in (("accel", self.accel, self.delta_v), ("gyro", self.gyro, self.delta_angle)):
            inc_name = "delta_v" if name == "accel" else "delta_angle"
            if bool(cols) == bool(inc):
                raise ConfigError(f"give exactly one of {name} and {inc_name} (set the other to [])", key_path=name)
            if cols and len(cols) != 3:
                raise ConfigError(f"expected 3 column names (x, y, z), got {len(cols)}", key_path=name)
        if self.delta_v and len(self.delta_v) != 3:
            raise ConfigError(f"expected 3 column names (x, y, z), got {len(self.delta_v)}", key_path="delta_v")
        n_ang = 4 if self.delta_angle_unit == "quat_wxyz" else 3
        if self.delta_angle and len(self.delta_angle) != n_ang:
            raise ConfigError(f"expected {n_ang} column names for delta_angle_unit {self.delta_angle_unit}, got "
                              f"{len(self.delta_angle)}", key_path="delta_angle")
        if (self.delta_v or self.delta_angle) and self.sample_time != "interval_end":
            raise ConfigError("increments cover the interval that ends at their stamp: use sample_time: "
                              "interval_end", key_path="sample_time")


@dataclass(frozen=True)
class CsvMagMapping(CsvLayout):
    """Columns and units of a magnetometer table (``inputs.mag.mapping`` for ``format: csv``).

    Magnetometer samples are instantaneous: their stamps are used as they are.
    """

    mag: tuple[str, ...] = setting(("mag_x_uT", "mag_y_uT", "mag_z_uT"), doc="magnetic field x, y, z columns")
    mag_unit: str = setting("uT", doc="unit of the mag columns", choices=("uT", "gauss", "nT", "au"))
    mag_au_norm_uT: float | None = setting(None, doc="field strength (µT) that 1 a.u. stands for (mag_unit au: "
                                                     "the local field where the magnetic calibration was done, "
                                                     "e.g. from skinav_graph.nav.earth.reference_field_n_uT)",
                                           unit="µT", range=(10.0, 80.0))

    def __post_init__(self) -> None:
        self._check_layout()
        if len(self.mag) != 3:
            raise ConfigError(f"expected 3 column names (x, y, z), got {len(self.mag)}", key_path="mag")
        if self.mag_unit == "au" and self.mag_au_norm_uT is None:
            raise ConfigError("mag_unit au (normalised) needs mag_au_norm_uT, the field strength that 1 a.u. stands "
                              "for", key_path="mag_au_norm_uT")


_XSENS_UTC = ("UTC_Year", "UTC_Month", "UTC_Day", "UTC_Hour", "UTC_Minute", "UTC_Second", "UTC_Nano")
# MT Manager exports: SampleTimeFine when it is there and filled, else the 16-bit PacketCounter at the preamble's
# update rate; UTC when valid; rows without data (NaN or empty) skipped. Delimiter: tab (comma exports override it).
_XSENS_LAYOUT = dict(delimiter="auto", comment="//", time="SampleTimeFine", time_unit="sample_time_fine",
                     time_system="utc", utc_columns=_XSENS_UTC, utc_valid="UTC_Valid", counter="PacketCounter",
                     counter_bits=16, utc_required=False, skip_incomplete_rows=True)

#: Ready mappings. ``gpst_unix_g_dps``: the shared data sets' ``imu_*_gpst_raw.csv`` (header gpst_unix_s,
#: acc_x_g … gyro_z_dps; consumer MEMS register reads, hence instantaneous). ``xsens_mt_manager``: an MT Manager
#: ASCII export (tab-separated, '//' header comments; Acc_* m/s², Gyr_* rad/s, Mag_* a.u. per the MTi Family
#: Reference Manual MT1600P §4.3 and the MTi User Manual MT0605P §4.9/4.12; SampleTimeFine anchored by UTC_*).
IMU_MAPPING_PRESETS: dict[str, CsvImuMapping] = {
    "gpst_unix_g_dps": CsvImuMapping(sample_time="instantaneous"),
    "xsens_mt_manager": CsvImuMapping(**_XSENS_LAYOUT, accel=("Acc_X", "Acc_Y", "Acc_Z"), accel_unit="m/s2",
                                      gyro=("Gyr_X", "Gyr_Y", "Gyr_Z"), gyro_unit="rad/s",
                                      sample_time="interval_end"),
    "xsens_mt_manager_increments": CsvImuMapping(**_XSENS_LAYOUT, accel=(), gyro=(),
                                                 delta_v=("dv[1]", "dv[2]", "dv[3]"),
                                                 delta_angle=("dq_W", "dq_X", "dq_Y", "dq_Z"),
                                                 delta_angle_unit="quat_wxyz"),
}
#: ``xsens_mt_manager`` needs ``mag_au_norm_uT`` added by the user.
MAG_MAPPING_PRESETS: dict[str, dict] = {
    "xsens_mt_manager": dict(_XSENS_LAYOUT, mag=("Mag_X", "Mag_Y", "Mag_Z"), mag_unit="au"),
}


def _mapping_from_config(cls, presets: dict, data, key_path: str, file):
    """A mapping from a preset name, or a dict of fields (optionally ``preset:`` plus overrides)."""
    if data is None:
        data = {}
    if isinstance(data, str):
        data = {"preset": data}
    if not isinstance(data, dict):
        raise ConfigError(f"expected a preset name or a mapping of columns, got {type(data).__name__}",
                          key_path=key_path, file=file)
    data = dict(data)
    base = {}
    if "preset" in data:
        name = data.pop("preset")
        if name not in presets:
            sug = difflib.get_close_matches(str(name), list(presets), n=1)
            hint = f"; did you mean '{sug[0]}'?" if sug else f"; presets: {', '.join(presets)}"
            raise ConfigError(f"unknown preset {name!r}{hint}", key_path=f"{key_path}.preset", file=file)
        p = presets[name]
        base = to_mapping(p) if dataclasses.is_dataclass(p) else dict(p)
        base = {k: list(v) if isinstance(v, tuple) else v for k, v in base.items()}
    try:
        return from_mapping(cls, {**base, **data}, key_path, file)
    except ConfigError as err:
        # Cross-field checks in __post_init__ name only the field: prefix the mapping's own key path.
        own = f"key '{err.key_path}': "
        if key_path and err.key_path and not err.key_path.startswith(key_path) and str(err).startswith(own):
            raise ConfigError(str(err)[len(own):], key_path=f"{key_path}.{err.key_path}", file=file) from None
        raise


def imu_mapping_from_config(data, key_path: str = "mapping", file: str | None = None) -> CsvImuMapping:
    """:class:`CsvImuMapping` from run.yaml: a preset name (:data:`IMU_MAPPING_PRESETS`), or a mapping of fields
    with an optional ``preset`` key whose values the other keys override."""
    return _mapping_from_config(CsvImuMapping, IMU_MAPPING_PRESETS, data, key_path, file)


def mag_mapping_from_config(data, key_path: str = "mapping", file: str | None = None) -> CsvMagMapping:
    """:class:`CsvMagMapping` from run.yaml (see :func:`imu_mapping_from_config`)."""
    return _mapping_from_config(CsvMagMapping, MAG_MAPPING_PRESETS, data, key_path, file)


# ----------------------------------------------------------------------------------------------------------------
# Table reading


@dataclass
class _Table:
    path: Path
    names: list[str]
    lines: list[str]          # data lines
    line_no: np.ndarray       # their 1-based file line numbers
    header_line: int | None
    delimiter: str | None     # None: whitespace
    preamble: list[str] = dataclasses.field(default_factory=list)   # comment lines before the header
    _cache: dict = dataclasses.field(default_factory=dict)

    def index(self, ref: str, what: str) -> int:
        if ref in self.names:
            return self.names.index(ref)
        if ref.isdigit() and 1 <= int(ref) <= len(self.names):
            return int(ref) - 1
        close = difflib.get_close_matches(ref, self.names, n=1, cutoff=0.6)
        hint = f"; did you mean {close[0]!r}?" if close else f"; columns are: {', '.join(self.names)}"
        raise InputFileError(self.path, f"{what} column {ref!r} not found{hint}", line=self.header_line)

    def split(self, text: str) -> list[str]:
        return text.split() if self.delimiter is None else text.split(self.delimiter)

    def texts(self, col: int) -> list[str]:
        return [self.split(ln)[col].strip().strip('"') for ln in self.lines]

    def preload(self, refs: list[tuple[str, str]]) -> None:
        """Parse these (column, field) references in one pass (numbers() then serves them from the cache)."""
        cols = sorted({self.index(r, what) for r, what in refs} - set(self._cache))
        if cols:
            a = self._parse(cols, [self.names[c] for c in cols], empty_is_nan=False)
            self._cache.update({c: a[:, k] for k, c in enumerate(cols)})

    def numbers(self, cols: list[int], labels: list[str], *, empty_is_nan: bool = False) -> np.ndarray:
        """(N, len(cols)) floats of the given columns; bad fields raise naming line and column."""
        if not empty_is_nan and all(c in self._cache for c in cols):
            return np.column_stack([self._cache[c] for c in cols])
        return self._parse(cols, labels, empty_is_nan=empty_is_nan)

    def _parse(self, cols: list[int], labels: list[str], *, empty_is_nan: bool) -> np.ndarray:
        kw = {}
        if empty_is_nan:
            kw["converters"] = {c: (lambda s: float(s) if s.strip() else np.nan) for c in cols}
        try:
            a = np.loadtxt(self.lines, delimiter=self.delimiter, usecols=cols, ndmin=2, comments=None,
                           dtype=float, **kw)
        except ValueError:
            self._locate_bad_field(cols, labels, empty_is_nan)
            raise InputFileError(self.path, "cannot parse the numbers") from None
        if not empty_is_nan:
            bad = ~np.isfinite(a)
            if bad.any():
                r, c = (int(x) for x in np.argwhere(bad)[0])
                raise InputFileError(self.path, f"column {labels[c]!r}: value {self.split(self.lines[r])[cols[c]].strip()!r}"
                                                " is not a finite number", line=int(self.line_no[r]))
        return a

    def _locate_bad_field(self, cols, labels, empty_is_nan) -> None:
        for r, text in enumerate(self.lines):
            fields = self.split(text)
            for c, lab in zip(cols, labels):
                tok = fields[c].strip()
                if empty_is_nan and not tok:
                    continue
                try:
                    float(tok)
                except ValueError:
                    shown = "an empty field" if not tok else repr(tok)
                    raise InputFileError(self.path, f"column {lab!r}: cannot parse {shown} as a number",
                                         line=int(self.line_no[r])) from None


def _detect_delimiter(header: str) -> str | None:
    for d in ("\t", ",", ";"):
        if d in header:
            return d
    return None


def _space_fields(header: str, ncol: int, line: str) -> list[str] | None:
    """The ``ncol`` fields of a space-delimited line in which empty fields collapsed into runs of spaces, or None.

    MT Manager (and other exporters) write an empty field as nothing between two delimiters, so with a space
    delimiter an empty field is one more space: splitting on single spaces restores it. A table padded into
    columns (values aligned under the header names) is read by position instead: each value belongs to the header
    column its characters overlap most.
    """
    fields = line.split(" ")
    while len(fields) > ncol and fields[-1] == "":     # trailing spaces
        fields.pop()
    if len(fields) == ncol:
        return fields
    cols = [(m.start(), m.end()) for m in re.finditer(r"\S+", header)]
    if len(cols) != ncol:
        return None
    out = [""] * ncol
    for m in re.finditer(r"\S+", line):
        overlap = [min(m.end(), e) - max(m.start(), b) for b, e in cols]
        j = int(np.argmax(overlap))
        if overlap[j] <= 0 or out[j]:
            return None                                  # between two columns, or two values under one name
        out[j] = m.group()
    return out


def _align_space_delimited(path: Path, header: str, ncol: int, data: list[str], line_no: np.ndarray
                           ) -> list[str] | None:
    """``data`` re-joined with tabs after :func:`_space_fields`, or None when a line cannot be aligned."""
    out = []
    for text in data:
        f = _space_fields(header, ncol, text)
        if f is None or any("\t" in x for x in f):
            return None
        out.append("\t".join(f))
    return out


def _read_table(path: Path, layout: CsvLayout, drop_cut_line: bool = False) -> _Table:
    lines = read_lines(path, drop_cut_line=drop_cut_line)
    comment = layout.comment
    i = layout.skip_lines
    n = len(lines)

    def skip(k):
        while k < n and (not lines[k].strip() or (comment and lines[k].lstrip().startswith(comment))):
            k += 1
        return k

    first = i
    i = skip(i)
    preamble = [ln for ln in lines[first:i] if ln.strip()]
    if layout.delimiter == "auto":    # from the header (or the first data line): MT Manager writes tab or comma
        delim = _detect_delimiter(lines[i]) if i < n else None
    else:
        delim = None if layout.delimiter == "whitespace" else layout.delimiter
    split = (lambda s: s.split()) if delim is None else (lambda s: s.split(delim))
    header_line = None
    names: list[str] = []
    if layout.header:
        if i >= n:
            raise InputFileError(path, "no header line (only comments or blank lines)")
        names = [c.strip().strip('"').strip("'") for c in split(lines[i])]
        header_line = i + 1
        i = skip(i + 1)
    if layout.column_names:
        names = list(layout.column_names)
    rest = lines[i:]
    if comment:
        keep = [k for k, s in enumerate(rest) if s.strip() and not s.lstrip().startswith(comment)]
    else:
        keep = [k for k, s in enumerate(rest) if s.strip()]
    if len(keep) == len(rest):
        data, line_no = rest, np.arange(i + 1, n + 1)
    else:
        data = [rest[k] for k in keep]
        line_no = np.array(keep, dtype=np.int64) + i + 1
    if not data:
        raise InputFileError(path, "no data lines" + (" after the header" if header_line else ""))
    if not names:
        names = [str(j + 1) for j in range(len(split(data[0])))]
    ncol = len(names)
    if delim is None:
        counts = np.fromiter(map(len, map(str.split, data)), np.int64, len(data))
    else:
        counts = np.fromiter(map(lambda s: s.count(delim), data), np.int64, len(data)) + 1
    bad = np.flatnonzero(counts != ncol)
    if bad.size and delim is None and header_line and not layout.column_names and "\t" not in lines[header_line - 1]:
        # A space delimiter: empty fields are runs of spaces (MT Manager exports). Aligned, they read as tabs.
        aligned = _align_space_delimited(path, lines[header_line - 1], ncol, data, np.asarray(line_no))
        if aligned is not None:
            data, delim, bad = aligned, "\t", bad[:0]
    if bad.size:
        r = int(bad[0])
        src = "the header" if header_line and not layout.column_names else "column_names"
        raise InputFileError(path, f"expected {ncol} fields as in {src}, got {int(counts[r])}", line=int(line_no[r]))
    return _Table(path, names, data, np.asarray(line_no), header_line, delim, preamble)


def _drop_incomplete(tab: _Table, refs: list[tuple[str, str]]) -> tuple[_Table, int]:
    """The table without rows whose data fields (``refs``) are empty or NaN, and how many were dropped."""
    cols = [tab.index(r, what) for r, what in refs]
    a = tab.numbers(cols, [tab.names[c] for c in cols], empty_is_nan=True)
    ok = np.isfinite(a).all(axis=1)
    if ok.all():
        return tab, 0
    if not ok.any():
        raise InputFileError(tab.path, f"no row has all of the columns {', '.join(r for r, _ in refs)} filled "
                                       "(empty or NaN everywhere): were they selected in the export?",
                             line=tab.header_line)
    keep = np.flatnonzero(ok)
    return _Table(tab.path, tab.names, [tab.lines[k] for k in keep], tab.line_no[keep], tab.header_line,
                  tab.delimiter, tab.preamble), int((~ok).sum())


_RATE_RE = re.compile(r"update\s*rate\s*:\s*([0-9]+(?:\.[0-9]*)?)\s*hz", re.IGNORECASE)


def _preamble_rate_hz(tab: _Table) -> float | None:
    for ln in tab.preamble:
        m = _RATE_RE.search(ln)
        if m and float(m.group(1)) > 0:
            return float(m.group(1))
    return None


@dataclass(frozen=True)
class CsvTiming:
    """How the stamps of a csv file were made: ``absolute`` (GPST Unix) or relative to the recording."""

    source: str                # the column the times come from
    absolute: bool
    rate_hz: float | None = None   # the rate a counter was read at
    skipped_rows: int = 0      # rows dropped by skip_incomplete_rows


def _raw_time(tab: _Table, layout: CsvLayout) -> np.ndarray:
    """The time column as numbers; ISO text and GPS week + seconds of week become GPST Unix seconds here."""
    ti = tab.index(layout.time, "time")
    if layout.time_unit == "iso":
        out = np.empty(len(tab.lines))
        for k, text in enumerate(tab.texts(ti)):
            try:
                out[k] = timesys.gpst_unix_from_instant(text, layout.time_system)
            except DataError as err:
                raise InputFileError(tab.path, f"time column {layout.time!r}: {err}", line=int(tab.line_no[k])) from None
        return out
    raw = tab.numbers([ti], [layout.time])[:, 0]
    if layout.week:
        raw = raw * _TIME_SCALE_S[layout.time_unit]
        w = tab.numbers([tab.index(layout.week, "week")], [layout.week])[:, 0]
        bad = (w < 0) | (w != np.round(w)) | (raw < 0) | (raw >= timesys.SECONDS_PER_WEEK)
        if bad.any():
            k = int(np.argmax(bad))
            raise InputFileError(tab.path, f"GPS week {w[k]:g} / seconds of week {raw[k]:g}: expected an integer week "
                                           ">= 0 and seconds in [0, 604800)", line=int(tab.line_no[k]))
        return np.asarray(timesys.gpst_unix_from_week_tow(w, raw), float)
    return raw


def _time_column_usable(tab: _Table, layout: CsvLayout) -> bool:
    """False when a counter fallback is configured and the time column is absent or not filled on every row."""
    if not layout.counter:
        return True
    if layout.time not in tab.names and not (layout.time.isdigit() and int(layout.time) <= len(tab.names)):
        return False
    ti = tab.index(layout.time, "time")
    return bool(np.isfinite(tab.numbers([ti], [layout.time], empty_is_nan=True)).all())


def _times(tab: _Table, layout: CsvLayout, what: str, rate_hz: float | None = None) -> tuple[np.ndarray, CsvTiming]:
    """Time stamps of the table's rows (GPST Unix s when absolute), checked for order, and how they were made."""
    rate = None
    sensor = what in ("IMU", "magnetometer")       # continuous samplers: a stamp far outside is a read error
    if not _time_column_usable(tab, layout):
        # Packet counter: unwrap, then counts / rate. A jump is lost samples (reported as a gap downstream).
        ci = tab.index(layout.counter, "counter")
        raw = tab.numbers([ci], [layout.counter])[:, 0]
        rate = layout.rate_hz or _preamble_rate_hz(tab) or rate_hz
        if rate is None:
            raise InputFileError(tab.path, f"time column {layout.time!r} is absent or empty and the counter "
                                           f"{layout.counter!r} needs the sample rate: the preamble states none; set "
                                           "sensors.imu.rate_hz (or rate_hz in the mapping)", line=tab.header_line)
        wrap = float(2 ** layout.counter_bits)
        counts = raw.copy()
        counts[1:] += np.cumsum(np.diff(raw) < -wrap / 2) * wrap
        t = counts / rate
        check_increasing(tab.path, t, tab.line_no, f"counter ({layout.counter}, unwrapped)", far=sensor)
        timing = CsvTiming(layout.counter, False, rate)
    else:
        raw = _raw_time(tab, layout)
        if layout.check_units and layout.time_unit != "iso" and not layout.week:
            _check_time_unit(tab, layout, raw, what)
        if layout.time_unit == "iso" or layout.week:
            t = raw                                   # absolute already (see _raw_time)
            check_increasing(tab.path, t, tab.line_no, f"time ({layout.time})", far=sensor)
            timing = CsvTiming(layout.time, True)
        elif layout.time_unit == "sample_time_fine":
            ticks = raw.copy()
            wraps = np.diff(ticks) < -_STF_WRAP / 2      # counter wrapped around 2**32
            ticks[1:] += np.cumsum(wraps) * float(_STF_WRAP)
            t = ticks * _TIME_SCALE_S["sample_time_fine"]
            check_increasing(tab.path, t, tab.line_no, f"time ({layout.time}, unwrapped)", far=sensor)
            anchor = _utc_anchor(tab, layout, t) if layout.utc_columns and layout.epoch is None else None
            if anchor is not None:
                t = t + anchor
            timing = CsvTiming(layout.time, anchor is not None)
        else:
            t = raw * _TIME_SCALE_S[layout.time_unit]
            check_increasing(tab.path, t, tab.line_no, f"time ({layout.time})", far=sensor)
            if layout.time_system == "run":
                if layout.epoch is not None:
                    raise InputFileError(tab.path, "time_system run means run-clock seconds: epoch does not apply")
                return t + layout.time_offset_s, CsvTiming(layout.time, False)
            if layout.epoch is None:
                try:
                    t = timesys.gpst_unix_from_numeric(t, layout.time_system)
                except DataError as err:
                    raise InputFileError(tab.path, f"time column {layout.time!r} ({layout.time_unit}, "
                                                   f"{layout.time_system}): {err}") from None
            timing = CsvTiming(layout.time, True)
    if layout.epoch is not None:      # relative stamps: the first row is at the declared absolute start
        try:
            t0 = timesys.gpst_unix_from_instant(layout.epoch, layout.time_system)
        except DataError as err:
            raise InputFileError(tab.path, f"epoch: {err}") from None
        t = t - t[0] + t0
        timing = dataclasses.replace(timing, absolute=True)
    t = t + layout.time_offset_s
    if timing.absolute and t[0] < timesys.GPS_EPOCH_UNIX_S:
        raise InputFileError(tab.path, f"time column {layout.time!r}: first stamp {float(t[0])!r} s is before 1980 as "
                                       f"{layout.time_system} {layout.time_unit}: not an absolute GPS time (wrong "
                                       "time_system or time_unit? relative times need epoch)",
                             line=int(tab.line_no[0]))
    return t, timing


def _utc_anchor(tab: _Table, layout: CsvLayout, t_counter: np.ndarray) -> float | None:
    """median(UTC − counter) over the rows with a valid UTC; None (device-relative) when there is none and
    ``utc_required`` is false."""
    wanted = list(layout.utc_columns) + ([layout.utc_valid] if layout.utc_valid else [])
    if not layout.utc_required and any(c not in tab.names for c in wanted):
        return None
    cols = [tab.index(c, "utc") for c in layout.utc_columns]
    labels = list(layout.utc_columns)
    if layout.utc_valid:
        cols.append(tab.index(layout.utc_valid, "utc_valid"))
        labels.append(layout.utc_valid)
    u = tab.numbers(cols, labels, empty_is_nan=True)
    ok = np.isfinite(u[:, :7]).all(axis=1)
    if layout.utc_valid:
        flags = np.nan_to_num(u[:, 7], nan=0.0).astype(np.int64)
        ok &= (flags & _UTC_VALID_BIT) != 0
    if not ok.any() and not layout.utc_required:
        return None
    if not ok.any():
        raise InputFileError(tab.path, "no row has a valid UTC time to anchor the SampleTimeFine counter (set "
                                       "utc_columns: [] for device-relative times)")
    y, mo, d, hh, mi, ss, nano = (u[ok, k] for k in range(7))
    try:
        utc = np.asarray(timesys.gpst_unix_from_utc_calendar(y, mo, d, hh, mi, np.zeros_like(ss)), float)
    except DataError as err:
        raise InputFileError(tab.path, f"UTC columns: {err}") from None
    utc = utc + ss + nano * 1e-9
    return float(np.median(utc - t_counter[ok]))


def _check_time_unit(tab: _Table, layout: CsvLayout, raw: np.ndarray, what: str) -> None:
    check_interval(tab.path, tab.header_line, layout.time, layout.time_unit, raw * _TIME_SCALE_S[layout.time_unit],
                   what)


def _sample_intervals(t: np.ndarray) -> np.ndarray:
    d = np.diff(t)
    return np.concatenate([d[:1], d])


def _rotvec_from_quat_wxyz(q: np.ndarray) -> np.ndarray:
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    q = np.where(q[:, :1] < 0, -q, q)                  # the short way round
    v = q[:, 1:]
    s = np.linalg.norm(v, axis=1)
    angle = 2.0 * np.arctan2(s, q[:, 0])
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(s > 1e-12, angle / s, 2.0)        # small angles: θ ≈ 2·v
    return v * k[:, None]


def _check_accel(tab: _Table, cols: tuple[str, ...], declared: str, f_mps2: np.ndarray, raw: np.ndarray) -> None:
    check_accel_unit(tab.path, tab.header_line, cols, declared, f_mps2, raw)


def _open(path: Path, m: CsvLayout, data_refs: list[tuple[str, str]], drop_cut_line: bool = False
          ) -> tuple[_Table, int]:
    tab = _read_table(path, m, drop_cut_line)
    dropped = 0
    if m.skip_incomplete_rows:
        tab, dropped = _drop_incomplete(tab, data_refs)
    tab.preload(([] if m.counter or m.time_unit == "iso" else [(m.time, "time")]) + data_refs)
    return tab, dropped


def read_imu_csv(path: str | Path, mapping: CsvImuMapping | None = None, rate_hz: float | None = None) -> ImuSamples:
    """IMU samples (sensor axes, SI, GPST Unix seconds, interval-end convention) from a delimited text file.
    ``rate_hz`` (sensors.imu.rate_hz) is the sample rate for counter time when neither the mapping nor the
    preamble gives one."""
    return load_imu_csv(path, mapping, rate_hz)[0]


def load_imu_csv(path: str | Path, mapping: CsvImuMapping | None = None, rate_hz: float | None = None
                 ) -> tuple[ImuSamples, CsvTiming]:
    """:func:`read_imu_csv` and how its time stamps were made (absolute or relative, source column, skipped rows).
    A last line cut mid-write is dropped with a warning (:func:`~skinav_graph.io.textfile.tolerating_cut_line`)."""
    m = mapping or CsvImuMapping()
    return tolerating_cut_line(path, lambda cut: _load_imu(Path(path), m, rate_hz, cut))


def _load_imu(path: Path, m: CsvImuMapping, rate_hz: float | None, drop_cut_line: bool
              ) -> tuple[ImuSamples, CsvTiming]:
    tab, dropped = _open(path, m, [(c, k) for k in ("accel", "gyro", "delta_v", "delta_angle") for c in getattr(m, k)],
                         drop_cut_line)
    t, timing = _times(tab, m, "IMU", rate_hz)
    timing = dataclasses.replace(timing, skipped_rows=dropped)
    if m.sample_time == "instantaneous":
        # A sample measured at t[j] stands for the interval between the midpoints with its neighbours.
        t = np.concatenate([0.5 * (t[:-1] + t[1:]), [t[-1] + 0.5 * (t[-1] - t[-2])]]) if len(t) > 1 else t
    dt = _sample_intervals(t) if len(t) > 1 else np.ones(1)

    if m.accel:
        raw_a = tab.numbers([tab.index(c, "accel") for c in m.accel], list(m.accel))
        f = raw_a * (m.g_mps2 if m.accel_unit == "g" else 1.0)
        a_cols = m.accel
    else:
        raw_a = tab.numbers([tab.index(c, "delta_v") for c in m.delta_v], list(m.delta_v))
        f = raw_a / dt[:, None]
        a_cols = m.delta_v
    if m.gyro:
        raw_w = tab.numbers([tab.index(c, "gyro") for c in m.gyro], list(m.gyro))
        w = np.radians(raw_w) if m.gyro_unit == "deg/s" else raw_w.copy()
        w_cols, w_unit, w_raw_rate = m.gyro, m.gyro_unit, raw_w
    else:
        raw_d = tab.numbers([tab.index(c, "delta_angle") for c in m.delta_angle], list(m.delta_angle))
        if m.delta_angle_unit == "quat_wxyz":
            if (np.linalg.norm(raw_d, axis=1) < 0.5).any():
                r = int(np.argmax(np.linalg.norm(raw_d, axis=1) < 0.5))
                raise InputFileError(path, "delta_angle quaternion is far from unit norm", line=int(tab.line_no[r]))
            ang = _rotvec_from_quat_wxyz(raw_d)
        else:
            ang = np.radians(raw_d) if m.delta_angle_unit == "deg" else raw_d
        w = ang / dt[:, None]
        w_cols, w_unit, w_raw_rate = m.delta_angle, "rad/s", w

    if m.check_units and len(t) >= 3:
        if m.accel:
            _check_accel(tab, a_cols, m.accel_unit, f, raw_a)
        else:
            _check_accel(tab, a_cols, "m/s (increments)", f, f)
        if w_unit == "rad/s":
            check_gyro_unit(path, tab.header_line, w_cols, "rad/s" if m.gyro else "an angle increment", w_raw_rate)
    try:
        return ImuSamples(t, f, w), timing
    except DataError as err:
        raise InputFileError(path, str(err)) from None


_MAG_SCALE_UT = {"uT": 1.0, "gauss": 100.0, "nT": 1e-3}


def read_mag_csv(path: str | Path, mapping: CsvMagMapping | None = None, rate_hz: float | None = None) -> MagSamples:
    """Magnetometer samples (sensor axes, µT, GPST Unix seconds) from a delimited text file (``rate_hz``: the
    packet rate for counter time, as for :func:`read_imu_csv`)."""
    return load_mag_csv(path, mapping, rate_hz)[0]


def load_mag_csv(path: str | Path, mapping: CsvMagMapping | None = None, rate_hz: float | None = None
                 ) -> tuple[MagSamples, CsvTiming]:
    """:func:`read_mag_csv` and how its time stamps were made (a last line cut mid-write: as for IMU files)."""
    m = mapping or CsvMagMapping()
    return tolerating_cut_line(path, lambda cut: _load_mag(Path(path), m, rate_hz, cut))


def _load_mag(path: Path, m: CsvMagMapping, rate_hz: float | None, drop_cut_line: bool
              ) -> tuple[MagSamples, CsvTiming]:
    tab, dropped = _open(path, m, [(c, "mag") for c in m.mag], drop_cut_line)
    t, timing = _times(tab, m, "magnetometer", rate_hz)
    timing = dataclasses.replace(timing, skipped_rows=dropped)
    raw = tab.numbers([tab.index(c, "mag") for c in m.mag], list(m.mag))
    scale = m.mag_au_norm_uT if m.mag_unit == "au" else _MAG_SCALE_UT[m.mag_unit]
    b = raw * scale
    if m.check_units:
        check_mag_unit(path, tab.header_line, m.mag, m.mag_unit, b, raw)
    try:
        return MagSamples(t, b), timing
    except DataError as err:
        raise InputFileError(path, str(err)) from None
