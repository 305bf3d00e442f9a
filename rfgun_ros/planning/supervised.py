"""The supervisor's controller in the in-process loop: :class:`RecoveryPlanner` (+ optionally the
resonance tracker) on a scenario file, with the LLRF's RF state machine (issue #11 results).

:class:`SupervisedController` adapts the planner to the controller protocol of
:func:`rfgun_ros.loop.run_closed_loop` (``reset(valve)``, ``update(m) -> (valve, heater)``): the RF
state of the tick comes from the LLRF's report in the measurement (``rf_state_code``,
``field_fraction``; topic /rfgun/llrf/rf_state), the start-up permit goes to the LLRF's state
machine through :meth:`before_tick` (``request_on``), and, with a
:class:`~rfgun_ros.supervision.resonance.ResonanceTracker`, the set point the planner's MPC holds
is the tracker's (from the measured detuning, topic /rfgun/llrf/detuning), frozen while the
planner is not in operation.

:func:`run_supervised` runs one scenario and :func:`scenario_figures` computes the figures of
the issue's results table. Pure module: no rclpy.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from rfgun_ros.loop import LoopLog, Measurement, run_closed_loop
from rfgun_ros.model.rf_state import OFF, ON, RESTARTING, STATE_CODES, TRIPPED
from rfgun_ros.planning.planner import OPERATION, STARTUP, RecoveryPlanner
from rfgun_ros.planning.restart import RampRestart
from rfgun_ros.planning.rig import RfStatus
from rfgun_ros.scenario import Scenario
from rfgun_ros.supervision.resonance import ResonanceTracker

_NAMES = {v: k for k, v in STATE_CODES.items()}


def rf_status(m: Measurement) -> RfStatus:
    """The planner's RF status from the LLRF's report of the tick. ``tripped`` (interlock, incl.
    its restart delay) counts as RF off for the planner: the RF-off interval ends when the field
    ramp starts (state ``restarting``)."""
    state = _NAMES.get(int(m.rf_state_code), None)
    if state is None:     # no report: infer from the forward power of the last tick
        on = m.p_for_W > 0.0
        return RfStatus(on, 1.0 if on else 0.0, ON if on else OFF)
    f = float(m.field_fraction) if math.isfinite(m.field_fraction) else 0.0
    if state in (OFF, TRIPPED):
        return RfStatus(False, 0.0, OFF)
    return RfStatus(True, f, RESTARTING if state == RESTARTING else ON)


class SupervisedController:
    """RecoveryPlanner (+ tracker) as a loop controller; see the module doc.

    ``ramp_s``: the field ramp of the RF state machine (the planner's restart profile: the ramp
    from the start of ``restarting``; None = the planner holds the present field fraction).
    """

    def __init__(self, planner: RecoveryPlanner, *, tracker: ResonanceTracker | None = None,
                 period_s: float = 1.0):
        self.planner = planner
        self.tracker = tracker
        self.period_s = period_s
        self.setpoints: list[float] = []
        self.modes: list[str] = []

    @property
    def mode(self) -> str | None:
        return self.planner.mode

    def reset(self, valve: float, heater: float | None = None) -> None:
        self.planner.reset(valve, heater)
        self.setpoints, self.modes = [], []

    def before_tick(self, k: int, plant, llrf) -> None:
        """Start-up: when the planner permits the RF, the supervisor switches it on."""
        pl = self.planner
        if pl.mode == STARTUP and pl.rf_permit and llrf.rf.state == OFF:
            llrf.rf.request_on(plant.t_s, "supervisor: gun ready at T_res")

    def update(self, m: Measurement) -> tuple[float, float]:
        rf = rf_status(m)
        if self.tracker is not None:
            hold = self.planner.mode != OPERATION
            sp = self.tracker.update(m.detuning_K, self.period_s, rf_full=rf.on and rf.field_fraction >= 1.0,
                                     hold=hold)
            m = dataclasses.replace(m, setpoint=sp)
            # the tracker's set point is the supervisor's estimate of the resonance: the planner's
            # capture range, standby target and landing follow it (else a drift beyond 25 mK from the
            # model's T_res would send a well-held gun into 'recovery' towards the old resonance)
            self.planner.set_resonance(sp)
        out = self.planner.update(m, rf)
        self.setpoints.append(m.setpoint)
        self.modes.append(self.planner.mode)
        return out


def make_supervised(scenario: Scenario, *, tracker: bool = False, edge_ramp: bool = True) -> SupervisedController:
    """The supervisor for ``scenario``: planner on the controllers' model parameters, the restart
    profile of the scenario's RF interlock (ramp from the start of ``restarting``, ``ramp_s`` in s).
    ``edge_ramp``: the hot-edge ramp (docs/recovery.md "Robustness";
    :func:`rfgun_ros.supervision.operating.edge_ramp_config` with the scenario's sensor noise and the
    interlock's pausing ramp, as the graph's :func:`~rfgun_ros.supervision.operating.make_planner`).
    On by default, as in the graph: over noise seeds it removes the second trips of the landing law
    alone after a restart from outside the capture range; ``edge_ramp=False`` is the planner before
    (the clock profile of the ramp, ``rfgun results --recovery --no-edge-ramp``)."""
    from rfgun_ros.supervision.operating import restart_and_config
    ramp, config = restart_and_config(scenario.rf_interlock.ramp_s, scenario.sensor_noise_std_K, edge_ramp=edge_ramp)
    pl = RecoveryPlanner(scenario.model_params(), restart=ramp, period_s=scenario.control_period_s, config=config)
    tr = ResonanceTracker(scenario.inputs_at(0.0).setpoint_degC) if tracker else None
    return SupervisedController(pl, tracker=tr, period_s=scenario.control_period_s)


@dataclass
class SupervisedRun:
    scenario: Scenario
    log: LoopLog
    setpoint: np.ndarray        # the set point the controller held (tracker's, or the ramped profile)
    modes: list
    trips: int                  # trips of the RF state machine over the run
    transitions: list
    tracker: bool = False


def run_supervised(scenario: Scenario, *, tracker: bool = False, progress=None,
                   edge_ramp: bool = True) -> SupervisedRun:
    """Run ``scenario`` in process with :func:`make_supervised` (``tracker``, ``edge_ramp``: the
    hot-edge ramp, the default)."""
    ctl = make_supervised(scenario, tracker=tracker, edge_ramp=edge_ramp)
    holder = {}

    def before(k, plant, llrf):
        holder["llrf"] = llrf
        ctl.before_tick(k, plant, llrf)

    lg = run_closed_loop(scenario, ctl, progress=progress, before_tick=before)
    llrf = holder.get("llrf")
    return SupervisedRun(scenario, lg, np.array(ctl.setpoints), list(ctl.modes),
                         llrf.rf.trips if llrf is not None else 0, list(ctl.planner.transitions), tracker)


# ---- the results table of issue #11 (docs/results.md) ----------------------------------------

#: (scenario, tracker) rows of the table, in order; the trips, RF-off and start-up rows have a
#: computed minimum, the others not (no recovery from an RF loss)
RECOVERY_SCENARIOS = (
    ("trip_0p1s", False), ("trip_1s", False), ("trip_10s", False), ("trip_90s", False),
    ("trip_10min", False), ("trip_1h", False), ("rf_off_8h", False), ("startup_30degC", False),
    ("resonance_drift_12h", False), ("resonance_drift_12h", True),
    ("setpoint_step_plus20mK", False), ("setpoint_step_minus20mK", False),
)


def _case_of(sc: Scenario):
    """The planning Case of a scenario (for the minimum-time computation), or None (no RF loss)."""
    from rfgun_ros.planning.rig import Case
    if sc.initial_circuit_degC is not None:
        return Case(sc.name, startup_degC=sc.initial_circuit_degC, after_s=sc.duration_s)
    wins = list(sc.rf_off) + [w for w in sc.rf_operator_off if w[0] > 0.0]
    if not wins:
        return None
    a, b = wins[0]
    return Case(sc.name, rf_off_s=b - a, trip_at_s=a, after_s=sc.duration_s - b)


def _t_from_s(sc: Scenario) -> float:
    """Where the recovery time counts from: the end of the RF-off window (start-up: 0; a set point
    step: its time)."""
    if sc.initial_circuit_degC is not None:
        return 0.0
    ends = [b for _, b in sc.rf_off] + [b for a, b in sc.rf_operator_off if a > 0.0]
    if ends:
        return max(ends)
    steps = [float(c.args["time_s"]) for c in sc.setpoint.components if c.kind == "step"]
    return max(steps) if steps else math.nan


def limit_for(sc: Scenario, *, progress=None):
    """The computed minimum (LimitResult) of a scenario with an RF loss, on the scenario's own
    plant and RF state machine (noise-free; oracle with the restart profile), or None."""
    from rfgun_ros.planning.limits import LimitProblem
    from rfgun_ros.planning.rig import ScenarioRig
    case = _case_of(sc)
    if case is None:
        return None
    quiet = dataclasses.replace(sc, sensor_noise_std_K=0.0)
    il = sc.rf_interlock
    delay = 0.0 if (sc.rf_operator_off or sc.initial_circuit_degC is not None) else il.restart_delay_s
    prob = LimitProblem(case, params=sc.model_params(), restart=RampRestart(delay, il.ramp_s),
                        rig=ScenarioRig(quiet))
    return prob.solve()


def scenario_row(run: SupervisedRun, limit=None) -> dict:
    """The figures of one row (see docs/results.md, "RF trips, restarts ...")."""
    sc, lg = run.scenario, run.log
    t_from = _t_from_s(sc)
    full = (lg.rf_state_code == STATE_CODES[ON]) & (lg.field_fraction >= 1.0)
    sp = run.setpoint      # what the controller held: the ramped set point (or the tracker's)
    # the set point asked for: the scenario's profile (a step: the new set point), or the tracker's
    target = sp if run.tracker else np.array([sc.setpoint.value(t) for t in lg.t_s])
    from rfgun_ros.planning.rig import recovery_time_full_s
    if math.isfinite(t_from):
        tr = recovery_time_full_s(lg.t_s, lg.t_g_true, target, t_from, full)
        after = lg.t_s >= t_from
    else:
        tr = math.nan     # nothing to recover from
        after = np.ones(len(lg.t_s), bool)
    err = lg.t_g_true - sp
    back = bool(np.all(np.abs(err[after]) <= 0.010)) if not math.isfinite(t_from) else math.isfinite(tr)
    requested = len(sc.rf_off)
    psi = lg.detuning_rad[np.isfinite(lg.detuning_rad)]
    lim = limit.min_time_s if limit is not None else math.nan
    ratio = (tr / lim if lim > 0 else (1.0 if tr == 0 else math.inf)) if limit is not None else math.nan
    return dict(scenario=sc.name, tracker=run.tracker, back=back,
                second_trips=max(run.trips - requested, 0), recovery_s=tr, limit_s=lim, ratio=ratio,
                peak_mK=float(np.max(np.abs(err[after])) * 1e3),
                rms_psi_deg=float(np.degrees(np.sqrt(np.mean(psi ** 2)))) if len(psi) else math.nan,
                rms_mK=float(np.sqrt(np.mean(err[after] ** 2)) * 1e3))


def run_recovery_table(names=RECOVERY_SCENARIOS, *, progress=None, edge_ramp: bool = True) -> list[dict]:
    """Run each (scenario, tracker) of ``names`` with the supervisor (``edge_ramp``: the hot-edge
    ramp of :func:`make_supervised`, the default; False: the planner before), compute its minimum; rows."""
    from rfgun_ros.scenario import load_scenario
    rows = []
    limits: dict[str, object] = {}
    for name, trk in names:
        sc = load_scenario(name)
        if progress:
            progress(f"{sc.name}{' + tracker' if trk else ''}: closed loop ({sc.duration_s / 3600:.1f} h) ...")
        step = max(1, int(3600 / sc.control_period_s))
        run = run_supervised(sc, tracker=trk, edge_ramp=edge_ramp, progress=(lambda k, n: progress(f"  {sc.name}: {k}/{n} ticks")
                                                        if progress and k % step < 600 and k > 1 else None))
        if sc.name not in limits:
            case = _case_of(sc)
            if case is not None and progress:
                progress(f"{sc.name}: computed minimum ...")
            limits[sc.name] = limit_for(sc)
        row = scenario_row(run, limits[sc.name])
        rows.append(row)
        if progress:
            progress(f"{sc.name}: " + ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                                                for k, v in row.items() if k != "scenario"))
    return rows


def _f(v: float, fmt: str) -> str:
    if v == math.inf:
        return "never"
    return format(v, fmt) if math.isfinite(v) else "-"


def recovery_markdown(rows: list[dict]) -> str:
    lines = ["| scenario | back inside +-10 mK and stayed | second trips (controller) | recovery time s | "
             "computed minimum s | ratio | peak mK | RMS detuning angle deg |",
             "|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        name = r["scenario"] + (" + resonance tracker" if r["tracker"] else
                                (" (fixed set point)" if r["scenario"].startswith("resonance") else ""))
        lines.append(f"| {name} | {'yes' if r['back'] else 'NO'} | {r['second_trips']} | "
                     f"{_f(r['recovery_s'], '.0f')} | "
                     f"{_f(r['limit_s'], '.0f')} | {_f(r['ratio'], '.3f')} | {r['peak_mK']:.1f} | "
                     f"{_f(r['rms_psi_deg'], '.2f')} |")
    return "\n".join(lines)


def goal_lines(rows: list[dict]) -> list[str]:
    """The issue's goals computed from the rows."""
    out = []
    rec = [r for r in rows if math.isfinite(r["limit_s"])]
    ok = [r for r in rec if r["back"] and r["second_trips"] == 0 and r["ratio"] <= 1.25]
    if rec:
        bad = ", ".join(f"{r['scenario']} (ratio {r['ratio']:.2f}, second trips {r['second_trips']})"
                        for r in rec if r not in ok)
        out.append(f"- RF loss rows back for good, no second trip, within 1.25x of the computed minimum: "
                   f"**{len(ok)} of {len(rec)}**" + (f"; not met: {bad}" if bad else ""))
    drift = {r["tracker"]: r for r in rows if r["scenario"].startswith("resonance_drift")}
    if True in drift:
        t = drift[True]
        fixed = f" against {drift[False]['rms_psi_deg']:.1f} deg with the fixed set point" if False in drift else ""
        out.append(f"- Resonance drift with the tracker: RMS detuning angle {t['rms_psi_deg']:.2f} deg "
                   f"({'ok' if t['rms_psi_deg'] <= 2.0 else 'NOT met'}, goal <= 2 deg){fixed}")
    steps = [r for r in rows if r["scenario"].startswith("setpoint_step")]
    if steps:
        good = [r for r in steps if r["back"] and r["second_trips"] == 0]
        out.append("- Set point steps back inside +-10 mK of the new set point, no trip: "
                   f"**{len(good)} of {len(steps)}**")
    return out


def recovery_doc(table: str, wall_s: float, rows: list[dict] | None = None, how: str = "",
                 edge_ramp: bool = True) -> str:
    """The docs/results.md section around the table (definitions, the command, the goals);
    ``edge_ramp``: the planner the table was run with (:func:`make_supervised`)."""
    goals = "\n".join(["", "Goals (computed from the table):", ""] + goal_lines(rows)) + "\n" if rows else ""
    how = how or f"{wall_s / 60:.0f} min on the shared 2-core machine"
    ramp = ("through a field ramp that starts outside the capture range the hot-edge ramp, the default "
            "(docs/recovery.md, \"Robustness\")" if edge_ramp else
            "run with `--no-edge-ramp`: through the field ramp the landing law alone, without the hot-edge ramp "
            "(docs/recovery.md, \"Robustness\")")
    return f"""## RF trips, restarts, standby, start-up, resonance drift, set point steps (issue #11)

Produced by `rfgun results --recovery` (in-process, {how};
progress on stderr): each scenario file of config/scenarios/ through `rfgun_ros.loop.run_closed_loop`
(the lockstep order of the node graph: the plant, the LLRF with the RF state machine of
config/rf_interlock.yaml -- interlock delay 10 s, field ramp 30 s that pauses on unheld pulses, a trip
after 10 unheld pulses at full field -- and the supervisor's set point ramp) with the supervisor's
controller `RecoveryPlanner` (rfgun_ros/planning/, docs/recovery.md: the `offset_free_ff` MPC in
operation, the nonlinear planner with the heater in standby/recovery/start-up; {ramp}), 1 mK sensor noise,
the scenario's seed. The computed minimum is `rfgun_ros.planning.limits.LimitProblem` on the *same*
scenario (plant, RF state machine, resonance) without noise, with an oracle that knows the state and
the restart profile (docs/recovery.md, "The minimum time").

* back inside +-10 mK and stayed: the true T_g is inside +-10 mK of the set point with the RF at full
  field from the recovery time to the end of the run (drift, steps: over the whole run after the step);
* second trips: trips of the RF interlock beyond the scenario's trip requests (field not held for 10
  pulses at full field: caused by the controller);
* recovery time: from the end of the RF-off window (start-up: from t = 0; set point step: from the
  step) until |T_g - T_g,SP| <= 10 mK for good with the RF at full field; ratio = recovery / minimum
  (goal <= 1.25);
* peak: largest |T_g - T_g,SP| after the RF-off end (drift: over the run; set point step: against the
  ramped set point the controller holds, after the step), mK; the recovery time of a step counts
  against the new set point;
* RMS detuning angle: of the LLRF's measured psi over the ticks with RF (`/rfgun/llrf/detuning`).

The resonance tracker (`rfgun_ros.supervision.resonance.ResonanceTracker`, time constant 600 s, bound
+-50 mK, rate 1e-5 K/s; gains from the model in its module doc) moves the set point to the resonance from
the measured detuning; it is frozen outside operation. The set point steps run without it (it would
undo a deliberate detuning).

{table}
{goals}"""
