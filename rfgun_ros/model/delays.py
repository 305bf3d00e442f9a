"""Exact transport delays (eqs. (20), (24)) as a history buffer on the integration grid.

The delayed signal (T_1) is stored at every grid point ``t_j = t_0 + j h`` with its one-sided
time derivatives; a look-up between grid points uses the cubic Hermite interpolant of the
segment (fourth-order accurate, continuous in the delay, so the delay can be estimated by
least squares). A delay that is a whole number of steps returns stored values exactly.

Before ``t_0`` the history is the constant initial value (the plant was at rest).
Pure module: no rclpy.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from rfgun_ros.errors import ConfigError


@dataclass(frozen=True)
class Tap:
    """A fixed look-up position ``t_n + offset - delay`` relative to the newest grid point n.

    ``j`` is the (non-positive) relative index of the segment start, ``w`` the Hermite weights
    for (y_j, h*m_right_j, y_{j+1}, h*m_left_{j+1}).
    """

    j: int
    w00: float
    w10: float
    w01: float
    w11: float


def make_tap(delay_s: float, offset_s: float, step_s: float) -> Tap:
    """Tap for the value at ``t_n + offset_s - delay_s``; requires ``offset_s - delay_s <= 0``."""
    rel = (offset_s - delay_s) / step_s
    if abs(rel - round(rel)) < 1e-9:
        rel = float(round(rel))
    if rel > 1e-12:
        raise ConfigError(
            f"delay {delay_s} s is shorter than the look-ahead {offset_s} s of the integration step "
            f"{step_s} s: the sum of delays T_d21 + T_d32 must be >= the integration step")
    j = math.floor(rel)
    s = rel - j
    if j == 0:  # exactly on the newest point
        return Tap(0, 1.0, 0.0, 0.0, 0.0)
    s2, s3 = s * s, s * s * s
    return Tap(j, 2 * s3 - 3 * s2 + 1, (s3 - 2 * s2 + s) * step_s, -2 * s3 + 3 * s2, (s3 - s2) * step_s)


class DelayLine:
    """Ring buffer of a scalar signal with one-sided derivatives on a uniform grid."""

    def __init__(self, step_s: float, max_delay_s: float, initial_value: float):
        if step_s <= 0:
            raise ConfigError(f"integration step = {step_s} s: expected a positive step in s")
        self.step_s = float(step_s)
        self.length = int(math.ceil(max_delay_s / step_s)) + 3
        self.reset(initial_value)

    def reset(self, initial_value: float) -> None:
        n = self.length
        self._y = [float(initial_value)] * n
        self._mr = [0.0] * n   # right derivative at point j (start of segment j)
        self._ml = [0.0] * n   # left derivative at point j (end of segment j-1)
        self._newest = 0       # ring index of the newest grid point

    def set_right_derivative(self, m: float) -> None:
        """Right derivative at the newest point (known once the next segment's input is)."""
        self._mr[self._newest] = m

    def push(self, value: float, left_derivative: float) -> None:
        """Append the next grid point."""
        i = (self._newest + 1) % self.length
        self._y[i] = value
        self._ml[i] = left_derivative
        self._mr[i] = 0.0
        self._newest = i

    def value(self, tap: Tap) -> float:
        """Signal at the tap's position."""
        n = self.length
        a = (self._newest + tap.j) % n
        if tap.w10 == 0.0 and tap.w01 == 0.0 and tap.w11 == 0.0:
            return self._y[a]
        b = (a + 1) % n
        return tap.w00 * self._y[a] + tap.w10 * self._mr[a] + tap.w01 * self._y[b] + tap.w11 * self._ml[b]

    def snapshot(self) -> tuple[list[float], list[float], list[float], int]:
        return list(self._y), list(self._mr), list(self._ml), self._newest

    def restore(self, snap: tuple[list[float], list[float], list[float], int]) -> None:
        self._y, self._mr, self._ml, self._newest = list(snap[0]), list(snap[1]), list(snap[2]), snap[3]
