"""mcap_recorder: records the graph's topics to MCAP like ``ros2 bag record -s mcap``.

Topics are discovered on a wall-clock timer (new ones picked up as they appear) and filtered
by include/exclude regular expressions; messages are written as the serialized CDR bytes from
the wire (``raw=True`` subscriptions, no decode), with ros2msg schemas from the installed
message definitions (rfgun_ros.bag), log time from the node clock (sim time under
``use_sim_time``), chunked and compressed. The file is closed completely on SIGINT/SIGTERM
(rclpy's signal handler ends the spin; ``destroy_node`` closes the writer) and never
overwritten.

A write error after the start (disk full, file size limit, I/O error; docs/faults.md) stops the
recording: one error naming the path and the OS error is logged, an ERROR diagnostic published,
every later message is dropped (counted ``dropped_after_error``), the file is cut back to its last
complete record and closed (readable with ``rfgun_ros.bag.read_raw_tolerant``; no summary), the
stats file is written and, ``error_linger_s`` wall seconds later, the node shuts itself down with
exit code 1 (a launcher sees it die).
"""
from __future__ import annotations

import re
import time

from rclpy._rclpy_pybind11 import RCLError
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidTopicNameException
from rclpy.validate_full_topic_name import validate_full_topic_name

from rfgun_ros import topics
from rosgraph_msgs.msg import Clock as ClockMsg

from rfgun_ros.bag import BagWriteError, BagWriter, qos_profiles_yaml
from rfgun_ros.bag.verify import cdr_stamp_ns
from rfgun_ros.errors import BagError, ConfigError
from rfgun_ros.bridge.pacing import lower_priority
from rfgun_ros.nodes.common import ERROR, OK, Param, ParamNode, nice_value, nonneg, positive, regex_list, run

#: most messages one subscription callback takes from the queues (see McapRecorder._drain)
DRAIN_MAX = 1000
_MSG_TYPE = re.compile(r"[A-Za-z][A-Za-z0-9_]*/msg/[A-Za-z][A-Za-z0-9_]*")


class McapRecorder(ParamNode):
    # (its first /diagnostics once waited 30 s for readers that had already stopped, in a callback:
    # the launcher killed it, the bag had no footer; nodes.common.ParamNode.WAIT_FOR_READERS)
    WAIT_FOR_READERS = False
    PARAMS = {
        "output": Param("", "bag file to write (.mcap); must not exist", read_only=True),
        "include": Param([".*"], "regular expressions of topics to record (any match)", regex_list),
        "exclude": Param(["^/parameter_events$"], "regular expressions of topics to skip", regex_list),
        "discovery_period_s": Param(0.1, "wall s between topic discovery passes", positive),
        "compression": Param("zstd", "chunk compression: zstd, lz4 or none", read_only=True),
        "chunk_size": Param(1 << 20, "chunk size in bytes", positive, read_only=True),
        "diagnostics_period_s": Param(5.0, "wall s between diagnostics messages", positive),
        "stats_file": Param("", "write per-topic recorded counts here (JSON) at exit"),
        "error_linger_s": Param(1.0, "wall s the node stays up after a write error (its ERROR diagnostic "
                                     "reaches the graph), then it exits with code 1", nonneg),
        "progress_every_ticks": Param(10, "publish the recorded /clock on /rfgun/recorder/progress every this "
                                      "many /clock messages (the plant's lockstep flow control; 0 = never)",
                                      lambda v: None if isinstance(v, int) and v >= 0 else "expected an integer >= 0"),
        "nice": Param(10, "CPU scheduling priority of the recorder's process, nice 0..19 (0 = unchanged): "
                      "lower than the control loop's, so that on a shared host the tick's critical path "
                      "(plant, LLRF, controller) gets the CPU first; the recorder is off that path (lockstep: "
                      "flow control waits for it; real time: KEEP_ALL readers queue for it). Measured on "
                      "2 cores, lockstep graph: 1.15-1.45x faster in 4 of 5 interleaved comparisons, 0.95x "
                      "in one (docs/speed.md)", nice_value, read_only=True),
        "write_delay_s": Param(0.0, "wall s slept before each write: emulates a slow disk (stress tests and "
                               "drills only; 0 in operation)", nonneg),
    }

    def __init__(self, **node_kwargs):
        super().__init__("mcap_recorder", **node_kwargs)
        out = self.p("output")
        if not out:
            raise ConfigError("parameter mcap_recorder.output = '': expected the path of the bag to write (.mcap)")
        try:
            self.writer = BagWriter(out, chunk_size=int(self.p("chunk_size")), compression=self.p("compression"))
        except BagError as exc:
            raise ConfigError(f"parameter mcap_recorder.output = {out!r}: {exc}") from None
        self.subs = {}
        self.received = 0               # messages handed to the subscription callbacks
        self.dropped_after_error = 0    # of those, arrived after a write error (not written)
        self._exit_timer = None
        self.wall = Clock(clock_type=ClockType.STEADY_TIME)
        self.clocks_written = 0
        self.last_clock_ns = 0
        self._now_ns = 0
        self.busy_s = 0.0        # wall s spent taking and writing messages (the write rate's denominator)
        self.use_sim_time = bool(self.get_parameter("use_sim_time").value)
        self.write_wall_s = [None, None]   # monotonic s of the first and the last write (write rate)
        self.write_delay_s = float(self.p("write_delay_s"))
        self.pub_progress = self.create_publisher(ClockMsg, topics.RECORDER_PROGRESS,
                                                  topics.topic_qos(topics.RECORDER_PROGRESS))
        self.create_timer(self.p("discovery_period_s"), self._discover, clock=self.wall)
        self.create_timer(self.p("diagnostics_period_s"), self._diag, clock=self.wall)
        self._discover()
        # last: start-up at the normal priority, then every thread (DDS included) niced; threads
        # started later inherit it
        self.get_logger().info(f"recording to {out}; {lower_priority(self.p('nice'))}")

    def _wanted(self, name: str) -> bool:
        inc = any(re.search(p, name) for p in self.p("include"))
        return inc and not any(re.search(p, name) for p in self.p("exclude"))

    def _discover(self) -> None:
        if self.writer.failed:
            return
        for name, types in self.get_topic_names_and_types():
            if name in self.subs or not self._wanted(name) or len(types) != 1:
                continue
            type_name = types[0]
            try:
                validate_full_topic_name(name)
            except InvalidTopicNameException:
                # (a non-ROS DDS participant can announce any name; rclpy refuses to subscribe)
                self.get_logger().warning(f"{name!r}: not a valid ROS topic name; not recorded")
                self.subs[name] = None
                continue
            cls = None
            if _MSG_TYPE.fullmatch(type_name):   # (only then import: the graph may announce anything)
                try:
                    cls = topics.msg_class(type_name)
                except (ImportError, AttributeError):
                    cls = None
            if not (isinstance(cls, type) and hasattr(cls, "_TYPE_SUPPORT")):   # a ROS 2 message class
                self.get_logger().warning(f"{name}: message type {type_name} not installed; not recorded")
                self.subs[name] = None
                continue
            spec = topics.TOPIC_BY_NAME.get(name)
            kind = spec.qos if spec else "data"
            # the recorder's reader keeps every sample it has not yet written (KEEP_ALL): a
            # recorder that falls behind holds them instead of overwriting the oldest
            # (docs/faults.md, "recorder losses"); the bag records the publishers' QoS
            qos = topics.recorder_qos(kind)
            rel, dur, hist, depth = topics.QOS_PROFILES[kind]
            try:
                sub = self.create_subscription(cls, name, lambda data, n=name: self._on_msg(n, data), qos, raw=True)
            except RCLError as exc:
                # the middleware refuses, e.g. this process already has the topic with another type
                # (/rosout, /diagnostics)
                self.get_logger().warning(f"{name} [{type_name}]: cannot subscribe ({exc}); not recorded")
                self.subs[name] = None
                continue
            try:   # (no message can arrive before this: callbacks run only when the node spins)
                self.writer.add_topic(name, type_name, qos_profiles_yaml(rel, dur, hist, depth))
            except BagError as exc:
                self.destroy_subscription(sub)
                if isinstance(exc, BagWriteError):
                    self._on_write_error(exc)
                    return
                self.get_logger().error(f"{name}: cannot record: {exc}")
                self.subs[name] = None
                continue
            self.subs[name] = sub
            self.get_logger().debug(f"recording {name} [{type_name}]")

    def _on_msg(self, name: str, data: bytes) -> None:
        # the node clock once per batch (rclpy's Clock.now costs ~8 us, as much as a write)
        t0 = time.perf_counter()
        self._now_ns = self.get_clock().now().nanoseconds
        self._record(name, data)
        self._drain(name)
        self.busy_s += time.perf_counter() - t0
        now = time.monotonic()
        if self.write_wall_s[0] is None:
            self.write_wall_s[0] = now
        self.write_wall_s[1] = now

    def _drain(self, name: str, limit: int | None = DRAIN_MAX) -> None:
        """Take what else waits on this topic's queue (at most DRAIN_MAX messages): a recorder that
        fell behind catches up in one executor round per batch instead of one per message
        (rclpy's wait set costs several times a write; bench/bench_recorder.py). The executor's
        round robin keeps the topics fair."""
        sub = self.subs.get(name)
        n = 0
        while limit is None or n < limit:
            n += 1
            if sub is None or self.writer.failed or self.writer.closed:
                return
            with sub.handle:
                got = sub.handle.take_message(sub.msg_type, True)
            if got is None:
                return
            self._record(name, got[0])

    def _record(self, name: str, data: bytes) -> None:
        self.received += 1
        if self.writer.failed:
            self.dropped_after_error += 1
            return
        # log time: the node clock (sim time), never before the last /clock written (the clock
        # callback may not have run yet within a drained batch)
        t = max(self._now_ns, self.last_clock_ns)
        if self.write_delay_s:
            time.sleep(self.write_delay_s)
        try:
            self.writer.write_raw(name, data, log_time_ns=t, publish_time_ns=t)
        except BagWriteError as exc:
            self._on_write_error(exc)
            return
        if name == topics.CLOCK:
            self.clocks_written += 1
            stamp = cdr_stamp_ns(bytes(data[:12]), "rosgraph_msgs/msg/Clock")
            if self.use_sim_time:
                self.last_clock_ns = max(self.last_clock_ns, stamp)
            every = self.p("progress_every_ticks")
            if every and self.clocks_written % every == 0:
                # flow control: the plant lets the graph run at most a window of ticks ahead of this
                msg = ClockMsg()
                msg.clock = topics.ns_to_stamp(stamp)
                self.publish(self.pub_progress, msg)

    def _lost_in_failed_write(self) -> int:
        written = self.writer.written_counts
        return sum(n - written[t] for t, n in self.writer.counts.items())

    def _on_write_error(self, exc: BagWriteError) -> None:
        """The first write error: report once, stop recording, exit after error_linger_s."""
        self.exit_code = 1
        written = sum(self.writer.written_counts.values())
        self.get_logger().error(
            f"{exc}; recording stopped: {written} messages are in the file, "
            f"{self._lost_in_failed_write()} of the failed chunk are lost, later messages are dropped; "
            f"the file ends at its last complete record (no summary: read it with read_raw_tolerant); "
            f"exiting with code 1 in {self.p('error_linger_s'):g} s")
        self._close_writer()
        self._diag()
        linger = float(self.p("error_linger_s"))
        if linger > 0:
            self._exit_timer = self.create_timer(linger, self._exit_after_error, clock=self.wall)
        else:
            self.done = True

    def _exit_after_error(self) -> None:
        self._exit_timer.cancel()
        self._diag()
        self.done = True

    def _close_writer(self) -> None:
        """Close the bag; a write error while finishing it (last chunk, summary) is reported."""
        if self.writer.closed:
            return
        already_failed = self.writer.failed
        try:
            self.writer.close()
        except BagWriteError as exc:
            if not already_failed:
                self.exit_code = 1
                self.get_logger().error(f"{exc} while finishing the bag: it has no summary (read it with "
                                        f"read_raw_tolerant); {sum(self.writer.written_counts.values())} "
                                        f"messages are in the file, {self._lost_in_failed_write()} lost")

    def _diag(self) -> None:
        values = {"messages": sum(self.writer.written_counts.values()), "topics": len(self.writer.counts),
                  "path": self.writer.path}
        if self.writer.failed:
            values.update(error=str(self.writer.error), lost_in_failed_write=self._lost_in_failed_write(),
                          dropped_after_error=self.dropped_after_error)
            self.publish_diagnostics(self.get_clock().now().nanoseconds, ERROR,
                                     f"recording stopped: {self.writer.error}", values)
        else:
            self.publish_diagnostics(self.get_clock().now().nanoseconds, OK, "recording", values)

    def shutdown_hook(self) -> None:
        # what arrived but is not yet written (a KEEP_ALL queue behind a stop signal): write it
        self._now_ns = self.get_clock().now().nanoseconds
        before, t_log = sum(self.writer.written_counts.values()), time.monotonic()
        for name in list(self.subs):
            while True:   # in batches, with a progress line a second (the launcher waits while it grows)
                n0 = self.received
                self._drain(name, limit=DRAIN_MAX)
                now = time.monotonic()
                if now - t_log >= 1.0:
                    t_log = now
                    self.get_logger().info(f"stopping: wrote {sum(self.writer.written_counts.values()) - before} "
                                           f"queued messages so far")
                if self.received - n0 < DRAIN_MAX:
                    break
        self._close_writer()
        error = self.writer.error
        try:
            self.write_stats(self.p("stats_file"), {
                "recorded": self.writer.written_counts, "path": self.writer.path,
                "received": self.received, "write_error": None if error is None else str(error),
                "lost_in_failed_write": self._lost_in_failed_write(),
                "write_span_s": (None if self.write_wall_s[0] is None
                                 else self.write_wall_s[1] - self.write_wall_s[0]),
                "write_busy_s": self.busy_s,
                "dropped_after_error": self.dropped_after_error})
        except OSError as exc:   # e.g. the same full disk
            self.exit_code = 1
            self.get_logger().error(f"cannot write the stats file {self.p('stats_file')}: {exc}")
        n = sum(self.writer.written_counts.values())
        if error is None:
            self.get_logger().info(f"closed {self.writer.path}: {n} messages")
        else:
            self.get_logger().info(f"closed {self.writer.path} after a write error: {n} messages in the file, "
                                   f"{self.dropped_after_error} dropped after the error")


def main(args=None) -> int:
    # until_done: after a write error the node ends itself (McapRecorder.done)
    return run(McapRecorder, args, until_done=True)


if __name__ == "__main__":
    raise SystemExit(main())
