"""What a solve imports: no scipy, plotting, Rerun or progress bars (each import costs more than a solve of a run,
issue 14). Checked in a fresh interpreter, since the test process has imported everything already."""
import pytest
import json
import subprocess
import sys

from skinav_graph.app.loader import write_run_folder
from skinav_graph.sim import SimulationSettings, simulate
from helpers.paths import REPO

ROOT = REPO
HEAVY = ("scipy", "matplotlib", "rerun", "tqdm", "pandas", "dask")


def _heavy_after(code: str) -> list[str]:
    probe = (f"import sys\n{code}\n"
             f"import json; print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY!r})))")
    r = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_importing_the_solve_path_loads_no_heavy_library():
    assert _heavy_after("import skinav_graph.cli, skinav_graph.app.pipeline, skinav_graph.solvers.graph.batch, "
                        "skinav_graph.solvers.ekf.solver, skinav_graph.app.loader, skinav_graph.app.outputs, "
                        "skinav_graph.evaluate") == []


@pytest.mark.slow
def test_a_solve_with_both_solver_families_loads_no_heavy_library(tmp_path):
    run = simulate("giant_slalom", seed=3, settings=SimulationSettings(static_duration_s=60.0))
    cfg = write_run_folder(tmp_path / "run", run, command="test")
    out = tmp_path / "out"
    heavy = _heavy_after("from skinav_graph.cli import main\n"
                         f"status = main(['solve', {str(cfg)!r}, '--out', {str(out)!r}, '--solver', 'graph_batch', "
                         "'--solver', 'ekf_rts', '--no-report', '--quiet'])\n"
                         "assert status in (0, 3), status")
    assert heavy == []
    assert {"graph_batch.csv", "ekf_rts.csv", "metrics.json", "course.json"} <= {p.name for p in out.iterdir()}
