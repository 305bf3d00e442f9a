"""Per-step time of the recovery planner (rfgun_ros.planning.RecoveryPlanner) in recovery and in
operation, against the linear MPC step measured in the same run (issue #11 goal: planner p99 <=
50 ms in recovery; operation unchanged, p50 <= 0.15 ms: the planner's operation step adds only the
mode decision and the state estimate to the MPC's).

Two clocks: wall (``perf_counter``, what a tick's deadline sees, including preemption by other
jobs on a loaded machine) and the thread's CPU time (``thread_time``, the work of the step itself;
on the shared 2-core machine the robust figure).

    .venv/bin/python bench/bench_supervisor.py [--trip-s 1.0] [--after-s 1300] [--rig]

Default: the supervisor's planner as the node graph runs it (``make_planner``: the hot-edge ramp,
the pausing field ramp) in the graph twin (the LLRF's RF state machine pulse by pulse); ``--rig``:
the plain ``RecoveryPlanner`` on the planning rig (the figures before the hot-edge ramp).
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


def _graph_run(trip_s: float, after_s: float):
    """The graph's planner (make_planner's default) in the graph twin: per step wall and CPU (s),
    the modes, the MPC's own step in operation (wall, CPU; s)."""
    from rfgun_ros.loop import run_closed_loop
    from rfgun_ros.scenario import scenario_from_mapping
    from rfgun_ros.supervision.operating import GraphTwin, make_planner
    trip_at = 300.0
    sc = scenario_from_mapping({"format": "rfgun_ros/scenario/1", "name": "bench", "control_period_s": 1.0,
                                "duration_s": int(trip_at + trip_s + after_s), "seed": 1,
                                "llrf_model": "amplitude_loop", "sensor_noise_std_K": 0.001,
                                "rf_off": [[trip_at, trip_at + trip_s]]}, where="bench_supervisor")
    pl = make_planner(sc)
    wall, cpu, modes, mpc_wall, mpc_cpu = [], [], [], [], []
    plan, mpc_update = pl.update, pl.mpc.update

    def timed_mpc(meas):
        c0 = time.thread_time()
        v = mpc_update(meas)
        mpc_cpu.append(time.thread_time() - c0)
        mpc_wall.append(pl.mpc.last_info.step_time_s)
        return v

    def timed(m, rf=None):
        w0, c0 = time.perf_counter(), time.thread_time()
        out = plan(m, rf)
        cpu.append(time.thread_time() - c0)
        wall.append(time.perf_counter() - w0)
        modes.append(pl.mode)
        return out

    pl.update, pl.mpc.update = timed, timed_mpc
    run_closed_loop(sc, GraphTwin(pl))
    return np.array(wall), np.array(cpu), np.array(modes), np.array(mpc_wall), np.array(mpc_cpu)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trip-s", type=float, default=1.0, help="RF-off interval, s")
    ap.add_argument("--after-s", type=float, default=1300.0, help="simulated time after it, s")
    ap.add_argument("--rig", action="store_true", help="the plain RecoveryPlanner on the planning rig instead")
    a = ap.parse_args()
    if a.rig:
        pl = _Timed(load_nominal())
        lg = run_rig(Case("bench", a.trip_s, trip_at_s=300.0, after_s=a.after_s), pl)
        modes = np.array(lg.mode)
        wall, cpu = lg.step_time_s * 1e3, np.array(pl.cpu_s) * 1e3
        mpc_wall, mpc_cpu = np.array(pl.mpc_wall_s) * 1e3, np.array(pl.mpc_cpu_s) * 1e3
    else:
        w, c, modes, mw, mc = _graph_run(a.trip_s, a.after_s)
        wall, cpu, mpc_wall, mpc_cpu = w * 1e3, c * 1e3, mw * 1e3, mc * 1e3
    print("planner: " + ("RecoveryPlanner on the rig (--rig)" if a.rig else
                         "the graph's (make_planner: hot-edge ramp) in the graph twin"))
    op_mask, rec_mask = modes == OPERATION, modes != OPERATION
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
