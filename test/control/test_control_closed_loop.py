"""Closed loop in-process (rfgun_ros.loop.run_closed_loop) with the true nonlinear plant:
the paper's MPC keeps an offset after a cold-water step (Sec. 5.2); offset-free MPC does not,
also under 10 % parameter mismatch."""
import numpy as np
import pytest

from rfgun_ros.control.config import load_mpc_config
from rfgun_ros.control.mpc import MpcController
from rfgun_ros.loop import run_closed_loop
from rfgun_ros.scenario import load_scenario


def steady_offset_mK(scenario_name, variant):
    sc = load_scenario(scenario_name)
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
    off_paper, _ = steady_offset_mK("cw_step", "paper")
    off_free, _ = steady_offset_mK("cw_step", "offset_free")
    assert abs(off_paper) > 2.0                   # the paper's finding (Sec. 5.2)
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
