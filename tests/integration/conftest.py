"""Every test in tests/integration is end to end (a solve, a campaign, a report, the command line): marked
``slow``, so that ``pytest -m "not slow"`` runs the unit tests and the guards while you edit."""
from pathlib import Path

import pytest

HERE = Path(__file__).parent


def pytest_collection_modifyitems(config, items):
    for item in items:
        if HERE in Path(item.fspath).parents:
            item.add_marker(pytest.mark.slow)
