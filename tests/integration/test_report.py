"""The single-run report: self-contained files, every figure for runs with and without magnetometer, outages,
reference, gates and GNSS velocities, numbers that are the metrics, and the figure helpers."""
from __future__ import annotations

import base64
import re

import numpy as np
import pytest

from helpers.report_cases import make_outputs, make_run
from skinav_graph.app.config import config_from_dict
from skinav_graph.core.errors import DataError
from skinav_graph.evaluate import evaluate_points, evaluate_solutions
from skinav_graph.app.outputs import write_solve_outputs
from skinav_graph.report import figures as F
from skinav_graph.report import single
from skinav_graph.report.document import fmt

SHORT = dict(static_s=15.0, motion_s=30.0, end_s=3.0)


def _evaluations(run, outputs):
    return evaluate_solutions(run, F.all_solutions(outputs), estimate_boresight=False)


def _figure_names(doc):
    return [b.name for b in doc.figures]


def test_solve_folder_report_is_self_contained_and_carries_the_metrics(tmp_path):
    run = make_run(**SHORT)
    outputs = make_outputs(run)
    evs = _evaluations(run, outputs)
    metrics = {n: e.metrics for n, e in evs.items()}
    cfg = config_from_dict({"name": run.name, "inputs": {"imu": {"file": "imu.csv"}, "gnss": {"file": "gnss.csv"}}})
    files = write_solve_outputs(tmp_path / "out", run, outputs, metrics, "# cfg\n", cfg, evaluations=evs)
    assert {"report.html", "report.md", single.FIGURE_DIR, "metrics.json"} <= set(files)
    out = tmp_path / "out"
    html = (out / "report.html").read_text(encoding="utf-8")
    md = (out / "report.md").read_text(encoding="utf-8")
    pngs = sorted(p.name for p in (out / single.FIGURE_DIR).iterdir())
    assert {"course_map.png", "errors.png", "outage_errors.png", "innovations_gnss_pos.png",
            "innovations_gnss_vel.png", "innovations_mag.png", "attitude.png", "static_gyro.png", "biases.png",
            "speed.png"} == set(pngs)
    # self-contained: every src is an embedded PNG, no links, scripts or stylesheets from elsewhere
    srcs = re.findall(r'src="([^"]*)"', html)
    assert len(srcs) == len(pngs)
    assert all(s.startswith("data:image/png;base64,") for s in srcs)
    assert base64.b64decode(srcs[0].split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    assert "href=" not in html and "<script" not in html and "<link" not in html and "url(" not in html
    # the Markdown points at the PNG files that exist
    md_imgs = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert sorted(p.split("/")[-1] for p in md_imgs) == pngs
    assert all(p.startswith(single.FIGURE_DIR + "/") for p in md_imgs)
    # the tables show the metrics (RMS, maxima, outage maxima), the solver info and the gate splits
    for doc_text in (html, md):
        assert fmt(metrics["ekf_rts"]["rms"]["e"]) in doc_text
        assert fmt(metrics["ekf_forward"]["outage_max"]["h"]) in doc_text
        assert fmt(metrics["graph_batch"]["max"]["heading"]) in doc_text
        assert "Gate splits" in doc_text and "G1" in doc_text
        assert "alignment_method" in doc_text and "static_mag" in doc_text     # SolverOutput.stats
        assert "No reference trajectory" not in doc_text
        # the coach's part comes first, the solver internals last and folded away
        assert doc_text.index("run time") < doc_text.index("Sectors") < doc_text.index("Turns") \
            < doc_text.index("For the engineer") < doc_text.index("<details>") < doc_text.index("alignment_method")
    assert (out / "course.json").exists() and (out / "gates.csv").exists()
    assert "turns: RMS error" in md and "| peak g-load [g] |" in md       # the coach's numbers against the truth


@pytest.mark.parametrize("case", [
    dict(with_mag=False, outages=(), with_gates=False),
    dict(with_reference=False, gnss_velocity=False, outages=((5.0, 5.0), (18.0, 4.0))),
])
def test_every_applicable_figure_renders(case):
    run = make_run(**SHORT, **case)
    outputs = make_outputs(run)
    evs = _evaluations(run, outputs)
    metrics = {n: e.metrics for n, e in evs.items()}
    if run.reference is None:      # the real-data protocol: positions scored on the withheld (float) fixes
        pos = run.gnss_withheld.pos_n(run.frame)
        metrics = {n: {"reference": "withheld GNSS fixes of quality <= 2",
                       **evaluate_points(tr, run.gnss_withheld.t_s, pos, lever_arm_b_m=run.lever_arm_b_m).metrics}
                   for n, tr in F.all_solutions(outputs).items()}
    doc = single.build_report(run, outputs, metrics, evaluations=evs, points_max_quality=2)
    names = _figure_names(doc)
    assert ("errors" in names) == (run.reference is not None)
    assert ("outage_errors" in names) == (run.reference is not None and bool(run.outages))
    assert ("innovations_mag" in names) == (run.mag is not None)
    assert ("innovations_gnss_vel" in names) == (run.gnss.vel_n is not None)
    assert ("withheld_fix_errors" in names) == (run.reference is None and bool(run.outages))
    for always in ("course_map", "innovations_gnss_pos", "attitude", "static_gyro", "biases", "speed"):
        assert always in names
    assert all(b.png[:4] == b"\x89PNG" and len(b.png) > 5000 for b in doc.figures)
    md = doc.to_markdown(single.FIGURE_DIR)
    if run.reference is None:
        assert "withheld GNSS fixes" in md and "speed difference to the reference" not in md
    else:
        assert "| ekf_rts |" in md


def test_tables_and_figures_without_covariance_biases_or_innovations(monkeypatch):
    run = make_run(**SHORT)
    outputs = make_outputs(run, with_cov=False, with_biases=False)
    outputs = {k: type(o)(o.solver, o.solutions, o.final, o.stats, (), o.timings_s) for k, o in outputs.items()}
    evs = _evaluations(run, outputs)
    F.error_curves(run, evs)                     # no σ bands
    F.bias_figure(run, outputs)                  # the reference's true biases only
    F.static_gyro_figure(run, outputs)
    with pytest.raises(DataError, match="no solution estimates biases"):
        F.bias_figure(run.replace(reference=None), outputs)
    monkeypatch.setattr(single, "_engineer_figures", lambda *a: None)
    monkeypatch.setattr(single, "_coach_figures_and_tables", lambda *a: None)
    md = single.build_report(run, outputs, {n: e.metrics for n, e in evs.items()},
                             evaluations=evs).to_markdown(single.FIGURE_DIR)
    assert "| ekf_rts | – | – |" in md     # norm_rms and NEES are undefined without covariance


def test_given_evaluations_are_not_recomputed(monkeypatch):
    run = make_run(**SHORT, outages=())
    outputs = make_outputs(run, solvers=("graph_batch",))
    evs = _evaluations(run, outputs)
    monkeypatch.setattr(single, "_engineer_figures", lambda *a: None)
    monkeypatch.setattr(single, "_coach_figures_and_tables", lambda *a: None)

    calls = []

    def spy(run_, solutions, **options):
        calls.append((tuple(solutions), options))
        return evaluate_solutions(run_, solutions, **options)
    monkeypatch.setattr(single, "evaluate_solutions", spy)
    metrics = {n: e.metrics for n, e in evs.items()}
    single.build_report(run, outputs, metrics, evaluations=evs)
    assert calls == []
    # without evaluations the report reproduces what metrics.json scored (here: no boresight, no time offset)
    single.build_report(run, outputs, metrics)
    assert calls == [(("graph_batch",), {"estimate_boresight": False, "estimate_time_offset": False})]


# ---- figure functions and helpers ----------------------------------------------------------------------------
def test_figures_refuse_what_is_absent():
    run = make_run(**SHORT, outages=(), with_mag=False)
    outputs = make_outputs(run)
    with pytest.raises(DataError, match="no GNSS outage"):
        F.outage_errors(run, _evaluations(run, outputs))
    with pytest.raises(DataError, match="at least one evaluation"):
        F.error_curves(run, {})
    with pytest.raises(DataError, match="mag innovations"):
        F.innovations_figure(run, outputs, "mag")
    with pytest.raises(DataError, match="static phase is unknown"):
        F.static_gyro_figure(run.replace(motion_start_s=None), outputs)
    with pytest.raises(DataError, match="withheld GNSS fixes"):
        F.points_errors_figure(run, {})


def test_thinning_keeps_peaks_and_ends():
    rng = np.random.default_rng(3)
    y = rng.normal(size=100_003)
    y[77_777] = 40.0
    k = F.envelope_index(y, 1000)
    assert len(k) <= 1002 and k[0] == 0 and k[-1] == len(y) - 1 and (np.diff(k) > 0).all()
    assert y[k].max() == y.max() and y[k].min() == y.min()
    s = F.stride_index(10_001, 500)
    assert s[-1] == 10_000 and len(s) <= 502
    assert np.array_equal(F.stride_index(50, 500), np.arange(50))


def test_rejected_fixes_and_course_azimuth():
    run = make_run(**SHORT)
    outputs = make_outputs(run)
    rej = F.rejected_fix_mask(run, outputs)
    assert rej.sum() == 1 and abs(run.gnss.t_s[rej][0] - (run.motion_start_s + 25.0)) < 0.51
    t, az = F.gnss_course_deg(run, min_speed_mps=5.0)
    ref_heading = np.degrees(run.reference.euler_rad[np.searchsorted(run.reference.t_s, t), 2])
    diff = (az - ref_heading + 180.0) % 360.0 - 180.0
    assert len(t) > 10 and np.median(np.abs(diff)) < 2.0     # travel direction = heading in this case


def test_sigma_band_thinning_covers_every_sample():
    t = np.arange(10_000) * 0.01
    s = 0.2 + 0.1 * (np.arange(10_000) % 100 == 0) + 0.01 * np.sin(t)     # a filter's saw-tooth σ
    tb, sb = F.bucket_max(t, s, 300)
    assert len(tb) <= 302 and tb[0] == t[0] and tb[-1] == t[-1]
    # as a step band (value held until the next bucket start) it is never below the original
    held = sb[np.searchsorted(tb, t, side="right") - 1]
    assert (held >= s - 1e-15).all()


def test_moving_average_is_unbiased_at_the_edges():
    rng = np.random.default_rng(5)
    y = 0.8 + rng.normal(0, 1.0, (20_000, 1))
    y[-1] = 50.0                                   # a wild last sample must not drag the end
    lp = F.moving_average(y, 1000)
    assert abs(lp[-1, 0] - 0.8) < 0.2 and abs(lp[0, 0] - 0.8) < 0.2 and abs(lp[10_000, 0] - 0.8) < 0.1


# ---- figure content: the data each figure is drawn from ---------------------------------------------------------
def _axes(fig, gid):
    return next(a for a in fig.axes if a.get_gid() == gid)


def test_map_is_rotated_to_the_fall_line_and_its_limits_hold_the_course_with_margin():
    run = make_run(**SHORT)
    outputs = make_outputs(run)
    fig = F.course_map(run, outputs)
    ax = _axes(fig, "map")
    path = outputs["ekf_rts"].trajectory                    # the first solver's final solution is coloured
    m = F.motion_mask(run, path.t_s)
    u, r = F.fall_line_axes(path.pos_n[m])
    assert np.degrees(np.arctan2(u[1], u[0])) == pytest.approx(160.0, abs=3.0)   # make_run's fall line
    along = np.concatenate([path.pos_n[m, :2] @ u, run.gates.pos_n[:, :2] @ u])
    across = np.concatenate([path.pos_n[m, :2] @ r, run.gates.pos_n[:, :2] @ r])
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    assert x0 < along.min() - 0.02 * np.ptp(along) and x1 > along.max() + 0.02 * np.ptp(along)
    assert y0 < across.min() - 0.05 * np.ptp(across) and y1 > across.max() + 0.05 * np.ptp(across)
    assert (y1 - y0) < 0.5 * (x1 - x0) and ax.get_aspect() == "auto"      # free aspect: the strip is stretched
    # the speed colouring covers the whole path and spans its speeds
    lc = ax.collections[0]
    speed = np.linalg.norm(path.vel_n[m], axis=1) * 3.6
    assert lc.get_array().min() == pytest.approx(speed.min(), abs=1.0)
    assert lc.get_array().max() == pytest.approx(speed.max(), abs=1.0)
    # the zoom shows the end of the outage at true scale
    z = _axes(fig, "zoom1")
    w = run.outages[0]
    end = run.reference.pos_n[np.searchsorted(run.reference.t_s, w.end_s), :2]
    assert z.get_xlim()[0] < end @ u < z.get_xlim()[1] and z.get_ylim()[0] < end @ r < z.get_ylim()[1]
    assert np.ptp(z.get_xlim()) == pytest.approx(np.ptp(z.get_ylim()))


def test_heading_is_unwrapped_and_every_curve_on_the_same_turn():
    run = make_run(**SHORT)            # fall line 160°, the weave swings the heading across 180°
    outputs = make_outputs(run)
    ax = F.attitude_figure(run, outputs).axes[2]
    lines = [ln for ln in ax.get_lines() if len(ln.get_ydata()) > 10]
    assert len(lines) >= 4                       # reference, ekf_forward, ekf_rts, graph_batch (+ GNSS course)
    ref_heading = np.degrees(run.reference.euler_rad[:, 2])
    assert ref_heading.max() > 170 and ref_heading.min() < -170       # wrapped, the data do cross ±180°
    medians = []
    for ln in lines:
        y = np.asarray(ln.get_ydata(), float)
        assert np.nanmax(np.abs(np.diff(y))) < 180.0, ln.get_label()  # no ±360° jumps (a wrap would be > 180)
        medians.append(np.nanmedian(y))
    assert np.ptp(medians) < 20.0                                        # the same branch for all


def test_turn_table_counts_the_turns_of_the_simulated_course():
    from skinav_graph.evaluate import analyse_run
    from skinav_graph.sim import simulate
    run = simulate("giant_slalom", seed=1)
    course = analyse_run(run, run.reference)
    headers, rows = single.phase_rows(course.turns)
    gates_t = np.array(run.metadata["truth"]["gate_times_s"])
    # a gate at every apex: each gate in exactly one turn cycle, and one more cycle for the final stop
    held = [int(np.sum((gates_t >= a) & (gates_t < b))) for a, b in zip(course.turns.t_start_s, course.turns.t_end_s)]
    assert len(rows) == len(run.gates) + 1 and held == [1] * len(run.gates) + [0]
    assert headers[:3] == ["turn", "start [s]", "time [s]"] and rows[0][0] == course.turns.labels[0]
    # against itself every quantity is exact (the table the engineer's part shows for simulated runs)
    assert all(r[1] == "0.0000" and r[3] == "0.0000" for r in single.course_error_rows(course, course))


def test_the_estimated_calibration_has_a_row_per_solver():
    """One table, one row per solver that estimated something: offsets in ms and the local field, ± 1-sigma."""
    import dataclasses

    from skinav_graph.data.solution import Calibration
    run = make_run(**SHORT)
    outputs = make_outputs(run)
    assert single.calibration_rows(outputs) == []                 # nothing estimated: no table
    cal = Calibration(time_offset_gnss_s=0.0203, time_offset_gnss_sigma_s=0.0012, time_offset_mag_s=None,
                      local_field={"declination_deg": 0.31, "declination_sigma_deg": 0.22, "inclination_deg": -0.24,
                               "inclination_sigma_deg": 0.11, "magnitude_uT": -0.12, "magnitude_sigma_uT": 0.08})
    out = outputs["graph_batch"]
    outputs["graph_batch"] = dataclasses.replace(out, stats=dataclasses.replace(out.stats, calibration=cal))
    assert single.calibration_rows(outputs) == [["graph_batch", "20.3 ± 1.2", "–", "0.31 ± 0.22", "-0.24 ± 0.11",
                                                 "-0.12 ± 0.08"]]
    md = single.build_report(run, outputs, {}).to_markdown("figures")
    assert "IMU late vs GNSS [ms]" in md and "| graph_batch | 20.3 ± 1.2 | – |" in md


def test_png_bytes_are_savefigs_pixels_without_the_opaque_alpha():
    import io

    from PIL import Image

    from skinav_graph.report.document import png_bytes

    def figure(transparent: bool):
        fig, axes = F.new_figure(2, 1, 6.0, 4.0, sharex=True)
        axes[0, 0].plot(np.arange(50), np.sin(np.arange(50) / 5.0), label="a")
        axes[1, 0].set_title("b", y=1.0)
        axes[0, 0].legend()
        if transparent:
            fig.patch.set_alpha(0.0)
        return fig

    for transparent in (False, True):
        ref = io.BytesIO()
        figure(transparent).savefig(ref, format="png", dpi=90)
        expected = np.asarray(Image.open(ref).convert("RGBA"))
        got = Image.open(io.BytesIO(png_bytes(figure(transparent), 90)))
        assert got.mode == ("RGBA" if transparent else "RGB")
        assert np.array_equal(np.asarray(got.convert("RGBA")), expected)
