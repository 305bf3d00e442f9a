"""Fit figures: NRMSE fit in % per output (the figure of MATLAB's ``compare``).

fit = 100 (1 - ||y - y_sim|| / ||y - mean(y)||); 100 % is a perfect match, 0 % is no better
than the mean. With white sensor noise of standard deviation sigma on a signal of standard
deviation s, even the true model scores at most about 100 (1 - sigma / s)
(:func:`noise_limited_fit`). Pure module.
"""
from __future__ import annotations

import numpy as np

from rfgun_ros.errors import ModelError


def nrmse_fit(measured: np.ndarray, simulated: np.ndarray) -> float:
    """NRMSE fit in % of one signal; arrays (N,) in the same unit."""
    y = np.asarray(measured, dtype=float)
    s = np.asarray(simulated, dtype=float)
    if y.shape != s.shape or y.ndim != 1 or y.size < 2:
        raise ModelError(f"nrmse_fit: expected two equal (N >= 2,) arrays, got {y.shape} and {s.shape}")
    den = float(np.linalg.norm(y - y.mean()))
    if den == 0.0:
        return float("nan")
    return 100.0 * (1.0 - float(np.linalg.norm(y - s)) / den)


def rms(measured: np.ndarray, simulated: np.ndarray) -> float:
    """Root-mean-square error, in the unit of the signals."""
    return float(np.sqrt(np.mean((np.asarray(measured, float) - np.asarray(simulated, float)) ** 2)))


def noise_limited_fit(measured: np.ndarray, sigma: float) -> float:
    """Fit % a perfect model reaches against ``measured`` with white noise of std ``sigma``."""
    y = np.asarray(measured, dtype=float)
    var = float(np.var(y))
    if var <= sigma ** 2:
        return 0.0
    # the measured signal = truth + noise; ||y - truth|| ~ sigma sqrt(N), ||y - mean|| ~ sqrt(N var)
    return 100.0 * (1.0 - sigma / np.sqrt(var))


def fits(measured: dict[str, np.ndarray], simulated: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """{signal: {"fit_percent", "rms_mK"}} for every signal in ``simulated``."""
    return {k: {"fit_percent": nrmse_fit(measured[k], v), "rms_mK": 1e3 * rms(measured[k], v)}
            for k, v in simulated.items()}
