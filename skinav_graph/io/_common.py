"""Shared helpers of the file readers: opening, number parsing and time-order checks with file/line errors."""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.errors import DataError, InputFileError
from ..core.errors import ConfigError
from ..sensors.imu_timing import stamp_outliers
from .textfile import without_cut_line

log = logging.getLogger("skinav_graph.io")


@dataclass
class ReadReport:
    """What a reader kept and what it skipped (and why), for the log and the run report."""

    file: str
    records: int = 0                      # records seen (lines, sentences or messages)
    used: int = 0                         # samples / fixes returned
    skipped: dict[str, int] = field(default_factory=dict)
    ignored: dict[str, int] = field(default_factory=dict)   # records of kinds the reader does not use (no data lost)
    notes: list[str] = field(default_factory=list)          # what the reader assumed or replaced (e.g. sigmas)

    def skip(self, reason: str, n: int = 1) -> None:
        self.skipped[reason] = self.skipped.get(reason, 0) + n

    def ignore(self, kind: str, n: int = 1) -> None:
        self.ignored[kind] = self.ignored.get(kind, 0) + n

    def summary(self) -> str:
        s = f"{self.file}: {self.used} kept of {self.records} records"
        if self.skipped:
            s += "; skipped " + ", ".join(f"{n} {why}" for why, n in sorted(self.skipped.items()))
        if self.ignored:
            s += "; ignored " + ", ".join(f"{n} {kind}" for kind, n in sorted(self.ignored.items()))
        for note in self.notes:
            s += f"; {note}"
        return s

    def to_dict(self) -> dict:
        """Plain data for summary.json."""
        return {"file": self.file, "records": self.records, "used": self.used, "skipped": dict(self.skipped),
                "ignored": dict(self.ignored), "notes": list(self.notes)}

    def cut_line(self, note: str) -> None:
        """A last line cut mid-write was dropped (:func:`~skinav_graph.io.textfile.tolerating_cut_line`)."""
        self.records += 1
        self.skip("incomplete last line (cut mid-write)")
        self.notes.append(note)

    def log(self) -> None:
        """The summary as a warning when data were skipped or replaced (shown to the user), else as info."""
        (log.warning if self.skipped or self.notes else log.info)(self.summary())


def require(module: str, fmt: str):
    """Import an optional parser package, or say how to install it."""
    import importlib
    try:
        return importlib.import_module(module)
    except ImportError:
        raise ConfigError(f"format {fmt} needs the {module} package: pip install 'skinav_graph[readers]'") from None


def read_bytes(path: str | Path) -> bytes:
    """Whole file content; missing, unreadable or empty files raise :class:`InputFileError`."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise InputFileError(p, "file not found") from None
    except IsADirectoryError:
        raise InputFileError(p, "is a directory, expected a file") from None
    except OSError as err:
        raise InputFileError(p, f"cannot read: {err.strerror or err}") from None
    if not data.strip():
        raise InputFileError(p, "file is empty")
    return data


def read_lines(path: str | Path, encoding: str = "utf-8", *, drop_cut_line: bool = False) -> list[str]:
    """Lines of a text file without line ends (index i is line i + 1), without the NUL bytes a file system may
    leave after the last write when power is lost; with ``drop_cut_line`` without an unterminated last line (see
    :func:`~skinav_graph.io.textfile.tolerating_cut_line`)."""
    data = read_bytes(path).rstrip(b"\x00")
    if not data.strip():
        raise InputFileError(path, "file is empty")
    if drop_cut_line:
        data = without_cut_line(data)
    try:
        text = data.decode(encoding)
    except UnicodeDecodeError as err:
        line = data[: err.start].count(b"\n") + 1
        raise InputFileError(path, f"not a text file ({encoding}): undecodable byte 0x{data[err.start]:02x}",
                             line=line) from None
    if text.startswith("\ufeff"):
        text = text[1:]   # BOM written by some Windows tools
    return text.splitlines()


def parse_float(path, line: int, token: str, what: str) -> float:
    """A finite float from ``token`` or an :class:`InputFileError` naming the column ``what``."""
    try:
        v = float(token)
    except ValueError:
        raise InputFileError(path, f"{what}: cannot parse {token!r} as a number", line=line) from None
    if not math.isfinite(v):
        raise InputFileError(path, f"{what}: value {token!r} is not finite", line=line)
    return v


def parse_int(path, line: int, token: str, what: str) -> int:
    """An integer that may be written as a float with a zero fraction ("1.0000000")."""
    v = parse_float(path, line, token, what)
    if v != int(v):
        raise InputFileError(path, f"{what}: expected an integer, got {token!r}", line=line)
    return int(v)


def check_far_stamps(path, t: np.ndarray, lines: np.ndarray, what: str = "time") -> None:
    """Raise naming the line of a stamp far outside the others (:func:`skinav_graph.sensors.imu_timing.stamp_outliers`)."""
    bad = stamp_outliers(t)
    if bad.size:
        i = int(bad[0])
        others = np.delete(np.asarray(t, float), bad)
        raise InputFileError(path, f"{what} {float(t[i])!r} is far outside the others ({len(others)} stamps span "
                                   f"[{float(others.min())!r}, {float(others.max())!r}]): a corrupted row?",
                             line=int(lines[i]))


def check_increasing(path, t: np.ndarray, lines: np.ndarray, what: str = "time", *, far: bool = False) -> None:
    """Raise naming both lines if ``t`` does not increase strictly (duplicate or out of order); with ``far``
    (continuously sampled sensors) first naming the line of a stamp far outside the others."""
    t = np.asarray(t, float)
    if len(t) < 2:
        return
    if far:
        check_far_stamps(path, t, lines, what)
    dt = np.diff(t)
    bad = np.flatnonzero(~(dt > 0))
    if bad.size:
        i = int(bad[0])
        kind = "duplicate" if dt[i] == 0 else "out of order (earlier than the previous)"
        raise InputFileError(path, f"{what} {t[i + 1]!r} is {kind}: previous {what} {t[i]!r} at line {int(lines[i])}"
                                   "; times must increase strictly", line=int(lines[i + 1]))


def as_input_error(path, err: DataError, line: int | None = None) -> InputFileError:
    return InputFileError(path, str(err), line=line)


# time units of the table readers (CSV mappings, native files), for the interval check's hint
_TIME_SCALE_S = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9, "sample_time_fine": 1e-4}


# ---- unit plausibility: one implementation for the csv mappings and the native files ----------------------------
def _unit_error(path, header_line, what: str, cols: tuple[str, ...], declared: str, message: str) -> InputFileError:
    return InputFileError(path, f"{what} column{'s' if len(cols) > 1 else ''} {', '.join(cols)} declared "
                                f"{declared}: {message}", line=header_line)


def check_accel_unit(path, header_line, cols: tuple[str, ...], declared: str, f_mps2: np.ndarray,
                     raw: np.ndarray) -> None:
    """The median specific-force norm must be 3–30 m/s²; otherwise say what unit the raw numbers look like."""
    if len(f_mps2) < 3:
        return
    med = float(np.median(np.linalg.norm(f_mps2, axis=1)))
    if 3.0 <= med <= 30.0:
        return
    r = float(np.median(np.linalg.norm(raw, axis=1)))
    looks = ("g" if 0.3 <= r <= 3.0 else "m/s2" if 3.0 <= r <= 30.0
             else "milli-g (not supported: convert to g)" if 300.0 <= r <= 3000.0 else "no known unit")
    raise _unit_error(path, header_line, "accel", cols, declared, f"median specific-force norm {med:.3g} m/s² is "
                                                                  f"implausible (≈ 9.8 expected); the numbers look "
                                                                  f"like {looks}")


def check_gyro_unit(path, header_line, cols: tuple[str, ...], declared: str, w_radps: np.ndarray) -> None:
    """Rates declared in rad/s: more than 1 % of |values| above 10 rad/s (573 °/s) in a column means deg/s."""
    if len(w_radps) < 3:
        return
    frac = (np.abs(w_radps) > 10.0).mean(axis=0)
    if frac.max() > 0.01:
        j = int(np.argmax(frac))
        raise _unit_error(path, header_line, "gyro", (cols[j],), declared,
                          f"{100 * frac[j]:.1f} % of the rates exceed 10 rad/s (573 °/s); the numbers look like deg/s")


def check_mag_unit(path, header_line, cols: tuple[str, ...], declared: str, b_uT: np.ndarray, raw: np.ndarray) -> None:
    """The median field norm must be 5–200 µT; otherwise say what unit the raw numbers look like."""
    if len(b_uT) < 3:
        return
    med = float(np.median(np.linalg.norm(b_uT, axis=1)))
    if 5.0 <= med <= 200.0:
        return
    r = float(np.median(np.linalg.norm(raw, axis=1)))
    if 5.0 <= r <= 200.0:
        looks = "uT"
    elif 0.05 <= r <= 2.0:
        looks = "gauss (or normalised a.u.)"
    elif 5e3 <= r <= 2e5:
        looks = "nT"
    else:
        looks = "no known unit"
    raise _unit_error(path, header_line, "mag", cols, declared, f"median field norm {med:.3g} µT is implausible "
                                                                f"(Earth: 22–67 µT); the numbers look like {looks}")


def check_interval(path, header_line, time_col: str, declared: str, t_s: np.ndarray, what: str) -> None:
    """Median sample interval 0.1 ms – 0.5 s (IMU), – 2 s (magnetometer) or – 60 s (GNSS, reference); otherwise
    name a plausible unit."""
    if len(t_s) < 3:
        return
    dt = float(np.median(np.diff(t_s)))
    hi = {"IMU": 0.5, "magnetometer": 2.0}.get(what, 60.0)
    if 1e-4 <= dt <= hi:
        return
    scale = _TIME_SCALE_S.get(declared, 1.0)
    looks = [u for u, s in _TIME_SCALE_S.items() if u != "sample_time_fine" and 1e-4 <= dt / scale * s <= hi]
    hint = f"; the numbers look like {looks[0]}" if looks else ""
    raise InputFileError(path, f"time column {time_col!r} declared {declared}: median {what} sample "
                               f"interval {dt:.3g} s is implausible{hint}", line=header_line)
