"""mpc_controller: the linear MPC of Sec. 5 (eqs. (41)-(49)), offset-free, on the valve.

Same topics as pid_controller: all sensors, set point and the applied actuators in, the valve
command out (stamped with the measurement it answers). The math is
rfgun_ros.control.mpc.MpcController (OSQP, built once, warm-started); this node only adapts it.
With ``feedforward_cavity_power`` (variant offset_free_ff) it also hears the LLRF emulator's
answer of each tick (/rfgun/llrf/forward_power, joint cavity_power: the power the cavity takes
over [t_k, t_k+1)) and feeds it forward as known gun heat; a tick whose LLRF answer does not
come within ``sensor_wait_s`` uses the last one received.
It starts bumplessly from the applied valve, publishes its predicted T_g over the horizon on
/rfgun/mpc/predicted_t_g and its health (solver status, solve time, iterations, saturation,
estimated disturbances) on /diagnostics. A failed solve holds the applied valve and is
reported; it never raises out of the node.

Hand-over from the supervisor's recovery planner (issue #11; docs/recovery.md "Node level"): the
node hears the mode in effect (/rfgun/supervisor/mode, latched). When it is activated while that
mode is one of the supervisor's own (STANDBY, RECOVERY, STARTUP), its first tick starts the
estimator from the plant state reconstructed from that tick's sensors and the applied actuators
(rfgun_ros.planning.model.StateEstimator, run on every tick, the same reconstruction as the
planner's: ``MpcController.start_from_state``) instead of the tracked estimate or the 30 s
start-up averaging, and continues from the applied valve. While active, a change of the heater
readback shifts the heater disturbance state by the known power (the supervisor ramps the heater
back after a recovery).
"""
from __future__ import annotations

import dataclasses
import math

from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, String

from rfgun_ros import topics
from rfgun_ros.control.config import VARIANTS, load_mpc_config
from rfgun_ros.control.mpc import MpcController
from rfgun_ros.errors import ConfigError
from rfgun_ros.model.parameters import load_nominal, load_plant_params
from rfgun_ros.nodes.common import (ERROR, OK, WARN, ControllerNode, MeasurementAssembler, Param, nonneg, one_of,
                                   parse_window, parsed_by, positive, run)
from rfgun_ros.scenario import load_scenario
from rfgun_ros.supervision.operating import SUPERVISOR_MODES, shift_heater_disturbance


INJECTED_TIME_LIMIT_S = 1e-9


def _int_ge0(v) -> str | None:
    return None if isinstance(v, int) and not isinstance(v, bool) and v >= 0 else "expected an integer >= 0 (samples)"   # a solver time-out on every solve (solver_faults windows)


def parse_solver_faults(text: str) -> list[tuple[float, float]]:
    """``"60:70; 300:305"`` -> [(start_s, end_s)] (plant s, start_s <= t < end_s); ConfigError
    naming the entry."""
    out = []
    for item in (x.strip() for x in text.split(";")):
        if not item:
            continue
        parts = item.split(":")
        if len(parts) != 2:
            raise ConfigError(f"solver_faults entry {item!r}: expected start_s:end_s")
        out.append(parse_window(item, "solver_faults", parts[0], parts[1]))
    return out


class MpcControllerNode(ControllerNode):
    REQUIRED = ("t_g", "t_1", "t_2", "t_3", "t_4", "t_cw", "setpoint", "actuators")
    FRESH_ONLY = ("t_1", "t_2", "t_3", "t_4")   # sampled: the Kalman filter skips a held state reading
    PARAMS = {
        "tuning_file": Param("", "MPC tuning YAML ('' = shipped config/mpc.yaml)", read_only=True),
        "variant": Param("", "'' = the tuning file's, or one of " + ", ".join(VARIANTS),
                         one_of("", *VARIANTS), read_only=True),
        "model_params_file": Param("", "plant parameter YAML of the controller's model "
                                   "('' = the scenario's parameter file, or the nominal one)", read_only=True),
        "scenario": Param("", "scenario whose parameter file is the model ('' = nominal)", read_only=True),
        "solver_time_limit_s": Param(0.0, "OSQP run-time limit per solve in wall s (0 = none); a time-out "
                                     "counts as a failed solve", nonneg, read_only=True),
        "solver_faults": Param("", "injected solver time-outs 'start_s:end_s;...' (plant s; tests and drills): "
                               "in these windows OSQP gets a 1 ns run-time limit, so every solve fails",
                               parsed_by(parse_solver_faults, "start_s:end_s[;...]"), read_only=True),
        "prediction_horizon": Param(0, "H_p in samples (eq. 48); 0 = the tuning file's. Settable only while "
                                    "inactive; applied at the next activation", _int_ge0),
        "control_horizon": Param(0, "H_u in samples, <= H_p; 0 = the tuning file's (settable while inactive)",
                                 _int_ge0),
        "q_per_mK2": Param(0.0, "weight of (T_g - T_g,SP)^2 per mK^2 (eq. 48); 0 = the tuning file's "
                           "(settable while inactive)", nonneg),
        "r_per_permille2": Param(0.0, "weight of (Delta alpha_v)^2 per (0.001)^2 (eq. 49); 0 = the tuning "
                                 "file's (settable while inactive)", nonneg),
        "diagnostics_period_s": Param(10.0, "plant s between diagnostics messages", positive),
        "stats_file": Param("", "write publish counts here (JSON) at exit"),
    }
    TUNING = ("prediction_horizon", "control_horizon", "q_per_mK2", "r_per_permille2")

    def __init__(self):
        super().__init__("mpc_controller")
        self.cfg = None
        self.file_cfg = None
        # subscribed in every variant (the documented graph); only offset_free_ff waits for it
        self.create_subscription(JointState, topics.FORWARD_POWER, self._on_llrf,
                                 topics.topic_qos(topics.FORWARD_POWER))
        self.solver_faults = parse_solver_faults(self.p("solver_faults"))
        self.injecting = False
        self.residual_alarm = False
        self.residual_alarm_ticks = 0
        self.residual_first_alarm_s: float | None = None
        self.next_residual_diag_ns = 0
        self.pub_pred = self.create_publisher(Float64MultiArray, topics.MPC_PREDICTION,
                                              topics.topic_qos(topics.MPC_PREDICTION))
        self.tuning_dirty = False
        # issue #11: the supervisor's mode in effect, and the state reconstruction for a hand-over
        self.heard_mode = ""
        self.create_subscription(String, topics.SUPERVISOR_MODE, self._on_mode,
                                 topics.topic_qos(topics.SUPERVISOR_MODE))
        self.recon = None
        self.heat_cal = None       # HeatCalibration, made in configure_controller
        self.handover_from_planner = False
        self.handover_pending = False
        self.handovers = 0
        self.llrf_missing_ticks = 0   # active ticks whose measurement had no valid LLRF cavity power
        self.readback_heater = math.nan
        self.start_lifecycle()

    # ---- lifecycle: configure loads model and tuning; tuning changes while inactive --------------
    def configure_controller(self) -> None:
        self.file_cfg = load_mpc_config(self.p("tuning_file") or None, variant=self.p("variant") or None)
        if self.p("model_params_file"):
            self.model_params = load_plant_params(self.p("model_params_file"))
        elif self.p("scenario"):
            self.model_params = load_scenario(self.p("scenario")).model_params()
        else:
            self.model_params = load_nominal()
        self.cfg = self._tuned({k: self.p(k) for k in self.TUNING})
        # the LLRF's answer of the tick completes the measurement (MeasurementAssembler key 'llrf')
        self.asm = MeasurementAssembler(self.REQUIRED + (("llrf",) if self.cfg.feedforward_cavity_power else ()))
        self.controller = self.make_controller()
        self.tracked = False
        self.tuning_dirty = False
        from rfgun_ros.model.plant import GunPlant
        from rfgun_ros.planning.model import StateEstimator
        self.recon = StateEstimator(GunPlant(self.model_params), float(self.cfg.sample_time_s))
        # the gun's RF heat against the LLRF's cavity power, learned on every tick, as the supervisor's
        # planner does (its PlannerConfig): the gun-heat disturbance at a hand-over from the planner
        from rfgun_ros.control.heat_calibration import HeatCalibration
        from rfgun_ros.planning.planner import PlannerConfig
        pc = PlannerConfig()
        self.heat_cal = HeatCalibration(self.model_params, tau_s=pc.heat_calibration_tau_s,
                                        limit=pc.heat_calibration_limit, period_s=float(self.cfg.sample_time_s))
        self.get_logger().info(f"MPC variant {self.cfg.variant}: Hp {self.cfg.prediction_horizon}, "
                               f"Hu {self.cfg.control_horizon}, Ts {self.cfg.sample_time_s} s, "
                               f"q {self.cfg.q_per_mK2}, r {self.cfg.r_per_permille2}")

    def _tuned(self, values: dict):
        """The tuning file's config with the non-zero tuning parameters ``values`` applied;
        ConfigError naming the parameter if the combination is invalid."""
        changes = {k: v for k, v in values.items() if v}
        cfg = dataclasses.replace(self.file_cfg, **changes)
        if cfg.control_horizon > cfg.prediction_horizon:
            raise ConfigError(f"parameter mpc_controller.control_horizon = {cfg.control_horizon} samples: must not "
                              f"exceed prediction_horizon = {cfg.prediction_horizon} samples")
        return cfg

    def validate_request(self, params) -> str | None:
        tuning = {p.name: p.value for p in params if p.name in self.TUNING}
        if not tuning:
            return None
        if self.active:
            return (f"mpc_controller is active: deactivate it before changing its tuning "
                    f"({', '.join(sorted(tuning))})")
        if self.file_cfg is None:
            return None     # unconfigured: judged when configured
        try:
            self._tuned({**{k: self.p(k) for k in self.TUNING}, **tuning})
        except ConfigError as exc:
            return str(exc)
        return None

    def on_params_changed(self, names) -> None:
        if any(n in self.TUNING for n in names):
            self.tuning_dirty = True

    def _on_mode(self, msg) -> None:
        self.heard_mode = msg.data

    def before_activate(self) -> None:
        # activated out of the supervisor's standby / recovery / start-up: start from its state
        self.handover_from_planner = self.heard_mode in SUPERVISOR_MODES
        self.readback_heater = math.nan
        if self.tuning_dirty and self.file_cfg is not None:
            self.cfg = self._tuned({k: self.p(k) for k in self.TUNING})
            self.controller = self.make_controller()
            self.tracked = False       # a new controller: its estimator starts at the next tick
            self.tuning_dirty = False
            self.get_logger().info(f"new tuning: Hp {self.cfg.prediction_horizon}, Hu {self.cfg.control_horizon}, "
                                   f"q {self.cfg.q_per_mK2}, r {self.cfg.r_per_permille2}")

    def _on_llrf(self, msg: JointState) -> None:
        v = topics.joint_value(msg, topics.CAVITY_POWER_JOINT)
        ok = v is not None and math.isfinite(v) and v >= 0.0
        # a missing or invalid value completes the tick as NaN: the controller keeps the last one
        self._feed(topics.stamp_to_ns(msg.header.stamp), "llrf", {"p_cav": float(v) if ok else math.nan})

    def _period_s(self) -> float:
        return float(self.cfg.sample_time_s) if self.cfg is not None else 1.0

    def inactive_tick(self, m) -> None:
        """Inactive: the estimator tracks the plant under the other commander (MpcController.track;
        readings the sensor guard rejects are NaN, as when active; no command, no diagnostics)."""
        good = self.guard.check(m.t_s, self.asm.last_raw)
        if any(not math.isfinite(v) for v in good.values()):
            m = dataclasses.replace(m, **good)
        if not math.isfinite(m.valve_applied) or not 0.0 <= m.valve_applied <= 1.0:
            m = dataclasses.replace(m, valve_applied=self.last_applied)
        elif math.isfinite(m.valve_applied):
            self.last_applied = m.valve_applied
        if self.heat_cal is not None:
            self.heat_cal.update(m.t_s, m.t_g, m.t_1, m.p_cav_W)
        if math.isfinite(m.valve_applied):
            self.controller.track(m)
            self.tracked = True
            if self.recon is not None:
                self.recon.update(m)

    def bumpless_start(self, valve: float) -> None:
        """From the tracked estimate if it tracked while inactive (MpcController.resume); after the
        supervisor's planner: from the reconstructed state (in :meth:`before_update`)."""
        if self.handover_from_planner:
            self.controller.reset(valve)
            self.handover_pending = True
            self.handover_from_planner = False
        elif getattr(self, "tracked", False):
            self.controller.resume(valve)
        else:
            self.controller.reset(valve)
        self.tracked = False

    def make_controller(self):
        # sampled timing: the command acts sample_phase_s after the measurement's time (its model
        # has that input delay, MpcController.input_delay_s); lockstep: at the measurement's time
        return MpcController(self.cfg, self.model_params, time_limit_s=self.p("solver_time_limit_s"),
                             input_delay_s=self.p("sample_phase_s") if self.sampled else None)

    def before_update(self, m) -> None:
        """The hand-over from the planner (state reconstruction), the heater disturbance shift;
        sampled: the readings of the previous period that came after its sample re-run that
        filter step (MpcController.refilter), and only the readings stamped with this
        measurement's time are new for the filter (MpcController.fresh). Injected solver faults:
        OSQP's time limit for the windows of ``solver_faults``."""
        if self.heat_cal is not None:
            self.heat_cal.update(m.t_s, m.t_g, m.t_1, m.p_cav_W)
        if self.cfg.feedforward_cavity_power and not math.isfinite(m.p_cav_W):
            # a tick completed without the LLRF's answer (sensor_wait_s ran out): the controller
            # keeps the last cavity power; counted (stats llrf_missing_ticks)
            self.llrf_missing_ticks += 1
        self._handover(m)
        if self.sampled:
            prev, fresh = self.previous_sample(m)
            self.controller.refilter(prev, fresh)
            self.controller.fresh = self.samples.fresh
        if not self.solver_faults:
            return
        inject = any(t0 <= m.t_s < t1 for t0, t1 in self.solver_faults)
        if inject != self.injecting:
            self.controller.set_time_limit(INJECTED_TIME_LIMIT_S if inject else self.p("solver_time_limit_s"))
            self.injecting = inject

    def revise_command(self, m, fresh) -> float | None:
        """Sampled: the readings of this period that came after the sample (MpcController.revise)."""
        self.controller.fresh = fresh
        return self.controller.revise(m)

    def _handover(self, m) -> None:
        from rfgun_ros.planning.planner import mpc_state_from_estimate
        if self.recon is None or not all(math.isfinite(v) for v in (m.t_g, m.t_1, m.t_3, m.t_4, m.t_cw,
                                                                   m.valve_applied, m.heater, m.pump)):
            return
        est = self.recon.update(m)
        p = self.model_params
        if self.handover_pending:
            self.handover_pending = False
            self.handovers += 1
            x = mpc_state_from_estimate(self.controller, est, m.heater, p.heater_fraction, p.heater_max_power_W,
                                        heat_cal=self.heat_cal, p_cav_W=m.p_cav_W)
            self.controller.start_from_state(m.valve_applied, x)
            self.get_logger().info(f"t = {m.t_s:.1f} s: hand-over from the supervisor's planner: estimator at the "
                                   f"reconstructed state (T_g {m.t_g:.4f} degC), valve {m.valve_applied:.5f}")
        elif math.isfinite(self.readback_heater):
            shift_heater_disturbance(self.controller, (m.heater - self.readback_heater) * p.heater_max_power_W)
        self.readback_heater = m.heater

    def after_update(self, t_ns, m, cmd) -> None:
        info = self.controller.last_info
        self._check_residual(t_ns, m, info)
        if info.predicted_t_g_degC is not None:
            msg = Float64MultiArray()
            msg.layout.dim = [MultiArrayDimension(label=f"t_g_degC@t_ns={t_ns}", size=len(info.predicted_t_g_degC),
                                                  stride=len(info.predicted_t_g_degC))]
            msg.data = [float(v) for v in info.predicted_t_g_degC]
            self.publish(self.pub_pred, msg)
        if t_ns < self.next_diag_ns and info.ok:
            return
        self.next_diag_ns = t_ns + topics.seconds_to_ns(self.p("diagnostics_period_s"))
        level = OK if info.ok and not info.saturated else (WARN if info.ok else ERROR)
        values = {"status": info.status, "solve_time_ms": f"{info.solve_time_s * 1e3:.4f}",
                  "step_time_ms": f"{info.step_time_s * 1e3:.4f}", "iterations": info.iterations,
                  "saturated": info.saturated, "failures": info.failures, "valve_command": f"{cmd:.6f}",
                  "variant": self.cfg.variant, "fallback": info.fallback}
        values.update({f"disturbance_{k}": f"{v:.6g}" for k, v in info.disturbances.items()})
        if self.cfg.feedforward_cavity_power:
            values["feedforward_cavity_power_W"] = f"{info.cavity_power_W:.1f}"
            pf = self.controller.power_filter
            if pf is not None:          # (control.power_filter: the LLRF's reading noise, as estimated)
                values["cavity_power_noise_W"] = f"{pf.noise_std_W:.2f}"
                values["cavity_power_steps"] = pf.steps
        self.publish_diagnostics(t_ns, level, "running" if level == OK else
                                 ("saturated" if info.ok else f"solver failed: {info.fallback.replace('_', ' ')}"),
                                 values)


    def _check_residual(self, t_ns: int, m, info) -> None:
        """Model residual (rfgun_ros.control.residual): WARN on ``rfgun/mpc_controller/model`` while
        the windowed mean NIS of the Kalman innovations exceeds its threshold -- the plant does not
        respond to the valve as modelled (e.g. a stuck valve whose readback follows the command)."""
        if info.residual_alarm:
            self.residual_alarm_ticks += 1
            if self.residual_first_alarm_s is None:
                self.residual_first_alarm_s = m.t_s
        if info.residual_alarm == self.residual_alarm and t_ns < self.next_residual_diag_ns:
            return
        self.next_residual_diag_ns = t_ns + topics.seconds_to_ns(self.p("diagnostics_period_s"))
        cfg = self.cfg
        if info.residual_alarm != self.residual_alarm:
            text = (f"t = {m.t_s:.1f} s: model residual high: mean NIS {info.residual_nis:.1f} over "
                    f"{cfg.residual_window_samples} samples (threshold {cfg.residual_nis_threshold}); the plant "
                    "does not respond as modelled (valve stuck? sensor drifting?)" if info.residual_alarm
                    else f"t = {m.t_s:.1f} s: model residual normal again (mean NIS {info.residual_nis:.2f})")
            if info.residual_alarm:     # (rclpy: one severity per logging call site)
                self.get_logger().warning(text)
            else:
                self.get_logger().info(text)
        self.residual_alarm = info.residual_alarm
        self.publish_diagnostics(t_ns, WARN if info.residual_alarm else OK,
                                 "model residual high: plant not responding as modelled" if info.residual_alarm
                                 else "model residual normal",
                                 {"mean_nis": f"{info.residual_nis:.3f}", "threshold": cfg.residual_nis_threshold,
                                  "window_samples": cfg.residual_window_samples,
                                  "alarm_ticks": self.residual_alarm_ticks}, part="model")

    def extra_stats(self) -> dict:
        return {"residual_alarm_ticks": self.residual_alarm_ticks,
                "residual_first_alarm_s": self.residual_first_alarm_s, "handovers_from_planner": self.handovers,
                "heat_calibration_gain": self.heat_cal.gain if self.heat_cal is not None else None,
                "llrf_missing_ticks": self.llrf_missing_ticks}


def main(args=None) -> int:
    return run(MpcControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
