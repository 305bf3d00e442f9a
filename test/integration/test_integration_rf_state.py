"""Topic level (issue #11): the llrf_emulator publishes its RF state and measured detuning once per
tick, and an RF trip in the running graph gives exactly the in-process loop's values."""
from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
import yaml

from rfgun_ros import topics
from rfgun_ros.bag import bag_info, read_messages
from rfgun_ros.control.pid import PidController, PidGains
from rfgun_ros.loop import run_closed_loop
from rfgun_ros.scenario import load_scenario

pytestmark = pytest.mark.integration

SIM_TIMEOUT_S = 240


def test_rf_trip_on_topics_equals_in_process(tmp_path, ros_env):
    doc = {"format": "rfgun_ros/scenario/1", "name": "trip", "duration_s": 90, "control_period_s": 1.0,
           "seed": 4, "llrf_model": "amplitude_loop", "sensor_noise_std_K": 0.001,
           "rf_off": [[20.0, 20.5]], "rf_interlock": {"restart_delay_s": 3.0, "ramp_s": 5.0},
           "setpoint_degC": [{"type": "constant", "value": 61.35}, {"type": "step", "time_s": 10.0, "amplitude": 0.01}]}
    scn = tmp_path / "trip.yaml"
    scn.write_text(yaml.safe_dump(doc), encoding="utf-8")
    run = tmp_path / "run"
    # the LLRF's topics against the plain PID loop: the supervisor's operating modes (on in rfgun sim,
    # which would take over at the trip; their own graph test: test_integration_recovery.py) off
    cmd = [sys.executable, "-m", "rfgun_ros.cli", "sim", str(scn), "--controller", "pid", "--run-dir", str(run),
           "--no-plot", "--param", "supervisor.operating_modes=false", "--param", "plant_sim.heater_commander=''"]
    res = subprocess.run(cmd, env=ros_env, capture_output=True, text=True, timeout=SIM_TIMEOUT_S)
    assert res.returncode == 0, f"rfgun sim failed ({res.returncode}):\n{res.stdout}\n{res.stderr}"
    bag = run / "run.mcap"
    n = load_scenario(scn).n_ticks
    counts = {t: v["count"] for t, v in bag_info(str(bag))["topics"].items()}
    assert counts[topics.LLRF_RF_STATE] == counts[topics.LLRF_DETUNING] == n

    rec = {topics.LLRF_RF_STATE: {}, topics.LLRF_DETUNING: {}}
    for topic, _type, _t, msg in read_messages(str(bag), topics=list(rec)):
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        rec[topic][round(stamp)] = dict(zip(msg.name, msg.position))
    ref = run_closed_loop(load_scenario(scn), PidController(PidGains()))
    code = [rec[topics.LLRF_RF_STATE][k][topics.RF_STATE_CODE_JOINT] for k in range(n)]
    frac = [rec[topics.LLRF_RF_STATE][k][topics.FIELD_FRACTION_JOINT] for k in range(n)]
    psi = np.array([rec[topics.LLRF_DETUNING][k][topics.DETUNING_ANGLE_JOINT] for k in range(n)])
    d_k = np.array([rec[topics.LLRF_DETUNING][k][topics.DETUNING_K_JOINT] for k in range(n)])
    assert code == [float(c) for c in ref.rf_state_code]
    assert frac == list(ref.field_fraction)
    np.testing.assert_array_equal(psi, ref.detuning_rad)
    # the trip is on the topic: on (1) before 20 s, tripped (2) over the window and the delay
    assert set(code[:20]) == {1.0} and code[20] == 2.0 and code[23] == 3.0
    # measured detuning after the set point step (10 mK above the resonance), before the trip
    t_res = 61.35
    for k in range(12, 20):
        assert d_k[k] == pytest.approx(ref.t_g_true[k] - t_res, rel=1e-9)
        assert psi[k] == pytest.approx(math.atan(-26.0 * (ref.t_g_true[k] - t_res)), rel=1e-12)
