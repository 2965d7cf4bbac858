"""Report test data without the simulator or the solvers: a smooth ski-like run (static phase, turns down a
slope, stop) with its sensors, and SolverOutputs made from the reference plus a known perturbation whose
size follows the covariance the output reports (growing inside outages for the forward filter)."""
from __future__ import annotations

import datetime as dt

import numpy as np

from skinav_graph.sensors import profiles as sensors
from skinav_graph.data.samples import (Gates, GnssFixes, ImuSamples, MagSamples, OutageWindow, Run, Trajectory,
                                       apply_outages)
from skinav_graph.nav.earth import LocalFrame
from skinav_graph.nav.rotations import R_from_euler, exp_so3, log_so3, quat_wxyz_from_R
from skinav_graph.data.solution import Innovations, SolverOutput

from helpers.small_runs import made_stats

FIELD_N_UT = np.array([21.5, 0.8, 42.9])
TRUE_GYRO_BIAS_DPS = np.array([0.12, -0.2, 0.83])     # the paper's Fig. 9 z bias
TRUE_ACCEL_BIAS = np.array([0.03, -0.02, 0.04])


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def make_run(*, static_s: float = 20.0, motion_s: float = 40.0, end_s: float = 5.0, imu_hz: float = 100.0,
             with_mag: bool = True, outages: tuple[tuple[float, float], ...] = ((8.0, 10.0),),
             with_reference: bool = True, with_gates: bool = True, gnss_velocity: bool = True, seed: int = 0,
             name: str = "report_case") -> Run:
    """A run whose outage windows (start after motion start, duration) are already applied."""
    rng = np.random.default_rng(seed)
    frame = LocalFrame(46.3, 7.48, 2200.0)
    T = static_s + motion_s + end_s
    t = np.arange(1, int(round(T * imu_hz)) + 1) / imu_hz
    ms, me = static_s, static_s + motion_s
    ramp = _smoothstep((t - ms) / 4.0) * (1.0 - _smoothstep((t - (me - 4.0)) / 4.0))
    speed = 18.0 * ramp
    s = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(t))])
    wavelength, amp = 50.0, 6.0
    lateral = amp * np.sin(2 * np.pi * s / wavelength) * _smoothstep(s / 20.0)
    fall = np.radians(160.0)
    u, r = np.array([np.cos(fall), np.sin(fall)]), np.array([-np.sin(fall), np.cos(fall)])
    ne = s[:, None] * u + lateral[:, None] * r
    pos = np.column_stack([ne, s * np.tan(np.radians(20.0))])
    vel = np.gradient(pos, t, axis=0)
    acc = np.gradient(vel, t, axis=0)
    v_h = np.hypot(vel[:, 0], vel[:, 1])
    heading = np.where(v_h > 0.3, np.arctan2(vel[:, 1], vel[:, 0]), fall)
    a_lat = (acc[:, 1] * np.cos(heading) - acc[:, 0] * np.sin(heading))
    roll = np.arctan2(a_lat, 9.81) * ramp
    pitch = np.radians(-20.0) * ramp + np.radians(4.0) * np.sin(0.7 * t) * ramp
    R = R_from_euler(np.column_stack([roll, pitch, heading]))
    quat = quat_wxyz_from_R(R)
    n = len(t)
    gyro_bias = np.radians(TRUE_GYRO_BIAS_DPS) + np.radians(0.01) * np.sin(t / 60.0)[:, None]
    accel_bias = np.tile(TRUE_ACCEL_BIAS, (n, 1))
    reference = Trajectory(t, pos, vel, quat, accel_bias_b=accel_bias, gyro_bias_b=gyro_bias)

    # IMU: rates from the attitude increments, specific force from the acceleration, plus biases and noise.
    g_n = frame.gravity_n(pos)
    f_b = np.einsum("nji,nj->ni", R, acc - g_n)
    dR = np.swapaxes(R[:-1], 1, 2) @ R[1:]
    w_b = np.concatenate([np.zeros((1, 3)), log_so3(dR) * imu_hz])
    w_b += np.einsum("nji,j->ni", R, frame.earth_rate_n)
    imu = ImuSamples(t, f_b + accel_bias + rng.normal(0, 0.03, (n, 3)),
                     w_b + gyro_bias + rng.normal(0, np.radians(0.3), (n, 3)))

    # GNSS at 1 Hz: antenna positions with noise and one outlier, velocities.
    tg = np.arange(1.0, T, 1.0)
    k = np.searchsorted(t, tg)
    arm = np.array([-0.15, 0.0, -0.35])
    p_ant = pos[k] + R[k] @ arm + rng.normal(0, [0.3, 0.3, 0.6], (len(tg), 3))
    outlier = int(np.searchsorted(tg, ms + 25.0))
    p_ant[outlier] += [6.0, -4.0, 3.0]
    lat, lon, h = frame.to_geodetic(p_ant)
    vg = (vel[k] + rng.normal(0, 0.1, (len(tg), 3))) if gnss_velocity else None
    gnss = GnssFixes(tg, lat, lon, h, np.tile([0.3, 0.3, 0.6], (len(tg), 1)), np.full(len(tg), 2), vg,
                     None if vg is None else np.full((len(tg), 3), 0.1), np.full(len(tg), 8))
    windows = tuple(OutageWindow(ms + a, ms + a + d) for a, d in outages)
    withheld = None
    if windows:
        gnss, withheld = apply_outages(gnss, windows)

    mag = None
    if with_mag:
        km = np.arange(0, n, int(imu_hz // 20))
        mag = MagSamples(t[km], np.einsum("nji,j->ni", R[km], FIELD_N_UT) + rng.normal(0, 0.2, (len(km), 3)))

    gates = None
    if with_gates:
        sk = wavelength / 4 + wavelength / 2 * np.arange(int((s[-1] - wavelength / 4) // (wavelength / 2)) + 1)
        sk = sk[sk > 20.0]
        tk = np.interp(sk, s[(t > ms) & (t < me)], t[(t > ms) & (t < me)])
        idx = np.searchsorted(t, tk)
        side = np.sign(lateral[idx])
        gp = pos[idx] + np.column_stack([side * r[0], side * r[1], np.zeros(len(idx))]) * 1.0
        gates = Gates(tuple(f"G{i + 1}" for i in range(len(gp))), gp)

    return Run(name=name, frame=frame, imu=imu, gnss=gnss,
               imu_model=sensors.imu_model(sensors.IMU_PROFILES["mti_class"]),
               gnss_model=sensors.gnss_model(sensors.GNSS_PROFILES["l1_float"]),
               mag=mag, mag_model=sensors.mag_model(sensors.MAG_PROFILES["mti_mag"]) if with_mag else None,
               lever_arm_b_m=arm, reference=reference if with_reference else None, gates=gates,
               outages=windows, gnss_withheld=withheld, motion_start_s=ms, motion_end_s=me,
               date=dt.date(2026, 2, 15),
               metadata={"profiles": {"imu": "mti_class", "gnss": "l1_float", "mag": "mti_mag"}, "seed": seed})


def _smooth_noise(rng, t, k, period_s=6.0):
    """(N, k) smooth zero-mean unit-variance noise (random sinusoids)."""
    out = np.zeros((len(t), k))
    for _ in range(4):
        f = rng.uniform(0.5, 2.0, k) / period_s
        out += np.sqrt(2.0 / 4) * np.sin(2 * np.pi * f * t[:, None] + rng.uniform(0, 2 * np.pi, k))
    return out


def _growth(run: Run, t: np.ndarray, smoothed: bool) -> np.ndarray:
    """Error growth factor (≥ 1): quadratic inside an outage for a filter, a bump peaking mid-outage (and far
    smaller) for a smoother."""
    g = np.ones(len(t))
    for w in run.outages:
        x = np.clip((t - w.start_s) / w.duration_s, 0.0, None)
        if smoothed:
            g += 2.0 * np.where(x < 1.0, np.sin(np.pi * x), 0.0)
        else:
            decay = np.where(x > 1.0, np.exp(-(t - w.end_s) / 2.0), 1.0)
            g += 8.0 * np.minimum(x, 1.0) ** 2 * decay
    return g


def make_trajectory(run: Run, rng, *, smoothed: bool, scale: float = 1.0, with_cov: bool = True,
                    with_biases: bool = True) -> Trajectory:
    ref = run.reference
    t = run.imu.t_s
    if ref is None:      # no truth: a plausible path built from the GNSS fixes
        pos = np.column_stack([np.interp(t, run.gnss.t_s, run.gnss_pos_n[:, i]) for i in range(3)])
        vel = np.gradient(pos, t, axis=0)
        R_true = R_from_euler(np.column_stack([np.zeros(len(t)), np.zeros(len(t)),
                                               np.arctan2(vel[:, 1], vel[:, 0] + 1e-9)]))
        gb, ab = np.tile(np.radians(TRUE_GYRO_BIAS_DPS), (len(t), 1)), np.tile(TRUE_ACCEL_BIAS, (len(t), 1))
    else:
        pos, vel, R_true, gb, ab = ref.pos_n, ref.vel_n, ref.R_nb, ref.gyro_bias_b, ref.accel_bias_b
    g = _growth(run, t, smoothed)[:, None]
    s_p, s_v, s_a = 0.15 * scale * g, 0.05 * scale * np.sqrt(g), np.radians(0.5) * scale * np.ones((len(t), 1))
    s_p = s_p * np.array([1.0, 1.0, 1.6])
    sig = np.column_stack([s_p, np.broadcast_to(s_v, (len(t), 3)), np.broadcast_to(s_a, (len(t), 3))])
    z = _smooth_noise(rng, t, 9)
    d = sig * z
    R = exp_so3(-d[:, 6:9]) @ R_true            # R_true = Exp(φ) R_est
    conv = 1.0 + 9.0 * np.exp(-np.clip(t - (run.motion_start_s or t[0]), 0, None) / 8.0)
    s_ab = 0.01 * conv[:, None] * np.ones((1, 3))
    s_gb = np.radians(0.02) * conv[:, None] * np.ones((1, 3))
    return Trajectory(t, pos - d[:, 0:3], vel - d[:, 3:6], quat_wxyz_from_R(R),
                      cov_nav=(np.einsum("ni,ij->nij", sig ** 2, np.eye(9)) if with_cov else None),
                      accel_bias_b=(ab + s_ab * _smooth_noise(rng, t, 3, 30.0)) if with_biases else None,
                      gyro_bias_b=(gb + s_gb * _smooth_noise(rng, t, 3, 30.0)) if with_biases else None,
                      sigma_bias=np.column_stack([s_ab, s_gb]) if with_biases else None)


def _innovations(run: Run, rng, kind: str, scale: float) -> Innovations:
    if kind == "mag":
        t, sigma = run.mag.t_s, np.full((len(run.mag), 3), 0.4)
    else:
        t, sigma = run.gnss.t_s, np.tile([0.35, 0.35, 0.7] if kind == "gnss_pos" else [0.15, 0.15, 0.3],
                                          (len(run.gnss), 1))
        if kind == "gnss_vel" and run.gnss.vel_n is None:
            raise ValueError("no velocities")
    sigma = sigma * scale
    res = rng.normal(0, 1, sigma.shape) * sigma
    accepted = np.ones(len(t), bool)
    if kind == "gnss_pos":
        k = int(np.argmin(np.abs(t - ((run.motion_start_s or 0.0) + 25.0))))
        res[k] = [6.0, -4.0, -3.0]
        accepted[k] = False
    return Innovations(kind, t, res, sigma, np.sum((res / sigma) ** 2, axis=1), accepted)


def make_outputs(run: Run, *, seed: int = 1, solvers=("ekf_rts", "graph_batch"), with_cov: bool = True,
                 with_biases: bool = True) -> dict[str, SolverOutput]:
    rng = np.random.default_rng(seed)
    kinds = ["gnss_pos"] + (["gnss_vel"] if run.gnss.vel_n is not None else []) + (["mag"] if run.mag is not None else [])
    outputs = {}
    for solver in solvers:
        if solver == "ekf_rts":
            sols = {"ekf_forward": make_trajectory(run, rng, smoothed=False, with_cov=with_cov, with_biases=with_biases),
                    "ekf_rts": make_trajectory(run, rng, smoothed=True, scale=0.7, with_cov=with_cov,
                                               with_biases=with_biases)}
            final, scale = "ekf_rts", 1.0
            info = {"alignment_t_s": run.motion_start_s, "rpy_deg": [0.1, -0.3, 160.2],
                    "gyro_bias_dps": [0.12, -0.2, 0.83]}
            timings = {"forward": 0.8, "smoother": 0.3}
        else:
            sols = {solver: make_trajectory(run, rng, smoothed=True, scale=0.6, with_cov=with_cov,
                                            with_biases=with_biases)}
            final, scale = solver, 0.6
            info = {"keyframes": 650}
            timings = {"build": 0.4, "optimize": 1.1, "marginals": 0.3}
        inns = tuple(_innovations(run, rng, k, scale) for k in kinds)
        outputs[solver] = SolverOutput(solver, sols, final, made_stats(**info), inns,
                                       {**timings, "total": sum(timings.values())})
    return outputs
