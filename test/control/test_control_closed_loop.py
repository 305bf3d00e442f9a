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
