# RF power step: +1 % average forward power (300 W, e.g. a longer flattop); the default
# scenario has +3 %, which heats the gun at 9 mK/s, faster than the valve can act.
format: rfgun_ros/scenario/1
name: rf_step
description: "1.5 h: forward power step +1 % (300 W) at 15 min, 1 mK sensor noise"
duration_s: 5400
control_period_s: 1.0
seed: 13
llrf_model: amplitude_loop
sensor_noise_std_K: 0.001
forward_power_W:
  - {type: constant, value: 30000.0}
  - {type: step, time_s: 900, amplitude: 300.0}
