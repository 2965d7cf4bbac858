"""Shared fixtures. The shared helpers live in tests/helpers (``from helpers.<module> import ...``: this folder is on
sys.path because this conftest.py sits in it)."""
from __future__ import annotations

import pytest

from helpers.small_runs import make_small_run
from skinav_graph.data.samples import Run


@pytest.fixture
def small_run() -> Run:
    return make_small_run()
