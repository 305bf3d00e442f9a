"""PID tuning on the model: a grid search on the in-process closed loop (rfgun_ros.loop).

The PID of config/pid.yaml was chosen with :func:`grid_search_pid`: every (K_p, T_i, T_d) of
the grid runs the cold-water step scenario (the hardest disturbance for a feedback-only loop:
T_4 jumps by about 0.12 K at once) and the sensor-noise scenario in the true nonlinear plant
with the physical LLRF; the score is the peak |T_g - T_g,SP| of the step run, among the gains
whose noise run keeps the RMS below ``max_noise_rms_mK`` (a derivative gain that turns 1 mK
sensor noise into valve chatter and T_g ripple is not an honest improvement). Reproduce with::

    python -m rfgun_ros.control.tuning

Pure module: no rclpy.
"""
from __future__ import annotations

import itertools
import logging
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


def evaluate(gains: PidGains, step_scenario="cw_step", noise_scenario="noise") -> PidTrial:
    res = []
    for name in (step_scenario, noise_scenario):
        sc = load_scenario(name)
        lg = run_closed_loop(sc, PidController(gains))
        res.append(control_quality(lg.t_s, lg.t_g_true, lg.setpoint, lg.valve))
    return PidTrial(gains, res[0].peak_mK, res[0].rms_mK, res[1].rms_mK)


def grid_search_pid(kp=KP_GRID, ti=TI_GRID, td=TD_GRID, *, max_noise_rms_mK: float = 1.0,
                    tracking_time_s: float = 20.0) -> list[PidTrial]:
    """All trials, best first (admissible by noise RMS, then by peak of the step run)."""
    trials = []
    for k, i, d in itertools.product(kp, ti, td):
        g = PidGains(kp_per_K=k, ti_s=i, td_s=d, tracking_time_s=tracking_time_s)
        trials.append(evaluate(g))
        log.info("kp=%g ti=%g td=%g: peak %.2f mK, noise RMS %.3f mK", k, i, d, trials[-1].step_peak_mK,
                 trials[-1].noise_rms_mK)
    return sorted(trials, key=lambda t: (t.noise_rms_mK > max_noise_rms_mK, t.step_peak_mK, t.step_rms_mK))


def main() -> int:
    logging.basicConfig(level=logging.WARNING)
    best = grid_search_pid()
    for t in best[:10]:
        g = t.gains
        print(f"kp={g.kp_per_K:g} 1/K ti={g.ti_s:g} s td={g.td_s:g} s: cw_step peak {t.step_peak_mK:.2f} mK "
              f"RMS {t.step_rms_mK:.2f} mK, noise RMS {t.noise_rms_mK:.3f} mK")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
