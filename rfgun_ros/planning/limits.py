"""The physical limit: minimum recovery time after an RF-off interval (issue #11 item 5).

Offline minimum-time optimal control on the *same* nonlinear plant as the closed loop (the rig of
:mod:`rfgun_ros.planning.rig`: :class:`rfgun_ros.loop.PlantRunner`, eqs. (4)-(35), with the LLRF
amplitude loop pulse by pulse and the RF restart profile), noise-free, with the inputs valve 0..1
and heater 0..1 under their slew limits, and with an *oracle*: the policy knows the exact state and
when the RF comes back.

Method (docs/recovery.md "Why this method"): switching-time optimisation over the structure of the
time-optimal solution. Valve and heater enter the model affinely (eqs. (22)-(24), (28)-(31)) and
are box- and rate-constrained, so by Pontryagin's principle the time-optimal controls are
bang-bang in their rates with a few switches, except on a singular arc (holding a state on a
target). The family is therefore

1. maximum heating for ``t_switch_s`` after the RF-off end: valve slewed at its limit to the side
   that gives the warmest gun inflow (closed, or open while the cold water is warmer than the
   circuit: start-up), heater full;
2. then the singular arc: the model-inversion law (:func:`rfgun_ros.planning.model.inversion_law`)
   that lands the gun on T_res from the stable hot branch of eq. (19) and holds it there, with its
   time constants ``tau_g_s``, ``tau_1_s`` and the floor of the return temperature
   ``floor_offset_K`` free.

During the RF-off interval the policy holds the gun at T_res (standby) -- for short trips that is
maximum heating, as the gun falls below T_res at once. The cost is the recovery time (until
|T_g - T_res| <= 10 mK for good over an evaluation window of ``hold_s`` after it); the four
parameters are optimised by Nelder-Mead from a coarse grid start, each evaluation one simulation
continued from a snapshot of the plant at the RF-off end. The result is the minimum over this
family: an upper bound of the true minimum time that the family makes tight up to the landing
(docs/recovery.md gives the energy argument for the heating part).

Pure module: no rclpy.
"""
from __future__ import annotations

import copy
import logging
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.optimize import minimize

from rfgun_ros.model.parameters import PlantParams, load_nominal
from rfgun_ros.model.plant import GunPlant
from rfgun_ros.model.trim import trim
from rfgun_ros.planning.model import LandingLaw, LawTuning, StateEstimator, dissipated_W, inversion_law
from rfgun_ros.planning.restart import ImmediateRestart, RfRestart
from rfgun_ros.planning.rig import CASES, DEFAULT_MAX_HEATER_STEP, Case, Rig, RfStatus, recovery_time_full_s
from rfgun_ros.loop import DEFAULT_MAX_VALVE_STEP

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PlanParams:
    """One member of the plan family (module doc); times in s, offset in K."""

    t_switch_s: float = 0.0
    tau_g_s: float = 8.0
    tau_1_s: float = 1.0
    floor_offset_K: float = -0.01


#: start points of the optimisation: (tau_g_s, tau_1_s, floor_offset_K); the grid plus the planner's
#: default landing (8 s, 1 s, -10 mK), so that the minimum is never above what the planner does
START_GRID = ((8.0, 1.0, -0.01),) + tuple((tg, t1, fo) for tg in (4.7, 6.0, 10.9) for t1 in (0.5, 2.2)
                                         for fo in (-0.015, -0.01, 0.0))


class OraclePolicy:
    """The plan family as a controller on the noise-free rig (knows when the RF is back)."""

    def __init__(self, params: PlantParams, plan: PlanParams, *, max_valve_step: float = DEFAULT_MAX_VALVE_STEP,
                 max_heater_step: float = DEFAULT_MAX_HEATER_STEP, standby_valve: float = 0.05,
                 ready_K: float = 0.005, restart: RfRestart | None = None, field_lead_s: float = 3.0):
        self.params = params
        self.restart = restart          # known restart profile: the law plans with the field ahead
        self.field_lead_s = field_lead_s
        self.plant = GunPlant(params)
        self.plan = plan
        self.t_res = params.resonance_temperature_degC     # eq. (18): the cavity's, not the set point
        op = trim(self.plant)
        self.valve_op, self.heater_op = op.valve, params.heater_fraction
        self.max_valve_step, self.max_heater_step = max_valve_step, max_heater_step
        self.standby_valve = standby_valve
        self.ready_K = ready_K
        self.est = StateEstimator(self.plant)
        self.rf_end_s = math.nan
        self.rf_permit = True
        self.mode = ""
        self._n_del = int(round(self.plant.total_delay_s))
        self._law: LandingLaw | None = None

    def reset(self, valve: float, heater: float) -> None:
        self.est.reset(valve)

    def update(self, m, rf: RfStatus) -> tuple[float, float]:
        est = self.est.update(m)
        x = est.x
        t_in = est.t1_history[-1 - self._n_del]
        p = self.params
        if not rf.on:
            self.mode = "standby"
            v, h, _ = inversion_law(self.plant, x, est.t_cw, est.pump, t_in, 0.0, self.t_res, self.standby_valve,
                                    LawTuning(tau_g_s=20.0))
            if not self.rf_permit and abs(x[0] - self.t_res) <= self.ready_K:
                self.rf_permit = True
        elif not (m.t_s >= self.rf_end_s):
            self.mode = "operation"
            v, h = self.valve_op, self.heater_op            # before the trip: the steady state
        elif m.t_s - self.rf_end_s < self.plan.t_switch_s:
            self.mode = "heat"
            v = 1.0 if est.t_cw > x[3] else 0.0             # the warmer of tank outlet and cold water
            h = 1.0
        else:
            self.mode = "land"
            if self._law is None:
                tune = LawTuning(tau_g_s=self.plan.tau_g_s, tau_1_s=self.plan.tau_1_s, tau_x_s=60.0, tau_v_s=1.5)
                self._law = LandingLaw(self.plant, self.t_res, self.valve_op, self.heater_op, tune,
                                       floor_offset_K=self.plan.floor_offset_K)
            f = rf.field_fraction
            f_law = f if self.restart is None else self.restart.field_fraction(m.t_s - self.rf_end_s + self.field_lead_s)
            v, h = self._law(x, est.t_cw, est.pump, t_in, f_law, dissipated_W(self.plant, x[0], self.t_res, f))
        v = _slew(v, m.valve_applied, self.max_valve_step)
        h = _slew(h, m.heater, self.max_heater_step)
        return v, h


def _slew(cmd: float, prev: float, step: float) -> float:
    cmd = min(max(float(cmd), 0.0), 1.0)
    return prev + math.copysign(step * (1.0 - 1e-12), cmd - prev) if step > 0 and abs(cmd - prev) > step else cmd


@dataclass
class LimitResult:
    """Minimum recovery time of one case (s from the RF-off end, or from the start of a start-up)."""

    case: Case
    min_time_s: float
    plan: PlanParams
    evaluations: int
    peak_mK: float          # largest |T_g - T_res| after the RF-off end on the optimal plan
    t_s: np.ndarray | None = None
    t_g: np.ndarray | None = None


def _run_from(rig: Rig, policy: OraclePolicy, n: int):
    t, tg, full = np.empty(n), np.empty(n), np.zeros(n, bool)
    for k in range(n):
        st = rig.status()
        m = rig.measure()
        v, h = policy.update(m, st)
        if policy.rf_permit:
            rig.permit()
        rig.advance(v, h)
        t[k], tg[k], full[k] = m.t_s, m.t_g_true, st.on and st.field_fraction >= 1.0
    return t, tg, full


class LimitProblem:
    """The minimum-time problem of one case: snapshot at the RF-off end, then evaluations."""

    def __init__(self, case: Case, *, params: PlantParams | None = None, restart: RfRestart | None = None,
                 hold_s: float = 300.0, horizon_s: float | None = None,
                 max_heater_step: float = DEFAULT_MAX_HEATER_STEP, rig=None):
        """``rig``: the plant + RF to optimise on (default: :class:`Rig` of ``case``, noise-free,
        with ``restart``); e.g. a :class:`~rfgun_ros.planning.rig.ScenarioRig` of a noise-free scenario
        (then ``restart`` is the profile the oracle plans with, from the RF-off end)."""
        self.case = case
        self.params = params or load_nominal()
        self.restart = restart or ImmediateRestart()
        self.hold_s = hold_s
        self.rig = rig if rig is not None else Rig(case, restart=self.restart, noise_K=0.0,
                                                   max_heater_step=max_heater_step)
        self.policy = OraclePolicy(self.params, PlanParams(), max_heater_step=max_heater_step,
                                   restart=None if isinstance(self.restart, ImmediateRestart) else self.restart)
        self.policy.rf_permit = case.startup_degC is None
        self.policy.reset(self.rig.plant.valve_applied, self.rig.plant.heater_applied)
        self.policy.rf_end_s = case.rf_end_s
        # run to the RF-off end (start-up: until the gun is warm and the RF permitted)
        limit = int(round(case.rf_end_s)) if case.startup_degC is None else 6 * 3600
        k = 0
        while k < limit:
            st = self.rig.status()
            m = self.rig.measure()
            v, h = self.policy.update(m, st)
            if self.policy.rf_permit:
                self.rig.permit()
            self.rig.advance(v, h)
            k += 1
            if case.startup_degC is not None and self.rig.permitted:
                break
        self.rf_end_s = self.rig.rf_end_s if case.startup_degC is None else self.rig.t_s
        self.policy.rf_end_s = self.rf_end_s
        self.t_from_s = case.rf_end_s if case.startup_degC is None else 0.0
        self.horizon_s = horizon_s or 1500.0
        self._snap = (copy.deepcopy(self.rig), copy.deepcopy(self.policy))
        self.evaluations = 0

    def evaluate(self, plan: PlanParams) -> tuple[float, np.ndarray, np.ndarray]:
        """Recovery time (s, inf if not back for good within the horizon) of ``plan``."""
        rig, pol = copy.deepcopy(self._snap[0]), copy.deepcopy(self._snap[1])
        pol.plan = plan
        pol._law = None
        t, tg, full = _run_from(rig, pol, int(self.horizon_s + self.hold_s))
        self.evaluations += 1
        # back inside the band for good with the RF at full field (issue #11's definition)
        tr = recovery_time_full_s(t, tg, self.params.setpoint_degC, self.rf_end_s, full)
        if tr > self.horizon_s:
            tr = math.inf
        return tr + (self.rf_end_s - self.t_from_s), t, tg

    def solve(self, maxfev: int = 24, grid=None) -> LimitResult:
        """Grid start (``grid``: (tau_g_s, tau_1_s, floor_offset_K) points, default
        :data:`START_GRID`), then Nelder-Mead (``maxfev`` simulations) on (t_switch, tau_g, tau_1,
        floor offset)."""
        best = (math.inf, PlanParams())
        for tg_, t1_, fo in (START_GRID if grid is None else grid):
            pl = PlanParams(0.0, tg_, t1_, fo)
            v = self.evaluate(pl)[0]
            if v < best[0]:
                best = (v, pl)
            if v == 0.0:
                break

        def cost(z):
            pl = PlanParams(max(z[0], 0.0), max(z[1], 1.0), max(z[2], 0.5), z[3])
            v = self.evaluate(pl)[0]
            return v if math.isfinite(v) else 1e6

        x0 = np.array([best[1].t_switch_s, best[1].tau_g_s, best[1].tau_1_s, best[1].floor_offset_K])
        if math.isfinite(best[0]) and best[0] > 0 and maxfev > 0:
            res = minimize(cost, x0, method="Nelder-Mead",
                           options=dict(maxfev=maxfev, xatol=1.0, fatol=1.0,
                                        initial_simplex=x0 + np.array([[0, 0, 0, 0], [20, 0, 0, 0], [0, 2, 0, 0],
                                                                        [0, 0, 1, 0], [0, 0, 0, 0.01]])))
            if res.fun < best[0]:
                z = res.x
                best = (res.fun, PlanParams(max(z[0], 0.0), max(z[1], 1.0), max(z[2], 0.5), z[3]))
        tr, t, tg = self.evaluate(best[1])
        after = t >= self.rf_end_s
        peak = float(np.max(np.abs(tg[after] - self.params.setpoint_degC)) * 1e3) if np.any(after) else math.nan
        return LimitResult(self.case, tr, best[1], self.evaluations, peak, t, tg)


def compute_limits(cases=CASES, *, restart: RfRestart | None = None, params: PlantParams | None = None,
                   progress: Callable[[str], None] | None = None) -> list[LimitResult]:
    """The minimum recovery time of every case (a few minutes for the whole table)."""
    out = []
    for c in cases:
        if progress:
            progress(f"{c.name}: simulating to the RF-off end ...")
        prob = LimitProblem(c, params=params, restart=restart)
        r = prob.solve()
        if progress:
            progress(f"{c.name}: minimum {r.min_time_s:.0f} s ({r.evaluations} simulations)")
        out.append(r)
    return out


def markdown_table(results: list[LimitResult]) -> str:
    lines = ["| case | minimum recovery time s | t_switch s | tau_g s | tau_1 s | floor offset mK | peak mK | simulations |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in results:
        p = r.plan
        lines.append(f"| {r.case.name} | {r.min_time_s:.0f} | {p.t_switch_s:.0f} | {p.tau_g_s:.1f} | {p.tau_1_s:.1f} | "
                     f"{p.floor_offset_K * 1e3:.0f} | {r.peak_mK:.0f} | {r.evaluations} |")
    return "\n".join(lines)

