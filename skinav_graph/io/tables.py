"""Comma-separated tables with unit-carrying headers: the one reader/writer of every native CSV file.

A file starts with ``#`` comment lines (format name and version, conventions), then one header line whose
column names carry their units (``t_s``, ``specific_force_x_mps2``, ...), then the rows. Numbers are written
in shortest round-trip form, so a written file reads back to the same float64 values; outputs that need no
exact round trip are rounded first to a stated precision (e.g. 0.1 mm) and then written the same way.

Rows are written and parsed by pyarrow's CSV writer and reader (a dependency already, for Parquet): ~10x faster
than Python formatting and ``np.loadtxt`` on the 100 Hz tables of a run, which dominated a solve's reading
and writing. The reader falls back to a line-by-line pass only to name the first bad line of a file pyarrow
refuses (or one with blank or comment lines between the rows), so every error still names file and line.
:class:`skinav_graph.io.stream.TableWriter` appends rows with the same :func:`csv_rows`.
"""
from __future__ import annotations

import io
import re
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..core.errors import InputFileError
from .textfile import tolerating_cut_line, without_cut_line

_PRECISION = re.compile(r"^%\.(\d+)([fg])$")
_POW10 = 10.0 ** np.arange(23)                              # exact doubles


def rounded(values: np.ndarray, fmt: str) -> np.ndarray:
    """``values`` rounded as the printf format ``fmt`` prints them: ``%.Nf`` to N decimals, ``%.Ng`` to N
    significant digits; ``%r`` (exact) and ``%d`` leave them as they are. Written in shortest form, a rounded
    value prints the same digits without trailing zeros (``%.5f`` of 1.5 gives ``1.5``, of 1e-7 ``0``).

    k = rint(x·10^d) / 10^d is the double nearest the printed decimal while 10^d is exact (d ≤ 22); the few
    values within rounding error of a tie, and d > 22, are printed by Python instead, so the result is exactly
    ``float(fmt % x)``.
    """
    x = np.asarray(values, dtype=float)
    if fmt in ("%r", "%d"):
        return x
    m = _PRECISION.match(fmt)
    if m is None:
        raise ValueError(f"unsupported column format {fmt!r}: expected %r, %d, %.Nf or %.Ng")
    n, kind = int(m.group(1)), m.group(2)
    ok = np.isfinite(x) & (x != 0)                          # NaN, inf and zeros stay
    out = x.copy()
    with np.errstate(over="ignore", invalid="ignore"):
        if kind == "f":                                     # one scale for the column
            scale = 10.0 ** min(n, 22)
            y = x * scale
            r = np.rint(y)
            out[ok] = (r / scale)[ok]
            in_range = np.abs(y) < 2.0**52 if n <= 22 else np.zeros(x.shape, bool)
        else:
            d = max(n, 1) - 1 - np.floor(np.log10(np.abs(np.where(ok, x, 1.0)))).astype(np.int64)
            scale = _POW10[np.minimum(np.abs(d), 22)]
            y = np.where(d >= 0, x * scale, x / scale)
            r = np.rint(y)
            out[ok] = np.where(d >= 0, r / scale, r * scale)[ok]
            in_range = (np.abs(y) < 2.0**52) & (np.abs(d) <= 22)
        exact = in_range & (np.abs(np.abs(y - np.trunc(y)) - 0.5) > 8.0 * np.finfo(float).eps * np.abs(y) + 1e-12)
    for i in np.flatnonzero(ok & ~exact):
        out.flat[i] = float(fmt % x.flat[i])
    return out


def csv_rows(columns: Sequence[str], data: np.ndarray, int_columns: Sequence[str] = (),
             formats: Sequence[str] | None = None, text_columns: Mapping[str, Sequence[str]] | None = None) -> bytes:
    """The rows of ``data`` (rows, number of numeric columns) as CSV bytes, no header: integers for
    ``int_columns`` (NaN as -1), floats rounded by :func:`rounded` to ``formats`` (one per numeric column; None:
    exact) in shortest form. ``text_columns`` (name -> one string per row) are the columns of ``columns`` not in
    ``data``, written as they are (e.g. a satellite id)."""
    import pyarrow as pa
    import pyarrow.csv as pacsv
    text = dict(text_columns or {})
    numeric = [c for c in columns if c not in text]
    data = np.asarray(data, dtype=float)
    if data.ndim != 2 or data.shape[1] != len(numeric):
        raise ValueError(f"table data has shape {data.shape}, expected (rows, {len(numeric)})")
    if not len(data):
        return b""
    ints = set(int_columns)
    fmts = ["%r"] * len(numeric) if formats is None else list(formats)
    arrays = {}
    for j, c in enumerate(numeric):
        col = data[:, j]
        if c in ints or fmts[j] == "%d":
            arrays[c] = pa.array(np.where(np.isfinite(col), col, -1).astype(np.int64))
        else:
            arrays[c] = pa.array(rounded(col, fmts[j]))
    for c, values in text.items():
        if len(values) != len(data):
            raise ValueError(f"text column {c!r} has {len(values)} rows, the table {len(data)}")
        arrays[c] = pa.array([str(v) for v in values], pa.string())
    sink = io.BytesIO()
    pacsv.write_csv(pa.Table.from_arrays([arrays[c] for c in columns], names=[f"c{j}" for j in range(len(columns))]),
                    sink, write_options=pacsv.WriteOptions(include_header=False,
                                                           # satellite ids and the like, unquoted
                                                           **({"quoting_style": "none"} if text else {})))
    return sink.getvalue()


def table_bytes(columns: Sequence[str], data: np.ndarray, comments: Sequence[str] = (),
                int_columns: Sequence[str] = (), formats: Sequence[str] | None = None,
                text_columns: Mapping[str, Sequence[str]] | None = None) -> bytes:
    """A whole table file: ``#`` comments, the header line and :func:`csv_rows`."""
    head = "".join(f"# {c}\n" for c in comments) + ",".join(columns) + "\n"
    return head.encode("utf-8") + csv_rows(columns, data, int_columns, formats, text_columns)


def format_table(columns: Sequence[str], data: np.ndarray, comments: Sequence[str] = (),
                 int_columns: Sequence[str] = (), formats: Sequence[str] | None = None) -> str:
    """Text of a table. ``data`` is (rows, len(columns)); ``int_columns`` are written without decimals.

    Without ``formats`` floats are written in shortest round-trip form (exact); with one printf-style precision
    per column (``%.4f``: 4 decimals, ``%.6g``: 6 significant digits, ``%d``, ``%r``: exact) they are rounded
    to it first, for outputs that need no exact round trip.
    """
    return table_bytes(columns, data, comments, int_columns, formats).decode("utf-8")


def read_table(path: str | Path, expected: Sequence[str], *, kind: str,
               nan_ok: Sequence[str] = (), optional: Sequence[str] = ()) -> dict[str, np.ndarray]:
    """Read a native table and check its header against ``expected`` column names.

    Columns in ``optional`` may be absent (they are then missing from the result); ``nan_ok`` columns may hold
    ``nan``. Errors name the file, the 1-based line and what was expected. A last line cut mid-write (no line end:
    the recording stopped while writing it) that does not read is dropped with a warning
    (:func:`~skinav_graph.io.textfile.tolerating_cut_line`).
    """
    return tolerating_cut_line(path, lambda cut: _read_table(Path(path), expected, kind, nan_ok, optional, cut))


def _read_table(path: Path, expected: Sequence[str], kind: str, nan_ok: Sequence[str], optional: Sequence[str],
                drop_cut_line: bool) -> dict[str, np.ndarray]:
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise InputFileError(path, f"{kind} file not found") from None
    except OSError as err:
        raise InputFileError(path, f"cannot read {kind} file: {err}") from None
    if drop_cut_line:
        raw = without_cut_line(raw)
    header_line, header, body_start = _header(raw, path, kind, expected)
    missing = [c for c in expected if c not in header and c not in optional]
    unknown = [c for c in header if c not in expected]
    if missing or unknown:
        msg = []
        if missing:
            msg.append(f"missing column(s) {', '.join(missing)}")
        if unknown:
            msg.append(f"unexpected column(s) {', '.join(unknown)}")
        raise InputFileError(path, f"{'; '.join(msg)} in the {kind} header; expected {', '.join(expected)}",
                             line=header_line + 1)
    cols = _rows_arrow(raw, body_start, header)
    if cols is not None:
        line_no = np.arange(len(cols[header[0]])) + header_line + 2
    else:
        cols, line_no = _rows_by_line(raw, path, kind, header, header_line)
    out = {}
    for name in header:
        col = cols[name]
        bad = ~np.isfinite(col) if name not in nan_ok else np.isinf(col)
        if bad.any():
            i = int(np.argmax(bad))
            raise InputFileError(path, f"column {name}: non-finite value {float(col[i])!r}", line=int(line_no[i]))
        out[name] = col
    if "t_s" in out:
        if kind in ("IMU", "magnetometer"):    # continuous samplers; a GNSS log may have a lone early fix
            # lazy import: +17 ms of import time, paid only when this runs
            from ._common import check_far_stamps
            check_far_stamps(path, out["t_s"], line_no, "time stamp")
        d = np.diff(out["t_s"])
        if (d <= 0).any():
            i = int(np.argmax(d <= 0)) + 1
            what = "duplicate" if d[i - 1] == 0 else "decreasing"
            raise InputFileError(path, f"{what} time stamp {float(out['t_s'][i])!r} after {float(out['t_s'][i - 1])!r}: "
                                       "times must increase strictly", line=int(line_no[i]))
    out["_line"] = line_no
    out["_header_line"] = header_line + 1
    return out


def _header(raw: bytes, path: Path, kind: str, expected: Sequence[str]) -> tuple[int, list[str], int]:
    """(0-based line of the header, its column names, the offset of the bytes after it)."""
    pos, i = 0, 0
    while pos <= len(raw):
        end = raw.find(b"\n", pos)
        line = raw[pos:] if end < 0 else raw[pos:end]
        if line.strip() and not line.lstrip().startswith(b"#"):
            try:
                text = line.decode("utf-8")
            except UnicodeDecodeError as err:
                raise InputFileError(path, f"cannot read {kind} file: {err}") from None
            return i, [c.strip() for c in text.split(",")], len(raw) if end < 0 else end + 1
        if end < 0:
            break
        pos, i = end + 1, i + 1
    raise InputFileError(path, f"empty {kind} file: expected a header line with columns {', '.join(expected)}")


def _rows_arrow(raw: bytes, start: int, header: list[str]) -> dict[str, np.ndarray] | None:
    """The columns of the rows ``raw[start:]`` parsed by pyarrow, or None when they are not one plain number per
    field on every line (comments, blank lines, bad fields: the line-by-line pass finds and names them). The body
    is never copied (a zero-copy slice of the file's bytes; a 5 MB reference copied cost 3 ms)."""
    if start >= len(raw) or raw.find(b"#", start) >= 0:    # (a body of blank lines fails the row count below)
        return None
    import pyarrow as pa
    import pyarrow.csv as pacsv
    try:
        table = pacsv.read_csv(pa.BufferReader(pa.py_buffer(raw)[start:]),
                               read_options=pacsv.ReadOptions(column_names=header),
                               parse_options=pacsv.ParseOptions(quote_char=False),
                               convert_options=pacsv.ConvertOptions(column_types={c: pa.float64() for c in header},
                                                                    null_values=[], quoted_strings_can_be_null=False))
    except pa.ArrowInvalid:
        return None
    lines = raw.count(b"\n", start) + (not raw.endswith(b"\n"))
    if table.num_rows != lines:                 # pyarrow skipped blank lines: the line numbers would be off
        return None
    return {c: table.column(j).to_numpy() for j, c in enumerate(header)}


def _rows_by_line(raw: bytes, path: Path, kind: str, header: list[str], header_line: int
                  ) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Rows line by line (blank and ``#`` lines skipped), naming the first line that is not a row of numbers."""
    try:
        lines = raw.decode("utf-8").splitlines()
    except UnicodeDecodeError as err:
        raise InputFileError(path, f"cannot read {kind} file: {err}") from None
    rows = [(i + 1, ln) for i, ln in enumerate(lines[header_line + 1:], start=header_line + 1)
            if ln.strip() and not ln.lstrip().startswith("#")]
    if not rows:
        raise InputFileError(path, f"{kind} file has a header but no data rows", line=header_line + 1)
    line_no = np.array([r[0] for r in rows])
    try:
        arr = np.loadtxt(io.StringIO("\n".join(r[1] for r in rows)), delimiter=",", ndmin=2, dtype=float)
        if arr.shape[1] != len(header):
            raise ValueError
    except ValueError:
        for no, ln in rows:   # find the first offending line for the message
            fields = ln.split(",")
            if len(fields) != len(header):
                raise InputFileError(path, f"expected {len(header)} comma-separated values, found {len(fields)}",
                                     line=no) from None
            for name, f in zip(header, fields):
                try:
                    float(f)
                except ValueError:
                    raise InputFileError(path, f"column {name}: cannot read {f.strip()!r} as a number",
                                         line=no) from None
        raise InputFileError(path, f"malformed {kind} table") from None
    return {name: arr[:, j] for j, name in enumerate(header)}, line_no
