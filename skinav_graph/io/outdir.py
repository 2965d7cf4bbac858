"""Output-folder safety: decide *before any work* whether a folder may be written, and mark what we write.

Every command that writes (solve, demo, simulate, campaign, and the commands built on them) calls
:func:`check_output_dir` first. A folder may be written when it does not exist, is empty, or carries the
marker file ``MARKER_NAME`` that this program writes into every output folder it makes (a JSON object:
``program``, ``version``, ``command``, ``created_utc`` and ``files``, every file it wrote there). It is refused,
with one line naming the folder and the reason, when it

* is the folder of an input file, or contains an input file (replacing it would delete the input) — an output
  *inside* the run folder (the default ``RUN/out``) is allowed: replacing it cannot touch an input;
* is a regular file, or lies below one;
* holds files without the marker (they are someone else's), or files its marker does not list (added by
  someone after this program wrote the folder: replacing the folder would delete them); a folder inside that
  carries its own marker is an output of its own (the demo's ``run/`` and ``solution/``);
* cannot be created or written (permissions, read-only file system).

:func:`staged_directory` writes the marker into the staged folder and replaces an old
output only after the new one is complete.
"""
from __future__ import annotations

import contextlib
import datetime as _dt
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterable, Iterator

from ..core.errors import OutputError
from .atomic import atomic_write_text

MARKER_NAME = ".skinav_graph_output.json"
PROGRAM = "skinav_graph"


def marker_text(command: str, files: Iterable[str] = ()) -> str:
    from .. import __version__
    now = _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat()
    return json.dumps({"program": PROGRAM, "version": __version__, "command": command, "created_utc": now,
                       "files": sorted(files)}, indent=2) + "\n"


def written_files(folder: Path) -> list[str]:
    """The files below ``folder`` (relative POSIX paths), except the marker and what lies in a folder that
    carries a marker of its own (a nested output, checked on its own)."""
    out = []
    for root, dirs, names in os.walk(folder):
        here = Path(root)
        dirs[:] = sorted(d for d in dirs if read_marker(here / d) is None)
        out += [(here / n).relative_to(folder).as_posix() for n in names if not (here == folder and n == MARKER_NAME)]
    return sorted(out)


def _foreign_files(folder: Path, marker: dict) -> list[str]:
    """Files in a marked folder its marker does not list (a marker without a list, from before the list was
    written, lists nothing to check)."""
    listed = marker.get("files")
    if not isinstance(listed, list):
        return []
    known = set(listed)
    return [f for f in written_files(folder) if f not in known]


def read_marker(folder: str | Path) -> dict | None:
    """The marker of a folder written by this program, or None (no marker, or not ours)."""
    p = Path(folder) / MARKER_NAME
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("program") == PROGRAM else None


def _shown(names: list[str]) -> str:
    return ", ".join(names[:5]) + (f" and {len(names) - 5} more" if len(names) > 5 else "")


def _within(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents


def _nearest_existing(path: Path) -> Path:
    p = path
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_output_dir(folder: str | Path, *, inputs: Iterable[str | Path] = (), command: str = "") -> Path:
    """Check that ``folder`` may be written by ``command`` (see the module docstring); returns it resolved.

    ``inputs`` are the input files of the command (run.yaml, every ``inputs.*`` file, a settings file): the
    output may neither be the folder of one of them nor contain one. Nothing is created.
    """
    out = Path(folder).expanduser().resolve()
    for inp in inputs:
        f = Path(inp).expanduser().resolve()
        if f == out:
            raise OutputError(out, f"is the input file {f}")
        if out == f.parent:
            raise OutputError(out, f"is the folder of the input file {f}; replacing it would delete the input: "
                                   "choose another folder")
        if _within(f, out):
            raise OutputError(out, f"contains the input file {f}; replacing it would delete the input: "
                                   "choose another folder")
    base = _nearest_existing(out)
    if base == out:
        if not out.is_dir():
            raise OutputError(out, "is a file, not a folder")
        entries = sorted(p.name for p in out.iterdir())
        marker = read_marker(out)
        if entries and marker is None:
            raise OutputError(out, f"holds files this program did not write ({_shown(entries)}); it writes only "
                                   f"into a new or empty folder or into one of its own outputs (marked by "
                                   f"{MARKER_NAME})")
        foreign = [] if marker is None else _foreign_files(out, marker)
        if foreign:
            raise OutputError(out, f"is an output of this program, but holds files it did not write "
                                   f"({_shown(foreign)}); replacing the folder would delete them: move them "
                                   "elsewhere or choose another folder")
        base = out.parent
    elif not base.is_dir():
        raise OutputError(out, f"lies below {base}, which is a file, not a folder")
    # The staged copy is made beside the folder: probe that place for real (os.access is blind to read-only
    # mounts and says yes to root).
    try:
        probe = tempfile.mkdtemp(prefix=".skinav_probe.", dir=base)
        os.rmdir(probe)
    except OSError as err:
        raise OutputError(out, f"cannot be written: {err.strerror or err} in {base}") from None
    return out


def make_output_root(folder: str | Path, command: str) -> Path:
    """Create (or keep) a folder that holds several staged outputs of one command (the demo's ``run/`` and
    ``solution/``) and mark it as ours; call :func:`check_output_dir` on it first."""
    out = Path(folder).expanduser().resolve()
    try:
        out.mkdir(parents=True, exist_ok=True)
        if read_marker(out) is None:
            atomic_write_text(out / MARKER_NAME, marker_text(command))
    except OSError as err:
        raise OutputError(out, f"cannot be written: {err.strerror or err}") from None
    return out


__all__ = ["MARKER_NAME", "check_output_dir", "make_output_root", "marker_text", "read_marker", "written_files"]


@contextlib.contextmanager
def staged_directory(final: str | Path, command: str = "") -> Iterator[Path]:
    """Yield a fresh temporary folder holding the output marker of ``command``; on success it becomes
    ``final``, replacing an old output of this program (see :func:`check_output_dir`)."""
    final = check_output_dir(final, command=command)
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
        stage = Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".partial", dir=final.parent))
    except OSError as err:
        raise OutputError(final, f"cannot be written: {err.strerror or err}") from None
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(stage, 0o777 & ~umask)      # mkdtemp makes it private; the result is an ordinary folder
    try:
        (stage / MARKER_NAME).write_text(marker_text(command or "skinav_graph"), encoding="utf-8")
        yield stage
        # the marker lists what was written, so that a file added later is recognised as someone else's
        (stage / MARKER_NAME).write_text(marker_text(command or "skinav_graph", written_files(stage)),
                                         encoding="utf-8")
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    old = None
    if final.exists():
        try:
            check_output_dir(final, command=command)     # still ours (or empty) after the work
        except BaseException:
            shutil.rmtree(stage, ignore_errors=True)
            raise
        old = final.parent / f".{final.name}.old-{os.getpid()}"
        if old.exists():
            shutil.rmtree(old)
        os.replace(final, old)
    os.replace(stage, final)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
