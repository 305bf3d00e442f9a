"""Linear SISO controller model of Sec. 5.1: eqs. (37)-(44), continuous time.

The nonlinear model of Sec. 3.5 (:class:`rfgun_ros.model.plant.GunPlant`) is closed with the
paper's LLRF fit, eq. (40): ``P_for = P_for,0 + x_LLRF``,
``T_LLRF dx_LLRF/dt = K_LLRF * alpha (T_g - T_g,SP) - x_LLRF`` (unit of P_for: W average, see
rfgun_ros.model.llrf). Set point, cold water, pump and heater are held at the operating point
(eqs. (37), (38)) and the model is linearized at the trim point (eqs. (41), (42)), giving

    dx/dt = A x + B u + B_w w + B_in (T_in - T_1)        (eq. (43))
    y     = C x + D_w w                                 (eq. (44), extended to all sensors)

with deviation variables (value minus operating point):

* ``x`` (6,), eq. (41): ``[T_g K, x_LLRF W, T_1 K, valve_filt 1, T_x K, T_3 K]``,
* ``u`` (scalar): ``alpha_v`` (1), eq. (42),
* ``w`` (3,): exogenous inputs the paper holds constant, kept as columns for the disturbance
  model and the feedforward: ``[T_cw K, Q_gun W (heat into the gun body), Q_heater W (heat
  into the heater water)]``,
* ``y`` (5,): the sensors ``[T_g, T_1, T_2, T_3, T_4]`` in K; the paper's SISO output is row 0.

The transport delays (eqs. (20), (24)) are dropped here, as in the paper (NOTES.md erratum 7):
the heater inlet is T_1 and the sensor T_2 equals T_1. ``B_in`` is the column of the heater
inlet temperature, so that :mod:`rfgun_ros.control.discretize` can put the delays back as
shift registers. ``llrf="constant_power"`` linearizes with P_for held instead (then x_LLRF is
decoupled; it is the plant's behaviour with the amplitude loop, where P_diss stays constant).

Pure module: no rclpy.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rfgun_ros.errors import ConfigError
from rfgun_ros.model.parameters import PlantParams
from rfgun_ros.model.plant import GunPlant
from rfgun_ros.model.trim import OperatingPoint, trim

STATE_NAMES = ("T_g", "x_LLRF", "T_1", "valve_filt", "T_x", "T_3")      # eq. (41)
STATE_UNITS = ("K", "W", "K", "1", "K", "K")
EXO_NAMES = ("T_cw", "Q_gun", "Q_heater")
EXO_UNITS = ("K", "W", "W")
OUTPUT_NAMES = ("T_g", "T_1", "T_2", "T_3", "T_4")
# indices in the 6-state vector
I_TG, I_LLRF, I_T1, I_VF, I_TX, I_T3 = range(6)
# indices in the output vector
Y_TG, Y_T1, Y_T2, Y_T3, Y_T4 = range(5)
LLRF_CHOICES = ("fit", "constant_power")


@dataclass(frozen=True)
class LinearModel:
    """Continuous-time deviation model around ``op`` (shapes: A (6,6), B (6,), B_w (6,3),
    B_in (6,), C (5,6), D_w (5,3)); units in STATE_UNITS / EXO_UNITS, temperatures in K."""

    A: np.ndarray
    B: np.ndarray
    B_w: np.ndarray
    B_in: np.ndarray
    C: np.ndarray
    D_w: np.ndarray
    op: OperatingPoint
    llrf: str
    params: PlantParams

    @property
    def x_op(self) -> np.ndarray:
        """Operating point of the 6 states (x_LLRF = 0 W)."""
        s = self.op.state
        return np.array([s[0], 0.0, s[1], s[2], s[3], s[4]])

    @property
    def u_op(self) -> float:
        return float(self.op.valve)

    @property
    def y_op(self) -> np.ndarray:
        return np.array(self.op.outputs)

    def a_delay_free(self) -> np.ndarray:
        """A with the heater inlet equal to T_1 (delays dropped), i.e. ``A + B_in e_T1'``."""
        a = self.A.copy()
        a[:, I_T1] += self.B_in
        return a


def _check_llrf(llrf: str) -> None:
    if llrf not in LLRF_CHOICES:
        raise ConfigError(f"mpc.model.llrf = {llrf!r}: expected one of {LLRF_CHOICES}")


def nonlinear_rhs(params: PlantParams, op: OperatingPoint, x6, u_valve, w, t_in, llrf: str = "fit"):
    """The nonlinear model closed with the LLRF fit (40), in absolute units.

    ``x6`` (6,): ``[T_g degC, x_LLRF W, T_1 degC, valve_filt, T_x degC, T_3 degC]``; ``u_valve``
    alpha_v; ``w`` (3,): ``[T_cw degC, Q_gun W, Q_heater W]`` (absolute T_cw, extra heats);
    ``t_in`` heater inlet degC. Returns dx/dt (6,) in K/s, W/s, 1/s. Used for the
    finite-difference check of :func:`linearize` (eq. (40) + eqs. (4), (6), (24), (27), (29)).
    """
    _check_llrf(llrf)
    p = params
    plant = GunPlant(p)
    t_sp, p0, a_h, _, _, a_p = op.inputs
    t_g, x_llrf, t_1, vf, t_x, t_3 = x6
    p_for = p0 + (x_llrf if llrf == "fit" else 0.0)
    d = plant.derivatives((t_g, t_1, vf, t_x, t_3), (t_sp, p_for, a_h, u_valve, w[0], a_p), t_in)
    cg = p.gun_heat_capacity_J_K
    cw_vh = p.water_heat_capacity_J_m3K * p.heater_volume_m3
    if llrf == "fit":
        d_llrf = (p.llrf_fit_gain_W * p.detuning_coeff_per_K * (t_g - t_sp) - x_llrf) / p.llrf_fit_time_constant_s
    else:
        d_llrf = -x_llrf / p.llrf_fit_time_constant_s
    return np.array([d[0] + w[1] / cg, d_llrf, d[1], d[2], d[3], d[4] + w[2] / cw_vh])


def nonlinear_outputs(params: PlantParams, op: OperatingPoint, x6, w, t_2):
    """Sensors (T_g, T_1, T_2, T_3, T_4) in degC of the 6-state nonlinear model; ``t_2`` degC."""
    plant = GunPlant(params)
    u = list(op.inputs)
    u[4] = w[0]
    return np.array(plant.outputs((x6[0], x6[2], x6[3], x6[4], x6[5]), u, t_2))


def linearize(params: PlantParams, op: OperatingPoint | None = None, *, llrf: str = "fit") -> LinearModel:
    """Analytic Jacobians of the nonlinear model + LLRF fit (40) at the trim point ``op``.

    ``op`` defaults to ``trim(GunPlant(params))`` (the parameter file's operating point).
    Raises ConfigError for an unknown ``llrf`` choice.
    """
    _check_llrf(llrf)
    p = params
    if op is None:
        op = trim(GunPlant(p))
    t_sp, p0, a_h, a_v, t_cw, a_p = op.inputs
    t_g, t_1, vf, t_x, t_3 = op.state
    cw = p.water_heat_capacity_J_m3K
    cg = p.gun_heat_capacity_J_K
    vc = p.pipe_water_volume_m3
    vk = a_p * p.pump_max_flow_m3_s                      # eq. (25)
    vcw = vf * p.valve_max_flow_m3_s                     # eq. (28)
    vg = vk + vcw                                         # eq. (30)
    kcg, kce, kge = p.k_pipe_gun_W_K, p.k_pipe_env_W_K, p.k_gun_env_W_K
    ratio = p.coupling_ratio
    tp = p.detuning_coeff_per_K * (t_g - t_sp)           # eq. (18); 0 at the trim point
    A = np.zeros((6, 6))
    # eq. (6): C_g dT_g/dt = P_diss + k_cg (T_1 - T_g) - k_ge (T_g - T_env), P_diss eq. (19)
    dpdiss_dtg = -ratio * p0 * 2.0 * tp * p.detuning_coeff_per_K / (1.0 + tp * tp) ** 2
    A[I_TG, I_TG] = (dpdiss_dtg - kcg - kge) / cg
    A[I_TG, I_T1] = kcg / cg
    A[I_TG, I_LLRF] = (ratio / (1.0 + tp * tp) if llrf == "fit" else 0.0) / cg
    # eq. (40): T_LLRF dx/dt = K_LLRF alpha (T_g - T_g,SP) - x
    tl = p.llrf_fit_time_constant_s
    A[I_LLRF, I_LLRF] = -1.0 / tl
    A[I_LLRF, I_TG] = (p.llrf_fit_gain_W * p.detuning_coeff_per_K / tl) if llrf == "fit" else 0.0
    # eq. (4) with the mixed inflow (eqs. (30), (31), erratum 2)
    A[I_T1, I_TG] = kcg / (cw * vc)
    A[I_T1, I_T1] = -vg / vc - (kce + kcg) / (cw * vc)
    A[I_T1, I_VF] = p.valve_max_flow_m3_s * (t_cw - t_1) / vc
    A[I_T1, I_TX] = vk / vc
    # eq. (29)
    A[I_VF, I_VF] = -1.0 / p.valve_time_constant_s
    # eq. (27)
    A[I_TX, I_TX] = -vk / p.tank_volume_m3
    A[I_TX, I_T3] = vk / p.tank_volume_m3
    # eq. (24), erratum 1: dT_3/dt = V_k/V_h (T_in - T_3) + ...; T_in enters through B_in
    A[I_T3, I_T3] = -vk / p.heater_volume_m3
    B_in = np.zeros(6)
    B_in[I_T3] = vk / p.heater_volume_m3
    B = np.zeros(6)
    B[I_VF] = 1.0 / p.valve_time_constant_s
    B_w = np.zeros((6, 3))
    B_w[I_T1, 0] = vcw / vc                              # cold water into the pipes via T_4
    B_w[I_TG, 1] = 1.0 / cg
    B_w[I_T3, 2] = 1.0 / (cw * p.heater_volume_m3)
    C = np.zeros((5, 6))
    C[Y_TG, I_TG] = 1.0
    C[Y_T1, I_T1] = 1.0
    C[Y_T2, I_T1] = 1.0                                  # delay-free: T_2 = T_1 (eq. (20))
    C[Y_T3, I_T3] = 1.0
    # eq. (31), erratum 2: T_4 = (V_k T_x + V_cw T_cw) / (V_k + V_cw)
    t_4 = (vk * t_x + vcw * t_cw) / vg
    C[Y_T4, I_TX] = vk / vg
    C[Y_T4, I_VF] = p.valve_max_flow_m3_s * (t_cw - t_4) / vg
    D_w = np.zeros((5, 3))
    D_w[Y_T4, 0] = vcw / vg
    # the state-space A keeps the heater inlet separate: A + B_in e_T1' is the delay-free model
    return LinearModel(A=A, B=B, B_w=B_w, B_in=B_in, C=C, D_w=D_w, op=op, llrf=llrf, params=p)


def finite_difference_jacobians(params: PlantParams, op: OperatingPoint, llrf: str = "fit",
                                rel_step: float = 1e-6):
    """Central differences of :func:`nonlinear_rhs` / :func:`nonlinear_outputs` at ``op``.

    Returns ``(A_fd (6,6), B_fd (6,), Bw_fd (6,3), Bin_fd (6,), C_fd (5,6), Dw_fd (5,3))`` in the
    units of :class:`LinearModel` (delays dropped in C: T_2 = T_1).
    """
    s = op.state
    x0 = np.array([s[0], 0.0, s[1], s[2], s[3], s[4]])
    u0 = op.valve
    w0 = np.array([op.inputs[4], 0.0, 0.0])
    scale_x = np.array([1.0, 1000.0, 1.0, 0.1, 1.0, 1.0]) * rel_step * 1e3
    scale_w = np.array([1.0, 1000.0, 1000.0]) * rel_step * 1e3

    def f(x, u, w, tin):
        return nonlinear_rhs(params, op, x, u, w, tin, llrf)

    def g(x, w):
        return nonlinear_outputs(params, op, x, w, x[2])

    A = np.zeros((6, 6))
    C = np.zeros((5, 6))
    for j in range(6):
        h = scale_x[j]
        e = np.zeros(6)
        e[j] = h
        A[:, j] = (f(x0 + e, u0, w0, x0[2]) - f(x0 - e, u0, w0, x0[2])) / (2 * h)
        C[:, j] = (g(x0 + e, w0) - g(x0 - e, w0)) / (2 * h)
    hu = 1e-4
    B = (f(x0, u0 + hu, w0, x0[2]) - f(x0, u0 - hu, w0, x0[2])) / (2 * hu)
    Bw = np.zeros((6, 3))
    Dw = np.zeros((5, 3))
    for j in range(3):
        e = np.zeros(3)
        e[j] = scale_w[j]
        Bw[:, j] = (f(x0, u0, w0 + e, x0[2]) - f(x0, u0, w0 - e, x0[2])) / (2 * scale_w[j])
        Dw[:, j] = (g(x0, w0 + e) - g(x0, w0 - e)) / (2 * scale_w[j])
    ht = 1e-3
    Bin = (f(x0, u0, w0, x0[2] + ht) - f(x0, u0, w0, x0[2] - ht)) / (2 * ht)
    # f above feeds the heater inlet separately, so its A column of T_1 lacks the inlet path
    return A, B, Bw, Bin, C, Dw
