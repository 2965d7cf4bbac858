"""run.yaml loads into typed frozen settings; every mistake is named by its key path."""
import dataclasses

import pytest
import yaml

from skinav_graph.app.config import config_from_dict, load_config, resolved_mapping, resolved_yaml
from skinav_graph.core.errors import ConfigError

BASE = {"name": "r", "inputs": {"imu": {"file": "imu.csv"}, "gnss": {"file": "gnss.csv"}}}


def _with(**parts):
    d = yaml.safe_load(yaml.safe_dump(BASE))
    for dotted, value in parts.items():
        node = d
        keys = dotted.split("__")
        for k in keys[:-1]:
            node = node.setdefault(k, {})
        node[keys[-1]] = value
    return d


def _err(data) -> str:
    with pytest.raises(ConfigError) as e:
        config_from_dict(data, file="run.yaml")
    return str(e.value)


def test_defaults_are_complete_and_frozen():
    cfg = config_from_dict(BASE)
    assert cfg.solve.solvers == ("graph_batch",)
    assert cfg.scenario.use_magnetometer is True
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.name = "x"


def test_unknown_key_names_path_and_closest_key():
    assert _err(_with(sensors__imu__gyro_noise=0.1)) == (
        "run.yaml: key 'sensors.imu.gyro_noise': unknown key 'gyro_noise'; did you mean 'gyro_noise_dps_rthz'?")
    assert "key 'solv': unknown key 'solv'; did you mean 'solve'?" in _err(_with(solv={}))
    assert "key 'scenario.outages[1].lenght_s'" in _err(
        _with(scenario__outages=[{"start_s": 1, "duration_s": 5}, {"start_s": 1, "lenght_s": 5}]))


def test_types_ranges_units_and_choices():
    assert "key 'sensors.imu.gyro_bias_tau_s': expected a number in s, got 'two hundred'" in _err(
        _with(sensors__imu__gyro_bias_tau_s="two hundred"))
    assert "(give the number alone; the unit is in the key name)" in _err(_with(mounting__lever_arm_b_m=["0.1 m", 0, 0]))
    assert "key 'scenario.outages[0].duration_s': must be > 0" in _err(_with(scenario__outages=[{"start_s": 1, "duration_s": 0}]))
    assert "key 'origin.lat_deg': must be <= 89" in _err(_with(origin={"lat_deg": 91, "lon_deg": 0, "height_m": 0}))
    assert "did you mean 'graph_batch'?" in _err(_with(solve__solvers=["graph_bach"]))
    assert "key 'scenario.use_magnetometer': expected true or false" in _err(_with(scenario__use_magnetometer="no"))
    assert "key 'mounting.lever_arm_b_m': expected a list of 3 values, got 2" in _err(_with(mounting__lever_arm_b_m=[0, 1]))
    assert "key 'inputs.gnss': this key is required" in _err({"name": "r", "inputs": {"imu": {"file": "a"}}})
    assert "key 'date': expected a date YYYY-MM-DD" in _err(_with(date="15.02.2026"))
    assert "key 'mounting.R_body_imu': expected a proper 3x3 rotation" in _err(
        _with(mounting__R_body_imu=[[1, 0, 0], [0, 1, 0], [0, 0, -1]]))
    assert "key 'solve.solvers': a solver is listed twice" in _err(_with(solve__solvers=["ekf_rts", "ekf_rts"]))
    assert "key 'inputs.imu.mapping': format csv needs a column mapping" in _err(_with(inputs__imu={"file": "a", "format": "csv"}))


def test_scalar_applies_to_every_axis_and_profiles_merge():
    cfg = config_from_dict(_with(sensors__imu__gyro_noise_dps_rthz=0.02, sensors__gnss__profile="l1l2_reference"))
    m = cfg.sensors.imu.model()
    assert m.gyro_noise_density == pytest.approx((0.02 * 3.141592653589793 / 180,) * 3)
    assert m.accel_turn_on_bias_sigma == (0.03, 0.03, 0.03)          # from the mti_class profile
    assert cfg.sensors.gnss.model().pos_sigma_h_m == 0.02


def test_resolved_config_reloads_to_the_same_settings(tmp_path):
    cfg = config_from_dict(_with(sensors__imu__gyro_noise_dps_rthz=[0.01, 0.02, 0.03],
                                 scenario__outages=[{"start_s": 10, "duration_s": 10}]))
    p = tmp_path / "resolved.yaml"
    p.write_text(resolved_yaml(cfg))
    again = load_config(p)
    assert again.sensors.imu.model() == cfg.sensors.imu.model()
    assert again.scenario == cfg.scenario
    assert resolved_mapping(again) == resolved_mapping(cfg)


def test_bad_yaml_and_missing_file_name_the_file_and_line(tmp_path):
    p = tmp_path / "run.yaml"
    p.write_text("name: r\ninputs:\n  imu: {file: a\n")
    with pytest.raises(ConfigError, match=r"run.yaml: not valid YAML at line 4"):
        load_config(p)
    with pytest.raises(ConfigError, match="configuration file not found"):
        load_config(tmp_path / "none.yaml")
    p.write_text("- a\n- b\n")
    with pytest.raises(ConfigError, match="expected a mapping at the top level"):
        load_config(p)
