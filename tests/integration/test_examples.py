"""Every script in examples/ runs as a user would run it, and prints what it promises."""
import subprocess
import sys

import pytest

from helpers.paths import REPO

EXAMPLES = {
    "simulate_and_compare.py": ["graph_batch  ok", "ekf_rts      ok"],
    "read_real_recordings.py": ["RTKLIB .pos: 80 fixes", "NMEA: 80 fixes", "Xsens MT Manager export:"],
    "problem_and_solver.py": ["verdict: ok", "σ of N/E inside the outage grows"],
    "tight_coupling.py": ["loose:", "tight:", "clock drift"],
}


def test_every_example_is_tested():
    assert sorted(p.name for p in (REPO / "examples").glob("*.py")) == sorted(EXAMPLES)


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_example_runs(name):
    r = subprocess.run([sys.executable, str(REPO / "examples" / name)], cwd=REPO, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    for expected in EXAMPLES[name]:
        assert expected in r.stdout, (expected, r.stdout)


def test_tight_coupling_beats_loose_in_the_masked_section():
    r = subprocess.run([sys.executable, str(REPO / "examples" / "tight_coupling.py"), "4"], cwd=REPO,
                       capture_output=True, text=True, timeout=600)
    lines = {ln.split(":")[0]: ln for ln in r.stdout.splitlines() if ln.startswith(("loose:", "tight:"))}
    loose = float(lines["loose"].split("max ")[1].split(" m")[0])
    tight = float(lines["tight"].split("max ")[1].split(" m")[0])
    assert tight < 0.3 * loose, r.stdout
