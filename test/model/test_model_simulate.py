"""Simulator: exact delays (eq. (20), (24)), the valve lag (eq. (29)) and step convergence."""
import math

import numpy as np
import pytest

from rfgun_ros.errors import ConfigError, ModelError
from rfgun_ros.model import Simulator, trim
from rfgun_ros.model.plant import T1, T3, TG, U_PFOR, U_VALVE, VALVE_FILT


def _valve_step(op, delta):
    u = list(op.inputs)
    u[U_VALVE] += delta
    return u


def test_t2_is_t1_shifted_by_exactly_td21(plant, op):
    """Open loop, valve step: T_2(t) = T_1(t - T_d21) sample for sample (eq. (20))."""
    p = plant.params
    dt = 0.5
    res = Simulator(plant, op.state, step_s=0.5).run([_valve_step(op, 0.02)] * 600, dt)
    shift = round(p.delay_21_s / dt)
    assert shift * dt == p.delay_21_s
    t1, t2 = res.output("T_1"), res.output("T_2")
    assert np.ptp(t1) > 0.1                                   # T_1 did move
    assert np.array_equal(t2[shift:], t1[:-shift])            # exactly, not approximately
    assert np.all(t2[:shift + 1] == op.state[T1])             # before: the rest history


def test_delay_off_the_grid_is_interpolated_to_fourth_order(plant, op):
    """T_d21 = 10.2 s on a 0.5 s grid: T_2 agrees with T_1 of a 0.1 s run taken 10.2 s earlier."""
    params = plant.params.replace(delay_21_s=10.2)
    pl = plant.with_params(params)
    coarse = Simulator(pl, op.state, step_s=0.5).run([_valve_step(op, 0.02)] * 600, 0.5)
    fine = Simulator(pl, op.state, step_s=0.1).run([_valve_step(op, 0.02)] * 3000, 0.1)
    # fine T_1 at t - 10.2 s for each coarse sample t = 0.5 k (102 fine samples back)
    t1_back = fine.output("T_1")[np.arange(0, 3001, 5)[21:] - 102]
    err = np.max(np.abs(coarse.output("T_2")[21:] - t1_back))
    assert err < 1e-3 * np.ptp(fine.output("T_1"))


def test_heater_sees_t1_after_td21_plus_td32(plant, op):
    """A valve step changes T_1 at once, T_3 not before T_d21 + T_d32 (eq. (24) with eq. (20))."""
    p = plant.params
    total = p.delay_21_s + p.delay_32_s
    base = Simulator(plant, op.state).run([op.inputs] * 60, 1.0)
    step = Simulator(plant, op.state).run([_valve_step(op, 0.02)] * 60, 1.0)
    t = step.t_s
    before = t <= total
    assert np.array_equal(step.states[before, T3], base.states[before, T3])   # bit for bit
    assert abs(step.states[-1, T3] - base.states[-1, T3]) > 1e-3
    assert abs(step.states[1, T1] - base.states[1, T1]) > 1e-3


def test_valve_filter_is_the_first_order_lag_of_eq_29(plant, op):
    """tilde alpha_v(t) = a_0 + da (1 - exp(-t/T_v)); with RK4 exactly a_0 + da (1 - R(z)^k)."""
    # eq. (29) does not depend on the rest; a negligible detuning coefficient keeps eq. (19) from
    # making T_g stiff as the gun cools, so no step is split and RK4's polynomial holds exactly
    plant = plant.with_params(plant.params.replace(detuning_coeff_per_K=-1e-6))
    p = plant.params
    h = 0.5
    da = 0.05
    res = Simulator(plant, op.state, step_s=h).run([_valve_step(op, da)] * 60, h)
    vf = res.states[:, VALVE_FILT]
    k = np.arange(len(vf))
    analytic = op.valve + da * (1.0 - np.exp(-k * h / p.valve_time_constant_s))
    # RK4 global error on a lag with z = -h/T_v = -1/6: <= |z|^4/(120 e) = 2.4e-6 of da
    assert np.max(np.abs(vf - analytic)) < 5e-6 * da
    z = -h / p.valve_time_constant_s
    r = 1 + z + z * z / 2 + z ** 3 / 6 + z ** 4 / 24                # RK4 stability polynomial
    assert np.allclose(vf, op.valve + da * (1.0 - r ** k), rtol=0, atol=1e-13)


def _cold_water_run(plant, step_s, amplitude_loop, feedforward):
    """2 h, 1 s ticks, default-scenario cold-water step +0.5 K at 1800 s, valve fixed (or fed forward).

    ``amplitude_loop``: P_for for the tick = P_0 (1 + tan^2 psi(T_g(t_k))) with the detuning held
    (|V_cav| kept, docs/model.md "Detuning over a tick"); otherwise P_for = P_0 held (open loop).
    """
    p = plant.params
    v_before = trim(plant).valve
    v_after = trim(plant, cold_water_degC=p.cold_water_degC + 0.5).valve if feedforward else v_before
    sim = Simulator(plant, trim(plant).state, step_s=step_s)
    t_g = np.empty(7201)
    for k in range(7200):
        t_g[k] = sim.x[TG]
        t_cw = p.cold_water_degC + (0.5 if k >= 1800 else 0.0)
        tp = p.detuning_coeff_per_K * (sim.x[TG] - p.setpoint_degC)
        p_for = p.forward_power_W * (1.0 + tp * tp) if amplitude_loop else p.forward_power_W
        u = (p.setpoint_degC, p_for, p.heater_fraction, v_after if k >= 1800 else v_before, t_cw, p.pump_fraction)
        sim.step(u, 1.0, detune_degC=sim.x[TG] if amplitude_loop else None)
    t_g[-1] = sim.x[TG]
    return t_g


@pytest.mark.parametrize("amplitude_loop, feedforward", [(False, False), (True, True)])
def test_halving_the_step_changes_a_2h_trajectory_by_less_than_1e_5_K(plant, amplitude_loop, feedforward):
    """Convergence of the default 0.5 s RK4 step.

    Bound: max_t |T_g(h = 0.5 s) - T_g(h = 0.25 s)| < 1e-5 K over 2 h with the default
    scenario's cold-water step (+0.5 K at 30 min). Justification: RK4 is 4th order, so the error of
    the 0.5 s step is about 16/15 of this difference; 1e-5 K is 1 % of the 1 mK sensor noise and
    1e-3 of the 0.01 K tolerance, so the integration error is invisible in every measurement. The
    step is limited by the fastest time constants (pipes V_c/dot V_g = 2.7 s, valve 3 s, heater
    3.6 s: |z| <= 0.37 per 0.5 s step) and by the hot-side stiffness of eq. (19) when P_for is held
    (docs/model.md "Step size"). The observed ratio diff(1, 0.5)/diff(0.5, 0.25) must also show
    at least 3rd-order convergence (4th order: 16).
    Cases: open loop with P_for held (T_g settles 6 mK hot: self-regulated, eq. (19)); amplitude
    loop (P_diss held, unsaturated) with the valve fed forward to the new trim.
    """
    r = {h: _cold_water_run(plant, h, amplitude_loop, feedforward) for h in (1.0, 0.5, 0.25)}
    assert np.ptp(r[0.5]) > 1e-3                               # the disturbance did act (K)
    d_half = np.max(np.abs(r[0.5] - r[0.25]))
    d_one = np.max(np.abs(r[1.0] - r[0.5]))
    assert d_half < 1e-5
    assert d_one / d_half > 8.0


def test_large_forward_power_step_with_held_power_is_step_independent(plant, op):
    """With P_for held, eq. (19) makes T_g stiff on the hot side (tau = C_g (1+tan^2)^2 /
    (2 R_L/R_sh P_for alpha^2 dT), 0.1 s at 20 mK); the simulator splits such steps, so the
    0.5 s and the 0.05 s grid agree (before the split, 0.5 s landed on a spurious fixed point)."""
    u = list(op.inputs)
    u[U_PFOR] += 10000.0
    coarse = Simulator(plant, op.state, step_s=0.5).run([u] * 60, 1.0)
    fine = Simulator(plant, op.state, step_s=0.05).run([u] * 60, 1.0)
    assert abs(coarse.states[-1, TG] - fine.states[-1, TG]) < 1e-4


def test_simulator_refuses_bad_calls(plant, op):
    sim = Simulator(plant, op.state)
    with pytest.raises(ConfigError, match="0.7"):
        sim.step(op.inputs, 0.7)                   # not a multiple of the 0.5 s step
    with pytest.raises(ModelError):
        sim.step([math.nan, *op.inputs[1:]], 1.0)
    with pytest.raises(ModelError):
        Simulator(plant, op.state[:4])
    with pytest.raises(ConfigError, match="step"):
        Simulator(plant, op.state, step_s=0.0)
    with pytest.raises(ConfigError, match=r"\(N, 6\)"):
        sim.run(np.zeros((3, 5)), 1.0)
    short = plant.with_params(plant.params.replace(delay_21_s=0.0, delay_32_s=0.1))
    with pytest.raises(ConfigError, match="delay"):
        Simulator(short, op.state)                 # delays shorter than the step's look-ahead
