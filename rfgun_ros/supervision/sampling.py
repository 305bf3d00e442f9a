"""Sampled timing of a controller (issue #12 item 3): the readings of each signal by their stamps.

In ``timing: sampled`` a controller does not wait for the messages of a tick (lockstep,
:class:`rfgun_ros.supervision.inputs.MeasurementAssembler`): it samples on its own clock at
``t_k + phase`` (:func:`sample_instant`) and takes the measurement *of t_k* (the period boundary
the readings are stamped with) from what has arrived (:class:`LatestSamples`). Every reading
keeps its stamp, and the measurement of time t belongs to the state at t:

* a *state* sensor (``fresh_only``: the estimator's outputs) counts only with the stamp t_k; a
  reading of t_k that arrives after the sample (jitter longer than the phase) is used at the next
  sample, in the measurement of t_k - Ts (:meth:`LatestSamples.sample` with ``count=False``:
  the controller re-runs its estimator over that period with the now complete readings);
* any other signal (set point, actuators, the LLRF's answer, a feed-forward sensor such as T_cw,
  and T_g for the hold rule) is its latest reading stamped <= t_k whose age is at most its
  maximum age -- per signal (:func:`parse_max_ages`): a sensor at another rate (T_cw every 5 s)
  is held for its own period, not taken as a dropout in between;
* older than its maximum age or never seen: *stale*, i.e. missing for that sample -- a dropout
  with the lockstep rules (NaN for the controller, T_g lost: hold).

So the same controllers run against any source of sensor topics, at any rate and with jitter.
Pure module: no rclpy.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from rfgun_ros.errors import ConfigError
from rfgun_ros.loop import LlrfRunner, Measurement, PlantRunner
from rfgun_ros.supervision.modes import SETPOINT_MAX_DEGC, SETPOINT_MIN_DEGC, SETPOINT_RATE_K_PER_S, SetpointRamp

HISTORY = 4      # readings kept per signal (stamps): the sample's and the previous periods'


def sample_instant(now_ns: int, period_ns: int, phase_ns: int) -> int:
    """The period boundary t_k whose measurement a sample at ``now_ns`` takes: the latest
    ``t_k = j period`` with ``t_k + phase <= now`` (ns)."""
    if period_ns <= 0 or not 0 <= phase_ns < period_ns:
        raise ConfigError(f"sample phase {phase_ns * 1e-9} s: expected 0 <= phase < the period {period_ns * 1e-9} s")
    return (now_ns - phase_ns) // period_ns * period_ns


def parse_max_ages(text: str, keys) -> dict[str, float]:
    """``"t_cw:12.5; t_1:5"`` -> {key: max age in s} for signals of ``keys``; ConfigError naming the
    entry (the parameter ``max_age_per_signal``)."""
    out = {}
    for item in (x.strip() for x in text.split(";")):
        if not item:
            continue
        parts = [x.strip() for x in item.split(":")]
        try:
            age = float(parts[1]) if len(parts) == 2 else math.nan
        except ValueError:
            age = math.nan
        if len(parts) != 2 or parts[0] not in keys or not (math.isfinite(age) and age > 0):
            raise ConfigError(f"max_age_per_signal entry {item!r}: expected signal:seconds with signal in "
                              f"{sorted(keys)} and a maximum age > 0 s")
        out[parts[0]] = age
    return out


class LatestSamples:
    """The readings per key (the MeasurementAssembler's keys: sensor names, 'setpoint',
    'actuators', 'llrf'), each ``(stamp_ns, {name: value})``, the last :data:`HISTORY` stamps."""

    def __init__(self, keys, fresh_only=(), max_age_s: dict[str, float] | None = None):
        """``fresh_only``: keys that count only with the measurement's own stamp (an estimator
        must not take a held reading for a new one); ``max_age_s``: per-key maximum ages (s)
        overriding the one given to :meth:`sample`."""
        self.keys = tuple(keys)
        self.fresh_only = frozenset(fresh_only)
        self.max_age_ns = {k: round(v * 1e9) for k, v in (max_age_s or {}).items()}
        self.history: dict[str, dict[int, dict]] = {}
        self.stale = {k: 0 for k in self.keys}     # samples taken with this key stale or never seen
        self.late = {k: 0 for k in self.keys}      # ... of those, the ones a reading arrived for later
        self._stale_at: dict[str, list[int]] = {k: [] for k in self.keys}   # the last stale samples' t_ns
        self._sample_age_ns: dict[str, int] = {}   # key -> the maximum age its last stale sample used
        self.last_raw: dict = {}                   # the values of the last sample (as last_raw of the assembler)
        self.stamps: dict[str, int] = {}           # key -> stamp of the reading the last sample used
        self.fresh: frozenset[str] = frozenset()   # value names whose reading carries the sample's stamp
        self.look_fresh: frozenset[str] = frozenset()   # the same of the last sample(count=False)

    def add(self, t_ns: int, key: str, values: dict) -> None:
        """A reading stamped ``t_ns`` (any order of arrival; the same stamp again replaces it)."""
        h = self.history.setdefault(key, {})
        h[t_ns] = dict(values)
        while len(h) > HISTORY:
            del h[min(h)]
        self._late(key, t_ns)

    def _late(self, key: str, t_ns: int) -> None:
        """Count as ``late`` each stale sample of ``key`` that this reading (stamped ``t_ns``) would
        have served, had it arrived before the sample (its stamp <= the sample's time, within the
        key's maximum age): the reading was on its way, which is load, not the age rule."""
        past = self._stale_at.get(key)
        if not past:
            return
        age = self._sample_age_ns.get(key)
        served = [t for t in past if t_ns <= t and (age is None or t - t_ns <= age)]
        if key in self.fresh_only:
            served = [t for t in served if t == t_ns]
        for t in served:
            past.remove(t)
        self.late[key] += len(served)

    def _reading(self, key: str, t_ns: int, max_age_ns: int) -> tuple[int, dict] | None:
        h = self.history.get(key)
        if not h:
            return None
        if key in self.fresh_only:
            return (t_ns, h[t_ns]) if t_ns in h else None
        stamps = [s for s in h if s <= t_ns]
        if not stamps:
            return None
        s = max(stamps)
        return (s, h[s]) if t_ns - s <= self.max_age_ns.get(key, max_age_ns) else None

    def sample(self, t_ns: int, max_age_ns: int, *, count: bool = True) -> Measurement:
        """The measurement of time ``t_ns`` (see the module doc). ``count``: the sample the
        controller acts on (stale counts, ``last_raw``, ``stamps``, ``fresh`` updated); False: a
        look at an earlier period (no side effects)."""
        raw: dict = {}
        stamps: dict[str, int] = {}
        fresh = set()
        for k in self.keys:
            got = self._reading(k, t_ns, max_age_ns)
            if got is None:
                if count and not (k in self.fresh_only and self._held(k, t_ns, max_age_ns)):
                    self.stale[k] += 1
                    self._sample_age_ns[k] = self.max_age_ns.get(k, max_age_ns)
                    past = self._stale_at.setdefault(k, [])
                    past.append(t_ns)
                    del past[:-HISTORY]
                continue
            raw.update(got[1])
            stamps[k] = got[0]
            if got[0] == t_ns:
                fresh.update(got[1])
        if count:
            self.last_raw, self.stamps, self.fresh = raw, stamps, frozenset(fresh)
        else:
            self.look_fresh = frozenset(fresh)
        nan = math.nan
        g = raw.get
        return Measurement(t_ns * 1e-9, g("t_g", nan), g("t_1", nan), g("t_2", nan), g("t_3", nan),
                           g("t_4", nan), g("t_cw", nan), g("setpoint", nan), g("valve_applied", nan),
                           g("heater", nan), g("pump", nan), nan, nan, g("p_cav", nan))

    def _held(self, key: str, t_ns: int, max_age_ns: int) -> bool:
        """A fresh-only key without a reading of ``t_ns`` but with one within its age: not new,
        and not stale either (a sensor at a lower rate, or a reading still on its way)."""
        stamps = [s for s in self.history.get(key, ()) if s <= t_ns]
        return bool(stamps) and t_ns - max(stamps) <= self.max_age_ns.get(key, max_age_ns)


SENSORS = ("t_g", "t_1", "t_2", "t_3", "t_4", "t_cw")


def run_sampled_loop(scenario, controller, *, phase_s: float, resample_s: float = 0.0, jitter_s: float = 0.0,
                     every: dict[str, int] | None = None, max_age_s: float = 2.5, seed: int = 0,
                     step_s: float = 0.1, fresh_only=("t_1", "t_2", "t_3", "t_4")):
    """The sampled timing of the node graph in one process, deterministic in plant time: what
    plant_sim (real-time, ``command_timing: latest``, ``clock_substeps``), the LLRF emulator and a
    sampled controller do, without the wall clock (bench/bench_sampled.py, tests).

    Tick k: the plant's readings of t_k arrive at t_k + U(0, ``jitter_s``) (per reading, seeded;
    a sensor of ``every`` only every n-th tick), the set point, the actuator readback and the
    LLRF's answer at t_k. The controller samples at t_k + ``phase_s`` with
    :class:`LatestSamples` (``max_age_s``; a sensor at every n-th tick is held for 2.5 n s): an
    MPC (``input_delay_s = phase_s``) first re-runs its filter over the last period with the
    readings that came after that sample (:meth:`MpcController.refilter`), then updates; with
    ``resample_s`` > 0 it revises the command at t_k + resample_s if more readings of t_k came
    (:meth:`MpcController.revise`). Any other controller is updated once per sample (T_g: the
    latest reading) and, if it has ``revise``, redoes that step at t_k + resample_s when T_g of
    t_k came after the sample (:meth:`PidController.revise`). While T_g is stale the applied valve
    is held. The plant applies each command from its stamp (zero-order hold). Returns a dict of
    arrays like :class:`rfgun_ros.loop.LoopLog`'s: ``t_s``,
    ``t_g_true``, ``setpoint``, ``valve`` and the counts ``revisions``, ``stale``.
    """
    every = dict(every or {})
    plant = PlantRunner(scenario, step_s=step_s)
    llrf = LlrfRunner(scenario, plant.params)
    period = scenario.control_period_s
    period_ns = round(period * 1e9)
    mpc = hasattr(controller, "refilter")
    keys = (SENSORS if mpc else ("t_g",)) + ("setpoint", "actuators") + (("llrf",) if mpc else ())
    ages = {s: max_age_s * n for s, n in every.items() if s in keys and n > 1}
    ls = LatestSamples(keys, fresh_only if mpc else (), ages)
    rng = np.random.default_rng(seed)
    controller.reset(plant.valve_applied)
    pending: list[tuple[float, int, str, dict]] = []      # (arrival plant s, stamp ns, key, values)
    sp_profile = scenario.inputs_at(0.0).setpoint_degC
    ramp = SetpointRamp(sp_profile, SETPOINT_MIN_DEGC, SETPOINT_MAX_DEGC, SETPOINT_RATE_K_PER_S)
    n = scenario.n_ticks
    out = {"t_s": np.empty(n), "t_g_true": np.empty(n), "setpoint": np.empty(n), "valve": np.empty(n)}
    revisions = 0
    max_age_ns = round(max_age_s * 1e9)

    def arrive(until_s: float) -> None:
        for item in [p for p in pending if p[0] <= until_s + 1e-9]:
            ls.add(item[1], item[2], item[3])
            pending.remove(item)

    started = False
    for k in range(n):
        m = plant.measure()
        sp = scenario.inputs_at(m.t_s).setpoint_degC
        if sp != sp_profile:
            sp_profile = sp
            ramp.request(sp)
        m = dataclasses.replace(m, setpoint=ramp.step(period if k else 0.0))
        p_avg, _ = llrf.tick(m.t_s, m.t_g_true)
        t_ns = k * period_ns
        for s in SENSORS:
            if s in keys and k % every.get(s, 1) == 0:
                delay = float(rng.uniform(0.0, jitter_s)) if jitter_s > 0 else 0.0
                pending.append((m.t_s + delay, t_ns, s, {s: getattr(m, s)}))
        pending.append((m.t_s, t_ns, "setpoint", {"setpoint": m.setpoint}))
        pending.append((m.t_s, t_ns, "actuators", {"valve_applied": m.valve_applied, "heater": m.heater,
                                                   "pump": m.pump}))
        if mpc:
            pending.append((m.t_s, t_ns, "llrf", {"p_cav": llrf.last.cavity_power_W}))
        arrive(m.t_s + phase_s)
        ms = ls.sample(t_ns, max_age_ns)
        earlier: tuple = ()
        if not math.isfinite(ms.t_g) or not math.isfinite(ms.valve_applied):
            cmd = plant.valve_applied                      # T_g stale: hold (the lockstep rule)
        elif mpc:
            if started:
                prev = ls.sample(t_ns - period_ns, max_age_ns, count=False)
                controller.refilter(prev, ls.look_fresh)
            controller.fresh = ls.fresh
            cmd = controller.update(ms)
            started = True
            if resample_s > 0:
                arrive(m.t_s + resample_s)
                m2 = ls.sample(t_ns, max_age_ns, count=False)
                if not ls.look_fresh <= ls.fresh:
                    controller.fresh = ls.look_fresh
                    revised = controller.revise(m2)
                    if revised is not None:
                        earlier, cmd = ((phase_s, cmd),), revised
                        revisions += 1
        else:
            cmd = controller.update(ms)
            if resample_s > 0 and hasattr(controller, "revise"):
                arrive(m.t_s + resample_s)
                m2 = ls.sample(t_ns, max_age_ns, count=False)
                if "t_g" in ls.look_fresh and "t_g" not in ls.fresh:
                    revised = controller.revise(m2)
                    if revised is not None:
                        earlier, cmd = ((phase_s, cmd),), revised
                        revisions += 1
        plant.advance(cmd, p_avg, valve_from_s=resample_s if earlier else phase_s, earlier=earlier)
        out["t_s"][k], out["t_g_true"][k], out["setpoint"][k] = m.t_s, m.t_g_true, m.setpoint
        out["valve"][k] = plant.valve_applied
    out["revisions"] = revisions
    out["stale"] = dict(ls.stale)
    return out
