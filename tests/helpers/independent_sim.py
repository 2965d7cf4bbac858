"""A second ski-run generator, independent of ``skinav_graph.sim`` (no code shared with it): the truth is a different
closed form, its derivatives are taken by complex step, the IMU samples are the exact increments of that truth.

Trajectory (n = local NED at the start, Earth-fixed)
    course χ(t) = χ₀ + A(t) sin Φ(t), a chirped weave (Φ̇ = 2π (f₀ + k t)) whose amplitude A(t) rises with a
    tanh ramp after the start; horizontal speed V(t) = V₀ (tanh ramps up after the static phase and down before
    the stop) + a slow swell; vertical velocity V(t) tan σ(t) with the slope σ(t) rolling; position = ∫ v by
    5-point Gauss–Legendre per IMU interval.
Attitude (ZYX)
    heading χ + 3°, pitch −σ − 0.35 rad − 0.08 sin 2Φ (a forward lean), roll atan(0.8 V χ̇ / g) (the lean into the
    turn); ω_nb^b = vee(Rᵀ Ṙ), Ṙ by complex step.
IMU (interval-end: sample j is the constant rate over (t_{j−1}, t_j])
    ω_ib from the exact relative rotation R_{j−1}ᵀ Exp(ω_ie Δt) R_j; f from the exact velocity increment through
    the left Jacobian of the constant-rate rotation (f = (Δt J_l(θ))⁻¹ R_{j−1}ᵀ (Δv + ∫ (2 ω_ie × v − g) dt));
    gravity: Somigliana + free-air, pointing to a spherical Earth's centre from each point. Errors: white noise,
    a turn-on bias, a first-order Gauss–Markov in-run bias (σ, τ), per grade.
GNSS (1 Hz)
    antenna p + R a; velocity the antenna's at the epoch (``velocity_time_tag`` instantaneous) or its mean over
    the interval since the previous epoch (interval_average); errors: Gauss–Markov (σ, τ) + white on positions,
    white on velocities; reported σ the model's.
Magnetometer (20 Hz, optional): R_nbᵀ h_n + white noise, no iron errors (calibration identity).
"""
from __future__ import annotations

import datetime as _dt
import math

import numpy as np

from skinav_graph.data.samples import GnssFixes, ImuSamples, MagSamples, Run, Trajectory
from skinav_graph.nav.earth import LocalFrame, reference_field_n_uT
from skinav_graph.nav.rotations import quat_wxyz_from_R
from skinav_graph.sensors import profiles

OMEGA_E = 7.292115e-5
R_EARTH = 6_371_000.0
LAT, LON, H0 = 47.05, 10.95, 2300.0            # another mountain: not the project's default origin
STATIC_S, MOTION_S, STOP_S = 45.0, 70.0, 5.0
GRADES = {
    # white noise (gyro rad/s/√Hz, accel m/s²/√Hz), turn-on bias σ (rad/s, m/s²), in-run σ and τ, profile
    "mems": dict(gw=0.04 * math.pi / 180, aw=0.0025, gb=0.3 * math.pi / 180, ab=0.02,
                 gm=(10.0 / 3600 * math.pi / 180, 200.0), am=(0.002, 200.0), profile="mti_class"),
    "consumer": dict(gw=0.0035 * math.pi / 180, aw=6.5e-4, gb=0.4 * math.pi / 180, ab=0.08,
                     gm=(25.0 / 3600 * math.pi / 180, 300.0), am=(0.008, 300.0), profile="consumer_mems"),
}


def _ramp(t, c, w):
    return 0.5 * (1.0 + np.tanh((t - c) / w))


def _ramp_dot(t, c, w):
    return 0.5 / w / np.cosh((t - c) / w) ** 2


class Truth:
    """The closed-form truth (every function accepts complex times for the complex-step derivatives)."""

    def __init__(self, seed_shape: int = 0):
        r = np.random.default_rng(1000 + seed_shape)
        self.chi0 = math.radians(200.0 + 10 * r.standard_normal())
        self.A0 = math.radians(32.0)
        self.f0, self.k = 0.30, 0.0008            # Hz, Hz/s: 3.3 s cycles slowing down
        self.V0 = 17.0
        self.t_go, self.t_stop = STATIC_S + 3.0, STATIC_S + MOTION_S

    def phase(self, t):
        u = t - STATIC_S
        return 2 * np.pi * (self.f0 * u + 0.5 * self.k * u * u)

    def chi(self, t):
        return self.chi0 + self.A0 * _ramp(t, self.t_go + 4.0, 1.2) * (1 - _ramp(t, self.t_stop - 4.0, 1.0)) \
            * np.sin(self.phase(t))

    def chi_dot(self, t):
        u = t - STATIC_S
        env = _ramp(t, self.t_go + 4.0, 1.2) * (1 - _ramp(t, self.t_stop - 4.0, 1.0))
        env_dot = (_ramp_dot(t, self.t_go + 4.0, 1.2) * (1 - _ramp(t, self.t_stop - 4.0, 1.0))
                   - _ramp(t, self.t_go + 4.0, 1.2) * _ramp_dot(t, self.t_stop - 4.0, 1.0))
        ph = self.phase(t)
        return self.A0 * (env_dot * np.sin(ph) + env * np.cos(ph) * 2 * np.pi * (self.f0 + self.k * u))

    def speed(self, t):
        return self.V0 * _ramp(t, self.t_go, 1.0) * (1 - _ramp(t, self.t_stop, 1.2)) * (1 + 0.08 * np.sin(0.11 * t))

    def slope(self, t):
        return math.radians(19.0) + math.radians(4.0) * np.sin(0.07 * t + 0.4)

    def vel_n(self, t):
        V, c = self.speed(t), self.chi(t)
        return np.stack([V * np.cos(c), V * np.sin(c), V * np.tan(self.slope(t))], axis=-1)

    def euler(self, t):
        V, cd = self.speed(t), self.chi_dot(t)
        roll = np.arctan(0.8 * V * cd / 9.81)
        pitch = -self.slope(t) * _ramp(t, self.t_go, 1.0) - 0.35 - 0.08 * np.sin(2 * self.phase(t)) \
            * _ramp(t, self.t_go + 4.0, 1.2)
        return roll, pitch, self.chi(t) + math.radians(3.0)

    def R_nb(self, t):
        r, p, y = self.euler(t)
        cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
        return np.stack([np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
                         np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
                         np.stack([-sp, cp * sr, cp * cr], -1)], -2)


def _cstep(f, t, h=1e-20):
    return np.imag(f(np.asarray(t, float) + 1j * h)) / h


def _skew(v):
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = np.zeros_like(x)
    return np.stack([np.stack([o, -z, y], -1), np.stack([z, o, -x], -1), np.stack([-y, x, o], -1)], -2)


def _log(R):
    c = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1) / 2, -1, 1)
    th = np.arccos(c)
    v = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    s = np.where(th > 1e-9, th / (2 * np.sin(np.maximum(th, 1e-12))), 0.5)
    return v * s[..., None]


def _exp(v):
    th = np.linalg.norm(v, axis=-1)[..., None, None]
    K = _skew(v)
    a = np.where(th > 1e-12, np.sin(th) / np.maximum(th, 1e-300), 1.0)
    b = np.where(th > 1e-12, (1 - np.cos(th)) / np.maximum(th, 1e-300) ** 2, 0.5)
    return np.eye(3) + a * K + b * (K @ K)


def _left_jacobian(v):
    th = np.linalg.norm(v, axis=-1)[..., None, None]
    K = _skew(v)
    a = np.where(th > 1e-6, (1 - np.cos(th)) / np.maximum(th, 1e-300) ** 2, 0.5)
    b = np.where(th > 1e-6, (th - np.sin(th)) / np.maximum(th, 1e-300) ** 3, 1.0 / 6.0)
    return np.eye(3) + a * K + b * (K @ K)


def _gravity(p):
    lat = math.radians(LAT)
    g0 = 9.7803253359 * (1 + 0.00193185265241 * math.sin(lat) ** 2) / math.sqrt(1 - 0.00669437999013 * math.sin(lat) ** 2)
    g = g0 - 3.086e-6 * (H0 - p[..., 2])
    d = np.stack([-p[..., 0] / R_EARTH, -p[..., 1] / R_EARTH, np.ones(p.shape[:-1])], -1)
    return g[..., None] * d / np.linalg.norm(d, axis=-1, keepdims=True)


def _gauss_markov(rng, n, sigma, tau, dt):
    phi = math.exp(-dt / tau)
    w = sigma * math.sqrt(1 - phi * phi)
    x = np.empty((n, 3))
    x[0] = sigma * rng.standard_normal(3)
    e = rng.standard_normal((n, 3)) * w
    for i in range(1, n):
        x[i] = phi * x[i - 1] + e[i]
    return x


def independent_run(seed: int, grade: str = "mems", *, velocity_time_tag: str = "instantaneous",
                    with_mag: bool = True, errors: bool = True, rate_hz: float = 100.0) -> Run:
    """One run: the truth above, the grade's errors (seeded), GNSS at 1 Hz, clocks synchronous (declared: not)."""
    gr = GRADES[grade]
    rng = np.random.default_rng(seed)
    tr = Truth(seed)
    frame = LocalFrame(LAT, LON, H0)
    T = STATIC_S + MOTION_S + STOP_S
    t = np.arange(int(round(T * rate_hz)) + 1) / rate_hz
    dt = 1.0 / rate_hz
    # positions by Gauss–Legendre over each interval
    xg, wg = np.polynomial.legendre.leggauss(5)
    tt = t[:-1, None] + 0.5 * dt * (xg[None, :] + 1)
    v_nodes = tr.vel_n(tt)
    dp = 0.5 * dt * np.einsum("k,nkc->nc", wg, v_nodes)
    pos = np.vstack([np.zeros((1, 3)), np.cumsum(dp, axis=0)])
    vel = tr.vel_n(t)
    R = tr.R_nb(t)
    w_ie = OMEGA_E * np.array([math.cos(math.radians(LAT)), 0.0, -math.sin(math.radians(LAT))])
    # IMU: exact increments over (t_{j-1}, t_j]
    Rie = _exp(w_ie * dt)
    rel = np.einsum("nji,jk,nkl->nil", R[:-1], Rie, R[1:])
    theta = _log(rel)
    cor = 0.5 * dt * np.einsum("k,nkc->nc", wg, np.cross(2 * w_ie, v_nodes))
    g_mid = _gravity(0.5 * (pos[1:] + pos[:-1])) * dt
    dv = vel[1:] - vel[:-1] + cor - g_mid
    J = _left_jacobian(theta) * dt
    f = np.linalg.solve(J, np.einsum("nji,nj->ni", R[:-1], dv)[..., None])[..., 0]
    w = theta / dt
    f = np.vstack([f[:1], f])              # sample 0: the rate of the first interval (at rest)
    w = np.vstack([w[:1], w])
    gyro_bias = accel_bias = np.zeros((len(t), 3))
    if errors:
        gyro_bias = gr["gb"] * rng.standard_normal(3) + _gauss_markov(rng, len(t), *gr["gm"], dt)
        accel_bias = gr["ab"] * rng.standard_normal(3) + _gauss_markov(rng, len(t), *gr["am"], dt)
        w = w + gyro_bias + gr["gw"] * math.sqrt(rate_hz) * rng.standard_normal(w.shape)
        f = f + accel_bias + gr["aw"] * math.sqrt(rate_hz) * rng.standard_normal(f.shape)
    imu = ImuSamples(t, f, w)
    # GNSS at 1 Hz
    arm = np.array([-0.2, 0.05, -0.4])
    k = np.arange(0, len(t), int(round(rate_hz)))
    tg = t[k]
    ant = pos[k] + R[k] @ arm
    Rdot = _cstep(tr.R_nb, tg)
    v_ant = vel[k] + Rdot @ arm
    if velocity_time_tag == "interval_average":
        prev = np.concatenate([[pos[0] + R[0] @ arm], ant[:-1]])
        span = np.diff(np.concatenate([[tg[0] - 1.0], tg]))
        v_ant = np.where(np.arange(len(tg))[:, None] > 0, (ant - prev) / span[:, None], v_ant)
    sh, sv, tau, wh, wv, vh, vv = 0.25, 0.5, 40.0, 0.05, 0.1, 0.05, 0.08
    if errors:
        gm = _gauss_markov(rng, len(tg), 1.0, tau, 1.0) * np.array([sh, sh, sv])
        ant = ant + gm + rng.standard_normal(ant.shape) * np.array([wh, wh, wv])
        v_ant = v_ant + rng.standard_normal(v_ant.shape) * np.array([vh, vh, vv])
    lat, lon, h = frame.to_geodetic(ant)
    n = len(tg)
    sig_p = np.tile(np.sqrt(np.array([sh, sh, sv]) ** 2 + np.array([wh, wh, wv]) ** 2), (n, 1))
    gnss = GnssFixes(tg, lat, lon, h, sig_p, np.full(n, 2), v_ant, np.tile([vh, vh, vv], (n, 1)))
    gnss_m = profiles.gnss_model(dict(profiles.GNSS_PROFILES["l1_float"], pos_sigma_h_m=sh, pos_sigma_v_m=sv,
                                      pos_tau_s=tau, pos_white_h_m=wh, pos_white_v_m=wv, vel_sigma_h_mps=vh,
                                      vel_sigma_v_mps=vv))
    date = _dt.date(2026, 1, 20)
    mag = mag_m = None
    if with_mag:
        h_n = reference_field_n_uT(LAT, LON, H0, date)
        km = np.arange(0, len(t), int(round(rate_hz / 20.0)))
        hb = np.einsum("nji,j->ni", R[km], h_n)
        if errors:
            hb = hb + 0.2 * rng.standard_normal(hb.shape)
        mag = MagSamples(t[km], hb)
        mag_m = profiles.mag_model(dict(profiles.MAG_PROFILES["mti_mag"], disturbance_count=0))
    ref = Trajectory(t, pos, vel, quat_wxyz_from_R(R), accel_bias_b=accel_bias, gyro_bias_b=gyro_bias)
    return Run(name=f"independent_{grade}_{seed}", frame=frame, imu=imu, gnss=gnss,
               imu_model=profiles.imu_model(profiles.IMU_PROFILES[gr["profile"]]), gnss_model=gnss_m, mag=mag,
               mag_model=mag_m, lever_arm_b_m=arm, reference=ref, motion_start_s=tr.t_go - 3.0,
               motion_end_s=tr.t_stop + 3.0, date=date, epoch_gpst_unix_s=1768903200.0,
               metadata={"simulator": "tests/helpers/independent_sim", "grade": grade,
                         "gnss_velocity_time_tag": velocity_time_tag})


__all__ = ["independent_run", "Truth", "GRADES"]
