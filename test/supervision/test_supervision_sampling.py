"""Sampled timing, pure parts: LatestSamples (readings by their stamps, stale beyond the maximum
age, a sensor at another rate held for its own period), the sample instant, the input-delay model
of the MPC and the in-process sampled loop against lockstep."""
import math

import numpy as np
import pytest

from rfgun_ros.control.config import load_mpc_config
from rfgun_ros.control.discretize import discretize, with_input_delay, zoh
from rfgun_ros.control.linearize import linearize
from rfgun_ros.control.mpc import MpcController
from rfgun_ros.errors import ConfigError
from rfgun_ros.loop import run_closed_loop
from rfgun_ros.model.parameters import load_nominal
from rfgun_ros.scenario import load_scenario
from rfgun_ros.supervision.sampling import LatestSamples, parse_max_ages, run_sampled_loop, sample_instant

S = 1_000_000_000


def test_latest_within_max_age_else_stale_and_counted():
    ls = LatestSamples(("t_g", "setpoint", "actuators"))
    ls.add(10 * S, "t_g", {"t_g": 61.30, "t_g_var": 1e-6})
    ls.add(12 * S, "t_g", {"t_g": 61.32, "t_g_var": 1e-6})
    ls.add(11 * S, "t_g", {"t_g": 99.0})                     # arrived late: kept under its own stamp
    ls.add(12 * S, "setpoint", {"setpoint": 61.35})
    ls.add(9 * S, "actuators", {"valve_applied": 0.42, "heater": 0.1, "pump": 1.0})
    m = ls.sample(12 * S, max_age_ns=2 * S)
    assert m.t_s == 12.0 and m.t_g == 61.32 and m.setpoint == 61.35
    assert math.isnan(m.valve_applied)                     # 3 s old: stale
    assert ls.stale == {"t_g": 0, "setpoint": 0, "actuators": 1}
    assert ls.last_raw["t_g_var"] == 1e-6 and "valve_applied" not in ls.last_raw
    assert ls.stamps == {"t_g": 12 * S, "setpoint": 12 * S} and "t_g" in ls.fresh
    assert ls.sample(11 * S, 2 * S, count=False).t_g == 99.0   # the measurement of t = 11 s is its own
    m2 = ls.sample(14 * S, max_age_ns=2 * S)               # exactly max_age: still valid, not fresh
    assert m2.t_g == 61.32 and "t_g" not in ls.fresh
    m3 = ls.sample(14 * S + 1, max_age_ns=2 * S)
    assert math.isnan(m3.t_g) and math.isnan(m3.setpoint)
    assert ls.stale == {"t_g": 1, "setpoint": 1, "actuators": 3}


def test_a_reading_of_the_future_is_not_used():
    """The measurement of t_k takes nothing stamped after t_k (a sampled controller looks at the
    period boundary before its sample instant)."""
    ls = LatestSamples(("t_g",))
    ls.add(5 * S, "t_g", {"t_g": 1.0})
    ls.add(6 * S, "t_g", {"t_g": 2.0})
    assert ls.sample(5 * S, 3 * S).t_g == 1.0


def test_never_seen_is_stale():
    ls = LatestSamples(("t_g", "llrf"))
    m = ls.sample(S, max_age_ns=S)
    assert math.isnan(m.t_g) and math.isnan(m.p_cav_W) and ls.stale == {"t_g": 1, "llrf": 1}


def test_fresh_only_keys_count_with_their_own_stamp():
    """A state sensor counts only in the measurement of its stamp; a reading of t that arrives
    after the sample of t is found by a later look at t (count=False: no side effects)."""
    ls = LatestSamples(("t_g", "t_1"), fresh_only=("t_1",))
    ls.add(1 * S, "t_g", {"t_g": 61.3})
    ls.add(1 * S, "t_1", {"t_1": 45.0})
    a = ls.sample(1 * S, 3 * S)
    b = ls.sample(2 * S, 3 * S)                            # no T_1 of t = 2 s: missing, T_g held
    assert a.t_1 == 45.0 and math.isnan(b.t_1) and b.t_g == 61.3
    assert ls.stale["t_1"] == 0                            # not stale: just not new
    assert ls.fresh == frozenset()
    ls.add(2 * S, "t_1", {"t_1": 45.1})                    # the reading of t = 2 s, late
    late = ls.sample(2 * S, 3 * S, count=False)
    assert late.t_1 == 45.1 and "t_1" in ls.look_fresh and ls.fresh == frozenset()
    assert math.isnan(ls.sample(6 * S, 3 * S).t_1) and ls.stale["t_1"] == 1   # 4 s without: stale


def test_sensor_at_another_rate_is_held_for_its_own_period():
    """T_cw every 5 s: with its own maximum age (2.5 of its periods) every sample has it, each
    reading used from its stamp on; with the 2.5 s of a 1 s signal 2 samples in 5 are a dropout."""
    own = LatestSamples(("t_cw",), max_age_s={"t_cw": 12.5})
    one = LatestSamples(("t_cw",))
    seen = []
    for k in range(30):
        if k % 5 == 0:
            for ls in (own, one):
                ls.add(k * S, "t_cw", {"t_cw": 40.0 + k})
        seen.append(own.sample(k * S, round(2.5 * S)).t_cw)
        one.sample(k * S, round(2.5 * S))
    assert seen == [40.0 + k // 5 * 5 for k in range(30)]
    assert own.stale["t_cw"] == 0 and one.stale["t_cw"] == 2 * 6


def test_sample_instant_and_max_age_parser():
    assert sample_instant(int(7.1 * S), S, int(0.1 * S)) == 7 * S
    assert sample_instant(int(7.05 * S), S, int(0.1 * S)) == 6 * S      # before the phase: still t = 6 s
    with pytest.raises(ConfigError, match="phase"):
        sample_instant(S, S, S)
    assert parse_max_ages("t_cw:12.5; t_1:5", ("t_cw", "t_1")) == {"t_cw": 12.5, "t_1": 5.0}
    for bad in ("t_cw", "t_cw:-1", "t_x:3", "t_cw:abc"):
        with pytest.raises(ConfigError, match="max_age_per_signal entry"):
            parse_max_ages(bad, ("t_cw",))


@pytest.fixture(scope="module")
def model():
    return discretize(linearize(load_nominal()), 1.0, delays=False)


def test_input_delay_model_composes_two_half_periods(model):
    """Independent check of the fractional delay: with the command applied from Ts/2, the state
    after one and two periods from a unit valve step equals two half-period ZOH steps each
    (valve 0 then 1 over the first period, 1 over the second) of the continuous model."""
    lin = model.lin
    d = with_input_delay(model, 0.5)
    ah, bh = zoh(lin.a_delay_free(), lin.B.reshape(-1, 1), 0.5)
    bh = bh[:, 0]
    x1 = bh                                   # [0, 0.5): u = 0, [0.5, 1): u = 1
    x2 = ah @ (ah @ x1 + bh) + bh
    z = np.zeros(d.n)
    z = d.A @ z + d.B * 1.0                   # u[0] = 1 (from t = 0.5 s)
    assert np.allclose(z[:-1], x1, atol=1e-12) and z[-1] == 1.0
    z = d.A @ z + d.B * 1.0
    assert np.allclose(z[:-1], x2, atol=1e-12)
    whole = with_input_delay(model, 1.0)      # a whole period: the command acts one period later
    assert np.allclose(whole.B[:-1], 0.0) and np.allclose(whole.A[:-1, -1], model.B)
    assert np.allclose(d.dc_gain()[:, 0], model.dc_gain()[:, 0], rtol=1e-9)   # same statics
    with pytest.raises(ConfigError, match="input delay"):
        with_input_delay(model, 1.5)


def _cw_scenario(tmp_path, n=240):
    sc = load_scenario("short")
    path = tmp_path / "cw.yaml"
    path.write_text(sc.source.read_text().replace("duration_s: 600", f"duration_s: {n}")
                    .replace("time_s: 120", "time_s: 60"))
    return load_scenario(str(path))


def _dev(log):
    e = (np.asarray(log["t_g_true"] if isinstance(log, dict) else log.t_g_true)
         - np.asarray(log["setpoint"] if isinstance(log, dict) else log.setpoint)) * 1e3
    return float(np.max(np.abs(e))), float(np.sqrt(np.mean(e ** 2)))


def test_sampled_loop_with_delay_model_near_lockstep_and_the_naive_one_not(tmp_path):
    """In plant time (no wall clock): jitter 0-0.3 s on every sensor, T_1 every 2nd and T_cw every
    5th tick, sample at t_k + 0.1 s and revise at t_k + 0.3 s. The MPC that models the delay
    (input_delay_s = the phase) and uses each reading at its stamp holds a +0.5 K cold-water step
    within twice the lockstep peak and RMS; the same readings used 0.9 s late by the
    lockstep model (no delay state: the misalignment the graph had, readings of t_k - Ts taken for
    y(t_k)) are worse in both."""
    sc = _cw_scenario(tmp_path)
    cfg, params = load_mpc_config(), sc.model_params()
    ref = _dev(run_closed_loop(sc, MpcController(cfg, params), step_s=0.1))
    every = {"t_1": 2, "t_cw": 5}
    good = run_sampled_loop(sc, MpcController(cfg, params, input_delay_s=0.1), phase_s=0.1, resample_s=0.3,
                            jitter_s=0.3, every=every, seed=3)
    peak, rms = _dev(good)
    assert good["revisions"] > 0 and good["stale"]["t_cw"] <= 1 and good["stale"]["t_g"] <= 1   # (only at t = 0)
    assert peak < 2.0 * ref[0] and rms < 2.0 * ref[1], (peak, rms, ref)
    naive = run_sampled_loop(sc, MpcController(cfg, params, input_delay_s=0.0), phase_s=0.9, jitter_s=0.3,
                             every=every, seed=3)
    npeak, nrms = _dev(naive)
    print("lockstep", ref, "sampled", (peak, rms), "naive", (npeak, nrms))
    assert npeak > peak and nrms > rms, (npeak, nrms, peak, rms)


def test_sampled_pid_revision_takes_the_late_reading(tmp_path):
    """The PID has no model of the delay: with T_g of t_k late in 2/3 of the samples it would
    work on T_g of t_k - Ts there (the shipped gains are unstable with a whole period of delay);
    redoing the step at t_k + 0.3 s with the late T_g brings it back near lockstep."""
    from rfgun_ros.control.pid import PidController, PidGains
    sc = _cw_scenario(tmp_path)
    ref = _dev(run_closed_loop(sc, PidController(PidGains()), step_s=0.1))
    kw = dict(phase_s=0.1, jitter_s=0.3, every={"t_cw": 5}, seed=3)
    late = run_sampled_loop(sc, PidController(PidGains()), **kw)
    rev = run_sampled_loop(sc, PidController(PidGains()), resample_s=0.3, **kw)
    print("lockstep", ref, "late T_g held", _dev(late), "revised", _dev(rev), rev["revisions"])
    assert late["revisions"] == 0 and rev["revisions"] > sc.n_ticks // 2
    assert _dev(rev)[0] < 1.3 * ref[0] and _dev(rev)[1] < 1.3 * ref[1]
    assert _dev(late)[1] > _dev(rev)[1]


def test_plant_applies_a_command_from_its_offset_in_the_period():
    """PlantRunner.advance(valve_from_s): the same valve split at 0.5 s is the whole period (to
    rounding); a valve opened at 0.5 s cools the gun over that period by about half as much as one
    opened at 0 s (the valve and pipe lags make it less than half), and the readback is the command
    either way; ``earlier`` applies a first command from its own offset."""
    from rfgun_ros.loop import PlantRunner
    sc = load_scenario("short")

    def after(v, **kw):
        p = PlantRunner(sc, step_s=0.1)
        p.advance(v, p.p_for_W, **kw)
        return p, p.sim.x[0]
    p0 = PlantRunner(sc, step_s=0.1)
    v0, x0 = p0.valve_applied, p0.sim.x[0]
    _, same = after(v0, valve_from_s=0.5)
    _, whole = after(v0)
    assert abs(same - whole) < 1e-12
    p_full, full = after(v0 + 0.05)
    p_half, half = after(v0 + 0.05, valve_from_s=0.5)
    assert p_full.valve_applied == p_half.valve_applied == pytest.approx(v0 + 0.05)
    assert full < half < x0 and (x0 - half) < 0.5 * (x0 - full)
    _, two = after(v0 + 0.05, valve_from_s=0.5, earlier=((0.2, v0 + 0.05),))   # open from 0.2 s on
    assert full < two < half


def test_a_reading_that_arrives_after_its_sample_counts_late():
    """Stale because the reading was on its way (load) vs stale because there is none (dropout):
    a T_1 reading of t = 2 s that arrives only after the sample of t = 5 s (max age 2.5 s) would
    have served that sample: it was stale and late. The samples of t = 8-9 s have no reading within
    2.5 s, ever: stale, not late. A reading older than the age does not make a sample late."""
    ls = LatestSamples(("t_1",))
    age = round(2.5 * S)
    ls.add(0, "t_1", {"t_1": 45.0})
    assert ls.sample(2 * S, age).t_1 == 45.0
    assert math.isnan(ls.sample(5 * S, age).t_1)           # the reading of 3 s is on its way
    assert ls.stale["t_1"] == 1 and ls.late["t_1"] == 0
    ls.add(3 * S, "t_1", {"t_1": 45.1})                    # ... it arrives: that sample was late
    assert ls.stale["t_1"] == 1 and ls.late["t_1"] == 1
    ls.add(3 * S, "t_1", {"t_1": 45.1})                    # the same stamp again: counted once
    assert ls.late["t_1"] == 1
    for k in (8, 9):
        assert math.isnan(ls.sample(k * S, age).t_1)
    ls.add(int(5.4 * S), "t_1", {"t_1": 45.2})             # 2.6 s before t = 8 s: too old to serve it
    assert ls.stale["t_1"] == 3 and ls.late["t_1"] == 1
    ls.add(9 * S, "t_1", {"t_1": 45.3})                    # serves t = 9 s (age 0), not 8 s (in its future)
    assert ls.stale["t_1"] == 3 and ls.late["t_1"] == 2
