"""Every shipped configuration loads, and the real-data runs solve end to end (when the data sets are present)."""
import json

import pytest

from skinav_graph.app.campaign import CampaignConfig, load_campaign
from skinav_graph.cli import main
from skinav_graph.app.config import load_config
from helpers.paths import CONFIGS, SHARED_DATA


@pytest.mark.parametrize("path", sorted(CONFIGS.glob("*.yaml")), ids=lambda p: p.name)
def test_every_shipped_config_loads(path):
    text = path.read_text()
    if "\nruns:" in text or text.startswith("runs:"):
        assert isinstance(load_campaign(path), CampaignConfig)
    elif "\ntrack:" in text or "\nrecording:" in text:        # a training day
        from skinav_graph.app.day.config import load_day
        assert load_day(path).name
    else:
        assert load_config(path).name


@pytest.mark.slow
@pytest.mark.skipif(not SHARED_DATA.exists(), reason="the real data sets (../shared/data) are not on this machine")
@pytest.mark.parametrize("name,solver", [("walk_rtklib", "graph_batch"), ("drive_rtklib", "ekf_rts")])
def test_real_data_configs_solve_and_score_on_withheld_fixes(name, solver, tmp_path):
    assert main(["solve", str(CONFIGS / f"{name}.yaml"), "--solver", solver, "--out", str(tmp_path / "o"),
                 "--no-report", "--quiet"]) == 0
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())[solver]
    assert m["reference"].startswith("withheld GNSS fixes")
    assert m["samples"] > 100
    assert m["rms"]["3d"] < 0.5            # decimetres through 15 s outages (GNSS interpolation: 2.5 m / 16 m)
    assert m["nees"]["mean"] < 15          # the tuned densities keep the covariance near honest (3 dof)


@pytest.mark.slow
@pytest.mark.skipif(not (SHARED_DATA / "ski_day_gpx").exists(), reason="the real ski day (../shared/data) is not here")
def test_real_ski_day_gpx_is_indexed(tmp_path):
    import csv
    assert main(["day", str(CONFIGS / "ski_day_gpx.yaml"), "--out", str(tmp_path / "o"), "--quiet"]) == 0
    rows = list(csv.DictReader((tmp_path / "o" / "index.csv").open()))
    assert len(rows) == 16                                   # the app's 16 descents, each matched
    assert all(40.0 < float(r["vertical_drop_m"]) < 200.0 for r in rows)
