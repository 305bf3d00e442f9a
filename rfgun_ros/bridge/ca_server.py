"""The Channel Access side of the EPICS gateway: a caproto asyncio server in its own thread.

No rclpy here. :class:`CaServer` serves the PVs of a :class:`~rfgun_ros.bridge.signal_map.SignalMap`
on the given interfaces and port, in a thread with its own asyncio loop, so a slow or hostile CA
client can never block the thread that runs the ROS executor:

* updates come in from any thread through :meth:`CaServer.post` (one ``call_soon_threadsafe``
  per batch; never blocks), pass the PV's :class:`~rfgun_ros.bridge.signal_map.UpdateFilter`
  (deadband, rate limit) and are written, in order, by one consumer task;
* a put to a writable PV calls ``request_handler(spec, value, who)`` (thread-safe, returns a
  ``concurrent.futures.Future`` of ``(accepted, reason)``) and waits for its answer *in the
  loop* (bounded by ``request_timeout_s``); a refusal is a put error (ECA_PUTFAIL) whose message
  carries the reason; the reason is also the value of the ``gateway: last_request`` PV;
* every other PV grants read access only: a put is refused (ECA_NOWTACCESS client-side, and
  the server refuses it too).

caproto is imported only when the server starts (the signal map stays importable without it).
"""
from __future__ import annotations

import asyncio
import collections
import concurrent.futures
import contextvars
import ipaddress
import logging
import math
import os
import socket
import threading
import time
from typing import Callable

from rfgun_ros.bridge.signal_map import (INVALID, TEXT_MAX_CHARS, GatewaySource, PvSpec, SignalMap, Update,
                                         UpdateFilter, request_value)
from rfgun_ros.errors import ConfigError

log = logging.getLogger(__name__)

_WHO: contextvars.ContextVar = contextvars.ContextVar("rfgun_ca_client", default=("", ""))
STALE_CHECK_S = 0.25      # wall s between checks for stale PVs and the client count


class PutRefused(Exception):
    """A put the gateway or the supervisor refused; the text is the reason sent to the client."""


def parse_interfaces(text: str) -> list[str]:
    """IPv4 addresses (space or comma separated) to serve on. The unspecified address 0.0.0.0
    (every interface), multicast and broadcast are refused; a non-loopback address must be
    assigned to this host. ConfigError naming the address otherwise."""
    items = [x for x in text.replace(",", " ").split() if x]
    if not items:
        raise ConfigError("interfaces = '': expected at least one IPv4 address (e.g. 127.0.0.1)")
    out = []
    for item in items:
        try:
            addr = ipaddress.IPv4Address(item)
        except ValueError:
            raise ConfigError(f"interfaces: {item!r} is not an IPv4 address") from None
        if addr.is_unspecified:
            raise ConfigError(f"interfaces: {item} would serve on every interface of the host; name the "
                              "interfaces (loopback 127.0.0.1 and the control network's address)")
        if addr.is_multicast or addr == ipaddress.IPv4Address("255.255.255.255"):
            raise ConfigError(f"interfaces: {item} is a multicast/broadcast address, not an interface")
        if not addr.is_loopback:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                try:
                    s.bind((item, 0))
                except OSError as exc:
                    raise ConfigError(f"interfaces: {item} is not an address of this host ({exc.strerror})") from None
        out.append(str(addr))
    return sorted(set(out), key=out.index)


def check_port(v) -> str | None:
    return None if isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= 65535 else \
        "expected a port number 1..65535"


def client_id(hostname: str, username: str) -> str:
    """``requested_by`` of a CA client: ``epics:<user>@<host>`` as the client announced them
    (CA host and user names are not authenticated)."""
    return f"epics:{username or 'unknown'}@{hostname or 'unknown'}"


class CaServer:
    """caproto server of a signal map (see the module docstring)."""

    def __init__(self, smap: SignalMap, *, interfaces: list[str], port: int, beacon_port: int,
                 beacon_addresses: list[str] | None = None,
                 request_handler: Callable[[PvSpec, object, str], concurrent.futures.Future] | None = None,
                 request_timeout_s: float = 5.0,
                 outcome_handler: Callable[[bool, str], None] | None = None):
        self.smap = smap
        self.interfaces = list(interfaces)
        self.port = int(port)
        self.beacon_port = int(beacon_port)
        self.beacon_addresses = list(beacon_addresses or interfaces)
        self.request_handler = request_handler
        self.request_timeout_s = float(request_timeout_s)
        self.outcome_handler = outcome_handler     # called (in the server thread) with every put's outcome
        self.filters = {p.name: UpdateFilter(p.deadband, p.max_rate_hz) for p in smap.pvs}
        self.last_rx: dict[str, float] = {}
        self.stale: set[str] = set()
        self.counts = {"received": 0, "posted": 0, "requests_accepted": 0, "requests_refused": 0,
                       "refused_read_only": 0}
        self.tcp_port: int | None = None
        self.outcomes: list[tuple[bool, str]] = []     # (accepted, text) of every put request, in order
        self.loop: asyncio.AbstractEventLoop | None = None
        self.pvdb: dict = {}
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._stop: asyncio.Event | None = None
        self._queue: asyncio.Queue | None = None
        self._flush_handles: dict[str, asyncio.TimerHandle] = {}
        self._inbox: collections.deque = collections.deque()    # (items, t_wall) from other threads
        self._wake_pending = False
        self.ctx = None

    # ---- life cycle -----------------------------------------------------------------------------
    def _environment(self) -> None:
        """caproto reads its configuration from the process environment: set it from the
        gateway's parameters (loopback/configured interfaces only, beacons only there)."""
        os.environ["EPICS_CA_SERVER_PORT"] = str(self.port)     # caproto's server reads this one
        os.environ["EPICS_CAS_SERVER_PORT"] = str(self.port)
        os.environ["EPICS_CAS_BEACON_PORT"] = str(self.beacon_port)
        os.environ["EPICS_CAS_INTF_ADDR_LIST"] = " ".join(self.interfaces)
        # never the automatic list: caproto would add 255.255.255.255
        os.environ["EPICS_CAS_AUTO_BEACON_ADDR_LIST"] = "NO"
        os.environ["EPICS_CAS_BEACON_ADDR_LIST"] = " ".join(self.beacon_addresses)

    def start(self, timeout_s: float = 30.0) -> None:
        """Start the server thread; return once it listens. ConfigError if it cannot bind."""
        self._environment()
        self.pvdb = self._make_pvdb()
        _quiet_caproto_logs()
        self._thread = threading.Thread(target=self._thread_main, name="ca-server", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise ConfigError(f"CA server did not start within {timeout_s:.0f} s on {self.interfaces} port {self.port}")
        if self._error is not None:
            raise ConfigError(f"CA server cannot serve on {' '.join(self.interfaces)} port {self.port}: "
                              f"{self._error}")

    def stop(self, timeout_s: float = 5.0) -> None:
        if self.loop is not None and self._stop is not None and self._thread is not None and self._thread.is_alive():
            self.loop.call_soon_threadsafe(self._stop.set)
            self._thread.join(timeout_s)

    def alive(self) -> bool:
        """The server thread runs."""
        return self._thread is not None and self._thread.is_alive()

    def client_count(self) -> int:
        return len(self.ctx.circuits) if self.ctx is not None else 0

    def _thread_main(self) -> None:
        try:
            asyncio.run(self._main())
        except Exception as exc:     # noqa: BLE001 -- kept and raised by start() (bind errors)
            self._error = exc
            self._ready.set()

    async def _main(self) -> None:
        from caproto.asyncio.server import Context
        self.loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        self._queue = asyncio.Queue()
        self.ctx = Context(self.pvdb, self.interfaces)

        async def ready(_async_lib):
            self.tcp_port = self.ctx.port
            self._ready.set()

        run = asyncio.create_task(self.ctx.run(startup_hook=ready))
        writer = asyncio.create_task(self._writer())
        checker = asyncio.create_task(self._checker())
        stop = asyncio.create_task(self._stop.wait())
        done, _pending = await asyncio.wait({run, stop}, return_when=asyncio.FIRST_COMPLETED)
        for t in (run, writer, checker, stop):
            t.cancel()
        await asyncio.gather(run, writer, checker, stop, return_exceptions=True)
        if run in done and not run.cancelled() and run.exception() is not None:
            raise run.exception()

    # ---- PVs ------------------------------------------------------------------------------------
    def _make_pvdb(self) -> dict:
        from caproto import (AlarmSeverity, AlarmStatus, ChannelAlarm, ChannelChar, ChannelDouble, ChannelEnum,
                             ChannelInteger, ChannelString)
        server = self

        def mixin(base, writable: bool):
            class Channel(base):
                def __init__(self, spec: PvSpec, **kw):
                    super().__init__(**kw)
                    self.spec = spec

                def check_access(self, hostname, username):
                    from caproto import AccessRights
                    return AccessRights.READ | AccessRights.WRITE if writable else AccessRights.READ

                async def auth_write(self, hostname, username, data, data_type, metadata, *, flags=0,
                                     user_address=None):
                    if not writable:
                        server.counts["refused_read_only"] += 1
                        raise PutRefused(f"{self.spec.name} is read-only ({self.spec.source.describe()}); only "
                                         + ", ".join(p.name for p in server.smap.writable()) + " accept puts")
                    token = _WHO.set((hostname, username))
                    status, severity = self.alarm.status, self.alarm.severity
                    try:
                        return await super().auth_write(hostname, username, data, data_type, metadata,
                                                        flags=flags, user_address=user_address)
                    except PutRefused:
                        # caproto marks the PV WRITE/MAJOR on a failed write: a refused request is
                        # the client's answer, not an alarm of the gun -- keep the alarm as it was
                        await self.alarm.write(status=status, severity=severity)
                        raise
                    finally:
                        _WHO.reset(token)

                async def verify_value(self, value):
                    if not writable:
                        raise PutRefused(f"{self.spec.name} is read-only")
                    if isinstance(self, ChannelEnum):
                        value = await ChannelEnum.verify_value(self, value)
                    value = await server._request(self.spec, value)
                    # accepted: a defined value (caproto posts this alarm with the new value)
                    self.status, self.severity = AlarmStatus.NO_ALARM, AlarmSeverity.NO_ALARM
                    return value

            Channel.__name__ = f"{base.__name__}{'Request' if writable else 'ReadOnly'}"
            return Channel

        classes = {}
        db = {}
        udf = dict(status=AlarmStatus.UDF, severity=AlarmSeverity.INVALID_ALARM)
        for spec in self.smap.pvs:
            w = spec.writable
            kind = {"float": ChannelDouble, "int": ChannelInteger, "enum": ChannelEnum, "string": ChannelString,
                    "text": ChannelChar}[spec.type]
            cls = classes.setdefault((kind, w), mixin(kind, w))
            lim = spec.limits
            nan = math.nan
            kw: dict = dict(alarm=ChannelAlarm(**udf))
            if spec.type == "float":
                kw.update(value=0.0, units=spec.egu, precision=spec.precision,
                          lower_alarm_limit=nan if lim.lolo is None else lim.lolo,
                          lower_warning_limit=nan if lim.lo is None else lim.lo,
                          upper_warning_limit=nan if lim.hi is None else lim.hi,
                          upper_alarm_limit=nan if lim.hihi is None else lim.hihi)
            elif spec.type == "int":
                kw.update(value=0, units=spec.egu,
                          lower_alarm_limit=0 if lim.lolo is None else int(lim.lolo),
                          lower_warning_limit=0 if lim.lo is None else int(lim.lo),
                          upper_warning_limit=0 if lim.hi is None else int(lim.hi),
                          upper_alarm_limit=0 if lim.hihi is None else int(lim.hihi))
            elif spec.type == "enum":
                kw.update(value=spec.choices[0], enum_strings=list(spec.choices))
            elif spec.type == "string":
                kw.update(value="")
            else:
                kw.update(value="", max_length=TEXT_MAX_CHARS)
            db[spec.name] = cls(spec, **kw)
        return db

    # ---- updates from ROS (any thread) ----------------------------------------------------------
    def post(self, items: list[tuple[str, Update]], t_wall: float | None = None) -> None:
        """Queue updates ``[(pv name, Update)]`` received at wall time ``t_wall`` (thread-safe,
        never blocks; dropped before the server runs). The loop is woken once per batch of
        posts that arrive while it is busy (one self-pipe write, not one per message)."""
        loop = self.loop
        if loop is None or not items:
            return
        self._inbox.append((items, time.time() if t_wall is None else t_wall))
        if not self._wake_pending:
            self._wake_pending = True
            try:
                loop.call_soon_threadsafe(self._drain)
            except RuntimeError:     # loop closed (shutting down)
                pass

    def _drain(self) -> None:
        self._wake_pending = False      # first: a post during the drain schedules another one
        while self._inbox:
            items, t_wall = self._inbox.popleft()
            self._apply(items, t_wall)

    def _apply(self, items, t_wall: float) -> None:
        now = time.monotonic()
        for name, u in items:
            self.counts["received"] += 1
            self.last_rx[name] = now
            self.stale.discard(name)
            self._offer(name, u, t_wall, now)

    def _offer(self, name: str, u: Update, t_wall: float, now: float) -> None:
        f = self.filters[name]
        out = f.offer(u, now)
        if out is not None:
            self._queue.put_nowait((name, out, t_wall))
        elif f.pending is not None and name not in self._flush_handles:
            self._flush_handles[name] = self.loop.call_at(f.due_s, self._flush, name, t_wall)

    def _flush(self, name: str, t_wall: float) -> None:
        self._flush_handles.pop(name, None)
        f = self.filters[name]
        out = f.flush(time.monotonic())
        if out is not None:
            self._queue.put_nowait((name, out, time.time()))
        elif f.pending is not None:
            self._flush_handles[name] = self.loop.call_at(f.due_s, self._flush, name, t_wall)

    async def _writer(self) -> None:
        """The one consumer of the update queue: writes keep their order per PV."""
        from caproto import AlarmSeverity, AlarmStatus
        while True:
            name, u, t_wall = await self._queue.get()
            ch = self.pvdb[name]
            spec: PvSpec = ch.spec
            value = ch.value if u.value is None else (spec.choices[u.value] if spec.type == "enum" else u.value)
            await ch.write(value, verify_value=False, timestamp=t_wall, status=AlarmStatus[u.status],
                           severity=AlarmSeverity(u.severity))
            self.counts["posted"] += 1

    async def _checker(self) -> None:
        """Stale PVs (no update for their stale_s: INVALID/TIMEOUT) and the client count."""
        clients = -1
        await self._gateway_item("requests_accepted", 0)
        await self._gateway_item("requests_refused", 0)
        await self._gateway_item("last_request", "no request yet")
        while True:
            now = time.monotonic()
            for spec in self.smap.pvs:
                if spec.stale_s > 0 and spec.name in self.last_rx and spec.name not in self.stale \
                        and now - self.last_rx[spec.name] > spec.stale_s:
                    self.stale.add(spec.name)
                    self._offer(spec.name, Update(None, INVALID, "TIMEOUT"), time.time(), now)
            n = self.client_count()
            if n != clients:
                clients = n
                await self._gateway_item("clients", n)
            await asyncio.sleep(STALE_CHECK_S)

    async def _gateway_item(self, item: str, value) -> None:
        """Write a gateway PV at once (before the put's answer goes out: a client that reads
        GW:LAST_REQUEST after its put completed sees this put's outcome)."""
        from caproto import AlarmSeverity, AlarmStatus
        for spec in self.smap.pvs:
            if isinstance(spec.source, GatewaySource) and spec.source.item == item:
                self.filters[spec.name].last = Update(value)
                await self.pvdb[spec.name].write(value, verify_value=False, timestamp=time.time(),
                                                 status=AlarmStatus.NO_ALARM, severity=AlarmSeverity.NO_ALARM)
                self.counts["posted"] += 1

    # ---- requests (puts to writable PVs) --------------------------------------------------------
    async def _request(self, spec: PvSpec, pv_value):
        """Forward a put to the supervisor; the PV's new value on acceptance, PutRefused otherwise."""
        host, user = _WHO.get()
        who = client_id(host, user)
        try:
            value = request_value(spec, pv_value)
        except ConfigError as exc:
            await self._outcome(False, f"refused {spec.name} from {who}: {exc}")
            raise PutRefused(str(exc)) from None
        if self.request_handler is None:
            reason = f"{spec.name}: no supervisor interface in this gateway"
            await self._outcome(False, f"refused {spec.name} = {value!r} from {who}: {reason}")
            raise PutRefused(reason)
        fut = self.request_handler(spec, value, who)
        try:
            ok, reason = await asyncio.wait_for(asyncio.wrap_future(fut), self.request_timeout_s)
        except asyncio.TimeoutError:
            ok, reason = False, f"the supervisor did not answer within {self.request_timeout_s:g} s"
        if not ok:
            await self._outcome(False, f"refused {spec.name} = {value!r} from {who}: {reason}")
            raise PutRefused(reason)
        await self._outcome(True, f"accepted {spec.name} = {value!r} from {who}")
        return value

    async def _outcome(self, ok: bool, text: str) -> None:
        key = "requests_accepted" if ok else "requests_refused"
        self.counts[key] += 1
        self.outcomes.append((ok, text))
        if self.outcome_handler is not None:
            self.outcome_handler(ok, text)
        await self._gateway_item(key, self.counts[key])
        await self._gateway_item("last_request", text)


class _QuietRefusals(logging.Filter):
    """caproto logs every failed write with its traceback; a refused put is the client's answer
    (logged by the gateway), not a program error. A beacon that finds no CA repeater listening
    (ICMP port unreachable) is said once, in one line. caproto's "High load. Batched N commands"
    (sends delayed by a busy host) is counted, not logged."""

    def __init__(self):
        super().__init__()
        self.beacon_said = False
        self.high_load = 0

    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        if isinstance(exc, PutRefused):
            return False
        if str(record.msg).startswith("High load."):
            # caproto's note that it batched sends (a busy host; the gateway runs niced): counted
            self.high_load += 1
            return False
        if str(record.msg).startswith("Failed to send beacon"):
            if self.beacon_said:
                return False
            self.beacon_said = True
            record.exc_info = None
            record.exc_text = None
            record.levelno, record.levelname = logging.WARNING, "WARNING"
            record.msg = str(record.msg).split(". Try")[0] + " (no CA repeater listening on that port?); said once"
        return True


def _quiet_caproto_logs() -> None:
    """caproto's records go to one stderr handler (WARNING and up) that drops refused puts."""
    lg = logging.getLogger("caproto")
    if not any(isinstance(f, _QuietRefusals) for h in lg.handlers for f in h.filters):
        h = logging.StreamHandler()
        h.setLevel(logging.WARNING)
        h.setFormatter(logging.Formatter("[%(levelname)s] [%(name)s]: %(message)s"))
        h.addFilter(_QuietRefusals())
        lg.addHandler(h)
        lg.propagate = False
