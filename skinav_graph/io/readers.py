"""One entry point per sensor for the pipeline: format name + options mapping (from run.yaml) → data model.

``inputs.gnss: {file, format, time_system, date, options}`` with format ``rtklib_pos`` (:class:`RtklibPosOptions`), ``nmea``
(:class:`~skinav_graph.io.nmea.NmeaOptions`) or ``ubx`` (:class:`~skinav_graph.io.ubx.UbxOptions`), or the raw
formats ``ubx_raw`` and ``rinex`` (+ ``nav``; :class:`~skinav_graph.io.raw_gnss_options.RawGnssOptions`,
:func:`read_raw_gnss`);
``inputs.imu|mag: {file, format: csv, mapping}`` with a mapping for
:func:`~skinav_graph.io.csv_imu.imu_mapping_from_config` / :func:`~skinav_graph.io.csv_imu.mag_mapping_from_config`
(a preset name, or fields with an optional ``preset``). Every reader returns GPST Unix seconds.
"""
from __future__ import annotations

import dataclasses
import difflib
from dataclasses import dataclass
from pathlib import Path

from ..data.samples import GnssFixes, ImuSamples, MagSamples
from ..core.errors import ConfigError
from ..core.settings import from_mapping, setting
from . import timesys
from .csv_imu import (CsvImuMapping, CsvMagMapping, imu_mapping_from_config, load_imu_csv, load_mag_csv,
                      mag_mapping_from_config, read_imu_csv, read_mag_csv)
from ._common import ReadReport
from .nmea import NmeaOptions, load_nmea
from .raw_gnss_options import RawGnssOptions
from .rtklib import load_rtklib_pos
from .ubx import UbxOptions, load_ubx


@dataclass(frozen=True)
class RtklibPosOptions:
    """Options for ``format: rtklib_pos``."""

    time_system: str | None = setting(None, doc="override the header's time label (gpst/gpst_unix: GPS scale, "
                                                "utc/unix_utc: UTC scale)", choices=timesys.TIME_SYSTEMS)
    geoid_separation_m: float | None = setting(None, doc="geoid undulation N added to every height, for files "
                                                         "whose heights are above the geoid (h = H + N)", unit="m")
    zero_sigma: float | str = setting("quality", doc="what a position sigma of 0 (not estimated: rnx2rtkp kinematic "
                                                     "rows, references without sigmas) becomes: quality (the typical "
                                                     "sigma of the row's quality flag, skinav_graph.io.rtklib."
                                                     "QUALITY_SIGMA_M) or a sigma in metres")

    def __post_init__(self) -> None:
        z = self.zero_sigma
        if not (z == "quality" or (isinstance(z, float) and z > 0)):
            raise ValueError(f"zero_sigma: expected quality or a sigma in metres > 0, got {z!r}")


GNSS_FORMATS = {"rtklib_pos": RtklibPosOptions, "nmea": NmeaOptions, "ubx": UbxOptions, "ubx_raw": RawGnssOptions,
                "rinex": RawGnssOptions}
RAW_GNSS_FORMATS = ("ubx_raw", "rinex")          # raw measurements (io.raw_gnss), not fixes
SAMPLE_FORMATS = ("csv",)


def _check_format(fmt: str, valid, key_path: str, file) -> None:
    if fmt not in valid:
        sug = difflib.get_close_matches(str(fmt), list(valid), n=1)
        hint = f"; did you mean '{sug[0]}'?" if sug else ""
        raise ConfigError(f"unknown format {fmt!r}: expected one of {', '.join(valid)}{hint}",
                          key_path=f"{key_path}.format" if key_path else "format", file=file)


def gnss_options_from_config(fmt: str, options: dict | None, key_path: str = "inputs.gnss.options",
                             file: str | None = None):
    """The options object of a GNSS format from a run.yaml mapping (unknown keys rejected with the key path)."""
    _check_format(fmt, GNSS_FORMATS, key_path.rsplit(".", 1)[0], file)
    opt = from_mapping(GNSS_FORMATS[fmt], options, key_path, file)
    if fmt in RAW_GNSS_FORMATS:
        _with_file(lambda: opt.check(key_path), file)
    return opt


def _with_file(check, file):
    try:
        return check()
    except ConfigError as err:
        if file and not err.file:
            raise ConfigError(str(err).split(": ", 1)[1] if err.key_path else str(err), key_path=err.key_path,
                              file=file) from None
        raise


def _parse_date(value, key_path: str, file):
    if value is None:
        return None
    return timesys.parse_date(value, key_path, file)


def read_gnss(path: str | Path, spec, options=None, *, key_path: str = "inputs.gnss", file: str | None = None,
              nav_files=()) -> GnssFixes:
    """GNSS fixes (GPST Unix seconds) from ``path``.

    ``spec`` is the format name, or the run.yaml input section (an object with ``format`` and optionally
    ``time_system``, ``date`` and ``options``, like :class:`skinav_graph.app.config.GnssInput`); ``options`` is an
    options object or a mapping of the format's options (``time_system`` and ``date`` of the section override it).
    Format ``csv`` takes its column mapping (a :class:`~skinav_graph.io.csv_trajectory.CsvGnssMapping` or a
    mapping) as ``options`` or from ``spec.mapping``. The raw formats (``ubx_raw``, ``rinex``; ``nav_files``:
    resolved RINEX navigation files) give their single-point solution as fixes (:func:`read_raw_gnss`).
    """
    fixes, rep = load_gnss(path, spec, options, key_path=key_path, file=file, nav_files=nav_files)
    rep.log()
    return fixes


def load_gnss(path: str | Path, spec, options=None, *, key_path: str = "inputs.gnss", file: str | None = None,
              nav_files=()) -> tuple[GnssFixes, ReadReport]:
    """:func:`read_gnss` and the read report (what was kept, skipped, ignored and replaced), not logged."""
    fmt = spec if isinstance(spec, str) else spec.format
    if fmt in RAW_GNSS_FORMATS:
        raw = read_raw_gnss(path, spec, options, nav_files, key_path=key_path, file=file)
        # lazy import: +60 ms of import time (pyrtklib5), paid only for raw formats
        from .raw_gnss import spp_fixes
        fixes = spp_fixes(raw.spp)
        rep = ReadReport(raw.report.file, records=raw.report.rows_decoded, used=len(fixes.t_s),
                         skipped=dict(raw.report.dropped),
                         notes=[f"single-point fixes of {raw.report.rows_kept} raw signal rows"])
        return fixes, rep
    if fmt == "csv":
        # lazy import: +16 ms of import time, paid only when this runs
        from .csv_trajectory import CsvGnssMapping, gnss_mapping_from_config, load_gnss_csv
        mapping = options if isinstance(options, CsvGnssMapping) else gnss_mapping_from_config(
            options if options is not None else getattr(spec, "mapping", None), f"{key_path}.mapping", file)
        return load_gnss_csv(path, mapping)
    _check_format(fmt, GNSS_FORMATS, key_path, file)
    cls = GNSS_FORMATS[fmt]
    if options is None and not isinstance(spec, str):
        options = getattr(spec, "options", None)
    if options is None or isinstance(options, dict):
        options = from_mapping(cls, options, f"{key_path}.options", file)
    overrides = {}
    if not isinstance(spec, str):
        if getattr(spec, "time_system", None) is not None:
            overrides["time_system"] = spec.time_system
        if getattr(spec, "date", None) is not None:
            if fmt != "nmea":
                raise ConfigError(f"date is only used by format nmea, not {fmt}", key_path=f"{key_path}.date",
                                  file=file)
            overrides["date"] = _parse_date(spec.date, f"{key_path}.date", file)
    if "time_system" in overrides and fmt == "ubx":
        raise ConfigError("UBX NAV-PVT (and NAV-SOL) carry GPS time: time_system cannot be overridden",
                          key_path=f"{key_path}.time_system", file=file)
    options = dataclasses.replace(options, **overrides)
    if fmt == "rtklib_pos":
        return load_rtklib_pos(path, time_system=options.time_system, geoid_separation_m=options.geoid_separation_m,
                               zero_sigma=options.zero_sigma)
    if fmt == "nmea":
        return load_nmea(path, options)
    return load_ubx(path, options)


def load_reference_pos(path: str | Path, options=None, *, key_path: str = "inputs.reference.options",
                       file: str | None = None) -> tuple[GnssFixes, ReadReport]:
    """The antenna positions of a reference RTKLIB ``.pos`` (GPST Unix seconds) and the read report. A reference
    needs no sigmas: rows without them are kept (their sigmas, from the quality flag, are not used)."""
    opt = options if isinstance(options, RtklibPosOptions) else from_mapping(RtklibPosOptions, options, key_path,
                                                                              file)
    return load_rtklib_pos(path, time_system=opt.time_system, geoid_separation_m=opt.geoid_separation_m,
                           reference=True)


_RAW_CACHE: dict = {}


def read_raw_gnss(path: str | Path, spec, options=None, nav_files=(), *, key_path: str = "inputs.gnss",
                  file: str | None = None):
    """Raw GNSS measurements (:class:`~skinav_graph.io.raw_gnss.RawGnss`: observations, constellation,
    single-point solution, report) of format ``ubx_raw`` (u-blox RXM-RAWX + RXM-SFRBX; ``nav_files`` optional)
    or ``rinex`` (``path`` the observation file, ``nav_files`` its navigation file(s)). ``spec`` and ``options``
    as for :func:`read_gnss`. The last result is kept (a file read for its fixes and again for its raw rows is
    decoded once)."""
    fmt = spec if isinstance(spec, str) else spec.format
    if fmt not in RAW_GNSS_FORMATS:
        raise ConfigError(f"format {fmt} holds fixes, not raw measurements (raw formats: "
                          f"{', '.join(RAW_GNSS_FORMATS)})", key_path=f"{key_path}.format", file=file)
    if not isinstance(spec, str):
        for key in ("time_system", "date"):
            if getattr(spec, key, None) is not None:
                raise ConfigError(f"format {fmt} carries GPS time in its measurements: {key} does not apply",
                                  key_path=f"{key_path}.{key}", file=file)
        if options is None:
            options = getattr(spec, "options", None)
    if options is None or isinstance(options, dict):
        options = gnss_options_from_config(fmt, options, f"{key_path}.options", file)
    nav_files = tuple(str(Path(f)) for f in ([nav_files] if isinstance(nav_files, (str, Path)) else nav_files))
    p = Path(path)
    stamp = tuple(q.stat().st_mtime_ns if q.exists() else None for q in (p, *map(Path, nav_files)))
    key = (fmt, str(p.resolve()), nav_files, stamp, repr(options))
    if key in _RAW_CACHE:
        return _RAW_CACHE[key]
    # lazy import: +60 ms of import time (pyrtklib5), paid only for raw formats
    from . import raw_gnss
    where = f"{key_path}.options"
    if fmt == "ubx_raw":
        out = _with_file(lambda: raw_gnss.load_ubx_raw(p, options, nav_files, key_path=where), file)
    else:
        if not nav_files:
            raise ConfigError("format rinex needs the RINEX navigation file(s) of the observations",
                              key_path=f"{key_path}.nav", file=file)
        out = _with_file(lambda: raw_gnss.load_rinex(p, nav_files, options, key_path=where), file)
    out.report.file = str(p)
    _RAW_CACHE.clear()
    _RAW_CACHE[key] = out
    return out


def read_sensor_csv(kind: str, path: str | Path, mapping=None, *, key_path: str | None = None,
                    file: str | None = None, rate_hz: float | None = None):
    """``kind`` "imu" → :class:`.ImuSamples`, "mag" → :class:`.MagSamples` from a CSV file with ``mapping`` (a
    mapping object, a preset name, or a run.yaml mapping of fields with an optional ``preset``)."""
    return load_sensor_csv(kind, path, mapping, key_path=key_path, file=file, rate_hz=rate_hz)[0]


def load_sensor_csv(kind: str, path: str | Path, mapping=None, *, key_path: str | None = None,
                    file: str | None = None, rate_hz: float | None = None) -> tuple:
    """(samples, :class:`~skinav_graph.io.csv_imu.CsvTiming`): :func:`read_sensor_csv` and whether its times are
    absolute. ``rate_hz`` (sensors.imu.rate_hz) serves counter time when the file states no rate."""
    if kind not in ("imu", "mag"):
        raise ConfigError(f"unknown sensor kind {kind!r} (imu or mag)")
    key_path = key_path or f"inputs.{kind}.mapping"
    cls, from_config, load = ((CsvImuMapping, imu_mapping_from_config, load_imu_csv) if kind == "imu"
                              else (CsvMagMapping, mag_mapping_from_config, load_mag_csv))
    if not isinstance(mapping, cls):
        mapping = from_config(mapping, key_path, file)
    return load(path, mapping, rate_hz)


def read_imu(path: str | Path, fmt: str = "csv", mapping=None, *, key_path: str = "inputs.imu.mapping",
             file: str | None = None) -> ImuSamples:
    """IMU samples (sensor axes) from ``path``; ``mapping`` is a CsvImuMapping, a preset name or a mapping."""
    _check_format(fmt, SAMPLE_FORMATS, key_path.rsplit(".", 1)[0], file)
    if not isinstance(mapping, CsvImuMapping):
        mapping = imu_mapping_from_config(mapping, key_path, file)
    return read_imu_csv(path, mapping)


def read_mag(path: str | Path, fmt: str = "csv", mapping=None, *, key_path: str = "inputs.mag.mapping",
             file: str | None = None) -> MagSamples:
    """Magnetometer samples (sensor axes, µT) from ``path``; ``mapping`` as for :func:`read_imu`."""
    _check_format(fmt, SAMPLE_FORMATS, key_path.rsplit(".", 1)[0], file)
    if not isinstance(mapping, CsvMagMapping):
        mapping = mag_mapping_from_config(mapping, key_path, file)
    return read_mag_csv(path, mapping)
