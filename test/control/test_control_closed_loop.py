"""Closed loop in-process (rfgun_ros.loop.run_closed_loop) with the true nonlinear plant:
the paper's MPC keeps an offset after a cold-water step (Sec. 5.2); offset-free MPC does not,
also under 10 % parameter mismatch."""
import dataclasses

import numpy as np
import pytest

from rfgun_ros.control.config import load_mpc_config
from rfgun_ros.control.mpc import MpcController
from rfgun_ros.loop import run_closed_loop
from rfgun_ros.scenario import load_scenario


def steady_offset_mK(scenario_name, variant, interlock=True):
    """Mean T_g - SP over the last 20 min (mK); ``interlock=False``: the scenario without the RF
    interlock's trip on unheld pulses (the MPC's own steady state, not a recovery after a trip)."""
    sc = load_scenario(scenario_name)
    if not interlock:
        sc = dataclasses.replace(sc, rf_interlock=dataclasses.replace(sc.rf_interlock, trip_after_unheld_pulses=0))
    ctrl = MpcController(load_mpc_config(variant=variant), sc.model_params())
    lg = run_closed_loop(sc, ctrl)
    e = (lg.t_g_true - lg.setpoint) * 1e3
    last = lg.t_s >= lg.t_s[-1] - 1200.0          # last 20 min, long after the step at 15 min
    return float(np.mean(e[last])), ctrl


@pytest.mark.parametrize("variant", ["offset_free", "offset_free_ff"])
def test_control_offset_free_has_no_offset_under_cw_step_and_mismatch(variant):
    sc = load_scenario("mismatch")
    assert sc.plant_mismatch and any(abs(f - 1) >= 0.099 for f in sc.plant_mismatch.values())
    off, ctrl = steady_offset_mK("mismatch", variant)
    assert abs(off) < 0.5
    assert ctrl.last_info.failures == 0


def test_control_paper_variant_keeps_an_offset_after_cw_step():
    """The paper's finding (Sec. 5.2): without integral action an offset stays after the
    cold-water step. Without the interlock's trip: with it the paper MPC's excursion beyond the
    capture range (38.65 mK) trips the RF and the gun is lost (docs/results.md), an offset of kelvins
    that says nothing about the MPC."""
    off_paper, _ = steady_offset_mK("cw_step", "paper", interlock=False)
    off_free, _ = steady_offset_mK("cw_step", "offset_free", interlock=False)
    assert 2.0 < abs(off_paper) < 38.0, off_paper
    assert abs(off_free) < 0.5


def _run(sc, variant):
    ctrl = MpcController(load_mpc_config(variant=variant), sc.model_params())
    lg = run_closed_loop(sc, ctrl)
    return np.abs(lg.t_g_true - lg.setpoint) * 1e3, ctrl


def test_control_ff_variant_beats_offset_free_on_measured_cold_water_step():
    # short.yaml: +0.5 K cold water at 120 s. The ff variant knows T_cw (and so T_4's jump) at
    # once; offset_free must infer it from T_4 / T_1 through its disturbance model
    sc = load_scenario("short")
    e_ff, c_ff = _run(sc, "offset_free_ff")
    e_of, c_of = _run(sc, "offset_free")
    after = np.arange(e_ff.size) >= 120
    assert e_ff[after].max() < e_of[after].max()
    assert e_ff.max() < 10.0 and e_of.max() < 10.0              # both inside +-10 mK
    assert c_ff.last_info.failures == 0 and c_of.last_info.failures == 0


def test_control_ff_variant_is_calmer_on_sensor_noise(tmp_path):
    # noise only: the ff variant's filter need not chase the (measured) cold water, so it turns
    # the 1 mK sensor noise into less T_g ripple than offset_free (config/mpc.yaml tuning)
    p = tmp_path / "noise10.yaml"
    p.write_text("format: rfgun_ros/scenario/1\nname: noise10\nduration_s: 600\ncontrol_period_s: 1.0\n"
                 "seed: 21\nllrf_model: amplitude_loop\nsensor_noise_std_K: 0.001\n", encoding="utf-8")
    sc = load_scenario(p)
    e_ff, _ = _run(sc, "offset_free_ff")
    e_of, _ = _run(sc, "offset_free")
    rms = lambda e: float(np.sqrt(np.mean(e[60:] ** 2)))      # noqa: E731  (after the start-up)
    assert rms(e_ff) < rms(e_of) < 1.0


def _scenario_file(tmp_path, name, body):
    p = tmp_path / f"{name}.yaml"
    p.write_text(f"format: rfgun_ros/scenario/1\nname: {name}\ncontrol_period_s: 1.0\nseed: 5\n"
                 f"llrf_model: amplitude_loop\n{body}", encoding="utf-8")
    return load_scenario(p)


def test_control_cavity_power_ff_settles_on_the_trim_valve_of_the_new_rf_power(tmp_path):
    """Noise-free +1 kW RF step at 60 s: the ff variant ends at the nonlinear plant's own steady
    state for P_for,0 + 1 kW (trim, an independent answer: valve, no offset) and its peak is a
    fraction of offset_free's, which sees the step only through T_g."""
    from rfgun_ros.model.plant import GunPlant
    from rfgun_ros.model.trim import trim
    sc = _scenario_file(tmp_path, "rf1k", "duration_s: 1500\nsensor_noise_std_K: 0.0\nforward_power_W:\n"
                        "  - {type: constant, value: 30000.0}\n  - {type: step, time_s: 60, amplitude: 1000.0}\n")
    ex = sc.inputs_at(1000.0)
    op = trim(GunPlant(sc.true_params()), setpoint_degC=ex.setpoint_degC, forward_power_W=31000.0,
              cold_water_degC=ex.cold_water_degC, pump_fraction=ex.pump_fraction,
              heater_fraction=ex.heater_fraction)
    ctrl = MpcController(load_mpc_config(variant="offset_free_ff"), sc.model_params())
    assert ctrl.config.feedforward_cavity_power
    lg = run_closed_loop(sc, ctrl)
    e = (lg.t_g_true - lg.setpoint) * 1e3
    tail = lg.t_s >= 1200.0
    assert abs(np.mean(e[tail])) < 0.05
    assert abs(np.mean(lg.valve[tail]) - op.valve) < 2e-5
    assert ctrl.last_info.cavity_power_W == pytest.approx(31000.0, rel=1e-4)
    e_of, _ = _run(sc, "offset_free")
    assert np.abs(e).max() < 0.5 * e_of.max()
    assert ctrl.last_info.failures == 0


def test_control_cavity_power_maps_to_gun_heat_and_is_held_when_missing():
    """w[1] = (R_L/R_sh)(P_cav - P_for,0) (eqs. (7), (19)); a tick without the LLRF's answer
    keeps the last value; without feedforward the cavity power is ignored."""
    import dataclasses
    import math
    from rfgun_ros.loop import Measurement
    from rfgun_ros.model.parameters import load_nominal
    p = load_nominal()
    ctrl = MpcController(load_mpc_config(variant="offset_free_ff"), p)
    m = Measurement(0.0, 61.35, 57.4, 57.4, 57.5, 53.4, p.cold_water_degC, p.setpoint_degC, 0.42, 0.1, 0.7,
                    30000.0, 61.35, p_cav_W=ctrl.p_cav_op + 500.0)
    w = ctrl._exo(m)
    assert w[1] == pytest.approx(p.coupling_ratio * 500.0, rel=1e-12)
    assert ctrl._exo(dataclasses.replace(m, p_cav_W=math.nan))[1] == pytest.approx(p.coupling_ratio * 500.0)
    plain = MpcController(load_mpc_config(variant="offset_free"), p)
    assert plain._exo(m)[1] == 0.0


def test_control_startup_average_holds_then_converges_on_the_mean():
    """startup_average_samples = N: the first N updates return the applied valve unchanged, the
    (N+1)-th converges the estimator on the mean of the N + 1 readings (the same estimate as a
    controller started on that mean with no averaging)."""
    import dataclasses
    from rfgun_ros.loop import Measurement
    from rfgun_ros.model.parameters import load_nominal
    p = load_nominal()
    cfg = load_mpc_config(variant="offset_free_ff")
    n = cfg.startup_average_samples
    assert n >= 10
    rng = np.random.default_rng(3)
    base = dict(t_2=57.4, t_3=57.5, t_4=53.4, t_cw=p.cold_water_degC, setpoint=p.setpoint_degC, heater=0.1,
                pump=0.7, p_for_W=30000.0, t_g_true=61.35, p_cav_W=30000.0)
    ms = [Measurement(t_s=float(k), t_g=61.35 + 1e-3 * rng.standard_normal(), t_1=57.4 + 1e-3 * rng.standard_normal(),
                      valve_applied=0.42 + 1e-4 * k, **base) for k in range(n + 1)]
    ctrl = MpcController(cfg, p)
    ctrl.reset(0.42)
    for m in ms[:n]:
        assert ctrl.update(m) == m.valve_applied
        assert ctrl.last_info.status == "startup_average"
    ctrl.update(ms[n])
    assert ctrl.last_info.ok and ctrl.last_info.status != "startup_average"
    mean = dataclasses.replace(ms[n], t_g=float(np.mean([m.t_g for m in ms])), t_1=float(np.mean([m.t_1 for m in ms])))
    ref = MpcController(dataclasses.replace(cfg, startup_average_samples=0), p)
    ref.reset(0.42)
    ref._converge(np.array([mean.t_g, mean.t_1, mean.t_2, mean.t_3, mean.t_4]) - ref.y_op,
                  ms[n].valve_applied - ref.u_op, ref._exo(mean))
    ref._first = False
    ref.update(ms[n])
    np.testing.assert_allclose(ctrl.kf.x_post, ref.kf.x_post, rtol=1e-9, atol=1e-12)
