# Short scenario for tests and quick checks: 10 min with a cold-water step at 2 min.
format: rfgun_ros/scenario/1
name: short
description: "10 min: cold-water step +0.5 K at 120 s, 1 mK sensor noise"
duration_s: 600
control_period_s: 1.0
seed: 3
llrf_model: amplitude_loop
sensor_noise_std_K: 0.001
cold_water_degC:
  - {type: constant, value: 40.0}
  - {type: step, time_s: 120, amplitude: 0.5}
