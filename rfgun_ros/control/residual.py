"""Model-residual monitor: the Kalman filter's innovations tell when the plant stops behaving
like the model (a valve that does not move although its readback says so, a drifting sensor).

For a correct model the innovation ``e[k] = y[k] - C x[k|k-1] - D_w w[k]`` (5,) K is white with
the stationary covariance ``S = C P C^T + R`` (:attr:`KalmanFilter.innovation_covariance`), so the
normalized innovation squared ``nis[k] = e' S^-1 e / n`` (n = sensors present) has mean 1; its
mean over ``window`` samples has mean 1 and, for white innovations, standard deviation
sqrt(2 / (n window)) (chi-square). The monitor raises an alarm when that windowed mean exceeds
``threshold`` (config/mpc.yaml justifies 3.0: the five results scenarios, model mismatch included,
stay below 1.5 with a 30-sample window). Pure module: no rclpy.
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np

from rfgun_ros.errors import ConfigError


class InnovationMonitor:
    """Windowed mean of the normalized innovation squared (NIS).

    ``S`` (n_y, n_y): stationary innovation covariance (K^2); ``window``: samples; ``threshold``:
    alarm level of the windowed mean NIS (1 = as modelled). Ticks with no sensor present are
    skipped; the alarm needs at least half a window of samples.
    """

    def __init__(self, S, window: int, threshold: float):
        self.S = np.asarray(S, float)
        if self.S.ndim != 2 or self.S.shape[0] != self.S.shape[1]:
            raise ConfigError(f"innovation covariance: expected a square matrix, got shape {self.S.shape}")
        if not (isinstance(window, int) and window >= 1):
            raise ConfigError(f"residual window = {window!r}: expected an integer >= 1 (samples)")
        if not (math.isfinite(threshold) and threshold > 1.0):
            raise ConfigError(f"residual NIS threshold = {threshold!r}: expected a number > 1 (1 = as modelled)")
        self.window, self.threshold = window, float(threshold)
        self._inv: dict = {}     # inverse sub-covariance per sensor mask (None = all present)
        self.reset()

    def reset(self) -> None:
        self.values: deque[float] = deque()
        self._sum = 0.0
        self.mean = math.nan
        self.alarm = False

    def nis(self, e) -> float:
        """Normalized innovation squared of one sample ``e`` (n_y,) K; NaN entries = missing
        sensors (the sub-covariance of the present ones is used); NaN if none present."""
        e = np.asarray(e, float)
        ok = np.isfinite(e)
        if ok.all():
            key = None
        elif ok.any():
            key = tuple(ok.tolist())
            e = e[ok]
        else:
            return math.nan
        inv = self._inv.get(key)
        if inv is None:
            idx = np.arange(self.S.shape[0]) if key is None else np.flatnonzero(ok)
            inv = self._inv[key] = np.linalg.inv(self.S[np.ix_(idx, idx)])
        return float(e @ inv @ e) / e.size

    def update(self, e) -> bool:
        """Add one innovation; returns the alarm state (windowed mean NIS > threshold)."""
        x = self.nis(e)
        if math.isfinite(x):
            self.values.append(x)
            self._sum += x
            if len(self.values) > self.window:
                self._sum -= self.values.popleft()
        n = len(self.values)
        self.mean = self._sum / n if n else math.nan
        self.alarm = n >= max(1, self.window // 2) and self.mean > self.threshold
        return self.alarm
