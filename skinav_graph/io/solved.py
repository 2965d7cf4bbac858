"""Reading a ``solve`` output folder back, for ``compare``: ``summary.json`` (run name, origin, motion window,
which solution is final), the final solution's CSV (1-sigma columns become a diagonal covariance) and
``gates.csv`` when the run had gates. Errors name the folder or file and what was expected.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from ..data.samples import Gates, Trajectory
from ..nav.earth import LocalFrame
from ..core.errors import InputFileError
from .native import read_gates, read_trajectory


@dataclass(frozen=True, eq=False)
class SolvedRun:
    """What compare needs of one solved run."""

    folder: Path
    name: str
    solution: str
    frame: LocalFrame
    trajectory: Trajectory
    gates: Gates | None
    motion_window_s: tuple[float | None, float | None]


def read_solved_run(folder: str | Path, solution: str | None = None) -> SolvedRun:
    """The run in ``folder`` with its final solution (of the first solver listed), or ``solution``."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputFileError(folder, "not a folder; expected the output folder of a solve (with summary.json)")
    path = folder / "summary.json"
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputFileError(path, "missing: is this the output folder of a solve?") from None
    except json.JSONDecodeError as err:
        raise InputFileError(path, f"not valid JSON: {err.msg}", line=err.lineno) from None
    try:
        run = summary["run"]
        origin = run["origin"]
        frame = LocalFrame(float(origin["lat_deg"]), float(origin["lon_deg"]), float(origin["height_m"]))
        solvers = summary["solvers"]
        final = solution or next(iter(solvers.values()))["final"]
        window = tuple(None if v is None else float(v) for v in run.get("motion_window_s", [None, None]))
        name = str(run["name"])
    except (KeyError, TypeError, ValueError, StopIteration) as err:
        raise InputFileError(path, f"expected run.name, run.origin.{{lat_deg, lon_deg, height_m}} and solvers.*.final "
                                   f"(missing or malformed: {err})") from None
    csv = folder / f"{final}.csv"
    if not csv.exists():
        known = sorted(p.stem for p in folder.glob("*.csv") if not p.name.startswith(("innovations_", "gates")))
        raise InputFileError(csv, f"solution file missing; solutions in this folder: {', '.join(known) or 'none'}")
    gates_file = folder / "gates.csv"
    return SolvedRun(folder, name, final, frame, read_trajectory(csv),
                     read_gates(gates_file) if gates_file.exists() else None, window)
