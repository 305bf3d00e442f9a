"""The robustness figures quoted in docs/results.md and docs/faults.md, in-process
(rfgun_ros.loop, the lockstep order of the node graph), peak |T_g - T_g,SP| of the true T_g in mK:

* RF steps beyond the results set (rf_step with +1 kW, -1 kW, +3 kW) for PID, offset_free and
  offset_free_ff;
* the `paper` variant in the noise scenario with the offset-free variants' start-up averaging;
* one garbage valve command (+1 / -1 for one tick at 100 s of a quiet 400 s run) with the plant's
  valve slew limit (rfgun_ros.loop.DEFAULT_MAX_VALVE_STEP) and without it, for a calm PI
  (K_p 0.5 /K, T_i 20 s), the shipped PID and the shipped MPC.

    .venv/bin/python bench/bench_robustness.py
"""
from __future__ import annotations

import dataclasses

import numpy as np

from rfgun_ros.control.config import load_mpc_config, load_pid_gains
from rfgun_ros.control.mpc import MpcController
from rfgun_ros.control.pid import PidController
from rfgun_ros.control.results import make_controller
from rfgun_ros.loop import DEFAULT_MAX_VALVE_STEP, LlrfRunner, PlantRunner, run_closed_loop
from rfgun_ros.scenario import load_scenario, scenario_from_mapping


def peak_mK(lg) -> float:
    return float(np.max(np.abs(lg.t_g_true - lg.setpoint)) * 1e3)


def rf_scenario(amplitude_W: float):
    sc = load_scenario("rf_step")
    comps = [c for c in sc.forward_power.components]
    assert comps[-1].kind == "step"
    doc = {"format": "rfgun_ros/scenario/1", "name": f"rf_{amplitude_W:+.0f}", "duration_s": sc.duration_s,
           "control_period_s": 1.0, "seed": sc.seed, "llrf_model": "amplitude_loop",
           "sensor_noise_std_K": sc.sensor_noise_std_K,
           "forward_power_W": [{"type": "constant", "value": 30000.0},
                               {"type": "step", "time_s": float(comps[-1].args["time_s"]), "amplitude": amplitude_W}]}
    return scenario_from_mapping(doc)


def garbage_command_peak(controller, command: float, max_valve_step: float) -> tuple[float, float]:
    """Quiet 400 s (noise scenario): the command of tick 100 replaced by ``command``. Returns
    (peak mK after tick 100, deviation mK at the end)."""
    sc = load_scenario("noise")
    plant = PlantRunner(sc, max_valve_step=max_valve_step)
    llrf = LlrfRunner(sc, plant.params)
    controller.reset(plant.valve_applied)
    dev = []
    for k in range(400):
        m = plant.measure()
        p, _ = llrf.tick(m.t_s, m.t_g_true, m.setpoint)
        u = controller.update(dataclasses.replace(m, p_cav_W=llrf.cavity_power_W(p, m.t_g_true, m.setpoint)))
        plant.advance(command if k == 100 else u, p)
        dev.append(1e3 * (m.t_g_true - m.setpoint))
    dev = np.array(dev)
    return float(np.max(np.abs(dev[100:]))), float(dev[-1])


def main() -> int:
    print("RF steps (rf_step with another amplitude), peak mK:")
    for amp in (1000.0, -1000.0, 3000.0):
        sc = rf_scenario(amp)
        figs = {c: peak_mK(run_closed_loop(sc, make_controller(c, sc))) for c in ("PID", "offset_free", "offset_free_ff")}
        print(f"  {amp:+7.0f} W: " + "  ".join(f"{c} {v:.1f}" for c, v in figs.items()), flush=True)
    sc = load_scenario("noise")
    avg = load_mpc_config(variant="offset_free_ff").startup_average_samples
    for n in (0, avg):
        cfg = dataclasses.replace(load_mpc_config(variant="paper"), startup_average_samples=n)
        lg = run_closed_loop(sc, MpcController(cfg, sc.model_params()))
        e = np.abs(lg.t_g_true - lg.setpoint) * 1e3
        print(f"paper variant, noise scenario, startup_average_samples {n}: peak {e.max():.2f} mK, "
              f"RMS {np.sqrt(np.mean(e ** 2)):.3f} mK", flush=True)
    print("one garbage valve command at tick 100 (quiet run), peak mK / end mK:")
    calm = dataclasses.replace(load_pid_gains(), kp_per_K=0.5, ti_s=20.0, td_s=0.0)
    makers = {"calm PI": lambda: PidController(calm), "PID": lambda: PidController(load_pid_gains()),
              "MPC": lambda: MpcController(load_mpc_config(), sc.model_params())}
    for step in (DEFAULT_MAX_VALVE_STEP, 0.0):
        for name, make in makers.items():
            out = [garbage_command_peak(make(), cmd, step) for cmd in (1.0, -1.0)]
            print(f"  slew limit {step:g} ({'none' if step == 0 else 'per tick'}), {name}: "
                  + "  ".join(f"{cmd:+.0f}: {pk:.1f} / {end:.2f}" for cmd, (pk, end) in zip((1, -1), out)), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
