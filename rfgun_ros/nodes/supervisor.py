"""supervisor: the operator's node -- set point, modes, controller switch, fallback, audit (#12).

Owns the gun temperature set point (parameter ``setpoint_degC``, bounded, ramped at
``setpoint_rate_K_per_s``) and publishes it on /rfgun/setpoint once per tick, stamped t_k, as
the answer to the plant's /clock t_k (the controllers and the LLRF need it to answer the tick,
so lockstep waits for it without the plant knowing about it). A scenario's set point profile
(parameter ``scenario``) is played as operator requests of ``requested_by = "scenario"``.

Modes (parameter ``mode``; rules in rfgun_ros.supervision.modes): AUTO (mpc_controller
commands), BACKUP (pid_controller), MANUAL (this node commands ``manual_valve``, moved at most
``manual_valve_step`` per tick from the applied valve), HOLD (this node holds the valve applied at
entry). The controllers are managed (lifecycle) nodes: at a switch, before the set point of the
tick is published, the old one is deactivated and the new one activated through
``/<controller>/change_state``; an inactive controller never publishes a command. AUTO falls back
to BACKUP (alarm on /diagnostics) when the MPC fails ``fallback_fail_ticks`` solves in a row, its
model-residual alarm lasts ``fallback_residual_ticks`` ticks, or it does not answer within
``controller_timeout_s`` to its lifecycle get_state probe (killed, hung): then the PID is
activated and the set point of the tick is re-sent so that the PID answers that same tick. A
return to AUTO only by request.

Every request (who = ``requested_by``, what, accepted or refused and why) is logged on /rosout
and published as DiagnosticStatus ``rfgun/supervisor/audit`` (so it is in the bag;
``rfgun report`` lists it). Pure logic: rfgun_ros.supervision.modes.

Operating modes (issue #11, parameter ``operating_modes``; docs/recovery.md "Node level"): in AUTO
and BACKUP the supervisor runs rfgun_ros.planning's RecoveryPlanner on the tick's sensors,
actuator readback and the LLRF's report (/rfgun/llrf/rf_state, cavity power): it answers /clock
t_k once they are in. The planner's ``operation`` is the operator's mode (MPC or PID commands);
in its ``standby`` / ``recovery`` / ``startup`` (published as STANDBY / RECOVERY / STARTUP) the
controllers are deactivated and this node commands valve and heater itself each tick. MANUAL and
HOLD requested by the operator win (the planner is not stepped; back in AUTO/BACKUP it starts
afresh). The heater (/rfgun/heater/command, plant_sim's ``heater_commander``) is this node's
answer to every tick: the planner's, MANUAL's ``manual_heater`` (rate-limited), HOLD's applied
one. Every transition is logged, on /diagnostics (``rfgun/supervisor``,
``rfgun/supervisor/transition``) and so in the bag. Pure logic: rfgun_ros.supervision.operating.
"""
from __future__ import annotations

import math
import time

from diagnostic_msgs.msg import DiagnosticArray
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState, Temperature
from std_msgs.msg import String

from rfgun_ros import topics
from rfgun_ros.errors import ConfigError
from rfgun_ros.model.parameters import load_nominal
from rfgun_ros.nodes.common import ERROR, OK, WARN, Param, ParamNode, nonneg, positive, run
from rfgun_ros.scenario import load_scenario
from rfgun_ros.supervision.modes import (AUTO, BACKUP, HOLD, MANUAL, MODES, MPC, PID, SUPERVISOR, AuditRecord,
                                         ManualValve, ModeMachine, SetpointRamp, SETPOINT_MAX_DEGC,
                                         SETPOINT_MIN_DEGC, SETPOINT_RATE_K_PER_S)
from rfgun_ros.planning.planner import OPERATION as OPERATION_MODE
from rfgun_ros.supervision.operating import SUPERVISOR_MODES, effective_mode, make_planner, rf_status

CONTROLLERS = (PID, MPC)
DEFAULT_WHO = "ros2-param"


def _int_ge(lo: int):
    def check(v) -> str | None:
        ok = isinstance(v, int) and not isinstance(v, bool) and v >= lo
        return None if ok else f"expected an integer >= {lo}"
    return check


def _level(v) -> int:
    """A DiagnosticStatus level as an int (rclpy gives the byte field as bytes)."""
    return v[0] if isinstance(v, bytes) else int(v)


def _valve_or_unset(v) -> str | None:
    ok = isinstance(v, (int, float)) and math.isfinite(v) and (v == -1 or 0.0 <= v <= 1.0)
    return None if ok else "expected a valve fraction in [0, 1] (or -1 = the applied valve)"


class Supervisor(ParamNode):
    PARAMS = {
        "scenario": Param("", "scenario whose set point profile is played as operator requests (requested_by "
                          "'scenario'); its initial set point is the start value. '' = none", read_only=True),
        "setpoint_degC": Param(load_nominal().setpoint_degC, "gun temperature set point T_g,SP in degC (operator "
                               "request: bounded, ramped at setpoint_rate_K_per_s); default: the nominal one"),
        "setpoint_min_degC": Param(SETPOINT_MIN_DEGC, "lowest set point an operator may request, degC (trim valve 0.53 of the "
                                   "stroke at 58 degC: control headroom left either way)", read_only=True),
        "setpoint_max_degC": Param(SETPOINT_MAX_DEGC, "highest set point an operator may request, degC (trim valve 0.35 at "
                                   "65 degC)", read_only=True),
        "setpoint_rate_K_per_s": Param(SETPOINT_RATE_K_PER_S, "largest change of the published set point per plant s, K/s: a "
                                       "jump is ramped (1 mK/s keeps the PID and the MPC within a few mK of "
                                       "the ramp, test/nodes/test_nodes_supervisor.py)", positive),
        "mode": Param(AUTO, "AUTO (mpc_controller) | BACKUP (pid_controller) | MANUAL (manual_valve) | HOLD "
                      "(the applied valve held); a request is checked against the controllers' health"),
        "manual_valve": Param(-1.0, "MANUAL: valve target, fraction 0..1 (-1 = the mean applied valve of the "
                              "last hold_average_s at entry); approached at most manual_valve_step per tick",
                              _valve_or_unset),
        "hold_average_s": Param(10.0, "plant s: MANUAL (without manual_valve) and HOLD go to the mean applied valve "
                                "of this window, starting from the applied one (a controller's single command "
                                "carries its measurement noise: the shipped PID's move +-0.03 per tick)",
                                positive),
        "manual_valve_step": Param(0.005, "MANUAL: largest valve move per tick, fraction of the stroke (a tenth "
                                   "of the drive's slew limit max_valve_step 0.05: an operator's move costs a "
                                   "few mK, not a jump)", positive, read_only=True),
        "manual_heater": Param(-1.0, "MANUAL: heater target, fraction 0..1 of 6 kW (-1 = the applied heater at "
                               "entry); approached at most manual_heater_step per tick", _valve_or_unset),
        "manual_heater_step": Param(0.01, "MANUAL: largest heater move per tick, fraction of full power (60 W "
                                    "per s: a tenth of plant_sim's slew limit max_heater_step 0.1, as "
                                    "manual_valve_step is of the valve's)", positive, read_only=True),
        "operating_modes": Param(False, "issue #11: in AUTO/BACKUP run the recovery planner (standby with the RF "
                                 "off, recovery after a restart, start-up) and command the heater every tick "
                                 "(needs plant_sim heater_commander = supervisor and lockstep-answered "
                                 "controllers; rfgun sim and the launch file turn it on); false: #12's modes only",
                                 read_only=True),
        "model_params_file": Param("", "plant parameter YAML of the planner's model ('' = the scenario's, or the "
                                   "nominal one; the MPC's model_params_file)", read_only=True),
        "t_g_noise_std_K": Param(0.001, "K: standard deviation of the T_g sensor's noise, used by the recovery "
                                 "planner's hot-edge ramp (its glide starts only if it lands from T_g -+ this) "
                                 "when no scenario is given (with one: the scenario's sensor_noise_std_K); "
                                 "1 mK = the noise of every shipped scenario", nonneg, read_only=True),
        "planner_wait_s": Param(1.0, "wall s to wait for the tick's sensors and LLRF report before answering it "
                                "without a planner step (a dropout: the last decision and commands are held)",
                                positive),
        "llrf_lost_timeout_s": Param(30.0, "wall s without the LLRF's report of the tick (or at once when the "
                                     "LLRF, having reported before, is gone from the graph; before its first "
                                     "report only this time-out counts) after which the LLRF counts as lost: the "
                                     "tick is planned with the RF off, as plant_sim applies it (its "
                                     "lost_timeout_s), and later ticks do not wait for the LLRF until it reports "
                                     "again", positive),
        "requested_by": Param(DEFAULT_WHO, "who asks: set it in the same set_parameters call as the request, "
                              "or just before it (it then counts for that one request); else 'ros2-param'"),
        "manage_controllers": Param(True, "activate/deactivate pid_controller and mpc_controller through their "
                                    "lifecycle services and command the valve in MANUAL/HOLD; false: only the "
                                    "set point (mode requests refused)", read_only=True),
        "fallback_fail_ticks": Param(5, "consecutive failed MPC solves (ERROR on rfgun/mpc_controller) that "
                                     "switch AUTO to BACKUP (the MPC holds its plan meanwhile)", _int_ge(1),
                                     read_only=True),
        "fallback_residual_ticks": Param(300, "ticks of a persisting MPC model-residual alarm (WARN on "
                                         "rfgun/mpc_controller/model) that switch AUTO to BACKUP; after the MPC "
                                         "takes over from the PID its alarm stays on ~110 ticks while the "
                                         "disturbance estimates settle (measured), so 5 min", _int_ge(1),
                                         read_only=True),
        "controller_timeout_s": Param(3.0, "wall s the active controller may take to answer its get_state "
                                      "service (probed every half of it) before it is lost: killed or hung",
                                      positive),
        "lifecycle_timeout_s": Param(5.0, "wall s for a controller's lifecycle service to answer", positive),
        "diagnostics_period_s": Param(10.0, "plant s between status messages (and on every change)", positive),
        "setpoint_ahead": Param(False, "lockstep: publish the set point of tick t_k+1 as soon as t_k is answered "
                                "here (ramp and scenario profile are deterministic), which takes this node off "
                                "the tick's critical path; needs the scenario (its end); an operator request then "
                                "takes effect one tick later (rfgun sim lockstep: true; msg_conventions.md)",
                                read_only=True),
        "tick_grid_s": Param(0.0, "answer only /clock stamps on this grid of plant s (the control period) and "
                             "ignore the ones between (plant_sim real-time mode with clock_substeps > 1); "
                             "0 = answer every /clock", nonneg, read_only=True),
        "stats_file": Param("", "write publish counts and the audit (JSON) here at exit"),
    }

    def __init__(self):
        super().__init__("supervisor")
        sp0 = self.p("setpoint_degC")
        self.scenario = None
        if self.p("scenario"):
            self.scenario = load_scenario(self.p("scenario"))
            sp0 = self.scenario.inputs_at(0.0).setpoint_degC
        try:
            self.ramp = SetpointRamp(sp0, self.p("setpoint_min_degC"), self.p("setpoint_max_degC"),
                                     self.p("setpoint_rate_K_per_s"))
            self.mm = ModeMachine(self.p("mode"), self.p("fallback_fail_ticks"), self.p("fallback_residual_ticks"))
            self.manual = ManualValve(self.p("manual_valve_step"))
        except ValueError as exc:
            raise ConfigError(f"parameter supervisor: {exc}") from None
        self.scripted_sp = sp0
        self.managed = self.p("manage_controllers")
        self.ops = self.managed and self.p("operating_modes")
        try:
            self.manual_heater = ManualValve(self.p("manual_heater_step"))
        except ValueError as exc:
            raise ConfigError(f"parameter supervisor: {exc}") from None
        q = topics.topic_qos
        self.pub_sp = self.create_publisher(Temperature, topics.SETPOINT, q(topics.SETPOINT))
        self.pub_mode = self.create_publisher(String, topics.SUPERVISOR_MODE, q(topics.SUPERVISOR_MODE))
        self.create_subscription(Clock, topics.CLOCK, self._on_clock, q(topics.CLOCK))
        if self.managed:
            self.pub_cmd = self.create_publisher(JointState, topics.VALVE_COMMAND, q(topics.VALVE_COMMAND))
            self.create_subscription(JointState, topics.ACTUATORS, self._on_act, q(topics.ACTUATORS))
            self.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diag, q(topics.DIAGNOSTICS))
            self.cli_change = {c: self.create_client(ChangeState, f"/{c}/change_state") for c in CONTROLLERS}
            self.cli_get = {c: self.create_client(GetState, f"/{c}/get_state") for c in CONTROLLERS}
        self._init_operating_modes()
        self.t_ns = -1                    # the tick being answered (last /clock)
        self.period_ns = 0
        self.sp_sent = False              # the set point of t_ns is published
        self.tick_sp = self.ramp.value    # the set point of t_ns (degC)
        self.ahead: tuple | None = None   # (t_ns, degC, commander) of the set point sent ahead
        # operating modes answer each tick after its sensors and LLRF report (the planner decides
        # the tick's commander from them, and this node sends the tick's heater command): nothing
        # can be sent ahead
        self.ahead_on = self.p("setpoint_ahead") and not self.ops
        if self.p("setpoint_ahead") and self.ops:
            self.get_logger().info("setpoint_ahead ignored: operating_modes answers each tick after its sensors")
        self.end_ns = (topics.seconds_to_ns(self.scenario.n_ticks * self.scenario.control_period_s)
                       if self.scenario is not None else 0)   # no scenario: end unknown, nothing ahead
        self.active: str | None = None    # the commander whose switch completed (None: not yet)
        self.switch: dict | None = None   # a switch in progress: {"steps": [...], "deadline": wall s}
        self.live_probe: tuple | None = None   # (controller, wall s sent, future) of get_state
        self.lost_probes: dict = {}
        self.last_live = 0.0
        self.act: tuple[int, float] | None = None   # (stamp, applied valve) of the latest readback
        self.recent_applied: list[tuple[int, float]] = []   # readbacks of the last hold_average_s
        self.manual_answer: tuple[int, float] | None = None
        self.manual_fresh = True          # MANUAL/HOLD just entered: start from the applied valve
        self.manual_target: float | None = None   # manual_valve given with the MANUAL request
        self.fail_last_ns = -1
        self.residual_on = False
        self.audit: list[AuditRecord] = []
        self.switches: list[list] = []    # [t_s, from, to, why] (stats)
        self.fallbacks = 0
        self.next_diag_ns = 0
        self._status_key = None
        self._internal = False
        self._reset_who = False
        self._next_who: str | None = None
        self.add_on_set_parameters_callback(self._on_request)
        wall = RosClock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.02, self._watch, clock=wall)
        self.create_timer(1.0, self._probe_lost, clock=wall)
        self._publish_mode()
        self.get_logger().info(f"set point {sp0:.4f} degC, bounds {self.ramp.min}..{self.ramp.max} degC, "
                               f"ramp {self.ramp.rate * 1e3:g} mK/s, mode {self.mm.mode}"
                               + ("" if self.managed else " (set point only: controllers not managed)"))

    # ---- operator requests ------------------------------------------------------------------
    def _on_request(self, params) -> SetParametersResult:
        """Every set_parameters call is one request (atomic: all accepted or none), audited."""
        if self._internal:
            return SetParametersResult(successful=True)
        who = next((p.value for p in params if p.name == "requested_by"), None)
        reqs = [(p.name, p.value) for p in params if p.name != "requested_by"]
        if not reqs:
            self._next_who = who            # only who asks: kept for the next request
            return SetParametersResult(successful=True)
        if who is None:
            # ``ros2 param set`` sets one parameter per call: who asked in the call before counts
            # for this one request, then it is back to the default
            who = self._next_who or DEFAULT_WHO
            self._reset_who = self._next_who is not None
        self._next_who = None
        reason = self.request(who if isinstance(who, str) and who else "?", reqs)
        return SetParametersResult(successful=reason is None, reason=reason or "")

    def request(self, who: str, reqs: list[tuple[str, object]]) -> str | None:
        """Judge the request ``reqs`` [(parameter, value)] of ``who``: None = accepted and applied,
        else the reason of the refusal (nothing applied). Every entry is audited."""
        reason = self._judge(reqs)
        if reason is None:
            self._apply(reqs)
        for name, value in reqs:
            self._audit(who, name, value, reason is None, reason or "accepted")
        return reason

    def _judge(self, reqs) -> str | None:
        mode = self.mm.mode
        for name, value in sorted(reqs, key=lambda r: r[0] != "mode"):   # a mode first: it decides
            spec = self.PARAMS.get(name)                                 # what manual_valve may do
            if spec is not None and spec.read_only:
                return f"{name} is read-only (set it at start)"
            err = self._check(name, value)
            if err:
                return err
            if name == "setpoint_degC":
                err = self.ramp.check(value)
            elif name in ("mode", "manual_valve") and not self.managed:
                err = f"{name} refused: this supervisor does not manage the controllers (manage_controllers false)"
            elif name == "mode":
                probe = ModeMachine(self.mm.mode, self.mm.fail_ticks, self.mm.residual_ticks)
                probe.lost, probe.fail_run, probe.residual_run = dict(self.mm.lost), self.mm.fail_run, \
                    self.mm.residual_run
                err = probe.request(value)
                mode = value
            elif name == "manual_valve" and mode != MANUAL and value != -1:
                err = f"manual_valve = {value!r}: refused, mode is {mode}, not MANUAL"
            elif name == "manual_heater" and value != -1 and not self.ops:
                err = (f"manual_heater = {value!r}: refused, this supervisor does not command the heater "
                       "(operating_modes false or manage_controllers false)")
            elif name == "manual_heater" and mode != MANUAL and value != -1:
                err = f"manual_heater = {value!r}: refused, mode is {mode}, not MANUAL"
            if err:
                return err
        return None

    def _apply(self, reqs) -> None:
        for name, value in sorted(reqs, key=lambda r: r[0] != "mode"):
            if name == "setpoint_degC":
                self.ramp.request(value)
            elif name == "mode":
                before = self.mm.mode
                self.mm.request(value)
                if value in (MANUAL, HOLD) and before not in (MANUAL, HOLD) or value == HOLD:
                    self.manual_fresh, self.manual_target = True, None
                    self.heater_fresh, self.manual_heater_target = True, None
                if value in (MANUAL, HOLD):
                    self.planner_fresh = True     # the operator's mode wins; the planner restarts after it
                self.eff_mode = value             # (AUTO/BACKUP: the planner decides at the next tick)
                if value == AUTO:
                    self.residual_on = False
            elif name == "manual_valve" and value >= 0:
                if self.manual_fresh:
                    self.manual_target = float(value)
                else:
                    self.manual.target = float(value)
            elif name == "manual_heater" and value >= 0:
                if self.heater_fresh:
                    self.manual_heater_target = float(value)
                else:
                    self.manual_heater.target = float(value)

    def _audit(self, who: str, parameter: str, value, accepted: bool, reason: str) -> None:
        t_s = max(self.t_ns, 0) * 1e-9
        rec = AuditRecord(t_s, who, parameter, str(value), accepted, reason)
        self.audit.append(rec)
        text = (f"request by {who}: {parameter} = {value!r} "
                + ("accepted" if accepted else f"refused: {reason}"))
        if accepted:
            self.get_logger().info(text)
        else:
            self.get_logger().warning(text)
        self.publish_diagnostics(max(self.t_ns, 0), OK if accepted else WARN, text,
                                 {"requested_by": who, "parameter": parameter, "value": str(value),
                                  "accepted": "true" if accepted else "false", "reason": reason}, part="audit")
        self.next_diag_ns = 0

    def _set_own(self, name: str, value) -> None:
        from rclpy.parameter import Parameter
        self._internal = True
        try:
            self.set_parameters([Parameter(name, value=value)])
        finally:
            self._internal = False

    # ---- the tick ------------------------------------------------------------------------------
    def _on_clock(self, msg) -> None:
        t_ns = topics.stamp_to_ns(msg.clock)
        grid = topics.seconds_to_ns(self.p("tick_grid_s"))
        if grid and t_ns % grid:
            return      # a /clock between the ticks (a sub-ticking real-time plant): not a tick
        if t_ns <= self.t_ns:
            if t_ns == self.t_ns and self.sp_sent:     # a re-sent tick: the same answer again
                self._send_setpoint()
            return
        if self.t_ns >= 0:
            self.period_ns = t_ns - self.t_ns
        dt_s = (t_ns - self.t_ns) * 1e-9 if self.t_ns >= 0 else 0.0
        self.t_ns = t_ns
        self.sp_sent = False
        ahead, self.ahead = self.ahead, None
        if ahead is not None and ahead[0] == t_ns:
            self._adopt_ahead(ahead)     # this tick's set point went out with the last tick's
            return
        self._script(t_ns)
        self.ramp.step(dt_s)
        self.tick_sp = self.ramp.value
        if self.managed:
            self._check_fallback()
            if self.ops and self.mm.mode in (AUTO, BACKUP):
                self._plan_tick()       # answered once the tick's sensors and LLRF report are in
            else:
                self._sync(then=self._send_setpoint)
        else:
            self._send_setpoint()

    def _script(self, t_ns: int) -> None:
        """The scenario's set point profile at ``t_ns``: an operator request like any other."""
        if self.scenario is not None:
            sp = self.scenario.inputs_at(t_ns * 1e-9).setpoint_degC
            if sp != self.scripted_sp:
                self.scripted_sp = sp
                if self.request("scenario", [("setpoint_degC", float(sp))]) is None:
                    self._set_own("setpoint_degC", float(sp))

    def _check_fallback(self) -> bool:
        """The tick's fallback check (residual alarm count, failed solves): True = fell back."""
        self._count_residual()
        why = self.mm.check_fallback()
        if why:
            self._fallback(why)
        return bool(why)

    def _count_residual(self) -> None:
        if self.mm.mode == AUTO and self.active == MPC and self.residual_on:
            self.mm.residual_run += 1
        else:
            self.mm.residual_run = 0

    def _send_setpoint(self) -> None:
        # frame_id: the commander of this tick (the only node that answers it); "setpoint" when the
        # controllers are not managed
        who = (self.active or "setpoint") if self.managed else "setpoint"
        if self.ops:
            # the heater answer first (the plant waits for it as for the set point)
            self.publish(self.pub_heater, topics.joint_state(self.t_ns, [topics.HEATER_JOINT],
                                                             [self._heater_answer()], frame_id=SUPERVISOR))
        self.publish(self.pub_sp, topics.temperature(self.t_ns, self.tick_sp, 0.0, who))
        self.sp_sent = True
        if self.ops:
            self._publish_mode()      # (after a switch: once the new commander is active)
        self._answer_manual()
        self._status()
        self._send_ahead()

    # ---- the set point of the next tick, sent ahead (off the lockstep critical path) -----------
    def _send_ahead(self) -> None:
        """``setpoint_ahead``: once tick t_k is answered on our side, publish the set point of
        t_k+1 (ramp and scenario profile are deterministic), so that the tick's critical path is
        plant -> controller -> plant. Only while nothing is about to change the commander: a
        controller commands (not MANUAL/HOLD, where this node answers every tick), no switch in
        progress, no MPC failure or residual alarm under way (a fallback then switches at the tick,
        as without ahead); an operator's mode or set point request takes effect one tick later. A
        set point already sent ahead naming another commander (the active one was lost and
        replaced) is re-sent naming the new one, with the same value."""
        if not self.ahead_on or self.period_ns <= 0:
            return
        t_next = self.t_ns + self.period_ns
        if t_next >= self.end_ns:
            return                  # (no tick after the scenario's last: exact message counts)
        who = (self.active or "setpoint") if self.managed else "setpoint"
        if self.ahead is not None:
            if self.ahead[0] == t_next and self.ahead[2] != who:
                self.ahead = (t_next, self.ahead[1], who)
                self.publish(self.pub_sp, topics.temperature(t_next, self.ahead[1], 0.0, who))
            return
        if self.managed and not (self.switch is None and self.active in CONTROLLERS
                                 and self.mm.commander == self.active and not self.mm.lost[self.active]
                                 and self.mm.fail_run == 0 and not self.residual_on):
            return
        t_now, self.t_ns = self.t_ns, t_next     # (the scenario's request is audited at its tick)
        try:
            self._script(t_next)
        finally:
            self.t_ns = t_now
        self.ramp.step(self.period_ns * 1e-9)
        self.ahead = (t_next, self.ramp.value, who)
        self.publish(self.pub_sp, topics.temperature(t_next, self.ramp.value, 0.0, who))

    def _adopt_ahead(self, ahead: tuple) -> None:
        """/clock of a tick whose set point was sent ahead: it is out (the tick belongs to the
        commander it names, even if a mode request came since: the switch waits for the next
        tick); a lost commander is replaced and the set point re-sent, as at any tick."""
        self.tick_sp = ahead[1]
        self.sp_sent = True
        if self.managed and self._check_fallback():
            self._sync(then=self._send_setpoint)
            return
        self._answer_manual()
        self._status()
        self._send_ahead()

    def _fallback(self, why: str) -> None:
        self.fallbacks += 1
        if self.ops:
            self.eff_mode = effective_mode(self.mm.mode, self.planner.mode)
        self.residual_on = False     # the MPC is deactivated: its alarm is no longer current
        self.get_logger().error(f"t = {self.t_ns * 1e-9:.1f} s: automatic fallback to {self.mm.mode}: {why}")
        self._set_own("mode", self.mm.mode)
        self.next_diag_ns = 0

    # ---- the controller switch (lifecycle) -----------------------------------------------------
    def _sync(self, then) -> None:
        """Make the mode's commander the only active controller, then call ``then``."""
        want = self._want()
        if self.switch is not None:
            self.switch["then"] = then
            return
        if want == self.active:
            then()
            return
        # (node, target state): first the others off, then the new one on (ros2_control's switch);
        # on the first tick every controller is brought to its state, later only the two concerned
        others = [c for c in CONTROLLERS if c != want and not self.mm.lost[c]
                  and (self.active is None or c == self.active)]
        steps = [(c, "inactive") for c in others] + ([(want, "active")] if want in CONTROLLERS else [])
        self.switch = {"to": want, "from": self.active, "steps": steps, "then": then, "future": None,
                       "deadline": time.monotonic() + self.p("lifecycle_timeout_s"), "failed": []}
        self._step_switch()

    def _step_switch(self) -> None:
        """Drive the first step: ask the node's state, then the transition it needs (a transition
        that is not valid in the node's state would fail inside rclpy, so none is guessed)."""
        sw = self.switch
        if sw is None or sw["future"] is not None:
            return
        if not sw["steps"]:
            self._finish_switch()
            return
        node, _target = sw["steps"][0]
        if not (self.cli_get[node].service_is_ready() and self.cli_change[node].service_is_ready()):
            return    # polled by _watch until ready or the deadline
        sw["future"] = self.cli_get[node].call_async(GetState.Request())
        sw["future"].add_done_callback(lambda f: self._got_state(f))

    def _got_state(self, fut) -> None:
        sw = self.switch
        if sw is None or fut is not sw["future"]:
            return
        sw["future"] = None
        node, target = sw["steps"][0]
        res = fut.result()
        label = res.current_state.label if res is not None else ""
        tr = {("active", "inactive"): Transition.TRANSITION_ACTIVATE,
              ("active", "unconfigured"): Transition.TRANSITION_CONFIGURE,
              ("inactive", "active"): Transition.TRANSITION_DEACTIVATE}.get((target, label))
        if label == target:
            sw["steps"].pop(0)
            sw["deadline"] = time.monotonic() + self.p("lifecycle_timeout_s")
            self._step_switch()
            return
        if tr is None:     # unconfigured (to be inactive: harmless), finalized, or no answer
            sw["steps"].pop(0)
            if target == "active" or label not in ("unconfigured",):
                sw["failed"].append(node)
            self._step_switch()
            return
        req = ChangeState.Request()
        req.transition.id = tr
        sw["future"] = self.cli_change[node].call_async(req)
        sw["future"].add_done_callback(lambda f: self._changed(f))

    def _changed(self, fut) -> None:
        sw = self.switch
        if sw is None or fut is not sw["future"]:
            return
        sw["future"] = None
        res = fut.result()
        if res is None or not res.success:
            node, _target = sw["steps"].pop(0)
            sw["failed"].append(node)
        self._step_switch()     # (success: ask the state again; done when it is the target)

    def _finish_switch(self) -> None:
        sw, self.switch = self.switch, None
        for node in sw["failed"]:
            self._controller_lost(node, "its lifecycle activation failed or timed out")
        if sw["failed"]:
            self.switch = None
            self._sync(sw["then"])
            return
        self.active = sw["to"]
        self.switches.append([self.t_ns * 1e-9, sw["from"], sw["to"], self.mm.fallback_reason])
        self.get_logger().info(f"t = {self.t_ns * 1e-9:.1f} s: mode {self.eff_mode}, commander {self.active}")
        if self.active == MPC:
            self.residual_on = False   # its residual window restarts at the take-over
        self._publish_mode()
        self.next_diag_ns = 0
        sw["then"]()

    def _controller_lost(self, node: str, why: str) -> None:
        if self.mm.lost[node]:
            return
        self.mm.set_lost(node, True)
        self.get_logger().error(f"t = {self.t_ns * 1e-9:.1f} s: {node} lost: {why}")
        if node == PID and self.mm.mode == BACKUP:
            self.mm.mode, self.mm.fallback_reason, self.mm.alarm = HOLD, f"{PID} lost ({why}): HOLD", True
            self._fallback(self.mm.fallback_reason)
        reason = self.mm.check_fallback()
        if reason:
            self._fallback(reason)
        self.next_diag_ns = 0

    def _watch(self) -> None:
        """Wall-clock watch: a switch waiting for a service; the active controller's answer."""
        now = time.monotonic()
        if self.ops and self.plan_wait is not None and now > self.plan_wait[1]:
            self._try_plan(force=True)
        if self._reset_who:     # (shown by ``ros2 param get``; not set inside the request callback)
            self._reset_who = False
            self._set_own("requested_by", DEFAULT_WHO)
        sw = self.switch
        if sw is not None:
            if sw["future"] is None:
                self._step_switch()
            if self.switch is sw and sw["steps"] and now > sw["deadline"]:
                node, _tr = sw["steps"].pop(0)      # no answer (or its service never appeared)
                if sw["future"] is not None:
                    sw["future"].cancel()
                    sw["future"] = None
                sw["failed"].append(node)
                sw["deadline"] = now + self.p("lifecycle_timeout_s")
                self._step_switch()
            return
        if not (self.managed and self.active in CONTROLLERS):
            return
        # liveness of the active controller: its get_state service is served by the same executor
        # as its measurements, so a killed or hung controller does not answer it (no subscription
        # to the valve commands needed: nothing per tick)
        timeout = self.p("controller_timeout_s")
        probe = self.live_probe
        if probe is not None and probe[0] != self.active:
            probe = self.live_probe = None
        if probe is None:
            if now - self.last_live >= 0.5 * timeout and self.cli_get[self.active].service_is_ready():
                fut = self.cli_get[self.active].call_async(GetState.Request())
                self.live_probe = (self.active, now, fut)
            return
        node, sent, fut = probe
        if fut.done():
            self.live_probe = None
            self.last_live = now
            res = fut.result()
            if res is not None and res.current_state.label == "active":
                return
            why = f"its state is {res.current_state.label if res is not None else 'unknown'}, not active"
        elif now - sent > timeout:
            self.live_probe = None
            fut.cancel()
            why = f"no answer to get_state for {now - sent:.1f} s wall (t = {self.t_ns * 1e-9:.1f} s)"
        else:
            return
        self._controller_lost(node, why)
        # the new commander answers the tick in progress: re-send its set point after the switch
        if self.sp_sent:
            self._sync(then=self._send_setpoint)

    def _probe_lost(self) -> None:
        """A lost controller that answers its get_state service again is available again."""
        if not self.managed:
            return
        for node in CONTROLLERS:
            pending = self.lost_probes.get(node)
            if pending is not None and not pending.done():
                continue     # (a dead node never answers: one request at a time)
            if self.mm.lost[node] and self.cli_get[node].service_is_ready():
                fut = self.cli_get[node].call_async(GetState.Request())
                fut.add_done_callback(lambda f, n=node: self._probe_done(n, f))
                self.lost_probes[node] = fut

    def _probe_done(self, node: str, fut) -> None:
        res = fut.result()
        if res is not None and self.mm.lost[node]:
            self.mm.set_lost(node, False)
            if self.active == node:
                self.active = None if res.current_state.label != "active" else node
            self.get_logger().warning(f"{node} answers again (state {res.current_state.label}); "
                                      "available on request")
            self.next_diag_ns = 0

    # ---- inputs ---------------------------------------------------------------------------------
    def _on_act(self, msg) -> None:
        v = topics.joint_value(msg, topics.VALVE_JOINT)
        t_ns = topics.stamp_to_ns(msg.header.stamp)
        if self.ops:
            vals = {k: x for k, j in (("valve_applied", topics.VALVE_JOINT), ("heater", topics.HEATER_JOINT),
                                      ("pump", "pump")) if (x := topics.joint_value(msg, j)) is not None}
            self._plan_input("actuators", t_ns, vals)
        if v is None or not math.isfinite(v):
            return
        resent = self.act is not None and t_ns == self.act[0]
        self.act = (t_ns, v)
        if not resent:
            self.recent_applied.append((t_ns, v))
            while self.recent_applied and self.recent_applied[0][0] <= t_ns - topics.seconds_to_ns(
                    self.p("hold_average_s")):
                self.recent_applied.pop(0)
        if resent and self.manual_answer is not None and self.manual_answer[0] == t_ns:
            self._publish_cmd(*self.manual_answer)    # a re-sent tick: the same answer again
            return
        self._answer_manual()

    def _answer_manual(self) -> None:
        """MANUAL / HOLD: answer tick t_k once the switch is done and its readback is in."""
        if not (self.managed and self.active == SUPERVISOR and self.switch is None and self.sp_sent):
            return
        if self.act is None or self.act[0] != self.t_ns:
            return
        if self.manual_answer is not None and self.manual_answer[0] == self.t_ns:
            return
        if self.eff_mode in SUPERVISOR_MODES:
            # standby / recovery / start-up: the planner's valve of this tick
            cmd = self.plan_cmd[1] if self.plan_cmd is not None and self.plan_cmd[0] == self.t_ns else self.act[1]
            self.manual_answer = (self.t_ns, cmd)
            self._publish_cmd(self.t_ns, cmd)
            return
        if self.manual_fresh:
            target = self.manual_target if self.mm.mode == MANUAL else None
            if target is None:
                vals = [v for _t, v in self.recent_applied] or [self.act[1]]
                target = sum(vals) / len(vals)
            self.manual.start(self.act[1], target)
            self.manual_target = None
            self.manual_fresh = False
            self.get_logger().info(f"t = {self.t_ns * 1e-9:.1f} s: {self.mm.mode} from the applied valve "
                                   f"{self.act[1]:.5f}, target {self.manual.target:.5f}")
            # the target on /diagnostics now, not at the next tick (the readback may come after
            # this tick's status went out; a paused plant has no next tick)
            self._status()
        cmd = self.manual.tick()
        self.manual_answer = (self.t_ns, cmd)
        self._publish_cmd(self.t_ns, cmd)

    def _publish_cmd(self, t_ns: int, cmd: float) -> None:
        self.publish(self.pub_cmd, topics.joint_state(t_ns, [topics.VALVE_JOINT], [cmd], frame_id=SUPERVISOR))

    def _on_diag(self, msg) -> None:
        for st in msg.status:
            if st.name == f"rfgun/{MPC}":
                t_ns = topics.stamp_to_ns(msg.header.stamp)
                if _level(st.level) == _level(ERROR):
                    gap = t_ns - self.fail_last_ns
                    self.mm.fail_run = self.mm.fail_run + 1 if 0 < gap <= max(int(1.5 * self.period_ns), 1) else 1
                    self.fail_last_ns = t_ns
                else:
                    self.mm.fail_run = 0
            elif st.name == f"rfgun/{MPC}/model":
                self.residual_on = _level(st.level) != _level(OK)

    # ---- operating modes (issue #11) ----------------------------------------------------------
    PLAN_KEYS = frozenset((*topics.PLANNER_SENSORS, "actuators", "llrf", "rf_state"))

    def _init_operating_modes(self) -> None:
        """The planner and its inputs (only in a managing supervisor with ``operating_modes``)."""
        self.eff_mode = self.mm.mode      # the mode in effect (operator's, or STANDBY/RECOVERY/STARTUP)
        self.planner = None
        self.plan_cmd: tuple[int, float, float] | None = None   # (t_ns, valve, heater) of the last step
        self.plan_wait: tuple[int, float] | None = None         # (t_ns, wall deadline): waiting for inputs
        self.plan_data: dict[int, dict] = {}
        self.planner_fresh = True         # reset the planner at its next step (start; after MANUAL/HOLD)
        self.plan_p_for = math.nan        # W: the LLRF's forward power of the last planned tick
        self.heater_fresh = True
        self.manual_heater_target: float | None = None
        self.heater_sent: tuple[int, float] | None = None      # (t_ns, heater) answered
        self.transitions: list[list] = []  # [t_s, from, to, why]
        self._seen_transitions = 0
        self.plan_dropouts = 0
        self.plan_step_max_s = 0.0
        self.llrf_lost = False            # the LLRF's report did not come: planned as RF off
        self.llrf_reported = False        # an RF state report has come (the "gone" shortcut is valid)
        self.llrf_lost_ticks = 0
        self.last_rf = (math.nan, math.nan)   # (code, field fraction) of the LLRF's last RF state report
        self.rf_state_inferred = 0        # ticks planned without their RF state report (forward power in)
        if not self.managed:
            return
        q = topics.topic_qos
        # (subscribed whenever the controllers are managed: the documented graph; used with operating_modes)
        self.pub_heater = self.create_publisher(JointState, topics.HEATER_COMMAND, q(topics.HEATER_COMMAND))
        for s in topics.PLANNER_SENSORS:
            self.create_subscription(Temperature, topics.SENSOR_TOPICS[s],
                                     lambda m, s=s: self._plan_input(s, topics.stamp_to_ns(m.header.stamp),
                                                                     {s: m.temperature}),
                                     q(topics.SENSOR_TOPICS[s]))
        self.create_subscription(JointState, topics.FORWARD_POWER, self._on_llrf, q(topics.FORWARD_POWER))
        self.create_subscription(JointState, topics.LLRF_RF_STATE, self._on_rf_state, q(topics.LLRF_RF_STATE))
        if not self.ops:
            return
        from rfgun_ros.model.parameters import load_plant_params
        from rfgun_ros.model.rf_state import load_rf_params
        from rfgun_ros.supervision.operating import planner_for_plant
        if self.p("model_params_file"):
            params = load_plant_params(self.p("model_params_file"))
        elif self.scenario is not None:
            params = self.scenario.model_params()
        else:
            params = load_nominal()
        if self.scenario is not None:
            self.planner = make_planner(self.scenario, params, run_mpc=False)
        else:   # a plant without a scenario: the same planner from the node's parameters
            self.planner = planner_for_plant(params, ramp_s=load_rf_params().ramp_s,
                                             sensor_noise_std_K=self.p("t_g_noise_std_K"), run_mpc=False)

    def _on_llrf(self, msg) -> None:
        v = topics.joint_value(msg, topics.CAVITY_POWER_JOINT)
        p = topics.joint_value(msg, topics.FORWARD_POWER_JOINT)
        nan = math.nan
        self._plan_input("llrf", topics.stamp_to_ns(msg.header.stamp),
                         {"p_cav": v if v is not None and math.isfinite(v) and v >= 0 else nan,
                          "p_for": p if p is not None else nan})

    def _on_rf_state(self, msg) -> None:
        code = topics.joint_value(msg, topics.RF_STATE_CODE_JOINT)
        f = topics.joint_value(msg, topics.FIELD_FRACTION_JOINT)
        self._plan_input("rf_state", topics.stamp_to_ns(msg.header.stamp),
                         {"rf_code": math.nan if code is None else code, "field": math.nan if f is None else f})

    def _plan_input(self, key: str, t_ns: int, values: dict) -> None:
        """One input of tick ``t_ns`` (it may come before /clock t_k has been handled)."""
        if not self.ops or t_ns < self.t_ns:
            return
        if t_ns not in self.plan_data and len(self.plan_data) > 4:
            for k in [k for k in self.plan_data if k < self.t_ns]:    # (MANUAL/HOLD: not planned)
                del self.plan_data[k]
        d = self.plan_data.setdefault(t_ns, {"_keys": set()})
        if key in d["_keys"]:
            return           # a re-sent tick: the first one counts
        if key == "rf_state":
            self.llrf_reported = True
            self.last_rf = (values["rf_code"], values["field"])
        if key == "rf_state" and self.llrf_lost:
            self.llrf_lost = False
            self.get_logger().warning(f"t = {t_ns * 1e-9:.1f} s: the LLRF reports again")
        d.update(values)
        d["_keys"].add(key)
        if self.plan_wait is not None and self.plan_wait[0] == t_ns:
            self._try_plan()

    def _plan_tick(self) -> None:
        """AUTO/BACKUP: answer /clock t_k once the planner has decided the tick."""
        for k in [k for k in self.plan_data if k < self.t_ns]:
            del self.plan_data[k]
        self.plan_wait = (self.t_ns, time.monotonic() + self.p("planner_wait_s"))
        self._try_plan()

    def _try_plan(self, force: bool = False) -> None:
        from rfgun_ros.loop import Measurement
        if self.plan_wait is None:
            return
        t_ns = self.plan_wait[0]
        d = self.plan_data.get(t_ns, {"_keys": set()})
        missing = self.PLAN_KEYS - d["_keys"]
        llrf_keys = {"llrf", "rf_state"}
        if missing and missing <= llrf_keys and self.llrf_lost:
            missing = set()              # the LLRF is lost: not waited for; RF off (as in the plant)
        if missing and not force:
            return
        if missing == {"rf_state"} and not self.llrf_lost and math.isfinite(d.get("p_for", math.nan)):
            # the LLRF's forward power of the tick is in (the plant applies it) but its RF state
            # report is not (lost in flight: the LLRF killed between its two messages): planned
            # with the RF state of its last report while it drives power, else as off
            code, field = self.last_rf if d["p_for"] > 0 and self.last_rf[0] in (1, 3) else \
                ((1.0, 1.0) if d["p_for"] > 0 else (0.0, 0.0))
            d.update({"rf_code": code, "field": field})
            d["_keys"].add("rf_state")
            self.rf_state_inferred += 1
            self.get_logger().warning(f"t = {t_ns * 1e-9:.1f} s: the LLRF's forward power came, its RF state "
                                      f"report not within planner_wait_s: planned with RF state code {code:g}, "
                                      f"field {field:g} ({self.rf_state_inferred} so far)")
            missing = set()
        if missing and missing <= llrf_keys and not self.llrf_lost:
            waited = time.monotonic() - (self.plan_wait[1] - self.p("planner_wait_s"))
            # "gone from the graph" only once it has reported: before its first report the
            # supervisor may simply not have discovered its publisher yet (start race on a loaded
            # host), so at start only llrf_lost_timeout_s declares it lost
            gone = self.llrf_reported and self.count_publishers(topics.LLRF_RF_STATE) == 0
            if gone or waited > self.p("llrf_lost_timeout_s"):
                self.llrf_lost = True
                self.get_logger().error(f"t = {t_ns * 1e-9:.1f} s: no LLRF report for {waited:.1f} s wall: LLRF "
                                        "lost, planned as RF off (the plant applies no forward power)")
                self.next_diag_ns = 0
                missing = set()
            else:
                return                   # still waiting (the plant waits for the LLRF as well)
        self.plan_wait = None
        if missing:
            # a dropout: the last decision holds, the supervisor's commands are held (counted)
            self.plan_dropouts += 1
            if self.plan_dropouts == 1 or self.plan_dropouts % 100 == 0:
                self.get_logger().warning(f"t = {t_ns * 1e-9:.1f} s: no {', '.join(sorted(missing))} within "
                                          f"planner_wait_s; tick answered without a planner step "
                                          f"({self.plan_dropouts} so far)")
            if self.plan_cmd is not None:
                self.plan_cmd = (t_ns, self.plan_cmd[1], self.plan_cmd[2])
        else:
            nan = math.nan
            if self.llrf_lost and "rf_state" not in d["_keys"]:
                self.llrf_lost_ticks += 1
                d = {**d, "p_for": 0.0, "p_cav": 0.0, "rf_code": nan, "field": nan}
            # p_for_W as loop.Measurement defines it, the average over [t_k-1, t_k): the LLRF's answer of
            # the tick before (this tick's answer on /rfgun/llrf/forward_power comes with this tick's
            # cavity power; the planner's T_g from the LLRF's powers pairs the last tick's of both)
            p_for_before = nan if self.planner_fresh else self.plan_p_for
            self.plan_p_for = d["p_for"]
            m = Measurement(t_s=t_ns * 1e-9, t_g=d["t_g"], t_1=d["t_1"], t_2=nan, t_3=d["t_3"], t_4=d["t_4"],
                            t_cw=d["t_cw"], setpoint=self.ramp.value, valve_applied=d.get("valve_applied", nan),
                            heater=d.get("heater", nan), pump=d.get("pump", nan), p_for_W=p_for_before,
                            t_g_true=nan, p_cav_W=d["p_cav"],
                            rf_state_code=int(d["rf_code"]) if math.isfinite(d["rf_code"]) else -1,
                            field_fraction=d["field"])
            pl = self.planner
            if self.planner_fresh:
                pl.reset(m.valve_applied, m.heater if math.isfinite(m.heater) else None)
                self._seen_transitions = 0
                self.planner_fresh = False
            rf = rf_status(d["rf_code"], d["field"])
            t0 = time.perf_counter()
            valve, heater = pl.update(m, rf)
            self.plan_step_max_s = max(self.plan_step_max_s, time.perf_counter() - t0)
            self.plan_cmd = (t_ns, valve, heater)
            for t_s, old, new in pl.transitions[self._seen_transitions:]:
                self._planner_transition(t_ns, t_s, old, new, m, rf)
            self._seen_transitions = len(pl.transitions)
        self.eff_mode = effective_mode(self.mm.mode, self.planner.mode)
        self._sync(then=self._send_setpoint)

    def _planner_transition(self, t_ns: int, t_s: float, old, new, m, rf) -> None:
        """One transition of the planner's mode: /rosout, /diagnostics (``rfgun/supervisor/transition``)."""
        dev_mK = (m.t_g - self.planner.t_res) * 1e3
        why = (f"RF {rf.state} (field {rf.field_fraction:.2f}), T_g - T_res = {dev_mK:+.1f} mK"
               + (f", phase {self.planner.info.phase}" if self.planner.info.phase else ""))
        eff_old = effective_mode(self.mm.mode, old) if old else "start"
        eff_new = effective_mode(self.mm.mode, new)
        text = f"t = {t_s:.1f} s: operating mode {eff_old} -> {eff_new} ({old or 'start'} -> {new}): {why}"
        if new in (OPERATION_MODE, ):
            self.get_logger().info(text)
        else:
            self.get_logger().warning(text)
        self.transitions.append([t_s, eff_old, eff_new, why])
        self.publish_diagnostics(t_ns, OK if new == OPERATION_MODE else WARN, text,
                                 {"from": eff_old, "to": eff_new, "planner_from": old or "", "planner_to": new,
                                  "reason": why, "t_s": f"{t_s:.1f}"}, part="transition")
        self.next_diag_ns = 0

    def _want(self) -> str:
        """The commander of the mode in effect."""
        return SUPERVISOR if self.eff_mode in SUPERVISOR_MODES else self.mm.commander

    def _scenario_heater(self) -> float:
        if self.scenario is not None:
            return float(self.scenario.inputs_at(max(self.t_ns, 0) * 1e-9).heater_fraction)
        return float(load_nominal().heater_fraction)

    def _heater_answer(self) -> float:
        """The heater command of tick t_k (computed once per tick; a re-sent tick repeats it)."""
        if self.heater_sent is not None and self.heater_sent[0] == self.t_ns:
            return self.heater_sent[1]
        if self.mm.mode in (MANUAL, HOLD):
            if self.heater_fresh:
                start = self.heater_sent[1] if self.heater_sent is not None else self._scenario_heater()
                target = self.manual_heater_target if self.mm.mode == MANUAL else None
                self.manual_heater.start(start, target)
                self.heater_fresh, self.manual_heater_target = False, None
                self.get_logger().info(f"t = {self.t_ns * 1e-9:.1f} s: {self.mm.mode} heater from {start:.5f}, "
                                       f"target {self.manual_heater.target:.5f}")
            h = self.manual_heater.tick()
        elif self.plan_cmd is not None and self.plan_cmd[0] == self.t_ns:
            h = self.plan_cmd[2]
        elif self.heater_sent is not None:
            h = self.heater_sent[1]
        else:
            h = self._scenario_heater()
        self.heater_sent = (self.t_ns, float(h))
        return float(h)

    # ---- status ---------------------------------------------------------------------------------
    def _publish_mode(self) -> None:
        """The latched mode topic: the mode in effect, on every change."""
        mode = self.eff_mode if self.ops else self.mm.mode
        if mode != getattr(self, "_mode_sent", None):
            self._mode_sent = mode
            self.publish(self.pub_mode, String(data=mode))

    def _status(self) -> None:
        key = (self.mm.mode, self.eff_mode, self.active, self.ramp.target, self.mm.fallback_reason,
               self.manual.target if math.isfinite(self.manual.target) else None)
        if key == self._status_key and self.t_ns < self.next_diag_ns:
            return
        self._status_key = key
        self.next_diag_ns = self.t_ns + topics.seconds_to_ns(self.p("diagnostics_period_s"))
        level = (ERROR if self.mm.mode == HOLD else WARN) if self.mm.alarm else OK
        text = (f"fallback to {self.mm.mode}: {self.mm.fallback_reason}" if self.mm.alarm
                else f"{self.eff_mode}: {self.active or 'switching'} commands")
        manual = self.mm.mode in (MANUAL, HOLD) and not self.manual_fresh and math.isfinite(self.manual.target)
        self.publish_diagnostics(self.t_ns, level, text, {
            "mode": self.mm.mode, "active_controller": self.active or "",
            "manual_valve_target": f"{self.manual.target:.6f}" if manual else "",
            "setpoint_degC": f"{self.tick_sp:.6f}", "setpoint_target_degC": f"{self.ramp.target:.6f}",
            "fallback_reason": self.mm.fallback_reason,
            "lost": ",".join(c for c in CONTROLLERS if self.mm.lost[c]),
            "operating_mode": self.eff_mode, "planner_mode": self.planner.mode or "" if self.ops else "",
            "planner_phase": self.planner.info.phase if self.ops else "",
            "heater_command": f"{self.heater_sent[1]:.6f}" if self.heater_sent else "",
            "transitions": len(self.transitions), "llrf_lost": self.llrf_lost if self.ops else "",
            "heat_calibration_gain": f"{self.planner.heat_cal.gain:+.5f}" if self.ops else ""})

    def shutdown_hook(self) -> None:
        self.write_stats(self.p("stats_file"), {
            "mode": self.mm.mode, "active": self.active, "fallbacks": self.fallbacks, "switches": self.switches,
            "operating_mode": self.eff_mode, "transitions": self.transitions, "planner_dropouts": self.plan_dropouts,
            "llrf_lost_ticks": self.llrf_lost_ticks, "rf_state_inferred_ticks": self.rf_state_inferred,
            "planner_step_ms_max": self.plan_step_max_s * 1e3,
            # the gun's RF heat against the LLRF's cavity power, as the planner learned it (1; eq. (6))
            "heat_calibration_gain": self.planner.heat_cal.gain if self.planner is not None else None,
            "audit": [[r.t_s, r.requested_by, r.parameter, r.value, r.accepted, r.reason] for r in self.audit]})


def main(args=None) -> int:
    return run(Supervisor, args)


if __name__ == "__main__":
    raise SystemExit(main())
