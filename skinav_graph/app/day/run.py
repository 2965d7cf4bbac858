"""The ``day`` command as a library call: find the runs of a day-long recording, cut one run folder per run,
solve them in parallel (local processes or Dask, :mod:`skinav_graph.app.parallel`) through the pipeline, and index
them. Orchestration, beside :mod:`skinav_graph.app.pipeline` and :mod:`skinav_graph.app.campaign`.

Memory does not grow with the recording's length: only the GNSS track (1–10 Hz) is read whole; native IMU,
magnetometer and reference files are streamed twice, once for the IMU activity per second and once to cut the
run windows (:func:`skinav_graph.io.stream.read_windows`). Sensor files in other formats are read whole by their
readers (convert a long recording to native files first when memory matters).
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..config import RunConfig, config_from_dict, dump_yaml, load_config
from ...data.samples import Gates, GnssFixes
from ...nav.earth import LocalFrame
from ...core.errors import ConfigError, SolverError
from ...io import native
from ..loader import resolve_input
from ...core.settings import to_mapping
from .config import DayConfig, load_day
from .facts import run_facts
from .segments import DESCENT, Segment, segment_track
from ...io.stream import read_windows
from ...io.stream import iter_table
from ...io.stream import _header
from ..pipeline import solve_config
from ...io.outdir import staged_directory
from ...io.outdir import check_output_dir
from . import index as index_mod
from ...io.jsonout import dumps_json
from ...io.stream import TableWriter
from ...io.gpx import read_gpx
from ...problem.clock_alignment import (METADATA_KEY, ClockAlignment, ImuTurnSignal, TurnSignalAccumulator,
                                        course_of, default_search, find_clock_alignment,
                                        gnss_acceleration, screened_fixes, searches)

DAY_BIN_S = 0.05          # the day's turn-rate bins (memory: 8 h are 576,000 bins)

Progress = Callable[[str, float, float], None]


@dataclass(frozen=True)
class DayResult:
    config: DayConfig
    segments: list[Segment]
    records: list[dict]
    out_dir: Path
    wall_s: float
    timings_s: dict = dataclasses.field(default_factory=dict)


# ---- the recording -----------------------------------------------------------------------------------------
@dataclass
class _Sensor:
    """One sensor file of the recording on the recording clock: streamed when native, else read whole."""

    kind: str                    # imu, mag or reference
    path: Path
    columns: tuple[str, ...]
    shift_s: float = 0.0         # added to the file's times to get the recording clock (before ``clock``)
    samples: dict | None = None  # whole-file samples of other formats, as native columns
    clock: ClockAlignment | None = None   # the logger's clock against GPS time, when aligned by the motion

    def recording_time(self, t_file: np.ndarray) -> np.ndarray:
        t = np.asarray(t_file, float) + self.shift_s
        return t if self.clock is None else self.clock.gps_time(t)

    def file_time(self, t_rec: float) -> float:
        return float(t_rec if self.clock is None else self.clock.stamp(t_rec)) - self.shift_s

    def aligned(self, clock: ClockAlignment) -> "_Sensor":
        if self.samples is None:
            return dataclasses.replace(self, clock=clock)
        return dataclasses.replace(self, samples={**self.samples, "t_s": clock.gps_time(self.samples["t_s"])})

    def windows(self, windows):
        if self.samples is None:
            for k, cols in read_windows(self.path, self.columns, [(self.file_time(a), self.file_time(b))
                                                                  for a, b in windows], kind=self.kind):
                cols["t_s"] = self.recording_time(cols["t_s"])
                yield k, cols
            return
        t = self.samples["t_s"]
        for k, (a, b) in enumerate(windows):
            m = (t >= a) & (t <= b)
            yield k, {c: v[m] for c, v in self.samples.items()}

    def turn_signal(self, R_body_imu: np.ndarray, lever_arm_b_m: np.ndarray, bin_s: float = DAY_BIN_S
                    ) -> ImuTurnSignal:
        """The IMU's signals on its own clock (:mod:`skinav_graph.problem.clock_alignment`), the file streamed
        once."""
        acc = TurnSignalAccumulator(bin_s, R_body_imu, lever_arm_b_m)
        f_cols = ["specific_force_x_mps2", "specific_force_y_mps2", "specific_force_z_mps2"]
        w_cols = ["angular_rate_x_radps", "angular_rate_y_radps", "angular_rate_z_radps"]
        batches = (iter_table(self.path, self.columns, kind="IMU") if self.samples is None else [self.samples])
        for batch in batches:
            acc.add(np.asarray(batch["t_s"]) + (self.shift_s if self.samples is None else 0.0),
                    np.column_stack([batch[c] for c in f_cols]), np.column_stack([batch[c] for c in w_cols]))
        return acc.result()

    def activity_per_second(self, t_end_s: float) -> np.ndarray:
        """Spread (std) of the specific-force norm in each second of the recording clock (NaN: no samples)."""
        n = int(np.ceil(t_end_s)) + 2
        s1, s2, cnt = np.zeros(n), np.zeros(n), np.zeros(n)
        cols = ["specific_force_x_mps2", "specific_force_y_mps2", "specific_force_z_mps2"]

        def add(t, f):
            b = np.clip(np.floor(t).astype(int), 0, n - 1)
            a = np.linalg.norm(f, axis=1)
            s1[:] += np.bincount(b, a, n)
            s2[:] += np.bincount(b, a * a, n)
            cnt[:] += np.bincount(b, None, n)

        if self.samples is None:
            for batch in iter_table(self.path, self.columns, kind="IMU"):
                add(self.recording_time(batch["t_s"]), np.column_stack([batch[c] for c in cols]))
        else:
            add(self.samples["t_s"], np.column_stack([self.samples[c] for c in cols]))
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = s1 / cnt
            return np.sqrt(np.maximum(s2 / cnt - mean * mean, 0.0))


def _open_recording(cfg: RunConfig, rec_path: Path):
    """(GNSS fixes on the recording clock, epoch, sensors by kind, frame, gates)."""
    # lazy import: +95 ms of import time, paid only when this runs
    from ...io import readers
    base = rec_path.resolve().parent
    g = cfg.inputs.gnss
    gpath = resolve_input(base, g.file, "inputs.gnss.file", rec_path.name)
    absolute = g.format != "native"
    gnss = readers.read_gnss(gpath, g) if absolute else native.read_gnss(gpath)
    epoch = cfg.epoch_gpst_unix_s
    native_sensor = any(i is not None and i.format == "native" for i in (cfg.inputs.imu, cfg.inputs.mag))
    if epoch is None and absolute and native_sensor:
        raise ConfigError("needed when native files (run clock) are mixed with absolute-time formats",
                          key_path="epoch_gpst_unix_s", file=str(rec_path))
    if epoch is None and absolute:
        epoch = float(np.floor(gnss.t_s[0]))
    gnss = gnss.shifted((-epoch if absolute else 0.0) + g.time_offset_s)
    gnss = gnss.select(gnss.quality <= g.min_quality)
    sensors = {}
    for kind, inp, cols in (("imu", cfg.inputs.imu, native.IMU_COLUMNS), ("mag", cfg.inputs.mag, native.MAG_COLUMNS)):
        if inp is None:
            continue
        path = resolve_input(base, inp.file, f"inputs.{kind}.file", rec_path.name)
        if inp.format == "native":
            sensors[kind] = _Sensor(kind, path, cols, inp.time_offset_s)
        else:
            if epoch is None:
                raise ConfigError("needed when native files (run clock) are mixed with absolute-time formats",
                                  key_path="epoch_gpst_unix_s", file=str(rec_path))
            s = readers.read_sensor_csv(kind, path, inp.mapping, key_path=f"inputs.{kind}.mapping")
            s = s.shifted(inp.time_offset_s - epoch)
            data = (np.column_stack([s.t_s, s.specific_force_b, s.angular_rate_b]) if kind == "imu"
                    else np.column_stack([s.t_s, s.field_b_uT]))
            sensors[kind] = _Sensor(kind, path, cols, 0.0, {c: data[:, j] for j, c in enumerate(cols)})
    gates = None
    if cfg.inputs.reference is not None:
        rpath = resolve_input(base, cfg.inputs.reference.file, "inputs.reference.file", rec_path.name)
        sensors["reference"] = _Sensor("reference trajectory", rpath, tuple(_header(rpath, "reference")[1]))
    if cfg.inputs.gates is not None:
        gates = native.read_gates(resolve_input(base, cfg.inputs.gates.file, "inputs.gates.file", rec_path.name))
    if cfg.origin is not None:
        frame = LocalFrame(cfg.origin.lat_deg, cfg.origin.lon_deg, cfg.origin.height_m)
    else:
        frame = LocalFrame(float(gnss.lat_deg[0]), float(gnss.lon_deg[0]), float(gnss.height_m[0]))
    return gnss, epoch, sensors, frame, gates


def _run_clock(clock: ClockAlignment, t0_s: float) -> dict:
    """The day's clock alignment as a run folder starting at ``t0_s`` of the recording clock records it: the
    offset and drift at the run (the folder's stamps are already corrected)."""
    d = clock.to_dict()
    d.update(offset_at_run_start_s=clock.offset_at(t0_s), run_start_on_recording_clock_s=t0_s)
    return d


def run_windows(segments: list[Segment], pad_before_s: float, pad_after_s: float, t_first: float, t_last: float
                ) -> list[tuple[float, float, Segment]]:
    """(start, end, descent) of each run folder: the descent padded, never reaching into a neighbour's descent."""
    ds = [s for s in segments if s.kind == DESCENT]
    out = []
    for k, d in enumerate(ds):
        lo = max(t_first, d.start_s - pad_before_s)
        hi = min(t_last, d.end_s + pad_after_s)
        if k > 0:
            lo = max(lo, 0.5 * (ds[k - 1].end_s + d.start_s))
        if k + 1 < len(ds):
            hi = min(hi, 0.5 * (d.end_s + ds[k + 1].start_s))
        out.append((lo, hi, d))
    return out


# ---- one run, in a worker ----------------------------------------------------------------------------------
def solve_run(run_yaml: str, out_dir: str, report: bool, descent_s: tuple[float, float]) -> dict:
    """Solve one run folder through the pipeline; returns the index facts of the first solver's final solution."""
    t0 = time.perf_counter()
    res = solve_config(run_yaml, out_dir=out_dir, report=report)
    if not res.outputs:
        raise SolverError("no solver produced a solution: " + "; ".join(f"{n}: {r}" for n, r in res.failures.items()))
    first = next(iter(res.outputs.values()))
    traj = first.trajectory
    facts = run_facts(traj.t_s, traj.pos_n, traj.vel_n, start_s=descent_s[0], end_s=descent_s[1], gates=res.run.gates)
    m = res.metrics.get(first.final, {}) if res.metrics else {}
    rms = m.get("rms", {})
    pos_rms = float(np.sqrt(sum(rms[k] ** 2 for k in ("e", "n", "h")))) if all(k in rms for k in ("e", "n", "h")) else None
    return {"facts": facts.to_dict(), "solution": first.final, "position_rms_m": pos_rms,
            "solve_wall_s": time.perf_counter() - t0}


# ---- the day -----------------------------------------------------------------------------------------------
def _run_mapping(cfg: RunConfig, day: DayConfig, k: int, t0: float, epoch: float | None, frame: LocalFrame,
                 files: dict, window: tuple[float, float]) -> dict:
    data = to_mapping(cfg)
    data["name"] = f"{cfg.name} run {k + 1:02d}"
    data["inputs"] = {kind: {"file": f, **({"format": "native"} if kind in ("imu", "gnss", "mag") else {})}
                      for kind, f in files.items()}
    data["epoch_gpst_unix_s"] = None if epoch is None else epoch + t0
    data["origin"] = {"lat_deg": frame.lat0_deg, "lon_deg": frame.lon0_deg, "height_m": frame.h0_m}
    data["motion"] = {"start_s": None, "end_s": None}
    data["scenario"] = {"outages": [], "use_magnetometer": cfg.scenario.use_magnetometer}   # day-clock outages: not cut
    data["solve"] = {"solvers": list(day.solvers), **(day.solve or {})}
    data["output"] = {**data.get("output", {}), "dir": "../solution", "report": day.output.report, "rerun": None,
                      "export": None, "solution_format": day.output.solution_format}
    data["metadata"] = {**(data.get("metadata") or {}), "day": day.name, "run": k + 1,
                        "window_on_recording_clock_s": [window[0], window[1]]}
    if cfg.date is None and epoch is not None:
        import datetime as _dt
        data["date"] = (_dt.datetime(1970, 1, 1) + _dt.timedelta(seconds=epoch)).date().isoformat()
    return data


def run_day(path: str | Path, *, out_dir: str | Path | None = None, scheduler: str | None = None,
            workers: int | None = None, progress: Progress | None = None) -> DayResult:
    # lazy import: +23 ms of import time, paid only when this runs
    from ..parallel import executor, run_all
    path = Path(path)
    day = load_day(path)
    base = path.resolve().parent
    out = Path(out_dir) if out_dir is not None else base / day.output.dir
    t_start = time.perf_counter()
    if day.track is not None:
        return _gpx_day(day, path, base, out, t_start)
    rec_path = resolve_input(base, day.recording, "recording", path.name)
    cfg = load_config(rec_path)
    gnss, epoch, sensors, frame, gates = _open_recording(cfg, rec_path)
    if day.gates is not None:
        gates = native.read_gates(resolve_input(base, day.gates, "gates", path.name))
    if "imu" not in sensors:
        raise ConfigError("the recording needs an IMU file", key_path="inputs.imu", file=str(rec_path))
    check_output_dir(out, inputs=[rec_path, path] + [s.path for s in sensors.values()], command="day")
    timings = {"read_gnss": time.perf_counter() - t_start}
    clock = None
    if searches(cfg.model.time_offset, cfg.metadata or {}):
        if progress:
            progress("aligning the clocks", 0, 1)
        clock = _align_day(cfg, gnss, sensors["imu"], frame, rec_path)
        sensors = {k: (s.aligned(clock) if k in ("imu", "mag") else s) for k, s in sensors.items()}
        timings["clock_alignment"] = time.perf_counter() - t_start - sum(timings.values())
        if progress:
            progress("aligning the clocks", 1, 1)
    t_end = float(gnss.t_s[-1])
    activity = None
    if day.use_imu_activity:
        if progress:
            progress("reading the IMU", 0, 1)
        per_s = sensors["imu"].activity_per_second(t_end)
        b = np.clip(np.floor(gnss.t_s).astype(int), 0, len(per_s) - 1)
        activity = np.nan_to_num(per_s[b], nan=np.inf)
        if progress:
            progress("reading the IMU", 1, 1)
    pos = gnss.pos_n(frame)
    speed = np.linalg.norm(np.nan_to_num(gnss.vel_n[:, :2]), axis=1) if gnss.vel_n is not None and \
        np.isfinite(gnss.vel_n[:, :2]).all() else None
    timings["imu_activity"] = time.perf_counter() - t_start - sum(timings.values())
    segments = segment_track(gnss.t_s, pos, day.segmentation, speed_mps=speed, activity_mps2=activity)
    windows = run_windows(segments, day.runs.pad_before_s, day.runs.pad_after_s, float(gnss.t_s[0]), t_end)
    timings["segmentation"] = time.perf_counter() - t_start - sum(timings.values())

    with staged_directory(out, command="day") as stage:
        run_yamls = _cut_runs(stage, cfg, day, windows, gnss, epoch, sensors, frame, gates, progress, clock)
        timings["cut_run_folders"] = time.perf_counter() - t_start - sum(timings.values())
        records = [None] * len(windows)
        if day.runs.solve and windows:
            items = [(str(y), str(Path(y).parent.parent / "solution"), day.output.report,
                      (w[2].start_s - w[0], w[2].end_s - w[0])) for y, w in zip(run_yamls, windows)]
            submit, completed, close = executor(workers if workers is not None else day.workers,
                                                scheduler if scheduler is not None else day.scheduler)
            try:
                records = run_all(submit, completed, solve_run, items, "solving runs", progress)
            finally:
                close()
        timings["solve"] = time.perf_counter() - t_start - sum(timings.values())
        rows = []
        for k, ((lo, hi, d), rec) in enumerate(zip(windows, records)):
            if rec is None:      # not solved: facts from the GNSS track
                m = (gnss.t_s >= d.start_s) & (gnss.t_s <= d.end_s)
                f = run_facts(gnss.t_s, pos, None if gnss.vel_n is None else gnss.vel_n, start_s=d.start_s,
                              end_s=d.end_s, gates=gates).to_dict() if m.sum() >= 2 else {}
                rec = {"facts": f, "solution": "gnss", "position_rms_m": None, "solve_wall_s": None}
            else:               # back on the recording clock
                rec["facts"]["start_s"] = rec["facts"]["start_s"] + lo if rec["facts"]["start_s"] is not None else None
            rows.append(index_mod.index_row(k, rec, epoch, f"run_{k + 1:02d}"))
        index_mod.write_index(stage, day.name, rows, segments, epoch)
        (stage / "config_resolved.yaml").write_text(
            "# skinav_graph: day configuration as resolved for this output\n" + dump_yaml(to_mapping(day)),
            encoding="utf-8")
        timings["index"] = time.perf_counter() - t_start - sum(timings.values())
        (stage / "summary.json").write_text(dumps_json({
            "recording": str(rec_path), "duration_s": t_end - float(gnss.t_s[0]), "runs": len(windows),
            "segments": {k: sum(1 for x in segments if x.kind == k) for k in ("descent", "lift", "walking", "standing")},
            "clock_alignment": None if clock is None else clock.to_dict(),
            "timings_s": timings, "solve_wall_s": [r.get("solve_wall_s") for r in records if r]}), encoding="utf-8")
    return DayResult(day, segments, rows, out, time.perf_counter() - t_start, timings)


def _align_day(cfg: RunConfig, gnss: GnssFixes, imu: _Sensor, frame: LocalFrame, rec_path: Path) -> ClockAlignment:
    """The IMU logger's clock over the whole day: the offset searched over every placement of the IMU record on
    the GNSS track, the drift from the runs (:mod:`skinav_graph.problem.clock_alignment`)."""
    settings = cfg.model.time_offset.coarse
    signal = imu.turn_signal(cfg.mounting.rotation(), np.asarray(cfg.mounting.lever_arm_b_m, float))
    gnss = screened_fixes(gnss, frame, cfg.model.gnss.screening)
    course = course_of(gnss, frame, settings)
    search = default_search(settings, signal.span_s, (float(gnss.t_s[0]), float(gnss.t_s[-1])), relative=True)
    try:
        return dataclasses.replace(find_clock_alignment(signal, course, settings, search,
                                                        gnss_acceleration(gnss, frame, settings.min_speed_mps)),
                                   source="day")
    except ConfigError as err:
        raise type(err)(str(err).split(": ", 1)[-1], key_path=err.key_path, file=str(rec_path)) from None


def _cut_runs(stage: Path, cfg: RunConfig, day: DayConfig, windows, gnss: GnssFixes, epoch, sensors, frame,
              gates: Gates | None, progress, clock: ClockAlignment | None = None) -> list[Path]:
    """One native run folder per window, the sensor files streamed once for all windows."""
    spans = [(lo, hi) for lo, hi, _ in windows]
    folders = [stage / f"run_{k + 1:02d}" / "run" for k in range(len(windows))]
    for f in folders:
        f.mkdir(parents=True)
    comments = {"imu": ["skinav_graph imu v1", "sample j: constant specific force and angular rate over "
                        "(t[j-1], t[j]]; sensor axes"],
                "mag": ["skinav_graph magnetometer v1", "raw field in the sensor axes, instantaneous samples"],
                "reference": ["skinav_graph reference trajectory v1"]}
    files = {k: {"gnss": "gnss.csv"} for k in range(len(windows))}
    total = len(windows) * len(sensors)
    done = 0
    for kind, sensor in sensors.items():
        for k, cols in sensor.windows(spans):
            if len(cols["t_s"]) < 2:
                raise ConfigError(f"run {k + 1} ({spans[k][0]:.1f}-{spans[k][1]:.1f} s on the recording clock) "
                                  f"has fewer than 2 {kind} samples: the files do not cover the GNSS track",
                                  key_path=f"inputs.{kind}")
            name = f"{kind}.csv"
            with TableWriter(folders[k] / name, sensor.columns, comments.get(kind, ())) as w:
                w.append(*[cols[c] - (spans[k][0] if c == "t_s" else 0.0) for c in sensor.columns])
            files[k][kind] = name
            done += 1
            if progress:
                progress("cutting runs", done, total)
    for k, (lo, hi) in enumerate(spans):
        g = gnss.select((gnss.t_s >= lo) & (gnss.t_s <= hi)).shifted(-lo)
        (folders[k] / "gnss.csv").write_text(native.format_gnss(g), encoding="utf-8")
        if gates is not None:
            (folders[k] / "gates.csv").write_text(native.format_gates(gates), encoding="utf-8")
            files[k]["gates"] = "gates.csv"
        mapping = _run_mapping(cfg, day, k, lo, epoch, frame, files[k], (lo, hi))
        if clock is not None:      # the run's stamps are on GPS time: only the fine estimate remains
            mapping["metadata"][METADATA_KEY] = _run_clock(clock, lo)
        config_from_dict(mapping, file=str(folders[k] / "run.yaml"))     # what we write must load
        (folders[k] / "run.yaml").write_text(f"# skinav_graph: run {k + 1} of the day {day.name}\n" + dump_yaml(mapping),
                                             encoding="utf-8")
    return [f / "run.yaml" for f in folders]


def _gpx_day(day: DayConfig, path: Path, base: Path, out: Path, t_start: float) -> DayResult:
    """A GNSS-only day (phone app GPX): segments and an index from the track, nothing solved."""
    track = resolve_input(base, day.track, "track", path.name)
    check_output_dir(out, inputs=[track, path], command="day")
    rec = read_gpx(track, day.track_options)
    f = rec.fixes
    epoch = float(np.floor(f.t_s[0]))
    t = f.t_s - epoch
    frame = LocalFrame(float(f.lat_deg[0]), float(f.lon_deg[0]), float(f.height_m[0]))
    pos = f.pos_n(frame)
    gates = native.read_gates(resolve_input(base, day.gates, "gates", path.name)) if day.gates else None
    segments = segment_track(t, pos, day.segmentation, speed_mps=rec.speed_mps)
    rows = []
    for k, d in enumerate(s for s in segments if s.kind == DESCENT):
        facts = run_facts(t, pos, f.vel_n, speed_mps=rec.speed_mps, start_s=d.start_s, end_s=d.end_s, gates=gates)
        rows.append(index_mod.index_row(k, {"facts": facts.to_dict(), "solution": "gnss", "position_rms_m": None,
                                            "solve_wall_s": None}, epoch, None))
    with staged_directory(out, command="day") as stage:
        index_mod.write_index(stage, day.name, rows, segments, epoch)
        (stage / "config_resolved.yaml").write_text(
            "# skinav_graph: day configuration as resolved for this output\n" + dump_yaml(to_mapping(day)),
            encoding="utf-8")
    return DayResult(day, segments, rows, out, time.perf_counter() - t_start)


__all__ = ["run_day", "run_windows", "solve_run", "DayResult"]
