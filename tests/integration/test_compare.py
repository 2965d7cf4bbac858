"""compare: a simulated run against a time-scaled copy of itself (the same line 5 % faster: every time
difference known) and against itself (zero), through solve output folders and the CLI; bad folders."""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from skinav_graph.cli import main
from skinav_graph.app.config import config_from_dict
from skinav_graph.data.samples import Trajectory
from skinav_graph.nav.earth import LocalFrame
from skinav_graph.evaluate.compare import project_onto_line
from skinav_graph.app.outputs import write_solve_outputs
from skinav_graph.sim import SimulationSettings, simulate
from skinav_graph.data.solution import SolverOutput

from helpers.small_runs import made_stats

K = 1.05          # speed scale of run b: it passes every point of run a's line in 1/K of the time


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    root = tmp_path_factory.mktemp("cmp")
    run = simulate("giant_slalom", seed=1, settings=SimulationSettings(static_duration_s=60.0, with_magnetometer=False))
    ref, t0 = run.reference, run.motion_start_s
    m = ref.t_s >= t0
    cov = np.broadcast_to(np.diag([0.1 ** 2] * 3 + [0.03 ** 2] * 3 + [1e-4] * 3), (int(m.sum()), 9, 9))
    out = {}
    shifted = LocalFrame(run.frame.lat0_deg + 0.005, run.frame.lon0_deg - 0.004, run.frame.h0_m + 30.0)
    for name, k, frame in (("a", 1.0, run.frame), ("b", K, run.frame), ("c", 1.0, shifted)):
        pos = frame.to_n(*run.frame.to_geodetic(ref.pos_n[m]))         # c: the same run, another origin
        tr = Trajectory(t0 + (ref.t_s[m] - t0) / k, pos, ref.vel_n[m] * k, ref.quat_nb_wxyz[m], cov)
        r = run.replace(name=f"run_{name}", motion_end_s=t0 + (run.motion_end_s - t0) / k, frame=frame,
                        gates=None if name == "c" else run.gates)
        cfg = config_from_dict({"name": r.name, "inputs": {"imu": {"file": "i"}, "gnss": {"file": "g"}},
                                "output": {"report": False}})
        write_solve_outputs(root / name, r, {"graph_batch": SolverOutput("graph_batch", {"graph_batch": tr},
                                                                         "graph_batch", made_stats())}, {}, "# cfg\n", cfg)
        out[name] = root / name
    return root, out, run


def _rows(path):
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def test_a_faster_copy_is_ahead_by_the_known_time(folders, capsys):
    root, f, run = folders
    assert main(["compare", str(f["a"]), str(f["b"]), "--out", str(root / "ab")]) == 0
    out = root / "ab"
    assert {"compare.html", "compare.md", "compare.json", "runs.csv", "sections.csv", "turns.csv",
            "along_course.csv", "compare_figures"} <= {p.name for p in out.iterdir()}
    data = json.loads((out / "compare.json").read_text(encoding="utf-8"))
    gt = np.array(run.metadata["truth"]["gate_times_s"])
    c = data["comparisons"][0]
    # run time from the first to the last gate: (1/K − 1) of run a's
    assert c["run_time_delta_s"] == pytest.approx((gt[-1] - gt[0]) * (1 / K - 1), abs=2e-3)
    assert c["run_time_significant"] and c["time_counted_from"] == "gate G01"
    sections = _rows(out / "sections.csv")
    assert len(sections) == len(gt) - 1
    np.testing.assert_allclose([float(r["delta_time_s"]) for r in sections], np.diff(gt) * (1 / K - 1), atol=2e-3)
    assert all(r["significant_time_s"] == "True" for r in sections)
    np.testing.assert_allclose([float(r["delta_min_radius_m"]) for r in sections], 0.0, atol=0.05)   # same line
    # the 3-D speed is K times run a's at every point
    along = _rows(out / "along_course.csv")
    s = np.array([float(r["s_m"]) for r in along])
    dv = np.array([float(r["dspeed_3d_mps"]) for r in along])
    v_a = np.linalg.norm(run.reference.vel_n, axis=1)
    mid = (s > 100) & (s < 700)
    assert np.all(dv[mid] > 0.04 * 15.0) and np.median(dv[mid] / (K - 1)) == pytest.approx(np.median(v_a[v_a > 5]), rel=0.1)
    dt = np.array([float(r["dt_s"]) for r in along])
    assert np.all(np.diff(dt[mid]) < 0)                                  # losing time steadily
    turns = _rows(out / "turns.csv")
    assert len(turns) >= len(gt) - 1 and all(r["label"] == r["baseline_label"] for r in turns)
    html = (out / "compare.html").read_text(encoding="utf-8")
    assert "run_b" in html and "Sectors: run_b − run_a" in html and "<script" not in html
    assert "−2.3" in html or "-2.3" in html
    err = capsys.readouterr().err
    assert "(significant)" in err


def test_a_run_against_itself_differs_by_nothing(folders):
    root, f, _ = folders
    assert main(["compare", str(f["a"]), str(f["a"]), "--out", str(root / "aa"), "--quiet"]) == 0
    data = json.loads((root / "aa" / "compare.json").read_text(encoding="utf-8"))
    c = data["comparisons"][0]
    assert c["run"] == "run_a (a)" and c["baseline"] == "run_a"
    assert c["run_time_delta_s"] == 0.0 and not c["run_time_significant"]
    for r in c["sections"]["rows"] + c["turns"]["rows"]:
        assert r["delta_time_s"] == 0.0 and not r["significant_time_s"]
    along = _rows(root / "aa" / "along_course.csv")
    np.testing.assert_allclose([float(r["dt_s"]) for r in along], 0.0, atol=1e-9)


def test_runs_with_different_origins_meet_in_the_baseline_frame(folders):
    root, f, _ = folders
    assert main(["compare", str(f["a"]), str(f["c"]), "--out", str(root / "ac"), "--quiet"]) == 0
    c = json.loads((root / "ac" / "compare.json").read_text(encoding="utf-8"))["comparisons"][0]
    assert abs(c["run_time_delta_s"]) < 1e-3 and c["time_counted_from"] == "gate G01"   # a's gates serve both
    along = _rows(root / "ac" / "along_course.csv")
    assert np.max(np.abs([float(r["lateral_m"]) for r in along])) < 0.01
    np.testing.assert_allclose([float(r["dt_s"]) for r in along], 0.0, atol=1e-3)


def test_bad_folders_give_one_clear_line(folders, tmp_path, capsys):
    _, f, _ = folders
    assert main(["compare", str(f["a"]), str(tmp_path / "nowhere"), "--out", str(tmp_path / "o")]) == 2
    assert "nowhere: not a folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["compare", str(f["a"]), str(tmp_path / "empty"), "--out", str(tmp_path / "o")]) == 2
    assert "summary.json: missing" in capsys.readouterr().err
    assert main(["compare", str(f["a"]), "--out", str(tmp_path / "o")]) == 2
    assert "at least two" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()                                 # nothing half-written


def test_projection_onto_a_line():
    line = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])     # north 10 m, then east 10 m
    s, lat = project_onto_line(line, np.array([[5.0, -1.0], [11.0, 4.0], [-2.0, 0.0]]))
    np.testing.assert_allclose(s, [5.0, 14.0, 0.0])
    np.testing.assert_allclose(lat, [-1.0, -1.0, 0.0])           # west of the first leg, north of the second
