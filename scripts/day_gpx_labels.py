"""How the day segmentation's runs match a phone app's own labels on a real ski day (GPX, GNSS only).

    python scripts/day_gpx_labels.py [FILE.gpx]      # default: ../shared/data/ski_day_gpx/A50_...gpx

Reads the GPX with skinav_graph.io.gpx, segments the track with skinav_graph.app.day.segments (default settings,
the receiver's speed), and prints: counts per label, every app descent with the detected descent that overlaps
it most (start and end differences, detected minus app), every disagreement (app descents without a detected
run, detected runs without an app descent), and the same for lift rides.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from skinav_graph.app.day.segments import DESCENT, LIFT, SegmentSettings, segment_track, track_rates  # noqa: E402
from skinav_graph.nav.earth import LocalFrame  # noqa: E402
from skinav_graph.io.gpx import read_gpx  # noqa: E402
from skinav_graph.io.timesys import iso_utc_from_gpst_unix  # noqa: E402

_REL = Path("shared", "data", "ski_day_gpx", "A50_2022-12-24_MorinHeights.gpx")
DEFAULT = next((p / _REL for p in ROOT.parents if (p / _REL).exists()), ROOT.parent / _REL)   # shared/ beside the repo
APP_KIND = {"Downhill": DESCENT, "Lift": LIFT, "Walk": "walking", "Hold": "standing"}


def intervals_app(rec, kind):
    t = rec.fixes.t_s
    return [(float(t[tr.i0]), float(t[tr.i1 - 1]), tr.name) for tr in rec.tracks
            if APP_KIND.get(tr.type) == kind and tr.i1 > tr.i0]


def overlap(a, b):
    return max(0.0, min(a[1], b[1]) - max(a[0], b[0]))


def compare(name, app, det, t0, rates, t, h):
    print(f"\n{name}: app {len(app)}, detected {len(det)}")
    used = set()
    print(f"  {'app start (UTC)':>20} {'app s':>6} {'det s':>6} {'start diff s':>12} {'end diff s':>10}  note")
    diffs = []
    for a in app:
        best = max(range(len(det)), key=lambda j: overlap(a, det[j]), default=None)
        if best is None or overlap(a, det[best]) <= 0:
            print(f"  {iso_utc_from_gpst_unix(a[0], 0):>20} {a[1] - a[0]:6.0f} {'-':>6} {'-':>12} {'-':>10}  "
                  f"not detected: {describe(a, rates, t, h)}")
            continue
        d = det[best]
        used.add(best)
        diffs.append((d[0] - a[0], d[1] - a[1]))
        print(f"  {iso_utc_from_gpst_unix(a[0], 0):>20} {a[1] - a[0]:6.0f} {d[1] - d[0]:6.0f} {d[0] - a[0]:12.0f} "
              f"{d[1] - a[1]:10.0f}")
    for j, d in enumerate(det):
        if j not in used:
            print(f"  detected only: {iso_utc_from_gpst_unix(d[0], 0)} ({d[1] - d[0]:.0f} s): {describe(d, rates, t, h)}")
    if diffs:
        dd = np.array(diffs)
        print(f"  matched {len(dd)}: start diff median {np.median(dd[:, 0]):+.1f} s (|max| {np.abs(dd[:, 0]).max():.0f} s), "
              f"end diff median {np.median(dd[:, 1]):+.1f} s (|max| {np.abs(dd[:, 1]).max():.0f} s)")


def describe(iv, rates, t, h):
    m = (t >= iv[0]) & (t <= iv[1])
    if not m.any():
        return "empty"
    return (f"{iv[1] - iv[0]:.0f} s, height {h[m][0]:.0f} -> {h[m][-1]:.0f} m, speed median "
            f"{np.median(rates.speed_mps[m]):.1f} m/s, height rate median {np.median(rates.height_rate_mps[m]):+.2f} m/s")


def main(argv: list[str]) -> int:
    path = Path(argv[1]) if len(argv) > 1 else DEFAULT
    rec = read_gpx(path)
    f = rec.fixes
    frame = LocalFrame(float(f.lat_deg[0]), float(f.lon_deg[0]), float(f.height_m[0]))
    pos = f.pos_n(frame)
    settings = SegmentSettings()
    segs = segment_track(f.t_s, pos, settings, speed_mps=rec.speed_mps)
    rates = track_rates(f.t_s, pos, settings, rec.speed_mps)
    h = -pos[:, 2]
    print(f"{path.name}: {len(f)} fixes, {(f.t_s[-1] - f.t_s[0]) / 3600:.2f} h; {rec.report.summary()}")
    count = lambda kind: sum(1 for s in segs if s.kind == kind)
    print("detected: " + ", ".join(f"{k} {count(k)}" for k in (DESCENT, LIFT, "walking", "standing")))
    print("app:      " + ", ".join(f"{k} {sum(1 for tr in rec.tracks if tr.type == k)}" for k in APP_KIND))
    for kind, title in ((DESCENT, "descents (runs)"), (LIFT, "lift rides")):
        det = [(s.start_s, s.end_s) for s in segs if s.kind == kind]
        compare(title, intervals_app(rec, kind), det, f.t_s[0], rates, f.t_s, h)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
