"""Per-step time of the MPC (estimator update + QP) in a long closed-loop run with binding
constraints, against a baseline in the same run: the same QP formed (prediction matrices,
Hessian, constraints) and solved from scratch by a new OSQP instance each step.

Usage::

    .venv/bin/python bench/bench_mpc.py [--variant offset_free_ff] [--ticks 7200]

Binding constraints: the valve range is narrowed to +-0.003 around the operating point and
the scenario has the cold-water step, so the valve bound is active over long stretches
(the share of saturated steps is printed). Prints p50/p99 of both, their ratio, and the share
of the step spent inside OSQP's own solve (``info.solve_time``).
"""
from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np
import osqp
import scipy.sparse as sp

from rfgun_ros.control.config import load_mpc_config
from rfgun_ros.control.mpc import MK, MpcController, prediction_matrices
from rfgun_ros.loop import LlrfRunner, PlantRunner
from rfgun_ros.scenario import load_scenario


def scratch_solve(ctrl: MpcController, x, u_dev, w, ref):
    """Baseline: build the condensed QP and a fresh OSQP from the model, solve once."""
    qp0 = ctrl.qp
    t0 = time.perf_counter()
    phi, s, gw, theta = prediction_matrices(qp0.A, qp0.B, qp0.B_w, qp0.cz, qp0.hp, qp0.hu)
    P = 2.0 * (qp0.q * theta.T @ theta + qp0.r * np.eye(qp0.hu))
    tq = 2.0 * qp0.q * theta.T
    g = (tq @ phi * MK) @ x + (tq @ s * MK) * u_dev + (tq @ gw * MK) @ w - tq.sum(axis=1) * ref
    _, lo, hi = qp0.vectors(x, u_dev, w, ref)
    solver = osqp.OSQP()
    solver.setup(sp.csc_matrix(np.triu(P)), g, sp.csc_matrix(qp0.Ac), lo, hi, verbose=False,
                 eps_abs=ctrl.config.eps_abs, eps_rel=ctrl.config.eps_rel, polishing=False,
                 max_iter=ctrl.config.max_iter, warm_starting=False)
    res = solver.solve(raise_error=False)
    return time.perf_counter() - t0, res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variant", default="offset_free_ff")
    ap.add_argument("--ticks", type=int, default=7200)
    args = ap.parse_args()
    sc = load_scenario("cw_step")
    base = load_mpc_config(variant=args.variant)
    params = sc.model_params()
    probe = MpcController(base, params)
    cfg = replace(base, valve_min=probe.u_op - 0.003, valve_max=probe.u_op + 0.003)
    ctrl = MpcController(cfg, params)
    plant = PlantRunner(sc)
    llrf = LlrfRunner(sc, plant.params)
    ctrl.reset(plant.valve_applied)
    n = min(args.ticks, sc.n_ticks)
    step_t, solve_t, base_t, sat, diff = [], [], [], 0, []
    for k in range(n):
        m = plant.measure()
        p_avg, _ = llrf.tick(m.t_s, m.t_g_true, m.setpoint)
        t0 = time.perf_counter()
        u = ctrl.update(m)
        dt = time.perf_counter() - t0
        info = ctrl.last_info
        if k > 0:  # the first step converges the filter (start-up), not a control step
            step_t.append(dt)
            solve_t.append(info.solve_time_s)
            # baseline on the same estimated state (state after correct, before predict: recompute)
            x = ctrl.kf.x_post
            u_dev = m.valve_applied - ctrl.u_op
            w = ctrl._exo(m)
            tb, res = scratch_solve(ctrl, x, u_dev, w, (m.setpoint - ctrl.t_sp_op) * 1e3)
            base_t.append(tb)
            if res.x is not None and info.ok:
                diff.append(abs(res.x[0] - (u - min(max(m.valve_applied, cfg.valve_min), cfg.valve_max)) * 1e3))
            sat += int(info.saturated)
        plant.advance(u, p_avg)
    st = np.array(step_t) * 1e3
    bt = np.array(base_t) * 1e3
    so = np.array(solve_t) * 1e3
    p50, p99 = np.percentile(st, [50, 99])
    b50, b99 = np.percentile(bt, [50, 99])
    print(f"variant {args.variant}: Hp={cfg.prediction_horizon} Hu={cfg.control_horizon}, {ctrl.aug.n} estimator "
          f"states, {len(st)} steps, valve at a bound in {100.0 * sat / len(st):.1f} % of steps")
    print(f"MPC step (estimator + QP, warm-started, vectors updated): p50 {p50:.4f} ms  p99 {p99:.4f} ms")
    print(f"baseline (QP formed + OSQP set up + solved from scratch): p50 {b50:.4f} ms  p99 {b99:.4f} ms")
    print(f"ratio baseline / MPC: p50 {b50 / p50:.1f}x  p99 {b99 / p99:.1f}x")
    print(f"share of the MPC step inside OSQP solve (info.solve_time): median {np.median(so / st) * 100:.1f} %, "
          f"total {so.sum() / st.sum() * 100:.1f} %")
    print(f"goal p50 <= 0.15 ms: {'met' if p50 <= 0.15 else 'NOT met'}; p99 <= 0.5 ms: {'met' if p99 <= 0.5 else 'NOT met'}")
    if diff:
        print(f"first move, warm-started vs from scratch: max |difference| {max(diff):.2e} permille")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
