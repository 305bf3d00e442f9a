"""The gun's RF heat against the LLRF's measured cavity power, from the gun's heat balance
(eq. (6)): :class:`HeatCalibration`. Pure module: no rclpy."""
from __future__ import annotations

import logging
import math

from rfgun_ros.model.parameters import PlantParams

log = logging.getLogger(__name__)


class HeatCalibration:
    """The gun's RF heat against the LLRF's cavity power: ``gain`` g (dimensionless) such that the
    gun dissipates (1 + g) (R_L/R_sh) P_cav,measured (eqs. (7), (19)), estimated from the gun's own
    heat balance, eq. (6), tick by tick:

        r_k = C_g (T_g,k - T_g,k-1) / dt - (R_L/R_sh) P_cav,k-1 + k_cg (T1_bar - Tg_bar) - k_ge (Tg_bar - T_env)

    (W; bars: the means of the two ticks' readings, trapezoid; P_cav,k-1: the LLRF's cavity power
    over [t_k-1, t_k)), and g the exponential mean of r_k / ((R_L/R_sh) P_cav,k-1) with time
    constant ``tau_s`` (the plain mean of the first ``tau_s`` / dt samples), clipped to +-``limit``.
    Eq. (6) with the measured cavity power holds at any field and detuning (the gun dissipates
    what the cavity takes), so every tick with enough cavity power counts -- in operation, at the
    end of a restart ramp, in the landing; without it (RF off, low field) g is held. The same
    class, fed the same measurements, runs in the supervisor's planner and in the MPC node (the
    MPC's gun-heat disturbance at a hand-over:
    :func:`rfgun_ros.planning.planner.mpc_state_from_estimate`).

    Why: a calibration error of the LLRF's power ratio of 0.5 % (directional couplers are
    specified to +-0.1 dB, 2.3 %) is 150 W that the recovery planner's model of the gun and the
    MPC's feed-forward do not have. Without this, with the cavity power reported 0.5 % high (a
    scenario's ``llrf_cavity_power_error``), the landing held the gun 10 mK cold for good after a
    10 s trip in 13 of 20 seeds (docs/recovery.md, "Robustness: the LLRF's power calibration").
    The noise: 1 mK per reading makes r_k scatter by about C_g sqrt(2) 1 mK / 1 s = 136 W (0.45 %
    of the RF heat) per tick; the differences of T_g telescope, so their noise does not add up in
    the mean (within 0.1 % of the heat after 300 s in the closed loop, tested).
    """

    def __init__(self, params: PlantParams, *, tau_s: float = 300.0, limit: float = 0.1, period_s: float = 1.0,
                 min_power_fraction: float = 0.5):
        """``params``: the controller's model; ``tau_s``: time constant of the mean (s; 0: off, g
        stays 0); ``limit``: |g| bound (1); ``min_power_fraction``: a tick counts only with a
        cavity power of at least this fraction of the nominal P_0 (below, r_k / P_cav is all noise:
        at f = 0.15 in a restart ramp 136 W against 675 W)."""
        self.params, self.tau_s, self.limit, self.period_s = params, float(tau_s), float(limit), float(period_s)
        self.min_power_W = float(min_power_fraction) * params.forward_power_W
        self.reset()

    def reset(self) -> None:
        self.gain = 0.0
        self.samples = 0
        self._prev: tuple[float, float, float, float] | None = None    # (t, T_g, T_1, P_cav) of the last tick

    @property
    def known(self) -> bool:
        """True once a sample was taken (before: g = 0 is no knowledge)."""
        return self.samples > 0

    def update(self, t_s: float, t_g: float, t_1: float, p_cav_W: float) -> float:
        """One tick: its time (s), its readings T_g, T_1 (degC) and the LLRF's cavity power of this
        tick (W, over [t_k, t_k+1)). Returns g. A pair of ticks one period apart counts if both
        have all three finite and the cavity power >= ``min_power_fraction`` P_0 (a tick not fed,
        or a gap, breaks the pair: the same answer however a caller skips ticks)."""
        if self.tau_s <= 0.0 or not all(math.isfinite(v) for v in (t_g, t_1, p_cav_W)) or p_cav_W < self.min_power_W:
            self._prev = None
            return self.gain
        prev = self._prev
        self._prev = (t_s, t_g, t_1, p_cav_W)
        p = self.params
        if prev is None or abs(t_s - prev[0] - self.period_s) > 1e-6 * self.period_s:
            return self.gain
        _, tg0, t10, pc0 = prev
        tg_bar, t1_bar = 0.5 * (t_g + tg0), 0.5 * (t_1 + t10)
        q_rf = p.coupling_ratio * pc0
        r = (p.gun_heat_capacity_J_K * (t_g - tg0) / self.period_s - q_rf
             + p.k_pipe_gun_W_K * (tg_bar - t1_bar) + p.k_gun_env_W_K * (tg_bar - p.env_temperature_degC))
        # the plain mean of the samples so far until there are tau_s / period_s of them (a start
        # without the exponential mean's bias towards 0), then the exponential mean
        a = max(min(1.0, self.period_s / self.tau_s), 1.0 / (self.samples + 1))
        g = self.gain + a * (r / q_rf - self.gain)
        if abs(g) > self.limit:
            if abs(self.gain) <= self.limit * (1.0 - 1e-9):
                log.warning("heat calibration: the gun takes %+.1f %% of the RF heat the LLRF's cavity power gives "
                            "(eq. (6)); held at the limit %+.1f %% -- check the LLRF's power calibration",
                            100.0 * g, 100.0 * math.copysign(self.limit, g))
            g = math.copysign(self.limit, g)
        self.gain = g
        self.samples += 1
        return g
