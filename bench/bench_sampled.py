"""Sampled timing vs lockstep, side by side (issue #12 "What it must show"): the same scenario and
controller (a) in lockstep and (b) in sampled timing against plant_sim in real-time mode at
``--rate`` x with injected sensor jitter (each reading delayed uniformly by 0..``--jitter-s`` plant s,
on the plant's clock grid of ``--substeps`` per period) and sensors at a different rate
(``--every``, default T_1 every 2nd and T_cw every 5th tick; each held for 2.5 of its periods).
The sampled controllers sample the readings of t_k at t_k + ``--phase-s`` (the LLRF's answer is in)
and revise the command at t_k + ``--resample-phase-s`` (the jitter bound: every reading is in);
the plant applies each command from its stamp. Prints peak and RMS of T_g - T_g,SP (true, mK) of
both and their ratios, first in one process in plant time (``in_process``: independent of the
machine's load), then as real processes on loopback DDS (own domain id; the real-time run depends
on the load: missed periods and late commands are printed with it).

    .venv/bin/python bench/bench_sampled.py [--controller mpc|pid] [--scenario default] [--rate 20] [--graph no]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

from rfgun_ros import topics
from rfgun_ros.launcher import Launcher, ros_environment, write_params
from rfgun_ros.nodes.plant_sim import parse_sensor_every
from rfgun_ros.scenario import load_scenario
from rfgun_ros.sim_cli import RECORDER_WINDOW_TICKS

NODES = ("mcap_recorder", "llrf_emulator", "pid_controller", "mpc_controller", "supervisor", "plant_sim")


def max_ages(every: str, max_age_s: float = 2.5) -> str:
    """A sensor at every n-th tick is held for 2.5 of its own periods (max_age_per_signal)."""
    return ";".join(f"{s}:{max_age_s * n:g}" for s, n in parse_sensor_every(every).items() if n > 1)


def run(tmp: Path, scenario: str, controller: str, sampled: bool, rate: float, jitter_s: float, every: str,
        phase_s: float, substeps: int, step_s: float, resample_s: float = 0.0) -> dict:
    tmp.mkdir(parents=True, exist_ok=True)
    bag = tmp / "run.mcap"
    timing = "sampled" if sampled else "lockstep"
    ctrl = {"use_sim_time": True, "initial_state": "inactive", "timing": timing}
    # lockstep: flow control against the recorder as rfgun sim has it (else a recorder that falls
    # more than the writers' 1000-sample history behind loses ticks)
    plant = {"scenario": scenario, "autostart": True, "linger_s": 3.0, "stats_file": str(tmp / "plant.json"),
             "controller_node": ",".join(topics.COMMANDERS), "integration_step_s": step_s,
             "recorder_window_ticks": 0 if sampled else RECORDER_WINDOW_TICKS}
    sup = {"scenario": scenario, "mode": "AUTO" if controller == "mpc" else "BACKUP"}
    if sampled:
        plant.update({"mode": "realtime", "rate_factor": rate, "command_timing": "latest",
                      "sensor_jitter_s": jitter_s, "sensor_every_ticks": every, "clock_substeps": substeps})
        ctrl.update({"sample_phase_s": phase_s, "resample_phase_s": resample_s, "max_age_per_signal": max_ages(every)})
        sup["tick_grid_s"] = load_scenario(scenario).control_period_s
    params = {"mcap_recorder": {"output": str(bag), "use_sim_time": True},
              "llrf_emulator": {"scenario": scenario, "use_sim_time": True},
              "pid_controller": dict(ctrl), "mpc_controller": {**ctrl, "scenario": scenario},
              "supervisor": sup, "plant_sim": plant}
    pf = tmp / "params.yaml"
    write_params(pf, params)
    env = ros_environment(tmp)
    env["ROS_DOMAIN_ID"] = str(150 + os.getpid() % 50)
    la = Launcher(tmp, env, pf)
    t0 = time.monotonic()
    try:
        for name in NODES:
            la.start(name, f"rfgun_ros.nodes.{name}")
        p = next(x for x in la.procs if x.name == "plant_sim")
        while p.proc.poll() is None:
            if la.dead():
                raise RuntimeError("a node died:\n" + "\n".join(la.tail(d) for d in la.dead()))
            time.sleep(0.2)
    finally:
        la.stop_recorder_last()
    import numpy as np
    from rfgun_ros.bag import read_messages
    by = {}
    for topic, _ty, _t, msg in read_messages(str(bag), topics=[topics.TRUTH_T_G, topics.SETPOINT]):
        by.setdefault(topic, {}).setdefault(topics.stamp_to_ns(msg.header.stamp), msg.temperature)
    sp, e = math.nan, []
    for k in sorted(by[topics.TRUTH_T_G]):
        sp = by[topics.SETPOINT].get(k, sp)      # (a set point not recorded: the one before)
        e.append((by[topics.TRUTH_T_G][k] - sp) * 1e3)
    e = np.array(e)
    missing_sp = sum(1 for k in by[topics.TRUTH_T_G] if k not in by[topics.SETPOINT])
    st = json.loads((tmp / "plant.json").read_text())
    return {"timing": timing, "wall_s": time.monotonic() - t0, "peak_mK": float(np.max(np.abs(e))),
            "peak_at_s": float(sorted(by[topics.TRUTH_T_G])[int(np.argmax(np.abs(e)))] * 1e-9),
            "rms_mK": float(np.sqrt(np.mean(e ** 2))), "ticks": len(e), "setpoints_not_recorded": missing_sp,
            "missed": st["missed"], **({"command_timing": st["command_timing"]} if "command_timing" in st else {})}


def in_process(sc, a) -> dict:
    """The same comparison in one process, in plant time (rfgun_ros.supervision.sampling.
    run_sampled_loop): independent of the machine's load, the reference for the graph's figure."""
    import numpy as np
    from rfgun_ros.control.config import load_mpc_config
    from rfgun_ros.control.mpc import MpcController
    from rfgun_ros.control.pid import PidController, PidGains
    from rfgun_ros.loop import run_closed_loop
    from rfgun_ros.supervision.sampling import run_sampled_loop

    def make(sampled):
        if a.controller == "pid":
            return PidController(PidGains())
        return MpcController(load_mpc_config(), sc.model_params(), input_delay_s=a.phase_s if sampled else None)

    def fig(t_g, sp):
        e = (np.asarray(t_g) - np.asarray(sp)) * 1e3
        return {"peak_mK": float(np.max(np.abs(e))), "peak_at_s": float(np.argmax(np.abs(e)) * sc.control_period_s),
                "rms_mK": float(np.sqrt(np.mean(e ** 2)))}
    t0 = time.monotonic()
    ref = run_closed_loop(sc, make(False), step_s=a.step_s)
    lock = {**fig(ref.t_g_true, ref.setpoint), "wall_s": time.monotonic() - t0}
    t0 = time.monotonic()
    every = parse_sensor_every(a.every)
    out = run_sampled_loop(sc, make(True), phase_s=a.phase_s, resample_s=a.resample_phase_s, jitter_s=a.jitter_s,
                           every=every, seed=sc.seed + 1, step_s=a.step_s)
    smp = {**fig(out["t_g_true"], out["setpoint"]), "wall_s": time.monotonic() - t0, "revisions": out["revisions"],
           "stale": out["stale"]}
    return {"lockstep": lock, "sampled": smp, "peak_ratio_sampled_over_lockstep": smp["peak_mK"] / lock["peak_mK"],
            "rms_ratio_sampled_over_lockstep": smp["rms_mK"] / lock["rms_mK"]}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--controller", choices=["pid", "mpc"], default="mpc")
    ap.add_argument("--scenario", default="default")
    ap.add_argument("--rate", type=float, default=20.0)
    ap.add_argument("--jitter-s", type=float, default=0.3)
    ap.add_argument("--every", default="t_1:2;t_cw:5", help="sensors at another rate: sensor:n (every n-th tick)")
    ap.add_argument("--phase-s", type=float, default=0.1,
                    help="the sampled controllers' sample_phase_s (plant s after t_k: the LLRF's answer is in)")
    ap.add_argument("--resample-phase-s", type=float, default=0.3,
                    help="their resample_phase_s (the jitter bound: every reading of t_k is in; 0 = off)")
    ap.add_argument("--substeps", type=int, default=10, help="plant_sim clock_substeps (the phase on its grid)")
    ap.add_argument("--step-s", type=float, default=0.1,
                    help="plant integration step (both runs; divides the phase: the command applies from its stamp)")
    ap.add_argument("--skip-lockstep", action="store_true", help="only the sampled run")
    ap.add_argument("--graph", choices=["yes", "no"], default="yes",
                    help="no: only the in-process comparison (plant time, no processes)")
    a = ap.parse_args()
    sc = load_scenario(a.scenario)
    tmp = Path(tempfile.mkdtemp(prefix="bench_sampled_"))
    inproc = in_process(sc, a)
    print("in process (plant time): " + json.dumps(inproc), file=sys.stderr)
    if a.graph == "no":
        print(json.dumps({"scenario": sc.name, "controller": a.controller, "in_process": inproc}, indent=1))
        return 0
    ref = ({"peak_mK": float("nan"), "rms_mK": float("nan")} if a.skip_lockstep else
           run(tmp / "lockstep", str(sc.source), a.controller, False, a.rate, a.jitter_s, a.every, a.phase_s,
               a.substeps, a.step_s))
    smp = run(tmp / "sampled", str(sc.source), a.controller, True, a.rate, a.jitter_s, a.every, a.phase_s,
              a.substeps, a.step_s, a.resample_phase_s)
    out = {"scenario": sc.name, "plant_s": sc.duration_s, "controller": a.controller, "rate": a.rate,
           "jitter_s": a.jitter_s, "every": a.every, "phase_s": a.phase_s, "resample_phase_s": a.resample_phase_s,
           "clock_substeps": a.substeps,
           "integration_step_s": a.step_s, "in_process": inproc, "lockstep": ref, "sampled": smp,
           "peak_ratio_sampled_over_lockstep": smp["peak_mK"] / ref["peak_mK"],
           "rms_ratio_sampled_over_lockstep": smp["rms_mK"] / ref["rms_mK"]}
    print(json.dumps(out, indent=1))
    print(f"run directories: {tmp}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
