"""Glue shared by the node adapters: parameter declaration with validation, diagnostics,
publish counters, the executor and the Jazzy ``main()`` skeleton. Imports rclpy."""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy._rclpy_pybind11 import RCLError
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from rfgun_ros import topics
from rfgun_ros.errors import ConfigError
from rfgun_ros.loop import Measurement

OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR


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


def fraction(v) -> str | None:
    return None if isinstance(v, (int, float)) and 0.0 <= v <= 1.0 else "expected a fraction in [0, 1]"


def one_of(*choices) -> Callable[[Any], str | None]:
    return lambda v: None if v in choices else f"expected one of {list(choices)}"


class ParamNode(Node):
    """A node whose parameters are declared from a spec and validated on every change."""

    PARAMS: dict[str, Param] = {}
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
        self._counts: dict[str, int] = {}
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
        self.on_params_changed([p.name for p in params])
        return SetParametersResult(successful=True)

    def on_params_changed(self, names: list[str]) -> None:
        """Hook: re-read changed parameters (they are already validated)."""

    # ---- publish counting (the recorder test compares bag counts with these) ----------------
    def publish(self, pub, msg) -> None:
        pub.publish(msg)
        self._counts[pub.topic_name] = self._counts.get(pub.topic_name, 0) + 1

    def publish_diagnostics(self, stamp_ns: int, level: int, message: str, values: dict[str, Any]) -> None:
        st = DiagnosticStatus(level=level, name=f"rfgun/{self.get_name()}", message=message,
                              hardware_id="rfgun", values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = topics.ns_to_stamp(stamp_ns)
        self.publish(self._diag_pub, arr)

    def write_stats(self, path: str, extra: dict | None = None) -> None:
        """Write the publish counts (and ``extra``) as JSON to ``path`` (no-op if empty)."""
        if not path:
            return
        doc = {"node": self.get_name(), "published": dict(self._counts), **(extra or {})}
        tmp = Path(path).with_suffix(".tmp")
        tmp.write_text(json.dumps(doc, indent=1), encoding="utf-8")
        os.replace(tmp, path)


def make_executor():
    """SingleThreadedExecutor. (rclpy.experimental.EventsExecutor of this rclpy delivered no
    callbacks to these nodes in a lockstep smoke test and ignored SIGINT, so it is not used.)"""
    return SingleThreadedExecutor()


def run(node_factory: Callable[[], ParamNode], args=None, *, until_done: bool = False) -> int:
    """The Jazzy main(): init, spin (until ``node.done`` if asked), always destroy and shut down.

    A ConfigError at construction (bad parameter) is one line on stderr and exit code 2.
    """
    rclpy.init(args=args)
    node = None
    try:
        node = node_factory()
        executor = make_executor()
        executor.add_node(node)
        if until_done:
            while rclpy.ok() and not node.done:
                executor.spin_once(timeout_sec=0.1)
        else:
            executor.spin()
    except ConfigError as exc:
        print(f"error: {exc}", flush=True)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError:
        # a signal (SIGINT/SIGTERM) shut the context down while the executor built its wait
        # set: that is the external shutdown, not a failure; anything else is re-raised
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.shutdown_hook()
            node.destroy_node()
        rclpy.try_shutdown()
    return node.exit_code if node is not None else 1


class MeasurementAssembler:
    """Collects the messages of one tick (same stamp) into a :class:`rfgun_ros.loop.Measurement`.

    ``required``: sensor names of topics.SENSOR_NAMES plus 'setpoint' and 'actuators'. Missing
    optional sensors are NaN. A stamp at or before the last completed one is a re-sent tick:
    :meth:`add` then returns ``("resent", t_ns)`` so the node can repeat its answer unchanged.
    """

    def __init__(self, required: tuple[str, ...]):
        self.required = frozenset(required)
        self.partial: dict[int, dict[str, float]] = {}
        self.last_ns = -1

    def add(self, t_ns: int, key: str, values: dict[str, float]):
        if t_ns <= self.last_ns:
            return ("resent", t_ns) if (t_ns == self.last_ns and key in self.required) else None
        d = self.partial.setdefault(t_ns, {"_keys": set()})
        d.update(values)
        d["_keys"].add(key)
        if not self.required <= d["_keys"]:
            return None
        del self.partial[t_ns]
        for k in [k for k in self.partial if k < t_ns]:
            del self.partial[k]
        self.last_ns = t_ns
        nan = float("nan")
        g = d.get
        return ("new", Measurement(t_ns * 1e-9, g("t_g", nan), g("t_1", nan), g("t_2", nan), g("t_3", nan),
                                   g("t_4", nan), g("t_cw", nan), g("setpoint", nan), g("valve_applied", nan),
                                   g("heater", nan), g("pump", nan), nan, nan))


class ControllerNode(ParamNode):
    """Common adapter of the valve controllers: measurements in, one command per tick out.

    Subclasses set ``REQUIRED`` and implement ``make_controller()`` (an object with
    ``reset(valve)`` and ``update(measurement) -> valve``) and optionally ``after_update``.
    """

    REQUIRED: tuple[str, ...] = ("t_g", "setpoint", "actuators")

    def __init__(self, name: str):
        super().__init__(name)
        from sensor_msgs.msg import JointState, Temperature
        q = topics.topic_qos
        self.pub_cmd = self.create_publisher(JointState, topics.VALVE_COMMAND, q(topics.VALVE_COMMAND))
        self.asm = MeasurementAssembler(self.REQUIRED)
        for s in topics.SENSOR_NAMES:
            if s in self.REQUIRED:
                self.create_subscription(Temperature, topics.SENSOR_TOPICS[s],
                                         lambda m, s=s: self._on_temp(s, m), q(topics.SENSOR_TOPICS[s]))
        self.create_subscription(Temperature, topics.SETPOINT, lambda m: self._on_temp("setpoint", m),
                                 q(topics.SETPOINT))
        self.create_subscription(JointState, topics.ACTUATORS, self._on_act, q(topics.ACTUATORS))
        self.controller = None
        self.last_cmd = float("nan")
        self.ticks = 0
        self.next_diag_ns = 0

    def _on_temp(self, key: str, msg) -> None:
        self._feed(topics.stamp_to_ns(msg.header.stamp), key, {key: msg.temperature})

    def _on_act(self, msg) -> None:
        vals = {}
        for key, joint in (("valve_applied", "cold_water_valve"), ("heater", "heater"), ("pump", "pump")):
            v = topics.joint_value(msg, joint)
            if v is not None:
                vals[key] = v
        self._feed(topics.stamp_to_ns(msg.header.stamp), "actuators", vals)

    def _feed(self, t_ns: int, key: str, values: dict) -> None:
        res = self.asm.add(t_ns, key, values)
        if res is None:
            return
        kind, payload = res
        if kind == "resent":
            if key == "t_g" and math.isfinite(self.last_cmd):  # repeat the answer once per re-send
                self.publish(self.pub_cmd, topics.joint_state(t_ns, [topics.VALVE_JOINT], [self.last_cmd]))
            return
        m = payload
        if self.controller is None:
            self.controller = self.make_controller()
            self.controller.reset(m.valve_applied)   # bumpless start from the applied valve
            self.get_logger().info(f"first tick t = {m.t_s:.1f} s: starting from valve {m.valve_applied:.5f}")
        cmd = float(self.controller.update(m))
        self.last_cmd = cmd
        self.ticks += 1
        self.publish(self.pub_cmd, topics.joint_state(t_ns, [topics.VALVE_JOINT], [cmd]))
        self.after_update(t_ns, m, cmd)

    def make_controller(self):
        raise NotImplementedError

    def after_update(self, t_ns: int, m, cmd: float) -> None:
        """Hook for diagnostics and extra topics."""

    def shutdown_hook(self) -> None:
        self.write_stats(self.p("stats_file"), {"ticks": self.ticks})

