"""Time the raw GNSS path on the walk log: decoding, satellite states, corrections, single-point solution.

    python scripts/bench_raw_gnss.py [path/to/gnss_1730.ubx] [--repeat 5]

Prints the median wall time of each stage (of ``--repeat`` runs) for the whole log and per observation epoch, and,
where the walk's RTK .pos lies beside the log, the single-point solution's fit and the raw residuals against it.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from skinav_graph.io import raw_gnss as R  # noqa: E402
from skinav_graph.nav import satellites as S  # noqa: E402


def _median_time(fn, repeat: int):
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default = next((p / "shared" / "data" / "walk_rtklib" / "gnss_1730.ubx" for p in (ROOT.parent, ROOT.parents[1])
                    if (p / "shared" / "data" / "walk_rtklib" / "gnss_1730.ubx").exists()), None)
    ap.add_argument("ubx", nargs="?", default=default)
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args(argv)
    if a.ubx is None:
        print("no walk log found: give the path of gnss_1730.ubx")
        return 2
    path = Path(a.ubx)
    opt = R.RawGnssOptions()
    prefs = opt.check()

    t_dec, (raw, rows, events, bds) = _median_time(lambda: R._decode_ubx(path, opt.systems, prefs), a.repeat)
    t_all, full = _median_time(lambda: R.load_ubx_raw(path), a.repeat)
    obs, con, spp = full.observations, full.constellation, full.spp
    n_ep = obs.n_epochs
    # one satellite state per satellite and epoch (what the reader computes), from its first signal
    first = np.r_[True, (obs.t_s[1:] != obs.t_s[:-1]) | (obs.sat[1:] != obs.sat[:-1])]
    clock = spp.receiver_clock_s()[obs.epoch_index]
    t_sat, _ = _median_time(lambda: con.satellite_side(obs.t_s[first], obs.sat[first], obs.pseudorange_m[first],
                                                       rcv_clock_s=clock[first]), a.repeat)
    rcv = spp.pos_ecef_m[obs.epoch_index]

    def corrections():
        el, az = S.elevation_azimuth(rcv, obs.sat_pos_ecef_m)
        con.ionosphere_m(obs.t_s, obs.sat, obs.frequency_hz, rcv, el, az)
        S.saastamoinen_delay_m(rcv, el)

    t_cor, _ = _median_time(corrections, a.repeat)
    t_spp, _ = _median_time(lambda: S.single_point_solution(obs, systems=spp.systems), a.repeat)
    n_rows, n_states = len(obs), int(first.sum())
    print(f"{path.name}: {n_ep} epochs, {n_rows} signal rows ({n_rows / n_ep:.1f} an epoch), {n_states} satellite "
          f"states ({n_states / n_ep:.1f} an epoch); median of {a.repeat} runs")
    for name, t, per in (("decode (pyrtklib5 input_ubxf + rows)", t_dec, n_ep),
                         ("satellite states (light time, Sagnac)", t_sat, n_ep),
                         ("corrections (el/az, iono, tropo)", t_cor, n_ep),
                         ("single-point solution", t_spp, n_ep),
                         ("load_ubx_raw, all (3 SPP passes)", t_all, n_ep)):
        print(f"  {name:40s} {1e3 * t:8.1f} ms   {1e3 * t / per:6.3f} ms/epoch")
    print(f"  per satellite state {1e6 * t_sat / n_states:.1f} us, per corrected row {1e6 * t_cor / n_rows:.1f} us")
    pos_file = path.with_name("gnss_1730_sf.pos")
    if pos_file.exists():
        _fit_vs_rtk(full, pos_file)
    return 0


def _fit_vs_rtk(raw, pos_file: Path) -> None:
    """The single-point solution and the raw residuals against the RTK-fixed epochs of the walk's .pos."""
    import pymap3d

    from skinav_graph.io.rtklib import read_rtklib_pos
    from skinav_graph.nav.earth import R_en
    spp, obs = raw.spp, raw.observations
    fx = read_rtklib_pos(pos_file, geoid_separation_m=-21.387)       # its heights are above the geoid
    j = np.clip(np.searchsorted(fx.t_s, spp.t_s), 1, len(fx.t_s) - 1)
    j = np.where(np.abs(fx.t_s[j - 1] - spp.t_s) < np.abs(fx.t_s[j] - spp.t_s), j - 1, j)
    sel = (np.abs(fx.t_s[j] - spp.t_s) < 0.01) & (fx.quality[j] == 1) & spp.ok
    rtk = np.column_stack(pymap3d.geodetic2ecef(fx.lat_deg[j], fx.lon_deg[j], fx.height_m[j]))
    R = R_en(np.radians(fx.lat_deg[0]), np.radians(fx.lon_deg[0]))
    d = (spp.pos_ecef_m - rtk) @ R
    off = d[sel].mean(axis=0)
    h = np.hypot(d[sel, 0], d[sel, 1])
    hs = np.hypot(*(d[sel, :2] - off[:2]).T)
    print(f"{pos_file.name}: single-point ({'+'.join(spp.systems)}) at {int(sel.sum())} RTK-fixed epochs: horizontal "
          f"RMS {np.sqrt(np.mean(h ** 2)):.2f} m; mean offset E {off[1]:+.2f} N {off[0]:+.2f} U {-off[2]:+.2f} m "
          f"(the RTK base's approximate coordinates); after it {np.sqrt(np.mean(hs ** 2)):.2f} m horizontal RMS")
    pr, rr, _ = S.residuals_at(obs, np.where(sel[:, None], rtk + R @ off, np.nan),
                               np.where(sel[:, None], fx.vel_n[j] @ R.T, np.nan))
    parts = [f"{s} {np.sqrt(np.nanmean(pr[obs.system == s] ** 2)):.2f} m / "
             f"{np.sqrt(np.nanmean(rr[obs.system == s] ** 2)):.3f} m/s" for s in obs.systems]
    print(f"  raw residuals at the RTK track + offset (clocks estimated), pseudorange / range rate: all "
          f"{np.sqrt(np.nanmean(pr ** 2)):.2f} m / {np.sqrt(np.nanmean(rr ** 2)):.3f} m/s; " + ", ".join(parts))


if __name__ == "__main__":
    sys.exit(main())
