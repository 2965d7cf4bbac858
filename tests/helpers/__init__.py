"""Shared test helpers: hand-made and simulated runs, solver cases, paths. Imported as ``helpers.<module>``
(tests/ is on sys.path through tests/conftest.py)."""
