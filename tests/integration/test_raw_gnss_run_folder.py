"""Raw GNSS through run.yaml: a simulated run with raw measurements is written as a folder (RINEX 3.04 obs + nav,
inputs.gnss_raw), read back by io.raw_gnss into the same rows and satellite side, and solved tightly coupled."""
from __future__ import annotations

import json

import numpy as np
import pytest

from skinav_graph.app.config import load_config
from skinav_graph.app.loader import load_raw_gnss, load_run, write_run_folder
from skinav_graph.cli import main
from skinav_graph.sim import SimulationSettings, simulate
from skinav_graph.sim.raw_gnss import RawGnssSettings


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    run = simulate("giant_slalom", seed=3, settings=SimulationSettings(static_duration_s=60.0,
                                                                       raw_gnss=RawGnssSettings()))
    path = write_run_folder(tmp_path_factory.mktemp("raw") / "run", run, command="test")
    return run, path


def test_the_folder_names_its_raw_files_and_reads_them_back(folder):
    run, path = folder
    cfg = load_config(path)
    assert cfg.inputs.gnss_raw.format == "rinex" and cfg.inputs.gnss_raw.nav_files == ("gnss_raw.nav",)
    back = load_run(cfg, path)
    a, b = run.gnss_raw, back.gnss_raw
    assert b is load_raw_gnss(cfg, path).observations           # decoded once
    assert len(b) == len(a) and b.n_epochs == a.n_epochs and b.signal_counts() == a.signal_counts()
    key = {k: i for i, k in enumerate(zip(np.round(a.t_s, 4), a.sat, a.signal))}
    j = np.array([key[k] for k in zip(np.round(b.t_s, 4), b.sat, b.signal)])
    # RINEX keeps 1 mm of pseudorange and carrier; our satellite side, computed at our single-point fixes, is the
    # simulator's, computed at the truth, to a fraction of a millimetre (corrections to mm)
    np.testing.assert_allclose(b.pseudorange_m, a.pseudorange_m[j], atol=1e-3)
    np.testing.assert_allclose(b.carrier_m, a.carrier_m[j], atol=1e-3)
    np.testing.assert_allclose(b.range_rate_mps, a.range_rate_mps[j], atol=1e-3)
    np.testing.assert_allclose(b.sat_pos_ecef_m, a.sat_pos_ecef_m[j], atol=1e-3)
    np.testing.assert_array_equal(b.sat_clock_s, a.sat_clock_s[j])
    np.testing.assert_allclose(b.iono_m, a.iono_m[j], atol=1e-3)
    np.testing.assert_allclose(b.tropo_m, a.tropo_m[j], atol=5e-3)
    np.testing.assert_array_equal(b.slip, a.slip[j])
    assert back.gnss_nav.sats == run.gnss_nav.sats


def test_the_folder_solves_tightly_coupled(folder, tmp_path, capsys):
    _, path = folder
    out_dir = tmp_path / "o"
    assert main(["solve", str(path), "--solver", "ekf_rts", "--out", str(out_dir), "--no-report", "--quiet"]) == 0
    assert (out_dir / "innovations_ekf_rts_pseudorange.csv").exists()       # tightly coupled: pseudoranges used
    m = json.loads((out_dir / "metrics.json").read_text())["ekf_rts"]
    assert m["rms"]["e"] < 1.5 and m["rms"]["n"] < 1.5 and m["nees"]["consistent"]
    capsys.readouterr()
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "raw GNSS" in out and "single-point solution (G+E+C" in out
