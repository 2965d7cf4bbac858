"""A reference trajectory given as an RTKLIB .pos without sigmas (a reference receiver's antenna positions, no
attitude): accepted as the run's reference, the solutions' positions scored on it over the motion part — the same
position errors as against the reference trajectory it was written from; the read report reaches summary.json."""
from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from skinav_graph.app.config import load_config
from skinav_graph.app.loader import load_run, write_run_folder
from skinav_graph.app.pipeline import solve_config
from skinav_graph.core.errors import ConfigError
from skinav_graph.io import timesys
from skinav_graph.sim import SimulationSettings, simulate

POS_HEAD = ("%  GPST                  latitude(deg) longitude(deg)  height(m)   Q  ns   sdn(m)   sde(m)   sdu(m)  "
            "sdne(m)  sdeu(m)  sdun(m) age(s)  ratio")


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("refpos")
    run = simulate("giant_slalom", seed=5, settings=SimulationSettings(static_duration_s=60.0, end_static_s=3.0))
    path = write_run_folder(d / "run", run)
    # the reference trajectory's antenna positions at 10 Hz, as a reference receiver's .pos with zero sigmas
    ref = run.reference
    k = np.arange(0, len(ref), 10)
    ant = ref.pos_n[k] + np.einsum("kij,j->ki", ref.R_nb[k], run.lever_arm_b_m)
    lat, lon, h = run.frame.to_geodetic(ant)
    y, mo, dd, hh, mi, ss = timesys.calendar_from_gpst_unix(run.epoch_gpst_unix_s + ref.t_s[k])
    rows = [f"{int(y[i]):04d}/{int(mo[i]):02d}/{int(dd[i]):02d} {int(hh[i]):02d}:{int(mi[i]):02d}:{ss[i]:06.3f} "
            f"{lat[i]:.10f} {lon[i]:.10f} {h[i]:.5f} 1 12 0.0000 0.0000 0.0000 0.0000 0.0000 0.0000 0.00 0.0"
            for i in range(len(k))]
    (d / "run" / "ref.pos").write_text("\n".join([POS_HEAD] + rows) + "\n")
    return path, len(k)


def test_reference_pos_without_sigmas_scores_the_positions(run_folder, tmp_path):
    path, n_rows = run_folder
    as_traj = solve_config(path, solvers=("ekf_rts",), out_dir=tmp_path / "traj", report=False)
    cfg = yaml.safe_load(path.read_text())
    cfg["inputs"]["reference"] = {"file": "ref.pos", "format": "rtklib_pos"}
    pos_cfg = path.with_name("run_pos.yaml")
    pos_cfg.write_text(yaml.safe_dump(cfg))
    run = load_run(load_config(pos_cfg), pos_cfg)
    assert run.reference is None and len(run.reference_points) == n_rows
    assert run.metadata["input_reports"]["reference"]["notes"] == []        # a reference needs no sigmas
    res = solve_config(pos_cfg, solvers=("ekf_rts",), out_dir=tmp_path / "pos", report=True)
    m = res.metrics["ekf_rts"]
    assert m["reference"] == "reference positions" and m["nees"]["dof"] == 3
    assert m["window_s"][0] >= res.run.motion_start_s and m["window_s"][1] <= res.run.motion_end_s
    # the antenna positions at 10 Hz carry the position errors of the full-rate reference trajectory
    t = as_traj.metrics["ekf_rts"]["rms"]
    for key in ("e", "n", "h"):
        assert m["rms"][key] == pytest.approx(t[key], rel=0.02)
    summary = json.loads((tmp_path / "pos" / "summary.json").read_text())
    assert summary["run"]["inputs_read"]["reference"]["used"] == n_rows
    assert (tmp_path / "pos" / "report.html").exists()


def test_reference_options_are_checked(run_folder):
    path, _ = run_folder
    cfg = yaml.safe_load(path.read_text())
    cfg["inputs"]["reference"] = {"file": "ref.pos", "format": "rtklib_pos", "options": {"geoid_sep_m": 1.0}}
    bad = path.with_name("bad.yaml")
    bad.write_text(yaml.safe_dump(cfg))
    with pytest.raises(ConfigError, match=r"inputs.reference.options.geoid_sep_m': unknown key.*geoid_separation_m"):
        load_config(bad)
    cfg["inputs"]["reference"] = {"file": "reference.csv", "options": {"time_system": "utc"}}
    bad.write_text(yaml.safe_dump(cfg))
    with pytest.raises(ConfigError, match=r"inputs.reference.options': format native takes no reader options"):
        load_config(bad)
