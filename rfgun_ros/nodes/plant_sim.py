"""plant_sim: the simulated RF gun and cooling circuit; clock master of the graph.

Each tick k: publish /clock t_k, the six sensors, set point, true T_g and the applied
actuators (all stamped t_k); then wait for the answers stamped t_k (valve command, forward
power) and integrate to t_k+1 (rfgun_ros.loop.PlantRunner). Lockstep mode waits as long as it
takes (warning and re-sending the tick after ``answer_timeout_s``, never skipping); real-time
mode ticks on the wall clock (period / rate_factor) and treats a missing answer as a missed
deadline: the last command is held and counted.
"""
from __future__ import annotations

import time
from pathlib import Path

from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState, Temperature
from std_srvs.srv import Trigger

from rfgun_ros import topics
from rfgun_ros.errors import ModelError
from rfgun_ros.loop import PlantRunner
from rfgun_ros.model.parameters import load_plant_params
from rfgun_ros.model.simulate import DEFAULT_STEP_S
from rfgun_ros.nodes.common import ERROR, OK, WARN, Param, ParamNode, nonneg, one_of, positive, run
from rfgun_ros.scenario import load_scenario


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
        "answer_timeout_s": Param(5.0, "lockstep: wall s without an answer before a warning and a re-send",
                                  positive),
        "autostart": Param(True, "start when the answering nodes are present; false: wait for ~/start"),
        "diagnostics_period_s": Param(10.0, "plant s between diagnostics messages", positive),
        "seed": Param(-1, "sensor-noise seed (-1 = the scenario's)"),
        "stats_file": Param("", "write publish counts and run figures here (JSON) at exit"),
        "linger_s": Param(1.0, "wall s to keep publishers alive after the last tick", nonneg),
    }

    def __init__(self):
        super().__init__("plant_sim")
        sc = load_scenario(self.p("scenario"))
        if self.p("plant_params_file"):
            load_plant_params(self.p("plant_params_file"))  # validate: ConfigError names the key
            sc.plant_params_file = Path(self.p("plant_params_file"))
        seed = self.p("seed")
        self.runner = PlantRunner(sc, step_s=self.p("integration_step_s"), seed=None if seed < 0 else seed)
        self.scenario = sc
        self.period_ns = topics.seconds_to_ns(sc.control_period_s)
        q = topics.topic_qos
        self.pub_clock = self.create_publisher(Clock, topics.CLOCK, q(topics.CLOCK))
        self.pub_sensor = {s: self.create_publisher(Temperature, t, q(t)) for s, t in topics.SENSOR_TOPICS.items()}
        self.pub_sp = self.create_publisher(Temperature, topics.SETPOINT, q(topics.SETPOINT))
        self.pub_truth = self.create_publisher(Temperature, topics.TRUTH_T_G, q(topics.TRUTH_T_G))
        self.pub_act = self.create_publisher(JointState, topics.ACTUATORS, q(topics.ACTUATORS))
        self.create_subscription(JointState, topics.VALVE_COMMAND, self._on_valve, q(topics.VALVE_COMMAND))
        self.create_subscription(JointState, topics.FORWARD_POWER, self._on_pfor, q(topics.FORWARD_POWER))
        self.create_service(Trigger, "~/start", self._on_start)
        self.variance = sc.sensor_noise_std_K ** 2
        self.started = False
        self.start_requested = False
        self.current = None           # Measurement of the tick being answered
        self.answer_valve = None
        self.answer_pfor = None
        self.last_valve = self.runner.valve_applied
        self.last_pfor = self.runner.p_for_W
        self.wait_since = 0.0
        self.missed = {"valve_command": 0, "forward_power": 0}
        self.resent = 0
        self.missed_ticks: list = []
        self.next_diag_ns = 0
        self.t_wall0 = 0.0
        self.done_since = None
        self.create_timer(0.05, self._supervise)
        self.rt_timer = None
        self.get_logger().info(
            f"scenario '{sc.name}': {sc.duration_s:.0f} s, {sc.n_ticks} ticks, mode {self.p('mode')}, "
            f"LLRF {'topic' if self.p('require_llrf') else 'scenario power'}, trim valve {self.last_valve:.4f}")

    # ---- start -------------------------------------------------------------------------------
    def _on_start(self, request, response):
        self.start_requested = True
        response.success = True
        response.message = "starting once every subscription in the graph is matched"
        return response

    def _matched(self) -> bool:
        """Every subscription the graph shows on our topics is matched to our publisher (DDS
        discovery finishes after the graph shows a node; messages before that would be lost)."""
        pubs = [self.pub_clock, self.pub_sp, self.pub_truth, self.pub_act, *self.pub_sensor.values()]
        return all(p.get_subscription_count() >= self.count_subscribers(p.topic_name) for p in pubs)

    def _ready(self) -> bool:
        if self.p("require_controller") and self.count_publishers(topics.VALVE_COMMAND) < 1:
            return False
        if self.p("require_llrf") and self.count_publishers(topics.FORWARD_POWER) < 1:
            return False
        return True

    def _start(self) -> None:
        self.started = True
        self.t_wall0 = time.monotonic()
        self.get_logger().info("start")
        self._publish_tick()   # real time: the wall clock starts once tick 0 is answered (warm-up)

    def _start_wall_clock(self) -> None:
        period = self.scenario.control_period_s / self.p("rate_factor")
        self.rt_timer = self.create_timer(period, self._on_rt_tick)

    def _supervise(self) -> None:
        now = time.monotonic()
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
        if self.p("mode") == "lockstep" and self.current is not None \
                and now - self.wait_since > self.p("answer_timeout_s"):
            missing = self._missing()
            self.get_logger().warning(f"tick {self.runner.k} (t = {self.runner.t_s:.0f} s): still waiting for "
                                      f"{', '.join(missing)} after {now - self.wait_since:.1f} s; re-sending")
            self.resent += 1
            self._publish_measurements(self.current)
            self.wait_since = now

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
            self.publish(self.pub_sensor[s], topics.temperature(t_ns, v, var, s))
        self.publish(self.pub_sp, topics.temperature(t_ns, m.setpoint, 0.0, "setpoint"))
        self.publish(self.pub_truth, topics.temperature(t_ns, m.t_g_true, 0.0, "t_g_true"))
        self.publish(self.pub_act, topics.joint_state(t_ns, topics.ACTUATOR_JOINTS,
                                                      (m.valve_applied, m.heater, m.pump)))

    def _publish_tick(self) -> None:
        m = self.runner.measure()
        self.current = m
        self.answer_valve = None
        self.answer_pfor = None
        self.wait_since = time.monotonic()
        self._publish_measurements(m)
        self._diagnostics()
        self._try_advance()

    def _missing(self) -> list[str]:
        out = []
        if self.p("require_controller") and self.answer_valve is None:
            out.append("valve_command")
        if self.p("require_llrf") and self.answer_pfor is None:
            out.append("forward_power")
        return out

    def _on_valve(self, msg: JointState) -> None:
        if self.current is None or topics.stamp_to_ns(msg.header.stamp) != self._t_ns():
            return  # an answer to another tick (late duplicate): tied by stamp, ignored
        v = topics.joint_value(msg, topics.VALVE_JOINT)
        if v is None:
            return
        self.answer_valve = v
        self._try_advance()

    def _on_pfor(self, msg: JointState) -> None:
        if self.current is None or topics.stamp_to_ns(msg.header.stamp) != self._t_ns():
            return
        v = topics.joint_value(msg, topics.FORWARD_POWER_JOINT)
        if v is None:
            return
        self.answer_pfor = v
        self._try_advance()

    def _try_advance(self) -> None:
        if self.current is None or self._missing():
            return
        if self.p("mode") == "lockstep":
            self._advance()
        elif self.rt_timer is None:
            self._start_wall_clock()

    def _on_rt_tick(self) -> None:
        if self.current is None or self.done or self.runner.done:
            return
        for name in self._missing():
            self.missed[name] += 1
            if len(self.missed_ticks) < 50:
                self.missed_ticks.append([name, self.runner.k])
        self._advance()

    def _advance(self) -> None:
        sc = self.scenario
        valve = self.answer_valve if self.answer_valve is not None else self.last_valve
        if self.p("require_llrf"):
            pfor = self.answer_pfor if self.answer_pfor is not None else self.last_pfor
        else:
            pfor = sc.inputs_at(self.runner.t_s).forward_power_W
        self.last_valve, self.last_pfor = valve, pfor
        self.current = None
        try:
            self.runner.advance(valve, pfor)
        except ModelError as exc:
            self.get_logger().error(f"plant simulation failed: {exc}")
            self.exit_code = 1
            self.done = True
            return
        if self.runner.done:
            self.get_logger().info(f"scenario complete: {self.runner.k} ticks, "
                                   f"{time.monotonic() - self.t_wall0:.2f} s wall")
            if self.rt_timer is not None:
                self.rt_timer.cancel()
            return
        self._publish_tick()

    def _diagnostics(self) -> None:
        t_ns = self._t_ns()
        if t_ns < self.next_diag_ns:
            return
        self.next_diag_ns = t_ns + topics.seconds_to_ns(self.p("diagnostics_period_s"))
        m = self.current
        wall = max(time.monotonic() - self.t_wall0, 1e-9)
        missed = sum(self.missed.values())
        level = OK if missed == 0 and self.resent == 0 else WARN
        dev_mK = (m.t_g_true - m.setpoint) * 1e3
        if abs(dev_mK) > 38.0:
            level = ERROR
        self.publish_diagnostics(t_ns, level, "running" if level == OK else "degraded", {
            "sim_time_s": f"{self.runner.t_s:.1f}", "duration_s": f"{self.scenario.duration_s:.1f}",
            "tick": self.runner.k, "real_time_factor": f"{self.runner.t_s / wall:.1f}",
            "t_g_true_minus_setpoint_mK": f"{dev_mK:.4f}", "valve_applied": f"{m.valve_applied:.6f}",
            "missed_valve_command": self.missed["valve_command"],
            "missed_forward_power": self.missed["forward_power"], "resent_ticks": self.resent})

    def shutdown_hook(self) -> None:
        self.write_stats(self.p("stats_file"), {"ticks": self.runner.k, "missed": self.missed, "missed_ticks": self.missed_ticks,
                                                "resent": self.resent})


def main(args=None) -> int:
    return run(PlantSim, args, until_done=True)


if __name__ == "__main__":
    raise SystemExit(main())
