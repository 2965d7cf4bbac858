"""One exception base with a subclass per kind of failure.

The CLI catches :class:`SkinavError` at the top and prints ``str(err)`` as a single line, so every message
must say *where* (file and line, or configuration key path) and *what was expected*.
"""
from __future__ import annotations

from pathlib import Path


class SkinavError(Exception):
    """Base of every error skinav_graph raises on purpose."""


class ConfigError(SkinavError):
    """A configuration value is unknown, of the wrong type, out of range or inconsistent.

    ``key_path`` is the dotted path inside the YAML file, e.g. ``sensors.imu.gyro_noise_dps_rthz``.
    """

    def __init__(self, message: str, *, key_path: str = "", file: str | Path | None = None):
        self.key_path = key_path
        self.file = None if file is None else str(file)
        where = ""
        if self.file:
            where += f"{self.file}: "
        if key_path:
            where += f"key '{key_path}': "
        super().__init__(where + message)


class DataError(SkinavError):
    """Arrays handed to the data model are inconsistent (shape, NaN, time order)."""


class InputFileError(SkinavError):
    """A data file is missing or malformed. Names the file and, where known, the 1-based line."""

    def __init__(self, file: str | Path, message: str, *, line: int | None = None):
        self.file = str(file)
        self.line = line
        where = self.file if line is None else f"{self.file}, line {line}"
        super().__init__(f"{where}: {message}")


class SolverError(SkinavError):
    """A solver could not produce a solution (e.g. no static phase for alignment and no GNSS course)."""


class OutputError(SkinavError):
    """An output folder may not or cannot be written (it holds foreign files, contains an input, is unwritable).

    Raised before any work is done, naming the folder and why.
    """

    def __init__(self, folder: str | Path, message: str):
        self.folder = str(folder)
        super().__init__(f"output folder {self.folder}: {message}")
