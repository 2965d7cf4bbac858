"""The scalar strapdown step: against a finer integration, its inverse (a step with -dt), body_attitudes."""
import numpy as np

from skinav_graph.models import strapdown as sd
from skinav_graph.data.samples import ImuSamples
from skinav_graph.nav.earth import LocalFrame, normal_gravity_mps2
from skinav_graph.nav.rotations import R_from_euler, attitude_error_n

FRAME = LocalFrame(46.30, 7.48, 2200.0)


def _imu(n=3000, seed=0, rate=100.0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    f = np.cumsum(rng.standard_normal((n, 3)) * 0.05, axis=0) + [0.0, 0.0, -9.8]
    w = np.cumsum(rng.standard_normal((n, 3)) * 0.02, axis=0)
    return ImuSamples(t, f, w)


def test_gravity_scalar_matches_earth():
    for lat, h in ((0.0, 0.0), (0.81, 2200.0), (-1.2, 8000.0)):
        assert abs(sd.gravity_scalar(lat, h) - float(normal_gravity_mps2(lat, h))) < 1e-12


def test_step_converges_to_a_ten_times_finer_integration():
    """Same constant rates per sample, integrated in 10 sub-steps: the difference is the trapezoid's
    position error only (sub-mm over 30 s of random 1 g-scale motion), velocity and attitude agree to 1e-6."""
    imu = _imu()
    sub = 10
    n = len(imu)
    ts = np.arange((n - 1) * sub + 1) / (100.0 * sub)
    fine = ImuSamples(ts, np.vstack([imu.specific_force_b[:1], np.repeat(imu.specific_force_b[1:], sub, 0)]),
                      np.vstack([imu.angular_rate_b[:1], np.repeat(imu.angular_rate_b[1:], sub, 0)]))
    args = (np.array([10.0, 20.0, -5.0]), np.array([15.0, -8.0, 2.0]), R_from_euler(np.array([0.3, -0.2, 1.0])))
    p, v, R = sd.integrate(FRAME, imu, 0, *args)
    pf, vf, Rf = (x[::sub] for x in sd.integrate(FRAME, fine, 0, *args))
    assert np.abs(p - pf).max() < 1e-3
    assert np.abs(v - vf).max() < 2e-6
    assert np.abs(attitude_error_n(R, Rf)).max() < 1e-8


def test_a_step_with_negative_dt_undoes_a_step():
    x0 = sd.state_tuple(sd.from_n(FRAME, np.array([100.0, 50.0, -20.0]), np.array([20.0, -5.0, 3.0]),
                                  R_from_euler(np.radians([40.0, -10.0, 150.0]))))
    f, w = (3.0, -15.0, -20.0), (1.5, 0.3, -1.2)
    x1, dv = sd.step_tuple(x0, *f, *w, 0.01)
    xb, dvb = sd.step_tuple(x1, *f, *w, -0.01)
    d = np.abs(np.array(xb) - np.array(x0))
    assert d[0] < 1e-13 and d[1] < 1e-13 and d[2] < 1e-8 and d[3:6].max() < 1e-8 and d[6:].max() < 1e-12
    assert np.allclose(dvb, -np.asarray(dv), atol=1e-4)


def test_body_attitudes_match_the_strapdown_at_rest():
    n = 6000
    R0 = R_from_euler(np.radians([3.0, -2.0, 70.0]))
    w = np.tile(R0.T @ FRAME.earth_rate_n, (n, 1)) + np.array([0.01, -0.02, 0.03])
    f = np.tile(-(R0.T @ FRAME.gravity_n(np.zeros(3))), (n, 1))
    imu = ImuSamples(np.arange(n) / 100.0, f, w + 0.3 * np.sin(np.arange(n) / 50.0)[:, None])
    bias = np.array([0.01, -0.02, 0.03])
    Rb = sd.body_attitudes(imu, 0, n, R0, bias, FRAME.earth_rate_n)
    _, _, Rs = sd.integrate(FRAME, imu, 0, np.zeros(3), np.zeros(3), R0, gyro_bias_b=bias)
    assert np.abs(attitude_error_n(Rb, Rs)).max() < 1e-7
