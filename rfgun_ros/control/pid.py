"""PI(D) valve controller: today's concept at the facility, the baseline for the MPC.

Positional PID with the error ``e = T_g - T_g,SP`` (K; positive = too hot = open the valve),
output ``alpha_v = u_0 + K_p (e + I + T_d de/dt)``, ``I = (1/T_i) int e dt``, clamped to
[u_min, u_max]. Anti-windup by back-calculation (tracking time constant ``T_t``): the integrator
is corrected by ``(u_sat - u_unsat) / (K_p T_t)``, so it unwinds within ``T_t`` after saturation.
The derivative acts on the measurement (no kick on set-point steps) through a first-order
filter with time constant ``T_d / N``. Pure module: no rclpy.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from rfgun_ros.errors import ConfigError


@dataclass(frozen=True)
class PidGains:
    kp_per_K: float = 1.5          # valve fraction per K of error (tuned: config/pid.yaml)
    ti_s: float = 10.0             # integral time, s
    td_s: float = 4.0              # derivative time, s (0 = PI)
    derivative_filter_n: float = 10.0
    tracking_time_s: float = 20.0  # anti-windup back-calculation time constant, s
    u_min: float = 0.0
    u_max: float = 1.0
    period_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("kp_per_K", "ti_s", "tracking_time_s", "period_s", "derivative_filter_n"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"pid.{name} = {v!r}: expected a positive number")
        if not (math.isfinite(self.td_s) and self.td_s >= 0):
            raise ConfigError(f"pid.td_s = {self.td_s!r}: expected a value >= 0 in s")
        if not (0.0 <= self.u_min < self.u_max <= 1.0):
            raise ConfigError(f"pid.u_min/u_max = {self.u_min}/{self.u_max}: expected 0 <= u_min < u_max <= 1")


class PidController:
    """Discrete PID at ``period_s`` implementing the controller protocol of rfgun_ros.loop."""

    def __init__(self, gains: PidGains):
        self.g = gains
        self.reset(0.5)

    def reset(self, valve: float) -> None:
        """Bumpless start: the integrator is set so the first output equals ``valve``."""
        self._u0 = min(max(valve, self.g.u_min), self.g.u_max)
        self._i = 0.0
        self._d = 0.0
        self._y_prev: float | None = None
        self._first = True

    def step(self, t_g: float, setpoint: float) -> float:
        g = self.g
        e = t_g - setpoint
        if self._first:
            # bumpless: choose u0 so that the proportional kick is absorbed into the offset
            self._u0 -= g.kp_per_K * e
            self._first = False
        if g.td_s > 0 and self._y_prev is not None:
            tf = g.td_s / g.derivative_filter_n          # derivative filter time constant, s
            self._d = (tf * self._d + g.td_s * (t_g - self._y_prev)) / (tf + g.period_s)  # backward Euler
        self._y_prev = t_g
        v = self._u0 + g.kp_per_K * (e + self._i + self._d)
        u = min(max(v, g.u_min), g.u_max)
        # integrate (forward Euler) with back-calculation anti-windup
        self._i += g.period_s / g.ti_s * e + g.period_s / g.tracking_time_s * (u - v) / g.kp_per_K
        return u

    def update(self, m) -> float:
        self._before = (self._u0, self._i, self._d, self._y_prev, self._first, m.t_s)
        return self.step(m.t_g, m.setpoint)

    def revise(self, m) -> float | None:
        """Sampled timing: the step of the last :meth:`update` redone with ``m``, the same
        measurement time with a reading that came after that sample (T_g of t_k instead of the
        held one of t_k-1); None if ``m`` is not of the last update's time."""
        before = getattr(self, "_before", None)
        if before is None or abs(before[5] - m.t_s) > 1e-6:
            return None
        self._u0, self._i, self._d, self._y_prev, self._first, _t = before
        return self.step(m.t_g, m.setpoint)
