"""Glue shared by the node adapters: parameter declaration with validation, diagnostics,
publish counters, the executor and the Jazzy ``main()`` skeleton. Imports rclpy."""
from __future__ import annotations

import dataclasses
import faulthandler
import json
import math
import os
import re
import signal
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy._rclpy_pybind11 import RCLError
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNodeMixin, TransitionCallbackReturn
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from rfgun_ros import topics
from rfgun_ros.bag.verify import StampLog, cdr_stamp_ns, msg_stamp_ns
from rfgun_ros.errors import ConfigError
from rfgun_ros.resources import config_path
from rfgun_ros.supervision.inputs import MeasurementAssembler, SensorGuard
from rfgun_ros.supervision.sampling import LatestSamples, parse_max_ages, sample_instant
from rfgun_ros.supervision.valve import CommandHold, ValveMonitor

__all__ = ["MeasurementAssembler", "SensorGuard"]   # (re-exported: their home is rfgun_ros.supervision)

OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR
#: longest wall time a publisher's first message waits for its readers to be matched (ParamNode.publish)
FIRST_PUBLISH_WAIT_S = 2.0
#: ... and for the readers its launcher named (rfgun_ros.launcher.EXPECTED_READERS_ENV), which the
#: launcher saw in the graph before it started the plant: on a starved host a node may discover
#: them seconds later than the launcher did
EXPECTED_READERS_WAIT_S = 30.0
EXPECTED_READERS_ENV = topics.EXPECTED_READERS_ENV


def expected_readers(text: str | None) -> dict[str, frozenset[str]]:
    """{topic: subscriber node names} from the launcher's EXPECTED_READERS_ENV value ('' or None:
    none). A value that is not such a JSON object is a ConfigError naming it."""
    if not text:
        return {}
    try:
        doc = json.loads(text)
        if not isinstance(doc, dict) or not all(isinstance(v, list) and all(isinstance(n, str) for n in v)
                                                for v in doc.values()):
            raise ValueError("expected {topic: [node names]}")
    except ValueError as exc:
        raise ConfigError(f"environment variable {EXPECTED_READERS_ENV} = {text[:80]!r}: {exc}") from None
    return {str(t): frozenset(v) for t, v in doc.items()}


@dataclass(frozen=True)
class Param:
    """A declared ROS parameter: default, description (with unit), validator -> error text or None."""

    default: Any
    description: str
    check: Callable[[Any], str | None] | None = None
    read_only: bool = False


def positive(v) -> str | None:
    return None if isinstance(v, (int, float)) and math.isfinite(v) and v > 0 else "expected a positive number"


def nonneg(v) -> str | None:
    return None if isinstance(v, (int, float)) and math.isfinite(v) and v >= 0 else "expected a number >= 0"


def nice_value(v) -> str | None:
    """A process nice value for ``rfgun_ros.bridge.pacing.lower_priority`` (0 = unchanged)."""
    return None if isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= 19 else \
        "expected a nice value 0..19 (0 = unchanged)"


def fraction(v) -> str | None:
    return None if isinstance(v, (int, float)) and 0.0 <= v <= 1.0 else "expected a fraction in [0, 1]"


def regex_list(v) -> str | None:
    try:
        for pat in v:
            re.compile(pat)
    except (re.error, TypeError) as exc:
        return f"not a list of regular expressions ({exc})"
    return None


def parsed_by(parse: Callable[[str], Any], form: str) -> Callable[[Any], str | None]:
    """Validator of a string parameter that ``parse`` must accept (its ConfigError is the
    message); ``form`` describes the expected text, e.g. ``start_s:end_s[;...]``."""
    def check(v) -> str | None:
        if not isinstance(v, str):
            return f"expected a string {form}"
        try:
            parse(v)
        except ConfigError as exc:
            return str(exc)
        return None
    return check


def parse_window(item: str, what: str, t0: str, t1: str) -> tuple[float, float]:
    """``(start_s, end_s)`` of a fault window ``t0``/``t1`` (plant s, 0 <= start < end) of the
    entry ``item`` of the parameter ``what``; ConfigError naming the entry otherwise."""
    try:
        a, b = float(t0), float(t1)
    except ValueError:
        raise ConfigError(f"{what} entry {item!r}: start_s/end_s must be numbers in s") from None
    if not (math.isfinite(a) and math.isfinite(b) and 0 <= a < b):
        raise ConfigError(f"{what} entry {item!r}: expected 0 <= start_s < end_s (s)")
    return a, b


def one_of(*choices) -> Callable[[Any], str | None]:
    return lambda v: None if v in choices else f"expected one of {list(choices)}"


class ParamNode(Node):
    """A node whose parameters are declared from a spec and validated on every change."""

    PARAMS: dict[str, Param] = {}
    #: the first message on each topic waits for its readers (publish); the recorder does not: its
    #: own messages (diagnostics, flow-control progress) are superseded by the next ones, and a wait
    #: in its callbacks would hold up the recording itself
    WAIT_FOR_READERS = True
    done = False        # run(..., until_done=True) returns once this is True
    exit_code = 0

    def shutdown_hook(self) -> None:
        """Called once before destroy_node (write stats, close files)."""

    def __init__(self, name: str, **kwargs):
        super().__init__(name, **kwargs)
        for key, spec in self.PARAMS.items():
            self.declare_parameter(key, spec.default,
                                   ParameterDescriptor(description=spec.description, read_only=spec.read_only))
        errors = [self._check(key, self.get_parameter(key).value) for key in self.PARAMS]
        errors = [e for e in errors if e]
        if errors:
            raise ConfigError("; ".join(errors))
        self.add_on_set_parameters_callback(self._on_set)
        # the hook once the values are set (an on-set callback runs before: p() there gave the old
        # value, and a PID gain change took effect one change late)
        self.add_post_set_parameters_callback(lambda params: self.on_params_changed([p.name for p in params]))
        self._counts: dict[str, int] = {}
        self._stamps: dict[str, StampLog] = {}
        self._expected_readers = expected_readers(os.environ.get(EXPECTED_READERS_ENV))
        self._diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, topics.qos("diagnostics"))

    def p(self, key: str):
        return self.get_parameter(key).value

    def _check(self, key: str, value) -> str | None:
        spec = self.PARAMS.get(key)
        if spec is None or spec.check is None:
            return None
        err = spec.check(value)
        return f"parameter {self.get_name()}.{key} = {value!r}: {err} ({spec.description})" if err else None

    def _on_set(self, params) -> SetParametersResult:
        for prm in params:
            if prm.name in self.PARAMS and self.PARAMS[prm.name].read_only:
                return SetParametersResult(successful=False, reason=f"{prm.name} is read-only")
            err = self._check(prm.name, prm.value)
            if err:
                self.get_logger().warning(f"refused: {err}")
                return SetParametersResult(successful=False, reason=err)
        err = self.validate_request(params)
        if err:
            self.get_logger().warning(f"refused: {err}")
            return SetParametersResult(successful=False, reason=err)
        return SetParametersResult(successful=True)

    def validate_request(self, params) -> str | None:
        """Hook: a check of the whole change (combinations, state); None = accepted, else why not."""
        return None

    def on_params_changed(self, names: list[str]) -> None:
        """Hook: re-read changed parameters (validated and set: ``p()`` gives the new values)."""

    # ---- publish counting (the recorder test compares bag counts with these) ----------------
    def publish(self, pub, msg) -> None:
        """Publish and count (topic count and stamp, rfgun_ros.bag.verify): ``msg`` is a message
        object or its serialized CDR bytes. The first message of each publisher waits (at most
        FIRST_PUBLISH_WAIT_S) until the publisher is matched to every subscription this node's
        graph shows, and (at most EXPECTED_READERS_WAIT_S) to those its launcher named: a volatile
        writer does not deliver what it published before a reader matched, and on a loaded machine
        the recorder can match a node's publisher a moment after that node's first answer (the
        "first tick missing" start race, docs/faults.md)."""
        topic = pub.topic_name
        if topic not in self._counts and self.WAIT_FOR_READERS:
            self._wait_matched(pub)
        pub.publish(msg)
        self._counts[topic] = self._counts.get(topic, 0) + 1
        log = self._stamps.get(topic)
        if log is None:
            log = self._stamps[topic] = StampLog()
        if isinstance(msg, (bytes, bytearray, memoryview)):
            t = pub.msg_type
            log.add(cdr_stamp_ns(bytes(msg[:12]), f"{t.__module__.split('.')[0]}/msg/{t.__name__}"))
        else:
            log.add(msg_stamp_ns(msg))

    def wait_acked(self, timeout_s: float) -> None:
        """Wait (at most ``timeout_s`` wall s in all) until every reader acknowledged every message
        of this node's publishers."""
        end = time.monotonic() + timeout_s
        for pub in list(self.publishers):
            left = max(0.0, end - time.monotonic())
            try:
                pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))
            except RCLError:      # the context is gone already: nothing to wait for
                return

    def _wait_matched(self, pub) -> None:
        """Block until ``pub`` is matched to the subscriptions the graph shows (DDS threads do the
        matching; no spinning needed), at most FIRST_PUBLISH_WAIT_S wall s; if the launcher named
        this topic's readers, until those are in this node's graph and matched, at most
        EXPECTED_READERS_WAIT_S (then a warning naming the absent ones)."""
        topic = pub.topic_name
        want = self._expected_readers.get(topic, frozenset())
        t0 = time.monotonic()
        while True:
            matched = pub.get_subscription_count()
            ok_all = matched >= self.count_subscribers(topic)
            missing: set[str] = set()
            if want:
                infos = self.get_subscriptions_info_by_topic(topic)
                missing = set(want) - {i.node_name for i in infos}
                need = sum(1 for i in infos if i.node_name in want)
                ok_want = not missing and matched >= need
            else:
                ok_want = True
            waited = time.monotonic() - t0
            if ok_want and (ok_all or waited >= FIRST_PUBLISH_WAIT_S):
                break
            if STOP_SIGNALS:
                # stopping: the named readers may be gone already (nodes stop before the recorder);
                # waiting here would hold the node in this callback past the launcher's stop wait
                # (CI: the recorder's first /diagnostics, 5 s into a 30-tick run, waited 30 s for
                # the stopped supervisor and gateway and was killed, its bag without a footer)
                self.get_logger().info(f"first message on {topic}: stopping; published without waiting for "
                                       f"{', '.join(sorted(missing)) or 'the readers'}")
                break
            if waited >= (EXPECTED_READERS_WAIT_S if want else FIRST_PUBLISH_WAIT_S):
                if not ok_want:
                    self.get_logger().warning(
                        f"first message on {topic}: after {waited:.1f} s, "
                        + (f"{', '.join(sorted(missing))} not in the graph" if missing else
                           f"{matched} of the readers matched")
                        + "; publishing anyway (the recorder may miss the first messages)")
                break
            time.sleep(0.002)
        if waited > 0.005:
            self.get_logger().info(f"first message on {topic} waited {waited:.3f} s for its readers to "
                                   f"match ({pub.get_subscription_count()} of {self.count_subscribers(topic)})")

    def publish_diagnostics(self, stamp_ns: int, level: int, message: str, values: dict[str, Any],
                            part: str = "") -> None:
        """One DiagnosticStatus named ``rfgun/<node>`` (``rfgun/<node>/<part>`` if given)."""
        name = f"rfgun/{self.get_name()}" + (f"/{part}" if part else "")
        st = DiagnosticStatus(level=level, name=name, message=message,
                              hardware_id="rfgun", values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = topics.ns_to_stamp(stamp_ns)
        self.publish(self._diag_pub, arr)

    def write_stats(self, path: str, extra: dict | None = None) -> None:
        """Write the publish counts (and ``extra``) as JSON to ``path`` (no-op if empty)."""
        if not path:
            return
        # cpu_s: this process's CPU time (user + system, all threads incl. the DDS ones), s
        doc = {"node": self.get_name(), "published": dict(self._counts), "cpu_s": time.process_time(),
               "published_stamps": {t: log.as_json() for t, log in self._stamps.items()}, **(extra or {})}
        tmp = Path(path).with_suffix(".tmp")
        tmp.write_text(json.dumps(doc, indent=1), encoding="utf-8")
        os.replace(tmp, path)


def make_executor(node=None):
    """The executor of a node: rclpy's EventsExecutor (C++: no wait set rebuilt in Python per
    wake-up; about 3x less CPU per message on loopback, docs/control_system.md "Where a tick's time
    goes"), unless the node needs what this rclpy's EventsExecutor does not support -- the message
    info of its subscriptions (``node.message_info``: "SystemError: null argument to internal
    routine" on a two-argument callback), guard conditions ("RuntimeError: Guard conditions not
    supported"; the EPICS gateway wakes its executor with one) or exact timers on sim time
    (``node.sim_time_timers``: it skips periods when /clock steps) -- or ``RFGUN_EXECUTOR=single``
    asks for the SingleThreadedExecutor (bench/bench_graph.py compares both)."""
    if os.environ.get("RFGUN_EXECUTOR", "events") == "single" or getattr(node, "message_info", False) \
            or getattr(node, "sim_time_timers", False) or (node is not None and any(True for _ in node.guards)):
        return SingleThreadedExecutor()
    from rclpy.experimental import EventsExecutor
    return EventsExecutor()


#: the stop signals this process received (nodes.common.run's handlers append to it): a wait in a
#: callback (the first message's wait for its readers) ends at once when it is not empty
STOP_SIGNALS: list[int] = []

#: at exit, the longest wall time a node waits for its readers to acknowledge what it published:
#: in lockstep the recorder may be up to a flow-control window (100 ticks, about 1400 messages)
#: behind, which a starved host needs seconds to take (2 s lost the last 65 ticks of /clock in a
#: Ctrl-C test on a loaded machine); within the launcher's SIGINT wait (launcher.STOP_WAIT_S)
EXIT_ACK_WAIT_S = 10.0


#: Fast DDS reads its XML profile from this variable once, when the first participant is made
DDS_PROFILE_VAR = "FASTRTPS_DEFAULT_PROFILES_FILE"


def use_dds_profile(env) -> None:
    """Point ``env`` (os.environ, or a child's environment) at the shipped Fast DDS profile,
    config/fastdds.xml (reliable writers' heartbeat 0.2 s instead of 3 s: repairs after a lost
    datagram and the exit's wait for acknowledgements in a fraction of a tick), unless a profile
    is set already (a facility's own wins). Ignored by other RMWs."""
    if not env.get(DDS_PROFILE_VAR):
        env[DDS_PROFILE_VAR] = str(config_path("fastdds.xml"))


def run(node_factory: Callable[[], ParamNode], args=None, *, until_done: bool = False) -> int:
    """The Jazzy main(): init, spin (until ``node.done`` if asked), always destroy and shut down.

    A ConfigError at construction (bad parameter) is one line on stderr and exit code 2.
    SIGINT and SIGTERM end the spin between callbacks (own handlers instead of rclpy's, which
    shut the context down at once): the node then still runs ``shutdown_hook`` (the recorder
    writes what is queued), waits until its readers acknowledged what it published (at most
    EXIT_ACK_WAIT_S; a writer that goes away drops what a reader has not yet received) and only
    then is destroyed. SIGUSR1 writes the Python stacks of all threads to stderr (the node's log):
    the launcher asks for them before it terminates a node that did not stop on SIGINT.
    """
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    use_dds_profile(os.environ)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = STOP_SIGNALS
    stop.clear()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, _frame: stop.append(signum))
    node = executor = None
    try:
        node = node_factory()
        executor = make_executor(node)
        executor.add_node(node)
        while not stop and rclpy.ok() and not (until_done and node.done):
            executor.spin_once(timeout_sec=0.1)
    except ConfigError as exc:
        print(f"error: {exc}", flush=True)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if executor is not None:
            # no callback runs while the node takes what is queued and closes its files (the
            # recorder's shutdown_hook takes from its subscriptions itself)
            executor.shutdown(timeout_sec=EXIT_ACK_WAIT_S)
        if node is not None:
            node.shutdown_hook()
            node.wait_acked(EXIT_ACK_WAIT_S)
            node.destroy_node()
        rclpy.try_shutdown()
    return node.exit_code if node is not None else 1


SIGNALS = (*topics.SENSOR_NAMES, "setpoint", "actuators", "llrf")   # what a controller may sample


class ControllerNode(LifecycleNodeMixin, ParamNode):
    """Common adapter of the valve controllers: measurements in, one command per tick out.

    A managed (lifecycle) node: *configure* loads model and tuning (:meth:`configure_controller`),
    *activate* starts commanding (the first active tick resets the controller from the applied
    valve: bumpless), *deactivate* stops; an inactive controller keeps assembling the ticks but
    never publishes. ``initial_state`` (read-only) is where it starts: ``active`` (standalone, as
    before the supervisor), ``inactive`` (configured; the supervisor activates it) or
    ``unconfigured``. A tick that completed while inactive and is re-sent (the supervisor re-sends
    the set point after a fallback switch) is answered once active.

    Subclasses set ``REQUIRED``, implement ``make_controller()`` (an object with ``reset(valve)``
    and ``update(measurement) -> valve``), call :meth:`start_lifecycle` at the end of their
    ``__init__``, and optionally ``configure_controller``, ``before_update``, ``after_update``.
    """

    REQUIRED: tuple[str, ...] = ("t_g", "setpoint", "actuators")
    FRESH_ONLY: tuple[str, ...] = ()   # sampled timing: keys a held (already used) sample is missing for
    SENSOR_PARAMS = {
        "sensor_min_degC": Param(-50.0, "lowest physical temperature reading in degC (below: rejected)"),
        "sensor_max_degC": Param(200.0, "highest physical temperature reading in degC (above: rejected)"),
        "frozen_ticks": Param(30, "identical readings of a noisy sensor in a row that mark it frozen (0 = off)",
                              lambda v: None if isinstance(v, int) and v >= 0 else "expected an integer >= 0"),
        "sensor_wait_s": Param(1.0, "wall s to wait for the missing sensors of a tick once set point and "
                               "actuators are in; then they count as a dropout", positive),
        "sensor_warn_s": Param(3.0, "plant s a sensor may stay bad before the diagnostic goes to WARN", nonneg),
        "sensor_error_s": Param(20.0, "plant s a sensor may stay bad before the diagnostic goes to ERROR", nonneg),
        "valve_mismatch_tol": Param(1e-5, "valve fraction: |command of tick k-1 - applied readback at tick k| "
                                    "above this is a mismatch", positive),
        "valve_mismatch_ticks": Param(5, "consecutive mismatches that report the valve as not following (WARN)",
                                      lambda v: None if isinstance(v, int) and v >= 1 else "expected an integer >= 1"),
        "hold_average_s": Param(10.0, "plant s: while T_g is lost the command is the mean of this window's "
                                "commands (0 = the applied valve)", nonneg),
        "stale_after_s": Param(0.0, "wall s: a measurement older than this on arrival (DDS source vs reception "
                               "time; across hosts the clocks must be synchronized to a fraction of it) is not "
                               "answered: after a link outage the resent backlog is skipped, not worked through "
                               "(real time: one control period / rate_factor; 0 = answer every tick, lockstep)",
                               nonneg),
        "initial_state": Param("active", "lifecycle state at start: active (standalone), inactive (configured, "
                               "activated by the supervisor) or unconfigured",
                               one_of("active", "inactive", "unconfigured"), read_only=True),
        "timing": Param("lockstep", "lockstep: answer each tick when its messages are in (tied by stamp); "
                        "sampled: own timer every control period on the node clock, the latest sample of "
                        "each signal (plant_sim in realtime with command_timing latest)",
                        one_of("lockstep", "sampled"), read_only=True),
        "max_age_s": Param(2.5, "sampled: a signal older than this (node-clock s) is stale, i.e. a dropout "
                           "(2.5 control periods: one late or lost sample of a 1 s sensor is bridged, two are not)",
                           positive),
        "max_age_per_signal": Param("", "sampled: maximum ages of signals at another rate, 'signal:s;...' (e.g. "
                                    "'t_cw:12.5' for T_cw every 5 s: 2.5 of its periods), overriding max_age_s",
                                    read_only=True),
        "sample_phase_s": Param(0.1, "sampled: plant s after each period boundary t_k at which the controller "
                                "samples the readings stamped t_k and commands (the plant applies the command "
                                "from its stamp; the MPC models this delay). 0.1 s: the LLRF's answer of t_k is "
                                "in, and each 0.1 s of delay costs ~0.3 mK of peak after an RF step "
                                "(docs/control_system.md); on the node clock's grid (plant_sim clock_substeps)",
                                nonneg, read_only=True),
        "resample_phase_s": Param(0.3, "sampled: plant s after t_k of a second look at the readings of t_k; "
                                  "if readings came after the first sample (jitter longer than sample_phase_s) "
                                  "a controller that can (the MPC) revises its command once, stamped then; "
                                  "0 = off. 0.3 s: the latency bound of the gun's sensors (issue #12)",
                                  nonneg, read_only=True),
    }

    def __init__(self, name: str, **node_kwargs):
        self.PARAMS = {**self.SENSOR_PARAMS, **type(self).PARAMS}
        ParamNode.__init__(self, name, **node_kwargs)
        LifecycleNodeMixin.__init__(self, enable_communication_interface=True)
        self.active = False
        self.configured = False
        self.restart = True               # the next active tick resets the controller (bumpless)
        self.unanswered: tuple[int, tuple] | None = None   # (t_ns, completed tick) seen while inactive
        self.named: dict[int, str] = {}   # stamp -> commander named by the set point of that tick
        self.sampled = self.p("timing") == "sampled"
        parse_max_ages(self.p("max_age_per_signal"), SIGNALS)   # (ConfigError at start: exit 2)
        self.samples = None               # sampled: LatestSamples (created with the assembler's keys)
        self.sample_timer = None
        self.last_sample_ns = -1
        self.revised_ns = -1
        self.revisions = 0                # sampled: commands revised by a second look (resample_phase_s)
        self.late_samples = 0             # sampled: samples taken > 5 % of a period after the phase
        if not self.p("sensor_min_degC") < self.p("sensor_max_degC"):
            raise ConfigError(f"parameter {name}.sensor_min_degC/sensor_max_degC = {self.p('sensor_min_degC')}/"
                              f"{self.p('sensor_max_degC')} degC: expected min < max")
        from sensor_msgs.msg import JointState, Temperature
        q = topics.topic_qos
        self.pub_cmd = self.create_publisher(JointState, topics.VALVE_COMMAND, q(topics.VALVE_COMMAND))
        self.asm = MeasurementAssembler(self.REQUIRED)
        # stale_after_s > 0 at start: two-argument callbacks (rclpy passes the message info, with
        # the DDS time stamps) and the SingleThreadedExecutor; else one-argument callbacks, which
        # rclpy's EventsExecutor can deliver (make_executor: it cannot pass the message info)
        self.message_info = self.p("stale_after_s") > 0
        # sampled timing: a timer on the node clock (sim time); this rclpy's EventsExecutor skips
        # some of its periods when /clock steps (measured: 49 of 60 fired), so such a node keeps
        # the SingleThreadedExecutor (make_executor)
        self.sim_time_timers = self.sampled
        if self.message_info:
            for s in topics.SENSOR_NAMES:
                if s in self.REQUIRED:
                    self.create_subscription(Temperature, topics.SENSOR_TOPICS[s],
                                             lambda m, info, s=s: self._on_temp(s, m, info),
                                             q(topics.SENSOR_TOPICS[s]))
            self.create_subscription(Temperature, topics.SETPOINT, lambda m, info: self._on_temp("setpoint", m, info),
                                     q(topics.SETPOINT))
            self.create_subscription(JointState, topics.ACTUATORS, lambda m, info: self._on_act(m, info),
                                     q(topics.ACTUATORS))
        else:
            for s in topics.SENSOR_NAMES:
                if s in self.REQUIRED:
                    self.create_subscription(Temperature, topics.SENSOR_TOPICS[s], lambda m, s=s: self._on_temp(s, m),
                                             q(topics.SENSOR_TOPICS[s]))
            self.create_subscription(Temperature, topics.SETPOINT, lambda m: self._on_temp("setpoint", m),
                                     q(topics.SETPOINT))
            self.create_subscription(JointState, topics.ACTUATORS, self._on_act, q(topics.ACTUATORS))
        self.stale_messages = 0       # measurements older than stale_after_s on arrival: not used
        self.stale_since: int | None = None   # stamp of the first stale message of the current run
        self.stale_run = 0            # stale messages of the current run
        self.controller = None
        self.last_cmd = float("nan")
        self.last_answer_ns = -1
        self.ticks = 0
        self.next_diag_ns = 0
        sensors = [s for s in topics.SENSOR_NAMES if s in self.REQUIRED]
        self.guard = SensorGuard(sensors, self.p("sensor_min_degC"), self.p("sensor_max_degC"), self.p("frozen_ticks"))
        self.hold = CommandHold(self.p("hold_average_s"))   # T_g lost: the command is held
        self.last_applied = math.nan  # last valid applied-valve readback
        self.bad_inputs = 0           # ticks without a valid applied valve, non-finite controller outputs
        self.valve_mon = ValveMonitor(self.p("valve_mismatch_tol"), self.p("valve_mismatch_ticks"))
        self.pending: tuple[int, float] | None = None   # (t_ns, wall deadline) of a tick missing sensors
        self.sensor_level = 0
        self.next_sensor_diag_ns = 0
        from rclpy.clock import Clock, ClockType
        # wall clock: with use_sim_time the ROS clock stands still while the plant waits for us
        self.create_timer(0.02, self._check_pending, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _check(self, key: str, value) -> str | None:
        if key == "stale_after_s" and isinstance(value, (int, float)) and value > 0 \
                and not getattr(self, "message_info", True):
            return (f"parameter {self.get_name()}.stale_after_s = {value!r} s: refused, the node was started with "
                    "stale_after_s = 0 and subscribes without the message info it needs; set it at start")
        return super()._check(key, value)

    def _stale(self, t_ns: int, info) -> bool:
        """True if the message arrived more than ``stale_after_s`` after it was sent (a resent
        backlog after a link outage: answering it would only delay the answers to current ticks;
        the plant ignores answers to past ticks anyway). Counted; logged once per stale run (the
        end of the run is logged by the next answered tick)."""
        limit = self.p("stale_after_s")
        if not limit or info is None:
            return False
        if (info["received_timestamp"] - info["source_timestamp"]) * 1e-9 <= limit:
            return False
        self.stale_messages += 1
        if self.stale_since is None:
            self.stale_since = t_ns
            self.stale_run = 0
            self.get_logger().warning(f"measurements of t = {t_ns * 1e-9:.1f} s arrive older than stale_after_s = "
                                      f"{limit:g} s (a backlog after a link outage?): skipped, not answered")
        self.stale_run += 1
        return True

    def _on_temp(self, key: str, msg, info=None) -> None:
        t_ns = topics.stamp_to_ns(msg.header.stamp)
        if self._stale(t_ns, info):
            return
        if key == "setpoint":
            # the supervisor names the commander of the tick in the set point's frame_id (a
            # re-send after a fallback names the new one)
            self.named[t_ns] = msg.header.frame_id
            while len(self.named) > 8:
                del self.named[min(self.named)]
        self._feed(t_ns, key, {key: msg.temperature, key + "_var": msg.variance})

    def _on_act(self, msg, info=None) -> None:
        if self._stale(topics.stamp_to_ns(msg.header.stamp), info):
            return
        vals = {}
        for key, joint in (("valve_applied", "cold_water_valve"), ("heater", "heater"), ("pump", "pump")):
            v = topics.joint_value(msg, joint)
            if v is not None:
                vals[key] = v
        self._feed(topics.stamp_to_ns(msg.header.stamp), "actuators", vals)

    def _check_pending(self) -> None:
        if self.pending is not None and time.monotonic() >= self.pending[1]:
            t_ns = self.pending[0]
            self.pending = None
            res = self.asm.force(t_ns)   # a dropout: complete the tick without the missing sensors
            if res is not None:
                self._handle(t_ns, res)

    def _samples(self) -> LatestSamples:
        if self.samples is None:
            ages = parse_max_ages(self.p("max_age_per_signal"), SIGNALS)
            self.samples = LatestSamples(tuple(self.asm.required), self.FRESH_ONLY,
                                         {k: v for k, v in ages.items() if k in self.asm.required})
        return self.samples

    def _feed(self, t_ns: int, key: str, values: dict) -> None:
        if self.sampled:
            self._samples().add(t_ns, key, values)    # the timer takes the samples by their stamps
            return
        res = self.asm.add(t_ns, key, values)
        if res is None:
            if self.pending is None or self.pending[0] != t_ns:
                miss = self.asm.missing(t_ns)
                if miss and not miss & {"setpoint", "actuators"}:
                    self.pending = (t_ns, time.monotonic() + self.p("sensor_wait_s"))
            return
        if self.pending is not None and self.pending[0] <= t_ns:
            self.pending = None
        self._handle(t_ns, res, key)

    def ours(self, t_ns: int) -> bool:
        """This tick is ours to answer: its set point names this node, or no commander (a set point
        source that does not manage the controllers). Sampled: the latest set point's."""
        if self.sampled:
            named = self.named[max(self.named)] if self.named else None
        else:
            named = self.named.get(t_ns)
            if named is None and self.named and t_ns < min(self.named):
                # a tick older than the set points kept (the last 8): its commander is forgotten, and
                # it is stale -- an inactive controller's backlog completing after the switch to it
                # (measured: tick 1147 completed after the supervisor activated the MPC at 1156,
                # and the MPC handed over from that old state)
                return False
        return named is None or named not in topics.COMMANDERS or named == self.get_name()

    def _handle(self, t_ns: int, res, key: str = "") -> None:
        kind, payload = res
        if not (self.active and self.ours(t_ns)):
            # inactive, or active but the tick belongs to another commander (messages of ticks
            # before our activation still queued): never answered
            if kind == "new":
                self.unanswered = (t_ns, res)   # kept: answered if re-sent once we are active
                if self.controller is not None:
                    self.inactive_tick(payload)
            return
        if kind == "resent" and self.unanswered is not None and self.unanswered[0] == t_ns:
            res, self.unanswered = self.unanswered[1], None   # completed while inactive: answer it now
            kind, payload = res
        if kind == "resent":
            # repeat the answer once per re-send (keyed on the actuators, published last in a tick
            # and never subject to a sensor fault)
            if key == "actuators" and math.isfinite(self.last_cmd) and self.last_answer_ns == t_ns:
                self.publish(self.pub_cmd, topics.joint_state(t_ns, [topics.VALVE_JOINT], [self.last_cmd],
                                                              frame_id=self.get_name()))
            return
        m = self._validated(payload)
        v = m.valve_applied
        if math.isfinite(v) and 0.0 <= v <= 1.0:
            self.last_applied = v
        elif math.isfinite(self.last_applied):
            m = dataclasses.replace(m, valve_applied=self.last_applied)   # bad readback: the last good one
        else:
            self.bad_inputs += 1     # no valid applied valve ever: no bumpless start possible, no answer
            return
        self.unanswered = None
        self._check_valve(t_ns, m)
        self.hold.average_s = self.p("hold_average_s")
        if not (math.isfinite(m.t_g) and math.isfinite(m.setpoint)):
            cmd = self._hold(m)     # the gun temperature (or set point) is lost: hold, not stepped
        else:
            if self.controller is None or self.restart:
                if self.controller is None:
                    self.controller = self.make_controller()
                self.bumpless_start(m.valve_applied)   # bumpless start from the applied valve
                self.restart = False
                self.hold.resume()
                self.get_logger().info(f"first tick t = {m.t_s:.1f} s: starting from valve {m.valve_applied:.5f}")
            elif self.hold.holding:
                self.controller.reset(m.valve_applied)   # T_g is back: bumpless restart from the held valve
                self.get_logger().warning(f"t = {m.t_s:.1f} s: T_g valid again; resuming from valve "
                                          f"{m.valve_applied:.5f}")
            self.hold.resume()
            self.before_update(m)
            cmd = float(self.controller.update(m))
            if not math.isfinite(cmd):       # never publish garbage: hold instead (counted)
                self.bad_inputs += 1
                cmd = self._hold(m)
            cmd = min(max(cmd, 0.0), 1.0)
            self.hold.record(m.t_s, cmd)
        self.last_cmd = cmd
        self.last_answer_ns = t_ns
        self.valve_mon.answered(t_ns, cmd)
        self.ticks += 1
        if self.stale_since is not None:
            self.get_logger().warning(f"t = {m.t_s:.1f} s: measurements fresh again; {self.stale_run} stale ones "
                                      f"skipped since t = {self.stale_since * 1e-9:.1f} s")
            self.stale_since = None
        # frame_id = this node's name: the plant applies only its configured controller's commands
        self.publish(self.pub_cmd, topics.joint_state(t_ns, [topics.VALVE_JOINT], [cmd], frame_id=self.get_name()))
        if not self.hold.holding:
            self.after_update(t_ns, m, cmd)

    @property
    def holding(self) -> bool:
        return self.hold.holding

    @property
    def held_ticks(self) -> int:
        return self.hold.held_ticks

    def _validated(self, m):
        """The measurement with every rejected sensor reading replaced by NaN; diagnostics."""
        good = self.guard.check(m.t_s, self.asm.last_raw)
        if any(not math.isfinite(v) for v in good.values()):
            m = dataclasses.replace(m, **good)
        t_ns = topics.seconds_to_ns(m.t_s)
        level, text = self.guard.level(m.t_s, self.p("sensor_warn_s"), self.p("sensor_error_s"))
        if level != self.sensor_level or t_ns >= self.next_sensor_diag_ns:
            if level != self.sensor_level:
                text_log = f"t = {m.t_s:.1f} s: sensors {('OK', 'WARN', 'ERROR')[level]}: {text}"
                if level == 0:
                    self.get_logger().info(text_log)
                else:
                    self.get_logger().warning(text_log)
            self.sensor_level = level
            self.next_sensor_diag_ns = t_ns + topics.seconds_to_ns(self.p("diagnostics_period_s"))
            self.publish_diagnostics(t_ns, (OK, WARN, ERROR)[level], text + ("; holding valve" if self.holding else ""),
                                     {"holding": self.holding, "held_ticks": self.held_ticks,
                                      **{k: v for k, v in self.guard.counts.items() if v}}, part="sensors")
        return m

    def _check_valve(self, t_ns: int, m) -> None:
        """Stuck valve (rfgun_ros.supervision.valve.ValveMonitor): ``valve_mismatch_ticks``
        consecutive differences are reported (WARN on ``rfgun/<node>/valve``), as is the recovery."""
        if self.sampled:
            return   # (sampled: the readback is not tied to our previous command's tick; not judged)
        mon = self.valve_mon
        mon.tol, mon.run_ticks = self.p("valve_mismatch_tol"), self.p("valve_mismatch_ticks")
        changed = mon.check(t_ns, m.valve_applied, topics.seconds_to_ns(1.5 * self._period_s()))
        if changed is None or not (changed or (mon.fault and t_ns >= self.next_sensor_diag_ns)):
            return
        fault = mon.fault
        text = (f"valve not following: commanded {mon.last_answer[1]:.5f}, reported {m.valve_applied:.5f} "
                f"for {mon.run} ticks" if fault else "valve follows the commands")
        if changed and fault:
            self.get_logger().warning(f"t = {m.t_s:.1f} s: {text}")
        elif changed:
            self.get_logger().info(f"t = {m.t_s:.1f} s: {text}")
        self.publish_diagnostics(t_ns, WARN if fault else OK, text,
                                 {"mismatch_ticks": mon.mismatch_ticks, "run": mon.run}, part="valve")

    def _period_s(self) -> float:
        return float(self.p("period_s")) if "period_s" in self.PARAMS else 1.0

    def _hold(self, m) -> float:
        """The command while T_g is lost: the mean of the last commands (or the applied valve)."""
        value, started = self.hold.hold(m.valve_applied)
        if started:
            self.get_logger().warning(f"t = {m.t_s:.1f} s: T_g lost; holding valve {value:.5f}")
        return value

    # ---- sampled timing ------------------------------------------------------------------------
    def _on_sample(self) -> None:
        """Sampled: at t_k + sample_phase_s (node clock) the measurement of t_k from the readings
        by their stamps (rfgun_ros.supervision.sampling; stale = missing), handled as a new tick
        with the lockstep rules; the command is stamped with the sample instant (now)."""
        now_ns = self.get_clock().now().nanoseconds
        period_ns = topics.seconds_to_ns(self._period_s())
        t_ns = sample_instant(now_ns, period_ns, topics.seconds_to_ns(self.p("sample_phase_s")))
        if t_ns <= self.last_sample_ns or t_ns < 0:
            self._check_resample(now_ns)
            return
        self.last_sample_ns = t_ns
        self.revised_ns = -1
        late = now_ns - t_ns - topics.seconds_to_ns(self.p("sample_phase_s"))
        if late > period_ns // 20:
            self.late_samples += 1     # the clock stepped past the phase (coarse /clock, or this node late)
            if self.late_samples == 1:
                self.get_logger().warning(f"t = {t_ns * 1e-9:.1f} s: sampled {late * 1e-9:.2f} s after "
                                          f"sample_phase_s = {self.p('sample_phase_s')} s (the node clock steps "
                                          "coarser than the phase, or this node runs late); counted")
        m = self._samples().sample(t_ns, topics.seconds_to_ns(self.p("max_age_s")))
        self.asm.last_raw = self.samples.last_raw     # what the sensor guard checks
        self._handle(now_ns, ("new", m))

    def _check_resample(self, now_ns: int) -> None:
        """Sampled, ``resample_phase_s`` > 0: once per period, at t_k + resample_phase_s, the
        readings of t_k that came after the sample revise the command (:meth:`revise_command`)."""
        phase = self.p("resample_phase_s")
        t_ns = self.last_sample_ns
        if not phase or t_ns < 0 or self.revised_ns == t_ns or now_ns < t_ns + topics.seconds_to_ns(phase) \
                or now_ns >= t_ns + topics.seconds_to_ns(self._period_s()):
            return
        self.revised_ns = t_ns
        if not (self.active and self.ours(now_ns)) or self.hold.holding or self.restart \
                or self.last_answer_ns < t_ns:
            return
        m, fresh = self.previous_sample(None, t_ns)
        if fresh <= self.samples.fresh:
            return                                    # nothing new since the sample
        cmd = self.revise_command(m, fresh)
        if cmd is None or not math.isfinite(cmd):
            return
        cmd = min(max(float(cmd), 0.0), 1.0)
        self.revisions += 1
        self.last_cmd = cmd
        self.last_answer_ns = now_ns
        self.publish(self.pub_cmd, topics.joint_state(now_ns, [topics.VALVE_JOINT], [cmd], frame_id=self.get_name()))

    def revise_command(self, m, fresh) -> float | None:
        """Hook (sampled): the command for the measurement ``m`` of the last sample, now with more
        readings (``fresh``: the value names stamped with its time); None = keep the command."""
        return None

    def previous_sample(self, m, t_ns: int | None = None):
        """Sampled: the measurement of the period before ``m`` (or of ``t_ns``) with every reading
        that has arrived by now (the ones after its sample included), non-finite or out-of-range
        readings NaN; and the names of its fresh values (stamped with its time)."""
        if t_ns is None:
            t_ns = topics.seconds_to_ns(m.t_s) - topics.seconds_to_ns(self._period_s())
        prev = self.samples.sample(t_ns, topics.seconds_to_ns(self.p("max_age_s")), count=False)
        lo, hi = self.p("sensor_min_degC"), self.p("sensor_max_degC")
        bad = {k: math.nan for k in topics.SENSOR_NAMES
               if not (math.isfinite(getattr(prev, k)) and lo <= getattr(prev, k) <= hi)}
        return (dataclasses.replace(prev, **bad) if bad else prev), self.samples.look_fresh

    def _start_sampling(self) -> None:
        if self.sampled and self.sample_timer is None:
            phase, period = self.p("sample_phase_s"), self._period_s()
            if not phase < period:
                raise ConfigError(f"parameter {self.get_name()}.sample_phase_s = {phase} s: expected < the control "
                                  f"period {period} s")
            # the node clock (use_sim_time: the plant's /clock); the timer fires on every clock step
            # (a fraction of the period) and samples once per period at t_k + sample_phase_s
            self.sample_timer = self.create_timer(period / 100.0, self._on_sample)
            self.get_logger().info(f"timing sampled: every {period} s at phase {phase} s (node clock), "
                                   f"max age {self.p('max_age_s')} s")

    # ---- lifecycle -------------------------------------------------------------------------------
    def start_lifecycle(self) -> None:
        """Go to ``initial_state``. Configuring here raises ConfigError on a bad model or tuning
        (exit 2 at start, as for any bad parameter)."""
        init = self.p("initial_state")
        if init == "unconfigured":
            return
        self.configure_controller()
        self.configured = True
        self.trigger_configure()
        if init == "active":
            self.trigger_activate()

    def configure_controller(self) -> None:
        """Load model and tuning and build the controller (ConfigError if they are bad)."""
        self.controller = self.make_controller()

    def on_configure(self, state) -> TransitionCallbackReturn:
        if not self.configured:
            try:
                self.configure_controller()
            except ConfigError as exc:
                self.get_logger().error(f"configure failed: {exc}")
                return TransitionCallbackReturn.FAILURE
            self.configured = True
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state) -> TransitionCallbackReturn:
        try:
            self.before_activate()
            self._start_sampling()
        except ConfigError as exc:
            self.get_logger().error(f"activate failed: {exc}")
            return TransitionCallbackReturn.FAILURE
        self.active = True
        self.restart = True               # bumpless: reset from the applied valve at the next tick
        self.hold = CommandHold(self.p("hold_average_s"))
        self.get_logger().info("activated: commanding from the next tick")
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        self.active = False
        self.get_logger().info("deactivated: no more commands")
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        self.active = False
        self.configured = False
        self.controller = None
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        self.active = False
        return TransitionCallbackReturn.SUCCESS

    def inactive_tick(self, m) -> None:
        """Hook: a completed tick while inactive (no command may be published)."""

    def bumpless_start(self, valve: float) -> None:
        """Start commanding from the applied ``valve`` (default: the controller's reset)."""
        self.controller.reset(valve)

    def before_activate(self) -> None:
        """Hook: apply tuning accepted while inactive (ConfigError refuses the activation)."""

    def make_controller(self):
        raise NotImplementedError

    def before_update(self, m) -> None:
        """Hook: called with the validated measurement just before the controller is stepped."""

    def after_update(self, t_ns: int, m, cmd: float) -> None:
        """Hook for diagnostics and extra topics."""

    def extra_stats(self) -> dict:
        """Hook: more entries for the stats file."""
        return {}

    def shutdown_hook(self) -> None:
        self.write_stats(self.p("stats_file"), {**self.extra_stats(), "ticks": self.ticks, "held_ticks": self.held_ticks,
                                                "sensor_faults": {k: v for k, v in self.guard.counts.items() if v},
                                                "sensor_unconnected_ticks": {k: v for k, v in
                                                                             self.guard.unconnected.items() if v},
                                                "bad_inputs": self.bad_inputs, "stale_messages": self.stale_messages,
                                                **({"sampled": {"revisions": self.revisions,
                                                                "late_samples": self.late_samples,
                                                                "stale": self.samples.stale if self.samples else {},
                                                                "stale_late": self.samples.late if self.samples else {}}}
                                                   if self.sampled else {}),
                                                "valve_mismatch_ticks": self.valve_mon.mismatch_ticks})

