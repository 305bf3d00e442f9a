"""Steady state of the plant (Kruppa et al. 2015, eqs. (1)-(31), (32) with dx/dt = 0).

Independent answers: the heat balances are recomputed here from the parameter file with the
paper's equations (not with :class:`HeatFlows`), and the trim point is checked by free
simulation with the delay buffers, not by the trim solver's own residual.
"""
import math

import pytest

from rfgun_ros.errors import ModelError
from rfgun_ros.model import Simulator, trim
from rfgun_ros.model.plant import T1, T3, TG, TX, VALVE_FILT

# operating points: (P_for W, T_cw degC, alpha_h, alpha_p); all have the valve inside (0, 1)
OPERATING_POINTS = [
    (30000.0, 40.0, 0.1, 0.7),   # nominal (parameter file)
    (25000.0, 40.0, 0.1, 0.7),
    (30000.0, 38.0, 0.1, 0.7),
    (30000.0, 40.0, 0.5, 0.7),
    (30000.0, 40.0, 0.1, 0.95),
    (20000.0, 45.0, 0.0, 0.5),
]


@pytest.mark.parametrize("p_for, t_cw, a_h, a_p", OPERATING_POINTS)
def test_trim_lands_on_setpoint_and_heat_balance_closes(plant, p_for, t_cw, a_h, a_p):
    p = plant.params
    op = trim(plant, forward_power_W=p_for, cold_water_degC=t_cw, heater_fraction=a_h, pump_fraction=a_p)
    t_g, t_1, vf, t_x, t_3 = op.state
    assert t_g == p.setpoint_degC                       # T_g = T_g,SP exactly
    assert 0.0 < op.valve < 1.0
    assert vf == pytest.approx(op.valve, abs=1e-12)     # eq. (29) in steady state
    cw = p.water_specific_heat_J_kgK * p.water_density_kg_m3
    vk = a_p * p.pump_max_flow_m3_s                     # eq. (25)
    vcw = op.valve * p.valve_max_flow_m3_s              # eq. (28)
    p_diss = p.loaded_impedance_ohm / p.shunt_impedance_ohm * p_for   # eqs. (7), (19), psi = 0
    q_h = a_h * p.heater_max_power_W                    # eq. (22)
    loss_gun = p.k_gun_env_W_K * (t_g - p.env_temperature_degC)
    loss_pipe = p.k_pipe_env_W_K * (t_1 - p.env_temperature_degC)
    carried = cw * vcw * (t_1 - t_cw)   # leaves at T_1 to the reservoir, comes back at T_cw
    # overall balance, eq. (1): supplied = discharged, to 1e-9 relative
    assert abs(p_diss + q_h - loss_gun - loss_pipe - carried) < 1e-9 * p_diss
    # component balances
    assert abs(p_diss + p.k_pipe_gun_W_K * (t_1 - t_g) - loss_gun) < 1e-9 * p_diss          # eq. (5)
    assert abs(cw * vk * (t_3 - t_1) - q_h) < 1e-9 * p_diss                                  # eq. (23), T_2 = T_1
    assert t_x == pytest.approx(t_3, abs=1e-9)                                               # eq. (27)
    t_4 = (vk * t_x + vcw * t_cw) / (vk + vcw)                                                # eq. (31)
    assert op.outputs[4] == pytest.approx(t_4, abs=1e-12)
    assert abs(cw * (vk + vcw) * (t_1 - t_4) - p.k_pipe_gun_W_K * (t_g - t_1) + loss_pipe) < 1e-9 * p_diss  # eq. (3)
    # the model's own accounting agrees
    assert abs(op.heat.residual_W) < 1e-9 * p_diss
    assert op.heat.carried_off_W == pytest.approx(carried, rel=1e-12)


def test_trim_is_a_fixed_point_of_the_delayed_simulation(plant):
    """Free simulation (delays, RK4) from the trim point for 1 h stays put to 1e-8 K."""
    op = trim(plant)
    sim = Simulator(plant, op.state)
    res = sim.run([op.inputs] * 3600, 1.0)
    for i in (TG, T1, TX, T3):
        assert max(abs(res.states[:, i] - op.state[i])) < 1e-8
    assert max(abs(res.states[:, VALVE_FILT] - op.valve)) < 1e-12
    # sensors: T_2 = T_1 (transparent delay), T_4 = mixing temperature
    assert max(abs(res.output("T_2") - op.state[T1])) < 1e-8
    assert max(abs(res.output("T_4") - op.outputs[4])) < 1e-8


def test_nominal_operating_point_matches_parameter_file_derivation(plant):
    """The closed-form derivation in config/plant_nominal.yaml (eqs. (6), (4), balance)."""
    p = plant.params
    op = trim(plant)
    t_1 = p.setpoint_degC - (p.forward_power_W - p.k_gun_env_W_K * (p.setpoint_degC - p.env_temperature_degC)) \
        / p.k_pipe_gun_W_K                                            # eq. (6), R_L = R_sh
    assert op.state[T1] == pytest.approx(t_1, abs=1e-9)
    cw = p.water_specific_heat_J_kgK * p.water_density_kg_m3
    q_water = p.k_pipe_gun_W_K * (p.setpoint_degC - t_1) - p.k_pipe_env_W_K * (t_1 - p.env_temperature_degC)  # eq. (4)
    q_h = p.heater_fraction * p.heater_max_power_W
    valve = (q_water + q_h) / (cw * (t_1 - p.cold_water_degC)) / p.valve_max_flow_m3_s
    assert op.valve == pytest.approx(valve, rel=1e-9)
    assert op.valve == pytest.approx(0.42, abs=0.005)   # the value the file's header states
    assert op.state[T3] == pytest.approx(t_1 + p.heater_fraction * p.heater_max_power_W
                                         / (p.water_specific_heat_J_kgK * p.water_density_kg_m3
                                            * p.pump_fraction * p.pump_max_flow_m3_s), abs=1e-9)


def test_trim_refuses_impossible_operating_points(plant):
    with pytest.raises(ModelError, match="T_cw"):
        trim(plant, cold_water_degC=58.0)          # not colder than the return water T_1 = 57.37
    with pytest.raises(ModelError, match="alpha_v"):
        trim(plant, forward_power_W=60000.0)       # needs more cold water than the valve passes
    with pytest.raises(ModelError, match="alpha_p"):
        trim(plant, pump_fraction=0.0)
    op = trim(plant, forward_power_W=60000.0, allow_saturated_valve=True)
    assert op.valve > 1.0 and math.isfinite(op.valve)
