"""Closed loop in lockstep, the supervised graph of `rfgun sim` (plant_sim, llrf_emulator,
supervisor, mpc_controller active, pid_controller inactive, mcap_recorder with flow control), on
the default scenario cut to ``--hours`` of plant time: real-time factor of the plant's tick loop
with the supervisor in the loop, against baselines in the same run, interleaved round by round
(the machine is shared: only ratios within one run mean something):

* ``shipped``: ``rfgun sim`` with its defaults (rclpy's EventsExecutor,
  rfgun_ros.nodes.common.make_executor; the recorder at nice 10, parameter ``mcap_recorder.nice``;
  the supervisor with issue #11's ``operating_modes``, so it answers each tick after its sensors
  and ``setpoint_ahead`` does not apply);
* ``before``: the graph as before 2026-12-20: ``RFGUN_EXECUTOR=single`` (rclpy's
  SingleThreadedExecutor), ``supervisor.setpoint_ahead=false`` and the recorder at nice 0 (151x
  measured so on 2026-12-19);
* ``events_only``: the EventsExecutor, set point not ahead, recorder nice 0 (what each change gives);
* ``recorder_nice0``: shipped, but the recorder at the loop's priority (``mcap_recorder.nice=0``);
* ``tree``: ``rfgun sim`` of another source tree with that tree's defaults (``--tree DIR``, e.g. a
  ``git worktree`` of an older commit): two versions of the code in one run. With the tree of
  289c587 (the graph before the supervisor, whose 288x issue #12 names) the ratio shipped / tree
  says whether the graph "keeps its speed" on the same machine in the same minutes;
* ``inprocess``: the same ticks in one process without messaging (rfgun_ros.loop.run_closed_loop).

Where the time goes: the CPU time of every node process per tick (from the nodes' stats files,
start-up included) and the messages each published per tick. Prints one JSON document; the
load average (os.getloadavg) before each run says how loaded the machine was.

    .venv/bin/python bench/bench_graph.py [--controller pid|mpc] [--hours 1] [--rounds 2]
        [--variants shipped recorder_nice0 tree ...] [--tree /path/to/older/checkout]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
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
from rfgun_ros.scenario import load_scenario, resolve_scenario_path


#: variant: (executor, supervisor.setpoint_ahead, recorder nice)
#: (None: not passed, the tree's own default)
VARIANTS = {"shipped": ("events", None, None), "before": ("single", False, 0), "events_only": ("events", False, 0),
            "recorder_nice0": ("events", None, 0), "tree": ("events", None, None)}


def _graph(scn: Path, run: Path, controller: str, variant: str, tree: str = "") -> dict:
    """One ``rfgun sim`` run of ``variant``; ``tree``: the source tree of the variant ``tree`` (the
    shipped settings, the code of another checkout, e.g. a ``git worktree`` of an older commit)."""
    executor, ahead, nice = VARIANTS[variant]
    env = dict(os.environ)
    if variant == "tree":
        env["PYTHONPATH"] = tree     # ahead of the editable install's finder (a meta path hook)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["ROS_DOMAIN_ID"] = str(150 + os.getpid() % 50)
    env["RFGUN_EXECUTOR"] = executor
    load = os.getloadavg()[0]
    t0 = time.monotonic()
    # cwd: the run's own directory, never a source tree (python -m puts the cwd first on sys.path:
    # from this checkout's root the variant 'tree' ran this checkout's code, not --tree's)
    res = subprocess.run([sys.executable, "-m", "rfgun_ros.cli", "sim", str(scn), "--controller", controller,
                          "--run-dir", str(run), "--no-plot", "--metrics-json", str(run / "m.json"),
                          *(["--param", f"supervisor.setpoint_ahead={str(ahead).lower()}"] if ahead is not None else []),
                          *(["--param", f"mcap_recorder.nice={nice}"] if nice is not None else [])],
                         env=env, capture_output=True, text=True, cwd=run.parent)
    total = time.monotonic() - t0
    if res.returncode != 0:
        raise SystemExit(f"rfgun sim failed ({variant}):\n{res.stdout}\n{res.stderr}")
    log = (run / "plant_sim.log").read_text()
    loop_wall = float(log.split("ticks, ")[-1].split(" s wall")[0])   # plant's own tick-loop time
    n = load_scenario(scn).n_ticks
    cpu, pub = {}, {}
    for f in sorted(run.glob("*.stats.json")):
        doc = json.loads(f.read_text())
        if "cpu_s" in doc:
            cpu[doc["node"]] = round(1e3 * doc["cpu_s"] / n, 3)
        pub[doc["node"]] = round(sum(doc.get("published", {}).values()) / n, 2)
    m = json.loads((run / "m.json").read_text())
    return {"variant": variant, "executor": executor, "setpoint_ahead": ahead,
            "rms_mK": m.get("rms_mK"), "peak_mK": m.get("peak_mK"),
            "load_avg_1min_before": round(load, 2), "loop_wall_s": round(loop_wall, 3),
            "rtf": round(n / loop_wall, 1), "ms_per_tick": round(1e3 * loop_wall / n, 3),
            "total_wall_s_incl_startup": round(total, 1), "cpu_ms_per_tick": cpu,
            "cpu_ms_per_tick_total": round(sum(cpu.values()), 3), "published_per_tick": pub}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--controller", choices=["pid", "mpc"], default="mpc")
    ap.add_argument("--hours", type=float, default=1.0, help="plant hours of the default scenario to run")
    ap.add_argument("--rounds", type=int, default=2, help="interleaved rounds of every variant")
    ap.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS))
    ap.add_argument("--tree", default="", help="source tree of the variant 'tree' (e.g. a git worktree)")
    a = ap.parse_args()
    if "tree" in a.variants:
        if not (Path(a.tree) / "rfgun_ros" / "cli.py").is_file():
            ap.error(f"--tree {a.tree!r}: not a source tree of rfgun_ros (needed by the variant 'tree')")
        where = subprocess.run([sys.executable, "-c", "import rfgun_ros; print(rfgun_ros.__file__)"],
                               env=dict(os.environ, PYTHONPATH=a.tree), cwd=tempfile.gettempdir(),
                               capture_output=True, text=True).stdout.strip()
        if not Path(where).resolve().is_relative_to(Path(a.tree).resolve()):
            ap.error(f"--tree {a.tree!r}: PYTHONPATH={a.tree} imports rfgun_ros from {where!r}, not from that tree")
        print(f"variant 'tree': rfgun_ros from {where}", file=sys.stderr)
    tmp = Path(tempfile.mkdtemp(prefix="bench_graph_"))
    doc = yaml.safe_load(resolve_scenario_path("default").read_text(encoding="utf-8"))
    doc["duration_s"] = int(a.hours * 3600)
    scn = tmp / "default_cut.yaml"
    scn.write_text(yaml.safe_dump(doc))
    sc = load_scenario(scn)
    runs: dict[str, list] = {**{v: [] for v in a.variants}, "inprocess": []}
    for r in range(a.rounds):
        for ex in a.variants:
            runs[ex].append(_graph(scn, tmp / f"{ex}_{r}", a.controller, ex, a.tree))
            print(f"round {r}: {ex} {runs[ex][-1]['rtf']}x (load {runs[ex][-1]['load_avg_1min_before']})",
                  file=sys.stderr, flush=True)
        ctrl = MpcController(load_mpc_config(), sc.model_params()) if a.controller == "mpc" \
            else PidController(PidGains())
        load = os.getloadavg()[0]
        t1 = time.monotonic()
        run_closed_loop(sc, ctrl)
        wall = time.monotonic() - t1
        runs["inprocess"].append({"load_avg_1min_before": round(load, 2), "wall_s": round(wall, 3),
                                  "rtf": round(sc.n_ticks / wall, 1), "ms_per_tick": round(1e3 * wall / sc.n_ticks, 3)})
    med = {k: statistics.median(x["rtf"] for x in v) for k, v in runs.items()}
    out = {"controller": a.controller, "scenario": f"default cut to {sc.duration_s:.0f} s", "ticks": sc.n_ticks,
           "rounds": a.rounds, "rtf_median": med,
           **{f"ratio_{v}_over_before": round(med[v] / med["before"], 2) for v in a.variants
              if "before" in med and v != "before"},
           **{f"ratio_{v}_over_inprocess": round(med[v] / med["inprocess"], 3) for v in a.variants},
           "load_avg_after": [round(x, 2) for x in os.getloadavg()], "runs": runs}
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
