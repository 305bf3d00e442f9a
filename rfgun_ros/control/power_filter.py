"""The LLRF's cavity power as the MPC feeds it forward: :class:`CavityPowerFilter`. Pure module:
no rclpy.

The offset-free-ff MPC takes the gun's RF heat (R_L/R_sh) P_cav (eqs. (7), (19)) as a known input
held over its horizon, and its Kalman filter trusts it (the unmeasured gun heat moves by 0.2 W per
sample, config/mpc.yaml). A reading with noise is then taken for heat that is not there: with
each tick's cavity power x (1 + 0.1 % N(0, 1)) the T_g RMS of an hour of operation was 0.89 mK
instead of 0.17 mK, with 1 % the gun was lost (docs/recovery.md, "The fed-forward cavity power is
filtered": with this filter 0.38 mK and 0.68 mK). The filter tells noise from the power's real
changes without knowing the noise:

* the power is a local level: p_k = p_k-1 + a walk of ``walk_W`` per sample (the amplitude loop
  holds the cavity power; it changes in steps -- an RF step, a trip, a restart ramp);
* the reading is p_k + v_k, v white with std sigma, estimated from the readings themselves: the
  robust scale (1.4826 x the median absolute deviation) of the last ``window`` second differences
  p_k - 2 p_k-1 + p_k-2, divided by sqrt(6) (their variance is 6 sigma^2). A constant, a ramp of
  any slope and any sequence of them have second differences 0 except at a corner, so an exact
  reading has sigma = 0; a step is two outliers in the window;
* a scalar Kalman filter of that model. Without noise (sigma = 0, an exact reading) its gain is 1:
  the reading itself, as before the filter;
* a step: when the mean of the last m readings (m = 1, 2, 4, ... ``STEP_SCALES``, only readings
  since the last step) is more than ``STEP_SIGMA`` of its own std (sqrt(sigma^2 / m + the
  estimate's variance)) from the estimate, the filter restarts at the newest reading with that
  reading's variance (the following readings are then averaged in at gains 1/2, 1/3, ...). A
  step of 5.5 sigma / sqrt(m) passes within m samples instead of the filter's time constant.

Until ``MIN_DIFFERENCES`` second differences are known (after a reset) the reading passes as it is; the
filter then starts from the mean of those readings. A non-finite reading is skipped (the last
estimate is kept, as the MPC kept the last reading).
"""
from __future__ import annotations

import math

import numpy as np

from rfgun_ros.errors import ConfigError

#: the step test's window lengths (samples) and threshold (std of the window's mean): at 5.5 std a
#: test fires on white noise with probability 3.8e-8, so with 7 windows per sample one false step
#: in ~40 days of 1 s samples (a false step restarts the estimate at one reading: an error of about
#: sigma for a tick, averaged down as after a reset). Measured on the closed loop
#: (the runs of bench/bench_power_noise.py --sweep, with a first version of the noise estimate):
#: 4.5 lost the gun at 3 % noise in 5 of 6 runs, 6.5 passed a 3-sigma step later (a worst peak
#: of 20 mK instead of 15 mK at 0.3 %)
STEP_SCALES = (1, 2, 4, 8, 16, 32, 64)
STEP_SIGMA = 5.5
#: second differences needed before the noise estimate is used (fewer: the reading passes unfiltered)
MIN_DIFFERENCES = 10
#: 1.4826 x MAD = std for normal data; / sqrt(6): p_k - 2 p_k-1 + p_k-2 has 1 + 4 + 1 times the
#: variance of one reading
_MAD_TO_READING_STD = 1.482602218505602 / math.sqrt(6.0)


class CavityPowerFilter:
    """Local-level Kalman filter of the LLRF's cavity power (W), its reading noise estimated from
    the readings (module docstring).

    Args:
        walk_W: std of the true power's change per sample (W, > 0): the filter's time constant is
            about sigma / walk_W samples (config/mpc.yaml justifies the value).
        window: second differences of the noise estimate (samples, >= MIN_DIFFERENCES).
    """

    def __init__(self, walk_W: float, window: int = 120):
        if not (isinstance(walk_W, (int, float)) and math.isfinite(walk_W) and walk_W > 0):
            raise ConfigError(f"cavity power filter walk_W = {walk_W!r}: expected a positive number (W per sample)")
        if isinstance(window, bool) or not isinstance(window, int) or window < MIN_DIFFERENCES:
            raise ConfigError(f"cavity power filter window = {window!r}: expected an integer >= {MIN_DIFFERENCES} "
                              "(samples)")
        self.q_W2 = float(walk_W) ** 2
        self.window = window
        self.reset()

    def reset(self) -> None:
        self.estimate_W = math.nan          # filtered cavity power, W (nan before the first reading)
        self.var_W2 = 0.0                   # its error variance, W^2
        self.noise_std_W = 0.0              # estimated reading noise (std), W
        self.steps = 0                      # steps detected since the reset
        self._last = (math.nan, math.nan)   # the two readings before this one
        self._d = np.zeros(self.window)     # ring buffer of the last second differences
        self._nd = 0                        # how many it holds
        self._id = 0                        # where the next one goes
        # prefix sums of the readings since the last step (the newest STEP_SCALES[-1] + 1): the
        # mean of the newest m readings is (cs[-1] - cs[-1 - m]) / m
        self._cs = [0.0]
        self._warm = True                   # no noise estimate yet: readings pass as they are

    def update(self, reading_W: float) -> float:
        """Take one reading (W; non-finite: skipped) and return the filtered cavity power (W; nan
        until the first finite reading). About 20 us in the closed loop, 1/8 of the MPC step
        (bench/bench_power_noise.py --speed)."""
        p = float(reading_W)
        if not math.isfinite(p):
            return self.estimate_W
        p1, p2 = self._last
        if p2 == p2:                        # (not nan: two readings before this one)
            self._d[self._id] = p - 2.0 * p1 + p2
            self._id = (self._id + 1) % self.window
            self._nd = min(self._nd + 1, self.window)
        self._last = (p, p1)
        cs = self._cs
        cs.append(cs[-1] + p)
        if len(cs) > STEP_SCALES[-1] + 1:
            del cs[0]
        if self._nd < MIN_DIFFERENCES:
            self.estimate_W, self.var_W2 = p, 0.0
            return p
        d = self._d if self._nd == self.window else self._d[:self._nd]
        sigma = _median(np.abs(d - _median(d))) * _MAD_TO_READING_STD
        self.noise_std_W = sigma
        r = sigma * sigma
        n = len(cs) - 1                     # readings since the last step (at most STEP_SCALES[-1])
        if self._warm:       # the first filtered sample: start from the mean of the readings so far
            self._warm = False
            self.estimate_W = (cs[-1] - cs[0]) / n
            self.var_W2 = r / n
            return self.estimate_W
        prior = self.var_W2 + self.q_W2
        est, top = self.estimate_W, cs[-1]
        for m in STEP_SCALES:               # the step test: the means of the newest 1, 2, 4, ...
            if m > n:
                break
            if abs((top - cs[-1 - m]) / m - est) > STEP_SIGMA * math.sqrt(r / m + prior):
                # a step: the filter restarts at this reading, as after a reset (error variance
                # that of one reading; the next ones are averaged in at gains 1/2, 1/3, ...). Not at
                # the window's mean: a window over a ramp that the filter followed lags it
                self.steps += 1
                self.estimate_W, self.var_W2 = p, r
                self._cs = [0.0, p]
                return p
        k = prior / (prior + r)
        self.estimate_W = est + k * (p - est)
        self.var_W2 = (1.0 - k) * prior
        return self.estimate_W


def _median(a: np.ndarray) -> float:
    """np.median of a 1-d array, by partition (a few us instead of about 10 for 120 values)."""
    n = a.size
    h = n // 2
    if n % 2:
        return float(np.partition(a, h)[h])
    lo_hi = np.partition(a, (h - 1, h))
    return 0.5 * (float(lo_hi[h - 1]) + float(lo_hi[h]))


__all__ = ["CavityPowerFilter", "MIN_DIFFERENCES", "STEP_SCALES", "STEP_SIGMA"]
