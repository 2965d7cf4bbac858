"""The receiver's own fixes under the sky the antenna sees: missing where it tracks too few satellites, degraded
where it tracks few.

The loose fixes of :mod:`~skinav_graph.sim.gnss` are what a receiver reports in open sky. Along a masked course the
receiver computes them from the satellites it still tracks (:mod:`~skinav_graph.sim.sky`), as a real one does:

* no fix where fewer than ``fix_min_satellites`` (4: three coordinates and a clock; the receiver knows its
  inter-system biases from before) satellites of its systems are tracked;
* otherwise the position and velocity errors and the reported sigmas grow with the geometry: each axis is scaled by the ratio
  of the dilution of precision of the tracked satellites to the open sky's at the same epoch (HDOP for north
  and east, VDOP for down), ≥ 1;
* where fewer than ``fix_degraded_below`` satellites are tracked, a bias of ``fix_bias_m`` × that HDOP ratio is
  added horizontally (multipath and a poor geometry that the receiver's filter does not see), one random
  direction per stretch of such epochs; the reported sigmas do not include it.

With sensor errors off the fixes stay exact where the receiver makes them (only their reported sigmas grow).
"""
from __future__ import annotations

import numpy as np

from ..data.samples import GnssFixes
from .sky import Visibility, dop, los_n


def geometry_ratios(vis: Visibility, el_rad: np.ndarray, az_rad: np.ndarray, usable: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(tracked count, HDOP ratio, VDOP ratio) per epoch over the satellites ``usable`` (S,) by the receiver's
    fix: tracked over open sky (inf where the tracked geometry is singular, 1 where nothing is masked)."""
    T = len(vis.section)
    count = (vis.tracked & usable[None, :]).sum(axis=1)
    rh, rv = np.ones(T), np.ones(T)
    u = los_n(el_rad, az_rad)
    for k in range(T):
        used = vis.tracked[k] & usable
        seen = vis.open_sky[k] & usable
        if np.array_equal(used, seen):
            continue
        h0, v0, _ = dop(u[k, seen])
        h, v, _ = dop(u[k, used])
        rh[k] = max(h / h0, 1.0) if np.isfinite(h0) else 1.0
        rv[k] = max(v / v0, 1.0) if np.isfinite(v0) else 1.0
    return count, rh, rv


def masked_fixes(fixes: GnssFixes, truth_pos_n: np.ndarray, truth_vel_n: np.ndarray, frame, vis: Visibility, el_rad: np.ndarray,
                 az_rad: np.ndarray, usable: np.ndarray, *, min_satellites: int, degraded_below: int, bias_m: float,
                 errors: bool, rng: np.random.Generator) -> tuple[GnssFixes, dict]:
    """(fixes the receiver makes, what was done): see the module doc. ``truth_pos_n`` (N, 3) are the true
    antenna positions and velocities at the fix epochs (a fix's error is the fix minus them)."""
    count, rh, rv = geometry_ratios(vis, el_rad, az_rad, usable)
    make = count >= min_satellites
    pos = fixes.pos_n(frame)
    err = pos - truth_pos_n
    scale = np.column_stack([rh, rh, rv])
    scale = np.where(np.isfinite(scale), scale, 1.0)   # no fix is made there anyway
    bias = np.zeros_like(pos)
    few = make & (count < degraded_below)
    if errors and bias_m > 0.0 and few.any():
        starts = np.flatnonzero(few & ~np.concatenate([[False], few[:-1]]))
        for a in starts:
            b = a
            while b < len(few) and few[b]:
                b += 1
            az = rng.uniform(0.0, 2.0 * np.pi)
            bias[a:b, 0:2] = bias_m * rh[a:b, None] * np.array([np.cos(az), np.sin(az)])
    new_pos = truth_pos_n + err * scale + bias
    vel = None if fixes.vel_n is None else truth_vel_n + (fixes.vel_n - truth_vel_n) * scale
    lat, lon, h = frame.to_geodetic(new_pos)
    out = GnssFixes(fixes.t_s, lat, lon, h, fixes.sigma_pos_n * scale, fixes.quality, vel,
                    None if fixes.sigma_vel_n is None else fixes.sigma_vel_n * scale, count).select(make)
    info = dict(missing_epochs=np.flatnonzero(~make), degraded_epochs=np.flatnonzero(make & (scale > 1.0).any(axis=1)),
                biased_epochs=np.flatnonzero(np.abs(bias).sum(axis=1) > 0), max_hdop_ratio=float(
                    np.max(np.where(make, rh, 1.0))) if len(rh) else 1.0)
    return out, info


__all__ = ["masked_fixes", "geometry_ratios"]
