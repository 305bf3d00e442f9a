"""State and disturbance estimation for the MPC: disturbance-model augmentation + steady-state
Kalman filter on the measured outputs (T_g, T_1, T_2, T_3, T_4).

Offset-free MPC (Pannocchia & Rawlings 2003, Maeder et al. 2009): the discrete model of
:mod:`rfgun_ros.control.discretize` is augmented with constant (random-walk) disturbances d,

    x[k+1] = A x[k] + B u[k] + B_w w[k] + B_d d[k],   d[k+1] = d[k] (+ noise)
    y[k]   = C x[k] + D_w w[k] + C_d d[k] + v[k]

If the number of disturbances equals the number of measured outputs and
``rank [[I - A, -B_d], [C, C_d]] = n + n_d`` (checked: :func:`offset_free_rank`), the
estimator's innovation is zero in any closed-loop steady state, so the predicted T_g equals
the measured T_g and the MPC, driving the prediction to the set point, leaves no offset under
constant disturbances and model mismatch. With ``disturbances = ()`` the filter is the plain
state estimator of the paper's variant (no integral action).

Disturbances (name: unit, where it enters):

* ``T_cw``: K, an unmeasured offset of the cold-water temperature (B_w[:, 0], D_w[:, 0]),
* ``Q_gun``: W, heat into the gun body (RF power error, LLRF model error),
* ``Q_heater``: W, heat into the heater water,
* ``bias_T_g`` .. ``bias_T_4``: K, offset of one sensor reading (C_d = unit row).

The filter is the time-invariant (steady-state) Kalman filter: the gain comes from the
discrete algebraic Riccati equation (``scipy.linalg.solve_discrete_are``) once; each update is
two matrix-vector products. Pure module: no rclpy.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rfgun_ros.control.discretize import DiscreteModel
from rfgun_ros.control.linearize import OUTPUT_NAMES
from rfgun_ros.errors import ConfigError, ModelError

INPUT_DISTURBANCES = {"T_cw": 0, "Q_gun": 1, "Q_heater": 2}
OUTPUT_BIASES = {f"bias_{name}": i for i, name in enumerate(OUTPUT_NAMES)}
DISTURBANCE_NAMES = tuple(INPUT_DISTURBANCES) + tuple(OUTPUT_BIASES)
DISTURBANCE_UNITS = {"T_cw": "K", "Q_gun": "W", "Q_heater": "W", **{k: "K" for k in OUTPUT_BIASES}}


@dataclass(frozen=True)
class AugmentedModel:
    """Model + disturbances: A (na,na), B (na,), B_w (na,3), C (5,na), D_w (5,3); na = n + n_d."""

    A: np.ndarray
    B: np.ndarray
    B_w: np.ndarray
    C: np.ndarray
    D_w: np.ndarray
    n_x: int
    disturbances: tuple[str, ...]

    @property
    def n(self) -> int:
        return self.A.shape[0]


def disturbance_matrices(model: DiscreteModel, names) -> tuple[np.ndarray, np.ndarray]:
    """``(B_d (n, n_d), C_d (5, n_d))`` for the disturbance ``names`` (see module doc)."""
    names = tuple(names)
    bd = np.zeros((model.n, len(names)))
    cd = np.zeros((5, len(names)))
    for j, name in enumerate(names):
        if name in INPUT_DISTURBANCES:
            i = INPUT_DISTURBANCES[name]
            bd[:, j] = model.B_w[:, i]
            cd[:, j] = model.D_w[:, i]
        elif name in OUTPUT_BIASES:
            cd[OUTPUT_BIASES[name], j] = 1.0
        else:
            raise ConfigError(f"mpc.estimator.disturbances: {name!r} is not one of {DISTURBANCE_NAMES}")
    if len(set(names)) != len(names):
        raise ConfigError(f"mpc.estimator.disturbances = {list(names)}: names must be unique")
    return bd, cd


def augment(model: DiscreteModel, names) -> AugmentedModel:
    """Append integrating disturbances ``names`` to ``model``."""
    bd, cd = disturbance_matrices(model, names)
    n, nd = model.n, bd.shape[1]
    a = np.eye(n + nd)
    a[:n, :n] = model.A
    a[:n, n:] = bd
    b = np.concatenate([model.B, np.zeros(nd)])
    bw = np.vstack([model.B_w, np.zeros((nd, 3))])
    c = np.hstack([model.C, cd])
    return AugmentedModel(A=a, B=b, B_w=bw, C=c, D_w=model.D_w.copy(), n_x=n, disturbances=tuple(names))


def offset_free_rank(model: DiscreteModel, names) -> tuple[int, int]:
    """``(rank [[I - A, -B_d], [C, C_d]], n + n_d)``: equal = the augmented pair is detectable
    at z = 1, the condition for offset-free estimation."""
    bd, cd = disturbance_matrices(model, names)
    n = model.n
    m = np.block([[np.eye(n) - model.A, -bd], [model.C, cd]])
    return int(np.linalg.matrix_rank(m, tol=1e-10 * np.linalg.norm(m))), n + bd.shape[1]


class KalmanFilter:
    """Steady-state Kalman filter of an :class:`AugmentedModel` (deviation variables).

    ``q_diag`` (na,): process-noise variances per step (units^2 of each state);
    ``r_diag`` (5,): sensor-noise variances (K^2). Filter form:
    ``x[k|k] = x[k|k-1] + L (y[k] - C x[k|k-1] - D_w w[k])``, ``x[k+1|k] = A x[k|k] + B u[k] + B_w w[k]``.
    """

    def __init__(self, model: AugmentedModel, q_diag, r_diag):
        self.model = model
        q = np.diag(np.asarray(q_diag, float))
        r = np.diag(np.asarray(r_diag, float))
        if q.shape != (model.n, model.n) or r.shape != (5, 5):
            raise ConfigError(f"Kalman covariances: expected {model.n} process and 5 sensor variances, "
                              f"got {q.shape[0]} and {r.shape[0]}")
        # scale to O(1) numbers (states are in K and W): x = S xs
        s = np.sqrt(np.maximum(np.diag(q), 1e-30))
        s = np.where(s > 0, s, 1.0)
        a_s = model.A * (1.0 / s)[:, None] * s[None, :]
        c_s = model.C * s[None, :]
        q_s = q / np.outer(s, s)
        from scipy.linalg import solve_discrete_are   # (here: a PID node imports no scipy)
        try:
            p_s = solve_discrete_are(a_s.T, c_s.T, q_s, r)
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise ModelError(f"Kalman filter: the Riccati equation has no stabilizing solution ({exc}); "
                             "check the disturbance model (rank condition) and the covariances") from None
        p = p_s * np.outer(s, s)
        self.P_prior = p
        self.R = r
        self._partial_gain: dict[tuple[bool, ...], np.ndarray] = {}
        self.L = p @ model.C.T @ np.linalg.inv(model.C @ p @ model.C.T + r)   # (na, 5)
        closed = model.A @ (np.eye(model.n) - self.L @ model.C)
        self.spectral_radius = float(max(abs(np.linalg.eigvals(closed))))
        if not self.spectral_radius < 1.0:
            raise ModelError(f"Kalman filter is not stable: spectral radius {self.spectral_radius:.6f}")
        self.x_prior = np.zeros(model.n)
        self.x_post = np.zeros(model.n)
        self.innovation = np.full(5, np.nan)

    def reset(self, x0=None) -> None:
        self.x_prior = np.zeros(self.model.n) if x0 is None else np.asarray(x0, float).copy()
        self.x_post = self.x_prior.copy()

    def gain_for(self, mask) -> np.ndarray:
        """Kalman gain (na, k) for the sensors present (``mask`` (5,) bool, k of them True):
        ``L_s = P C_s^T (C_s P C_s^T + R_s)^-1`` with the stationary prior covariance P, i.e. the
        optimal update of one step with the missing rows of y dropped. Cached per mask."""
        key = tuple(bool(b) for b in mask)
        if key not in self._partial_gain:
            idx = np.flatnonzero(key)
            c = self.model.C[idx]
            self._partial_gain[key] = self.P_prior @ c.T @ np.linalg.inv(
                c @ self.P_prior @ c.T + self.R[np.ix_(idx, idx)])
        return self._partial_gain[key]

    def correct(self, y, w) -> np.ndarray:
        """Measurement update with ``y`` (5,) K deviations; returns x[k|k].

        Missing sensors (non-finite entries of ``y``) are left out of the update (gain of the
        remaining ones, :meth:`gain_for`); with none left the prediction is kept: the filter
        predicts through a sensor gap."""
        m = self.model
        y = np.asarray(y, float)
        ok = np.isfinite(y)
        self.innovation = y - m.C @ self.x_prior - m.D_w @ w     # (5,) K, NaN where missing
        if ok.all():
            self.x_post = self.x_prior + self.L @ self.innovation
        elif ok.any():
            self.x_post = self.x_prior + self.gain_for(ok) @ self.innovation[ok]
        else:
            self.x_post = self.x_prior.copy()
        return self.x_post

    @property
    def innovation_covariance(self) -> np.ndarray:
        """(5, 5) K^2: the stationary innovation covariance ``C P C^T + R`` of a correct model."""
        c = self.model.C
        return c @ self.P_prior @ c.T + self.R

    def predict(self, u: float, w) -> np.ndarray:
        """Time update with the applied input deviation ``u`` and known exogenous ``w`` (3,)."""
        m = self.model
        self.x_prior = m.A @ self.x_post + m.B * u + m.B_w @ w
        return self.x_prior
