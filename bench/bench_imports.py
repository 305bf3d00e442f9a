"""CPU cost of starting a node process: importing each node module in a fresh interpreter.

Every graph run (``rfgun sim``, each graph test) starts six or seven node processes, and each
imports its module before it does anything: on two cores that import is a large part of a short
run's cost. Measured as the child's CPU time (user + system, ``resource.getrusage``, less
sensitive to a loaded machine than wall time), median of ``--repeats`` fresh processes, and as
a ratio to the baseline in the same run: a process that imports only rclpy and the message
packages every node uses (the floor no node can go below).

    .venv/bin/python bench/bench_imports.py [--repeats 5]
"""
from __future__ import annotations

import argparse
import resource
import statistics
import subprocess
import sys

BASELINE = "import rclpy, rclpy.node, sensor_msgs.msg, diagnostic_msgs.msg"
MODULES = ("plant_sim", "llrf_emulator", "pid_controller", "mpc_controller", "supervisor", "mcap_recorder",
           "mcap_player", "epics_gateway")


def child_cpu_s(code: str) -> float:
    """CPU s (user + system) of one fresh interpreter running ``code``."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run([sys.executable, "-c", code], check=True)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="fresh processes per module (median)")
    args = ap.parse_args()
    base = statistics.median(child_cpu_s(BASELINE) for _ in range(args.repeats))
    print(f"baseline (rclpy + message packages): {base * 1e3:6.0f} ms CPU")
    print(f"{'module':<16} {'ms CPU':>7} {'x baseline':>11}  scipy imported")
    for name in MODULES:
        code = f"import sys, rfgun_ros.nodes.{name}; sys.exit(10 if 'scipy' in sys.modules else 0)"
        times, scipy = [], False
        for _ in range(args.repeats):
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            rc = subprocess.run([sys.executable, "-c", code]).returncode
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            if rc not in (0, 10):
                print(f"{name}: import failed (exit code {rc})", file=sys.stderr)
                return 1
            scipy = rc == 10
            times.append((after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime))
        t = statistics.median(times)
        print(f"{name:<16} {t * 1e3:7.0f} {t / base:11.2f}  {'yes' if scipy else 'no'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
