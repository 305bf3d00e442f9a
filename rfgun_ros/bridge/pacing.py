"""How the gateway keeps off the control loop's back: paced takes and a lower CPU priority.

No rclpy, no caproto here (the node, rfgun_ros/nodes/epics_gateway.py, is the adapter).

**Paced takes.** A PV that is posted at most ``max_rate_hz`` times per second needs at most that
many messages of its topic. :class:`Pacer` says, per topic, when the gateway may take the next
one: a topic whose PVs all have a rate limit gets the shortest of their intervals; after a
message is taken the topic's subscription is left out of the executor's wait set until the
interval has passed. Meanwhile DDS keeps only the newest sample in the reader (KEEP_LAST 1; BEST_EFFORT,
so that a reader short of CPU never makes the loop's writers resend), so the next take is the latest value, and the
messages in between cost the gateway no Python work at all (no wake-up, no take, no
deserialisation). A topic with a PV of ``max_rate_hz: 0`` (every update) is never paced. When
messages are sparse (real time: one per tick) every message is taken at once, so the monitor
latency is not raised; when they are dense (lockstep, ~100 ticks per wall s) the gateway's work
is bounded by the rates of the map instead of by the tick rate.

**CPU priority.** :func:`lower_priority` raises the nice value of every thread of the process
(DDS threads included; threads started later inherit it) and, where the kernel groups tasks by
session (``CONFIG_SCHED_AUTOGROUP``: nice then only ranks tasks *within* one session), that of
the process's own session group when the process leads its own session (as under ``rfgun sim``)
-- never a session it shares with other processes (``ros2 launch``, a shell), whose nodes would
be slowed too. The control loop's processes then always get the CPU first; the gateway and
its CA clients take what is left. At shutdown :func:`restore_priority` asks for the old values
back (allowed to root, or within RLIMIT_NICE), so that a gateway starved on an overloaded host
still stops within a launcher's stop time.
"""
from __future__ import annotations

import math
import os
import time
from pathlib import Path

from rfgun_ros.bridge.signal_map import PvSpec


def topic_interval_s(specs: list[PvSpec]) -> float:
    """Shortest interval (wall s) at which the topic's PVs can be posted; 0 if one of them posts
    every update (``max_rate_hz: 0``), so that every message must be taken."""
    rates = [p.max_rate_hz for p in specs]
    if not rates or any(r <= 0 for r in rates):
        return 0.0
    return 1.0 / max(rates)


class Pacer:
    """Per key (a topic): the earliest monotonic time of the next take."""

    def __init__(self, clock=time.monotonic):
        self.clock = clock
        self.interval_s: dict[object, float] = {}
        self.next_s: dict[object, float] = {}
        self.taken: dict[object, int] = {}

    def add(self, key, interval_s: float) -> None:
        if not (math.isfinite(interval_s) and interval_s >= 0):
            raise ValueError(f"interval_s = {interval_s!r}: expected a finite number >= 0")
        self.interval_s[key] = float(interval_s)
        self.next_s[key] = -math.inf
        self.taken[key] = 0

    def paced(self, key) -> bool:
        return self.interval_s.get(key, 0.0) > 0

    def ready(self, key) -> bool:
        """May the next message of ``key`` be taken now? (Unknown keys: always.)"""
        return key not in self.next_s or self.clock() >= self.next_s[key]

    def took(self, key) -> None:
        """A message of ``key`` was taken now: the next one not before now + interval."""
        if key in self.next_s:
            self.taken[key] += 1
            if self.interval_s[key] > 0:
                self.next_s[key] = self.clock() + self.interval_s[key]

    def wake_period_s(self) -> float | None:
        """Period of the executor wake-up that puts paused subscriptions back into the wait set
        (a quarter of the shortest interval: a take is at most 25 % late), None if nothing is
        paced."""
        paced = [v for v in self.interval_s.values() if v > 0]
        return max(min(paced) / 4.0, 0.005) if paced else None


_SAVED: dict = {}     # what lower_priority changed: {"threads": {tid: nice}, "group": nice or None}


def lower_priority(nice: int, *, proc: Path = Path("/proc")) -> str:
    """Raise the nice value of every thread of this process to at least ``nice`` (0..19), and of
    its session's scheduling group if the process leads its session. Returns what was done
    (one line for the log). Unprivileged: a process may always lower its own priority."""
    if not 0 <= nice <= 19:
        raise ValueError(f"nice = {nice}: expected 0..19")
    if nice == 0:
        return "scheduling priority unchanged (nice 0)"
    done = 0
    saved = _SAVED.setdefault("threads", {})
    for task in (proc / "self" / "task").iterdir():
        tid = int(task.name)
        try:
            cur = os.getpriority(os.PRIO_PROCESS, tid)
            if cur < nice:
                saved.setdefault(tid, cur)
                os.setpriority(os.PRIO_PROCESS, tid, nice)
            done += 1
        except (ProcessLookupError, PermissionError):   # a thread that just ended
            continue
    try:
        cur = os.getpriority(os.PRIO_PROCESS, 0)
        if cur < nice:
            os.setpriority(os.PRIO_PROCESS, 0, nice)
    except PermissionError:
        pass
    text = f"nice {nice} on {done} threads"
    group = proc / "self" / "autogroup"
    if not group.exists():
        return text + " (no session scheduling groups on this kernel)"
    if os.getsid(0) != os.getpid():
        return text + ("; the session's scheduling group is shared with other processes and left as it is "
                       "(start the process in its own session, e.g. with setsid, for the full effect)")
    try:
        old = int(group.read_text().split()[-1])
        group.write_text(f"{nice}\n")
        _SAVED.setdefault("group", old)
    except (OSError, ValueError) as exc:
        return text + f"; session scheduling group unchanged ({getattr(exc, 'strerror', exc)})"
    return text + f" and on its own session's scheduling group ({group.read_text().strip()})"


def restore_priority(*, proc: Path = Path("/proc")) -> bool:
    """Give every thread (threads started since get the old value of the main thread) and the
    session group the priority they had before :func:`lower_priority`, where allowed (raising
    a priority needs root or RLIMIT_NICE). True if everything was restored."""
    threads = _SAVED.get("threads", {})
    base = threads.get(os.getpid())
    ok = True
    for task in (proc / "self" / "task").iterdir():
        tid = int(task.name)
        old = threads.get(tid, base)
        if old is None:
            continue
        try:
            os.setpriority(os.PRIO_PROCESS, tid, old)
        except ProcessLookupError:
            continue
        except PermissionError:
            ok = False
    group = _SAVED.get("group")
    if group is not None:
        try:
            (proc / "self" / "autogroup").write_text(f"{group}\n")
        except OSError:
            ok = False
    return ok
