"""The paper's tables are built from campaign records exactly as the paper defines them."""
import pytest

from skinav_graph.report.tables import KEYS, campaign_tables, tables_csv, tables_markdown


def _metrics(scale):
    vals = {k: scale * (i + 1) for i, k in enumerate(KEYS)}
    return {"rms": dict(vals), "max": {k: 2 * v for k, v in vals.items()}, "outage_max": {k: 3 * v for k, v in vals.items()}}


def _records():
    recs = []
    for run, s in (("a", 1.0), ("b", 2.0)):
        for outage in (0.0, 10.0):
            for mag, f in ((False, 1.0), (True, 0.5)):
                recs.append({"run": run, "outage_s": outage, "magnetometer": mag,
                             "solutions": {"graph_batch": _metrics(s * f), "ekf_forward": _metrics(9.0),
                                           "ekf_rts": _metrics(s * f * 1.5)},
                             "final": {"graph_batch": "graph_batch", "ekf_rts": "ekf_rts"}})
    return recs


def test_maxima_differences_and_rms_follow_the_paper():
    t = campaign_tables(_records())
    assert list(t["table1"]) == ["graph_batch", "ekf_rts"]            # final solutions only, in solver order
    # Table 1: no outage -> max over the motion part; outage -> max inside the outage; max over runs (b: scale 2)
    assert t["table1"]["graph_batch"]["GNSS throughout"]["e"] == pytest.approx(2 * 2.0)
    assert t["table1"]["graph_batch"]["GNSS outage of 10 s"]["heading"] == pytest.approx(3 * 2.0 * 9)
    assert t["table2"]["graph_batch"]["GNSS outage of 10 s"]["e"] == pytest.approx(3 * 1.0)
    # Table 3 in cm for positions, degrees for attitude
    assert t["table3"]["graph_batch"]["GNSS outage of 10 s"]["e"] == pytest.approx((3.0 - 6.0) * 100)
    assert t["table3"]["graph_batch"]["GNSS outage of 10 s"]["roll"] == pytest.approx(3 * 7 * (1.0 - 2.0))
    # Table 4: RMS per run without outage and magnetometer, and the mean row
    assert t["table4"]["ekf_rts"]["a"]["n"] == pytest.approx(1.5 * 2)
    assert t["table4"]["ekf_rts"]["mean"]["n"] == pytest.approx((1.5 * 2 + 3.0 * 2) / 2)


def test_renderings_carry_every_table_and_solution():
    t = campaign_tables(_records())
    md = tables_markdown(t)
    assert md.count("### Table") == 4 and "| **mean** | graph_batch |" in md
    csv_text = tables_csv(t)
    assert csv_text.splitlines()[0].startswith("table,row,solution,e_m")
    assert sum(1 for ln in csv_text.splitlines() if ln.startswith("table4,mean,")) == 2
