"""Read a real recording of each family: an RTKLIB .pos solution, an NMEA log and an Xsens MT Manager export (the
excerpts shipped under tests/data), and print what each holds — the readers every run.yaml format uses.

    python examples/read_real_recordings.py [DATA_FOLDER]
"""
import sys
from pathlib import Path

import numpy as np

from skinav_graph.io.csv_imu import imu_mapping_from_config, load_imu_csv
from skinav_graph.io.nmea import read_nmea
from skinav_graph.io.rtklib import read_rtklib_pos
from skinav_graph.io.timesys import iso_utc_from_gpst_unix

DATA = Path(__file__).resolve().parents[1] / "tests" / "data"


def describe_fixes(what: str, fixes) -> None:
    dt = np.diff(fixes.t_s)
    sig = np.nanmedian(fixes.sigma_pos_n, axis=0)
    print(f"{what}: {len(fixes)} fixes from {iso_utc_from_gpst_unix(float(fixes.t_s[0]))}, every "
          f"{np.median(dt):.2f} s; median σ N/E/D {sig[0]:.2f}/{sig[1]:.2f}/{sig[2]:.2f} m; "
          f"{'with' if fixes.vel_n is not None else 'no'} velocities")


def main(data: Path = DATA) -> None:
    describe_fixes("RTKLIB .pos", read_rtklib_pos(data / "walk_gnss_excerpt.pos"))
    describe_fixes("NMEA", read_nmea(data / "walk_gnss_excerpt.nmea"))
    export = data / "xsens_exports" / "MT_012005D6_031-000_00B421AF.txt"
    imu, timing = load_imu_csv(export, imu_mapping_from_config("xsens_mt_manager"))
    f = np.linalg.norm(imu.specific_force_b, axis=1)
    stamps = "absolute (GPS time)" if timing.absolute else f"relative to the recording, from {timing.source}"
    print(f"Xsens MT Manager export: {len(imu)} samples every {np.median(np.diff(imu.t_s)) * 1e3:.1f} ms, stamps "
          f"{stamps}; |f| median {np.median(f):.2f} m/s²")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else DATA)
