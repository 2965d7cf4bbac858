"""SatelliteUse (data/solution.py) and evaluate/sky.py: satellites used and rejected per raw GNSS epoch from the
labelled raw innovations, the epochs without any filled in, the few-satellite stretches, the simulator's masked
sections; the innovation table's text column (io/tables.py)."""
import csv
import io

import numpy as np

from skinav_graph.data.solution import Innovations, ReceiverClock, SatelliteUse, SolverOutput
from skinav_graph.data.samples import Trajectory
from skinav_graph.evaluate.sky import (NOT_USED, PARTLY_REJECTED, REJECTED, USED, counts_with_gaps,
                                       few_satellite_windows, masked_sections, satellite_order)
from skinav_graph.io.tables import table_bytes

from helpers.small_runs import made_stats


def _raw(kind, rows, seed=0):
    """Innovations of ``kind`` from (t, sat, accepted) rows."""
    rng = np.random.default_rng(seed)
    t = np.array([r[0] for r in rows], float)
    m = len(rows)
    return Innovations(kind, t, rng.standard_normal((m, 1)), np.ones((m, 1)), np.ones(m),
                       np.array([r[2] for r in rows], bool), label=np.array([r[1] for r in rows]))


def _output(*innovations, clock=None):
    t = np.linspace(0.0, 10.0, 11)
    traj = Trajectory(t, np.zeros((11, 3)), np.zeros((11, 3)), np.tile([1.0, 0, 0, 0], (11, 1)))
    return SolverOutput("ekf_rts", {"ekf_rts": traj}, "ekf_rts", made_stats(), tuple(innovations), clock=clock)


# epoch 0: G01, G02 and E11 all accepted; epoch 1: G01's range rate rejected (pseudorange kept: used, partly),
# G02 both rejected (rejected), E11 only a range rate, accepted; epoch 3 (epoch 2 has no satellite): G01 only
PR = [(0.0, "G01", True), (0.0, "G02", True), (0.0, "E11", True), (1.0, "G01", True), (1.0, "G02", False),
      (3.0, "G01", True)]
RR = [(0.0, "G01", True), (0.0, "G02", True), (0.0, "E11", True), (1.0, "G01", False), (1.0, "G02", False),
      (1.0, "E11", True), (3.0, "G01", True)]


def test_counts_per_epoch_and_satellite_follow_the_rule():
    use = _output(_raw("pseudorange", PR), _raw("range_rate", RR, 1)).satellite_use()
    np.testing.assert_array_equal(use.t_s, [0.0, 1.0, 3.0])
    np.testing.assert_array_equal(use.used, [3, 2, 1])            # epoch 1: G01 (partly) and E11
    np.testing.assert_array_equal(use.rejected, [0, 1, 0])        # epoch 1: G02, every measurement rejected
    assert use.satellites == ("E11", "G01", "G02")
    assert use.counts["G01"] == {"pseudorange": {"used": 3, "rejected": 0}, "range_rate": {"used": 2, "rejected": 1}}
    assert use.counts["E11"] == {"pseudorange": {"used": 1, "rejected": 0}, "range_rate": {"used": 2, "rejected": 0}}
    assert use.epochs_used == {"E11": 2, "G01": 3, "G02": 1}
    assert use.rejected_total() == {"pseudorange": 1, "range_rate": 2}
    st = use.status([0.0, 1.0, 1.0, 1.0, 2.0, 3.0005], ["G01", "G01", "G02", "E11", "G01", "G01"])
    np.testing.assert_array_equal(st, [USED, PARTLY_REJECTED, REJECTED, USED, NOT_USED, USED])
    s = use.summary()
    assert s["satellites_used_per_epoch"] == {"min": 1, "median": 2.0, "max": 3}
    assert s["epochs_below_4_satellites"] == 3
    assert s["per_satellite"]["G02"]["epochs_used"] == 1 and s["per_satellite"]["G02"]["pseudorange"]["rejected"] == 1
    line = use.describe()
    assert "1–3 (median 2)" in line and "pseudorange 1/6" in line and "range rate 2/7" in line and "G02 2" in line


def test_a_loosely_coupled_output_has_no_satellite_use():
    gnss = Innovations("gnss_pos", np.arange(3.0), np.zeros((3, 3)), np.ones((3, 3)), np.zeros(3), np.ones(3, bool))
    assert _output(gnss).satellite_use() is None
    unlabelled = Innovations("pseudorange", np.arange(3.0), np.zeros((3, 1)), np.ones((3, 1)), np.zeros(3),
                             np.ones(3, bool))
    assert _output(unlabelled).satellite_use() is None


def test_epochs_without_satellites_count_zero_and_form_the_few_satellite_stretches():
    rows = [(t, s, True) for t in (0.0, 1.0, 2.0) for s in ("G01", "G02", "G03", "G04", "G05")]
    rows += [(t, "G01", True) for t in (3.0, 4.0)]                 # one satellite left, then none at 5-7 s
    rows += [(t, s, True) for t in (8.0, 9.0) for s in ("G01", "G02", "G03", "G04")]
    use = _output(_raw("pseudorange", rows)).satellite_use()
    t, used, rej = counts_with_gaps(use)
    np.testing.assert_allclose(t, np.arange(10.0))
    np.testing.assert_array_equal(used, [5, 5, 5, 1, 1, 0, 0, 0, 4, 4])
    assert not rej.any()
    (w,) = few_satellite_windows(use)
    assert (w.start_s, w.end_s, w.kind) == (3.0, 8.0, "few")
    assert few_satellite_windows(use, below=5)[-1].end_s == 10.0    # a stretch at the end reaches one step past it


def test_masked_sections_from_the_simulator_record():
    from helpers.report_cases import make_run
    run = make_run()
    assert masked_sections(run) == ()
    sky = {"masked_sections": [{"start_s": 30.0, "window_s": [29.5, 44.5], "fixes": 15, "keep_satellites": 3},
                               {"start_s": 50.0, "fixes": 5, "keep_satellites": None}]}
    run = run.replace(metadata={**run.metadata, "faults": {"sky": sky}})
    a, b = masked_sections(run)
    assert (a.start_s, a.end_s, a.keep, a.kind) == (29.5, 44.5, 3, "section")
    step = float(np.median(np.diff(run.gnss.t_s)))       # an older record: the fixes inside at the fix interval
    assert (b.start_s, b.end_s, b.keep) == (50.0, 50.0 + 5 * step, None)


def test_satellites_sort_by_constellation_then_number():
    assert sorted(["C05", "E11", "G10", "G02", "R01", "E02"], key=satellite_order) == \
        ["G02", "G10", "E02", "E11", "C05", "R01"]


def test_receiver_clock_line_gives_the_drift_in_ns_per_s_and_the_biases_when_asked():
    t = np.arange(5.0)
    ck = ReceiverClock(t, 100.0 - 29.9792458 * t, np.ones(5), np.full(5, -29.9792458), np.full(5, 0.01),
                       systems=("G", "E"), isb_m=np.array([-4.5]), isb_sigma_m=np.array([0.4]),
                       jumps=((2.0, 299792.458),))
    line = ck.describe()
    assert "-29.979 m/s (-100.0 ns/s)" in line and "E -4.50 ± 0.40 m" in line and "1 clock jump" in line
    assert "inter-system" not in ck.describe(biases=False)


def test_a_text_column_is_written_unquoted_between_the_numbers():
    data = np.array([[0.5, 1.25, 1.0], [1.0, -2.0, 0.0]])
    text = table_bytes(["t_s", "sat", "residual_m", "accepted"], data, ["c"], int_columns=("accepted",),
                       text_columns={"sat": ["G01", "E11"]}).decode()
    assert text.splitlines()[1:] == ["t_s,sat,residual_m,accepted", "0.5,G01,1.25,1", "1,E11,-2,0"]
    rows = list(csv.DictReader(io.StringIO("\n".join(text.splitlines()[1:]))))
    assert [r["sat"] for r in rows] == ["G01", "E11"]
