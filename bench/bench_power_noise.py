"""Operation with a noisy LLRF power reading, the MPC's cavity-power filter on and off
(docs/recovery.md, "The fed-forward cavity power is filtered"; rfgun_ros/control/power_filter.py).

The graph twin (:class:`rfgun_ros.supervision.operating.GraphTwin`: the graph's planner and MPC in
process) with each reported power x (1 + REL N(0, 1)) per tick (bench_recovery_seeds.PowerNoise; the
plant heats with the true power). "as read" is the same planner with ``planner.mpc.power_filter =
None`` (the MPC before the filter). Figures of the true T_g against the set point after the first
120 s; "lost": the RF interlock tripped (the gun left the capture range)::

    nice -n 10 .venv/bin/python bench/bench_power_noise.py                  # the one-run table
    nice -n 10 .venv/bin/python bench/bench_power_noise.py --sweep          # six runs per level

The one-run table: the default scenario cut to 3600 s (its cold-water step at 1800 s inside),
seed 42. ``--sweep``: the default scenario (3600 s) and rf_step (1800 s, its +1 % step at 900 s),
seeds 42-44 each, median and worst. About 10 s per run of 3600 ticks. ``--speed``: the
filter's update against the MPC's own step, per tick over 1800 ticks of the default scenario
with 0.1 % noise (wall time, p50 and p99; the ratio is the figure that does not depend on the
host's load)::

    nice -n 10 .venv/bin/python bench/bench_power_noise.py --speed
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from bench_recovery_seeds import PowerNoise
from rfgun_ros.loop import run_closed_loop
from rfgun_ros.scenario import load_scenario
from rfgun_ros.supervision.operating import GraphTwin, make_planner


def run(name: str, duration_s: int, seed: int, rel: float, filtered: bool) -> dict:
    sc = dataclasses.replace(load_scenario(name), duration_s=duration_s, seed=seed)
    planner = make_planner(sc)
    if not filtered:
        planner.mpc.power_filter = None
    lg = run_closed_loop(sc, PowerNoise(GraphTwin(planner), rel, seed))
    k = lg.t_s >= 120
    e = (lg.t_g_true - lg.setpoint)[k] * 1e3
    return {"peak_mK": float(np.max(np.abs(e))), "rms_mK": float(np.sqrt(np.mean(e ** 2))),
            "travel_per_h": float(np.sum(np.abs(np.diff(lg.valve[k]))) * 3600.0 / (np.sum(k) - 1)),
            "lost": bool(np.any(np.diff(lg.rf_state_code) != 0))}


def speed() -> None:
    sc = dataclasses.replace(load_scenario("default"), duration_s=1800, seed=42)
    planner = make_planner(sc)
    mpc, filt = planner.mpc, planner.mpc.power_filter
    t_mpc: list[float] = []
    t_filt: list[float] = []
    mpc_update, filt_update = mpc.update, filt.update

    def timed_mpc(m):
        t0 = time.perf_counter()
        out = mpc_update(m)
        t_mpc.append(time.perf_counter() - t0)
        return out

    def timed_filt(p):
        t0 = time.perf_counter()
        out = filt_update(p)
        t_filt.append(time.perf_counter() - t0)
        return out

    mpc.update, filt.update = timed_mpc, timed_filt
    run_closed_loop(sc, PowerNoise(GraphTwin(planner), 0.001, 42))
    a, b = np.array(t_filt) * 1e6, np.array(t_mpc) * 1e6
    print(f"filter update: p50 {np.percentile(a, 50):.1f} us, p99 {np.percentile(a, 99):.1f} us ({a.size} calls); "
          f"MPC step (with the filter): p50 {np.percentile(b, 50):.1f} us, p99 {np.percentile(b, 99):.1f} us "
          f"({b.size} calls); ratio of the p50s {np.percentile(a, 50) / np.percentile(b, 50):.3f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sweep", action="store_true", help="six runs per noise level (median and worst)")
    ap.add_argument("--speed", action="store_true", help="the filter's time per update against the MPC step")
    args = ap.parse_args(argv)
    if args.speed:
        speed()
        return 0
    if not args.sweep:
        print("| power noise per tick | as read: peak mK | RMS mK | valve travel (strokes per h) "
              "| filtered: peak mK | RMS mK | valve travel |")
        print("|---|---:|---:|---:|---:|---:|---:|")
        for rel in (0.0, 0.0003, 0.001, 0.003, 0.01, 0.03):
            cells = []
            for filtered in (False, True):
                r = run("default", 3600, 42, rel, filtered)
                cells.append("lost | | " if r["lost"] else
                             f"{r['peak_mK']:.2f} | {r['rms_mK']:.3f} | {r['travel_per_h']:.1f}")
            print(f"| {rel * 100:g} % | " + " | ".join(cells) + " |", flush=True)
        return 0
    print("| power noise per tick | as read: RMS median (max) mK | peak median (max) mK | runs lost "
          "| filtered: RMS median (max) mK | peak median (max) mK | runs lost |")
    print("|---|---|---|---:|---|---|---:|")
    for rel in (0.001, 0.003, 0.01, 0.03):
        cells = []
        for filtered in (False, True):
            rs = [run(name, dur, seed, rel, filtered) for name, dur in (("default", 3600), ("rf_step", 1800))
                  for seed in (42, 43, 44)]
            held = [r for r in rs if not r["lost"]]
            lost = len(rs) - len(held)
            if held:
                rms = np.array([r["rms_mK"] for r in held])
                pk = np.array([r["peak_mK"] for r in held])
                cells.append(f"{np.median(rms):.2f} ({rms.max():.2f}) | {np.median(pk):.2f} ({pk.max():.1f}) | "
                             f"{lost} of {len(rs)}")
            else:
                cells.append(f"- | - | {lost} of {len(rs)}")
        print(f"| {rel * 100:g} % | " + " | ".join(cells) + " |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
