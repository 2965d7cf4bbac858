"""run.yaml + files -> :class:`~skinav_graph.data.samples.Run`, and a Run -> a native run folder.

The loader reads each input with the reader its ``format`` names, converts times once to the run clock
(run time 0 = ``epoch_gpst_unix_s``; native files are on the run clock already, the other formats carry absolute
GPS time), applies per-file time offsets and the GNSS quality filter, and builds the sensor models from their
profiles. Outage windows and the magnetometer switch are applied later by the pipeline, which knows the motion
start.
"""
from __future__ import annotations

import datetime as _dt
import math
from pathlib import Path

import numpy as np

from ..sensors import profiles as sensors
from .config import RunConfig, dump_yaml
from ..data.samples import GnssFixes, MagCalibration, Run
from ..nav.earth import LocalFrame
from ..core.errors import ConfigError, InputFileError
from ..sensors.imu_timing import imu_timing as timing_of
from ..io import native
from ..io.outdir import staged_directory
from ..problem.clock_alignment import SEARCH_KEY, default_search, overlapping, searches
from .config import config_from_dict

_GPST_UNIX_EPOCH = _dt.datetime(1970, 1, 1)


def gpst_unix_from_calendar(when: _dt.datetime) -> float:
    """Seconds since 1970-01-01 of a calendar date-time read on the GPS time scale (no leap seconds)."""
    return (when.replace(tzinfo=None) - _GPST_UNIX_EPOCH).total_seconds()


def resolve_input(base: Path, name: str, key: str, config: str = "run.yaml") -> Path:
    """An input file named by ``key`` of a configuration file (relative to ``base``), which must exist."""
    p = Path(name)
    p = p if p.is_absolute() else base / p
    if not p.exists():
        raise InputFileError(p, f"file not found (from {key} in {config})")
    return p


#: Run.metadata key of what the readers reported (kept, skipped, ignored, replaced), for summary.json
READ_REPORTS_KEY = "input_reports"


def _read_gnss(cfg: RunConfig, base: Path, reports: dict) -> tuple[GnssFixes, bool]:
    """(fixes, times are absolute GPST); the read report (logged) goes into ``reports``."""
    g = cfg.inputs.gnss
    path = resolve_input(base, g.file, "inputs.gnss.file")
    if g.format == "native":
        return native.read_gnss(path), False
    # lazy import: +23 ms of import time, paid only when this runs
    from ..io import readers   # optional formats live with their parsers
    nav = [resolve_input(base, f, "inputs.gnss.nav") for f in g.nav_files]
    fixes, rep = readers.load_gnss(path, g, nav_files=nav)
    rep.log()
    reports["gnss"] = rep.to_dict()
    return fixes, True


def load_raw_gnss(cfg: RunConfig, config_path: str | Path):
    """The raw GNSS measurements of a run.yaml: ``inputs.gnss_raw``, or ``inputs.gnss`` when it has a raw format
    (``ubx_raw``, ``rinex``): a :class:`~skinav_graph.io.raw_gnss.RawGnss` (observations, constellation,
    single-point solution, report), or None without raw measurements. Paths are relative to run.yaml; a file
    read for fixes and for raw rows is decoded once."""
    return _read_gnss_raw(cfg, Path(config_path).resolve().parent, {})


def _read_gnss_raw(cfg: RunConfig, base: Path, reports: dict):
    raw_in = cfg.inputs.gnss_raw
    key = "inputs.gnss_raw"
    if raw_in is None:
        if cfg.inputs.gnss.format not in ("ubx_raw", "rinex"):
            return None
        raw_in, key = cfg.inputs.gnss, "inputs.gnss"
    path = resolve_input(base, raw_in.file, f"{key}.file")
    nav = [resolve_input(base, f, f"{key}.nav") for f in raw_in.nav_files]
    # lazy import: +23 ms of import time, paid only when this runs
    from ..io import readers
    raw = readers.read_raw_gnss(path, raw_in, nav_files=nav, key_path=key)
    reports["gnss_raw"] = {"file": raw.report.file, "records": raw.report.rows_decoded, "used": raw.report.rows_kept,
                           "skipped": dict(raw.report.dropped), "ignored": {},
                           "notes": [f"{raw.report.epochs} epochs; no ephemeris for "
                                     f"{', '.join(raw.report.sats_without_ephemeris) or 'none'}"]}
    return raw


def _read_sensor(kind: str, cfg_input, base: Path, rate_hz: float | None):
    """(samples, times are absolute GPST)."""
    path = resolve_input(base, cfg_input.file, f"inputs.{kind}.file")
    if cfg_input.format == "native":
        return (native.read_imu(path) if kind == "imu" else native.read_mag(path)), False
    # lazy import: +23 ms of import time, paid only when this runs
    from ..io import readers
    samples, timing = readers.load_sensor_csv(kind, path, cfg_input.mapping, key_path=f"inputs.{kind}.mapping",
                                              rate_hz=rate_hz)
    return samples, timing.absolute


def input_paths(cfg: RunConfig, config_path: str | Path) -> list[Path]:
    """run.yaml and every file its ``inputs`` name (resolved; missing ones too): what no output may replace."""
    base = Path(config_path).resolve().parent
    paths = [Path(config_path).resolve()]
    for kind in ("imu", "gnss", "gnss_raw", "mag", "reference", "gates"):
        s = getattr(cfg.inputs, kind)
        if s is not None:
            for name in (s.file,) + (s.nav_files if kind in ("gnss", "gnss_raw") else ()):
                p = Path(name).expanduser()
                paths.append((p if p.is_absolute() else base / p).resolve())
    return paths


def origin_fix(gnss) -> int:
    """The fix that sets the default n-frame origin: the first one within 1 km of the median of the first minute
    of fixes (a gross first fix — a cold start, a multipath spike — must not put the origin hundreds of km away)."""
    first = slice(0, min(len(gnss), 60))
    lat = np.median(gnss.lat_deg[first])
    lon = np.median(gnss.lon_deg[first])
    dist_m = np.hypot((gnss.lat_deg - lat) * 111_000.0, (gnss.lon_deg - lon) * 111_000.0 * np.cos(np.radians(lat)))
    near = np.flatnonzero(dist_m < 1000.0)
    return int(near[0]) if near.size else 0


def load_run(cfg: RunConfig, config_path: str | Path) -> Run:
    """Build the Run that ``cfg`` (read from ``config_path``) describes."""
    base = Path(config_path).resolve().parent
    reports: dict = {}
    gnss, gnss_abs = _read_gnss(cfg, base, reports)
    raw = _read_gnss_raw(cfg, base, reports)
    rate = cfg.sensors.imu.rate_hz        # only what the user set: counters need the true packet rate
    imu, imu_abs = _read_sensor("imu", cfg.inputs.imu, base, rate)
    mag = None
    mag_abs = False
    if cfg.inputs.mag is not None:
        mag, mag_abs = _read_sensor("mag", cfg.inputs.mag, base, rate)
    metadata = dict(cfg.metadata or {})
    coarse = searches(cfg.model.time_offset, metadata)
    # a device-relative IMU (no valid UTC) beside absolute GNSS: placed at the first fix and aligned by its motion
    relative = {}
    for kind, fmt, absolute in (("imu", cfg.inputs.imu.format, imu_abs),
                                ("mag", cfg.inputs.mag.format if cfg.inputs.mag else None, mag_abs)):
        if fmt == "csv" and not absolute and gnss_abs:
            if not coarse:
                raise ConfigError("the times of this file are relative to the recording (a device counter, no "
                                  "valid UTC) while the GNSS times are absolute: declare the absolute time of its "
                                  "first row with epoch (e.g. epoch: 2026-12-13T10:15:00), or let the clocks be "
                                  "aligned from the motion (model.time_offset.coarse.search)",
                                  key_path=f"inputs.{kind}.mapping.epoch")
            relative[kind] = True

    epoch = cfg.epoch_gpst_unix_s
    if epoch is None and imu_abs:
        epoch = float(math.floor(imu.t_s[0]))
    if epoch is None and relative and gnss_abs and not any(
            f == "native" for f in (cfg.inputs.imu.format, cfg.inputs.mag.format if cfg.inputs.mag else None)):
        epoch = float(math.floor(gnss.t_s[0]))
    if (gnss_abs or imu_abs or mag_abs) and epoch is None:
        raise ConfigError("needed when native files (run clock) are mixed with absolute-time formats",
                          key_path="epoch_gpst_unix_s")
    shift = lambda absolute, off: (-epoch if absolute else 0.0) + off
    first_fix = float(gnss.t_s[0]) - epoch if gnss_abs else float(gnss.t_s[0])
    # the relative files start at the first fix; a relative magnetometer beside a relative IMU keeps its place on
    # the IMU's clock (one device)
    placed = first_fix - float(imu.t_s[0]) if relative.get("imu") else None
    at_first_fix = lambda s, kind: ((placed if placed is not None else first_fix - float(s.t_s[0]))
                                    if relative.get(kind) else 0.0)
    imu = imu.shifted(shift(imu_abs, cfg.inputs.imu.time_offset_s) + at_first_fix(imu, "imu"))
    gnss = gnss.shifted(shift(gnss_abs, cfg.inputs.gnss.time_offset_s))
    if mag is not None:
        mag = mag.shifted(shift(mag_abs, cfg.inputs.mag.time_offset_s) + at_first_fix(mag, "mag"))

    keep = gnss.quality <= cfg.inputs.gnss.min_quality
    if not keep.any():
        raise ConfigError(f"no GNSS fix has quality <= {cfg.inputs.gnss.min_quality}", key_path="inputs.gnss.min_quality")
    gnss = gnss.select(keep)
    if coarse:
        # the clocks are aligned by the motion when the run is prepared (skinav_graph.problem.clock_alignment):
        # the records need not overlap yet; the search range is fixed here, where the stamps' origin is known
        metadata[SEARCH_KEY] = list(default_search(cfg.model.time_offset.coarse, (float(imu.t_s[0]), float(imu.t_s[-1])),
                                                   (float(gnss.t_s[0]), float(gnss.t_s[-1])), bool(relative)))
    else:
        gnss = gnss.select(overlapping(gnss, imu, base / cfg.inputs.gnss.file))

    if cfg.origin is not None:
        frame = LocalFrame(cfg.origin.lat_deg, cfg.origin.lon_deg, cfg.origin.height_m)
    else:
        k = origin_fix(gnss)
        frame = LocalFrame(float(gnss.lat_deg[k]), float(gnss.lon_deg[k]), float(gnss.height_m[k]))

    reference = reference_points = gates = None
    if cfg.inputs.reference is not None:
        r = cfg.inputs.reference
        path = resolve_input(base, r.file, "inputs.reference.file")
        if r.format == "rtklib_pos":
            # lazy import: +23 ms of import time, paid only when this runs
            from ..io import readers
            points, rep = readers.load_reference_pos(path, r.options)
            rep.log()
            reports["reference"] = rep.to_dict()
            if epoch is None:
                raise ConfigError("needed for a reference .pos (absolute GPS times) when the other files are on the "
                                  "run clock", key_path="epoch_gpst_unix_s")
            good = points.quality <= r.min_quality
            if not good.any():
                raise ConfigError(f"no reference position has quality <= {r.min_quality}",
                                  key_path="inputs.reference.min_quality")
            reference_points = points.select(good).shifted(-epoch + r.time_offset_s)
        elif r.format == "csv":
            # lazy import: +18 ms of import time, paid only when this runs
            from ..io.csv_trajectory import load_reference_csv, reference_mapping_from_config
            reference, timing = load_reference_csv(path, reference_mapping_from_config(
                r.mapping, "inputs.reference.mapping"), frame)
            if timing.absolute and epoch is None:
                raise ConfigError("needed for a reference with absolute times when the other files are on the run "
                                  "clock", key_path="epoch_gpst_unix_s")
            reference = reference.shifted((-epoch if timing.absolute else 0.0) + r.time_offset_s)
        else:
            reference = native.read_trajectory(path).shifted(r.time_offset_s)
    if cfg.inputs.gates is not None:
        gates = native.read_gates(resolve_input(base, cfg.inputs.gates.file, "inputs.gates.file"))

    date = cfg.run_date()
    if date is None and epoch is not None:
        date = (_GPST_UNIX_EPOCH + _dt.timedelta(seconds=epoch)).date()
    calib = None
    if cfg.mag_calibration is not None:
        calib = MagCalibration(np.array(cfg.mag_calibration.hard_iron_uT), np.array(cfg.mag_calibration.soft_iron))
    for k in ("imu", "mag", "gnss"):
        metadata.setdefault(f"{k}_profile", getattr(cfg.sensors, k).profile)
    if reports:
        metadata[READ_REPORTS_KEY] = reports
    timing = cfg.inputs.imu.timing
    imu_timing = timing_of(imu.t_s, cfg.sensors.imu.model().rate_hz, gap_factor=timing.gap_factor,
                           rate_tolerance=timing.rate_tolerance)
    return Run(
        name=cfg.name, frame=frame, imu=imu, gnss=gnss, imu_timing=imu_timing,
        imu_model=cfg.sensors.imu.model(), gnss_model=cfg.sensors.gnss.model(),
        mag=mag, mag_model=cfg.sensors.mag.model() if mag is not None else None, mag_calibration=calib,
        lever_arm_b_m=np.array(cfg.mounting.lever_arm_b_m), R_body_imu=cfg.mounting.rotation(),
        reference=reference, reference_points=reference_points, gates=gates, motion_start_s=cfg.motion.start_s,
        motion_end_s=cfg.motion.end_s,
        date=date, epoch_gpst_unix_s=epoch, metadata=metadata,
        gnss_raw=None if raw is None else raw.observations, gnss_nav=None if raw is None else raw.constellation)


# ---- writing -------------------------------------------------------------------------------------------------
def run_config_mapping(run: Run, *, solve: dict | None = None, output_dir: str = "out",
                       evaluation: dict | None = None) -> dict:
    """The run.yaml content of a native folder holding ``run`` (files named as :func:`write_run_folder` writes)."""
    profiles = run.metadata.get("profiles", {}) if isinstance(run.metadata.get("profiles"), dict) else {}
    profiles = {k: run.metadata.get(f"{k}_profile") or profiles.get(k) for k in ("imu", "mag", "gnss")}
    profiles = {k: v for k, v in profiles.items() if v}
    inputs = {"imu": {"file": "imu.csv", "format": "native"}, "gnss": {"file": "gnss.csv", "format": "native"}}
    if run.mag is not None:
        inputs["mag"] = {"file": "mag.csv", "format": "native"}
    if run.reference is not None:
        inputs["reference"] = {"file": "reference.csv"}
    if run.gates is not None:
        inputs["gates"] = {"file": "gates.csv"}
    if run.gnss_raw is not None:
        inputs["gnss_raw"] = {"file": RAW_OBS_FILE, "format": "rinex", "nav": [RAW_NAV_FILE]}
    sens = {"imu": {"profile": profiles.get("imu", "mti_class"), **sensors.imu_model_to_units(run.imu_model)},
            "gnss": {"profile": profiles.get("gnss", "l1_float"), **sensors.plain_model_to_units(run.gnss_model)}}
    if run.mag_model is not None:
        sens["mag"] = {"profile": profiles.get("mag", "mti_mag"), **sensors.plain_model_to_units(run.mag_model)}
    data = {
        "name": run.name,
        "date": run.date.isoformat() if run.date is not None else None,
        "origin": {"lat_deg": run.frame.lat0_deg, "lon_deg": run.frame.lon0_deg, "height_m": run.frame.h0_m},
        "epoch_gpst_unix_s": run.epoch_gpst_unix_s,
        "inputs": inputs,
        "mounting": {"lever_arm_b_m": run.lever_arm_b_m.tolist(), "R_body_imu": run.R_body_imu.tolist()},
        "sensors": sens,
        "motion": {"start_s": run.motion_start_s, "end_s": run.motion_end_s},
        "scenario": {"outages": [{"start_s": w.start_s, "duration_s": w.duration_s, "relative_to": "run_start"}
                                 for w in run.outages]},
        "output": {"dir": output_dir},
    }
    if evaluation:
        data["evaluation"] = evaluation
    if run.mag_calibration is not None:
        data["mag_calibration"] = {"hard_iron_uT": run.mag_calibration.hard_iron_uT.tolist(),
                                   "soft_iron": run.mag_calibration.soft_iron.tolist()}
    if solve:
        data["solve"] = solve
    meta = {k: v for k, v in run.metadata.items()
            if k not in ("profiles", READ_REPORTS_KEY) and not k.endswith("_profile")}
    if run.gnss_raw is not None:     # the RINEX pair beside the fixes (what write_run_folder writes)
        meta["raw_gnss"] = {**dict(meta.get("raw_gnss") or {}), "files": {"obs": RAW_OBS_FILE, "nav": RAW_NAV_FILE}}
    if meta:
        data["metadata"] = _plain(meta)
    return data


def _plain(x):
    """YAML-safe plain data (numpy scalars and arrays to Python)."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, (_dt.date, _dt.datetime)):
        return x.isoformat()
    return x


def write_run_folder(folder: str | Path, run: Run, *, solve: dict | None = None, header: str = "",
                     evaluation: dict | None = None, command: str = "simulate") -> Path:
    """Write ``run`` as a native run folder (whole or not at all). Returns the path of its run.yaml.

    Withheld fixes are written back with the kept ones; the outage windows in run.yaml withhold them again.
    """
    gnss = run.gnss if run.gnss_withheld is None else run.gnss.merged(run.gnss_withheld)
    if evaluation is None and run.metadata.get("simulator"):
        evaluation = {"boresight": False}   # the simulated truth is in the solvers' body frame by construction
    mapping = run_config_mapping(run, solve=solve, evaluation=evaluation)
    config_from_dict(mapping)        # what we write must load: fail before anything is on disk
    folder = Path(folder)
    stray = (run.metadata.get("file_faults") or {}).get("imu_stray_stamp")   # skinav_graph.sim.faults.StrayStamp
    imu_stamps = None
    if stray:
        imu_stamps = np.array(run.imu.t_s)
        imu_stamps[stray["index"]] = stray["stamp_s"]
    with staged_directory(folder, command=command) as stage:
        (stage / "imu.csv").write_text(native.format_imu(run.imu, imu_stamps), encoding="utf-8")
        (stage / "gnss.csv").write_text(native.format_gnss(gnss), encoding="utf-8")
        if run.mag is not None:
            (stage / "mag.csv").write_text(native.format_mag(run.mag), encoding="utf-8")
        if run.reference is not None:
            (stage / "reference.csv").write_text(native.format_trajectory(run.reference, ("skinav_graph reference trajectory v1",)), encoding="utf-8")
        if run.gates is not None:
            (stage / "gates.csv").write_text(native.format_gates(run.gates), encoding="utf-8")
        if run.gnss_raw is not None:
            _write_raw_gnss(stage, run)
        (stage / "run.yaml").write_text(header + dump_yaml(mapping), encoding="utf-8")
    return folder / "run.yaml"


RAW_OBS_FILE, RAW_NAV_FILE = "gnss_raw.obs", "gnss_raw.nav"


def _write_raw_gnss(stage: Path, run: Run) -> None:
    """The raw measurements as a RINEX 3.04 observation file and their broadcast ephemerides as a navigation file
    (a simulated run's: the moved walk constellation, its header saying so)."""
    # lazy import: pyrtklib5's writer, paid only by runs with raw GNSS (the simulator is not imported: the moved
    # constellation's header comments come with the run's metadata)
    from ..io.rinex_write import format_rinex_obs, write_rinex_nav
    moved = ((run.metadata.get("faults") or {}).get("sky") or {}).get("constellation") or {}
    comments = tuple(moved.get("nav_comments", ()))
    text = format_rinex_obs(run.gnss_raw, marker=run.name[:60], approx_ecef_m=run.frame.ecef0_m,
                            comments=("SIMULATED by skinav_graph",) if run.metadata.get("simulator") else ())
    (stage / RAW_OBS_FILE).write_text(text, encoding="ascii")
    date = text.splitlines()[1][40:55]               # the observation file's own date: the first epoch's
    write_rinex_nav(stage / RAW_NAV_FILE, run.gnss_nav.nav, comments, date=date)


__all__ = ["load_run", "input_paths", "write_run_folder", "run_config_mapping", "gpst_unix_from_calendar"]
