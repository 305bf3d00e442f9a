"""Batched simulators for output-error identification (Sec. 4): P parameter sets at once.

Every parameter is an array of shape (P,) (one column per parameter set: the current estimate
and its finite-difference perturbations), so one pass over the data gives a whole Jacobian.
Inputs are sampled on a uniform grid ``t_k = t_0 + k dt`` (N samples); the actuator signals,
the forward power (W, average over the tick), T_cw and the set point of row k act over
[t_k, t_k+1) (zero-order hold), as in the node graph (``rfgun_ros/topics.py``).

Three models:

* :func:`simulate_overall` -- the closed circuit (Sec. 3.5, eqs. (4), (6), (7), (19)-(31)),
  a column-wise replica of :class:`rfgun_ros.model.simulate.Simulator` (RK4, exact delays by a
  Hermite history, the LLRF's detuning held over a tick). Outputs (P, 5, N): T_g, T_1, T_2,
  T_3, T_4 in degC.
* :func:`simulate_gun` -- Sec. 4.1 gun part: states T_g, T_1 (eqs. (4), (6)) fed with the
  measured T_4 (linear between samples), the flow dot V_g of eqs. (25), (28), (30), T_g,SP and
  P_for. Outputs (P, 2, N): T_g, T_1.
* :func:`simulate_circuit` -- Sec. 4.1 circuit part fed with the measured T_1, T_cw and the
  actuators: eq. (20) T_2, eq. (24) heater T_3, eq. (27) tank T_x, eq. (29) valve lag, eq. (31)
  mixing T_4; exact first-order discretisations (scipy.signal.lfilter). Outputs (P, 3, N).

Pure module: no rclpy.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np
from scipy.signal import lfilter

from rfgun_ros.errors import ModelError
from rfgun_ros.model.parameters import PARAMETER_SPECS, PlantParams

# input columns, eq. (34)
U_SP, U_PF, U_AH, U_AV, U_TCW, U_AP = range(6)


def batch_params(base: PlantParams, names: Sequence[str], values: np.ndarray) -> dict[str, np.ndarray]:
    """All plant parameters as (P,) arrays: ``base`` with ``names`` replaced by ``values`` (P, n)."""
    values = np.atleast_2d(np.asarray(values, dtype=float))
    p = values.shape[0]
    out = {k: np.full(p, float(v)) for k, v in base.as_dict().items()}
    for i, name in enumerate(names):
        if name not in PARAMETER_SPECS:
            raise ModelError(f"unknown plant parameter {name!r}")
        out[name] = values[:, i].copy()
    return out


@dataclass
class Coeffs:
    """Derived model coefficients, each (P,), from the parameters (eqs. (4), (6), (24)-(29))."""

    cw: np.ndarray          # c_w rho_w, J/(m^3 K)
    inv_vc: np.ndarray      # 1/V_c, 1/m^3
    kce_c: np.ndarray       # k_ce / (c_w rho_w V_c), 1/s
    kcg_c: np.ndarray       # k_cg / (c_w rho_w V_c), 1/s
    inv_cg: np.ndarray      # 1/(c_c rho_c V_g), K/J
    kcg: np.ndarray         # W/K
    kge: np.ndarray         # W/K
    t_env: np.ndarray       # degC
    alpha: np.ndarray       # 1/K
    ratio: np.ndarray       # R_L / R_sh
    pmax: np.ndarray        # W
    inv_tv: np.ndarray      # 1/s
    vk_max: np.ndarray      # m^3/s
    vcw_max: np.ndarray     # m^3/s
    inv_vt: np.ndarray      # 1/m^3
    inv_vh: np.ndarray      # 1/m^3
    qh_c: np.ndarray        # K/s at alpha_h = 1
    d21: np.ndarray         # s
    d32: np.ndarray         # s


def coeffs(pp: Mapping[str, np.ndarray]) -> Coeffs:
    cw = pp["water_specific_heat_J_kgK"] * pp["water_density_kg_m3"]
    vc = pp["pipe_water_volume_m3"]
    return Coeffs(
        cw=cw, inv_vc=1.0 / vc, kce_c=pp["k_pipe_env_W_K"] / (cw * vc), kcg_c=pp["k_pipe_gun_W_K"] / (cw * vc),
        inv_cg=1.0 / (pp["copper_specific_heat_J_kgK"] * pp["copper_density_kg_m3"] * pp["gun_copper_volume_m3"]),
        kcg=pp["k_pipe_gun_W_K"], kge=pp["k_gun_env_W_K"], t_env=pp["env_temperature_degC"],
        alpha=pp["detuning_coeff_per_K"], ratio=pp["loaded_impedance_ohm"] / pp["shunt_impedance_ohm"],
        pmax=pp["klystron_max_power_W"], inv_tv=1.0 / pp["valve_time_constant_s"],
        vk_max=pp["pump_max_flow_m3_s"], vcw_max=pp["valve_max_flow_m3_s"],
        inv_vt=1.0 / pp["tank_volume_m3"], inv_vh=1.0 / pp["heater_volume_m3"],
        qh_c=pp["heater_max_power_W"] / (cw * pp["heater_volume_m3"]),
        d21=pp["delay_21_s"], d32=pp["delay_32_s"])


def _check_inputs(inputs: np.ndarray) -> np.ndarray:
    u = np.asarray(inputs, dtype=float)
    if u.ndim != 2 or u.shape[1] != 6 or u.shape[0] < 2:
        raise ModelError(f"inputs: expected an (N >= 2, 6) array (T_sp, P_for, a_h, a_v, T_cw, a_p), got {u.shape}")
    if not np.all(np.isfinite(u)):
        raise ModelError("inputs contain non-finite values")
    return u


def initial_state(y0: Sequence[float], u0: Sequence[float], c: Coeffs, t_x0: float | None = None) -> np.ndarray:
    """State (5, P) at t_0 from the first measurements ``y0`` = (T_g, T_1, T_2, T_3, T_4) degC.

    valve_filt = alpha_v (valve at rest); the unmeasured tank outlet T_x from inverting the
    mixing eq. (31): T_x = (T_4 (V_k + V_cw) - V_cw T_cw) / V_k, or ``t_x0`` (degC) if given
    (e.g. T_3 for a data set that starts in steady state: the inversion amplifies the noise of
    T_4 and T_cw and any valve jitter, and the circuit remembers T_x for ~1000 s).
    """
    p = c.cw.shape[0]
    vk = u0[U_AP] * c.vk_max
    vcw = u0[U_AV] * c.vcw_max
    t_x = (y0[4] * (vk + vcw) - vcw * u0[U_TCW]) / vk if t_x0 is None else np.full(p, float(t_x0))
    return np.vstack([np.full(p, y0[0]), np.full(p, y0[1]), np.full(p, u0[U_AV]), t_x, np.full(p, y0[3])])


def _detune_source(t_g_detune: np.ndarray | None, n: int) -> np.ndarray | None:
    """Validated (N,) T_g samples (degC) for the per-tick detuning, or None (model's own T_g)."""
    if t_g_detune is None:
        return None
    a = np.asarray(t_g_detune, dtype=float)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ModelError(f"t_g_detune: expected {n} finite T_g samples in degC, got shape {a.shape}")
    return a


def _taps(delay: np.ndarray, offset: float, h: float):
    """Hermite taps as in :func:`rfgun_ros.model.delays.make_tap`, vectorised over columns."""
    rel = (offset - delay) / h
    near = np.abs(rel - np.round(rel)) < 1e-9
    rel = np.where(near, np.round(rel), rel)
    if np.any(rel > 1e-12):
        raise ModelError(f"delay(s) {delay[rel > 1e-12]} s shorter than the look-ahead {offset} s of the "
                         f"integration step {h} s")
    j = np.floor(rel)
    s = rel - j
    on_point = j == 0
    s2, s3 = s * s, s * s * s
    w00 = np.where(on_point, 1.0, 2 * s3 - 3 * s2 + 1)
    w10 = np.where(on_point, 0.0, (s3 - 2 * s2 + s) * h)
    w01 = np.where(on_point, 0.0, -2 * s3 + 3 * s2)
    w11 = np.where(on_point, 0.0, (s3 - s2) * h)
    return j.astype(np.int64), w00, w10, w01, w11


def _substeps(dt_s: float, step_s: float) -> tuple[float, int]:
    """(integration step h in s, steps per sample); ModelError unless dt_s is a multiple of h."""
    h = float(step_s)
    nsub = round(dt_s / h)
    if nsub < 1 or abs(nsub * h - dt_s) > 1e-9 * dt_s:
        raise ModelError(f"sample period {dt_s} s is not a whole number of integration steps {h} s")
    return h, nsub


def simulate_overall(pp: Mapping[str, np.ndarray], inputs: np.ndarray, dt_s: float, *,
                     x0: np.ndarray | None = None, y0: Sequence[float] | None = None,
                     step_s: float = 0.5, detune_per_tick: bool = True,
                     t_g_detune: np.ndarray | None = None, t_g_var: float = 0.0,
                     t_x0: float | None = None) -> np.ndarray:
    """Closed-circuit model (Sec. 4.2) for P parameter sets; returns outputs (P, 5, N) in degC.

    ``inputs`` (N, 6): row k acts over [t_k, t_k+1); output k is the sensor value at t_k
    (T_4 mixes with row k's T_cw and pump, as the plant measures). ``x0`` (5, P) or ``y0``
    (first measurements, :func:`initial_state`). ``detune_per_tick``: the amplitude-loop LLRF
    set the tick's forward power for the detuning at T_g(t_k) and holds |V_cav|
    (:meth:`rfgun_ros.model.plant.GunPlant.derivatives` with ``t_detune``); False: eq. (19)
    with the continuous T_g (P_for held, eq. (40) fit or open loop). ``t_g_detune`` (N,) degC:
    take the tick's detuning from these (measured) T_g(t_k) instead of the model's own T_g
    (:func:`_detune_source`): the recorded P_for already holds the LLRF's answer to the real
    detuning, and feeding it back through the model's T_g puts the model on the fold of eq. (19).
    ``t_g_var`` (K^2): noise variance of ``t_g_detune``; tan^2 psi is computed as
    alpha^2 ((T_g - T_g,SP)^2 - t_g_var), the unbiased estimate (1 mK of noise would otherwise
    remove alpha^2 sigma^2 = 0.07 % = 20 W of dissipated power, a 6 mK offset).
    """
    u = _check_inputs(inputs)
    c = coeffs(pp)
    n = u.shape[0]
    tgd = _detune_source(t_g_detune, n)
    h, nsub = _substeps(dt_s, step_s)
    x = initial_state(y0, u[0], c, t_x0) if x0 is None else np.array(x0, dtype=float)
    p = x.shape[1]
    d_tot = c.d21 + c.d32
    taps_in = (_taps(d_tot, 0.0, h), _taps(d_tot, 0.5 * h, h), _taps(d_tot, h, h))
    tap_t2 = _taps(c.d21, 0.0, h)
    pad = int(math.ceil(float(np.max(np.maximum(d_tot, c.d21))) / h)) + 3
    nsteps = (n - 1) * nsub
    ys = np.zeros((pad + nsteps + 2, p))
    mr = np.zeros_like(ys)
    ml = np.zeros_like(ys)
    ys[:pad + 1] = x[1]
    cols = np.arange(p)

    def tap_value(tap, newest):
        j, w00, w10, w01, w11 = tap
        a = newest + j
        return w00 * ys[a, cols] + w10 * mr[a, cols] + w01 * ys[a + 1, cols] + w11 * ml[a + 1, cols]

    inv_vc, kce_c, kcg_c, inv_cg = c.inv_vc, c.kce_c, c.kcg_c, c.inv_cg
    kcg, kge, t_env, alpha, ratio, pmax = c.kcg, c.kge, c.t_env, c.alpha, c.ratio, c.pmax
    inv_tv, inv_vt, inv_vh, qh_c = c.inv_tv, c.inv_vt, c.inv_vh, c.qh_c

    out = np.empty((p, 5, n))
    x0_, x1_, x2_, x3_, x4_ = (x[i].copy() for i in range(5))
    newest = pad
    rows = u.tolist()
    h2, h6 = 0.5 * h, h / 6.0
    for k in range(n):
        t_sp, p_for, a_h, a_v, t_cw, a_p = rows[k]
        vk = a_p * c.vk_max
        vcw_now = x2_ * c.vcw_max
        out[:, 0, k] = x0_
        out[:, 1, k] = x1_
        out[:, 2, k] = tap_value(tap_t2, newest)
        out[:, 3, k] = x4_
        out[:, 4, k] = (vk * x3_ + vcw_now * t_cw) / (vk + vcw_now)   # eq. (31), erratum 2
        if k == n - 1:
            break
        if detune_per_tick and p_for > 0.0:
            tk = alpha * ((x0_ if tgd is None else tgd[k]) - t_sp)               # eq. (18) at t_k
            p_req = p_for / (1.0 + tk * tk - (0.0 if tgd is None else t_g_var) * alpha * alpha)
        else:
            p_req = None
        qh = qh_c * a_h

        def f(g, r, vf, tx, t3, tin):
            vcw = vf * c.vcw_max
            d1 = ((vk * tx + vcw * t_cw - (vk + vcw) * r) * inv_vc
                  - kce_c * (r - t_env) - kcg_c * (r - g))                       # eq. (4)
            tp = alpha * (g - t_sp)                                              # eq. (18)
            if p_req is None:
                pd = ratio * p_for / (1.0 + tp * tp)                             # eqs. (7), (19)
            else:
                pd = ratio * np.minimum(p_req, pmax / (1.0 + tp * tp))
            d0 = (pd + kcg * (r - g) - kge * (g - t_env)) * inv_cg              # eq. (6)
            d2 = (a_v - vf) * inv_tv                                             # eq. (29)
            d3 = vk * inv_vt * (t3 - tx)                                         # eq. (27)
            d4 = vk * inv_vh * (tin - t3) + qh                                   # eq. (24), erratum 1
            return d0, d1, d2, d3, d4

        for _ in range(nsub):
            k1 = f(x0_, x1_, x2_, x3_, x4_, tap_value(taps_in[0], newest))
            mr[newest] = k1[1]
            tin_half = tap_value(taps_in[1], newest)
            k2 = f(x0_ + h2 * k1[0], x1_ + h2 * k1[1], x2_ + h2 * k1[2], x3_ + h2 * k1[3], x4_ + h2 * k1[4], tin_half)
            k3 = f(x0_ + h2 * k2[0], x1_ + h2 * k2[1], x2_ + h2 * k2[2], x3_ + h2 * k2[3], x4_ + h2 * k2[4], tin_half)
            k4 = f(x0_ + h * k3[0], x1_ + h * k3[1], x2_ + h * k3[2], x3_ + h * k3[3], x4_ + h * k3[4],
                   tap_value(taps_in[2], newest))
            x0_ = x0_ + h6 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0])
            x1_ = x1_ + h6 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1])
            x2_ = x2_ + h6 * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2])
            x3_ = x3_ + h6 * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3])
            x4_ = x4_ + h6 * (k1[4] + 2.0 * (k2[4] + k3[4]) + k4[4])
            d = f(x0_, x1_, x2_, x3_, x4_, 0.0)
            newest += 1
            ys[newest] = x1_
            ml[newest] = d[1]
    if not np.all(np.isfinite(out)):
        raise ModelError("overall simulation diverged (non-finite temperatures) for some parameter set")
    return out


def valve_filtered(valve: np.ndarray, v0: float, inv_tv: np.ndarray, dt_s: float) -> np.ndarray:
    """valve_filt at the samples (P, N): eq. (29) discretised exactly for a held alpha_v."""
    e = np.exp(-dt_s * inv_tv)
    out = np.empty((inv_tv.shape[0], valve.shape[0]))
    for i, ei in enumerate(e):
        # direct form II transposed with b = [0, 1-e]: y[0] = zi = v0, y[k] = e y[k-1] + (1-e) valve[k-1]
        out[i], _ = lfilter([0.0, 1.0 - ei], [1.0, -ei], valve, zi=np.array([v0]))
    return out


def simulate_gun(pp: Mapping[str, np.ndarray], inputs: np.ndarray, t_4: np.ndarray, dt_s: float, *,
                 y0: Sequence[float], step_s: float = 0.5, detune_per_tick: bool = True,
                 t_g_detune: np.ndarray | None = None, t_g_var: float = 0.0) -> np.ndarray:
    """Gun part (Sec. 4.1): T_g, T_1 from measured T_4 (N,), flow, set point, P_for; (P, 2, N).

    The flow dot V_g = alpha_p dot V_k,max + valve_filt dot V_cw,max (eqs. (25), (28), (30))
    is computed from the actuator signals with the valve lag of eq. (29) (exact within a tick);
    T_4 is linear between its samples. RK4 with ``step_s``. ``t_g_detune``, ``t_g_var``: as in
    :func:`simulate_overall` (the measured T_g for the tick's detuning; use it with recorded data).
    """
    u = _check_inputs(inputs)
    c = coeffs(pp)
    n = u.shape[0]
    tgd = _detune_source(t_g_detune, n)
    h, nsub = _substeps(dt_s, step_s)
    p = c.cw.shape[0]
    vf = valve_filtered(u[:, U_AV], float(u[0, U_AV]), c.inv_tv, dt_s)
    g = np.full(p, float(y0[0]))
    r = np.full(p, float(y0[1]))
    inv_vc, kce_c, kcg_c, inv_cg = c.inv_vc, c.kce_c, c.kcg_c, c.inv_cg
    kcg, kge, t_env, alpha, ratio, pmax, inv_tv = c.kcg, c.kge, c.t_env, c.alpha, c.ratio, c.pmax, c.inv_tv
    out = np.empty((p, 2, n))
    t4 = np.asarray(t_4, dtype=float)
    rows = u.tolist()
    for k in range(n):
        out[:, 0, k] = g
        out[:, 1, k] = r
        if k == n - 1:
            break
        t_sp, p_for, _, a_v, _, a_p = rows[k]
        vk = a_p * c.vk_max
        vf0 = vf[:, k]
        t4a, t4b = t4[k], t4[k + 1]
        if detune_per_tick and p_for > 0.0:
            tk = alpha * ((g if tgd is None else tgd[k]) - t_sp)                          # eq. (18) at t_k
            p_req = p_for / (1.0 + tk * tk - (0.0 if tgd is None else t_g_var) * alpha * alpha)
        else:
            p_req = None

        def f(gg, rr, tau):
            vg = vk + (a_v + (vf0 - a_v) * np.exp(-tau * inv_tv)) * c.vcw_max       # eqs. (25)-(30)
            t4t = t4a + (t4b - t4a) * (tau / dt_s)
            d1 = vg * inv_vc * (t4t - rr) - kce_c * (rr - t_env) - kcg_c * (rr - gg)     # eq. (4)
            tp = alpha * (gg - t_sp)
            if p_req is None:
                pd = ratio * p_for / (1.0 + tp * tp)                                   # eqs. (7), (19)
            else:
                pd = ratio * np.minimum(p_req, pmax / (1.0 + tp * tp))
            d0 = (pd + kcg * (rr - gg) - kge * (gg - t_env)) * inv_cg                   # eq. (6)
            return d0, d1

        tau = 0.0
        for _ in range(nsub):
            a0, a1 = f(g, r, tau)
            b0, b1 = f(g + 0.5 * h * a0, r + 0.5 * h * a1, tau + 0.5 * h)
            c0, c1 = f(g + 0.5 * h * b0, r + 0.5 * h * b1, tau + 0.5 * h)
            e0, e1 = f(g + h * c0, r + h * c1, tau + h)
            g = g + h / 6.0 * (a0 + 2.0 * (b0 + c0) + e0)
            r = r + h / 6.0 * (a1 + 2.0 * (b1 + c1) + e1)
            tau += h
    if not np.all(np.isfinite(out)):
        raise ModelError("gun simulation diverged (non-finite temperatures) for some parameter set")
    return out


def _delayed(signal: np.ndarray, delay_samples: float) -> np.ndarray:
    """signal(t_k - delay) by linear interpolation on the sample grid; the first value before t_0."""
    n = signal.shape[0]
    pos = np.arange(n) - delay_samples
    return np.interp(pos, np.arange(n), signal, left=signal[0])


def _first_order(e: np.ndarray, drive: np.ndarray, x0: float) -> np.ndarray:
    """x_{k+1} = e_k x_k + (1 - e_k) drive_k, x_0 given; returns x_0..x_{N-1} (N,).

    ``e`` (N,) is piecewise constant in practice (pump signal); each run is one lfilter call.
    """
    n = drive.shape[0]
    out = np.empty(n)
    out[0] = x0
    k = 0
    state = x0
    while k < n - 1:
        ek = e[k]
        run_end = k + 1
        while run_end < n - 1 and e[run_end] == ek:
            run_end += 1
        seg = drive[k:run_end]
        y, _ = lfilter([0.0, 1.0 - ek], [1.0, -ek], np.append(seg, 0.0), zi=np.array([state]))
        # y[0] = state, y[i] = state after i steps
        out[k + 1:run_end + 1] = y[1:]
        state = y[-1]
        k = run_end
    return out


def simulate_circuit(pp: Mapping[str, np.ndarray], inputs: np.ndarray, t_1: np.ndarray, dt_s: float, *,
                     y0: Sequence[float], t_x0: float | None = None) -> np.ndarray:
    """Circuit part (Sec. 4.1): T_2, T_3, T_4 (P, 3, N) from measured T_1 (N,), T_cw and actuators.

    ``y0`` = first measurements (T_g, T_1, T_2, T_3, T_4); ``t_x0`` as in :func:`initial_state`. Per tick the flows are held (pump
    row k); the heater inlet T_1(t - T_d21 - T_d32) and the tank inlet T_3 are taken at the
    middle of the tick (second order); the valve lag is exact.
    """
    u = _check_inputs(inputs)
    c = coeffs(pp)
    n = u.shape[0]
    p = c.cw.shape[0]
    t1 = np.asarray(t_1, dtype=float)
    vk = u[:, U_AP][None, :] * c.vk_max[:, None]                            # eq. (25), (P, N)
    vf = valve_filtered(u[:, U_AV], float(u[0, U_AV]), c.inv_tv, dt_s)     # eq. (29)
    vcw = vf * c.vcw_max[:, None]                                          # eq. (28)
    x_init = initial_state(y0, u[0], c, t_x0)
    out = np.empty((p, 3, n))
    for i in range(p):
        out[i, 0] = _delayed(t1, c.d21[i] / dt_s)                          # eq. (20)
        tin = _delayed(t1, (c.d21[i] + c.d32[i]) / dt_s - 0.5)             # heater inlet, mid-tick
        rate_h = vk[i] * c.inv_vh[i]
        e_h = np.exp(-rate_h * dt_s)
        drive_h = tin + np.where(rate_h > 0, c.qh_c[i] * u[:, U_AH] / np.where(rate_h > 0, rate_h, 1.0), 0.0)
        t3 = _first_order(e_h, drive_h, float(y0[3]))                      # eq. (24), erratum 1
        t3_mid = np.append(0.5 * (t3[:-1] + t3[1:]), t3[-1])
        e_t = np.exp(-vk[i] * c.inv_vt[i] * dt_s)
        tx = _first_order(e_t, t3_mid, float(x_init[3, i]))                # eq. (27)
        out[i, 1] = t3
        out[i, 2] = (vk[i] * tx + vcw[i] * u[:, U_TCW]) / (vk[i] + vcw[i])  # eq. (31), erratum 2
    if not np.all(np.isfinite(out)):
        raise ModelError("circuit simulation gave non-finite temperatures")
    return out


def saturation_margin(pp: Mapping[str, np.ndarray], inputs: np.ndarray, t_g: np.ndarray) -> float:
    """Smallest P_max / (P_for (1 + tan^2 psi)) over the ticks and columns, with psi from ``t_g``.

    > 1: the klystron never saturates for the recorded T_g (the dissipated power of each tick
    is then R_L/R_sh P_for/(1 + tan^2 psi), eq. (19) with the LLRF's |V_cav| held).
    """
    u = np.asarray(inputs, dtype=float)
    tk = pp["detuning_coeff_per_K"][:, None] * (np.asarray(t_g, float)[None, :] - u[None, :, U_SP])
    pf = np.maximum(u[None, :, U_PF], 1e-300)
    return float(np.min(pp["klystron_max_power_W"][:, None] / (pf * (1.0 + tk * tk))))


def simulate_gun_exact(pp: Mapping[str, np.ndarray], inputs: np.ndarray, t_4: np.ndarray, dt_s: float, *,
                       y0: Sequence[float], t_g_detune: np.ndarray, t_g_var: float = 0.0) -> np.ndarray:
    """Gun part (Sec. 4.1) by exact discretisation per tick; (P, 2, N) T_g, T_1 in degC.

    With the tick's detuning from the measured ``t_g_detune`` and the klystron not saturated
    (:func:`saturation_margin` > 1), eqs. (4), (6) are linear in (T_g, T_1) over a tick:
    x' = M x + f0 + f1 tau with the dissipated power R_L/R_sh P_for/(1 + tan^2 psi_k) and
    T_4 linear in tau. With the flow dot V_g held at its tick average (valve lag eq. (29)
    averaged exactly), x(t_k+1) = Phi x(t_k) + Gamma0 f0 + Gamma1 f1, Phi = e^{M dt},
    Gamma0 = M^-1 (Phi - I), Gamma1 = M^-1 (Gamma0 - dt I); the 2x2 exponential in closed form
    (M has real distinct eigenvalues: both couplings are positive). All ticks and columns are
    computed at once; only the 2-state recursion runs over N. Agrees with :func:`simulate_gun`
    to its RK4 error plus the flow averaging (< 1e-4 K on FLASH-like data with the noisy valve
    moves of a PI loop; 1e-6 K for smooth inputs). ``t_g_var``: as in :func:`simulate_overall`.
    """
    u = _check_inputs(inputs)
    c = coeffs(pp)
    n = u.shape[0]
    tgd = _detune_source(t_g_detune, n)
    if tgd is None:
        raise ModelError("simulate_gun_exact needs t_g_detune (the measured T_g, degC)")
    if saturation_margin(pp, u, tgd) <= 1.0:
        raise ModelError("simulate_gun_exact: the klystron saturates in the data; use simulate_gun")
    t4 = np.asarray(t_4, dtype=float)
    vf = valve_filtered(u[:, U_AV], float(u[0, U_AV]), c.inv_tv, dt_s)[:, :-1]      # (P, N-1) at t_k
    a_v = u[None, :-1, U_AV]
    tv = 1.0 / c.inv_tv[:, None]
    vf_avg = a_v + (vf - a_v) * tv / dt_s * (1.0 - np.exp(-dt_s / tv))             # eq. (29), mean over tick
    vg = u[None, :-1, U_AP] * c.vk_max[:, None] + vf_avg * c.vcw_max[:, None]      # eqs. (25), (28), (30)
    tk = c.alpha[:, None] * (tgd[None, :-1] - u[None, :-1, U_SP])
    col2 = lambda a: np.asarray(a)[:, None]                                        # noqa: E731
    pd = c.ratio[:, None] * u[None, :-1, U_PF] / (1.0 + tk * tk - t_g_var * col2(c.alpha) ** 2)  # eqs. (7), (19)
    col = lambda a: np.asarray(a)[:, None]                                         # noqa: E731
    m11 = -(col(c.kcg) + col(c.kge)) * col(c.inv_cg) + 0.0 * vg                    # eq. (6)
    m12 = col(c.kcg) * col(c.inv_cg) + 0.0 * vg
    m21 = col(c.kcg_c) + 0.0 * vg                                                  # eq. (4)
    m22 = -(vg * col(c.inv_vc) + col(c.kce_c) + col(c.kcg_c))
    f0g = (pd + col(c.kge) * col(c.t_env)) * col(c.inv_cg)
    f0r = vg * col(c.inv_vc) * t4[None, :-1] + col(c.kce_c) * col(c.t_env)
    f1r = vg * col(c.inv_vc) * (t4[None, 1:] - t4[None, :-1]) / dt_s
    tr, det = m11 + m22, m11 * m22 - m12 * m21
    disc = np.sqrt(np.maximum(0.25 * tr * tr - det, 0.0))
    l1, l2 = 0.5 * tr + disc, 0.5 * tr - disc
    e1, e2 = np.exp(l1 * dt_s), np.exp(l2 * dt_s)
    a0 = (l1 * e2 - l2 * e1) / (l1 - l2)                                           # e^{M dt} = a0 I + a1 M
    a1 = (e1 - e2) / (l1 - l2)
    p11, p12, p21, p22 = a0 + a1 * m11, a1 * m12, a1 * m21, a0 + a1 * m22
    i11, i12, i21, i22 = m22 / det, -m12 / det, -m21 / det, m11 / det             # M^-1
    g11, g12, g21, g22 = (i11 * (p11 - 1) + i12 * p21, i11 * p12 + i12 * (p22 - 1),
                          i21 * (p11 - 1) + i22 * p21, i21 * p12 + i22 * (p22 - 1))   # Gamma0
    # Gamma1 = M^-1 (Gamma0 - dt I); only its second column is needed (f1 drives T_1 only)
    h12, h22 = i11 * g12 + i12 * (g22 - dt_s), i21 * g12 + i22 * (g22 - dt_s)
    wg = g11 * f0g + g12 * f0r + h12 * f1r
    wr = g21 * f0g + g22 * f0r + h22 * f1r
    p = c.cw.shape[0]
    out = np.empty((p, 2, n))
    g = np.full(p, float(y0[0]))
    r = np.full(p, float(y0[1]))
    out[:, 0, 0], out[:, 1, 0] = g, r
    # the recursion over ticks, columns at once (ascontiguous rows for speed)
    P11, P12, P21, P22, WG, WR = (np.ascontiguousarray(a.T) for a in (p11, p12, p21, p22, wg, wr))
    for k in range(n - 1):
        g, r = P11[k] * g + P12[k] * r + WG[k], P21[k] * g + P22[k] * r + WR[k]
        out[:, 0, k + 1] = g
        out[:, 1, k + 1] = r
    if not np.all(np.isfinite(out)):
        raise ModelError("gun simulation diverged (non-finite temperatures) for some parameter set")
    return out
