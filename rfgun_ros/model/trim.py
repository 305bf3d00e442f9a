"""Operating-point (trim) solver: the steady state with T_g = T_g,SP.

Given set point, forward power, cold-water temperature, pump and heater signals, find the
valve position alpha_v and all states such that f(x, u) = 0 (eq. (32)) and T_g = T_g,SP.

The steady state has a closed form (heat balances, eq. (1)); it is the initial guess, and
``scipy.optimize.root`` then solves the full nonlinear equations f(x, u) = 0 in the unknowns
(T_1, valve_filt, T_x, T_3, alpha_v) so that the answer is the model's own fixed point to
machine precision. In steady state the delays are transparent (T_2 = T_1).
Pure module: no rclpy.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from rfgun_ros.errors import ModelError
from rfgun_ros.model.plant import GunPlant, HeatFlows

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class OperatingPoint:
    """A steady state of the plant: states (eq. (35)), inputs (eq. (34)) and sensor values."""

    state: tuple[float, float, float, float, float]      # T_g, T_1, valve_filt, T_x, T_3
    inputs: tuple[float, float, float, float, float, float]  # T_sp, P_for W, a_h, a_v, T_cw, a_p
    outputs: tuple[float, float, float, float, float]    # T_g, T_1, T_2, T_3, T_4 (degC)
    heat: HeatFlows

    @property
    def valve(self) -> float:
        return self.inputs[3]


def _closed_form(plant: GunPlant, t_sp, p_for, t_cw, pump, heater):
    p = plant.params
    cw = p.water_heat_capacity_J_m3K
    p_diss = plant.dissipated_power(t_sp, t_sp, p_for)                       # eq. (7) at psi = 0
    t_1 = t_sp - (p_diss - p.k_gun_env_W_K * (t_sp - p.env_temperature_degC)) / p.k_pipe_gun_W_K  # eq. (6)
    q_water = p.k_pipe_gun_W_K * (t_sp - t_1) - p.k_pipe_env_W_K * (t_1 - p.env_temperature_degC)  # eq. (4)
    vk = pump * p.pump_max_flow_m3_s
    q_h = heater * p.heater_max_power_W
    if vk <= 0:
        raise ModelError(f"pump signal alpha_p = {pump}: the circuit flow must be positive for a steady state")
    t_3 = t_1 + q_h / (cw * vk)                                              # eq. (24), T_2 = T_1
    if t_1 <= t_cw:
        raise ModelError(
            f"no steady state: cold water T_cw = {t_cw:.3f} degC is not colder than the return "
            f"water T_1 = {t_1:.3f} degC needed at set point {t_sp} degC")
    vcw = (q_water + q_h) / (cw * (t_1 - t_cw))                               # overall balance
    return t_1, vcw / p.valve_max_flow_m3_s, t_3, t_3


def trim(plant: GunPlant, *, setpoint_degC: float | None = None, forward_power_W: float | None = None,
         cold_water_degC: float | None = None, pump_fraction: float | None = None,
         heater_fraction: float | None = None, allow_saturated_valve: bool = False,
         resonance_degC: float | None = None) -> OperatingPoint:
    """Steady state with T_g = T_g,SP; unspecified inputs default to the parameter file's.

    ``resonance_degC``: the cavity's resonance temperature T_res (eq. (18)); None = the set point
    (eq. (17)). With T_res != T_g,SP the forward power ``forward_power_W`` is taken as held, so
    the cavity dissipates (R_L/R_sh) P_for / (1 + tan^2 psi); the operating point's input vector
    then carries T_res as its first entry.

    Raises :class:`ModelError` if no steady state exists with the valve in [0, 1] (unless
    ``allow_saturated_valve``), naming the quantity that makes it impossible.
    """
    p = plant.params
    t_sp = p.setpoint_degC if setpoint_degC is None else float(setpoint_degC)
    p_for = p.forward_power_W if forward_power_W is None else float(forward_power_W)
    t_cw = p.cold_water_degC if cold_water_degC is None else float(cold_water_degC)
    pump = p.pump_fraction if pump_fraction is None else float(pump_fraction)
    heater = p.heater_fraction if heater_fraction is None else float(heater_fraction)
    t_res = t_sp if resonance_degC is None else float(resonance_degC)
    guess = np.array(_closed_form(plant, t_sp, p_for, t_cw, pump, heater))
    # unknowns z = (T_1, alpha_v, T_x, T_3); valve_filt = alpha_v in steady state (eq. (29))
    scale = np.array([1.0, 0.01, 1.0, 1.0])

    def residual(z):
        t_1, a_v, t_x, t_3 = z * scale + guess
        x = (t_sp, t_1, a_v, t_x, t_3)
        u = (t_res, p_for, heater, a_v, t_cw, pump)
        d = plant.derivatives(x, u, t_1)   # steady state: heater inlet T_2 = T_1
        return np.array([d[0], d[1], d[3], d[4]])

    from scipy.optimize import root   # (here: importing the model costs no scipy.optimize)
    sol = root(residual, np.zeros(4), method="hybr", options={"xtol": 1e-13})
    worst = float(np.max(np.abs(residual(sol.x))))
    if worst > 1e-10:  # K/s (or 1/s): hybr reports slow progress once at machine precision
        raise ModelError(f"trim did not converge (max |dx/dt| = {worst:.3g}): {sol.message}")
    t_1, a_v, t_x, t_3 = sol.x * scale + guess
    if not allow_saturated_valve and not 0.0 <= a_v <= 1.0:
        raise ModelError(
            f"no steady state inside the valve range: alpha_v = {a_v:.4f} (needs [0, 1]) for "
            f"P_for = {p_for} W, T_cw = {t_cw} degC, alpha_p = {pump}, alpha_h = {heater}")
    x = (t_sp, float(t_1), float(a_v), float(t_x), float(t_3))
    u = (t_res, p_for, heater, float(a_v), t_cw, pump)
    y = plant.outputs(x, u, x[1])
    log.debug("trim: alpha_v=%.6f T_1=%.6f T_4=%.6f", a_v, t_1, y[4])
    return OperatingPoint(state=x, inputs=u, outputs=tuple(float(v) for v in y), heat=plant.heat_flows(x, u))
