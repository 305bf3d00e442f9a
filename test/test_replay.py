"""``rfgun replay`` (shadow mode): real player, controller and recorder processes on loopback DDS.

Independent answers: the shadow MPC's commands must equal ``MpcController.update`` run in this
process on Measurements rebuilt from the replayed bag (same stamps, same order, same bumpless
start) to float precision; the recorder's bag must hold the replayed topics byte for byte; the
comparison figures are checked against closed forms.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from rfgun_ros import topics
from rfgun_ros.bag import BagWriter, qos_profiles_yaml, read_messages, read_raw
from rfgun_ros.cli import main as cli_main
from rfgun_ros.control.pid import PidController, PidGains
from rfgun_ros.errors import BagError
from rfgun_ros.loop import Measurement, run_closed_loop
from rfgun_ros.replay_cli import REQUIRED_TOPICS, answerable_stamps, compare_commands
from rfgun_ros.scenario import load_scenario

N_TICKS = 150


def _write_loop_bag(path: Path, tmp: Path) -> Path:
    """What ``rfgun sim --controller pid`` records, from the in-process loop (run_closed_loop is
    bit-identical to the lockstep graph): every plant topic, the valve command and P_for, stamped
    and logged at t_k. A cold-water step at 40 s gives the controllers something to do."""
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock

    doc = {"format": "rfgun_ros/scenario/1", "name": "replay", "duration_s": N_TICKS, "control_period_s": 1.0,
           "seed": 11, "llrf_model": "amplitude_loop", "sensor_noise_std_K": 0.001,
           "cold_water_degC": [{"type": "constant", "value": 40.0},
                               {"type": "step", "time_s": 40, "amplitude": 0.5}]}
    scn = tmp / "replay.yaml"
    scn.write_text(yaml.safe_dump(doc), encoding="utf-8")
    log = run_closed_loop(load_scenario(scn), PidController(PidGains()))
    types = {topics.CLOCK: "rosgraph_msgs/msg/Clock", topics.SETPOINT: "sensor_msgs/msg/Temperature",
             topics.TRUTH_T_G: "sensor_msgs/msg/Temperature", topics.ACTUATORS: "sensor_msgs/msg/JointState",
             topics.FORWARD_POWER: "sensor_msgs/msg/JointState", topics.VALVE_COMMAND: "sensor_msgs/msg/JointState",
             **{t: "sensor_msgs/msg/Temperature" for t in topics.SENSOR_TOPICS.values()}}
    with BagWriter(path) as w:
        for name, type_name in types.items():
            rel, dur, hist, depth = topics.QOS_PROFILES[topics.TOPIC_BY_NAME[name].qos]
            w.add_topic(name, type_name, qos_profiles_yaml(rel, dur, hist, depth))

        def put(topic, msg, t):
            w.write_raw(topic, serialize_message(msg), log_time_ns=t, publish_time_ns=t)

        for k, m in enumerate(log.measurements):
            t = topics.seconds_to_ns(m.t_s)
            c = Clock()
            c.clock = topics.ns_to_stamp(t)
            put(topics.CLOCK, c, t)
            for s in topics.SENSOR_NAMES:
                put(topics.SENSOR_TOPICS[s], topics.temperature(t, getattr(m, s), 1e-6, s), t)
            put(topics.SETPOINT, topics.temperature(t, m.setpoint, 0.0, "setpoint"), t)
            put(topics.TRUTH_T_G, topics.temperature(t, m.t_g_true, 0.0, "truth"), t)
            put(topics.ACTUATORS, topics.joint_state(t, topics.ACTUATOR_JOINTS, [m.valve_applied, m.heater, m.pump]), t)
            put(topics.FORWARD_POWER, topics.joint_state(t, [topics.FORWARD_POWER_JOINT, topics.CAVITY_POWER_JOINT],
                                                          [log.p_for_W[k], m.p_cav_W]), t)
            put(topics.VALVE_COMMAND, topics.joint_state(t, [topics.VALVE_JOINT], [log.valve[k]]), t)
    return path


@pytest.fixture(scope="module")
def loop_bag(tmp_path_factory):
    pytest.importorskip("rclpy")
    tmp = tmp_path_factory.mktemp("replay_bag")
    return _write_loop_bag(tmp / "pid_run.mcap", tmp)


def _measurements_from_bag(bag: Path) -> list[Measurement]:
    """Independent of the nodes: group the bag's messages by stamp; a tick needs every topic the
    MPC needs (the shipped variant also the LLRF's cavity power). Unmeasured fields (P_for, true
    T_g) are NaN, as on the controller's topics."""
    by: dict[int, dict[str, float]] = {}
    names = {v: k for k, v in topics.SENSOR_TOPICS.items()}
    for topic, _type, _t, msg in read_messages(str(bag), topics=[*REQUIRED_TOPICS["mpc"], topics.FORWARD_POWER]):
        k = topics.stamp_to_ns(msg.header.stamp)
        d = by.setdefault(k, {})
        if topic == topics.FORWARD_POWER:
            d["p_cav"] = topics.joint_value(msg, topics.CAVITY_POWER_JOINT)
        elif topic == topics.ACTUATORS:
            d.update(valve=topics.joint_value(msg, "cold_water_valve"), heater=topics.joint_value(msg, "heater"),
                     pump=topics.joint_value(msg, "pump"))
        elif topic == topics.SETPOINT:
            d["setpoint"] = msg.temperature
        else:
            d[names[topic]] = msg.temperature
    nan = math.nan
    return [Measurement(k * 1e-9, d["t_g"], d["t_1"], d["t_2"], d["t_3"], d["t_4"], d["t_cw"], d["setpoint"],
                        d["valve"], d["heater"], d["pump"], nan, nan, d["p_cav"])
            for k, d in sorted(by.items()) if len(d) == 11]


@pytest.mark.integration
def test_shadow_mpc_equals_in_process_mpc_and_records_the_replay(tmp_path, loop_bag, ros_env):
    from rfgun_ros.control.config import load_mpc_config
    from rfgun_ros.control.mpc import MpcController
    from rfgun_ros.model.parameters import load_nominal

    run = tmp_path / "shadow"
    cmd = [sys.executable, "-m", "rfgun_ros.cli", "replay", str(loop_bag), "--controller", "mpc", "--rate", "30",
           "--run-dir", str(run), "--metrics-json", str(run / "m.json"), "--startup-timeout", "60"]
    res = subprocess.run(cmd, env=ros_env, capture_output=True, text=True, timeout=240)
    assert res.returncode == 0, f"{res.stdout}\n{res.stderr}"
    out = run / "shadow.mcap"

    # in-process reference: the same controller on the same measurements
    meas = _measurements_from_bag(loop_bag)
    assert len(meas) == N_TICKS and all(math.isfinite(m.p_cav_W) for m in meas)
    mpc = MpcController(load_mpc_config(None), load_nominal())
    mpc.reset(meas[0].valve_applied)
    ref = np.array([mpc.update(m) for m in meas])

    shadow = {}
    for _topic, _type, _t, msg in read_messages(str(out), topics=[topics.SHADOW_VALVE_COMMAND]):
        shadow.setdefault(topics.stamp_to_ns(msg.header.stamp), []).append(topics.joint_value(msg, "cold_water_valve"))
    assert sorted(shadow) == [topics.seconds_to_ns(m.t_s) for m in meas]      # one answer per tick
    assert all(len(v) == 1 for v in shadow.values())
    np.testing.assert_array_equal([shadow[k][0] for k in sorted(shadow)], ref)   # bit for bit

    # the recorder holds every replayed topic byte for byte (the applied commands included)
    src = {}
    for topic, _type, _t, _p, data in read_raw(str(loop_bag)):
        src.setdefault(topic, []).append(bytes(data))
    rec = {}
    for topic, _type, _t, _p, data in read_raw(str(out), topics=list(src)):
        rec.setdefault(topic, []).append(bytes(data))
    assert rec == src

    # the printed/JSON comparison equals the closed forms on the two series
    applied = np.array([topics.joint_value(msg, "cold_water_valve") for _, _, _, msg in
                        read_messages(str(loop_bag), topics=[topics.VALVE_COMMAND])])
    d = ref - applied
    assert np.max(np.abs(d)) > 1e-3     # the shadow MPC is not a copy of the applied PID commands
    m = json.loads((run / "m.json").read_text())
    assert m["n_common"] == m["answered"] == m["ticks"] == N_TICKS
    assert m["rms_difference"] == pytest.approx(np.sqrt(np.mean(d ** 2)), rel=1e-9)
    assert m["max_abs_difference"] == pytest.approx(np.max(np.abs(d)), rel=1e-9)
    assert m["correlation"] == pytest.approx(np.corrcoef(ref, applied)[0, 1], rel=1e-9)
    assert (run / "shadow.png").stat().st_size > 10_000
    assert "RMS difference" in res.stdout


@pytest.mark.integration
def test_shadow_pid_with_the_recorded_gains_reproduces_the_applied_commands(tmp_path, loop_bag, ros_env):
    """The bag was recorded with PidGains() in the loop; the same PID in shadow mode sees the same
    measurements, so its commands must be the applied ones exactly (RMS difference 0)."""
    run = tmp_path / "pid"
    cmd = [sys.executable, "-m", "rfgun_ros.cli", "replay", str(loop_bag), "--controller", "pid", "--rate", "30",
           "--run-dir", str(run), "--no-plot", "--metrics-json", str(run / "m.json"), "--startup-timeout", "60"]
    res = subprocess.run(cmd, env=ros_env, capture_output=True, text=True, timeout=240)
    assert res.returncode == 0, f"{res.stdout}\n{res.stderr}"
    m = json.loads((run / "m.json").read_text())
    assert m["n_common"] == N_TICKS, (m, res.stdout)
    assert m["rms_difference"] == 0.0 and m["max_abs_difference"] == 0.0, (m, res.stdout)


def test_compare_commands_closed_forms():
    a = {k: 0.4 + 0.01 * math.sin(k) for k in range(100)}
    c = compare_commands(a, {k: v + 0.002 for k, v in a.items()})
    assert c.rms_difference == pytest.approx(0.002) and c.mean_difference == pytest.approx(0.002)
    assert c.max_abs_difference == pytest.approx(0.002) and c.correlation == pytest.approx(1.0)
    c = compare_commands(a, {k: 0.9 - v for k, v in a.items() if k % 2 == 0})   # mirror image, half the stamps
    assert c.n_common == 50 and c.n_applied == 100 and c.correlation == pytest.approx(-1.0)
    assert math.isnan(compare_commands(a, {k: 0.5 for k in a}).correlation)    # constant: undefined
    with pytest.raises(BagError, match="no common stamps"):
        compare_commands(a, {1000: 0.5})


def test_answerable_stamps_need_every_topic(tmp_path, loop_bag):
    assert len(answerable_stamps(loop_bag, REQUIRED_TOPICS["mpc"])) == N_TICKS
    assert len(answerable_stamps(loop_bag, REQUIRED_TOPICS["pid"])) == N_TICKS


def test_user_mistakes_are_one_line_and_exit_2(tmp_path, loop_bag, capsys):
    partial = tmp_path / "partial.mcap"     # only T_g: the MPC cannot run on it
    with BagWriter(partial) as w:
        w.add_topic(topics.SENSOR_TOPICS["t_g"], "sensor_msgs/msg/Temperature")
        w.write_raw(topics.SENSOR_TOPICS["t_g"], b"\x00\x01\x00\x00" + bytes(28), log_time_ns=0)
    cases = [([str(tmp_path / "nope.mcap")], "does not exist"),
             ([str(partial)], "/rfgun/sensors/t_1"),
             ([str(loop_bag), "--rate", "-2"], "--rate"),
             ([str(loop_bag), "--controller", "pid", "--mpc-variant", "paper"], "apply to --controller mpc"),
             ([str(loop_bag), "--controller", "pid", "--pid-param", "kp=1"], "--pid-param"),
             ([str(loop_bag), "--start-offset", "1e6"], "--start-offset")]
    for argv, text in cases:
        assert cli_main(["replay", *argv, "--run-dir", str(tmp_path / "r")]) == 2, argv
        err = capsys.readouterr().err
        assert text in err and err.count("\n") == 1, err
