"""Topic-level tests of the node graph: real processes, real DDS on loopback, own ROS_DOMAIN_ID.

Each test runs ``rfgun sim`` (or the launcher directly) on a short scenario written to tmp_path.
Independent answers: the in-process loop (rfgun_ros.loop.run_closed_loop) runs the same ticks in
the same order as the lockstep protocol, so the recorded values must equal it exactly; message
counts are compared with the counts each publisher wrote at exit.
"""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from rfgun_ros import topics
from rfgun_ros.bag import bag_info, read_messages
from rfgun_ros.control.pid import PidController, PidGains
from rfgun_ros.loop import run_closed_loop
from rfgun_ros.runlog import read_run
from rfgun_ros.scenario import load_scenario

pytestmark = pytest.mark.integration

SIM_TIMEOUT_S = 240


def _scenario(tmp_path: Path, duration_s=240, step_s=60.0, amplitude=0.1, seed=5, name="it") -> Path:
    doc = {"format": "rfgun_ros/scenario/1", "name": name, "duration_s": duration_s, "control_period_s": 1.0,
           "seed": seed, "llrf_model": "amplitude_loop", "sensor_noise_std_K": 0.001,
           "cold_water_degC": [{"type": "constant", "value": 40.0},
                               {"type": "step", "time_s": step_s, "amplitude": amplitude}]}
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return p


def _sim(env, scenario: Path, run_dir: Path, *extra: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "rfgun_ros.cli", "sim", str(scenario), "--controller", "pid",
           "--run-dir", str(run_dir), "--no-plot", "--metrics-json", str(run_dir / "metrics.json"), *extra]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=SIM_TIMEOUT_S)
    assert res.returncode == 0, f"rfgun sim failed ({res.returncode}):\n{res.stdout}\n{res.stderr}"
    return res


def _data_values(bag: Path) -> dict[str, list[tuple]]:
    """Per data topic, the (stamp, values) sequence recorded (order of the bag)."""
    out: dict[str, list[tuple]] = {}
    wanted = [t.name for t in topics.TOPICS if t.name not in (topics.DIAGNOSTICS,)]
    for topic, _type, _t, msg in read_messages(str(bag), topics=wanted):
        if hasattr(msg, "clock"):   # /clock and the recorder's progress
            key = (msg.clock.sec, msg.clock.nanosec)
            val = ()
        elif topic == topics.SUPERVISOR_MODE:    # unstamped, latched: the mode on every change
            key, val = (), (msg.data,)
        else:
            key = (msg.header.stamp.sec, msg.header.stamp.nanosec)
            val = (msg.temperature,) if hasattr(msg, "temperature") else tuple(msg.position)
        out.setdefault(topic, []).append((key, val))
    return out


def _in_process(scenario: Path):
    sc = load_scenario(scenario)
    return run_closed_loop(sc, PidController(PidGains()))


def _stats(run_dir: Path, node: str) -> dict:
    return json.loads((run_dir / f"{node}.stats.json").read_text())


def test_lockstep_exact_counts_values_and_determinism(tmp_path, ros_env):
    scn = _scenario(tmp_path)
    runs = [tmp_path / "run_a", tmp_path / "run_b"]
    for d in runs:
        _sim(ros_env, scn, d)
    bag = runs[0] / "run.mcap"
    n_ticks = load_scenario(scn).n_ticks

    # exact counts: bag == what each publisher says it published
    info = bag_info(str(bag))
    assert info["complete"]
    recorded = {t: v["count"] for t, v in info["topics"].items()}
    published: dict[str, int] = {}
    for node in ("plant_sim", "llrf_emulator", "controller"):
        for t, n in _stats(runs[0], node)["published"].items():
            published[t] = published.get(t, 0) + n
    for t, n in published.items():
        if t == topics.DIAGNOSTICS:
            continue  # the recorder's own diagnostics add to this topic
        assert recorded.get(t) == n, f"{t}: recorded {recorded.get(t)} != published {n}"
    assert recorded[topics.VALVE_COMMAND] == n_ticks
    assert recorded[topics.FORWARD_POWER] == n_ticks
    assert recorded[topics.SENSOR_TOPICS["t_g"]] == n_ticks

    # values: the recorded true T_g and valve commands equal the in-process loop exactly
    ref = _in_process(scn)
    series = read_run(bag)
    np.testing.assert_array_equal(series.t_g_true, ref.t_g_true)
    np.testing.assert_array_equal(series.valve_command, ref.valve)
    np.testing.assert_array_equal(series.p_for_W, ref.p_for_W)

    # determinism: the second run recorded identical values on every data topic
    a, b = _data_values(bag), _data_values(runs[1] / "run.mcap")
    assert a.keys() == b.keys()
    for t in a:
        assert a[t] == b[t], f"{t} differs between two lockstep runs"

    # the PID holds the true T_g near the set point after the cold-water step
    m = json.loads((runs[0] / "metrics.json").read_text())
    assert m["samples"] == n_ticks
    tail = np.abs(series.t_g_true[-60:] - series.setpoint[-60:])
    assert np.max(tail) < 5e-3, f"PID did not settle: max |T_g - SP| over the last minute {np.max(tail)} K"


def test_realtime_matches_lockstep(tmp_path, ros_env):
    """Real time at 10x: identical to the lockstep trajectory (tolerance 1e-9 K) up to the first
    missed deadline (none on an idle machine; machine load can cause one, and from that tick on the
    plant applies the held command, so the trajectories part): no wall-clock bound is asserted.
    The plant's count of missed deadlines equals the ticks it lists."""
    scn = _scenario(tmp_path, duration_s=60, step_s=20.0, name="rt")
    run = tmp_path / "rt"
    _sim(ros_env, scn, run, "--mode", "realtime", "--rate", "10")
    st = _stats(run, "plant_sim")
    assert sum(st["missed"].values()) == len(st["missed_ticks"])
    ref = _in_process(scn)
    series = read_run(run / "run.mcap")
    first = min([k for _name, k in st["missed_ticks"]], default=len(ref.t_g_true) - 1)
    np.testing.assert_allclose(series.t_g_true[:first + 1], ref.t_g_true[:first + 1], atol=1e-9, rtol=0)


def test_graph_has_exactly_the_documented_topics(tmp_path, ros_env):
    import rclpy
    from rfgun_ros.launcher import Launcher, write_params

    scn = _scenario(tmp_path, name="graph")
    params = tmp_path / "params.yaml"
    write_params(params, {
        "mcap_recorder": {"output": str(tmp_path / "g.mcap"), "use_sim_time": True},
        "llrf_emulator": {"scenario": str(scn), "use_sim_time": True},
        "pid_controller": {"use_sim_time": True, "initial_state": "inactive"},
        "mpc_controller": {"use_sim_time": True, "initial_state": "inactive"},
        "supervisor": {"scenario": str(scn), "use_sim_time": True, "mode": "BACKUP"},
        "plant_sim": {"scenario": str(scn), "autostart": False, "controller_node": ",".join(topics.COMMANDERS)},
    })
    la = Launcher(tmp_path, ros_env, params)
    everyone = {"mcap_recorder", "llrf_emulator", "pid_controller", "mpc_controller", "supervisor", "plant_sim"}
    for name in sorted(everyone):
        la.start(name, f"rfgun_ros.nodes.{name}")
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(ros_env["ROS_DOMAIN_ID"]))
    node = rclpy.create_node("graph_probe", context=ctx)
    try:
        expected = {t.name: t for t in topics.TOPICS if t.name != topics.SHADOW_VALVE_COMMAND}

        def problems() -> list[str]:
            names = dict(node.get_topic_names_and_types())
            # (standard: rosout, parameter events, the managed controllers' lifecycle transition events)
            ours = {n: ty for n, ty in names.items() if n not in ("/rosout", "/parameter_events")
                    and not n.endswith("/transition_event")}
            out = [f"topic set differs: {sorted(set(ours) ^ set(expected))}"] if set(ours) != set(expected) else []
            for n, t in expected.items():
                if ours.get(n) != [t.type_name]:
                    out.append(f"{n}: types {ours.get(n)}")
                pubs = {i.node_name for i in node.get_publishers_info_by_topic(n)}
                want = everyone if t.publisher == "every node" else set(t.publisher.split(" or "))
                if pubs != want:
                    out.append(f"{n}: publishers {sorted(pubs)} != {sorted(want)}")
            return out

        deadline = time.monotonic() + 30.0
        while problems() and time.monotonic() < deadline:  # discovery takes a moment
            time.sleep(0.2)
        assert problems() == []
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        la.stop()


def test_recorder_sigterm_mid_run_leaves_complete_bag(tmp_path, ros_env):
    from rfgun_ros.launcher import Launcher, write_params

    scn = _scenario(tmp_path, duration_s=3600, name="long")
    bag = tmp_path / "t.mcap"
    params = tmp_path / "params.yaml"
    write_params(params, {
        "mcap_recorder": {"output": str(bag), "use_sim_time": True},
        "llrf_emulator": {"scenario": str(scn), "use_sim_time": True},
        "pid_controller": {"use_sim_time": True},
        "supervisor": {"scenario": str(scn), "use_sim_time": True, "manage_controllers": False},
        "plant_sim": {"scenario": str(scn), "autostart": True},
    })
    la = Launcher(tmp_path, ros_env, params)
    try:
        rec = la.start("mcap_recorder", "rfgun_ros.nodes.mcap_recorder")
        for name in ("llrf_emulator", "pid_controller", "supervisor", "plant_sim"):
            la.start(name, f"rfgun_ros.nodes.{name}")
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and (not bag.exists() or bag.stat().st_size < 200_000):
            time.sleep(0.2)
        assert bag.exists() and bag.stat().st_size >= 200_000, "no data recorded within 60 s"
        rec.proc.send_signal(signal.SIGTERM)
        assert rec.proc.wait(timeout=20) == 0
    finally:
        la.stop()
    info = bag_info(str(bag))
    assert info["complete"], "summary missing: the file was not closed"
    n = sum(1 for _ in read_messages(str(bag), topics=[topics.TRUTH_T_G]))
    assert n == info["topics"][topics.TRUTH_T_G]["count"] > 100


def test_mpc_offset_free_vs_paper_on_topics(tmp_path, ros_env):
    """Topic level (real processes): after a cold-water step with 10 % model mismatch the
    offset-free MPC leaves a steady offset below 0.5 mK (900 s: settled after 600 s; in process:
    mean offset of the last 300 s 0.01 mK). With the RF interlock the paper MPC's start on the
    mismatched plant heats the gun beyond the capture range and trips the RF within seconds, on
    its own: the graph equals the in-process loop of the paper MPC alone (no supervisor planner) up
    to and including that trip, and the supervisor's operating modes leave AUTO only then (STANDBY
    at the trip: no take-over inside the capture range, rfgun_ros.supervision.operating); 120 s
    show that. (The paper MPC's steady offset without integral action, Sec. 5.2, is
    test/control/test_control_closed_loop.py's, in process: after a trip the offset measures the
    recovery, not the MPC.)"""
    from rfgun_ros.control.config import load_mpc_config
    from rfgun_ros.control.mpc import MpcController
    doc = {"format": "rfgun_ros/scenario/1", "name": "mpc_it", "duration_s": 900, "seed": 9,
           "llrf_model": "amplitude_loop", "sensor_noise_std_K": 0.001,
           "plant_mismatch": {"tank_volume_m3": 1.1, "k_pipe_gun_W_K": 0.9, "valve_max_flow_m3_s": 1.1},
           "cold_water_degC": [{"type": "constant", "value": 40.0},
                               {"type": "step", "time_s": 60, "amplitude": 0.5}]}
    offsets = {}
    for variant, duration_s in (("offset_free", 900), ("paper", 120)):
        scn = tmp_path / f"mpc_it_{variant}.yaml"
        scn.write_text(yaml.safe_dump({**doc, "duration_s": duration_s}), encoding="utf-8")
        run = tmp_path / variant
        cmd = [sys.executable, "-m", "rfgun_ros.cli", "sim", str(scn), "--controller", "mpc",
               "--mpc-variant", variant, "--run-dir", str(run), "--no-plot"]
        res = subprocess.run(cmd, env=ros_env, capture_output=True, text=True, timeout=SIM_TIMEOUT_S)
        assert res.returncode == 0, res.stderr
        s = read_run(run / "run.mcap")
        tail = s.t_s >= s.t_s[-1] - 300.0           # the last 5 min: steady state
        offsets[variant] = abs(float(np.mean(s.t_g_true[tail] - s.setpoint[tail])))
        sc = load_scenario(scn)
        ref = run_closed_loop(sc, MpcController(load_mpc_config(variant=variant), sc.model_params()))
        trips = np.flatnonzero(np.asarray(ref.rf_state_code) == 2)
        transitions = _stats(run, "supervisor")["transitions"]
        if variant == "offset_free":
            assert len(trips) == 0
            np.testing.assert_array_equal(s.t_g_true, ref.t_g_true)    # operation unchanged by the modes
            assert [(f, t) for _t, f, t, _why in transitions] == [("start", "AUTO")], transitions
        else:
            k_trip = int(trips[0])
            assert k_trip < 30, k_trip                  # the paper MPC's own trip, right after the start
            np.testing.assert_array_equal(s.t_g_true[:k_trip + 1], ref.t_g_true[:k_trip + 1])
            first = transitions[1]
            assert (first[1], first[2]) == ("AUTO", "STANDBY") and first[0] <= k_trip, transitions
    assert offsets["offset_free"] < 0.5e-3, offsets


def test_mpc_ff_on_topics_equals_in_process_loop(tmp_path, ros_env):
    """Topic level, shipped MPC variant (offset_free_ff: T_cw and the LLRF's cavity power fed
    forward): with a cold-water step and an RF step the recorded true T_g and valve commands equal
    the in-process loop exactly, i.e. the controller received the LLRF's answer of every tick
    before it answered (the in-process loop hands it over in the same tick), and the diagnostics
    report the cavity power it fed forward after the step."""
    from rfgun_ros.control.config import load_mpc_config
    from rfgun_ros.control.mpc import MpcController
    doc = {"format": "rfgun_ros/scenario/1", "name": "mpc_ff", "duration_s": 300, "seed": 4,
           "llrf_model": "amplitude_loop", "sensor_noise_std_K": 0.001,
           "cold_water_degC": [{"type": "constant", "value": 40.0},
                               {"type": "step", "time_s": 60, "amplitude": 0.3}],
           "forward_power_W": [{"type": "constant", "value": 30000.0},
                               {"type": "step", "time_s": 150, "amplitude": 500.0}]}
    scn = tmp_path / "mpc_ff.yaml"
    scn.write_text(yaml.safe_dump(doc), encoding="utf-8")
    run = tmp_path / "ff"
    cmd = [sys.executable, "-m", "rfgun_ros.cli", "sim", str(scn), "--controller", "mpc",
           "--mpc-variant", "offset_free_ff", "--run-dir", str(run), "--no-plot"]
    res = subprocess.run(cmd, env=ros_env, capture_output=True, text=True, timeout=SIM_TIMEOUT_S)
    assert res.returncode == 0, res.stderr
    sc = load_scenario(scn)
    cfg = load_mpc_config(variant="offset_free_ff")
    assert cfg.feedforward_cavity_power
    ref = run_closed_loop(sc, MpcController(cfg, sc.model_params()))
    s = read_run(run / "run.mcap")
    # applied valves (readback at t_k+1 = applied over [t_k, t_k+1)) and the true T_g: exact
    np.testing.assert_array_equal(s.valve[1:], ref.valve[:-1])
    np.testing.assert_array_equal(s.t_g_true, ref.t_g_true)
    # the commands: the applied ones up to the drive's slew limit, which the MPC plans with (its
    # moves of at most max_move_per_step may exceed it by the solver tolerance)
    np.testing.assert_allclose(s.valve_command, ref.valve, rtol=0, atol=1e-6)
    assert np.max(np.abs(s.t_g_true - s.setpoint)) < 10e-3        # inside the band through both steps
    # (by the diagnostics' own stamp, the tick they report: the log time is the recorder's clock
    # at receipt, and the recorder, below the loop's priority, may write a tick 100 ticks late)
    diag = [v for _topic, _type, _log_ns, msg in read_messages(str(run / "run.mcap"), topics=[topics.DIAGNOSTICS])
            for st in msg.status if st.name == "rfgun/mpc_controller"
            for v in [{kv.key: kv.value for kv in st.values}]
            if "feedforward_cavity_power_W" in v and topics.stamp_to_ns(msg.header.stamp) > 200e9]
    fed = [float(v["feedforward_cavity_power_W"]) for v in diag]
    assert fed and all(abs(p - 30500.0) < 50.0 for p in fed), fed
    # the feed-forward's filter (control.power_filter) finds the emulator's exact reading noise-free
    # (what it sees is the power's own sub-watt wiggle under the amplitude loop)
    noise = [float(v["cavity_power_noise_W"]) for v in diag]
    assert len(noise) == len(fed) and max(noise) < 5.0, noise
