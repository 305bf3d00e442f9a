# Default scenario: 2 h of plant time at the nominal operating point with the two disturbances
# the paper discusses (Sec. 5.2): a cold-water step and an RF power step.
format: rfgun_ros/scenario/1
name: default
description: "2 h: cold-water step +0.5 K at 30 min, RF power step +1 % at 75 min, 1 mK sensor noise"
duration_s: 7200
control_period_s: 1.0          # s; FLASH data are sampled at about 1 s (Sec. 4)
seed: 1
llrf_model: amplitude_loop      # physical LLRF (holds |V_cav|, eq. (15)); 'fit' = eq. (40)
sensor_noise_std_K: 0.001       # K, PT100 four-wire noise of about 1 mK
cold_water_degC:
  - {type: constant, value: 40.0}
  - {type: step, time_s: 1800, amplitude: 0.5}
forward_power_W:
  - {type: constant, value: 30000.0}
  - {type: step, time_s: 4500, amplitude: 300.0}
