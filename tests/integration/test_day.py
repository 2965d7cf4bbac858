"""A simulated training day: continuous truth and sensor errors across pieces, runs found where they are, the
``day`` command end to end (run folders, solutions, index), and bad day files."""
from __future__ import annotations

import csv

import numpy as np
import pytest

from skinav_graph.models import strapdown
from skinav_graph.cli import main
from skinav_graph.app.config import load_config
from skinav_graph.data.samples import ImuSamples
from skinav_graph.app.day.recording import write_simulated_day
from skinav_graph.io.columnar import read_solution
from skinav_graph.app.loader import load_run
from skinav_graph.nav.rotations import R_from_quat_wxyz, attitude_error_n
from skinav_graph.sim import SimulationSettings
from skinav_graph.sim.day import DaySimulationSettings, simulate_day


def _concat(chunks, name):
    return np.concatenate([getattr(c, name) for c in chunks])


def test_error_free_day_is_one_smooth_truth_across_its_pieces():
    day = simulate_day(DaySimulationSettings(runs=2, queue_s=20.0, simulation=SimulationSettings(sensor_errors=False)))
    chunks = list(day.chunks())
    assert [c.kind for c in chunks] == ["run", "walk", "stand", "lift", "walk", "run"]
    t = _concat(chunks, "imu_t_s")
    assert np.allclose(np.diff(t), 0.01) and t[-1] == pytest.approx(day.duration_s)
    R = R_from_quat_wxyz(_concat(chunks, "ref_quat_nb_wxyz"))
    p_ref, v_ref = _concat(chunks, "ref_pos_n"), _concat(chunks, "ref_vel_n")
    p, v, Rs = strapdown.integrate(day.frame, ImuSamples(t, _concat(chunks, "specific_force_s"),
                                                         _concat(chunks, "angular_rate_s")), 0, p_ref[0], v_ref[0], R[0])
    assert np.linalg.norm(p - p_ref, axis=1).max() < 3e-3             # 0.13 mm measured
    assert np.linalg.norm(v - v_ref, axis=1).max() < 1e-6             # 5e-8 m/s
    assert np.degrees(np.linalg.norm(attitude_error_n(Rs, R), axis=1)).max() < 1e-7
    lift = next(c for c in chunks if c.kind == "lift")
    speed = np.linalg.norm(lift.ref_vel_n, axis=1)
    assert speed.max() == pytest.approx(4.5, abs=1e-6) and lift.ref_pos_n[-1, 2] < -250.0 + lift.ref_pos_n[0, 2]


def test_sensor_errors_continue_across_pieces():
    day = simulate_day(DaySimulationSettings(runs=2, queue_s=20.0), seed=5)
    chunks = list(day.chunks())
    gb = _concat(chunks, "ref_gyro_bias_b")
    step = np.abs(np.diff(gb, axis=0)).max(axis=1)
    joins = np.cumsum([len(c.imu_t_s) for c in chunks])[:-1] - 1
    assert step[joins].max() < 5 * np.median(step)        # no jump where the pieces meet
    assert np.abs(gb[0] - gb[-1]).max() < 0.05            # one turn-on bias all day (in-run part: 15 °/h)


@pytest.fixture(scope="module")
def day_folder(tmp_path_factory):
    root = tmp_path_factory.mktemp("day")
    day = simulate_day(DaySimulationSettings(runs=2, queue_s=30.0), seed=2)
    return write_simulated_day(root / "rec", day), day


def test_recording_loads_as_a_run(day_folder):
    path, day = day_folder
    run = load_run(load_config(path.parent / "recording.yaml"), path.parent / "recording.yaml")
    assert run.imu.t_s[-1] == pytest.approx(day.duration_s) and run.reference is not None
    assert len(run.gnss) == int(day.duration_s) + 1 and run.mag is not None


def test_day_command_finds_solves_and_indexes_the_runs(day_folder, tmp_path, capsys):
    path, day = day_folder
    cfg = tmp_path / "day.yaml"
    cfg.write_text(f"name: test day\nrecording: {path.parent / 'recording.yaml'}\nsolvers: [graph_batch]\n"
                   "workers: 2\noutput: {solution_format: parquet}\n")
    assert main(["day", str(cfg), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    out = tmp_path / "out"
    rows = list(csv.DictReader((out / "index.csv").open()))
    assert len(rows) == len(day.runs) == 2
    for row, truth in zip(rows, day.runs):
        assert abs(float(row["start_s"]) - truth.start_s) <= 2.0                     # push-off found
        assert abs(float(row["duration_s"]) - (truth.end_s - truth.start_s)) <= 3.0
        assert 250.0 < float(row["vertical_drop_m"]) < 350.0 and 55 < float(row["top_speed_kmh"]) < 75
        assert row["gates_crossed"] == "32" and 45.0 < float(row["gate_time_s"]) < 55.0
        assert float(row["position_rms_m"]) < 1.0 and row["solution"] == "graph_batch"
        sol = read_solution(out / row["folder"] / "solution" / "graph_batch.parquet")
        assert sol.t_s[0] == 0.0 and len(sol) > 100 * 60
    kinds = [r["kind"] for r in csv.DictReader((out / "segments.csv").open())]
    assert kinds.count("descent") == 2 and kinds.count("lift") == 1
    assert "<table>" in (out / "index.html").read_text() and (out / "run_02" / "run" / "run.yaml").exists()
    assert capsys.readouterr().out.strip() == str(out)


def test_gpx_day_is_indexed_from_the_track(tmp_path):
    from helpers.gpx_files import HEAD, pt, trk
    pts = [pt(45.9, -74.27, f"2022-12-24T14:{m:02d}:{s:02d}Z", 300.0, 5, 0.0, 0) for m in range(0, 1) for s in range(0, 40)]
    lat = 45.9 - np.arange(60) * 8.0 / 111_000
    pts += [pt(la, -74.27, f"2022-12-24T14:{(40 + i) // 60:02d}:{(40 + i) % 60:02d}Z", 300.0 - 2.0 * (i + 1), 5, 8.0, 180)
            for i, la in enumerate(lat)]
    pts += [pt(lat[-1], -74.27, f"2022-12-24T14:{(100 + i) // 60:02d}:{(100 + i) % 60:02d}Z", 180.0, 5, 0.0, 0)
            for i in range(40)]
    (tmp_path / "t.gpx").write_text(HEAD + trk("x", "Downhill", pts) + "</gpx>")
    (tmp_path / "day.yaml").write_text("name: phone\ntrack: t.gpx\n")
    assert main(["day", str(tmp_path / "day.yaml"), "--quiet"]) == 0
    rows = list(csv.DictReader((tmp_path / "day_out" / "index.csv").open()))
    assert len(rows) == 1 and rows[0]["solution"] == "gnss" and rows[0]["start_utc"] in ("2022-12-24T14:00:39Z", "2022-12-24T14:00:40Z")   # ±1 s: the 3 s speed window
    assert abs(float(rows[0]["vertical_drop_m"]) - 120.0) <= 4.0 and float(rows[0]["top_speed_kmh"]) == 28.8


@pytest.mark.parametrize("text, fragment", [
    ("name: x\n", "give either recording"),
    ("name: x\nrecording: r.yaml\ntrack: t.gpx\n", "give either recording"),
    ("name: x\nrecording: r.yaml\nsegmentation: {window: 3}\n", "key 'segmentation.window': unknown key 'window'; did you mean 'window_s'?"),
    ("name: x\nrecording: r.yaml\nsolvers: [graph]\n", "key 'solvers[0]': unknown solver 'graph'"),
    ("name: x\nrecording: missing.yaml\n", "missing.yaml: file not found (from recording in day.yaml)"),
])
def test_bad_day_files_fail_with_one_line_and_write_nothing(tmp_path, capsys, text, fragment):
    (tmp_path / "day.yaml").write_text(text)
    assert main(["day", str(tmp_path / "day.yaml"), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    assert fragment in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_day_refuses_to_write_over_its_recording(day_folder, tmp_path, capsys):
    path, _ = day_folder
    before = sorted(p.name for p in path.parent.iterdir())
    assert main(["day", str(path), "--out", str(path.parent), "--quiet"]) == 2
    assert "is the folder of the input file" in capsys.readouterr().err
    assert sorted(p.name for p in path.parent.iterdir()) == before
