"""The ``compare`` command as a library call: solved runs of one course, side by side.

Reads each ``solve`` output folder (:mod:`skinav_graph.io.solved`), puts every run in the first run's n frame
(through geodetic coordinates when the origins differ; velocities and covariances are kept, the tangent planes
of one ski area being parallel to ~1e-4 rad), analyses each over its motion window with the first run's gates
(:mod:`skinav_graph.evaluate.turns`), compares every run with the first (:mod:`skinav_graph.evaluate.compare`)
and writes, whole or not at all: ``compare.html`` / ``compare.md`` (+ figures), ``compare.json`` (every table),
``runs.csv``, ``sections.csv``, ``turns.csv`` and ``along_course.csv``.
"""
from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..data.samples import Trajectory
from ..core.errors import DataError
from ..evaluate.compare import RunComparison, RunOnCourse, compare_runs
from ..evaluate.turns import TurnSettings, analyse_course
from ..io.outdir import staged_directory
from ..io.solved import SolvedRun, read_solved_run
from ..io.jsonout import dumps_json
from ..io.outdir import check_output_dir
from ..data.samples import Gates


@dataclass(frozen=True)
class CompareResult:
    runs: list[RunOnCourse]
    comparisons: list[RunComparison]
    out_dir: Path
    files: tuple[str, ...]


def _in_frame(r: SolvedRun, frame) -> Trajectory:
    tr = r.trajectory
    if r.frame == frame:
        return tr
    pos = frame.to_n(*r.frame.to_geodetic(tr.pos_n))
    return Trajectory(tr.t_s, pos, tr.vel_n, tr.quat_nb_wxyz, tr.cov_nav)


def _csv(headers, rows) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(headers)
    w.writerows(rows)
    return buf.getvalue()


def compare_folders(folders: list[str | Path], out_dir: str | Path, *, settings: TurnSettings | None = None,
                    step_m: float = 1.0) -> CompareResult:
    """Compare the solved runs in ``folders`` (the first is the baseline) and write the outputs."""
    # lazy import: +390 ms of import time, paid only when this runs
    from ..report import compare_report as CR
    if len(folders) < 2:
        raise DataError("compare needs at least two solve output folders")
    # before any work: the output may not be (or hold) one of the folders compared
    check_output_dir(out_dir, inputs=[Path(f) / "summary.json" for f in folders], command="compare")
    solved = [read_solved_run(f) for f in folders]
    frame = solved[0].frame
    gates = solved[0].gates
    if gates is None:
        other = next((s for s in solved if s.gates is not None), None)
        if other is not None:
            gates = Gates(other.gates.names, frame.to_n(*other.frame.to_geodetic(other.gates.pos_n)))
    names, runs = [], []
    for s in solved:
        name = s.name if s.name not in names else f"{s.name} ({s.folder.name})"
        if name in names:
            name = f"{s.name} #{len(names) + 1}"
        names.append(name)
        traj = _in_frame(s, frame)
        t0, t1 = s.motion_window_s
        sel = (traj.t_s >= (-np.inf if t0 is None else t0)) & (traj.t_s <= (np.inf if t1 is None else t1))
        traj = traj.select(sel)
        runs.append(RunOnCourse(name, traj, analyse_course(traj, gates, settings=settings)))
    comparisons = compare_runs(runs, gates, step_m=step_m)
    doc = CR.build_compare_report(runs, comparisons, gates, [f"{s.folder} ({s.solution})" for s in solved])
    data = {"baseline": names[0],
            "runs": [{"name": r.name, "folder": str(s.folder), "solution": s.solution, **r.course.to_dict()}
                     for r, s in zip(runs, solved)],
            "comparisons": [c.to_dict() for c in comparisons]}
    out_dir = Path(out_dir)
    with staged_directory(out_dir, command="compare") as stage:
        doc.write(stage, "compare", CR.FIGURE_DIR)
        (stage / "compare.json").write_text(dumps_json(data), encoding="utf-8")
        run_rows = CR.summary_rows(runs, comparisons)
        (stage / "runs.csv").write_text(_csv(["run", "run_time_s", "delta_s", "timed", "top_speed", "turns"], run_rows),
                                        encoding="utf-8")
        for kind in ("sections", "turns"):
            rows, headers = [], None
            for c in comparisons:
                diff = getattr(c, kind)
                if diff is None:
                    continue
                d = diff.to_dict()["rows"]
                if d:
                    headers = ["run"] + list(d[0])
                    rows += [[c.name] + list(r.values()) for r in d]
            if headers:
                (stage / f"{kind}.csv").write_text(_csv(headers, rows), encoding="utf-8")
        along = [CR.along_course_rows(c) for c in comparisons]
        (stage / "along_course.csv").write_text(_csv(along[0][0], [r for _, rows in along for r in rows]),
                                                encoding="utf-8")
        files = tuple(sorted(p.name for p in stage.iterdir()))
    return CompareResult(runs, comparisons, out_dir, files)


__all__ = ["compare_folders", "CompareResult"]
