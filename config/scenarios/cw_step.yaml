# Cold-water step: the disturbance the paper's MPC cannot reject (Sec. 5.2, Fig. 16).
format: rfgun_ros/scenario/1
name: cw_step
description: "1.5 h: cold-water step +0.5 K at 15 min, 1 mK sensor noise"
duration_s: 5400
control_period_s: 1.0
seed: 11
llrf_model: amplitude_loop
sensor_noise_std_K: 0.001
cold_water_degC:
  - {type: constant, value: 40.0}
  - {type: step, time_s: 900, amplitude: 0.5}
