"""pid_controller: today's concept at the facility, a PI(D) loop on the cold-water valve.

The baseline of the MPC and the proof of the loop: same topics as mpc_controller (measurements
in, ``/rfgun/valve/command`` out, stamped with the measurement it answers). The gains are ROS
parameters (defaults: rfgun_ros.control.pid.PidGains, tuned on the model -- see config/pid.yaml)
and can be changed at run time; a change is validated and applied from the next tick.
"""
from __future__ import annotations

import math
from dataclasses import fields

from rfgun_ros.control.config import load_pid_gains
from rfgun_ros.control.pid import PidController, PidGains
from rfgun_ros.nodes.common import OK, WARN, ControllerNode, Param, fraction, nonneg, positive, run

_DEFAULT = PidGains()


class PidControllerNode(ControllerNode):
    REQUIRED = ("t_g", "setpoint", "actuators")
    PARAMS = {
        "kp_per_K": Param(_DEFAULT.kp_per_K, "proportional gain, valve fraction per K of T_g - T_g,SP", positive),
        "ti_s": Param(_DEFAULT.ti_s, "integral time in s", positive),
        "td_s": Param(_DEFAULT.td_s, "derivative time in s (0 = PI)", nonneg),
        "derivative_filter_n": Param(_DEFAULT.derivative_filter_n, "derivative filter N (T_d/N lag)", positive),
        "tracking_time_s": Param(_DEFAULT.tracking_time_s, "anti-windup back-calculation time in s", positive),
        "u_min": Param(_DEFAULT.u_min, "lowest valve command (fraction)", fraction),
        "u_max": Param(_DEFAULT.u_max, "highest valve command (fraction)", fraction),
        "period_s": Param(_DEFAULT.period_s, "control period in s (the plant's tick)", positive),
        "tuning_file": Param("", "PID tuning YAML (rfgun_ros/pid/1); '' = the gain parameters above. "
                             "Given, its gains replace the gain parameters at start", read_only=True),
        "diagnostics_period_s": Param(10.0, "plant s between diagnostics messages", positive),
        "stats_file": Param("", "write publish counts here (JSON) at exit"),
    }

    def __init__(self, **node_kwargs):
        super().__init__("pid_controller", **node_kwargs)
        if self.p("tuning_file"):
            from rclpy.parameter import Parameter
            g = load_pid_gains(self.p("tuning_file"))   # ConfigError (exit 2) names key, value, unit
            self.set_parameters([Parameter(f.name, value=float(getattr(g, f.name))) for f in fields(PidGains)])
        self._gains()  # validate the combination (u_min < u_max) at start
        self.start_lifecycle()

    def _gains(self) -> PidGains:
        return PidGains(**{f.name: float(self.p(f.name)) for f in fields(PidGains)})

    def make_controller(self):
        return PidController(self._gains())

    def on_params_changed(self, names) -> None:
        if self.controller is not None:
            self.controller.g = self._gains()

    def revise_command(self, m, fresh) -> float | None:
        """Sampled: T_g of this period came after the sample (the held one was used): the step is
        redone with it (PidController.revise)."""
        if "t_g" not in fresh or "t_g" in self.samples.fresh or not math.isfinite(m.t_g):
            return None
        return self.controller.revise(m)

    def after_update(self, t_ns, m, cmd) -> None:
        if t_ns < self.next_diag_ns:
            return
        from rfgun_ros import topics
        self.next_diag_ns = t_ns + topics.seconds_to_ns(self.p("diagnostics_period_s"))
        sat = cmd <= self.p("u_min") or cmd >= self.p("u_max")
        self.publish_diagnostics(t_ns, WARN if sat else OK, "saturated" if sat else "running",
                                 {"valve_command": f"{cmd:.6f}", "error_mK": f"{(m.t_g - m.setpoint) * 1e3:.4f}",
                                  "ticks": self.ticks})


def main(args=None) -> int:
    return run(PidControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
