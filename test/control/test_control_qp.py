"""The condensed MPC QP (eqs. (45)-(49)): closed form without active constraints, KKT
conditions with active constraints, an independent dense formulation, failure handling."""
import math

import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from rfgun_ros.control.config import MpcConfig, load_mpc_config
from rfgun_ros.control.discretize import discretize
from rfgun_ros.control.linearize import I_TG, linearize
from rfgun_ros.control.mpc import PERMILLE, CondensedQp, MpcController
from rfgun_ros.loop import Measurement
from rfgun_ros.model.parameters import load_nominal

HP, HU, Q, R = 40, 4, 1.0, 0.5


@pytest.fixture(scope="module")
def model():
    return discretize(linearize(load_nominal(), llrf="constant_power"), 1.0, delays=True)


def make_qp(model, du_max=None, u_op=0.42):
    cz = np.zeros(model.n)
    cz[I_TG] = 1.0
    return CondensedQp(model.A, model.B, model.B_w, cz, HP, HU, Q, R, 0.0 - u_op, 1.0 - u_op, du_max,
                       settings=dict(eps_abs=1e-9, eps_rel=1e-9, max_iter=20000))


def simulated_theta(model, cz):
    """Step-response matrix by simulating the model for each unit move (independent of the
    matrix-power recursion in prediction_matrices)."""
    th = np.zeros((HP, HU))
    for j in range(HU):
        x = np.zeros(model.n)
        for i in range(HP):
            u = 1.0 if i >= j else 0.0
            x = model.A @ x + model.B * u
            th[i, j] = cz @ x
    return th


def test_control_theta_equals_simulated_step_responses(model):
    qp = make_qp(model)
    assert np.allclose(qp.theta, simulated_theta(model, qp.cz), rtol=1e-12, atol=1e-15)


def test_control_unconstrained_solution_is_closed_form_gain(model):
    """Small state, no active bound: OSQP's first move equals -K [x; u; w; ref] with
    K from H = Theta' Q Theta + R built from simulated step responses."""
    qp = make_qp(model)
    rng = np.random.default_rng(1)
    x = np.zeros(model.n)
    x[:6] = rng.normal(0, 1e-3, 6) * np.array([1, 10, 1, 0.001, 1, 1])
    x[6:] = x[2]
    res = qp.solve(x, 0.0, np.zeros(3), 0.0)
    assert res.info.status_val == osqp.SolverStatus.OSQP_SOLVED
    th = simulated_theta(model, qp.cz)
    # free response in mK by simulating with u = 0
    f = np.empty(HP)
    xx = x.copy()
    for i in range(HP):
        xx = model.A @ xx
        f[i] = qp.cz @ xx * 1e3
    h = Q * th.T @ th + R * np.eye(HU)
    z_closed = -np.linalg.solve(h, Q * th.T @ f)
    assert np.all(np.abs(np.tril(np.ones((HU, HU))) @ z_closed / PERMILLE) < 0.4)   # bounds inactive
    assert np.allclose(res.x, z_closed, rtol=1e-5, atol=1e-7)
    k = qp.unconstrained_gain()
    assert k @ np.concatenate([x, [0.0], np.zeros(3), [0.0]]) == pytest.approx(-z_closed[0], rel=1e-8)


def test_control_kkt_with_active_constraints(model):
    """A hot gun asks for more cooling than the valve has: bounds active; the KKT conditions
    hold to solver tolerance (stationarity, primal feasibility, complementarity, dual signs)."""
    qp = make_qp(model, du_max=0.05)
    x = np.zeros(model.n)
    x[I_TG] = 0.5
    x[2] = 0.4
    x[6:] = 0.4
    u_prev = 0.5
    g, lo, hi = qp.vectors(x, u_prev, np.zeros(3), 0.0)
    res = qp.solve(x, u_prev, np.zeros(3), 0.0)
    assert res.info.status_val == osqp.SolverStatus.OSQP_SOLVED
    z, y = res.x, res.y
    ac = qp.Ac
    az = ac @ z
    active_hi = np.isclose(az, hi, atol=1e-6)
    active_lo = np.isclose(az, lo, atol=1e-6)
    assert active_hi.any() or active_lo.any()
    assert np.max(np.abs(qp.P @ z + g + ac.T @ y)) < 1e-5 * max(1.0, np.max(np.abs(g)))   # stationarity
    assert np.all(az <= hi + 1e-6) and np.all(az >= lo - 1e-6)                             # feasibility
    inactive = ~(active_hi | active_lo)
    assert np.all(np.abs(y[inactive]) < 1e-5)                                               # complementarity
    assert np.all(y[active_hi] >= -1e-6) and np.all(y[active_lo] <= 1e-6)                   # dual signs


def dense_first_move(model, qp, x0, u_prev_dev, du_max):
    """Independent dense formulation: variables (x_1..x_Hp in mK, u_0..u_Hp-1 in permille),
    dynamics as equality constraints, u held after Hu; returns u_0 as a valve fraction."""
    x0 = x0 * 1e3
    u_prev_dev = u_prev_dev * 1e3
    du_max = du_max * 1e3
    n, hp, hu = model.n, HP, HU
    nx, nu = hp * n, hp
    nv = nx + nu
    rows, lo, hi = [], [], []
    # x_{i+1} - A x_i - B u_i = 0 (x_0 given)
    for i in range(hp):
        r = np.zeros((n, nv))
        r[:, i * n:(i + 1) * n] = np.eye(n)
        if i > 0:
            r[:, (i - 1) * n:i * n] = -model.A
        r[:, nx + i] = -model.B
        rhs = model.A @ x0 if i == 0 else np.zeros(n)
        rows.append(r)
        lo.append(rhs)
        hi.append(rhs)
    for i in range(hu, hp):  # u_i = u_{Hu-1}
        r = np.zeros((1, nv))
        r[0, nx + i] = 1
        r[0, nx + hu - 1] = -1
        rows.append(r)
        lo.append([0.0])
        hi.append([0.0])
    for i in range(hp):  # bounds
        r = np.zeros((1, nv))
        r[0, nx + i] = 1
        rows.append(r)
        lo.append([qp.u_min_dev * 1e3])
        hi.append([qp.u_max_dev * 1e3])
    for i in range(hu):  # move limits
        r = np.zeros((1, nv))
        r[0, nx + i] = 1
        if i > 0:
            r[0, nx + i - 1] = -1
        rows.append(r)
        prev = u_prev_dev if i == 0 else 0.0
        lo.append([-du_max + prev])
        hi.append([du_max + prev])
    a = np.vstack(rows)
    # cost: Q sum (1e3 T_g_i)^2 + R sum (1e3 du_i)^2
    p = np.zeros((nv, nv))
    qv = np.zeros(nv)
    for i in range(hp):
        j = i * n + I_TG
        p[j, j] += 2 * Q
    d = np.zeros((hu, nu))
    for i in range(hu):
        d[i, i] = 1
        if i > 0:
            d[i, i - 1] = -1
    p[nx:, nx:] += 2 * R * d.T @ d
    qv[nx] += -2 * R * u_prev_dev
    s = osqp.OSQP()
    s.setup(sp.csc_matrix(np.triu(p)), qv, sp.csc_matrix(a), np.concatenate(lo), np.concatenate(hi),
            verbose=False, eps_abs=1e-9, eps_rel=1e-9, max_iter=400000, polishing=False)
    res = s.solve(raise_error=False)
    assert res.info.status_val == osqp.SolverStatus.OSQP_SOLVED
    return res.x[nx] / 1e3


@pytest.mark.parametrize("tg0", [0.002, 0.3])   # inactive and active constraints
def test_control_condensed_equals_dense_first_move(model, tg0):
    du_max = 0.02
    qp = make_qp(model, du_max=du_max)
    x = np.zeros(model.n)
    x[I_TG] = tg0
    x[2] = 0.8 * tg0
    x[6:] = 0.8 * tg0
    u_prev = 0.01
    res = qp.solve(x, u_prev, np.zeros(3), 0.0)
    u_condensed = u_prev + res.x[0] / PERMILLE
    u_dense = dense_first_move(model, qp, x, u_prev, du_max)
    assert u_condensed == pytest.approx(u_dense, abs=1e-6)
    if tg0 > 0.1:
        assert abs(res.x[0] / PERMILLE) == pytest.approx(du_max, rel=1e-6)   # the move limit binds


def _meas(t=0.0, tg=61.35, valve=0.42, **kw):
    p = load_nominal()
    vals = dict(t_s=t, t_g=tg, t_1=57.374, t_2=57.374, t_3=57.478, t_4=53.417, t_cw=p.cold_water_degC,
                setpoint=p.setpoint_degC, valve_applied=valve, heater=0.1, pump=0.7, p_for_W=30000.0, t_g_true=tg)
    vals.update(kw)
    return Measurement(**vals)


def test_control_failed_solve_holds_valve_and_reports():
    cfg = load_mpc_config(variant="offset_free")
    from dataclasses import replace
    ctrl = MpcController(replace(cfg, max_iter=1, startup_average_samples=0), load_nominal())
    ctrl.reset(0.42)
    u = ctrl.update(_meas(valve=0.4321, tg=61.36))
    info = ctrl.last_info
    assert not info.ok and info.failures == 1
    assert "maximum iterations" in info.status
    assert u == 0.4321                            # held the applied valve
    u2 = ctrl.update(_meas(t=1.0, valve=u, t_g=math.nan))   # a NaN sensor does not raise either
    assert 0.0 <= u2 <= 1.0


def test_control_mpc_info_and_saturation():
    cfg = MpcConfig(variant="offset_free", disturbances=("T_cw", "Q_gun", "Q_heater", "bias_T_1", "bias_T_2"),
                    disturbance_noise={"T_cw": 0.01, "Q_gun": 10.0, "Q_heater": 5.0, "bias_T_1": 1e-5,
                                       "bias_T_2": 1e-5}, valve_max=0.43)
    ctrl = MpcController(cfg, load_nominal())
    ctrl.reset(0.42)
    ctrl.update(_meas())
    u = ctrl.update(_meas(t=1.0, t_g=61.45, t_g_true=61.45))      # 100 mK too hot: open to the bound
    info = ctrl.last_info
    assert info.ok and u == pytest.approx(0.43, abs=1e-6) and info.saturated
    assert info.predicted_t_g_degC.shape == (cfg.prediction_horizon,)
    assert set(info.disturbances) == set(cfg.disturbances)
    assert info.iterations > 0 and info.solve_time_s > 0
