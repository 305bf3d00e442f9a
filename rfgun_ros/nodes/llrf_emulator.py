"""llrf_emulator: forward power of the LLRF system from the gun temperature and set point.

Per tick it takes the true T_g (the cavity detunes with the real temperature) and the set
point stamped t_k, runs the selected LLRF model (rfgun_ros.model.llrf: the paper's fit eq. (40)
or the physical amplitude loop holding |V_cav|, eq. (15)) for the tick's RF pulses at the
repetition rate (10 Hz: 10 pulses per 1 s tick), and publishes the average forward power in W
(eq. (36)) stamped t_k. RF on/off and the nominal power follow the scenario.
"""
from __future__ import annotations

from sensor_msgs.msg import JointState, Temperature

from rfgun_ros import topics
from rfgun_ros.loop import LlrfRunner
from rfgun_ros.model.llrf import LLRF_MODELS
from rfgun_ros.nodes.common import OK, WARN, Param, ParamNode, one_of, positive, run
from rfgun_ros.scenario import load_scenario


class LlrfEmulator(ParamNode):
    JOINTS = (topics.FORWARD_POWER_JOINT, topics.CAVITY_POWER_JOINT)
    PARAMS = {
        "scenario": Param("default", "scenario name or YAML path (RF power profile, trips)", read_only=True),
        "model": Param("", "LLRF model: '' = the scenario's, 'fit' (eq. 40) or 'amplitude_loop'",
                       one_of("", *LLRF_MODELS), read_only=True),
        "diagnostics_period_s": Param(10.0, "plant s between diagnostics messages", positive),
        "stats_file": Param("", "write publish counts here (JSON) at exit"),
    }

    def __init__(self):
        super().__init__("llrf_emulator")
        sc = load_scenario(self.p("scenario"))
        self.runner = LlrfRunner(sc, model=self.p("model") or None)
        q = topics.topic_qos
        self.pub = self.create_publisher(JointState, topics.FORWARD_POWER, q(topics.FORWARD_POWER))
        self.create_subscription(Temperature, topics.TRUTH_T_G, self._on_tg, q(topics.TRUTH_T_G))
        self.create_subscription(Temperature, topics.SETPOINT, self._on_sp, q(topics.SETPOINT))
        self.t_g = {}
        self.sp = {}
        self.last_ns = -1
        self.next_diag_ns = 0
        self.last_answer = (0.0, 0.0)
        self.get_logger().info(f"LLRF model {self.runner.model_name}, {self.runner.pulses_per_tick} pulses per tick")

    def _on_tg(self, msg: Temperature) -> None:
        self.t_g[topics.stamp_to_ns(msg.header.stamp)] = msg.temperature
        self._try(topics.stamp_to_ns(msg.header.stamp))

    def _on_sp(self, msg: Temperature) -> None:
        self.sp[topics.stamp_to_ns(msg.header.stamp)] = msg.temperature
        self._try(topics.stamp_to_ns(msg.header.stamp))

    def _try(self, t_ns: int) -> None:
        if t_ns not in self.t_g or t_ns not in self.sp:
            return
        t_g, sp = self.t_g.pop(t_ns), self.sp.pop(t_ns)
        if t_ns <= self.last_ns:
            # a re-sent tick: answer again with the same value, without stepping the LLRF twice
            if t_ns == self.last_ns:
                self.publish(self.pub, topics.joint_state(t_ns, self.JOINTS, self.last_answer))
            return
        for d in (self.t_g, self.sp):  # drop halves of older ticks that will never complete
            for k in [k for k in d if k < t_ns]:
                del d[k]
        self.last_ns = t_ns
        p_avg, _ = self.runner.tick(t_ns * 1e-9, t_g, sp)
        self.last_answer = (p_avg, self.runner.cavity_power_W(p_avg, t_g, sp))
        self.publish(self.pub, topics.joint_state(t_ns, self.JOINTS, self.last_answer))
        if t_ns >= self.next_diag_ns:
            self.next_diag_ns = t_ns + topics.seconds_to_ns(self.p("diagnostics_period_s"))
            llrf = self.runner.llrf
            sat = getattr(llrf, "saturated", None)
            saturated = bool(sat and sat(t_g, sp, self.runner.scenario.inputs_at(t_ns * 1e-9).forward_power_W))
            self.publish_diagnostics(t_ns, WARN if saturated else OK,
                                     "klystron limit" if saturated else "running",
                                     {"forward_power_W": f"{p_avg:.1f}", "model": self.runner.model_name,
                                      "tan_psi": f"{self.runner.params.detuning_coeff_per_K * (t_g - sp):.5f}",
                                      "saturated": saturated})

    def shutdown_hook(self) -> None:
        self.write_stats(self.p("stats_file"))


def main(args=None) -> int:
    return run(LlrfEmulator, args)


if __name__ == "__main__":
    raise SystemExit(main())
