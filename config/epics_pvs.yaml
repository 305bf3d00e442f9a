# PV map of the EPICS Channel Access gateway (rfgun_ros/nodes/epics_gateway.py).
# A facility edits names, limits and rates here, never code; the file is validated when the
# gateway starts (rfgun_ros/bridge/signal_map.py: every mistake names the PV, the key, the value).
#
# Per PV: name (prefix prepended), source (exactly one of)
#   topic: NAME [msg_type: pkg/msg/Type if not in rfgun_ros/topics.py] [field: ...] [joint: NAME]
#   diagnostics: STATUS_NAME  key: VALUE_KEY | level | message
#   parameter: SUPERVISOR_PARAMETER       (readback from /parameter_events; writable: true only for
#                                          setpoint_degC and mode)
#   gateway: last_request | requests_accepted | requests_refused | clients
# type float|int|enum|string|text, egu (<= 8 chars), precision (digits), limits {lolo, lo, hi, hihi}
# (EPICS ai semantics: >= hihi or <= lolo MAJOR, >= hi or <= lo MINOR), choices (+ choice_severities)
# for enums, alarm_diagnostics (DiagnosticStatus names whose level raises the PV's severity:
# WARN -> MINOR, ERROR -> MAJOR, STALE -> INVALID), max_rate_hz (wall; 0 = every update), deadband
# (post when |change| > deadband; 0 = on every change), stale_s (wall s without an update ->
# INVALID/TIMEOUT; 0 = never), simulation_only (served only with the gateway's simulation:=true).
# A non-finite reading is INVALID/READ; a PV whose source never published is INVALID/UDF.
# Time stamps are the gateway's wall clock at receipt (EPICS convention; the plant time of a tick
# is the RFGUN:TICK:TIME PV).
format: rfgun_ros/epics_pvs/1
prefix: "RFGUN:"
defaults:
  # 2 Hz: twice the control loop's 1 Hz, so in real time every tick is posted, with margin for
  # the tick's jitter; an archiver samples at 1 Hz, an operator display refreshes at up to 10 Hz
  # (CS-Studio's display builder: update_delay 100 ms) but a 1 Hz loop gives it nothing more to
  # show. A faster-than-real-time run is thinned to 2 posts per wall s (latest value kept): each
  # post costs the gateway and every client CPU, on this 2-core test machine the loop's own
  # (docs/control_system.md: 10 CA clients slowed a lockstep run 1.104x at 10 Hz, 1.016x at 2 Hz).
  max_rate_hz: 2.0
  deadband: 0.0
  stale_s: 0.0
  precision: 3

pvs:
  # ---- sensors (plant_sim; Fig. 4 of the paper) ----
  # T_g limits: regulated near the nominal set point 61.35 degC (plant_nominal.yaml); the
  # supervisor accepts set points of a few K around it, so +-5 K is MINOR (off the operating
  # range), +-15 K MAJOR (gun far from resonance; 500 degC = an injected "range" sensor fault).
  - {name: "T_G", source: {topic: /rfgun/sensors/t_g}, type: float, egu: degC, precision: 4,
     limits: {lolo: 46.0, lo: 56.0, hi: 67.0, hihi: 77.0}, stale_s: 5.0,
     description: "gun body temperature T_g (iris sensor)"}
  # water temperatures: between the cold-water supply (~40 degC in the scenarios) and the gun;
  # outside 10..90 degC the circuit is not in a physical state (boiling / frozen supply)
  - {name: "T_1", source: {topic: /rfgun/sensors/t_1}, type: float, egu: degC, precision: 4,
     limits: {lolo: 10.0, lo: 20.0, hi: 80.0, hihi: 90.0}, stale_s: 5.0, description: "return water T_1"}
  - {name: "T_2", source: {topic: /rfgun/sensors/t_2}, type: float, egu: degC, precision: 4,
     limits: {lolo: 10.0, lo: 20.0, hi: 80.0, hihi: 90.0}, stale_s: 5.0, description: "return water T_2"}
  - {name: "T_3", source: {topic: /rfgun/sensors/t_3}, type: float, egu: degC, precision: 4,
     limits: {lolo: 10.0, lo: 20.0, hi: 80.0, hihi: 90.0}, stale_s: 5.0, description: "heater outlet T_3"}
  - {name: "T_4", source: {topic: /rfgun/sensors/t_4}, type: float, egu: degC, precision: 4,
     limits: {lolo: 10.0, lo: 20.0, hi: 80.0, hihi: 90.0}, stale_s: 5.0, description: "gun inlet T_4"}
  - {name: "T_CW", source: {topic: /rfgun/sensors/t_cw}, type: float, egu: degC, precision: 4,
     limits: {lolo: 10.0, lo: 20.0, hi: 60.0, hihi: 70.0}, stale_s: 5.0, description: "cold-water supply T_cw"}
  - {name: "TICK:TIME", source: {topic: /rfgun/sensors/t_g, field: stamp}, type: float, egu: s, precision: 1,
     description: "plant time t_k of the last T_g reading"}
  # true T_g: noise-free, exists only in the simulation
  - {name: "T_G:TRUE", source: {topic: /rfgun/truth/t_g}, type: float, egu: degC, precision: 5,
     limits: {lolo: 46.0, lo: 56.0, hi: 67.0, hihi: 77.0}, simulation_only: true,
     description: "true (noise-free) gun temperature, simulation only"}
  - {name: "SIM:DEV", source: {diagnostics: rfgun/plant_sim, key: t_g_true_minus_setpoint_mK}, type: float,
     egu: mK, precision: 3, simulation_only: true,
     # 38 mK: beyond it the cooling saturates into the cold-side fold (docs/faults.md); 10 mK MINOR
     limits: {lolo: -38.0, lo: -10.0, hi: 10.0, hihi: 38.0},
     description: "true T_g minus set point at the plant's last diagnostics"}

  # ---- set point ----
  - {name: "SP", source: {topic: /rfgun/setpoint}, type: float, egu: degC, precision: 4,
     description: "set point in force (ramped)"}
  - {name: "SP:REQ", source: {parameter: setpoint_degC}, type: float, egu: degC, precision: 4, writable: true,
     description: "requested set point (supervisor bounds, ramp and audit)"}
  - {name: "SP:MIN", source: {parameter: setpoint_min_degC}, type: float, egu: degC, precision: 3}
  - {name: "SP:MAX", source: {parameter: setpoint_max_degC}, type: float, egu: degC, precision: 3}

  # ---- actuators ----
  # valve near its stops: MINOR at 2 % / 98 % of the stroke (the controller has no authority
  # left in one direction), MAJOR at the stops
  - {name: "VALVE:CMD", source: {topic: /rfgun/valve/command, joint: cold_water_valve}, type: float, egu: "1",
     precision: 5, limits: {lolo: 0.0, lo: 0.02, hi: 0.98, hihi: 1.0},
     description: "cold-water valve command alpha_v (fraction)"}
  - {name: "VALVE:RBV", source: {topic: /rfgun/actuators, joint: cold_water_valve}, type: float, egu: "1",
     precision: 5, limits: {lolo: 0.0, lo: 0.02, hi: 0.98, hihi: 1.0}, stale_s: 5.0,
     description: "cold-water valve applied (readback)"}
  - {name: "HEATER:RBV", source: {topic: /rfgun/actuators, joint: heater}, type: float, egu: "1", precision: 4,
     description: "heater power fraction applied (readback)"}
  # manual commands (supervisor parameters; applied in MANUAL mode only, CONTRACT.md): read-only here
  - {name: "VALVE:MANUAL", source: {parameter: manual_valve}, type: float, egu: "1", precision: 4,
     description: "manual valve command (MANUAL mode)"}
  - {name: "HEATER:MANUAL", source: {parameter: manual_heater}, type: float, egu: "1", precision: 4,
     description: "manual heater command (MANUAL mode)"}
  - {name: "PUMP:RBV", source: {topic: /rfgun/actuators, joint: pump}, type: float, egu: "1", precision: 4,
     description: "pump fraction applied (readback)"}

  # ---- RF ----
  - {name: "LLRF:PFOR", source: {topic: /rfgun/llrf/forward_power, joint: forward_power}, type: float, egu: W,
     precision: 0, description: "average forward power P_for (eq. 36)"}
  - {name: "LLRF:PCAV", source: {topic: /rfgun/llrf/forward_power, joint: cavity_power}, type: float, egu: W,
     precision: 0, description: "power taken by the cavity"}
  # detuning and RF state (CONTRACT.md; published by llrf_emulator once the RF helper's work is
  # merged -- until then these PVs stay INVALID/UDF)
  - {name: "LLRF:DETUNE", source: {topic: /rfgun/llrf/detuning, msg_type: sensor_msgs/msg/JointState,
     joint: detuning_angle}, type: float, egu: rad, precision: 5, description: "detuning angle psi (eq. 18)"}
  - {name: "LLRF:DETUNE_K", source: {topic: /rfgun/llrf/detuning, msg_type: sensor_msgs/msg/JointState,
     joint: detuning_K}, type: float, egu: K, precision: 4,
     # 38 mK = the cooling's fold (docs/faults.md); 10 mK MINOR
     limits: {lolo: -0.038, lo: -0.010, hi: 0.010, hihi: 0.038},
     description: "detuning as T_g - T_res"}
  - {name: "LLRF:RF_STATE", source: {topic: /rfgun/llrf/rf_state, msg_type: sensor_msgs/msg/JointState,
     joint: rf_state_code}, type: enum, choices: ["off", "on", "tripped", "restarting"],
     choice_severities: [NO_ALARM, NO_ALARM, MAJOR, MINOR], description: "RF state"}
  - {name: "LLRF:FIELD", source: {topic: /rfgun/llrf/rf_state, msg_type: sensor_msgs/msg/JointState,
     joint: field_fraction}, type: float, egu: "1", precision: 3, description: "field amplitude fraction"}

  # ---- operation (supervisor, CONTRACT.md) ----
  - {name: "MODE", source: {diagnostics: rfgun/supervisor, key: mode}, type: enum,
     choices: [AUTO, BACKUP, MANUAL, HOLD], choice_severities: [NO_ALARM, MINOR, MINOR, MINOR],
     description: "operating mode in force"}
  - {name: "MODE:REQ", source: {parameter: mode}, type: enum, choices: [AUTO, BACKUP, MANUAL, HOLD],
     writable: true, description: "requested operating mode"}
  - {name: "CTRL:ACTIVE", source: {diagnostics: rfgun/supervisor, key: active_controller}, type: string,
     description: "controller in charge of the valve"}
  - {name: "CTRL:FALLBACK", source: {diagnostics: rfgun/supervisor, key: fallback_reason}, type: text,
     description: "why the supervisor fell back (empty if it did not)"}

  # ---- health (/diagnostics levels) ----
  - {name: "MPC:HEALTH", source: {diagnostics: rfgun/mpc_controller, key: level}, type: enum,
     description: "MPC solver health (OK; WARN saturated; ERROR solver failed)"}
  - {name: "MPC:MODEL", source: {diagnostics: rfgun/mpc_controller/model, key: level}, type: enum,
     description: "MPC model residual (WARN = plant not responding as modelled)"}
  - {name: "MPC:SENSORS", source: {diagnostics: rfgun/mpc_controller/sensors, key: level}, type: enum,
     description: "sensor validity as seen by the MPC"}
  - {name: "MPC:SOLVE_MS", source: {diagnostics: rfgun/mpc_controller, key: solve_time_ms}, type: float,
     egu: ms, precision: 3, alarm_diagnostics: [rfgun/mpc_controller], description: "MPC solve time"}
  - {name: "PID:SENSORS", source: {diagnostics: rfgun/pid_controller/sensors, key: level}, type: enum,
     description: "sensor validity as seen by the PID"}
  - {name: "PLANT:HEALTH", source: {diagnostics: rfgun/plant_sim, key: level}, type: enum,
     description: "plant/loop health (holding, safe valve, lost controller)"}
  - {name: "PLANT:VALVE_STATE", source: {diagnostics: rfgun/plant_sim, key: valve_state}, type: enum,
     choices: [ok, holding, safe], choice_severities: [NO_ALARM, MINOR, MAJOR]}

  # ---- the gateway itself ----
  - {name: "GW:LAST_REQUEST", max_rate_hz: 0, source: {gateway: last_request}, description: "outcome of the last put (reason if refused)"}
  - {name: "GW:ACCEPTED", max_rate_hz: 0, source: {gateway: requests_accepted}}
  - {name: "GW:REFUSED", max_rate_hz: 0, source: {gateway: requests_refused}}
  - {name: "GW:CLIENTS", max_rate_hz: 0, source: {gateway: clients}}
