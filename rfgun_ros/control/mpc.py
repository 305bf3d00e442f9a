"""Linear MPC of the gun temperature, eqs. (45)-(49), solved as a condensed QP with OSQP.

Cost (eq. (45) with Q(i) = diag(q, 0, ..., 0), eq. (48), and R(i) = r, eq. (49)):

    J = sum_{i=1}^{Hp} q (T_g(k+i) - T_g,SP)^2 + sum_{j=0}^{Hu-1} r (Delta alpha_v(k+j))^2

subject to ``valve_min <= alpha_v(k+j) <= valve_max`` (eq. (46)) and optionally
``|Delta alpha_v| <= max_move_per_step``; alpha_v is held after ``Hu`` moves. The first move is
``Delta alpha_v(k) = alpha_v(k) - alpha_v(k-1)`` against the valve applied last (Maciejowski
2002, Sec. 3.1; the paper counts the moves from i = 1). Only the first move is applied
(receding horizon).

Scaling (so that OSQP's tolerances mean something): the decision variables are the moves
``z_j`` in 0.001 of full stroke (permille) and the predicted T_g is in mK, so ``q`` is per mK^2
and ``r`` per permille^2. Condensed QP (n_z = Hu):

    min 1/2 z' P z + g' z,   P = 2 (q Theta' Theta + r I),   g = 2 q Theta' (f - ref)
    s.t. 1000 (valve_min - u_prev) <= L z <= 1000 (valve_max - u_prev)    (L lower-triangular ones)

``Theta`` (Hp, Hu) holds the step-response coefficients of the model, ``f`` (Hp,) the free
response from the estimated state (mK). P and the constraint matrix are built once; each step
updates only the vectors ``g, l, u`` and OSQP warm-starts from the previous solution.

Variants (config ``variant``): ``paper`` (no disturbance model: no integral action; the cold
water is held at the operating point, eq. (37)), ``offset_free`` (disturbance states + Kalman
filter, :mod:`rfgun_ros.control.observer`) and ``offset_free_ff`` (plus the measured T_cw as a
known input over the horizon). A failed solve never raises: the controller holds the valve
applied last (clipped to the bounds) and reports the status in :attr:`MpcController.last_info`.

Pure module: no rclpy.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np
import osqp
import scipy.sparse as sp

from rfgun_ros.control.config import MpcConfig
from rfgun_ros.errors import ConfigError
from rfgun_ros.control.discretize import DiscreteModel, discretize, with_input_delay
from rfgun_ros.control.linearize import I_LLRF, I_TG, I_VF, linearize
from rfgun_ros.control.observer import DISTURBANCE_UNITS, AugmentedModel, KalmanFilter, augment
from rfgun_ros.control.power_filter import CavityPowerFilter
from rfgun_ros.control.residual import InnovationMonitor
from rfgun_ros.model.parameters import PlantParams
from rfgun_ros.model.trim import OperatingPoint

log = logging.getLogger(__name__)

MK = 1e3        # K -> mK
PERMILLE = 1e3  # valve fraction -> 0.001 of stroke
OUTPUTS = ("t_g", "t_1", "t_2", "t_3", "t_4")   # the measured outputs, in the order of y
OK_STATUSES = (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE)


def prediction_matrices(A: np.ndarray, B: np.ndarray, B_w: np.ndarray, cz: np.ndarray, hp: int, hu: int):
    """Condensed prediction of ``y_i = cz x(k+i)``, i = 1..Hp, for moves held after Hu.

    Returns ``Phi (Hp, n)`` (free response to x(k)), ``S (Hp,)`` (response to the held input
    u(k-1)), ``Gw (Hp, nw)`` (to a known input held over the horizon) and ``Theta (Hp, Hu)``
    (to the moves): ``y = Phi x + S u_prev + Gw w + Theta du`` (all in model units).
    """
    n = A.shape[0]
    phi = np.empty((hp, n))
    markov = np.empty(hp)
    markov_w = np.empty((hp, B_w.shape[1]))
    row = np.asarray(cz, float)
    for i in range(hp):
        markov[i] = row @ B          # cz A^i B
        markov_w[i] = row @ B_w
        row = row @ A
        phi[i] = row                 # cz A^(i+1)
    step = np.cumsum(markov)         # step[m] = sum_{j<=m} cz A^j B: y_(m+1) for a unit step at k
    s = step.copy()
    gw = np.cumsum(markov_w, axis=0)
    theta = np.zeros((hp, hu))
    for j in range(hu):
        theta[j:, j] = step[: hp - j]
    return phi, s, gw, theta


OSQP_NO_TIME_LIMIT_S = 1e10      # OSQP's default time_limit: no limit


@dataclass
class CondensedQp:
    """The condensed MPC QP of one model, set up once in OSQP (see module doc for the units)."""

    A: np.ndarray
    B: np.ndarray
    B_w: np.ndarray
    cz: np.ndarray
    hp: int
    hu: int
    q: float
    r: float
    u_min_dev: float                 # valve_min - u_op
    u_max_dev: float
    du_max: float | None = None
    settings: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        phi, s, gw, theta = prediction_matrices(self.A, self.B, self.B_w, self.cz, self.hp, self.hu)
        self.phi, self.s, self.gw, self.theta = phi, s, gw, theta
        q, r = self.q, self.r
        self.P = 2.0 * (q * theta.T @ theta + r * np.eye(self.hu))
        tq = 2.0 * q * theta.T
        self.Gx = tq @ phi * MK          # (Hu, n): gradient per state (model units)
        self.gu = tq @ s * MK            # per unit of u_prev deviation
        self.Gw = tq @ gw * MK
        self.gref = tq.sum(axis=1)       # per mK of reference
        rows = [np.tril(np.ones((self.hu, self.hu)))]
        if self.du_max is not None:
            rows.append(np.eye(self.hu))
        self.Ac = np.vstack(rows)
        self.m = self.Ac.shape[0]
        self.solver = osqp.OSQP()
        self._l = np.zeros(self.m)
        self._u = np.zeros(self.m)
        if self.du_max is not None:
            self._l[self.hu:] = -self.du_max * PERMILLE
            self._u[self.hu:] = self.du_max * PERMILLE
        opts = dict(verbose=False, warm_starting=True, eps_abs=1e-6, eps_rel=1e-6, polishing=False, max_iter=4000)
        opts.update(self.settings)
        self.solver.setup(sp.csc_matrix(np.triu(self.P)), np.zeros(self.hu), sp.csc_matrix(self.Ac),
                          self._l.copy(), np.maximum(self._u, 1.0), **opts)

    def vectors(self, x, u_prev_dev: float, w, ref_mK: float):
        """``(g, l, u)`` of the QP at state ``x`` (n,), last input (deviation), known input ``w``."""
        g = self.Gx @ x + self.gu * u_prev_dev + self.Gw @ w - self.gref * ref_mK
        lo = self._l.copy()
        hi = self._u.copy()
        lo[: self.hu] = (self.u_min_dev - u_prev_dev) * PERMILLE
        hi[: self.hu] = (self.u_max_dev - u_prev_dev) * PERMILLE
        return g, lo, hi

    def solve(self, x, u_prev_dev: float, w, ref_mK: float):
        """Update the vectors and solve; returns the OSQP result (``.x`` moves in permille)."""
        g, lo, hi = self.vectors(x, u_prev_dev, w, ref_mK)
        self.solver.update(q=g, l=lo, u=hi)
        return self.solver.solve(raise_error=False)

    def predicted(self, x, u_prev_dev: float, w, z) -> np.ndarray:
        """Predicted controlled output y(k+1..k+Hp) in model units (K) for moves ``z`` (permille)."""
        return self.phi @ x + self.s * u_prev_dev + self.gw @ w + self.theta @ (np.asarray(z) / PERMILLE)

    def unconstrained_gain(self) -> np.ndarray:
        """First row of ``-P^-1 [Gx, gu, Gw, -gref]``: the closed-form unconstrained MPC law
        ``z_0 = -K [x; u_prev; w; ref]`` (permille per model unit)."""
        k = np.linalg.solve(self.P, np.column_stack([self.Gx, self.gu, self.Gw, -self.gref]))
        return k[0]


@dataclass
class MpcInfo:
    """Diagnostics of the last :meth:`MpcController.update` (for the node's diagnostics topic)."""

    t_s: float = float("nan")
    status: str = "not_run"
    ok: bool = False
    failures: int = 0                 # failed solves since reset
    solve_time_s: float = 0.0         # OSQP's own info.solve_time (+ polish time)
    run_time_s: float = 0.0           # OSQP's info.run_time
    step_time_s: float = 0.0          # whole update (estimator + QP), wall clock
    iterations: int = 0
    valve: float = float("nan")
    saturated: bool = False           # first move at a valve bound
    disturbances: dict = field(default_factory=dict)   # name -> estimate (unit of DISTURBANCE_UNITS)
    predicted_t_g_degC: np.ndarray | None = None       # (Hp,) predicted T_g at k+1..k+Hp
    fallback: str = ""                # after a failed solve: "shifted_plan" or "hold" ("" = solved)
    cavity_power_W: float = float("nan")   # the cavity power fed forward (last valid one), W
    residual_nis: float = float("nan")     # windowed mean normalized innovation squared (1 = as modelled)
    residual_alarm: bool = False           # the plant does not respond as the model predicts


class MpcController:
    """MPC with estimator implementing the controller protocol of rfgun_ros.loop.

    ``config``: the resolved :class:`MpcConfig`; ``params``: the controller's *model*
    parameters (a PlantParams; the plant may differ); ``op``: linearization point (default: the
    trim point of ``params``). Nothing ROS.
    """

    def __init__(self, config: MpcConfig, params: PlantParams, *, op: OperatingPoint | None = None,
                 time_limit_s: float = 0.0, input_delay_s: float | None = None):
        """``time_limit_s`` > 0: OSQP's run-time limit per solve (s); a solve that reaches it counts
        as failed (the shifted previous plan is used, then a hold).

        ``input_delay_s``: None = lockstep (the measurement of t_k answered by the command applied
        over [t_k, t_k+1)); a number = sampled timing: the command computed from the measurement
        of t_k is applied from t_k + input_delay_s on (the sample phase of the controller's timer;
        the plant's zero-order hold from the command's stamp), modelled exactly by
        :func:`rfgun_ros.control.discretize.with_input_delay` when > 0 (one more state: the
        command applied so far); readings that arrive after the sample are taken by
        :meth:`refilter`. :attr:`fresh` names the outputs measured at the measurement's own time."""
        self.config = config
        self.params = params
        lin = linearize(params, op, llrf=config.model_llrf)
        self.op = lin.op
        self.model: DiscreteModel = discretize(lin, config.sample_time_s, delays=config.model_delays)
        self.sampled = input_delay_s is not None
        self.input_delay_s = float(input_delay_s or 0.0)
        if self.input_delay_s > 0:
            self.model = with_input_delay(self.model, self.input_delay_s)
        #: sampled timing: the outputs ("t_g", "t_1", ...) whose reading carries the measurement's
        #: own stamp; any other is a held reading the Kalman filter must not take for a new one
        #: (missing in the update). None = all (lockstep).
        self.fresh: frozenset[str] | None = None
        dist = config.disturbances
        self.aug: AugmentedModel = augment(self.model, dist)
        n = self.model.n
        qd = np.full(self.aug.n, config.state_noise_K ** 2)
        qd[I_LLRF] = (abs(params.llrf_fit_gain_W * params.detuning_coeff_per_K) * config.state_noise_K) ** 2
        qd[I_VF] = (config.state_noise_K * 0.01) ** 2
        qd[6:n] = (config.state_noise_K * 1e-3) ** 2          # registers are exact copies of T_1
        for j, name in enumerate(dist):
            qd[n + j] = config.disturbance_noise[name] ** 2
        self.kf = KalmanFilter(self.aug, qd, np.full(5, config.sensor_noise_K ** 2))
        #: the feed-forward cavity power's filter (None: the reading as it is)
        self.power_filter = (CavityPowerFilter(config.cavity_power_walk_W, config.cavity_power_noise_window_samples)
                             if config.feedforward_cavity_power and config.cavity_power_walk_W is not None else None)
        self.monitor = InnovationMonitor(self.kf.innovation_covariance, config.residual_window_samples,
                                         config.residual_nis_threshold)
        cz = np.zeros(self.aug.n)
        cz[I_TG] = 1.0                                          # Q(i) = diag(q, 0, ...), eq. (48)
        self.u_op = float(self.op.valve)
        self.y_op = np.array(self.op.outputs)
        self.t_cw_op = float(self.op.inputs[4])
        self.t_sp_op = float(self.op.inputs[0])
        self.p_cav_op = float(self.op.inputs[1])      # trim: tuned, cavity power = P_for,0
        self.qp = CondensedQp(
            self.aug.A, self.aug.B, self.aug.B_w, cz, config.prediction_horizon, config.control_horizon,
            config.q_per_mK2, config.r_per_permille2, config.valve_min - self.u_op, config.valve_max - self.u_op,
            config.max_move_per_step,
            settings=dict(eps_abs=config.eps_abs, eps_rel=config.eps_rel, max_iter=config.max_iter,
                          polishing=config.polishing, **({"time_limit": float(time_limit_s)} if time_limit_s > 0 else {})))
        self.last_info = MpcInfo()
        #: the disturbance estimates (aug.disturbances order, units of DISTURBANCE_UNITS) of the
        #: last step this controller acted on; None before its first. Kept over :meth:`reset`: a
        #: hand-over from the recovery planner starts from them (:func:`rfgun_ros.planning.planner.
        #: mpc_state_from_estimate`) -- sensor offsets, the cold-water and the gun-heat errors
        #: (e.g. of the LLRF's power calibration) outlast an RF trip
        self.operating_disturbances: np.ndarray | None = None
        self.reset(self.u_op)

    def set_time_limit(self, time_limit_s: float) -> None:
        """OSQP's run-time limit per solve from now on (s; <= 0: none). A solve that reaches it
        counts as failed (the shifted plan, then a hold)."""
        self.qp.solver.update_settings(time_limit=float(time_limit_s) if time_limit_s > 0 else OSQP_NO_TIME_LIMIT_S)

    # ---- protocol -----------------------------------------------------------------------------
    def reset(self, valve: float) -> None:
        """Bumpless start from the applied ``valve``; the estimator starts at the operating point
        and is converged on the first measurement (see :meth:`update`)."""
        self.kf.reset()
        self.monitor.reset()
        self._u = min(max(float(valve), self.config.valve_min), self.config.valve_max)
        self._first = True
        self._avg: list[tuple[np.ndarray, np.ndarray]] = []   # start-up samples (y, w)
        self._p_cav = math.nan                 # last valid cavity power received (W; filtered if configured)
        if self.power_filter is not None:
            self.power_filter.reset()
        self._t_next = -math.inf
        self._failures = 0
        self._plan: np.ndarray | None = None   # moves (permille) of the last solved plan
        self._plan_i = 0                       # index of the move applied last
        self._track_w: np.ndarray | None = None   # tracking: w of the last tracked tick (not predicted yet)
        self._ck: tuple | None = None          # sampled: (t_s, prior, w, u_prev, command) of the last update
        self.last_info = MpcInfo(valve=self._u)

    def track(self, m) -> None:
        """While another commander is active (the supervisor's BACKUP / MANUAL / HOLD): run only
        the estimator on the measurements, with the valve the plant applied (the readback of t_k is
        the valve over [t_k-1, t_k)), so that :meth:`update` after :meth:`resume` starts from an
        estimate of the plant as it is -- a bumpless transfer for an observer-based controller (a
        :meth:`reset` mid-run starts the estimator at the trim point: +16 mK after a cold-water
        step, measured). No QP is solved."""
        cfg = self.config
        if m.t_s < self._t_next - 1e-9:
            return
        self._t_next = m.t_s + cfg.sample_time_s
        u_prev = m.valve_applied if math.isfinite(m.valve_applied) else self._u
        u_prev = min(max(u_prev, cfg.valve_min), cfg.valve_max)
        y = np.array([m.t_g, m.t_1, m.t_2, m.t_3, m.t_4]) - self.y_op
        w = self._exo(m)
        self._u = u_prev
        if self._first:
            self._avg.append((y, w))
            if len(self._avg) <= cfg.startup_average_samples:
                return
            with np.errstate(invalid="ignore"):
                ys = np.array([a for a, _ in self._avg])
                y0 = np.array([np.nanmean(c) if np.isfinite(c).any() else np.nan for c in ys.T])
            self._converge(y0, u_prev - self.u_op, np.mean([b for _, b in self._avg], axis=0))
            self._avg = []
            self._first = False
        elif self._track_w is not None:
            self.kf.predict(u_prev - self.u_op, self._track_w)   # the interval that just ended
        self.kf.correct(y, w)
        self.monitor.update(self.kf.innovation)
        self._track_w = w

    def resume(self, valve: float) -> None:
        """Take over from another commander at the applied ``valve``: keeps the tracked estimate
        (see :meth:`track`); without tracking the same as :meth:`reset`."""
        if self._first:
            self.reset(valve)
            return
        self._u = min(max(float(valve), self.config.valve_min), self.config.valve_max)
        self._failures = 0
        self._plan, self._plan_i = None, 0
        # the residual window restarts: it judges the model under this controller's own moves
        # (under the PID's noise-driven valve moves the mean NIS is 10-300, see track)
        self.monitor.reset()
        self._t_next = -math.inf
        self._ck = None
        self.last_info = MpcInfo(valve=self._u)

    def start_from_state(self, valve: float, x_dev) -> None:
        """Bumpless hand-over from another controller (the recovery planner): reset with the applied
        ``valve`` and start the estimator at ``x_dev`` (the augmented state as deviations from the
        operating point, shape (aug.n,)) instead of the start-up averaging, so the first move is
        planned from the state the other controller handed over."""
        self.reset(valve)
        x = np.asarray(x_dev, float)
        if x.shape != (self.aug.n,) or not np.all(np.isfinite(x)):
            raise ConfigError(f"start_from_state x_dev: expected {self.aug.n} finite values (augmented state, "
                              f"deviations in the units of the model states), got shape {x.shape}")
        self.kf.reset(x)
        self._first = False

    def _exo(self, m) -> np.ndarray:
        w = np.zeros(3)
        if self.config.feedforward_cold_water and math.isfinite(m.t_cw):
            w[0] = m.t_cw - self.t_cw_op
        if math.isfinite(m.p_cav_W):           # a tick without the LLRF's answer keeps the last one
            self._p_cav = m.p_cav_W if self.power_filter is None else self.power_filter.update(m.p_cav_W)
        if self.config.feedforward_cavity_power and math.isfinite(self._p_cav):
            # eqs. (7), (19): the gun dissipates (R_L/R_sh) of the power the cavity takes; held
            # over the horizon (the LLRF's amplitude loop holds it until its set point changes)
            w[1] = self.params.coupling_ratio * (self._p_cav - self.p_cav_op)
        return w

    def update(self, m) -> float:
        """One control step from a :class:`rfgun_ros.loop.Measurement`; returns alpha_v in [0, 1]."""
        t0 = time.perf_counter()
        cfg = self.config
        if m.t_s < self._t_next - 1e-9:   # controller slower than the loop: hold between samples
            return self._u
        self._t_next = m.t_s + cfg.sample_time_s
        u_prev = m.valve_applied if math.isfinite(m.valve_applied) else self._u
        u_prev = min(max(u_prev, cfg.valve_min), cfg.valve_max)
        y = np.array([m.t_g, m.t_1, m.t_2, m.t_3, m.t_4]) - self.y_op
        if self.fresh is not None:
            y = np.where([n in self.fresh for n in OUTPUTS], y, np.nan)
        if self._track_w is not None:       # resumed after tracking: the interval that just ended
            self.kf.predict(u_prev - self.u_op, self._track_w)
            self._track_w = None
        w = self._exo(m)
        if self._first:
            # start-up: hold the applied valve for startup_average_samples while the sensors are
            # averaged, then converge the estimator on the mean (a single noisy reading would be
            # taken for a real offset by the slow disturbance states and corrected for minutes)
            self._avg.append((y, w))
            if len(self._avg) <= cfg.startup_average_samples:
                self._u = u_prev
                self.last_info = MpcInfo(t_s=m.t_s, status="startup_average", ok=True, valve=u_prev,
                                         step_time_s=time.perf_counter() - t0)
                return u_prev
            with np.errstate(invalid="ignore"):
                ys = np.array([a for a, _ in self._avg])
                y0 = np.array([np.nanmean(c) if np.isfinite(c).any() else np.nan for c in ys.T])
            w0 = np.mean([b for _, b in self._avg], axis=0)
            self._converge(y0, u_prev - self.u_op, w0)
            self._avg = []
            self._first = False
        if self.sampled:
            # kept for :meth:`refilter` (the readings of this period that come after the sample)
            self._ck = (m.t_s, self.kf.x_prior.copy(), w.copy(), u_prev)
        x = self.kf.correct(y, w)
        self.operating_disturbances = x[self.model.n:].copy()
        if self.input_delay_s:
            x[self.model.n - 1] = u_prev - self.u_op   # the input-delay state: the valve applied so far (known)
        if not self.sampled:
            self.monitor.update(self.kf.innovation)     # (sampled: in refilter, with every reading)
        ref_mK = (m.setpoint - self.t_sp_op) * MK if math.isfinite(m.setpoint) else 0.0
        info = MpcInfo(t_s=m.t_s, failures=self._failures)
        u_dev = u_prev - self.u_op
        res = self.qp.solve(x, u_dev, w, ref_mK)
        status = res.info.status_val
        z = res.x
        if status in OK_STATUSES and z is not None and np.all(np.isfinite(z)):
            u = u_prev + z[0] / PERMILLE
            u = min(max(u, cfg.valve_min), cfg.valve_max)
            info.ok = True
            info.predicted_t_g_degC = self.y_op[0] + self.qp.predicted(x, u_dev, w, z)
            self._plan, self._plan_i = np.array(z, float), 0
        else:
            # failed or timed out: the next move of the last solved plan (shifted by one sample),
            # once the plan is used up the valve applied last is held
            self._failures += 1
            info.failures = self._failures
            if self._plan is not None and self._plan_i + 1 < len(self._plan):
                self._plan_i += 1
                u = min(max(u_prev + self._plan[self._plan_i] / PERMILLE, cfg.valve_min), cfg.valve_max)
                info.fallback = "shifted_plan"
            else:
                u = u_prev
                info.fallback = "hold"
            log.warning("MPC solve failed at t = %.1f s (status %s): %s, alpha_v = %.4f",
                        m.t_s, res.info.status, info.fallback, u)
        self.kf.predict(u - self.u_op, w)
        if self.sampled:
            self._ck = self._ck + (u,)
        self._u = u
        tol = 1e-6
        info.status = str(res.info.status)
        info.solve_time_s = float(res.info.solve_time + res.info.polish_time)
        info.run_time_s = float(res.info.run_time)
        info.iterations = int(res.info.iter)
        info.valve = u
        info.saturated = u <= cfg.valve_min + tol or u >= cfg.valve_max - tol
        n = self.model.n
        info.disturbances = {name: float(x[n + j]) for j, name in enumerate(self.aug.disturbances)}
        info.cavity_power_W = self._p_cav
        info.residual_nis, info.residual_alarm = self.monitor.mean, self.monitor.alarm
        info.step_time_s = time.perf_counter() - t0
        self.last_info = info
        return u

    def refilter(self, m, fresh: frozenset[str] | None = None) -> bool:
        """Sampled timing: the measurement ``m`` of the *previous* update's time, now with the
        readings that arrived after that sample (sensor jitter longer than the sample phase). The
        filter step of that period is re-run from its prior with all of them (the measurement of
        time t belongs to the state at t), then predicted with the command of that update, so the
        next :meth:`update` corrects a prior that has used every reading once. ``fresh``: as
        :attr:`fresh`, for ``m``. Returns False (nothing done) if
        ``m`` is not of the previous update's time or the filter has not started."""
        ck = getattr(self, "_ck", None)
        if not self.sampled or ck is None or len(ck) < 5 or abs(ck[0] - m.t_s) > 1e-6:
            return False
        t_s, x_prior, w, u_prev, u = ck
        y = np.array([m.t_g, m.t_1, m.t_2, m.t_3, m.t_4]) - self.y_op
        if fresh is not None:
            y = np.where([n in fresh for n in OUTPUTS], y, np.nan)
        self.kf.x_prior = x_prior.copy()
        x = self.kf.correct(y, w)
        self.operating_disturbances = x[self.model.n:].copy()
        if self.input_delay_s:
            x[self.model.n - 1] = u_prev - self.u_op
        self.monitor.update(self.kf.innovation)      # the complete innovation of that period
        self.kf.predict(u - self.u_op, w)
        self._ck = None
        return True

    def revise(self, m) -> float | None:
        """Sampled timing: the measurement ``m`` of the last update's time with readings that have
        arrived since its sample (a second sample in the same period, ``resample_phase_s``): the
        update is redone from the same prior with them (:attr:`fresh` as for :meth:`update`) and
        the revised command returned (the plant applies it from its own stamp). None (nothing
        done) if ``m`` is not of the last update's time."""
        ck = self._ck
        if not self.sampled or ck is None or len(ck) < 5 or abs(ck[0] - m.t_s) > 1e-6:
            return None
        self.kf.x_prior = ck[1].copy()
        self._ck = None
        self._t_next = -math.inf
        return self.update(m)

    def _converge(self, y, u_dev: float, w, steps: int = 2000) -> None:
        """Start-up: run the filter on the first measurement held constant with the valve held,
        so that the estimate starts near the steady state the sensors show (no start transient)."""
        for _ in range(steps):
            self.kf.correct(y, w)
            self.kf.predict(u_dev, w)

    # ---- export ---------------------------------------------------------------------------
    def export_arrays(self) -> dict[str, np.ndarray]:
        """The controller's discrete model and tuning as arrays (for ``rfgun export-model``)."""
        c = self.config
        return {
            "A": self.model.A, "B": self.model.B, "B_w": self.model.B_w, "C": self.model.C, "D_w": self.model.D_w,
            "A_aug": self.aug.A, "B_aug": self.aug.B, "C_aug": self.aug.C, "kalman_gain": self.kf.L,
            "x_op": self.model.lin.x_op, "u_op": np.array(self.u_op), "y_op": self.y_op,
            "w_op": np.array([self.t_cw_op, 0.0, 0.0]),
            "u_bounds": np.array([c.valve_min, c.valve_max]),
            "du_max": np.array(np.nan if c.max_move_per_step is None else c.max_move_per_step),
            "Hp": np.array(c.prediction_horizon), "Hu": np.array(c.control_horizon),
            "q_per_mK2": np.array(c.q_per_mK2), "r_per_permille2": np.array(c.r_per_permille2),
            "Ts_s": np.array(c.sample_time_s), "variant": np.array(c.variant),
            "state_names": np.array(self.model.state_names), "output_names": np.array(self.model.output_names),
            "disturbance_names": np.array(self.aug.disturbances, dtype=str),
            "disturbance_units": np.array([DISTURBANCE_UNITS[d] for d in self.aug.disturbances], dtype=str),
            "model_llrf": np.array(c.model_llrf),
            # measured-disturbance feedforward: w = [T_cw - T_cw,op (K), (R_L/R_sh)(P_cav - P_cav,op) (W), 0]
            "feedforward_cold_water": np.array(c.feedforward_cold_water),
            "feedforward_cavity_power": np.array(c.feedforward_cavity_power),
            "p_cav_op_W": np.array(self.p_cav_op), "coupling_ratio": np.array(self.params.coupling_ratio),
            "startup_average_samples": np.array(c.startup_average_samples),
        }
