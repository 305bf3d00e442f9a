"""The LLRF's cavity power as the MPC feeds it forward: :class:`CavityPowerFilter`. Pure module:
no rclpy.

The offset-free-ff MPC takes the gun's RF heat (R_L/R_sh) P_cav (eqs. (7), (19)) as a known input
held over its horizon, and its Kalman filter trusts it (the unmeasured gun heat moves by 0.2 W per
sample, config/mpc.yaml). A reading with noise is then taken for heat that is not there: with
each tick's cavity power x (1 + 0.1 % N(0, 1)) the T_g RMS of an hour of operation was 0.89 mK
instead of 0.17 mK, with 1 % the gun was lost (docs/recovery.md, "The fed-forward cavity power is
filtered": with this filter 0.39 mK and 0.67 mK). The filter tells noise from the power's real
changes without knowing the noise:

* the power is a local level: p_k = p_k-1 + a walk of ``walk_W`` per sample (the amplitude loop
  holds the cavity power; it changes in steps -- an RF step, a trip, a restart ramp);
* the reading is p_k + v_k, v white with std sigma, estimated from the readings themselves: the
  robust scale (1.4826 x the median absolute deviation) of the last ``window`` second differences
  p_k - 2 p_k-1 + p_k-2, divided by sqrt(6) (their variance is 6 sigma^2). A constant, a ramp of
  any slope and any sequence of them have second differences 0 except at a corner, so an exact
  reading has sigma = 0; a step is two outliers in the window. (Computed every ``NOISE_EVERY``
  samples);
* a scalar Kalman filter of that model. Without noise (sigma = 0, an exact reading) its gain is 1:
  the reading itself, as before the filter;
* a step: when the mean of the last m readings (m = 1, 2, 4, ... ``STEP_SCALES``, only readings
  since the last step) is more than ``STEP_SIGMA`` of its own std (sqrt(sigma^2 / m + the
  estimate's variance)) from the estimate, the filter restarts at the mean of the newest j <= m
  readings that show one level (``_level_readings``; j = 1 on a ramp), with variance sigma^2 / j.
  A step of 5.5 sigma / sqrt(m) passes within m samples instead of the filter's time constant.
  (Restarting at the newest reading alone lost the gun once at 1 % noise: a step found at m = 64
  restarted 1.5 sigma off, 450 W of heat that was not there; rf_step, seed 44.)

Until ``MIN_DIFFERENCES`` second differences are known (after a reset) the reading passes as it
is; the filter then starts from the mean of those readings. A non-finite reading is skipped (the
last estimate is kept, as the MPC kept the last reading).
"""
from __future__ import annotations

import math

import numpy as np

from rfgun_ros.errors import ConfigError

#: the step test's window lengths (samples) and threshold (std of the window's mean): at 5.5 std a
#: test fires on white noise with probability 3.8e-8, so with 7 windows per sample one false step
#: in ~40 days of 1 s samples with the noise known; the estimated noise scatters by 13 %, so about
#: one in days (white-noise runs: 1 in 180000 samples; a false step restarts the estimate at the mean
#: of up to m readings of the same level, a small error). Measured on the closed loop
#: (the runs of bench/bench_power_noise.py --sweep, with a first version of the noise estimate):
#: 4.5 lost the gun at 3 % noise in 5 of 6 runs, 6.5 passed a 3-sigma step later (a worst peak
#: of 20 mK instead of 15 mK at 0.3 %)
STEP_SCALES = (1, 2, 4, 8, 16, 32, 64)
STEP_SIGMA = 5.5
#: a restart after a step averages the newest readings whose two halves agree within this many std
#: of their difference: 2.5 std rejects 1.2 % of the windows of one level (then half of the window
#: is used: a little more noise, no bias)
RESTART_SIGMA = 2.5
#: second differences needed before the noise estimate is used (fewer: the reading passes unfiltered;
#: the MPC averages its first 30 samples anyway). With 10, estimates from so few differences made
#: false steps in the first 30 samples of 6 of 60 runs of white noise (none in 60 with 30 and the
#: step threshold raised by sqrt(window / differences) while the window fills)
MIN_DIFFERENCES = 30
#: the noise estimate is computed again every NOISE_EVERY samples once its window is full (its
#: median absolute deviation costs 9 of the update's 12 us; over a window of 120 samples it moves
#: little in 10). While the window fills, every sample (an estimate from few differences still
#: moves fast)
NOISE_EVERY = 10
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
        self._noise_in = 0                  # samples until the noise estimate is computed again

    def update(self, reading_W: float) -> float:
        """Take one reading (W; non-finite: skipped) and return the filtered cavity power (W; nan
        until the first finite reading). A few us (bench/bench_power_noise.py --speed: against the
        MPC step in the same run)."""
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
        self._noise_in -= 1
        if self._noise_in <= 0 or self._nd < self.window:   # (every sample while the window fills)
            self._noise_in = NOISE_EVERY
            d = self._d if self._nd == self.window else self._d[:self._nd]
            self.noise_std_W = _median(np.abs(d - _median(d))) * _MAD_TO_READING_STD
        r = self.noise_std_W * self.noise_std_W
        n = len(cs) - 1                     # readings since the last step (at most STEP_SCALES[-1])
        if self._warm:       # the first filtered sample: start from the mean of the readings so far
            self._warm = False
            self.estimate_W = (cs[-1] - cs[0]) / n
            self.var_W2 = r / n
            return self.estimate_W
        prior = self.var_W2 + self.q_W2
        est, top = self.estimate_W, cs[-1]
        # (while the window fills the noise estimate is less certain: a threshold higher by
        # sqrt(window / differences), 11 std at the first filtered sample)
        z = STEP_SIGMA if self._nd == self.window else STEP_SIGMA * math.sqrt(self.window / self._nd)
        for m in STEP_SCALES:               # the step test: the means of the newest 1, 2, 4, ...
            if m > n:
                break
            if abs((top - cs[-1 - m]) / m - est) > z * math.sqrt(r / m + prior):
                # a step: the filter restarts at the mean of the newest j <= m readings that show
                # one level (error variance r / j; the next ones are averaged in after them)
                self.steps += 1
                j = self._level_readings(m)
                self.estimate_W = (top - cs[-1 - j]) / j if j > 1 else p
                self.var_W2 = r / j
                del cs[:len(cs) - 1 - j]
                return self.estimate_W
        k = prior / (prior + r)
        self.estimate_W = est + k * (p - est)
        self.var_W2 = (1.0 - k) * prior
        return self.estimate_W

    def _level_readings(self, m: int) -> int:
        """How many of the newest ``m`` readings (a power of 2) the filter restarts from: the
        largest power of 2 whose older and newer halves agree within RESTART_SIGMA std of the
        difference of two means (sigma sqrt(2 / h)), else 1 (the newest reading alone). A window
        that reaches back before the step is halved until it does not; a ramp (of an exact reading,
        sigma = 0) has no two halves that agree, so it restarts at the reading itself."""
        cs, sigma = self._cs, self.noise_std_W
        j = m
        while j >= 2:
            h = j // 2
            newer = (cs[-1] - cs[-1 - h]) / h
            older = (cs[-1 - h] - cs[-1 - j]) / h
            if abs(newer - older) <= RESTART_SIGMA * sigma * math.sqrt(2.0 / h):
                return j
            j = h
        return 1


def _median(a: np.ndarray) -> float:
    """np.median of a 1-d array, by partition (a few us instead of about 10 for 120 values)."""
    n = a.size
    h = n // 2
    if n % 2:
        return float(np.partition(a, h)[h])
    lo_hi = np.partition(a, (h - 1, h))
    return 0.5 * (float(lo_hi[h - 1]) + float(lo_hi[h]))


__all__ = ["CavityPowerFilter", "MIN_DIFFERENCES", "NOISE_EVERY", "RESTART_SIGMA", "STEP_SCALES", "STEP_SIGMA"]
