"""Fast simulation of the nonlinear plant (Sec. 3.5) with exact transport delays.

:class:`Simulator` advances the model one control period at a time (the plant node's core) or
over whole input series (:meth:`Simulator.run`, :func:`simulate`). Integration: classical RK4
with a fixed step ``step_s`` (default 0.5 s, chosen by the convergence study in
``test/model/test_model_simulate.py``: halving it changes a 2 h trajectory by < 1e-5 K); a grid step where eq. (19) makes T_g stiff
is split into RK4 sub-steps (MAX_H_LAMBDA; docs/model.md "Step size"), inputs held
over each call (zero-order hold). The heater inlet T_2(t - T_d32) = T_1(t - T_d21 - T_d32) and
the sensor T_2(t) = T_1(t - T_d21) come from a :class:`~rfgun_ros.model.delays.DelayLine`.

Pure module: no rclpy.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rfgun_ros.errors import ConfigError, ModelError
from rfgun_ros.model.delays import DelayLine, make_tap
from rfgun_ros.model.plant import GunPlant, OUTPUT_NAMES, STATE_NAMES
from rfgun_ros.model.trim import trim

DEFAULT_STEP_S = 0.5
#: largest h * lambda of the detuning term (eq. (19)) taken in one RK4 step; beyond it the step is
#: split (RK4's real-axis stability limit is 2.79; 1.0 keeps the fast mode accurate to 2 % per step, and it decays)
MAX_H_LAMBDA = 1.0


@dataclass
class SimResult:
    """Trajectories on the sample grid ``t_s`` (N,): states (N, 5), outputs (N, 5), inputs (N, 6)."""

    t_s: np.ndarray
    states: np.ndarray
    outputs: np.ndarray
    inputs: np.ndarray

    def output(self, name: str) -> np.ndarray:
        return self.outputs[:, OUTPUT_NAMES.index(name)]

    def state(self, name: str) -> np.ndarray:
        return self.states[:, STATE_NAMES.index(name)]


class Simulator:
    """Stateful simulator of :class:`GunPlant` (scalar, pure-Python floats for speed).

    ``x0`` defaults to the trim point of the parameter file; the delay history is then the
    steady return temperature.
    """

    def __init__(self, plant: GunPlant, x0=None, *, step_s: float = DEFAULT_STEP_S, t0_s: float = 0.0):
        if not step_s > 0:
            raise ConfigError(f"integration step = {step_s!r} s: expected a positive step in s")
        self.plant = plant
        self.step_s = float(step_s)
        p = plant.params
        h = self.step_s
        d_tot = p.delay_21_s + p.delay_32_s
        # taps: heater inlet at RK4 stage offsets 0, h/2, h; sensor T_2 at the newest point
        self._tap_in = (make_tap(d_tot, 0.0, h), make_tap(d_tot, 0.5 * h, h), make_tap(d_tot, h, h))
        self._tap_t2 = make_tap(p.delay_21_s, 0.0, h)
        self._history = DelayLine(h, max(d_tot, p.delay_21_s) + h, 0.0)
        if x0 is None:
            x0 = trim(plant).state
        self.reset(x0, t0_s)

    def reset(self, x0, t0_s: float = 0.0) -> None:
        """Restart at state ``x0`` (5 values, eq. (35)) at time ``t0_s`` with a constant history."""
        x = [float(v) for v in x0]
        if len(x) != 5 or not all(np.isfinite(x)):
            raise ModelError(f"initial state {x0!r}: expected 5 finite values {STATE_NAMES}")
        self.x = x
        self.t_s = float(t0_s)
        self._steps = 0
        self._history.reset(x[1])

    @property
    def t_2(self) -> float:
        """Sensor T_2(t) = T_1(t - T_d21), eq. (20)."""
        return self._history.value(self._tap_t2)

    def outputs(self, u) -> tuple[float, float, float, float, float]:
        """Sensor values (T_g, T_1, T_2, T_3, T_4) at the current time; ``u`` gives T_cw and pump."""
        return self.plant.outputs(self.x, u, self.t_2)

    def step(self, u, duration_s: float, detune_degC: float | None = None) -> None:
        """Advance ``duration_s`` (a whole number of integration steps) with inputs ``u`` held.

        ``detune_degC``: the LLRF amplitude loop set this step's forward power for the
        detuning at this gun temperature and holds |V_cav| pulse by pulse, up to the klystron
        limit (:meth:`GunPlant.derivatives`, docs/model.md "Detuning over a tick"). ``None``:
        P_for is held and the detuning follows the state T_g (the eq. (40) fit, open loop).
        """
        n = round(duration_s / self.step_s)
        if n < 1 or abs(n * self.step_s - duration_s) > 1e-9 * max(1.0, duration_s):
            raise ConfigError(
                f"duration {duration_s} s: expected a positive multiple of the integration step {self.step_s} s")
        u = tuple(float(v) for v in u)
        if not all(np.isfinite(u)):
            raise ModelError(f"non-finite plant input {u}")
        f = self.plant.derivatives
        hist = self._history
        tap0, tap_half, tap1 = self._tap_in
        h = self.step_s
        h2 = 0.5 * h
        h6 = h / 6.0
        x0, x1, x2, x3, x4 = self.x
        # h * lambda of the detuning term (GunPlant.detuning_rate, inlined: this is the hot loop)
        alpha = self.plant.params.detuning_coeff_per_K
        # detuning_rate = c |tan psi| / (1 + tan^2)^2; at tan psi = 1 it is c / 4
        c_lam = 4.0 * h * self.plant.detuning_rate(u[0] + 1.0 / alpha, u, detune_degC)
        t_sp = u[0]
        for _ in range(n):
            k1 = f((x0, x1, x2, x3, x4), u, hist.value(tap0), detune_degC)
            hist.set_right_derivative(k1[1])
            tp = alpha * (x0 - t_sp)
            dd = 1.0 + tp * tp
            if c_lam * abs(tp) / (dd * dd) > MAX_H_LAMBDA:  # eq. (19) made T_g stiff: split the step
                lam = self.plant.detuning_rate(x0, u, detune_degC)
                x0, x1, x2, x3, x4 = self._substeps((x0, x1, x2, x3, x4), k1, u, detune_degC, lam)
                d = f((x0, x1, x2, x3, x4), u, 0.0, detune_degC)
                hist.push(x1, d[1])
                continue
            tin_half = hist.value(tap_half)
            k2 = f((x0 + h2 * k1[0], x1 + h2 * k1[1], x2 + h2 * k1[2], x3 + h2 * k1[3], x4 + h2 * k1[4]),
                   u, tin_half, detune_degC)
            k3 = f((x0 + h2 * k2[0], x1 + h2 * k2[1], x2 + h2 * k2[2], x3 + h2 * k2[3], x4 + h2 * k2[4]),
                   u, tin_half, detune_degC)
            k4 = f((x0 + h * k3[0], x1 + h * k3[1], x2 + h * k3[2], x3 + h * k3[3], x4 + h * k3[4]),
                   u, hist.value(tap1), detune_degC)
            x0 += h6 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0])
            x1 += h6 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1])
            x2 += h6 * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2])
            x3 += h6 * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3])
            x4 += h6 * (k1[4] + 2.0 * (k2[4] + k3[4]) + k4[4])
            # left derivative of T_1 at the new point (same segment input u), for the history
            d = f((x0, x1, x2, x3, x4), u, 0.0, detune_degC)
            hist.push(x1, d[1])
        if not (np.isfinite(x0) and np.isfinite(x1) and np.isfinite(x4)):
            raise ModelError(f"simulation diverged at t = {self.t_s} s: state {(x0, x1, x2, x3, x4)}")
        self.x = [x0, x1, x2, x3, x4]
        self._steps += n
        self.t_s += n * h

    def _substeps(self, x, k1, u, detune_degC, lam):
        """One grid step as m RK4 sub-steps of h/m with h/m * lam <= MAX_H_LAMBDA.

        The heater inlet at the sub-step times comes from the same Hermite history (the delay
        is at least one grid step, so every look-up lies in the stored past)."""
        f = self.plant.derivatives
        hist = self._history
        h = self.step_s
        d_tot = self.plant.total_delay_s
        m = int(math.ceil(h * lam / MAX_H_LAMBDA))
        hs = h / m
        x = list(x)
        for j in range(m):
            t0 = j * hs
            k_1 = k1 if j == 0 else f(x, u, hist.value(make_tap(d_tot, t0, h)), detune_degC)
            tin_half = hist.value(make_tap(d_tot, t0 + 0.5 * hs, h))
            k_2 = f([a + 0.5 * hs * b for a, b in zip(x, k_1)], u, tin_half, detune_degC)
            k_3 = f([a + 0.5 * hs * b for a, b in zip(x, k_2)], u, tin_half, detune_degC)
            k_4 = f([a + hs * b for a, b in zip(x, k_3)], u, hist.value(make_tap(d_tot, t0 + hs, h)), detune_degC)
            x = [a + hs / 6.0 * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(x, k_1, k_2, k_3, k_4)]
        return tuple(x)

    def run(self, inputs, dt_s: float) -> SimResult:
        """Simulate input series ``inputs`` (N, 6), each row held for ``dt_s``.

        Returns N+1 samples: the outputs at t_0 .. t_N (row k is measured before input row k
        acts; the input column of the last row repeats the last input).
        """
        u_arr = np.asarray(inputs, dtype=float)
        if u_arr.ndim != 2 or u_arr.shape[1] != 6:
            raise ConfigError(f"inputs: expected an (N, 6) array {('T_sp', 'P_for', 'a_h', 'a_v', 'T_cw', 'a_p')}, "
                              f"got shape {u_arr.shape}")
        n = u_arr.shape[0]
        t = self.t_s + dt_s * np.arange(n + 1)
        xs = np.empty((n + 1, 5))
        ys = np.empty((n + 1, 5))
        xs[0] = self.x
        ys[0] = self.outputs(u_arr[0])
        rows = u_arr.tolist()
        for k in range(n):
            self.step(rows[k], dt_s)
            xs[k + 1] = self.x
            ys[k + 1] = self.outputs(rows[k])
        return SimResult(t, xs, ys, np.vstack([u_arr, u_arr[-1:]]))


def simulate(plant: GunPlant, x0, inputs, dt_s: float, *, step_s: float = DEFAULT_STEP_S) -> SimResult:
    """One-call API: simulate from ``x0`` (None = trim point) with inputs (N, 6) held ``dt_s`` each."""
    return Simulator(plant, x0, step_s=step_s).run(inputs, dt_s)
