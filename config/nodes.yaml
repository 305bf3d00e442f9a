# Default parameters of every rfgun_ros node (generated: python -m rfgun_ros.nodes.defaults;
# test/nodes/test_nodes_defaults.py checks it against the nodes' declarations). Each value is
# the node's declared default; the comment above it is its description: unit, meaning and
# the reason for the default. Use with  --ros-args --params-file config/nodes.yaml  and
# override per run with -p (e.g. plant_sim scenario:=short, mcap_recorder output:=run.mcap).
# Read-only parameters (marked) can only be set at start.

plant_sim:
  ros__parameters:
    # scenario name (config/scenarios) or YAML path [read-only]
    scenario: "default"
    # plant parameter YAML of the controller's model ('' = scenario's); the true plant applies the
    # scenario's mismatch to it [read-only]
    plant_params_file: ""
    # lockstep (as fast as the graph) or realtime (wall clock) [read-only]
    mode: "lockstep"
    # real-time mode: plant seconds per wall second (1 = real time)
    rate_factor: 1.0
    # RK4 step in s (divides the control period) [read-only]
    integration_step_s: 0.5
    # wait for (lockstep) or expect (realtime) a valve command each tick
    require_controller: true
    # take P_for from llrf_emulator; false: the scenario's nominal power
    require_llrf: true
    # wait for the supervisor's set point of each tick (the detuning reference T_g,SP of eq. 18 over
    # [t_k, t_k+1)); false: the scenario's
    require_supervisor: true
    # tied: a valve command counts for the tick whose stamp it carries (lockstep protocol); latest
    # (real-time mode, sampled controllers): the latest valid command is applied at each tick (zero-
    # order hold), a tick without a new one is a missed period (counted) [read-only]
    command_timing: "tied"
    # lockstep (and tick 0 of real time, the warm-up): wall s without an answer before a warning and
    # a re-send
    answer_timeout_s: 5.0
    # start when the answering nodes are present; false: wait for ~/start
    autostart: true
    # lockstep: the run pauses before its first tick at or after this plant time, s (every answer of
    # the tick before is in), until ~/start is called again: a drill acts on a frozen graph (kill a
    # node, make a request) at a known tick; set it again while paused for the next pause; -1 =
    # never
    pause_at_s: -1.0
    # plant s between diagnostics messages
    diagnostics_period_s: 10.0
    # sensor-noise seed (-1 = the scenario's)
    seed: -1
    # write publish counts and run figures here (JSON) at exit
    stats_file: ""
    # write the wall time of every tick's first publication (ROS system clock, ns since the epoch)
    # to the stats file: which ticks were published while a link was cut (multi-host tests); about
    # 20 bytes per tick
    tick_times_in_stats: false
    # wall s to keep publishers alive after the last tick
    linger_s: 1.0
    # name of the only node whose valve commands are applied, or a comma-separated list of
    # commanders of which one is active at a time (the supervised graph:
    # pid_controller,mpc_controller,supervisor); '' = the single publisher on the valve topic when
    # the plant starts) [read-only]
    controller_node: ""
    # plant s: the held command is the mean of the valid commands applied over this window before
    # the loss (0 = the last command as it was)
    hold_average_s: 10.0
    # plant s the last valid valve command is held without a new one, then the valve goes to
    # safe_valve
    command_hold_s: 30.0
    # valve fraction applied after command_hold_s without a valid command (-1 = the scenario's trim
    # valve)
    safe_valve: -1.0
    # lockstep: wall s without an answer after which an answering node still in the graph is treated
    # as lost
    lost_timeout_s: 30.0
    # lockstep: wall s per tick while an answering node is lost
    lost_tick_period_s: 0.05
    # injected sensor faults 'sensor:kind:start_s:end_s;...', kind in nan|inf|range|frozen|dropout
    # (plant s; tests and drills) [read-only]
    sensor_faults: ""
    # node whose heater commands (/rfgun/heater/command, frame_id) are applied; lockstep then waits
    # for its heater answer of each tick like the set point (rfgun sim: supervisor). '' = no heater
    # commands: the scenario's heater, as before issue #11 [read-only]
    heater_commander: ""
    # largest change of the applied heater per tick, fraction of full power (0 = none): one garbage
    # command moves it by at most 600 W (rfgun_ros.loop.DEFAULT_MAX_HEATER_STEP) [read-only]
    max_heater_step: 0.1
    # largest change of the applied valve per tick, fraction of the stroke (the drive's slew limit;
    # 0 = none): one tick of a garbage command of 1.0 would collapse the gun (docs/faults.md) [read-
    # only]
    max_valve_step: 0.05
    # lockstep flow control: tick k is published only once the recorder reports (on
    # /rfgun/recorder/progress) that it has written /clock of tick k - this; 0 = off (rfgun sim:
    # 100; docs/faults.md, recorder losses) [read-only]
    recorder_window_ticks: 0
    # real-time mode: each sensor reading is published after a random delay uniform in [0, this]
    # plant s (seeded; tests of sampled timing, as readings arrive through a real control system)
    # [read-only]
    sensor_jitter_s: 0.0
    # real-time mode: /clock is published this many times per control period (t_k + i Ts / n; 1 = at
    # the ticks only): a sampled controller's timer then fires between the ticks, at its sample
    # phase (msg_conventions.md, timing modes) [read-only]
    clock_substeps: 1
    # real-time mode: sensors published only every n-th tick, 'sensor:n;...' (e.g. 't_1:2;t_cw:5': a
    # sensor at a different rate) [read-only]
    sensor_every_ticks: ""
    # injected valve faults 'stuck:start_s:end_s;...' (stuck_hidden: the readback shows the
    # command): the valve keeps its position (plant s; tests and drills) [read-only]
    valve_faults: ""

llrf_emulator:
  ros__parameters:
    # scenario name or YAML path (RF power profile, trips) [read-only]
    scenario: "default"
    # LLRF model: '' = the scenario's, 'fit' (eq. 40) or 'amplitude_loop' [read-only]
    model: ""
    # RF state at start: '' = the scenario's (on, or off in an operator window at t = 0);
    # 'tripped'/'restarting' for a restarted LLRF process [read-only]
    initial_rf_state: ""
    # operator RF request, applied at the next tick when the value changes: 'on', 'off' or 'trip'
    # ('' = none; to trip twice set '' in between), e.g. ros2 param set /llrf_emulator rf_request
    # off
    rf_request: ""
    # plant s between diagnostics messages
    diagnostics_period_s: 10.0
    # write publish counts here (JSON) at exit
    stats_file: ""

pid_controller:
  ros__parameters:
    # lowest physical temperature reading in degC (below: rejected)
    sensor_min_degC: -50.0
    # highest physical temperature reading in degC (above: rejected)
    sensor_max_degC: 200.0
    # identical readings of a noisy sensor in a row that mark it frozen (0 = off)
    frozen_ticks: 30
    # wall s to wait for the missing sensors of a tick once set point and actuators are in; then
    # they count as a dropout
    sensor_wait_s: 1.0
    # plant s a sensor may stay bad before the diagnostic goes to WARN
    sensor_warn_s: 3.0
    # plant s a sensor may stay bad before the diagnostic goes to ERROR
    sensor_error_s: 20.0
    # valve fraction: |command of tick k-1 - applied readback at tick k| above this is a mismatch
    valve_mismatch_tol: 1.0e-05
    # consecutive mismatches that report the valve as not following (WARN)
    valve_mismatch_ticks: 5
    # plant s: while T_g is lost the command is the mean of this window's commands (0 = the applied
    # valve)
    hold_average_s: 10.0
    # wall s: a measurement older than this on arrival (DDS source vs reception time; across hosts
    # the clocks must be synchronized to a fraction of it) is not answered: after a link outage the
    # resent backlog is skipped, not worked through (real time: one control period / rate_factor; 0
    # = answer every tick, lockstep)
    stale_after_s: 0.0
    # lifecycle state at start: active (standalone), inactive (configured, activated by the
    # supervisor) or unconfigured [read-only]
    initial_state: "active"
    # lockstep: answer each tick when its messages are in (tied by stamp); sampled: own timer every
    # control period on the node clock, the latest sample of each signal (plant_sim in realtime with
    # command_timing latest) [read-only]
    timing: "lockstep"
    # sampled: a signal older than this (node-clock s) is stale, i.e. a dropout (2.5 control
    # periods: one late or lost sample of a 1 s sensor is bridged, two are not)
    max_age_s: 2.5
    # sampled: maximum ages of signals at another rate, 'signal:s;...' (e.g. 't_cw:12.5' for T_cw
    # every 5 s: 2.5 of its periods), overriding max_age_s [read-only]
    max_age_per_signal: ""
    # sampled: plant s after each period boundary t_k at which the controller samples the readings
    # stamped t_k and commands (the plant applies the command from its stamp; the MPC models this
    # delay). 0.1 s: the LLRF's answer of t_k is in, and each 0.1 s of delay costs ~0.3 mK of peak
    # after an RF step (docs/control_system.md); on the node clock's grid (plant_sim clock_substeps)
    # [read-only]
    sample_phase_s: 0.1
    # sampled: plant s after t_k of a second look at the readings of t_k; if readings came after the
    # first sample (jitter longer than sample_phase_s) a controller that can (the MPC) revises its
    # command once, stamped then; 0 = off. 0.3 s: the latency bound of the gun's sensors (issue #12)
    # [read-only]
    resample_phase_s: 0.3
    # proportional gain, valve fraction per K of T_g - T_g,SP
    kp_per_K: 1.5
    # integral time in s
    ti_s: 10.0
    # derivative time in s (0 = PI)
    td_s: 4.0
    # derivative filter N (T_d/N lag)
    derivative_filter_n: 10.0
    # anti-windup back-calculation time in s
    tracking_time_s: 20.0
    # lowest valve command (fraction)
    u_min: 0.0
    # highest valve command (fraction)
    u_max: 1.0
    # control period in s (the plant's tick)
    period_s: 1.0
    # PID tuning YAML (rfgun_ros/pid/1); '' = the gain parameters above. Given, its gains replace
    # the gain parameters at start [read-only]
    tuning_file: ""
    # plant s between diagnostics messages
    diagnostics_period_s: 10.0
    # write publish counts here (JSON) at exit
    stats_file: ""

mpc_controller:
  ros__parameters:
    # lowest physical temperature reading in degC (below: rejected)
    sensor_min_degC: -50.0
    # highest physical temperature reading in degC (above: rejected)
    sensor_max_degC: 200.0
    # identical readings of a noisy sensor in a row that mark it frozen (0 = off)
    frozen_ticks: 30
    # wall s to wait for the missing sensors of a tick once set point and actuators are in; then
    # they count as a dropout
    sensor_wait_s: 1.0
    # plant s a sensor may stay bad before the diagnostic goes to WARN
    sensor_warn_s: 3.0
    # plant s a sensor may stay bad before the diagnostic goes to ERROR
    sensor_error_s: 20.0
    # valve fraction: |command of tick k-1 - applied readback at tick k| above this is a mismatch
    valve_mismatch_tol: 1.0e-05
    # consecutive mismatches that report the valve as not following (WARN)
    valve_mismatch_ticks: 5
    # plant s: while T_g is lost the command is the mean of this window's commands (0 = the applied
    # valve)
    hold_average_s: 10.0
    # wall s: a measurement older than this on arrival (DDS source vs reception time; across hosts
    # the clocks must be synchronized to a fraction of it) is not answered: after a link outage the
    # resent backlog is skipped, not worked through (real time: one control period / rate_factor; 0
    # = answer every tick, lockstep)
    stale_after_s: 0.0
    # lifecycle state at start: active (standalone), inactive (configured, activated by the
    # supervisor) or unconfigured [read-only]
    initial_state: "active"
    # lockstep: answer each tick when its messages are in (tied by stamp); sampled: own timer every
    # control period on the node clock, the latest sample of each signal (plant_sim in realtime with
    # command_timing latest) [read-only]
    timing: "lockstep"
    # sampled: a signal older than this (node-clock s) is stale, i.e. a dropout (2.5 control
    # periods: one late or lost sample of a 1 s sensor is bridged, two are not)
    max_age_s: 2.5
    # sampled: maximum ages of signals at another rate, 'signal:s;...' (e.g. 't_cw:12.5' for T_cw
    # every 5 s: 2.5 of its periods), overriding max_age_s [read-only]
    max_age_per_signal: ""
    # sampled: plant s after each period boundary t_k at which the controller samples the readings
    # stamped t_k and commands (the plant applies the command from its stamp; the MPC models this
    # delay). 0.1 s: the LLRF's answer of t_k is in, and each 0.1 s of delay costs ~0.3 mK of peak
    # after an RF step (docs/control_system.md); on the node clock's grid (plant_sim clock_substeps)
    # [read-only]
    sample_phase_s: 0.1
    # sampled: plant s after t_k of a second look at the readings of t_k; if readings came after the
    # first sample (jitter longer than sample_phase_s) a controller that can (the MPC) revises its
    # command once, stamped then; 0 = off. 0.3 s: the latency bound of the gun's sensors (issue #12)
    # [read-only]
    resample_phase_s: 0.3
    # MPC tuning YAML ('' = shipped config/mpc.yaml) [read-only]
    tuning_file: ""
    # '' = the tuning file's, or one of paper, offset_free, offset_free_ff [read-only]
    variant: ""
    # plant parameter YAML of the controller's model ('' = the scenario's parameter file, or the
    # nominal one) [read-only]
    model_params_file: ""
    # scenario whose parameter file is the model ('' = nominal) [read-only]
    scenario: ""
    # OSQP run-time limit per solve in wall s (0 = none); a time-out counts as a failed solve [read-
    # only]
    solver_time_limit_s: 0.0
    # injected solver time-outs 'start_s:end_s;...' (plant s; tests and drills): in these windows
    # OSQP gets a 1 ns run-time limit, so every solve fails [read-only]
    solver_faults: ""
    # H_p in samples (eq. 48); 0 = the tuning file's. Settable only while inactive; applied at the
    # next activation
    prediction_horizon: 0
    # H_u in samples, <= H_p; 0 = the tuning file's (settable while inactive)
    control_horizon: 0
    # weight of (T_g - T_g,SP)^2 per mK^2 (eq. 48); 0 = the tuning file's (settable while inactive)
    q_per_mK2: 0.0
    # weight of (Delta alpha_v)^2 per (0.001)^2 (eq. 49); 0 = the tuning file's (settable while
    # inactive)
    r_per_permille2: 0.0
    # plant s between diagnostics messages
    diagnostics_period_s: 10.0
    # write publish counts here (JSON) at exit
    stats_file: ""

mcap_recorder:
  ros__parameters:
    # bag file to write (.mcap); must not exist [read-only]
    output: ""
    # regular expressions of topics to record (any match)
    include: [".*"]
    # regular expressions of topics to skip
    exclude: ["^/parameter_events$"]
    # wall s between topic discovery passes
    discovery_period_s: 0.1
    # chunk compression: zstd, lz4 or none [read-only]
    compression: "zstd"
    # chunk size in bytes [read-only]
    chunk_size: 1048576
    # wall s between diagnostics messages
    diagnostics_period_s: 5.0
    # write per-topic recorded counts here (JSON) at exit
    stats_file: ""
    # wall s the node stays up after a write error (its ERROR diagnostic reaches the graph), then it
    # exits with code 1
    error_linger_s: 1.0
    # publish the recorded /clock on /rfgun/recorder/progress every this many /clock messages (the
    # plant's lockstep flow control; 0 = never)
    progress_every_ticks: 10
    # CPU scheduling priority of the recorder's process, nice 0..19 (0 = unchanged): lower than the
    # control loop's, so that on a shared host the tick's critical path (plant, LLRF, controller)
    # gets the CPU first; the recorder is off that path (lockstep: flow control waits for it; real
    # time: KEEP_ALL readers queue for it). Measured on 2 cores, lockstep graph: 1.15-1.45x faster
    # in 4 of 5 interleaved comparisons, 0.95x in one (docs/speed.md) [read-only]
    nice: 10
    # wall s slept before each write: emulates a slow disk (stress tests and drills only; 0 in
    # operation)
    write_delay_s: 0.0

mcap_player:
  ros__parameters:
    # MCAP bag to replay (or a rosbag2 directory holding one .mcap) [read-only]
    bag: ""
    # log-time seconds per wall second (1 = as recorded) [read-only]
    rate_factor: 1.0
    # skip this many s of log time from the bag's start [read-only]
    start_offset_s: 0.0
    # start again at start_offset_s after the end [read-only]
    loop: false
    # regular expressions of topics to replay (any match) [read-only]
    include: [".*"]
    # regular expressions of topics not to replay [read-only]
    exclude: ["^/rosout$", "^/parameter_events$"]
    # topic remappings '/from:=/to' [read-only]
    remap: [""]
    # publish /clock from the log time when the bag's /clock is not replayed [read-only]
    publish_clock: true
    # start after delay_s; false: wait for ~/start [read-only]
    autostart: true
    # autostart: wall s to wait before the first message [read-only]
    delay_s: 0.0
    # wall s between schedule checks (timing resolution) [read-only]
    poll_period_s: 0.002
    # wall s to wait at the end until subscribers acknowledged everything
    ack_timeout_s: 30.0
    # wall s to keep publishers alive after the last message
    linger_s: 1.0
    # wall s between diagnostics messages
    diagnostics_period_s: 5.0
    # write per-topic published counts here (JSON) at exit
    stats_file: ""

supervisor:
  ros__parameters:
    # scenario whose set point profile is played as operator requests (requested_by 'scenario'); its
    # initial set point is the start value. '' = none [read-only]
    scenario: ""
    # gun temperature set point T_g,SP in degC (operator request: bounded, ramped at
    # setpoint_rate_K_per_s); default: the nominal one
    setpoint_degC: 61.35
    # lowest set point an operator may request, degC (trim valve 0.53 of the stroke at 58 degC:
    # control headroom left either way) [read-only]
    setpoint_min_degC: 58.0
    # highest set point an operator may request, degC (trim valve 0.35 at 65 degC) [read-only]
    setpoint_max_degC: 65.0
    # largest change of the published set point per plant s, K/s: a jump is ramped (1 mK/s keeps the
    # PID and the MPC within a few mK of the ramp, test/nodes/test_nodes_supervisor.py)
    setpoint_rate_K_per_s: 0.001
    # AUTO (mpc_controller) | BACKUP (pid_controller) | MANUAL (manual_valve) | HOLD (the applied
    # valve held); a request is checked against the controllers' health
    mode: "AUTO"
    # MANUAL: valve target, fraction 0..1 (-1 = the mean applied valve of the last hold_average_s at
    # entry); approached at most manual_valve_step per tick
    manual_valve: -1.0
    # plant s: MANUAL (without manual_valve) and HOLD go to the mean applied valve of this window,
    # starting from the applied one (a controller's single command carries its measurement noise:
    # the shipped PID's move +-0.03 per tick)
    hold_average_s: 10.0
    # MANUAL: largest valve move per tick, fraction of the stroke (a tenth of the drive's slew limit
    # max_valve_step 0.05: an operator's move costs a few mK, not a jump) [read-only]
    manual_valve_step: 0.005
    # MANUAL: heater target, fraction 0..1 of 6 kW (-1 = the applied heater at entry); approached at
    # most manual_heater_step per tick
    manual_heater: -1.0
    # MANUAL: largest heater move per tick, fraction of full power (60 W per s: a tenth of
    # plant_sim's slew limit max_heater_step 0.1, as manual_valve_step is of the valve's) [read-
    # only]
    manual_heater_step: 0.01
    # issue #11: in AUTO/BACKUP run the recovery planner (standby with the RF off, recovery after a
    # restart, start-up) and command the heater every tick (needs plant_sim heater_commander =
    # supervisor and lockstep-answered controllers; rfgun sim and the launch file turn it on);
    # false: #12's modes only [read-only]
    operating_modes: false
    # plant parameter YAML of the planner's model ('' = the scenario's, or the nominal one; the
    # MPC's model_params_file) [read-only]
    model_params_file: ""
    # K: standard deviation of the T_g sensor's noise, used by the recovery planner's hot-edge ramp
    # (its glide starts only if it lands from T_g -+ this) when no scenario is given (with one: the
    # scenario's sensor_noise_std_K); 1 mK = the noise of every shipped scenario [read-only]
    t_g_noise_std_K: 0.001
    # wall s to wait for the tick's sensors and LLRF report before answering it without a planner
    # step (a dropout: the last decision and commands are held)
    planner_wait_s: 1.0
    # wall s without the LLRF's report of the tick (or at once when the LLRF, having reported
    # before, is gone from the graph; before its first report only this time-out counts) after which
    # the LLRF counts as lost: the tick is planned with the RF off, as plant_sim applies it (its
    # lost_timeout_s), and later ticks do not wait for the LLRF until it reports again
    llrf_lost_timeout_s: 30.0
    # who asks: set it in the same set_parameters call as the request, or just before it (it then
    # counts for that one request); else 'ros2-param'
    requested_by: "ros2-param"
    # activate/deactivate pid_controller and mpc_controller through their lifecycle services and
    # command the valve in MANUAL/HOLD; false: only the set point (mode requests refused) [read-
    # only]
    manage_controllers: true
    # consecutive failed MPC solves (ERROR on rfgun/mpc_controller) that switch AUTO to BACKUP (the
    # MPC holds its plan meanwhile) [read-only]
    fallback_fail_ticks: 5
    # ticks of a persisting MPC model-residual alarm (WARN on rfgun/mpc_controller/model) that
    # switch AUTO to BACKUP; after the MPC takes over from the PID its alarm stays on ~110 ticks
    # while the disturbance estimates settle (measured), so 5 min [read-only]
    fallback_residual_ticks: 300
    # wall s the active controller may take to answer its get_state service (probed every half of
    # it) before it is lost: killed or hung
    controller_timeout_s: 3.0
    # wall s for a controller's lifecycle service to answer
    lifecycle_timeout_s: 5.0
    # plant s between status messages (and on every change)
    diagnostics_period_s: 10.0
    # lockstep: publish the set point of tick t_k+1 as soon as t_k is answered here (ramp and
    # scenario profile are deterministic), which takes this node off the tick's critical path; needs
    # the scenario (its end); an operator request then takes effect one tick later (rfgun sim
    # lockstep: true; msg_conventions.md) [read-only]
    setpoint_ahead: false
    # answer only /clock stamps on this grid of plant s (the control period) and ignore the ones
    # between (plant_sim real-time mode with clock_substeps > 1); 0 = answer every /clock [read-
    # only]
    tick_grid_s: 0.0
    # write publish counts and the audit (JSON) here at exit
    stats_file: ""

epics_gateway:
  ros__parameters:
    # PV map YAML (format rfgun_ros/epics_pvs/1; '' = shipped config/epics_pvs.yaml) [read-only]
    pv_file: ""
    # Channel Access server port: UDP search port and first TCP port tried (EPICS default 5064)
    # [read-only]
    server_port: 5064
    # CA beacon (repeater) port; 0 = server_port + 1 (EPICS default pair 5064/5065) [read-only]
    beacon_port: 0
    # IPv4 addresses to serve on, space/comma separated ('' = EPICS_CAS_INTF_ADDR_LIST, else
    # 127.0.0.1); 0.0.0.0 (every interface) is refused [read-only]
    interfaces: ""
    # beacon destinations ('' = the serving interfaces; a facility names its control network's
    # broadcast address here) [read-only]
    beacon_addresses: ""
    # serve the simulation-only PVs (true T_g); false on a real gun [read-only]
    simulation: true
    # node whose parameters the writable PVs set (CONTRACT.md) [read-only]
    supervisor_node: "supervisor"
    # wall s to wait for the supervisor's answer to a put
    request_timeout_s: 5.0
    # wall s between the gateway's own diagnostics
    diagnostics_period_s: 10.0
    # write publish and update counts here (JSON) at exit
    stats_file: ""
    # CPU scheduling priority of the gateway's process, nice 0..19 (0 = unchanged): higher than the
    # control loop's so that the loop always gets the CPU first on a shared host
    # (docs/control_system.md) [read-only]
    nice: 10
