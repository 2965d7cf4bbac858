"""Write ublox_m8_nav_sol.ubx: the 80 epochs of ../walk_gnss_excerpt.ubx (a real u-blox log) as an M8-class
receiver configured for the older navigation messages writes them — UBX-NAV-SOL, NAV-POSECEF and NAV-VELECEF per
epoch (no NAV-PVT), followed by the epoch's NMEA sentences of the same log.

The messages are encoded by pyubx2's UBXMessage (its payload definitions and checksum), from the NAV-PVT fields of
each epoch: GPS week, iTOW and fTOW from the precise epoch time; ECEF position (cm) from lat/lon/height (pymap3d,
WGS-84); ECEF velocity (cm/s) rotated from velN/velE/velD; pAcc = √(hAcc² + vAcc²) and sAcc in cm and cm/s;
gpsFix, gpsfixOK, diffSoln and numSV as NAV-PVT has them. Run from the repository root:

    PYTHONPATH=. python tests/data/gnss_receivers/make_ublox_m8_nav_sol.py
"""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pymap3d
from pyubx2 import GET, UBX_PROTOCOL, UBXMessage, UBXReader

from skinav_graph.nav.earth import R_en
from skinav_graph.io import timesys
from skinav_graph.io.ubx import load_ubx

HERE = Path(__file__).parent
SOURCE = HERE.parent / "walk_gnss_excerpt.ubx"
NMEA = HERE.parent / "walk_gnss_excerpt.nmea"
OUT = HERE / "ublox_m8_nav_sol.ubx"


def nav_pvt_messages(path: Path) -> list:
    with open(path, "rb") as f:
        return [m for _, m in UBXReader(f, protfilter=UBX_PROTOCOL, msgfilter=(0x0107,)) if m is not None]


def nmea_epochs(path: Path) -> list[bytes]:
    """The NMEA text of each epoch (an epoch starts at its RMC sentence)."""
    out: list[list[str]] = []
    for line in path.read_text().splitlines():
        if line.startswith("$GNRMC") or not out:
            out.append([])
        out[-1].append(line)
    return [("\r\n".join(e) + "\r\n").encode() for e in out]


def epoch_messages(pvt, t_gpst: float) -> bytes:
    week, tow = (float(x) for x in timesys.week_tow_from_gpst_unix(t_gpst))
    itow = int(round(tow * 1e3))
    ftow = int(round((tow - itow * 1e-3) * 1e9))                  # ns, |fTOW| <= 500000
    x, y, z = pymap3d.geodetic2ecef(pvt.lat, pvt.lon, pvt.height * 1e-3)
    ecef_cm = [int(round(v * 100.0)) for v in (x, y, z)]
    v_e = R_en(np.radians(pvt.lat), np.radians(pvt.lon)) @ (np.array([pvt.velN, pvt.velE, pvt.velD]) * 1e-3)
    vel_cms = [int(round(v * 100.0)) for v in v_e]
    pacc_cm = int(round(np.hypot(pvt.hAcc, pvt.vAcc) / 10.0))
    sacc_cms = int(round(pvt.sAcc / 10.0))
    pos = dict(zip(("ecefX", "ecefY", "ecefZ"), ecef_cm))
    vel = dict(zip(("ecefVX", "ecefVY", "ecefVZ"), vel_cms))
    sol = UBXMessage("NAV", "NAV-SOL", GET, iTOW=itow, fTOW=ftow, week=int(week), gpsFix=pvt.fixType,
                     gpsfixOK=pvt.gnssFixOk, diffSoln=pvt.diffSoln, wknSet=1, towSet=1, **pos, pAcc=pacc_cm, **vel,
                     sAcc=sacc_cms, pDOP=pvt.pDOP, numSV=pvt.numSV)
    posecef = UBXMessage("NAV", "NAV-POSECEF", GET, iTOW=itow, **pos, pAcc=pacc_cm)
    velecef = UBXMessage("NAV", "NAV-VELECEF", GET, iTOW=itow, **vel, sAcc=sacc_cms)
    return sol.serialize() + posecef.serialize() + velecef.serialize()


def main() -> None:
    fixes, _ = load_ubx(SOURCE)                  # the precise epoch times (UTC + nano, in GPST)
    pvts = nav_pvt_messages(SOURCE)
    nmea = nmea_epochs(NMEA)
    assert len(pvts) == len(fixes) == len(nmea) == 80
    out = io.BytesIO()
    for pvt, t, text in zip(pvts, fixes.t_s, nmea):
        out.write(epoch_messages(pvt, float(t)))
        out.write(text)
    OUT.write_bytes(out.getvalue())
    print(f"{OUT}: {len(pvts)} epochs, {len(out.getvalue())} bytes")


if __name__ == "__main__":
    main()
