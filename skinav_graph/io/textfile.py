"""Text files as loggers leave them: a last line cut mid-write when the power went, NUL padding after it.

A line cut mid-write lacks its line end. :func:`tolerating_cut_line` runs a reader; when it fails on such a last
line, the reader runs again without it and the cut line is reported (file and line). Any other malformed line,
and a malformed last line that was written whole (it has its line end), still stop the read. A cut inside the
last number of a line leaves a line that still reads; it cannot be told from a complete one and is kept.

Kept free of the heavier reader helpers (``_common``) so that :mod:`~skinav_graph.io.tables`, imported everywhere, stays light.
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Callable, TypeVar

from ..core.errors import InputFileError

log = logging.getLogger("skinav_graph.io")
T = TypeVar("T")


def unterminated_last_line(data: bytes) -> int | None:
    """1-based number of the last line of ``data`` when it lacks its line end (the logger stopped while writing
    it), None when the text ends with a line end (NUL bytes after the text are not part of it)."""
    data = data.rstrip(b"\x00")
    if not data or data.endswith((b"\n", b"\r")) or not data[data.rfind(b"\n") + 1:].strip():
        return None
    return data.count(b"\n") + 1


def without_cut_line(data: bytes) -> bytes:
    """``data`` without NUL padding and without an unterminated last line."""
    data = data.rstrip(b"\x00")
    return data if unterminated_last_line(data) is None else data[: data.rfind(b"\n") + 1]


def tolerating_cut_line(path: str | Path, load: Callable[[bool], T]) -> T:
    """``load(False)``; when it raises an :class:`.InputFileError` on the last line of ``path`` and that line has
    no line end, ``load(True)`` — which must leave that line out — and a warning naming file and line: into the
    read report the result carries (an object with a ``cut_line(note)`` method, e.g.
    ``ReadReport``, logged by the caller), else logged here."""
    try:
        return load(False)
    except InputFileError as err:
        if err.line is None or Path(err.file) != Path(path):
            raise
        try:
            cut = unterminated_last_line(Path(path).read_bytes())
        except OSError:
            raise err from None
        if cut != err.line:
            raise
        why = str(err)[len(f"{err.file}, line {err.line}: "):]
    result = load(True)
    note = (f"line {cut} dropped: the file ends inside it (the recording was cut mid-write?), and it does not read "
            f"({why})")
    rep = next((r for r in (result if isinstance(result, tuple) else (result,)) if hasattr(r, "cut_line")), None)
    if rep is None:
        log.warning(f"{path}: {note}")
    else:
        rep.cut_line(note)
    return result


__all__ = ["tolerating_cut_line", "unterminated_last_line", "without_cut_line"]
