"""The recovery / standby / start-up planner and the pure mode decision (issue #11 item 4).

:func:`decide_mode` maps the RF state and the plant state to one of ``operation``, ``standby``,
``recovery``, ``startup``. :class:`RecoveryPlanner` implements the controller protocol of
:mod:`rfgun_ros.loop` extended by the heater: ``reset(valve, heater)``,
``update(m, rf=None) -> (valve, heater)``; a node can wrap it as it wraps the MPC.

* **operation**: today's linear MPC (``offset_free_ff``, :class:`rfgun_ros.control.mpc.MpcController`)
  moves the valve, unchanged; the heater is held (ramped slowly back to the operating point's
  value after a recovery, the MPC told of each change through its heater disturbance state).
* **standby** (RF off): hold the gun at the resonance T_res (the centre of the amplitude loop's
  capture range at every field fraction, so a restart finds it inside) with the valve slightly
  open (authority both ways) and the heater carrying the cold-water and ambient losses.
* **recovery / startup** (RF on, gun outside the capture range): nonlinear MPC by shooting on the
  plant model (:class:`~rfgun_ros.planning.model.Predictor`, the project's Simulator). The plan
  family is the structure of the time-optimal solution (docs/recovery.md): maximum heating
  (valve to the warmest inflow, heater full) aimed at the *stable hot* branch of eq. (19), then a
  landing from above with the model-inversion law (:func:`~rfgun_ros.planning.model.inversion_law`).
  Each tick within ``predict_within_K`` of T_res the planner simulates "land now" over
  ``horizon_s``; the first tick whose prediction ends inside the band switches to landing (the
  earliest feasible switch of the family = its minimum time). Start-up holds the RF off (``rf_permit``
  False) until the gun is warm at T_res.
* hand-over into operation once inside ``handover_K`` for ``handover_ticks``: the MPC's estimator
  starts at the planner's state estimate (:meth:`MpcController.start_from_state`), its
  disturbances at what is known of them (:func:`mpc_state_from_estimate`: the gun's heat from
  the heat calibration, the rest as the MPC last estimated them), the valve continues from the
  applied position (bumpless).
* the LLRF's cavity power is the gun's RF heat only up to its calibration: the planner learns the
  ratio from the gun's heat balance on every tick with RF (:class:`~rfgun_ros.control.
  heat_calibration.HeatCalibration`) and plans with the calibrated power.

Pure module: no rclpy.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np

from rfgun_ros.control.config import load_mpc_config
from rfgun_ros.control.heat_calibration import HeatCalibration
from rfgun_ros.control.mpc import MpcController
from rfgun_ros.errors import ConfigError
from rfgun_ros.loop import DEFAULT_MAX_VALVE_STEP
from rfgun_ros.model.parameters import PlantParams
from rfgun_ros.model.plant import GunPlant
from rfgun_ros.planning.model import (Estimate, GlideLaw, LandingLaw, LawTuning, Predictor, StateEstimator,
                                      dissipated_W, inversion_law)
from rfgun_ros.planning.ramp_tracking import RampReference, RampTrackingLaw, RampTuning
from rfgun_ros.planning.restart import RfRestart
from rfgun_ros.planning.rig import DEFAULT_MAX_HEATER_STEP, RfStatus

log = logging.getLogger(__name__)

OPERATION, STANDBY, RECOVERY, STARTUP = "operation", "standby", "recovery", "startup"
MODES = (OPERATION, STANDBY, RECOVERY, STARTUP)


def capture_half_width_K(params: PlantParams, field: float = 1.0) -> float:
    """Largest |T_g - T_res| (K) at which the amplitude loop holds the field fraction ``field``:
    f^2 P_0 (1 + tan^2 psi) <= P_max (eqs. (15), (18)); 38.5 mK at f = 1 (docs/model.md)."""
    f2 = max(field, 1e-6) ** 2
    r = params.klystron_max_power_W / (f2 * params.forward_power_W) - 1.0
    return math.sqrt(max(r, 0.0)) / abs(params.detuning_coeff_per_K)


@dataclass(frozen=True)
class ModeThresholds:
    """Thresholds of :func:`decide_mode` (K); each from the physics (docs/recovery.md)."""

    exit_operation_K: float = 0.025    # 2/3 of the capture half-width: the linear MPC has lost the gun
    startup_cold_K: float = 2.0        # colder than this at reset: a start-up (a trip never cools > 2 K
                                       # before the planner acts)


def decide_mode(prev: str | None, rf: RfStatus, t_g: float, t_res: float, *, settled: bool,
                thresholds: ModeThresholds = ModeThresholds()) -> str:
    """The operating mode for this tick (pure).

    ``prev``: last mode (None at start); ``rf``: the RF state of the tick; ``settled``: the
    planner's hand-over condition holds (inside the hand-over band long enough, field at 1).
    """
    dev = t_g - t_res
    if prev is None:
        if dev < -thresholds.startup_cold_K:
            return STARTUP
        return OPERATION if rf.on else STANDBY
    if prev == STARTUP:
        return OPERATION if (rf.on and rf.field_fraction >= 1.0 and settled) else STARTUP
    if not rf.on:
        return STANDBY
    if prev == OPERATION:
        return OPERATION if abs(dev) <= thresholds.exit_operation_K else RECOVERY
    # standby or recovery with the RF on
    return OPERATION if (rf.field_fraction >= 1.0 and settled) else RECOVERY


@dataclass(frozen=True)
class PlannerConfig:
    """Tuning of :class:`RecoveryPlanner` (units in the names)."""

    band_K: float = 0.010               # the goal band (+-10 mK)
    handover_K: float = 0.004           # hand over inside +-4 mK ...
    handover_ticks: int = 10            # ... for 10 ticks
    handover_valve_dev: float = 0.03    # ... and the valve within 0.03 of the operating point's
    hot_target_K: float = 0.15          # heating aims at the stable hot branch of eq. (19), T_res + 0.15 K
    standby_offset_K: float = 0.0       # standby at the resonance (centre of the capture range)
    standby_valve: float = 0.05         # valve kept open in standby: authority both ways (~4 kW of
                                        # cold-water flow that the heater carries)
    predict_within_K: float = 1.0       # run the "land now" prediction within 1 K of T_res
    horizon_s: int = 240                # prediction horizon (s): snap + landing + a 60 s hold
    hold_s: int = 60                    # the prediction must end with 60 s inside the band
    fallback_K: float = 0.1             # a prediction that came near T_res and then falls 0.1 K below fails
    land: LawTuning = LawTuning(tau_g_s=8.0, tau_1_s=1.0, tau_x_s=60.0, tau_v_s=1.5)
    land_floor_offset_K: float = -0.010  # T_1 floor of the landing relative to the capture equilibrium
    #: landing tunings (tau_g_s, tau_1_s, floor offset K) the planner chooses from by prediction when
    #: the landing starts: the first is the default above; the others are the optima of `rfgun limits`
    #: for a cold approach (trips <= 10 min) and for a landing from the warm standby (docs/recovery.md)
    landing_candidates: tuple = ((8.0, 1.0, -0.010), (10.9, 0.5, -0.015), (4.7, 0.5, -0.015))
    robust_dT_K: float = 0.02           # a faster landing must also work with the circuit 20 mK colder
    reselect_below_K: float = 0.3       # re-choose the landing while the gun is still > 0.3 K cold
    switch_gain_s: float = 3.0          # change the landing tuning only for >= 3 s predicted gain
    hold: LawTuning = LawTuning(tau_g_s=20.0)
    heater_return_per_s: float = 0.0005  # after hand-over the heater returns to the operating value
                                        # at 3 W/s (the MPC is told each change)
    integral_per_K_s: float = 0.01     # valve per (K s) of T_1 error in landing: ~6 K of T_4 per unit
                                        # of valve, so the model error is integrated out in ~20 s
    integral_gate_K: float = 0.1        # ... integrated only within 0.1 K of T_1* (no wind-up in the descent)
    field_lead_s: float = 3.0           # with a known restart ramp the law plans with the field 3 s ahead
                                        # (about the valve lag; 8 s opened the valve too early: fell off cold)
                                        # (valve lag 3 s + pipe ~3 s + a part of the gun's 13 s)
    predicted_trip_ticks: int = 1       # with the pausing ramp (the RF state machine): a prediction with
                                        # this many ticks unheld at full field fails (the interlock trips
                                        # after 10 unheld pulses = one 1 s tick at 10 Hz)
    ramp_pulse_level: bool = False      # with the pausing ramp: step the predicted field pulse by pulse as the
                                        # RF state machine does (held pulses advance it up to the capture edge
                                        # of the tick's T_g, eqs. (15), (18)) instead of a whole tick held or not
    predicted_cold_margin_pulses: float = 0.0  # with ramp_pulse_level: a prediction that, once inside the
                                        # capture range, comes closer to its cold edge than the cooling of the
                                        # copper by this many missed RF pulses, (R_L/R_sh) f^2 P_0 / (f_rep C_g)
                                        # (eqs. (6), (7), (36); 31 mK per pulse at full field), fails (the cliff)
    predicted_trip_margin_K: float = 0.0  # ... a tick at full field also counts as unheld when T_g is within
                                        # this margin of the capture edge (0: the edge itself)
    valve_braking: bool = False         # True: the landing's valve lead is limited so that a reversal at
                                        # the slew limit stops the valve where it holds T_1 at T_1*
                                        # (experimental: measured, it moved the second trips to other
                                        # seeds, 22 -> 19 of 260 with the pausing ramp; docs/recovery.md)
    edge_paced_ramp: bool = False       # True: during the LLRF's field ramp (restarting, f < 1) keep heating
                                        # until the gun is beyond the hot edge of the present field's capture
                                        # range (ramp paused), then land from above: the field then advances
                                        # only as the water's cooling takes over the RF heat (EXPERIMENTAL)
    edge_cooling_share: float = 0.6     # ... the water's cooling then rises at most at this share of the
                                        # fastest rise of the RF heat the ramp can give (d/dt (R_L/R_sh) f^2 P_0
                                        # = 2 f (R_L/R_sh) P_0 / ramp_s, eqs. (7), (15)): the ramp can follow
    glide_state_sigma_K: float = 0.0   # with edge_paced_ramp: the glide starts only if its prediction lands also
                                        # from T_g -+ this (the sensor's noise sigma; on the hot edge the field the
                                        # ramp reaches is set by T_g, and 1 mK there is ~35 mK at full field)
    warm_ramp: bool = True              # warm restart (the gun inside the full-field capture range when the
                                        # LLRF's field ramp starts): the valve follows the ramp by inverting the
                                        # model along a planned trajectory (planning/ramp_tracking.py)
    warm_ramp_tuning: RampTuning = RampTuning()
    #: the plans (smoothing W s, lead s) the warm restart chooses from by prediction (``_warm_ramp``): W
    #: trades the valve's slew against the gun's excursion (ramp_tracking.py), the lead the command's hold
    #: over the tick (half a tick) against the amplitude loop's and the pulses' lags
    warm_ramp_candidates: tuple = ((4.5, 0.25), (4.5, 0.5), (6.0, 0.25), (6.0, 0.5), (8.0, 0.25), (8.0, 0.5))
    warm_ramp_tail_s: float = 10.0      # ... the plan runs this long after the ramp's end, then the landing law
    warm_ramp_hold_s: float = 20.0      # ... its prediction runs on this long (the law holding T_res)
    heat_calibration_tau_s: float = 300.0   # the gun's RF heat against the LLRF's cavity power is learned
                                        # from eq. (6) with this time constant (s; 0: off) on every tick with
                                        # at least half the nominal cavity power (control.heat_calibration;
                                        # with 1 mK noise within 0.1 % of the heat after 300 s, tested)
    heat_calibration_limit: float = 0.1  # ... and held within +-10 % (beyond: a broken calibration, logged)
    ready_K: float = 0.005              # start-up: the RF is permitted when the gun is within 5 mK
    ready_ticks: int = 30               # ... for 30 ticks


@dataclass
class PlannerInfo:
    t_s: float = math.nan
    mode: str = ""
    phase: str = ""                     # heat | land | hold | mpc
    predicted_ok: bool = False
    predictions: int = 0
    step_time_s: float = 0.0
    valve: float = math.nan
    heater: float = math.nan
    transitions: list = field(default_factory=list)   # (t_s, from, to)


class RecoveryPlanner:
    """Supervisor-side controller: valve and heater from the nonlinear model (module doc).

    ``params``: the controller's model parameters; ``mpc``: the operation controller (default:
    ``offset_free_ff`` from config/mpc.yaml on ``params``).
    """

    def __init__(self, params: PlantParams, *, mpc: MpcController | None = None, config: PlannerConfig | None = None,
                 max_valve_step: float = DEFAULT_MAX_VALVE_STEP, max_heater_step: float = DEFAULT_MAX_HEATER_STEP,
                 period_s: float = 1.0, restart: RfRestart | None = None):
        """``restart``: the RF restart profile the predictions assume after an RF-off interval (None:
        the present field fraction is held over the horizon)."""
        self.params = params
        self.restart = restart
        self.plant = GunPlant(params)
        self.cfg = config or PlannerConfig()
        self.mpc = mpc or MpcController(load_mpc_config(None, variant="offset_free_ff"), params)
        # the cavity's resonance temperature as the model knows it (eq. (18): tan psi = alpha (T_g -
        # T_res)); not the set point, which an operator (or the resonance tracker) may move
        self.t_res = params.resonance_temperature_degC
        self.max_valve_step = max_valve_step
        self.max_heater_step = max_heater_step
        self.period_s = period_s
        self.estimator = StateEstimator(self.plant, period_s)
        self.heat_cal = HeatCalibration(params, tau_s=self.cfg.heat_calibration_tau_s,
                                        limit=self.cfg.heat_calibration_limit, period_s=period_s)
        self.predictor = Predictor(self.plant, self.t_res, period_s=period_s)
        self.valve_op = float(self.mpc.op.valve)
        self.heater_op = float(params.heater_fraction)
        self.law = self._make_law(self.cfg.land.tau_g_s, self.cfg.land.tau_1_s, self.cfg.land_floor_offset_K)
        self._w_full = capture_half_width_K(params, 1.0)
        # the copper's cooling by one missed RF pulse at full field (K): (R_L/R_sh) P_0 / (f_rep C_g)
        self._pulse_cooling_K = params.coupling_ratio * params.forward_power_W / (
            params.rf_repetition_Hz * params.gun_heat_capacity_J_K)
        self.reset(self.valve_op, self.heater_op)

    def set_resonance(self, t_res_degC: float) -> None:
        """Use ``t_res_degC`` as the resonance temperature from now on (e.g. a supervisor that knows
        the drift from the LLRF's measured detuning): standby target, capture range, landing."""
        t = float(t_res_degC)
        if not math.isfinite(t):
            raise ConfigError(f"resonance temperature = {t_res_degC!r}: expected a finite temperature in degC")
        self.t_res = t
        self.predictor.t_res = t
        self.law.t_res = t

    # ---- protocol ---------------------------------------------------------------------------
    def reset(self, valve: float, heater: float | None = None) -> None:
        self.mode: str | None = None
        self.phase = ""
        self._valve = float(valve)
        self._heater = self.heater_op if heater is None else float(heater)
        self._inside = 0
        self._ready = 0
        self.law.integral = 0.0
        self._selected = False
        self._cand_t: dict[int, float] = {}
        self._cand_i = 0
        self._rr = 0
        self._pending: tuple[int, float] | None = None
        self.rf_permit = True
        self.last_estimate: Estimate | None = None
        self._rf_end_t = math.inf
        self._prev_rf_state = "on"
        self._field_now = 1.0
        self._t_now = math.nan
        self._edge_reached = False
        self._ride_floor = math.nan
        self._ride_done = False
        self._p_for_tick = self._p_cav_tick = math.nan
        self._rf_prev: tuple[Estimate, float] | None = None   # last tick's estimate and LLRF cavity power
        self._t_g_rf = math.nan                         # T_g(t_k) from the LLRF's powers (:meth:`_rf_gun_temperature`)
        self._track: RampTrackingLaw | None = None     # the warm-restart plan of this restart (or None)
        self._track_s = 0.0                             # held ramp time of this tick (s)
        self._track_checked = False                     # the warm condition was decided for this restart
        self.estimator.reset(valve)
        self.heat_cal.reset()
        self.info = PlannerInfo()
        self.transitions: list[tuple[float, str, str]] = []

    def update(self, m, rf: RfStatus | None = None) -> tuple[float, float]:
        """One tick from a :class:`rfgun_ros.loop.Measurement` and the RF state (None: inferred
        from the forward power of the last tick). Returns (valve, heater), fractions 0..1."""
        t0 = time.perf_counter()
        cfg = self.cfg
        if rf is None:
            on = m.p_for_W > 0.0
            rf = RfStatus(on, 1.0 if on else 0.0, "on" if on else "off")
        est = self.estimator.update(m)
        self.last_estimate = est
        # the gun's RF heat against the LLRF's cavity power (HeatCalibration, eq. (6)): the planner's own
        # uses of the cavity power take it; the MPC gets m as it is (its gun-heat disturbance at a
        # hand-over has it: mpc_state_from_estimate)
        p_cav = m.p_cav_W * (1.0 + self.heat_cal.update(m.t_s, m.t_g, m.t_1, m.p_cav_W))
        # T_g from the LLRF's powers, used by the hot-edge ramp's glide start (only during the field ramp)
        self._t_g_rf = self._rf_gun_temperature(m) if rf.state == "restarting" else math.nan
        self._rf_prev = (est, p_cav)
        self._t_now = m.t_s
        if rf.state == "off":
            self._rf_end_t = math.inf                # the RF-off interval has not ended
            self._track, self._track_checked = None, False
        elif self._prev_rf_state == "off":
            self._rf_end_t = m.t_s                   # first tick after it: the restart profile runs
        self._prev_rf_state = rf.state
        self._field_now = float(rf.field_fraction) if rf.on else 0.0
        if math.isfinite(p_cav):    # this tick's forward power from the LLRF's cavity power (eq. (19))
            tp = self.params.detuning_coeff_per_K * (m.t_g - self.t_res)
            self._p_for_tick = p_cav * (1.0 + tp * tp)
            self._p_cav_tick = p_cav
        else:
            self._p_for_tick = self._p_cav_tick = math.nan
        t_g = est.x[0]
        dev = t_g - self.t_res
        # hand-over: inside the band long enough and the valve back near the operating point's (the
        # tank has relaxed; the linear MPC's model is linear around that point)
        settled = (self._inside >= cfg.handover_ticks and abs(dev) <= cfg.handover_K
                   and abs(est.x[2] - self.valve_op * rf.field_fraction ** 2) <= cfg.handover_valve_dev)
        prev = self.mode
        mode = self._decide_mode(prev, rf, t_g, settled)
        if mode != prev:
            self.transitions.append((m.t_s, prev, mode))
            log.info("t = %.0f s: mode %s -> %s (T_g - T_res = %.1f mK, RF %s f=%.2f)", m.t_s, prev, mode,
                     dev * 1e3, rf.state, rf.field_fraction)
            self._enter(mode, prev, m, est)
        self.mode = mode
        info = PlannerInfo(t_s=m.t_s, mode=mode)
        if mode == OPERATION:
            valve, heater = self._operation(m)
            info.phase = "mpc"
        else:
            m_cal = m if p_cav == m.p_cav_W or not math.isfinite(p_cav) else dataclasses.replace(m, p_cav_W=p_cav)
            valve, heater = self._plan(mode, m_cal, rf, est, info)
        # commanded moves within the drives' slew limits (the plant would cut them anyway)
        u_prev = m.valve_applied if math.isfinite(m.valve_applied) else self._valve
        h_prev = m.heater if math.isfinite(m.heater) else self._heater
        valve = _slew(valve, u_prev, self.max_valve_step)
        heater = _slew(heater, h_prev, self.max_heater_step)
        self._valve, self._heater = valve, heater
        self._inside = self._inside + 1 if abs(dev) <= cfg.handover_K else 0
        info.valve, info.heater = valve, heater
        info.transitions = self.transitions
        info.step_time_s = time.perf_counter() - t0
        self.info = info
        return valve, heater

    # ---- modes ------------------------------------------------------------------------------
    def _decide_mode(self, prev: str | None, rf: RfStatus, t_g: float, settled: bool) -> str:
        """This tick's mode (:func:`decide_mode` on the estimated ``t_g``, degC); a subclass may
        refine the rule (the node graph's: rfgun_ros.supervision.operating.GraphPlanner)."""
        return decide_mode(prev, rf, t_g, self.t_res, settled=settled)

    def _enter(self, mode: str, prev: str | None, m, est: Estimate) -> None:
        cfg = self.cfg
        if mode == OPERATION and prev is None:
            # the first start: the MPC's own start-up (it holds the applied valve while it averages the
            # sensors, then converges its estimate, disturbances included, on the steady state they
            # show), as the MPC node does; the planner knows no more of the plant at this point
            self.mpc.reset(m.valve_applied)
        elif mode == OPERATION:
            self.mpc.start_from_state(m.valve_applied, self._mpc_state(est, m))
        elif mode in (RECOVERY, STARTUP):
            self.phase = "land" if est.x[0] >= self.t_res else "heat"
            self.law = self._make_law(cfg.land.tau_g_s, cfg.land.tau_1_s, cfg.land_floor_offset_K)
            self._selected = False
            self._cand_t, self._cand_i, self._rr, self._pending = {}, 0, 0, None
            self._edge_reached = False
            self._ride_floor = math.nan
            self._ride_done = False
        if mode == STARTUP:
            self.rf_permit = False
            self._ready = 0

    def _operation(self, m) -> tuple[float, float]:
        # heater back to the operating value, slowly; the MPC's heater disturbance follows the change
        h = self._heater
        step = self.cfg.heater_return_per_s * self.period_s
        h_new = h + max(-step, min(step, self.heater_op - h))
        if h_new != h:
            self._shift_heater_disturbance((h_new - h) * self.params.heater_max_power_W)
        return self.mpc.update(m), h_new

    def _plan(self, mode: str, m, rf: RfStatus, est: Estimate, info: PlannerInfo) -> tuple[float, float]:
        cfg = self.cfg
        t_in = est.t1_history[-1 - int(round(self.plant.total_delay_s / self.period_s))]
        if mode == STANDBY or (mode == STARTUP and not self.rf_permit):
            target = self.t_res + cfg.standby_offset_K
            info.phase = "hold"
            vf, heater, _ = inversion_law(self.plant, est.x, est.t_cw, est.pump, t_in, 0.0, target,
                                          cfg.standby_valve, cfg.hold)
            if mode == STARTUP:
                self._ready = self._ready + 1 if abs(est.x[0] - target) <= cfg.ready_K else 0
                if self._ready >= cfg.ready_ticks:
                    self.rf_permit = True
                    self.phase = "land"
                    log.info("t = %.0f s: start-up: gun ready at T_res, RF permitted", m.t_s)
            return vf, heater
        f = rf.field_fraction
        p_now = self.params.coupling_ratio * m.p_cav_W if math.isfinite(m.p_cav_W) else \
            dissipated_W(self.plant, est.x[0], self.t_res, f)
        if cfg.warm_ramp:
            out = self._warm_ramp(m, rf, est, info, p_now)
            if out is not None:
                return out
        # the hot-edge ramp (edge_paced_ramp): while the LLRF ramps the field, heat the gun beyond the hot
        # edge of the partial field's capture range (edge_wait), ride that edge (the field follows the
        # water's cooling, :meth:`_ride`), glide in with the cooling at the full-field RF heat once the
        # prediction lands (:class:`GlideLaw`); the plain landing law after the ramp
        edge_wait = riding = False
        ramping = cfg.edge_paced_ramp and rf.state == "restarting" and f < 1.0
        if ramping and self._edge_reached and est.x[0] - self.t_res < -capture_half_width_K(self.params, f):
            # fell off the cold edge of the partial field's range: heat up to the hot edge again
            self._edge_reached = self._ride_done = False
            log.info("t = %.0f s: hot-edge ride: the gun fell off the cold edge at f = %.2f", m.t_s, f)
        if ramping and self._edge_reached and not self._ride_done:
            # riding the hot edge: leave it for the glide on the first tick whose prediction (the
            # pausing ramp along the predicted T_g, no unheld tick at full field) lands
            info.predictions = 1
            # the glide's start is decided on T_g from the LLRF's powers where known (on the hot edge the
            # field the ramp reaches is set by T_g, and the thermometer's noise is amplified ~30 times by
            # the end of the ramp); its uncertainty is then the thermometers' noise through one tick of
            # eq. (6) (:meth:`_rf_gun_temperature`)
            sig = cfg.glide_state_sigma_K
            if math.isfinite(self._t_g_rf):
                est = dataclasses.replace(est, x=(self._t_g_rf,) + tuple(est.x[1:]))
                sig *= self.params.k_pipe_gun_W_K * self.period_s / self.params.gun_heat_capacity_J_K
            glide = GlideLaw(self._make_law(cfg.land.tau_g_s, cfg.land.tau_1_s, cfg.land_floor_offset_K))
            ok = math.isfinite(self.predict_landing(est, f, glide))
            for d in ((-sig, sig) if ok and sig > 0.0 else ()):
                x = list(est.x)
                x[0] += d
                info.predictions += 1
                ok = math.isfinite(self.predict_landing(dataclasses.replace(est, x=tuple(x)), f, GlideLaw(
                    self._make_law(cfg.land.tau_g_s, cfg.land.tau_1_s, cfg.land_floor_offset_K))))
                if not ok:
                    break
            if ok:
                self._ride_done = True
                log.info("t = %.0f s: hot-edge ride: glide predicted to land at f = %.2f", m.t_s, f)
            else:
                riding = True
        gliding = ramping and self._ride_done
        if ramping and not self._edge_reached:
            w = capture_half_width_K(self.params, f)
            if est.x[0] - self.t_res > w:
                self._edge_reached = True
                self._ride_floor = est.x[1]
                self.phase = "land"
                # the ride and the glide are the plan of this landing: no choice among the landing
                # tunings (their predictions assume the plain landing law); the default one after the ramp
                self._selected = True
                self._cand_t, self._pending = {}, None
            else:
                edge_wait = True
                self.phase = "heat"
        if self.phase == "heat" and not edge_wait and abs(est.x[0] - self.t_res) <= cfg.predict_within_K:
            info.predictions = 1
            info.predicted_ok = math.isfinite(self.predict_landing(est, f))
            if info.predicted_ok:
                self.phase = "land"
                self._selected = False
                self._cand_t, self._pending = {}, None
                log.info("t = %.0f s: landing predicted feasible: switch to landing", m.t_s)
        if self.phase == "land" and info.predictions == 0 and (
                not self._selected or est.x[0] < self.t_res - cfg.reselect_below_K):
            # choose the landing tuning by prediction, one candidate per tick (bounded step time):
            # a first full round after the switch, then on and on while still approaching from the cold side
            info.predictions += self._select_step(est, f, m.t_s)
        info.phase = self.phase
        target = self.t_res + (cfg.hot_target_K if self.phase == "heat" else 0.0)
        if edge_wait:
            target = self.t_res + capture_half_width_K(self.params, f) + cfg.hot_target_K
        elif riding:
            return self._ride(est, t_in, f, p_now)
        elif gliding:
            return GlideLaw(self.law)(est.x, est.t_cw, est.pump, t_in, 1.0, p_now, self.t_res)
        return self.law(est.x, est.t_cw, est.pump, t_in, self._field_ahead(0.0, f), p_now, target)

    def _warm_ramp(self, m, rf: RfStatus, est: Estimate, info: PlannerInfo, p_now: float
                   ) -> tuple[float, float] | None:
        """The warm restart (``warm_ramp``; planning/ramp_tracking.py). On the first tick of the LLRF's
        field ramp, if the gun is inside the full-field capture range (|T_g - T_res| <= 38.5 mK,
        eqs. (15), (18): the LLRF can then hold every pulse, and the field follows the clock), each
        plan of ``warm_ramp_candidates`` (smoothing W, lead) is predicted on the model
        (:meth:`predict_ramp`: the RF state machine pulse by pulse, the valve's slew limit) and the
        one back inside the band earliest, then with the smallest excursion, is followed with
        :class:`RampTrackingLaw` until ``warm_ramp_tail_s`` after the ramp's end; then the landing
        law (default tuning). Returns (valve, heater), or None when the tick is not one of a warm
        restart's plan (no candidate predicted to hold the ramp: the landing plans as before)."""
        cfg = self.cfg
        ramp_s = float(getattr(self.restart, "ramp_s", 0.0) or 0.0)
        if not self._track_checked:
            if rf.state != "restarting" or ramp_s <= 0.0:
                return None
            self._track_checked = True
            if abs(est.x[0] - self.t_res) > self._w_full:
                return None                              # a cold (or hot) restart: the landing plans
            best, best_key = None, (math.inf, math.inf)
            s0 = self._ramp_time_s(rf.field_fraction, -math.inf, ramp_s)
            for w, lead in cfg.warm_ramp_candidates:
                tune = dataclasses.replace(cfg.warm_ramp_tuning, smoothing_s=w, lead_s=lead)
                ref = RampReference(self.params, self.t_res, ramp_s, w, tail_s=cfg.warm_ramp_tail_s)
                law = RampTrackingLaw(self.params, ref, tune)
                key = self.predict_ramp(est, law, s0, ramp_s)
                info.predictions += 1
                log.debug("t = %.0f s: warm restart plan W %.1f s, lead %.2f s: predicted inside after %.0f s, "
                          "peak %.1f mK", m.t_s, w, lead, key[0], key[1] * 1e3)
                if key < best_key:
                    best, best_key = law, key
            if best is None or not math.isfinite(best_key[0]):
                log.info("t = %.0f s: warm restart: no plan predicted to hold the ramp; landing law", m.t_s)
                return None
            self._track = best
            self._track_s = -math.inf
            log.info("t = %.0f s: warm restart: the valve follows the planned ramp (W %.1f s, lead %.2f s): "
                     "predicted inside the band %.0f s after the ramp's start, peak %.1f mK", m.t_s,
                     best.tune.smoothing_s, best.tune.lead_s, best_key[0], best_key[1] * 1e3)
        if self._track is None:
            return None
        dev = est.x[0] - self.t_res
        if abs(dev) > capture_half_width_K(self.params, rf.field_fraction):
            # the plan's premise is gone (the gun outside the present field's capture range, e.g. a
            # disturbance the model does not know): the landing plans from here
            log.info("t = %.0f s: warm restart: the gun left the capture range (%+.1f mK at f = %.2f); "
                     "landing law", m.t_s, dev * 1e3, rf.field_fraction)
            self._track = None
            self.phase = "land" if dev >= 0.0 else "heat"
            self._selected = False
            self._cand_t, self._pending = {}, None
            return None
        s = self._ramp_time_s(rf.field_fraction, self._track_s, ramp_s)
        self._track_s = s
        if s > self._track.ref.end_s:
            self._track = None
            self.phase = "land"
            self._selected = True                        # the default landing tuning holds T_res
            self.law.integral = 0.0
            return None
        self.phase = "track"
        info.phase = "track"
        return self._track(est.x, est.t_cw, est.pump, s, p_now, est.heater)

    def _ramp_time_s(self, field: float, s_prev: float, ramp_s: float) -> float:
        """Held ramp time (s) at the start of this tick's pulses from the LLRF's report (``field``: the
        field fraction after the tick's last pulse, each held pulse adding period / n / ramp_s); at
        full field the clock on from ``s_prev``."""
        n_pulse = max(1, int(round(self.period_s * self.params.rf_repetition_Hz)))
        s = max(ramp_s * field + self.period_s / n_pulse - self.period_s, 0.0)
        if field >= 1.0:
            s = max(s, s_prev + self.period_s)
        return s

    def predict_ramp(self, est: Estimate, law: RampTrackingLaw, s0: float, ramp_s: float
                     ) -> tuple[float, float]:
        """Simulate the warm-restart plan ``law`` from this tick (held ramp time ``s0``, s) to
        ``hold_ramp_s`` after the plan's end: the RF state machine pulse by pulse (:meth:`_tick_pulses`,
        eqs. (15), (18); this tick's forward power from the LLRF's report), the commands within the
        drives' slew limits. Returns (time from now until |T_g - T_res| stays inside 0.8 of the band
        with the field full, s; largest |T_g - T_res|, K); (inf, inf) if a pulse is predicted unheld
        (outside the capture range of its field: the ramp would pause, or at full field the interlock
        count up) or the gun is not inside at the end."""
        cfg, p = self.cfg, self.params
        pr = self.predictor
        pr.start(est)
        v_app, h_app = est.valve, est.heater
        field = self._field_now
        band = 0.8 * cfg.band_K
        s = s0
        n = int(math.ceil(law.ref.end_s - s0 + cfg.warm_ramp_hold_s))
        last_out, peak = -1, 0.0
        p_loop = 0.0
        for k in range(max(n, 1)):
            x = pr.x
            if k == 0 and math.isfinite(self._p_for_tick):
                p_tick, f_end, unheld = self._p_for_tick, field, False
                tp0 = p.detuning_coeff_per_K * (x[0] - self.t_res)
                p_loop = min(field * field * p.forward_power_W * (1.0 + tp0 * tp0), p.klystron_max_power_W)
            else:
                f_start = field
                p_tick, f_end, unheld, p_loop = self._tick_pulses(field, x[0], p_loop)
                # a pulse of the ramp not held: the field advanced less than the tick's pulses (less half a pulse)
                n_pulse = max(1, int(round(self.period_s * p.rf_repetition_Hz)))
                unheld = unheld or f_end < min(1.0, f_start + (self.period_s - 0.5 * self.period_s / n_pulse) / ramp_s)
                s = self._ramp_time_s(f_end, s, ramp_s)
            if unheld:
                return math.inf, math.inf
            tp = p.detuning_coeff_per_K * (x[0] - self.t_res)
            v, h = law(x, est.t_cw, est.pump, s, p.coupling_ratio * p_tick / (1.0 + tp * tp), h_app)
            v_app = _slew(v, v_app, self.max_valve_step)
            h_app = _slew(h, h_app, self.max_heater_step)
            pr.step_power(v_app, h_app, p_tick)
            field = f_end
            dev = pr.x[0] - self.t_res
            peak = max(peak, abs(dev))
            if abs(dev) > band or field < 1.0:
                last_out = k
        if last_out >= n - 1:
            return math.inf, math.inf
        return (last_out + 1) * self.period_s, peak

    def _ride(self, est: Estimate, t_in: float, f: float, p_now: float) -> tuple[float, float]:
        """The landing from the hot edge while the field ramps (``edge_paced_ramp``).

        Beyond the hot edge of the present field's capture range the LLRF does not hold the field
        and the ramp pauses; the gun dissipates (R_L/R_sh) P_max / (1 + tan^2 psi) (eq. (19)), which
        rises steeply as it cools (stable branch), so the gun sits where that heat equals the water's
        cooling k_cg (T_g - T_1) (eq. (6)) and the field fraction follows the cooling. The law plans
        with the full-field heat (R_L/R_sh) P_0 and the target T_res (eq. (6) backwards), but the
        return temperature T_1* may fall only at ``edge_cooling_share`` of the rate at which the
        ramp can raise the RF heat, 2 f (R_L/R_sh) P_0 / (ramp_s k_cg) (K/s; eqs. (6), (7), (15)):
        if the water gets ahead of the field the gun cools into the range, the ramp runs faster
        than the cooling rises and the gun warms back to the hot edge (it cannot fall through the
        range to the cold cliff); the valve (eqs. (4), (28)-(31), (29)) follows a rate it can
        deliver, no lead winds up against its slew limit."""
        p = self.params
        ramp_s = float(getattr(self.restart, "ramp_s", 0.0) or 0.0)
        rate = self.cfg.edge_cooling_share * 2.0 * f * p.coupling_ratio * p.forward_power_W / \
            (max(ramp_s, self.period_s) * p.k_pipe_gun_W_K)
        if not math.isfinite(self._ride_floor):
            self._ride_floor = est.x[1]
        self._ride_floor -= rate * self.period_s
        integral = self.law.integral
        v, h = self.law(est.x, est.t_cw, est.pump, t_in, 1.0, p_now, self.t_res, t1_floor=self._ride_floor)
        self.law.integral = integral      # no integral action while T_1* moves (it is a ramp, not an error)
        return v, h

    def _field_ahead(self, dt_s: float, present: float = 1.0) -> float:
        """The field fraction the law plans with: the restart profile ``field_lead_s`` ahead (the
        valve, pipe and gun lags), else the present one."""
        if self.restart is None or not math.isfinite(self._rf_end_t):
            return present
        if self._pausing:    # the field ``field_lead_s`` of held pulses on from ``present``
            return self.restart.advance(present, True, self.cfg.field_lead_s)
        return self.restart.field_fraction(self._t_now - self._rf_end_t + dt_s + self.cfg.field_lead_s)

    @property
    def _pausing(self) -> bool:
        """The restart is the RF state machine's ramp that pauses on unheld pulses
        (:class:`~rfgun_ros.planning.restart.PausingRamp`): the field is stepped from the LLRF's
        report along the prediction, and the interlock trips at full field."""
        return bool(getattr(self.restart, "pauses", False))

    def _held(self, field: float, t_g: float) -> bool:
        p = self.params
        return self.restart.held(field, t_g - self.t_res, detuning_coeff_per_K=p.detuning_coeff_per_K,
                                 forward_power_W=p.forward_power_W, klystron_max_power_W=p.klystron_max_power_W)

    def _rf_gun_temperature(self, m) -> float:
        """T_g(t_k) (degC) from the LLRF's powers, NaN where they do not give it.

        The LLRF's cavity power of the last tick is its average forward power over 1 + tan^2 psi at
        T_g(t_k-1) (eqs. (18), (19)), and this tick's measurement reports that forward power
        (``p_for_W``, over [t_k-1, t_k)): |T_g(t_k-1) - T_res| = sqrt(P_for / P_cav - 1) / |alpha|,
        free of the thermometer's noise (the sign from the thermometer: meant for the hot edge,
        tens of mK from the resonance). One tick of the model (the applied valve and heater, that
        forward power, the last tick's estimate of the water) brings it to t_k; the thermometers'
        noise enters only through the water's k_cg (T_g - T_1) over that tick (eq. (6))."""
        if self._rf_prev is None:
            return math.nan
        est0, p_cav0 = self._rf_prev
        p_for0 = m.p_for_W
        if not (math.isfinite(p_cav0) and math.isfinite(p_for0) and p_cav0 > 0.0 and p_for0 >= p_cav0):
            return math.nan
        dev0 = math.sqrt(p_for0 / p_cav0 - 1.0) / abs(self.params.detuning_coeff_per_K)
        if est0.x[0] < self.t_res:
            dev0 = -dev0
        pr = self.predictor
        pr.start(dataclasses.replace(est0, x=(self.t_res + dev0,) + tuple(est0.x[1:])))
        v = m.valve_applied if math.isfinite(m.valve_applied) else est0.valve
        h = m.heater if math.isfinite(m.heater) else est0.heater
        pr.step_power(v, h, p_for0)
        return float(pr.x[0])

    def _make_law(self, tau_g_s: float, tau_1_s: float, floor_offset_K: float) -> LandingLaw:
        cfg = self.cfg
        tune = LawTuning(tau_g_s=tau_g_s, tau_1_s=tau_1_s, tau_x_s=cfg.land.tau_x_s, tau_v_s=cfg.land.tau_v_s)
        slew = self.max_valve_step / self.period_s if cfg.valve_braking else None
        return LandingLaw(self.plant, self.t_res, self.valve_op, self.heater_op, tune, floor_offset_K=floor_offset_K,
                          integral_per_K_s=cfg.integral_per_K_s, gate_K=cfg.integral_gate_K, period_s=self.period_s,
                          valve_slew_per_s=slew)

    def predict_landing(self, est: Estimate, field: float, law: LandingLaw | None = None) -> float:
        """Simulate "land now" (``law``, default the configured landing, RF at ``field``) for
        ``horizon_s``: the predicted time (s) from now until T_g stays inside 0.8 of the band, inf if
        the last ``hold_s`` are not inside."""
        cfg = self.cfg
        pr = self.predictor
        pr.start(est)
        hist = list(est.t1_history)
        n_del = int(round(self.plant.total_delay_s / self.period_s))
        if law is None:
            law = self._make_law(cfg.land.tau_g_s, cfg.land.tau_1_s, cfg.land_floor_offset_K)
        v_app, h_app = est.valve, est.heater
        band = cfg.band_K * 0.8
        last_out = -1
        near = False
        profile = self.restart is not None and math.isfinite(self._rf_end_t)
        pausing = profile and self._pausing
        if pausing:
            field = self._field_now      # the LLRF's report; stepped along the prediction below
        unheld_full = 0
        inside_seen = False
        pulse_level = pausing and cfg.ramp_pulse_level
        for k in range(cfg.horizon_s):
            if pulse_level:
                x = pr.x
                # the RF state machine pulse by pulse: this tick's pulses have run (the LLRF's report:
                # its forward power and the field after them); later ticks' pulses from the predicted T_g
                if k == 0 and math.isfinite(self._p_for_tick):
                    # the tick's RF heat is the LLRF's report (R_L/R_sh) P_cav (eq. (19)): its forward power
                    # at the predictor's T_g, which divides it by 1 + tan^2 psi(T_g) again
                    tp0 = self.params.detuning_coeff_per_K * (x[0] - self.t_res)
                    # the report is the set point of the tick's last pulse; the next tick starts one held pulse on
                    p_tick, unheld = self._p_cav_tick * (1.0 + tp0 * tp0), False
                    f_end = self._next_pulse_field(field, tp0)
                    p_loop = min(field * field * self.params.forward_power_W * (1.0 + tp0 * tp0),
                                 self.params.klystron_max_power_W)     # ~ the loop's power at the last pulse
                else:
                    if k == 0:
                        p_loop = 0.0
                    p_tick, f_end, unheld, p_loop = self._tick_pulses(field, x[0], p_loop)
                tp = self.params.detuning_coeff_per_K * (x[0] - self.t_res)
                p_diss = self.params.coupling_ratio * p_tick / (1.0 + tp * tp)
                v, h = law(x, est.t_cw, est.pump, hist[-1 - n_del], self._field_ahead(0.0, f_end), p_diss)
                v_app = _slew(v, v_app, self.max_valve_step)
                h_app = _slew(h, h_app, self.max_heater_step)
                dev0 = x[0] - self.t_res
                if k > 0 and f_end >= 1.0:
                    # the interlock counts unheld pulses at full field: a predicted second trip
                    bad = unheld or abs(dev0) > self._w_full - cfg.predicted_trip_margin_K
                    unheld_full = unheld_full + 1 if bad else 0
                    if unheld_full >= cfg.predicted_trip_ticks:
                        return math.inf
                if cfg.predicted_cold_margin_pulses > 0.0 and f_end > 0.0:
                    w = capture_half_width_K(self.params, f_end)
                    if abs(dev0) <= w:
                        inside_seen = True
                    margin = cfg.predicted_cold_margin_pulses * self._pulse_cooling_K * f_end * f_end
                    if inside_seen and dev0 < -w + margin:
                        return math.inf
                pr.step_power(v_app, h_app, p_tick)
                field = f_end
                hist.append(pr.x[1])
                dev = pr.x[0] - self.t_res
                if abs(dev) > band:
                    last_out = k
                    if near and dev < -cfg.fallback_K:
                        return math.inf
                elif k - last_out >= cfg.hold_s:
                    break
                near = near or abs(dev) < 0.05
                continue
            x = pr.x
            f_law = field
            if pausing:
                f_law = self._field_ahead(0.0, field)
            elif profile:                                                    # the restart profile ahead
                field = self.restart.field_fraction(self._t_now - self._rf_end_t + k * self.period_s)
                f_law = self._field_ahead(k * self.period_s)
            v, h = law(x, est.t_cw, est.pump, hist[-1 - n_del], f_law, dissipated_W(self.plant, x[0], self.t_res, field))
            v_app = _slew(v, v_app, self.max_valve_step)
            h_app = _slew(h, h_app, self.max_heater_step)
            if pausing:
                held = self._held(field, x[0])
                if field >= 1.0:
                    # the interlock counts unheld pulses at full field: a predicted second trip
                    if held and cfg.predicted_trip_margin_K > 0.0:
                        held = abs(x[0] - self.t_res) <= self._w_full - cfg.predicted_trip_margin_K
                    unheld_full = 0 if held else unheld_full + 1
                    if unheld_full >= cfg.predicted_trip_ticks:
                        return math.inf
            pr.step(v_app, h_app, field)
            if pausing:
                field = self.restart.advance(field, held, self.period_s)
            hist.append(pr.x[1])
            dev = pr.x[0] - self.t_res
            if abs(dev) > band:
                last_out = k
                if near and dev < -cfg.fallback_K:
                    return math.inf          # reached the capture range and fell back onto the cold branch
            elif k - last_out >= cfg.hold_s:
                break                        # inside for hold_s: back for good (the law holds it there)
            near = near or abs(dev) < 0.05
        return (last_out + 1) * self.period_s if last_out < cfg.horizon_s - cfg.hold_s else math.inf

    def _next_pulse_field(self, field: float, tan_psi: float) -> float:
        """The field fraction of the next tick's first pulse from the LLRF's report ``field``, the set
        point of this tick's *last* pulse (:class:`~rfgun_ros.model.rf_state.RfStateMachine`): if that
        pulse was held, f^2 P_0 (1 + tan^2 psi) <= P_max (eqs. (15), (18), ``tan_psi`` at the tick's
        T_g), the ramp advanced by its length / ramp_s after it (:meth:`_tick_pulses` returns the field
        in this sense)."""
        p = self.params
        ramp_s = float(getattr(self.restart, "ramp_s", 0.0) or 0.0)
        if field >= 1.0 or ramp_s <= 0.0 or \
                field * field * p.forward_power_W * (1.0 + tan_psi * tan_psi) > p.klystron_max_power_W:
            return field
        n = max(1, int(round(self.period_s * p.rf_repetition_Hz)))
        return min(1.0, field + self.period_s / n / ramp_s)

    def _tick_pulses(self, field: float, t_g: float, p_loop: float) -> tuple[float, float, bool, float]:
        """One tick of the RF state machine's ramp at the gun temperature ``t_g`` (degC, held over the
        tick, as the LLRF sees it) from the amplitude loop's forward power ``p_loop`` (W) of the last
        pulse: (average forward power W, field fraction after the tick, whether a pulse at full field
        was unheld, the loop's power after the tick W). A pulse holds the field fraction f while
        f^2 P_0 (1 + tan^2 psi) <= P_max (eqs. (15), (18)); the loop moves its power towards
        min(that, P_max) with its time constant (``llrf_amplitude_time_constant_s``, as
        :class:`rfgun_ros.model.llrf.AmplitudeLoop`); in the ramp each held pulse advances f by its
        length / ramp_s, so within a tick the field climbs to the capture edge
        sqrt(P_max / (P_0 (1 + tan^2 psi))) and pauses there."""
        p = self.params
        ramp_s = float(getattr(self.restart, "ramp_s", 0.0) or 0.0)
        tp = p.detuning_coeff_per_K * (t_g - self.t_res)
        q = p.forward_power_W * (1.0 + tp * tp)
        n = max(1, int(round(self.period_s * p.rf_repetition_Hz)))
        step = self.period_s / n / ramp_s if ramp_s > 0.0 else 1.0
        a = 1.0 - math.exp(-self.period_s / n / p.llrf_amplitude_time_constant_s)
        total = 0.0
        unheld_full = False
        f = field
        for _ in range(n):
            req = f * f * q
            p_loop += a * (min(req, p.klystron_max_power_W) - p_loop)
            total += p_loop
            if req <= p.klystron_max_power_W:
                if f < 1.0:
                    f = min(1.0, f + step)
            else:
                unheld_full = unheld_full or f >= 1.0
        return total / n, f, unheld_full, p_loop

    def _select_step(self, est: Estimate, field: float, t_s: float) -> int:
        """Evaluate the next landing candidate (nonlinear MPC over the candidate set, spread over
        ticks); after each full round switch to the one with the earliest predicted entry for
        good. A faster candidate than the default must also land from a circuit ``robust_dT_K``
        colder (estimate error, noise). Returns the number of predictions run."""
        cfg = self.cfg
        cands = cfg.landing_candidates
        if self._pending is not None:          # the robustness check of the last candidate, this tick
            i, t_abs = self._pending
            self._pending = None
            d = cfg.robust_dT_K
            x = est.x
            colder = Estimate((x[0], x[1] - d, x[2], x[3] - d, x[4] - d), est.t_cw, est.pump,
                              tuple(v - d for v in est.t1_history), est.heater, est.valve)
            if not math.isfinite(self.predict_landing(colder, field, self._make_law(*cands[i]))):
                t_abs = math.inf
        else:
            i = self._rr
            t_abs = t_s + self.predict_landing(est, field, self._make_law(*cands[i]))
            if i > 0 and math.isfinite(t_abs):
                self._pending = (i, t_abs)     # one prediction per tick: check it next tick
                return 1
        self._cand_t[i] = t_abs
        self._rr = (i + 1) % len(cands)
        n = 1
        if len(self._cand_t) == len(cands):
            best = min(range(len(cands)), key=lambda j: (self._cand_t[j], j))
            cur = self._cand_t.get(self._cand_i, math.inf)
            if math.isfinite(self._cand_t[best]) and best != self._cand_i and \
                    self._cand_t[best] < cur - cfg.switch_gain_s:
                integral = self.law.integral
                self.law = self._make_law(*cands[best])
                self.law.integral = integral
                self._cand_i = best
                log.info("t = %.0f s: landing tuning %d (tau_g %.1f s, tau_1 %.1f s, floor %+.0f mK): predicted "
                         "back at %.0f s", t_s, best, *cands[best][:2], cands[best][2] * 1e3, self._cand_t[best])
            self._selected = True
        return n

    # ---- helpers ------------------------------------------------------------------------------
    def _mpc_state(self, est: Estimate, m) -> np.ndarray:
        """The MPC's augmented state (deviations) from the planner's estimate."""
        return mpc_state_from_estimate(self.mpc, est, m.heater, self.heater_op, self.params.heater_max_power_W,
                                       heat_cal=self.heat_cal, p_cav_W=m.p_cav_W)

    def _shift_heater_disturbance(self, d_W: float) -> None:
        mpc = self.mpc
        if "Q_heater" in mpc.aug.disturbances:
            mpc.kf.x_prior[mpc.model.n + mpc.aug.disturbances.index("Q_heater")] += d_W


def mpc_state_from_estimate(mpc: MpcController, est: Estimate, heater: float, heater_op: float,
                            heater_max_power_W: float, *, heat_cal: HeatCalibration | None = None,
                            p_cav_W: float = math.nan) -> np.ndarray:
    """The augmented state (deviations from the operating point) of ``mpc`` from a state estimate
    (:class:`~rfgun_ros.planning.model.Estimate`) and the applied ``heater`` (fraction): what
    :meth:`MpcController.start_from_state` takes at a hand-over (also used by the MPC node).

    The disturbances: Q_heater from the applied heater (the planner moved it); Q_gun, the gun's
    heat the MPC's model does not have, from ``heat_cal`` (:class:`~rfgun_ros.control.
    heat_calibration.HeatCalibration`, once it has a sample) and this tick's cavity power
    ``p_cav_W`` (W): g (R_L/R_sh) P_cav with the cavity power fed forward, else (1 + g) (R_L/R_sh)
    P_cav - (R_L/R_sh) P_cav,op; every other one (and Q_gun without that) as ``mpc`` last
    estimated it while acting (:attr:`MpcController.operating_disturbances`; 0 if it never
    acted): sensor offsets and the cold water's error, which an RF trip does not change. Starting
    them at 0 kicked T_g at the hand-over by what they were: +10.7 mK with the LLRF's cavity power
    reported 0.5 % low (``bench/bench_recovery_seeds.py --cavity-power-error -0.005``, seed 41)."""
    lin = mpc.model.lin
    x_op = lin.x_op
    n = mpc.model.n
    x = np.zeros(mpc.aug.n)
    t_g, t_1, vf, t_x, t_3 = est.x
    x[:6] = np.array([t_g, 0.0, t_1, vf, t_x, t_3]) - x_op
    hist = est.t1_history
    for j in range(1, mpc.model.n_delay + 1):
        x[6 + j - 1] = hist[-1 - j] - x_op[2]
    last = mpc.operating_disturbances
    for j, name in enumerate(mpc.aug.disturbances):
        if name == "Q_heater":
            x[n + j] = (heater - heater_op) * heater_max_power_W
        elif name == "Q_gun" and heat_cal is not None and heat_cal.known and math.isfinite(p_cav_W):
            q = mpc.params.coupling_ratio * p_cav_W
            x[n + j] = heat_cal.gain * q if mpc.config.feedforward_cavity_power else \
                (1.0 + heat_cal.gain) * q - mpc.params.coupling_ratio * mpc.p_cav_op
        elif last is not None:
            x[n + j] = last[j]
    return x


def _slew(cmd: float, prev: float, step: float) -> float:
    cmd = min(max(float(cmd), 0.0), 1.0)
    if step > 0 and abs(cmd - prev) > step:
        return prev + math.copysign(step * (1.0 - 1e-12), cmd - prev)
    return cmd
