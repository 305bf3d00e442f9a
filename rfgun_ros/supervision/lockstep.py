"""The plant's side of the lockstep protocol, without ROS (msg_conventions.md, docs/faults.md).

* :class:`TickAnswers` -- the answers of tick k, tied by stamp: which required answerers have
  answered t_k, the valid values, what was rejected or clamped, who is lost.
* :class:`PlantValveHold` -- the valve the plant applies over [t_k, t_k+1): the tick's valid
  command; without one the last valid commands' mean is held for ``command_hold_s`` of plant
  time, then ``safe_valve``.
"""
from __future__ import annotations

import logging
import math
from collections import deque

log = logging.getLogger(__name__)

VALVE, POWER, SETPOINT, HEATER = "valve_command", "forward_power", "setpoint", "heater_command"
ANSWERS = (VALVE, POWER, SETPOINT, HEATER)


class TickAnswers:
    """Bookkeeping of the answers to the tick being answered (stamp ``t_ns``).

    ``names``: the answerers the plant waits for (subset of valve_command, forward_power,
    setpoint, heater_command). :meth:`offer` takes an answer; only the first answer stamped t_k counts, one with
    another stamp is ignored (tied by stamp, never by count).
    """

    def __init__(self, names):
        self.names = tuple(names)
        self.t_ns: int | None = None
        self.answered = {n: False for n in ANSWERS}
        self.value: dict[str, float | None] = {n: None for n in ANSWERS}
        self.lost = {n: False for n in ANSWERS}

    def begin(self, t_ns: int) -> None:
        """A new tick stamped ``t_ns`` is published: no answers yet."""
        self.t_ns = t_ns
        for n in self.answered:
            self.answered[n] = False
            self.value[n] = None

    def end(self) -> None:
        """The tick is integrated: late answers to it are ignored."""
        self.t_ns = None

    def offer(self, name: str, t_ns: int, v: float | None) -> str:
        """An answer of ``name`` stamped ``t_ns`` with value ``v`` (None = malformed). Returns
        "ignored" (another tick, malformed, or a repeat), "rejected" (counts as answered, value
        not applied: non-finite; forward power also negative), "clamped" (valve or heater outside
        [0, 1], applied clamped) or "ok"."""
        if self.t_ns is None or t_ns != self.t_ns or v is None or self.answered[name]:
            return "ignored"
        self.answered[name] = True
        if name in (VALVE, HEATER):
            if not math.isfinite(v):
                return "rejected"
            if not 0.0 <= v <= 1.0:
                self.value[name] = min(max(v, 0.0), 1.0)
                return "clamped"
        elif not (math.isfinite(v) and (name != POWER or v >= 0.0)):
            return "rejected"
        self.value[name] = v
        return "ok"

    def missing(self, names=None) -> list[str]:
        """Required answerers (``names``, default the constructor's) that have not answered the
        current tick, in that order."""
        return [n for n in (self.names if names is None else names) if not self.answered[n]]

    def set_lost(self, name: str, lost: bool) -> bool:
        """Mark ``name`` lost (or back); True if that changed."""
        if self.lost[name] == lost:
            return False
        self.lost[name] = lost
        return True


class PlantValveHold:
    """The applied-valve rule of plant_sim (docs/faults.md, "lost controller").

    ``hold_average_s``: the held command is the mean of the valid commands of this window before
    the loss (0 = the last one); ``command_hold_s``: plant s a held command lasts; ``safe_valve``:
    the valve after that (-1 = ``trim_valve``); ``period_s``: the control period.
    """

    def __init__(self, trim_valve: float, period_s: float, hold_average_s: float, command_hold_s: float,
                 safe_valve: float):
        self.trim = float(trim_valve)
        self.period_s = float(period_s)
        self.hold_average_s = float(hold_average_s)
        self.command_hold_s = float(command_hold_s)
        self.safe_valve = float(safe_valve)
        self.last_valid_cmd_t_s = 0.0     # plant s: end of the interval of the last valid valve command
        self.recent: deque = deque()      # (t_s, valve) of the valid commands of the hold window
        self.hold_value: float | None = None
        self.state = "ok"                 # ok | holding | safe
        self.held_ticks = 0
        self.safe_ticks = 0

    def choose(self, t_s: float, command: float | None, last_applied: float) -> tuple[float, str]:
        """The valve for [t_s, t_s + period) given the tick's valid ``command`` (None = none) and
        the valve applied last; returns (valve, state) and counts held / safe ticks."""
        if command is not None:
            self.last_valid_cmd_t_s = t_s + self.period_s   # end of the interval it covers
            self.recent.append((t_s, command))
            while self.recent and self.recent[0][0] <= t_s - self.hold_average_s + 1e-6:
                self.recent.popleft()
            self.hold_value = None
            return command, "ok"
        if t_s - self.last_valid_cmd_t_s < self.command_hold_s:
            if self.hold_value is None:
                # the held command: the mean of the last valid ones (a single controller output
                # carries its measurement noise; one noisy sample held for seconds can push the
                # gun past the 38 mK saturation into the cold-side fold)
                vals = [v for _t, v in self.recent] or [last_applied]
                self.hold_value = vals[-1] if self.hold_average_s == 0 else sum(vals) / len(vals)
            self.held_ticks += 1
            return self.hold_value, "holding"
        self.safe_ticks += 1
        return (self.trim if self.safe_valve < 0 else self.safe_valve), "safe"

    def transition(self, state: str) -> bool:
        """Record ``state`` as the current one; True if it changed."""
        changed = state != self.state
        self.state = state
        return changed
