"""Starts the node graph as separate processes, waits until it is connected, supervises, stops.

Each node is its own process in its own process group (a non-interactive shell's background
jobs ignore SIGINT, so the launcher signals each group directly: SIGINT, then SIGTERM, then
SIGKILL after bounded waits) and every child is reaped. A node also ends when the launcher dies
without stopping it (SIGKILL, a test's time-out): on Linux each child asks the kernel for SIGTERM
at its parent's death (``prctl(PR_SET_PDEATHSIG)``), so no orphaned node keeps spinning and
loading the machine. DDS stays on loopback: the children
get ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless the user set a discovery range.
The launcher's own small rclpy node only reads the graph, calls ``/plant_sim/start`` and
listens to ``/diagnostics`` for the progress line.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from rfgun_ros import topics

#: after SIGINT, after SIGTERM, wall s (a node's exit waits up to 10 s for its readers'
#: acknowledgements: nodes.common.EXIT_ACK_WAIT_S; normally it is gone in well under a second)
STOP_WAIT_S = (15.0, 3.0)
#: the recorder, after SIGINT, writes what is queued before it closes the bag (mcap_recorder's
#: shutdown_hook): it is given this long, wall s, as long as the bag keeps growing (a slow disk
#: behind a backlog), before SIGTERM
RECORDER_STOP_WAIT_S = 120.0
#: how long the bag and the recorder's log (a progress line every second while it writes its
#: queue) may stand still, wall s, before a stopping recorder counts as stuck
RECORDER_STALL_S = 10.0
#: (the start handshake: a node's first message on a topic waits until its publisher is matched
#: to the readers named here, so the first tick reaches the recorder even when a loaded host
#: discovers the recorder's readers late)
EXPECTED_READERS_ENV = topics.EXPECTED_READERS_ENV
PR_SET_PDEATHSIG = 1      # <linux/prctl.h>


def _libc():
    if not sys.platform.startswith("linux"):
        return None
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    except OSError:
        return None


_LIBC = _libc()


def die_with_parent() -> None:
    """``preexec_fn`` of a child: SIGTERM to it when the process that started it dies (Linux;
    a no-op elsewhere). The child's SIGTERM handler (nodes/common.run) ends it cleanly. The
    setting is tied to the starting *thread*: start children from the main thread."""
    if _LIBC is not None:
        _LIBC.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)


def ros_environment(run_dir: Path, base: dict | None = None) -> dict:
    """Environment for node processes: loopback discovery unless the user chose a range."""
    env = dict(os.environ if base is None else base)
    if not env.get("ROS_AUTOMATIC_DISCOVERY_RANGE") and not env.get("ROS_LOCALHOST_ONLY"):
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("ROS_LOG_DIR", str(run_dir / "log"))
    if not env.get("AMENT_PREFIX_PATH"):
        env["AMENT_PREFIX_PATH"] = sys.prefix
    env["PYTHONUNBUFFERED"] = "1"
    return env


@dataclass
class NodeProcess:
    name: str
    module: str
    proc: subprocess.Popen
    log_path: Path
    stopped: bool = False
    #: the signal that ended it when SIGINT did not within its wait ("SIGTERM", "SIGKILL"; None:
    #: it stopped on SIGINT or by itself)
    escalated: str | None = None


@dataclass
class Launcher:
    run_dir: Path
    env: dict
    params_file: Path
    procs: list[NodeProcess] = field(default_factory=list)

    def start(self, name: str, module: str, remaps: dict[str, str] | None = None, *,
              prefix: list[str] | None = None, env: dict | None = None) -> NodeProcess:
        """Start ``python -m module`` with the run's params file; ``remaps`` {from: to} become
        ROS ``-r from:=to`` rules of that node. ``prefix``: a command that runs the node elsewhere
        and execs it (e.g. ``ip netns exec NS``: rfgun_ros.deploy.netns), ``env``: that node's
        environment instead of the launcher's."""
        log_path = self.run_dir / f"{name}.log"
        f = open(log_path, "ab")   # appended: a restarted node keeps its earlier life in the log
        cmd = [*(prefix or []), sys.executable, "-m", module, "--ros-args", "--params-file", str(self.params_file)]
        for src, dst in (remaps or {}).items():
            cmd += ["-r", f"{src}:={dst}"]
        proc = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                env=self.env if env is None else env, start_new_session=True,
                                preexec_fn=die_with_parent)
        f.close()
        np_ = NodeProcess(name, module, proc, log_path)
        self.procs.append(np_)
        return np_

    def expect_readers(self, expected_subs: dict[str, set[str]]) -> None:
        """Tell the nodes started from now on which readers each topic has (EXPECTED_READERS_ENV;
        ``expected_subs`` as graph_links gives it)."""
        self.env = dict(self.env, **{EXPECTED_READERS_ENV: json.dumps(
            {t: sorted(nodes) for t, nodes in sorted(expected_subs.items()) if nodes})})

    def dead(self) -> list[NodeProcess]:
        """Nodes that exited although nobody stopped them (plant_sim's exit 0 is its normal end)."""
        return [p for p in self.procs if not p.stopped and p.proc.poll() is not None
                and not (p.name == "plant_sim" and p.proc.returncode == 0)]

    def stop(self, names: list[str] | None = None, *, growing: list[Path] | None = None) -> None:
        """Stop nodes (all by default) in the given order: SIGINT, SIGTERM, SIGKILL, then reap.
        ``growing``: files the nodes write while they stop (the recorder's bag and log): after
        SIGINT they get up to RECORDER_STOP_WAIT_S as long as one of them grew within
        RECORDER_STALL_S."""
        todo = [p for p in self.procs if names is None or p.name in names]
        for sig, wait in ((signal.SIGINT, STOP_WAIT_S[0]), (signal.SIGTERM, STOP_WAIT_S[1]), (signal.SIGKILL, 5.0)):
            alive = [p for p in todo if p.proc.poll() is None]
            if not alive:
                break
            if sig != signal.SIGINT:
                _dump_stacks(alive)
            for p in alive:
                p.stopped = True
                if sig != signal.SIGINT:
                    p.escalated = signal.Signals(sig).name
                try:
                    os.killpg(p.proc.pid, sig)
                except ProcessLookupError:
                    pass
            t0 = time.monotonic()
            deadline = t0 + wait
            size, grew_at = _size(growing), t0
            while any(p.proc.poll() is None for p in alive):
                now = time.monotonic()
                if sig == signal.SIGINT and growing is not None:
                    current = _size(growing)
                    if current != size:
                        size, grew_at = current, now
                    if now - grew_at > max(wait, RECORDER_STALL_S) or now - t0 > RECORDER_STOP_WAIT_S:
                        break
                elif now >= deadline:
                    break
                time.sleep(0.05)
        for p in todo:
            p.stopped = True
            try:
                p.proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                pass

    def diagnose(self, lines: int = 25) -> str:
        """What each running node is doing: its threads' Python stacks (SIGUSR1, written to its
        log) and the last ``lines`` lines of every node's log; for the message of a failed wait."""
        _dump_stacks([p for p in self.procs if p.proc.poll() is None])
        return "\n".join(f"--- {p.name} ({'running' if p.proc.poll() is None else f'exit {p.proc.returncode}'}), "
                         f"{p.log_path}:\n{self.tail(p, lines)}" for p in self.procs)

    def report_unclean_stops(self, prog: str) -> list[NodeProcess]:
        """One message per node that did not end on SIGINT (it was terminated or killed: what it
        had not written is lost), with the last lines of its log, which hold the Python stacks of
        its threads at that moment (nodes.common.run dumps them on SIGUSR1). Returns those nodes."""
        unclean = [p for p in self.procs if p.escalated]
        for p in unclean:
            print(f"{prog}: node {p.name} did not stop on SIGINT within its wait "
                  f"(launcher.STOP_WAIT_S / RECORDER_STALL_S); it got {p.escalated}. Last lines of "
                  f"{p.log_path} (its threads' stacks at that moment):\n{self.tail(p, 40)}", file=sys.stderr)
        return unclean

    def stop_recorder_last(self, bag: Path | None = None) -> None:
        """Stop every node, the recorder (``mcap_recorder``) last so that it gets everything; it
        may take as long as it keeps writing ``bag`` (its backlog), up to RECORDER_STOP_WAIT_S."""
        self.stop([p.name for p in self.procs if p.name != "mcap_recorder"])
        rec = [p.log_path for p in self.procs if p.name == "mcap_recorder"]
        self.stop(["mcap_recorder"], growing=[*rec, *([bag] if bag is not None else [])])

    def report_died(self, prog: str, failed: list[NodeProcess]) -> None:
        """One message per node that died, with the last lines of its log (stderr)."""
        for p in failed:
            print(f"{prog}: node {p.name} died (exit code {p.proc.returncode}); last lines of {p.log_path}:\n"
                  f"{self.tail(p)}", file=sys.stderr)

    def logged(self, name: str, text: str) -> bool:
        """Whether node ``name``'s log holds ``text`` (a line a drill or a test waits for)."""
        p = next(p for p in self.procs if p.name == name)
        try:
            return text in p.log_path.read_text(errors="replace")
        except OSError:
            return False

    def tail(self, p: NodeProcess, lines: int = 15) -> str:
        try:
            text = p.log_path.read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join(text[-lines:])


def _dump_stacks(procs: list[NodeProcess], settle_s: float = 0.5) -> None:
    """Ask nodes that did not stop on SIGINT for their threads' Python stacks (SIGUSR1: the
    faulthandler of nodes.common.run writes them to the node's log) before they are terminated:
    the log then says where a node hung. Only the node's own process (its group may hold others
    that do not handle SIGUSR1: its default action ends a process)."""
    for p in procs:
        try:
            os.kill(p.proc.pid, signal.SIGUSR1)
        except ProcessLookupError:
            pass
    end = time.monotonic() + settle_s
    while time.monotonic() < end and any(p.proc.poll() is None for p in procs):
        time.sleep(0.05)


def _size(paths: list[Path] | None) -> int:
    """The summed size of files, bytes (0 for a missing one): it changes when one grows."""
    total = 0
    for path in paths or ():
        try:
            total += path.stat().st_size
        except OSError:
            pass
    return total


def graph_links(controllers: bool = True) -> tuple[dict[str, set[str]], dict[str, set[str]]]:
    """What the supervised graph shows when it is connected, before tick 0 (the checks of ``rfgun
    sim``): ({topic: subscriber nodes}, {topic: publisher nodes}). The recorder holds a
    subscription on every topic of the graph, every documented subscriber of a running node is
    there (topics.TOPICS), the LLRF emulator answers, the supervisor publishes the set point and
    (``controllers``) both managed controllers publish on the valve topic."""
    graph_topics = [t.name for t in topics.TOPICS if t.name != topics.SHADOW_VALVE_COMMAND
                    and (t.name != topics.MPC_PREDICTION or controllers)]
    if not controllers:
        graph_topics.remove(topics.VALVE_COMMAND)
        graph_topics.remove(topics.HEATER_COMMAND)
    exp_subs = {t: {topics.RECORDER} for t in graph_topics}
    running = {topics.PLANT, topics.LLRF, topics.RECORDER, topics.SUPERVISOR} | (
        set(topics.CONTROLLERS) if controllers else set())
    for t in topics.TOPICS:
        if t.name in exp_subs:
            exp_subs[t.name] |= set(t.subscribers) & running
    if not controllers:   # a set-point-only supervisor runs no planner (issue #11 inputs)
        for name in (*[topics.SENSOR_TOPICS[s] for s in topics.PLANNER_SENSORS], topics.FORWARD_POWER,
                     topics.LLRF_RF_STATE):
            exp_subs[name].discard(topics.SUPERVISOR)
    exp_pubs = {topics.FORWARD_POWER: {topics.LLRF}, topics.SETPOINT: {topics.SUPERVISOR}}
    if controllers:
        exp_pubs[topics.VALVE_COMMAND] = set(topics.COMMANDERS)
    return exp_subs, exp_pubs


def recorder_links() -> dict[str, set[str]]:
    """{topic: {the recorder}} for every topic of the graph (and /diagnostics): what a graph
    started piece by piece (a test's own) names to Launcher.expect_readers, so that the recorder
    gets each topic's first message whatever else the graph holds."""
    subs, _pubs = graph_links(controllers=True)
    return {t: {topics.RECORDER} for t in [*subs, topics.DIAGNOSTICS]}


def verify_recording(prog: str, bag: Path, stats_files) -> bool:
    """Compare every publisher's count (its stats file) with the bag, per topic: each loss is one
    error line naming topic, counts and the missing stamps (rfgun_ros.bag.verify). True if the
    bag holds every published message."""
    from rfgun_ros.bag.verify import check_bag
    from rfgun_ros.errors import BagError
    try:
        losses, published = check_bag(bag, stats_files)
    except (BagError, OSError, ValueError) as exc:
        print(f"{prog}: error: cannot compare the bag with the publishers' counts: {exc}", file=sys.stderr)
        return False
    for loss in losses:
        print(f"{prog}: error: {loss.line()}", file=sys.stderr)
    if losses:
        print(f"{prog}: error: the bag misses {sum(x.missing for x in losses)} of {sum(published.values())} "
              f"published messages on {len(losses)} topic(s)", file=sys.stderr)
    return not losses


def write_params(path: Path, params: dict[str, dict]) -> None:
    """One --params-file for the whole run (also the run's record of what was started)."""
    doc = {node: {"ros__parameters": p} for node, p in params.items()}
    path.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")


class GraphWatcher:
    """The launcher's own node: graph checks, plant start, progress from /diagnostics."""

    def __init__(self):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.signals import SignalHandlerOptions
        self.rclpy = rclpy
        # no rclpy signal handlers: Ctrl-C (SIGINT to the whole process group under a shell or
        # ``ros2 run``) is a KeyboardInterrupt for the command, which stops the nodes in order;
        # with rclpy's handler the context was shut down and spin raised ExternalShutdownException
        rclpy.init(args=["--ros-args", "-r", "__node:=rfgun_launcher"],
                   signal_handler_options=SignalHandlerOptions.NO)
        # ... but raised only between two spins, never inside rclpy: a KeyboardInterrupt that hit
        # rclpy's executor between entering and leaving its work tracker left it counted, and
        # try_shutdown() then waited for it for ever (CI-like run: `rfgun sim` ignored its Ctrl-C
        # and the test killed it after 60 s). SIGINT while watching sets a flag; spin() and
        # trigger() raise KeyboardInterrupt from it.
        self.interrupted = False
        self._old_sigint = None
        if threading.current_thread() is threading.main_thread():
            self._old_sigint = signal.signal(signal.SIGINT, self._on_sigint)
        self.node = rclpy.create_node("rfgun_launcher")
        self.progress = {}
        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diag, topics.qos("diagnostics"))

    def _on_diag(self, msg) -> None:
        for st in msg.status:
            if st.name == "rfgun/plant_sim":
                self.progress = {kv.key: kv.value for kv in st.values}

    def _on_sigint(self, _signum, _frame) -> None:
        self.interrupted = True

    def _check_interrupt(self) -> None:
        if self.interrupted:
            self.interrupted = False
            raise KeyboardInterrupt

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while True:
            self._check_interrupt()
            self.rclpy.spin_once(self.node, timeout_sec=max(0.0, min(0.05, end - time.monotonic())))
            if time.monotonic() >= end:
                self._check_interrupt()
                return

    def subscribers(self, topic: str) -> set[str]:
        return {i.node_name for i in self.node.get_subscriptions_info_by_topic(topic)}

    def publishers(self, topic: str) -> set[str]:
        return {i.node_name for i in self.node.get_publishers_info_by_topic(topic)}

    def missing_links(self, expected_subs: dict[str, set[str]], expected_pubs: dict[str, set[str]]) -> list[str]:
        out = []
        for t, nodes in expected_subs.items():
            miss = nodes - self.subscribers(t)
            out += [f"{n} not subscribed to {t}" for n in sorted(miss)]
        for t, nodes in expected_pubs.items():
            miss = nodes - self.publishers(t)
            out += [f"{n} not publishing {t}" for n in sorted(miss)]
        return out

    def trigger(self, service: str, timeout_s: float = 10.0, retry_s: float = 1.0) -> bool:
        """Call a std_srvs/Trigger service; True once it answered success.

        The request is repeated every ``retry_s``: Fast DDS may drop a service *response* while the
        client's response reader is not yet matched ("failed to send response (timeout)" in the
        server's log), and the start services here are idempotent.
        """
        from std_srvs.srv import Trigger
        cli = self.node.create_client(Trigger, service)
        try:
            if not cli.wait_for_service(timeout_sec=timeout_s):
                return False
            end = time.monotonic() + timeout_s
            while time.monotonic() < end:
                fut = cli.call_async(Trigger.Request())
                retry_at = time.monotonic() + retry_s
                while not fut.done() and time.monotonic() < min(retry_at, end):
                    self._check_interrupt()
                    self.rclpy.spin_once(self.node, timeout_sec=0.05)
                if fut.done():
                    return bool(fut.result().success)
            return False
        finally:
            self.node.destroy_client(cli)

    def start_plant(self, timeout_s: float = 10.0) -> bool:
        return self.trigger("/plant_sim/start", timeout_s)

    def close(self) -> None:
        """Destroy the node, shut rclpy down and give SIGINT back to Python (a Ctrl-C while the
        nodes are stopped then interrupts the stop, as before the watcher)."""
        self.node.destroy_node()
        self.rclpy.try_shutdown()
        if self._old_sigint is not None:
            signal.signal(signal.SIGINT, self._old_sigint)
            self._old_sigint = None
