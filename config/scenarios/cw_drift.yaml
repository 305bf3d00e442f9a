# Daily cold-water drift: a +-0.5 K sine with a 24 h period plus a slow random walk, seen over
# the steepest 2 h of the day (phase chosen so the run starts at the zero crossing, where the
# slope is largest: 0.5 K * 2 pi / 86400 s = 36 uK/s).
format: rfgun_ros/scenario/1
name: cw_drift
description: "2 h: daily cold-water drift (0.5 K sine, 24 h) at its steepest plus a random walk, 1 mK noise"
duration_s: 7200
control_period_s: 1.0
seed: 12
llrf_model: amplitude_loop
sensor_noise_std_K: 0.001
cold_water_degC:
  - {type: constant, value: 40.0}
  - {type: sine, amplitude: 0.5, period_s: 86400, phase_s: 0}
  - {type: random_walk, std_per_sqrt_s: 5.0e-4, seed: 5}
