"""Files as separate loggers write them, from a Run in memory: an Xsens MT Manager export on the device's own clock
(PacketCounter only, no UTC) and an RTKLIB .pos on GPS time."""
from __future__ import annotations

import datetime as dt
from pathlib import Path

import numpy as np

_XSENS_HEADER = ("PacketCounter\tSampleTimeFine\tYear\tMonth\tDay\tSecond\tUTC_Nano\tUTC_Year\tUTC_Month\tUTC_Day\t"
                 "UTC_Hour\tUTC_Minute\tUTC_Second\tUTC_Valid\tAcc_X\tAcc_Y\tAcc_Z\tGyr_X\tGyr_Y\tGyr_Z")


def write_xsens_export(path: Path, imu, mag=None, *, counter_start: int = 0, rate_hz: float = 100.0) -> None:
    """``imu`` (sensor axes, m/s², rad/s) as an older MT Manager tab export: the 16-bit packet counter (wrapping
    at 65536) counts the samples from ``counter_start``, every time and UTC field empty — what a logger without
    valid UTC writes. The stamps themselves are dropped: the counter at ``rate_hz`` is all the file says."""
    n = len(imu.t_s)
    counter = (counter_start + np.arange(n)) % 65536
    empty = "\t" * 13
    lines = ["// Start Time: Unknown", f"// Update Rate: {rate_hz:.1f}Hz", "// Filter Profile: human (46.1)",
             _XSENS_HEADER]
    f, w = imu.specific_force_b, imu.angular_rate_b
    for k in range(n):
        lines.append(f"{counter[k]:05d}{empty}\t{f[k, 0]:.6f}\t{f[k, 1]:.6f}\t{f[k, 2]:.6f}\t"
                     f"{w[k, 0]:.7f}\t{w[k, 1]:.7f}\t{w[k, 2]:.7f}")
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")


def write_rtklib_pos(path: Path, gnss, epoch_gpst_unix_s: float) -> None:
    """``gnss`` (run clock) as an RTKLIB .pos with GPST calendar stamps, ellipsoidal heights and velocities."""
    head = ("%  GPST                  latitude(deg) longitude(deg)  height(m)   Q  ns   sdn(m)   sde(m)   sdu(m)  "
            "sdne(m)  sdeu(m)  sdun(m) age(s)  ratio    vn(m/s)    ve(m/s)    vu(m/s)      sdvn     sdve     sdvu"
            "    sdvne    sdveu    sdvun")
    lines = ["% program   : skinav_graph test helper", "% pos mode  : kinematic", head]
    t0 = dt.datetime(1970, 1, 1)
    for i, t in enumerate(gnss.t_s):
        when = t0 + dt.timedelta(seconds=float(epoch_gpst_unix_s + t))
        s = gnss.sigma_pos_n[i]
        v = gnss.vel_n[i] if gnss.vel_n is not None else np.zeros(3)
        sv = gnss.sigma_vel_n[i] if gnss.sigma_vel_n is not None else np.zeros(3)
        lines.append(f"{when:%Y/%m/%d %H:%M:%S}.{when.microsecond // 1000:03d} {gnss.lat_deg[i]:14.9f} "
                     f"{gnss.lon_deg[i]:14.9f} {gnss.height_m[i]:10.4f} {int(gnss.quality[i]):3d} {9:3d} "
                     f"{s[0]:8.4f} {s[1]:8.4f} {s[2]:8.4f} {0.0:8.4f} {0.0:8.4f} {0.0:8.4f} {0.0:6.2f} {0.0:6.1f} "
                     f"{v[0]:10.5f} {v[1]:10.5f} {-v[2]:10.5f} {sv[0]:9.5f} {sv[1]:9.5f} {sv[2]:9.5f} "
                     f"{0.0:8.5f} {0.0:8.5f} {0.0:8.5f}")
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")


__all__ = ["write_xsens_export", "write_rtklib_pos"]
