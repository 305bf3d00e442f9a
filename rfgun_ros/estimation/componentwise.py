"""Componentwise estimation (Sec. 4.1): the circuit part and the gun part, each fed with data.

* **Circuit part** (:data:`CIRCUIT_PARAMS`): fed with the measured T_1, T_cw and the actuator
  signals alpha_h, alpha_v, alpha_p; fitted to T_2, T_3, T_4
  (:func:`rfgun_ros.estimation.models.simulate_circuit`, eqs. (20)-(31)); the transport delays
  T_d21, T_d32 are estimated with the volumes.
* **Gun part** (:data:`GUN_PARAMS`): fed with the measured T_4, the flow dot V_g (from the
  actuators, eqs. (25), (28)-(30)), T_g,SP and the RF power; fitted to T_g and T_1
  (:func:`rfgun_ros.estimation.models.simulate_gun_exact`, eqs. (4), (6), (7), (19)). The
  valve lag T_v comes from the circuit fit.
* **Detuning** (:func:`fit_detuning`): alpha of eq. (18) from the LLRF's forward and cavity
  powers, P_for / P_cav - 1 = tan^2 psi = alpha^2 (T_g - T_g,SP)^2 (eqs. (15), (19)).

The RF power input. An amplitude-loop LLRF raises P_for by (1 + tan^2 psi) to hold |V_cav|,
so the dissipated power is R_L/R_sh P_for / (1 + tan^2 psi(T_g)). Computing that factor from
the *measured* T_g does not work: at a few mK from the set point dP_diss/dT_g is some 100 W
per mK, so 1 mK of sensor noise becomes tens of W of input noise, which the gun integrates to
several mK (measured: 3.4 mK rms on T_g with the true parameters). From the model's *own* T_g
it is worse: the model is then on the fold of eq. (19) and runs away within seconds. The
LLRF's probe gives the cavity power directly; when the data carry it (signal
``cavity_power``, :data:`rfgun_ros.estimation.dataset.OPTIONAL`) it is the gun part's input
and alpha is fitted separately; without it the measured T_g is used with the noise variance
subtracted from (T_g - T_g,SP)^2 (unbiased on average, but noisy: expect a poorer T_g fit).

Not identifiable from temperatures alone, hence fixed at their values in the start parameter
file (:data:`FIXED_PARAMS` gives the reason for each).

Pure module: no rclpy.
"""
from __future__ import annotations

import logging
from typing import Sequence

import numpy as np

from rfgun_ros.errors import BagError, SolverError
from rfgun_ros.estimation.dataset import Dataset
from rfgun_ros.estimation.fit import Z95, FitResult, ProgressFn, fit_output_error
from rfgun_ros.estimation.models import (U_PF, saturation_margin, simulate_circuit, simulate_gun,
                                         simulate_gun_exact)
from rfgun_ros.model.parameters import PlantParams

log = logging.getLogger(__name__)

CIRCUIT_PARAMS = ("delay_21_s", "delay_32_s", "heater_volume_m3", "heater_max_power_W", "tank_volume_m3",
                  "valve_time_constant_s")
GUN_PARAMS = ("pipe_water_volume_m3", "k_pipe_gun_W_K", "gun_copper_volume_m3", "loaded_impedance_ohm")
#: fitted in the gun part only when the data have no cavity power (else by :func:`fit_detuning`)
DETUNING_PARAM = "detuning_coeff_per_K"
#: parameter -> why it is held at the start value
FIXED_PARAMS = {
    "pump_max_flow_m3_s": "flow scale: with temperatures only, every flow enters as dot V / V or dot V / k "
                          "(eqs. (4), (24), (27)); a common flow factor is absorbed by the volumes and k's",
    "valve_max_flow_m3_s": "flow scale (as dot V_k,max); the ratio to dot V_k,max sets the mixing of eq. (31) "
                           "and is fixed with it",
    "k_pipe_env_W_K": "enters only as k_ce (T_1 - T_env) with T_1, T_env nearly constant: a constant heat "
                      "flow, absorbed by R_L / R_sh (eq. (7)) at the data's mean P_for",
    "k_gun_env_W_K": "as k_ce: k_ge (T_g - T_env) is a constant 0.2 kW next to the 30 kW of "
                     "R_L/R_sh P_for; only the forward-power steps separate them, by a fraction of a mK "
                     "(the fit of both left k_ge 70 % off on noise-free data); fixed, R_L absorbs the offset",
    "env_temperature_degC": "enters only with k_ce, k_ge (offset); fixed at the tunnel temperature",
    "shunt_impedance_ohm": "only R_L / R_sh enters the heat balance (eq. (7)); R_L is fitted",
    "klystron_max_power_W": "acts only while the klystron saturates (|T_g - T_g,SP| > 38 mK), not in the data",
    "llrf_fit_gain_W": "LLRF fit of eq. (40), identified separately (Fig. 14); the recorded P_for is an input",
    "llrf_fit_time_constant_s": "LLRF fit of eq. (40), as llrf_fit_gain_W",
    "water_specific_heat_J_kgK": "physical constant", "water_density_kg_m3": "physical constant",
    "copper_specific_heat_J_kgK": "physical constant", "copper_density_kg_m3": "physical constant",
    "rf_repetition_Hz": "machine setting (eq. (36))", "rf_flattop_s": "machine setting (eq. (36))",
}
#: noise level assumed for a sensor whose recorded variance is 0 or missing, K
DEFAULT_SIGMA_K = 1.0e-3
#: a data set's window shorter than this is not used by the overall fit, s
MIN_OVERALL_S = 600.0
#: samples skipped at the start of each data set in the circuit fit (delays reach before t_0)
CIRCUIT_SKIP_S = 120.0
#: samples skipped at the start in the gun fit (initial pipe/gun state from noisy samples)
GUN_SKIP_S = 30.0


def sigma(ds: Dataset, sensor: str) -> float:
    """Noise standard deviation (K) of ``sensor`` from the recorded variance (or the default)."""
    v = float(ds.variance.get(sensor, 0.0) or 0.0)
    return float(np.sqrt(v)) if v > 0 else DEFAULT_SIGMA_K


def _skip(ds: Dataset, seconds: float) -> int:
    return min(int(round(seconds / ds.dt_s)), ds.n // 4)


def circuit_outputs(pp: dict, ds: Dataset) -> np.ndarray:
    """Circuit part on ``ds``: simulated T_2, T_3, T_4 (P, 3, N) degC."""
    y0 = initial_outputs(ds)
    return simulate_circuit(pp, model_inputs(ds), ds["t_1"], ds.dt_s, y0=y0, t_x0=y0[3])


#: samples of the start of a data set used to estimate the initial state (linear fit, value at t_0)
START_FIT_SAMPLES = 30


def start_value(x: np.ndarray, n: int = START_FIT_SAMPLES) -> float:
    """Value at t_0 of a straight line fitted to the first ``n`` samples of ``x``.

    The closed circuit remembers its initial state for ~1000 s (the water recirculates; only
    the cold-water exchange removes heat), so a single noisy first sample (1 mK) leaves a
    0.5 mK offset for a quarter of an hour; the line fit cuts the noise by sqrt(n/4). ``n`` < 3:
    the first sample.
    """
    n = min(n, x.shape[0])
    if n < 3:
        return float(x[0])
    t = np.arange(n, dtype=float)
    slope, icpt = np.polyfit(t, x[:n], 1)
    return float(icpt)


def initial_outputs(ds: Dataset) -> tuple[float, ...]:
    """(T_g, T_1, T_2, T_3, T_4) at t_0 for the models' initial state, degC.

    The tank outlet T_x is started at T_3 (tank in steady state: the data should begin after a
    quiet period of a few tank time constants, ~10 min), see :func:`models.initial_state`.
    """
    return tuple(start_value(ds[k], _start_samples(ds, k)) for k in ("t_g", "t_1", "t_2", "t_3", "t_4"))


def _start_samples(ds: Dataset, sensor: str) -> int:
    """Line-fit length for the start value: 1 (the first sample) for noise-free data."""
    return START_FIT_SAMPLES if float(ds.variance.get(sensor, 0.0) or 0.0) > 0 else 1


def model_inputs(ds: Dataset) -> np.ndarray:
    """Model inputs (N, 6) with T_cw of row 0 (used for the initial tank state) line-fitted."""
    u = ds.inputs().copy()
    u[0, 4] = start_value(ds["t_cw"], _start_samples(ds, "t_cw"))
    return u


def has_cavity_power(ds: Dataset) -> bool:
    return "cavity_power" in ds.signals


def rf_drive(ds: Dataset) -> tuple[np.ndarray, np.ndarray, float]:
    """(inputs (N, 6), T_g for the tick's detuning (N,), its noise variance K^2) for the gun.

    With the cavity power recorded, the P_for column carries it and the detuning is zero
    (the amplitude loop's held |V_cav|); else P_for and the measured T_g (module docstring).
    """
    u = model_inputs(ds)
    if has_cavity_power(ds):
        u[:, U_PF] = ds["cavity_power"]
        return u, ds["setpoint"], 0.0
    return u, ds["t_g"], sigma(ds, "t_g") ** 2


def gun_outputs(pp: dict, ds: Dataset, *, step_s: float = 0.5) -> np.ndarray:
    """Gun part on ``ds``: simulated T_g, T_1 (P, 2, N) degC.

    Exact per-tick discretisation (:func:`simulate_gun_exact`) unless the klystron could
    saturate for the recorded T_g; then RK4 with ``step_s`` (:func:`simulate_gun`).
    """
    u, tgd, var = rf_drive(ds)
    if saturation_margin(pp, u, ds["t_g"]) > 1.05:
        return simulate_gun_exact(pp, u, ds["t_4"], ds.dt_s, y0=initial_outputs(ds), t_g_detune=tgd, t_g_var=var)
    return simulate_gun(pp, u, ds["t_4"], ds.dt_s, y0=initial_outputs(ds), step_s=step_s, t_g_detune=tgd,
                        t_g_var=var)


def gun_params(datasets: Sequence[Dataset]) -> tuple[str, ...]:
    """The gun part's fitted parameters: alpha only when some data set lacks the cavity power."""
    return GUN_PARAMS if all(has_cavity_power(d) for d in datasets) else GUN_PARAMS + (DETUNING_PARAM,)


def weighted_residuals(sim: np.ndarray, ds: Dataset, sensors: Sequence[str], skip: int) -> np.ndarray:
    """(sim - measured) / sigma for ``sensors`` from sample ``skip`` on, flattened to (P, m)."""
    meas = np.vstack([ds[s] for s in sensors])
    w = np.array([1.0 / sigma(ds, s) for s in sensors])
    r = (sim - meas[None]) * w[None, :, None]
    return r[:, :, skip:].reshape(sim.shape[0], -1)


def fit_circuit(datasets: Sequence[Dataset], start: PlantParams, *, names: Sequence[str] = CIRCUIT_PARAMS,
                progress: ProgressFn | None = None, **kw) -> FitResult:
    """Sec. 4.1 circuit part: fit ``names`` to T_2, T_3, T_4 of all ``datasets``."""
    def residuals(pp):
        return np.hstack([weighted_residuals(circuit_outputs(pp, ds), ds, ("t_2", "t_3", "t_4"),
                                             _skip(ds, CIRCUIT_SKIP_S)) for ds in datasets])
    return fit_output_error("circuit", start, names, residuals, progress=progress, **kw)


def fit_gun(datasets: Sequence[Dataset], start: PlantParams, *, names: Sequence[str] | None = None,
            step_s: float = 0.5, progress: ProgressFn | None = None, **kw) -> FitResult:
    """Sec. 4.1 gun part: fit ``names`` (default :func:`gun_params`) to T_g and T_1."""
    names = gun_params(datasets) if names is None else names
    def residuals(pp):
        return np.hstack([weighted_residuals(gun_outputs(pp, ds, step_s=step_s), ds, ("t_g", "t_1"),
                                             _skip(ds, GUN_SKIP_S)) for ds in datasets])
    return fit_output_error("gun", start, names, residuals, progress=progress, **kw)


def fit_detuning(datasets: Sequence[Dataset], start: PlantParams) -> FitResult:
    """alpha of eq. (18) from P_for / P_cav - 1 = alpha^2 (T_g - T_g,SP)^2 (eqs. (15), (19)).

    Regression of x = (T_g,meas - T_g,SP)^2 - sigma^2 (noisy) on y = P_for / P_cav - 1
    (noise-free power ratio): x = beta y + e, beta = 1/alpha^2, so the noise sits in the
    dependent variable and beta is unbiased; its variance is the heteroscedasticity-robust
    sum(y^2 e^2) / (sum y^2)^2 (e = 2 dT n + n^2 - sigma^2 grows with dT). The sign of alpha
    (not seen in tan^2) is kept from ``start``.
    """
    sets = [d for d in datasets if has_cavity_power(d)]
    if not sets:
        raise BagError("fit_detuning: no data set has the cavity power (joint 'cavity_power' of the "
                       "forward-power topic, W)")
    # the recorded variance only (noise-free data: 0), not the DEFAULT_SIGMA_K of the weights
    # only the samples with RF (a trip or an RF-off interval has no power ratio: 0/0)
    rf = [np.isfinite(d["cavity_power"]) & (d["cavity_power"] > 0.0) for d in sets]
    x = np.concatenate([((d["t_g"] - d["setpoint"]) ** 2 - float(d.variance.get("t_g", 0.0) or 0.0))[r]
                        for d, r in zip(sets, rf)])
    y = np.concatenate([(d["forward_power"] / np.where(r, d["cavity_power"], 1.0) - 1.0)[r] for d, r in zip(sets, rf)])
    syy = float(y @ y)
    if syy <= 0.0 or x.size < 10:
        raise SolverError("fit_detuning: the forward and cavity powers are equal throughout (T_g never left "
                          "the set point): alpha is not identifiable from these data")
    beta = float(x @ y) / syy
    if beta <= 0.0:
        raise SolverError(f"fit_detuning: regression slope 1/alpha^2 = {beta:.3g} K^2 <= 0")
    e = x - beta * y
    var_beta = float((y * y) @ (e * e)) / syy ** 2
    a0 = float(start.detuning_coeff_per_K)
    alpha = np.sign(a0) / np.sqrt(beta)
    sd_log = 0.5 * np.sqrt(var_beta) / beta
    lo, hi = sorted((alpha * np.exp(-Z95 * sd_log), alpha * np.exp(Z95 * sd_log)))
    res = FitResult("detuning", [DETUNING_PARAM], np.array([a0]), np.array([alpha]),
                    np.array([abs(alpha) * sd_log]), np.array([lo]), np.array([hi]), np.array([sd_log]),
                    np.eye(1), 0.5 * float(e @ e), int(x.size), float(e @ e) / (x.size - 1), 1, 0, 1,
                    "closed-form regression")
    res.params = start.replace(**{DETUNING_PARAM: float(alpha)})
    return res
