"""The resonance-drift outer loop: move the set point to the cavity's resonance (issue #11).

The cavity's resonance temperature T_res drifts (ageing, ambient; scenario ``resonance_drift``,
docs/model.md "Resonance"), and the controllers' model does not know it: with a fixed set point
the gun is held at T_g,SP while the cavity detunes, tan psi = alpha (T_g - T_res) (eq. (18)
extended). The LLRF measures the detuning every tick (probe against forward phase; topic
``/rfgun/llrf/detuning``: the angle psi and ``detuning_K`` = tan(psi)/alpha = T_g - T_res).
:class:`ResonanceTracker` is a slow integral loop on that measurement:

    offset_{k+1} = clamp(offset_k - rate_clamp(d_k dt / tau), -max_offset, +max_offset)
    T_g,SP = nominal + offset

with ``d_k`` the measured detuning in K. With the inner loop (MPC) holding T_g at the set point,
d = T_g,SP - T_res, so the set point error e = T_g,SP - T_res obeys de/dt = -e/tau - dT_res/dt: a
constant resonance offset is removed with the first-order time constant ``tau`` (exactly
(1 - dt/tau)^k per tick in discrete time), and a drift of rate r leaves a lag of r tau.

Why integral action on the measured detuning and not T_res estimated as T_g,sensor - d: the loop
then drives the *true* detuning to zero, whatever the offset of the T_g sensor (a PT100's
calibration error of a few mK would otherwise become a permanent detuning), like the tuner loop
of a superconducting cavity.

Gains from the model (defaults of :class:`TrackerConfig`, values in docs/results.md):

* ``time_constant_s`` = 600 s -- time-scale separation. The inner loop is the MPC on the gun and
  its cooling circuit: the gun's own time constant C_g / k_cg is 13 s (96 kJ/K against
  7.5 kW/K, eq. (6)), the valve lag 3 s, and the MPC settles a disturbance or follows the
  supervisor's set point ramp (1 mK/s) within about a minute. An outer loop ten times slower
  than ~60 s sees the inner loop as a unit gain (d = T_g,SP - T_res) and does not interact with it; the lag on a drift of r = 30 mK / 12 h
  (6.9e-7 K/s, scenario ``resonance_drift_12h``) is r tau = 0.4 mK (psi = 0.6 deg). Faster
  tracking would buy nothing against such drifts and would feed the inner loop's transients
  (a few mK after a cold-water step, seconds long) into the set point.
* ``max_rate_K_per_s`` = 1e-5 K/s (36 mK/h) -- 14x the drift rate of the scenario and 100x below the
  supervisor's set point ramp (1e-3 K/s), so the inner loop follows the moving set point with an
  error of about rate x 60 s = 0.6 mK; it bounds what a wrong detuning reading can do per hour.
  The rate limit acts only while |d| > max_rate tau (6 mK).
* ``max_offset_K`` = 0.05 K -- beyond 50 mK from the nominal set point the resonance has moved by
  more than the klystron's capture half-width (1/|alpha| = 38.5 mK): a case for the operators
  (re-tuning, a new nominal set point), not for an automatic loop; the bound also limits the
  walk of a faulty reading.
* ``max_detuning_K`` = 0.035 K -- a measured |d| above it (just inside the capture half-width) is
  not a drift but a trip or a recovery: the tracker holds (no integration), as it does without
  a reading (no RF pulse: NaN) and while the RF is not at full field.

Pure module: no rclpy.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from rfgun_ros.errors import ConfigError
from rfgun_ros.validation import require_number


@dataclass(frozen=True)
class TrackerConfig:
    """Gains and limits of the resonance tracker (units in the names; reasoning in the module doc)."""

    time_constant_s: float = 600.0
    max_offset_K: float = 0.05
    max_rate_K_per_s: float = 1.0e-5
    max_detuning_K: float = 0.035

    def __post_init__(self) -> None:
        require_number("time_constant_s", self.time_constant_s, "s", positive=True)
        require_number("max_offset_K", self.max_offset_K, "K", nonneg=True)
        require_number("max_rate_K_per_s", self.max_rate_K_per_s, "K/s", positive=True)
        require_number("max_detuning_K", self.max_detuning_K, "K", positive=True)


class ResonanceTracker:
    """The slow outer loop (module doc): set point = ``nominal_degC`` + an offset moved by the
    measured detuning, bounded and rate-limited.

    ``update(detuning_K, dt_s, rf_full=True, hold=False)`` once per control tick returns the set
    point (degC) to request. ``hold``: the caller's reason to freeze the offset (e.g. the
    supervisor is in recovery or standby).
    """

    def __init__(self, nominal_degC: float, config: TrackerConfig | None = None):
        self.cfg = config or TrackerConfig()
        self.nominal_degC = require_number("nominal set point", nominal_degC, "degC")
        self.offset_K = 0.0
        self.held = True           # whether the last update held (no usable reading)
        self.rate_limited = 0      # ticks at the rate limit
        self.bounded = 0           # ticks at the offset bound

    @property
    def setpoint_degC(self) -> float:
        return self.nominal_degC + self.offset_K

    def reset(self, nominal_degC: float | None = None, offset_K: float = 0.0) -> None:
        """Start again (an operator's new nominal set point: the offset restarts at ``offset_K``)."""
        if nominal_degC is not None:
            self.nominal_degC = require_number("nominal set point", nominal_degC, "degC")
        m = self.cfg.max_offset_K
        self.offset_K = min(max(require_number("offset", offset_K, "K"), -m), m)

    def update(self, detuning_K: float, dt_s: float, *, rf_full: bool = True, hold: bool = False) -> float:
        """One tick: ``detuning_K`` = T_g - T_res measured by the LLRF (K; NaN = no reading),
        ``dt_s`` the tick length (s). Returns the set point (degC)."""
        if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s >= 0):
            raise ConfigError(f"dt_s = {dt_s!r}: expected a tick length >= 0 in s")
        cfg = self.cfg
        d = float(detuning_K) if isinstance(detuning_K, (int, float)) else math.nan
        self.held = hold or not rf_full or not math.isfinite(d) or abs(d) > cfg.max_detuning_K
        if self.held:
            return self.setpoint_degC
        step = -d * dt_s / cfg.time_constant_s
        lim = cfg.max_rate_K_per_s * dt_s
        if abs(step) > lim:
            step = math.copysign(lim, step)
            self.rate_limited += 1
        o = self.offset_K + step
        m = cfg.max_offset_K
        if abs(o) > m:
            o = math.copysign(m, o)
            self.bounded += 1
        self.offset_K = o
        return self.setpoint_degC
