"""Rerun recording and viewer launcher: the .rrd reads back with the expected entities, rows and values."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from skinav_graph.data.samples import OutageWindow, Trajectory, apply_outages
from skinav_graph.core.errors import DataError, InputFileError
from skinav_graph.evaluate import ERROR_KEYS, evaluate
from skinav_graph.nav.rotations import R_from_euler, R_from_quat_wxyz, exp_so3, quat_wxyz_from_R
from skinav_graph.data.solution import Innovations, SolverOutput
from skinav_graph.viz import recording, view
from helpers.rrd import read_rrd as _read
from helpers.small_runs import made_stats, make_small_run

rr = pytest.importorskip("rerun")

DP_N = np.array([0.3, -0.2, 0.5])          # known position error of the solutions, NED (m)
DV_N = np.array([0.05, 0.02, -0.04])       # known velocity error (m/s)
PHI_N = np.radians([0.5, -0.3, 1.0])       # known attitude error: R_sol = Exp(PHI_N) R_ref
SIGMA_NAV = np.array([0.2, 0.3, 0.5, 0.05, 0.06, 0.07, 0.01, 0.01, 0.02])


def perturbed(ref: Trajectory, step: int = 1, scale: float = 1.0) -> Trajectory:
    """The reference (every ``step``-th sample) with a known constant error and a correlated covariance."""
    sel = np.arange(0, len(ref), step)
    n = len(sel)
    corr = np.eye(9)
    corr[0, 1] = corr[1, 0] = 0.6           # N/E position correlated: a tilted ellipsoid
    cov = (SIGMA_NAV[:, None] * corr * SIGMA_NAV[None, :]) * scale ** 2
    R = exp_so3(PHI_N * scale) @ ref.R_nb[sel]
    return Trajectory(ref.t_s[sel], ref.pos_n[sel] + DP_N * scale, ref.vel_n[sel] + DV_N * scale,
                      quat_wxyz_from_R(R), np.tile(cov, (n, 1, 1)), ref.accel_bias_b[sel] + 0.002,
                      ref.gyro_bias_b[sel] - 1e-4, np.full((n, 6), 0.003))


def innovations(kind, t_s, k=3, rejected_at=()):
    m = len(t_s)
    res = np.tile(np.arange(1, k + 1) * 0.1, (m, 1))
    accepted = ~np.isin(t_s, rejected_at)
    return Innovations(kind, t_s, res, np.full((m, k), 0.5), np.ones(m), accepted)


@pytest.fixture(scope="module")
def inputs():
    run = make_small_run()
    outages = (OutageWindow(2.5, 3.5),)
    kept, withheld = apply_outages(run.gnss, outages)
    run = run.replace(gnss=kept, gnss_withheld=withheld, outages=outages)
    ref = run.reference
    tm = run.mag.t_s
    ekf = SolverOutput("ekf_rts", {"ekf_forward": perturbed(ref, scale=2.0), "ekf_rts": perturbed(ref)}, "ekf_rts",
                       made_stats(), (innovations("gnss_pos", run.gnss.t_s, rejected_at=(2.0,)),
                        innovations("gnss_vel", run.gnss.t_s), innovations("mag", tm)))
    graph = SolverOutput("graph_batch", {"graph_batch": perturbed(ref, step=2)}, "graph_batch", made_stats(),
                         (innovations("gnss_pos", run.gnss.t_s),))
    metrics = {"ekf_rts": {"rms": {"e": 0.2, "n": 0.3, "h": None}, "max": {"e": 0.5, "n": 0.6, "h": 0.7}}}
    return run, {"ekf_rts": ekf, "graph_batch": graph}, metrics


def _rows(temporal: dict, entity: str) -> int:
    return len(temporal[entity]["t"])


def _values(cols: dict, component: str) -> np.ndarray:
    """Temporal single-instance values as an (N, k) array."""
    return np.array([v[0] for v in cols[component]], float)


@pytest.fixture(scope="module")
def written(inputs, tmp_path_factory):
    run, outputs, metrics = inputs
    path = tmp_path_factory.mktemp("rrd") / "run.rrd"
    recording.write_recording(path, run, outputs, metrics)
    return path, _read(path)


def test_body_transforms_have_one_row_per_sample_and_the_true_pose(inputs, written):
    run, outputs, _ = inputs
    _, (temporal, static, blueprints) = written
    trajs = {"reference": run.reference, "ekf_forward": outputs["ekf_rts"].solutions["ekf_forward"],
             "ekf_rts": outputs["ekf_rts"].solutions["ekf_rts"], "graph_batch": outputs["graph_batch"].trajectory}
    for name, traj in trajs.items():
        cols = temporal[f"/world/{name}/body"]
        assert _rows(temporal, f"/world/{name}/body") == len(traj)
        np.testing.assert_allclose(cols["t"], traj.t_s, atol=1e-9)
        enu = _values(cols, "Transform3D:translation")
        np.testing.assert_allclose(enu, np.column_stack([traj.pos_n[:, 1], traj.pos_n[:, 0], -traj.pos_n[:, 2]]),
                                   atol=1e-5)
        # The logged rotation maps body axes to E, N, Up: forward = R_nb[:, 0] in NED, shown as (E, N, -D).
        q = _values(cols, "Transform3D:quaternion")
        R_wb = R_from_quat_wxyz(np.column_stack([q[:, 3], q[:, :3]]))
        fwd_ned = traj.R_nb[:, :, 0]
        np.testing.assert_allclose(R_wb[:, :, 0], np.column_stack([fwd_ned[:, 1], fwd_ned[:, 0], -fwd_ned[:, 2]]),
                                   atol=1e-5)
        assert f"/world/{name}/body/axes" in static and f"/world/{name}/path" in static
        strip = static[f"/world/{name}/path"]["LineStrips3D:strips"][0][0]
        assert len(strip) == len(traj)
    # only the followed trajectory (the last solver's final one) carries the camera anchor
    assert _rows(temporal, "/world/graph_batch/anchor") == len(trajs["graph_batch"])
    assert "/world/ekf_rts/anchor" not in temporal
    assert len(blueprints) == 1
    assert static["/world"]["ViewCoordinates:xyz"]      # the E, N, Up declaration


def test_gnss_points_by_status_and_gates(inputs, written):
    run, _, _ = inputs
    _, (_, static, _) = written
    n_used = len(static["/world/gnss/used"]["Points3D:positions"][0])
    n_rej = len(static["/world/gnss/rejected/ekf_rts"]["Points3D:positions"][0])
    n_out = len(static["/world/gnss/withheld"]["Points3D:positions"][0])
    assert (n_used, n_rej, n_out) == (len(run.gnss) - 1, 1, len(run.gnss_withheld)) == (3, 1, 1)
    assert "/world/gnss/rejected/graph_batch" not in static          # it rejected nothing
    rejected_pos = np.array(static["/world/gnss/rejected/ekf_rts"]["Points3D:positions"][0][0])
    p = run.gnss_pos_n[run.gnss.t_s == 2.0][0]
    np.testing.assert_allclose(rejected_pos, [p[1], p[0], -p[2]], atol=1e-4)
    assert len(static["/map/gnss/used"]["GeoPoints:positions"][0]) == 3
    assert len(static["/map/gnss/rejected"]["GeoPoints:positions"][0]) == 1
    lat, lon = static["/map/gnss/withheld"]["GeoPoints:positions"][0][0]
    assert (lat, lon) == pytest.approx((run.gnss_withheld.lat_deg[0], run.gnss_withheld.lon_deg[0]), abs=1e-12)
    assert static["/world/gates"]["Points3D:labels"][0] == ["G1", "G2"]
    assert len(static["/world/gates/poles"]["LineStrips3D:strips"][0]) == 2


def test_uncertainty_ellipsoids(inputs, written):
    _, outputs, _ = inputs
    _, (temporal, static, _) = written
    traj = outputs["ekf_rts"].solutions["ekf_rts"]
    cols = temporal["/world/ekf_rts/uncertainty"]
    assert _rows(temporal, "/world/ekf_rts/uncertainty") == 50            # 100 Hz decimated to 10 Hz
    half = _values(cols, "Ellipsoids3D:half_sizes")
    assert np.allclose(half, half[0], atol=1e-6)                          # constant covariance
    lam = np.linalg.eigvalsh(traj.cov_nav[0, :3, :3])
    np.testing.assert_allclose(np.sort(half[0]), 3.0 * np.sqrt(np.sort(lam)), rtol=1e-5)
    band = static["/world/ekf_rts/uncertainty_band"]["Ellipsoids3D:centers"][0]
    assert len(band) == 6                                                 # every 1 s over 0.01..5.00 s, and the end
    assert "/world/reference/uncertainty" not in temporal                # no covariance, no ellipsoid


def test_time_series_rows_and_values(inputs, written):
    run, outputs, _ = inputs
    _, (temporal, static, _) = written
    # 100 Hz series decimated to 20 Hz; graph_batch is at 50 Hz
    assert _rows(temporal, "/ts/speed/reference") == 100
    assert _rows(temporal, "/ts/attitude/roll/ekf_rts") == 100
    assert _rows(temporal, "/ts/speed/graph_batch") == 125
    speed = np.array([v[0] for v in temporal["/ts/speed/reference"]["Scalars:scalars"]])
    np.testing.assert_allclose(speed, np.linalg.norm(run.reference.vel_n[::5], axis=1), rtol=1e-12)
    # errors: the known perturbation, with ±3σ lines from the covariance (position and velocity)
    for key, value, sigma in (("e", DP_N[1], SIGMA_NAV[1]), ("n", DP_N[0], SIGMA_NAV[0]),
                              ("h", -DP_N[2], SIGMA_NAV[2]), ("vd", DV_N[2], SIGMA_NAV[5])):
        vals = np.array(temporal[f"/ts/errors/{key}/ekf_rts"]["Scalars:scalars"])
        assert vals.shape == (100, 3)
        np.testing.assert_allclose(vals[:, 0], value, atol=1e-9)
        np.testing.assert_allclose(vals[:, 1] - vals[:, 0], 3.0 * sigma, rtol=1e-9)
        np.testing.assert_allclose(vals[:, 0] - vals[:, 2], 3.0 * sigma, rtol=1e-9)
    assert "/ts/errors/e/reference" not in temporal
    assert np.array(temporal["/ts/errors/roll/ekf_rts"]["Scalars:scalars"]).shape == (100, 3)   # σ from φ_n
    # biases in deg/s with bands; the reference has no sigma and so a single line
    gyro = np.array(temporal["/ts/bias/gyro_x/ekf_rts"]["Scalars:scalars"])
    np.testing.assert_allclose(gyro[:, 0], np.degrees(1e-3 - 1e-4), rtol=1e-9)
    assert np.array(temporal["/ts/bias/gyro_x/reference"]["Scalars:scalars"]).shape == (100, 1)
    # innovations: all rows with ±3σ; rejected ones again as points
    inn = np.array(temporal["/ts/innovations/gnss_pos/e/ekf_rts"]["Scalars:scalars"])
    np.testing.assert_allclose(inn[0], [0.2, 0.2 + 1.5, 0.2 - 1.5])
    assert _rows(temporal, "/ts/innovations/gnss_pos/e/ekf_rts") == len(run.gnss)
    assert _rows(temporal, "/ts/innovations/gnss_pos/e/ekf_rts_rejected") == 1
    assert _rows(temporal, "/ts/innovations/mag/z/ekf_rts") == len(run.mag)
    assert "/ts/innovations/gnss_pos/e/graph_batch_rejected" not in temporal
    assert static["/ts/speed/ekf_rts"]["SeriesLines:names"][0] == ["ekf_rts"]


def test_outage_and_event_log(inputs, written):
    run, _, _ = inputs
    _, (temporal, static, _) = written
    cols = temporal["/events/gnss_outage"]
    t = cols["t"]
    flags = [v[0] for v in cols["Scalars:scalars"]]
    assert list(zip(t, flags)) == [(0.01, 0.0), (2.5, 1.0), (3.5, 0.0), (5.0, 0.0)]
    texts = [v[0] for v in temporal["/events/log"]["TextLog:text"]]
    assert [x for x in texts if "outage" in x] == ["GNSS outage starts (1 s)", "GNSS outage ends"]
    assert any("motion starts" in x for x in texts) and any("rejected" in x for x in texts)
    doc = static["/summary/metrics"]["TextDocument:text"][0][0]
    assert "| ekf_rts | 0.200 | 0.300 | – |" in doc and "## maximum |error|" in doc


def test_rrd_verifies_with_the_rerun_cli(written):
    path, _ = written
    res = subprocess.run([sys.executable, "-m", "rerun_cli", "rrd", "verify", str(path)], capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 0, res.stderr


def test_error_series_are_those_of_the_evaluation_module(inputs, written):
    run, outputs, _ = inputs
    _, (temporal, _, _) = written
    traj = outputs["ekf_rts"].solutions["ekf_forward"]
    ev = evaluate(traj, run.reference, motion_window=(run.motion_start_s, run.motion_end_s), windows=run.outages,
                  estimate_boresight=False)
    for j, key in enumerate(ERROR_KEYS):
        vals = np.array(temporal[f"/ts/errors/{key}/ekf_forward"]["Scalars:scalars"])
        np.testing.assert_allclose(vals[:, 0], ev.errors.values[::5, j], atol=1e-12)
        np.testing.assert_allclose(vals[:, 1] - vals[:, 0], 3.0 * ev.errors.sigma[::5, j], rtol=1e-9)
    # the known attitude error, twice PHI_N, is seen mostly in roll/pitch/heading of the same order
    att = np.array([np.array(temporal[f"/ts/errors/{k}/ekf_forward"]["Scalars:scalars"])[:, 0]
                    for k in ("roll", "pitch", "heading")])
    assert 0.1 < np.abs(att).max() < 10.0


def test_evaluation_options_follow_the_metrics_or_the_caller(inputs, tmp_path):
    assert recording.evaluation_options(None) == {"estimate_boresight": False, "estimate_time_offset": False}
    assert recording.evaluation_options({"boresight_deg": [0.0, 0.0, 0.0], "time_offset_s": 0.0}) == {
        "estimate_boresight": False, "estimate_time_offset": False}
    assert recording.evaluation_options({"boresight_deg": [0.1, 0.0, 0.0], "time_offset_s": 0.5}) == {
        "estimate_boresight": True, "estimate_time_offset": True, "max_time_offset_s": 0.75}
    # a solution mounted with a constant boresight: estimated away when asked, seen in the errors when not
    run, _, _ = inputs
    ref = run.reference
    R_b = R_from_euler(np.radians([2.0, -1.0, 3.0]))
    sol = Trajectory(ref.t_s, ref.pos_n, ref.vel_n, quat_wxyz_from_R(ref.R_nb @ R_b))
    outputs = {"graph_batch": SolverOutput("graph_batch", {"graph_batch": sol}, "graph_batch", made_stats())}
    heading = {}
    for estimate in (True, False):
        path = tmp_path / f"b{estimate}.rrd"
        recording.write_recording(path, run, outputs, {}, evaluation={"estimate_boresight": estimate})
        temporal, _, _ = _read(path)
        heading[estimate] = np.abs(np.array(temporal["/ts/errors/heading/graph_batch"]["Scalars:scalars"])).max()
    assert heading[True] < 1e-6 < 0.5 < heading[False]


def test_ellipsoid_axes_and_body_quaternion_conventions():
    P = np.zeros((1, 9, 9))
    P[0, :3, :3] = np.diag([1.0, 4.0, 9.0])                  # σ N 1 m, E 2 m, D 3 m
    half, quat = recording.position_ellipsoids_enu(P)
    R = R_from_quat_wxyz(np.column_stack([quat[:, 3], quat[:, :3]]))[0]
    axes = R * half[0]                                        # columns: half axes in E, N, Up
    extent = np.abs(axes).max(axis=1)
    np.testing.assert_allclose(extent, [6.0, 3.0, 9.0], rtol=1e-6)
    # level, heading north: forward -> N (0, 1, 0), right -> E, down -> -Up; heading 90°: forward -> E
    for heading_deg, fwd in ((0.0, [0, 1, 0]), (90.0, [1, 0, 0])):
        q = quat_wxyz_from_R(R_from_euler(np.radians([[0.0, 0.0, heading_deg]])))
        xyzw = recording.body_quat_xyzw_enu(q)
        R_wb = R_from_quat_wxyz(np.column_stack([xyzw[:, 3], xyzw[:, :3]]))[0]
        np.testing.assert_allclose(R_wb[:, 0], fwd, atol=1e-6)
        np.testing.assert_allclose(R_wb[:, 2], [0, 0, -1], atol=1e-6)
        assert np.linalg.det(R_wb) == pytest.approx(1.0)


def test_minimal_run_without_reference_gates_or_outputs(tmp_path):
    run = make_small_run(with_mag=False).replace(reference=None, gates=None)
    path = tmp_path / "out" / "min.rrd"
    recording.write_recording(path, run, {}, {})
    temporal, static, _ = _read(path)
    assert not any(e.startswith("/world/reference") or e.startswith("/ts/errors") for e in temporal)
    assert "/world/gates" not in static
    assert len(static["/world/gnss/used"]["Points3D:positions"][0]) == len(run.gnss)
    assert sorted(p.name for p in path.parent.iterdir()) == ["min.rrd"]


def test_write_is_atomic_and_rejects_clashing_names(inputs, tmp_path):
    run, outputs, _ = inputs
    path = tmp_path / "run.rrd"
    path.write_bytes(b"old")
    bad_metrics = {"ekf_rts": {"rms": {"e": "not a number"}}}     # fails at the very end (the summary)
    with pytest.raises(ValueError):
        recording.write_recording(path, run, outputs, bad_metrics)
    assert path.read_bytes() == b"old" and sorted(p.name for p in tmp_path.iterdir()) == ["run.rrd"]
    clash = {**outputs, "graph_isam2": SolverOutput("graph_isam2", {"graph_batch": outputs["graph_batch"].trajectory},
                                                    "graph_batch", made_stats())}
    with pytest.raises(DataError, match="graph_batch"):
        recording.write_recording(path, run, clash, {})
    assert path.read_bytes() == b"old"
    recording.write_recording(path, run, outputs, {})
    assert path.stat().st_size > 10_000 and sorted(p.name for p in tmp_path.iterdir()) == ["run.rrd"]


# ---- view ------------------------------------------------------------------------------------------------
def test_find_recording(written, tmp_path):
    path, _ = written
    assert view.find_recording(path) == path
    assert view.find_recording(path.parent) == path                   # the folder holding one .rrd
    with pytest.raises(InputFileError, match="no such file"):
        view.find_recording(tmp_path / "missing.rrd")
    with pytest.raises(InputFileError, match="no Rerun recording"):
        view.find_recording(tmp_path)
    (tmp_path / "a.rrd").write_bytes(path.read_bytes())
    (tmp_path / "b.rrd").write_text("not a recording")
    with pytest.raises(InputFileError, match=r"2 Rerun recordings .*a\.rrd, b\.rrd"):
        view.find_recording(tmp_path)
    with pytest.raises(InputFileError, match=r"b\.rrd: not a readable Rerun recording"):
        view.find_recording(tmp_path / "b.rrd")
    data = path.read_bytes()
    # truncated in the middle of the recording's data: a fixed 5000 bytes could end just after the blueprint, whose
    # place in the stream varies from write to write (then the message is "holds no recording")
    (tmp_path / "c.rrd").write_bytes(data[:len(data) // 2])
    with pytest.raises(InputFileError, match="not a readable"):
        view.find_recording(tmp_path / "c.rrd")


def test_view_without_display_prints_how_to_open(written, monkeypatch, capsys):
    path, _ = written
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    assert view.view(path.parent) == 0
    out = capsys.readouterr().out
    assert str(path.resolve()) in out and f"rerun {path.name}" in out and "--web-viewer" in out


def test_display_detection_and_viewer_command(tmp_path):
    assert not view.display_available({}, "linux")
    assert view.display_available({"DISPLAY": ":0"}, "linux")
    assert view.display_available({"WAYLAND_DISPLAY": "wayland-0"}, "linux")
    assert view.display_available({}, "darwin") and view.display_available({}, "win32")
    cmd = view.viewer_command(tmp_path / "x.rrd")
    assert cmd[:3] == [sys.executable, "-m", "rerun_cli"] and cmd[3].endswith("x.rrd")



def test_run_viewer_reports_a_viewer_that_could_not_open(capsys):
    fails = [sys.executable, "-c", "import sys; sys.stderr.write('Error: Failed to open connection to X server\\n')"]
    assert view.run_viewer(fails) == 1                           # exit status 0, but an error line
    assert "X server" in capsys.readouterr().err
    assert view.run_viewer([sys.executable, "-c", "import sys; sys.stderr.write('INFO ok\\n')"]) == 0
    assert view.run_viewer([sys.executable, "-c", "raise SystemExit(3)"]) == 3
    assert view.run_viewer(["/nonexistent/rerun-viewer"]) == 1


def test_recording_uses_the_pipelines_evaluations(tmp_path, monkeypatch):
    """solve evaluates once: handed the evaluations, the recording does not evaluate again and plots them."""
    from helpers.small_runs import made_stats, make_small_run

    from skinav_graph.evaluate import evaluate
    from skinav_graph.data.solution import SolverOutput
    from skinav_graph.viz import recording

    run = make_small_run()
    out = {"s": SolverOutput("s", {"sol": run.reference}, "sol", made_stats())}
    evs = {"sol": evaluate(run.reference, run.reference, estimate_boresight=False)}

    def no_evaluate(*a, **k):
        raise AssertionError("evaluated again")
    monkeypatch.setattr(recording, "evaluate", no_evaluate)
    recording.write_recording(tmp_path / "r.rrd", run, out, {"sol": evs["sol"].metrics}, evaluations=evs)
    assert (tmp_path / "r.rrd").stat().st_size > 0
