"""The campaign's fault axis: faults simulated beside the clean run, solved, and put in the stress table; a fault
the loader refuses is recorded as an error and the campaign goes on."""
from __future__ import annotations

import json

import pytest
import yaml

pytest.importorskip("skinav_graph.solvers.ekf", reason="the EKF solver is not installed")

from skinav_graph.app.campaign import load_campaign, run_campaign  # noqa: E402
from skinav_graph.core.errors import ConfigError  # noqa: E402
from skinav_graph.report.tables import stress_matrix_markdown, stress_table  # noqa: E402
from helpers.paths import CONFIGS  # noqa: E402



@pytest.fixture(scope="module")
def stress(tmp_path_factory):
    return run_campaign(CONFIGS / "ci_stress_campaign.yaml", out_dir=tmp_path_factory.mktemp("stress") / "out")


def test_fault_axis_runs_end_to_end_and_fills_the_stress_table(stress):
    res, out = stress, stress.out_dir
    faults = [f.name for f in res.config.faults]
    assert [r["fault"] for r in res.records] == ["clean"] + faults           # one cell per run variant
    # each fault run is simulated with its overrides merged over runs.simulation, and says so in its run.yaml
    meta = yaml.safe_load((out / "runs/imu_time_offset_20ms/giant_slalom_seed1/run.yaml").read_text())["metadata"]
    assert meta["settings"]["imu_time_offset_s"] == 0.02 and meta["settings"]["static_duration_s"] == 60.0
    assert meta["faults"]["time_offsets"]["imu_minus_gps_s"] == 0.02
    clean_meta = yaml.safe_load((out / "runs/giant_slalom_seed1/run.yaml").read_text())["metadata"]
    assert clean_meta["settings"]["imu_time_offset_s"] == 0.0
    # the paper's tables use the clean run only
    assert res.tables["table2"]["ekf_rts"]["GNSS throughout"]["runs"] == 1
    rows = {r["fault"]: r for r in res.tables["stress"]["rows"]}
    assert list(rows) == ["clean"] + faults
    clean = rows["clean"]
    assert clean["verdict"] in ("pass", "fail") and clean["position_rms_ratio"] == pytest.approx(1.0)
    burst = rows["gnss_multipath_8m_10fixes"]
    # ratio = fault / clean of the very numbers in the records
    rec = next(r for r in res.records if r["fault"] == "gnss_multipath_8m_10fixes")["solutions"]["ekf_rts"]
    assert burst["position_max"] == pytest.approx(max(rec["max"][k] for k in ("e", "n", "h")))
    assert burst["position_max_ratio"] == pytest.approx(burst["position_max"] / clean["position_max"])
    assert burst["position_max_clean"] == clean["position_max"] and burst["runs"] == 1
    lo, hi = burst["nees_bounds"]
    assert lo == pytest.approx(2.700, abs=1e-3) and hi == pytest.approx(19.023, abs=1e-3)   # χ²(9), one run
    assert burst["verdict"] == ("pass" if not burst["reasons"] else "fail")
    # the stray stamp stops the loader: an error with the file and line, not a stopped campaign
    stray = rows["imu_stray_stamp"]
    assert stray["verdict"] == "error" and stray["runs"] == 0
    assert "imu.csv" in stray["reasons"][0] and ".partial" not in stray["reasons"][0]
    # written everywhere
    saved = json.loads((out / "tables.json").read_text(encoding="utf-8"))
    assert [r["fault"] for r in saved["stress"]["rows"]] == ["clean"] + faults
    assert (out / "stress.csv").read_text().count("\n") == 1 + len(rows)
    md = (out / "campaign_report.md").read_text(encoding="utf-8")
    assert "Stress table" in md and "imu_time_offset_20ms" in md and "fault imu_stray_stamp" in md
    assert "Stress table" in (out / "tables.md").read_text(encoding="utf-8")
    assert (out / "campaign_figures" / "stress.png").stat().st_size > 5000


def test_stress_table_verdicts_from_hand_made_records():
    def rec(fault, scale, nees=9.0, failed=None):
        m = {"rms": {k: scale for k in ("e", "n", "h", "ve", "vn", "vd", "roll", "pitch", "heading")},
             "max": {k: 3 * scale for k in ("e", "n", "h", "ve", "vn", "vd", "roll", "pitch", "heading")},
             "nees": {"mean": nees, "dof": 9}}
        return {"run": "r1", "fault": fault, "max_ratio": 2.0, "outage_s": 0.0, "magnetometer": True,
                "solutions": {} if failed else {"s": m}, "final": {} if failed else {"s": "s"},
                "failed": {"s": failed} if failed else {}}
    records = [rec("clean", 1.0), rec("mild", 1.9), rec("bad", 2.5, nees=40.0), rec("crash", 1.0, failed="boom")]
    t = stress_table(records, ["mild", "bad", "crash"])
    rows = {r["fault"]: r for r in t["rows"]}
    assert stress_matrix_markdown(t).splitlines()[2:] == ["| mild | ×1.9 pass |", "| bad | ×2.5 fail |",
                                                          "| crash | error |"]
    assert rows["mild"]["verdict"] == "pass" and rows["mild"]["velocity_max_ratio"] == pytest.approx(1.9)
    assert rows["mild"]["attitude_rms"] == pytest.approx(1.9 * 3 ** 0.5)       # root-sum-square of the axes
    assert rows["bad"]["verdict"] == "fail" and any("NEES 40.0" in x for x in rows["bad"]["reasons"])
    assert rows["crash"]["verdict"] == "error" and rows["crash"]["reasons"] == ["r1: boom"]
    # a run variant's clean run is its own row and the baseline of its faults only
    variant = [dict(rec("clean", 2.0), run="r1_v", variant="v"), dict(rec("mild @v", 2.2), run="r1_v", variant="v")]
    rows = {r["fault"]: r for r in stress_table(records + variant, ["mild", "mild @v"])["rows"]}
    assert list(rows) == ["clean", "clean @v", "mild", "mild @v"]
    assert rows["clean @v"]["position_rms"] == pytest.approx(2.0 * 3 ** 0.5) and rows["clean"]["runs"] == 1
    assert rows["mild @v"]["position_rms_ratio"] == pytest.approx(1.1) and rows["mild"]["position_rms_ratio"] == pytest.approx(1.9)


def test_bad_fault_declarations_name_the_key(tmp_path):
    base = {"name": "x", "runs": {"scenarios": ["giant_slalom"], "simulation": {"static_duration_s": 60.0}},
            "magnetometer": [True]}
    for faults, key, text in (
            ([{"name": "clean"}], "faults[0].name", "other than 'clean'"),
            ([{"name": "a"}, {"name": "a"}], "faults[1].name", "new name"),
            ([{"name": "a", "simulation": {"imu_time_ofset_s": 0.02}}], "faults[0].simulation.imu_time_ofset_s",
             "imu_time_offset_s"),
            ([{"name": "a", "simulation": {"origin": {"lat_deg": 99.0}}}], "faults[0].simulation.origin.lat_deg", "89"),
            ([{"name": "a", "simulation": {"imu_overrides": {"gyro_rang_dps": 150}}}],
             "faults[0].simulation.imu_overrides.gyro_rang_dps", "gyro_range_dps"),
            ([{"name": "a", "magnetometer": [False]}], "faults[0].magnetometer", "subset")):
        p = tmp_path / "c.yaml"
        p.write_text(yaml.safe_dump({**base, "faults": faults}))
        with pytest.raises(ConfigError) as e:
            load_campaign(p)
        assert e.value.key_path == key and text in str(e.value)
    # nested sections merge key by key over runs.simulation
    p.write_text(yaml.safe_dump({**base, "runs": {**base["runs"], "simulation": {"origin": {"lat_deg": 46.0}}},
                                 "faults": [{"name": "a", "simulation": {"origin": {"lon_deg": 8.0}}}]}))
    from skinav_graph.app.campaign import fault_simulation
    cfg = load_campaign(p)
    assert fault_simulation(cfg, cfg.faults[0]) == {"origin": {"lat_deg": 46.0, "lon_deg": 8.0}}


def test_combined_faults_and_pairs_expand_on_their_run_variants(tmp_path):
    """A combination injects its faults together (fault-record lists joined, other values the later fault's), is
    limited by the largest of its parts' max_ratio and solved with the campaign's magnetometer settings unless
    every part is limited; pairs cross the named faults; both are simulated on the variant named, beside its own
    clean run."""
    from skinav_graph.app.campaign import expanded_faults, fault_label, fault_simulation, grid
    base = {"name": "x", "runs": {"scenarios": ["giant_slalom"], "simulation": {"static_duration_s": 60.0},
                                  "variants": [{"name": "consumer", "simulation": {"imu_profile": "consumer_mems"}}]},
            "magnetometer": [False, True], "solvers": ["ekf_rts"], "outages": {"durations_s": [0.0]},
            "faults": [{"name": "gap", "simulation": {"imu_gaps": [{"start_s": 20.0, "duration_s": 0.3}]},
                        "max_ratio": 2.0, "variants": ["base", "consumer"]},
                       {"name": "gap2", "simulation": {"imu_gaps": [{"start_s": 30.0, "duration_s": 0.5}],
                                                       "imu_time_offset_s": 0.01}},
                       {"name": "mag", "simulation": {"mag_overrides": {"disturbance_count": 6}},
                        "magnetometer": [True]},
                       {"name": "all", "combine": ["gap", "gap2", "mag"], "simulation": {"imu_time_offset_s": 0.02},
                        "variants": ["consumer"]}],
            "pairs": {"faults": ["gap", "gap2", "mag"], "variants": ["consumer"]}}
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump(base))
    cfg = load_campaign(p)
    faults = {f.name: f for f in expanded_faults(cfg)}
    assert list(faults) == ["gap", "gap2", "mag", "all", "gap+gap2", "gap+mag", "gap2+mag"]
    a = faults["all"]
    assert [g["start_s"] for g in a.simulation["imu_gaps"]] == [20.0, 30.0]
    assert a.simulation["imu_time_offset_s"] == 0.02 and a.simulation["mag_overrides"] == {"disturbance_count": 6}
    assert a.max_ratio == 2.0 and a.magnetometer is None and a.variants == ("consumer",)
    assert faults["gap2+mag"].max_ratio == 1.5 and faults["gap2"].max_ratio == 1.5
    sim = fault_simulation(cfg, faults["gap+gap2"], "consumer")
    assert sim["imu_profile"] == "consumer_mems" and sim["static_duration_s"] == 60.0 and len(sim["imu_gaps"]) == 2
    assert fault_label("gap", "base") == "gap" and fault_label("gap", "consumer") == "gap @consumer"
    cells = grid(cfg, {"r": "r.yaml", "r_consumer": "rc.yaml"},
                 {"r": {"gap": "g.yaml"}, "r_consumer": {"gap @consumer": "gc.yaml", "mag @consumer": "mc.yaml"}},
                 {"r": "base", "r_consumer": "consumer"})
    by = {(c.run_label, c.fault): c for c in cells}
    assert by[("r_consumer", "gap @consumer")].max_ratio == 2.0 and by[("r_consumer", "gap @consumer")].variant == "consumer"
    assert sorted(c.magnetometer for c in cells if c.fault == "mag @consumer") == [True]
    for bad, key in ((dict(base, pairs={"faults": ["nope"]}), "pairs.faults[0]"),
                     (dict(base, faults=base["faults"][:3] + [dict(base["faults"][3], combine=["later"])]),
                      "faults[3].combine[0]"),
                     (dict(base, faults=[dict(base["faults"][0], variants=["pro"])], pairs=None),
                      "faults[0].variants[0]")):
        p.write_text(yaml.safe_dump(bad))
        with pytest.raises(ConfigError) as e:
            load_campaign(p)
        assert e.value.key_path == key
