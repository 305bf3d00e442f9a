"""The in-process plant + LLRF for RF trips, restarts and start-ups, with the heater as actuator.

Built on :class:`rfgun_ros.loop.PlantRunner` (the true plant of the node graph, its valve slew
limit and sensor noise) and the LLRF amplitude loop of :mod:`rfgun_ros.model.llrf` stepped
pulse by pulse like :class:`rfgun_ros.loop.LlrfRunner`, against the cavity's resonance T_res(t)
of the plant (``resonance_temperature_degC`` plus the scenario's ``resonance_drift``: eq. (18) as
tan psi = alpha (T_g - T_res), docs/model.md "Resonance"), not against the set point. Added here:

* the heater as actuator: ``advance(valve, p_for_W, heater)`` with the agreed contract
  (clamped to [0, 1], a non-finite command holds the last one, slew limit ``max_heater_step``
  per tick), applied by ``PlantRunner.advance(..., heater=...)``;
* RF-off intervals and the restart profile (:mod:`rfgun_ros.planning.restart`); an optional RF
  *permit* (start-up: the supervisor lets the RF start when the gun is ready);
* a start-up state (the whole circuit at one temperature, valve closed).

Pure module: no rclpy.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from rfgun_ros.errors import ConfigError
from rfgun_ros.loop import DEFAULT_MAX_VALVE_STEP, Measurement, PlantRunner
from rfgun_ros.model.llrf import make_llrf
from rfgun_ros.planning.restart import ImmediateRestart, RfRestart
from rfgun_ros.scenario import Scenario, scenario_from_mapping

#: Largest change of the applied heater power per control period (fraction of 6 kW): full range in
#: 10 s. A thyristor-driven flow heater follows its command within about one mains half-wave; the
#: limit protects the elements from thermal shock and bounds what one garbage command can do
#: (0.6 kW per tick, against ~3.5 kW of cold-water cooling per 0.05 valve step). A guess, made a
#: parameter everywhere (``max_heater_step``).
DEFAULT_MAX_HEATER_STEP = 0.1


@dataclass(frozen=True)
class RfStatus:
    """What the LLRF reports per tick: ``on`` (field asked for), field fraction 0..1, state name."""

    on: bool
    field_fraction: float
    state: str = "on"       # on | off | tripped | restarting (names of the RF state machine)


@dataclass(frozen=True)
class Case:
    """One recovery case: an RF-off interval of ``rf_off_s`` starting at ``trip_at_s`` (0 = none),
    or a start-up (``startup_degC``: the whole circuit at that temperature at t = 0, RF held off
    until the controller permits it). ``after_s``: simulated time after the RF-off end."""

    name: str
    rf_off_s: float = 0.0
    trip_at_s: float = 60.0
    startup_degC: float | None = None
    after_s: float = 1800.0

    @property
    def rf_end_s(self) -> float:
        """End of the RF-off interval (start-up: 0, the start of the start-up)."""
        return 0.0 if self.startup_degC is not None else self.trip_at_s + self.rf_off_s

    @property
    def duration_s(self) -> float:
        return math.ceil(self.rf_end_s + self.after_s)


#: The cases of issue #11 (trip lengths; operator RF-off of 8 h; start-up from 30 degC).
CASES = (
    Case("trip 0.1 s", 0.1), Case("trip 1 s", 1.0), Case("trip 10 s", 10.0), Case("trip 90 s", 90.0),
    Case("trip 10 min", 600.0), Case("trip 1 h", 3600.0), Case("RF off 8 h", 8 * 3600.0),
    Case("start-up 30 degC", startup_degC=30.0, after_s=7200.0),
)


def case_by_name(name: str) -> Case:
    for c in CASES:
        if c.name == name or c.name.replace(" ", "") == name.replace(" ", ""):
            return c
    raise ConfigError(f"case {name!r}: expected one of {[c.name for c in CASES]}")


def case_scenario(case: Case, *, noise_K: float = 0.001, seed: int = 1) -> Scenario:
    """The scenario of a case: nominal parameters, constant inputs, no ``rf_off`` (the rig has it)."""
    return scenario_from_mapping({"name": case.name, "duration_s": case.duration_s, "seed": seed,
                                  "sensor_noise_std_K": noise_K}, where=f"case {case.name!r}")


class _PlantClock:
    """What both rigs read from their :class:`rfgun_ros.loop.PlantRunner` ``self.plant``."""

    plant: PlantRunner

    @property
    def t_s(self) -> float:
        return self.plant.t_s

    @property
    def t_res(self) -> float:
        """The cavity's resonance temperature now (degC): the plant's T_res(t), eq. (18)."""
        return self.plant.resonance_degC()


class Rig(_PlantClock):
    """Plant + RF for one case; ``tick(valve, heater)`` per control period.

    Order per tick as :func:`rfgun_ros.loop.run_closed_loop`: ``m = measure()`` (with the LLRF's
    answer of the tick), the controller decides, ``advance(valve, heater)``.
    """

    def __init__(self, case: Case, *, restart: RfRestart | None = None, noise_K: float = 0.001, seed: int = 1,
                 max_valve_step: float = DEFAULT_MAX_VALVE_STEP, max_heater_step: float = DEFAULT_MAX_HEATER_STEP,
                 scenario: Scenario | None = None):
        if not (math.isfinite(max_heater_step) and max_heater_step >= 0):
            raise ConfigError(f"max_heater_step = {max_heater_step!r}: expected a fraction >= 0 per period")
        self.case = case
        self.restart = restart or ImmediateRestart()
        self.scenario = scenario or case_scenario(case, noise_K=noise_K, seed=seed)
        self.plant = PlantRunner(self.scenario, max_valve_step=max_valve_step, max_heater_step=max_heater_step)
        self.params = self.plant.params
        self.max_heater_step = float(max_heater_step)
        self.heater_rate_limited = 0
        p = self.params
        self.p0 = p.forward_power_W
        self.llrf = make_llrf("amplitude_loop", p, self.plant.p_for_W)   # the steady state of the plant
        self.pulses = max(1, int(round(self.scenario.control_period_s * p.rf_repetition_Hz)))
        self.pulse_dt = self.scenario.control_period_s / self.pulses
        self.permitted = case.startup_degC is None   # start-up: RF waits for the controller's permit
        self.rf_end_s = case.rf_end_s
        if case.startup_degC is not None:
            t0 = float(case.startup_degC)
            self.plant.sim.reset((t0, t0, 0.0, t0, t0))
            self.plant.valve_applied = 0.0
            self.llrf.reset(0.0)
            self.plant.p_for_W = 0.0
            self.rf_end_s = math.inf                 # set when the permit comes
        self.p_cav_W = float("nan")
        self.saturated_pulses = 0                    # pulses with the field not held (P_req > P_max)

    def rf_off_at(self, t: float) -> bool:
        c = self.case
        if c.startup_degC is not None:
            return t < self.rf_end_s
        return c.trip_at_s <= t < c.trip_at_s + c.rf_off_s

    def field_fraction(self, t: float) -> float:
        if self.rf_off_at(t):
            return 0.0
        if t < self.rf_end_s:   # before the trip
            return 1.0
        return float(self.restart.field_fraction(t - self.rf_end_s))

    def permit(self) -> None:
        """Start-up: the controller lets the RF start now (the restart profile runs from here)."""
        if not self.permitted:
            self.permitted = True
            self.rf_end_s = self.t_s

    def status(self) -> RfStatus:
        t = self.t_s
        f = self.field_fraction(t)
        if self.rf_off_at(t):
            return RfStatus(False, 0.0, "off")
        if f < 1.0:
            return RfStatus(f > 0.0, f, "restarting")
        return RfStatus(True, 1.0, "on")

    def measure(self) -> Measurement:
        """Sensors at t_k, then the LLRF's pulses of [t_k, t_k+1) (its answer: cavity power)."""
        m = self.plant.measure()
        t_g = self.plant.sim.x[0]
        alpha = self.params.detuning_coeff_per_K
        pulses, psi = [], []
        for i in range(self.pulses):
            t = m.t_s + i * self.pulse_dt
            f = self.field_fraction(t)
            if f <= 0.0:
                self.llrf.reset(0.0)
                pulses.append(0.0)
                continue
            nominal = f * f * self.p0
            t_res = self.plant.resonance_degC(t)
            if self.llrf.saturated(t_g, t_res, nominal):
                self.saturated_pulses += 1
            pulses.append(self.llrf.step(self.pulse_dt, t_g, t_res, nominal))
            psi.append(math.atan(alpha * (t_g - t_res)))
        self._p_avg = sum(pulses) / len(pulses)
        tp = alpha * (t_g - self.plant.resonance_degC(m.t_s))
        self.p_cav_W = self._p_avg / (1.0 + tp * tp)
        # the LLRF's measured detuning of the tick (as loop.LlrfRunner: mean psi over pulses with RF)
        d_rad = sum(psi) / len(psi) if psi else math.nan
        d_K = math.tan(d_rad) / alpha if psi else math.nan
        return dataclasses.replace(m, p_cav_W=self.p_cav_W, detuning_rad=d_rad, detuning_K=d_K)

    def advance(self, valve: float, heater: float) -> None:
        pl = self.plant
        h = min(max(float(heater), 0.0), 1.0) if math.isfinite(heater) else pl.heater_applied
        if self.max_heater_step > 0 and abs(h - pl.heater_applied) > self.max_heater_step:
            h = pl.heater_applied + math.copysign(self.max_heater_step, h - pl.heater_applied)
            self.heater_rate_limited += 1
        pl.advance(valve, self._p_avg, heater=h)


class ScenarioRig(_PlantClock):
    """The rig's interface (``status``, ``measure``, ``advance``, ``permit``) on a scenario file with
    the node graph's cores: :class:`rfgun_ros.loop.PlantRunner` and :class:`rfgun_ros.loop.LlrfRunner`
    (the RF state machine of :mod:`rfgun_ros.model.rf_state`: interlock delay, field ramp that pauses
    on unheld pulses, trips on unheld pulses in state ``on``; the resonance T_res(t)). Used by the
    minimum-time computation so that the limit and the closed loop of ``rfgun results`` see the
    same RF.

    ``status()`` steps the LLRF over the coming tick (its report is what the tick's measurement
    carries); ``measure()`` returns that measurement; ``advance`` integrates the plant.
    ``rf_end_s``: end of the scenario's RF-off window (trip request or operator window; start-up:
    the time of the permit).
    """

    def __init__(self, scenario: Scenario, *, max_valve_step: float = DEFAULT_MAX_VALVE_STEP,
                 max_heater_step: float = DEFAULT_MAX_HEATER_STEP):
        from rfgun_ros.loop import LlrfRunner
        self.scenario = scenario
        self.plant = PlantRunner(scenario, max_valve_step=max_valve_step, max_heater_step=max_heater_step)
        self.params = self.plant.params
        self.llrf = LlrfRunner(scenario, self.plant.params)
        self.startup = scenario.initial_circuit_degC is not None
        ends = [b for _, b in scenario.rf_off] + [b for a, b in scenario.rf_operator_off if a > 0.0]
        self.rf_end_s = math.inf if self.startup else (max(ends) if ends else 0.0)
        self._m: Measurement | None = None
        self.heater_rate_limited = 0

    @property
    def permitted(self) -> bool:
        return self.llrf.rf.state != "off"

    @property
    def saturated_pulses(self) -> int:
        return 0

    def permit(self) -> None:
        """Start-up: the controller lets the RF start (operator on: the field ramp starts now)."""
        if self.startup and self.llrf.rf.state == "off":
            self.llrf.rf.request_on(self.t_s, "permit")
            self.rf_end_s = self.t_s

    def _tick(self) -> Measurement:
        if self._m is None:
            m = self.plant.measure()
            self._p_avg, _ = self.llrf.tick(m.t_s, m.t_g_true)
            r = self.llrf.last
            self._m = dataclasses.replace(m, p_cav_W=r.cavity_power_W, detuning_rad=r.detuning_rad,
                                          detuning_K=r.detuning_K, rf_state_code=r.rf_state_code,
                                          field_fraction=r.field_fraction)
        return self._m

    def status(self) -> RfStatus:
        r = self._tick()
        state = {0: "off", 1: "on", 2: "off", 3: "restarting"}[r.rf_state_code]
        f = r.field_fraction if state != "off" else 0.0
        return RfStatus(state != "off", f, state)

    def measure(self) -> Measurement:
        return self._tick()

    def advance(self, valve: float, heater: float) -> None:
        self._tick()
        self.plant.advance(valve, self._p_avg, heater)
        self.heater_rate_limited = self.plant.heater_rate_limited
        self._m = None


def recovery_time_full_s(t_s, t_g, setpoint, t_from_s: float, full, band_K: float = 0.010) -> float:
    """Time from ``t_from_s`` until ``|T_g - T_g,SP| <= band`` for good *with the RF at full field*
    (``full``: bool per tick; issue #11's definition); inf if never. ``setpoint``: scalar or array."""
    t = np.asarray(t_s, float)
    out = (np.abs(np.asarray(t_g, float) - np.asarray(setpoint, float)) > band_K) | ~np.asarray(full, bool)
    sel = t >= t_from_s - 1e-9
    if not np.any(sel) or out[-1]:
        return math.inf
    idx = np.nonzero(out & sel)[0]
    if len(idx) == 0:
        return max(float(t[np.nonzero(sel)[0][0]] - t_from_s), 0.0)
    return float(t[idx[-1] + 1] - t_from_s)


@dataclass
class RigLog:
    """Per-tick arrays of a rig run (N ticks): command at t_k applied over [t_k, t_k+1)."""

    case: Case
    t_s: np.ndarray
    t_g_true: np.ndarray
    valve: np.ndarray
    heater: np.ndarray
    p_for_W: np.ndarray
    field_fraction: np.ndarray
    mode: list[str]
    rf_end_s: float
    saturated_pulses: int
    step_time_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    valve_cmd: np.ndarray = field(default_factory=lambda: np.zeros(0))    # the controller's commands
    heater_cmd: np.ndarray = field(default_factory=lambda: np.zeros(0))
    valve_rate_limited: int = 0      # ticks where the plant had to cut a valve command
    heater_rate_limited: int = 0


def run_rig(case: Case, controller, *, restart: RfRestart | None = None, noise_K: float = 0.001, seed: int = 1,
            max_heater_step: float = DEFAULT_MAX_HEATER_STEP, duration_s: float | None = None,
            progress: Callable[[int, int], None] | None = None) -> RigLog:
    """Run ``controller`` (``update(m, rf) -> (valve, heater)``, ``reset(valve, heater)``) on a case.

    A controller with ``rf_permit`` (bool attribute) lets the RF start in a start-up case.
    """
    import time
    rig = Rig(case, restart=restart, noise_K=noise_K, seed=seed, max_heater_step=max_heater_step)
    controller.reset(rig.plant.valve_applied, rig.plant.heater_applied)
    n = int(round((duration_s or case.duration_s) / rig.scenario.control_period_s))
    t, tg, vv, hh, pf, ff, st, vc, hc = (np.empty(n) for _ in range(9))
    modes: list[str] = []
    for k in range(n):
        status = rig.status()
        m = rig.measure()
        t0 = time.perf_counter()
        valve, heater = controller.update(m, status)
        st[k] = time.perf_counter() - t0
        vc[k], hc[k] = valve, heater
        if getattr(controller, "rf_permit", True):
            rig.permit()
        rig.advance(valve, heater)
        t[k], tg[k], vv[k], hh[k], pf[k], ff[k] = (m.t_s, m.t_g_true, rig.plant.valve_applied,
                                                   rig.plant.heater_applied, rig._p_avg, status.field_fraction)
        modes.append(getattr(controller, "mode", ""))
        if progress and (k % 600 == 0 or k == n - 1):
            progress(k + 1, n)
    return RigLog(case, t, tg, vv, hh, pf, ff, modes, rig.rf_end_s, rig.saturated_pulses, st, vc, hc,
                  rig.plant.rate_limited, rig.heater_rate_limited)


def recovery_time_s(t_s, t_g, t_res: float, t_from_s: float, band_K: float = 0.010) -> float:
    """Time from ``t_from_s`` until ``|T_g - T_res| <= band`` for good (to the end); inf if never."""
    t = np.asarray(t_s, float)
    out = np.abs(np.asarray(t_g, float) - t_res) > band_K
    out &= t >= t_from_s - 1e-9
    if not np.any(t >= t_from_s - 1e-9):
        return math.inf
    if out[-1]:
        return math.inf
    idx = np.nonzero(out)[0]
    if len(idx) == 0:
        # never outside after t_from: back at the first sample at or after t_from
        first = int(np.nonzero(t >= t_from_s - 1e-9)[0][0])
        return max(float(t[first] - t_from_s), 0.0)
    return float(t[idx[-1] + 1] - t_from_s)
