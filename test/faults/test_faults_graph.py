"""Faults injected into the running node graph (real processes, real DDS on loopback, own domain).

Each test starts plant_sim, llrf_emulator and mcap_recorder as processes (rfgun_ros.launcher),
injects one family of faults and checks, from the bag and the plant's stats file:

* the behaviour, against an independent answer: the true plant re-simulated in-process
  (rfgun_ros.loop.PlantRunner, same scenario and seed) with the valve and forward power the
  fault rules say must have been applied reproduces the recorded true T_g *exactly*;
* the counts (exact: every injected fault is counted once);
* the diagnostic on /diagnostics (level and message of rfgun/plant_sim).
"""
from __future__ import annotations

import json
import math
import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from rfgun_ros import topics
from rfgun_ros.bag import bag_info, read_messages
from rfgun_ros.launcher import Launcher, recorder_links, write_params
from rfgun_ros.loop import DEFAULT_MAX_VALVE_STEP, PlantRunner
from rfgun_ros.scenario import load_scenario
from rfgun_ros.sim_cli import RECORDER_WINDOW_TICKS

from graph_probe import GraphProbe   # (test/graph_probe.py)

pytestmark = pytest.mark.integration

WALL_LIMIT_S = 90.0


def _scenario(tmp_path: Path, duration_s: int, name: str, noise=0.001, seed=11,
              cw_step: tuple[float, float] | None = None) -> Path:
    """A test scenario file; ``cw_step`` = (time_s, amplitude K) of a cold-water step."""
    doc = {"format": "rfgun_ros/scenario/1", "name": name, "duration_s": duration_s, "control_period_s": 1.0,
           "seed": seed, "llrf_model": "amplitude_loop", "sensor_noise_std_K": noise,
           "cold_water_degC": [{"type": "constant", "value": 40.0}]}
    if cw_step is not None:
        doc["cold_water_degC"].append({"type": "step", "time_s": cw_step[0], "amplitude": cw_step[1]})
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return p


class Probe(GraphProbe):
    """The test's own rclpy node in the graph's domain: fake controller / intruder / watcher."""

    WAIT_STEP_S = 0.05

    def __init__(self, ros_env, name="fault_probe"):
        super().__init__(ros_env, name)
        from sensor_msgs.msg import JointState
        self.JointState = JointState
        self.ticks: list[tuple[int, float]] = []   # (stamp ns, applied valve) seen on /rfgun/actuators
        self.node.create_subscription(JointState, topics.ACTUATORS, self._on_act, topics.topic_qos(topics.ACTUATORS))
        self.on_tick = None

    def _on_act(self, msg) -> None:
        t_ns = topics.stamp_to_ns(msg.header.stamp)
        if self.ticks and self.ticks[-1][0] == t_ns:
            return   # re-sent tick
        self.ticks.append((t_ns, topics.joint_value(msg, topics.VALVE_JOINT)))
        if self.on_tick:
            self.on_tick(t_ns)


CONTROLLER_FAULT_PARAMS = {"frozen_ticks": 10, "sensor_wait_s": 0.1, "sensor_warn_s": 3.0, "sensor_error_s": 20.0,
                           "diagnostics_period_s": 1000.0}


def _graph(tmp_path, ros_env, scn: Path, plant_extra: dict, controller: str | None,
           controller_extra: dict | None = None, controller_remaps: dict | None = None,
           llrf_remaps: dict | None = None):
    bag = tmp_path / "run.mcap"
    params = {
        "mcap_recorder": {"output": str(bag), "use_sim_time": True},
        "llrf_emulator": {"scenario": str(scn), "use_sim_time": True, "stats_file": str(tmp_path / "llrf.json")},
        # (the recorder gets the last ticks even when it lags a few dozen ticks behind after a
        # SIGKILL in the graph: every node waits at its exit until its readers acknowledged
        # everything, nodes.common.run; the plant's default linger of 1 s suffices)
        # flow control against the recorder as rfgun sim has it (lockstep: the recorder, below the
        # loop's priority, is never more than a window behind; the 24 h soak needs it)
        "plant_sim": {"scenario": str(scn), "autostart": False, "stats_file": str(tmp_path / "plant.json"),
                      "recorder_window_ticks": RECORDER_WINDOW_TICKS, **plant_extra},
    }
    if controller:
        params[controller] = {"use_sim_time": True, "stats_file": str(tmp_path / "controller.json"),
                              **CONTROLLER_FAULT_PARAMS, **(controller_extra or {})}
    # the set point's owner; these tests configure the controller themselves (standalone, active)
    params["supervisor"] = {"scenario": str(scn), "use_sim_time": True, "manage_controllers": False}
    pf = tmp_path / "params.yaml"
    write_params(pf, params)
    la = Launcher(tmp_path, ros_env, pf)
    la.expect_readers(recorder_links())     # (the recorder gets every first message)
    la.start("mcap_recorder", "rfgun_ros.nodes.mcap_recorder")
    la.start("supervisor", "rfgun_ros.nodes.supervisor")
    la.start("llrf_emulator", "rfgun_ros.nodes.llrf_emulator", remaps=llrf_remaps)
    if controller:
        la.start(controller, f"rfgun_ros.nodes.{controller}", remaps=controller_remaps)
    la.start("plant_sim", "rfgun_ros.nodes.plant_sim")
    return la, bag


def _wait_recorder_ready(probe: Probe, controller: str | None) -> None:
    """Tick 0 only when the recorder (and the controller) subscribe to everything they need."""
    skip = {topics.MPC_PREDICTION, getattr(topics, "SHADOW_VALVE_COMMAND", None)}
    need = {t.name for t in topics.TOPICS if t.name not in skip}

    def ok():
        if any("mcap_recorder" not in probe.subscribers(t) for t in need):
            return False
        if controller and controller not in probe.subscribers(topics.ACTUATORS):
            return False
        return "llrf_emulator" in probe.subscribers(topics.TRUTH_T_G) and \
            "plant_sim" in probe.subscribers(topics.FORWARD_POWER) and "supervisor" in probe.subscribers(topics.CLOCK)
    probe.wait_for(ok, 30.0, "graph discovery")


def _finish(la: Launcher, probe: Probe, timeout_s=WALL_LIMIT_S) -> None:
    probe.finish(la, timeout_s)


def _run_to_end(la: Launcher, ros_env, controller: str | None) -> None:
    """Start the plant once the graph is connected, wait for the end, stop every node."""
    probe = Probe(ros_env)
    try:
        _wait_recorder_ready(probe, controller)
        probe.start_plant()
        _finish(la, probe)
    finally:
        probe.close()
        la.stop()


def _status_levels(bag: Path, name: str) -> dict[int, tuple[int, str]]:
    """{plant s (whole): (level, message)} of the DiagnosticStatus ``name`` in the bag."""
    return {t_ns // 1_000_000_000: (lv, text) for t_ns, lv, text, _v in _diags(bag, name)}


def _by_stamp(bag: Path, topic: str, field: str | None = None) -> dict[int, float]:
    """{stamp ns: value} of a topic in the bag (first message per stamp: re-sends are repeats)."""
    out: dict[int, float] = {}
    for _t, _ty, _lt, msg in read_messages(str(bag), topics=[topic]):
        k = topics.stamp_to_ns(msg.header.stamp)
        if k in out:
            continue
        if hasattr(msg, "temperature"):
            out[k] = msg.temperature
        else:
            out[k] = topics.joint_value(msg, field)
    return out


def _diags(bag: Path, name: str) -> list[tuple[int, int, str, dict]]:
    """(stamp ns, level, message, {key: value}) of every DiagnosticStatus ``name`` in the bag."""
    out = []
    for _t, _ty, _lt, msg in read_messages(str(bag), topics=[topics.DIAGNOSTICS]):
        for st in msg.status:
            if st.name == name:
                out.append((topics.stamp_to_ns(msg.header.stamp), st.level[0] if isinstance(st.level, bytes)
                            else int(st.level), st.message, {kv.key: kv.value for kv in st.values}))
    return out


def _plant_diags(bag: Path) -> list[tuple[int, int, str, dict]]:
    return _diags(bag, "rfgun/plant_sim")


def _replay_truth(scn: Path, valve_applied: list[float], p_for: list[float]) -> np.ndarray:
    """Independent answer: the true plant driven by the given applied valve / power per tick."""
    sc = load_scenario(scn)
    r = PlantRunner(sc)
    out = []
    for v, p in zip(valve_applied, p_for):
        out.append(r.measure().t_g_true)
        r.advance(v, p)
    return np.array(out)


def _messages_lost(tmp_path: Path, bag: Path, nodes=("plant", "llrf")) -> int:
    """Messages plant_sim and llrf_emulator published (their stats) minus those in the bag, summed
    over their topics (/diagnostics excluded: several nodes publish it)."""
    rec = {t: v["count"] for t, v in bag_info(str(bag))["topics"].items()}
    lost = 0
    for node in nodes:
        for t, n in json.loads((tmp_path / f"{node}.json").read_text())["published"].items():
            if t != topics.DIAGNOSTICS:
                lost += n - rec.get(t, 0)
    return lost


def _figures(test: str, **figures) -> None:
    """Measured figures of a fault test, appended as one JSON line to $RFGUN_FAULT_FIGURES if set
    (bench/bench_faults.py collects them into the table of docs/faults.md); no-op otherwise."""
    import os
    path = os.environ.get("RFGUN_FAULT_FIGURES")
    if path:
        with open(path, "a", encoding="utf-8") as f:
            f.write(json.dumps({"test": test, **figures}) + "\n")


def _series(bag: Path, n: int, period_ns: int = 1_000_000_000):
    truth = _by_stamp(bag, topics.TRUTH_T_G)
    act = _by_stamp(bag, topics.ACTUATORS, topics.VALVE_JOINT)
    assert len(truth) == n and len(act) == n, (len(truth), len(act), n)
    stamps = [k * period_ns for k in range(n)]
    # the valve applied over [t_k, t_k+1) is the actuator readback published at t_k+1
    applied = [act[s] for s in stamps[1:]]
    return stamps, np.array([truth[s] for s in stamps]), np.array([act[s] for s in stamps]), applied


def _slew_limited(v: float, prev: float, step: float = DEFAULT_MAX_VALVE_STEP) -> float:
    """The applied valve for a clamped command ``v`` after ``prev`` (plant_sim max_valve_step)."""
    return prev + math.copysign(step, v - prev) if abs(v - prev) > step else v


# ------------------------------------------------------------------------------------------------
def test_bad_commands_and_intruder(tmp_path, ros_env):
    """Commands out of range are clamped, non-finite ones rejected (the last valid one held), each
    counted once; commands of a second publisher (an intruder) are never applied, counted, and the
    intruder is named on /diagnostics (WARN)."""
    n = 80
    scn = _scenario(tmp_path, n, "cmds")
    la, bag = _graph(tmp_path, ros_env, scn, {"controller_node": "fake_controller", "answer_timeout_s": 2.0,
                                                  "hold_average_s": 0.0},   # hold = the last valid command
                     None)
    ctrl = Probe(ros_env, "fake_controller")
    intruder = Probe(ros_env, "intruder")
    trim = PlantRunner(load_scenario(scn)).valve_applied
    # the command script: small valid moves around trim, with bad values at fixed ticks
    bad = {10: math.nan, 11: math.inf, 20: 1.7, 30: -0.3, 40: -math.inf, 41: 1.0 + 1e-9}
    script = {k: bad.get(k, trim + 1e-3 * math.sin(0.3 * k)) for k in range(n)}
    pub_c = ctrl.node.create_publisher(ctrl.JointState, topics.VALVE_COMMAND, topics.topic_qos(topics.VALVE_COMMAND))
    pub_i = intruder.node.create_publisher(intruder.JointState, topics.VALVE_COMMAND,
                                           topics.topic_qos(topics.VALVE_COMMAND))
    sent_intruder = []

    def answer(t_ns):
        k = t_ns // 1_000_000_000
        if k % 3 == 0:
            # the intruder answers every third tick, first, with a collapsing command (valve shut)
            pub_i.publish(topics.joint_state(t_ns, [topics.VALVE_JOINT], [0.0], frame_id="intruder"))
            sent_intruder.append(k)
        pub_c.publish(topics.joint_state(t_ns, [topics.VALVE_JOINT], [script[k]], frame_id="fake_controller"))
    ctrl.on_tick = answer
    try:
        # both publishers must be matched by plant and recorder before tick 0
        _wait_recorder_ready(ctrl, None)
        ctrl.wait_for(lambda: pub_c.get_subscription_count() >= 2 and pub_i.get_subscription_count() >= 2,
                      20.0, "command publishers matched")
        ctrl.start_plant()
        plant = next(p for p in la.procs if p.name == "plant_sim")
        end = time.monotonic() + WALL_LIMIT_S
        while plant.proc.poll() is None:
            assert time.monotonic() < end, la.tail(plant)
            ctrl.spin(0.02)
            intruder.spin(0.0)
        assert plant.proc.returncode == 0, la.tail(plant)
        la.stop(["llrf_emulator", "plant_sim"])
        la.stop(["mcap_recorder"])
    finally:
        ctrl.close()
        intruder.close()
        la.stop()
    st = json.loads((tmp_path / "plant.json").read_text())
    stamps, truth, act, applied = _series(bag, n)

    # expected applied valve by the fault rules: clamp to [0, 1], hold on non-finite, at most
    # max_valve_step from the last applied one (the drive's slew limit); intruder never
    expect, last, n_limited = [], trim, 0
    for k in range(n - 1):
        c = script[k]
        if math.isfinite(c):
            v = _slew_limited(min(max(c, 0.0), 1.0), last)
            n_limited += v != min(max(c, 0.0), 1.0)
            last = v
        expect.append(last)
    np.testing.assert_array_equal(applied, expect)
    assert n_limited == 3          # 1.7, -0.3 and 1 + 1e-9 from about trim
    # the plant re-simulated with those valves gives the recorded truth exactly
    pfor = _by_stamp(bag, topics.FORWARD_POWER, topics.FORWARD_POWER_JOINT)
    ref = _replay_truth(scn, expect + [expect[-1]], [pfor[s] for s in stamps])
    np.testing.assert_array_equal(truth, ref)

    f = st["faults"]
    assert f["rejected_valve_command"] == sum(1 for v in bad.values() if not math.isfinite(v)) == 3
    assert f["clamped_valve_command"] == sum(1 for v in bad.values() if math.isfinite(v) and not 0 <= v <= 1) == 3
    assert f["rate_limited_valve_command"] == n_limited
    assert f["foreign_valve_command"] == len(sent_intruder) > 0
    assert st["intruders"] == ["intruder"]
    diags = _plant_diags(bag)
    assert any(d[3].get("intruders") == "intruder" and d[1] >= 1 and "intruder" in d[2] for d in diags), diags[-1]
    assert int(diags[-1][3]["rejected_valve_command"]) == 3
    sp = load_scenario(scn).inputs_at(0.0).setpoint_degC
    _figures("bad_commands_and_intruder", fault="valve commands NaN/inf/out of range, intruder every 3rd tick",
             peak_mK=float(np.max(np.abs(np.array(truth) - sp)) * 1e3), detect="same tick (per command)",
             rejected=f["rejected_valve_command"], clamped=f["clamped_valve_command"],
             rate_limited=f["rate_limited_valve_command"], foreign=f["foreign_valve_command"],
             messages_lost=_messages_lost(tmp_path, bag))


def test_controller_killed_then_restarted(tmp_path, ros_env):
    """SIGKILL of the controller: the plant declares it lost (here after lost_timeout_s = 4 s wall:
    a killed DDS participant stays in the graph for its lease time), holds the last command for
    command_hold_s = 15 s of plant time, then applies safe_valve (ERROR on /diagnostics). The
    restarted controller resumes bumplessly: its first command equals the applied (safe) valve
    (bound 1e-9; the PID resets from the applied valve), and lockstep waits for it again."""
    n = 300
    scn = _scenario(tmp_path, n, "kill")
    trim = PlantRunner(load_scenario(scn)).valve_applied
    # a safe valve slightly below trim: on the hot side the gun is self-regulating (klystron
    # saturation), on the cold side it runs away beyond a few mK (docs/faults.md)
    safe = round(trim - 0.0005, 6)
    hold_s = 5.0
    la, bag = _graph(tmp_path, ros_env, scn, {
        "controller_node": "pid_controller", "answer_timeout_s": 0.5, "lost_timeout_s": 4.0,
        "lost_tick_period_s": 0.2, "command_hold_s": hold_s, "hold_average_s": 10.0, "safe_valve": safe}, "pid_controller",
        # a calm PI: the shipped PID (K_p 1.5/K, T_d 4 s) moves the valve by ~0.01 per tick on 1 mK
        # noise, and the open-loop gun collapses on the cold side from about -5 mK (docs/faults.md),
        # so the outcome of an outage would depend on the noise sample at the kill
        {"kp_per_K": 0.5, "ti_s": 20.0, "td_s": 0.0})
    probe = Probe(ros_env)
    killed_at = []
    try:
        _wait_recorder_ready(probe, "pid_controller")
        probe.start_plant()
        probe.wait_for(lambda: len(probe.ticks) >= 60, 60.0, "60 ticks")
        ctrl = next(p for p in la.procs if p.name == "pid_controller")
        killed_at.append(len(probe.ticks))
        ctrl.stopped = True
        ctrl.proc.send_signal(signal.SIGKILL)
        ctrl.proc.wait(timeout=10)
        # restart once the plant has moved to the safe valve
        probe.wait_for(lambda: probe.ticks[-1][1] == safe, 30.0, "safe valve applied")
        la.procs.remove(ctrl)
        la.start("pid_controller", "rfgun_ros.nodes.pid_controller")
        _finish(la, probe)
    finally:
        probe.close()
        la.stop()
    st = json.loads((tmp_path / "plant.json").read_text())
    assert st["ticks"] == n
    stamps, truth, act, applied = _series(bag, n)
    ev = [(k, e) for k, e, _d in st["events"] if e.startswith("valve")]
    kinds = [e for _k, e in ev]
    assert kinds == ["valve_command_lost", "valve_holding", "valve_safe", "valve_command_back", "valve_ok"], ev
    k_lost, k_hold, k_safe, k_back, k_ok = (k for k, _e in ev)
    assert k_hold >= killed_at[0] - 2
    # hold: exactly command_hold_s of plant time at the last valid command, then the safe valve
    assert k_safe - k_hold == int(hold_s)
    held = applied[k_hold:k_safe]
    # the held command: the mean of the valid commands applied over the last hold_average_s
    window = applied[k_hold - 10:k_hold]
    assert len(set(held)) == 1 and held[0] == pytest.approx(float(np.mean(window)), abs=1e-15)
    assert all(v == safe for v in applied[k_safe:k_ok])
    assert st["faults"]["safe_valve_ticks"] == k_ok - k_safe
    # bumpless: the restarted controller starts from the applied (safe) valve at its first tick
    # (its log says which: the recorder may miss a new publisher's first messages before DDS
    # matched it); the PI's first output is that valve exactly, and the first command the plant
    # applies is the closed form u = safe + K_p (e_1 - e_0 + T_s/T_i e_0) when it answered one
    # tick late (lockstep was still paced then), or the safe valve itself
    # (the log holds both lives of the controller: the restarted one's is the last such line)
    first = re.findall(r"first tick t = ([0-9.]+) s: starting from valve ([0-9.]+)",
                       (tmp_path / "pid_controller.log").read_text())
    assert len(first) == 2, first
    k_first, v_first = int(float(first[-1][0])), float(first[-1][1])
    assert k_safe < k_first <= k_ok and act[k_first] == safe and abs(v_first - safe) < 1e-5
    cmds = _by_stamp(bag, topics.VALVE_COMMAND, topics.VALVE_JOINT)
    if k_first * 1_000_000_000 in cmds:
        assert abs(cmds[k_first * 1_000_000_000] - safe) <= 1e-12
    tg = _by_stamp(bag, topics.SENSOR_TOPICS["t_g"])
    sp = load_scenario(scn).inputs_at(0.0).setpoint_degC
    # DDS can take a few lost-mode ticks (0.2 s each) to match the new publisher; the PI has run
    # on every tick since k_first: u = safe + K_p ((e_ok - e_first) + T_s/T_i sum_{first..ok-1} e)
    assert k_ok - k_first <= 10
    es = [tg[k * 1_000_000_000] - sp for k in range(k_first, k_ok + 1)]
    expect_first = safe if k_ok == k_first else safe + 0.5 * ((es[-1] - es[0]) + 1.0 / 20.0 * sum(es[:-1]))
    assert applied[k_ok] == pytest.approx(expect_first, abs=1e-12)
    # afterwards it controls again: valve moves, T_g returns near the set point
    assert len(set(applied[k_ok:])) > 10
    dev = np.abs(truth - load_scenario(scn).inputs_at(0.0).setpoint_degC)
    assert np.max(dev[-60:]) < 5e-3, f"not settled after the restart: {np.max(dev[-60:]) * 1e3:.2f} mK"
    # the gun stayed safe through the outage: far inside the 38 mK klystron-saturation band
    assert np.max(dev) < 10e-3, f"max |T_g - SP| = {np.max(dev) * 1e3:.2f} mK"
    # every applied valve is reproduced by the true plant: the recorded truth, exactly
    pfor = _by_stamp(bag, topics.FORWARD_POWER, topics.FORWARD_POWER_JOINT)
    ref = _replay_truth(scn, list(applied) + [applied[-1]], [pfor[s] for s in stamps])
    np.testing.assert_array_equal(truth, ref)
    # diagnostics: ERROR while the controller is lost / the safe valve is applied, OK at the end
    diags = _plant_diags(bag)
    lost = [d for d in diags if k_lost * 1e9 < d[0] <= k_back * 1e9]
    assert lost and all(d[1] == 2 for d in lost), lost
    assert any("safe valve" in d[2] for d in lost)
    _figures("controller_killed_then_restarted", fault="controller SIGKILL, restart at the safe valve",
             peak_mK=float(np.max(dev) * 1e3), detect="lost_timeout_s 4 s wall; lockstep waits at the tick in progress",
             lost_at_tick=k_lost, hold_ticks=k_safe - k_hold,
             safe_ticks=k_ok - k_safe, first_command_jump=abs(float(applied[k_ok]) - safe),
             messages_lost=_messages_lost(tmp_path, bag))


def test_llrf_lost_means_rf_off(tmp_path, ros_env):
    """SIGKILL of the LLRF emulator: the plant declares it lost and applies *no* forward power for
    every remaining tick (RF off, as its interlock would; issue #11) -- the re-simulated true plant
    with P_for = 0 from the tick of the loss reproduces the recorded T_g exactly --, counts the RF-off
    ticks and flags 'LLRF lost: RF off' (WARN) on /diagnostics. (The PID alone cannot hold the gun
    without RF heat; the supervised recovery is test_integration_recovery.py.)"""
    n = 150
    scn = _scenario(tmp_path, n, "llrf")
    # the plant pauses before tick 40 (the LLRF answered tick 39): the kill comes at a known tick
    killed_at = 40
    la, bag = _graph(tmp_path, ros_env, scn, {
        "controller_node": "pid_controller", "answer_timeout_s": 0.5, "lost_timeout_s": 4.0,
        "lost_tick_period_s": 0.05, "pause_at_s": float(killed_at)}, "pid_controller")
    probe = Probe(ros_env)
    try:
        _wait_recorder_ready(probe, "pid_controller")
        probe.start_plant()
        probe.wait_for(lambda: la.logged("plant_sim", f"paused before tick {killed_at} "), 60.0,
                       f"the pause before tick {killed_at}")
        llrf = next(p for p in la.procs if p.name == "llrf_emulator")
        llrf.stopped = True
        llrf.proc.send_signal(signal.SIGKILL)
        llrf.proc.wait(timeout=10)
        probe.start_plant()    # resume
        _finish(la, probe)
    finally:
        probe.close()
        la.stop()
    st = json.loads((tmp_path / "plant.json").read_text())
    assert st["ticks"] == n
    ev = [(k, e) for k, e, _d in st["events"]]
    # (the gun runs away after the loss; the PID's large moves are slew-limited, also events)
    assert [e for _k, e in ev if e != "rate_limited_valve_command"] == ["forward_power_lost"], ev
    k_lost = ev[0][0]
    assert k_lost == killed_at, (k_lost, killed_at)   # lockstep stopped at the tick of the kill
    assert all(k > k_lost for k, e in ev if e == "rate_limited_valve_command"), ev
    stamps, truth, act, applied = _series(bag, n)
    pfor = _by_stamp(bag, topics.FORWARD_POWER, topics.FORWARD_POWER_JOINT)
    assert max(pfor) == (k_lost - 1) * 1_000_000_000, "the LLRF answered after it was declared lost"
    rf_off = [pfor[s] if s < k_lost * 1_000_000_000 else None for s in stamps]   # None: no LLRF answer
    ref = _replay_truth(scn, list(applied) + [applied[-1]], rf_off)
    np.testing.assert_array_equal(truth, ref)
    assert st["faults"]["llrf_lost_rf_off_ticks"] == n - k_lost
    assert st["faults"]["held_forward_power_ticks"] == 0
    assert st["faults"]["lost_events"] == 1
    diags = [d for d in _plant_diags(bag) if d[0] > k_lost * 1e9]
    assert diags and all(d[1] >= 1 and "LLRF lost: RF off" in d[2] and d[3]["llrf_lost"] == "True"
                         for d in diags), diags
    sp = load_scenario(scn).inputs_at(0.0).setpoint_degC
    dev = np.abs(np.array(truth) - sp) * 1e3
    _figures("llrf_lost_means_rf_off", fault="LLRF emulator SIGKILL (RF off; PID alone, no supervisor)",
             detect="lost_timeout_s 4 s wall; lockstep waits at the tick in progress", lost_at_tick=k_lost,
             peak_mK_before_loss=float(np.max(dev[:k_lost])),
             peak_mK_after_loss=float(np.max(dev[k_lost:])), rf_off_ticks=st["faults"]["llrf_lost_rf_off_ticks"],
             messages_lost=_messages_lost(tmp_path, bag, ("plant",)))


def test_sensor_faults_on_t_g(tmp_path, ros_env):
    """NaN, inf, out-of-range, frozen and missing T_g readings injected by the plant into the
    published sensor (not into the plant): each bad reading is rejected and counted exactly once
    by kind; while T_g is lost the controller holds (the mean of its last 10 s of commands) and is
    not stepped; the sensors diagnostic goes WARN after sensor_warn_s and ERROR after
    sensor_error_s of a continuous fault and back to OK; the gun stays within 10 mK."""
    n = 160
    scn = _scenario(tmp_path, n, "sensors")
    faults = "t_g:nan:30:35; t_g:inf:40:41; t_g:range:50:52; t_g:frozen:60:100; t_g:dropout:120:124"
    la, bag = _graph(tmp_path, ros_env, scn, {"controller_node": "pid_controller", "sensor_faults": faults},
                     "pid_controller")
    doc = yaml.safe_load((tmp_path / "params.yaml").read_text())
    _run_to_end(la, ros_env, "pid_controller")
    assert doc["pid_controller"]["ros__parameters"]["use_sim_time"] is True
    stats = json.loads((tmp_path / "controller.json").read_text())
    frozen_ticks, warn_s, error_s = 10, 3.0, 20.0
    bad_ticks = {"nonfinite": list(range(30, 35)) + [40], "range": [50, 51],
                 "frozen": list(range(60 + frozen_ticks - 1, 100)), "missing": list(range(120, 124))}
    assert stats["sensor_faults"] == {f"t_g_{k}": len(v) for k, v in bad_ticks.items()}
    lost = sorted(k for v in bad_ticks.values() for k in v)
    assert stats["held_ticks"] == len(lost)
    # the published readings: what the plant injected (dropout: no message at all)
    tg = _by_stamp(bag, topics.SENSOR_TOPICS["t_g"])
    assert [k for k in range(n) if k * 1_000_000_000 not in tg] == bad_ticks["missing"]
    assert len({tg[k * 1_000_000_000] for k in range(60, 100)}) == 1
    # hold: in each episode the command is constant, the mean of the 10 commands before it
    cmds = _by_stamp(bag, topics.VALVE_COMMAND, topics.VALVE_JOINT)
    c = [cmds[k * 1_000_000_000] for k in range(n)]
    episodes, start = [], None
    for k in range(n + 1):
        if k in lost and start is None:
            start = k
        elif k not in lost and start is not None:
            episodes.append((start, k))
            start = None
    assert len(episodes) == 5
    for a, b in episodes:
        assert len(set(c[a:b])) == 1, (a, b, c[a:b])
        # (the controller's own outputs of the last 10 s: earlier held ticks are not among them)
        assert c[a] == pytest.approx(float(np.mean([c[k] for k in range(a - 10, a) if k not in lost])), abs=1e-12)
        # bumpless: the first command after the episode starts from the held (applied) valve; the
        # PID's first output equals its reset valve exactly
        assert c[b] == pytest.approx(c[a], abs=1e-12)
    # diagnostics of the controller's sensors: WARN, then ERROR in the frozen episode, OK at the end
    levels = {k: lv for k, (lv, _m) in _status_levels(bag, "rfgun/pid_controller/sensors").items()}
    k0 = 60 + frozen_ticks - 1
    assert levels.get(k0 + int(warn_s)) == 1 and levels.get(k0 + int(error_s)) == 2, levels
    assert all(lv == 2 for k, lv in levels.items() if k0 + error_s <= k < 100)
    assert levels[max(levels)] == 0 and levels.get(100) == 0
    truth = np.array(list(_by_stamp(bag, topics.TRUTH_T_G).values()))
    dev = np.abs(truth - load_scenario(scn).inputs_at(0.0).setpoint_degC)
    # stated bands: +-10 mK while T_g is measured (and 30 s after a loss), +-20 mK while held blind
    blind = np.zeros(len(dev), bool)
    for a, b in episodes:
        blind[a:min(b + 30, len(dev))] = True
    assert np.max(dev[~blind]) < 10e-3, f"max |T_g - SP| with T_g measured = {np.max(dev[~blind]) * 1e3:.2f} mK"
    assert np.max(dev) < 20e-3, f"max |T_g - SP| while held = {np.max(dev) * 1e3:.2f} mK"
    _figures("sensor_faults_on_t_g", fault="T_g NaN/inf, out of range, frozen 40 s, dropout 4 s (PI held)",
             peak_mK_while_held=float(np.max(dev[blind]) * 1e3), peak_mK_measured=float(np.max(dev[~blind]) * 1e3),
             detect="same tick (frozen: at the 10th identical reading)", warn_after_s=warn_s, error_after_s=error_s,
             messages_lost=_messages_lost(tmp_path, bag))


def _soak_schedule(rng: np.random.Generator, duration_s: int):
    """A seeded random fault schedule. Drawn in this order from ``rng`` (so the sensor faults and
    the kill of a given seed do not depend on what follows them):

    * T_g sensor faults of 2..15 s every ~4 min (kind nan, inf, range, dropout, frozen);
    * the tick at which the controller is killed (then restarted), in [duration/3, duration/2);
    * bad valve commands (at most 20) between 30 s and 10 s before the kill, 20..90 s apart,
      alternately non-finite (NaN, +inf, -inf; 10 s clear of every sensor fault) and out of
      range, below 0 or above 1 (clamped to 0 / 1, and the drive's slew limit max_valve_step =
      0.05 moves the valve at most 0.05 towards it for that tick; 60 s clear of every sensor fault
      and of the previous one). Without the slew limit one tick at 1 collapsed the gun (cold
      side, -3.7 K in-process), with a limit of 0.2 too (24 h soak);
    * the window of an intruder on the valve command topic, 30..120 ticks, after the restart.

    Returns (sensor_faults spec, sensor windows, kill tick, {tick: bad command}, intruder window).
    """
    items, windows, t = [], [], 60
    while True:
        t += int(rng.integers(120, 360))
        d = int(rng.integers(2, 16))
        if t + d >= duration_s - 60:
            break
        kind = str(rng.choice(["nan", "inf", "range", "dropout", "frozen"]))
        if kind == "frozen":
            d += CONTROLLER_FAULT_PARAMS["frozen_ticks"]
        items.append(f"t_g:{kind}:{t}:{t + d}")
        windows.append((t, t + d, kind))
    kill = int(rng.integers(duration_s // 3, duration_s // 2))
    bad: dict[int, float] = {}
    kinds = ["nan", "low", "inf", "high", "-inf", "low", "high"]   # cycled: every kind early
    k, last_low = 30, -10**9
    while len(bad) < 20:
        k += int(rng.integers(20, 90))
        if k >= kill - 10:
            break
        kind = kinds[len(bad) % len(kinds)]
        # non-finite: off the sensor faults (+-10 s); below 0: 60 s clear of them and of the last one
        ranged = kind in ("low", "high")
        clear = 60 if ranged else 10
        if any(a - clear <= k < b + clear for a, b, _kind in windows) or (ranged and k - last_low < 60):
            continue
        if ranged:
            last_low = k
        off = float(rng.uniform(1e-9, 0.5)) if ranged else 0.0
        bad[k] = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf, "low": -off}.get(kind, 1.0 + off)
    a = int(rng.integers(kill + 100, max(kill + 101, duration_s - 180)))
    intruder = (a, a + int(rng.integers(30, 121)))
    return ";".join(items), windows, kill, bad, intruder


PID_COMMAND = "/fault_test/pid_valve_command"


@pytest.mark.slow
def test_soak_random_faults(tmp_path, ros_env):
    """Soak: lockstep with a seeded random schedule (``_soak_schedule``) of T_g sensor faults, bad
    valve commands, an intruder on the valve command topic and one controller kill + restart.
    RFGUN_SOAK_S sets the plant time (default 900 s in the suite; 86400 for the 24 h soak of
    issue #7). The LLRF loss stays out: with the forward power held the gun runs away (not
    survivable without an RF interlock, docs/faults.md).

    Bad commands are injected by a relay (the test's node ``command_relay``, the plant's
    ``controller_node``): the PID's commands are remapped to PID_COMMAND and the relay forwards
    each one to /rfgun/valve/command, replacing the value on the scheduled ticks. (A second
    publisher with the controller's frame_id would race the PID: the plant applies the first
    command of a tick, so what it rejects or clamps would depend on DDS timing.) The intruder
    (node ``soak_intruder``, matched before tick 0) answers every tick of its window with valve
    0.0, which would shut the valve if it were applied.

    Checks: every tick ran; the true T_g stays within 10 mK of the set point except during an
    injected sensor loss, the controller outage and a clamped command (each + 60 s) -- not
    excluded: the intruder's window and the non-finite commands; the bag holds exactly the
    messages plant_sim and llrf_emulator say they published on each of their topics; every
    injected bad reading was counted by the controller; the plant counted every non-finite command
    as rejected and every command outside [0, 1] as clamped, exactly, applied the clamped value
    (slew-limited: at most max_valve_step from the last applied one) for the clamped ones and
    for the rejected ones the mean of the last 10 s of applied commands; it counted every
    intruder command as foreign and listed exactly the intruder."""
    import os

    import rclpy
    duration = int(os.environ.get("RFGUN_SOAK_S", "900"))
    rng = np.random.default_rng(20261213)
    spec, windows, kill_tick, bad, intruder_window = _soak_schedule(rng, duration)
    if duration == 900:   # the suite's schedule has both kinds of bad commands
        assert any(math.isfinite(v) for v in bad.values()) and any(not math.isfinite(v) for v in bad.values()), bad
    scn = _scenario(tmp_path, duration, "soak")
    remap = {topics.VALVE_COMMAND: PID_COMMAND}
    la, bag = _graph(tmp_path, ros_env, scn, {
        "controller_node": "command_relay", "answer_timeout_s": 1.0, "lost_timeout_s": 4.0,
        "lost_tick_period_s": 0.2, "command_hold_s": 5.0, "sensor_faults": spec,
        "safe_valve": round(PlantRunner(load_scenario(scn)).valve_applied - 0.0005, 6),
        "diagnostics_period_s": 60.0}, "pid_controller", {"kp_per_K": 0.5, "ti_s": 20.0, "td_s": 0.0},
        controller_remaps=remap)
    probe = Probe(ros_env, "command_relay")
    intruder = rclpy.create_node("soak_intruder", context=probe.ctx)
    probe.ex.add_node(intruder)
    qos = topics.topic_qos(topics.VALVE_COMMAND)
    relay_pub = probe.node.create_publisher(probe.JointState, topics.VALVE_COMMAND, qos)
    intruder_pub = intruder.create_publisher(probe.JointState, topics.VALVE_COMMAND, qos)
    injected: dict[int, float] = {}
    intruder_sent: list[int] = []

    def relay(msg) -> None:
        t_ns = topics.stamp_to_ns(msg.header.stamp)
        k = t_ns // 1_000_000_000
        value = topics.joint_value(msg, topics.VALVE_JOINT)
        if k in bad:
            value = bad[k]
            injected[k] = value
        relay_pub.publish(topics.joint_state(t_ns, [topics.VALVE_JOINT], [value], frame_id="command_relay"))
    relay_sub = probe.node.create_subscription(probe.JointState, PID_COMMAND, relay, qos)

    def on_tick(t_ns: int) -> None:
        k = t_ns // 1_000_000_000
        if intruder_window[0] <= k < intruder_window[1]:
            intruder_pub.publish(topics.joint_state(t_ns, [topics.VALVE_JOINT], [0.0], frame_id="soak_intruder"))
            intruder_sent.append(k)
    probe.on_tick = on_tick
    try:
        _wait_recorder_ready(probe, "pid_controller")
        # the relay hears the PID; plant and recorder hear the relay and the intruder
        probe.wait_for(lambda: relay_sub.get_publisher_count() >= 1 and relay_pub.get_subscription_count() >= 2
                       and intruder_pub.get_subscription_count() >= 2, 20.0, "relay and intruder matched")
        probe.start_plant()
        probe.wait_for(lambda: len(probe.ticks) >= kill_tick, max(600.0, duration / 20.0), f"{kill_tick} ticks")
        ctrl = next(p for p in la.procs if p.name == "pid_controller")
        ctrl.stopped = True
        ctrl.proc.send_signal(signal.SIGKILL)
        ctrl.proc.wait(timeout=10)
        la.procs.remove(ctrl)
        probe.spin(1.0)
        la.start("pid_controller", "rfgun_ros.nodes.pid_controller", remaps=remap)
        _finish(la, probe, timeout_s=max(600.0, duration / 20.0))
    finally:
        probe.close()
        la.stop()
    st = json.loads((tmp_path / "plant.json").read_text())
    assert st["ticks"] == duration
    info = bag_info(str(bag))
    recorded = {t: v["count"] for t, v in info["topics"].items()}
    llrf = json.loads((tmp_path / "llrf.json").read_text())
    for t, n in [*st["published"].items(), *llrf["published"].items()]:
        if t != topics.DIAGNOSTICS:   # (several nodes publish diagnostics)
            assert recorded.get(t) == n, f"{t}: recorded {recorded.get(t)} != published {n}"
    # bad commands: every scheduled one went out (the PID answers every tick before the kill)
    # and the plant counted each exactly once, by kind
    assert sorted(injected) == sorted(bad)
    f = st["faults"]
    assert f["rejected_valve_command"] == sum(1 for v in bad.values() if not math.isfinite(v))
    assert f["clamped_valve_command"] == sum(1 for v in bad.values() if math.isfinite(v))
    act = _by_stamp(bag, topics.ACTUATORS, topics.VALVE_JOINT)
    applied = [act[(k + 1) * 1_000_000_000] for k in range(duration - 1)]   # over [t_k, t_k+1)
    for k, v in bad.items():
        if math.isfinite(v):
            assert applied[k] == _slew_limited(min(max(v, 0.0), 1.0), applied[k - 1]), (k, v, applied[k])
        else:
            assert applied[k] == pytest.approx(float(np.mean(applied[k - 10:k])), abs=1e-15), (k, v)
    # the intruder: every command it sent counted as foreign, never applied, the node listed
    assert len(intruder_sent) == intruder_window[1] - intruder_window[0]
    assert f["foreign_valve_command"] == len(intruder_sent)
    assert st["intruders"] == ["soak_intruder"]
    assert all(applied[k] != 0.0 for k in intruder_sent if k < duration - 1)
    truth = _by_stamp(bag, topics.TRUTH_T_G)
    sp = load_scenario(scn).inputs_at(0.0).setpoint_degC
    # the controller outage: from the kill to the first answer of the restarted controller
    # (lost/hold events if the plant declared it lost; else it waited and re-sent the tick)
    k_out = [k for k, e, _d in st["events"] if e.startswith("valve") and k >= kill_tick - 5] or [kill_tick]
    excluded = set()
    clamped = [(k, k + 1, "clamped") for k, v in bad.items() if math.isfinite(v)]
    for a, b, _kind in windows + clamped + [(kill_tick - 5, max(k_out) + 1, "kill")]:
        excluded |= set(range(a, b + 60))
    dev = np.array([abs(truth[k * 1_000_000_000] - sp) for k in range(duration) if k not in excluded])
    assert np.max(dev) < 10e-3, f"max |T_g - SP| outside the fault windows = {np.max(dev) * 1e3:.2f} mK"
    # the restarted controller counted every bad reading injected after its start, exactly
    stats = json.loads((tmp_path / "controller.json").read_text())
    kinds = {"nan": "nonfinite", "inf": "nonfinite", "range": "range", "dropout": "missing", "frozen": "frozen"}
    want: dict[str, int] = {}
    for a, b, kind in windows:
        if a > max(k_out):
            n_bad = (b - a) - (CONTROLLER_FAULT_PARAMS["frozen_ticks"] - 1 if kind == "frozen" else 0)
            want[f"t_g_{kinds[kind]}"] = want.get(f"t_g_{kinds[kind]}", 0) + n_bad
    assert stats["sensor_faults"] == want
    all_dev = np.array([abs(truth[k * 1_000_000_000] - sp) for k in range(duration)]) * 1e3
    _figures("soak_random_faults", fault=f"soak {duration} s: {len(windows)} T_g faults, {len(bad)} bad commands, "
             f"intruder {intruder_window[1] - intruder_window[0]} ticks, controller kill",
             peak_mK_outside_windows=float(np.max(dev) * 1e3), peak_mK_overall=float(np.max(all_dev)),
             rejected=f["rejected_valve_command"], clamped=f["clamped_valve_command"],
             rate_limited=f["rate_limited_valve_command"], foreign=f["foreign_valve_command"],
             messages_lost=_messages_lost(tmp_path, bag))


def test_stuck_valve_is_reported(tmp_path, ros_env):
    """The plant's valve is stuck (injected: it keeps its position) for 30 s: the controller sees
    its commands and the readback diverge, counts every such tick (the count equals the one
    computed from the bag: |readback(t_k) - command(t_k-1)| > 1e-5) and reports 'valve not
    following' (WARN on rfgun/pid_controller/valve) after 5 consecutive ticks, OK again after."""
    n = 120
    scn = _scenario(tmp_path, n, "stuck")
    la, bag = _graph(tmp_path, ros_env, scn, {"controller_node": "pid_controller", "valve_faults": "stuck:40:70"},
                     "pid_controller", {"kp_per_K": 0.5, "ti_s": 20.0, "td_s": 0.0})
    _run_to_end(la, ros_env, "pid_controller")
    st = json.loads((tmp_path / "plant.json").read_text())
    assert [(k, e) for k, e, _d in st["events"]] == [(40, "valve_stuck"), (70, "valve_free")]
    stamps, truth, act, applied = _series(bag, n)
    assert len(set(act[41:71])) == 1 and act[41] == act[40]
    cmds = _by_stamp(bag, topics.VALVE_COMMAND, topics.VALVE_JOINT)
    c = [cmds[s] for s in stamps]
    bad = [k for k in range(1, n) if abs(act[k] - c[k - 1]) > 1e-5]
    assert bad and set(bad) <= set(range(41, 71)) and len(bad) >= 20, bad
    stats = json.loads((tmp_path / "controller.json").read_text())
    assert stats["valve_mismatch_ticks"] == len(bad)
    levels = _status_levels(bag, "rfgun/pid_controller/valve")
    warn = [k for k, (lv, _m) in levels.items() if lv == 1]
    assert warn and 45 <= min(warn) <= 70, levels
    assert levels[max(levels)][0] == 0 and max(levels) >= 71, levels
    sp = load_scenario(scn).inputs_at(0.0).setpoint_degC
    _figures("stuck_valve_is_reported", fault="valve stuck 40-70 s (readback shows it)",
             detect_s=min(warn) - 40, peak_mK=float(np.max(np.abs(np.array(truth) - sp)) * 1e3),
             mismatch_ticks=stats["valve_mismatch_ticks"], messages_lost=_messages_lost(tmp_path, bag))


def test_mpc_water_sensor_faults_and_hidden_stuck_valve(tmp_path, ros_env):
    """The shipped MPC on topics. (1) Sensor faults on the water sensors: T_1 dropout for 30 s,
    T_4 NaN for 10 s -- rejected and counted exactly, the valve is never held (T_g is fine), the
    Kalman filter predicts through the gap and the true T_g stays within 2 mK. (2) From 130 s the
    valve is stuck but its readback shows the commands (plant `valve_faults` stuck_hidden), so
    the readback check cannot see it; after the +0.5 K cold-water step at 150 s the model-residual
    monitor reports it (WARN on rfgun/mpc_controller/model) within 15 s, never before 130 s."""
    n = 200
    scn = _scenario(tmp_path, n, "mpcf", seed=12, cw_step=(150, 0.5))
    la, bag = _graph(tmp_path, ros_env, scn, {"controller_node": "mpc_controller",
                                              "sensor_faults": "t_1:dropout:60:90;t_4:nan:100:110",
                                              "valve_faults": "stuck_hidden:130:200"},
                     "mpc_controller", {"diagnostics_period_s": 5.0})
    _run_to_end(la, ros_env, "mpc_controller")
    st = json.loads((tmp_path / "plant.json").read_text())
    assert st["ticks"] == n
    assert [(k, e) for k, e, _d in st["events"] if e.startswith("valve_stuck")] == [(130, "valve_stuck_hidden")]
    stats = json.loads((tmp_path / "controller.json").read_text())
    assert stats["sensor_faults"] == {"t_1_missing": 30, "t_4_nonfinite": 10}
    assert stats["held_ticks"] == 0 and stats["valve_mismatch_ticks"] == 0
    truth = _by_stamp(bag, topics.TRUTH_T_G)
    sp = load_scenario(scn).inputs_at(0.0).setpoint_degC
    dev = [abs(truth[k * 1_000_000_000] - sp) for k in range(130)]
    assert max(dev) < 2e-3, f"max |T_g - SP| before the valve sticks: {max(dev) * 1e3:.2f} mK"
    # the residual diagnostics: OK until the valve sticks, WARN within 15 s of the step
    levels = [(float(t), lv) for t, (lv, _m) in sorted(_status_levels(bag, "rfgun/mpc_controller/model").items())]
    assert levels and all(lv == 0 for t, lv in levels if t < 130.0), levels
    warn = [t for t, lv in levels if lv == 1]
    assert warn and 130.0 < min(warn) <= 165.0, levels
    assert 130.0 < stats["residual_first_alarm_s"] <= 165.0 and stats["residual_alarm_ticks"] > 0
    full = [abs(truth[k * 1_000_000_000] - sp) * 1e3 for k in range(n)]
    _figures("mpc_water_sensor_faults_and_hidden_stuck_valve",
             fault="MPC: T_1 dropout 30 s, T_4 NaN 10 s; valve stuck from 130 s, readback shows the commands",
             peak_mK_sensor_faults=max(dev) * 1e3, detect_s_after_stick=stats["residual_first_alarm_s"] - 130.0,
             detect_s_after_step=stats["residual_first_alarm_s"] - 150.0, peak_mK_stuck=max(full[130:]),
             messages_lost=_messages_lost(tmp_path, bag))


def test_mpc_solver_timeouts_use_the_shifted_plan_then_hold(tmp_path, ros_env):
    """Solver failure in the running graph: the MPC node's `solver_faults` window 150-160 s gives
    OSQP a 1 ns time limit (a real OSQP time-out on every solve), right after a +0.5 K cold-water
    step at 140 s when the plan has real moves. Every solve of the window fails (counted exactly);
    the first H_u - 1 commands are the shifted plan, then the applied valve is held; the node
    reports ERROR "solver failed" during the window and OK after it; control resumes and the gun
    stays inside +-10 mK."""
    from rfgun_ros.control.config import load_mpc_config
    n = 240
    scn = _scenario(tmp_path, n, "solver", seed=13, cw_step=(140, 0.5))
    la, bag = _graph(tmp_path, ros_env, scn, {"controller_node": "mpc_controller"}, "mpc_controller",
                     {"solver_faults": "150:160", "diagnostics_period_s": 5.0})
    _run_to_end(la, ros_env, "mpc_controller")
    hu = load_mpc_config().control_horizon
    stamps, truth, act, applied = _series(bag, n)
    cmds = _by_stamp(bag, topics.VALVE_COMMAND, topics.VALVE_JOINT)
    c = [cmds[s] for s in stamps]
    # hold: from the H_u-th failed solve on, the command is the applied valve (readback at t_k)
    for k in range(150 + hu - 1, 160):
        assert c[k] == act[k], (k, c[k], act[k])
    # shifted plan: the commands before are moves of the last plan, not holds
    assert any(c[k] != act[k] for k in range(150, 150 + hu - 1)), [(c[k], act[k]) for k in range(150, 160)]
    levels = _status_levels(bag, "rfgun/mpc_controller")
    window = {k: v for k, v in levels.items() if 150 <= k < 160}
    assert window and all(lv == 2 and "solver failed" in msg for lv, msg in window.values()), levels
    assert {msg for lv, msg in window.values()} >= {"solver failed: hold"}, window
    assert levels[max(levels)][0] == 0 and max(levels) >= 160, levels
    # the failure count in the last diagnostics equals the window's ticks
    fails = [d for d in _diags(bag, "rfgun/mpc_controller") if d[0] >= 160 * 1_000_000_000]
    assert fails and int(fails[-1][3]["failures"]) == 10, fails[-1]
    sp = load_scenario(scn).inputs_at(0.0).setpoint_degC
    dev = np.abs(np.array(truth) - sp)
    assert np.max(dev) < 10e-3, f"max |T_g - SP| = {np.max(dev) * 1e3:.2f} mK"
    _figures("mpc_solver_timeouts", fault="MPC: OSQP time-out on every solve for 10 s after a +0.5 K cold-water step",
             peak_mK=float(np.max(dev) * 1e3), detect="same tick (solver status)", failures=10,
             shifted_plan_ticks=hu - 1, messages_lost=_messages_lost(tmp_path, bag))


LLRF_POWER = "/fault_test/llrf_power"


def test_bad_forward_power_rejected_and_held(tmp_path, ros_env):
    """Forward power answers that are NaN, +-inf or negative: the plant rejects each one (counted
    exactly), applies the last valid power for that tick, and flags it (WARN). Injected by a relay
    (the test's node) between the LLRF emulator (remapped to LLRF_POWER) and the plant; the
    recorded true T_g equals the true plant re-simulated with the applied valves and the powers
    the rules give, exactly."""
    n = 60
    scn = _scenario(tmp_path, n, "pfor")
    la, bag = _graph(tmp_path, ros_env, scn, {"controller_node": "pid_controller"}, "pid_controller",
                     {"kp_per_K": 0.5, "ti_s": 20.0, "td_s": 0.0},
                     llrf_remaps={topics.FORWARD_POWER: LLRF_POWER})
    bad = {20: math.nan, 21: math.inf, 30: -5.0, 40: -math.inf}
    probe = Probe(ros_env, "llrf_relay")
    qos = topics.topic_qos(topics.FORWARD_POWER)
    pub = probe.node.create_publisher(probe.JointState, topics.FORWARD_POWER, qos)
    relayed: dict[int, float] = {}

    def relay(msg) -> None:
        t_ns = topics.stamp_to_ns(msg.header.stamp)
        k = t_ns // 1_000_000_000
        p = topics.joint_value(msg, topics.FORWARD_POWER_JOINT)
        p = bad.get(k, p)
        relayed.setdefault(k, p)
        pub.publish(topics.joint_state(t_ns, [topics.FORWARD_POWER_JOINT, topics.CAVITY_POWER_JOINT],
                                       [p, topics.joint_value(msg, topics.CAVITY_POWER_JOINT)]))
    sub = probe.node.create_subscription(probe.JointState, LLRF_POWER, relay, qos)
    try:
        _wait_recorder_ready(probe, "pid_controller")
        probe.wait_for(lambda: sub.get_publisher_count() >= 1 and pub.get_subscription_count() >= 2, 20.0,
                       "relay matched")
        probe.start_plant()
        _finish(la, probe)
    finally:
        probe.close()
        la.stop()
    st = json.loads((tmp_path / "plant.json").read_text())
    assert st["ticks"] == n and sorted(k for k in relayed if k in bad) == sorted(bad)
    assert st["faults"]["rejected_forward_power"] == len(bad)
    assert [k for k, e, _d in st["events"] if e == "rejected_forward_power"] == sorted(bad)
    # the rule: a rejected answer keeps the last valid power applied
    held, last = [], None
    for k in range(n):
        p = relayed[k]
        if math.isfinite(p) and p >= 0.0:
            last = p
        held.append(last)
    stamps, truth, act, applied = _series(bag, n)
    np.testing.assert_array_equal(truth, _replay_truth(scn, list(applied) + [applied[-1]], held))
    diags = [d for d in _plant_diags(bag) if d[0] > 20 * 1_000_000_000]   # (published at the start of a tick)
    assert diags and all(d[1] >= 1 for d in diags) and int(diags[-1][3]["rejected_forward_power"]) == len(bad)
    sp = load_scenario(scn).inputs_at(0.0).setpoint_degC
    dev = np.abs(np.array(truth) - sp)
    assert np.max(dev) < 10e-3, f"max |T_g - SP| = {np.max(dev) * 1e3:.2f} mK"
    _figures("bad_forward_power", fault="forward power NaN, +inf, -5 W, -inf (last valid one held)",
             peak_mK=float(np.max(dev) * 1e3), detect="same tick (per answer)", rejected=len(bad),
             messages_lost=_messages_lost(tmp_path, bag))
