"""Where the fine IMU–GNSS offset estimate starts (Problem.coarse_start_s): at the coarse alignment's offset when
that one was found but not applied, is well determined and needs recentring; nowhere else."""
import pytest

from skinav_graph.problem.problem import prepare_problem

from helpers.synthetic_runs import constant_attitude_run


@pytest.fixture(scope="module")
def run():
    return constant_attitude_run(static_s=2.0)[0]


def _problem(run, **alignment):
    a = {"offset_s": 0.085, "offset_sigma_s": 0.010, "drift_ppm": 0.0, "drift_estimated": False, "applied": False}
    a.update(alignment)
    return prepare_problem(run.replace(metadata={"synchronous_clocks": False, "clock_alignment": a}))


def test_an_unapplied_well_determined_coarse_offset_is_the_start(run):
    p = _problem(run)
    assert p.timing is not None and p.timing.estimate_gnss
    assert p.coarse_start_s() == pytest.approx(0.085)
    # on the shifted stamps the offset is taken: no second start
    assert p.recentred(0.085, 0.0).coarse_start_s() is None


@pytest.mark.parametrize("change", [{"applied": True}, {"offset_sigma_s": 0.05}, {"offset_s": 0.003},
                                    {"drift_estimated": True}, {"drift_ppm": 30.0}])
def test_no_start_where_the_coarse_offset_was_applied_is_vague_or_small(run, change):
    assert _problem(run, **change).coarse_start_s() is None


def test_no_start_where_the_clocks_are_synchronous(run):
    p = prepare_problem(run.replace(metadata={"synchronous_clocks": True, "clock_alignment": {
        "offset_s": 0.085, "offset_sigma_s": 0.01, "applied": False}}))
    assert p.coarse_start_s() is None
