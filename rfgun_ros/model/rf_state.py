"""RF state machine of the LLRF and its interlock: on, tripped, off, restarting. Pure module.

The paper's model (Sec. 3.3) has the RF either on at nominal power or off. A real LLRF and its
interlock (docs/model.md, "RF trips and restarts", with sources) behave as a state machine:

=============  ====  ===============================================================================
state          code  field (amplitude set point, fraction 0..1 of the nominal |V_cav|)
=============  ====  ===============================================================================
``off``        0     0: switched off by the operator; stays off until :meth:`RfStateMachine.request_on`
``on``         1     1: the amplitude loop holds the nominal field (eq. (15))
``tripped``    2     0: interlock tripped; stays tripped while the trip request lasts (a scenario
                     ``rf_off`` window) and ``restart_delay_s`` after it cleared (interlock reset)
``restarting`` 3     ramps linearly from 0 to 1 over ``ramp_s`` at the fixed RF frequency; the ramp
                     pauses on a pulse whose field the klystron cannot hold (it resumes when the
                     cavity has warmed towards resonance); a trip request sends it back to tripped
=============  ====  ===============================================================================

Trips: a scenario window (level: tripped while the window lasts), :meth:`request_trip` (an
operator's or an external interlock's momentary trip), and ``trip_after_unheld_pulses``
consecutive pulses in state ``on`` whose field the amplitude loop could not hold (klystron
limit, :meth:`rfgun_ros.model.llrf.AmplitudeLoop.saturated`). The fourth trip source, the LLRF
process lost, is a plant-side rule (:meth:`rfgun_ros.loop.PlantRunner.advance` with
``p_for_W=None``: the plant sees RF off, not a held forward power).

Driving: the conservative default is the fixed RF frequency throughout, so a detuned cavity takes
only P_for cos^2 psi (eq. (19)); a restart into a cold-detuned cavity therefore waits for the gun
to warm (the ramp pauses), it does not chase the cavity's own resonance.

With ``restart_delay_s = 0`` and ``ramp_s = 0`` a trip window is exactly the RF-off interval of
the paper's model (the behaviour before this module existed).

The machine is stepped once per RF pulse: :meth:`RfStateMachine.step` at the start of the pulse
gives its field fraction, :meth:`RfStateMachine.report_pulse` afterwards tells whether the field
was held. Times in s of plant time.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Mapping

import yaml

from rfgun_ros.errors import ConfigError
from rfgun_ros.validation import require_number

log = logging.getLogger(__name__)

OFF, ON, TRIPPED, RESTARTING = "off", "on", "tripped", "restarting"
STATES = (OFF, ON, TRIPPED, RESTARTING)
#: the code published on /rfgun/llrf/rf_state (joint rf_state_code)
STATE_CODES = {OFF: 0, ON: 1, TRIPPED: 2, RESTARTING: 3}
FORMAT_TAG = "rfgun_ros/rf_interlock/1"
_EPS_S = 1e-9


@dataclass(frozen=True)
class RfStateParams:
    """Interlock and restart parameters (units in the names; values and sources in
    ``config/rf_interlock.yaml``)."""

    restart_delay_s: float = 10.0        # s from the trip request's end until the ramp starts
    ramp_s: float = 30.0                 # s for the field ramp 0 -> 1 (linear in amplitude)
    trip_after_unheld_pulses: int = 10   # consecutive unheld pulses in 'on' that trip (0 = never)

    def __post_init__(self) -> None:
        require_number("restart_delay_s", self.restart_delay_s, "s", nonneg=True)
        require_number("ramp_s", self.ramp_s, "s", nonneg=True)
        n = self.trip_after_unheld_pulses
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise ConfigError(f"trip_after_unheld_pulses = {n!r}: expected an integer >= 0 (pulses; 0 = never)")

    def replace(self, **changes: Any) -> "RfStateParams":
        unknown = sorted(set(changes) - {f.name for f in fields(self)})
        if unknown:
            raise ConfigError(f"unknown RF interlock parameter(s) {unknown}; known: "
                              f"{[f.name for f in fields(self)]}")
        return RfStateParams(**{**{f.name: getattr(self, f.name) for f in fields(self)}, **changes})


_UNITS = {"restart_delay_s": "s", "ramp_s": "s", "trip_after_unheld_pulses": "pulses"}


def rf_params_from_mapping(doc: Any, *, base: RfStateParams | None = None,
                           where: str = "rf_interlock") -> RfStateParams:
    """Parameters from a mapping ``name: number`` or ``name: {value, unit, source}``, over ``base``.

    Raises :class:`ConfigError` naming key, value and unit for an unknown key, a wrong unit or a
    bad value.
    """
    base = base or RfStateParams()
    if not isinstance(doc, Mapping):
        raise ConfigError(f"{where} = {doc!r}: expected a mapping of {sorted(_UNITS)}")
    changes: dict[str, Any] = {}
    for key, entry in doc.items():
        if key not in _UNITS:
            raise ConfigError(f"{where}.{key}: unknown RF interlock parameter; known: {sorted(_UNITS)}")
        raw = entry
        if isinstance(entry, Mapping):
            extra = sorted(set(entry) - {"value", "unit", "source"})
            if extra or "value" not in entry:
                raise ConfigError(f"{where}.{key}: expected fields value, unit, source (got {sorted(entry)})")
            unit = str(entry.get("unit", _UNITS[key]))
            if unit != _UNITS[key]:
                raise ConfigError(f"{where}.{key}.unit = {unit!r}: expected {_UNITS[key]!r}")
            raw = entry["value"]
        if key == "trip_after_unheld_pulses":
            if isinstance(raw, bool) or not isinstance(raw, int) or raw < 0:
                raise ConfigError(f"{where}.{key} = {raw!r}: expected an integer >= 0 (pulses; 0 = never)")
            changes[key] = raw
        else:
            changes[key] = require_number(f"{where}.{key}", raw, _UNITS[key], nonneg=True)
    return base.replace(**changes)


def load_rf_params(path: str | Path | None = None) -> RfStateParams:
    """Load ``config/rf_interlock.yaml`` (or ``path``): ``format`` and ``parameters``."""
    if path is None:
        from rfgun_ros.resources import config_path
        path = config_path("rf_interlock.yaml")
    p = Path(path)
    try:
        doc = yaml.safe_load(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"RF interlock file {str(p)!r}: cannot read ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"RF interlock file {str(p)!r}: malformed YAML: {exc}") from None
    if not isinstance(doc, Mapping) or doc.get("format") != FORMAT_TAG or "parameters" not in doc:
        raise ConfigError(f"RF interlock file {str(p)!r}: expected format {FORMAT_TAG!r} and 'parameters'")
    return rf_params_from_mapping(doc["parameters"], where=f"{p.name}: parameters")


@dataclass(frozen=True)
class RfEvent:
    """One transition: plant time (s), old and new state, reason (text)."""

    t_s: float
    old: str
    new: str
    reason: str


class RfStateMachine:
    """The RF state per pulse (see the module docstring for the transitions).

    ``initial_state``: ``on`` (steady operation), ``off`` (e.g. a cold start: the operator
    switches the RF on later), ``restarting`` (ramp from t0) or ``tripped`` (waiting for the
    interlock reset from t0; ``t0_s = None``: from the first pulse stepped, e.g. a restarted LLRF
    process that does not know the plant time yet).
    """

    def __init__(self, params: RfStateParams | None = None, *, initial_state: str = ON, t0_s: float | None = 0.0):
        if initial_state not in STATES:
            raise ConfigError(f"initial RF state = {initial_state!r}: expected one of {STATES}")
        self.params = params or RfStateParams()
        self.state = initial_state
        self.field_fraction = 1.0 if initial_state == ON else 0.0
        self._released_s: float | None = t0_s if initial_state == TRIPPED else None
        self._ramp_done_s = 0.0       # seconds of ramp completed (paused pulses do not count)
        self.unheld_pulses = 0        # consecutive unheld pulses (state 'on')
        self.trips = 0
        self.reason = "initial"
        self.events: list[RfEvent] = []

    @property
    def code(self) -> int:
        return STATE_CODES[self.state]

    # ---- requests ---------------------------------------------------------------------------
    def _go(self, t_s: float, new: str, reason: str) -> None:
        if new == self.state:
            return
        self.events.append(RfEvent(t_s, self.state, new, reason))
        log.info("RF %s -> %s at t = %.1f s: %s", self.state, new, t_s, reason)
        if new == TRIPPED:
            self.trips += 1
        if new == RESTARTING:
            self._ramp_done_s = 0.0
        self.state, self.reason = new, reason
        self.unheld_pulses = 0

    def request_trip(self, t_s: float, reason: str = "operator trip") -> bool:
        """A momentary trip (operator, external interlock): on/restarting -> tripped; the
        restart delay counts from ``t_s``. Returns whether it tripped."""
        if self.state not in (ON, RESTARTING):
            return False
        self._go(t_s, TRIPPED, reason)
        self._released_s = t_s
        self.field_fraction = 0.0
        return True

    def request_off(self, t_s: float, reason: str = "operator off") -> bool:
        """Operator switches the RF off (from any state). Returns whether the state changed."""
        changed = self.state != OFF
        self._go(t_s, OFF, reason)
        self._released_s = None
        self.field_fraction = 0.0
        return changed

    def request_on(self, t_s: float, reason: str = "operator on") -> bool:
        """Operator switches the RF on: off -> restarting (the ramp starts at once: no interlock
        to reset after a clean switch-off). Ignored in other states; returns whether it acted."""
        if self.state != OFF:
            return False
        self._go(t_s, RESTARTING, reason)
        return True

    # ---- per pulse --------------------------------------------------------------------------
    def step(self, t_s: float, *, trip_request: bool = False) -> float:
        """State and field fraction (0..1) for the pulse starting at ``t_s``.

        ``trip_request``: a level trip request is active at ``t_s`` (scenario ``rf_off`` window).
        """
        p = self.params
        if trip_request:
            if self.state in (ON, RESTARTING):
                self._go(t_s, TRIPPED, "trip request (scenario rf_off window)")
            if self.state == TRIPPED:
                self._released_s = None
        elif self.state == TRIPPED and self._released_s is None:
            self._released_s = t_s
        if self.state == TRIPPED and self._released_s is not None \
                and t_s - self._released_s >= p.restart_delay_s - _EPS_S:
            self._go(t_s, RESTARTING, f"interlock reset after {p.restart_delay_s:g} s")
        if self.state == RESTARTING and self._ramp_done_s >= p.ramp_s - _EPS_S:
            self._go(t_s, ON, f"field ramp of {p.ramp_s:g} s complete")
        if self.state == ON:
            f = 1.0
        elif self.state == RESTARTING:
            f = min(max(self._ramp_done_s / p.ramp_s, 0.0), 1.0)
        else:
            f = 0.0
        self.field_fraction = f
        return f

    def report_pulse(self, t_s: float, dt_s: float, held: bool) -> None:
        """After the pulse at ``t_s`` (length ``dt_s``): was its field held (not klystron-limited)?

        In 'on', ``trip_after_unheld_pulses`` consecutive unheld pulses trip; in 'restarting' a held
        pulse advances the ramp by ``dt_s`` and an unheld one pauses it.
        """
        if self.state == ON:
            self.unheld_pulses = 0 if held else self.unheld_pulses + 1
            n = self.params.trip_after_unheld_pulses
            if n > 0 and self.unheld_pulses >= n:
                self._go(t_s + dt_s, TRIPPED, f"field not held for {n} pulses (klystron limit)")
                self._released_s = t_s + dt_s
                self.field_fraction = 0.0
        elif self.state == RESTARTING and held:
            self._ramp_done_s += dt_s


def ramp_fraction(t_since_ramp_start_s: float, ramp_s: float) -> float:
    """Field fraction of an unpaused ramp: linear 0 -> 1 over ``ramp_s`` (closed form for tests
    and planners; forward power goes with its square, eq. (15))."""
    if ramp_s <= 0:
        return 1.0
    return min(max(t_since_ramp_start_s / ramp_s, 0.0), 1.0) if math.isfinite(t_since_ramp_start_s) else 0.0


def field_after_trip(t_since_release_s: float, params: RfStateParams) -> float:
    """Field fraction ``t_since_release_s`` after a trip request ended, if no pulse is unheld
    (no ramp pause): 0 during ``restart_delay_s``, then the linear ramp (closed form of the
    machine for planners; forward power f^2 P_0 (1 + tan^2 psi), eq. (15))."""
    return 0.0 if t_since_release_s < params.restart_delay_s - _EPS_S else \
        ramp_fraction(t_since_release_s - params.restart_delay_s, params.ramp_s)
