"""The two sequence filters the solve path needs, in numpy: a centred moving mean and a first-order recursion.

They stand in for ``scipy.ndimage.uniform_filter1d`` and ``scipy.signal.lfilter``, whose imports (scipy.signal
pulls in scipy.stats, scipy.ndimage its own array-API layer) cost a run more than its whole solve.
:func:`moving_mean` performs scipy's own running sum in the same order, so its results are bit-identical;
:func:`ar1` is exact to rounding (tests/test_signals.py checks both against scipy).
"""
from __future__ import annotations

import math

import numpy as np


def moving_mean(x: np.ndarray, size: int, axis: int = -1, mode: str = "nearest") -> np.ndarray:
    """Mean over ``size`` samples along ``axis``, the window [i − size//2, i + (size−1)//2], the ends extended
    with the edge values (``mode="nearest"``) or the data mirrored about its ends (``"reflect"``: d c b a | a b
    c d | d c b a) — ``uniform_filter1d(x, size, axis, mode=mode)``.

    scipy's running sum on the padded signal, s₀ = Σ window₀, sₖ = sₖ₋₁ + (x[k+size−1] − x[k−1]), mₖ = sₖ / size,
    is a cumulative sum, and numpy's is sequential: the same additions in the same order.
    """
    x = np.asarray(x, dtype=float)
    size = int(size)
    if size < 1:
        raise ValueError(f"moving_mean: size must be at least 1, got {size}")
    if mode not in ("nearest", "reflect"):
        raise ValueError(f"moving_mean: mode must be nearest or reflect, got {mode!r}")
    if size == 1 or x.size == 0:
        return x.copy()
    x = np.moveaxis(x, axis, -1)
    before, after = size // 2, size - size // 2 - 1
    pad = [(0, 0)] * (x.ndim - 1) + [(before, after)]
    p = np.pad(x, pad, mode="edge" if mode == "nearest" else "symmetric")
    n = x.shape[-1]
    steps = np.empty(x.shape)
    steps[..., 0] = np.cumsum(p[..., :size], axis=-1)[..., -1]
    steps[..., 1:] = p[..., size:size + n - 1] - p[..., :n - 1]
    return np.moveaxis(np.cumsum(steps, axis=-1) / size, -1, axis)


def ar1(x: np.ndarray, rho: float, gain: float, y_before: np.ndarray | float = 0.0, axis: int = -1) -> np.ndarray:
    """y[n] = gain·x[n] + rho·y[n−1] along ``axis`` from y[−1] = ``y_before`` (``lfilter([gain], [1, −rho], x,
    zi=rho·y_before)``), for 0 ≤ rho < 1.

    In blocks short enough that rho^−m stays below 2¹⁰: y[n0 + m] = rho^(m+1) (y[n0 − 1] + Σ_{j≤m} rho^−(j+1)·gain·x[n0 + j]),
    a cumulative sum per block, so the cost is a few numpy operations per block instead of one per sample and
    the rounding stays within ~10 bits of a sequential loop's.
    """
    if not 0.0 <= rho < 1.0:
        raise ValueError(f"ar1: rho must be in [0, 1), got {rho}")
    x = np.moveaxis(np.asarray(x, dtype=float), axis, -1)
    n = x.shape[-1]
    out = np.empty(x.shape)
    prev = np.broadcast_to(np.asarray(y_before, dtype=float), x.shape[:-1]).astype(float)
    if rho == 0.0:
        out[...] = gain * x
        return np.moveaxis(out, -1, axis)
    block = max(1, min(n, int(10.0 * math.log(2.0) / -math.log(rho))))
    powers = rho ** np.arange(1, block + 1)           # rho^(m+1), m = 0 .. block-1
    for a in range(0, n, block):
        b = min(a + block, n)
        pw = powers[:b - a]
        acc = np.cumsum(gain * x[..., a:b] / pw, axis=-1)
        out[..., a:b] = pw * (prev[..., None] + acc)
        prev = out[..., b - 1]
    return np.moveaxis(out, -1, axis)


__all__ = ["moving_mean", "ar1"]
