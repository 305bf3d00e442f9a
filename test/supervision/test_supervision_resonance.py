"""The resonance-drift outer loop (rfgun_ros.supervision.resonance): analytic first-order removal
of a resonance offset, the drift lag r*tau, the rate limit and the offset bound, holding."""
import math

import pytest

from rfgun_ros.errors import ConfigError
from rfgun_ros.supervision.resonance import ResonanceTracker, TrackerConfig

NOMINAL = 61.35


def _closed_loop(tracker, t_res, n, dt=1.0):
    """Ideal inner loop (T_g = T_g,SP): the LLRF measures d = T_g,SP - T_res(t)."""
    sp = tracker.setpoint_degC
    out = []
    for k in range(n):
        sp = tracker.update(sp - t_res(k * dt), dt)
        out.append(sp)
    return out


def test_constant_resonance_offset_removed_with_the_designed_time_constant():
    cfg = TrackerConfig(time_constant_s=600.0, max_rate_K_per_s=1.0)     # rate limit out of the way
    tr = ResonanceTracker(NOMINAL, cfg)
    d0 = 0.005
    sp = _closed_loop(tr, lambda t: NOMINAL + d0, 3000)
    for k in (0, 100, 600, 1800, 2999):
        # discrete first order: e_k+1 = (1 - dt/tau) e_k, e_0 = -d0
        e = -d0 * (1.0 - 1.0 / 600.0) ** (k + 1)
        assert sp[k] - (NOMINAL + d0) == pytest.approx(e, rel=1e-9, abs=1e-15)
    # one time constant: 1 - 1/e of the offset removed (continuous-time figure within 0.1 %)
    assert (sp[599] - NOMINAL) / d0 == pytest.approx(1.0 - math.exp(-1.0), rel=1e-3)


def test_drift_leaves_the_lag_rate_times_tau():
    tau, r = 600.0, 30e-3 / 43200.0
    tr = ResonanceTracker(NOMINAL, TrackerConfig(time_constant_s=tau))
    sp = _closed_loop(tr, lambda t: NOMINAL + r * t, 20000)
    lag = (NOMINAL + r * 19999) - sp[-1]
    assert lag == pytest.approx(r * (tau - 1.0), rel=1e-3)    # discrete ramp response: r (tau - dt)


def test_rate_limit_and_bound():
    cfg = TrackerConfig(time_constant_s=600.0, max_offset_K=0.05, max_rate_K_per_s=1e-5, max_detuning_K=1.0)
    tr = ResonanceTracker(NOMINAL, cfg)
    sp = _closed_loop(tr, lambda t: NOMINAL + 0.2, 8000)        # 0.2 K away: far beyond the bound
    steps = [b - a for a, b in zip([NOMINAL] + sp, sp)]
    assert max(steps) == pytest.approx(1e-5, rel=1e-12)        # never faster than the rate
    assert steps[0] == pytest.approx(1e-5) and tr.rate_limited > 0
    assert sp[4998] == pytest.approx(NOMINAL + 0.04999, abs=1e-12)    # 5000 ticks at 1e-5 K/s ...
    assert max(sp) == pytest.approx(NOMINAL + 0.05, abs=1e-15)       # ... then the bound holds
    assert sp[-1] == pytest.approx(NOMINAL + 0.05, abs=1e-15) and tr.bounded > 0
    # and the other side
    tr2 = ResonanceTracker(NOMINAL, cfg)
    sp2 = _closed_loop(tr2, lambda t: NOMINAL - 0.2, 8000)
    assert min(sp2) == pytest.approx(NOMINAL - 0.05, abs=1e-15)


def test_holds_without_a_usable_reading():
    tr = ResonanceTracker(NOMINAL)
    tr.update(-0.002, 1.0)
    o = tr.offset_K
    assert o > 0
    for d, kw in ((math.nan, {}), (-0.002, {"rf_full": False}), (-0.002, {"hold": True}), (-0.04, {}), (0.5, {})):
        assert tr.update(d, 1.0, **kw) == NOMINAL + o
        assert tr.held
    tr.update(-0.002, 1.0)
    assert not tr.held and tr.offset_K > o


def test_reset_and_config_errors():
    tr = ResonanceTracker(NOMINAL)
    tr.reset(61.40, offset_K=1.0)
    assert tr.setpoint_degC == pytest.approx(61.45)          # offset clamped to the bound
    with pytest.raises(ConfigError, match="time_constant_s"):
        TrackerConfig(time_constant_s=0.0)
    with pytest.raises(ConfigError, match="max_rate_K_per_s"):
        TrackerConfig(max_rate_K_per_s=math.inf)
    with pytest.raises(ConfigError, match="dt_s"):
        tr.update(0.0, -1.0)
