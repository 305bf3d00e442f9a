"""Bounded, scaled output-error least squares with Jacobian confidence intervals (Sec. 4).

Each fitted parameter p_i is scaled as theta_i = ln(p_i / p_i,start) (so every unknown is O(1)
and keeps its sign, e.g. the negative detuning coefficient alpha), with bounds
p_i,start * [1/bound_factor, bound_factor]. The residual vector is
``(y_sim - y_meas) / sigma`` over all outputs and samples (sigma from the recorded sensor
variance), and one batched simulation (:mod:`.models`, P = n + 1 parameter columns: the
estimate and n forward-difference perturbations) gives the residuals and the whole Jacobian.
:func:`scipy.optimize.least_squares` (trust-region reflective) minimises the sum of squares.

At the optimum the covariance of theta is s^2 (J^T J)^-1 with s^2 = SSR / (m - n); the 95 %
interval of p_i is p_i exp(+-1.96 sd(theta_i)) (first order, white residuals assumed).

Pure module: no rclpy.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
from scipy.optimize import least_squares

from rfgun_ros.errors import ModelError, SolverError
from rfgun_ros.estimation.models import batch_params
from rfgun_ros.model.parameters import PARAMETER_SPECS, PlantParams

log = logging.getLogger(__name__)

#: two-sided 95 % quantile of the normal distribution
Z95 = 1.959963984540054

#: residuals(pp) -> (P, m) weighted residuals, one row per parameter column of ``pp``
ResidualFn = Callable[[dict], np.ndarray]
#: progress(stage, evaluations, cost) -- called once per batched simulation
ProgressFn = Callable[[str, int, float], None]


@dataclass
class FitResult:
    """Result of one output-error fit; arrays are (n,) in the order of ``names``."""

    stage: str
    names: list[str]
    start: np.ndarray               # parameter values where the fit started (units of PARAMETER_SPECS)
    value: np.ndarray               # fitted values
    stderr: np.ndarray              # first-order standard error, same units
    ci95_low: np.ndarray
    ci95_high: np.ndarray
    sd_log: np.ndarray              # sd of ln(p): relative standard error
    correlation: np.ndarray         # (n, n)
    cost: float                     # 0.5 * sum of squared weighted residuals at the optimum
    n_residuals: int
    s2: float                       # residual variance factor SSR / (m - n) (1 if sigma is right)
    nfev: int
    njev: int
    status: int
    message: str
    at_bound: list[str] = field(default_factory=list)
    params: PlantParams | None = None

    def as_dict(self) -> dict:
        """JSON-friendly summary (values in the units of PARAMETER_SPECS)."""
        return {
            "stage": self.stage, "cost": self.cost, "n_residuals": self.n_residuals, "s2": self.s2,
            "nfev": self.nfev, "status": self.status, "message": self.message, "at_bound": self.at_bound,
            "parameters": {
                n: {"value": float(v), "unit": PARAMETER_SPECS[n].unit, "start": float(s), "stderr": float(e),
                    "ci95": [float(lo), float(hi)], "relative_sd": float(r)}
                for n, v, s, e, lo, hi, r in zip(self.names, self.value, self.start, self.stderr, self.ci95_low,
                                                  self.ci95_high, self.sd_log)},
            "max_abs_correlation": float(np.max(np.abs(self.correlation - np.eye(len(self.names)))))
            if len(self.names) > 1 else 0.0,
        }


def covariance(jac: np.ndarray, residuals: np.ndarray) -> tuple[np.ndarray, float]:
    """(cov of theta (n, n), s^2) = s^2 (J^T J)^-1, s^2 = r^T r / (m - n); pseudo-inverse by SVD."""
    m, n = jac.shape
    if m <= n:
        raise SolverError(f"{m} residuals for {n} parameters: not enough data for a fit")
    s2 = float(residuals @ residuals) / (m - n)
    _, sv, vt = np.linalg.svd(jac, full_matrices=False)
    tol = sv[0] * max(m, n) * np.finfo(float).eps if sv.size else 0.0
    inv = np.where(sv > tol, 1.0 / np.where(sv > tol, sv, 1.0) ** 2, np.inf)
    cov = (vt.T * np.where(np.isfinite(inv), inv, 0.0)) @ vt
    if np.any(~np.isfinite(inv)):
        # a direction the data do not see: infinite variance along it
        bad = vt[~np.isfinite(inv)]
        cov = cov + 1e30 * (bad.T @ bad)
    return s2 * cov, s2


def fit_output_error(stage: str, base: PlantParams, names: Sequence[str], residuals: ResidualFn, *,
                     bound_factor: float | Sequence[float] = 3.0, fd_step: float = 1e-6,
                     max_nfev: int = 50, xtol: float = 1e-8, ftol: float = 1e-8,
                     progress: ProgressFn | None = None) -> FitResult:
    """Fit ``names`` (starting at their values in ``base``) so that ``residuals`` is least squares.

    ``residuals(pp)`` gets all plant parameters as (P,) arrays (:func:`.models.batch_params`)
    and returns the weighted residuals (P, m). ``bound_factor``: p in
    start * [1/f, f] (one f or one per name). Raises :class:`SolverError` if the simulation
    fails everywhere or the data are too few.
    """
    names = list(names)
    n = len(names)
    start = np.array([float(getattr(base, k)) for k in names])
    if np.any(start == 0):
        raise ModelError(f"fit {stage}: parameter(s) {[k for k, v in zip(names, start) if v == 0]} start at 0 "
                         f"(log scaling needs a non-zero start value)")
    f = np.broadcast_to(np.asarray(bound_factor, dtype=float), (n,))
    lo, hi = -np.log(f), np.log(f)
    cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}
    count = [0]

    def evaluate(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        key = np.asarray(theta, dtype=float).tobytes()
        hit = cache.get(key)
        if hit is not None:
            return hit
        cols = np.tile(theta, (n + 1, 1))
        cols[1:] += fd_step * np.eye(n)
        pp = batch_params(base, names, start * np.exp(cols))
        try:
            r = np.asarray(residuals(pp), dtype=float)
        except ModelError as exc:
            if count[0] == 0:
                raise SolverError(f"fit {stage}: the model fails at the start values: {exc}") from exc
            # trial point outside the model's domain: a large residual makes the solver step back
            log.debug("fit %s: model failed at a trial point (%s)", stage, exc)
            r = np.full((n + 1, _m[0]), 1e6)
        count[0] += 1
        r0 = r[0]
        jac = (r[1:] - r0).T / fd_step
        if not np.all(np.isfinite(r0)):
            r0 = np.where(np.isfinite(r0), r0, 1e6)
            jac = np.nan_to_num(jac)
        cache.clear()
        cache[key] = (r0, jac)
        cost = 0.5 * float(r0 @ r0)
        if progress:
            progress(stage, count[0], cost)
        log.debug("fit %s: evaluation %d cost %.6g", stage, count[0], cost)
        return r0, jac

    _m = [0]
    r_start, _ = evaluate(np.zeros(n))
    _m[0] = r_start.shape[0]
    if _m[0] <= n:
        raise SolverError(f"fit {stage}: {_m[0]} residuals for {n} parameters: not enough data")
    sol = least_squares(lambda th: evaluate(th)[0], np.zeros(n), jac=lambda th: evaluate(th)[1],
                        bounds=(lo, hi), method="trf", x_scale=1.0, xtol=xtol, ftol=ftol, gtol=1e-12,
                        max_nfev=max_nfev)
    r, jac = evaluate(sol.x)
    cov, s2 = covariance(jac, r)
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(np.where(sd > 0, sd, 1.0), np.where(sd > 0, sd, 1.0))
    value = start * np.exp(sol.x)
    sd_c = np.minimum(sd, 50.0)                       # exp overflow guard for unidentified directions
    at_bound = [k for k, x, a, b in zip(names, sol.x, lo, hi) if min(x - a, b - x) < 1e-6]
    if at_bound:
        log.warning("fit %s: parameter(s) at their bounds: %s", stage, ", ".join(at_bound))
    res = FitResult(stage, names, start, value, np.abs(value) * sd, value * np.exp(-Z95 * sd_c * np.sign(value)),
                    value * np.exp(Z95 * sd_c * np.sign(value)), sd, corr, 0.5 * float(r @ r), int(r.shape[0]),
                    s2, int(sol.nfev), int(sol.njev or 0), int(sol.status), str(sol.message), at_bound)
    # negative parameters (alpha): exp(-z sd) * value is the upper end; order the interval
    res.ci95_low, res.ci95_high = np.minimum(res.ci95_low, res.ci95_high), np.maximum(res.ci95_low, res.ci95_high)
    res.params = base.replace(**{k: float(v) for k, v in zip(names, value)})
    return res


def relative_error(result: FitResult, truth: PlantParams) -> dict[str, float]:
    """|fitted / true - 1| per fitted parameter (for synthetic data)."""
    return {k: abs(float(v) / float(getattr(truth, k)) - 1.0) for k, v in zip(result.names, result.value)}


def covered(result: FitResult, truth: PlantParams) -> dict[str, bool]:
    """Whether the true value lies inside the reported 95 % interval, per fitted parameter."""
    return {k: bool(lo <= float(getattr(truth, k)) <= hi)
            for k, lo, hi in zip(result.names, result.ci95_low, result.ci95_high)}

