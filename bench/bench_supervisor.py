"""Per-step time of the recovery planner (rfgun_ros.planning.RecoveryPlanner) in recovery and in
operation, against the linear MPC step measured in the same run (issue #11 goal: planner p99 <=
50 ms in recovery; operation unchanged, p50 <= 0.15 ms: the planner's operation step adds only the
mode decision and the state estimate to the MPC's).

Two clocks: wall (``perf_counter``, what a tick's deadline sees, including preemption by other
jobs on a loaded machine) and the thread's CPU time (``thread_time``, the work of the step itself;
on the shared 2-core machine the robust figure).

    .venv/bin/python bench/bench_supervisor.py [--trip-s 1.0] [--after-s 1300]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from rfgun_ros.model.parameters import load_nominal
from rfgun_ros.planning.planner import OPERATION, RecoveryPlanner
from rfgun_ros.planning.rig import Case, run_rig


class _Timed(RecoveryPlanner):
    """Records the CPU time of every step and, in operation, the MPC's own step (wall and CPU)."""

    def __init__(self, params):
        super().__init__(params)
        self.cpu_s: list[float] = []
        self.mpc_wall_s: list[float] = []
        self.mpc_cpu_s: list[float] = []

    def update(self, m, rf=None):
        c0 = time.thread_time()
        out = super().update(m, rf)
        self.cpu_s.append(time.thread_time() - c0)
        return out

    def _operation(self, m):
        mpc_update = self.mpc.update
        c = [0.0]

        def timed(meas):
            c0 = time.thread_time()
            v = mpc_update(meas)
            c[0] = time.thread_time() - c0
            return v

        self.mpc.update = timed
        try:
            out = super()._operation(m)
        finally:
            del self.mpc.update
        self.mpc_wall_s.append(self.mpc.last_info.step_time_s)
        self.mpc_cpu_s.append(c[0])
        return out


def _line(name: str, arr_ms: np.ndarray) -> str:
    return (f"{name:34s} p50 {np.percentile(arr_ms, 50):8.3f} ms   p99 {np.percentile(arr_ms, 99):8.3f} ms   "
            f"max {arr_ms.max():8.3f} ms")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trip-s", type=float, default=1.0, help="RF-off interval, s")
    ap.add_argument("--after-s", type=float, default=1300.0, help="simulated time after it, s")
    a = ap.parse_args()
    pl = _Timed(load_nominal())
    lg = run_rig(Case("bench", a.trip_s, trip_at_s=300.0, after_s=a.after_s), pl)
    modes = np.array(lg.mode)
    op_mask, rec_mask = modes == OPERATION, modes != OPERATION
    wall = lg.step_time_s * 1e3
    cpu = np.array(pl.cpu_s) * 1e3
    mpc_wall, mpc_cpu = np.array(pl.mpc_wall_s) * 1e3, np.array(pl.mpc_cpu_s) * 1e3
    print(f"ticks: {len(wall)} ({op_mask.sum()} operation, {rec_mask.sum()} standby/recovery)")
    for clock, st, mpc in (("wall", wall, mpc_wall), ("CPU", cpu, mpc_cpu)):
        print(_line(f"planner, recovery/standby ({clock})", st[rec_mask]))
        print(_line(f"planner, operation ({clock})", st[op_mask]))
        print(_line(f"linear MPC step, same run ({clock})", mpc))
    for clock, st, mpc in (("wall", wall, mpc_wall), ("CPU", cpu, mpc_cpu)):
        ratio = np.percentile(st[op_mask], 50) / np.percentile(mpc, 50)
        print(f"{clock:4s}: operation p50 planner / p50 MPC = {ratio:.2f}; "
              f"recovery p99 / MPC p99 = {np.percentile(st[rec_mask], 99) / np.percentile(mpc, 99):.0f}")


if __name__ == "__main__":
    main()
