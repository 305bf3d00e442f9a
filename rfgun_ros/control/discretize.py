"""Zero-order-hold discretization of the controller model, optionally with the transport delays
as shift-register states (NOTES.md erratum 7).

``discretize(lin, Ts, delays=False)``: the paper's model (eqs. (43), (44)) with the delays
dropped, sampled with a zero-order hold on u and w (exact for piecewise-constant inputs):

    x[k+1] = A x[k] + B u[k] + B_w w[k],   y[k] = C x[k] + D_w w[k]

computed from one matrix exponential of the block matrix ``[[A, B, B_w], [0, 0, 0]] * Ts``
(Van Loan), identical to ``scipy.signal.cont2discrete(..., method='zoh')``.

``delays=True`` appends ``N = round((T_d21 + T_d32) / Ts)`` registers ``s_j[k] = T_1[k - j]``
(j = 1..N; deviations in K). The heater inlet over ``[t_k, t_k+1)`` is ``T_1(t - T_d21 - T_d32)``,
i.e. T_1 over ``[t_k-N, t_k-N+1)``, taken as the trapezoid ``(s_N + s_N-1) / 2`` of the
register samples (the delay itself is exact in whole samples; only the curvature of T_1
within one sample is neglected, O(Ts^2 d^2T_1/dt^2)). The sensor
``T_2[k] = T_1(t_k - T_d21) = s_N21[k]`` is exact at the sample instants (eq. (20)).
A delay that is not a whole number of samples is rounded (logged).

Pure module: no rclpy.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from rfgun_ros.control.linearize import I_T1, OUTPUT_NAMES, STATE_NAMES, Y_T2, LinearModel
from rfgun_ros.errors import ConfigError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DiscreteModel:
    """Discrete deviation model (n states): A (n,n), B (n,), B_w (n,3), C (5,n), D_w (5,3).

    States: the 6 of eq. (41) then ``n_delay`` registers ``T_1[k-1] .. T_1[k-n_delay]`` (K).
    Outputs: T_g, T_1, T_2, T_3, T_4 (K). ``Ts`` in s. ``lin`` is the continuous model it came from.
    """

    A: np.ndarray
    B: np.ndarray
    B_w: np.ndarray
    C: np.ndarray
    D_w: np.ndarray
    Ts: float
    n_delay: int
    n_delay_21: int
    lin: LinearModel

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def state_names(self) -> tuple[str, ...]:
        return STATE_NAMES + tuple(f"T_1[k-{j}]" for j in range(1, self.n_delay + 1))

    @property
    def output_names(self) -> tuple[str, ...]:
        return OUTPUT_NAMES

    def dc_gain(self) -> np.ndarray:
        """Static gain of all outputs to [u, w...]: (5, 4), K per unit valve / per K / per W."""
        n = self.n
        m = np.linalg.solve(np.eye(n) - self.A, np.column_stack([self.B, self.B_w]))
        g = self.C @ m
        g[:, 1:] += self.D_w
        return g


def zoh(a: np.ndarray, b: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH sampling: ``(exp(A Ts), int_0^Ts exp(A s) ds B)`` via one block exponential."""
    if not (np.isfinite(ts) and ts > 0):
        raise ConfigError(f"mpc.sample_time_s = {ts!r}: expected a positive sample time in s")
    n, m = a.shape[0], b.shape[1]
    blk = np.zeros((n + m, n + m))
    blk[:n, :n] = a
    blk[:n, n:] = b
    from scipy.linalg import expm   # (here: a PID node imports no scipy)
    e = expm(blk * ts)
    return e[:n, :n], e[:n, n:]


def discretize(lin: LinearModel, ts: float, *, delays: bool = False) -> DiscreteModel:
    """Sample ``lin`` at ``ts`` seconds (ZOH); ``delays`` adds the shift registers (see module doc)."""
    p = lin.params
    if not delays:
        ad, bd = zoh(lin.a_delay_free(), np.column_stack([lin.B, lin.B_w]), ts)
        return DiscreteModel(A=ad, B=bd[:, 0].copy(), B_w=bd[:, 1:].copy(), C=lin.C.copy(), D_w=lin.D_w.copy(),
                             Ts=float(ts), n_delay=0, n_delay_21=0, lin=lin)
    d_tot = p.delay_21_s + p.delay_32_s
    n_d = int(round(d_tot / ts))
    n_21 = int(round(p.delay_21_s / ts))
    for name, d, nn in (("T_d21 + T_d32", d_tot, n_d), ("T_d21", p.delay_21_s, n_21)):
        if abs(nn * ts - d) > 1e-9 * max(1.0, d):
            log.warning("delay %s = %.3f s is not a whole number of samples of %.3f s: using %d samples (%.3f s)",
                        name, d, ts, nn, nn * ts)
    if n_d == 0:  # delays shorter than half a sample: the delay-free model
        return discretize(lin, ts, delays=False)
    ad6, bd6 = zoh(lin.A, np.column_stack([lin.B, lin.B_w, lin.B_in]), ts)
    n = 6 + n_d
    A = np.zeros((n, n))
    A[:6, :6] = ad6
    b_in = bd6[:, 4]
    # heater inlet over the sample: trapezoid of T_1[k-N] and T_1[k-N+1]
    col_n = 6 + n_d - 1                    # s_N
    col_n1 = I_T1 if n_d == 1 else 6 + n_d - 2   # s_{N-1} (s_0 = the state T_1)
    A[:6, col_n] += 0.5 * b_in
    A[:6, col_n1] += 0.5 * b_in
    # registers: s_1[k+1] = T_1[k], s_j[k+1] = s_{j-1}[k]
    A[6, I_T1] = 1.0
    for j in range(1, n_d):
        A[6 + j, 6 + j - 1] = 1.0
    B = np.zeros(n)
    B[:6] = bd6[:, 0]
    B_w = np.zeros((n, 3))
    B_w[:6] = bd6[:, 1:4]
    C = np.zeros((5, n))
    C[:, :6] = lin.C
    if n_21 > 0:  # T_2 = T_1(t - T_d21), eq. (20)
        C[Y_T2, I_T1] = 0.0
        C[Y_T2, 6 + min(n_21, n_d) - 1] = 1.0
    return DiscreteModel(A=A, B=B, B_w=B_w, C=C, D_w=lin.D_w.copy(), Ts=float(ts), n_delay=n_d,
                         n_delay_21=n_21, lin=lin)


def with_input_delay(model: DiscreteModel, delay_s: float) -> DiscreteModel:
    """``model`` with the valve acting ``delay_s`` (0 < delay_s <= Ts) after the sample instant.

    Sampled timing (msg_conventions.md, "Timing modes"): the controller measures at t_k, commands
    at t_k + delay_s, and the plant applies the command from its stamp on (zero-order hold), so
    over [t_k, t_k+1) the valve is u[k-1] until t_k + delay_s and u[k] after it. With
    ``Gamma(tau) = int_0^tau exp(A s) ds B`` (Astrom & Wittenmark, *Computer-Controlled Systems*,
    Sec. 2.3, fractional delay):

        x[k+1] = A x[k] + B1 u[k-1] + B0 u[k],   B0 = Gamma(Ts - delay),  B1 = B - B0

    and ``u[k-1]`` becomes one more state (the last state; the command applied so far, deviation
    like u): ``[x; u_-][k+1] = [[A, B1], [0, 0]] [x; u_-][k] + [B0; 1] u[k]``. ``delay_s = Ts``
    gives B0 = 0: one whole period of input delay. Exact for piecewise-constant inputs like
    :func:`discretize`; B0 is computed from the continuous model of ``model.lin`` with the same
    delay treatment (the heater-inlet registers do not depend on u).
    """
    ts = model.Ts
    if not (np.isfinite(delay_s) and 0.0 < delay_s <= ts * (1 + 1e-12)):
        raise ConfigError(f"input delay {delay_s!r} s: expected 0 < delay <= the sample time {ts} s")
    lin = model.lin
    a_c = lin.A if model.n_delay else lin.a_delay_free()
    rest = ts - min(delay_s, ts)
    b0 = np.zeros(model.n)
    if rest > 0:
        b0[:6] = zoh(a_c, lin.B.reshape(-1, 1), rest)[1][:, 0]
    b1 = model.B - b0
    n = model.n + 1
    A = np.zeros((n, n))
    A[:-1, :-1] = model.A
    A[:-1, -1] = b1
    B = np.concatenate([b0, [1.0]])
    B_w = np.vstack([model.B_w, np.zeros((1, 3))])
    C = np.hstack([model.C, np.zeros((5, 1))])
    return DelayedDiscreteModel(A=A, B=B, B_w=B_w, C=C, D_w=model.D_w.copy(), Ts=ts, n_delay=model.n_delay,
                                n_delay_21=model.n_delay_21, lin=lin, input_delay_s=float(delay_s))


@dataclass(frozen=True)
class DelayedDiscreteModel(DiscreteModel):
    """A :class:`DiscreteModel` with the input-delay state ``u[k-1]`` appended (:func:`with_input_delay`)."""

    input_delay_s: float = 0.0

    @property
    def state_names(self) -> tuple[str, ...]:
        return super().state_names + ("alpha_v[k-1]",)
