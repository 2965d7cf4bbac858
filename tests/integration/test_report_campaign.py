"""The campaign report from campaign records: the grid, all four tables, the solver-comparison figures,
self-contained; with only one magnetometer setting the missing tables say why."""
from __future__ import annotations

import re

import numpy as np
import pytest

from skinav_graph.app.campaign import CampaignConfig
from skinav_graph.core.errors import DataError
from skinav_graph.report import campaign_report as cr
from skinav_graph.report.tables import KEYS, _fmt, campaign_tables
from skinav_graph.core.settings import from_mapping
from helpers.paths import CONFIGS

RUNS = ("giant_slalom_seed1", "giant_slalom_seed2", "downhill_seed1", "downhill_seed2")


def _metrics(rng, scale, outage):
    base = np.array([0.3, 0.3, 0.5, 0.2, 0.2, 0.25, 2.0, 2.0, 3.0]) * scale
    m = {"rms": dict(zip(KEYS, base * rng.uniform(0.8, 1.2, 9))),
         "max": dict(zip(KEYS, 2.5 * base * rng.uniform(0.8, 1.2, 9))),
         "norm_rms": dict(zip(KEYS, rng.uniform(0.7, 1.3, 9))),
         "nees": {"mean": float(rng.uniform(7, 12)), "dof": 9, "fraction_in_95": float(rng.uniform(0.8, 0.97))}}
    if outage:
        grow = np.concatenate([np.full(3, 1 + outage / 5), np.ones(6)])
        m["outage_max"] = dict(zip(KEYS, 2.0 * base * grow * rng.uniform(0.8, 1.2, 9)))
    return {k: ({kk: float(vv) for kk, vv in v.items()} if isinstance(v, dict) else v) for k, v in m.items()}


def make_records(magnetometer=(False, True), durations=(0.0, 5.0, 10.0, 15.0), seed=0):
    rng = np.random.default_rng(seed)
    recs = []
    for i, run in enumerate(RUNS):
        for d in durations:
            for mag in magnetometer:
                f = 0.9 if mag else 1.0
                recs.append({"run": run, "outage_s": d, "outage_start_s": 10.0 + 5.0 * i / 3, "magnetometer": mag,
                             "solutions": {"graph_batch": _metrics(rng, 0.8 * f, d),
                                           "ekf_forward": _metrics(rng, 2.0 * f, d),
                                           "ekf_rts": _metrics(rng, 1.0 * f, d)},
                             "final": {"graph_batch": "graph_batch", "ekf_rts": "ekf_rts"},
                             "timings_s": {"graph_batch": {"build": 0.5, "optimize": 1.5, "total": 2.1},
                                           "ekf_rts": {"forward": 1.2, "smoother": 0.4, "total": 1.7}},
                             "wall_s": 4.2})
    return recs


def _cfg(**over):
    data = {"name": "paper_outages", "runs": {"scenarios": ["giant_slalom", "downhill"], "seeds": [1, 2],
                                               "simulation": {"static_duration_s": 150.0}},
            "solvers": ["graph_batch", "ekf_rts"], "solve": {"ekf": {"gnss_gate_sigma": 5.0}}, **over}
    return from_mapping(CampaignConfig, data)


def test_campaign_report_has_the_grid_all_four_tables_and_figures(tmp_path):
    records = make_records()
    tables = campaign_tables(records)
    cr.write_campaign_report(tmp_path, _cfg(), records, tables, wall_s=123.4)
    html = (tmp_path / "campaign_report.html").read_text(encoding="utf-8")
    md = (tmp_path / "campaign_report.md").read_text(encoding="utf-8")
    pngs = sorted(p.name for p in (tmp_path / cr.FIGURE_DIR).iterdir())
    assert pngs == ["max_error_vs_outage.png", "rms_per_run.png"]
    srcs = re.findall(r'src="([^"]*)"', html)
    assert len(srcs) == 2 and all(s.startswith("data:image/png;base64,") for s in srcs)
    assert "href=" not in html and "<script" not in html and "<link" not in html
    for text in (html, md):
        for n in (1, 2, 3, 4):
            assert f"Table {n} " in text
        assert "Not available" not in text
        # the values of the tables, formatted as tables_markdown formats them
        assert _fmt(tables["table1"]["graph_batch"]["GNSS outage of 10 s"]["n"], "m") in text
        assert _fmt(tables["table3"]["ekf_rts"]["GNSS outage of 15 s"]["e"], "cm") in text
        assert _fmt(tables["table4"]["ekf_rts"]["mean"]["heading"], "deg") in text
        assert "downhill_seed2" in text and "123.4 s wall time to simulate and solve" in text and "solve.ekf.gnss_gate_sigma" in text
        assert "32 (runs × outages × magnetometer), 64 solves" in text
    # Markdown table rows: table 1 has 4 outage rows × 2 final solutions
    t1 = md.split("### Table 1")[1].split("### Table 2")[0]
    assert sum(1 for ln in t1.splitlines() if ln.startswith("| ") and "graph_batch" in ln) == 4
    assert "ekf_forward" not in t1                      # only the solvers' final solutions enter the tables


def test_one_magnetometer_setting_says_which_tables_are_missing(tmp_path):
    records = make_records(magnetometer=(True,), durations=(0.0, 5.0))
    tables = campaign_tables(records, rms_magnetometer=True)
    doc = cr.build_campaign_report(_cfg(magnetometer=[True], rms_table_magnetometer=True), records, tables)
    md = doc.to_markdown(cr.FIGURE_DIR)
    assert "Not available in this campaign: no cell was solved without magnetometer updates" in md
    assert "needs the grid solved both without and with" in md
    assert "| GNSS outage of 5 s | graph_batch |" in md
    assert [b.name for b in doc.figures] == ["max_error_vs_outage", "rms_per_run"]


def test_rms_figure_needs_runs_without_outage():
    with pytest.raises(DataError, match="no run solved without outage"):
        cr.rms_per_run_figure(make_records(durations=(5.0,)), magnetometer=False)


def test_shipped_paper_campaigns_describe_the_papers_grid():

    from skinav_graph.app.campaign import grid, load_campaign
    from skinav_graph.app.pipeline import SOLVERS
    configs = CONFIGS
    out = load_campaign(configs / "paper_outages.yaml")
    runs = {f"{s}_seed{k}": f"{s}{k}.yaml" for s in out.runs.scenarios for k in out.runs.seeds}
    cells = grid(out, runs)
    assert len(runs) == 4 and len(cells) == 4 * 4 * 2 and set(out.solvers) == set(SOLVERS)
    assert sorted({c.outage_s for c in cells}) == [0.0, 5.0, 10.0, 15.0]
    assert sorted({c.outage_start_s for c in cells}) == pytest.approx([10.0, 10.0 + 5 / 3, 10.0 + 10 / 3, 15.0])
    assert out.runs.simulation["imu_profile"] == "mti_class" and out.runs.simulation["gnss_profile"] == "l1_float"
    rms = load_campaign(configs / "paper_rms.yaml")
    assert len(rms.runs.scenarios) * len(rms.runs.seeds) == 6
    assert rms.outages.durations_s == (0.0,) and rms.magnetometer == (False,) and not rms.rms_table_magnetometer
    ci = load_campaign(configs / "ci_campaign.yaml")
    assert len(grid(ci, {"r": "r.yaml"})) == 2 and ci.magnetometer == (True,) and len(ci.solvers) == 1
