"""Topic-level tests of issue #11's operating modes: real processes, real DDS on loopback, own domain.

The supervised graph of ``rfgun sim`` (plant_sim with ``heater_commander: supervisor``, llrf_emulator,
both controllers managed, supervisor with ``operating_modes``, mcap_recorder). Everything is
checked from the bag and the nodes' stats files, against an independent answer: the same scenario
run in one process by :func:`rfgun_ros.supervision.operating.run_graph_twin` (the planner and the
MPC in the lockstep order of the graph). Lockstep is deterministic, so without a planner dropout
(an input later than ``planner_wait_s``, counted) the graph is the twin bit for bit.

The two recovery tests are marked ``slow``: a recovery from any trip takes ~720 s of plant time
and the hand-over back to the MPC comes ~1080 s after the RF returns, and nothing shorter shows
both, so their scenarios end shortly after the hand-over (trip at 60 s, after the MPC's 30 s
start-up; 1200 and 1150 ticks). Measured: 35-37 s each in the full suite (two xdist workers, load
~4 on 2 cores); about 2 min each at load 26-37.
"""
from __future__ import annotations

import json
import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from rfgun_ros import topics
from rfgun_ros.bag import read_messages
from rfgun_ros.launcher import Launcher, graph_links, write_params
from rfgun_ros.planning.rig import recovery_time_s
from rfgun_ros.scenario import load_scenario
from rfgun_ros.supervision.operating import run_graph_twin

from graph_probe import GraphProbe   # (test/graph_probe.py)

pytestmark = pytest.mark.integration

WALL_LIMIT_S = 240.0   # a bound on waiting (a hung graph), not a performance figure
S = 1_000_000_000
BAND_K = 0.010
NODES = ("mcap_recorder", "llrf_emulator", "pid_controller", "mpc_controller", "supervisor", "plant_sim")


def _scenario(tmp_path: Path, duration_s: int, name: str, rf_off=None, cavity_power_error: float = 0.0) -> Path:
    doc = {"format": "rfgun_ros/scenario/1", "name": name, "duration_s": duration_s, "control_period_s": 1.0,
           "seed": 23, "llrf_model": "amplitude_loop", "sensor_noise_std_K": 0.001,
           "llrf_cavity_power_error": cavity_power_error}
    if rf_off:
        doc["rf_off"] = [list(w) for w in rf_off]
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return p


def _params(tmp_path: Path, scn: Path, plant_extra=None, supervisor_extra=None, llrf_extra=None) -> dict:
    stats = {n: str(tmp_path / f"{n}.json") for n in NODES}
    return {
        "mcap_recorder": {"output": str(tmp_path / "run.mcap"), "use_sim_time": True},
        "llrf_emulator": {"scenario": str(scn), "use_sim_time": True, "stats_file": stats["llrf_emulator"],
                          **(llrf_extra or {})},
        "pid_controller": {"use_sim_time": True, "initial_state": "inactive", "stats_file": stats["pid_controller"]},
        "mpc_controller": {"use_sim_time": True, "initial_state": "inactive", "scenario": str(scn),
                           "stats_file": stats["mpc_controller"]},
        "supervisor": {"scenario": str(scn), "mode": "AUTO", "operating_modes": True,
                       "stats_file": stats["supervisor"], **(supervisor_extra or {})},
        "plant_sim": {"scenario": str(scn), "autostart": False, "stats_file": stats["plant_sim"],
                      "controller_node": ",".join(topics.COMMANDERS), "heater_commander": "supervisor",
                      **(plant_extra or {})},
    }


class Watch(GraphProbe):
    """The test's node: tick watch, graph discovery, the plant's start service."""

    def __init__(self, ros_env):
        super().__init__(ros_env, "recovery_probe")
        from rosgraph_msgs.msg import Clock
        self.t_ns = -1
        self.node.create_subscription(Clock, topics.CLOCK, self._on_clock, topics.topic_qos(topics.CLOCK))

    def _on_clock(self, msg) -> None:
        self.t_ns = max(self.t_ns, topics.stamp_to_ns(msg.clock))

    def ready(self) -> None:
        subs = self.subscribers

        def ok():
            return all(set(t.subscribers) <= subs(t.name) for t in topics.TOPICS
                       if t.name != topics.SHADOW_VALVE_COMMAND)
        self.wait_for(ok, 60.0, "graph discovery")



@pytest.fixture
def watch(ros_env):
    w = Watch(ros_env)
    try:
        yield w
    finally:
        w.close()


def _start(tmp_path, ros_env, params: dict) -> Launcher:
    pf = tmp_path / "params.yaml"
    write_params(pf, params)
    la = Launcher(tmp_path, ros_env, pf)
    # rfgun sim's start handshake: each node's first message on a topic waits for the graph's
    # readers (else e.g. the LLRF's rf_state of tick 0 can miss the supervisor, which discovered
    # it late, and the supervisor waits llrf_lost_timeout_s for it: a start planned as an RF loss)
    la.expect_readers(graph_links()[0])
    for name in NODES:
        la.start(name, f"rfgun_ros.nodes.{name}")
    return la


def _finish(la: Launcher, watch: Watch) -> None:
    watch.finish(la, WALL_LIMIT_S)


def _series(bag: Path) -> dict:
    """Per tick (first message per stamp; re-sends are repeats): true T_g, applied valve and heater
    (readback of tick k = applied over [k-1, k)), every valve command with its commander, the
    supervisor's valve and heater commands, modes."""
    out = {"t_g": {}, "valve": {}, "heater": {}, "valve_cmd": {}, "sup_valve": {}, "heater_cmd": {}, "modes": [],
           "transitions": []}
    names = [topics.TRUTH_T_G, topics.ACTUATORS, topics.VALVE_COMMAND, topics.HEATER_COMMAND,
             topics.SUPERVISOR_MODE, topics.DIAGNOSTICS]
    for topic, _ty, _lt, msg in read_messages(str(bag), topics=names):
        if topic == topics.SUPERVISOR_MODE:
            out["modes"].append(msg.data)
            continue
        k = topics.stamp_to_ns(msg.header.stamp) // S
        if topic == topics.TRUTH_T_G:
            out["t_g"].setdefault(k, msg.temperature)
        elif topic == topics.ACTUATORS:
            out["valve"].setdefault(k, topics.joint_value(msg, topics.VALVE_JOINT))
            out["heater"].setdefault(k, topics.joint_value(msg, topics.HEATER_JOINT))
        elif topic == topics.VALVE_COMMAND:
            out["valve_cmd"].setdefault(k, (msg.header.frame_id, topics.joint_value(msg, topics.VALVE_JOINT)))
            if msg.header.frame_id == "supervisor":
                out["sup_valve"].setdefault(k, topics.joint_value(msg, topics.VALVE_JOINT))
        elif topic == topics.HEATER_COMMAND:
            out["heater_cmd"].setdefault(k, topics.joint_value(msg, topics.HEATER_JOINT))
        elif topic == topics.DIAGNOSTICS:
            for st in msg.status:
                if st.name == "rfgun/supervisor/transition":
                    v = {kv.key: kv.value for kv in st.values}
                    out["transitions"].append((float(v["t_s"]), v["from"], v["to"]))
    return out


@pytest.mark.slow
@pytest.mark.timeout(900)   # 1200 ticks of graph plus the in-process twin: ~130 s at load 26 on 2 cores
def test_rf_trip_in_the_graph_recovered_as_in_process(tmp_path, ros_env, watch):
    """An RF trip of 10 s (scenario window 60-70 s; the interlock's reset delay and field ramp of
    config/rf_interlock.yaml): the supervisor goes AUTO -> STANDBY (RF off) -> RECOVERY (restart)
    -> AUTO (hand-over to the MPC), commanding valve and heater itself in between; T_g is back
    inside +-10 mK for good, with the recovery time of the in-process twin within one sample period
    (bit for bit the twin's trajectory when no planner input was late). The LLRF reports the cavity
    power 2 % high (a coupler calibration error): the supervisor's planner and the MPC node learn it
    from the gun's heat balance (control.heat_calibration), both the same value, the injected one."""
    n = 1200
    err = 0.02
    scn = _scenario(tmp_path, n, "trip", rf_off=[(60.0, 70.0)], cavity_power_error=err)
    la = _start(tmp_path, ros_env, _params(tmp_path, scn))
    try:
        watch.ready()
        watch.start_plant()
        _finish(la, watch)
    finally:
        la.stop()
    sc = load_scenario(scn)
    twin_log, twin = run_graph_twin(sc)
    t_res = sc.model_params().resonance_temperature_degC
    ser = _series(tmp_path / "run.mcap")
    k = np.arange(n)
    t_g = np.array([ser["t_g"][i] for i in k])
    rec_graph = recovery_time_s(k * 1.0, t_g, t_res, 70.0)
    rec_twin = recovery_time_s(twin_log.t_s, twin_log.t_g_true, t_res, 70.0)
    sup = json.loads((tmp_path / "supervisor.json").read_text())
    plant = json.loads((tmp_path / "plant_sim.json").read_text())
    mpc = json.loads((tmp_path / "mpc_controller.json").read_text())
    dev = float(np.max(np.abs(t_g - twin_log.t_g_true)))
    print(f"recovery time graph {rec_graph:.0f} s, in-process twin {rec_twin:.0f} s; max |T_g graph - twin| "
          f"{dev * 1e3:.6f} mK; planner dropouts {sup['planner_dropouts']}; transitions {sup['transitions']}; "
          f"planner step max {sup['planner_step_ms_max']:.1f} ms")
    # the physics: the gun fell off (far outside the capture range) and is back for good
    assert np.max(np.abs(t_g - t_res)) > 1.0
    assert np.isfinite(rec_graph) and np.all(np.abs(t_g[int(70 + rec_graph):] - t_res) <= BAND_K)
    assert abs(rec_graph - rec_twin) <= sc.control_period_s
    if sup["planner_dropouts"] == 0:
        np.testing.assert_array_equal(t_g, twin_log.t_g_true)
    # the calibration: learned by both nodes alike, the injected error (1 / 1.02 - 1)
    assert sup["heat_calibration_gain"] == pytest.approx(1.0 / (1.0 + err) - 1.0, abs=1e-3)
    assert mpc["heat_calibration_gain"] == pytest.approx(sup["heat_calibration_gain"], abs=1e-6)
    # the modes: in the bag (latched mode topic and transitions) and the twin's
    assert ser["modes"] == ["AUTO", "STANDBY", "RECOVERY", "AUTO"], ser["modes"]
    got = [(f, t) for _t, f, t in ser["transitions"]]
    assert got[-3:] == [("AUTO", "STANDBY"), ("STANDBY", "RECOVERY"), ("RECOVERY", "AUTO")], got
    assert [(m_from or "start", m_to) for _t, m_from, m_to in twin.planner.transitions][1:] == \
        [("operation", "standby"), ("standby", "recovery"), ("recovery", "operation")]
    t_standby, t_back = ser["transitions"][-3][0], ser["transitions"][-1][0]
    assert t_standby == 60.0
    # the supervisor commanded the valve exactly in its own modes, the heater every tick
    assert sorted(ser["sup_valve"]) == list(range(int(t_standby), int(t_back)))
    assert sorted(ser["heater_cmd"]) == list(range(n))
    assert max(ser["heater_cmd"].values()) == 1.0        # full heating in the recovery
    # the heater applied is the supervisor's command of the tick before (slew within the plant's limit)
    assert all(ser["heater"][i + 1] == ser["heater_cmd"][i] for i in range(n - 1))
    assert plant["faults"]["rate_limited_heater_command"] == 0
    # the valve: every command of the supervisor applied as sent; the plant may cut only MPC moves
    # at its move limit (= the drive's slew limit) by the solver's tolerance
    cut = [k for k, (_who, v) in ser["valve_cmd"].items() if k + 1 in ser["valve"] and v != ser["valve"][k + 1]]
    assert all(ser["valve_cmd"][k][0] == "mpc_controller" for k in cut), [(k, ser["valve_cmd"][k]) for k in cut]
    assert all(abs(ser["valve_cmd"][k][1] - ser["valve"][k + 1]) <= 1e-6 for k in cut)
    assert plant["faults"]["rate_limited_valve_command"] == len(cut)
    # the hand-over: the MPC started once from the reconstructed state
    assert mpc["handovers_from_planner"] == 1


@pytest.mark.slow
@pytest.mark.timeout(900)   # 1150 ticks of graph: ~145 s at load 37 on 2 cores
def test_llrf_killed_in_the_graph_is_a_recovered_trip(tmp_path, ros_env, watch):
    """SIGKILL of the LLRF emulator in the supervised graph: the plant sees RF off (no forward power,
    not a held one), the supervisor plans the RF off (STANDBY) from the tick of the loss on (only the
    LLRF is declared lost: the supervisor's answers, which wait for the LLRF's report, are not); the
    LLRF restarted (initial state tripped) comes back through its state machine (reset delay, field
    ramp) and the supervisor recovers the gun: back inside +-10 mK for good. Up to the restart of the
    ramp the graph is the in-process twin of the same RF-off interval bit for bit (when no planner
    input was late). Figures for docs/faults.md printed."""
    n = 1150
    scn = _scenario(tmp_path, n, "llrf_kill")
    params = _params(tmp_path, scn, plant_extra={"answer_timeout_s": 0.5, "lost_timeout_s": 4.0,
                                                 "lost_tick_period_s": 0.02},
                     supervisor_extra={"llrf_lost_timeout_s": 4.0})
    la = _start(tmp_path, ros_env, params)
    restarted_at = None
    try:
        watch.ready()
        watch.start_plant()
        watch.wait_for(lambda: watch.t_ns >= 50 * S, 120.0, "tick 50")
        llrf = next(p for p in la.procs if p.name == "llrf_emulator")
        llrf.stopped = True
        # the plant is at least at the tick the watch last saw (the watch's clock can lag the
        # lockstep graph by several ticks on a loaded host: 55 seen, 62 in the plant, once in CI)
        killed_at = watch.t_ns // S
        llrf.proc.send_signal(signal.SIGKILL)
        llrf.proc.wait(timeout=10)
        watch.wait_for(lambda: watch.t_ns >= (killed_at + 20) * S, 120.0, "20 ticks without the LLRF")
        # the restarted LLRF: interlock tripped, its reset delay counted from its first pulse
        params["llrf_emulator"]["initial_rf_state"] = "tripped"
        params["llrf_emulator"]["stats_file"] = str(tmp_path / "llrf2.json")
        pf2 = tmp_path / "params_llrf2.yaml"
        write_params(pf2, params)
        la.params_file = pf2
        restarted_at = watch.t_ns // S
        la.start("llrf_emulator", "rfgun_ros.nodes.llrf_emulator")
        _finish(la, watch)
    finally:
        la.stop()
    plant = json.loads((tmp_path / "plant_sim.json").read_text())
    sup = json.loads((tmp_path / "supervisor.json").read_text())
    ev = [(k, e) for k, e, _d in plant["events"]]
    lost = [k for k, e in ev if e == "forward_power_lost"]
    back = [k for k, e in ev if e == "forward_power_back"]
    assert len(lost) == 1 and len(back) == 1 and lost[0] < back[0], ev
    assert [e for _k, e in ev if e.endswith("_lost")] == ["forward_power_lost"], ev     # nobody else
    k_lost, k_back = lost[0], back[0]
    assert k_lost >= killed_at, (k_lost, killed_at)
    assert plant["faults"]["llrf_lost_rf_off_ticks"] == k_back - k_lost
    assert plant["faults"]["held_forward_power_ticks"] == 0
    bag = tmp_path / "run.mcap"
    pfor = {}
    for _t, _ty, _lt, msg in read_messages(str(bag), topics=[topics.FORWARD_POWER]):
        pfor.setdefault(topics.stamp_to_ns(msg.header.stamp) // S, topics.joint_value(msg, topics.FORWARD_POWER_JOINT))
    # nobody answered while lost (the restarted LLRF's first answers may come a few ticks before
    # the plant, racing on, takes one of them for its tick: "back")
    assert not any(k_lost <= k < restarted_at for k in pfor)
    # the loss is declared at the first tick the killed LLRF did not answer (its last answer can
    # miss the recorder: SIGKILL, a write in flight)
    last_answer = max(k for k in pfor if k < k_lost)
    assert k_lost - 2 <= last_answer <= k_lost - 1, (last_answer, k_lost)
    ser = _series(bag)
    k = np.arange(n)
    t_g = np.array([ser["t_g"][i] for i in k])
    t_res = load_scenario(scn).model_params().resonance_temperature_degC
    dev = np.abs(t_g - t_res)
    # the RF state after the return: tripped, then restarting (delay from its first pulse)
    states = {}
    for _t, _ty, _lt, msg in read_messages(str(bag), topics=[topics.LLRF_RF_STATE]):
        states.setdefault(topics.stamp_to_ns(msg.header.stamp) // S, int(topics.joint_value(msg, "rf_state_code")))
    # (the restarted LLRF's first messages can miss the recorder, which discovers the new
    # publisher a moment later; its log has the transitions: tripped -> restarting after the reset
    # delay, restarting -> on at the end of the ramp, and no second trip)
    log = (tmp_path / "llrf_emulator.log").read_text(errors="replace")
    moves = re.findall(r"RF (\w+) -> (\w+) at t = ([0-9.]+) s", log)
    assert [(a, b) for a, b, _t in moves] == [("tripped", "restarting"), ("restarting", "on")], moves
    t_ramp, t_on = float(moves[0][2]), float(moves[1][2])
    after = [states[i] for i in sorted(states) if i >= k_back]
    assert 2 not in after[after.index(3):] and after[-1] == 1, after[:20]
    t_first = t_ramp - load_scenario(scn).rf_interlock.restart_delay_s
    rec = recovery_time_s(k * 1.0, t_g, t_res, float(k_back))
    assert np.isfinite(rec), f"not back: last |T_g - T_res| {dev[-1] * 1e3:.1f} mK"
    assert np.all(dev[int(k_back + rec):] <= BAND_K)
    assert {"STANDBY", "RECOVERY"} <= set(ser["modes"]), ser["modes"]
    assert sup["llrf_lost_ticks"] >= k_back - k_lost - 1
    # the independent answer: the in-process twin with the RF off from the tick of the loss until
    # the restarted interlock's reset (its delay before the ramp), the same up to the ramp's start
    doc = yaml.safe_load(scn.read_text(encoding="utf-8"))
    doc["rf_off"] = [[float(k_lost), t_first]]
    twin_scn = tmp_path / "llrf_kill_twin.yaml"
    twin_scn.write_text(yaml.safe_dump(doc), encoding="utf-8")
    twin_log, _twin = run_graph_twin(load_scenario(twin_scn))
    if sup["planner_dropouts"] == 0:
        np.testing.assert_array_equal(t_g[:int(t_ramp) + 1], twin_log.t_g_true[:int(t_ramp) + 1])
    print(f"FAULTS-ROW llrf_killed: lost_at_tick {k_lost}, back_at_tick {k_back} (restarted at ~{restarted_at}), "
          f"rf_off_ticks {plant['faults']['llrf_lost_rf_off_ticks']}, first_pulse_t {t_first:.0f}, "
          f"ramp_t {t_ramp:.0f}, "
          f"rf_on_t {t_on:.0f}, "
          f"peak_mK {np.max(dev) * 1e3:.1f}, recovered_s_after_back {rec:.0f}, "
          f"final_mK {dev[-1] * 1e3:.2f}, modes {ser['modes']}")


def test_manual_heater_rate_limited_and_foreign_heater_commands_ignored(tmp_path, ros_env, watch):
    """#12's manual heater now that the plant has a heater input: refused outside MANUAL (audited),
    in MANUAL the applied heater moves from its value at entry to ``manual_heater`` by exactly
    ``manual_heater_step`` per tick, from the heater command of the tick the supervisor accepted
    the request at (its audit: a request while it waits for a tick's inputs counts for that tick)
    or the next one; heater commands of another node are counted and never applied."""
    from sensor_msgs.msg import JointState
    n = 160
    scn = _scenario(tmp_path, n, "heater")
    la = _start(tmp_path, ros_env, _params(tmp_path, scn, plant_extra={"answer_timeout_s": 2.0}))
    intruder = watch.node.create_publisher(JointState, topics.HEATER_COMMAND, topics.topic_qos(topics.HEATER_COMMAND))
    try:
        watch.ready()
        watch.start_plant()
        watch.wait_for(lambda: watch.t_ns >= 20 * S, 120.0, "tick 20")
        refused = watch.set("supervisor", manual_heater=0.3)
        assert not refused.successful and "not MANUAL" in refused.reason
        ok = watch.set("supervisor", mode="MANUAL", manual_heater=0.3)
        assert ok.successful, ok.reason
        for _ in range(5):      # a foreign heater command: counted, never applied
            intruder.publish(topics.joint_state(watch.t_ns, [topics.HEATER_JOINT], [1.0], frame_id="recovery_probe"))
            watch.spin(0.05)
        _finish(la, watch)
    finally:
        la.stop()
    plant = json.loads((tmp_path / "plant_sim.json").read_text())
    assert plant["faults"]["foreign_heater_command"] == 5
    ser = _series(tmp_path / "run.mcap")
    h = np.array([ser["heater"][i] for i in range(n)])
    h0 = load_scenario(scn).inputs_at(0.0).heater_fraction
    steps = np.diff(h)
    moving = np.nonzero(steps)[0]
    sup = json.loads((tmp_path / "supervisor.json").read_text())
    t_req = next(round(a[0]) for a in sup["audit"] if a[2] == "mode" and a[3] == "MANUAL" and a[4])
    assert len(moving) > 0 and t_req <= moving[0] <= t_req + 1, (t_req, moving[:3])
    assert np.all(h[:moving[0] + 1] == h0)                           # the scenario's heater before
    ramp = steps[moving[0]:moving[0] + int(round((0.3 - h0) / 0.01))]
    np.testing.assert_allclose(ramp, 0.01, rtol=0, atol=1e-12)       # manual_heater_step per tick
    assert h[-1] == pytest.approx(0.3, abs=1e-12)
    assert plant["faults"]["rate_limited_heater_command"] == 0
    audit = [(a[2], a[4]) for a in sup["audit"] if a[2] == "manual_heater"]
    assert audit == [("manual_heater", False), ("manual_heater", True)], audit
