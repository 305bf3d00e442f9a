# PID tuning of the valve loop (today's concept at the facility; the baseline for the MPC).
# Loaded by rfgun_ros.control.config.load_pid_gains -> rfgun_ros.control.pid.PidGains.
#
# How it was tuned (on the model, not copied from the facility): a grid search on the
# in-process closed loop (true nonlinear plant, physical LLRF amplitude loop), reproduce with
#     python -m rfgun_ros.control.tuning
# Grid: K_p in {0.05 .. 3} 1/K, T_i in {10 .. 160} s, T_d in {0, 4, 8, 12} s (180 triples). Each
# triple runs config/scenarios/cw_step.yaml (cold water +0.5 K: T_4 jumps ~0.12 K at once, the
# hardest case for feedback on T_g alone) and noise.yaml (1 mK sensor noise only). Score: the
# peak |T_g - T_g,SP| of the step run, among the triples whose noise run keeps the RMS of the
# true T_g <= 1 mK (so the derivative/proportional action is not bought with noise ripple).
# Result of the grid: best K_p = 1.5, T_i = 10 s, T_d = 4 s: cw_step peak 6.6 mK,
# noise RMS 0.94 mK. Slow PI tunings (K_p <= 0.25, T_i >= 40 s, e.g. a SIMC tuning on the 41 K
# per unit static gain) let T_g leave +-10 mK after the step; beyond ~8-10 mK the detuned
# LLRF + gun oscillate and the gun falls into the cold-side fold (runaway) -- see docs/results.md.
# Valve travel (checked 2026-12-13, not used to pick the gains): this PID moves the valve 32 full
# strokes per hour on sensor noise alone (~1 % of stroke per second, which a T_v = 3 s actuator
# can follow), 4-5x the MPC's. With an extra limit of 8 strokes per hour on the noise run
# (`python -m rfgun_ros.control.tuning --max-noise-travel 8`, about the MPC's) the best triple is
# K_p = 1.5, T_i = 80 s, T_d = 0: cw_step peak 18.9 mK, outside +-10 mK; all others are worse or
# run away. So the derivative action and its valve travel are what keep the PID in the band; the
# gains below are kept (a travel-limited PID would be a weakened baseline).
format: rfgun_ros/pid/1
gains:
  kp_per_K: 1.5          # valve fraction per K: loop gain ~ 1.5 * 41 K = 60 on the static path,
                         # ~15 on the fast T_4 path (9.6 K per unit); larger K_p fails the noise limit
  ti_s: 10.0             # s: fast integral action, needed to follow the T_4 jump within the gun's
                         # 13 s time constant; anti-windup keeps it safe at the valve limits
  td_s: 4.0              # s: derivative on the measurement (filtered, N = 10) against the valve and
                         # pipe lags (3 s each); 8-12 s amplified the 1 mK noise beyond 1 mK RMS
  derivative_filter_n: 10.0   # derivative filter time constant T_d / N = 0.4 s
  tracking_time_s: 20.0  # s: back-calculation anti-windup time constant (~ 2 T_i)
  u_min: 0.0             # valve range, eq. (46)
  u_max: 1.0
  period_s: 1.0          # s: the control period of the scenarios (FLASH data at ~1 s)
