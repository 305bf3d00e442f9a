"""epics_gateway: the gun as EPICS Channel Access process variables (issue #13, items 2-3).

The PV map is config/epics_pvs.yaml (rfgun_ros.bridge.signal_map: names, sources, types, units,
precision, alarm limits, deadband and rate per PV; validated at start). This node is the thin ROS
adapter: it subscribes to every topic the map reads, to /diagnostics and to the supervisor's
/parameter_events, turns each message into PV updates (signal_map.to_update) and hands them to
the Channel Access server (rfgun_ros.bridge.ca_server.CaServer), which runs caproto's asyncio
server in its own thread -- the ROS executor never waits for a CA client.

Keeping off the control loop's back (rfgun_ros.bridge.pacing, docs/control_system.md): a topic
whose PVs all have a rate limit is *paced* -- its subscription keeps only the newest sample
(BEST_EFFORT, KEEP_LAST 1) and, after a take, stays out of the executor's wait set until the PVs' interval
has passed (:class:`PacedGroup`), so a fast lockstep run costs the gateway the map's rates, not
the tick rate; and the whole process runs at a lower CPU priority (``nice``), so that the
loop's processes always get the CPU first on a shared host.

Puts: only the PVs the map marks writable (set point and mode request) accept them; each becomes
one rcl_interfaces/srv/SetParametersAtomically call on ``/<supervisor_node>`` with
``requested_by = "epics:<user>@<host>"`` (as the CA client announced them) and the parameter, so
the supervisor applies its own bounds, ramp and audit. Its refusal is the put's error (with the
reason); no supervisor, or no answer within ``request_timeout_s``, is a refusal too.

Network: the server listens on ``interfaces`` only (default EPICS_CAS_INTF_ADDR_LIST, else
127.0.0.1; 0.0.0.0 is refused) at UDP/TCP port ``server_port``; beacons go to those interfaces.
Start: ``ros2 run rfgun_ros epics_gateway --ros-args --params-file FILE`` or ``rfgun sim
--epics-port PORT``.
"""
from __future__ import annotations

import concurrent.futures
import os
import queue
import time

from rcl_interfaces.msg import Parameter, ParameterEvent, ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParametersAtomically
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy._rclpy_pybind11 import RCLError
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.qos import HistoryPolicy, ReliabilityPolicy, qos_profile_parameter_events

from diagnostic_msgs.msg import DiagnosticArray

from rfgun_ros import topics
from rfgun_ros.bridge.ca_server import CaServer, check_port, parse_interfaces
from rfgun_ros.bridge.pacing import Pacer, lower_priority, restore_priority, topic_interval_s
from rfgun_ros.bridge.signal_map import (DiagnosticSource, PvSpec, diagnostic_value,
                                         load_signal_map, message_value, to_update)
from rfgun_ros.errors import ConfigError
from rfgun_ros.nodes.common import ERROR, OK, WARN, Param, ParamNode, nice_value, positive, run

DEFAULT_INTERFACE = "127.0.0.1"

#: the gateway's subscriptions without QoS event handlers (rclpy's defaults add two per
#: subscription, incompatible QoS and type, to every wait set): the single-threaded executor
#: rebuilds its wait set in Python at every wake-up, and 34 such waitables made that the
#: gateway's main cost (74 % of a core in a real-time graph at 20x, 9 % without them:
#: docs/control_system.md). Lost: rclpy's warning on an incompatible QoS -- the paced readers
#: are best-effort and volatile, which every writer matches; a PV whose source never matches
#: goes INVALID/TIMEOUT after its stale_s
NO_EVENTS = SubscriptionEventCallbacks(use_default_callbacks=False)


def _port(v) -> str | None:
    return check_port(v)


def _beacon_port(v) -> str | None:
    return None if v == 0 else check_port(v)


class PacedGroup(ReentrantCallbackGroup):
    """Callback group of the paced subscriptions: one is waited on only once its Pacer says the
    next take is due (rclpy's executor leaves an entity whose group cannot execute it out of
    the wait set; the gateway runs a single-threaded executor)."""

    def __init__(self, pacer: Pacer):
        super().__init__()
        self.pacer = pacer

    def can_execute(self, entity) -> bool:
        return self.pacer.ready(entity)


def _param_value(pv: ParameterValue):
    """Python value of an rcl_interfaces ParameterValue (None for unset/arrays)."""
    t = pv.type
    if t == ParameterType.PARAMETER_DOUBLE:
        return pv.double_value
    if t == ParameterType.PARAMETER_INTEGER:
        return pv.integer_value
    if t == ParameterType.PARAMETER_STRING:
        return pv.string_value
    if t == ParameterType.PARAMETER_BOOL:
        return pv.bool_value
    return None


def _to_parameter(name: str, value) -> Parameter:
    if isinstance(value, str):
        v = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
    else:
        v = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(value))
    return Parameter(name=name, value=v)


class EpicsGateway(ParamNode):
    PARAMS = {
        "pv_file": Param("", "PV map YAML (format rfgun_ros/epics_pvs/1; '' = shipped config/epics_pvs.yaml)",
                         read_only=True),
        "server_port": Param(5064, "Channel Access server port: UDP search port and first TCP port tried "
                             "(EPICS default 5064)", _port, read_only=True),
        "beacon_port": Param(0, "CA beacon (repeater) port; 0 = server_port + 1 (EPICS default pair 5064/5065)",
                             _beacon_port, read_only=True),
        "interfaces": Param("", "IPv4 addresses to serve on, space/comma separated ('' = EPICS_CAS_INTF_ADDR_LIST, "
                            "else 127.0.0.1); 0.0.0.0 (every interface) is refused", read_only=True),
        "beacon_addresses": Param("", "beacon destinations ('' = the serving interfaces; a facility names its "
                                  "control network's broadcast address here)", read_only=True),
        "simulation": Param(True, "serve the simulation-only PVs (true T_g); false on a real gun", read_only=True),
        "supervisor_node": Param("supervisor", "node whose parameters the writable PVs set (CONTRACT.md)",
                                 read_only=True),
        "request_timeout_s": Param(5.0, "wall s to wait for the supervisor's answer to a put", positive),
        "diagnostics_period_s": Param(10.0, "wall s between the gateway's own diagnostics", positive),
        "stats_file": Param("", "write publish and update counts here (JSON) at exit"),
        "nice": Param(10, "CPU scheduling priority of the gateway's process, nice 0..19 (0 = unchanged): "
                      "higher than the control loop's so that the loop always gets the CPU first on a shared "
                      "host (docs/control_system.md)", nice_value, read_only=True),
    }

    def __init__(self):
        super().__init__("epics_gateway")
        self.smap = load_signal_map(self.p("pv_file") or None, simulation=self.p("simulation"))
        iface_text = self.p("interfaces") or os.environ.get("EPICS_CAS_INTF_ADDR_LIST", "") or DEFAULT_INTERFACE
        try:
            interfaces = parse_interfaces(iface_text)
        except ConfigError as exc:
            raise ConfigError(f"parameter epics_gateway.{exc}") from None
        beacons = parse_interfaces(self.p("beacon_addresses")) if self.p("beacon_addresses") else interfaces
        port = self.p("server_port")
        bport = self.p("beacon_port") or port + 1
        if bport == port or bport > 65535:
            raise ConfigError(f"parameter epics_gateway.beacon_port = {bport}: expected a port 1..65535 other than "
                              f"server_port {port}")
        sup = self.p("supervisor_node")
        self.supervisor = sup if sup.startswith("/") else "/" + sup
        self.diag_levels: dict[str, int] = {}
        self.last_raw: dict[str, object] = {}
        self.msg_counts: dict[str, int] = {}
        self.alarm_pvs: dict[str, list[PvSpec]] = {}
        for spec in self.smap.pvs:
            for name in spec.alarm_diagnostics:
                self.alarm_pvs.setdefault(name, []).append(spec)
        self.diag_pvs: dict[str, list[PvSpec]] = {}
        for spec in self.smap.pvs:
            if isinstance(spec.source, DiagnosticSource):
                self.diag_pvs.setdefault(spec.source.status, []).append(spec)
        self.param_pvs = self.smap.parameter_pvs()

        # ---- the supervisor's interface (before the CA server: a put may come at once) ----
        self.requests: queue.SimpleQueue = queue.SimpleQueue()
        if self.param_pvs:
            self.set_cli = self.create_client(SetParametersAtomically, f"{self.supervisor}/set_parameters_atomically")
            self.get_cli = self.create_client(GetParameters, f"{self.supervisor}/get_parameters")
            self.wake = self.create_guard_condition(self._serve_requests)
            self.params_read = False
            self.get_pending = False

        # ---- Channel Access side (own thread) ----
        self.server = CaServer(self.smap, interfaces=interfaces, port=port, beacon_port=bport,
                               beacon_addresses=beacons, request_handler=self._request,
                               request_timeout_s=self.p("request_timeout_s"), outcome_handler=self._on_outcome)
        self.server.start()
        if self.server.tcp_port != port:
            self.get_logger().warning(f"TCP port {port} is taken: serving TCP on {self.server.tcp_port} "
                                      f"(clients find it through the UDP search on {port})")
        self.get_logger().info(f"serving {len(self.smap.pvs)} PVs ({self.smap.source_file}) on "
                               f"{' '.join(interfaces)} port {port} (TCP {self.server.tcp_port}), beacons to "
                               f"{' '.join(beacons)}:{bport}; writable: "
                               + ", ".join(p.name for p in self.smap.writable()))
        # ---- ROS side: subscriptions once the server listens (a node that shows its
        # subscriptions in the graph serves its PVs) ----
        self.pacer = Pacer()
        paced = PacedGroup(self.pacer)
        self.subs = {}
        for topic, specs in self.smap.topic_pvs().items():
            cls = topics.msg_class(specs[0].source.msg_type)
            qos = topics.topic_qos(topic) if topic in topics.TOPIC_BY_NAME else topics.qos("data")
            interval = topic_interval_s(specs)
            if interval > 0:
                # only the newest sample is wanted: DDS drops the rest in the reader; best effort, so
                # that a gateway short of CPU never makes the loop's writers resend to it
                qos.history, qos.depth = HistoryPolicy.KEEP_LAST, 1
                qos.reliability = ReliabilityPolicy.BEST_EFFORT
            sub = self.create_subscription(cls, topic, lambda m, s=specs, t=topic: self._on_msg(t, s, m), qos,
                                           callback_group=paced if interval > 0 else None,
                                           event_callbacks=NO_EVENTS)
            self.pacer.add(sub, interval)
            self.subs[topic] = sub
        wake = self.pacer.wake_period_s()
        if wake is not None:   # puts paused subscriptions back into the wait set
            self.create_timer(wake, lambda: None, clock=Clock(clock_type=ClockType.STEADY_TIME))
        if self.diag_pvs or self.alarm_pvs:
            self.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diag, topics.qos("diagnostics"),
                                     event_callbacks=NO_EVENTS)
        self.param_event_ns: dict[str, int] = {}    # parameter -> source time of its last event
        self.stale_param_events = 0
        if self.param_pvs:
            # (with the message info: the writer's source time orders the events, _on_param_event)
            self.message_info = True
            self.create_subscription(ParameterEvent, "/parameter_events", self._on_param_event,
                                     qos_profile_parameter_events, event_callbacks=NO_EVENTS)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        if self.param_pvs:
            self.create_timer(1.0, self._read_parameters, clock=steady)
        self.create_timer(self.p("diagnostics_period_s"), self._diagnostics, clock=steady)
        # last: start-up at the normal priority (the CA server binds within its time-out on a loaded
        # host), then every thread (DDS, CA) niced; threads started later inherit it
        self.priority = lower_priority(self.p("nice"))
        self.get_logger().info(self.priority)

    # ---- topics -> PVs -------------------------------------------------------------------------
    def _on_msg(self, topic: str, specs: list[PvSpec], msg) -> None:
        t_wall = time.time()
        self.pacer.took(self.subs[topic])
        self.msg_counts[topic] = self.msg_counts.get(topic, 0) + 1
        items = []
        for spec in specs:
            raw = message_value(spec.source, msg)
            self.last_raw[spec.name] = raw
            u = to_update(spec, raw, self.diag_levels)
            if u is not None:
                items.append((spec.name, u))
        self.server.post(items, t_wall)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        t_wall = time.time()
        items = []
        for st in msg.status:
            name = st.name
            if name not in self.diag_pvs and name not in self.alarm_pvs:
                continue
            level = st.level[0] if isinstance(st.level, (bytes, bytearray)) else int(st.level)
            changed = self.diag_levels.get(name) != level
            self.diag_levels[name] = level
            values = {kv.key: kv.value for kv in st.values}
            for spec in self.diag_pvs.get(name, []):
                raw = diagnostic_value(spec.source, level, st.message, values)
                self.last_raw[spec.name] = raw
                items.append((spec.name, to_update(spec, raw, self.diag_levels)))
            if changed:   # PVs that take their alarm from this status: re-evaluate with the last value
                for spec in self.alarm_pvs.get(name, []):
                    if spec.name in self.last_raw and not isinstance(spec.source, DiagnosticSource):
                        items.append((spec.name, to_update(spec, self.last_raw[spec.name], self.diag_levels)))
        self.msg_counts[topics.DIAGNOSTICS] = self.msg_counts.get(topics.DIAGNOSTICS, 0) + 1
        self.server.post(items, t_wall)

    # ---- supervisor parameters -----------------------------------------------------------------
    def _post_params(self, values: dict) -> None:
        items = []
        for name, value in values.items():
            for spec in self.param_pvs.get(name, []):
                if value is None:
                    continue
                self.last_raw[spec.name] = value
                items.append((spec.name, to_update(spec, value, self.diag_levels)))
        self.server.post(items)

    def _on_param_event(self, msg: ParameterEvent, info: dict) -> None:
        """The supervisor's parameter changes as PV updates, newest only: a reliable reader can get
        an older event after a newer one (a sample that reached it before it had matched the
        writer is repaired later; seen in CI: the declared set point 61.35 arrived after the
        accepted 62.5 and took the PV back). Per parameter, an event whose DDS source time is
        older than the last one applied is dropped (counted ``stale_param_events``)."""
        if msg.node != self.supervisor:
            return
        src_ns = int(info.get("source_timestamp") or 0)
        values = {}
        for p in (*msg.new_parameters, *msg.changed_parameters):
            if p.name not in self.param_pvs:
                continue
            if src_ns < self.param_event_ns.get(p.name, 0):
                self.stale_param_events += 1
                continue
            self.param_event_ns[p.name] = src_ns
            values[p.name] = _param_value(p.value)
        self._post_params(values)

    def _read_parameters(self) -> None:
        """Initial values of the parameter PVs (once the supervisor's service is there)."""
        if self.params_read or self.get_pending or not self.get_cli.service_is_ready():
            return
        names = sorted(self.param_pvs)
        self.get_pending = True
        fut = self.get_cli.call_async(GetParameters.Request(names=names))

        def done(f):
            self.get_pending = False
            res = f.result()
            if res is None or len(res.values) != len(names):
                return
            self.params_read = True
            self._post_params({n: _param_value(v) for n, v in zip(names, res.values)})
        fut.add_done_callback(done)

    def _request(self, spec: PvSpec, value, who: str) -> concurrent.futures.Future:
        """Called in the CA thread for a put to a writable PV: queue it for the executor thread."""
        fut: concurrent.futures.Future = concurrent.futures.Future()
        self.requests.put((spec, value, who, fut))
        self.wake.trigger()
        return fut

    def _serve_requests(self) -> None:
        """In the executor thread: one SetParametersAtomically call per queued put."""
        while True:
            try:
                spec, value, who, cf = self.requests.get_nowait()
            except queue.Empty:
                return
            if not self.set_cli.service_is_ready():
                cf.set_result((False, f"supervisor {self.supervisor} is not available (no "
                                      f"{self.supervisor}/set_parameters_atomically service)"))
                continue
            req = SetParametersAtomically.Request(parameters=[_to_parameter("requested_by", who),
                                                              _to_parameter(spec.source.name, value)])
            fut = self.set_cli.call_async(req)

            def done(f, cf=cf):
                res = f.result()
                if cf.done():
                    return
                if res is None:
                    cf.set_result((False, "no answer from the supervisor"))
                else:
                    cf.set_result((bool(res.result.successful), res.result.reason))
            fut.add_done_callback(done)

    def _on_outcome(self, ok: bool, text: str) -> None:
        if ok:
            self.get_logger().info(text)
        else:
            self.get_logger().warning(text)

    # ---- own health ------------------------------------------------------------------------------
    def _diagnostics(self) -> None:
        c = self.server.counts
        alive = self.server.alive()
        level = OK if alive else ERROR
        if alive and self.param_pvs and not self.set_cli.service_is_ready():
            level = WARN
        text = ("serving" if level == OK else "CA server thread stopped" if level == ERROR
                else f"serving; supervisor {self.supervisor} not available (puts are refused)")
        values = {"clients": self.server.client_count(), "pvs": len(self.smap.pvs), "port": self.server.port,
                  "tcp_port": self.server.tcp_port, **c,
                  "suppressed": sum(f.suppressed for f in self.server.filters.values()),
                  "superseded": sum(f.superseded for f in self.server.filters.values())}
        self.publish_diagnostics(self.get_clock().now().nanoseconds, level, text, values)

    def stats(self) -> dict:
        return {"counts": dict(self.server.counts), "messages": dict(self.msg_counts),
                "outcomes": [[ok, t] for ok, t in self.server.outcomes],
                "filters": {n: {"offered": f.offered, "posted": f.posted, "suppressed": f.suppressed,
                                "superseded": f.superseded} for n, f in self.server.filters.items()},
                "stale_param_events": self.stale_param_events}

    def _take_pending(self) -> None:
        """Take the newest sample that still waits on each topic (a paced or CPU-starved gateway
        may not have taken it yet), so that the last PV values and the counts at exit include it."""
        pvs = self.smap.topic_pvs()
        for topic, sub in self.subs.items():
            specs = pvs[topic]
            with sub.handle:
                got = sub.handle.take_message(sub.msg_type, sub.raw)
            if got is not None:
                self._on_msg(topic, specs, got[0])

    def shutdown_hook(self) -> None:
        restore_priority()    # where allowed: stop within a launcher's stop time on a loaded host
        server = getattr(self, "server", None)
        if server is not None:
            try:
                self._take_pending()
            except RCLError as exc:     # the context is already gone: nothing more to take
                self.get_logger().debug(f"no last samples taken: {exc}")
            server.stop()
            self.write_stats(self.p("stats_file"), self.stats())


def main(args=None) -> int:
    return run(EpicsGateway, args)


if __name__ == "__main__":
    raise SystemExit(main())
