"""Topic-level tests of the supervisor (#12): real processes, real DDS on loopback, own domain.

The graph of ``rfgun sim``: plant_sim, llrf_emulator, both controllers as managed nodes
(configured, inactive until the supervisor activates one), supervisor, mcap_recorder. The test's
own node is the operator: it sends requests through rcl_interfaces' SetParametersAtomically
service of /supervisor (what ``ros2 param set`` does), with ``requested_by`` in the same call.
Everything is checked from the bag and the nodes' stats files.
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
from rfgun_ros.launcher import Launcher, recorder_links, write_params
from rfgun_ros.loop import DEFAULT_MAX_VALVE_STEP

from plant_log import resent_ticks   # (test/plant_log.py)
from graph_probe import GraphProbe   # (test/graph_probe.py)

pytestmark = pytest.mark.integration

WALL_LIMIT_S = 120.0
S = 1_000_000_000

def _scenario(tmp_path: Path, duration_s: int, name: str, cw_step=None) -> Path:
    doc = {"format": "rfgun_ros/scenario/1", "name": name, "duration_s": duration_s, "control_period_s": 1.0,
           "seed": 3, "llrf_model": "amplitude_loop", "sensor_noise_std_K": 0.001,
           "cold_water_degC": [{"type": "constant", "value": 40.0}]}
    if cw_step:
        doc["cold_water_degC"].append({"type": "step", "time_s": cw_step[0], "amplitude": cw_step[1]})
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return p


def _graph(tmp_path, ros_env, scn: Path, mode: str, supervisor_extra=None, plant_extra=None, mpc_extra=None,
           pid_extra=None):
    bag = tmp_path / "run.mcap"
    stats = {n: str(tmp_path / f"{n}.json") for n in ("plant_sim", "pid_controller", "mpc_controller", "supervisor")}
    params = {
        "mcap_recorder": {"output": str(bag), "use_sim_time": True},
        "llrf_emulator": {"scenario": str(scn), "use_sim_time": True},
        "pid_controller": {"use_sim_time": True, "initial_state": "inactive", "stats_file": stats["pid_controller"],
                           **(pid_extra or {})},
        "mpc_controller": {"use_sim_time": True, "initial_state": "inactive", "scenario": str(scn),
                           "stats_file": stats["mpc_controller"], **(mpc_extra or {})},
        "supervisor": {"scenario": str(scn), "mode": mode, "stats_file": stats["supervisor"],
                       **(supervisor_extra or {})},
        "plant_sim": {"scenario": str(scn), "autostart": False, "stats_file": stats["plant_sim"],
                      "controller_node": ",".join(topics.COMMANDERS), **(plant_extra or {})},
    }
    pf = tmp_path / "params.yaml"
    write_params(pf, params)
    la = Launcher(tmp_path, ros_env, pf)
    la.expect_readers(recorder_links())     # (the recorder gets every first message)
    for name in ("mcap_recorder", "llrf_emulator", "pid_controller", "mpc_controller", "supervisor", "plant_sim"):
        la.start(name, f"rfgun_ros.nodes.{name}")
    return la, bag


class Operator(GraphProbe):
    """The test's node: parameter requests to /supervisor (and the controllers), tick watch."""

    def __init__(self, ros_env):
        super().__init__(ros_env, "operator_probe")
        from diagnostic_msgs.msg import DiagnosticArray
        from rosgraph_msgs.msg import Clock
        self.t_ns = -1
        self.node.create_subscription(Clock, topics.CLOCK, self._on_clock, topics.topic_qos(topics.CLOCK))
        self.status: dict[str, str] = {}     # the supervisor's latest rfgun/supervisor values
        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diag,
                                      topics.topic_qos(topics.DIAGNOSTICS))

    def _on_clock(self, msg) -> None:
        self.t_ns = max(self.t_ns, topics.stamp_to_ns(msg.clock))

    def _on_diag(self, msg) -> None:
        for st in msg.status:
            if st.name == "rfgun/supervisor":
                self.status = {kv.key: kv.value for kv in st.values}

    def ready(self, la) -> None:
        """Tick 0 only once every node subscribes to what it needs (recorder: every topic)."""
        subs = self.subscribers
        need = {t.name for t in topics.TOPICS if t.name != topics.SHADOW_VALVE_COMMAND}

        def ok():
            if any("mcap_recorder" not in subs(t) for t in need):
                return False
            for t in topics.TOPICS:
                if t.name in need and not set(t.subscribers) - {"mcap_recorder"} <= subs(t.name):
                    return False
            return True
        self.wait_for(ok, 40.0, "graph discovery")

    def finish(self, la) -> None:
        super().finish(la, WALL_LIMIT_S)


def _by_stamp(bag: Path, topic: str, field: str | None = None) -> dict[int, float]:
    out: dict[int, float] = {}
    for _t, _ty, _lt, msg in read_messages(str(bag), topics=[topic]):
        k = topics.stamp_to_ns(msg.header.stamp)
        if k not in out:
            out[k] = msg.temperature if hasattr(msg, "temperature") else topics.joint_value(msg, field)
    return out


def _commands(bag: Path) -> list[tuple[int, str, float]]:
    """(stamp, commander, valve) of every valve command in the bag, in stamp order (the bag's order
    is the recorder's arrival order: on a loaded host a writer repairs a lost sample seconds later,
    at its next heartbeat, and an in-order reader delivers its later samples after it)."""
    cmds = [(topics.stamp_to_ns(m.header.stamp), m.header.frame_id, topics.joint_value(m, topics.VALVE_JOINT))
            for _t, _ty, _lt, m in read_messages(str(bag), topics=[topics.VALVE_COMMAND])]
    return sorted(cmds, key=lambda c: c[0])


def _answers(bag: Path, run_dir: Path) -> list[tuple[int, str, float]]:
    """The valve commands, one per answered tick: a tick the plant re-sent may be answered again
    (the answer may have been what was lost), by the same commander with the same valve; such a
    repeat is checked and dropped, any other second command is kept (and fails a per-tick check)."""
    resent = resent_ticks(run_dir)
    out: list[tuple[int, str, float]] = []
    for c in _commands(bag):
        if out and out[-1][0] == c[0] and c[0] in resent:
            assert c[1:] == out[-1][1:], f"a re-sent tick answered differently: {out[-1]} then {c}"
            continue
        out.append(c)
    return out


def _statuses(bag: Path, name: str) -> list[tuple[int, int, str, dict]]:
    out = []
    for _t, _ty, _lt, msg in read_messages(str(bag), topics=[topics.DIAGNOSTICS]):
        for st in msg.status:
            if st.name == name:
                lv = st.level[0] if isinstance(st.level, bytes) else int(st.level)
                out.append((topics.stamp_to_ns(msg.header.stamp), lv, st.message,
                            {kv.key: kv.value for kv in st.values}))
    return out


def _modes(bag: Path) -> list[str]:
    return [m.data for _t, _ty, _lt, m in read_messages(str(bag), topics=[topics.SUPERVISOR_MODE])]


# ------------------------------------------------------------------------------------------------
def test_setpoint_ramped_and_tracked_refusals_audited_inactive_mpc_silent(tmp_path, ros_env):
    """BACKUP (PID active, MPC inactive). Before tick 0 the operator asks for +10 mK: the published
    set point ramps at exactly 1 mK/s (closed form) to the target and the true T_g follows it
    (its mean over the last 100 s within 0.5 mK of the new set point). A set point above the bound,
    an unknown mode and a heater request are refused with reasons naming value, unit and bound, all
    audited with who asked (an atomic request with one refused entry applies nothing). The inactive
    MPC accepts a tuning change and refuses an invalid one (H_u > H_p); it published exactly 0
    commands and 0 predictions."""
    n = 300
    scn = _scenario(tmp_path, n, "sp")
    la, bag = _graph(tmp_path, ros_env, scn, "BACKUP")
    op = Operator(ros_env)
    try:
        op.ready(la)
        r_ok = op.set("supervisor", "alice", setpoint_degC=61.36)
        r_bad = op.set("supervisor", "bob", setpoint_degC=70.5)
        r_mode = op.set("supervisor", mode="FAST")                   # no requested_by: "ros2-param"
        r_heater = op.set("supervisor", "carol", mode="MANUAL", manual_heater=0.5)   # atomic: nothing applied
        op.set("supervisor", requested_by="dave")                  # who asks, in the call before
        r_low = op.set("supervisor", setpoint_degC=50.0)
        r_low2 = op.set("supervisor", setpoint_degC=57.5)           # dave counted for one request only
        r_q = op.set("mpc_controller", q_per_mK2=2.0)              # inactive: tuning accepted
        r_hu = op.set("mpc_controller", control_horizon=10_000)    # > H_p: refused
        op.start_plant()
        op.finish(la)
    finally:
        op.close()
        la.stop()
    assert r_ok.successful, r_ok.reason
    assert not r_bad.successful and r_bad.reason == \
        "setpoint_degC = 70.5 degC is above setpoint_max_degC = 65.0 degC"
    assert not r_mode.successful and "'FAST'" in r_mode.reason
    assert not r_heater.successful and "heater" in r_heater.reason
    assert not r_low.successful and r_low.reason == "setpoint_degC = 50.0 degC is below setpoint_min_degC = 58.0 degC"
    assert not r_low2.successful
    assert r_q.successful, r_q.reason
    assert not r_hu.successful and "control_horizon = 10000 samples" in r_hu.reason

    sp = _by_stamp(bag, topics.SETPOINT)
    assert sorted(sp) == [k * S for k in range(n)]          # one set point per tick, stamped t_k
    # the ramp in closed form: 61.35 + 1 mK/s * t up to the target, reached at t = 10 s
    expect = [min(61.35 + 1e-3 * k, 61.36) for k in range(n)]
    np.testing.assert_allclose([sp[k * S] for k in range(n)], expect, rtol=0, atol=1e-9)
    truth = _by_stamp(bag, topics.TRUTH_T_G)
    tail = np.array([truth[k * S] for k in range(n - 100, n)])
    # tracked: the mean of the last 100 s on the new set point (the 10 mK move seen to 0.5 mK), the
    # PID's noise-driven excursions below 5 mK as in the lockstep integration test
    assert abs(np.mean(tail) - 61.36) < 0.5e-3, f"T_g did not follow: mean {np.mean(tail):.5f} degC"
    assert np.max(np.abs(tail - 61.36)) < 5e-3

    audit = [(v["requested_by"], v["parameter"], v["value"], v["accepted"]) for _t, _l, _m, v in
             _statuses(bag, "rfgun/supervisor/audit")]
    assert audit == [("alice", "setpoint_degC", "61.36", "true"), ("bob", "setpoint_degC", "70.5", "false"),
                     ("ros2-param", "mode", "FAST", "false"),
                     ("carol", "mode", "MANUAL", "false"), ("carol", "manual_heater", "0.5", "false"),
                     ("dave", "setpoint_degC", "50.0", "false"), ("ros2-param", "setpoint_degC", "57.5", "false")]
    reasons = [v["reason"] for _t, _l, _m, v in _statuses(bag, "rfgun/supervisor/audit")]
    assert reasons[0] == "accepted" and reasons[1] == r_bad.reason
    assert set(_modes(bag)) == {"BACKUP"}

    cmds = _answers(bag, tmp_path)
    assert [c[1] for c in cmds] == ["pid_controller"] * n and [c[0] for c in cmds] == [k * S for k in range(n)]
    mpc = json.loads((tmp_path / "mpc_controller.json").read_text())["published"]
    assert mpc.get(topics.VALVE_COMMAND, 0) == 0 and mpc.get(topics.MPC_PREDICTION, 0) == 0


def test_auto_backup_manual_auto_bumpless_during_cold_water_step(tmp_path, ros_env):
    """AUTO -> BACKUP -> MANUAL -> AUTO while a cold-water step of +0.1 K hits at t = 60 s: every
    tick is answered by exactly the mode's commander, no applied valve step exceeds the drive's slew
    limit (nor any command step: bumpless), and the true T_g stays within +-10 mK of the set point
    throughout."""
    n = 360
    scn = _scenario(tmp_path, n, "modes", cw_step=(60.0, 0.1))
    # the plant pauses before each request's tick (pause_at_s, set again for the next one): the
    # requests take effect at known ticks however fast the graph runs ahead of this test's view
    la, bag = _graph(tmp_path, ros_env, scn, "AUTO", plant_extra={"pause_at_s": 40.0})
    op = Operator(ros_env)
    results = []
    try:
        op.ready(la)
        op.start_plant()
        for t_s, req, next_pause_s in ((40, {"mode": "BACKUP"}, 100), (100, {"mode": "MANUAL"}, 101),
                                       (101, {"manual_valve": None}, 130), (130, {"mode": "AUTO"}, -1)):
            op.wait_for(lambda t_s=t_s: la.logged("plant_sim", f"paused before tick {t_s} "), 60.0,
                        f"the pause before t = {t_s} s")
            if req.get("manual_valve", 0) is None:
                # the operator nudges the valve by +0.0005 from the supervisor's MANUAL target
                op.wait_for(lambda: op.status.get("manual_valve_target"), 60.0, "the MANUAL target")
                req = {"manual_valve": round(float(op.status["manual_valve_target"]) + 0.0005, 6)}
            results.append((req, op.set("supervisor", "op", **req)))
            assert op.set("plant_sim", pause_at_s=float(next_pause_s)).successful
            op.start_plant()      # resume
        op.finish(la)
    finally:
        op.close()
        la.stop()
    for req, res in results:
        assert res.successful, (req, res.reason)
    assert _modes(bag) == ["AUTO", "BACKUP", "MANUAL", "AUTO"]
    cmds = _answers(bag, tmp_path)
    stamps = [c[0] for c in cmds]
    assert stamps == [k * S for k in range(n)], "a tick without exactly one command"
    who = [c[1] for c in cmds]
    # the commanders in order, each switch once
    runs = [w for i, w in enumerate(who) if i == 0 or who[i - 1] != w]
    assert runs == ["mpc_controller", "pid_controller", "supervisor", "mpc_controller"]
    # each request made while the plant paused before its tick took effect at that very tick
    assert [i for i in range(1, n) if who[i] != who[i - 1]] == [40, 100, 130]
    valve = np.array([c[2] for c in cmds])
    # (the MPC plans with the slew limit, its moves exceed it at most by the solver tolerance)
    assert np.max(np.abs(np.diff(valve))) <= DEFAULT_MAX_VALVE_STEP + 1e-6
    act = _by_stamp(bag, topics.ACTUATORS, topics.VALVE_JOINT)
    applied = np.array([act[k * S] for k in range(n)])
    assert np.max(np.abs(np.diff(applied))) <= DEFAULT_MAX_VALVE_STEP + 1e-12
    # at every switch the new commander's first command is within one slew step of the applied valve
    for i in range(1, n):
        if who[i] != who[i - 1]:
            assert abs(valve[i] - applied[i]) <= DEFAULT_MAX_VALVE_STEP + 1e-6, (i, who[i], valve[i], applied[i])
    truth = _by_stamp(bag, topics.TRUTH_T_G)
    sp = _by_stamp(bag, topics.SETPOINT)
    dev = np.array([truth[k * S] - sp[k * S] for k in range(n)])
    # the operator's MANUAL lasts exactly 30 ticks (the pauses), so T_g is held throughout
    # (measured 6.7 mK peak, just after the return to AUTO)
    assert np.max(np.abs(dev)) < 10e-3, f"max |T_g - SP| = {np.max(np.abs(dev)) * 1e3:.2f} mK"
    audit = [(v["requested_by"], v["parameter"], v["value"], v["accepted"]) for _t, _l, _m, v in
             _statuses(bag, "rfgun/supervisor/audit")]
    nudge = str(results[2][0]["manual_valve"])
    assert audit == [("op", "mode", "BACKUP", "true"), ("op", "mode", "MANUAL", "true"),
                     ("op", "manual_valve", nudge, "true"), ("op", "mode", "AUTO", "true")]
    # MANUAL: the supervisor's commands move to the nudged target by at most manual_valve_step (0.005)
    man = [c[2] for c in cmds if c[1] == "supervisor"]
    assert man[-1] == pytest.approx(float(nudge), abs=1e-12)
    assert max(abs(b - a) for a, b in zip(man, man[1:])) <= 0.005 + 1e-12


def test_mpc_killed_falls_back_to_pid_within_one_period(tmp_path, ros_env):
    """SIGKILL of the active MPC: the supervisor sees no answer within controller_timeout_s,
    activates the PID and re-sends the tick's set point; the PID answers that very tick, so every
    tick has exactly one applied command (none held by the plant). The fallback is on /diagnostics
    (WARN, the reason) and on the mode topic; a request to return to AUTO is refused (MPC lost)."""
    n = 200
    scn = _scenario(tmp_path, n, "kill")
    # the plant pauses before tick 50 (every answer of tick 49 in): the MPC dies at a known tick
    # however far a fast graph runs ahead of this test's view of it
    la, bag = _graph(tmp_path, ros_env, scn, "AUTO", {"controller_timeout_s": 1.0}, {"pause_at_s": 50.0})
    op = Operator(ros_env)
    try:
        op.ready(la)
        op.start_plant()
        op.wait_for(lambda: la.logged("plant_sim", "paused before tick 50 "), 60.0, "the pause before tick 50")
        assert op.t_ns <= 49 * S
        mpc = next(p for p in la.procs if p.name == "mpc_controller")
        mpc.stopped = True
        mpc.proc.send_signal(signal.SIGKILL)
        mpc.proc.wait(timeout=10)
        op.start_plant()      # resume
        op.wait_for(lambda: op.t_ns >= 120 * S, 60.0, "tick 120")
        r_auto = op.set("supervisor", "op", mode="AUTO")
        op.finish(la)
    finally:
        op.close()
        la.stop()
    assert not r_auto.successful and "mpc_controller is lost" in r_auto.reason
    cmds = _answers(bag, tmp_path)
    stamps = [c[0] for c in cmds]
    assert len(stamps) == len(set(stamps)) and stamps == sorted(stamps), "a tick with two commands"
    who = [c[1] for c in cmds]
    i_switch = who.index("pid_controller")
    k_switch = stamps[i_switch] // S
    # every tick had its command applied (the plant held none: below); the bag may lack the last
    # commands of the SIGKILLed MPC that the recorder had not yet received (a killed writer takes
    # its unacknowledged samples with it): only those, the MPC's last ones right before the switch
    # (as many as the recorder lagged behind at the kill: 7 once on a loaded host)
    missing = sorted(set(range(n)) - {t // S for t in stamps})
    assert missing == list(range(k_switch - len(missing), k_switch)), (str(missing), k_switch)
    assert k_switch == 50 and set(who[:i_switch]) == {"mpc_controller"} and set(who[i_switch:]) == {"pid_controller"}
    plant = json.loads((tmp_path / "plant_sim.json").read_text())
    assert plant["faults"]["held_ticks"] == 0 and plant["faults"]["safe_valve_ticks"] == 0
    assert plant["missed"] == {"valve_command": 0, "forward_power": 0}
    sup = json.loads((tmp_path / "supervisor.json").read_text())
    assert sup["fallbacks"] == 1 and sup["mode"] == "BACKUP"
    st = [s for s in _statuses(bag, "rfgun/supervisor") if s[3]["mode"] == "BACKUP"]
    # the alarm, stamped with the tick the PID took over
    assert st and st[0][0] == k_switch * S and st[0][1] == 1
    assert "mpc_controller is lost" in st[0][3]["fallback_reason"]
    assert st[0][3]["active_controller"] == "pid_controller"
    assert _modes(bag) == ["AUTO", "BACKUP"]
    act = _by_stamp(bag, topics.ACTUATORS, topics.VALVE_JOINT)
    valve = [c[2] for c in cmds]
    assert abs(valve[i_switch] - act[k_switch * S]) < 5e-3    # bumpless: the PID starts at the applied valve


def test_mpc_failing_solves_fall_back_and_are_reported(tmp_path, ros_env):
    """Injected solver time-outs from t = 60 s (every solve fails, the MPC holds its shifted plan):
    after fallback_fail_ticks = 5 failed solves in a row the supervisor switches to BACKUP (the
    failures are seen on /diagnostics, so within two ticks of the fifth); the fallback is in the
    audit that ``rfgun report`` lists; every tick has exactly one command."""
    from rfgun_ros.report import operator_audit
    n = 150
    scn = _scenario(tmp_path, n, "fail")
    la, bag = _graph(tmp_path, ros_env, scn, "AUTO", mpc_extra={"solver_faults": "60:150"})
    op = Operator(ros_env)
    try:
        op.ready(la)
        op.start_plant()
        op.finish(la)
    finally:
        op.close()
        la.stop()
    cmds = _answers(bag, tmp_path)
    assert [c[0] for c in cmds] == [k * S for k in range(n)]
    who = [c[1] for c in cmds]
    k_switch = who.index("pid_controller")
    assert 65 <= k_switch <= 67, k_switch          # failures at 60..64; seen on /diagnostics
    assert set(who[k_switch:]) == {"pid_controller"}
    assert _modes(bag) == ["AUTO", "BACKUP"]
    audit = operator_audit(bag)
    assert [(a["requested_by"], a["value"]) for a in audit] == [("supervisor", "BACKUP")]
    # (judged at the next tick's /clock: the failure of that tick may already be in)
    assert re.search(r"mpc_controller failed its last [56] solves", audit[0]["reason"]), audit[0]["reason"]
    sup = json.loads((tmp_path / "supervisor.json").read_text())
    assert sup["fallbacks"] == 1
