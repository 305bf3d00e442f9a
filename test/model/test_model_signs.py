"""Signs and physics of the nonlinear plant (Kruppa et al. 2015, Sec. 3).

Each actuator/disturbance is stepped from the trim point with everything else held (P_for held:
open loop). The immediate rates are compared with the closed forms of eqs. (6), (24), the cavity
curve with eqs. (7), (18), (19), and the tank with the exact solution of eq. (27).
"""
import math

import numpy as np
import pytest

from rfgun_ros.model import Simulator
from rfgun_ros.model import cavity
from rfgun_ros.model.plant import T1, T3, TG, TX, U_HEATER, U_PFOR, U_TCW, U_VALVE


def _step_response(plant, op, index, delta, duration_s=300):
    """States (N+1, 5) and outputs (N+1, 5) at 1 s after input ``index`` is stepped by ``delta``."""
    u = list(op.inputs)
    u[index] += delta
    return Simulator(plant, op.state).run([u] * duration_s, 1.0)


def test_valve_opening_cools_the_gun(plant, op):
    res = _step_response(plant, op, U_VALVE, +0.01)
    sp = op.state[TG]
    assert res.output("T_4")[5] < op.outputs[4]            # more cold water in the mix, eq. (31)
    assert np.all(np.diff(res.states[1:, TG]) < 0)          # T_g falls monotonically
    assert res.states[-1, TG] < sp - 0.1
    closed = _step_response(plant, op, U_VALVE, -0.01)
    assert closed.states[-1, TG] > sp                        # closing warms


def test_more_forward_power_heats_the_gun(plant, op):
    p = plant.params
    dp = 1000.0
    u = list(op.inputs)
    u[U_PFOR] += dp
    d = plant.derivatives(op.state, u, op.state[T1])
    # eq. (6) at T_g = T_g,SP (psi = 0): only the added dissipated power acts
    assert d[TG] == pytest.approx(p.coupling_ratio * dp / p.gun_heat_capacity_J_K, rel=1e-9)
    res = _step_response(plant, op, U_PFOR, dp)
    assert np.all(res.states[1:, TG] > op.state[TG])


def test_warmer_cold_water_heats_the_gun(plant, op):
    p = plant.params
    res = _step_response(plant, op, U_TCW, 0.5)
    vk = p.pump_fraction * p.pump_max_flow_m3_s
    vcw = op.valve * p.valve_max_flow_m3_s
    # T_4 rises at once by vcw/(vk+vcw) * 0.5 K (eq. (31)), the gun follows
    assert res.output("T_4")[1] - op.outputs[4] == pytest.approx(vcw / (vk + vcw) * 0.5, rel=1e-6)
    assert np.all(res.states[1:, TG] > op.state[TG])
    assert res.states[-1, TG] > op.state[TG] + 1e-3


def test_heater_heats_t3(plant, op):
    p = plant.params
    u = list(op.inputs)
    u[U_HEATER] += 0.2
    d = plant.derivatives(op.state, u, op.state[T1])
    # eq. (24) with erratum 1: + Q_h,max Delta alpha_h / (c_w rho_w V_h)
    assert d[T3] == pytest.approx(0.2 * p.heater_max_power_W / (p.water_heat_capacity_J_m3K * p.heater_volume_m3),
                                  rel=1e-9)
    res = _step_response(plant, op, U_HEATER, 0.2, duration_s=25)   # before the delayed feedback (30 s)
    # heater outlet with a held inlet: T_3 = T_3,0 + dT (1 - exp(-t V_k / V_h)), dT = Q / (c_w rho_w V_k)
    vk = p.pump_fraction * p.pump_max_flow_m3_s
    d_t = 0.2 * p.heater_max_power_W / (p.water_heat_capacity_J_m3K * vk)
    t = res.t_s
    expect = op.state[T3] + d_t * (1.0 - np.exp(-t * vk / p.heater_volume_m3))
    # RK4 on a linear lag with z = -h V_k/V_h = -0.14: local error |z|^5/120 per step, at most
    # |z|^4/(120 e) = 1.2e-6 of the step accumulated; 5e-6 leaves room
    assert np.max(np.abs(res.states[:, T3] - expect)) < 5e-6 * d_t
    assert res.states[-1, T3] > op.state[T3] + 0.9 * d_t


def test_dissipated_power_peaks_at_setpoint_and_is_even_in_detuning(plant):
    p = plant.params
    sp, p_for = p.setpoint_degC, p.forward_power_W
    alpha = p.detuning_coeff_per_K
    d = np.linspace(0.0, 0.2, 201)
    up = plant.dissipated_power(sp + d, sp, p_for)
    down = plant.dissipated_power(sp - d, sp, p_for)
    assert np.all(up == down)                                  # even: eq. (19) depends on (T_g - SP)^2
    assert up[0] == pytest.approx(p.coupling_ratio * p_for, rel=1e-15)
    assert np.all(np.diff(up) < 0)                             # strictly largest at T_g = T_g,SP
    # half power where |tan psi| = 1, i.e. |T_g - SP| = 1/|alpha| (eq. (18))
    assert plant.dissipated_power(sp + 1.0 / abs(alpha), sp, p_for) == pytest.approx(0.5 * p.coupling_ratio * p_for)
    # eq. (7) with eq. (19): P_diss = |V_cav|^2 / R_sh
    v = cavity.cavity_voltage_V(p_for, sp + d, sp, alpha, p.loaded_impedance_ohm)
    assert np.allclose(v * v / p.shunt_impedance_ohm, up, rtol=1e-13, atol=0)
    assert np.allclose(cavity.dissipated_power_W(p_for, sp + d, sp, alpha, p.coupling_ratio), up, rtol=1e-15)
    # eq. (36): average forward power of the file's pulse train is the nominal P_for
    assert cavity.average_forward_power_W(5.0e6, p.rf_flattop_s, p.rf_repetition_Hz) == pytest.approx(p_for)


def test_tank_is_a_low_pass_with_time_constant_vt_over_vk(plant, op):
    """Heater step excites the tank inlet T_3; T_x must be T_3 filtered by exp(-t V_k/V_t), eq. (27).

    The filter is applied here to the model's own T_3 samples (0.5 s grid) with the exact
    first-order-hold solution of eq. (27); the reconstruction must match T_x to 1e-4 of its
    excursion, and the best-fitting time constant must be V_t/V_k to 0.1 %.
    """
    p = plant.params
    h = 0.5
    u = list(op.inputs)
    u[U_HEATER] += 0.3
    res = Simulator(plant, op.state, step_s=h).run([u] * 1200, h)      # 600 s, about 4 tank time constants
    t3, tx = res.states[:, T3], res.states[:, TX]
    excursion = np.max(np.abs(tx - tx[0]))
    assert excursion > 0.05                                             # K: the tank did respond

    def filtered(tau):
        a = math.exp(-h / tau)
        out = np.empty_like(t3)
        out[0] = tx[0]
        for k in range(len(t3) - 1):
            s = (t3[k + 1] - t3[k]) / h
            out[k + 1] = a * (out[k] - t3[k]) + t3[k + 1] - s * tau * (1.0 - a)
        return out

    tau = p.tank_volume_m3 / (p.pump_fraction * p.pump_max_flow_m3_s)
    assert np.max(np.abs(filtered(tau) - tx)) < 1e-4 * excursion
    taus = tau * np.linspace(0.95, 1.05, 101)
    errs = [np.sum((filtered(tt) - tx) ** 2) for tt in taus]
    assert taus[int(np.argmin(errs))] == pytest.approx(tau, rel=1e-3)
    # a low pass: T_x lags T_3 and never overshoots it while T_3 rises
    rising = np.diff(t3) > 0
    assert np.all((tx[1:] <= t3[1:])[rising])
