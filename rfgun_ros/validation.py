"""Shared checks for numbers in user configuration (scenario, tuning files). Pure module.

Every failure is a :class:`~rfgun_ros.errors.ConfigError` naming the key, the value and the unit.
"""
from __future__ import annotations

import math
from typing import Any

from rfgun_ros.errors import ConfigError


def require_number(key: str, value: Any, unit: str, *, positive: bool = False, nonneg: bool = False,
                   integer: bool = False, lo: float | None = None, hi: float | None = None) -> float:
    """``value`` as a finite float meeting the given bounds, else ConfigError(key, value, unit)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(float(value)):
        raise ConfigError(f"{key} = {value!r}: expected a finite number in {unit}")
    v = float(value)
    if integer and (not isinstance(value, int) or v < 1):
        raise ConfigError(f"{key} = {value!r}: expected a positive integer ({unit})")
    if positive and not v > 0:
        raise ConfigError(f"{key} = {value!r}: expected a positive value in {unit}")
    if nonneg and v < 0:
        raise ConfigError(f"{key} = {value!r}: expected a value >= 0 in {unit}")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise ConfigError(f"{key} = {value!r}: expected a value in [{lo}, {hi}] {unit}")
    return v
