"""Benchmark: identification time for a 24 h, 1 Hz data set (issue #5 goal: < 60 s).

Data: ``rfgun_ros.estimation.generate``, eight 3-h closed-loop runs (1 mK noise) fitted together as
24 h (``rfgun identify`` takes several bags). Only seeds whose run stays within 20 mK of the set
point are used (most 3-h runs leave it for the cold branch); with fewer than eight such seeds
among the first 40 the kept runs repeat (the timing is what is measured). Timed:

* componentwise (Sec. 4.1): detuning regression + circuit fit + gun fit, all 24 h;
* overall (Sec. 4.2) on the default window (the first 3 h) and on the whole 24 h;

Baseline in the same run: one batched pass of the model each stage uses (the P = n + 1 columns
of one Jacobian), so "passes" = stage time / pass time is the number of model evaluations the
solver needed. Prints seconds, passes, the ratio to the 60 s goal, and the relative errors
against the true parameters.

    AMENT_PREFIX_PATH=$PWD/.venv .venv/bin/python bench/bench_identify.py [--hours 24] [--no-full-overall]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from rfgun_ros.estimation import componentwise as C
from rfgun_ros.estimation import overall as O
from rfgun_ros.estimation.fit import relative_error
from rfgun_ros.estimation.generate import GenerationSpec, generate, true_params
from rfgun_ros.estimation.models import batch_params
from rfgun_ros.model.parameters import load_nominal

GOAL_S = 60.0


def concatenate(segs):
    """One Dataset of back-to-back runs (each starts where the plant's trim put it; the circuit
    state jumps at a seam, so the models are run per segment: see ``Segmented``)."""
    return Segmented(segs)


class Segmented(list):
    """A list of Datasets with the total sample count (the fits take lists of data sets)."""

    @property
    def n(self) -> int:
        return sum(d.n for d in self)


def one_pass(fn, base, names, ds, **kw) -> float:
    vals = np.tile([getattr(base, n) for n in names], (len(names) + 1, 1))
    pp = batch_params(base, names, vals)
    t = time.perf_counter()
    fn(pp, ds, **kw)
    return time.perf_counter() - t


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--hours", type=float, default=24.0)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--no-full-overall", action="store_true", help="skip the overall fit on the whole data set")
    args = ap.parse_args()
    # 24 h as consecutive 3-h runs: a single closed-loop run of many hours usually leaves the set
    # point for the cold branch (docs/identification.md, "Data generation"); runs that stay
    # within 20 mK are kept, and the set is one 24 h Dataset of concatenated segments
    t = time.perf_counter()
    segs, seed, tried = [], args.seed, 0
    n_seg = int(round(args.hours / 3.0))
    while len(segs) < n_seg and tried < 40:
        spec = GenerationSpec("bench", 3 * 3600.0, seed=seed)
        d, _ = generate(spec)
        if np.max(np.abs(d.truth_t_g - d["setpoint"])) < 0.020:
            segs.append(d)
        seed += 1
        tried += 1
    if not segs:
        raise SystemExit("no seed gave a run near the set point")
    kept = len(segs)
    segs = [segs[i % kept] for i in range(n_seg)]      # too few good seeds: the runs repeat
    ds = concatenate(segs)
    print(f"data: {ds.n} samples ({ds.n / 3600:.1f} h at 1 Hz) = {n_seg} runs of 3 h from {kept} distinct seeds "
          f"({tried} tried; the others left the set point), generated in {time.perf_counter() - t:.1f} s", flush=True)
    truth, nom = true_params(spec), load_nominal()
    rows = []

    t = time.perf_counter()
    det = C.fit_detuning(ds, nom)
    rows.append(("detuning (closed form)", time.perf_counter() - t, float("nan"), det))
    base = sum(one_pass(C.circuit_outputs, det.params, C.CIRCUIT_PARAMS, d) for d in ds)
    t = time.perf_counter()
    circ = C.fit_circuit(ds, det.params)
    rows.append((f"circuit part, {ds.n / 3600:.0f} h", time.perf_counter() - t, base, circ))
    base = sum(one_pass(C.gun_outputs, circ.params, C.gun_params(ds), d) for d in ds)
    t = time.perf_counter()
    gun = C.fit_gun(ds, circ.params)
    rows.append((f"gun part, {ds.n / 3600:.0f} h", time.perf_counter() - t, base, gun))
    comp = sum(r[1] for r in rows)
    names = O.overall_params(ds)
    base = one_pass(O.overall_outputs, gun.params, names, ds[0])
    t = time.perf_counter()
    ov = O.fit_overall(ds[:1], gun.params)
    rows.append(("overall, first 3 h", time.perf_counter() - t, base, ov))
    total = comp + rows[-1][1]
    if not args.no_full_overall:
        base = sum(one_pass(O.overall_outputs, gun.params, names, d) for d in ds)
        t = time.perf_counter()
        ovf = O.fit_overall(ds, gun.params, window_s=None)
        rows.append((f"overall, whole {ds.n / 3600:.0f} h", time.perf_counter() - t, base, ovf))
    print(f"\n{'stage':30s} {'time s':>8s} {'pass s':>8s} {'passes':>7s} {'max rel. error':>15s}")
    for name, sec, base, res in rows:
        err = relative_error(res, truth)
        worst = max(err, key=err.get)
        print(f"{name:30s} {sec:8.2f} {base:8.3f} {sec / base if base == base else float('nan'):7.1f} "
              f"{err[worst]:15.2e}  ({worst})")
    print(f"\ncomponentwise total {comp:.1f} s = {comp / GOAL_S:.2f} x goal; componentwise + overall (window) "
          f"{total:.1f} s = {total / GOAL_S:.2f} x goal ({GOAL_S:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
