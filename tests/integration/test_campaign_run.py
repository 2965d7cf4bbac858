"""The shipped CI campaign end to end: simulate, solve the grid, tables and report, on local processes and on a
local Dask cluster (same seeds, so the same numbers)."""
from __future__ import annotations

import json
import math

import pytest

pytest.importorskip("skinav_graph.solvers.ekf", reason="the EKF solver is not installed")

from skinav_graph.app.campaign import load_campaign, run_campaign  # noqa: E402
from skinav_graph.report.tables import KEYS  # noqa: E402
from helpers.paths import CONFIGS

CI_CAMPAIGN = CONFIGS / "ci_campaign.yaml"
ROWS = ("GNSS throughout", "GNSS outage of 5 s")


@pytest.fixture(scope="module")
def local_result(tmp_path_factory):
    return run_campaign(CI_CAMPAIGN, out_dir=tmp_path_factory.mktemp("ci") / "out")


def test_ci_campaign_runs_end_to_end_locally(local_result):
    res = local_result
    cfg = load_campaign(CI_CAMPAIGN)
    assert len(res.records) == len(cfg.outages.durations_s) * len(cfg.magnetometer) == 2
    t = res.tables
    final = res.records[0]["final"]["ekf_rts"]
    # magnetometer on only: Table 2 and Table 4 (rms_table_magnetometer: true); no Table 1 or 3 to compare with
    assert t["table1"] == {} and t["table3"] == {}
    assert list(t["table2"]) == [final] and tuple(t["table2"][final]) == ROWS
    assert list(t["table4"][final]) == ["giant_slalom_seed1", "mean"]
    for row in ROWS:
        vals = t["table2"][final][row]
        assert vals["runs"] == 1 and all(math.isfinite(vals[k]) and vals[k] > 0 for k in KEYS)
        # an L1-float/MTi-class run: decimetres to a metre or two, tenths of m/s, a few degrees at most
        assert max(vals[k] for k in ("e", "n", "h")) < 3.0
        assert max(vals[k] for k in ("ve", "vn", "vd")) < 1.0
        assert max(vals[k] for k in ("roll", "pitch", "heading")) < 6.0
    rms = t["table4"][final]["mean"]
    assert max(rms[k] for k in ("e", "n", "h")) < 1.0 and max(rms[k] for k in ("roll", "pitch")) < 2.0
    # maxima over a window are at least the RMS over the same motion
    assert all(t["table2"][final]["GNSS throughout"][k] >= rms[k] for k in KEYS)
    out = res.out_dir
    for name in ("tables.md", "tables.csv", "tables.json", "records.json", "config_resolved.yaml", "campaign_report.html",
                 "campaign_report.md", "runs/giant_slalom_seed1/run.yaml"):
        assert (out / name).is_file(), name
    saved = json.loads((out / "tables.json").read_text(encoding="utf-8"))
    assert saved["table2"][final]["GNSS outage of 5 s"]["e"] == pytest.approx(t["table2"][final]["GNSS outage of 5 s"]["e"])
    md = (out / "campaign_report.md").read_text(encoding="utf-8")
    assert "Table 2 " in md and "Table 4 " in md and "Not available in this campaign" in md


def test_ci_campaign_on_a_local_dask_cluster_gives_the_same_tables(local_result, tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        res = run_campaign(CI_CAMPAIGN, out_dir=tmp_path / "out", scheduler=cluster.scheduler_address)
    final = res.records[0]["final"]["ekf_rts"]
    for key in ("table2", "table4"):
        for row, vals in res.tables[key][final].items():
            for k in KEYS:
                assert vals[k] == pytest.approx(local_result.tables[key][final][row][k], rel=1e-9, abs=1e-12)
    assert (tmp_path / "out" / "campaign_report.html").is_file()
