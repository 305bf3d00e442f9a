# 10 % model mismatch: the true plant differs from the controllers' model, plus the cold-water
# step of cw_step.yaml (the closed-loop offset test uses this file).
format: rfgun_ros/scenario/1
name: mismatch
description: "1.5 h: 10 % parameter mismatch (heat transfer, tank, valve flow, gun mass, delays) + cold-water step +0.5 K at 15 min"
duration_s: 5400
control_period_s: 1.0
seed: 15
llrf_model: amplitude_loop
sensor_noise_std_K: 0.001
plant_mismatch:
  k_pipe_gun_W_K: 0.9
  tank_volume_m3: 1.1
  valve_max_flow_m3_s: 1.1
  gun_copper_volume_m3: 1.1
  delay_32_s: 1.1
  pipe_water_volume_m3: 0.9
cold_water_degC:
  - {type: constant, value: 40.0}
  - {type: step, time_s: 900, amplitude: 0.5}
