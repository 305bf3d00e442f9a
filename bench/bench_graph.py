"""Closed loop in lockstep as four processes (plant, LLRF, controller, recorder) for 1 h of plant
time: real-time factor and wall time per tick (one lockstep round trip plant -> LLRF and
controller -> plant, plus the plant step), against a baseline in the same run: the same loop
in one process (rfgun_ros.loop.run_closed_loop, identical ticks), which has no messaging.
Where the time goes: the CPU time of every node process per tick (from the nodes' stats files,
start-up included) and the messages each published per tick. The graph is CPU-bound: on 2 cores
the CPU per tick of all nodes is about twice the wall time per tick (2026-12-13: 7.1 ms CPU, 3.5
ms wall; the LLRF emulator spends 1.1 ms on ~4 callbacks and 1 message: rclpy's executor, not the
physics, is the cost), so 1000x (1 ms per tick) would need ~3.5x less CPU per message.

    .venv/bin/python bench/bench_graph.py [--controller pid|mpc] [--hours 1]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from rfgun_ros.control.config import load_mpc_config
from rfgun_ros.control.mpc import MpcController
from rfgun_ros.control.pid import PidController, PidGains
from rfgun_ros.loop import run_closed_loop
from rfgun_ros.scenario import load_scenario


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--controller", choices=["pid", "mpc"], default="mpc")
    ap.add_argument("--hours", type=float, default=1.0)
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_graph_"))
    dur = int(a.hours * 3600)
    scn = tmp / "bench.yaml"
    scn.write_text(yaml.safe_dump({
        "format": "rfgun_ros/scenario/1", "name": "bench", "duration_s": dur, "seed": 1,
        "sensor_noise_std_K": 0.001,
        "cold_water_degC": [{"type": "constant", "value": 40.0}, {"type": "step", "time_s": dur / 4, "amplitude": 0.5}]}))
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["ROS_DOMAIN_ID"] = str(150 + os.getpid() % 50)
    t0 = time.monotonic()
    res = subprocess.run([sys.executable, "-m", "rfgun_ros.cli", "sim", str(scn), "--controller", a.controller,
                          "--run-dir", str(tmp / "run"), "--no-plot", "--metrics-json", str(tmp / "m.json")],
                         env=env, capture_output=True, text=True)
    total = time.monotonic() - t0
    if res.returncode != 0:
        print(res.stdout, res.stderr)
        return 1
    log = (tmp / "run" / "plant_sim.log").read_text()
    loop_wall = float(log.split("ticks, ")[-1].split(" s wall")[0])   # plant's own tick-loop time
    sc = load_scenario(scn)
    ctrl = MpcController(load_mpc_config(), sc.model_params()) if a.controller == "mpc" else PidController(PidGains())
    t1 = time.monotonic()
    run_closed_loop(sc, ctrl)
    inproc = time.monotonic() - t1
    n = sc.n_ticks
    out = {"controller": a.controller, "plant_s": dur, "ticks": n,
           "graph_loop_wall_s": loop_wall, "graph_rtf": dur / loop_wall, "graph_ms_per_tick": 1e3 * loop_wall / n,
           "graph_total_wall_s_incl_startup": total,
           "inprocess_wall_s": inproc, "inprocess_rtf": dur / inproc, "inprocess_ms_per_tick": 1e3 * inproc / n,
           "messaging_overhead_ms_per_tick": 1e3 * (loop_wall - inproc) / n,
           "ratio_graph_over_inprocess": loop_wall / inproc}
    # where the time goes: CPU of each node process (its stats file, written at exit) per tick;
    # the 2 cores are shared by all of them
    cpu = {}
    for f in sorted((tmp / "run").glob("*.stats.json")):
        doc = json.loads(f.read_text())
        if "cpu_s" in doc:
            cpu[doc["node"]] = round(1e3 * doc["cpu_s"] / n, 3)
    out["cpu_ms_per_tick"] = cpu
    out["cpu_ms_per_tick_total"] = round(sum(cpu.values()), 3)
    out["published_per_tick"] = {doc_node: round(c / n, 2) for doc_node, c in _published(tmp / "run").items()}
    print(json.dumps(out, indent=1))
    return 0


def _published(run: Path) -> dict[str, float]:
    """Messages each node published over the run (all topics)."""
    out = {}
    for f in sorted(run.glob("*.stats.json")):
        doc = json.loads(f.read_text())
        out[doc["node"]] = sum(doc.get("published", {}).values())
    return out


if __name__ == "__main__":
    raise SystemExit(main())
