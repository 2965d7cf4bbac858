"""Read times of the real recordings in /work/shared/data (or a folder given as argument); prints a table.

    PYTHONPATH=. python scripts/bench_readers.py [DATA_DIR]
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

from skinav_graph.io.csv_imu import IMU_MAPPING_PRESETS, read_imu_csv
from skinav_graph.io.nmea import load_nmea
from skinav_graph.io.rtklib import read_rtklib_pos
from skinav_graph.io.ubx import load_ubx


def best_of(fn, repeat=3):
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> None:
    root = Path(sys.argv[1] if len(sys.argv) > 1 else "/work/shared/data")
    rows = []
    for f in sorted(root.glob("*/imu_*.csv")):
        dt, imu = best_of(lambda: read_imu_csv(f, IMU_MAPPING_PRESETS["gpst_unix_g_dps"]))
        rows.append((f, "csv imu", len(imu), dt))
    for f in sorted(root.glob("*/*.pos")):
        dt, g = best_of(lambda: read_rtklib_pos(f))
        rows.append((f, "rtklib_pos", len(g), dt))
    for f in sorted(root.glob("*/*.ubx")):
        dt, (g, _) = best_of(lambda: load_ubx(f))
        rows.append((f, "ubx NAV-PVT", len(g), dt))
    for f in sorted(root.glob("*/*.nmea")):
        dt, (g, _) = best_of(lambda: load_nmea(f))
        rows.append((f, "nmea", len(g), dt))
    print(f"{'file':<55} {'reader':<12} {'records':>8} {'best of 3 (s)':>14}")
    for f, kind, n, dt in rows:
        print(f"{str(f.relative_to(root)):<55} {kind:<12} {n:>8} {dt:>14.3f}")


if __name__ == "__main__":
    main()
