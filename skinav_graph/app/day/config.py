"""``day.yaml``: a training day to split into runs, solve and index (typed settings)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ...core.errors import ConfigError
from ...io.gpx import GpxOptions
from ...core.settings import from_mapping, setting
from .segments import SegmentSettings

SOLUTION_FORMATS = ("csv", "parquet")


@dataclass(frozen=True)
class DayRuns:
    pad_before_s: float = setting(60.0, unit="s", range=(0.0, 600.0),
                                  doc="each run folder starts this long before the push-off (the standing at the "
                                      "start gives the solvers their static alignment), never before the previous "
                                      "run's end")
    pad_after_s: float = setting(10.0, unit="s", range=(0.0, 600.0),
                                 doc="... and ends this long after the stop")
    solve: bool = setting(True, doc="solve every run (false: only cut the run folders and index them from GNSS)")


@dataclass(frozen=True)
class DayOutput:
    dir: str = setting("day_out", doc="output folder, relative to day.yaml (overridden by --out)")
    solution_format: str = setting("csv", choices=SOLUTION_FORMATS,
                                   doc="solution files of each run: csv (readable) or parquet (columnar, compact)")
    report: bool = setting(False, doc="write each run's HTML/Markdown report (seconds a run)")


@dataclass(frozen=True)
class DayConfig:
    name: str = setting(doc="name of the day, used in the index")
    recording: str | None = setting(None, doc="run.yaml describing the whole recording (IMU, GNSS, magnetometer "
                                              "files of the day), relative to day.yaml")
    track: str | None = setting(None, doc="instead: a GPX track (phone app, GNSS only), indexed without solving")
    track_options: GpxOptions = setting(default_factory=GpxOptions, doc="how the GPX track is read")
    gates: str | None = setting(None, doc="gates CSV (n frame of the recording's origin) for the run time between "
                                          "gates; default: the recording's inputs.gates")
    segmentation: SegmentSettings = setting(default_factory=SegmentSettings, doc="how runs are found")
    use_imu_activity: bool = setting(True, doc="with an IMU: standing also needs a quiet IMU")
    runs: DayRuns = setting(default_factory=DayRuns, doc="the run folders")
    solvers: tuple[str, ...] = setting(("graph_batch",), doc="solvers of every run (first: the one indexed)")
    solve: dict | None = setting(None, doc="solver settings sections (ekf:, graph:) as in run.yaml solve:")
    workers: int = setting(0, range=(0, 256), doc="parallel local worker processes; 0 = one per core")
    scheduler: str | None = setting(None, doc="Dask scheduler address (tcp://host:port) to solve on a cluster")
    output: DayOutput = setting(default_factory=DayOutput, doc="outputs")


def load_day(path: str | Path) -> DayConfig:
    # lazy import: +86 ms of import time, paid only when this runs
    from ..config import SOLVER_NAMES, yaml_mapping
    path = Path(path)
    cfg = from_mapping(DayConfig, yaml_mapping(path, "the day file"), file=str(path))
    if (cfg.recording is None) == (cfg.track is None):
        raise ConfigError("give either recording (a run.yaml of the day) or track (a GPX file)", file=str(path))
    for i, s in enumerate(cfg.solvers):
        if s not in SOLVER_NAMES:
            raise ConfigError(f"unknown solver {s!r}; known: {', '.join(SOLVER_NAMES)}", key_path=f"solvers[{i}]",
                              file=str(path))
    if not cfg.solvers:
        raise ConfigError("at least one solver is needed", key_path="solvers", file=str(path))
    return cfg


__all__ = ["DayConfig", "DayRuns", "DayOutput", "load_day", "SOLUTION_FORMATS"]
