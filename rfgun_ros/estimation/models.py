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


def initial_state(y0: Sequence[float], u0: Sequence[float], c: Coeffs) -> np.ndarray:
    """State (5, P) at t_0 from the first measurements ``y0`` = (T_g, T_1, T_2, T_3, T_4) degC.

    valve_filt = alpha_v (valve at rest); the unmeasured tank outlet T_x from inverting the
    mixing eq. (31): T_x = (T_4 (V_k + V_cw) - V_cw T_cw) / V_k.
    """
    p = c.cw.shape[0]
    vk = u0[U_AP] * c.vk_max
    vcw = u0[U_AV] * c.vcw_max
    t_x = (y0[4] * (vk + vcw) - vcw * u0[U_TCW]) / vk
    return np.vstack([np.full(p, y0[0]), np.full(p, y0[1]), np.full(p, u0[U_AV]), t_x, np.full(p, y0[3])])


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
                     step_s: float = 0.5, detune_per_tick: bool = True) -> np.ndarray:
    """Closed-circuit model (Sec. 4.2) for P parameter sets; returns outputs (P, 5, N) in degC.

    ``inputs`` (N, 6): row k acts over [t_k, t_k+1); output k is the sensor value at t_k
    (T_4 mixes with row k's T_cw and pump, as the plant measures). ``x0`` (5, P) or ``y0``
    (first measurements, :func:`initial_state`). ``detune_per_tick``: the amplitude-loop LLRF
    set the tick's forward power for the detuning at T_g(t_k) and holds |V_cav|
    (:meth:`rfgun_ros.model.plant.GunPlant.derivatives` with ``t_detune``); False: eq. (19)
    with the continuous T_g (P_for held, eq. (40) fit or open loop).
    """
    u = _check_inputs(inputs)
    c = coeffs(pp)
    n = u.shape[0]
    h, nsub = _substeps(dt_s, step_s)
    x = initial_state(y0, u[0], c) if x0 is None else np.array(x0, dtype=float)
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
            tk = alpha * (x0_ - t_sp)
            p_req = p_for / (1.0 + tk * tk)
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
                 y0: Sequence[float], step_s: float = 0.5, detune_per_tick: bool = True) -> np.ndarray:
    """Gun part (Sec. 4.1): T_g, T_1 from measured T_4 (N,), flow, set point, P_for; (P, 2, N).

    The flow dot V_g = alpha_p dot V_k,max + valve_filt dot V_cw,max (eqs. (25), (28), (30))
    is computed from the actuator signals with the valve lag of eq. (29) (exact within a tick);
    T_4 is linear between its samples. RK4 with ``step_s``.
    """
    u = _check_inputs(inputs)
    c = coeffs(pp)
    n = u.shape[0]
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
            tk = alpha * (g - t_sp)
            p_req = p_for / (1.0 + tk * tk)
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
                     y0: Sequence[float]) -> np.ndarray:
    """Circuit part (Sec. 4.1): T_2, T_3, T_4 (P, 3, N) from measured T_1 (N,), T_cw and actuators.

    ``y0`` = first measurements (T_g, T_1, T_2, T_3, T_4). Per tick the flows are held (pump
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
    x_init = initial_state(y0, u[0], c)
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
