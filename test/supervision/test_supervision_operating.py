"""The supervisor's operating modes without ROS (rfgun_ros.supervision.operating) and the plant's
heater answer (rfgun_ros.supervision.lockstep)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rfgun_ros.loop import PlantRunner
from rfgun_ros.model.parameters import load_nominal
from rfgun_ros.planning.planner import OPERATION, RECOVERY, STANDBY, STARTUP, decide_mode
from rfgun_ros.planning.rig import RfStatus
from rfgun_ros.scenario import scenario_from_mapping
from rfgun_ros.supervision.lockstep import HEATER, TickAnswers
from rfgun_ros.supervision.modes import AUTO, BACKUP, HOLD, MANUAL
from rfgun_ros.supervision.operating import (CAPTURE_MARGIN_K, GraphPlanner, effective_mode, graph_decide_mode,
                                             rf_status, shift_heater_disturbance)

PARAMS = load_nominal()


def test_rf_status_from_the_llrf_report():
    # codes of rfgun_ros.model.rf_state.STATE_CODES: 0 off, 1 on, 2 tripped, 3 restarting
    assert rf_status(1, 1.0) == rf_status(1.0, 1.0)
    on = rf_status(1, 1.0)
    assert (on.on, on.field_fraction, on.state) == (True, 1.0, "on")
    for code in (0, 2, math.nan, 7):          # off, tripped, no report, unknown: the RF-off interval
        st = rf_status(code, 0.5)
        assert (st.on, st.field_fraction, st.state) == (False, 0.0, "off")
    ramp = rf_status(3, 0.25)
    assert (ramp.on, ramp.field_fraction, ramp.state) == (True, 0.25, "restarting")


def test_precedence_operator_manual_and_hold_win():
    for planner_mode in (None, OPERATION, STANDBY, RECOVERY, STARTUP):
        assert effective_mode(MANUAL, planner_mode) == MANUAL
        assert effective_mode(HOLD, planner_mode) == HOLD
    assert effective_mode(AUTO, OPERATION) == AUTO and effective_mode(BACKUP, OPERATION) == BACKUP
    assert effective_mode(AUTO, None) == AUTO
    assert [effective_mode(m, p) for m in (AUTO, BACKUP) for p in (STANDBY, RECOVERY, STARTUP)] == \
        ["STANDBY", "RECOVERY", "STARTUP"] * 2


def test_graph_leaves_operation_only_beyond_the_capture_range():
    """The graph's rule: with the RF on, operation (the operator's controller) is left for recovery
    only beyond the amplitude loop's capture half-width (eq. (15), (18): sqrt(P_max/(f^2 P_0) - 1)
    / |alpha|, computed here from the parameters, not taken from the planner) plus the margin; the
    in-process planner's 25 mK is not used (the paper variant's +29 mK stays in operation)."""
    t_res = PARAMS.resonance_temperature_degC
    on = RfStatus(True, 1.0, "on")

    def half_width(f):
        return math.sqrt(PARAMS.klystron_max_power_W / (f * f * PARAMS.forward_power_W) - 1.0) / \
            abs(PARAMS.detuning_coeff_per_K)
    edge = half_width(1.0) + CAPTURE_MARGIN_K
    assert 0.038 < half_width(1.0) < 0.039 and CAPTURE_MARGIN_K == 0.005
    for dev in (0.029, -0.029, 0.038, -0.038, edge - 1e-6, -(edge - 1e-6)):
        assert graph_decide_mode(OPERATION, on, t_res + dev, t_res, PARAMS, settled=False) == OPERATION, dev
        # (the in-process planner's rule would have left at 25 mK)
        assert decide_mode(OPERATION, on, t_res + dev, t_res, settled=False) == RECOVERY, dev
    for dev in (edge + 1e-6, -(edge + 1e-6), 0.5, -2.0):
        assert graph_decide_mode(OPERATION, on, t_res + dev, t_res, PARAMS, settled=False) == RECOVERY, dev
    # at a lower field fraction the capture range is wider: 60 mK stays at f = 0.5
    half = RfStatus(True, 0.5, "on")
    assert half_width(0.5) + CAPTURE_MARGIN_K > 0.060
    assert graph_decide_mode(OPERATION, half, t_res - 0.060, t_res, PARAMS, settled=False) == OPERATION
    # RF off or tripped: standby at once, wherever the gun is
    off = RfStatus(False, 0.0, "off")
    for dev in (0.0, 0.003, -0.029):
        assert graph_decide_mode(OPERATION, off, t_res + dev, t_res, PARAMS, settled=False) == STANDBY
    # the other transitions are the planner's own
    for prev in (None, STANDBY, RECOVERY, STARTUP):
        for rf in (on, off, half):
            for dev, settled in ((0.0, True), (0.0, False), (-0.5, False), (-3.0, False)):
                assert graph_decide_mode(prev, rf, t_res + dev, t_res, PARAMS, settled=settled) == \
                    decide_mode(prev, rf, t_res + dev, t_res, settled=settled)


def _measure(runner: PlantRunner, code=1, field=1.0):
    return dataclasses.replace(runner.measure(), rf_state_code=code, field_fraction=field,
                               p_cav_W=runner.p_for_W)


def test_graph_planner_starts_the_mpc_as_the_node_does_and_holds_the_valve_for_its_averaging():
    """First operation: the MPC's own start (30 samples of start-up averaging at the applied valve),
    not the planner's start_from_state -- what the MPC node does at its first activation."""
    sc = scenario_from_mapping({"name": "t", "duration_s": 60, "sensor_noise_std_K": 0.001, "seed": 2}, where="t")
    runner = PlantRunner(sc)
    pl = GraphPlanner(PARAMS)
    pl.reset(runner.valve_applied)
    n_avg = pl.mpc.config.startup_average_samples
    cmds = []
    for _ in range(n_avg + 3):
        v, h = pl.update(_measure(runner), rf_status(1, 1.0))
        cmds.append(v)
        runner.advance(v, runner.p_for_W, h)
    assert pl.mode == OPERATION
    assert cmds[:n_avg] == [cmds[0]] * n_avg == [runner.op.valve] * n_avg   # held while averaging
    assert cmds[n_avg] != cmds[0]                                            # then the MPC moves


def test_graph_planner_without_mpc_returns_the_applied_valve_in_operation():
    sc = scenario_from_mapping({"name": "t", "duration_s": 60, "sensor_noise_std_K": 0.001, "seed": 2}, where="t")
    runner = PlantRunner(sc)
    pl = GraphPlanner(PARAMS, run_mpc=False)
    pl.reset(runner.valve_applied)
    for _ in range(40):
        m = _measure(runner)
        v, h = pl.update(m, rf_status(1, 1.0))
        assert v == m.valve_applied and h == PARAMS.heater_fraction
        runner.advance(v, runner.p_for_W, h)


def test_heater_disturbance_shift_is_the_power_change():
    pl = GraphPlanner(PARAMS)
    mpc = pl.mpc
    i = mpc.model.n + mpc.aug.disturbances.index("Q_heater")
    before = mpc.kf.x_prior.copy()
    shift_heater_disturbance(mpc, 0.01 * PARAMS.heater_max_power_W)
    d = mpc.kf.x_prior - before
    assert d[i] == pytest.approx(60.0) and np.count_nonzero(d) == 1


def test_heater_answer_is_checked_like_the_valve():
    a = TickAnswers(("setpoint", HEATER))
    a.begin(5)
    assert a.offer(HEATER, 4, 0.5) == "ignored"            # another tick
    assert a.offer(HEATER, 5, 1.7) == "clamped" and a.value[HEATER] == 1.0
    assert a.offer(HEATER, 5, 0.2) == "ignored"            # the first answer of the tick counts
    a.begin(6)
    assert a.offer(HEATER, 6, math.nan) == "rejected" and a.value[HEATER] is None and a.answered[HEATER]
    a.begin(7)
    assert a.missing() == ["setpoint", HEATER]
    assert a.offer(HEATER, 7, -0.3) == "clamped" and a.value[HEATER] == 0.0


def test_graph_planner_returns_the_mpc_command_uncut_in_operation(monkeypatch):
    """In operation the twin's valve is the MPC's command as the MPC node sends it; the plant's
    slew limit cuts it, as in the graph (the planner's own cut, 1e-12 short of the limit, would
    make the twin differ from the graph in the last bits)."""
    sc = scenario_from_mapping({"name": "t", "duration_s": 60, "sensor_noise_std_K": 0.001, "seed": 2}, where="t")
    runner = PlantRunner(sc)
    pl = GraphPlanner(PARAMS)
    pl.reset(runner.valve_applied)
    m = _measure(runner)
    wanted = m.valve_applied + 0.06                        # beyond the drive's 0.05 per tick
    monkeypatch.setattr(pl.mpc, "update", lambda _m: wanted)
    v, _h = pl.update(m, rf_status(1, 1.0))
    assert pl.mode == OPERATION and v == wanted
    runner.advance(v, runner.p_for_W)
    assert runner.valve_applied == m.valve_applied + 0.05 and runner.rate_limited == 1


def test_graph_planner_can_plan_with_the_interlocks_pausing_ramp():
    """On request the graph's planner steps the field along its predictions as the RF state machine does (the
    ramp of the scenario's interlock pauses on unheld pulses), from the LLRF's reported field."""
    from rfgun_ros.planning.restart import PausingRamp
    from rfgun_ros.scenario import load_scenario
    from rfgun_ros.supervision.operating import make_planner
    sc = load_scenario("trip_10s")
    pl = make_planner(sc, pausing_ramp=True, edge_ramp=False)
    assert isinstance(pl.restart, PausingRamp) and pl.restart.ramp_s == sc.rf_interlock.ramp_s
    # the planner before, without the option: the clock profile
    assert not isinstance(make_planner(sc, edge_ramp=False).restart, PausingRamp)


def test_edge_ramp_is_the_default_and_configures_the_pausing_ramp():
    """``make_planner``: by default the pausing ramp and the hot-edge configuration, the glide's state
    spread = the scenario's sensor noise; ``edge_ramp=False``: the planner before (clock profile, plain
    configuration)."""
    from rfgun_ros.planning.planner import PlannerConfig
    from rfgun_ros.planning.restart import PausingRamp, RampRestart
    from rfgun_ros.scenario import load_scenario
    from rfgun_ros.supervision.operating import edge_ramp_config, make_planner
    sc = load_scenario("trip_10s")
    assert sc.sensor_noise_std_K > 0.0
    pl = make_planner(sc)
    assert isinstance(pl.restart, PausingRamp) and pl.restart.ramp_s == sc.rf_interlock.ramp_s
    assert pl.cfg.edge_paced_ramp and pl.cfg.ramp_pulse_level
    assert pl.cfg.predicted_cold_margin_pulses == 1.0 and pl.cfg.predicted_trip_margin_K == CAPTURE_MARGIN_K
    assert pl.cfg.glide_state_sigma_K == sc.sensor_noise_std_K
    assert make_planner(sc, edge_ramp=True).cfg == pl.cfg
    before = make_planner(sc, edge_ramp=False)
    assert isinstance(before.restart, RampRestart) and not isinstance(before.restart, PausingRamp)
    assert before.cfg == PlannerConfig()
    assert not before.cfg.edge_paced_ramp and not before.cfg.ramp_pulse_level
    assert before.cfg.predicted_cold_margin_pulses == 0.0 and before.cfg.predicted_trip_margin_K == 0.0
    assert edge_ramp_config(dataclasses.replace(before.cfg, hold_s=30)).hold_s == 30
    # a configuration given with the default: the edge ramp over it
    assert make_planner(sc, config=dataclasses.replace(PlannerConfig(), hold_s=30)).cfg == \
        edge_ramp_config(dataclasses.replace(PlannerConfig(), hold_s=30), sigma_K=sc.sensor_noise_std_K)


def test_predicted_ramp_tick_is_the_llrfs_pulses():
    """The prediction's tick of the RF state machine (pulse by pulse: the ramp advances on held pulses up to
    the capture edge of the tick's T_g, the amplitude loop's power with its lag) is the LLRF's tick."""
    from rfgun_ros.loop import LlrfRunner
    from rfgun_ros.model.rf_state import RESTARTING
    from rfgun_ros.supervision.operating import make_planner
    sc = scenario_from_mapping({"format": "rfgun_ros/scenario/1", "name": "ramp", "duration_s": 60,
                                "control_period_s": 1.0, "llrf_model": "amplitude_loop",
                                "sensor_noise_std_K": 0.0, "rf_off": [[0.0, 1.0]]})
    pl = make_planner(sc, edge_ramp=True)
    t_res = sc.true_params().resonance_temperature_degC
    for dev_K, f0 in ((0.0, 0.2), (0.09, 0.55), (0.0697, 0.66), (0.036, 0.98), (0.045, 0.98), (-0.05, 0.6)):
        llrf = LlrfRunner(sc, initial_rf_state=RESTARTING)
        llrf.rf._ramp_done_s = f0 * sc.rf_interlock.ramp_s       # the ramp at field fraction f0
        p_prev = llrf.llrf.power_W = min(f0 * f0 * PARAMS.forward_power_W * (1.0 + (26.0 * dev_K) ** 2),
                                         PARAMS.klystron_max_power_W)
        p_avg, _ = llrf.tick(100.0, t_res + dev_K)
        p_pred, f_pred, _unheld, _p = pl._tick_pulses(f0, t_res + dev_K, p_prev)
        ramp_after = 1.0 if llrf.rf.state == "on" else min(llrf.rf._ramp_done_s / sc.rf_interlock.ramp_s, 1.0)
        assert f_pred == pytest.approx(ramp_after, abs=1e-9), (dev_K, f0)
        assert p_pred == pytest.approx(p_avg, rel=1e-9), (dev_K, f0)


def test_default_edge_ramp_lands_a_seed_that_trips_with_the_planner_before():
    """Seed 49 of the robustness sweep (10 s trip, docs/recovery.md "Robustness"): the planner before
    (``edge_ramp=False``: the landing law alone through the field ramp) trips the RF a second time at the
    end of the field ramp; the default, the hot-edge ramp, does not and is back as fast."""
    from rfgun_ros.model.rf_state import STATE_CODES
    from rfgun_ros.planning.rig import recovery_time_s
    from rfgun_ros.supervision.operating import run_graph_twin
    sc = scenario_from_mapping({"format": "rfgun_ros/scenario/1", "name": "seed49", "duration_s": 1500,
                                "control_period_s": 1.0, "seed": 49, "llrf_model": "amplitude_loop",
                                "sensor_noise_std_K": 0.001, "rf_off": [[60.0, 70.0]]})
    out = {}
    for name, kw in (("before", {"edge_ramp": False}), ("default", {})):
        lg, twin = run_graph_twin(sc, **kw)
        assert twin.planner.cfg.edge_paced_ramp == (name == "default")
        code = lg.rf_state_code
        k3 = int(np.argmax(code == STATE_CODES["restarting"]))
        trips = int(np.sum((code[k3:-1] != STATE_CODES["tripped"]) & (code[k3 + 1:] == STATE_CODES["tripped"])))
        out[name] = (trips, recovery_time_s(lg.t_s, lg.t_g_true, float(lg.t_res[-1]), 70.0))
    assert out["before"][0] >= 1
    assert out["default"][0] == 0 and out["default"][1] <= out["before"][1] and out["default"][1] < 740.0


def test_glide_start_on_the_llrf_powers_no_second_trip_after_100_s_of_rf_off():
    """Seeds 24 and 57 of the 100 s RF-off sweep (docs/recovery.md "Robustness", "The glide's start
    on the LLRF's powers"): with the glide started on the thermometer's T_g (noise 1 mK, amplified
    ~30 times by the end of the ramp) the gun fell off the cold edge at f ~ 0.97 and the ride ended
    on the full-field hot edge: a second trip. T_g from the LLRF's powers (|T_g - T_res| =
    sqrt(P_for / P_cav - 1) / |alpha| at the last tick, eqs. (18), (19), one tick of the model on) is
    far more accurate than the thermometer on the hot edge, and with it the RF stays on after its
    restart and the gun is back inside +-10 mK for good."""
    from rfgun_ros.model.rf_state import STATE_CODES
    from rfgun_ros.planning import planner as planner_mod
    from rfgun_ros.planning.rig import recovery_time_s
    from rfgun_ros.supervision.operating import run_graph_twin
    for seed in (24, 57):
        sc = scenario_from_mapping({"format": "rfgun_ros/scenario/1", "name": f"seed{seed}", "duration_s": 1100,
                                    "control_period_s": 1.0, "seed": seed, "llrf_model": "amplitude_loop",
                                    "sensor_noise_std_K": 0.001, "rf_off": [[55.0, 155.0]]})
        err_rf, err_th = [], []
        orig = planner_mod.RecoveryPlanner.update

        def update(self, m, rf=None, _orig=orig):
            out = _orig(self, m, rf)
            if rf is not None and rf.state == "restarting" and m.t_g_true - self.t_res > 0.030:
                err_rf.append(getattr(self, "_t_g_rf", math.nan) - m.t_g_true)    # on the hot edge
                err_th.append(m.t_g - m.t_g_true)
            return out

        planner_mod.RecoveryPlanner.update = update
        try:
            lg, _twin = run_graph_twin(sc)
        finally:
            planner_mod.RecoveryPlanner.update = orig
        code = lg.rf_state_code
        k3 = int(np.argmax(code == STATE_CODES["restarting"]))
        assert not np.any(code[k3:] == STATE_CODES["tripped"]), seed     # no second trip
        assert code[-1] == STATE_CODES["on"]
        assert math.isfinite(recovery_time_s(lg.t_s, lg.t_g_true, float(lg.t_res[-1]), 155.0))
        rms_rf, rms_th = float(np.sqrt(np.mean(np.square(err_rf)))), float(np.sqrt(np.mean(np.square(err_th))))
        assert len(err_rf) > 10 and rms_rf < 0.2 * rms_th, (seed, rms_rf, rms_th)


def test_prediction_starts_the_next_tick_one_held_pulse_after_the_llrfs_report():
    """The LLRF reports the set point of the tick's last pulse; a held last pulse advances the ramp after
    it, so the next tick's first pulse is one pulse of ramp on (docs/recovery.md "Robustness", "The
    field of the LLRF's report"): the prediction's first tick starts there (``_next_pulse_field``), as
    the RF state machine does; an unheld last pulse (the ramp paused at the capture edge) does not."""
    from rfgun_ros.loop import LlrfRunner
    from rfgun_ros.model.rf_state import RESTARTING
    from rfgun_ros.supervision.operating import make_planner
    sc = scenario_from_mapping({"format": "rfgun_ros/scenario/1", "name": "ramp", "duration_s": 60,
                                "control_period_s": 1.0, "llrf_model": "amplitude_loop",
                                "sensor_noise_std_K": 0.0, "rf_off": [[0.0, 1.0]]})
    pl = make_planner(sc)
    t_res = sc.true_params().resonance_temperature_degC
    advanced = paused = 0
    for dev_K, f0 in ((0.0, 0.2), (0.09, 0.55), (0.0697, 0.66), (0.036, 0.98), (0.045, 0.98), (-0.05, 0.6),
                      (0.0, 0.97)):
        llrf = LlrfRunner(sc, initial_rf_state=RESTARTING)
        llrf.rf._ramp_done_s = f0 * sc.rf_interlock.ramp_s
        llrf.llrf.power_W = min(f0 * f0 * PARAMS.forward_power_W * (1.0 + (26.0 * dev_K) ** 2),
                                PARAMS.klystron_max_power_W)
        llrf.tick(100.0, t_res + dev_K)
        report = llrf.last.field_fraction
        next_pulse = 1.0 if llrf.rf.state == "on" else min(llrf.rf._ramp_done_s / sc.rf_interlock.ramp_s, 1.0)
        f = pl._next_pulse_field(report, PARAMS.detuning_coeff_per_K * dev_K)
        assert f == pytest.approx(next_pulse, abs=1e-9), (dev_K, f0)
        advanced += next_pulse > report
        paused += next_pulse == report < 1.0
    assert advanced >= 2 and paused >= 1
