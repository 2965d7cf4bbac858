"""Every command runs from the command line; bad input gives one line, exit status 2 and nothing written."""
import json
import subprocess
import sys

import pytest
import yaml

from skinav_graph import __version__
from skinav_graph.cli import main

SHORT = {"static_duration_s": 60.0, "end_static_s": 3.0}


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    """A short simulated giant-slalom run folder (1-minute static phase)."""
    d = tmp_path_factory.mktemp("cli")
    settings = d / "sim.yaml"
    settings.write_text(yaml.safe_dump(SHORT))
    assert main(["simulate", "--scenario", "giant_slalom", "--seed", "3", "--settings", str(settings),
                 "--out", str(d / "run"), "--quiet"]) == 0
    return d / "run" / "run.yaml"


def test_help_and_version_from_a_real_process():
    r = subprocess.run([sys.executable, "-m", "skinav_graph", "--help"], capture_output=True, text=True)
    assert r.returncode == 0
    for cmd in ("simulate", "solve", "demo", "campaign", "view", "info"):
        assert cmd in r.stdout
    r = subprocess.run([sys.executable, "-m", "skinav_graph", "--version"], capture_output=True, text=True)
    assert r.stdout.strip() == f"skinav_graph {__version__}"


def test_simulate_writes_a_folder_that_info_and_solve_accept(short_run, tmp_path, capsys):
    assert main(["info", str(short_run)]) == 0
    assert "run giant_slalom_seed3" in capsys.readouterr().out
    out = tmp_path / "sol"
    assert main(["solve", str(short_run), "--solver", "ekf_rts", "--out", str(out), "--no-report", "--quiet"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) == {"ekf_forward", "ekf_rts"}
    assert metrics["ekf_rts"]["rms"]["e"] < 1.0
    assert (out / "config_resolved.yaml").exists() and (out / "ekf_rts.csv").exists()
    assert not (out / "report.html").exists()


def test_solve_prints_nees_and_rms_of_error_over_sigma(short_run, tmp_path, capsys):
    out = tmp_path / "sol"
    capsys.readouterr()
    assert main(["solve", str(short_run), "--solver", "ekf_rts", "--out", str(out), "--no-report"]) == 0
    err = capsys.readouterr().err.splitlines()
    metrics = json.loads((out / "metrics.json").read_text())
    header = next(ln for ln in err if ln.startswith("RMS over the motion part")).split()[5:]
    for name in ("ekf_forward", "ekf_rts"):
        row = err.index(next(ln for ln in err if ln.startswith(f"  {name} ")))
        z = err[row + 1]                                   # one line per solution, under its RMS row
        assert z.startswith("    RMS(e/σ) ")
        values, nees = z.split("   NEES ")
        assert [float(v) for v in values.split()[1:]] == [round(metrics[name]["norm_rms"][k], 2) for k in header]
        m = metrics[name]["nees"]
        lo, hi = m["bounds_95"]
        verdict = "within" if lo <= m["mean"] <= hi else ("above: σ too small" if m["mean"] > hi else "below")
        assert nees.startswith(f"{m['mean']:.2f}, dof 9, 95 % {lo:.1f}–{hi:.1f}: {verdict}")


def _fails(argv, capsys, *fragments):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    for f in fragments:
        assert f in err[0], err[0]


def test_bad_scenario_and_settings(tmp_path, capsys):
    _fails(["simulate", "--scenario", "giant_slalomm", "--out", str(tmp_path / "x")], capsys,
           "key 'scenario'", "giant_slalom")
    bad = tmp_path / "sim.yaml"
    bad.write_text("static_duration: 60\n")
    _fails(["simulate", "--scenario", "downhill", "--settings", str(bad), "--out", str(tmp_path / "y")], capsys,
           "static_duration", "did you mean 'static_duration_s'")
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_bad_config_and_solver_write_nothing(short_run, tmp_path, capsys):
    cfg = yaml.safe_load(short_run.read_text())
    cfg["solve"] = {"solvers": ["ekf_rts"], "ekf": {"gating_probabilty": 0.99}}
    p = short_run.parent / "bad.yaml"
    p.write_text(yaml.safe_dump(cfg))
    _fails(["solve", str(p), "--out", str(tmp_path / "o1")], capsys, "bad.yaml", "solve.ekf.gating_probabilty")
    _fails(["solve", str(short_run), "--solver", "kalman", "--out", str(tmp_path / "o2")], capsys, "solve.solvers", "kalman")
    _fails(["solve", str(tmp_path / "none.yaml"), "--out", str(tmp_path / "o3")], capsys, "not found")
    assert not any(tmp_path.iterdir())


def test_corrupt_data_file_names_file_and_line(short_run, tmp_path, capsys):
    import shutil
    d = tmp_path / "run"
    shutil.copytree(short_run.parent, d)
    lines = (d / "gnss.csv").read_text().splitlines()
    lines[7] = lines[7].replace(",", ",nan,", 1)
    (d / "gnss.csv").write_text("\n".join(lines) + "\n")
    _fails(["solve", str(d / "run.yaml"), "--solver", "ekf_rts", "--out", str(tmp_path / "o")], capsys,
           "gnss.csv, line 8", "expected 15 comma-separated values")
    assert not (tmp_path / "o").exists()


def test_view_missing_recording(tmp_path, capsys):
    _fails(["view", str(tmp_path / "nothing.rrd")], capsys, "nothing.rrd")


def test_outages_without_a_qualifying_withheld_fix_still_write_every_output(short_run, tmp_path, capsys):
    # no reference, outage windows, only float fixes withheld: said so in metrics.json and the printout
    import shutil
    d = tmp_path / "run"
    shutil.copytree(short_run.parent, d)
    cfg = yaml.safe_load((d / "run.yaml").read_text())
    del cfg["inputs"]["reference"]
    cfg["scenario"]["outages"] = [{"start_s": 10.0, "duration_s": 5.0, "relative_to": "motion_start"}]
    (d / "run.yaml").write_text(yaml.safe_dump(cfg))
    out = tmp_path / "sol"
    assert main(["solve", str(d / "run.yaml"), "--solver", "ekf_rts", "--out", str(out), "--no-report"]) == 0
    err = capsys.readouterr().err
    assert "not scored: no reference trajectory, and none of the 5 GNSS fixes withheld by the outage windows has " \
           "quality <= 1 (evaluation.points_max_quality; withheld qualities: 2): positions not scored" in err
    note = json.loads((out / "metrics.json").read_text())
    assert note["scored"] is False and "none of the 5 GNSS fixes withheld" in note["note"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["metrics_available"] is False and summary["metrics_note"] == note["note"]
    assert (out / "ekf_rts.csv").exists() and (out / "innovations_ekf_rts_gnss_pos.csv").exists()


def test_demo_runs_twice_into_its_own_folder(tmp_path, capsys):
    out = tmp_path / "demo_out"
    for _ in range(2):
        assert main(["demo", "--out", str(out), "--solver", "ekf_rts", "--quiet"]) == 0
    from skinav_graph.io.outdir import MARKER_NAME, read_marker
    assert read_marker(out)["command"] == "demo" and read_marker(out / "solution")["command"] == "solve"
    assert sorted(p.name for p in out.iterdir()) == [MARKER_NAME, "run", "solution"]
    assert (out / "solution" / "ekf_rts.csv").exists()


def test_solve_prints_and_writes_the_estimated_calibration(short_run, tmp_path, capsys):
    """model.time_offset.estimate: true in run.yaml: the time offsets and the local field of each solver are
    printed in one line and written to summary.json under the same keys."""
    import shutil
    d = tmp_path / "run"
    shutil.copytree(short_run.parent, d)
    cfg = yaml.safe_load((d / "run.yaml").read_text())
    cfg["model"] = {"time_offset": {"estimate": True}}
    (d / "run.yaml").write_text(yaml.safe_dump(cfg))
    out = tmp_path / "sol"
    assert main(["solve", str(d / "run.yaml"), "--solver", "ekf_rts", "--out", str(out), "--no-report"]) == 0
    err = capsys.readouterr().err
    line = next(ln for ln in err.splitlines() if ln.startswith("ekf_rts: IMU late against GNSS by"))
    assert " ms; magnetometer against IMU " in line and "; local field against WMM: declination " in line
    cal = json.loads((out / "summary.json").read_text())["solvers"]["ekf_rts"]["stats"]["calibration"]
    assert abs(cal["time_offset_gnss_s"]) < 3 * cal["time_offset_gnss_sigma_s"] < 0.01
    assert set(cal["local_field"]) >= {"declination_deg", "declination_sigma_deg", "inclination_deg",
                                       "magnitude_uT", "field_n_uT"}
