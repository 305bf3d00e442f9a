"""Recovery planner and minimum-time limit (rfgun_ros.planning): physics checks, in-process
recovery against the computed minimum, bumpless hand-over, mode decision, actuator contract."""
from __future__ import annotations

import math

import numpy as np
import pytest

from rfgun_ros.loop import DEFAULT_MAX_VALVE_STEP
from rfgun_ros.model.parameters import load_nominal
from rfgun_ros.planning.limits import LimitProblem, PlanParams
from rfgun_ros.planning.planner import (OPERATION, RECOVERY, STANDBY, STARTUP, RecoveryPlanner,
                                        capture_half_width_K, decide_mode)
from rfgun_ros.planning.restart import ImmediateRestart, RampRestart, make_restart
from rfgun_ros.planning.rig import Case, Rig, RfStatus, recovery_time_s, run_rig
from rfgun_ros.errors import ConfigError

PARAMS = load_nominal()
COARSE = RecoveryPlanner(PARAMS).cfg.landing_candidates + ((6.0, 2.0, 0.0),)   # a small start grid (s, s, K)
T_RES = PARAMS.setpoint_degC


@pytest.fixture(scope="module")
def short_trip_limit():
    """The minimum for a 0.1 s trip (one missed pulse) and its problem (reused by several tests)."""
    prob = LimitProblem(Case("trip 0.1 s", 0.1))
    return prob, prob.solve(maxfev=8, grid=COARSE)


def test_zero_length_trip_needs_no_recovery():
    res = LimitProblem(Case("no trip", 0.0)).solve(maxfev=0, grid=COARSE)
    assert res.min_time_s == 0.0
    assert res.peak_mK < 1.0


def test_one_missed_pulse_loses_the_capture_range_and_costs_minutes(short_trip_limit):
    # the energy argument (docs/recovery.md): the gun falls to the cold branch of eq. (19) and the
    # 200 l tank must be heated by about 3.5 K with 6 kW before the RF can capture it again
    _, res = short_trip_limit
    cw = PARAMS.water_heat_capacity_J_m3K
    lower = cw * PARAMS.tank_volume_m3 * 3.0 / PARAMS.heater_max_power_W     # > 3 K of tank water, s
    assert math.isfinite(res.min_time_s)
    assert res.min_time_s > lower
    assert res.peak_mK > 1000.0


def test_minimum_is_not_beaten_by_simple_bang_bang_plans(short_trip_limit):
    prob, res = short_trip_limit
    others = [prob.evaluate(PlanParams(t_switch_s=ts, tau_g_s=tg))[0]
              for ts, tg in ((0.0, 3.0), (60.0, 6.0), (200.0, 6.0), (0.0, 15.0))]
    assert res.min_time_s <= min(others) + 1e-9


def test_bound_is_monotone_in_trip_length():
    # longer trips: the standby heats during the RF-off interval, so the time after its end does not
    # grow, while the time from the trip start does not shrink
    lims = [(L, LimitProblem(Case(f"trip {L}", L)).solve(maxfev=0, grid=COARSE).min_time_s) for L in (0.1, 10.0, 90.0)]
    for (l1, t1), (l2, t2) in zip(lims, lims[1:]):
        assert t2 <= t1 + 1.0
        assert l2 + t2 >= l1 + t1 - 1.0


def test_planner_brings_the_gun_back_from_a_short_trip_within_1_25_of_the_minimum():
    case = Case("trip 1 s", 1.0, trip_at_s=60.0, after_s=1300.0)
    lim = LimitProblem(case).solve(maxfev=6, grid=COARSE)
    pl = RecoveryPlanner(PARAMS)
    lg = run_rig(case, pl)
    tr = recovery_time_s(lg.t_s, lg.t_g_true, T_RES, lg.rf_end_s)
    assert math.isfinite(lim.min_time_s)
    assert tr <= 1.25 * lim.min_time_s
    assert lg.mode[-1] == OPERATION
    # bumpless: every command within the drives' slew limits of the applied position
    assert lg.valve_rate_limited == 0 and lg.heater_rate_limited == 0
    dv = np.abs(np.diff(lg.valve_cmd))
    assert np.max(dv) <= 2 * DEFAULT_MAX_VALVE_STEP + 1e-12
    k = next(i for i, (a, b) in enumerate(zip(lg.mode, lg.mode[1:])) if a == RECOVERY and b == OPERATION) + 1
    assert abs(lg.valve_cmd[k] - lg.valve[k - 1]) <= DEFAULT_MAX_VALVE_STEP + 1e-12
    # and the MPC holds the band after the hand-over
    assert np.max(np.abs(lg.t_g_true[k:] - T_RES)) < 0.010


def test_standby_holds_the_gun_at_the_resonance_with_the_heater():
    case = Case("rf off", 3000.0, trip_at_s=10.0, after_s=1.0)
    pl = RecoveryPlanner(PARAMS)
    lg = run_rig(case, pl, duration_s=2900.0)
    late = lg.t_s > 2000.0
    assert set(np.array(lg.mode)[late]) == {STANDBY}
    assert np.max(np.abs(lg.t_g_true[late] - T_RES)) < 0.005
    # heat balance of the held state: the heater carries the losses and the open valve's cold water
    assert 0.0 < np.mean(lg.heater[late]) < 1.0


def test_decide_mode():
    on, off = RfStatus(True, 1.0), RfStatus(False, 0.0, "off")
    ramp = RfStatus(True, 0.5, "restarting")
    assert decide_mode(None, on, T_RES, T_RES, settled=False) == OPERATION
    assert decide_mode(None, on, T_RES - 31.0, T_RES, settled=False) == STARTUP
    assert decide_mode(None, off, T_RES, T_RES, settled=False) == STANDBY
    assert decide_mode(OPERATION, off, T_RES, T_RES, settled=True) == STANDBY
    assert decide_mode(OPERATION, on, T_RES - 0.02, T_RES, settled=False) == OPERATION
    assert decide_mode(OPERATION, on, T_RES - 0.03, T_RES, settled=False) == RECOVERY
    assert decide_mode(STANDBY, on, T_RES, T_RES, settled=False) == RECOVERY
    assert decide_mode(RECOVERY, ramp, T_RES, T_RES, settled=True) == RECOVERY     # field not yet full
    assert decide_mode(RECOVERY, on, T_RES, T_RES, settled=True) == OPERATION
    assert decide_mode(STARTUP, off, T_RES, T_RES, settled=True) == STARTUP


def test_capture_half_width_closed_form():
    # f^2 P0 (1 + tan^2) = P_max at the edge: with P_max = 2 P0, tan psi = 1 at f = 1 (38.5 mK)
    alpha = abs(PARAMS.detuning_coeff_per_K)
    assert capture_half_width_K(PARAMS, 1.0) == pytest.approx(1.0 / alpha)
    assert capture_half_width_K(PARAMS, 0.5) == pytest.approx(math.sqrt(7.0) / alpha)


def test_restart_profiles():
    assert ImmediateRestart().field_fraction(-0.1) == 0.0 and ImmediateRestart().field_fraction(0.0) == 1.0
    r = RampRestart(delay_s=5.0, ramp_s=20.0)
    assert [r.field_fraction(t) for t in (0.0, 5.0, 15.0, 25.0, 100.0)] == [0.0, 0.0, 0.5, 1.0, 1.0]
    assert make_restart("ramp:5:20") == r
    with pytest.raises(ConfigError, match="ramp:DELAY_S:RAMP_S"):
        make_restart("ramp:5")
    with pytest.raises(ConfigError, match="delay_s"):
        RampRestart(delay_s=-1.0)


def test_rig_heater_actuator_contract():
    rig = Rig(Case("none", 0.0, after_s=10.0), noise_K=0.0, max_heater_step=0.1)
    h0 = rig.plant.heater_applied
    rig.measure()
    rig.advance(rig.plant.valve_applied, 1.0)
    assert rig.plant.heater_applied == pytest.approx(h0 + 0.1)         # slew limit
    rig.measure()
    rig.advance(rig.plant.valve_applied, float("nan"))
    assert rig.plant.heater_applied == pytest.approx(h0 + 0.1)         # non-finite: held
    for _ in range(5):
        rig.measure()
        rig.advance(rig.plant.valve_applied, -3.0)
    assert rig.plant.heater_applied == 0.0                             # clamped to [0, 1]
    with pytest.raises(ConfigError, match="max_heater_step"):
        Rig(Case("none", 0.0), max_heater_step=-1.0)


def test_inversion_law_returns_the_trim_point_at_the_operating_point():
    # eqs. (4), (6), (24), (27), (31) solved backwards at the steady state must give back its inputs
    from rfgun_ros.model.plant import GunPlant
    from rfgun_ros.model.trim import trim
    from rfgun_ros.planning.model import LawTuning, inversion_law
    plant = GunPlant(PARAMS)
    op = trim(plant)
    x = op.state
    p_diss = PARAMS.coupling_ratio * PARAMS.forward_power_W
    valve, heater, t1_star = inversion_law(plant, x, PARAMS.cold_water_degC, PARAMS.pump_fraction, x[1], p_diss,
                                           T_RES, op.valve, LawTuning())
    assert valve == pytest.approx(op.valve, abs=1e-9)
    assert heater == pytest.approx(PARAMS.heater_fraction, abs=1e-9)
    assert t1_star == pytest.approx(x[1], abs=1e-9)


def test_state_estimator_reconstructs_the_unmeasured_tank_outlet():
    rig = Rig(Case("trip", 5.0, trip_at_s=5.0, after_s=60.0), noise_K=0.0)
    pl = RecoveryPlanner(PARAMS)
    pl.reset(rig.plant.valve_applied, rig.plant.heater_applied)
    for _ in range(60):
        st = rig.status()
        m = rig.measure()
        v, h = pl.update(m, st)
        truth = list(rig.plant.sim.x)
        est = pl.last_estimate.x
        # exact discretisation of eq. (29) vs. the plant's RK4 steps of 0.5 s: agree to ~1e-6
        assert est[2] == pytest.approx(truth[2], abs=1e-5)      # valve_filt by eq. (29)
        assert est[3] == pytest.approx(truth[3], abs=1e-5)      # T_x from T_4 by eq. (31), K
        rig.advance(v, h)


def test_mpc_start_from_state_at_the_operating_point_is_bumpless():
    from rfgun_ros.control.config import load_mpc_config
    from rfgun_ros.control.mpc import MpcController
    from rfgun_ros.loop import Measurement
    mpc = MpcController(load_mpc_config(None, variant="offset_free_ff"), PARAMS)
    y = mpc.op.outputs
    m = Measurement(0.0, y[0], y[1], y[2], y[3], y[4], PARAMS.cold_water_degC, T_RES, mpc.op.valve,
                    PARAMS.heater_fraction, PARAMS.pump_fraction, PARAMS.forward_power_W, y[0],
                    p_cav_W=PARAMS.forward_power_W)
    mpc.start_from_state(mpc.op.valve, np.zeros(mpc.aug.n))
    assert mpc.update(m) == pytest.approx(mpc.op.valve, abs=1e-6)     # no start-up hold, no kick
    with pytest.raises(ConfigError, match="start_from_state"):
        mpc.start_from_state(0.4, np.zeros(3))


def test_ramped_restart_known_to_the_planner_after_a_warm_standby():
    # the planner plans with the restart profile: within 1.25 of the minimum for that profile, and the
    # ramp keeps the swing (and the pulses at the klystron limit) below the immediate restart's
    case = Case("standby 1500 s", 1500.0, trip_at_s=10.0, after_s=400.0)
    ramp = RampRestart(delay_s=5.0, ramp_s=60.0)
    lim = LimitProblem(case, restart=ramp).solve(maxfev=0, grid=COARSE)
    runs = {}
    for name, r in (("ramp", ramp), ("immediate", ImmediateRestart())):
        lg = run_rig(case, RecoveryPlanner(PARAMS, restart=r), restart=r)
        after = lg.t_s >= lg.rf_end_s
        runs[name] = (recovery_time_s(lg.t_s, lg.t_g_true, T_RES, lg.rf_end_s),
                      np.max(np.abs(lg.t_g_true[after] - T_RES)), lg.saturated_pulses)
    assert runs["ramp"][0] <= 1.25 * lim.min_time_s
    assert runs["ramp"][1] < runs["immediate"][1]
    assert runs["ramp"][2] < runs["immediate"][2]


def test_rig_detunes_against_the_resonance_not_the_set_point():
    # eq. (18) as tan psi = alpha (T_g - T_res): a cavity resonant 20 mK above the set point; the rig
    # starts in the steady state at the set point, so the LLRF measures -20 mK and holds the field
    # with P_0 (1 + tan^2 psi), the cavity taking P_0 (eq. (15))
    from rfgun_ros.scenario import scenario_from_mapping
    sc = scenario_from_mapping({"name": "res+20", "duration_s": 20, "sensor_noise_std_K": 0.0,
                                "resonance_drift": [{"type": "constant", "value": 0.02}]}, where="test")
    rig = Rig(Case("none", 0.0, after_s=20.0), noise_K=0.0, scenario=sc)
    assert rig.t_res == pytest.approx(T_RES + 0.02)
    for _ in range(5):
        m = rig.measure()
        rig.advance(rig.plant.valve_applied, rig.plant.heater_applied)
    tp = PARAMS.detuning_coeff_per_K * (m.t_g_true - rig.t_res)
    assert m.t_g_true == pytest.approx(T_RES, abs=1e-6)
    assert m.detuning_K == pytest.approx(m.t_g_true - rig.t_res, abs=1e-12)
    assert m.detuning_rad == pytest.approx(math.atan(tp), abs=1e-12)
    assert rig._p_avg == pytest.approx(PARAMS.forward_power_W * (1 + tp * tp), rel=1e-6)
    assert m.p_cav_W == pytest.approx(PARAMS.forward_power_W, rel=1e-6)


def test_planner_takes_the_resonance_parameter_not_the_set_point():
    p = PARAMS.replace(resonance_temperature_degC=T_RES + 0.015)
    pl = RecoveryPlanner(p)
    assert pl.t_res == pytest.approx(T_RES + 0.015) and pl.t_res != p.setpoint_degC
    assert pl.predictor.t_res == pl.t_res and pl.law.t_res == pl.t_res
    pl.set_resonance(T_RES - 0.01)
    assert (pl.t_res, pl.predictor.t_res, pl.law.t_res) == (T_RES - 0.01,) * 3
    with pytest.raises(ConfigError, match="resonance temperature"):
        pl.set_resonance(float("nan"))


def test_pausing_ramp_is_the_rf_state_machines_ramp():
    """PausingRamp.advance, stepped once per 1 s tick from the reported field, gives the RF state
    machine's field (10 pulses per tick) when every pulse of a tick is held or none is."""
    from rfgun_ros.model.rf_state import RESTARTING, RfStateMachine, RfStateParams
    from rfgun_ros.planning.restart import PausingRamp
    ramp = PausingRamp(30.0)
    assert ramp.pauses and ramp.duration_s == 30.0 and ramp.field_fraction(15.0) == 0.5
    sm = RfStateMachine(RfStateParams(restart_delay_s=0.0, ramp_s=30.0), initial_state=RESTARTING)
    f = 0.0
    held_ticks = [True] * 5 + [False] * 3 + [True] * 30
    for k, held in enumerate(held_ticks):
        for i in range(10):
            sm.step(k + 0.1 * i)
            sm.report_pulse(k + 0.1 * i, 0.1, held)
        f = ramp.advance(f, held, 1.0)
        assert sm.step(k + 1.0) == pytest.approx(f), k
    assert f == 1.0
    # held: f^2 P_0 (1 + tan^2 psi) <= P_max (eqs. (15), (18)); the edge at f = 1 is 1/|alpha|
    kw = dict(detuning_coeff_per_K=PARAMS.detuning_coeff_per_K, forward_power_W=PARAMS.forward_power_W,
              klystron_max_power_W=PARAMS.klystron_max_power_W)
    edge = capture_half_width_K(PARAMS, 1.0)
    assert ramp.held(1.0, 0.99 * edge, **kw) and not ramp.held(1.0, 1.01 * edge, **kw)
    assert ramp.held(0.5, -2.0 * edge, **kw)


def test_valve_lead_limit_stops_the_valve_where_asked():
    """The lead from which a command reversal at the slew limit lets the lagged valve (eq. (29))
    move on by exactly ``room``: checked by simulating the reversal at a fine step."""
    from rfgun_ros.planning.model import valve_lead_limit
    s, t_v = 0.05, PARAMS.valve_time_constant_s
    assert valve_lead_limit(0.0, s, t_v) == 0.0 and valve_lead_limit(-0.1, s, t_v) == 0.0
    for room in (0.01, 0.05, 0.2):
        d = valve_lead_limit(room, s, t_v)
        cmd, vf, dt = d, 0.0, 1e-3
        while cmd > vf:
            vf += (cmd - vf) / t_v * dt
            cmd -= s * dt
        assert vf == pytest.approx(room, rel=1e-2), room


def test_planner_with_the_pausing_ramp_predicts_a_trip_at_full_field():
    """With the RF state machine's ramp (PausingRamp) a prediction in which the gun is outside the
    full-field capture range for a tick at full field fails (the interlock would trip), where the
    clock profile without the interlock lands it from the stable hot side."""
    from rfgun_ros.planning.model import Estimate
    from rfgun_ros.planning.restart import PausingRamp
    pl = RecoveryPlanner(PARAMS, restart=PausingRamp(30.0))
    pl._rf_end_t, pl._t_now, pl._field_now = 0.0, 100.0, 1.0
    x_op = pl.mpc.model.lin.x_op
    hot = 1.3 * capture_half_width_K(PARAMS, 1.0)
    x = (T_RES + hot, float(x_op[2]), pl.valve_op, float(x_op[4]), float(x_op[5]))
    est = Estimate(x, PARAMS.cold_water_degC, 1.0, tuple([x[1]] * 40), pl.heater_op, pl.valve_op)
    assert math.isinf(pl.predict_landing(est, 1.0))
    # the clock profile has no interlock: the stable hot side is landed from there
    clock = RecoveryPlanner(PARAMS, restart=RampRestart(0.0, 30.0))
    clock._rf_end_t, clock._t_now = 0.0, 100.0
    assert math.isfinite(clock.predict_landing(est, 1.0))
