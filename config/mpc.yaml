# MPC tuning (rfgun_ros.control.config.load_mpc_config). The paper (Sec. 5.2) gives no values;
# each one is chosen here on the model and justified in its comment. Units in the key names:
# q is per mK^2 of T_g error, r per (0.001 of valve stroke)^2 of move (eqs. (45), (48), (49)).
# The closed-loop numbers behind these choices: docs/results.md (`rfgun results`).
format: rfgun_ros/mpc/1
variant: offset_free_ff        # the variant the node runs by default: the best one in docs/results.md
sample_time_s: 1.0             # s: the plant publishes at ~1 s (Sec. 4) and the fastest relevant
                               # dynamics (valve lag 3 s, pipe water ~3 s, gun 13 s) are >= 3 samples
horizons:
  prediction: 60               # H_p = 60 samples = 60 s: ~4.5 gun time constants (13 s) plus the valve
                               # and pipe lags, long enough that the step response of T_g to the valve
                               # has settled on its fast path; the 30 s recirculation delay is inside.
                               # 120 s gave no better closed loop (tried) and costs more per step.
  control: 5                   # H_u = 5 moves: the fast path needs a move plus a correction within
                               # the valve lag; more moves changed the closed loop by < 0.1 mK (tried)
weights:
  q_per_mK2: 1.0               # q: only T_g is weighted (eq. (48)); sets the scale, r is relative
  r_per_permille2: 0.1         # r: a 1 permille move costs as much as 0.3 mK of error for one sample.
                               # r = 1 reacts too slowly to an RF step (T_g leaves +-10 mK and the
                               # detuned LLRF then drives the gun into the cold-side fold); smaller r
                               # turns the 1 mK sensor noise into more valve travel. This is the
                               # `paper` variant's value; the offset-free variants override r below.
constraints:
  valve_min: 0.0               # eq. (46): 0 <= alpha_v <= 1
  valve_max: 1.0
  max_move_per_step: 0.05      # |Delta alpha_v| per sample: the plant's valve drive slew limit
                               # (plant_sim max_valve_step, rfgun_ros.loop.DEFAULT_MAX_VALVE_STEP =
                               # 0.05, full stroke in 20 s); planning with it: rf_step peak 2.30 ->
                               # 2.24 mK (2026-12-13). Without it the QP's first move could exceed
                               # what the drive applies
estimator:
  sensor_noise_K: 0.001        # K: PT100 four-wire noise of about 1 mK (scenario files)
  state_noise_K: 1.0e-5        # K per sample: model error on the temperatures; small, so the filter
                               # trusts the model dynamics and puts the unexplained part into d
  disturbance_noise:           # random-walk std per sample of each disturbance state (the variants
                               # below override the whole mapping with their own tuning)
    T_cw: 0.01                 # K: the cold water can jump (valve of the reservoir side); T_4 sees it
                               # at once, this lets the estimate follow within a few samples
    Q_gun: 10.0                # W: RF power / LLRF changes; 300 W are picked up in ~10 s. 5 W is
                               # slow for an RF step, 20-50 W doubles the noise-driven valve travel
    Q_heater: 5.0              # W: heater power error; slow
    bias_T_1: 1.0e-5           # K: sensor offsets drift slowly (absorb steady model mismatch)
    bias_T_2: 1.0e-5           # K
  residual_window_samples: 30  # model-residual monitor (rfgun_ros.control.residual): mean NIS of the
                               # Kalman innovations over 30 samples; white innovations: mean 1, std 0.12
  residual_nis_threshold: 3.0  # alarm above 3 (1 = as modelled). The five results scenarios (10 %
                               # mismatch, steps, drift) peak at 1.45; a stuck valve whose readback
                               # follows the command reaches > 100 within 10 s of a +0.5 K cold-water
                               # step (2026-12-13, in-process, offset_free_ff)
solver:
  eps_abs: 1.0e-6              # OSQP tolerances in the scaled units (mK, permille): 1e-6 is far
  eps_rel: 1.0e-6              # below anything physical, still ~10-30 iterations warm-started
  max_iter: 4000
  polishing: false             # polishing prints to stdout in osqp 1.x and is not needed at 1e-6
variants:
  paper:                       # exactly the paper's formulation (Sec. 5): no integral action
    model_llrf: fit            # the LLRF fit (40) linearized, as in eqs. (41)-(44)
    model_delays: false        # the paper drops the transport delays
    disturbances: []           # no disturbance model: a cold-water change leaves an offset (Sec. 5.2)
    feedforward_cold_water: false   # T_cw held at the operating point, eq. (37)
  offset_free:
    model_llrf: fit            # the paper's controller model; the plant's physical LLRF keeps P_diss
                               # constant instead -- the disturbance model absorbs that mismatch
    model_delays: true         # exact delays (30 s to the heater, 10 s to T_2) as 30 shift registers
    # five disturbances for five measured outputs (offset-free condition: n_d = n_y and
    # rank [[I - A, -B_d], [C, C_d]] = n + n_d, checked in test_control_observer.py)
    disturbances: [T_cw, Q_gun, Q_heater, bias_T_1, bias_T_2]
    feedforward_cold_water: false
    startup_average_samples: 30     # as offset_free_ff below: the slow disturbance states must not
                               # start from a single noisy reading
    # Tuned per variant on the five results scenarios + an RF step of 400 W (robustness; not in
    # the table) with the in-process loop, grid r in {0.03, 0.1, 0.3, 1}, T_cw noise in {0.003,
    # 0.01, 0.03} K (2026-12-13, numbers in docs/results.md):
    r_per_permille2: 0.03      # r 0.1 -> 0.03: the unmeasured cold-water step is seen only through
                               # T_4/T_1, so the move after it must be fast; cw_step peak 2.5 -> 2.45 mK,
                               # rf_step 6.8 -> 6.4 mK, valve travel 6.9 -> 11.5 (still 1/4 of the PID's)
    disturbance_noise:
      T_cw: 0.03               # K: an unmeasured cold-water step must be picked up within a few samples;
                               # 0.003 K makes the cw_step peak 3.6 mK (too slow)
      Q_gun: 10.0              # W: the RF step is seen only through T_g; kept (in the ff variant's
                               # grid 3 W let the +300 W step of rf_step run away). With r = 0.03 this
                               # variant holds a +400 W step at 8.8 mK (robustness check)
      Q_heater: 1.0            # W: the heater is constant in all scenarios; 1 W vs 5 W changed the
                               # peaks by < 0.05 mK (offset_free_ff grid)
      bias_T_1: 1.0e-5         # K: as the defaults above; 1e-6 is too slow for the 10 % mismatch
      bias_T_2: 1.0e-5         # K
  offset_free_ff:
    # offset_free + the measured disturbances fed forward: T_cw (Fig. 3) and the LLRF's cavity
    # (probe) power. With the cavity power measured, the controller's model needs no LLRF model:
    # the gun's RF heat is a known input ((R_L/R_sh) P_cav, eqs. (7), (19)), held over the horizon.
    model_llrf: constant_power # P_diss as the known input; the fit (40) would count the LLRF's
                               # response to the detuning twice (refused by the loader)
    model_delays: true
    disturbances: [T_cw, Q_gun, Q_heater, bias_T_1, bias_T_2]
    feedforward_cold_water: true    # the measured T_cw (Fig. 3) as a known input over the horizon
    feedforward_cavity_power: true  # the LLRF's answer of the tick (cavity power over [t_k, t_k+1))
    cavity_power_walk_W: 1.0   # W per sample: the fed-forward cavity power is filtered
                               # (rfgun_ros.control.power_filter: local level, the reading noise
                               # estimated from the readings, steps passed within samples). An exact
                               # reading passes unchanged; a noisy one is averaged with a time constant
                               # of sigma / 1 W samples (30 s for 0.1 % of 30 kW). 1 W: the amplitude
                               # loop holds the cavity power, it changes in steps (RF step, trip),
                               # which the step test passes. Without the filter 1 % reading noise lost
                               # the gun in 6 of 6 runs (docs/recovery.md, "The fed-forward cavity
                               # power is filtered")
    cavity_power_noise_window_samples: 120  # second differences of the noise estimate: its std is
                               # 13 % of sigma over 50000 samples of white noise, no false step
                               # (60: 18 %, and 3 false steps; 240: 9 %, but slower to follow a change
                               # of the noise, e.g. RF off, where the reading is 0)
    startup_average_samples: 30     # hold the applied valve 30 s at start and converge the estimator
                               # on the mean reading (noise 1 mK / sqrt(30) = 0.18 mK): converged on
                               # one reading, the slow Q_gun state took its 1 mK noise for an offset
                               # and the gun moved by 0.9 mK for minutes (noise scenario, 2026-12-13)
    # Tuned (2026-12-13, in-process loop, the five results scenarios, noise seeds 1-4, RF steps of
    # +-1 kW and +3 kW as robustness checks; grid r in {0.01, 0.003, 0.002, 0.001}, Q_gun in
    # {1, 0.5, 0.3, 0.2, 0.1} W):
    r_per_permille2: 0.001     # r: with both disturbances measured the moves after a step may be
                               # large and early; 0.01 -> 0.001: rf_step peak 3.1 -> 2.1 mK (2.24 with the valve slew limit), cw_step
                               # 1.5 -> 0.9 mK; valve travel stays 1/10 of the PID's (noise: 2.2 strokes/h)
    disturbance_noise:
      T_cw: 0.001              # K: only the unmeasured part (sensor offset of T_cw)
      Q_gun: 0.2               # W: only the unmeasured gun heat (model error): the RF power is fed
                               # forward. 5 -> 0.2 W: noise-scenario peak 1.6 -> 0.45 mK (0.49-0.57 over
                               # seeds 1-4); 0.1 W is calmer still (0.40) but takes longer to absorb
                               # an unmeasured heat change; 1 W: 0.87 mK
      Q_heater: 1.0            # W
      bias_T_1: 1.0e-5         # K: 1e-6 runs away in the mismatch scenario (offset absorbed too slowly)
      bias_T_2: 1.0e-5         # K
