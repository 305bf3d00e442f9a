"""mcap_recorder: records the graph's topics to MCAP like ``ros2 bag record -s mcap``.

Topics are discovered on a wall-clock timer (new ones picked up as they appear) and filtered
by include/exclude regular expressions; messages are written as the serialized CDR bytes from
the wire (``raw=True`` subscriptions, no decode), with ros2msg schemas from the installed
message definitions (rfgun_ros.bag), log time from the node clock (sim time under
``use_sim_time``), chunked and compressed. The file is closed completely on SIGINT/SIGTERM
(rclpy's signal handler ends the spin; ``destroy_node`` closes the writer) and never
overwritten.
"""
from __future__ import annotations

import re

from rclpy.clock import Clock, ClockType

from rfgun_ros import topics
from rfgun_ros.bag import BagWriter, qos_profiles_yaml
from rfgun_ros.errors import BagError, ConfigError
from rfgun_ros.nodes.common import OK, Param, ParamNode, positive, regex_list, run


class McapRecorder(ParamNode):
    PARAMS = {
        "output": Param("", "bag file to write (.mcap); must not exist", read_only=True),
        "include": Param([".*"], "regular expressions of topics to record (any match)", regex_list),
        "exclude": Param(["^/parameter_events$"], "regular expressions of topics to skip", regex_list),
        "discovery_period_s": Param(0.1, "wall s between topic discovery passes", positive),
        "compression": Param("zstd", "chunk compression: zstd, lz4 or none", read_only=True),
        "chunk_size": Param(1 << 20, "chunk size in bytes", positive, read_only=True),
        "diagnostics_period_s": Param(5.0, "wall s between diagnostics messages", positive),
        "stats_file": Param("", "write per-topic recorded counts here (JSON) at exit"),
    }

    def __init__(self):
        super().__init__("mcap_recorder")
        out = self.p("output")
        if not out:
            raise ConfigError("parameter mcap_recorder.output = '': expected the path of the bag to write (.mcap)")
        try:
            self.writer = BagWriter(out, chunk_size=int(self.p("chunk_size")), compression=self.p("compression"))
        except BagError as exc:
            raise ConfigError(f"parameter mcap_recorder.output = {out!r}: {exc}") from None
        self.subs = {}
        self.wall = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(self.p("discovery_period_s"), self._discover, clock=self.wall)
        self.create_timer(self.p("diagnostics_period_s"), self._diag, clock=self.wall)
        self._discover()
        self.get_logger().info(f"recording to {out}")

    def _wanted(self, name: str) -> bool:
        inc = any(re.search(p, name) for p in self.p("include"))
        return inc and not any(re.search(p, name) for p in self.p("exclude"))

    def _discover(self) -> None:
        for name, types in self.get_topic_names_and_types():
            if name in self.subs or not self._wanted(name) or len(types) != 1:
                continue
            type_name = types[0]
            try:
                cls = topics.msg_class(type_name)
            except (ImportError, AttributeError, ValueError):
                self.get_logger().warning(f"{name}: message type {type_name} not installed; not recorded")
                self.subs[name] = None
                continue
            spec = topics.TOPIC_BY_NAME.get(name)
            qos = topics.qos(spec.qos) if spec else topics.qos("data")
            rel, dur, hist, depth = topics.QOS_PROFILES[spec.qos if spec else "data"]
            try:
                self.writer.add_topic(name, type_name, qos_profiles_yaml(rel, dur, hist, depth))
            except BagError as exc:
                self.get_logger().error(f"{name}: cannot record: {exc}")
                self.subs[name] = None
                continue
            self.subs[name] = self.create_subscription(cls, name, lambda data, n=name: self._on_msg(n, data),
                                                       qos, raw=True)
            self.get_logger().debug(f"recording {name} [{type_name}]")

    def _on_msg(self, name: str, data: bytes) -> None:
        t = self.get_clock().now().nanoseconds
        self.writer.write_raw(name, data, log_time_ns=t, publish_time_ns=t)

    def _diag(self) -> None:
        self.publish_diagnostics(self.get_clock().now().nanoseconds, OK, "recording",
                                 {"messages": self.writer.message_count, "topics": len(self.writer.counts),
                                  "path": self.writer.path})

    def shutdown_hook(self) -> None:
        if not self.writer.closed:
            self.writer.close()
        self.write_stats(self.p("stats_file"), {"recorded": dict(self.writer.counts), "path": self.writer.path})
        self.get_logger().info(f"closed {self.writer.path}: {self.writer.message_count} messages")


def main(args=None) -> int:
    return run(McapRecorder, args)


if __name__ == "__main__":
    raise SystemExit(main())
