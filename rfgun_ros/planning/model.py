"""The planner's view of the nonlinear plant: state estimate, prediction, and the model-inversion law.

* :class:`StateEstimator` -- the 5 states of eq. (35) from the sensors of one tick (the plant
  measures T_g, T_1, T_3 directly; the filtered valve position follows from the applied valve by
  the exact discretisation of eq. (29); the tank outlet T_x by inverting the mixing eq. (31) at
  the measured T_4) and the measured T_1 history that the transport delays (eqs. (20), (24)) need.
* :class:`Predictor` -- the project's :class:`~rfgun_ros.model.simulate.Simulator` (RK4, exact
  Hermite delays, stiff sub-steps: the same code as the plant) started at an estimate, stepped
  one control period at a time with the LLRF amplitude loop of the plant (the forward power of
  the tick chosen for the detuning at T_g(t_k), capped at the klystron limit, |V_cav| held over
  the tick: :meth:`GunPlant.derivatives` with ``t_detune``) and a field-fraction profile
  (:mod:`rfgun_ros.planning.restart`).
* :func:`inversion_law` -- valve and heater from the model equations solved backwards: the gun
  balance (eq. (6)) gives the return temperature T_1* that moves T_g to the target with time
  constant ``tau_g``; the pipe balance (eq. (4)) with the mixed inflow (eqs. (28), (30), (31))
  gives the cold-water flow, i.e. the valve; the heater (eqs. (22), (24)) and the tank (eq. (27))
  move the tank outlet so that this valve position tends to a preferred one (mid-ranging: the
  fast valve acts, the slow heater keeps the valve away from its bounds). Saturated, the law is
  the bang-bang of the time-optimal heating (valve to the side that gives the warmest inflow,
  heater full).

Pure module: no rclpy.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from rfgun_ros.model.plant import GunPlant
from rfgun_ros.model.simulate import DEFAULT_STEP_S, Simulator


def dissipated_W(plant: GunPlant, t_g: float, t_res: float, field: float) -> float:
    """P_diss (W) with the amplitude loop at field fraction ``field``: (R_L/R_sh) min(f^2 P_0,
    P_max / (1 + tan^2 psi)) (eqs. (7), (15), (19); klystron limit)."""
    p = plant.params
    if field <= 0.0:
        return 0.0
    tp = p.detuning_coeff_per_K * (t_g - t_res)
    return p.coupling_ratio * min(field * field * p.forward_power_W, p.klystron_max_power_W / (1.0 + tp * tp))


def llrf_forward_power_W(plant: GunPlant, t_g: float, t_res: float, field: float) -> float:
    """The amplitude loop's forward power for the tick: min(f^2 P_0 (1 + tan^2 psi), P_max) (W)."""
    p = plant.params
    if field <= 0.0:
        return 0.0
    tp = p.detuning_coeff_per_K * (t_g - t_res)
    return min(field * field * p.forward_power_W * (1.0 + tp * tp), p.klystron_max_power_W)


@dataclass
class Estimate:
    """States (eq. (35)): T_g, T_1, valve_filt, T_x, T_3 (degC, 1); T_cw degC; pump 1; T_1 history
    (degC, 1 s apart, oldest first, newest = now)."""

    x: tuple[float, float, float, float, float]
    t_cw: float
    pump: float
    t1_history: tuple[float, ...]
    heater: float
    valve: float


class StateEstimator:
    """Direct state reconstruction from one tick's sensors (see module doc); ``period_s`` per tick."""

    def __init__(self, plant: GunPlant, period_s: float = 1.0):
        self.plant = plant
        p = plant.params
        self.period_s = period_s
        self._a_v = 1.0 - math.exp(-period_s / p.valve_time_constant_s)     # eq. (29), ZOH
        self._n_hist = int(math.ceil((p.delay_21_s + p.delay_32_s) / period_s)) + 2
        self.reset(None)

    def reset(self, valve: float | None) -> None:
        self.vf = valve
        self.hist: deque[float] = deque(maxlen=self._n_hist)
        self._started = False

    def update(self, m) -> Estimate:
        """One tick: ``m`` a :class:`rfgun_ros.loop.Measurement`."""
        p = self.plant.params
        v_app = m.valve_applied
        if self.vf is None or not math.isfinite(self.vf) or not self._started:
            self.vf = v_app
            self._started = True
        else:
            # the valve applied over [t_k-1, t_k) (the readback of this tick) filtered by eq. (29),
            # exact for a held input
            self.vf += self._a_v * (v_app - self.vf)
        vk = m.pump * p.pump_max_flow_m3_s
        vcw = self.vf * p.valve_max_flow_m3_s
        t_x = (m.t_4 * (vk + vcw) - vcw * m.t_cw) / vk if vk > 0 else m.t_4     # eq. (31) inverted
        if not self.hist:
            self.hist.extend([m.t_1] * self._n_hist)
        self.hist.append(m.t_1)
        return Estimate((m.t_g, m.t_1, self.vf, t_x, m.t_3), m.t_cw, m.pump, tuple(self.hist), m.heater, v_app)


class Predictor:
    """Simulate the plant from an :class:`Estimate` tick by tick (the plant's own integrator)."""

    def __init__(self, plant: GunPlant, t_res: float, *, period_s: float = 1.0, step_s: float = DEFAULT_STEP_S):
        self.plant = plant
        self.t_res = t_res
        self.period_s = period_s
        self.sim = Simulator(plant, step_s=step_s)
        self._step = step_s

    def start(self, est: Estimate) -> None:
        """Put the simulator at the estimate with the measured T_1 history (linear between ticks)."""
        sim = self.sim
        sim.reset(est.x)
        hist = sim._history   # the Simulator's delay line (DelayLine): fill it with the measured past
        h = self._step
        n = hist.length
        samples = est.t1_history
        per = self.period_s
        t_end = (len(samples) - 1) * per
        vals = []
        for i in range(n):
            t = t_end - (n - 1 - i) * h
            if t <= 0:
                vals.append(samples[0])
                continue
            j = min(int(t / per), len(samples) - 2)
            s = t / per - j
            vals.append(samples[j] * (1.0 - s) + samples[j + 1] * s)
        hist.reset(vals[0])
        for i in range(1, n):
            d = (vals[i] - vals[i - 1]) / h
            hist.set_right_derivative(d)
            hist.push(vals[i], d)
        self.t_cw, self.pump = est.t_cw, est.pump

    @property
    def x(self):
        return self.sim.x

    def step(self, valve: float, heater: float, field: float) -> float:
        """One control period with the inputs held; returns the forward power of the tick (W)."""
        t_g = self.sim.x[0]
        return self.step_power(valve, heater, llrf_forward_power_W(self.plant, t_g, self.t_res, field))

    def step_power(self, valve: float, heater: float, p_for_W: float) -> float:
        """One control period with the inputs held and the tick's average forward power ``p_for_W``
        (W), the amplitude loop having set it for the detuning at T_g(t_k) (eqs. (15), (19))."""
        t_g = self.sim.x[0]
        u = (self.t_res, p_for_W, heater, valve, self.t_cw, self.pump)
        self.sim.step(u, self.period_s, detune_degC=t_g if p_for_W > 0 else None)
        return p_for_W


@dataclass(frozen=True)
class LawTuning:
    """Time constants (s) of the inversion law and the mid-ranging valve position (1)."""

    tau_g_s: float = 20.0      # T_g -> target
    tau_1_s: float = 4.0       # pipe water T_1 -> T_1* (pipe residence ~2.7 s, valve lag 3 s)
    tau_x_s: float = 200.0     # tank outlet -> T_x* by the heater (tank time constant 143 s)
    tau_v_s: float = 3.0       # valve_filt -> vf* (3 s = the valve lag T_v: command = vf*)


def inversion_law(plant: GunPlant, x, t_cw: float, pump: float, t_heater_in: float, p_diss_W: float,
                  target_degC: float, valve_pref: float, tune: LawTuning,
                  heater_idle: float | None = None, t1_floor: float | None = None,
                  integral: float = 0.0, valve_slew_per_s: float | None = None,
                  t1_target: float | None = None) -> tuple[float, float, float]:
    """(valve, heater, T_1*) from the model solved backwards (module doc); fractions 0..1.

    ``x``: the 5 states; ``t_heater_in``: the heater inlet T_1(t - T_d21 - T_d32) (degC);
    ``p_diss_W``: the RF heat expected in the gun (W); ``valve_pref``: the valve position the
    heater steers towards (1); ``heater_idle``: if given, the heater value while the valve can act
    (landing: the operating point's heater, so that heater and valve do not fight); ``t1_floor``:
    lower bound of T_1* (landing: the return temperature of the capture equilibrium, eq. (6) at
    T_g = T_res with the full RF heat: the gun then enters the capture range from the stable hot
    branch and settles with its own time constant instead of overshooting onto the cold branch);
    ``integral``: valve correction (1) of the caller's integral action on T_1 - T_1* (model error);
    ``valve_slew_per_s``: if given, the drive's slew limit (1/s): the command leads valve_filt by at
    most what a reversal at that rate still stops at the valve position that holds T_1 = T_1*
    (no wind-up of the lead against the slew limit: the valve would overshoot and T_1 with it);
    ``t1_target``: if given, T_1* itself (degC; the gun balance is not inverted, no floor).
    """
    p = plant.params
    cw = p.water_heat_capacity_J_m3K
    t_g, t_1, vf, t_x, t_3 = x
    vk = pump * p.pump_max_flow_m3_s
    # the tank outlet the valve's change will meet: T_x moved on by its rate (eq. (27)) over the
    # valve lag and the pipe time constant (the tank cools or warms at up to ~20 mK/s in a landing)
    t_x_eff = t_x + vk / p.tank_volume_m3 * (t_3 - t_x) * (p.valve_time_constant_s + tune.tau_1_s)
    # eq. (6) backwards: the T_1 that gives dT_g/dt = (target - T_g) / tau_g
    dtg = (target_degC - t_g) / tune.tau_g_s
    t1_star = t_g + (p.gun_heat_capacity_J_K * dtg - p_diss_W + p.k_gun_env_W_K * (t_g - p.env_temperature_degC)) \
        / p.k_pipe_gun_W_K
    if t1_floor is not None and t1_star < t1_floor:
        t1_star = t1_floor     # landing from the hot side: never colder than the capture equilibrium
    if t1_target is not None:
        t1_star = t1_target
    # eq. (4) backwards: net heat the inflow must bring to the pipe water (W)
    q_in = (cw * p.pipe_water_volume_m3 * (t1_star - t_1) / tune.tau_1_s
            + p.k_pipe_gun_W_K * (t_1 - t_g) + p.k_pipe_env_W_K * (t_1 - p.env_temperature_degC))
    # mixed inflow (eqs. (28), (30), (31)): cw (V_k T_x + V_cw T_cw - (V_k + V_cw) T_1) = q_in
    den = t_cw - t_1
    if abs(den) < 1e-6:
        vf_star = 0.0 if q_in > cw * vk * (t_x_eff - t_1) else 1.0
    else:
        vf_star = (q_in / cw - vk * (t_x_eff - t_1)) / den / p.valve_max_flow_m3_s
    vf_star = min(max(vf_star + integral, 0.0), 1.0)
    # eq. (29) backwards: the command that moves valve_filt to vf* with time constant tau_v
    valve = min(max(vf + (vf_star - vf) * p.valve_time_constant_s / tune.tau_v_s, 0.0), 1.0)
    if valve_slew_per_s is not None and valve_slew_per_s > 0.0 and abs(den) >= 1e-6:
        # braking: the valve position that holds T_1 at T_1* once there (eq. (4) with dT_1/dt = 0,
        # mixing eqs. (28), (30), (31)); the command may lead valve_filt only as far as a reversal at
        # the slew limit still stops valve_filt there (:func:`valve_lead_limit`, eq. (29))
        q_eq = p.k_pipe_gun_W_K * (t1_star - t_g) + p.k_pipe_env_W_K * (t1_star - p.env_temperature_degC)
        vf_eq = min(max((q_eq / cw - vk * (t_x_eff - t1_star)) / (t_cw - t1_star) / p.valve_max_flow_m3_s
                        + integral, 0.0), 1.0)
        if valve > vf:
            valve = min(valve, vf + valve_lead_limit(vf_eq - vf, valve_slew_per_s, p.valve_time_constant_s))
        elif valve < vf:
            valve = max(valve, vf - valve_lead_limit(vf - vf_eq, valve_slew_per_s, p.valve_time_constant_s))
    # heater (eqs. (22), (24), (27)): tank outlet such that the preferred valve gives this inflow
    vcw_p = valve_pref * p.valve_max_flow_m3_s
    t4_star = t_1 + q_in / (cw * (vk + vcw_p)) if vk + vcw_p > 0 else t_1
    tx_star = (t4_star * (vk + vcw_p) - vcw_p * t_cw) / vk if vk > 0 else t_x
    q_h = cw * (p.tank_volume_m3 * (tx_star - t_x) / tune.tau_x_s - vk * (t_heater_in - t_x))
    heater = min(max(q_h / p.heater_max_power_W, 0.0), 1.0)
    if heater_idle is not None and vf_star > 0.0:
        heater = heater_idle   # landing: the valve has authority; the heater idles (no fight)
    return valve, heater, t1_star


def valve_lead_limit(room: float, slew_per_s: float, t_v_s: float) -> float:
    """Largest lead d = command - valve_filt (1) from which a reversal of the command at the slew
    limit ``slew_per_s`` (1/s) lets valve_filt (first-order lag ``t_v_s``, eq. (29)) move on by at
    most ``room`` (1, >= 0) before it stops.

    With the command falling at s after the lead d, e = command - valve_filt obeys
    de/dt = -s - e/T_v; valve_filt rises while e > 0, by d - s T_v ln(1 + d/(s T_v)); this is
    solved for d by Newton's method (monotone in d).
    """
    if room <= 0.0:
        return 0.0
    st = slew_per_s * t_v_s
    d = room + st            # an upper bound: the overshoot is at most d
    for _ in range(30):
        g = d - st * math.log1p(d / st) - room
        dg = d / (st + d)
        if dg <= 0.0:
            break
        step = g / dg
        d -= step
        if abs(step) < 1e-9:
            break
    return max(d, 0.0)


class GlideLaw:
    """The last part of a field ramp from the hot edge (``edge_paced_ramp`` of the planner): the
    return temperature held at the full-field capture equilibrium T_1,eq(1) (eq. (6) at T_g = T_res
    with the RF heat (R_L/R_sh) P_0), i.e. the water's cooling fixed at the full-field RF heat. The
    gun leaves the hot edge and the ramp then raises the RF heat to that cooling while the gun
    glides inwards: with the cooling fixed the gun loses int (R_L/R_sh) P_0 (1 - f(t)^2) dt
    (eqs. (6), (7), (15)) by the end of the ramp and arrives with dT_g/dt ~ 0 and the valve at rest
    (no swing). Same call as :class:`LandingLaw` (the integral is not advanced)."""

    def __init__(self, law: LandingLaw, offset_K: float = 0.0):
        self.law, self.offset_K = law, offset_K

    def __call__(self, x, t_cw, pump, t_heater_in, field, p_now_W, target_degC=None):
        integral = self.law.integral
        out = self.law(x, t_cw, pump, t_heater_in, 1.0, p_now_W, target_degC,
                       t1_target=self.law.t1_equilibrium(1.0) + self.offset_K)
        self.law.integral = integral
        return out


class LandingLaw:
    """The landing on T_res from the hot side with integral action on T_1 (one object per user).

    :func:`inversion_law` with the RF heat of the capture equilibrium on the hot side, the floor
    T_1 >= T_1,eq + ``floor_offset_K`` (eq. (6) at T_g = T_res, full RF heat at field f), the heater
    idling at ``heater_idle`` while the valve acts, and an integral of T_1 - T_1* (valve per K s,
    gated to ``gate_K`` around T_1* and frozen at the valve bounds) for the model error.
    """

    def __init__(self, plant: GunPlant, t_res: float, valve_op: float, heater_idle: float, tune: LawTuning,
                 *, floor_offset_K: float = 0.0, integral_per_K_s: float = 0.01, gate_K: float = 0.1,
                 period_s: float = 1.0, valve_slew_per_s: float | None = None):
        self.plant, self.t_res, self.valve_op, self.heater_idle = plant, t_res, valve_op, heater_idle
        self.tune, self.floor_offset_K = tune, floor_offset_K
        self.ki, self.gate_K, self.period_s = integral_per_K_s, gate_K, period_s
        self.valve_slew_per_s = valve_slew_per_s
        self.integral = 0.0

    def t1_equilibrium(self, field: float) -> float:
        """T_1 (degC) that holds T_g = T_res with the RF heat at ``field`` (eq. (6), steady state)."""
        p = self.plant.params
        q = p.coupling_ratio * field * field * p.forward_power_W - p.k_gun_env_W_K * (self.t_res - p.env_temperature_degC)
        return self.t_res - q / p.k_pipe_gun_W_K

    def planned_heat_W(self, t_g: float, field: float, p_now_W: float) -> float:
        """On the hot side the heat the gun gets once back in the capture range ((R_L/R_sh) f^2 P_0;
        on the hot branch of eq. (19) the present heat is smaller and moves little per kelvin of
        T_1, so planning with it lands far too slowly); on the cold side the present heat."""
        p = self.plant.params
        if t_g > self.t_res:
            return max(p_now_W, p.coupling_ratio * field * field * p.forward_power_W)
        return p_now_W

    def __call__(self, x, t_cw: float, pump: float, t_heater_in: float, field: float, p_now_W: float,
                 target_degC: float | None = None, t1_floor: float | None = None,
                 t1_target: float | None = None) -> tuple[float, float]:
        """(valve, heater); ``t1_floor`` (degC): a T_1 floor other than the capture equilibrium's;
        ``t1_target`` (degC): T_1* itself (:func:`inversion_law`)."""
        target = self.t_res if target_degC is None else target_degC
        floor = self.t1_equilibrium(field) + self.floor_offset_K if t1_floor is None else t1_floor
        v, h, t1_star = inversion_law(self.plant, x, t_cw, pump, t_heater_in, self.planned_heat_W(x[0], field, p_now_W),
                                      target, self.valve_op * field * field, self.tune, heater_idle=self.heater_idle,
                                      t1_floor=floor, integral=self.integral,
                                      valve_slew_per_s=self.valve_slew_per_s, t1_target=t1_target)
        err = x[1] - t1_star
        if abs(err) < self.gate_K and 0.0 < v < 1.0:
            self.integral += self.ki * err * self.period_s
        return v, h
