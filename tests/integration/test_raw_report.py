"""What a tightly coupled solve shows the user (issue 18, item 6): the report's satellites along the course, the
masked sky on the course map, the sky plot, the residuals per satellite and the receiver clock; the Rerun
recording's entities of the same; the innovation CSVs with their satellite, summary.json and the printout. A
loosely coupled report has none of it.

One simulated giant slalom with raw GNSS and a 15 s masked section that keeps 2 satellites (a receiver makes no fix
there), solved by the tightly coupled EKF with the receiver's fixes beside the raw measurements."""
from __future__ import annotations

import csv
import io
import json

import numpy as np
import pytest
import yaml

from skinav_graph.app.config import config_from_dict
from skinav_graph.app.outputs import innovations_bytes, write_solve_outputs
from skinav_graph.core.settings import from_mapping
from skinav_graph.evaluate.sky import counts_with_gaps, few_satellite_windows, masked_sections, sky_tracks
from skinav_graph.problem.problem import prepare_problem
from skinav_graph.problem.settings import ModelSettings
from skinav_graph.report import figures as F
from skinav_graph.report import single
from skinav_graph.report.document import fmt
from skinav_graph.sim import SimulationSettings, simulate
from skinav_graph.solvers.registry import run_solver

from helpers.report_cases import make_outputs, make_run

KEEP = 2
SIM = {"raw_gnss": {}, "static_duration_s": 60.0,
       "sky": {"masked_sections": [{"start_s": 15.0, "duration_s": 15.0, "keep_satellites": KEEP,
                                    "relative_to": "motion_start"}]}}
RAW_FIGURES = {"satellites", "sky", "satellite_residuals_ekf_rts", "receiver_clock"}


@pytest.fixture(scope="module")
def tight():
    run = simulate("giant_slalom", seed=3, settings=from_mapping(SimulationSettings, SIM))
    problem = prepare_problem(run, from_mapping(ModelSettings, {"gnss": {"coupling": "tight"},
                                                                "raw_gnss": {"with_fixes": True}}))
    out = run_solver("ekf_rts", problem)
    assert out.satellite_use() is not None and out.clock is not None
    return run, {"ekf_rts": out}


@pytest.fixture(scope="module")
def report(tight):
    run, outputs = tight
    return single.build_report(run, outputs, {})


def _axes(fig, gid):
    return next(a for a in fig.axes if a.get_gid() == gid)


def test_the_section_is_where_the_solver_had_the_kept_satellites(tight):
    run, outputs = tight
    use = outputs["ekf_rts"].satellite_use()
    (sec,) = masked_sections(run)
    assert (sec.start_s, sec.end_s, sec.keep) == (run.motion_start_s + 15.0, run.motion_start_s + 30.0, KEEP)
    inside = sec.contains(use.t_s)
    assert inside.sum() == 15                                          # 1 Hz raw epochs
    assert use.used[inside].max() <= KEEP and use.used[~inside].min() > 4
    (few,) = few_satellite_windows(use)                                # the same stretch, from the counts alone
    assert few.start_s == pytest.approx(sec.start_s) and few.end_s == pytest.approx(sec.end_s)
    # every innovation row is one satellite at one epoch, counted once
    counts = use.counts
    for inn in outputs["ekf_rts"].innovations:
        if inn.kind in ("pseudorange", "range_rate"):
            assert sum(c[inn.kind]["used"] + c[inn.kind]["rejected"] for c in counts.values()) == len(inn)
            assert sum(c[inn.kind]["rejected"] for c in counts.values()) == int((~inn.accepted).sum())


def test_report_has_the_raw_gnss_figures_and_tables(tight, report):
    run, outputs = tight
    out = outputs["ekf_rts"]
    names = [b.name for b in report.figures]
    assert RAW_FIGURES <= set(names)
    assert names.index("satellites") == names.index("course_map") + 1          # the coach's part, after the map
    md = report.to_markdown(single.FIGURE_DIR)
    assert "## Raw GNSS (tightly coupled)" in md and "Masked sky: " in md
    assert f"| masked sky (simulated) | {run.motion_start_s + 15:.1f}–{run.motion_start_s + 30:.1f} s (15 s, {KEEP} " \
           "satellites kept) |" in md
    use = out.satellite_use()
    table = next(b for b in report.blocks if b.kind == "table" and b.headers[:2] == ["satellite", "epochs used"])
    assert [r[0] for r in table.rows] == sorted(use.satellites, key=lambda s: ("GEC".find(s[0]), int(s[1:])))
    for r in table.rows:
        c = use.counts[r[0]]
        assert r[1] == str(use.epochs_used[r[0]])
        assert r[3] == f"{c['range_rate']['rejected']} of {c['range_rate']['used'] + c['range_rate']['rejected']}"
    clock = next(b for b in report.blocks if b.kind == "table" and b.headers[:2] == ["solver", "epochs"])
    assert clock.rows[0][1] == str(len(out.clock.t_s))
    assert clock.rows[0][3].startswith(fmt(float(np.mean(out.clock.drift_mps)), 3))
    assert "Galileo" in clock.rows[0][4] and "BeiDou" in clock.rows[0][4]


def test_the_course_map_shows_the_masked_section_and_zooms_on_it(tight):
    run, outputs = tight
    fig = F.course_map(run, outputs)
    ax = _axes(fig, "map")
    band = next(ln for ln in ax.lines if ln.get_label().startswith("masked sky (simulated section, 2 satellites"))
    path = outputs["ekf_rts"].trajectory
    (sec,) = masked_sections(run)
    k = sec.contains(path.t_s)
    u, r = F.fall_line_axes(path.pos_n[F.motion_mask(run, path.t_s)])
    np.testing.assert_allclose(band.get_xdata(), path.pos_n[k, :2] @ u)        # the path inside the section
    np.testing.assert_allclose(band.get_ydata(), path.pos_n[k, :2] @ r)
    assert any(ln.get_label() == "fewer than 4 satellites used" for ln in ax.lines)
    assert _axes(fig, "zoom1").get_title().startswith("end of the masked section")


def test_satellite_counts_figure_draws_the_counts(tight):
    run, outputs = tight
    fig = F.satellites_figure(run, outputs)
    line = next(ln for ln in _axes(fig, "satellites").lines if ln.get_label() == "ekf_rts: used")
    t, used, _ = counts_with_gaps(outputs["ekf_rts"].satellite_use())
    np.testing.assert_array_equal(line.get_xdata(), t)
    np.testing.assert_array_equal(line.get_ydata(), used)
    assert _axes(fig, "satellites_map").collections[0].get_array().min() <= KEEP


def test_sky_plot_labels_every_satellite_of_the_observations(tight):
    run, outputs = tight
    fig = F.sky_figure(run, outputs)
    sky = _axes(fig, "sky")
    tracks = sky_tracks(run, outputs["ekf_rts"].satellite_use())
    assert {t.get_text() for t in sky.texts} == set(tracks.satellites) == set(run.gnss_raw.sat.tolist())
    # radius 90° − elevation, azimuth clockwise from north
    sat = tracks.satellites[0]
    k = tracks.sat == sat
    label = next(t for t in sky.texts if t.get_text() == sat)
    th, rad = label.xy
    assert th == pytest.approx(np.radians(tracks.azimuth_deg[k][-1]))
    assert rad == pytest.approx(90.0 - tracks.elevation_deg[k][-1])


def test_report_writes_and_every_figure_is_embedded(tight, report, tmp_path):
    report.write(tmp_path, "report", single.FIGURE_DIR)
    pngs = {p.stem for p in (tmp_path / single.FIGURE_DIR).iterdir()}
    assert RAW_FIGURES <= pngs
    html = (tmp_path / "report.html").read_text(encoding="utf-8")
    assert html.count('src="data:image/png;base64,') == len(pngs)


def test_a_loosely_coupled_report_has_nothing_of_it():
    run = make_run(static_s=15.0, motion_s=30.0, end_s=3.0)
    outputs = make_outputs(run)
    doc = single.build_report(run, outputs, {})
    assert not RAW_FIGURES & {b.name for b in doc.figures}
    md = doc.to_markdown(single.FIGURE_DIR)
    assert "Raw GNSS" not in md and "Masked sky" not in md and "raw GNSS" not in md and "masked sky" not in md
    ax = _axes(F.course_map(run, outputs), "map")
    assert not any("masked" in ln.get_label() or "satellites" in ln.get_label() for ln in ax.lines)
    from skinav_graph.app.outputs import summary
    for s in summary(run, outputs, {})["solvers"].values():
        assert "satellites" not in s and "clock" not in s
    assert "sat" not in innovations_bytes(outputs["ekf_rts"].innovations_of("gnss_pos"), "ekf_rts").decode()


def test_solve_outputs_carry_the_satellites_and_the_clock(tight, tmp_path):
    run, outputs = tight
    out = outputs["ekf_rts"]
    cfg = config_from_dict({"name": run.name, "inputs": {"imu": {"file": "imu.csv"}, "gnss": {"file": "gnss.csv"}},
                            "output": {"report": False}})
    write_solve_outputs(tmp_path / "out", run, outputs, {}, "# cfg\n", cfg)
    d = tmp_path / "out"
    for kind in ("pseudorange", "range_rate"):
        inn = out.innovations_of(kind)
        text = (d / f"innovations_ekf_rts_{kind}.csv").read_text()
        rows = list(csv.DictReader(io.StringIO("\n".join(ln for ln in text.splitlines() if not ln.startswith("#")))))
        unit = "m" if kind == "pseudorange" else "mps"
        assert len(rows) == len(inn)
        assert [r["sat"] for r in rows] == inn.label.tolist()
        np.testing.assert_allclose([float(r[f"residual_r_{unit}"]) for r in rows], inn.residual[:, 0], rtol=1e-5,
                                   atol=1e-9)
        assert [int(r["accepted"]) for r in rows] == inn.accepted.astype(int).tolist()
    s = json.loads((d / "summary.json").read_text())["solvers"]["ekf_rts"]
    use = out.satellite_use()
    assert s["satellites"]["satellites_used_per_epoch"]["min"] <= KEEP
    assert s["satellites"]["epochs_below_4_satellites"] == 15
    for sat, per in s["satellites"]["per_satellite"].items():
        assert per["epochs_used"] == use.epochs_used[sat]
        assert {k: v for k, v in per.items() if k != "epochs_used"} == use.counts[sat]
    assert s["clock"]["drift_mean_mps"] == pytest.approx(float(np.mean(out.clock.drift_mps)), rel=1e-12)
    assert set(s["clock"]["inter_system_bias_m"]) == set(out.clock.systems[1:])


def test_recording_holds_the_satellites_sky_residuals_and_clock(tight, tmp_path):
    rr = pytest.importorskip("rerun")
    from skinav_graph.viz import recording
    from helpers.rrd import read_rrd
    run, outputs = tight
    out = outputs["ekf_rts"]
    path = tmp_path / "tight.rrd"
    recording.write_recording(path, run, outputs, {})
    temporal, static, _ = read_rrd(path)
    t, used, rejected = counts_with_gaps(out.satellite_use())
    np.testing.assert_allclose(temporal["/ts/satellites/used/ekf_rts"]["t"], t, atol=1e-9)
    np.testing.assert_array_equal([v[0] for v in temporal["/ts/satellites/used/ekf_rts"]["Scalars:scalars"]], used)
    np.testing.assert_array_equal([v[0] for v in temporal["/ts/satellites/rejected/ekf_rts"]["Scalars:scalars"]],
                                  rejected)
    # per satellite: its residuals, alone in its series
    inn = out.innovations_of("range_rate")
    sat = inn.label[0]
    m = inn.label == sat
    np.testing.assert_allclose([v[0] for v in temporal[f"/ts/innovations/range_rate/r/ekf_rts/{sat}"]["Scalars:scalars"]],
                               inn.residual[m, 0])
    assert "/ts/innovations/range_rate/r/ekf_rts" not in temporal          # no series mixing the satellites
    n_rejected = int((~inn.accepted).sum())           # rejected range rates: their own entity, where there are any
    rej = temporal.get("/ts/innovations/range_rate/r/ekf_rts_rejected")
    assert (len(rej["t"]) if rej is not None else 0) == n_rejected
    # the clock with ±3σ
    drift = np.array(temporal["/ts/clock/drift/ekf_rts"]["Scalars:scalars"])
    np.testing.assert_allclose(drift[:, 0], out.clock.drift_mps)
    np.testing.assert_allclose(drift[:, 1] - drift[:, 0], 3.0 * out.clock.drift_sigma_mps, rtol=1e-9)
    # the sky: one batch of satellites per epoch, at (90° − el)·(sin az, −cos az)
    tracks = sky_tracks(run, out.satellite_use())
    sky = temporal["/sky/satellites"]
    assert len(sky["t"]) == len(np.unique(tracks.t_s))
    first = tracks.t_s == tracks.t_s[0]
    r = 90.0 - tracks.elevation_deg[first]
    az = np.radians(tracks.azimuth_deg[first])
    np.testing.assert_allclose(np.array(sky["Points2D:positions"][0]), np.column_stack([r * np.sin(az), -r * np.cos(az)]),
                               atol=1e-4)
    assert sky["Points2D:labels"][0] == tracks.sat[first].tolist()
    assert {f"/sky/tracks/{s}" for s in tracks.satellites} <= set(static)
    # the masked sky and the satellites along the course
    for e in ("/world/sky/masked", "/world/sky/few_satellites", "/map/sky/masked", "/world/satellites/ekf_rts",
              "/map/satellites/ekf_rts"):
        assert e in static, e
    assert static["/world/satellites/ekf_rts"]["Points3D:labels"][0] == [f"{n} sat" for n in used]
    text = static["/summary/metrics"]["TextDocument:text"][0]
    assert "raw GNSS: satellites used per epoch" in str(text) and "receiver clock drift" in str(text)


def test_solve_from_the_command_line_prints_the_raw_gnss_line(tmp_path, capsys):
    from skinav_graph.cli import main
    (tmp_path / "sim.yaml").write_text(yaml.safe_dump(SIM))
    assert main(["simulate", "--scenario", "giant_slalom", "--seed", "3", "--settings", str(tmp_path / "sim.yaml"),
                 "--out", str(tmp_path / "run"), "--quiet"]) == 0
    assert main(["solve", str(tmp_path / "run" / "run.yaml"), "--solver", "ekf_rts", "--out", str(tmp_path / "sol"),
                 "--no-report"]) == 0
    err = capsys.readouterr().err
    line = next(ln for ln in err.splitlines() if ln.startswith("ekf_rts: raw GNSS satellites used per epoch"))
    assert ", 15 below 4; rejected pseudorange " in line and "; receiver clock drift " in line
    header = next(ln for ln in (tmp_path / "sol" / "innovations_ekf_rts_pseudorange.csv").read_text().splitlines()
                  if not ln.startswith("#"))
    assert header.startswith("t_s,sat,residual_r_m,")
