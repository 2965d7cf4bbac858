"""``run.yaml``: the configuration of one run, as typed frozen settings.

The file names the input files and their formats, the sensor error models (a named profile plus overrides in
datasheet units), the mounting (lever arm, IMU rotation), the scenario (GNSS outage windows, magnetometer on or
off), the solvers and their settings, and the outputs. :func:`load_config` rejects unknown keys with the key path
and the closest valid key; :func:`resolved_yaml` writes the configuration as resolved (profiles expanded) beside
the outputs of every command.
"""
from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..sensors import profiles as sensors
from ..sensors.settings import Sensors, merged_profile
from ..core.errors import ConfigError
from ..evaluate.turns import TurnSettings
from ..io.export_settings import ExportSettings
from ..io.timesys import parse_date
from ..problem.settings import ModelSettings
from ..core.settings import from_mapping, setting, to_mapping
from ..solvers.registry import SOLVER_NAMES
from ..nav.rotations import R_from_euler

DEFAULT_SOLVERS = ("graph_batch",)
GNSS_FORMATS = ("native", "rtklib_pos", "nmea", "ubx", "csv", "ubx_raw", "rinex")
RAW_GNSS_FORMATS = ("ubx_raw", "rinex")
SENSOR_FORMATS = ("native", "csv")


# ---- inputs --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class GnssInput:
    file: str = setting(doc="GNSS solution file, relative to run.yaml (raw formats: the u-blox log or the RINEX "
                            "observation file)")
    format: str = setting("native", doc="file format", choices=GNSS_FORMATS)
    time_system: str | None = setting(None, doc="override the time system the file states (gpst, utc, gpst_unix, unix_utc)",
                                      choices=("gpst", "utc", "gpst_unix", "unix_utc"))
    time_offset_s: float = setting(0.0, doc="added to every time stamp of this file", unit="s")
    min_quality: int = setting(6, doc="drop fixes whose RTKLIB quality flag is worse (larger) than this",
                               range=(1, 6))
    date: _dt.date | str | None = setting(None, doc="UTC date (YYYY-MM-DD) for NMEA logs without RMC sentences")
    options: dict | None = setting(None, doc="options of the format's reader (see the readers section)")
    mapping: dict | None = setting(None, doc="column mapping and units for format csv (see the readers section)")
    nav: tuple[str, ...] | str | None = setting(None, doc="RINEX navigation file(s), relative to run.yaml: "
                                                          "required by format rinex, optional for ubx_raw (besides "
                                                          "the log's own RXM-SFRBX ephemerides)")

    @property
    def nav_files(self) -> tuple[str, ...]:
        return () if self.nav is None else (self.nav,) if isinstance(self.nav, str) else tuple(self.nav)


@dataclass(frozen=True)
class GnssRawInput:
    file: str = setting(doc="the u-blox log (format ubx_raw: RXM-RAWX + RXM-SFRBX) or the RINEX 3 observation file "
                            "(format rinex), relative to run.yaml")
    format: str = setting("ubx_raw", doc="file format", choices=RAW_GNSS_FORMATS)
    nav: tuple[str, ...] | str | None = setting(None, doc="RINEX navigation file(s), relative to run.yaml: "
                                                          "required by format rinex, optional for ubx_raw (besides "
                                                          "the log's own RXM-SFRBX ephemerides)")
    options: dict | None = setting(None, doc="options of the raw reader (systems, signals, elevation masks: see "
                                             "the readers section)")

    @property
    def nav_files(self) -> tuple[str, ...]:
        return () if self.nav is None else (self.nav,) if isinstance(self.nav, str) else tuple(self.nav)


@dataclass(frozen=True)
class SensorInput:
    file: str = setting(doc="data file, relative to run.yaml")
    format: str = setting("native", doc="file format", choices=SENSOR_FORMATS)
    mapping: dict | str | None = setting(None, doc="column mapping and units for format csv: a preset name or a "
                                                   "mapping (see the readers section)")
    time_offset_s: float = setting(0.0, doc="added to every time stamp of this file", unit="s")


@dataclass(frozen=True)
class ImuTimingSettings:
    gap_factor: float = setting(1.5, doc="an interval longer than this many nominal intervals (1 / "
                                         "sensors.imu.rate_hz) is a gap: samples were lost", range=(1.0, None),
                                open_low=True)
    rate_tolerance: float = setting(0.02, doc="relative difference between the measured and the configured IMU "
                                              "rate that is reported as a rate mismatch", range=(0.0, 1.0),
                                    open_low=True)


@dataclass(frozen=True)
class ImuInput(SensorInput):
    timing: ImuTimingSettings = setting(default_factory=ImuTimingSettings,
                                        doc="IMU timing-fault detection (gaps, rate mismatch)")


@dataclass(frozen=True)
class FileInput:
    file: str = setting(doc="data file, relative to run.yaml")


@dataclass(frozen=True)
class ReferenceInput(FileInput):
    format: str = setting("native", doc="file format: native (n-frame trajectory CSV), csv (column mapping), or "
                                        "rtklib_pos (a reference receiver's antenna positions, without attitude: "
                                        "positions are scored over the motion part, its sigmas are not used)",
                          choices=("native", "csv", "rtklib_pos"))
    mapping: dict | None = setting(None, doc="column mapping and units for format csv (see the readers section)")
    options: dict | None = setting(None, doc="options of the rtklib_pos reader (time_system, geoid_separation_m; "
                                             "as inputs.gnss.options)")
    min_quality: int = setting(6, doc="rtklib_pos: only positions of this RTKLIB quality flag or better (1: the "
                                      "RTK-fixed ones) are the reference", range=(1, 6))
    time_offset_s: float = setting(0.0, doc="added to every time stamp of this file", unit="s")


@dataclass(frozen=True)
class Inputs:
    imu: ImuInput = setting(doc="IMU samples (specific force, angular rate) in the sensor axes")
    gnss: GnssInput = setting(doc="post-processed GNSS positions and velocities (formats ubx_raw and rinex: the "
                                  "single-point fixes of raw measurements, which then also serve as gnss_raw)")
    gnss_raw: GnssRawInput | None = setting(None, doc="raw GNSS measurements (pseudorange, Doppler, carrier) for "
                                                      "the tightly coupled models (model.gnss.coupling); the same "
                                                      "u-blox log can be inputs.gnss with format ubx (its NAV-PVT)")
    mag: SensorInput | None = setting(None, doc="magnetometer samples in the sensor axes")
    reference: ReferenceInput | None = setting(None, doc="reference trajectory for evaluation (native trajectory "
                                                         "CSV, any CSV with a column mapping, or the antenna "
                                                         "positions of an RTKLIB .pos)")
    gates: FileInput | None = setting(None, doc="gate positions (native gates CSV)")


# ---- physical setup ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Origin:
    lat_deg: float = setting(doc="geodetic latitude of the n-frame origin", unit="deg", range=(-89, 89))
    lon_deg: float = setting(doc="longitude of the n-frame origin", unit="deg", range=(-180, 360))
    height_m: float = setting(doc="ellipsoidal height of the n-frame origin", unit="m", range=(-500, 9000))


@dataclass(frozen=True)
class Mounting:
    lever_arm_b_m: tuple[float, float, float] = setting((0.0, 0.0, 0.0), unit="m",
                                                        doc="GNSS antenna relative to the IMU, body axes (fwd, right, down)")
    imu_to_body_rpy_deg: tuple[float, float, float] = setting(
        (0.0, 0.0, 0.0), unit="deg", doc="rotation of the IMU axes into the body frame as roll, pitch, yaw "
                                         "(R_body_imu = Rz(yaw) Ry(pitch) Rx(roll)); ignored when R_body_imu is given")
    R_body_imu: tuple[tuple[float, float, float], ...] | None = setting(
        None, doc="3x3 rotation matrix with x_body = R_body_imu @ x_imu (rows)")

    def rotation(self) -> np.ndarray:
        if self.R_body_imu is not None:
            R = np.array(self.R_body_imu, float)
            if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0:
                raise ConfigError("expected a proper 3x3 rotation matrix (orthonormal rows, det +1)",
                                  key_path="mounting.R_body_imu")
            if np.allclose(R @ R.T, np.eye(3), atol=1e-12):
                return R
            # re-orthonormalise the few-decimal matrices people copy from configs
            u, _, vt = np.linalg.svd(R)
            return u @ vt
        return R_from_euler(np.radians(self.imu_to_body_rpy_deg))


@dataclass(frozen=True)
class MagCalibrationSettings:
    hard_iron_uT: tuple[float, float, float] = setting((0.0, 0.0, 0.0), unit="µT", doc="hard-iron offset (raw axes)")
    soft_iron: tuple[tuple[float, float, float], ...] = setting(
        ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)), doc="soft-iron matrix: calibrated = soft_iron @ (raw - hard_iron)")


# ---- scenario, solve, evaluation, output ---------------------------------------------------------------------
@dataclass(frozen=True)
class Outage:
    start_s: float = setting(doc="start of the outage window: seconds after the start of motion, after run time 0, "
                                 "or absolute GPS time (seconds since 1970 on the GPS scale)", unit="s")
    duration_s: float = setting(doc="length of the outage window", unit="s", range=(0, 3600), open_low=True)
    relative_to: str = setting("motion_start", doc="what start_s counts from",
                               choices=("motion_start", "run_start", "gpst"))


@dataclass(frozen=True)
class Scenario:
    outages: tuple[Outage, ...] = setting((), doc="simulated GNSS outages: fixes inside are withheld from the "
                                                  "solvers and kept for evaluation")
    use_magnetometer: bool = setting(True, doc="switch the magnetometer off to solve without it")
    outage_raw_satellites: int | None = setting(None, range=(0, 64),
                                                doc="raw GNSS inside the outages: only this many satellites of highest "
                                                    "elevation keep their raw measurements (a masked sky); null: all")


@dataclass(frozen=True)
class Motion:
    start_s: float | None = setting(None, doc="end of the static phase on the run clock (default: detected)", unit="s")
    end_s: float | None = setting(None, doc="final stop on the run clock (default: detected)", unit="s")


@dataclass(frozen=True)
class Evaluation:
    boresight: bool = setting(True, doc="estimate one constant rotation between reference and solution body frames "
                                        "(the paper's Eq. 5; simulated runs switch it off: their frames coincide by "
                                        "construction, and an estimate would absorb constant attitude errors)")
    time_offset: bool = setting(False, doc="estimate a constant time offset between reference and solution")
    max_time_offset_s: float = setting(0.2, doc="search range of the time-offset estimate", unit="s", range=(0.0, 10.0),
                                       open_low=True)
    interpolation: str = setting("cubic", doc="interpolation of the reference to the solution times",
                                 choices=("cubic", "linear"))
    points_max_quality: int = setting(1, doc="without a reference trajectory: score positions on the withheld GNSS "
                                             "fixes of at least this quality (RTKLIB flag, 1 = fixed)", range=(1, 6))
    turns: TurnSettings = setting(default_factory=TurnSettings, doc="turn and sector analysis for the report and "
                                                                    "course.json (skinav_graph.evaluate.turns)")


@dataclass(frozen=True)
class Output:
    dir: str = setting("out", doc="output folder, relative to run.yaml (overridden by --out)")
    rerun: str | None = setting(None, doc="write an offline Rerun recording (.rrd) here, relative to the output folder")
    report: bool = setting(True, doc="write the HTML and Markdown report")
    export: ExportSettings | None = setting(None, doc="exports of the final trajectory for coaches and mapping "
                                                      "tools (trajectory CSV, GPX, KML); null = none")
    solution_format: str = setting("csv", choices=("csv", "parquet"),
                                   doc="solution files: csv (readable, output precision) or parquet (columnar "
                                       "binary, exact float64, ~5x smaller: long recordings)")


@dataclass(frozen=True)
class Solve:
    solvers: tuple[str, ...] = setting(DEFAULT_SOLVERS, doc="solvers to run, in order", choices=SOLVER_NAMES)
    ekf: dict | None = setting(None, doc="settings only the EKF + RTS smoother has (see its section); the models "
                                         "both solvers share are under model:")
    graph: dict | None = setting(None, doc="settings only the factor-graph solvers have (see their section)")


@dataclass(frozen=True)
class RunConfig:
    name: str = setting(doc="run name, used in reports")
    inputs: Inputs = setting(doc="input files")
    date: _dt.date | str | None = setting(None, doc="date of the run, YYYY-MM-DD (magnetic reference field); default "
                                                    "from the data")
    origin: Origin | None = setting(None, doc="n-frame origin; default: the first GNSS fix")
    epoch_gpst_unix_s: float | None = setting(None, doc="absolute GPS time (seconds since 1970 on the GPS scale) of "
                                                        "run time 0; default: the first IMU time stamp")
    mounting: Mounting = setting(default_factory=Mounting, doc="lever arm and IMU mounting rotation")
    mag_calibration: MagCalibrationSettings | None = setting(None, doc="hard/soft-iron calibration of the magnetometer")
    sensors: Sensors = setting(default_factory=Sensors, doc="what the sensors are: error profiles in datasheet "
                               "units (the simulator draws from the same)")
    model: ModelSettings = setting(default_factory=ModelSettings, doc="how every solver models the sensors and "
                                   "measurements (shared by ekf_rts and the graph solvers), static detection and "
                                   "alignment")
    motion: Motion = setting(default_factory=Motion, doc="the motion part of the run")
    scenario: Scenario = setting(default_factory=Scenario, doc="outages and magnetometer switch")
    solve: Solve = setting(default_factory=Solve, doc="solvers")
    evaluation: Evaluation = setting(default_factory=Evaluation, doc="evaluation against the reference")
    output: Output = setting(default_factory=Output, doc="outputs")
    metadata: dict | None = setting(None, doc="free-form information carried into the outputs (scenario, seed, ...)")

    def run_date(self) -> _dt.date | None:
        if self.date is None:
            return None
        return parse_date(self.date, "date")


# libyaml's parser and emitter when PyYAML has them (5-10x faster; the same objects and text)
_SafeLoader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def _yaml_load(path: Path) -> Any:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError("configuration file not found", file=path) from None
    except OSError as err:
        raise ConfigError(f"cannot read: {err.strerror}", file=path) from None
    try:
        return yaml.load(text, Loader=_SafeLoader)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(err, "problem", None) or str(err)
        raise ConfigError(f"not valid YAML{where}: {problem}", file=path) from None


def yaml_mapping(path: Path, what: str) -> dict:
    """The top-level mapping of a YAML settings file (``what`` names the kind of file in the message)."""
    data = _yaml_load(path)
    if not isinstance(data, dict):
        raise ConfigError(f"expected a mapping at the top level of {what}", file=path)
    return data


def load_config(path: str | Path) -> RunConfig:
    """Read and validate ``run.yaml``."""
    path = Path(path)
    cfg = from_mapping(RunConfig, yaml_mapping(path, "run.yaml"), file=str(path))
    _check(cfg, path)
    return cfg


def config_from_dict(data: dict, file: str | None = None) -> RunConfig:
    cfg = from_mapping(RunConfig, data, file=file)
    _check(cfg, Path(file) if file else None)
    return cfg


def _check(cfg: RunConfig, path: Path | None) -> None:
    """Cross-field checks that the field declarations cannot express."""
    f = None if path is None else str(path)
    try:
        if cfg.date is not None:
            parse_date(cfg.date, "date")
        cfg.mounting.rotation()
        if cfg.mag_calibration is not None:
            S = np.array(cfg.mag_calibration.soft_iron, float)
            if S.shape != (3, 3) or abs(np.linalg.det(S)) < 1e-6:
                raise ConfigError("expected an invertible 3x3 matrix", key_path="mag_calibration.soft_iron")
        if len(set(cfg.solve.solvers)) != len(cfg.solve.solvers):
            raise ConfigError("a solver is listed twice", key_path="solve.solvers")
        if not cfg.solve.solvers:
            raise ConfigError("at least one solver is needed", key_path="solve.solvers")
        for inp in ("imu", "mag", "gnss", "reference"):
            s = getattr(cfg.inputs, inp)
            if s is not None and s.format == "csv" and s.mapping is None:
                raise ConfigError("format csv needs a column mapping", key_path=f"inputs.{inp}.mapping")
            if s is not None and s.format != "csv" and getattr(s, "mapping", None) is not None:
                raise ConfigError(f"a column mapping is only read for format csv, not {s.format}",
                                  key_path=f"inputs.{inp}.mapping")
        g = cfg.inputs.gnss
        if g.nav is not None and g.format not in RAW_GNSS_FORMATS:
            raise ConfigError(f"navigation files are read by the raw formats ({', '.join(RAW_GNSS_FORMATS)}), not "
                              f"by {g.format}", key_path="inputs.gnss.nav")
        if g.format == "rinex" and not g.nav_files:
            raise ConfigError("format rinex needs the RINEX navigation file(s) of the observations",
                              key_path="inputs.gnss.nav")
        r = cfg.inputs.gnss_raw
        if r is not None and r.format == "rinex" and not r.nav_files:
            raise ConfigError("format rinex needs the RINEX navigation file(s) of the observations",
                              key_path="inputs.gnss_raw.nav")
        cfg.sensors.imu.model()
        cfg.sensors.mag.model()
        cfg.sensors.gnss.model()
        _check_reader_options(cfg, f)
    except ConfigError as err:
        if f and not err.file:
            raise ConfigError(str(err).split(": ", 1)[1] if err.key_path else str(err), key_path=err.key_path,
                              file=f) from None
        raise


def _check_reader_options(cfg: RunConfig, file: str | None) -> None:
    """Validate the readers' option mappings at load time, so mistakes surface before any work. Each reader is
    imported only when a file has its format (native files need none of them)."""
    if cfg.inputs.gnss.format == "csv":
        if cfg.inputs.gnss.options:
            raise ConfigError("format csv takes a mapping, not options", key_path="inputs.gnss.options")
        # lazy import: +24 ms of import time, paid only when this runs
        from ..io import csv_trajectory
        csv_trajectory.gnss_mapping_from_config(cfg.inputs.gnss.mapping, "inputs.gnss.mapping", file)
    elif cfg.inputs.gnss.format != "native":
        # lazy import: +26 ms of import time, paid only when this runs
        from ..io import readers
        readers.gnss_options_from_config(cfg.inputs.gnss.format, cfg.inputs.gnss.options, file=file)
    elif cfg.inputs.gnss.options:
        raise ConfigError("the native format takes no reader options", key_path="inputs.gnss.options")
    if cfg.inputs.gnss_raw is not None:
        # lazy import: +26 ms of import time, paid only when this runs
        from ..io import readers
        readers.gnss_options_from_config(cfg.inputs.gnss_raw.format, cfg.inputs.gnss_raw.options,
                                         "inputs.gnss_raw.options", file=file)
    if cfg.inputs.reference is not None and cfg.inputs.reference.format == "csv":
        # lazy import: +24 ms of import time, paid only when this runs
        from ..io import csv_trajectory
        csv_trajectory.reference_mapping_from_config(cfg.inputs.reference.mapping, "inputs.reference.mapping", file)
    if cfg.inputs.reference is not None and cfg.inputs.reference.format == "rtklib_pos":
        # lazy import: +26 ms of import time, paid only when this runs
        from ..io import readers
        readers.gnss_options_from_config("rtklib_pos", cfg.inputs.reference.options, "inputs.reference.options",
                                         file=file)
    if cfg.inputs.reference is not None and cfg.inputs.reference.format != "rtklib_pos" \
            and cfg.inputs.reference.options:
        raise ConfigError(f"format {cfg.inputs.reference.format} takes no reader options",
                          key_path="inputs.reference.options")
    for kind in ("imu", "mag"):
        s = getattr(cfg.inputs, kind)
        if s is not None and s.format == "csv":
            # lazy import: +14 ms of import time, paid only when this runs
            from ..io import csv_imu
            fn = csv_imu.imu_mapping_from_config if kind == "imu" else csv_imu.mag_mapping_from_config
            fn(s.mapping, f"inputs.{kind}.mapping", file)


def resolved_mapping(cfg: RunConfig) -> dict:
    """The configuration as plain data, with the sensor profiles expanded into their values."""
    data = to_mapping(cfg)
    for key, settings_obj, profiles in (("imu", cfg.sensors.imu, sensors.IMU_PROFILES),
                                        ("mag", cfg.sensors.mag, sensors.MAG_PROFILES),
                                        ("gnss", cfg.sensors.gnss, sensors.GNSS_PROFILES)):
        data["sensors"][key] = {"profile": settings_obj.profile, **merged_profile(settings_obj, profiles)}
    return data


class _Dumper(getattr(yaml, "CSafeDumper", yaml.SafeDumper)):
    """Short lists of numbers in flow style ([1.0, 2.0, 3.0]), everything else in block style."""


def _represent_list(dumper: yaml.SafeDumper, data: list):
    flat = all(isinstance(v, (int, float, str, bool)) or v is None for v in data)
    nested = all(isinstance(v, list) and all(isinstance(x, (int, float)) for x in v) for v in data) and data
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=bool(flat or nested))


_Dumper.add_representer(list, _represent_list)
_Dumper.add_representer(tuple, lambda d, v: _represent_list(d, list(v)))


def dump_yaml(data: Any) -> str:
    return yaml.dump(data, Dumper=_Dumper, sort_keys=False, allow_unicode=True, width=120)


def resolved_yaml(cfg: RunConfig, extra: dict | None = None) -> str:
    """Text of ``config_resolved.yaml`` written beside every command's outputs."""
    data = resolved_mapping(cfg)
    if extra:
        data = {**data, **extra}
    return "# skinav_graph: configuration as resolved for this output\n" + dump_yaml(data)
