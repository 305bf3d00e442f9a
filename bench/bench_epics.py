"""EPICS gateway: monitor latency, and the control loop's tick time with and without CA clients.

1. Latency (real time, 5 ticks per wall s, the PV map with every PV at 10 Hz, LATENCY_RATE_HZ):
   the plant runs as a subclass of plant_sim that notes the wall time of each T_g publish; a
   pyepics client (test/nodes/epics_client.py, its own process) notes the wall time of each T_g
   monitor callback; matched by value (noisy readings are unique). p50 / p99 / max in ms.
2. Tick time (lockstep, as fast as the graph goes: plant_sim + llrf_emulator + mpc_controller +
   supervisor + epics_gateway as processes): wall s per tick from the plant's own log, with 0 and
   with ``--clients`` (10) pyepics clients each monitoring every PV of the map; the runs alternate
   (0, N, 0, N, ...) so that drift in the machine's load hits both alike; the ratio of the
   medians is the figure (goal <= 1.05). A run without the gateway is the baseline of the
   gateway's own cost. The CA clients stand in for control-room machines: they run at nice
   ``--client-nice`` (19; each in its own session, whose scheduling group gets that nice value
   too), so that the clients' own CPU on this one host does not count as the gateway's; the row
   "clients at nice 0" shows the same clients competing with the loop at its own priority (what
   clients on the loop's host would cost). ``--client-nice idle``: the clients under the SCHED_IDLE
   policy instead (they get only CPU time that no other task wants, and a waking loop process
   always preempts them: the closest this one host comes to clients on other machines), with a
   row of the same clients at nice 19 for comparison. Then the same with one of the clients stalled (it
   stops reading its socket for good: the server's send buffer to it fills up).

3. ``--blocks TICKS``: the tick time with and without the clients in **one** run. The clients
   stay connected to every PV throughout; their monitors are switched on and off together every
   ``--block-s`` (3) wall s (subscriptions created / cleared: test/nodes/epics_client.py toggle).
   Each on-block's mean tick interval (the plant's T_g publishes, from ``--settle-s`` after the
   switch) is divided by the mean of the two off-blocks around it: the machine's drifting load
   hits both sides of each ratio alike, which separate runs seconds or minutes apart cannot give
   on a shared host. Prints the median, mean, p10 and p90 of those ratios (goal <= 1.05).

    .venv/bin/python bench/bench_epics.py --no-latency --blocks 40000 [--block-s 3] [--client-nice 19]
    .venv/bin/python bench/bench_epics.py [--ticks 2000] [--repeats 3] [--clients 10] [--stalled-repeats 2]
                                          [--client-nice 19|idle] [--gateway-nice 10]

CA traffic on 127.0.0.1 only (EPICS_CA_ADDR_LIST, EPICS_CA_AUTO_ADDR_LIST=NO,
EPICS_CAS_INTF_ADDR_LIST), ports chosen free at start; every process started here is stopped
here, by its pid.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import random
import re
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
CLIENT = ROOT / "test" / "nodes" / "epics_client.py"


# ---- the timed plant (this file, run with --timed-plant) ------------------------------------------
def timed_plant(argv) -> int:
    """plant_sim that notes the wall time just before each T_g publish (JSON at exit:
    [[value, wall s, stamp ns], ...] to $BENCH_PUB_TIMES) and, if $BENCH_CMD_TIMES is set, the
    wall time at which each valve command arrives ([[stamp ns, wall s], ...])."""
    from rfgun_ros import topics
    from rfgun_ros.nodes.common import run
    from rfgun_ros.nodes.plant_sim import PlantSim

    class TimedPlant(PlantSim):
        def __init__(self):
            self.pub_times = []
            self.cmd_times = []
            super().__init__()

        def publish(self, pub, msg):
            t = time.time()
            super().publish(pub, msg)
            if pub.topic_name == topics.SENSOR_TOPICS["t_g"]:
                self.pub_times.append([msg.temperature, t, topics.stamp_to_ns(msg.header.stamp)])

        def _on_valve(self, msg):
            self.cmd_times.append([topics.stamp_to_ns(msg.header.stamp), time.time()])
            super()._on_valve(msg)

        def shutdown_hook(self):
            super().shutdown_hook()
            Path(os.environ["BENCH_PUB_TIMES"]).write_text(json.dumps(self.pub_times))
            if os.environ.get("BENCH_CMD_TIMES"):
                Path(os.environ["BENCH_CMD_TIMES"]).write_text(json.dumps(self.cmd_times))

    return run(TimedPlant, argv, until_done=True)


# ---- helpers ---------------------------------------------------------------------------------------
def free_port_pair() -> int:
    rng = random.Random(os.getpid() * 7919 + time.monotonic_ns())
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


class Procs:
    """Processes started by the bench; stopped by pid (SIGINT, then SIGKILL)."""

    def __init__(self, env, log_dir: Path):
        self.env, self.log_dir, self.procs = env, log_dir, []

    def start(self, name, argv, stdout=None, nice: int = 0, stdin=subprocess.DEVNULL):
        log = open(self.log_dir / f"{name}.log", "ab")
        p = subprocess.Popen(argv, env=self.env, stdout=stdout or log, stderr=log, stdin=stdin,
                             start_new_session=True, text=stdout is not None,
                             preexec_fn=(lambda: _nice_session(nice)) if nice else None)
        log.close()
        self.procs.append((name, p))
        return p

    def stop(self, names=None):
        todo = [(n, p) for n, p in self.procs if names is None or n in names]
        for n, p in todo:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGINT)
        for n, p in todo:
            try:
                p.wait(timeout=8)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout=5)
        self.procs = [(n, p) for n, p in self.procs if (n, p) not in todo]


def _nice_session(nice: int) -> None:
    """In the child, after setsid: nice value of the process and of its new session's scheduling
    group (with CONFIG_SCHED_AUTOGROUP, nice alone only ranks tasks within one session).
    ``nice`` = IDLE: the SCHED_IDLE policy (runs only on CPU that no other task wants; a waking
    task of the normal policy always preempts it) in a session group at nice 19."""
    idle = nice == IDLE
    os.nice(19 if idle else nice)
    if idle:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    group = Path("/proc/self/autogroup")
    if group.exists():
        group.write_text(f"{19 if idle else nice}\n")


#: client "nice" value meaning the SCHED_IDLE policy (``--client-nice idle``)
IDLE = 99


def node(module):
    return [sys.executable, "-m", module]


def ros_args(pf):
    return ["--ros-args", "--params-file", str(pf)]


def wait_ready(p, what, timeout_s=600.0):
    """A monitor client prints READY once connected."""
    end = time.monotonic() + timeout_s
    line = p.stdout.readline()
    if line.strip() != "READY" or time.monotonic() > end:
        raise RuntimeError(f"{what}: no READY ({line!r})")


class Probe:
    def __init__(self, domain: int):
        import rclpy
        self.rclpy = rclpy
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node("bench_probe", context=self.ctx)
        from rclpy.executors import SingleThreadedExecutor
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)

    def wait_subscribed(self, topic, names, timeout_s=300.0):
        end = time.monotonic() + timeout_s
        while not names <= {i.node_name for i in self.node.get_subscriptions_info_by_topic(topic)}:
            if time.monotonic() > end:
                raise RuntimeError(f"{names} not subscribed to {topic}")
            self.ex.spin_once(timeout_sec=0.1)

    def start_plant(self):
        from std_srvs.srv import Trigger
        cli = self.node.create_client(Trigger, "/plant_sim/start")
        if not cli.wait_for_service(timeout_sec=300.0):
            raise RuntimeError("/plant_sim/start not available")
        fut = cli.call_async(Trigger.Request())
        self.ex.spin_until_future_complete(fut, timeout_sec=10.0)
        self.node.destroy_client(cli)

    def close(self):
        self.ex.shutdown()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.ctx)


def scenario(tmp: Path, ticks: int) -> Path:
    p = tmp / f"bench_{ticks}.yaml"
    p.write_text(yaml.safe_dump({
        "format": "rfgun_ros/scenario/1", "name": "bench_epics", "duration_s": ticks, "seed": 1,
        "sensor_noise_std_K": 0.001, "llrf_model": "amplitude_loop",
        "cold_water_degC": [{"type": "constant", "value": 40.0},
                            {"type": "step", "time_s": ticks / 4, "amplitude": 0.5}]}))
    return p


# ---- 1. latency ------------------------------------------------------------------------------------------
#: PV rate of the latency run (Hz): above its 5 ticks per s, so every tick is posted on arrival
LATENCY_RATE_HZ = 10.0


def latency_run(tmp: Path, env: dict, port: int, ticks: int, gateway_nice: int = 10, tag: str = "",
                pv_file: str = "") -> dict:
    """Run 1: p50/p99/max of T_g publish -> pyepics callback, ms. ``pv_file``: the PV map ('' = the
    shipped one); its rate must be above the 5 ticks per s, or the figure holds the pacing delay."""
    scn = scenario(tmp, ticks)
    pf = tmp / f"latency{tag}.yaml"
    pf.write_text(yaml.safe_dump({
        "llrf_emulator": {"ros__parameters": {"scenario": str(scn), "use_sim_time": True}},
        "mpc_controller": {"ros__parameters": {"scenario": str(scn), "use_sim_time": True}},
        "supervisor": {"ros__parameters": {"scenario": str(scn), "use_sim_time": True, "manage_controllers": False}},
        "plant_sim": {"ros__parameters": {"scenario": str(scn), "autostart": False, "mode": "realtime",
                                          "rate_factor": 5.0, "linger_s": 1.0, "controller_node": "mpc_controller"}},
        "epics_gateway": {"ros__parameters": {"server_port": port, "interfaces": "127.0.0.1",
                                              "nice": gateway_nice, "pv_file": pv_file}}}))
    pub_file = tmp / f"pub_times{tag}.json"
    run_dir = tmp / f"latency{tag}"
    run_dir.mkdir()
    procs = Procs(dict(env, BENCH_PUB_TIMES=str(pub_file)), run_dir)
    probe = Probe(int(env["ROS_DOMAIN_ID"]))
    mon_out = ""
    try:
        procs.start("epics_gateway", node("rfgun_ros.nodes.epics_gateway") + ros_args(pf))
        procs.start("llrf_emulator", node("rfgun_ros.nodes.llrf_emulator") + ros_args(pf))
        procs.start("mpc_controller", node("rfgun_ros.nodes.mpc_controller") + ros_args(pf))
        procs.start("supervisor", node("rfgun_ros.nodes.supervisor") + ros_args(pf))
        plant = procs.start("plant_sim", [sys.executable, __file__, "--timed-plant"] + ros_args(pf))
        probe.wait_subscribed("/rfgun/sensors/t_g", {"epics_gateway", "mpc_controller"})
        probe.wait_subscribed("/clock", {"supervisor"})
        run_s = ticks / 5.0
        mon = procs.start("monitor", [sys.executable, str(CLIENT), "monitor", str(run_s + 8.0), "RFGUN:T_G"],
                          stdout=subprocess.PIPE)
        wait_ready(mon, "latency monitor")
        probe.start_plant()
        plant.wait(timeout=run_s + 120)
        mon_out, _ = mon.communicate(timeout=run_s + 60)
    finally:
        probe.close()
        procs.stop()
    pub = {v: t for v, t, _stamp in json.loads(pub_file.read_text())}
    events = json.loads(mon_out.strip().splitlines()[-1])["events"]["RFGUN:T_G"]
    # the first callback of each published value (a stale PV's INVALID/TIMEOUT post after the
    # end repeats the last value: not an update)
    first = {}
    for v, _sev, status, t_cb, _ts in events:
        if v in pub and status != 10 and v not in first:
            first[v] = t_cb
    lat = np.array([(t_cb - pub[v]) * 1e3 for v, t_cb in first.items()])
    return {"ticks": len(pub), "matched": int(lat.size), "p50_ms": float(np.percentile(lat, 50)),
            "p99_ms": float(np.percentile(lat, 99)), "max_ms": float(lat.max())}


# ---- 2. tick time ---------------------------------------------------------------------------------------
def proc_cpu_s(pid: int) -> float:
    """User + system CPU s of a process, all its threads (/proc/PID/stat fields 14, 15)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def pv_map(tmp: Path, max_rate_hz: float | None) -> str:
    """'' (the shipped map) or a copy whose PVs all have ``max_rate_hz``."""
    if max_rate_hz is None:
        return ""
    from rfgun_ros.resources import config_path
    doc = yaml.safe_load(config_path("epics_pvs.yaml").read_text(encoding="utf-8"))
    doc["defaults"]["max_rate_hz"] = float(max_rate_hz)
    for pv in doc["pvs"]:
        if "gateway" not in pv["source"]:
            pv.pop("max_rate_hz", None)
    p = tmp / f"epics_pvs_{max_rate_hz:g}hz.yaml"
    p.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return str(p)


def tick_run(tmp: Path, env: dict, port: int, ticks: int, clients: int, gateway: bool, tag: str,
             stalled: int = 0, pv_file: str = "", client_nice: int = 19,
             gateway_nice: int = 10) -> tuple[float, float, float, float]:
    """(wall s per tick, CPU s per tick of the loop's four processes, CPU s per tick of the
    gateway, CPU s per tick of the CA clients) of one lockstep run.
    Wall: the plant's own figure ('scenario complete: N ticks, X s wall'). CPU: plant_sim +
    llrf_emulator + mpc_controller from the plant's start to its end (start-up excluded) -- what
    the loop itself spends, which CA clients cannot change unless they slow the loop's
    messaging; the wall figure also carries the CPU contention of every process on the host."""
    scn = scenario(tmp, ticks)
    pf = tmp / f"ticks_{tag}.yaml"
    pf.write_text(yaml.safe_dump({
        "llrf_emulator": {"ros__parameters": {"scenario": str(scn), "use_sim_time": True}},
        "mpc_controller": {"ros__parameters": {"scenario": str(scn), "use_sim_time": True}},
        "supervisor": {"ros__parameters": {"scenario": str(scn), "use_sim_time": True, "manage_controllers": False}},
        "plant_sim": {"ros__parameters": {"scenario": str(scn), "autostart": False, "linger_s": 0.5,
                                          "controller_node": "mpc_controller",
                                          "stats_file": str(tmp / f"plant_{tag}.json")}},
        "epics_gateway": {"ros__parameters": {"server_port": port, "interfaces": "127.0.0.1",
                                              "pv_file": pv_file, "nice": gateway_nice}}}))
    run_dir = tmp / tag
    run_dir.mkdir()
    procs = Procs(env, run_dir)
    probe = Probe(int(env["ROS_DOMAIN_ID"]))
    names = pv_names(pv_file)
    gw = []        # the gateway
    extra = []     # the CA clients
    try:
        if gateway:
            gw.append(procs.start("epics_gateway", node("rfgun_ros.nodes.epics_gateway") + ros_args(pf)))
        llrf = procs.start("llrf_emulator", node("rfgun_ros.nodes.llrf_emulator") + ros_args(pf))
        mpc = procs.start("mpc_controller", node("rfgun_ros.nodes.mpc_controller") + ros_args(pf))
        sup = procs.start("supervisor", node("rfgun_ros.nodes.supervisor") + ros_args(pf))
        plant = procs.start("plant_sim", node("rfgun_ros.nodes.plant_sim") + ros_args(pf))
        probe.wait_subscribed("/rfgun/sensors/t_g", {"mpc_controller"} | ({"epics_gateway"} if gateway else set()))
        probe.wait_subscribed("/clock", {"supervisor"})
        mons = [procs.start(f"client{i}", [sys.executable, str(CLIENT), "monitor", "3600", *names],
                            stdout=subprocess.PIPE, nice=client_nice) for i in range(clients)]
        mons += [procs.start(f"stalled{i}", [sys.executable, str(CLIENT), "stall", *names], stdout=subprocess.PIPE,
                             nice=client_nice) for i in range(stalled)]
        for i, m in enumerate(mons):
            wait_ready(m, f"client {i}")
        extra += mons
        time.sleep(1.0)        # the nodes' start-up work is done (they idle until the first tick)
        cpu0 = {p.pid: proc_cpu_s(p.pid) for p in (plant, llrf, mpc, sup, *gw, *extra)}
        probe.start_plant()
        plant.wait(timeout=600)
        cpu = sum(proc_cpu_s(p.pid) - cpu0[p.pid] for p in (llrf, mpc, sup))
        cpu_gw = sum(proc_cpu_s(p.pid) - cpu0[p.pid] for p in gw)
        cpu_extra = sum(proc_cpu_s(p.pid) - cpu0[p.pid] for p in extra)
    finally:
        probe.close()
        procs.stop()
    cpu += json.loads((tmp / f"plant_{tag}.json").read_text())["cpu_s"] - cpu0[plant.pid]
    log = (run_dir / "plant_sim.log").read_text()
    m = re.search(r"scenario complete: (\d+) ticks, ([0-9.]+) s wall", log)
    if m is None:
        raise RuntimeError(f"{tag}: no completion line in the plant's log:\n{log[-2000:]}")
    n = int(m.group(1))
    return float(m.group(2)) / n, cpu / n, cpu_gw / n, cpu_extra / n


def pv_names(pv_file: str) -> list[str]:
    from rfgun_ros.bridge.signal_map import load_signal_map
    return [p.name for p in load_signal_map(pv_file or None).pvs]


# ---- 3. tick time in one run, clients switched on and off in blocks -----------------------------------
def block_run(tmp: Path, env: dict, port: int, ticks: int, clients: int, block_s: float, settle_s: float,
              pv_file: str = "", client_nice: int = 19, gateway_nice: int = 10, realtime_rate: float = 0.0) -> dict:
    """One lockstep run of ``ticks`` with ``clients`` CA clients connected to every PV throughout,
    their monitors switched on and off together every ``block_s`` wall s (off first). The loop's
    tick time of each block is the mean interval between the plant's T_g publishes inside it,
    ``settle_s`` after the clients acknowledged the switch (a switch on makes the server send every
    PV's value at once). Each on-block is compared with the mean of the off-blocks on either side
    (drift of the machine's load cancels to first order). Returns the per-block figures and the
    pair ratios. ``realtime_rate`` > 0: the plant in real time at that many ticks per wall s
    instead of lockstep; the figure of a block is then the median tick latency, from the plant's
    T_g publish to the arrival of the valve command answering that tick (the loop's whole
    critical path: sensors out, LLRF, MPC, command back)."""
    scn = scenario(tmp, ticks)
    pf = tmp / "blocks.yaml"
    timing = {"mode": "realtime", "rate_factor": float(realtime_rate)} if realtime_rate > 0 else {}
    pf.write_text(yaml.safe_dump({
        "llrf_emulator": {"ros__parameters": {"scenario": str(scn), "use_sim_time": True}},
        "mpc_controller": {"ros__parameters": {"scenario": str(scn), "use_sim_time": True}},
        "supervisor": {"ros__parameters": {"scenario": str(scn), "use_sim_time": True, "manage_controllers": False}},
        "plant_sim": {"ros__parameters": {"scenario": str(scn), "autostart": False, "linger_s": 0.5,
                                          "controller_node": "mpc_controller", **timing}},
        "epics_gateway": {"ros__parameters": {"server_port": port, "interfaces": "127.0.0.1",
                                              "pv_file": pv_file, "nice": gateway_nice}}}))
    pub_file, cmd_file = tmp / "pub_times_blocks.json", tmp / "cmd_times_blocks.json"
    run_dir = tmp / "blocks"
    run_dir.mkdir()
    procs = Procs(dict(env, BENCH_PUB_TIMES=str(pub_file), BENCH_CMD_TIMES=str(cmd_file)), run_dir)
    probe = Probe(int(env["ROS_DOMAIN_ID"]))
    names = pv_names(pv_file)
    switches = []      # (state, wall s when every client acknowledged, CPU s so far per group)
    try:
        gw = procs.start("epics_gateway", node("rfgun_ros.nodes.epics_gateway") + ros_args(pf))
        loop = [procs.start("llrf_emulator", node("rfgun_ros.nodes.llrf_emulator") + ros_args(pf)),
                procs.start("mpc_controller", node("rfgun_ros.nodes.mpc_controller") + ros_args(pf)),
                procs.start("supervisor", node("rfgun_ros.nodes.supervisor") + ros_args(pf))]
        plant = procs.start("plant_sim", [sys.executable, __file__, "--timed-plant"] + ros_args(pf))
        loop.append(plant)
        probe.wait_subscribed("/rfgun/sensors/t_g", {"epics_gateway", "mpc_controller"})
        probe.wait_subscribed("/clock", {"supervisor"})
        mons = [procs.start(f"client{i}", [sys.executable, str(CLIENT), "toggle", *names], stdout=subprocess.PIPE,
                            stdin=subprocess.PIPE, nice=client_nice) for i in range(clients)]
        for i, m in enumerate(mons):
            wait_ready(m, f"client {i}")

        def switch(state: str) -> None:
            for m in mons:
                m.stdin.write(state + "\n")
                m.stdin.flush()
            for i, m in enumerate(mons):
                if m.stdout.readline().strip() != state.upper():
                    raise RuntimeError(f"client {i}: no {state.upper()} acknowledgement")
            switches.append((state, time.time(), cpu_now()))

        def cpu_now() -> dict:
            """CPU s so far of the loop's processes, the gateway, the clients (running ones)."""
            def total(ps):
                return sum(proc_cpu_s(p.pid) for p in ps if p.poll() is None)
            return {"loop": total(loop), "gateway": total([gw]), "clients": total(mons)}

        time.sleep(1.0)
        switch("off")
        probe.start_plant()
        state = "off"
        while plant.poll() is None:
            end = time.monotonic() + block_s
            while plant.poll() is None and time.monotonic() < end:
                time.sleep(0.02)
            if plant.poll() is None:
                state = "on" if state == "off" else "off"
                switch(state)
        switches.append(("end", time.time(), cpu_now()))
        plant.wait(timeout=60)
        for m in mons:
            m.stdin.close()
        callbacks = [json.loads(m.stdout.read().strip().splitlines()[-1])["callbacks"] for m in mons]
    finally:
        probe.close()
        procs.stop()
    pubs = json.loads(pub_file.read_text())
    t = np.array([tw for _v, tw, _st in pubs])
    answered = {}
    for stamp, tw in json.loads(cmd_file.read_text()):
        answered.setdefault(stamp, tw)            # the first command of each tick
    lat = np.array([answered.get(st, math.nan) - tw for _v, tw, st in pubs])
    blocks = []      # (state, figure s, ticks, {group: CPU s per tick over the whole block})
    for (st, t0, c0), (_nx, t1, c1) in zip(switches[:-1], switches[1:]):
        inside = (t >= t0 + settle_s) & (t <= t1)
        sel = t[inside]
        whole = int(((t >= t0) & (t <= t1)).sum())
        if sel.size >= (10 if realtime_rate > 0 else 20):
            # lockstep: mean tick interval; real time: median latency of the answered ticks
            fig = float(np.nanmedian(lat[inside])) if realtime_rate > 0 else float((sel[-1] - sel[0]) / (sel.size - 1))
            blocks.append((st, fig, int(sel.size), {k: (c1[k] - c0[k]) / whole for k in c0}))
    ratios = []
    for i in range(1, len(blocks) - 1):
        if blocks[i][0] == "on" and blocks[i - 1][0] == "off" and blocks[i + 1][0] == "off":
            ratios.append(blocks[i][1] / (0.5 * (blocks[i - 1][1] + blocks[i + 1][1])))
    ok = lat[np.isfinite(lat)]
    return {"blocks": blocks, "ratios": ratios, "callbacks": callbacks, "ticks": int(t.size),
            "latency_ms": {"p50": float(np.percentile(ok, 50) * 1e3), "p99": float(np.percentile(ok, 99) * 1e3),
                           "unanswered": int((~np.isfinite(lat)).sum())}}


def main(argv=None) -> int:
    if argv is None and len(sys.argv) > 1 and sys.argv[1] == "--timed-plant":
        return timed_plant(sys.argv[2:])
    ap = argparse.ArgumentParser()
    ap.add_argument("--ticks", type=int, default=2000, help="ticks per lockstep run")
    ap.add_argument("--latency-ticks", type=int, default=150, help="ticks of the real-time latency run (5 per s)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--clients", type=int, default=10)
    ap.add_argument("--max-rate-hz", type=float, help="rate limit of every PV for the tick-time runs "
                    "(default: the shipped map's)")
    ap.add_argument("--no-latency", action="store_true", help="skip the latency run")
    ap.add_argument("--latency-nice", default="", help="comma-separated gateway nice values for the latency "
                    "runs, interleaved (default: --gateway-nice only)")
    ap.add_argument("--latency-repeats", type=int, default=1)
    ap.add_argument("--stalled-repeats", type=int, default=2,
                    help="pairs of runs: 0 clients vs clients-1 + one client that stops reading")
    ap.add_argument("--client-nice", type=lambda v: IDLE if v == "idle" else int(v), default=19,
                    help="nice value of the CA clients (stand-ins for control-room hosts); 0 = the loop's; "
                    "'idle' = the SCHED_IDLE policy (CPU that the loop leaves unused)")
    ap.add_argument("--gateway-nice", type=int, default=10, help="the gateway's nice parameter")
    ap.add_argument("--blocks", type=int, default=0, metavar="TICKS",
                    help="instead of the separate runs: one lockstep run of TICKS ticks with the clients "
                    "connected throughout and their monitors switched on and off every --block-s")
    ap.add_argument("--block-s", type=float, default=3.0, help="wall s per on/off block (--blocks)")
    ap.add_argument("--blocks-realtime", type=float, default=0.0, metavar="RATE",
                    help="--blocks with the plant in real time at RATE ticks per wall s (figure: the median "
                    "tick latency, T_g publish -> valve command back) instead of lockstep")
    ap.add_argument("--settle-s", type=float, default=0.5, help="wall s after each switch left out (--blocks)")
    ap.add_argument("--no-nice0-clients", action="store_true",
                    help="skip the runs with the clients at nice 0 (the loop's priority)")
    a = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="bench_epics_"))
    port = free_port_pair()
    env = dict(os.environ)
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(150 + os.getpid() % 50),
               ROS_LOG_DIR=str(tmp / "ros_log"),
               EPICS_CA_ADDR_LIST="127.0.0.1", EPICS_CA_AUTO_ADDR_LIST="NO", EPICS_CAS_INTF_ADDR_LIST="127.0.0.1",
               EPICS_CA_SERVER_PORT=str(port), EPICS_CA_REPEATER_PORT=str(port + 1), PYTHONUNBUFFERED="1",
               RFGUN_CA_CONNECT_S="300")
    os.environ["ROS_DOMAIN_ID"] = env["ROS_DOMAIN_ID"]
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    rep = Procs(env, tmp)
    rep.start("repeater", [sys.executable, "-c", "from caproto.sync.repeater import run; run(host='127.0.0.1')"])
    try:
        pvf = pv_map(tmp, a.max_rate_hz)
        # the latency of the path, not of the pacing: every PV at 10 Hz, twice the run's 5 ticks
        # per s (the shipped 2 Hz would hold most ticks back until their interval has passed)
        lat_pvf = pv_map(tmp, LATENCY_RATE_HZ)
        nices = [int(x) for x in a.latency_nice.split(",") if x.strip()] or [a.gateway_nice]
        lats = {nv: [] for nv in nices}
        lat = None
        for r in range(0 if a.no_latency else a.latency_repeats):
            for nv in nices:       # interleaved
                lat = latency_run(tmp, env, port, a.latency_ticks, nv, f"_{r}_nice{nv}", lat_pvf)
                lats[nv].append(lat)
                print(f"monitor latency T_g (plant publish -> pyepics callback), real time 5 ticks/s, gateway "
                      f"nice {nv}: {lat['matched']} of {lat['ticks']} ticks matched: p50 {lat['p50_ms']:.2f} ms, "
                      f"p99 {lat['p99_ms']:.2f} ms, max {lat['max_ms']:.2f} ms", flush=True)
        if a.blocks:
            res = block_run(tmp, env, port, a.blocks, a.clients, a.block_s, a.settle_s, pvf, a.client_nice,
                            a.gateway_nice, a.blocks_realtime)
            r = np.array(res["ratios"])
            on = [b[1] for b in res["blocks"] if b[0] == "on"]
            off = [b[1] for b in res["blocks"] if b[0] == "off"]
            what = (f"real time at {a.blocks_realtime:g} ticks per wall s; figure: median tick latency (T_g "
                    "publish -> valve command back at the plant)" if a.blocks_realtime > 0 else
                    "lockstep; figure: mean wall time per tick")
            print(f"one run ({what}), {res['ticks']} ticks (MPC), {a.clients} CA clients "
                  f"({'SCHED_IDLE' if a.client_nice == IDLE else f'nice {a.client_nice}'}) connected to all "
                  f"{len(pv_names(pvf))} PVs throughout, monitors on/off every {a.block_s:g} s "
                  f"({a.settle_s:g} s after each switch left out); gateway nice {a.gateway_nice}")
            print(f"  blocks: {len(on)} on, {len(off)} off; figure: on median {1e3 * statistics.median(on):.3f} ms, "
                  f"off median {1e3 * statistics.median(off):.3f} ms; tick latency over the run p50 "
                  f"{res['latency_ms']['p50']:.3f} ms, p99 {res['latency_ms']['p99']:.3f} ms, "
                  f"{res['latency_ms']['unanswered']} ticks without a command")
            print(f"  ratio on / mean of the neighbouring offs, {r.size} on-blocks: median {np.median(r):.3f}, "
                  f"mean {r.mean():.3f}, p10 {np.percentile(r, 10):.3f}, p90 {np.percentile(r, 90):.3f}; "
                  f"on-blocks slower than their neighbours: {int((r > 1).sum())} of {r.size}  (goal: <= 1.05)")
            for k in ("loop", "gateway", "clients"):
                c_on = statistics.median(b[3][k] for b in res["blocks"] if b[0] == "on")
                c_off = statistics.median(b[3][k] for b in res["blocks"] if b[0] == "off")
                print(f"  CPU per tick, {k:8s}: on {1e3 * c_on:.3f} ms, off {1e3 * c_off:.3f} ms (block medians)")
            print(f"  monitor callbacks per client: {min(res['callbacks'])}..{max(res['callbacks'])}")
            (tmp / "result_blocks.json").write_text(json.dumps(res))
            print(f"details: {tmp}")
            return 0
        if a.repeats == 0:
            return 0
        main_k = f"gateway + {a.clients} clients"
        # (clients, gateway, stalled, client nice)
        cfg = {"no gateway": (0, False, 0, 0), "gateway + 0 clients": (0, True, 0, 0),
               main_k: (a.clients, True, 0, a.client_nice)}
        if not a.no_nice0_clients and a.client_nice != 0:
            cfg[f"gateway + {a.clients} clients at nice 0"] = (a.clients, True, 0, 0)
        if a.client_nice == IDLE:
            cfg[f"gateway + {a.clients} clients at nice 19"] = (a.clients, True, 0, 19)
        if a.stalled_repeats:
            cfg[f"gateway + {a.clients - 1} clients + 1 stalled"] = (a.clients - 1, True, 1, a.client_nice)
        runs = {k: [] for k in cfg}
        for r in range(a.repeats):     # interleaved: the machine's load drifts alike for all
            for k, (n, gw, st, cn) in cfg.items():
                if st and r >= a.stalled_repeats:
                    continue
                runs[k].append(tick_run(tmp, env, port, a.ticks, n, gw, f"{r}_{k.replace(' ', '_')}", stalled=st,
                                        pv_file=pvf, client_nice=cn, gateway_nice=a.gateway_nice))
            print(f"  repeat {r}: " + "; ".join(f"{k} {v[-1][0] * 1e3:.3f} ms wall, {v[-1][1] * 1e3:.3f} ms CPU"
                                                for k, v in runs.items() if len(v) > r), flush=True)
        med = {k: tuple(statistics.median(x[i] for x in v) for i in range(4)) for k, v in runs.items() if v}
        print(f"lockstep tick time ({a.ticks} ticks, MPC, PV rate limit "
              f"{'as shipped' if a.max_rate_hz is None else f'{a.max_rate_hz:g} Hz'}; gateway nice "
              f"{a.gateway_nice}, clients {'SCHED_IDLE' if a.client_nice == IDLE else f'nice {a.client_nice}'} unless said; medians of {a.repeats} interleaved "
              "runs): wall per tick; CPU per tick of the loop (plant + LLRF + MPC + supervisor processes); "
              "CPU per tick of the gateway; of the CA clients")
        ref = med["gateway + 0 clients"]
        for k, (w, c, g, x) in med.items():
            print(f"  {k:42s} wall {w * 1e3:7.3f} ms ({w / ref[0]:.3f}x)   loop CPU {c * 1e3:7.3f} ms "
                  f"({c / ref[1]:.3f}x)   gateway CPU {g * 1e3:7.3f} ms   clients CPU {x * 1e3:7.3f} ms")
        pairs = [(x[0] / y[0]) for x, y in zip(runs[main_k], runs["gateway + 0 clients"])]
        print(f"ratio {a.clients} clients / 0 clients: wall {med[main_k][0] / ref[0]:.3f} (per repeat: "
              + ", ".join(f"{p:.3f}" for p in pairs) + f"), loop CPU {med[main_k][1] / ref[1]:.3f} (goal <= 1.05); "
              f"gateway + 0 clients / no gateway: wall {ref[0] / med['no gateway'][0]:.3f}")
        (tmp / "result.json").write_text(json.dumps({"latency": {str(k): v for k, v in lats.items()}, "runs": runs}))
        print(f"details: {tmp}")
    finally:
        rep.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
