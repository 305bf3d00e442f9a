"""How the RF comes back after an RF-off interval: one small pluggable object.

Everything in :mod:`rfgun_ros.planning` that needs the RF after a trip (the in-process rig, the
planner's prediction, the minimum-time computation) asks a :class:`RfRestart` for the **field
fraction** f(t) (0..1, amplitude set point of the LLRF relative to nominal) as a function of the
time since the end of the RF-off interval. The LLRF amplitude loop then asks the klystron for
``P_req = f^2 P_for,0 (1 + tan^2 psi)`` (eq. (15) at |V_cav| = f |V_cav,0|, NOTES.md erratum 5),
capped at ``klystron_max_power_W``; the gun dissipates ``(R_L/R_sh) min(f^2 P_for,0,
P_max / (1 + tan^2 psi))`` (eqs. (7), (19)).

* :class:`ImmediateRestart` -- today's model (``rfgun_ros.scenario`` ``rf_off`` windows +
  ``rfgun_ros.loop.LlrfRunner``): the nominal field is asked for at once when the window ends.
* :class:`RampRestart` -- delay, then a linear ramp of the field fraction (the "restarting" state
  of the RF state machine of helper "rf"; at merge its object can replace this one: anything
  with ``field_fraction(t_since_end_s) -> float`` and ``duration_s`` fits).
* :class:`PausingRamp` -- the ramp of the LLRF's RF state machine (:mod:`rfgun_ros.model.rf_state`,
  state ``restarting``): the field advances at ``1/ramp_s`` only on pulses the amplitude loop
  holds and pauses on the others, so after a trip into a cold-detuned cavity the field follows the
  gun's approach to resonance, not the clock. A planner steps it along its own prediction
  (:meth:`PausingRamp.advance`) from the field fraction the LLRF reports.

Pure module: no rclpy.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from rfgun_ros.errors import ConfigError


class RfRestart(Protocol):
    """Field fraction after the end of an RF-off interval."""

    #: time after the end of the RF-off interval from which f = 1 (s)
    duration_s: float

    def field_fraction(self, t_since_end_s: float) -> float:
        """Amplitude set point / nominal (1) at ``t_since_end_s`` s after the RF-off end (< 0: 0)."""
        ...


@dataclass(frozen=True)
class ImmediateRestart:
    """The nominal field at once (today's scenario ``rf_off`` semantics)."""

    duration_s: float = 0.0

    def field_fraction(self, t_since_end_s: float) -> float:
        return 1.0 if t_since_end_s >= 0.0 else 0.0


@dataclass(frozen=True)
class RampRestart:
    """``delay_s`` with the RF still off, then the field fraction ramps linearly 0 -> 1 in ``ramp_s``."""

    delay_s: float = 0.0
    ramp_s: float = 30.0

    def __post_init__(self) -> None:
        for name in ("delay_s", "ramp_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"RampRestart.{name} = {v!r}: expected a time >= 0 in s")

    @property
    def duration_s(self) -> float:
        return self.delay_s + self.ramp_s

    def field_fraction(self, t_since_end_s: float) -> float:
        t = t_since_end_s - self.delay_s
        if t < 0.0:
            return 0.0
        if self.ramp_s <= 0.0 or t >= self.ramp_s:
            return 1.0
        return t / self.ramp_s


@dataclass(frozen=True)
class PausingRamp:
    """The field ramp 0 -> 1 in ``ramp_s`` of held pulses (the RF state machine's ``restarting``).

    ``field_fraction(t)`` is the unpaused ramp (the earliest the field can be there); the planner
    uses :meth:`advance` from the LLRF's reported field fraction along its predicted T_g instead,
    which models the pauses. Pulse by pulse the LLRF holds the field fraction f while
    f^2 P_0 (1 + tan^2 psi) <= P_max (eq. (15) at |V_cav| = f |V_cav,0|, tan psi from eq. (18)).
    """

    ramp_s: float = 30.0
    #: the ramp pauses on unheld pulses (planners: step it with :meth:`advance`)
    pauses: bool = True

    def __post_init__(self) -> None:
        if not (math.isfinite(self.ramp_s) and self.ramp_s >= 0):
            raise ConfigError(f"PausingRamp.ramp_s = {self.ramp_s!r}: expected a time >= 0 in s")

    @property
    def duration_s(self) -> float:
        return self.ramp_s

    def field_fraction(self, t_since_end_s: float) -> float:
        if t_since_end_s < 0.0:
            return 0.0
        if self.ramp_s <= 0.0 or t_since_end_s >= self.ramp_s:
            return 1.0
        return t_since_end_s / self.ramp_s

    @staticmethod
    def held(field: float, detuning_K: float, *, detuning_coeff_per_K: float, forward_power_W: float,
             klystron_max_power_W: float) -> bool:
        """Whether the amplitude loop holds the field fraction ``field`` at T_g - T_res =
        ``detuning_K`` (K): f^2 P_0 (1 + (alpha dT)^2) <= P_max (eqs. (15), (18); W, 1/K)."""
        tp = detuning_coeff_per_K * detuning_K
        return field * field * forward_power_W * (1.0 + tp * tp) <= klystron_max_power_W

    def advance(self, field: float, held: bool, dt_s: float) -> float:
        """The field fraction after ``dt_s`` s of pulses at ``field`` that were ``held`` (or not)."""
        if field >= 1.0 or self.ramp_s <= 0.0:
            return 1.0
        return min(1.0, field + dt_s / self.ramp_s) if held else field


def make_restart(spec: str) -> RfRestart:
    """``immediate`` or ``ramp:DELAY_S:RAMP_S`` (CLI form) -> restart object."""
    if spec == "immediate":
        return ImmediateRestart()
    parts = spec.split(":")
    if parts[0] == "ramp" and len(parts) == 3:
        try:
            return RampRestart(float(parts[1]), float(parts[2]))
        except ValueError:
            pass
    raise ConfigError(f"restart = {spec!r}: expected 'immediate' or 'ramp:DELAY_S:RAMP_S' (seconds)")
