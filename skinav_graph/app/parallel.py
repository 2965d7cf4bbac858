"""Running many independent jobs on the local cores (processes) or on a Dask distributed cluster.

Shared by the campaign (grid cells) and the day command (one solve per run): :func:`executor` opens the pool,
:func:`run_all` submits every job, reports progress as they finish and returns the results in submission order.
"""
from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Callable, Sequence

from ..core.errors import ConfigError


def executor(workers: int = 0, scheduler: str | None = None, *, key_path: str = "scheduler"):
    """(submit, as_completed, close) for ``workers`` local processes (0 = one per core) or, when ``scheduler``
    (tcp://host:port) is given, a Dask cluster whose workers must see the same files."""
    if scheduler:
        try:
            from distributed import Client, as_completed as dask_completed
        except ImportError:
            raise ConfigError("a Dask scheduler was given but dask.distributed is not installed "
                              "(pip install 'skinav_graph[campaign]')", key_path=key_path) from None
        try:
            client = Client(scheduler, timeout="10s")
        except OSError as err:
            raise ConfigError(f"cannot reach the Dask scheduler at {scheduler}: {err}", key_path=key_path) from None
        return client.submit, (lambda futs: dask_completed(futs)), client.close
    pool = ProcessPoolExecutor(max_workers=workers or os.cpu_count() or 1)
    return pool.submit, as_completed, pool.shutdown


def run_all(submit, completed, fn: Callable, items: Sequence[tuple], desc: str,
            progress: Callable[[str, float, float], None] | None = None) -> list:
    """``fn(*args)`` for every ``args`` in ``items``; results in the order of ``items``."""
    futures = {submit(fn, *args): k for k, args in enumerate(items)}
    results = [None] * len(items)
    done = 0
    if progress:
        progress(desc, 0, len(items))
    for fut in completed(list(futures)):
        results[futures[fut]] = fut.result()
        done += 1
        if progress:
            progress(desc, done, len(items))
    return results


__all__ = ["executor", "run_all"]
