"""Benchmark: 24 h of plant time, open loop, with the production Simulator (RK4, 0.5 s step,
exact delays) against a baseline in the same run.

Baseline: the same RK4 scheme written the plain way -- numpy-array states, ``np.interp`` on a
growing history for the delays -- run over 1 h and scaled to 24 h. Both are checked to agree
(max |T_g| difference printed). Prints real-time factors (plant s per wall s) and their ratio.

    .venv/bin/python bench/bench_model.py [--hours 24] [--baseline-hours 1]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from rfgun_ros.model import GunPlant, Simulator, load_nominal, trim
from rfgun_ros.model.plant import U_TCW


def inputs(op, n_ticks: int) -> list[tuple]:
    """1 s ticks at the trim point with a +0.2 K cold-water step after 10 min (hot side: stable)."""
    rows = []
    for k in range(n_ticks):
        u = list(op.inputs)
        if k >= 600:
            u[U_TCW] += 0.2
        rows.append(tuple(u))
    return rows


def production(plant, op, rows) -> tuple[float, np.ndarray]:
    t0 = time.perf_counter()
    res = Simulator(plant, op.state).run(rows, 1.0)
    return time.perf_counter() - t0, res.states[:, 0]


def baseline(plant, op, rows, h: float = 0.5) -> tuple[float, np.ndarray]:
    """Naive RK4 with numpy states and np.interp delays (same maths, no scalar fast path)."""
    t0 = time.perf_counter()
    delay = plant.total_delay_s
    x = np.array(op.state, dtype=float)
    hist_t, hist_y = [-1e9, 0.0], [x[1], x[1]]
    n_sub = round(1.0 / h)
    t = 0.0
    tg = [x[0]]
    f = plant.derivatives
    for u in rows:
        for _ in range(n_sub):
            def tin(s):
                return float(np.interp(s - delay, hist_t, hist_y))
            k1 = np.array(f(x, u, tin(t)))
            k2 = np.array(f(x + 0.5 * h * k1, u, tin(t + 0.5 * h)))
            k3 = np.array(f(x + 0.5 * h * k2, u, tin(t + 0.5 * h)))
            k4 = np.array(f(x + h * k3, u, tin(t + h)))
            x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            t += h
            hist_t.append(t)
            hist_y.append(x[1])
        tg.append(x[0])
    return time.perf_counter() - t0, np.array(tg)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=24.0)
    ap.add_argument("--baseline-hours", type=float, default=1.0)
    a = ap.parse_args()
    plant = GunPlant(load_nominal())
    op = trim(plant)
    n = int(a.hours * 3600)
    nb = int(a.baseline_hours * 3600)
    rows = inputs(op, n)
    wall, tg = production(plant, op, rows)
    wall_b, tg_b = baseline(plant, op, rows[:nb])
    rtf = n / wall
    rtf_b = nb / wall_b
    agree = float(np.max(np.abs(tg[: nb + 1] - tg_b)))
    print(f"production Simulator: {a.hours:g} h plant time in {wall:.3f} s wall  ->  real-time factor {rtf:,.0f}"
          f"  (goal: 24 h < 2 s, i.e. factor > 43,200: {'met' if n / rtf < 2.0 * n / 86400 else 'NOT met'})")
    print(f"baseline numpy RK4:   {a.baseline_hours:g} h in {wall_b:.3f} s wall  ->  real-time factor {rtf_b:,.0f}"
          f"  (24 h scaled: {86400 / rtf_b:.1f} s)")
    print(f"speed-up production / baseline: {rtf / rtf_b:.1f}x;  max |T_g difference| over the baseline span: "
          f"{agree:.2e} K")


if __name__ == "__main__":
    main()
