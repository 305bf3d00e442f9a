"""The gun's RF heat against the LLRF's cavity power (rfgun_ros.control.heat_calibration), and what
it is for: a recovery and a start-up with a calibration error of the LLRF's power ratio as fast
as without one (the graph's planner and MPC in process, rfgun_ros.supervision.operating)."""
from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np
import pytest

from rfgun_ros.control.config import load_mpc_config
from rfgun_ros.control.heat_calibration import HeatCalibration
from rfgun_ros.control.mpc import MpcController
from rfgun_ros.loop import run_closed_loop
from rfgun_ros.model.parameters import load_nominal
from rfgun_ros.planning.model import Estimate
from rfgun_ros.planning.planner import PlannerConfig, mpc_state_from_estimate
from rfgun_ros.planning.rig import recovery_time_s
from rfgun_ros.scenario import scenario_from_mapping
from rfgun_ros.supervision.operating import GraphTwin, make_planner

P = load_nominal()
TRIPPED = 2


def _t1_for(t_g: float, heat_W: float) -> float:
    """T_1 (degC) at which a steady gun at ``t_g`` dissipates ``heat_W`` into the water (eq. (6))."""
    return t_g - (heat_W - P.k_gun_env_W_K * (t_g - P.env_temperature_degC)) / P.k_pipe_gun_W_K


def test_steady_gun_gives_the_calibration_error_exactly():
    # a steady gun (dT_g/dt = 0) that dissipates 2 % more than the reported cavity power: eq. (6) gives
    # g = 0.02 from the first pair of ticks on (the plain mean), and it stays there
    t_g, p_meas = 45.0, 27000.0
    hc = HeatCalibration(P)
    t_1 = _t1_for(t_g, 1.02 * P.coupling_ratio * p_meas)
    assert hc.update(0.0, t_g, t_1, p_meas) == 0.0 and not hc.known     # one tick: no pair yet
    for k in range(1, 50):
        g = hc.update(float(k), t_g, t_1, p_meas)
    assert hc.known and hc.samples == 49
    assert g == pytest.approx(0.02, abs=1e-12)


def test_pairs_need_consecutive_ticks_with_enough_cavity_power():
    t_g, p0 = 45.0, P.forward_power_W
    hc = HeatCalibration(P)
    t_1 = _t1_for(t_g, 1.05 * P.coupling_ratio * p0)
    hc.update(0.0, t_g, t_1, p0)
    hc.update(2.0, t_g, t_1, p0)                     # a skipped tick: no pair
    assert not hc.known
    hc.update(3.0, t_g, t_1, 0.4 * p0)               # below half the nominal power: not counted
    hc.update(4.0, t_g, t_1, 0.4 * p0)
    hc.update(5.0, t_g, math.nan, p0)                # a lost reading breaks the pair
    hc.update(6.0, t_g, t_1, p0)
    assert not hc.known and hc.gain == 0.0
    hc.update(7.0, t_g, t_1, p0)
    assert hc.samples == 1 and hc.gain == pytest.approx(0.05, abs=1e-12)
    off = HeatCalibration(P, tau_s=0.0)              # switched off: never learns
    for k in range(5):
        off.update(float(k), t_g, t_1, p0)
    assert off.gain == 0.0 and not off.known


def test_a_broken_calibration_is_held_at_the_limit_and_logged(caplog):
    t_g, p0 = 45.0, P.forward_power_W
    hc = HeatCalibration(P, limit=0.1)
    t_1 = _t1_for(t_g, 1.3 * P.coupling_ratio * p0)  # 30 % more heat than reported
    with caplog.at_level(logging.WARNING, logger="rfgun_ros.control.heat_calibration"):
        for k in range(20):
            hc.update(float(k), t_g, t_1, p0)
    assert hc.gain == pytest.approx(0.1)
    warned = [r for r in caplog.records if "heat calibration" in r.getMessage()]
    assert len(warned) == 1 and "+30.0 %" in warned[0].getMessage()


def test_learns_the_error_in_the_closed_loop_with_sensor_noise():
    # the MPC holds the gun; the LLRF reports the cavity power 2 % low (scenario llrf_cavity_power_error):
    # g -> 1 / 0.98 - 1 (the injected error, an independent answer) within 0.1 % of the heat after
    # 300 s, through 1 mK noise; and 0 without
    for err in (-0.02, 0.0):
        sc = _scenario(7, None, 300, err)
        twin = GraphTwin(make_planner(sc))
        run_closed_loop(sc, twin)
        hc = twin.planner.heat_cal
        assert hc.samples == 299                 # every pair of consecutive ticks of the 300
        assert hc.gain == pytest.approx(1.0 / (1.0 + err) - 1.0, abs=1e-3)


def test_handover_state_takes_the_gun_heat_from_the_calibration():
    mpc = MpcController(load_mpc_config(None, variant="offset_free_ff"), P)
    hc = HeatCalibration(P)
    t_g = 45.0
    t_1 = _t1_for(t_g, 1.01 * P.coupling_ratio * 29000.0)
    for k in range(3):
        hc.update(float(k), t_g, t_1, 29000.0)

    est = Estimate((t_g, t_1, mpc.op.valve, 40.0, 41.0), P.cold_water_degC, P.pump_fraction, (t_1,) * 40,
                   P.heater_fraction, mpc.op.valve)
    names = mpc.aug.disturbances
    x = mpc_state_from_estimate(mpc, est, P.heater_fraction, P.heater_fraction, P.heater_max_power_W,
                                heat_cal=hc, p_cav_W=29000.0)
    n = mpc.model.n
    assert x[n + names.index("Q_gun")] == pytest.approx(0.01 * P.coupling_ratio * 29000.0, rel=1e-9)
    # without the calibration and before the MPC ever acted: 0; after it acted: its own last estimates
    x0 = mpc_state_from_estimate(mpc, est, P.heater_fraction, P.heater_fraction, P.heater_max_power_W)
    assert np.all(x0[n:] == 0.0)
    mpc.operating_disturbances = np.arange(1.0, len(names) + 1.0)
    x1 = mpc_state_from_estimate(mpc, est, P.heater_fraction + 0.1, P.heater_fraction, P.heater_max_power_W)
    for j, name in enumerate(names):
        want = 0.1 * P.heater_max_power_W if name == "Q_heater" else j + 1.0
        assert x1[n + j] == pytest.approx(want)


def _scenario(seed: int, off, duration_s: int, cavity_power_error: float = 0.0):
    return scenario_from_mapping({"format": "rfgun_ros/scenario/1", "name": f"cal{seed}", "duration_s": duration_s,
                                  "control_period_s": 1.0, "seed": seed, "llrf_model": "amplitude_loop",
                                  "sensor_noise_std_K": 0.001, "rf_off": [list(off)] if off else [],
                                  "llrf_cavity_power_error": cavity_power_error})


def _recovery(err: float, tau_s: float | None = None):
    sc = _scenario(41, (60.0, 70.0), 1500, err)
    cfg = None if tau_s is None else dataclasses.replace(PlannerConfig(), heat_calibration_tau_s=tau_s)
    planner = make_planner(sc) if cfg is None else make_planner(sc, config=cfg)
    lg = run_closed_loop(sc, GraphTwin(planner))
    code = lg.rf_state_code
    k3 = int(np.argmax(code == 3))
    second = int(np.sum((code[k3:-1] != TRIPPED) & (code[k3 + 1:] == TRIPPED)))
    return recovery_time_s(lg.t_s, lg.t_g_true, float(lg.t_res[-1]), 70.0), second


def test_a_calibration_error_no_longer_slows_or_loses_the_recovery():
    # a 10 s trip, the LLRF's cavity power reported 2 % high: with the calibration the recovery is
    # that of an exact LLRF; without it (tau_s = 0) the landing held the gun ~10 mK cold (never back)
    exact, _ = _recovery(0.0)
    rec, second = _recovery(0.02)
    assert second == 0 and math.isfinite(exact) and rec <= 1.02 * exact
    rec_off, second_off = _recovery(0.02, tau_s=0.0)
    assert second_off > 0 or rec_off > 1.25 * exact


def test_scenario_cavity_power_error_is_validated_and_only_in_the_report():
    from rfgun_ros.errors import ConfigError
    from rfgun_ros.loop import LlrfRunner
    with pytest.raises(ConfigError, match=r"llrf_cavity_power_error = 0\.7"):
        _scenario(1, None, 10, 0.7)
    sc, exact = _scenario(1, None, 10, 0.03), _scenario(1, None, 10, 0.0)
    a, b = LlrfRunner(sc), LlrfRunner(exact)
    pa, _ = a.tick(0.0, 45.0005)
    pb, _ = b.tick(0.0, 45.0005)
    assert pa == pb                                      # the forward power that heats the plant: the same
    assert a.last.cavity_power_W == pytest.approx(1.03 * b.last.cavity_power_W, rel=1e-12)
