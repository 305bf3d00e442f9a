"""Model-residual monitor (rfgun_ros.control.residual): NIS closed forms, no alarm on white
innovations or on the results scenarios, an alarm when the valve stops acting as modelled."""
import dataclasses
import math

import numpy as np
import pytest

from rfgun_ros.control.config import load_mpc_config
from rfgun_ros.control.mpc import MpcController
from rfgun_ros.control.residual import InnovationMonitor
from rfgun_ros.errors import ConfigError
from rfgun_ros.loop import LlrfRunner, PlantRunner, run_closed_loop
from rfgun_ros.scenario import load_scenario


def _cov(seed=0, n=5):
    a = np.random.default_rng(seed).standard_normal((n, n))
    return a @ a.T + n * np.eye(n)


def test_nis_closed_form_and_missing_sensors():
    S = _cov()
    mon = InnovationMonitor(S, window=4, threshold=2.0)
    e = np.array([0.3, -0.1, 0.2, 0.05, -0.4])
    assert mon.nis(e) == pytest.approx(float(e @ np.linalg.solve(S, e)) / 5, rel=1e-12)
    e2 = e.copy()
    e2[[1, 3]] = np.nan
    idx = [0, 2, 4]
    sub = S[np.ix_(idx, idx)]
    assert mon.nis(e2) == pytest.approx(float(e[idx] @ np.linalg.solve(sub, e[idx])) / 3, rel=1e-12)
    assert math.isnan(mon.nis(np.full(5, np.nan)))


def test_white_innovations_average_one_and_do_not_alarm():
    S = _cov(1)
    mon = InnovationMonitor(S, window=30, threshold=3.0)
    rng = np.random.default_rng(7)
    L = np.linalg.cholesky(S)
    means, alarms = [], 0
    for _ in range(20000):
        alarms += mon.update(L @ rng.standard_normal(5))
        means.append(mon.mean)
    assert alarms == 0
    assert np.mean(means[100:]) == pytest.approx(1.0, abs=0.02)
    # chi-square: the std of a 30-sample mean NIS with 5 sensors is sqrt(2 / 150)
    assert np.std(means[100::30]) == pytest.approx(math.sqrt(2 / 150), rel=0.1)


def test_alarm_needs_half_a_window_and_clears():
    mon = InnovationMonitor(np.eye(2), window=10, threshold=2.0)
    big = np.array([3.0, 3.0])            # nis = 9 each
    assert [mon.update(big) for _ in range(5)] == [False] * 4 + [True]
    for _ in range(10):
        mon.update(np.zeros(2))
    assert not mon.alarm and mon.mean == 0.0


@pytest.mark.parametrize("kw, needle", [({"window": 0}, "residual window = 0"),
                                        ({"threshold": 1.0}, "threshold = 1.0"),
                                        ({"threshold": math.nan}, "threshold = nan")])
def test_bad_settings_name_the_value(kw, needle):
    args = {"S": np.eye(2), "window": 5, "threshold": 2.0, **kw}
    with pytest.raises(ConfigError, match=needle):
        InnovationMonitor(**args)


@pytest.mark.parametrize("scenario", ["mismatch", "rf_step"])
def test_shipped_mpc_raises_no_alarm_on_the_results_scenarios(scenario):
    sc = load_scenario(scenario)
    ctrl = MpcController(load_mpc_config(), sc.model_params())
    alarms = []

    class Probe:
        def reset(self, v):
            ctrl.reset(v)

        def update(self, m):
            u = ctrl.update(m)
            alarms.append(ctrl.last_info.residual_alarm)
            return u

    run_closed_loop(sc, Probe())
    assert not any(alarms)
    assert 0.5 < ctrl.last_info.residual_nis < 2.0


def _first_alarm(stick: bool):
    """`short` in-process with the shipped MPC; ``stick``: from 60 s the valve keeps its position
    while the readback shows the commands. Returns the plant time of the first residual alarm."""
    sc = load_scenario("short")
    plant, llrf = PlantRunner(sc), LlrfRunner(sc)
    ctrl = MpcController(load_mpc_config(), sc.model_params())
    ctrl.reset(plant.valve_applied)
    stuck, last_cmd = None, None
    for _ in range(200):
        m = plant.measure()
        if stick and last_cmd is not None and m.t_s > 60.0:
            m = dataclasses.replace(m, valve_applied=last_cmd)     # the readback lies
        p, _ = llrf.tick(m.t_s, m.t_g_true, m.setpoint)
        m = dataclasses.replace(m, p_cav_W=llrf.cavity_power_W(p, m.t_g_true, m.setpoint))
        last_cmd = ctrl.update(m)
        if ctrl.last_info.residual_alarm:
            return m.t_s
        if stick and m.t_s >= 60.0 and stuck is None:
            stuck = plant.valve_applied
        plant.advance(stuck if stuck is not None else last_cmd, p)
    return None


def test_hidden_stuck_valve_raises_the_alarm():
    """No alarm before the valve sticks at 60 s (nor in the same run without the fault); once the
    MPC's moves stop acting -- at the latest when the +0.5 K cold-water step of `short` at 120 s
    makes it move the valve -- the alarm comes, within 10 s of the step."""
    assert _first_alarm(stick=False) is None
    t = _first_alarm(stick=True)
    assert t is not None and 60.0 < t <= 130.0, t
