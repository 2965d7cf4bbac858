"""Keyframes, sample splitting and the accuracy of the Galilean preintegration on error-free data."""
from __future__ import annotations

import gtsam
import numpy as np
import pytest

from skinav_graph.models import strapdown
from skinav_graph.data.samples import ImuSamples
from skinav_graph.core.errors import DataError
from skinav_graph.solvers.graph import GraphSettings
from skinav_graph.solvers.graph.keyframes import build_keyframes
from skinav_graph.solvers.graph.model import GraphModel
from skinav_graph.solvers.graph.motion import piece_motion
from skinav_graph.solvers.graph.common import empty_states as _empty_states, predict as _predict
from skinav_graph.nav.rotations import R_from_euler, attitude_error_n

from helpers.graph_cases import FRAME, dynamic_run, truth_start_problem


def _ski_imu(duration_s: float = 10.0, rate_hz: float = 100.0) -> ImuSamples:
    """Rates near 100 °/s and a few m/s² of manoeuvre, constant over each sample interval."""
    n = int(round(duration_s * rate_hz)) + 1
    t = np.arange(n) / rate_hz
    tm = t - 0.5 / rate_hz
    w = np.column_stack([2.0 * np.sin(1.3 * tm), 1.5 * np.cos(0.7 * tm), 1.0 * np.sin(2.1 * tm)])
    f = np.column_stack([3.0 * np.sin(tm), 4.0 * np.cos(1.5 * tm), -9.8 + 2.0 * np.sin(3.0 * tm)])
    return ImuSamples(t, f, w)


def _pim(params, imu, stop, cls=gtsam.PreintegratedImuMeasurementsG):
    pim = cls(params)
    for j in range(1, stop + 1):
        pim.integrateMeasurement(imu.specific_force_b[j], imu.angular_rate_b[j], imu.dt_s[j])
    return pim


@pytest.mark.parametrize("duration_s, tol_p, tol_v", [(1.0, 3e-4, 1e-5), (10.0, 0.06, 0.006)])
def test_galilean_preintegration_matches_the_strapdown(duration_s, tol_p, tol_v):
    imu = _ski_imu(10.0)
    R0 = R_from_euler(np.radians([5.0, -10.0, 30.0]))
    p0, v0 = np.array([10.0, -20.0, 3.0]), np.array([15.0, 5.0, 3.0])
    P, Vn, R = strapdown.integrate(FRAME, imu, 0, p0, v0, R0)
    m = int(round(duration_s * 100))
    params = gtsam.PreintegrationParams(FRAME.gravity_n(0.5 * (p0 + P[m])))
    params.setOmegaCoriolis(FRAME.earth_rate_n)
    ns0 = gtsam.NavState(gtsam.Rot3(R0), p0, v0)
    ns = _pim(params, imu, m).predict(ns0, gtsam.imuBias.ConstantBias())
    dp = np.abs(ns.position() - P[m]).max()
    dv = np.abs(ns.velocity() - Vn[m]).max()
    da = np.abs(attitude_error_n(ns.attitude().matrix(), R[m])).max()
    assert dp < tol_p and dv < tol_v and da < 1e-8
    # the default ("tangent") preintegration is far off at these rates (docs/architecture/gtsam.md)
    tangent = _pim(params, imu, m, gtsam.PreintegratedImuMeasurements).predict(ns0, gtsam.imuBias.ConstantBias())
    assert np.abs(tangent.position() - P[m]).max() > 30 * dp


def test_keyframes_split_samples_at_gnss_epochs():
    imu = _ski_imu(5.0)
    gnss_t = np.arange(1, 5) + 0.0037
    kf = build_keyframes(imu, gnss_t, 0.5, (2.0,))
    assert kf.t_s[0] == imu.t_s[0] and kf.t_s[-1] == imu.t_s[-1]
    assert set(np.round(gnss_t, 6)) <= set(np.round(kf.t_s, 6)) and 2.0 in kf.t_s
    assert (kf.keyframe_of_gnss(4) >= 0).all()
    assert np.array_equal(kf.t_s[kf.keyframe_of_gnss(4)], gnss_t)
    # no regular keyframe within a quarter interval of a GNSS epoch
    grid = kf.t_s[(kf.gnss_index < 0) & (kf.t_s != 2.0)]
    assert np.min(np.abs(grid[:, None] - gnss_t[None, :])) >= 0.125
    # the pieces tile the span exactly and every IMU sample after the first ends exactly one piece
    assert np.isclose(kf.piece_dt.sum(), imu.t_s[-1] - imu.t_s[0], atol=1e-12)
    assert np.array_equal(np.sort(kf.piece_sample[kf.piece_end_is_sample]), np.arange(1, len(imu)))
    for k in range(1, len(kf)):
        assert np.isclose(kf.piece_dt[kf.pieces(k)].sum(), kf.t_s[k] - kf.t_s[k - 1], atol=1e-12)
    with pytest.raises(DataError):
        build_keyframes(imu, gnss_t, 0.0)


def test_split_pieces_integrate_like_whole_samples():
    """Splitting a sample at a GNSS epoch and integrating the two parts equals integrating it whole."""
    imu = _ski_imu(3.0)
    kf = build_keyframes(imu, np.array([1.0037, 2.0037]), 0.5)
    params = gtsam.PreintegrationParams(np.array([0.0, 0.0, 9.8]))
    pim = gtsam.PreintegratedImuMeasurementsG(params)
    for q in range(len(kf.piece_dt)):
        j = kf.piece_sample[q]
        pim.integrateMeasurement(imu.specific_force_b[j], imu.angular_rate_b[j], kf.piece_dt[q])
    whole = _pim(params, imu, len(imu) - 1)
    assert np.allclose(pim.deltaPij(), whole.deltaPij(), atol=1e-10)
    assert np.allclose(pim.deltaVij(), whole.deltaVij(), atol=1e-10)
    assert np.allclose(pim.deltaRij().matrix(), whole.deltaRij().matrix(), atol=1e-12)


def test_piece_motion_equals_the_galilean_increments():
    imu = _ski_imu(3.0)
    kf = build_keyframes(imu, np.array([0.5037, 1.7037]), 0.4)
    bias_a, bias_g = np.array([0.02, -0.01, 0.03]), np.array([0.003, -0.002, 0.001])
    mo = piece_motion(kf, imu.specific_force_b, imu.angular_rate_b, bias_a, bias_g)
    params = gtsam.PreintegrationParams(np.zeros(3))
    bias = gtsam.imuBias.ConstantBias(bias_a, bias_g)
    for k in range(1, len(kf)):
        pim = gtsam.PreintegratedImuMeasurementsG(params, bias)
        sl = kf.pieces(k)
        for q in range(sl.start, sl.stop):
            j = kf.piece_sample[q]
            pim.integrateMeasurement(imu.specific_force_b[j], imu.angular_rate_b[j], kf.piece_dt[q])
        last = sl.stop - 1
        assert np.allclose(mo.dR[last], pim.deltaRij().matrix(), atol=1e-12)
        assert np.allclose(mo.dv_b[last], pim.deltaVij(), atol=1e-11)
        assert np.allclose(mo.dp_b[last], pim.deltaPij(), atol=1e-11)
        assert np.isclose(mo.tau_s[last], pim.deltaTij())


def test_chained_keyframe_prediction_follows_the_truth():
    """Keyframe after keyframe with local gravity and Earth rate: the run's truth over 40 s of turns."""
    run, _ = dynamic_run(duration_s=40.0)
    ref = run.reference
    model = GraphModel(truth_start_problem(run), GraphSettings())
    st = _empty_states(len(model.kf))
    st.R_nb[0], st.pos_n[0], st.vel_n[0] = ref.R_nb[0], ref.pos_n[0], ref.vel_n[0]
    for i in range(len(model.kf) - 1):
        _predict(model.preintegrate(i, st.bias(i)), st, i)
    j = model.kf.sample_index[-1]
    assert np.abs(st.pos_n[-1] - ref.pos_n[j]).max() < 0.02
    assert np.abs(st.vel_n[-1] - ref.vel_n[j]).max() < 2e-3
    assert np.abs(attitude_error_n(st.R_nb[-1], ref.R_nb[j])).max() < 1e-7
