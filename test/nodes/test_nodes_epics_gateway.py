"""epics_gateway against independent Channel Access clients (issue #13, item 3).

The gateway runs as its own process (rfgun_ros.launcher, as ``rfgun sim`` starts it) with the
graph or with a stand-in supervisor; the clients are pyepics (the EPICS C library libca, in processes
of their own: test/nodes/epics_client.py, one for the gets and puts of a test, one per monitor) and
caproto's command-line tools (caproto-get, caproto-put). CA traffic stays on
127.0.0.1: EPICS_CA_ADDR_LIST=127.0.0.1, EPICS_CA_AUTO_ADDR_LIST=NO,
EPICS_CAS_INTF_ADDR_LIST=127.0.0.1, and a server/repeater port pair free at the start of each
test (random search), so concurrent runs never share a port. A CA repeater of the test's own
(caproto's, bound to 127.0.0.1) runs on the repeater port and is stopped by its pid.

The running-gun test includes the real supervisor (#12): a +20 mK set point request is accepted,
ramped into the published set point at the supervisor's rate and followed by the gun's true T_g;
one out of its bounds is refused with its reason, and its audit names the CA client. The put details (atomic call, mode enum, read-only PVs, no
supervisor) are tested against a stand-in ``supervisor`` node in this file that implements only
the CONTRACT.md parameters, so the gateway's side is checked independently of the supervisor's.
"""
from __future__ import annotations

import json
import math
import os
import pwd
import random
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from rfgun_ros import topics
from rfgun_ros.bridge.signal_map import load_signal_map
from rfgun_ros.launcher import Launcher, write_params
from rfgun_ros.resources import config_path

from plant_log import drop_resent_repeats, resend_count, resent_ticks   # (test/plant_log.py)

pytestmark = pytest.mark.integration

CLIENT = Path(__file__).with_name("epics_client.py")
BIN = Path(sys.executable).parent
UDF, READ_STATUS, HIHI_STATUS, TIMEOUT_STATUS = 17, 1, 3, 10   # EPICS alarm status codes
ECA_PUTFAIL = 160   # CA status of a failed put (DEFMSG(CA_K_WARNING, 20)), as libca reports it
# The functional tests run the gateway at the loop's priority: on a host loaded by concurrent test
# runs a niced gateway (the shipped nice 10) can be starved past the launcher's stop time; what the
# priority buys is measured in bench/bench_epics.py, lower_priority in test/bridge/test_bridge_pacing.py.
GATEWAY_NICE = 0


# ---- CA environment ---------------------------------------------------------------------------------
def free_port_pair(rng: random.Random | None = None) -> int:
    """A port p with UDP p, TCP p and UDP p+1 free on 127.0.0.1 (server port, repeater port)."""
    rng = rng or random.Random(os.getpid() * 1_000_003 + time.monotonic_ns())
    for _ in range(500):
        p = rng.randrange(20000, 60000)
        socks = []
        try:
            for kind, port in ((socket.SOCK_DGRAM, p), (socket.SOCK_STREAM, p), (socket.SOCK_DGRAM, p + 1)):
                s = socket.socket(socket.AF_INET, kind)
                socks.append(s)
                s.bind(("127.0.0.1", port))
            return p
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free port pair on 127.0.0.1")


def ca_environment(base: dict, port: int) -> dict:
    env = dict(base)
    env.update(EPICS_CA_ADDR_LIST="127.0.0.1", EPICS_CA_AUTO_ADDR_LIST="NO", EPICS_CAS_INTF_ADDR_LIST="127.0.0.1",
               EPICS_CA_SERVER_PORT=str(port), EPICS_CA_REPEATER_PORT=str(port + 1),
               EPICS_CAS_SERVER_PORT=str(port), EPICS_CAS_BEACON_PORT=str(port + 1),
               EPICS_CAS_AUTO_BEACON_ADDR_LIST="NO", EPICS_CAS_BEACON_ADDR_LIST="127.0.0.1")
    return env


@pytest.fixture
def ca(ros_env, tmp_path):
    """(environment with the test's CA ports, port); a CA repeater on 127.0.0.1 for the test."""
    port = free_port_pair()
    env = ca_environment(ros_env, port)
    log = open(tmp_path / "repeater.log", "wb")
    rep = subprocess.Popen([sys.executable, "-c", "from caproto.sync.repeater import run; run(host='127.0.0.1')"],
                           env=env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    log.close()
    try:
        yield env, port
    finally:
        rep.terminate()
        try:
            rep.wait(timeout=5)
        except subprocess.TimeoutExpired:
            rep.kill()
            rep.wait(timeout=5)


class Monitor:
    """The pyepics client monitoring PVs in the background (its own process), for at most
    ``seconds``: :meth:`result` ends it earlier (closes its stdin)."""

    def __init__(self, env, seconds: float, names):
        self.proc = subprocess.Popen([sys.executable, str(CLIENT), "watch", str(seconds), *names], env=env,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True)
        line = self.proc.stdout.readline()     # bounded: the client exits after CONNECT_S if not connected
        assert line.strip() == "READY", line + self.proc.stderr.read()

    def result(self, timeout_s: float) -> dict:
        out, err = self.proc.communicate(input="", timeout=timeout_s)
        assert self.proc.returncode == 0, err
        return json.loads(out.strip().splitlines()[-1])["events"]


class CaClient:
    """One pyepics process (epics_client.py serve) for a whole test: requests over its stdin,
    answers on its stdout, each wait bounded."""

    def __init__(self, env, timeout_s: float = 60.0):
        self.timeout_s = timeout_s
        self.proc = subprocess.Popen([sys.executable, str(CLIENT), "serve"], env=env, stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert self._line() == "READY"

    def _line(self) -> str:
        import select
        ready, _, _ = select.select([self.proc.stdout], [], [], self.timeout_s)
        assert ready, f"no answer from the CA client within {self.timeout_s} s"
        line = self.proc.stdout.readline()
        assert line, self.proc.stderr.read()
        return line.strip()

    def _ask(self, req: dict):
        self.proc.stdin.write(json.dumps(req) + "\n")
        self.proc.stdin.flush()
        out = json.loads(self._line())
        assert out["ok"], out
        return out["result"]

    def get(self, *names) -> dict:
        return self._ask({"op": "get", "names": list(names)})

    def value(self, name: str):
        return self.get(name)[name]["value"]

    def put(self, name: str, value) -> dict:
        return self._ask({"op": "put", "name": name, "value": value})

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.stdin.close()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)


def caproto_cli(env, tool: str, *args) -> str:
    out = subprocess.run([str(BIN / tool), *args], env=env, capture_output=True, text=True, timeout=60)
    return out.stdout + out.stderr


def wait_for(cond, timeout_s: float, what: str, step_s: float = 0.2, launcher: Launcher | None = None):
    """Poll ``cond`` until true; on time-out fail, with what the graph's nodes were doing
    (``launcher``: their stacks and log tails)."""
    end = time.monotonic() + timeout_s
    while True:
        v = cond()
        if v:
            return v
        if time.monotonic() >= end:
            detail = f"\n{launcher.diagnose()}" if launcher is not None else ""
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}{detail}")
        time.sleep(step_s)


# ---- ROS helpers ------------------------------------------------------------------------------------
class RosSide:
    """The test's rclpy context in the test's domain: a probe and, optionally, the stand-in
    supervisor; spun by a background thread."""

    def __init__(self, ros_env):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        self.rclpy = rclpy
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=int(ros_env["ROS_DOMAIN_ID"]))
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.probe = rclpy.create_node("epics_probe", context=self.ctx)
        self.ex.add_node(self.probe)
        self.t_g: list[tuple[int, float]] = []     # (stamp ns, value) of /rfgun/sensors/t_g
        self.truth: list[tuple[int, float]] = []   # of /rfgun/truth/t_g
        self.setpoint: list[tuple[int, float]] = []    # of /rfgun/setpoint
        from sensor_msgs.msg import Temperature
        for topic, store in ((topics.SENSOR_TOPICS["t_g"], self.t_g), (topics.TRUTH_T_G, self.truth),
                             (topics.SETPOINT, self.setpoint)):
            self.probe.create_subscription(Temperature, topic, lambda m, s=store: self._on_temperature(s, m),
                                           topics.topic_qos(topic))
        self.stop = threading.Event()
        self.lock = threading.Lock()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _on_temperature(self, store, msg) -> None:
        with self.lock:
            store.append((topics.stamp_to_ns(msg.header.stamp), msg.temperature))

    def _spin(self) -> None:
        while not self.stop.is_set() and self.rclpy.ok(context=self.ctx):
            self.ex.spin_once(timeout_sec=0.05)

    def add(self, node) -> None:
        self.ex.add_node(node)

    def subscribers(self, topic: str) -> set[str]:
        return {i.node_name for i in self.probe.get_subscriptions_info_by_topic(topic)}

    def start_plant(self) -> None:
        from std_srvs.srv import Trigger
        cli = self.probe.create_client(Trigger, "/plant_sim/start")
        assert cli.wait_for_service(timeout_sec=30.0), "/plant_sim/start not available"
        fut = cli.call_async(Trigger.Request())
        wait_for(fut.done, 10.0, "/plant_sim/start", 0.05)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5.0)
        self.ex.shutdown()
        for n in list(self.ex.get_nodes()):
            n.destroy_node()
        self.rclpy.shutdown(context=self.ctx)


def make_standin_supervisor(ctx):
    """A node named ``supervisor`` with only the CONTRACT.md parameters: ``setpoint_degC``
    (bounds ``setpoint_min_degC``/``setpoint_max_degC``), ``mode`` (AUTO|BACKUP|MANUAL|HOLD),
    ``requested_by``, ``manual_valve``/``manual_heater`` (not checked here). A refused request
    names value, unit and bound. ``calls``: every
    parameter batch it was asked to apply, {name: value}, with the answer."""
    from rcl_interfaces.msg import SetParametersResult
    from rclpy.node import Node

    class StandInSupervisor(Node):
        def __init__(self):
            super().__init__("supervisor", context=ctx)
            self.declare_parameter("setpoint_degC", 61.35)
            self.declare_parameter("setpoint_min_degC", 58.0)
            self.declare_parameter("setpoint_max_degC", 65.0)
            self.declare_parameter("mode", "AUTO")
            self.declare_parameter("requested_by", "ros2-param")
            self.declare_parameter("manual_valve", 0.44)
            self.declare_parameter("manual_heater", 0.0)
            self.calls: list[tuple[dict, bool, str]] = []
            self.add_on_set_parameters_callback(self._on_set)

        def _on_set(self, params):
            batch = {p.name: p.value for p in params}
            lo, hi = self.get_parameter("setpoint_min_degC").value, self.get_parameter("setpoint_max_degC").value
            reason = ""
            sp = batch.get("setpoint_degC")
            if sp is not None and not lo <= sp <= hi:
                reason = (f"setpoint_degC = {sp:g} degC outside [{lo:g}, {hi:g}] degC "
                          "(setpoint_min_degC/setpoint_max_degC)")
            mode = batch.get("mode")
            if mode is not None and mode not in ("AUTO", "BACKUP", "MANUAL", "HOLD"):
                reason = f"mode = {mode!r}: expected AUTO, BACKUP, MANUAL or HOLD"
            self.calls.append((batch, not reason, reason))
            return SetParametersResult(successful=not reason, reason=reason)

    return StandInSupervisor()


def unthrottled_map(tmp_path) -> Path:
    """The shipped PV map with every rate limit off (each message is posted), as a test file."""
    doc = yaml.safe_load(config_path("epics_pvs.yaml").read_text(encoding="utf-8"))
    doc["defaults"]["max_rate_hz"] = 0.0
    for pv in doc["pvs"]:
        pv.pop("max_rate_hz", None)
    p = tmp_path / "epics_pvs.yaml"
    p.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return p


def _scenario(tmp_path: Path, duration_s: int) -> Path:
    doc = {"format": "rfgun_ros/scenario/1", "name": "epics", "duration_s": duration_s, "control_period_s": 1.0,
           "seed": 5, "llrf_model": "amplitude_loop", "sensor_noise_std_K": 0.001,
           "cold_water_degC": [{"type": "constant", "value": 40.0}]}
    p = tmp_path / "epics.yaml"
    p.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return p


def _collapse(values):
    """Consecutive equal values (NaN equal to NaN) as one: what a deadband-0 monitor posts."""
    out = []
    for v in values:
        if out and (out[-1] == v or (isinstance(v, float) and math.isnan(v) and isinstance(out[-1], float)
                                      and math.isnan(out[-1]))):
            continue
        out.append(v)
    return out


def _nan_as_text(values):
    return ["nan" if isinstance(v, float) and math.isnan(v) else v for v in values]


# ---- the gun through CA -----------------------------------------------------------------------------
DURATION_S = 80
SP_STEP_K = 0.020        # the operator's request over CA: +20 mK ...
SP_RATE_K_PER_S = 1e-3   # ... ramped by the supervisor at its setpoint_rate_K_per_s (1 mK per plant s)
RAMP_S = round(SP_STEP_K / SP_RATE_K_PER_S)      # 20 plant s
SETTLED = (45, 60)       # plant s: 2.25 ramp durations after the request, before the T_g fault
T1_FAULT = (10, 18)      # plant s: t_1 reads 500 degC (a "range" fault) -> HIHI/MAJOR
TG_FAULT = (60, 70)      # plant s: t_g reads NaN -> INVALID; the PID's sensor check goes WARN after 3 s


def test_gateway_serves_the_running_gun(tmp_path, ros_env, ca):
    """The supervised graph (plant, LLRF, PID, the real supervisor) in real time at 5 ticks per
    wall s, with the gateway: pyepics reads every PV with the map's metadata, monitors T_g at
    the tick rate (every tick, in order), sees the alarm severities follow injected sensor faults;
    a set point request of +20 mK put over CA before tick 0 is ramped by the supervisor at exactly
    its rate (closed form, every tick) and the gun's true T_g follows it; one out of bounds is a
    put error with the supervisor's reason; caproto-get agrees."""
    env, port = ca
    scn = _scenario(tmp_path, DURATION_S)
    pv_file = unthrottled_map(tmp_path)
    smap = load_signal_map(pv_file)
    stats = tmp_path / "gateway.json"
    sup_stats = tmp_path / "supervisor.json"
    params = {
        "llrf_emulator": {"scenario": str(scn), "use_sim_time": True},
        "pid_controller": {"use_sim_time": True, "sensor_wait_s": 0.1},
        # the real supervisor (#12): publishes the set point, takes the operator requests
        "supervisor": {"scenario": str(scn), "use_sim_time": True, "manage_controllers": False,
                       "setpoint_rate_K_per_s": SP_RATE_K_PER_S, "stats_file": str(sup_stats)},
        # real time at 5x: 5 ticks per wall s, each answered well within its 0.2 s
        "plant_sim": {"scenario": str(scn), "autostart": False, "mode": "realtime", "rate_factor": 5.0,
                      "controller_node": "pid_controller", "linger_s": 2.0,
                      "sensor_faults": f"t_1:range:{T1_FAULT[0]}:{T1_FAULT[1]};t_g:nan:{TG_FAULT[0]}:{TG_FAULT[1]}"},
        "epics_gateway": {"server_port": port, "interfaces": "127.0.0.1", "pv_file": str(pv_file),
                          "use_sim_time": True, "stats_file": str(stats), "nice": GATEWAY_NICE},
    }
    pf = tmp_path / "params.yaml"
    write_params(pf, params)
    la = Launcher(tmp_path, env, pf)
    ros = None
    mon = None
    cli = None
    try:
        la.start("epics_gateway", "rfgun_ros.nodes.epics_gateway")
        la.start("llrf_emulator", "rfgun_ros.nodes.llrf_emulator")
        la.start("pid_controller", "rfgun_ros.nodes.pid_controller")
        la.start("supervisor", "rfgun_ros.nodes.supervisor")
        la.start("plant_sim", "rfgun_ros.nodes.plant_sim")
        ros = RosSide(env)
        need = {topics.SENSOR_TOPICS["t_g"]: {"epics_gateway", "pid_controller", "epics_probe"},
                topics.SENSOR_TOPICS["t_1"]: {"epics_gateway"},
                topics.TRUTH_T_G: {"llrf_emulator", "epics_gateway", "epics_probe"},
                topics.FORWARD_POWER: {"plant_sim", "epics_gateway"}, topics.ACTUATORS: {"pid_controller"},
                topics.CLOCK: {"supervisor"}, topics.SETPOINT: {"pid_controller", "epics_gateway", "epics_probe"}}
        wait_for(lambda: all(n <= ros.subscribers(t) for t, n in need.items()) and not la.dead(), 60.0,
                 "graph discovery", launcher=la)
        cli = CaClient(env)
        # the gateway has read the supervisor's parameters: its interface is there
        wait_for(lambda: cli.value("RFGUN:SP:REQ") == 61.35, 30.0, "SP:REQ = the supervisor's set point")
        # operator requests to the real supervisor before tick 0: +20 mK, then one out of its bounds
        put_ok = cli.put("RFGUN:SP:REQ", 61.35 + SP_STEP_K)
        put_bad = cli.put("RFGUN:SP:REQ", 80.0)
        last_bad = cli.value("RFGUN:GW:LAST_REQUEST")
        watched = ["RFGUN:T_G", "RFGUN:TICK:TIME", "RFGUN:T_1", "RFGUN:PID:SENSORS", "RFGUN:SP"]
        mon = Monitor(env, DURATION_S / 5.0 + 12.0, watched)
        ros.start_plant()
        # every PV of the map, read while the gun runs (a fresh read, not a monitor)
        wait_for(lambda: len(ros.t_g) >= 5, 30.0, "first ticks", launcher=la)
        got = cli.get(*[p.name for p in smap.pvs])
        cli_get = caproto_cli(env, "caproto-get", "RFGUN:T_G", "RFGUN:VALVE:RBV", "RFGUN:LLRF:PFOR")
        plant = next(p for p in la.procs if p.name == "plant_sim")
        wait_for(lambda: plant.proc.poll() is not None, DURATION_S / 5.0 + 60.0, "the end of the scenario")
        assert plant.proc.returncode == 0, la.tail(plant)
        events = mon.result(timeout_s=60.0)
    finally:
        if mon is not None and mon.proc.poll() is None:
            mon.proc.kill()
            mon.proc.wait(5)
        if cli is not None:
            cli.close()
        if ros is not None:
            ros.close()
        la.stop()
    failed = [(p.name, p.proc.returncode) for p in la.procs if p.proc.returncode not in (0, -2, None)]
    assert not failed, f"{failed}\n" + "\n".join(la.tail(p) for p in la.procs)

    # ---- every PV read, with the map's units, precision and limits -------------------------------
    assert set(got) == {p.name for p in smap.pvs}
    for spec in smap.pvs:
        g = got[spec.name]
        assert g["read_access"] is True
        assert g["write_access"] is spec.writable, spec.name
        if spec.type == "float":
            assert g["units"] == spec.egu and g["precision"] == spec.precision, spec.name
            for key, lim in (("upper_alarm_limit", spec.limits.hihi), ("lower_alarm_limit", spec.limits.lolo),
                             ("upper_warning_limit", spec.limits.hi), ("lower_warning_limit", spec.limits.lo)):
                if lim is not None:
                    assert g[key] == lim, (spec.name, key)
        if spec.type == "enum":
            assert g["enum_strs"] == list(spec.choices), spec.name
    # sources that publish in this graph have a value; those that do not (the MPC) are
    # INVALID/UDF, as never updated
    live = {"RFGUN:T_G", "RFGUN:T_CW", "RFGUN:T_4", "RFGUN:VALVE:RBV", "RFGUN:VALVE:CMD", "RFGUN:LLRF:PFOR",
            "RFGUN:LLRF:PCAV", "RFGUN:T_G:TRUE", "RFGUN:HEATER:RBV", "RFGUN:TICK:TIME", "RFGUN:SP",
            "RFGUN:LLRF:DETUNE", "RFGUN:LLRF:RF_STATE", "RFGUN:MODE", "RFGUN:SP:REQ"}
    for name in live:
        assert got[name]["severity"] != 3 and got[name]["status"] != UDF, (name, got[name])
    assert got["RFGUN:VALVE:RBV"]["value"] > 0 and got["RFGUN:LLRF:PFOR"]["value"] > 1e3
    assert abs(got["RFGUN:T_G:TRUE"]["value"] - 61.35) < 0.05   # K: regulated at the nominal set point
    assert got["RFGUN:MODE"]["value"] == "AUTO" and got["RFGUN:LLRF:RF_STATE"]["value"] == "on"
    for name in ("RFGUN:MPC:HEALTH", "RFGUN:MPC:SOLVE_MS"):     # no MPC in this graph: never updated
        assert (got[name]["severity"], got[name]["status"]) == (3, UDF), name
    # the second client agrees (caproto's own command-line tool)
    assert "RFGUN:T_G" in cli_get and "RFGUN:LLRF:PFOR" in cli_get and "ErrorResponse" not in cli_get

    # ---- T_g monitored at the tick rate: every tick, in order -------------------------------------
    # a tick the plant re-sent (its answer late on a loaded host) is published twice, back to back
    resent = resent_ticks(tmp_path)
    ticks = drop_resent_repeats([t for t, _v in ros.t_g], resent)
    assert ticks == [k * 1_000_000_000 for k in range(DURATION_S)], ticks[:5]   # the probe saw every tick once
    tick_ev = [e for e in events["RFGUN:TICK:TIME"] if e[2] != UDF]
    assert drop_resent_repeats([round(e[0] * 1e9) for e in tick_ev], resent) == ticks
    tg_ev = [e for e in events["RFGUN:T_G"] if e[2] != UDF]
    # after the last tick the T_g PV goes stale (stale_s 5 wall s): INVALID/TIMEOUT, as the last post
    timeout = [i for i, e in enumerate(tg_ev) if e[2] == TIMEOUT_STATUS]
    assert timeout in ([], [len(tg_ev) - 1]) and all(tg_ev[i][1] == 3 for i in timeout)
    tg_ev = [e for e in tg_ev if e[2] != TIMEOUT_STATUS]
    assert _nan_as_text(_collapse([e[0] for e in tg_ev])) == _nan_as_text(_collapse([v for _t, v in ros.t_g]))
    # ---- alarm severities follow the injected sensor faults -----------------------------------------
    tg_sev = [(math.isnan(e[0]), e[1], e[2]) for e in tg_ev]
    n_nan = sum(1 for t, v in ros.t_g if math.isnan(v))
    assert n_nan == TG_FAULT[1] - TG_FAULT[0]
    assert tg_sev.count((True, 3, READ_STATUS)) == 1       # NaN ticks: one INVALID/READ post
    assert all(sev == 0 for nan, sev, _st in tg_sev if not nan)
    t1 = [(e[0], e[1], e[2]) for e in events["RFGUN:T_1"] if e[2] not in (UDF, TIMEOUT_STATUS)]
    i500 = [i for i, e in enumerate(t1) if e[0] == 500.0]
    assert len(i500) == 1 and t1[i500[0]][1:] == (2, HIHI_STATUS)      # one MAJOR/HIHI post
    assert 0 < i500[0] < len(t1) - 1 and all(e[1] == 0 for i, e in enumerate(t1) if i != i500[0])
    pid = [(e[0], e[1]) for e in events["RFGUN:PID:SENSORS"] if e[2] != UDF]
    assert _collapse(pid) == [(0, 0), (1, 1), (0, 0)]     # OK -> WARN (MINOR) -> OK

    # ---- the set point request over CA: accepted, ramped, followed; the other refused with its reason
    who = f"epics:{pwd.getpwuid(os.getuid()).pw_name}@{socket.gethostname()}"
    assert put_ok["normal"], put_ok
    assert put_bad["sent"] and put_bad["status"] == ECA_PUTFAIL, put_bad
    assert last_bad.startswith(f"refused RFGUN:SP:REQ = 80.0 from {who}: ") and "setpoint_max_degC" in last_bad
    # the published set point in closed form: 61.35 degC + rate * t_k up to the target (reached
    # after RAMP_S), one per tick; the SP PV posted each of its values once, in order
    sp = dict(ros.setpoint)
    assert sorted(sp) == ticks
    expect = [min(61.35 + SP_RATE_K_PER_S * k, 61.35 + SP_STEP_K) for k in range(DURATION_S)]
    np.testing.assert_allclose([sp[t] for t in ticks], expect, rtol=0, atol=1e-9)
    assert _collapse([e[0] for e in events["RFGUN:SP"] if e[2] not in (UDF, TIMEOUT_STATUS)]) == \
        _collapse([sp[t] for t in ticks]), f"RFGUN:SP events (value, severity, status, t, stamp): {events['RFGUN:SP'][:8]}"
    # the gun follows: by the end of the ramp the true T_g has made more than half the step, and
    # from 2.25 ramp durations on its mean is within 10 % of the step of the new set point and no
    # reading is off by more than a quarter of the step (1 mK sensor noise drives the PID)
    truth = dict(ros.truth)
    assert sorted(truth) == ticks
    assert truth[ticks[RAMP_S]] - 61.35 > SP_STEP_K / 2
    settled = np.array([truth[ticks[k]] for k in range(*SETTLED)]) - (61.35 + SP_STEP_K)
    assert abs(np.mean(settled)) < 0.1 * SP_STEP_K, settled
    assert np.max(np.abs(settled)) < 0.25 * SP_STEP_K, settled
    audit = json.loads(sup_stats.read_text())["audit"]
    mine = [(r[1], r[2], r[4]) for r in audit if r[1] == who]
    assert mine == [(who, "setpoint_degC", True), (who, "setpoint_degC", False)]
    # ---- the gateway counted what it posted ---------------------------------------------------------
    st = json.loads(stats.read_text())
    # every tick taken once, a re-sent one once more (if its first copy reached the gateway: the
    # re-send is for a reader that missed it); a repeated value is not posted again
    assert DURATION_S <= st["messages"][topics.SENSOR_TOPICS["t_g"]] <= DURATION_S + resend_count(tmp_path)
    assert st["filters"]["RFGUN:TICK:TIME"]["posted"] == DURATION_S


# ---- puts ----------------------------------------------------------------------------------------------
def test_puts_go_through_the_supervisor_and_only_to_writable_pvs(tmp_path, ros_env, ca):
    env, port = ca
    stats = tmp_path / "gateway.json"
    # interfaces not given: the gateway takes EPICS_CAS_INTF_ADDR_LIST (127.0.0.1) of the environment
    write_params(tmp_path / "params.yaml", {"epics_gateway": {"server_port": port, "request_timeout_s": 10.0,
                                                              "stats_file": str(stats), "nice": GATEWAY_NICE}})
    la = Launcher(tmp_path, env, tmp_path / "params.yaml")
    ros = None
    cli = None
    who = f"epics:{pwd.getpwuid(os.getuid()).pw_name}@{socket.gethostname()}"   # as libca announces them
    try:
        la.start("epics_gateway", "rfgun_ros.nodes.epics_gateway")
        ros = RosSide(env)
        wait_for(lambda: "epics_gateway" in ros.subscribers("/parameter_events"), 60.0, "gateway")
        gw = next(p for p in la.procs if p.name == "epics_gateway")
        wait_for(lambda: f"on 127.0.0.1 port {port} (TCP {port}), beacons to 127.0.0.1:{port + 1}" in la.tail(gw, 50),
                 10.0, "the gateway's start line")
        cli = CaClient(env)
        # no supervisor yet: the request is refused, with the reason
        r = cli.put("RFGUN:SP:REQ", 62.0)
        assert r["sent"] and r["status"] == ECA_PUTFAIL
        last = cli.value("RFGUN:GW:LAST_REQUEST")
        assert "/supervisor is not available" in last

        sup = make_standin_supervisor(ros.ctx)
        ros.add(sup)
        # the gateway reads the supervisor's parameters once it is there
        wait_for(lambda: cli.value("RFGUN:SP:REQ") == 61.35, 30.0,
                 "SP:REQ = the supervisor's set point")
        # in bounds: accepted, in one atomic call that names the client
        r = cli.put("RFGUN:SP:REQ", 62.5)
        assert r["status"] == 1 and r["normal"], r
        assert sup.calls[-1] == ({"requested_by": who, "setpoint_degC": 62.5}, True, "")
        assert sup.get_parameter("setpoint_degC").value == 62.5
        assert sup.get_parameter("requested_by").value == who
        got = cli.get("RFGUN:SP:REQ", "RFGUN:GW:LAST_REQUEST")
        assert got["RFGUN:SP:REQ"]["value"] == 62.5 and got["RFGUN:SP:REQ"]["severity"] == 0
        assert cli.value("RFGUN:VALVE:MANUAL") == 0.44   # read back
        assert got["RFGUN:GW:LAST_REQUEST"]["value"] == f"accepted RFGUN:SP:REQ = 62.5 from {who}"
        # out of bounds: the supervisor refuses; a put error, the reason on GW:LAST_REQUEST
        n_calls = len(sup.calls)
        r = cli.put("RFGUN:SP:REQ", 80.0)
        assert r["sent"] and r["status"] == ECA_PUTFAIL, r
        reason = "setpoint_degC = 80 degC outside [58, 65] degC (setpoint_min_degC/setpoint_max_degC)"
        assert sup.calls[n_calls:] == [({"requested_by": who, "setpoint_degC": 80.0}, False, reason)]
        assert sup.get_parameter("setpoint_degC").value == 62.5
        got = cli.get("RFGUN:SP:REQ", "RFGUN:GW:LAST_REQUEST")
        assert got["RFGUN:GW:LAST_REQUEST"]["value"] == f"refused RFGUN:SP:REQ = 80.0 from {who}: {reason}"
        # the PV shows the supervisor's value (a parameter event repaired late may hold it back on
        # an older one for a moment, never for good: the gateway applies only the newest event)
        wait_for(lambda: cli.value("RFGUN:SP:REQ") == 62.5, 10.0, "SP:REQ = the supervisor's 62.5")
        assert cli.get("RFGUN:SP:REQ")["RFGUN:SP:REQ"]["severity"] == 0   # no WRITE alarm
        # caproto's client: the put error carries the reason itself
        out = caproto_cli(env, "caproto-put", "RFGUN:SP:REQ", "70")
        assert "ECA_PUTFAIL" in out and "setpoint_degC = 70 degC outside [58, 65] degC" in out, out
        # the mode request: an enum of the supervisor's modes
        r = cli.put("RFGUN:MODE:REQ", 3)
        assert r["normal"], r
        assert sup.get_parameter("mode").value == "HOLD"
        wait_for(lambda: cli.value("RFGUN:MODE:REQ") == "HOLD", 10.0,
                 "MODE:REQ readback")
        # a change made with ROS tools shows on the PV (parameter events)
        from rclpy.parameter import Parameter
        sup.set_parameters([Parameter("setpoint_degC", value=63.0)])
        wait_for(lambda: cli.value("RFGUN:SP:REQ") == 63.0, 10.0,
                 "SP:REQ follows ros2 param set")
        # every other PV is read-only: libca refuses (no write access), the server refuses too
        r = cli.put("RFGUN:T_G", 3.0)
        assert not r["sent"] and r["message"] == "Write access denied"
        out = caproto_cli(env, "caproto-put", "RFGUN:VALVE:CMD", "1.0")
        assert "ECA_PUTFAIL" in out and "RFGUN:VALVE:CMD is read-only" in out, out
        assert len(sup.calls) == n_calls + 4      # 80 degC, 70 degC, HOLD, 63 degC: nothing else reached it
    finally:
        if cli is not None:
            cli.close()
        if ros is not None:
            ros.close()
        la.stop()
    st = json.loads(stats.read_text())
    assert st["counts"]["requests_accepted"] == 2 and st["counts"]["requests_refused"] == 3
    assert st["counts"]["refused_read_only"] == 1
    assert [ok for ok, _t in st["outcomes"]] == [False, True, False, False, True]


# ---- start-up validation ----------------------------------------------------------------------------------
BAD_CONFIGURATIONS = [
    (["-p", "interfaces:=0.0.0.0"], ["interfaces", "0.0.0.0", "every interface"]),
    (["-p", "interfaces:=10.255.254.253"], ["interfaces", "10.255.254.253", "not an address of this host"]),
    (["-p", "server_port:=70000"], ["server_port", "70000", "1..65535"]),
    (["-p", "pv_file:=/nonexistent/pvs.yaml"], ["/nonexistent/pvs.yaml", "cannot read"]),
    (["-p", "nice:=-5"], ["nice", "-5", "0..19"]),
]


def test_bad_configuration_is_one_line_and_exit_2(ros_env, tmp_path):
    """Each mistake (the gateway started once per case, all at the same time) is one line naming
    the parameter and the value, no traceback, exit code 2; a PV map with a wrong limit names the PV."""
    doc = yaml.safe_load(config_path("epics_pvs.yaml").read_text(encoding="utf-8"))
    doc["pvs"][0]["limits"]["hi"] = 99.0
    bad = tmp_path / "pvs.yaml"
    bad.write_text(yaml.safe_dump(doc), encoding="utf-8")
    cases = [*BAD_CONFIGURATIONS,
             (["-p", f"pv_file:={bad}"], [f"error: PV map {bad}: PV RFGUN:T_G: limits.hi = 99 > limits.hihi = 77"])]
    procs = [subprocess.Popen([sys.executable, "-m", "rfgun_ros.nodes.epics_gateway", "--ros-args", *extra],
                              env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for extra, _words in cases]
    try:
        outs = [p.communicate(timeout=120) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(5)
    for p, (out, err), (extra, words) in zip(procs, outs, cases):
        assert p.returncode == 2, (extra, out + err)
        text = (out + err).strip()
        assert text.startswith("error: ") and "Traceback" not in text and len(text.splitlines()) == 1, text
        for w in words:
            assert w in text, text


# ---- a stalled client ---------------------------------------------------------------------------------
def _tcp_queues(port: int) -> list[int]:
    """tx_queue + rx_queue (bytes) of every established loopback TCP connection to or from
    ``port`` (/proc/net/tcp)."""
    out = []
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        f = line.split()
        local, remote, state, queues = f[1], f[2], f[3], f[4]
        if state == "01" and port in (int(local.split(":")[1], 16), int(remote.split(":")[1], 16)):
            tx, rx = (int(x, 16) for x in queues.split(":"))
            out.append(tx + rx)
    return out


CHUNK = 500


def test_a_stalled_client_holds_up_neither_the_gateway_nor_other_clients(tmp_path, ros_env, ca):
    """A CA client that stops reading (its callback thread blocks for good) while the gateway
    gets N messages in chunks of CHUNK at 500 per wall s (5x the lockstep tick rate), each chunk
    sent once the gateway posted the last one (a fresh read; a burst longer than the KEEP_LAST
    history of a reader starved of CPU by a loaded host would lose messages in DDS, not in the
    gateway), every PV unthrottled: the gateway's ROS side still takes every message, another
    client still gets the updates in order up to the last one, and the stalled connection has
    data queued (so it really stalled)."""
    env, port = ca
    n = 1500
    stats = tmp_path / "gateway.json"
    write_params(tmp_path / "params.yaml", {"epics_gateway": {
        "server_port": port, "interfaces": "127.0.0.1", "pv_file": str(unthrottled_map(tmp_path)),
        "stats_file": str(stats), "nice": GATEWAY_NICE}})
    la = Launcher(tmp_path, env, tmp_path / "params.yaml")
    ros = None
    stall = None
    try:
        la.start("epics_gateway", "rfgun_ros.nodes.epics_gateway")
        ros = RosSide(env)
        wait_for(lambda: "epics_gateway" in ros.subscribers(topics.SENSOR_TOPICS["t_g"]), 60.0, "gateway")
        from sensor_msgs.msg import Temperature
        pub = ros.probe.create_publisher(Temperature, topics.SENSOR_TOPICS["t_g"],
                                         topics.topic_qos(topics.SENSOR_TOPICS["t_g"]))
        wait_for(lambda: pub.get_subscription_count() >= 2, 30.0, "publisher matched")   # gateway + probe
        stall = subprocess.Popen([sys.executable, str(CLIENT), "stall", "RFGUN:T_G", "RFGUN:TICK:TIME"], env=env,
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert stall.stdout.readline().strip() == "READY"
        mon = Monitor(env, 300.0, ["RFGUN:TICK:TIME"])
        cli = CaClient(env)
        for k0 in range(0, n, CHUNK):
            for k in range(k0 + 1, k0 + CHUNK + 1):
                pub.publish(topics.temperature(k * 1_000_000_000, 61.0 + k * 1e-6, 1e-6, "t_g"))
                time.sleep(0.002)
            # the gateway posted the chunk's last value (a fresh read) while the stalled client stalls
            wait_for(lambda k=k: cli.value("RFGUN:TICK:TIME") == float(k), 30.0, f"message {k} on a fresh read")
        cli.close()
        wait_for(lambda: len(ros.t_g) >= n, 60.0, "the probe got every message")
        queued = _tcp_queues(port)
        events = mon.result(timeout_s=60.0)["RFGUN:TICK:TIME"]
        assert stall.poll() is None          # still connected, still stalled
    finally:
        if stall is not None:
            stall.kill()
            stall.wait(5)
        if ros is not None:
            ros.close()
        la.stop()
    ticks = [e[0] for e in events if e[2] != UDF]
    assert ticks[-1] == float(n) and ticks == sorted(ticks) and len(set(ticks)) == len(ticks)
    # the stalled connection holds data queued (tens of kB), the live client's connection none
    assert max(queued) > 10_000 and min(queued) == 0, queued
    st = json.loads(stats.read_text())
    assert st["messages"][topics.SENSOR_TOPICS["t_g"]] == n


# ---- rfgun sim --epics-port ------------------------------------------------------------------------------
def test_rfgun_sim_starts_the_gateway_with_the_graph(tmp_path, ros_env, ca):
    """``rfgun sim SCENARIO --epics-port PORT`` (lockstep, 30 ticks, the shipped PV map): the run is
    complete (exit 0, the bag holds every published message), the gateway served on 127.0.0.1 at
    PORT at the shipped nice value in its own session's scheduling group, was subscribed to every
    topic the graph publishes before tick 0 (rfgun sim waits for it: it took messages of each) and
    wrote its counts at exit with the other nodes ("--startup-timeout": a loaded host)."""
    env, port = ca
    n = 30
    scn = _scenario(tmp_path, n)
    run_dir = tmp_path / "run"
    res = subprocess.run([sys.executable, "-m", "rfgun_ros.cli", "sim", str(scn), "--controller", "pid",
                          "--run-dir", str(run_dir), "--no-plot", "--epics-port", str(port),
                          "--startup-timeout", "180"], env=env,
                         capture_output=True, text=True, timeout=400)
    assert res.returncode == 0, f"rfgun sim failed ({res.returncode}):\n{res.stdout}\n{res.stderr}"
    log = (run_dir / "epics_gateway.log").read_text()
    assert f"on 127.0.0.1 port {port} (TCP {port}), beacons to 127.0.0.1:{port + 1}" in log
    assert "nice 10 on" in log and "own session's scheduling group" in log and "nice 10)" in log, log
    st = json.loads((run_dir / "epics_gateway.stats.json").read_text())
    # the topics this graph publishes (no MPC prediction is read; detuning and RF state come from the LLRF)
    published = set(topics.OPTIONAL_SUBSCRIPTIONS["epics_gateway"]) - {topics.CLOCK, topics.DIAGNOSTICS}
    assert set(st["messages"]) >= published, st["messages"]
    # paced (2 Hz) at up to ~100 ticks per wall s: at least the first tick's message, at most all
    assert all(1 <= st["messages"][t] <= n for t in published), st["messages"]
    assert st["counts"]["posted"] > 0
