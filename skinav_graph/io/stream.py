"""Native tables of any length, a batch at a time: writing them in chunks and reading them by time windows.

Long recordings (a training day: 8 hours of 100 Hz IMU are ~3 million rows) must not be held in memory at once.
:class:`TableWriter` appends rows to a native table (same layout as :mod:`~skinav_graph.io.tables`: ``#`` comments, a header
line, comma-separated shortest round-trip numbers, written by :func:`.tables.csv_rows` with pyarrow's CSV
writer, the writer of every native table); :func:`iter_table` reads one back in blocks of whole lines, each parsed by ``pyarrow.csv``, and checks what
:func:`.tables.read_table` checks (header, numbers, finite values, strictly increasing ``t_s``), naming the file
and line; :func:`read_windows` cuts time windows out of a table in one pass, holding one window and one batch.
"""
from __future__ import annotations

import io
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from ..core.errors import InputFileError
from .textfile import log, without_cut_line
from .tables import csv_rows

BATCH_BYTES = 8 << 20


class TableWriter:
    """``with TableWriter(path, columns, comments) as w: w.append(t, data2d, ...)`` — rows in chunks."""

    def __init__(self, path: str | Path, columns: Sequence[str], comments: Sequence[str] = (),
                 int_columns: Sequence[str] = ()):
        self.path, self.columns, self.ints = Path(path), list(columns), set(int_columns)
        self.rows = 0
        self._fh = open(self.path, "wb")
        head = "".join(f"# {c}\n" for c in comments) + ",".join(self.columns) + "\n"
        self._fh.write(head.encode("utf-8"))

    def append(self, *parts: np.ndarray) -> None:
        cols = np.column_stack([np.asarray(p, float).reshape(len(p), -1) for p in parts])
        if cols.shape[1] != len(self.columns):
            raise ValueError(f"{self.path.name}: {cols.shape[1]} values a row, expected {len(self.columns)}")
        if not len(cols):
            return
        self._fh.write(csv_rows(self.columns, cols, tuple(self.ints)))
        self.rows += len(cols)

    def close(self) -> None:
        self._fh.close()

    def __enter__(self) -> "TableWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _header(path: Path, kind: str) -> tuple[int, list[str]]:
    """(lines before the header, column names)."""
    try:
        fh = open(path, "r", encoding="utf-8")
    except FileNotFoundError:
        raise InputFileError(path, f"{kind} file not found") from None
    with fh:
        for i, line in enumerate(fh):
            if line.strip() and not line.lstrip().startswith("#"):
                return i, [c.strip() for c in line.split(",")]
    raise InputFileError(path, f"empty {kind} file: expected a header line")


def iter_table(path: str | Path, expected: Sequence[str], *, kind: str, nan_ok: Sequence[str] = (),
               batch_bytes: int = BATCH_BYTES) -> Iterator[dict[str, np.ndarray]]:
    """Batches of a native table as {column: array} (plus ``_line``, the 1-based line numbers)."""
    import pyarrow as pa
    import pyarrow.csv as pacsv
    path = Path(path)
    skip, header = _header(path, kind)
    missing = [c for c in expected if c not in header]
    unknown = [c for c in header if c not in expected]
    if missing or unknown:
        msg = ([f"missing column(s) {', '.join(missing)}"] if missing else []) + \
              ([f"unexpected column(s) {', '.join(unknown)}"] if unknown else [])
        raise InputFileError(path, f"{'; '.join(msg)} in the {kind} header; expected {', '.join(expected)}",
                             line=skip + 1)
    try:
        fh = open(path, "rb")
    except OSError as err:
        raise InputFileError(path, f"cannot read {kind} file: {err}") from None
    # Blocks of whole lines read here and parsed by pyarrow one at a time: pyarrow's own streaming reader reads
    # ahead of its consumer, and the memory it holds then grows with the file.
    opts = dict(read_options=pacsv.ReadOptions(column_names=header),
                convert_options=pacsv.ConvertOptions(column_types={c: pa.float64() for c in header}))
    line = skip + 2           # first data line (1-based)
    t_last = -np.inf
    rows = 0
    with fh:
        for _ in range(skip + 1):
            fh.readline()
        while True:
            block = fh.read(batch_bytes)
            if not block:
                break
            block += fh.readline()
            if block.strip() == b"":
                continue
            n_lines = block.count(b"\n") + (not block.endswith(b"\n"))
            try:
                batch = pacsv.read_csv(io.BytesIO(block), **opts)
            except pa.ArrowInvalid as err:
                # The file's last line without its line end (a recording cut mid-write) is dropped with a warning
                # when the rest reads: only the last block can end without one (whole lines are read).
                whole = without_cut_line(block)
                cut = line + n_lines - 1
                try:
                    if len(whole) == len(block.rstrip(b"\x00")):
                        raise pa.ArrowInvalid("no cut line")
                    batch = pacsv.read_csv(io.BytesIO(whole), **opts) if whole.strip() else None
                except pa.ArrowInvalid:
                    raise InputFileError(path, f"malformed {kind} table in lines {line}-{line + n_lines - 1}: "
                                               f"{_arrow_message(err)}") from None
                log.warning(f"{path}: line {cut} dropped: the file ends inside it (the recording was cut "
                            f"mid-write?), and it does not read ({_arrow_message(err)})")
                n_lines -= 1
                if batch is None:
                    continue
            out = {c: batch.column(i).to_numpy(zero_copy_only=False) for i, c in enumerate(header)}
            n = batch.num_rows
            lines = line + np.arange(n)
            for c, col in out.items():
                bad = ~np.isfinite(col) if c not in nan_ok else np.isinf(col)
                if bad.any():
                    i = int(np.argmax(bad))
                    raise InputFileError(path, f"column {c}: non-finite value {float(col[i])!r}", line=int(lines[i]))
            if "t_s" in out and n:
                t = np.concatenate([[t_last], out["t_s"]])
                d = np.diff(t)
                if (d <= 0).any():
                    i = int(np.argmax(d <= 0))
                    what = "duplicate" if d[i] == 0 else "decreasing"
                    raise InputFileError(path, f"{what} time stamp {float(t[i + 1])!r} after {float(t[i])!r}: "
                                               "times must increase strictly", line=int(lines[i]))
                t_last = float(out["t_s"][-1])
            out["_line"] = lines
            rows += n
            line += n_lines
            yield out
    if rows == 0:
        raise InputFileError(path, f"{kind} file has a header but no data rows", line=skip + 1)


def _arrow_message(err: Exception) -> str:
    return str(err).strip().splitlines()[0]


def read_windows(path: str | Path, expected: Sequence[str], windows: Sequence[tuple[float, float]], *, kind: str,
                 nan_ok: Sequence[str] = (), batch_bytes: int = BATCH_BYTES
                 ) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
    """(window index, rows with window[0] <= t_s <= window[1]) for time-sorted, non-overlapping ``windows``,
    each yielded as soon as the file has passed its end; one pass over the file."""
    k, parts = 0, []
    order_ok = all(a[1] <= b[0] for a, b in zip(windows, windows[1:]))
    if not order_ok:
        raise ValueError("windows must be sorted and must not overlap")

    def emit(k, parts):
        return k, {c: np.concatenate([p[c] for p in parts]) if parts else np.zeros(0) for c in list(expected)}

    for batch in iter_table(path, expected, kind=kind, nan_ok=nan_ok, batch_bytes=batch_bytes):
        t = batch["t_s"]
        while k < len(windows):
            t0, t1 = windows[k]
            m = (t >= t0) & (t <= t1)
            if m.any():
                parts.append({c: batch[c][m] for c in expected})
            if t[-1] > t1:          # the window is complete
                yield emit(k, parts)
                k, parts = k + 1, []
                continue
            break
    while k < len(windows):
        yield emit(k, parts)
        k, parts = k + 1, []


__all__ = ["TableWriter", "iter_table", "read_windows"]
