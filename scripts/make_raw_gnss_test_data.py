"""Write the raw-GNSS test excerpts of tests/data/raw_gnss/ from the shared walk log (BSD-3, see tests/data/README.md).

    python scripts/make_raw_gnss_test_data.py [../shared/data/walk_rtklib/gnss_1730.ubx]

* walk_raw_excerpt.obs / .nav: RINEX 3.04 by pyrtklib5's convrnx (skinav_graph.io.raw_gnss.write_rinex_from_ubx),
  the observations of 17:30:49.7-17:30:54.5 GPST, every ephemeris of the log.
* walk_raw_excerpt.ubx: the UBX messages (framed by pyubx2, copied byte for byte) of the first 210 RXM-RAWX epochs
  that are RXM-SFRBX (16 satellites' ephemerides by then), and RXM-RAWX + NAV-PVT of epochs 203-210.
"""
import sys
from pathlib import Path

from pyubx2 import UBX_PROTOCOL, UBXReader

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from skinav_graph.io import timesys  # noqa: E402
from skinav_graph.io.raw_gnss import write_rinex_from_ubx  # noqa: E402

OUT = ROOT / "tests" / "data" / "raw_gnss"


def main(argv):
    src = Path(argv[0]) if argv else ROOT.parent / "shared" / "data" / "walk_rtklib" / "gnss_1730.ubx"
    if not src.exists():
        src = ROOT.parents[1] / "shared" / "data" / "walk_rtklib" / "gnss_1730.ubx"
    t0 = timesys.gpst_unix_from_calendar(2025, 8, 28, 17, 30, 49.7)
    t1 = timesys.gpst_unix_from_calendar(2025, 8, 28, 17, 30, 54.5)
    write_rinex_from_ubx(src, OUT / "walk_raw_excerpt.obs", OUT / "walk_raw_excerpt.nav", systems=("G", "E", "C", "J"),
                         start_gpst_unix_s=t0, end_gpst_unix_s=t1)
    keep, epoch = [], 0
    with open(src, "rb") as fh:
        for raw, msg in UBXReader(fh, protfilter=UBX_PROTOCOL, quitonerror=0):
            if msg is None:
                continue
            if msg.identity == "RXM-RAWX":
                epoch += 1
            if epoch > 210:
                break
            if msg.identity == "RXM-SFRBX" or (epoch >= 203 and msg.identity in ("RXM-RAWX", "NAV-PVT")):
                keep.append(raw)
    (OUT / "walk_raw_excerpt.ubx").write_bytes(b"".join(keep))
    for p in sorted(OUT.iterdir()):
        print(p.relative_to(ROOT), p.stat().st_size, "bytes")


if __name__ == "__main__":
    main(sys.argv[1:])
