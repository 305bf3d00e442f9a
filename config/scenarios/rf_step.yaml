# RF power step: +3 % average forward power (e.g. a longer flattop), the second disturbance
# of the default scenario.
format: rfgun_ros/scenario/1
name: rf_step
description: "1.5 h: forward power step +3 % (900 W) at 15 min, 1 mK sensor noise"
duration_s: 5400
control_period_s: 1.0
seed: 13
llrf_model: amplitude_loop
sensor_noise_std_K: 0.001
forward_power_W:
  - {type: constant, value: 30000.0}
  - {type: step, time_s: 900, amplitude: 900.0}
