"""Harness of the multi-host tests: three hosts as network namespaces (rfgun_ros.deploy.netns)
and the node graph spread over them.

Hosts: ``plant`` (plant_sim + llrf_emulator: the gun's I/O), ``ctrl`` (supervisor and its two
managed controllers, mpc_controller in AUTO and pid_controller as BACKUP) and
``rec`` (mcap_recorder, and the start tool: the operator's console). They talk over DDS on a
private /24 that exists only on their veth links; discovery is unicast to the named peers
(ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, ROS_STATIC_PEERS = the other two hosts).
The ``lab`` fixture (conftest.py) skips with the reason when namespaces cannot be made (not
root, no ``ip``, no permission) and removes the namespaces in its finalizer, also on failure.
Every node gets a Fast DDS XML profile (FASTRTPS_DEFAULT_PROFILES_FILE): the deployment's
config/fastdds.xml, or the link-cut test's SHORT_LEASE_PROFILE (the same writer
heartbeat plus a short participant lease). The sniffer helpers check that discovery stayed
unicast to the lab's hosts (ROS_AUTOMATIC_DISCOVERY_RANGE / ROS_STATIC_PEERS honoured).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from rfgun_ros.deploy.netns import NetnsLab
from rfgun_ros import topics
from rfgun_ros.launcher import Launcher, graph_links, write_params
from rfgun_ros.resources import config_path
from rfgun_ros.sim_cli import RECORDER_WINDOW_TICKS

HOSTS = ("plant", "ctrl", "rec")
NODE_HOST = {"plant_sim": "plant", "llrf_emulator": "plant", "supervisor": "ctrl", "mpc_controller": "ctrl",
             "pid_controller": "ctrl", "mcap_recorder": "rec"}
#: test-only Fast DDS profile: config/fastdds.xml's writer heartbeat plus a participant
#: lease of a few wall s (Fast DDS default 20 s), so that link cuts longer than the lease are short
SHORT_LEASE_PROFILE = Path(__file__).with_name("fastdds_short_lease.xml")
_FASTDDS_NS = {"f": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}


def participant_lease_s(profile: Path) -> float:
    """The default participant profile's leaseDuration in ``profile`` (wall s)."""
    root = ET.parse(profile).getroot()
    part = next(e for e in root.iterfind("f:participant", _FASTDDS_NS) if e.get("is_default_profile") == "true")
    lease = part.find("f:rtps/f:builtin/f:discovery_config/f:leaseDuration", _FASTDDS_NS)
    sec, nanosec = (float(lease.findtext(f"f:{k}", "0", _FASTDDS_NS)) for k in ("sec", "nanosec"))
    return sec + nanosec * 1e-9


@dataclass
class Graph:
    """The node graph of one run spread over the lab's hosts (``lab`` None: all on this host)."""

    launcher: Launcher
    lab: NetnsLab | None
    base_env: dict
    run_dir: Path
    bag: Path
    stats: dict[str, Path]
    extra: list[subprocess.Popen] = field(default_factory=list)

    def env(self, host: str) -> dict:
        return self.lab.ros_env(host, self.base_env) if self.lab else dict(self.base_env)

    def prefix(self, host: str) -> list[str]:
        return self.lab.prefix(host) if self.lab else []

    def start_nodes(self) -> None:
        for name in ("mcap_recorder", "llrf_emulator", "supervisor", "mpc_controller", "pid_controller", "plant_sim"):
            host = NODE_HOST[name]
            self.launcher.start(name, f"rfgun_ros.nodes.{name}", prefix=self.prefix(host), env=self.env(host))

    def start_plant(self, timeout_s: float = 60.0) -> None:
        """The start tool on the recorder host: waits for the whole graph, calls /plant_sim/start."""
        log = self.run_dir / "start.log"
        with open(log, "wb") as f:
            res = subprocess.run([*self.prefix("rec"), sys.executable, "-m", "rfgun_ros.deploy.start",
                              "--timeout", str(timeout_s)],
                                 env=self.env("rec"), stdout=f, stderr=subprocess.STDOUT, timeout=timeout_s + 30)
        assert res.returncode == 0, "start tool failed:\n" + log.read_text() + self.tails()

    def plant(self):
        return next(p for p in self.launcher.procs if p.name == "plant_sim")

    def wait_plant(self, timeout_s: float) -> None:
        """Bounded wait for the plant's normal end, then stop every node, the recorder last."""
        plant = self.plant()
        try:
            plant.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            pytest.fail(f"plant did not finish within {timeout_s} s:\n{self.tails()}")
        assert plant.proc.returncode == 0, self.tails()
        dead = self.launcher.dead()
        assert not dead, f"nodes died: {[p.name for p in dead]}\n{self.tails()}"
        self.launcher.stop_recorder_last()

    def log(self, name: str) -> str:
        """The log (stdout and stderr) of node ``name`` so far."""
        return next(p for p in self.launcher.procs if p.name == name).log_path.read_text(errors="replace")

    def tails(self) -> str:
        return "\n".join(f"--- {p.name}:\n{self.launcher.tail(p)}" for p in self.launcher.procs)

    def close(self) -> None:
        for p in self.extra:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGINT)
                try:
                    p.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)
                    p.wait(timeout=5)
        self.launcher.stop()


def make_graph(run_dir: Path, base_env: dict, lab: NetnsLab | None, scenario: str, mode: str = "lockstep",
               rate: float = 1.0, plant_extra: dict | None = None, recorder_sim_time: bool = True,
               fastdds_profile: Path | None = None, expect_readers: bool = False) -> Graph:
    """Parameters as ``rfgun sim SCENARIO --controller mpc`` writes them (rfgun_ros.sim_cli: the
    supervised graph, MPC in AUTO, PID as BACKUP), one
    params file for every host (each node reads its own section); ``fastdds_profile``: the Fast
    DDS XML profile of every node, None = config/fastdds.xml (docs/deployment.md).
    ``expect_readers``: name every topic's readers to the nodes, as rfgun sim does
    (rfgun_ros.launcher.graph_links, Launcher.expect_readers): each node's first message on a topic
    then waits until they are matched. Without it a first message can reach a reader on another
    host before that reader matched (CI, 2026-12-21: the LLRF's answer of tick 0 lost to the MPC,
    which completed tick 0 without it after sensor_wait_s -- harmless for the control, but no
    longer bit for bit the one-host run). Off for the link-cut runs: a first message published
    during a cut would wait for its absent readers."""
    run_dir.mkdir(parents=True, exist_ok=True)
    bag = run_dir / "run.mcap"
    stats = {n: run_dir / f"{n}.stats.json" for n in ("plant_sim", "llrf_emulator", "controller", "mcap_recorder",
                                                      "supervisor", "backup_controller")}
    params = {
        "mcap_recorder": {"output": str(bag), "use_sim_time": recorder_sim_time,
                          "stats_file": str(stats["mcap_recorder"])},
        "llrf_emulator": {"scenario": scenario, "model": "", "use_sim_time": True,
                          "stats_file": str(stats["llrf_emulator"])},
        # linger 5 s: over UDP a sample lost in a socket buffer is repaired after the writer's next
        # heartbeat; the plant's writers must outlive that (on one host: 1 s)
        "plant_sim": {"scenario": scenario, "mode": mode, "rate_factor": float(rate), "autostart": False,
                      "stats_file": str(stats["plant_sim"]),
                      "recorder_window_ticks": RECORDER_WINDOW_TICKS if mode == "lockstep" else 0,
                      "require_controller": True, "controller_node": ",".join(topics.COMMANDERS),
                      "plant_params_file": "", "linger_s": 5.0, **(plant_extra or {})},
        "supervisor": {"scenario": scenario, "use_sim_time": True, "stats_file": str(stats["supervisor"]),
                       "mode": "AUTO", "manage_controllers": True},
    }
    # real time: a measurement older than one control period (wall) on arrival can no longer be
    # answered in time: the controllers skip it (the resent backlog after a short link cut)
    stale = 1.0 / rate if mode == "realtime" else 0.0
    params["mpc_controller"] = {"use_sim_time": True, "initial_state": "inactive", "stale_after_s": stale,
                                "stats_file": str(stats["controller"]), "scenario": scenario, "variant": "",
                                "model_params_file": ""}
    params["pid_controller"] = {"use_sim_time": True, "initial_state": "inactive", "stale_after_s": stale,
                                "stats_file": str(stats["backup_controller"])}
    pf = run_dir / "params.yaml"
    write_params(pf, params)
    env = dict(base_env, ROS_LOG_DIR=str(run_dir / "log"))
    # (default: the deployment recipe's profile, writer heartbeat 0.2 s)
    env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(fastdds_profile or config_path("fastdds.xml"))
    launcher = Launcher(run_dir, env, pf)
    if expect_readers:
        launcher.expect_readers(graph_links(controllers=True)[0])
    # (every host's environment is made from the launcher's, with the named readers)
    return Graph(launcher, lab, launcher.env, run_dir, bag, stats)


def wait_file(path: Path, timeout_s: float) -> None:
    end = time.monotonic() + timeout_s
    while not path.exists():
        assert time.monotonic() < end, f"{path} did not appear within {timeout_s} s"
        time.sleep(0.05)


def start_sniffer(lab: NetnsLab, out: Path, timeout_s: float = 20.0) -> subprocess.Popen:
    """rfgun_ros.deploy.sniff in the lab's switch namespace (the bridge sees every frame on the
    links), counting until SIGINT (Graph.close, as one of its ``extra``), then writing its summary
    to ``out``; returns once it counts (bounded by ``timeout_s`` wall s)."""
    p = subprocess.Popen(["ip", "netns", "exec", lab.switch, sys.executable, "-m", "rfgun_ros.deploy.sniff", str(out)],
                         start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        wait_file(out.with_name(out.name + ".ready"), timeout_s)
    except AssertionError:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait(timeout=5)
        raise
    return p


def discovery_sockets(lab: NetnsLab) -> dict[str, dict[str, str]]:
    """Per host, while the graph runs: its UDP sockets (``ss -uan``) and the multicast groups of
    its link (``ip maddr``)."""
    return {h: {"sockets": lab.run(h, "ss", "-uan").stdout,
                "groups": lab.run(h, "ip", "maddr", "show", "dev", "eth0").stdout} for h in lab.hosts}


def check_unicast_only(lab: NetnsLab, sniffed: dict, sockets: dict[str, dict[str, str]], domain: int) -> None:
    """No multicast on the links: every IPv4 packet the sniffer counted went to a host of the lab
    (unicast; no IGMP, no broadcast), and no node's socket listens on the domain's discovery
    multicast port or joined a DDS group (``sockets``: discovery_sockets)."""
    lab_addrs = {h.address for h in lab.hosts.values()}
    assert sniffed["kinds"].get("ipv4_unicast", 0) > 1000, sniffed      # the graph did talk over the links
    assert sniffed["not_unicast"] == {}, sniffed["not_unicast"]
    assert set(sniffed["ipv4_destinations"]) <= lab_addrs, sniffed["ipv4_destinations"]
    mc_port = 7400 + 250 * domain           # RTPS discovery multicast port PB + DG * domain
    for h, seen in sockets.items():
        assert f":{mc_port} " not in seen["sockets"], f"{h}: a socket on the multicast port\n{seen['sockets']}"
        assert "239.255.0.1" not in seen["sockets"], seen["sockets"]
        assert "239.255" not in seen["groups"], f"{h} joined a DDS multicast group:\n{seen['groups']}"
