"""Native imu.csv and mag.csv get the unit plausibility checks of the csv mappings (one implementation)."""
import numpy as np
import pytest

from skinav_graph.core.errors import InputFileError
from skinav_graph.io import native
from skinav_graph.app.loader import write_run_folder


def _rewrite(path, fn):
    lines = path.read_text().splitlines()
    header = next(i for i, ln in enumerate(lines) if not ln.startswith("#"))
    for i in range(header + 1, len(lines)):
        lines[i] = ",".join(repr(float(v)) for v in fn(np.array([float(x) for x in lines[i].split(",")])))
    path.write_text("\n".join(lines) + "\n")
    return header + 1      # 1-based line of the header


@pytest.fixture
def folder(small_run, tmp_path):
    return write_run_folder(tmp_path / "run", small_run).parent


def test_degrees_in_radps_columns(folder, small_run):
    imu = small_run.imu
    # a turning skier: 2 rad/s of yaw written as degrees (115 deg/s) in the _radps column
    def deg(row):
        row[6] = np.degrees(2.0 + row[6])
        return row
    hl = _rewrite(folder / "imu.csv", deg)
    with pytest.raises(InputFileError, match=rf"imu.csv, line {hl}: gyro column angular_rate_z_radps declared rad/s: "
                                             r"100.0 % of the rates exceed 10 rad/s .* look like deg/s"):
        native.read_imu(folder / "imu.csv")
    assert len(imu) == 500


def test_g_in_mps2_columns(folder):
    hl = _rewrite(folder / "imu.csv", lambda r: np.r_[r[0], r[1:4] / 9.80665, r[4:]])
    with pytest.raises(InputFileError, match=rf"imu.csv, line {hl}: accel columns specific_force_x_mps2, "
                                             r"specific_force_y_mps2, specific_force_z_mps2 declared m/s2: median "
                                             r"specific-force norm 1.* the numbers look like g"):
        native.read_imu(folder / "imu.csv")


def test_nanotesla_and_gauss_in_uT_columns(folder, small_run):
    _rewrite(folder / "mag.csv", lambda r: np.r_[r[0], r[1:] * 1000.0])
    with pytest.raises(InputFileError, match=r"mag.csv, line \d+: mag columns field_x_uT, field_y_uT, field_z_uT "
                                             r"declared uT: median field norm .* look like nT"):
        native.read_mag(folder / "mag.csv")
    _rewrite(folder / "mag.csv", lambda r: np.r_[r[0], r[1:] / 1000.0 / 100.0])
    with pytest.raises(InputFileError, match=r"look like gauss"):
        native.read_mag(folder / "mag.csv")


def test_milliseconds_in_t_s(folder):
    _rewrite(folder / "imu.csv", lambda r: np.r_[r[0] * 1000.0, r[1:]])
    with pytest.raises(InputFileError, match=r"time column 't_s' declared s: median IMU sample interval 10 s is "
                                             r"implausible; the numbers look like ms"):
        native.read_imu(folder / "imu.csv")


def test_plausible_native_files_read_exactly(folder, small_run):
    assert native.read_imu(folder / "imu.csv").equals(small_run.imu)
    assert native.read_mag(folder / "mag.csv").equals(small_run.mag)
