"""Write the simulator's constellation once: the broadcast ephemerides of the shared walk log as RINEX 3.04 navigation.

    /work/main/.venv/bin/python scripts/make_sim_nav.py [--ubx ../shared/data/walk_rtklib/gnss_1730.ubx]

pyrtklib5 (RTKLIB demo5) decodes the RXM-SFRBX frames of the u-blox log (18 satellites: 4 GPS, 7 Galileo,
7 BeiDou) and writes the file; the header gets fixed comments naming the source instead of the local path and a
fixed program line, so that the file is the same whoever runs this. Prints what it wrote.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import pyrtklib5 as rtk

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
OUT = HERE.parent / "skinav_graph" / "sim" / "data" / "walk_0827.nav"
SOURCE_COMMENTS = (
    "broadcast ephemerides decoded from the u-blox log",
    "rtklibexplorer/GNSS_IMU data/walk_0827/gnss_1730.ubx",
    "commit 8235ee6c5f349db529bf43ad556a3769b346b5a1 (BSD-3)",
    "2025-08-28 17:30:40-17:32:53 GPST, Boulder CO",
    "decoded and written by pyrtklib5 0.2.8 (RTKLIB demo5)",
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ubx", default=str(HERE.parent.parent.parent / "shared" / "data" / "walk_rtklib" /
                                          "gnss_1730.ubx"))
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args()
    from skinav_graph.io.rinex_write import write_rinex_nav
    from skinav_graph.nav.satellites import sat_id
    from skinav_graph.sim.constellation import read_nav
    with tempfile.TemporaryDirectory() as tmp:
        opt = rtk.rnxopt_t()
        opt.rnxver = 304
        opt.navsys = rtk.SYS_GPS | rtk.SYS_GAL | rtk.SYS_CMP
        opt.outiono = 1
        files = [str(Path(tmp) / "walk.obs"), str(Path(tmp) / "walk.nav")] + [""] * 7
        if rtk.convrnx(rtk.STRFMT_UBX, opt, args.ubx, files) != 1:
            raise SystemExit(f"pyrtklib5 could not convert {args.ubx}")
        nav = read_nav(files[1])
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    write_rinex_nav(args.out, nav, SOURCE_COMMENTS, date="20250828 173253")
    sats = sorted({sat_id(nav.eph[i].sat) for i in range(nav.n)})
    print(f"{args.out}: {nav.n} ephemerides of {len(sats)} satellites: {' '.join(sats)}")


if __name__ == "__main__":
    main()
