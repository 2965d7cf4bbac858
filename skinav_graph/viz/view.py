"""``python -m skinav_graph view FILE.rrd|RUN_OUTPUT_DIR``: open a recording in the Rerun viewer.

The viewer is the ``rerun`` executable shipped inside the rerun-sdk wheel (run as ``python -m rerun_cli``, so
it is the one matching the SDK that wrote the file). Where no viewer can start (no display: a server, CI, an
SSH session without X forwarding) this prints how to open the file elsewhere and succeeds.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Mapping

from ..core.errors import InputFileError

WEB_VIEWER_URL = "https://app.rerun.io"


def find_recording(target: Path) -> Path:
    """The .rrd file ``target`` names: the file itself, or the only .rrd inside a folder."""
    target = Path(target)
    if target.is_dir():
        found = sorted(p for p in target.iterdir() if p.suffix == ".rrd" and p.is_file() and not p.name.startswith("."))
        if not found:
            raise InputFileError(target, "no Rerun recording (.rrd) in this folder; write one with "
                                         "`solve --rerun FILE.rrd` or output.rerun in run.yaml")
        if len(found) > 1:
            raise InputFileError(target, f"{len(found)} Rerun recordings in this folder "
                                         f"({', '.join(p.name for p in found)}); name one of them")
        target = found[0]
    elif not target.exists():
        raise InputFileError(target, "no such file or folder")
    check_recording(target)
    return target


def check_recording(path: Path) -> None:
    """Raise :class:`.InputFileError` unless ``path`` is a readable Rerun recording with a recording store."""
    import rerun as rr
    import warnings

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")     # files written without a footer are still valid, only slower
            recordings = rr.chunk.RrdReader(path).recordings()
    except Exception as err:   # the reader raises plain exceptions for foreign or truncated files
        raise InputFileError(path, f"not a readable Rerun recording (.rrd): {str(err).splitlines()[0]}") from err
    if not recordings:
        raise InputFileError(path, "the file holds no recording (only a blueprint?)")


def display_available(env: Mapping[str, str] | None = None, platform: str | None = None) -> bool:
    """Whether a native window can open: always on macOS and Windows, with X11 or Wayland elsewhere."""
    env = os.environ if env is None else env
    platform = sys.platform if platform is None else platform
    if platform == "darwin" or platform.startswith("win"):
        return True
    return bool(env.get("DISPLAY") or env.get("WAYLAND_DISPLAY"))


def viewer_command(path: Path) -> list[str]:
    """The command that opens ``path`` in the native viewer of the installed rerun-sdk."""
    return [sys.executable, "-m", "rerun_cli", str(path)]


def how_to_open(path: Path) -> str:
    """Instructions for opening ``path`` where this machine cannot show it."""
    return (f"The recording is\n  {path.resolve()}\n"
            f"Open it on a machine with a display and rerun-sdk 0.41 installed (pip install 'rerun-sdk>=0.41,<0.42'):\n"
            f"  rerun {path.name}\n"
            f"or in a browser: run `rerun --web-viewer {path.name}` and open the address it prints, or drop the "
            f"file on {WEB_VIEWER_URL} (choose viewer version 0.41).")


def view(target: Path) -> int:
    """Open ``target`` (a .rrd file or a solve output folder holding one) in the Rerun viewer.

    Returns the viewer's exit status, or 0 after printing how to open the file where no viewer can start.
    Raises :class:`.InputFileError` for a missing or unreadable file, or a folder with no or several .rrd files.
    """
    path = find_recording(Path(target))
    if not display_available():
        print(f"No display here (DISPLAY and WAYLAND_DISPLAY are unset), so the Rerun viewer cannot open.\n"
              f"{how_to_open(path)}")
        return 0
    status = run_viewer(viewer_command(path))
    if status != 0:
        print(f"the Rerun viewer did not start or failed (status {status}).\n{how_to_open(path)}", file=sys.stderr)
    return status


def run_viewer(cmd: list[str]) -> int:
    """Run the viewer, passing its log through to stderr; its exit status, or 1 if it reported an error.

    The viewer exits with status 0 even when it cannot open a window ("Error: winit EventLoopError: ...
    Failed to open connection to X server"), so its error lines are watched too.
    """
    try:
        proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, errors="replace")
    except OSError as err:
        print(f"could not start {cmd[0]}: {err}", file=sys.stderr)
        return 1
    failed = False
    for line in proc.stderr:
        sys.stderr.write(line)
        failed |= line.startswith("Error:")
    status = proc.wait()
    return 1 if status == 0 and failed else status
