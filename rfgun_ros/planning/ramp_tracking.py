"""Warm restart: the valve follows the LLRF's field ramp by inverting the model along a planned
trajectory (flatness-based feedforward plus model-inversion feedback). Pure module: no rclpy.

After a standby at the resonance T_res (trip of an hour, operator RF off, the end of a start-up)
the gun is inside the amplitude loop's capture range when the field ramp starts, so the LLRF holds
every pulse and the field follows the clock, f(s) = s / ramp_s (s: held ramp time). The gun then
dissipates Q(s) = (R_L/R_sh) f(s)^2 P_0 (eqs. (7), (15)): 0 -> 30 kW in 30 s, rising at up to
2 (R_L/R_sh) P_0 / ramp_s = 2 kW/s and stopping dead at f = 1. The water must take that heat
over, i.e. T_1 must fall by Q / k_cg = 4 K (eq. (6)) in step with it. That is the whole problem
of the warm restart: the valve (slew 0.05 per tick, lag 3 s, eq. (29)) needs ~0.05 per s at the
end of the ramp, and the kink of Q at f = 1 asks for a jump of the valve command of T_v times
that rate (0.15), which a slew-limited drive cannot make: the valve overshoots and the gun swings
(docs/recovery.md, "Warm restarts").

The plan (:class:`RampReference`): the heat the water takes over, Q_s = K_W * Q, is Q smoothed by a
symmetric triangular kernel of base ``smoothing_s`` (W). A symmetric kernel keeps the energy over the
ramp, int (Q - Q_s) ds = (var K / 2) [Q'] = 0, so the gun, C_g dT_g,ref/ds = Q - Q_s (eq. (6) with the
cooling Q_s), ends at T_res with the water at the full-field capture equilibrium. On the parabola
Q_s runs var K = W^2/24 (times Q'' / 2 = (R_L/R_sh) P_0 / ramp_s^2) above Q: the gun pre-pays, cold, the
heat it stores at the kink (-8 mK for W = 4.5 s, -14 mK for W = 6 s), and Q_s has a continuous second
derivative, so the valve command the inversion asks for is continuous with a bounded slope: a plan
that the slew-limited valve can follow. The reference return temperature follows from eq. (6)
backwards, T_1,ref = T_g,ref - (Q_s - k_ge (T_g,ref - T_env)) / k_cg. Which W (and read-ahead) is
used, the planner decides by predicting each candidate on the model
(:meth:`rfgun_ros.planning.planner.RecoveryPlanner.predict_ramp`).

The law (:class:`RampTrackingLaw`) inverts the chain gun (eq. (6)) <- pipe (eq. (4)) <- mixing
(eqs. (28), (30), (31)) <- valve lag (eq. (29)) at the present estimate, with the reference's
rates as feedforward and first-order error dynamics (tau_g, tau_1, tau_v) as feedback: the
time-varying version of :func:`rfgun_ros.planning.model.inversion_law`. The heater is held (it
acts on the gun only through the 143 s tank, eq. (27); held, it leaves the tank outlet the valve
plan sees where it is).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rfgun_ros.errors import ConfigError
from rfgun_ros.model.parameters import PlantParams


@dataclass(frozen=True)
class RampTuning:
    """Feedback time constants of :class:`RampTrackingLaw` (s) and the plan's smoothing width (s)."""

    smoothing_s: float = 4.5     # W: base of the triangular kernel that smooths the heat the water takes
    tau_g_s: float = 5.0         # T_g -> T_g,ref (error dynamics; the feedforward carries the ramp)
    tau_1_s: float = 1.0         # T_1 -> T_1* (pipe water: its time constant C_p / (c V_g + k_cg) is 1.3 s)
    tau_v_s: float = 3.0         # valve_filt -> vf* (3 s = the valve lag T_v: command = vf* + T_v dvf*/ds)
    lead_s: float = 0.25         # the reference is read this far ahead of the tick's start: the command is
                                 # held over the tick [t_k, t_k + 1 s) (its centre: 0.5 s), the amplitude
                                 # loop and the pulses lag (the planner chooses W and lead by prediction)


class RampReference:
    """The planned warm-restart trajectory over the held ramp time s (s, 0 = ramp start), on a grid.

    ``params``: the model; ``t_res``: the resonance (degC); ``ramp_s``: the LLRF's field ramp
    0 -> 1 (s); ``smoothing_s``: W (s); ``dt_s``: grid step (s); ``tail_s``: how long after the
    ramp's end the plan runs (s). Arrays (shape (n,)): ``s``, the heat ``q_W`` = Q(s), the planned
    cooling ``qs_W`` = Q_s(s), ``e_K`` = T_g,ref - T_res, ``t1_ref`` (degC) and its rate ``dt1_ref``
    (K/s).
    """

    def __init__(self, params: PlantParams, t_res: float, ramp_s: float, smoothing_s: float = 6.0,
                 *, dt_s: float = 0.02, tail_s: float = 30.0):
        if not (math.isfinite(ramp_s) and ramp_s > 0.0):
            raise ConfigError(f"RampReference: ramp_s = {ramp_s!r}: expected a time > 0 in s")
        if not (math.isfinite(smoothing_s) and smoothing_s >= 0.0):
            raise ConfigError(f"RampReference: smoothing_s = {smoothing_s!r}: expected a time >= 0 in s")
        p = params
        self.params, self.t_res, self.ramp_s, self.smoothing_s = p, float(t_res), float(ramp_s), float(smoothing_s)
        self.dt_s = dt_s
        half = 0.5 * smoothing_s
        n_pad = int(math.ceil(half / dt_s)) + 1
        s = np.arange(-n_pad, int(math.ceil((ramp_s + tail_s) / dt_s)) + n_pad + 1) * dt_s
        q = p.coupling_ratio * p.forward_power_W * np.clip(s / ramp_s, 0.0, 1.0) ** 2    # eqs. (7), (15)
        m = int(round(half / dt_s))
        if m >= 1:
            k = np.concatenate([np.arange(1, m + 1), np.arange(m + 1, 0, -1)]).astype(float)   # triangle
            k /= k.sum()
            qs = np.convolve(np.concatenate([np.zeros(m), q, np.full(m, q[-1])]), k, mode="valid")
        else:
            qs = q.copy()
        keep = s >= 0.0
        s, q, qs = s[keep], q[keep], qs[keep]
        # eq. (6) with the cooling Q_s: C_g de/ds = Q - Q_s (trapezoidal), from e(0) = 0
        d = (q - qs) / p.gun_heat_capacity_J_K
        e = np.concatenate([[0.0], np.cumsum(0.5 * (d[1:] + d[:-1]) * dt_s)])
        t_g = self.t_res + e
        t1 = t_g - (qs - p.k_gun_env_W_K * (t_g - p.env_temperature_degC)) / p.k_pipe_gun_W_K
        self.s, self.q_W, self.qs_W, self.e_K, self.t1_ref = s, q, qs, e, t1
        self.de_K_s = d
        self.dt1_ref = np.gradient(t1, dt_s)
        self.end_s = float(s[-1])

    def at(self, s: float) -> tuple[float, float, float, float]:
        """(e K, de/ds K/s, T_1,ref degC, dT_1,ref/ds K/s) at held ramp time ``s`` (s; clipped to
        the plan: before 0 the start, after its end the end, where everything is at rest)."""
        x = min(max(float(s), 0.0), self.end_s)
        return (float(np.interp(x, self.s, self.e_K)), float(np.interp(x, self.s, self.de_K_s)),
                float(np.interp(x, self.s, self.t1_ref)), float(np.interp(x, self.s, self.dt1_ref)))

    def excursion_K(self) -> float:
        """Largest |T_g,ref - T_res| of the plan (K)."""
        return float(np.max(np.abs(self.e_K)))


def valve_filt_for(p: PlantParams, t_1: float, dt_1: float, t_g: float, t_x: float, t_cw: float, vk: float) -> float:
    """valve_filt (unclipped, 1) that gives dT_1/dt = ``dt_1`` at T_1, T_g, T_x, T_cw (degC):
    eq. (4) backwards with the mixed inflow of eqs. (28), (30), (31)."""
    cw = p.water_heat_capacity_J_m3K
    q_in = (cw * p.pipe_water_volume_m3 * dt_1 + p.k_pipe_gun_W_K * (t_1 - t_g)
            + p.k_pipe_env_W_K * (t_1 - p.env_temperature_degC))
    den = t_cw - t_1
    if abs(den) < 1e-6:
        den = math.copysign(1e-6, den if den != 0.0 else -1.0)
    return (q_in / cw - vk * (t_x - t_1)) / den / p.valve_max_flow_m3_s


class RampTrackingLaw:
    """Valve (and held heater) that make the gun follow a :class:`RampReference` (module doc)."""

    def __init__(self, params: PlantParams, ref: RampReference, tune: RampTuning = RampTuning()):
        self.params, self.ref, self.tune = params, ref, tune

    def __call__(self, x, t_cw: float, pump: float, s: float, p_diss_W: float, heater: float
                 ) -> tuple[float, float]:
        """(valve, heater) for the tick starting at held ramp time ``s`` (s) from the 5 states ``x``
        (eq. (35): T_g, T_1, valve_filt, T_x, T_3), T_cw (degC), pump (1), the gun's RF heat of the
        tick ``p_diss_W`` (W: the LLRF's cavity power times R_L/R_sh) and the applied heater (1)."""
        p, tune, ref = self.params, self.tune, self.ref
        t_g, t_1, vf, t_x, t_3 = x
        vk = pump * p.pump_max_flow_m3_s
        sc = s + tune.lead_s
        e, de, t1r, dt1r = ref.at(sc)
        # eq. (6) backwards: T_1* that gives dT_g/dt = de/ds + (T_g,ref - T_g) / tau_g with this tick's heat
        dtg = de + (ref.t_res + e - t_g) / tune.tau_g_s
        t1_star = t_g + (p.gun_heat_capacity_J_K * dtg - p_diss_W
                         + p.k_gun_env_W_K * (t_g - p.env_temperature_degC)) / p.k_pipe_gun_W_K
        # eq. (4) backwards with the reference's rate of T_1 as feedforward, at the present tank outlet
        vf_star = valve_filt_for(p, t_1, dt1r + (t1_star - t_1) / tune.tau_1_s, t_g, t_x, t_cw, vk)
        # the rate of the reference's valve_filt (eq. (4) backwards along the plan, numerical derivative),
        # with the tank outlet moving at its present rate (eq. (27)): the feedforward of eq. (29)
        dtx = vk / p.tank_volume_m3 * (t_3 - t_x)
        h = 0.5
        ea, _, t1a, d1a = ref.at(sc - h)
        eb, _, t1b, d1b = ref.at(sc + h)
        va = valve_filt_for(p, t1a, d1a, ref.t_res + ea, t_x - dtx * h, t_cw, vk)
        vb = valve_filt_for(p, t1b, d1b, ref.t_res + eb, t_x + dtx * h, t_cw, vk)
        dvf_ref = (vb - va) / (2.0 * h)
        # eq. (29) backwards: command = vf + T_v (dvf*/dt), dvf*/dt = feedforward + (vf* - vf) / tau_v
        valve = vf + p.valve_time_constant_s * (dvf_ref + (min(max(vf_star, 0.0), 1.0) - vf) / tune.tau_v_s)
        return min(max(valve, 0.0), 1.0), heater
