"""Reading a Rerun recording back (the recording tests): every entity's rows, temporal and static, and the
blueprints."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa


def read_rrd(path: Path) -> tuple[dict, dict, list]:
    """entity -> {component: list of per-row values} for temporal data (rows in time order), and for static."""
    temporal, static = {}, {}
    import rerun as rr      # optional: the tests that read recordings skip without it
    reader = rr.chunk.RrdReader(path)
    for ch in reader.stream():
        rb = ch.to_record_batch()
        target = static if ch.is_static else temporal
        cols = target.setdefault(ch.entity_path, {})
        for name in rb.schema.names:
            if name == "rerun.controls.RowId":
                continue
            col = rb.column(name)
            if pa.types.is_duration(col.type):                   # the timeline, in integer nanoseconds
                values = [ns / 1e9 for ns in col.cast(pa.int64()).to_pylist()]
            else:
                values = col.to_pylist()
            cols.setdefault(name, []).extend(values)
    for cols in temporal.values():       # chunks may come in any order: sort rows by time
        if "t" in cols:
            order = np.argsort(cols["t"], kind="stable")
            for k in cols:
                cols[k] = [cols[k][i] for i in order]
    return temporal, static, reader.blueprints()
