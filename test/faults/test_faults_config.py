"""Fault: bad configuration. Every file ``rfgun sim`` hands to the graph (scenario, plant and model
parameters, MPC / PID tuning) is validated before any node runs: malformed YAML, an unknown key,
a wrong unit and an out-of-range value each stop the start-up with a message whose first line
names the file's key, the value and the unit, and exit code 2; no node process is started and no run directory made.

In-process: ``rfgun_ros.cli.main`` with ``Launcher.start`` replaced by a recorder of calls, so a
node start would be seen; one end-to-end subprocess checks the real exit code.
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from rfgun_ros import cli, launcher
from rfgun_ros.resources import config_path

SCENARIO = {"format": "rfgun_ros/scenario/1", "name": "cfg", "duration_s": 20, "control_period_s": 1.0,
            "seed": 1, "llrf_model": "amplitude_loop", "sensor_noise_std_K": 0.001,
            "cold_water_degC": [{"type": "constant", "value": 40.0}]}


def _write(path: Path, doc) -> Path:
    path.write_text(doc if isinstance(doc, str) else yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    return path


@pytest.fixture
def started(monkeypatch):
    calls = []

    def fake_start(self, name, module):
        calls.append(name)
        raise AssertionError(f"node {name} started despite a bad configuration")
    monkeypatch.setattr(launcher.Launcher, "start", fake_start)
    return calls


def _run(tmp_path, capsys, *argv) -> tuple[int, str]:
    run_dir = tmp_path / "run"
    code = cli.main(["sim", *argv, "--run-dir", str(run_dir), "--no-plot"])
    err = capsys.readouterr().err
    assert not run_dir.exists(), "a run directory was created before validation finished"
    return code, err


def _mpc_doc() -> dict:
    return yaml.safe_load(config_path("mpc.yaml").read_text(encoding="utf-8"))


def _pid_doc() -> dict:
    return yaml.safe_load(config_path("pid.yaml").read_text(encoding="utf-8"))


def _plant_doc() -> dict:
    return yaml.safe_load(config_path("plant_nominal.yaml").read_text(encoding="utf-8"))


# (case id, builder(tmp_path) -> argv, words the one-line message must contain)
def _scenario_case(mutate):
    def build(tmp):
        doc = dict(SCENARIO)
        mutate(doc)
        return [str(_write(tmp / "s.yaml", doc)), "--controller", "pid"]
    return build


def _tuning_case(controller, base, mutate, raw=None):
    def build(tmp):
        scn = _write(tmp / "s.yaml", SCENARIO)
        if raw is not None:
            t = _write(tmp / "t.yaml", raw)
        else:
            doc = base()
            mutate(doc)
            t = _write(tmp / "t.yaml", doc)
        return [str(scn), "--controller", controller, "--tuning", str(t)]
    return build


def _plant_case(mutate, opt="--plant-params", raw=None):
    def build(tmp):
        scn = _write(tmp / "s.yaml", SCENARIO)
        if raw is not None:
            pp = _write(tmp / "p.yaml", raw)
        else:
            doc = _plant_doc()
            mutate(doc)
            pp = _write(tmp / "p.yaml", doc)
        return [str(scn), "--controller", "mpc", opt, str(pp)]
    return build


def _set(path, value):
    def mutate(doc):
        d = doc
        for k in path[:-1]:
            d = d[k]
        d[path[-1]] = value
    return mutate


CASES = [
    # scenario
    ("scenario-malformed", lambda tmp: [str(_write(tmp / "s.yaml", "duration_s: [1, 2\n")), "--controller", "pid"],
     ["malformed"]),
    ("scenario-unknown-key", _scenario_case(_set(["durration_s"], 20)), ["durration_s"]),
    ("scenario-out-of-range", _scenario_case(_set(["sensor_noise_std_K"], -1.0)), ["sensor_noise_std_K", "-1.0", "K"]),
    ("scenario-non-number", _scenario_case(_set(["duration_s"], "ten")), ["duration_s", "ten"]),
    # plant / model parameters
    ("plant-malformed", _plant_case(None, raw="parameters: {a: 1\n"), ["malformed"]),
    ("plant-unknown-key", _plant_case(lambda d: d["parameters"].update(
        {"gun_mass_kgg": {"value": 1.0, "unit": "kg", "source": "x"}})), ["gun_mass_kgg"]),
    ("plant-wrong-unit", _plant_case(_set(["parameters", "water_density_kg_m3", "unit"], "g/cm^3")),
     ["water_density_kg_m3", "g/cm^3", "kg/m^3"]),
    ("plant-out-of-range", _plant_case(_set(["parameters", "water_density_kg_m3", "value"], -985.7)),
     ["water_density_kg_m3", "-985.7", "kg/m^3"]),
    ("model-wrong-unit", _plant_case(_set(["parameters", "water_density_kg_m3", "unit"], "lb/ft^3"),
                                     opt="--model-params"), ["water_density_kg_m3", "lb/ft^3"]),
    # MPC tuning
    ("mpc-malformed", _tuning_case("mpc", _mpc_doc, None, raw="horizons: {prediction: 90\n"), ["malformed"]),
    ("mpc-unknown-key", _tuning_case("mpc", _mpc_doc, _set(["weights", "q_per_mk2"], 1.0)),
     ["q_per_mk2"]),
    ("mpc-unknown-top-key", _tuning_case("mpc", _mpc_doc, _set(["horizon"], {"prediction": 90})), ["horizon"]),
    ("mpc-out-of-range", _tuning_case("mpc", _mpc_doc, _set(["constraints", "valve_max"], 1.5)),
     ["valve_max", "1.5", "valve fraction"]),
    ("mpc-wrong-unit", _tuning_case("mpc", _mpc_doc, _set(["sample_time_s"], "1 min")),
     ["sample_time_s", "1 min", "s"]),
    # PID tuning
    ("pid-malformed", _tuning_case("pid", _pid_doc, None, raw="gains: {kp_per_K: 1.5\n"), ["malformed"]),
    ("pid-unknown-key", _tuning_case("pid", _pid_doc, _set(["gains", "kp"], 1.0)), ["kp"]),
    ("pid-out-of-range", _tuning_case("pid", _pid_doc, _set(["gains", "u_max"], 2.0)), ["u_max", "2.0"]),
    ("pid-wrong-unit", _tuning_case("pid", _pid_doc, _set(["gains", "ti_s"], "10 min")), ["ti_s", "10 min", "s"]),
]


@pytest.mark.parametrize("build, words", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_config_exits_2_before_any_node(tmp_path, capsys, started, build, words):
    code, err = _run(tmp_path, capsys, *build(tmp_path))
    assert code == 2, err
    assert started == []
    assert err.startswith("rfgun sim: error:") and "Traceback" not in err, err
    # the first line names the key, the value and the unit (a YAML parser's context may follow)
    first = err.splitlines()[0]
    if len(err.splitlines()) > 1:
        assert "malformed YAML" in first, err
    for w in words:
        assert w in first, f"{w!r} not in {first!r}"


def test_good_tuning_passes_validation(tmp_path, capsys, started):
    """Control: the shipped files pass validation, so the run gets as far as the first node start
    (which the fixture turns into an AssertionError)."""
    scn = _write(tmp_path / "s.yaml", SCENARIO)
    for controller, name in (("pid", "pid.yaml"), ("mpc", "mpc.yaml")):
        with pytest.raises(AssertionError, match="started despite"):
            cli.main(["sim", str(scn), "--controller", controller, "--tuning", str(config_path(name)),
                      "--run-dir", str(tmp_path / f"run_{controller}"), "--no-plot"])
    assert started == ["mcap_recorder", "mcap_recorder"]


def test_exit_code_2_end_to_end(tmp_path, ros_env):
    scn = _write(tmp_path / "s.yaml", SCENARIO)
    bad = _write(tmp_path / "t.yaml", "gains: {kp_per_K: -1.0}\nformat: rfgun_ros/pid/1\n")
    run_dir = tmp_path / "run"
    res = subprocess.run([sys.executable, "-m", "rfgun_ros.cli", "sim", str(scn), "--controller", "pid",
                          "--tuning", str(bad), "--run-dir", str(run_dir)],
                         env=ros_env, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2, res.stderr
    assert "kp_per_K" in res.stderr and "-1.0" in res.stderr
    assert "Traceback" not in res.stderr
    assert not run_dir.exists()
