# Sensor noise only: 1 mK on every temperature sensor, no disturbance (what the controller
# turns into valve motion and T_g ripple).
format: rfgun_ros/scenario/1
name: noise
description: "1 h: nominal operation, 1 mK sensor noise on all sensors, no disturbance"
duration_s: 3600
control_period_s: 1.0
seed: 14
llrf_model: amplitude_loop
sensor_noise_std_K: 0.001
