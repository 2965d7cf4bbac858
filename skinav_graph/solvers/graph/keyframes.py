"""Keyframe times and the IMU pieces between them.

Keyframes are a regular grid of IMU sample times, every GNSS epoch (at its own time stamp, usually between
two IMU samples), every raw GNSS epoch (tight coupling: the same way; a raw epoch within a microsecond of a fix
shares its keyframe) and the alignment epoch. Because an IMU sample holds a constant specific force and rate over
``(t[j-1], t[j]]`` (see :mod:`skinav_graph.data.samples`), a sample that straddles a keyframe is split into two
*pieces* with the same values and shorter intervals; integrating the pieces is exact, so a GNSS epoch needs
no interpolation of the state.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...data.samples import ImuSamples
from ...core.errors import DataError

_SNAP_S = 1e-6   # a GNSS time within this of an IMU time stamp is that sample's time


@dataclass(frozen=True, eq=False)
class Keyframes:
    """Keyframe times and the pieces of IMU samples between consecutive keyframes.

    Pieces ``piece_start[k] : piece_start[k+1]`` integrate keyframe k to k+1 (``piece_start`` has K entries,
    the last one equal to the number of pieces). ``piece_sample[p]`` is the IMU sample piece p belongs to and
    ``piece_end_is_sample[p]`` says whether the piece ends at that sample's time stamp (an output epoch).
    """

    t_s: np.ndarray                  # (K,)
    sample_index: np.ndarray         # (K,) IMU sample at or just after the keyframe time (t_s <= imu.t_s[i])
    at_sample: np.ndarray            # (K,) bool: the keyframe time is an IMU time stamp
    gnss_index: np.ndarray           # (K,) index into the GNSS fixes, -1 if none
    piece_start: np.ndarray          # (K,)
    piece_sample: np.ndarray         # (P,)
    piece_dt: np.ndarray             # (P,)
    piece_end_is_sample: np.ndarray  # (P,) bool
    piece_end_t_s: np.ndarray        # (P,) time at the end of each piece
    raw_index: np.ndarray | None = None   # (K,) index into the raw GNSS epochs, -1 if none

    def __len__(self) -> int:
        return len(self.t_s)

    def pieces(self, k: int) -> slice:
        """Pieces integrating keyframe k-1 to keyframe k (k >= 1)."""
        return slice(int(self.piece_start[k - 1]), int(self.piece_start[k]))

    def keyframe_of_gnss(self, n_fixes: int) -> np.ndarray:
        """(n_fixes,) keyframe of each GNSS fix, -1 for fixes outside the IMU span."""
        out = np.full(n_fixes, -1, np.int64)
        has = self.gnss_index >= 0
        out[self.gnss_index[has]] = np.flatnonzero(has)
        return out

    def keyframe_of_raw(self, n_epochs: int) -> np.ndarray:
        """(n_epochs,) keyframe of each raw GNSS epoch, -1 for epochs outside the IMU span."""
        out = np.full(n_epochs, -1, np.int64)
        if self.raw_index is not None:
            has = self.raw_index >= 0
            out[self.raw_index[has]] = np.flatnonzero(has)
        return out


def build_keyframes(imu: ImuSamples, gnss_t_s: np.ndarray, interval_s: float,
                    required_t_s: tuple[float, ...] = (), raw_t_s: np.ndarray | None = None) -> Keyframes:
    """Keyframes over the whole IMU span: a grid every ``interval_s``, every GNSS epoch inside the span, every
    raw GNSS epoch ``raw_t_s`` inside it and the ``required_t_s`` epochs (e.g. the alignment). Grid keyframes
    closer than a quarter interval to a GNSS, raw or required epoch are dropped (the first and last IMU samples
    always stay). A raw epoch within a microsecond of a fix is put at the fix's time (the same receiver epoch,
    its stamp rounded differently: two keyframes a rounding apart would make an interval of nothing)."""
    t = imu.t_s
    n = len(t)
    if not np.isfinite(interval_s) or interval_s <= 0:
        raise DataError(f"keyframe interval must be positive, got {interval_s}")
    # Regular grid of sample indices, at least one sample apart.
    dt_med = float(np.median(np.diff(t)))
    step = max(1, int(round(interval_s / dt_med)))
    grid = np.unique(np.concatenate([np.arange(0, n, step), [n - 1]]))
    grid_t = t[grid]

    g = np.asarray(gnss_t_s, float)
    inside = (g > t[0]) & (g <= t[-1])
    g_idx = np.flatnonzero(inside)
    g_t = g[g_idx].copy()
    # Snap GNSS times that coincide with IMU time stamps (so the keyframe is an output epoch).
    j = np.clip(np.searchsorted(t, g_t), 0, n - 1)
    near = np.abs(t[j] - g_t) < _SNAP_S
    g_t[near] = t[j[near]]
    r_t, r_idx = np.zeros(0), np.zeros(0, np.int64)
    if raw_t_s is not None:
        r = np.asarray(raw_t_s, float)
        r_idx = np.flatnonzero((r > t[0]) & (r <= t[-1]))
        r_t = r[r_idx].copy()
        j = np.clip(np.searchsorted(t, r_t), 0, n - 1)
        near = np.abs(t[j] - r_t) < _SNAP_S
        r_t[near] = t[j[near]]
        if g_t.size:                        # a fix's time (sorted, as the fixes are) within the snap: that one
            hi = np.clip(np.searchsorted(g_t, r_t), 0, g_t.size - 1)
            for c in (np.maximum(hi - 1, 0), hi):
                near = np.abs(g_t[c] - r_t) < _SNAP_S
                r_t[near] = g_t[c[near]]
    req = np.asarray([x for x in required_t_s if t[0] <= x <= t[-1]], float)

    fixed_t = np.concatenate([g_t, r_t, req])
    if fixed_t.size:
        fixed_sorted = np.sort(fixed_t)
        pos = np.searchsorted(fixed_sorted, grid_t)
        d_lo = np.abs(grid_t - fixed_sorted[np.clip(pos - 1, 0, fixed_sorted.size - 1)])
        d_hi = np.abs(fixed_sorted[np.clip(pos, 0, fixed_sorted.size - 1)] - grid_t)
        keep = np.minimum(d_lo, d_hi) >= 0.25 * interval_s
        keep[0] = keep[-1] = True
        grid_t = grid_t[keep]
    kt = np.unique(np.concatenate([grid_t, g_t, r_t, req]))
    gnss_index = np.full(kt.size, -1, np.int64)
    gnss_index[np.searchsorted(kt, g_t)] = g_idx
    raw_index = None
    if raw_t_s is not None:
        raw_index = np.full(kt.size, -1, np.int64)
        raw_index[np.searchsorted(kt, r_t)] = r_idx

    sample_index = np.clip(np.searchsorted(t, kt, side="left"), 0, n - 1)
    at_sample = np.abs(t[sample_index] - kt) < 1e-12

    # Pieces: boundaries are every IMU time stamp and every keyframe time after the first keyframe.
    bounds = np.union1d(t, kt)
    bounds = bounds[bounds >= kt[0]]
    ends = bounds[1:]
    piece_sample = np.searchsorted(t, ends, side="left")
    piece_dt = np.diff(bounds)
    piece_end_is_sample = np.isin(ends, t)
    # piece p belongs to the keyframe interval whose end is the first keyframe >= its end time
    piece_kf_end = np.searchsorted(kt, ends, side="left")
    piece_start = np.searchsorted(piece_kf_end, np.arange(1, kt.size + 1), side="left")
    return Keyframes(t_s=kt, sample_index=sample_index, at_sample=at_sample, gnss_index=gnss_index,
                     piece_start=piece_start.astype(np.int64), piece_sample=piece_sample.astype(np.int64),
                     piece_dt=piece_dt, piece_end_is_sample=piece_end_is_sample,
                     piece_end_t_s=ends, raw_index=raw_index)


__all__ = ["Keyframes", "build_keyframes"]
