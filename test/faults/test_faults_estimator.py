"""Faults inside the MPC (pure, in-process): sensor gaps in the Kalman filter and solver failures.

* A missing sensor (NaN) is left out of the measurement update: the gain for the sensors present
  is the Kalman gain of the reduced output set, which equals the limit of the full gain when the
  missing sensor's noise variance goes to infinity (an independent closed form); with every
  sensor missing the filter predicts (x[k|k] = x[k|k-1]).
* Through a 30 s gap of T_1..T_4 the offset-free MPC keeps controlling (as well as without the
  gap, within 1 mK).
* A failed or timed-out solve uses the next move of the previous plan (shifted by one sample), then
  holds the applied valve; each failure is counted and reported in ``last_info``.
"""
from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest

from rfgun_ros.control.config import load_mpc_config
from rfgun_ros.control.mpc import PERMILLE, MpcController
from rfgun_ros.loop import run_closed_loop
from rfgun_ros.model.parameters import load_nominal
from rfgun_ros.scenario import load_scenario


@pytest.fixture(scope="module")
def mpc():
    return MpcController(load_mpc_config(variant="offset_free"), load_nominal())


def test_partial_gain_is_the_infinite_noise_limit(mpc):
    kf = mpc.kf
    np.testing.assert_allclose(kf.gain_for(np.ones(5, bool)), kf.L, rtol=1e-10, atol=1e-14)
    c, p = kf.model.C, kf.P_prior
    for missing in ([1], [0], [1, 2, 3], [0, 4]):
        mask = np.ones(5, bool)
        mask[missing] = False
        r_big = kf.R.copy()
        for i in missing:
            r_big[i, i] = 1e12                      # K^2: the sensor carries no information
        l_full = p @ c.T @ np.linalg.inv(c @ p @ c.T + r_big)
        np.testing.assert_allclose(kf.gain_for(mask), l_full[:, mask], rtol=1e-6, atol=1e-12)
        assert np.max(np.abs(l_full[:, ~mask])) < 1e-6 * np.max(np.abs(l_full[:, mask]))


def test_correct_skips_missing_outputs(mpc):
    kf = mpc.kf
    kf.reset(np.linspace(-1e-3, 1e-3, kf.model.n))
    w = np.zeros(3)
    y = np.array([0.002, -0.001, 0.0005, 0.001, -0.002])
    x_prior = kf.x_prior.copy()
    # a missing sensor's value does not matter at all
    y1, y2 = y.copy(), y.copy()
    y1[2], y2[2] = math.nan, math.inf
    kf.x_prior = x_prior.copy()
    a = kf.correct(y1, w).copy()
    kf.x_prior = x_prior.copy()
    b = kf.correct(y2, w).copy()
    np.testing.assert_array_equal(a, b)
    innov = (y - kf.model.C @ x_prior - kf.model.D_w @ w)
    mask = np.isfinite(y1)
    np.testing.assert_allclose(a, x_prior + kf.gain_for(mask) @ innov[mask], rtol=1e-12, atol=1e-15)
    # all missing: the prediction is kept
    kf.x_prior = x_prior.copy()
    np.testing.assert_array_equal(kf.correct(np.full(5, math.nan), w), x_prior)


class _Gap:
    """Controller wrapper: the named sensors read NaN for gap_s seconds from t0_s."""

    def __init__(self, inner, names, t0_s, gap_s):
        self.inner, self.names, self.t0, self.t1 = inner, names, t0_s, t0_s + gap_s

    def reset(self, valve):
        self.inner.reset(valve)

    def update(self, m):
        if self.t0 <= m.t_s < self.t1:
            m = dataclasses.replace(m, **{n: math.nan for n in self.names})
        return self.inner.update(m)


def test_mpc_predicts_through_a_gap_of_the_water_sensors():
    sc = load_scenario("short")
    sc = dataclasses.replace(sc, duration_s=300.0) if dataclasses.is_dataclass(sc) else sc
    cfg = load_mpc_config(variant="offset_free")
    ref = run_closed_loop(sc, MpcController(cfg, sc.model_params()))
    gap = run_closed_loop(sc, _Gap(MpcController(cfg, sc.model_params()), ("t_1", "t_2", "t_3", "t_4"), 40.0, 30.0))
    n = min(len(ref.t_s), len(gap.t_s))
    # identical before the gap; through the gap (only T_g and T_cw measured) and after it the loop
    # keeps T_g as close to the set point as the gap-free run, within 1 mK, also through the
    # cold-water step at 120 s (50 s after the gap)
    k0 = int(np.searchsorted(ref.t_s, 40.0))
    np.testing.assert_array_equal(gap.valve[:k0], ref.valve[:k0])
    err_ref = np.abs(ref.t_g_true[:n] - ref.setpoint[:n])
    err_gap = np.abs(gap.t_g_true[:n] - gap.setpoint[:n])
    assert np.max(err_gap) < np.max(err_ref) + 1e-3, (np.max(err_gap), np.max(err_ref))
    assert not np.array_equal(gap.valve[k0:k0 + 30], ref.valve[k0:k0 + 30])   # the gap did change inputs


def _failed():
    info = SimpleNamespace(status="failed (test)", status_val=-999, solve_time=0.0, polish_time=0.0,
                           run_time=0.0, iter=0)
    return SimpleNamespace(x=None, info=info)


def test_failed_solve_uses_shifted_plan_then_holds(monkeypatch):
    sc = load_scenario("short")
    ctrl = MpcController(load_mpc_config(variant="offset_free"), sc.model_params())
    from rfgun_ros.loop import LlrfRunner, PlantRunner
    plant, llrf = PlantRunner(sc), LlrfRunner(sc)
    ctrl.reset(plant.valve_applied)
    for _ in range(130):                      # past the cold-water step: the plan has real moves
        m = plant.measure()
        p, _ = llrf.tick(m.t_s, m.t_g_true, m.setpoint)
        plant.advance(ctrl.update(m), p)
    plan = ctrl._plan.copy()
    hu = len(plan)
    assert hu == ctrl.config.control_horizon and np.max(np.abs(plan[1:])) > 0
    monkeypatch.setattr(ctrl.qp, "solve", lambda *a, **k: _failed())
    for i in range(1, hu + 2):
        m = plant.measure()
        u_prev = plant.valve_applied
        u = ctrl.update(m)
        info = ctrl.last_info
        assert not info.ok and info.failures == i
        if i < hu:
            assert info.fallback == "shifted_plan"
            assert u == pytest.approx(min(max(u_prev + plan[i] / PERMILLE, 0.0), 1.0), abs=1e-15)
        else:
            assert info.fallback == "hold" and u == u_prev
        p, _ = llrf.tick(m.t_s, m.t_g_true, m.setpoint)
        plant.advance(u, p)


def test_solver_time_limit_counts_as_failure():
    sc = load_scenario("short")
    ctrl = MpcController(dataclasses.replace(load_mpc_config(variant="offset_free"), startup_average_samples=0), sc.model_params(),
                         time_limit_s=1e-9)
    from rfgun_ros.loop import PlantRunner
    plant = PlantRunner(sc)
    ctrl.reset(plant.valve_applied)
    m = plant.measure()
    u = ctrl.update(m)
    assert not ctrl.last_info.ok and "time limit" in ctrl.last_info.status
    assert ctrl.last_info.fallback == "hold" and u == plant.valve_applied
