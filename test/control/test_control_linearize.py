"""Linearization (eqs. (41)-(44)) against finite differences; ZOH discretization against
scipy.signal.cont2discrete and an ODE solver; the shift-register delays against the nonlinear
simulator (exact delays, Hermite history)."""
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.signal import cont2discrete

from rfgun_ros.control.discretize import discretize
from rfgun_ros.control.linearize import I_T1, I_TG, I_VF, finite_difference_jacobians, linearize
from rfgun_ros.errors import ConfigError
from rfgun_ros.model.parameters import load_nominal
from rfgun_ros.model.plant import GunPlant
from rfgun_ros.model.simulate import Simulator


@pytest.fixture(scope="module")
def params():
    return load_nominal()


@pytest.mark.parametrize("llrf", ["fit", "constant_power"])
def test_control_jacobians_match_finite_differences(params, llrf):
    lin = linearize(params, llrf=llrf)
    fd = finite_difference_jacobians(params, lin.op, llrf)
    for name, a, b in zip(("A", "B", "B_w", "B_in", "C", "D_w"), (lin.A, lin.B, lin.B_w, lin.B_in, lin.C, lin.D_w), fd):
        scale = max(np.max(np.abs(b)), 1e-12)
        assert np.allclose(a, b, rtol=1e-6, atol=1e-7 * scale), name


def test_control_llrf_fit_enters_as_eq40(params):
    """eq. (40): x_LLRF -> K_LLRF alpha (T_g - T_sp) with time constant T_LLRF; P_diss gains x_LLRF."""
    lin = linearize(params, llrf="fit")
    p = params
    assert lin.A[1, 1] == pytest.approx(-1.0 / p.llrf_fit_time_constant_s)
    assert lin.A[1, I_TG] == pytest.approx(p.llrf_fit_gain_W * p.detuning_coeff_per_K / p.llrf_fit_time_constant_s)
    assert lin.A[I_TG, 1] == pytest.approx(p.coupling_ratio / p.gun_heat_capacity_J_K)
    with pytest.raises(ConfigError, match="llrf"):
        linearize(params, llrf="magic")


def test_control_static_gain_constant_power_matches_trim(params):
    """Static valve -> T_g gain of the linear model vs. two nonlinear trim points: a change of
    cold-water temperature needs a valve change; with T_g held at SP the linear model must
    predict zero T_g change for that pair (dT_g = g_u dvalve + g_cw dT_cw = 0)."""
    from rfgun_ros.model.trim import trim
    lin = linearize(params, llrf="constant_power")
    dm = discretize(lin, 1.0)
    g = dm.dc_gain()
    plant = GunPlant(params)
    d = 0.01
    v_hi = trim(plant, cold_water_degC=params.cold_water_degC + d).valve
    v_lo = trim(plant, cold_water_degC=params.cold_water_degC - d).valve
    dv_dtcw = (v_hi - v_lo) / (2 * d)
    assert g[0, 0] * dv_dtcw + g[0, 1] == pytest.approx(0.0, abs=1e-6 * abs(g[0, 1]))
    assert -45 < g[0, 0] < -35   # about -41 K per unit valve


def test_control_zoh_matches_cont2discrete(params):
    lin = linearize(params, llrf="fit")
    ts = 1.0
    dm = discretize(lin, ts, delays=False)
    bb = np.column_stack([lin.B, lin.B_w])
    ad, bd, _, _, _ = cont2discrete((lin.a_delay_free(), bb, lin.C, np.zeros((5, 4))), ts, method="zoh")
    assert np.allclose(dm.A, ad, rtol=1e-10, atol=1e-13)
    assert np.allclose(dm.B, bd[:, 0], rtol=1e-10, atol=1e-13)
    assert np.allclose(dm.B_w, bd[:, 1:], rtol=1e-10, atol=1e-16)


def test_control_zoh_step_matches_ode_solution(params):
    """Discrete step response equals the continuous solution at the sample instants."""
    lin = linearize(params, llrf="constant_power")
    a = lin.a_delay_free()
    dm = discretize(lin, 2.0, delays=False)
    x = np.zeros(6)
    xs = []
    for _ in range(30):
        x = dm.A @ x + dm.B * 1e-3
        xs.append(x.copy())
    sol = solve_ivp(lambda t, z: a @ z + lin.B * 1e-3, (0, 60), np.zeros(6), t_eval=np.arange(2.0, 61.0, 2.0),
                    rtol=1e-11, atol=1e-14, method="LSODA")
    assert np.allclose(np.array(xs), sol.y.T, rtol=1e-6, atol=1e-10)


def test_control_shift_register_delays_match_nonlinear_simulator(params):
    """A 0.001 valve step: the delayed discrete model follows the nonlinear simulator (exact
    delays) over the recirculation (30 s) much better than the paper's delay-free model."""
    lin = linearize(params, llrf="constant_power")
    plant = GunPlant(params)
    op = lin.op
    sim = Simulator(plant, op.state, step_s=0.5)
    n = 400
    du = 1e-3
    tg_nl, t2_nl = [], []
    for _ in range(n):
        # physical LLRF: forward power for the detuning at the tick start, |V_cav| held, so
        # P_diss stays P_for,0 (eq. (15)); the linear model with llrf='constant_power' assumes that
        tp = params.detuning_coeff_per_K * (sim.x[0] - op.inputs[0])
        u = list(op.inputs)
        u[1] = op.inputs[1] * (1 + tp * tp)
        u[3] = op.valve + du
        sim.step(u, 1.0, detune_degC=sim.x[0])
        y = sim.outputs(u)
        tg_nl.append(y[0] - op.outputs[0])
        t2_nl.append(y[2] - op.outputs[2])
    tg_nl, t2_nl = np.array(tg_nl), np.array(t2_nl)
    errs = {}
    for delays in (True, False):
        dm = discretize(lin, 1.0, delays=delays)
        x = np.zeros(dm.n)
        y = []
        for _ in range(n):
            x = dm.A @ x + dm.B * du
            y.append(dm.C @ x)
        y = np.array(y)
        errs[delays] = (np.max(np.abs(y[:, 0] - tg_nl)), np.max(np.abs(y[:, 2] - t2_nl)))
    amp = np.max(np.abs(tg_nl))
    assert amp > 0.02                          # tens of mK for 0.001: a real response
    assert errs[True][0] < 0.01 * amp          # within 1 % with the delays
    assert errs[True][0] < 0.3 * errs[False][0]
    assert errs[True][1] < 0.3 * errs[False][1]  # the sensor T_2 = T_1(t - T_d21) especially


def test_control_delay_registers_structure(params):
    lin = linearize(params)
    dm = discretize(lin, 1.0, delays=True)
    n_d = round(params.delay_21_s + params.delay_32_s)
    assert dm.n == 6 + n_d and dm.n_delay == n_d
    assert dm.A[6, I_T1] == 1.0 and dm.A[7, 6] == 1.0            # s_1 <- T_1, s_2 <- s_1
    assert dm.C[2, 6 + round(params.delay_21_s) - 1] == 1.0       # T_2 = T_1[k - T_d21/Ts]
    assert dm.B[I_VF] > 0
