"""IMU synthesis: exact samples from the truth, then the sensor's errors.

Error model, per sensor axis (applied in the IMU's own axes, after the mounting rotation body → sensor):

    measured = (1 + s) ⊙ (true + vibration) + b_turn_on + b_in_run(t) + white,   clipped at ±range

* ``s`` scale-factor error, a random constant ~ N(0, scale_factor_sigma) per axis;
* ``b_turn_on`` a random constant ~ N(0, turn_on_bias_sigma) per axis;
* ``b_in_run`` a first-order Gauss–Markov process (σ, T), exact discrete recursion from
  :func:`skinav_graph.sensors.profiles.gauss_markov_discrete`, started in its stationary distribution;
* ``white`` N(0, density·√rate) per sample (a rate averaged over 1/rate);
* ``vibration`` ski chatter: Gaussian noise band-limited to the profile's band (5–50 Hz, clipped at the
  Nyquist frequency) by an FFT mask, unit variance scaled to the profile's RMS times speed / 20 m/s, so it is
  absent while the skier stands still;
* saturation: clipping at the profile's range (``gyro_range``/``accel_range``) on every axis: a clipped sample
  holds exactly ±range, and :func:`saturate` counts the clipped samples per axis.

The solvers see the total bias b_turn_on + b_in_run (what :attr:`.Run.reference` carries, in the body frame);
scale factors and vibration are unmodelled errors for them.
"""
from __future__ import annotations

from typing import Callable

import numpy as np
from scipy.signal import lfilter

from ..sensors.profiles import ImuErrorModel, gauss_markov_discrete

VIBRATION_REFERENCE_SPEED_MPS = 20.0


def gauss_markov(rng: np.random.Generator, n: int, sigma, tau_s, dt_s: float) -> np.ndarray:
    """(n, k) first-order Gauss–Markov samples, one column per (σ, T) pair, stationary from the start."""
    sigma = np.atleast_1d(np.asarray(sigma, float))
    tau = np.broadcast_to(np.atleast_1d(np.asarray(tau_s, float)), sigma.shape)
    phi, sigma_w = gauss_markov_discrete(sigma, tau, dt_s)
    z = rng.standard_normal((n, sigma.size))
    out = np.empty((n, sigma.size))
    for i in range(sigma.size):            # the recursion runs in lfilter; the loop is over axes only
        x = sigma_w[i] * z[:, i]
        x[0] = sigma[i] * z[0, i]          # b_0 from the stationary distribution
        out[:, i] = lfilter([1.0], [1.0, -phi[i]], x)
    return out


def band_limited_noise(rng: np.random.Generator, n: int, rate_hz: float, band_hz: tuple[float, float],
                       k: int = 3) -> np.ndarray:
    """(n, k) Gaussian noise of unit variance with its power confined to ``band_hz`` (FFT mask)."""
    lo, hi = float(band_hz[0]), min(float(band_hz[1]), 0.5 * rate_hz)
    z = rng.standard_normal((n, k))
    if hi <= lo:
        return np.zeros((n, k))
    Z = np.fft.rfft(z, axis=0)
    f = np.fft.rfftfreq(n, 1.0 / rate_hz)
    keep = (f >= lo) & (f <= hi)
    Z[~keep] = 0.0
    x = np.fft.irfft(Z, n=n, axis=0)
    # Expected variance of the masked white noise is the kept fraction of the (two-sided) spectrum.
    frac = (2.0 * keep.sum() - keep[0] - (keep[-1] if n % 2 == 0 else 0)) / n
    return x / np.sqrt(frac)


def saturate(values: np.ndarray, range_: float) -> tuple[np.ndarray, np.ndarray]:
    """(values clipped to ±range, (N, 3) mask of the clipped samples)."""
    clipped = np.abs(values) > range_
    return np.clip(values, -range_, range_), clipped


def add_imu_errors(model: ImuErrorModel, f_s: np.ndarray, w_s: np.ndarray, speed_mps: np.ndarray,
                   rng: Callable[[str], np.random.Generator], *, turn_on: dict | None = None,
                   clip: bool = True) -> dict:
    """Apply the error model to exact sensor-axis samples (N, 3). ``rng(name)`` gives one stream per source.

    ``turn_on`` may give the turn-on bias of ``"accel"``/``"gyro"`` (3 values, SI) instead of a draw (the draw
    is made all the same, so the other sources keep their values); ``clip=False`` leaves out the saturation.
    Returns measured ``specific_force``/``angular_rate`` and the truth of every error source.
    """
    n = len(f_s)
    rate = model.rate_hz
    dt = 1.0 / rate
    out = {}
    for kind, true, noise_d, ton, gm_s, gm_t, sf, rms, rng_ in (
            ("accel", f_s, model.accel_noise_density, model.accel_turn_on_bias_sigma, model.accel_bias_sigma,
             model.accel_bias_tau_s, model.accel_scale_factor_sigma, model.vibration_accel_rms, model.accel_range),
            ("gyro", w_s, model.gyro_noise_density, model.gyro_turn_on_bias_sigma, model.gyro_bias_sigma,
             model.gyro_bias_tau_s, model.gyro_scale_factor_sigma, model.vibration_gyro_rms, model.gyro_range)):
        noise_d, ton, gm_s, gm_t = (np.broadcast_to(np.asarray(x, float), (3,)) for x in (noise_d, ton, gm_s, gm_t))
        scale = sf * rng(f"{kind}_scale_factor").standard_normal(3)
        drawn = ton * rng(f"{kind}_turn_on_bias").standard_normal(3)
        fixed = (turn_on or {}).get(kind)
        b_on = drawn if fixed is None else np.asarray(fixed, float)
        in_run = gauss_markov(rng(f"{kind}_in_run_bias"), n, gm_s, gm_t, dt)
        white = noise_d * np.sqrt(rate) * rng(f"{kind}_white_noise").standard_normal((n, 3))
        vib = (rms * (np.asarray(speed_mps) / VIBRATION_REFERENCE_SPEED_MPS)[:, None]
               * band_limited_noise(rng(f"{kind}_vibration"), n, rate, model.vibration_band_hz))
        meas = (1.0 + scale) * (true + vib) + b_on + in_run + white
        saturated = np.zeros(meas.shape, bool)
        if clip:
            meas, saturated = saturate(meas, rng_)
        out[kind] = dict(measured=meas, scale_factor=scale, turn_on_bias=b_on, in_run_bias=in_run,
                         bias=b_on + in_run, white=white, vibration=vib, saturated=saturated)
    return out
