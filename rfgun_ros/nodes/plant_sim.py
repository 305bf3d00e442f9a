"""plant_sim: the simulated RF gun and cooling circuit; clock master of the graph.

Each tick k: publish /clock t_k, the six sensors, true T_g and the applied actuators (all
stamped t_k; the set point is the supervisor's answer to /clock); then wait for the answers
stamped t_k (valve command, forward power) and integrate to t_k+1 (rfgun_ros.loop.PlantRunner). Lockstep mode waits as long as it
takes (warning and re-sending the tick after ``answer_timeout_s``, never skipping); real-time
mode ticks on the wall clock (period / rate_factor) and treats a missing answer as a missed
deadline: the last command is held and counted.

Faults (docs/faults.md): commands are checked before they are applied (non-finite: rejected, the
last valid command is held; outside [0, 1]: clamped; from any node but ``controller_node``:
ignored), each counted on /diagnostics; a publisher on the valve topic other than the controller
is reported as an intruder. A controller or LLRF emulator that stops answering (process gone from
the graph after ``answer_timeout_s``, or silent for ``lost_timeout_s``) is *lost*: lockstep then
advances without it at ``lost_tick_period_s`` wall s per tick, holding the last valid command --
and after ``command_hold_s`` of plant time without a valid valve command the valve goes to
``safe_valve``. A lost LLRF means RF off (its interlock removes the drive; issue #11): the plant
applies no forward power, not the last one, and says so on /diagnostics. When it answers again it
is back and lockstep waits for it as before (a restarted LLRF comes back through its own state
machine: ``initial_rf_state`` tripped, then restart delay and field ramp). The heater
(``heater_commander``, /rfgun/heater/command) is checked like the valve; without a heater
commander the scenario's heater is applied, as before. ``sensor_faults`` injects sensor faults into
the published readings (tests, drills).
"""
from __future__ import annotations

import math
import time
from pathlib import Path

from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState, Temperature
from std_srvs.srv import Trigger

from rfgun_ros import topics
from rfgun_ros.errors import ConfigError, ModelError
from rfgun_ros.loop import DEFAULT_MAX_HEATER_STEP, DEFAULT_MAX_VALVE_STEP, PlantRunner
from rfgun_ros.model.parameters import load_plant_params
from rfgun_ros.model.simulate import DEFAULT_STEP_S
from rfgun_ros.nodes.common import (ERROR, OK, WARN, Param, ParamNode, nonneg, one_of, parse_window, parsed_by,
                                   positive, run)
from rfgun_ros.scenario import load_scenario
from rfgun_ros.supervision.lockstep import HEATER, POWER, SETPOINT, VALVE, PlantValveHold, TickAnswers

SENSOR_FAULT_KINDS = ("nan", "inf", "range", "frozen", "dropout")
OUT_OF_RANGE_DEGC = 500.0   # the reading a "range" fault publishes (beyond any physical gun temperature)


def parse_sensor_faults(text: str) -> list[tuple[str, str, float, float]]:
    """``"t_g:dropout:100:130; t_1:nan:50:60"`` -> [(sensor, kind, start_s, end_s)], active for
    start_s <= t < end_s (plant s). Raises ConfigError naming the entry."""
    out = []
    for item in (x.strip() for x in text.split(";")):
        if not item:
            continue
        parts = [x.strip() for x in item.split(":")]
        if len(parts) != 4:
            raise ConfigError(f"sensor_faults entry {item!r}: expected sensor:kind:start_s:end_s")
        sensor, kind, a, b = parts
        if sensor not in topics.SENSOR_NAMES:
            raise ConfigError(f"sensor_faults entry {item!r}: sensor {sensor!r} not in {list(topics.SENSOR_NAMES)}")
        if kind not in SENSOR_FAULT_KINDS:
            raise ConfigError(f"sensor_faults entry {item!r}: kind {kind!r} not in {list(SENSOR_FAULT_KINDS)}")
        t0, t1 = parse_window(item, "sensor_faults", a, b)
        out.append((sensor, kind, t0, t1))
    return out


def parse_valve_faults(text: str) -> list[tuple[float, float, bool]]:
    """``"stuck:100:130; stuck_hidden:500:510"`` -> [(start_s, end_s, hidden)]: the valve does not
    move (keeps the position it had at start_s) for start_s <= t < end_s. ``stuck``: the readback
    reports the stuck position; ``stuck_hidden``: the readback reports the command as if the valve
    followed (a position sensor on the drive side), so only the model residual shows the fault.
    Raises ConfigError naming the entry."""
    out = []
    for item in (x.strip() for x in text.split(";")):
        if not item:
            continue
        parts = [x.strip() for x in item.split(":")]
        if len(parts) != 3 or parts[0] not in ("stuck", "stuck_hidden"):
            raise ConfigError(f"valve_faults entry {item!r}: expected stuck:start_s:end_s or "
                              "stuck_hidden:start_s:end_s")
        t0, t1 = parse_window(item, "valve_faults", parts[1], parts[2])
        out.append((t0, t1, parts[0] == "stuck_hidden"))
    return out



def _safe_valve(v) -> str | None:
    ok = isinstance(v, (int, float)) and math.isfinite(v) and (v == -1 or 0.0 <= v <= 1.0)
    return None if ok else "expected a valve fraction in [0, 1], or -1 for the trim valve"


def parse_sensor_every(text: str) -> dict[str, int]:
    """``"t_1:2; t_cw:5"`` -> {sensor: n >= 1}; ConfigError naming the entry."""
    out = {}
    for item in (x.strip() for x in text.split(";")):
        if not item:
            continue
        parts = [x.strip() for x in item.split(":")]
        if len(parts) != 2 or parts[0] not in topics.SENSOR_NAMES or not parts[1].isdigit() or int(parts[1]) < 1:
            raise ConfigError(f"sensor_every_ticks entry {item!r}: expected sensor:n with sensor in "
                              f"{list(topics.SENSOR_NAMES)} and an integer n >= 1 (ticks)")
        out[parts[0]] = int(parts[1])
    return out


UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"  # rmw's name for a participant whose node info has not arrived


class PlantSim(ParamNode):
    PARAMS = {
        "scenario": Param("default", "scenario name (config/scenarios) or YAML path", read_only=True),
        "plant_params_file": Param("", "plant parameter YAML of the controller's model ('' = scenario's); "
                                   "the true plant applies the scenario's mismatch to it", read_only=True),
        "mode": Param("lockstep", "lockstep (as fast as the graph) or realtime (wall clock)",
                      one_of("lockstep", "realtime"), read_only=True),
        "rate_factor": Param(1.0, "real-time mode: plant seconds per wall second (1 = real time)", positive),
        "integration_step_s": Param(DEFAULT_STEP_S, "RK4 step in s (divides the control period)", positive,
                                    read_only=True),
        "require_controller": Param(True, "wait for (lockstep) or expect (realtime) a valve command each tick"),
        "require_llrf": Param(True, "take P_for from llrf_emulator; false: the scenario's nominal power"),
        "require_supervisor": Param(True, "wait for the supervisor's set point of each tick (the detuning "
                                    "reference T_g,SP of eq. 18 over [t_k, t_k+1)); false: the scenario's"),
        "command_timing": Param("tied", "tied: a valve command counts for the tick whose stamp it carries "
                                "(lockstep protocol); latest (real-time mode, sampled controllers): the latest "
                                "valid command is applied at each tick (zero-order hold), a tick without a new "
                                "one is a missed period (counted)", one_of("tied", "latest"), read_only=True),
        "answer_timeout_s": Param(5.0, "lockstep (and tick 0 of real time, the warm-up): wall s without an answer "
                                  "before a warning and a re-send",
                                  positive),
        "autostart": Param(True, "start when the answering nodes are present; false: wait for ~/start"),
        "pause_at_s": Param(-1.0, "lockstep: the run pauses before its first tick at or after this plant time, s "
                            "(every answer of the tick before is in), until ~/start is called again: a drill "
                            "acts on a frozen graph (kill a node, make a request) at a known tick; set it again "
                            "while paused for the next pause; -1 = never",
                            lambda v: None if isinstance(v, float) and (v == -1.0 or v > 0.0)
                            else "expected -1 (never) or a plant time > 0 s"),
        "diagnostics_period_s": Param(10.0, "plant s between diagnostics messages", positive),
        "seed": Param(-1, "sensor-noise seed (-1 = the scenario's)"),
        "stats_file": Param("", "write publish counts and run figures here (JSON) at exit"),
        "tick_times_in_stats": Param(False, "write the wall time of every tick's first publication (ROS system "
                                     "clock, ns since the epoch) to the stats file: which ticks were published "
                                     "while a link was cut (multi-host tests); about 20 bytes per tick"),
        "linger_s": Param(1.0, "wall s to keep publishers alive after the last tick", nonneg),
        "controller_node": Param("", "name of the only node whose valve commands are applied, or a comma-separated "
                                 "list of commanders of which one is active at a time (the supervised graph: "
                                 "pid_controller,mpc_controller,supervisor); '' = the single "
                                 "publisher on the valve topic when the plant starts)", read_only=True),
        "hold_average_s": Param(10.0, "plant s: the held command is the mean of the valid commands applied "
                                "over this window before the loss (0 = the last command as it was)", nonneg),
        "command_hold_s": Param(30.0, "plant s the last valid valve command is held without a new one, "
                                "then the valve goes to safe_valve", nonneg),
        "safe_valve": Param(-1.0, "valve fraction applied after command_hold_s without a valid command "
                            "(-1 = the scenario's trim valve)", _safe_valve),
        "lost_timeout_s": Param(30.0, "lockstep: wall s without an answer after which an answering node still "
                                "in the graph is treated as lost", positive),
        "lost_tick_period_s": Param(0.05, "lockstep: wall s per tick while an answering node is lost", positive),
        "sensor_faults": Param("", "injected sensor faults 'sensor:kind:start_s:end_s;...', kind in "
                               + "|".join(SENSOR_FAULT_KINDS) + " (plant s; tests and drills)",
                               parsed_by(parse_sensor_faults, "sensor:kind:start_s:end_s[;...]"),
                               read_only=True),
        "heater_commander": Param("", "node whose heater commands (/rfgun/heater/command, frame_id) are applied; "
                                  "lockstep then waits for its heater answer of each tick like the set point "
                                  "(rfgun sim: supervisor). '' = no heater commands: the scenario's heater, as "
                                  "before issue #11", read_only=True),
        "max_heater_step": Param(DEFAULT_MAX_HEATER_STEP, "largest change of the applied heater per tick, "
                                 "fraction of full power (0 = none): one garbage command moves it by at most "
                                 "600 W (rfgun_ros.loop.DEFAULT_MAX_HEATER_STEP)", nonneg, read_only=True),
        "max_valve_step": Param(DEFAULT_MAX_VALVE_STEP, "largest change of the applied valve per tick, fraction of "
                                "the stroke (the drive's slew limit; 0 = none): one tick of a garbage command "
                                "of 1.0 would collapse the gun (docs/faults.md)", nonneg, read_only=True),
        "recorder_window_ticks": Param(0, "lockstep flow control: tick k is published only once the recorder "
                                       "reports (on /rfgun/recorder/progress) that it has written /clock of tick "
                                       "k - this; 0 = off (rfgun sim: 100; docs/faults.md, recorder losses)",
                                       lambda v: None if isinstance(v, int) and v >= 0 else
                                       "expected an integer >= 0 (ticks)", read_only=True),
        "sensor_jitter_s": Param(0.0, "real-time mode: each sensor reading is published after a random delay "
                                 "uniform in [0, this] plant s (seeded; tests of sampled timing, as readings "
                                 "arrive through a real control system)", nonneg, read_only=True),
        "clock_substeps": Param(1, "real-time mode: /clock is published this many times per control period "
                                "(t_k + i Ts / n; 1 = at the ticks only): a sampled controller's timer then "
                                "fires between the ticks, at its sample phase (msg_conventions.md, timing modes)",
                                lambda v: None if isinstance(v, int) and not isinstance(v, bool) and v >= 1 else
                                "expected an integer >= 1 (clock messages per control period)", read_only=True),
        "sensor_every_ticks": Param("", "real-time mode: sensors published only every n-th tick, "
                                    "'sensor:n;...' (e.g. 't_1:2;t_cw:5': a sensor at a different rate)",
                                    parsed_by(lambda t: parse_sensor_every(t), "sensor:n[;...]"), read_only=True),
        "valve_faults": Param("", "injected valve faults 'stuck:start_s:end_s;...' (stuck_hidden: the readback "
                              "shows the command): the valve keeps its position "
                              "(plant s; tests and drills)",
                              parsed_by(parse_valve_faults, "stuck|stuck_hidden:start_s:end_s[;...]"), read_only=True),
    }

    def __init__(self):
        super().__init__("plant_sim")
        sc = load_scenario(self.p("scenario"))
        if self.p("plant_params_file"):
            load_plant_params(self.p("plant_params_file"))  # validate: ConfigError names the key
            sc.plant_params_file = Path(self.p("plant_params_file"))
        seed = self.p("seed")
        self.runner = PlantRunner(sc, step_s=self.p("integration_step_s"), seed=None if seed < 0 else seed,
                                  max_valve_step=self.p("max_valve_step"), max_heater_step=self.p("max_heater_step"))
        self.scenario = sc
        self.period_ns = topics.seconds_to_ns(sc.control_period_s)
        q = topics.topic_qos
        self.pub_clock = self.create_publisher(Clock, topics.CLOCK, q(topics.CLOCK))
        self.pub_sensor = {s: self.create_publisher(Temperature, t, q(t)) for s, t in topics.SENSOR_TOPICS.items()}
        # the set point is the supervisor's answer to /clock (the plant has no opinion about it);
        # it is the detuning reference T_g,SP of eq. (18), so lockstep waits for it
        self.create_subscription(Temperature, topics.SETPOINT, self._on_sp, q(topics.SETPOINT))
        self.heard_sp = math.nan
        self.early_sp: dict[int, Temperature] = {}   # set points of ticks not yet published (sent ahead)
        self.pub_truth = self.create_publisher(Temperature, topics.TRUTH_T_G, q(topics.TRUTH_T_G))
        self.pub_act = self.create_publisher(JointState, topics.ACTUATORS, q(topics.ACTUATORS))
        self.create_subscription(JointState, topics.VALVE_COMMAND, self._on_valve, q(topics.VALVE_COMMAND))
        # the heater as an actuator (issue #11): applied only from heater_commander
        self.heater_commander = self.p("heater_commander")
        self.create_subscription(JointState, topics.HEATER_COMMAND, self._on_heater, q(topics.HEATER_COMMAND))
        self.last_heater_cmd: float | None = None   # real time: the latest valid heater command (held)
        self.create_subscription(JointState, topics.FORWARD_POWER, self._on_pfor, q(topics.FORWARD_POWER))
        self.create_service(Trigger, "~/start", self._on_start)
        # lockstep flow control with the recorder (the recorder is part of the tick, in a window)
        self.window = self.p("recorder_window_ticks") if self.p("mode") == "lockstep" else 0
        self.recorded_tick = -1          # the last tick whose /clock the recorder has written
        self.window_wait_since = None    # wall s since the next tick waits for the recorder
        self.flow = {"recorder_waits": 0, "recorder_wait_s": 0.0}
        self.create_subscription(Clock, topics.RECORDER_PROGRESS, self._on_progress, q(topics.RECORDER_PROGRESS))
        self.variance = sc.sensor_noise_std_K ** 2
        self.started = False
        self.start_requested = False
        err = self._pause_error(self.p("pause_at_s"))
        if err:
            raise ConfigError(err)
        self.paused = False
        self.pause_at_s = self.p("pause_at_s")   # (read once per change, not per tick)
        self.pause_consumed = -1.0      # the pause_at_s value the run has paused at
        self.current = None           # Measurement of the tick being answered
        self.ans = TickAnswers((VALVE, POWER, SETPOINT, HEATER))   # the answers of that tick, tied by stamp
        self.last_valve = self.runner.valve_applied
        self.last_pfor = self.runner.p_for_W
        self.wait_since = 0.0
        self.missed = {"valve_command": 0, "forward_power": 0}   # (+ heater_command when missed)
        self.resent = 0
        self.missed_ticks: list = []
        # ---- fault handling state (docs/faults.md) ----
        self.trim_valve = self.runner.valve_applied
        self.faults = parse_sensor_faults(self.p("sensor_faults"))
        self.valve_faults = parse_valve_faults(self.p("valve_faults"))
        self.stuck_at: float | None = None
        self.reported_valve: float | None = None   # stuck_hidden: the readback shown instead
        self.frozen_value: dict[str, float] = {}
        self.lost = self.ans.lost
        self.valve_hold = PlantValveHold(self.trim_valve, sc.control_period_s, self.p("hold_average_s"),
                                         self.p("command_hold_s"), self.p("safe_valve"))
        self.last_supervise = 0.0
        self.controller = self.p("controller_node")
        self.commanders = {n.strip() for n in self.controller.split(",") if n.strip()}
        self.latest_mode = self.p("command_timing") == "latest"
        if self.latest_mode and self.p("mode") != "realtime":
            raise ConfigError("parameter plant_sim.command_timing = 'latest' needs mode = 'realtime' (lockstep "
                              "waits for the answers tied to each tick)")
        self.latest_cmd: float | None = None   # latest mode: the last valid command (zero-order hold)
        self.period_cmds: list[tuple[int, float]] = []   # latest mode: (offset from t_k ns, value) of this period
        self.substeps = self.p("clock_substeps")
        self.due_readings: list = []           # jitter on the clock grid: (due offset ns, publisher, msg)
        self.substep = 0
        if self.substeps > 1 and self.p("mode") != "realtime":
            raise ConfigError("parameter plant_sim.clock_substeps > 1 needs mode = 'realtime' (lockstep publishes "
                              "/clock once per tick)")
        self.timing = {"commands": 0, "late_valve_command": 0, "split_periods": 0,   # latest mode (stats)
                       "revised_periods": 0}
        self.jitter_s = self.p("sensor_jitter_s")
        self.every = parse_sensor_every(self.p("sensor_every_ticks"))
        if (self.jitter_s > 0 or self.every) and self.p("mode") != "realtime":
            raise ConfigError("parameters plant_sim.sensor_jitter_s / sensor_every_ticks need mode = 'realtime'")
        import numpy as np
        self.jitter_rng = np.random.default_rng(sc.seed + 1)   # (its own stream: the sensor noise is unchanged)
        self.counts = {"rejected_valve_command": 0, "clamped_valve_command": 0, "rate_limited_valve_command": 0,
                       "foreign_valve_command": 0,
                       "rejected_forward_power": 0, "lost_events": 0, "safe_valve_ticks": 0, "held_ticks": 0,
                       "held_forward_power_ticks": 0, "rejected_setpoint": 0, "held_setpoint_ticks": 0,
                       "llrf_lost_rf_off_ticks": 0, "rejected_heater_command": 0, "clamped_heater_command": 0,
                       "foreign_heater_command": 0, "rate_limited_heater_command": 0, "held_heater_ticks": 0}
        self.intruders: set[str] = set()
        self.events: list = []            # [tick, event, detail], first 200 (stats file)
        self.tick_published = 0.0
        self.llrf_lost_wall = -math.inf   # wall time the LLRF was last declared lost
        self.tick_times_ns: list[int] | None = [] if self.p("tick_times_in_stats") else None
        self.next_graph_check = 0.0
        self.next_diag_ns = 0
        self.t_wall0 = 0.0
        self.done_since = None
        self.create_timer(0.05, self._supervise)
        self.rt_timer = None
        self.get_logger().info(
            f"scenario '{sc.name}': {sc.duration_s:.0f} s, {sc.n_ticks} ticks, mode {self.p('mode')}, "
            f"LLRF {'topic' if self.p('require_llrf') else 'scenario power'}, trim valve {self.last_valve:.4f}")

    def _pause_error(self, pause_s: float) -> str | None:
        if pause_s > 0 and self.p("mode") != "lockstep":
            return (f"parameter plant_sim.pause_at_s = {pause_s!r} s needs mode = 'lockstep' (a real-time plant "
                    "follows the wall clock)")
        return None

    def validate_request(self, params) -> str | None:
        for prm in params:
            if prm.name == "pause_at_s":
                return self._pause_error(prm.value)
        return None

    def on_params_changed(self, names: list[str]) -> None:
        if "pause_at_s" in names:
            self.pause_at_s = self.p("pause_at_s")

    # ---- start -------------------------------------------------------------------------------
    def _on_start(self, request, response):
        response.success = True
        if self.paused:
            self.paused = False
            response.message = f"resumed at t = {self._t_ns() * 1e-9:g} s"
            self.get_logger().info(response.message)
            self._next_tick()
            return response
        self.start_requested = True
        response.message = "starting once every subscription in the graph is matched"
        return response

    def _matched(self) -> bool:
        """Every subscription the graph shows on our topics is matched to our publisher (DDS
        discovery finishes after the graph shows a node; messages before that would be lost)."""
        pubs = [self.pub_clock, self.pub_truth, self.pub_act, *self.pub_sensor.values()]
        return all(p.get_subscription_count() >= self.count_subscribers(p.topic_name) for p in pubs)

    def _valve_publishers(self) -> set[str]:
        return {i.node_name for i in self.get_publishers_info_by_topic(topics.VALVE_COMMAND)}

    def _ready(self) -> bool:
        if self.p("require_controller"):
            names = self._valve_publishers()
            if not self.controller:
                if len(names) != 1 or UNKNOWN_NODE in names:
                    # none yet, ambiguous, or DDS has not yet delivered the publisher's node name
                    # (the graph shows '_NODE_NAME_UNKNOWN_' for a moment): wait
                    return False
                self.controller = next(iter(names))
                self.commanders = {self.controller}
                self.get_logger().info(f"applying valve commands of node '{self.controller}' only")
            elif not self.commanders <= names:
                return False    # every commander's publisher is there before tick 0
        if self.p("require_llrf") and self.count_publishers(topics.FORWARD_POWER) < 1:
            return False
        if self.p("require_supervisor") and self.count_publishers(topics.SETPOINT) < 1:
            return False
        if self.heater_commander and not self._present(HEATER):
            return False
        return True

    def _start(self) -> None:
        self.started = True
        self.t_wall0 = time.monotonic()
        self.get_logger().info("start")
        self._publish_tick()   # real time: the wall clock starts once tick 0 is answered (warm-up)

    def _start_wall_clock(self) -> None:
        self.get_logger().info(f"tick 0 answered after {time.monotonic() - self.t_wall0:.2f} s wall: the wall "
                               f"clock runs ({self.p('rate_factor'):g} plant s per wall s)")
        period = self.scenario.control_period_s / self.p("rate_factor") / self.substeps
        self.rt_timer = self.create_timer(period, self._on_rt_substep if self.substeps > 1 else self._on_rt_tick)

    def _on_rt_substep(self) -> None:
        """clock_substeps > 1: /clock between the ticks (the tick itself at every n-th call)."""
        self.substep = (self.substep + 1) % self.substeps
        if self.substep == 0:
            self._publish_due(None)
            self._on_rt_tick()
        elif self.current is not None and not (self.done or self.runner.done):
            self._publish_due(self.substep * self.period_ns // self.substeps)
            clk = Clock()
            clk.clock = topics.ns_to_stamp(self._t_ns() + self.substep * self.period_ns // self.substeps)
            self.publish(self.pub_clock, clk)

    def _supervise(self) -> None:
        now = time.monotonic()
        stalled = now - self.last_supervise > 0.5
        self.last_supervise = now
        if not self.started:
            if (self.p("autostart") or self.start_requested) and self._ready() and self._matched():
                self._start()
            return
        if self.done:
            return
        if self.runner.done:
            if self.done_since is None:
                self.done_since = now
            elif now - self.done_since >= self.p("linger_s"):
                self.done = True
            return
        if now >= self.next_graph_check:
            self.next_graph_check = now + 1.0
            self._check_intruders()
        if self.window:
            self._check_recorder(now)
        if self.current is None:
            return
        if self.p("mode") != "lockstep":
            if self.rt_timer is None and not stalled:
                # real time before the wall clock runs: tick 0 waits for its answers as in lockstep
                # (the warm-up); one lost on the readers' side (the start race) is re-sent
                missing = [n for n in self._missing() if not (self.latest_mode and n == VALVE)]
                self._resend_if_waiting(missing, now)
            return
        if stalled:
            # this process itself did not run for a while (e.g. DDS blocked in a write to a killed
            # peer): let pending answers be processed before judging anyone lost
            return
        missing = self._missing()
        waited = now - self.tick_published
        # the supervisor's operating modes (and a feed-forward MPC) answer a tick only once they
        # have the LLRF's report of it: in a tick in which the LLRF was declared lost, the others'
        # lost_timeout_s counts from that moment (else all of them were declared lost together with
        # the LLRF, their answers planned for its loss came a moment too late and the tick held the
        # commands of the tick before)
        for name in sorted(missing, key=lambda n: n != POWER):      # (the LLRF first)
            if self.lost[name] or waited <= self.p("answer_timeout_s"):
                continue
            silent = waited
            if name != POWER and self.llrf_lost_wall >= self.tick_published:
                silent = now - self.llrf_lost_wall
            if not self._present(name) or silent > self.p("lost_timeout_s"):
                self._set_lost(name, True, f"no answer for {waited:.1f} s wall"
                               + ("" if self._present(name) else ", node gone from the graph"))
        missing = self._missing()
        if missing and all(self.lost[n] for n in missing):
            if waited >= self.p("lost_tick_period_s"):
                self._advance()
            return
        self._resend_if_waiting(missing, now)

    def _resend_if_waiting(self, missing: list[str], now: float) -> None:
        """Re-send the tick in progress when answers are missing for answer_timeout_s wall s."""
        if missing and now - self.wait_since > self.p("answer_timeout_s"):
            self.get_logger().warning(f"tick {self.runner.k} (t = {self.runner.t_s:.0f} s): still waiting for "
                                      f"{', '.join(missing)} after {now - self.wait_since:.1f} s; re-sending")
            self.resent += 1
            self._publish_measurements(self.current)
            self.wait_since = now

    # ---- faults ----------------------------------------------------------------------------------
    def _event(self, event: str, detail: str = "", tick: int | None = None) -> None:
        if len(self.events) < 200:
            self.events.append([self.runner.k if tick is None else tick, event, detail])

    def _present(self, name: str) -> bool:
        if name == "valve_command":
            return bool(self.commanders & self._valve_publishers())
        if name == HEATER:
            return self.heater_commander in {i.node_name for i in self.get_publishers_info_by_topic(
                topics.HEATER_COMMAND)}
        return self.count_publishers(topics.FORWARD_POWER if name == POWER else topics.SETPOINT) > 0

    def _set_lost(self, name: str, lost: bool, why: str) -> None:
        if not self.ans.set_lost(name, lost):
            return
        who = {VALVE: f"controller '{self.controller}'", POWER: "LLRF emulator", SETPOINT: "supervisor",
               HEATER: f"heater commander '{self.heater_commander}'"}[name]
        if lost:
            if name == POWER:
                self.llrf_lost_wall = time.monotonic()
            self.counts["lost_events"] += 1
            what = {VALVE: "holding the last valve command, then the safe valve",
                    POWER: "RF off (no forward power applied) until it answers again",
                    SETPOINT: "holding the last set point",
                    HEATER: "the heater goes back to the scenario's value (slew-limited)"}[name]
            self.get_logger().error(f"tick {self.runner.k}: {who} lost ({why}); {what}")
        else:
            self.get_logger().warning(f"tick {self.runner.k}: {who} answers again; lockstep waits for it")
        self._event(f"{name}_{'lost' if lost else 'back'}", why)
        self.next_diag_ns = 0     # report the change now

    def _check_intruders(self, claimed: str = "") -> None:
        """Publishers on the valve topic other than the controller (graph), and the frame_id a
        foreign command claims (``claimed``), are intruders: reported once each."""
        if not self.controller:
            return
        # (a just-discovered endpoint may not have its node name yet: judged at the next check)
        others = self._valve_publishers() - self.commanders - {UNKNOWN_NODE}
        if claimed:
            others.add(claimed)
        new = others - self.intruders
        if new:
            self.get_logger().error(f"intruder(s) publishing on {topics.VALVE_COMMAND}: {sorted(new)}; only "
                                    f"'{self.controller}' is applied")
            self.intruders |= new
            self._event("intruder", ",".join(sorted(new)))
            self.next_diag_ns = 0

    def _sensor_value(self, s: str, v: float, t_s: float) -> float | None:
        """The published reading of sensor ``s`` under the injected faults (None = dropped)."""
        for sensor, kind, t0, t1 in self.faults:
            if sensor != s or not t0 <= t_s < t1:
                continue
            if kind == "nan":
                return math.nan
            if kind == "inf":
                return math.inf
            if kind == "range":
                return OUT_OF_RANGE_DEGC
            if kind == "dropout":
                return None
            return self.frozen_value.setdefault((s, t0), v)   # frozen: the reading at the fault start
        return v

    # ---- the tick ------------------------------------------------------------------------------
    def _t_ns(self) -> int:
        return self.runner.k * self.period_ns

    def _publish_measurements(self, m) -> None:
        t_ns = self._t_ns()
        clk = Clock()
        clk.clock = topics.ns_to_stamp(t_ns)
        self.publish(self.pub_clock, clk)
        var = self.variance
        for s, v in zip(topics.SENSOR_NAMES, (m.t_g, m.t_1, m.t_2, m.t_3, m.t_4, m.t_cw)):
            v = self._sensor_value(s, v, m.t_s) if self.faults else v
            if v is None or (self.every and self.runner.k % self.every.get(s, 1)):
                continue
            msg = topics.temperature(t_ns, v, var, s)
            if self.jitter_s > 0 and self.substeps > 1:
                # on the plant's clock grid: published just before the first /clock at or after
                # t_k + jitter (plant s; deterministic in plant time, whatever the machine's load)
                due = topics.seconds_to_ns(float(self.jitter_rng.uniform(0.0, self.jitter_s)))
                self.due_readings.append((due, self.pub_sensor[s], msg))
            elif self.jitter_s > 0:
                delay = float(self.jitter_rng.uniform(0.0, self.jitter_s)) / self.p("rate_factor")
                self._later(delay, lambda p=self.pub_sensor[s], msg=msg: self.publish(p, msg))
            else:
                self.publish(self.pub_sensor[s], msg)
        self.publish(self.pub_truth, topics.temperature(t_ns, m.t_g_true, 0.0, "t_g_true"))
        shown = m.valve_applied if self.reported_valve is None else self.reported_valve
        self.publish(self.pub_act, topics.joint_state(t_ns, topics.ACTUATOR_JOINTS, (shown, m.heater, m.pump)))

    # ---- flow control with the recorder ------------------------------------------------------
    def _on_progress(self, msg: Clock) -> None:
        self.recorded_tick = max(self.recorded_tick, topics.stamp_to_ns(msg.clock) // self.period_ns)
        if self.window_wait_since is not None and self._recorder_caught_up():
            self.flow["recorder_wait_s"] += time.monotonic() - self.window_wait_since
            self.window_wait_since = None
            self._publish_tick()

    def _recorder_caught_up(self) -> bool:
        return self.runner.k - self.window <= self.recorded_tick

    def _next_tick(self) -> None:
        """Publish the next tick, or wait (``_on_progress``) until the recorder is within the window:
        no reader or writer history can then overflow, however slow the recorder is. At
        ``pause_at_s``: nothing until ~/start (``_on_start``)."""
        pause = self.pause_at_s
        if pause > 0 and pause != self.pause_consumed and self._t_ns() >= topics.seconds_to_ns(pause):
            if not self.paused:
                self.paused = True
                self.pause_consumed = pause     # (a value set while paused is the next pause)
                self.get_logger().info(f"paused before tick {self.runner.k} (t = {self._t_ns() * 1e-9:g} s): "
                                       "call ~/start to resume")
            return
        if not self.window or self._recorder_caught_up():
            self._publish_tick()
            return
        self.flow["recorder_waits"] += 1
        self.window_wait_since = time.monotonic()

    def _check_recorder(self, now: float) -> None:
        """While waiting for the recorder: a recorder gone from the graph ends the flow control
        (an ERROR; the run goes on unrecorded, the launcher reports the dead recorder)."""
        if self.window_wait_since is None or now - self.window_wait_since < self.p("answer_timeout_s"):
            return
        if self.count_publishers(topics.RECORDER_PROGRESS) > 0:
            if now - self.window_wait_since > self.p("lost_timeout_s"):
                self.get_logger().warning(f"tick {self.runner.k}: the recorder is "
                                          f"{self.runner.k - self.recorded_tick} ticks behind; still waiting")
                self.window_wait_since = now
            return
        self.get_logger().error(f"tick {self.runner.k}: the recorder is gone from the graph; flow control off, "
                                "the run goes on unrecorded")
        self._event("recorder_lost", f"recorded up to tick {self.recorded_tick}")
        self.window = 0
        self.window_wait_since = None
        self._publish_tick()

    def _later(self, delay_s: float, fn) -> None:
        """``fn()`` once, after ``delay_s`` wall s (injected sensor jitter)."""
        from rclpy.clock import Clock as RosClock
        from rclpy.clock import ClockType
        holder = {}

        def fire():
            self.destroy_timer(holder["t"])
            fn()
        holder["t"] = self.create_timer(max(delay_s, 1e-4), fire, clock=RosClock(clock_type=ClockType.STEADY_TIME))

    def _publish_tick(self) -> None:
        m = self.runner.measure()
        self.current = m
        self.ans.begin(self._t_ns())
        self.wait_since = self.tick_published = time.monotonic()
        if self.tick_times_ns is not None:
            self.tick_times_ns.append(self.get_clock().now().nanoseconds)
        self._publish_measurements(m)
        self._diagnostics()
        early = self.early_sp.pop(self.ans.t_ns, None) if self.early_sp else None
        if early is not None:
            self._on_sp(early)      # the set point of this tick came ahead of it (it advances if complete)
            return
        self._try_advance()

    def _missing(self) -> list[str]:
        names = [n for n, req in ((VALVE, self.p("require_controller")), (POWER, self.p("require_llrf")),
                                  (SETPOINT, self.p("require_supervisor")), (HEATER, bool(self.heater_commander)))
                 if req]
        return self.ans.missing(names)

    def _foreign(self, actuator: str, sender: str, allowed: str) -> None:
        """A command for ``actuator`` (valve, heater) from ``sender``, not the configured commander
        ``allowed``: counted, never applied; the first one is logged and an event."""
        key = f"foreign_{actuator}_command"
        self.counts[key] += 1
        if self.counts[key] == 1:
            self.get_logger().error(f"{actuator} command from '{sender}' ignored: only '{allowed}' is applied")
            self._event(key, sender)

    def _count_outcome(self, actuator: str, outcome: str, v) -> None:
        """Count and report a rejected (non-finite: held, the last valid command stays applied) or
        clamped (to [0, 1]) command for ``actuator``."""
        if outcome in ("rejected", "clamped"):
            self.counts[f"{outcome}_{actuator}_command"] += 1
            self._event(f"{outcome}_{actuator}_command", repr(v))

    def _on_valve(self, msg: JointState) -> None:
        if self.controller and msg.header.frame_id not in self.commanders:
            if msg.header.frame_id not in self.intruders:
                self._check_intruders(claimed=msg.header.frame_id)
            self._foreign("valve", msg.header.frame_id, self.controller)   # never applied
            return
        # an answer to another tick (late duplicate: tied by stamp), a malformed one or a repeated
        # answer to this tick (the first one counts) is ignored
        v = topics.joint_value(msg, topics.VALVE_JOINT)
        if self.latest_mode:
            # sampled controllers: the command's stamp is its own sample time; the latest one counts
            if v is None or self.ans.t_ns is None:
                return
            if self.ans.answered[VALVE] and v is not None:
                self.ans.answered[VALVE] = False      # a newer command for the same tick: it wins
            outcome = self.ans.offer(VALVE, self.ans.t_ns, v)
            if outcome in ("ok", "clamped"):
                self.latest_cmd = self.ans.value[VALVE]
                # zero-order hold from the command's stamp (its sample time on the node clock): it
                # applies from t_k + offset; stamped before t_k (late): from t_k, counted
                offset = topics.stamp_to_ns(msg.header.stamp) - self.ans.t_ns
                self.timing["commands"] += 1
                if offset < 0:
                    self.timing["late_valve_command"] += 1
                self.period_cmds.append((max(offset, 0), self.latest_cmd))
        else:
            outcome = self.ans.offer(VALVE, topics.stamp_to_ns(msg.header.stamp), v)
        if outcome == "ignored":
            return
        self._count_outcome("valve", outcome, v)
        self._set_lost("valve_command", False, "answer received")
        self._try_advance()

    def _on_sp(self, msg: Temperature) -> None:
        t_ns = topics.stamp_to_ns(msg.header.stamp)
        if (t_ns >= self._t_ns()) if self.ans.t_ns is None else (t_ns > self.ans.t_ns):
            # sent ahead (supervisor setpoint_ahead): kept for its tick (the first one counts)
            if len(self.early_sp) < 4:
                self.early_sp.setdefault(t_ns, msg)
            return
        outcome = self.ans.offer(SETPOINT, t_ns, msg.temperature)
        if outcome == "ignored":
            return
        if outcome == "rejected":
            self.counts["rejected_setpoint"] += 1     # non-finite: the last valid one is kept
            self._event("rejected_setpoint", repr(msg.temperature))
        else:
            self.heard_sp = msg.temperature
        self._set_lost(SETPOINT, False, "answer received")
        self._try_advance()

    def _on_heater(self, msg: JointState) -> None:
        """A heater command: like the valve's (tied by stamp, non-finite rejected, clamped to
        [0, 1]; the slew limit is the runner's), only from ``heater_commander``."""
        if msg.header.frame_id != self.heater_commander or not self.heater_commander:
            self._foreign("heater", msg.header.frame_id, self.heater_commander or "(no heater_commander)")
            return
        v = topics.joint_value(msg, topics.HEATER_JOINT)
        outcome = self.ans.offer(HEATER, topics.stamp_to_ns(msg.header.stamp), v)
        if outcome == "ignored":
            return
        self._count_outcome("heater", outcome, v)
        if outcome in ("ok", "clamped"):
            self.last_heater_cmd = self.ans.value[HEATER]
        self._set_lost(HEATER, False, "answer received")
        self._try_advance()

    def _on_pfor(self, msg: JointState) -> None:
        v = topics.joint_value(msg, topics.FORWARD_POWER_JOINT)
        outcome = self.ans.offer(POWER, topics.stamp_to_ns(msg.header.stamp), v)
        if outcome == "ignored":
            return
        if outcome == "rejected":
            self.counts["rejected_forward_power"] += 1   # held: the last valid power stays applied
            self._event("rejected_forward_power", repr(v))
        self._set_lost("forward_power", False, "answer received")
        self._try_advance()

    def _try_advance(self) -> None:
        missing = self._missing()
        if self.latest_mode and self.rt_timer is None:
            missing = [n for n in missing if n != VALVE]   # (sampled: the first command comes on the clock)
        if self.current is None or missing:
            return
        if self.p("mode") == "lockstep":
            self._advance()
        elif self.rt_timer is None:
            self._start_wall_clock()

    def _on_rt_tick(self) -> None:
        if self.current is None or self.done or self.runner.done:
            return
        for name in self._missing():
            self.missed[name] = self.missed.get(name, 0) + 1
            if len(self.missed_ticks) < 50:
                self.missed_ticks.append([name, self.runner.k])
        self._advance()

    def _advance(self) -> None:
        sc = self.scenario
        t_s = self.runner.t_s
        state = "ok"
        hold = self.valve_hold   # (the rule's parameters may be changed at run time)
        hold.hold_average_s, hold.command_hold_s = self.p("hold_average_s"), self.p("command_hold_s")
        hold.safe_valve = float(self.p("safe_valve"))
        if not self.p("require_controller"):
            valve = self.last_valve
        else:
            cmd = self.ans.value[VALVE]
            zoh = cmd is None and self.latest_mode and self.latest_cmd is not None \
                and t_s - hold.last_valid_cmd_t_s < self.p("command_hold_s")
            prev = hold.last_valid_cmd_t_s
            if zoh:
                # zero-order hold of the latest command (the missed period is counted at the tick);
                # after command_hold_s without a new one: the hold rules (mean, then safe valve)
                cmd = self.latest_cmd
            valve, state = hold.choose(t_s, cmd, self.last_valve)
            if zoh:
                hold.last_valid_cmd_t_s = prev      # (a repeat is not a new command)
            self.counts["held_ticks"], self.counts["safe_valve_ticks"] = hold.held_ticks, hold.safe_ticks
        if hold.transition(state):
            text = f"tick {self.runner.k}: valve {state}" + (f" at {valve:.5f}" if state != "ok" else "")
            if state == "safe":   # (rclpy: one severity per logging call site)
                self.get_logger().error(text)
            else:
                self.get_logger().warning(text)
            self._event(f"valve_{state}", f"{valve:.6f}")
            self.next_diag_ns = 0
        stuck = [hidden for t0, t1, hidden in self.valve_faults if t0 <= t_s < t1]
        self.reported_valve = None
        if stuck:
            if self.stuck_at is None:
                self.stuck_at = self.last_valve
                self._event("valve_stuck_hidden" if stuck[0] else "valve_stuck", f"{self.stuck_at:.6f}")
            if stuck[0]:
                self.reported_valve = valve   # the readback of the next tick shows the command
            valve = self.stuck_at     # injected fault: the actuator does not follow
        elif self.stuck_at is not None:
            self.stuck_at = None
            self._event("valve_free", "")
        if self.p("require_llrf"):
            if self.ans.value[POWER] is not None:
                pfor = self.ans.value[POWER]
            elif self.lost[POWER]:
                # the LLRF process is lost: its interlock has removed the drive -- RF off, not a held
                # forward power (PlantRunner.advance with None; issue #11)
                pfor = None
                self.counts["llrf_lost_rf_off_ticks"] += 1
            else:
                pfor = self.last_pfor       # rejected answer (or a real-time missed period): held
                self.counts["held_forward_power_ticks"] += 1
        else:
            pfor = sc.inputs_at(self.runner.t_s).forward_power_W
        if self.p("require_supervisor") and self.ans.value[SETPOINT] is None:
            self.counts["held_setpoint_ticks"] += 1     # lost or rejected: the last valid one
        heater = self._heater_command()
        self.last_valve = valve
        if pfor is not None:
            self.last_pfor = pfor
        self.current = None
        self.ans.end()
        limited = self.runner.rate_limited
        from_s, earlier = self._valve_from_s() if self.latest_mode and not stuck and state == "ok" \
            and self.ans.value[VALVE] is not None else (0.0, ())
        self.period_cmds = []
        h_limited = self.runner.heater_rate_limited
        try:
            # heater None: no heater commander, the scenario's heater (as before issue #11)
            self.runner.advance(valve, pfor, heater, valve_from_s=from_s, earlier=earlier)
        except ModelError as exc:
            self.get_logger().error(f"plant simulation failed: {exc}")
            self.exit_code = 1
            self.done = True
            return
        if self.runner.rate_limited != limited:
            self.counts["rate_limited_valve_command"] += 1
            self._event("rate_limited_valve_command", f"{valve!r} -> {self.runner.valve_applied:.6f}",
                        tick=self.runner.k - 1)
        if self.runner.heater_rate_limited != h_limited:
            self.counts["rate_limited_heater_command"] += 1
            self._event("rate_limited_heater_command", f"{heater!r} -> {self.runner.heater_applied:.6f}",
                        tick=self.runner.k - 1)
        if self.runner.done:
            self.get_logger().info(f"scenario complete: {self.runner.k} ticks, "
                                   f"{time.monotonic() - self.t_wall0:.2f} s wall")
            if self.rt_timer is not None:
                self.rt_timer.cancel()
            return
        self._next_tick()

    def _publish_due(self, offset_ns: int | None) -> None:
        """Jittered readings due by ``offset_ns`` after t_k (None: all of them, at the next tick)."""
        keep = []
        for due, pub, msg in self.due_readings:
            if offset_ns is None or due <= offset_ns:
                self.publish(pub, msg)
            else:
                keep.append((due, pub, msg))
        self.due_readings = keep

    def _valve_from_s(self) -> tuple[float, tuple]:
        """Latest mode: where in the period the commands apply (zero-order hold from each one's
        stamp, plant s): each stamp's offset rounded up to the integration step (the plant cannot
        act before the command exists), at most the last step of the period. Returns the last
        command's offset and the earlier ones ``((offset_s, valve), ...)`` (a revised command)."""
        step_ns = topics.seconds_to_ns(self.runner.sim.step_s)
        offs = [(min(-(-off // step_ns) * step_ns, self.period_ns - step_ns), v) for off, v in self.period_cmds]
        if not offs:
            return 0.0, ()
        last = offs[-1][0]
        earlier = tuple((o * 1e-9, v) for o, v in offs[:-1] if o < last)
        if last > 0:
            self.timing["split_periods"] += 1
        if len(offs) > 1:
            self.timing["revised_periods"] += 1
        return last * 1e-9, earlier

    def _heater_command(self) -> float | None:
        """The heater command for this tick (None: no heater commander, the scenario's heater).
        A rejected command holds the applied heater (NaN to the runner); no answer (commander lost,
        or a real-time missed period): the latest valid command while the commander is there, the
        scenario's value (slew-limited) once it is lost."""
        if not self.heater_commander:
            return None
        if self.ans.answered[HEATER]:
            v = self.ans.value[HEATER]
            return math.nan if v is None else v
        self.counts["held_heater_ticks"] += 1
        if self.lost[HEATER] or self.last_heater_cmd is None:
            return self.scenario.inputs_at(self.runner.t_s).heater_fraction
        return self.last_heater_cmd

    def _diagnostics(self) -> None:
        t_ns = self._t_ns()
        if t_ns < self.next_diag_ns:
            return
        self.next_diag_ns = t_ns + topics.seconds_to_ns(self.p("diagnostics_period_s"))
        m = self.current
        wall = max(time.monotonic() - self.t_wall0, 1e-9)
        missed = sum(self.missed.values())
        c = self.counts
        level = OK if missed == 0 and self.resent == 0 else WARN
        problems = []
        if self.valve_hold.state == "holding":
            problems.append("holding last valve command")
        if self.lost["forward_power"]:
            problems.append("LLRF lost: RF off")
        if self.lost[HEATER]:
            problems.append("heater commander lost: scenario heater")
        if self.lost[SETPOINT]:
            problems.append("supervisor lost: holding the set point")
        if self.intruders:
            problems.append("intruder on valve command")
        if c["rejected_valve_command"] or c["clamped_valve_command"] or c["foreign_valve_command"] \
                or c["rate_limited_valve_command"] \
                or c["rejected_forward_power"] or c["rejected_heater_command"] or c["clamped_heater_command"] \
                or c["foreign_heater_command"]:
            level = WARN
        if problems:
            level = WARN
        if self.valve_hold.state == "safe" or self.lost["valve_command"]:
            level = ERROR
            problems.insert(0, "controller lost" + (": safe valve" if self.valve_hold.state == "safe" else ""))
        sp = self.heard_sp if math.isfinite(self.heard_sp) else m.setpoint   # (the last heard: t_k-1's)
        dev_mK = (m.t_g_true - sp) * 1e3
        if abs(dev_mK) > 38.0:
            level = ERROR
        msg = "; ".join(problems) if problems else ("running" if level == OK else "degraded")
        self.publish_diagnostics(t_ns, level, msg, {
            "sim_time_s": f"{self.runner.t_s:.1f}", "duration_s": f"{self.scenario.duration_s:.1f}",
            "tick": self.runner.k, "real_time_factor": f"{self.runner.t_s / wall:.1f}",
            "t_g_true_minus_setpoint_mK": f"{dev_mK:.4f}", "valve_applied": f"{m.valve_applied:.6f}",
            "heater_applied": f"{m.heater:.6f}", "heater_commander": self.heater_commander,
            "missed_valve_command": self.missed["valve_command"],
            "missed_forward_power": self.missed["forward_power"], "resent_ticks": self.resent,
            "controller_node": self.controller, "valve_state": self.valve_hold.state,
            "controller_lost": self.lost["valve_command"], "llrf_lost": self.lost["forward_power"],
            "intruders": ",".join(sorted(self.intruders)), **c})

    def shutdown_hook(self) -> None:
        self.write_stats(self.p("stats_file"), {"ticks": self.runner.k, "missed": self.missed, "missed_ticks": self.missed_ticks,
                                                "resent": self.resent, "faults": self.counts,
                                                **({"command_timing": self.timing} if self.latest_mode else {}),
                                                "flow_control": {**self.flow, "window_ticks": self.window},
                                                "intruders": sorted(self.intruders), "events": self.events,
                                                "controller_node": self.controller,
                                                **({} if self.tick_times_ns is None
                                                   else {"tick_wall_ns": self.tick_times_ns})})


def main(args=None) -> int:
    return run(PlantSim, args, until_done=True)


if __name__ == "__main__":
    raise SystemExit(main())
