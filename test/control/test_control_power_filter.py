"""The feed-forward cavity power's filter (rfgun_ros.control.power_filter), and what it is for:
the offset-free-ff MPC holds the gun when the LLRF's power reading is noisy."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rfgun_ros.control.config import load_mpc_config, mpc_config_from_mapping
from rfgun_ros.control.mpc import MpcController
from rfgun_ros.control.power_filter import MIN_DIFFERENCES, STEP_SIGMA, CavityPowerFilter
from rfgun_ros.errors import ConfigError
from rfgun_ros.loop import run_closed_loop
from rfgun_ros.model.parameters import load_nominal
from rfgun_ros.scenario import scenario_from_mapping
from rfgun_ros.supervision.operating import GraphTwin, make_planner

P0 = 30000.0      # W, the nominal cavity power


def _run(f: CavityPowerFilter, z) -> np.ndarray:
    return np.array([f.update(v) for v in z])


def test_an_exact_reading_passes_unchanged():
    # no noise: constant, a step, a ramp of constant slope (a restart), zero (RF off): the filter's
    # gain is 1 and every estimate is the reading itself
    z = np.concatenate([np.full(100, P0), np.full(50, P0 + 300.0), np.linspace(P0, 0.0, 40), np.zeros(30),
                        np.linspace(0.0, P0, 60), np.full(100, P0)])
    f = CavityPowerFilter(1.0)
    np.testing.assert_array_equal(_run(f, z), z)


def test_white_noise_is_averaged_as_the_local_level_filter_predicts():
    # a constant power read with noise sigma: the estimate of the reading noise is sigma (robust
    # scale of the differences), and the steady local-level filter (walk q << noise r) has error
    # variance sqrt(q r) -- error std sqrt(walk sigma) = 5.5 W for 1 W and 30 W, not 30 W
    rng = np.random.default_rng(5)
    sigma, walk = 30.0, 1.0
    f = CavityPowerFilter(walk)
    est = _run(f, P0 + sigma * rng.standard_normal(20000))
    err = est[1000:] - P0
    assert f.noise_std_W == pytest.approx(sigma, rel=0.25)
    assert np.sqrt(np.mean(err ** 2)) == pytest.approx(math.sqrt(walk * sigma), rel=0.3)
    assert f.steps == 0                        # no false step in 20000 samples (~3e-7 per sample)


def test_a_step_passes_within_samples_not_the_filter_time_constant():
    # the filter's time constant is sigma / walk = 30 samples; a step of 10 sigma is taken at once
    # (the newest reading alone is beyond STEP_SIGMA), one of 3 sigma within 4-8 samples
    rng = np.random.default_rng(6)
    sigma = 30.0
    for size, within in ((10 * sigma, 1), (3 * sigma, 8)):
        true = np.full(600, P0)
        true[300:] += size
        f = CavityPowerFilter(1.0)
        est = _run(f, true + sigma * rng.standard_normal(600))
        assert f.steps == 1, size
        k = 300 + within - 1
        assert abs(est[k] - true[k]) < 2.5 * sigma, (size, est[295:310] - true[295:310])
        assert np.all(np.abs(est[320:] - true[320:]) < 1.0 * sigma)
    assert 10.0 > STEP_SIGMA        # (the 10 sigma step is above the single reading's threshold)


def test_start_and_gaps():
    f = CavityPowerFilter(1.0)
    assert math.isnan(f.update(math.nan))                      # nothing yet
    n_pass = MIN_DIFFERENCES + 1               # (a second difference needs three readings)
    z = P0 + 50.0 * np.random.default_rng(7).standard_normal(n_pass + 1)
    est = _run(f, z)
    # until MIN_DIFFERENCES second differences are known the reading passes; then the mean so far
    np.testing.assert_array_equal(est[:n_pass], z[:n_pass])
    assert est[-1] == pytest.approx(np.mean(z), rel=1e-12)
    assert f.update(math.inf) == est[-1]                       # a non-finite reading is skipped
    f.reset()
    assert f.update(123.0) == 123.0


@pytest.mark.parametrize("walk, window, bad", [(0.0, 60, "walk_W = 0.0"), (math.nan, 60, "walk_W = nan"),
                                               (1.0, 5, "window = 5"), (1.0, 60.0, "window = 60.0")])
def test_bad_settings_are_named(walk, window, bad):
    with pytest.raises(ConfigError, match=bad):
        CavityPowerFilter(walk, window)


def test_config_keys_validated_and_shipped():
    cfg = load_mpc_config()
    assert cfg.feedforward_cavity_power and cfg.cavity_power_walk_W is not None
    assert MpcController(cfg, load_nominal()).power_filter is not None
    base = {"variant": "offset_free_ff", "variants": {"offset_free_ff": {
        "model_llrf": "constant_power", "feedforward_cavity_power": True}}}
    off = mpc_config_from_mapping(base)
    assert off.cavity_power_walk_W is None and MpcController(off, load_nominal()).power_filter is None
    for key, value, msg in (("cavity_power_walk_W", -1.0, "cavity_power_walk_W = -1.0"),
                            ("cavity_power_noise_window_samples", 3, "cavity_power_noise_window_samples = 3")):
        doc = dict(base, variants={"offset_free_ff": dict(base["variants"]["offset_free_ff"], **{key: value})})
        with pytest.raises(ConfigError, match=msg):
            mpc_config_from_mapping(doc)


class _NoisyPower:
    """The graph twin fed the LLRF's cavity power x (1 + rel N(0, 1)) per tick (the plant heats with
    the true power)."""

    def __init__(self, twin, rel: float, seed: int):
        self.twin, self.rel = twin, rel
        self.rng = np.random.default_rng(seed)

    def reset(self, valve: float) -> None:
        self.twin.reset(valve)

    def update(self, m):
        noisy = m.p_cav_W * (1.0 + self.rel * self.rng.standard_normal())
        return self.twin.update(dataclasses.replace(m, p_cav_W=noisy))


@pytest.mark.slow
def test_noisy_power_reading_holds_the_gun_only_with_the_filter():
    # 1 % noise on each tick's cavity power (300 W): fed forward as read, the MPC moves the valve
    # against heat that is not there and the gun leaves the capture range (the RF interlock trips);
    # filtered, T_g stays within a few mK of the set point
    sc = scenario_from_mapping({"format": "rfgun_ros/scenario/1", "name": "noisy_power", "duration_s": 900,
                                "control_period_s": 1.0, "seed": 42, "llrf_model": "amplitude_loop",
                                "sensor_noise_std_K": 0.001})
    out = {}
    for filtered in (True, False):
        planner = make_planner(sc)
        assert planner.mpc.power_filter is not None          # (the shipped tuning has it)
        if not filtered:
            planner.mpc.power_filter = None                  # the reading as it is: the MPC before
        lg = run_closed_loop(sc, _NoisyPower(GraphTwin(planner), 0.01, 42))
        k = lg.t_s >= 120
        out[filtered] = (np.max(np.abs(lg.t_g_true[k] - lg.setpoint[k])), bool(np.any(np.diff(lg.rf_state_code) != 0)))
    assert out[True][0] < 0.010 and not out[True][1], out
    assert out[False][0] > 0.038 and out[False][1], out


def test_a_step_found_late_restarts_from_the_readings_after_it():
    # a +1 % step (282 W) under 1 % noise (300 W) is found only after tens of samples, on a long
    # window that reaches back before the step: the restart averages the newest readings that show
    # one level (their halves agree), so it is off by far less than one reading's noise (restarting
    # at the newest reading alone: sigma = 300 W RMS)
    sigma, size = 300.0, 282.0
    errs, false = [], 0
    for seed in range(40):
        rng = np.random.default_rng([seed, 8])
        true = np.full(800, P0)
        true[400:] += size
        f = CavityPowerFilter(1.0)
        for k, z in enumerate(true + sigma * rng.standard_normal(800)):
            before = f.steps
            est = f.update(z)
            if f.steps > before:
                if k < 400:
                    false += 1
                else:
                    errs.append(est - true[k])
                    break
    assert len(errs) >= 30                      # (most runs find it within 400 samples)
    assert np.sqrt(np.mean(np.square(errs))) < 0.5 * sigma, errs
    assert false <= 1                           # (40 x 400 samples at ~1e-6 per sample)
