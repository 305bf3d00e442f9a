"""The pure cores of the node graph, and the same loop run in one process.

* :class:`PlantRunner` -- what ``plant_sim`` steps: the true plant (scenario mismatch applied),
  the scenario's exogenous inputs, seeded sensor noise, the applied actuators.
* :class:`LlrfRunner` -- what ``llrf_emulator`` steps: 10 RF pulses per control tick from the
  true gun temperature (the cavity detunes with the real temperature, not a sensor's reading).
* :func:`run_closed_loop` -- plant + LLRF + a controller in one process, tick by tick in exactly
  the order of the lockstep protocol (docs in msg_conventions.md). The node graph in lockstep
  reproduces it bit for bit; tests, the results table and identification data use it.

A controller is any object with ``reset(valve)`` (bumpless start from the applied valve) and
``update(measurement) -> valve command`` (or a pair ``(valve, heater)``: the heater as an
actuator, issue #11). Pure module: no rclpy.

Issue #11: the cavity's resonance T_res (plant parameter ``resonance_temperature_degC`` plus the
scenario's ``resonance_drift``) sets the detuning, not the set point; the LLRF runs the RF state
machine of :mod:`rfgun_ros.model.rf_state` and reports per tick its measured detuning and RF
state (:class:`LlrfTick`); the plant takes a heater command and sees RF off when the LLRF is lost.
"""
from __future__ import annotations

import dataclasses
import math

from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np

from rfgun_ros.errors import ConfigError, ModelError
from rfgun_ros.model.llrf import make_llrf
from rfgun_ros.model.parameters import PlantParams
from rfgun_ros.model.plant import GunPlant
from rfgun_ros.model.rf_state import OFF, ON, STATE_CODES, TRIPPED, RfStateMachine, RfStateParams
from rfgun_ros.model.simulate import DEFAULT_STEP_S, Simulator
from rfgun_ros.model.trim import trim
from rfgun_ros.scenario import Scenario
from rfgun_ros.supervision.modes import SETPOINT_MAX_DEGC, SETPOINT_MIN_DEGC, SETPOINT_RATE_K_PER_S, SetpointRamp

SENSORS = ("t_g", "t_1", "t_2", "t_3", "t_4", "t_cw")


@dataclass(frozen=True)
class Measurement:
    """What the plant publishes at t_k (temperatures in degC, noisy; fractions 0..1; power W)."""

    t_s: float
    t_g: float
    t_1: float
    t_2: float
    t_3: float
    t_4: float
    t_cw: float
    setpoint: float
    valve_applied: float      # alpha_v command the plant applied over [t_k-1, t_k)
    heater: float             # alpha_h applied
    pump: float               # alpha_p applied
    p_for_W: float            # average forward power over [t_k-1, t_k)
    t_g_true: float           # noise-free T_g, for evaluation only
    p_cav_W: float = float("nan")   # the LLRF's answer of this tick: cavity (probe) power
                                    # P_for cos^2 psi over [t_k, t_k+1), W (NaN = not received)
    # the LLRF's report of this tick (topics /rfgun/llrf/detuning and /rfgun/llrf/rf_state);
    # NaN / -1 = not received (or no RF pulse in the tick: no phase to measure)
    detuning_rad: float = float("nan")   # mean measured detuning angle psi over the tick, rad
    detuning_K: float = float("nan")     # tan(psi) / alpha = T_g - T_res, K
    rf_state_code: int = -1              # 0 off, 1 on, 2 tripped, 3 restarting (rf_state.STATE_CODES)
    field_fraction: float = float("nan")  # amplitude set point of the tick's last pulse, 0..1


class Controller(Protocol):
    def reset(self, valve: float) -> None: ...

    def update(self, m: Measurement) -> float: ...


#: Largest change of the applied valve position per control period (fraction of the stroke): the
#: valve drive's command slew limit, full stroke in 20 s. Without it one garbage command of 1.0 (or
#: 0.6) applied for one tick collapsed the gun by kelvins (the amplitude-loop LLRF's cold side,
#: docs/faults.md), and with 0.2 a 24 h soak still collapsed with a calm PI; with 0.05 a one-tick
#: command of +-1 costs 12 / 10 mK (calm PI), 9 / 6 mK (shipped PID), 6 / 6 mK (shipped MPC), each
#: recovered. The shipped controllers' largest move in the five results scenarios is 0.06.
DEFAULT_MAX_VALVE_STEP = 0.05

#: Largest change of the applied heater signal per control period (fraction of full power): the
#: same protection as the valve's against one garbage command. An electric heater has no
#: mechanical drive to limit it; 0.1 (full range in 10 s, 600 W per s) is far faster than any
#: thermal time constant of the circuit (the heater volume turns over in tens of seconds), so a
#: controller loses nothing, and one wrong command of 1.0 moves the heater by 600 W for a tick.
DEFAULT_MAX_HEATER_STEP = 0.1

#: What the plant applies for a tick without an LLRF answer (the LLRF process lost): the RF is
#: off (the interlock removes the drive when its controller is gone), not a held forward power.
LLRF_LOST_FORWARD_POWER_W = 0.0


def resonance_degC(scenario: Scenario, params: PlantParams, t_s: float) -> float:
    """The cavity's resonance temperature T_res at ``t_s`` (degC): the plant parameter plus the
    scenario's drift (eq. (18) extended)."""
    return params.resonance_temperature_degC + scenario.resonance_offset_K(t_s)


def initial_forward_power_W(scenario: Scenario, params: PlantParams, llrf_model: str | None = None) -> float:
    """Forward power (W) the LLRF gives in steady state at t = 0 with T_g at the set point.

    0 if the RF is off at t = 0 (trip window or operator off). With the resonance at the set
    point it is the nominal power; otherwise the amplitude loop asks P_0 (1 + tan^2 psi) (eq. (15),
    up to the klystron limit) and the fit (40) P_0 + K_LLRF tan psi.
    """
    if scenario.operator_off_at(0.0) or not scenario.rf_on_at(0.0):
        return 0.0
    p0 = scenario.nominal_forward_power_W(0.0)
    tp = params.detuning_coeff_per_K * (scenario.setpoint.value(0.0) - resonance_degC(scenario, params, 0.0))
    if (llrf_model or scenario.llrf_model) == "amplitude_loop":
        return min(p0 * (1.0 + tp * tp), params.klystron_max_power_W)
    return min(max(p0 + params.llrf_fit_gain_W * tp, 0.0), params.klystron_max_power_W)


class PlantRunner:
    """The simulated plant, one control period per :meth:`advance`.

    ``max_valve_step``: the applied valve moves at most this fraction of the stroke per period
    (0 = no limit); limited periods are counted in ``rate_limited``. ``max_heater_step``: the same
    for a commanded heater (fraction of full power per period; ``heater_rate_limited``). A
    non-finite heater command is rejected (the applied value held; ``rejected_heater``).

    Start: the steady state at the scenario's set point for its initial inputs, with the
    cavity's resonance T_res(0) (eq. (18)) and the forward power the LLRF holds there; or, with
    the scenario's ``initial_circuit_degC``, a circuit at that uniform temperature with the valve
    closed and no RF (``op`` is then None).
    """

    def __init__(self, scenario: Scenario, true_params: PlantParams | None = None, *,
                 step_s: float = DEFAULT_STEP_S, seed: int | None = None,
                 max_valve_step: float = DEFAULT_MAX_VALVE_STEP,
                 max_heater_step: float = DEFAULT_MAX_HEATER_STEP):
        self.scenario = scenario
        self.params = true_params or scenario.true_params()
        self.plant = GunPlant(self.params)
        ex = scenario.inputs_at(0.0)
        t_res0 = resonance_degC(scenario, self.params, 0.0)
        if scenario.initial_circuit_degC is None:
            # start in the true plant's steady state for the scenario's initial inputs
            p_start = initial_forward_power_W(scenario, self.params)
            try:
                self.op = trim(self.plant, setpoint_degC=ex.setpoint_degC, forward_power_W=p_start,
                               cold_water_degC=ex.cold_water_degC, pump_fraction=ex.pump_fraction,
                               heater_fraction=ex.heater_fraction, resonance_degC=t_res0)
            except ModelError as exc:
                if p_start > 0:
                    raise
                raise ConfigError(
                    f"scenario {scenario.name!r}: the RF is off at t = 0 s and there is no steady state at "
                    f"the set point without it ({exc}); start from a cold circuit with initial_circuit_degC "
                    "(degC) or let the RF window start later") from None
            x0, valve0, p0 = self.op.state, self.op.valve, self.op.inputs[1]
        else:
            t0 = scenario.initial_circuit_degC
            self.op = None
            x0, valve0, p0 = (t0, t0, 0.0, t0, t0), 0.0, 0.0
        self.sim = Simulator(self.plant, x0, step_s=step_s)
        self.rng = np.random.default_rng(scenario.seed if seed is None else seed)
        self.period_s = scenario.control_period_s
        self.k = 0
        self.valve_applied = valve0
        # actuator readback: the positions applied over [t_k-1, t_k) (at k = 0 the initial ones)
        self.heater_applied, self.pump_applied = ex.heater_fraction, ex.pump_fraction
        self.p_for_W = p0
        self._noise_std = scenario.sensor_noise_std_K
        if not (math.isfinite(max_valve_step) and max_valve_step >= 0):
            raise ConfigError(f"max_valve_step = {max_valve_step!r}: expected a fraction of the stroke >= 0 per period")
        if not (math.isfinite(max_heater_step) and max_heater_step >= 0):
            raise ConfigError(f"max_heater_step = {max_heater_step!r}: expected a fraction of full heater "
                              "power >= 0 per period")
        self.max_valve_step = float(max_valve_step)
        self.max_heater_step = float(max_heater_step)
        self.rate_limited = 0
        self.heater_rate_limited = 0
        self.rejected_heater = 0
        self.llrf_lost_ticks = 0
        self.llrf_lost = False    # the last advance had no LLRF answer (RF off)

    def resonance_degC(self, t_s: float | None = None) -> float:
        """The true cavity's resonance temperature T_res at ``t_s`` (default: now), degC."""
        return resonance_degC(self.scenario, self.params, self.t_s if t_s is None else t_s)

    @property
    def t_s(self) -> float:
        return self.k * self.period_s

    def measure(self) -> Measurement:
        """Sensors at t_k; draws the noise of this tick (fixed order: T_g, T_1..T_4, T_cw)."""
        ex = self.scenario.inputs_at(self.t_s)
        u = (self.resonance_degC(), self.p_for_W, self.heater_applied, self.valve_applied, ex.cold_water_degC,
             self.pump_applied)
        y = self.sim.outputs(u)
        noise = self.rng.standard_normal(6) * self._noise_std if self._noise_std > 0 else np.zeros(6)
        vals = [y[0], y[1], y[2], y[3], y[4], ex.cold_water_degC]
        n = [v + float(e) for v, e in zip(vals, noise)]
        return Measurement(self.t_s, n[0], n[1], n[2], n[3], n[4], n[5], ex.setpoint_degC, self.valve_applied,
                           self.heater_applied, self.pump_applied, self.p_for_W, y[0])

    def advance(self, valve_cmd: float, p_for_W: float | None, heater: float | None = None, *,
                valve_from_s: float = 0.0, earlier: tuple[tuple[float, float], ...] = ()) -> None:
        """Integrate [t_k, t_k+1) with the valve command and the tick's average forward power (W).

        ``p_for_W = None``: no LLRF answer for this tick (the LLRF process lost): the plant sees RF
        off (:data:`LLRF_LOST_FORWARD_POWER_W`), not a held forward power; counted in
        ``llrf_lost_ticks``. ``heater``: a heater command (fraction 0..1) or None = the scenario's
        heater profile; a command is clamped to [0, 1], slew-limited by ``max_heater_step`` and a
        non-finite one rejected (the applied value is held). ``valve_from_s`` > 0 (sampled timing,
        the plant's zero-order hold from the command's stamp): the valve applied so far is held
        over [t_k, t_k + valve_from_s) and the command applies after it (a multiple of the
        integration step, < the period); the readback of t_k+1 is the command. ``earlier``:
        ``((from_s, valve), ...)`` commands of the same period before it (increasing from_s <
        valve_from_s; a controller that revised its command), each from its own offset. Every
        valve of the period is slew-limited against the valve at t_k.
        """
        ex = self.scenario.inputs_at(self.t_s)
        v_before = self.valve_applied
        v = min(max(float(valve_cmd), 0.0), 1.0) if math.isfinite(valve_cmd) else self.valve_applied
        step = self.max_valve_step
        if step > 0 and abs(v - self.valve_applied) > step:
            v = self.valve_applied + math.copysign(step, v - self.valve_applied)
            self.rate_limited += 1
        self.valve_applied = v
        h = self._heater(heater, ex.heater_fraction)
        self.heater_applied, self.pump_applied = h, ex.pump_fraction
        self.llrf_lost = p_for_W is None
        if self.llrf_lost:
            self.llrf_lost_ticks += 1
            p_for_W = LLRF_LOST_FORWARD_POWER_W
        self.p_for_W = max(float(p_for_W), 0.0)
        u = (self.resonance_degC(), self.p_for_W, h, v, ex.cold_water_degC, ex.pump_fraction)
        # amplitude loop: the LLRF chose this tick's power for the detuning at T_g(t_k) and holds
        # |V_cav| pulse by pulse; the fit (40) gives a power that is held over the tick
        hold_v = self.scenario.llrf_model == "amplitude_loop" and self.p_for_W > 0
        detune = self.sim.x[0] if hold_v else None
        if valve_from_s > 0:
            if not valve_from_s < self.period_s:
                raise ConfigError(f"valve_from_s = {valve_from_s!r} s: expected 0 <= it < the period {self.period_s} s")
            t, held = 0.0, v_before
            for t_e, v_e in tuple(earlier) + ((valve_from_s, None),):
                if t_e > t:
                    self.sim.step((u[0], u[1], u[2], held, u[4], u[5]), t_e - t, detune_degC=detune)
                    t = t_e
                if v_e is not None and math.isfinite(v_e):
                    held = min(max(float(v_e), 0.0), 1.0)
                    if step > 0 and abs(held - v_before) > step:
                        held = v_before + math.copysign(step, held - v_before)
            self.sim.step(u, self.period_s - valve_from_s, detune_degC=detune)
        else:
            self.sim.step(u, self.period_s, detune_degC=detune)
        self.k += 1

    def _heater(self, cmd: float | None, scenario_value: float) -> float:
        """The heater signal to apply this tick (see :meth:`advance`)."""
        if cmd is None:
            return scenario_value
        try:
            c = float(cmd)
        except (TypeError, ValueError):
            c = math.nan
        if not math.isfinite(c):
            self.rejected_heater += 1
            return self.heater_applied
        c = min(max(c, 0.0), 1.0)
        step = self.max_heater_step
        if step > 0 and abs(c - self.heater_applied) > step:
            c = self.heater_applied + math.copysign(step, c - self.heater_applied)
            self.heater_rate_limited += 1
        return c

    @property
    def done(self) -> bool:
        return self.k >= self.scenario.n_ticks


@dataclass(frozen=True)
class LlrfTick:
    """What the LLRF reports for the tick [t_s, t_s + period) (units in the names).

    ``detuning_rad``: mean of psi = atan(alpha (T_g - T_res)) (eq. (18)) over the tick's pulses with
    RF (an LLRF measures it as the probe phase against the forward wave); NaN if no pulse had RF.
    ``detuning_K`` = tan(detuning_rad) / alpha (T_g - T_res, K). ``rf_state`` / ``field_fraction``:
    the RF state and amplitude set point (0..1) of the tick's last pulse.
    """

    t_s: float
    forward_power_W: float
    cavity_power_W: float
    detuning_rad: float
    detuning_K: float
    rf_state: str
    field_fraction: float
    pulses_with_rf: int
    unheld_pulses: int      # pulses of this tick whose field the klystron could not hold
    trips: int              # trips so far

    @property
    def rf_state_code(self) -> int:
        return STATE_CODES[self.rf_state]


class LlrfRunner:
    """LLRF emulator core: per tick, ``pulses_per_tick`` pulses at the RF repetition rate.

    Each pulse: the RF state machine (:class:`~rfgun_ros.model.rf_state.RfStateMachine`, the
    scenario's ``rf_interlock`` unless ``rf_params``) gives the field fraction f; the LLRF model
    runs with the amplitude set point f times nominal (forward power f^2 P_0 (1 + tan^2 psi) for the
    amplitude loop, eq. (15)) against the cavity's resonance T_res (eq. (18)); whether the field
    was held goes back to the state machine. The scenario's ``rf_off`` windows are trip requests,
    its ``rf_operator_off`` windows operator off/on requests (edges). ``initial_rf_state``: None =
    'off' if an operator window covers t = 0, else 'on'; a restarted LLRF process may pass
    'tripped' or 'restarting'. Operator requests: ``self.rf.request_off/on/trip(t_s)``.
    """

    def __init__(self, scenario: Scenario, params: PlantParams | None = None, model: str | None = None, *,
                 rf_params: RfStateParams | None = None, initial_rf_state: str | None = None):
        self.scenario = scenario
        self.params = params or scenario.true_params()
        self.model_name = model or scenario.llrf_model
        self._op_off = scenario.operator_off_at(0.0)
        state = initial_rf_state or (OFF if self._op_off else ON)
        # a restarted LLRF process (initial 'tripped'): the restart delay counts from its first pulse
        self.rf = RfStateMachine(rf_params or scenario.rf_interlock, initial_state=state,
                                 t0_s=None if initial_rf_state == TRIPPED else 0.0)
        p_init = initial_forward_power_W(scenario, self.params, self.model_name) if state == ON else 0.0
        self.llrf = make_llrf(self.model_name, self.params, p_init)
        if self.model_name == "fit" and state == ON and p_init > 0:
            self.llrf.reset(p_init - scenario.nominal_forward_power_W(0.0))
        self.pulses_per_tick = max(1, int(round(scenario.control_period_s * self.params.rf_repetition_Hz)))
        self.pulse_dt_s = scenario.control_period_s / self.pulses_per_tick
        self._alpha = self.params.detuning_coeff_per_K
        self.last: LlrfTick | None = None

    def resonance_degC(self, t_s: float) -> float:
        """The cavity's resonance temperature T_res at ``t_s`` (degC)."""
        return resonance_degC(self.scenario, self.params, t_s)

    def tick(self, t_s: float, t_g_true: float, setpoint: float | None = None) -> tuple[float, list[float]]:
        """Average forward power (W) over [t_s, t_s + period) and the per-pulse values (W).

        ``t_g_true``: the real gun temperature (degC) the cavity detunes with. ``setpoint`` is not
        used (the detuning follows the cavity's resonance, not the set point); it is accepted so
        callers of the older signature keep working. The tick's report is ``self.last``.
        """
        sc, rf, llrf, dt, alpha = self.scenario, self.rf, self.llrf, self.pulse_dt_s, self._alpha
        pulses = []
        psi_sum, n_rf, unheld = 0.0, 0, 0
        for i in range(self.pulses_per_tick):
            t = t_s + i * dt
            op_off = sc.operator_off_at(t) if sc.rf_operator_off else False
            if op_off != self._op_off:
                (rf.request_off if op_off else rf.request_on)(t, "scenario rf_operator_off window")
                self._op_off = op_off
            f = rf.step(t, trip_request=not sc.rf_on_at(t))
            if f > 0.0:
                t_res = self.resonance_degC(t)
                nominal = sc.nominal_forward_power_W(t)
                if f != 1.0:
                    nominal *= f * f          # amplitude set point f |V_0|: eq. (15)
                pulses.append(llrf.step(dt, t_g_true, t_res, nominal))
                held = not llrf.saturated(t_g_true, t_res, nominal)
                psi_sum += math.atan(alpha * (t_g_true - t_res))
                n_rf += 1
            else:
                llrf.reset(0.0)
                pulses.append(0.0)
                held = True
            unheld += not held
            rf.report_pulse(t, dt, held)
        p_avg = sum(pulses) / len(pulses)
        psi = psi_sum / n_rf if n_rf else math.nan
        self.last = LlrfTick(
            t_s=t_s, forward_power_W=p_avg,
            cavity_power_W=self.cavity_power_W(p_avg, t_g_true, self.resonance_degC(t_s))
            * (1.0 + sc.llrf_cavity_power_error),     # the report, with the scenario's calibration error
            detuning_rad=psi, detuning_K=math.tan(psi) / alpha if n_rf else math.nan,
            rf_state=rf.state, field_fraction=rf.field_fraction, pulses_with_rf=n_rf,
            unheld_pulses=unheld, trips=rf.trips)
        return p_avg, pulses

    def cavity_power_W(self, p_avg_W: float, t_g_true: float, t_res_degC: float) -> float:
        """Power into the cavity P_for cos^2 psi = P_for / (1 + tan^2 psi) at the tick's detuning
        against the resonance ``t_res_degC`` (what an LLRF probe signal gives; the plant dissipates
        (R_L/R_sh) times it, eqs. (7), (19))."""
        tp = self.params.detuning_coeff_per_K * (t_g_true - t_res_degC)
        return p_avg_W / (1.0 + tp * tp)


@dataclass
class LoopLog:
    """Per-tick arrays of a closed-loop run (N ticks)."""

    t_s: np.ndarray
    t_g_true: np.ndarray
    setpoint: np.ndarray
    valve: np.ndarray          # command sent at t_k (applied over [t_k, t_k+1))
    p_for_W: np.ndarray
    t_cw: np.ndarray
    measurements: list[Measurement]
    heater: np.ndarray | None = None          # applied over [t_k, t_k+1)
    rf_state_code: np.ndarray | None = None   # LLRF report of tick k (rf_state.STATE_CODES)
    field_fraction: np.ndarray | None = None
    detuning_rad: np.ndarray | None = None
    t_res: np.ndarray | None = None           # the true cavity's resonance (evaluation only), degC


def run_closed_loop(scenario: Scenario, controller: Controller, *, true_params: PlantParams | None = None,
                    step_s: float = DEFAULT_STEP_S, llrf_model: str | None = None,
                    progress: Callable[[int, int], None] | None = None,
                    before_tick: Callable[[int, "PlantRunner", "LlrfRunner"], None] | None = None) -> LoopLog:
    """Run the scenario with ``controller`` in the loop, in the lockstep order of the node graph.

    The controller hears the LLRF's answer of the tick (cavity power, measured detuning, RF
    state). It may return a valve command or a pair ``(valve, heater)``. ``before_tick(k, plant,
    llrf)`` is called at the start of tick k, before the LLRF steps: where an operator or a
    supervisor acts on the RF (``llrf.rf.request_on(plant.t_s)``, ``request_off``, ``request_trip``).
    """
    plant = PlantRunner(scenario, true_params, step_s=step_s)
    llrf = LlrfRunner(scenario, plant.params, llrf_model)
    controller.reset(plant.valve_applied)
    n = scenario.n_ticks
    meas: list[Measurement] = []
    valve = np.empty(n)
    pfor = np.empty(n)
    heater = np.empty(n)
    code = np.empty(n, dtype=int)
    frac = np.empty(n)
    psi = np.empty(n)
    t_res = np.empty(n)
    # the supervisor's set point: the scenario's profile as operator requests, ramped (graph == loop)
    sp_profile = scenario.inputs_at(0.0).setpoint_degC
    ramp = SetpointRamp(sp_profile, SETPOINT_MIN_DEGC, SETPOINT_MAX_DEGC, SETPOINT_RATE_K_PER_S)
    for k in range(n):
        if before_tick is not None:
            before_tick(k, plant, llrf)
        m = plant.measure()
        sp = scenario.inputs_at(m.t_s).setpoint_degC
        if sp != sp_profile:
            sp_profile = sp
            ramp.request(sp)       # refused (out of bounds): the target stays, as in the supervisor
        m = dataclasses.replace(m, setpoint=ramp.step(plant.period_s if k else 0.0))
        p_avg, _ = llrf.tick(m.t_s, m.t_g_true)
        r = llrf.last
        # the controller also hears the LLRF's answer of this tick (topics forward_power, detuning, rf_state)
        m = dataclasses.replace(m, p_cav_W=r.cavity_power_W, detuning_rad=r.detuning_rad,
                                detuning_K=r.detuning_K, rf_state_code=r.rf_state_code,
                                field_fraction=r.field_fraction)
        cmd = controller.update(m)
        if isinstance(cmd, (tuple, list)):
            plant.advance(cmd[0], p_avg, cmd[1])
        else:
            plant.advance(cmd, p_avg)
        meas.append(m)
        valve[k] = plant.valve_applied
        pfor[k] = p_avg
        heater[k] = plant.heater_applied
        code[k], frac[k], psi[k] = r.rf_state_code, r.field_fraction, r.detuning_rad
        t_res[k] = plant.resonance_degC(m.t_s)
        if progress and (k % 600 == 0 or k == n - 1):
            progress(k + 1, n)
    return LoopLog(
        t_s=np.array([m.t_s for m in meas]), t_g_true=np.array([m.t_g_true for m in meas]),
        setpoint=np.array([m.setpoint for m in meas]), valve=valve, p_for_W=pfor,
        t_cw=np.array([m.t_cw for m in meas]), measurements=meas, heater=heater,
        rf_state_code=code, field_fraction=frac, detuning_rad=psi, t_res=t_res)
