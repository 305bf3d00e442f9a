"""The operating modes of issue #11 item 4 as the supervisor node runs them (pure; no rclpy).

Adapters around :class:`rfgun_ros.planning.planner.RecoveryPlanner` (the planner is not
re-implemented here):

* :func:`rf_status` -- the LLRF's per-tick report (/rfgun/llrf/rf_state: code, field fraction)
  as the planner's :class:`~rfgun_ros.planning.rig.RfStatus`. The RF-off interval of the
  planner is ``off`` *and* ``tripped`` (no field, waiting for the operator or the interlock
  reset); ``restarting`` is the restart (delay and field ramp).
* :class:`GraphPlanner` -- the planner as it runs in the supervised node graph, where in
  operation the *MPC node* commands the valve: the first operation (tick 0) starts the MPC as the
  node does (its own start-up averaging, ``MpcController.reset``), and in operation the MPC's
  heater disturbance is shifted by the change of the heater *readback* (what the MPC node sees,
  :func:`shift_heater_disturbance`), not by the planner's command. With ``run_mpc`` (in-process)
  the planner's own MPC computes the valve in operation: the in-process twin of the graph
  (:func:`run_graph_twin`); without (the supervisor node) it returns the applied valve there.
* :func:`graph_decide_mode` -- the graph's rule for leaving operation: in the graph, operation is
  the operator's controller (any MPC variant, or the PID), which holds the gun wherever its set
  point and its own accuracy put it inside the amplitude loop's capture range (an operator's set
  point step, the paper variant's offsets). The planner takes over from it only on a large-signal
  condition: the RF off or tripped (standby), or |T_g - T_res| beyond the capture half-width at
  the tick's field fraction (:func:`~rfgun_ros.planning.planner.capture_half_width_K`, 38.5 mK at
  full field) plus :data:`CAPTURE_MARGIN_K`. The in-process planner's 25 mK
  (``ModeThresholds.exit_operation_K``, with its own offset-free MPC held on the resonance) is not
  used here: a take-over inside the small-signal band lands the gun at T_res and hands it back to
  a controller that moves it away again (measured: the paper variant in
  test_mpc_offset_free_vs_paper_on_topics was taken over at +29 mK, 4 s after the start).
* :func:`effective_mode` -- the precedence of the operator's modes (#12) and the planner's: MANUAL
  and HOLD requested by the operator win (the planner is not stepped); in AUTO and BACKUP the
  planner decides, and its ``operation`` is the operator's mode (AUTO: MPC, BACKUP: PID), its
  ``standby`` / ``recovery`` / ``startup`` are the supervisor's own STANDBY / RECOVERY / STARTUP.
"""
from __future__ import annotations

import dataclasses
import math

from rfgun_ros.model.parameters import PlantParams
from rfgun_ros.planning.planner import (OPERATION, RECOVERY, STANDBY, STARTUP, RecoveryPlanner, capture_half_width_K,
                                        decide_mode)
from rfgun_ros.planning.rig import RfStatus
from rfgun_ros.supervision.modes import HOLD, MANUAL

#: the supervisor's names of the planner's modes (on /rfgun/supervisor/mode)
PLANNER_MODE_NAMES = {STANDBY: "STANDBY", RECOVERY: "RECOVERY", STARTUP: "STARTUP"}
SUPERVISOR_MODES = tuple(PLANNER_MODE_NAMES.values())
_RF_STATES = {0: "off", 1: "on", 2: "tripped", 3: "restarting"}
#: K beyond the capture half-width before the planner takes over from operation with the RF on:
#: five standard deviations of the shipped sensor noise (1 mK), so that a gun held at the edge of
#: the capture range is not taken over on noise (beyond the edge the field is not held and the
#: interlock trips within trip_after_unheld_pulses anyway: standby, then recovery)
CAPTURE_MARGIN_K = 0.005


def rf_status(code: float, field_fraction: float) -> RfStatus:
    """The planner's RF status from the LLRF's report (``rf_state_code``, ``field_fraction``);
    an unknown or missing code (NaN) is taken as RF off (no field is known to be there)."""
    state = _RF_STATES.get(int(code)) if isinstance(code, (int, float)) and math.isfinite(code) else None
    f = float(field_fraction) if isinstance(field_fraction, (int, float)) and math.isfinite(field_fraction) else 0.0
    if state is None:
        return RfStatus(False, 0.0, "off")
    if state in ("off", "tripped"):
        return RfStatus(False, 0.0, "off")
    return RfStatus(True, f, state)     # (restarting: the ramp runs, paused while the field is not held)


def graph_decide_mode(prev: str | None, rf: RfStatus, t_g: float, t_res: float, params: PlantParams, *,
                      settled: bool, margin_K: float = CAPTURE_MARGIN_K) -> str:
    """The planner's mode for this tick in the node graph (module docstring): as
    :func:`~rfgun_ros.planning.planner.decide_mode`, except that operation with the RF on is left
    (for recovery) only when |``t_g`` - ``t_res``| (K; both degC) exceeds the capture half-width at
    the field fraction ``rf.field_fraction`` plus ``margin_K`` (K)."""
    if prev == OPERATION and rf.on:
        limit_K = capture_half_width_K(params, rf.field_fraction) + margin_K
        return OPERATION if abs(t_g - t_res) <= limit_K else RECOVERY
    return decide_mode(prev, rf, t_g, t_res, settled=settled)


def effective_mode(operator_mode: str, planner_mode: str | None) -> str:
    """The mode in effect (published on /rfgun/supervisor/mode): see the module docstring."""
    if operator_mode in (MANUAL, HOLD) or planner_mode in (None, OPERATION):
        return operator_mode
    return PLANNER_MODE_NAMES[planner_mode]


def shift_heater_disturbance(mpc, d_W: float) -> None:
    """Shift the MPC's heater disturbance state (``Q_heater``, W) by ``d_W``: the heater's known
    change, so the offset-free estimator does not have to learn it as a disturbance."""
    if d_W and "Q_heater" in mpc.aug.disturbances:
        mpc.kf.x_prior[mpc.model.n + mpc.aug.disturbances.index("Q_heater")] += d_W


class GraphPlanner(RecoveryPlanner):
    """:class:`RecoveryPlanner` as in the supervised node graph (module docstring).

    ``run_mpc``: step the planner's own MPC in operation (the in-process twin); False in the
    supervisor node, where the MPC node commands the valve in operation. In operation the valve
    is the MPC's command as the MPC node sends it: not cut to the slew limit by the planner (the
    plant's limit cuts it, exactly as in the graph, when a move at the MPC's move limit exceeds it
    by the solver's tolerance).
    """

    def __init__(self, params, *, run_mpc: bool = True, **kw):
        self.run_mpc = run_mpc
        self._readback_heater = math.nan
        self._mpc_cmd = math.nan
        super().__init__(params, **kw)

    def update(self, m, rf: RfStatus | None = None) -> tuple[float, float]:
        valve, heater = super().update(m, rf)
        if self.mode == OPERATION and self.run_mpc:
            valve = self._mpc_cmd
            self._valve = self.info.valve = valve
        return valve, heater

    def _decide_mode(self, prev, rf, t_g, settled) -> str:
        return graph_decide_mode(prev, rf, t_g, self.t_res, self.params, settled=settled)

    def _enter(self, mode, prev, m, est) -> None:
        self._readback_heater = math.nan
        super()._enter(mode, prev, m, est)   # (a first start in operation: the MPC node's own start-up)

    def _operation(self, m) -> tuple[float, float]:
        h = self._heater
        step = self.cfg.heater_return_per_s * self.period_s
        h_new = h + max(-step, min(step, self.heater_op - h))
        if math.isfinite(self._readback_heater) and math.isfinite(m.heater):
            shift_heater_disturbance(self.mpc, (m.heater - self._readback_heater) * self.params.heater_max_power_W)
        if math.isfinite(m.heater):
            self._readback_heater = m.heater
        if not self.run_mpc:
            return (m.valve_applied if math.isfinite(m.valve_applied) else self._valve), h_new
        self._mpc_cmd = self.mpc.update(m)
        return self._mpc_cmd, h_new


class GraphTwin:
    """The supervised graph's controllers in one process, for :func:`rfgun_ros.loop.run_closed_loop`:
    a :class:`GraphPlanner` (operator mode AUTO) that hears the LLRF's RF state of each tick.
    ``modes``: the planner's mode per tick."""

    def __init__(self, planner: GraphPlanner):
        self.planner = planner
        self.modes: list[str] = []

    def reset(self, valve: float) -> None:
        self.planner.reset(valve)
        self.modes = []

    def update(self, m) -> tuple[float, float]:
        out = self.planner.update(m, rf_status(m.rf_state_code, m.field_fraction))
        self.modes.append(self.planner.mode)
        return out


def edge_ramp_config(base=None, sigma_K: float = 0.0):
    """The planner configuration of the hot-edge ramp (docs/recovery.md "Robustness"): during the
    LLRF's field ramp heat the gun beyond the hot edge of the partial field's capture range, ride
    that edge (the field follows the water's cooling), and glide in with the cooling fixed at the
    full-field RF heat once the prediction -- the RF state machine pulse by pulse, a margin of one
    missed pulse's cooling to the cold edge, CAPTURE_MARGIN_K to the edge at full field -- lands.
    Use with ``make_planner(..., pausing_ramp=True)``. ``base``: a PlannerConfig to start from;
    ``sigma_K``: the T_g sensor's noise sigma (K): the glide starts only if it lands from T_g -+ sigma."""
    from rfgun_ros.planning.planner import PlannerConfig
    return dataclasses.replace(base or PlannerConfig(), edge_paced_ramp=True, ramp_pulse_level=True,
                               predicted_cold_margin_pulses=1.0, predicted_trip_margin_K=CAPTURE_MARGIN_K,
                               glide_state_sigma_K=float(sigma_K))


def make_planner(scenario, params=None, *, run_mpc: bool = True, pausing_ramp: bool = False,
                 config=None, edge_ramp: bool = True) -> GraphPlanner:
    """The planner for ``scenario``: on the controller's model (``params``, default the
    scenario's), with the restart profile of its RF interlock (the field ramp from the start of
    ``restarting``; the interlock's reset delay is part of ``tripped``). ``pausing_ramp``: plan
    with the interlock's ramp that pauses on unheld pulses (:class:`~rfgun_ros.planning.restart.PausingRamp`,
    stepped from the LLRF's reported field along each prediction, a prediction failing on a tick
    unheld at full field) instead of the clock profile (experimental, docs/recovery.md
    "Robustness"); ``config``: a :class:`~rfgun_ros.planning.planner.PlannerConfig`; ``edge_ramp``:
    the hot-edge ramp (:func:`edge_ramp_config` over ``config`` with the scenario's sensor noise, and
    the pausing ramp). **On by default** (docs/recovery.md "Robustness"): over 30 noise seeds of the
    graph twin it has no second trip after a 1 s, 90 s or 10 min trip, where the landing law alone
    (``edge_ramp=False``, the planner before; ``pausing_ramp`` then selects its restart profile)
    trips the RF a second time in 2, 2 and 10 of 30. The warm restarts and the start-up do not
    change: the warm plan comes first, and the option acts only during a field ramp that starts
    outside the capture range."""
    return planner_for_plant(params or scenario.model_params(), ramp_s=scenario.rf_interlock.ramp_s,
                             sensor_noise_std_K=scenario.sensor_noise_std_K, period_s=scenario.control_period_s,
                             run_mpc=run_mpc, pausing_ramp=pausing_ramp, config=config, edge_ramp=edge_ramp)


def planner_for_plant(params, *, ramp_s: float, sensor_noise_std_K: float, period_s: float = 1.0,
                      run_mpc: bool = True, pausing_ramp: bool = False, config=None,
                      edge_ramp: bool = True) -> GraphPlanner:
    """:func:`make_planner` without a scenario (a real plant: the supervisor node's parameters):
    ``params`` the controller's model, ``ramp_s`` the interlock's field ramp (s),
    ``sensor_noise_std_K`` the T_g sensor's noise (K; the edge ramp's glide test), ``period_s`` the
    control period (s); the options as there."""
    restart, config = restart_and_config(ramp_s, sensor_noise_std_K, pausing_ramp=pausing_ramp, config=config,
                                         edge_ramp=edge_ramp)
    return GraphPlanner(params, run_mpc=run_mpc, restart=restart, period_s=period_s, config=config)


def restart_and_config(ramp_s: float, sensor_noise_std_K: float, *, pausing_ramp: bool = False, config=None,
                       edge_ramp: bool = True):
    """The planner's restart profile and configuration (``config``, None = the default) for the
    interlock's field ramp ``ramp_s`` (s) and the T_g sensor's noise (K): with ``edge_ramp`` the
    hot-edge configuration (:func:`edge_ramp_config`) and the pausing ramp, else the pausing ramp
    only if ``pausing_ramp``, the clock profile otherwise. The graph's planner and the in-process
    supervisor (:func:`rfgun_ros.planning.supervised.make_supervised`) are made with it."""
    from rfgun_ros.planning.restart import PausingRamp, RampRestart
    if edge_ramp:
        config = edge_ramp_config(config, sigma_K=sensor_noise_std_K)
        pausing_ramp = True
    return (PausingRamp(ramp_s) if pausing_ramp else RampRestart(0.0, ramp_s)), config


def run_graph_twin(scenario, params=None, **planner_kw):
    """Run ``scenario`` in process with the graph's planner and MPC (:class:`GraphTwin`); returns
    (LoopLog, GraphTwin). ``params``: the controller's model (default: the scenario's);
    ``planner_kw``: :func:`make_planner`'s options."""
    from rfgun_ros.loop import run_closed_loop
    twin = GraphTwin(make_planner(scenario, params, **planner_kw))
    log = run_closed_loop(scenario, twin)
    return log, twin


__all__ = ["CAPTURE_MARGIN_K", "GraphPlanner", "GraphTwin", "PLANNER_MODE_NAMES", "SUPERVISOR_MODES",
           "edge_ramp_config", "effective_mode", "graph_decide_mode", "make_planner", "planner_for_plant",
           "restart_and_config", "rf_status", "run_graph_twin", "shift_heater_disturbance"]
