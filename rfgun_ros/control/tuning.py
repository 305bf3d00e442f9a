"""PID tuning on the model: a grid search on the in-process closed loop (rfgun_ros.loop).

The PID of config/pid.yaml was chosen with :func:`grid_search_pid`: every (K_p, T_i, T_d) of
the grid runs the cold-water step scenario (the hardest disturbance for a feedback-only loop:
T_4 jumps by about 0.12 K at once) and the sensor-noise scenario in the true nonlinear plant
with the physical LLRF; the score is the peak |T_g - T_g,SP| of the step run, among the gains
whose noise run keeps the RMS below ``max_noise_rms_mK`` (a derivative gain that turns 1 mK
sensor noise into valve chatter and T_g ripple is not an honest improvement). Reproduce with::

    python -m rfgun_ros.control.tuning

``--max-noise-travel X`` adds a second admissibility limit: the valve travel (sum |Delta
alpha_v|, full strokes) of the noise run must not exceed X, e.g. the MPC's, to compare the
controllers at equal valve wear.

Pure module: no rclpy.
"""
from __future__ import annotations

import argparse
import itertools
import logging
import math
from dataclasses import dataclass

from rfgun_ros.control.pid import PidController, PidGains
from rfgun_ros.loop import run_closed_loop
from rfgun_ros.metrics import control_quality
from rfgun_ros.scenario import load_scenario

log = logging.getLogger(__name__)

KP_GRID = (0.05, 0.1, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0)                   # valve fraction per K
TI_GRID = (10.0, 20.0, 40.0, 80.0, 160.0)                         # s
TD_GRID = (0.0, 4.0, 8.0, 12.0)                                  # s


@dataclass(frozen=True)
class PidTrial:
    gains: PidGains
    step_peak_mK: float
    step_rms_mK: float
    noise_rms_mK: float
    step_travel: float = math.nan      # valve travel of the step run, full strokes
    noise_travel: float = math.nan     # valve travel of the noise run, full strokes


def evaluate(gains: PidGains, step_scenario="cw_step", noise_scenario="noise") -> PidTrial:
    res = []
    for name in (step_scenario, noise_scenario):
        sc = load_scenario(name)
        lg = run_closed_loop(sc, PidController(gains))
        res.append(control_quality(lg.t_s, lg.t_g_true, lg.setpoint, lg.valve))
    return PidTrial(gains, res[0].peak_mK, res[0].rms_mK, res[1].rms_mK, res[0].valve_travel, res[1].valve_travel)


def admissible(t: PidTrial, max_noise_rms_mK: float = 1.0, max_noise_travel: float | None = None) -> bool:
    """True if the noise run keeps RMS <= ``max_noise_rms_mK`` (mK) and, when given, valve travel
    <= ``max_noise_travel`` (full strokes)."""
    if not t.noise_rms_mK <= max_noise_rms_mK:
        return False
    return max_noise_travel is None or t.noise_travel <= max_noise_travel


def rank_trials(trials, *, max_noise_rms_mK: float = 1.0, max_noise_travel: float | None = None) -> list[PidTrial]:
    """Trials best first: admissible ones (see :func:`admissible`) before the others, then by
    the step run's peak and RMS."""
    return sorted(trials, key=lambda t: (not admissible(t, max_noise_rms_mK, max_noise_travel), t.step_peak_mK,
                                         t.step_rms_mK))


def grid_search_pid(kp=KP_GRID, ti=TI_GRID, td=TD_GRID, *, max_noise_rms_mK: float = 1.0,
                    max_noise_travel: float | None = None, tracking_time_s: float = 20.0) -> list[PidTrial]:
    """All trials, best first (:func:`rank_trials`)."""
    trials = []
    for k, i, d in itertools.product(kp, ti, td):
        g = PidGains(kp_per_K=k, ti_s=i, td_s=d, tracking_time_s=tracking_time_s)
        trials.append(evaluate(g))
        log.info("kp=%g ti=%g td=%g: peak %.2f mK, noise RMS %.3f mK, noise travel %.2f", k, i, d,
                 trials[-1].step_peak_mK, trials[-1].noise_rms_mK, trials[-1].noise_travel)
    return rank_trials(trials, max_noise_rms_mK=max_noise_rms_mK, max_noise_travel=max_noise_travel)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rfgun_ros.control.tuning", description=__doc__.splitlines()[0])
    ap.add_argument("--max-noise-rms-mK", type=float, default=1.0, help="noise-run RMS limit, mK (default 1)")
    ap.add_argument("--max-noise-travel", type=float, default=None,
                    help="noise-run valve travel limit, full strokes (default: none)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    best = grid_search_pid(max_noise_rms_mK=args.max_noise_rms_mK, max_noise_travel=args.max_noise_travel)
    for t in best[:10]:
        g = t.gains
        ok = "" if admissible(t, args.max_noise_rms_mK, args.max_noise_travel) else " (NOT admissible)"
        print(f"kp={g.kp_per_K:g} 1/K ti={g.ti_s:g} s td={g.td_s:g} s: cw_step peak {t.step_peak_mK:.2f} mK "
              f"RMS {t.step_rms_mK:.2f} mK travel {t.step_travel:.1f}, noise RMS {t.noise_rms_mK:.3f} mK "
              f"travel {t.noise_travel:.1f}{ok}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
