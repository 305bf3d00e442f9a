"""Parameter file validation (rfgun_ros.model.parameters): each bad input gives a clear ConfigError
naming key, value and expected unit; the shipped file loads and round-trips."""
import copy

import pytest
import yaml

from rfgun_ros.errors import ConfigError
from rfgun_ros.model import dump_plant_params, load_nominal, load_plant_params
from rfgun_ros.model.parameters import PARAMETER_SPECS, default_params_path


@pytest.fixture(scope="module")
def nominal_doc():
    return yaml.safe_load(default_params_path().read_text(encoding="utf-8"))


def _write(tmp_path, doc, text=None):
    path = tmp_path / "plant.yaml"
    path.write_text(text if text is not None else yaml.safe_dump(doc), encoding="utf-8")
    return path


def _with(doc, key, **entry):
    d = copy.deepcopy(doc)
    d["parameters"][key].update(entry)
    return d


def test_shipped_file_has_every_parameter_with_unit_and_source(nominal_doc):
    entries = nominal_doc["parameters"]
    assert set(entries) == set(PARAMETER_SPECS)
    for key, spec in PARAMETER_SPECS.items():
        assert entries[key]["unit"] == spec.unit
        assert len(entries[key]["source"]) > 10
    p = load_nominal()
    assert p.setpoint_degC == 61.35 and p.detuning_coeff_per_K == -26.0     # the paper's figures
    assert p.heater_max_power_W == 6000.0


def test_round_trip(tmp_path):
    p = load_nominal()
    path = tmp_path / "out.yaml"
    dump_plant_params(p, path, header="test")
    assert load_plant_params(path) == p


def test_missing_key_names_key_and_unit(tmp_path, nominal_doc):
    d = copy.deepcopy(nominal_doc)
    del d["parameters"]["tank_volume_m3"]
    with pytest.raises(ConfigError, match=r"missing key\(s\) tank_volume_m3 \[m\^3\]"):
        load_plant_params(_write(tmp_path, d))


def test_missing_value_field(tmp_path, nominal_doc):
    d = copy.deepcopy(nominal_doc)
    del d["parameters"]["delay_21_s"]["value"]
    with pytest.raises(ConfigError, match=r"delay_21_s: missing 'value' \(in s\)"):
        load_plant_params(_write(tmp_path, d))


@pytest.mark.parametrize("bad, shown", [("fast", "'fast'"), ([1.0], r"\[1.0\]"), (True, "True"), (None, "None")])
def test_wrong_type(tmp_path, nominal_doc, bad, shown):
    d = _with(nominal_doc, "pump_max_flow_m3_s", value=bad)
    with pytest.raises(ConfigError, match=rf"pump_max_flow_m3_s = {shown}: expected a number in m\^3/s"):
        load_plant_params(_write(tmp_path, d))


def test_yaml_exponent_without_sign_gets_a_hint(tmp_path, nominal_doc):
    text = default_params_path().read_text(encoding="utf-8").replace("value: 3.0e+6", "value: 3.0e6", 1)
    with pytest.raises(ConfigError, match=r"shunt_impedance_ohm = '3.0e6'.*Ohm.*write 3.0e\+6"):
        load_plant_params(_write(tmp_path, None, text))


def test_wrong_unit(tmp_path, nominal_doc):
    d = _with(nominal_doc, "heater_max_power_W", unit="kW")
    with pytest.raises(ConfigError, match=r"heater_max_power_W.unit = 'kW': expected 'W'"):
        load_plant_params(_write(tmp_path, d))


@pytest.mark.parametrize("key, value, unit", [
    ("tank_volume_m3", -0.2, r"m\^3"),            # negative volume
    ("gun_copper_volume_m3", 0.0, r"m\^3"),
    ("valve_max_flow_m3_s", -1e-3, r"m\^3/s"),    # negative flow
    ("pump_max_flow_m3_s", 0.0, r"m\^3/s"),
    ("delay_32_s", -5.0, "s"),                    # negative delay
    ("valve_time_constant_s", 0.0, "s"),
    ("k_gun_env_W_K", -1.0, "W/K"),
    ("pump_fraction", 1.5, "1"),
    ("setpoint_degC", 400.0, "degC"),
    ("detuning_coeff_per_K", 0.0, "1/K"),
    ("forward_power_W", float("nan"), "W"),
])
def test_non_physical_value_names_key_value_and_unit(tmp_path, nominal_doc, key, value, unit):
    d = _with(nominal_doc, key, value=value)
    with pytest.raises(ConfigError, match=rf"parameters\.{key} = {value!r}: expected .* in {unit} "):
        load_plant_params(_write(tmp_path, d))


def test_unknown_keys_and_format(tmp_path, nominal_doc):
    d = copy.deepcopy(nominal_doc)
    d["parameters"]["tank_volume_l"] = {"value": 200.0, "unit": "l"}
    with pytest.raises(ConfigError, match=r"unknown key\(s\) \['tank_volume_l'\]"):
        load_plant_params(_write(tmp_path, d))
    d = _with(nominal_doc, "tank_volume_m3", comment="x")
    with pytest.raises(ConfigError, match=r"tank_volume_m3: unknown field\(s\) \['comment'\]"):
        load_plant_params(_write(tmp_path, d))
    d = copy.deepcopy(nominal_doc)
    d["format"] = "other/1"
    with pytest.raises(ConfigError, match="format = 'other/1'"):
        load_plant_params(_write(tmp_path, d))


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_plant_params(tmp_path / "nope.yaml")
    with pytest.raises(ConfigError, match="malformed YAML"):
        load_plant_params(_write(tmp_path, None, "parameters: [1, 2\n"))
    with pytest.raises(ConfigError, match="expected a mapping"):
        load_plant_params(_write(tmp_path, None, "- 1\n- 2\n"))


def test_replace_and_scaled_validate():
    p = load_nominal()
    with pytest.raises(ConfigError, match=r"tank_volume_m3 = -1.0: expected a positive value in m\^3"):
        p.replace(tank_volume_m3=-1.0)
    with pytest.raises(ConfigError, match="unknown plant parameter"):
        p.replace(tank_liters=3.0)
    assert p.scaled({"tank_volume_m3": 1.1}).tank_volume_m3 == pytest.approx(1.1 * p.tank_volume_m3)
    with pytest.raises(ConfigError, match="pump_fraction"):
        p.scaled({"pump_fraction": 2.0})                        # 1.4 > 1
