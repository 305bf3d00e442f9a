"""The one place for topic names, message types, units, rates and QoS of the node graph.

``msg_conventions.md`` is checked against :data:`TOPICS` by a test, so code and document cannot
drift. Only standard message types from common_interfaces are used. This module imports the
message classes lazily (``msg_class``) so pure code can read names without rclpy.

Stamps: every message of tick k carries ``header.stamp = t_k`` (plant simulation time, the
clock master's). An answer (valve command, forward power) carries the stamp of the measurement
it answers; the plant ties answers to ticks by that stamp, never by counting messages.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass

NS = "/rfgun"


@dataclass(frozen=True)
class Topic:
    name: str
    type_name: str          # pkg/msg/Name
    unit: str
    rate: str
    qos: str                # key of QOS_PROFILES
    publisher: str          # node name(s)
    subscribers: tuple[str, ...]
    description: str


#: the environment variable through which a launcher tells the nodes it starts the graph's readers:
#: {topic: [subscriber node names]} as JSON (rfgun_ros.launcher.Launcher.expect_readers; read by
#: rfgun_ros.nodes.common.ParamNode: a node's first message on such a topic waits for them)
EXPECTED_READERS_ENV = "RFGUN_EXPECTED_READERS"

# QoS per topic kind: (reliability, durability, history, depth)
QOS_PROFILES = {
    # every tick's data, recorded: reliable, and deep enough that a recorder lagging a few
    # hundred ticks behind loses nothing (the writer keeps the samples until acknowledged)
    "data": ("reliable", "volatile", "keep_last", 1000),
    # commands and answers of the lockstep protocol: reliable (brief: RELIABLE for commands)
    "command": ("reliable", "volatile", "keep_last", 1000),
    # diagnostics: reliable, shallow (the latest status matters)
    "diagnostics": ("reliable", "volatile", "keep_last", 100),
    # /clock: reliable publisher (a best-effort subscriber such as rclpy's TimeSource matches)
    "clock": ("reliable", "volatile", "keep_last", 1000),
    # a state that a late joiner must get at once (the supervisor's mode): latched. The writer
    # keeps the last 100 changes, not 1: a reliable writer repairs only what its history still
    # holds, so with depth 1 a change that a reader had not acknowledged (its datagram dropped
    # under load, repaired only at the next heartbeat) was replaced by the next one and lost for
    # good -- CI, 2026-12-21: STANDBY missing from the bag, 20 ticks before RECOVERY
    # (test/test_topics_latched.py). A late joiner gets the last 100 changes, the current one last.
    "latched": ("reliable", "transient_local", "keep_last", 100),
}

SENSOR_NAMES = ("t_g", "t_1", "t_2", "t_3", "t_4", "t_cw")
SENSOR_TOPICS = {s: f"{NS}/sensors/{s}" for s in SENSOR_NAMES}
SETPOINT = f"{NS}/setpoint"
TRUTH_T_G = f"{NS}/truth/t_g"
ACTUATORS = f"{NS}/actuators"
FORWARD_POWER = f"{NS}/llrf/forward_power"
LLRF_DETUNING = f"{NS}/llrf/detuning"
LLRF_RF_STATE = f"{NS}/llrf/rf_state"
VALVE_COMMAND = f"{NS}/valve/command"
HEATER_COMMAND = f"{NS}/heater/command"
SHADOW_VALVE_COMMAND = f"{NS}/shadow/valve/command"
MPC_PREDICTION = f"{NS}/mpc/predicted_t_g"
RECORDER_PROGRESS = f"{NS}/recorder/progress"
SUPERVISOR_MODE = f"{NS}/supervisor/mode"
CLOCK = "/clock"
DIAGNOSTICS = "/diagnostics"

ACTUATOR_JOINTS = ("cold_water_valve", "heater", "pump")
VALVE_JOINT = "cold_water_valve"
HEATER_JOINT = "heater"
FORWARD_POWER_JOINT = "forward_power"
CAVITY_POWER_JOINT = "cavity_power"
DETUNING_ANGLE_JOINT = "detuning_angle"
DETUNING_K_JOINT = "detuning_K"
RF_STATE_CODE_JOINT = "rf_state_code"
FIELD_FRACTION_JOINT = "field_fraction"

PLANT = "plant_sim"
LLRF = "llrf_emulator"
CONTROLLERS = ("pid_controller", "mpc_controller")
RECORDER = "mcap_recorder"
SUPERVISOR = "supervisor"
#: the nodes whose valve commands plant_sim applies in the supervised graph (one active at a time)
COMMANDERS = (*CONTROLLERS, SUPERVISOR)

_SENSOR_DOC = {
    "t_g": "gun body temperature, iris sensor T_g (Fig. 4)",
    "t_1": "return water at the gun outlet T_1",
    "t_2": "return water at sensor 2, T_2 = T_1(t - T_d21)",
    "t_3": "heater outlet T_3",
    "t_4": "gun inlet after the mixing valve T_4",
    "t_cw": "cold-water supply T_cw (measured disturbance)",
}

#: the sensors the supervisor's recovery planner reads (issue #11: state reconstruction)
PLANNER_SENSORS = ("t_g", "t_1", "t_3", "t_4", "t_cw")


def _SUP(s: str) -> tuple[str, ...]:
    return (SUPERVISOR,) if s in PLANNER_SENSORS else ()


TOPICS: tuple[Topic, ...] = (
    Topic(CLOCK, "rosgraph_msgs/msg/Clock", "s (sim time)", "1 per tick", "clock", PLANT,
          (LLRF, *CONTROLLERS, SUPERVISOR, RECORDER), "simulation time t_k, published first in each tick"),
    *(Topic(SENSOR_TOPICS[s], "sensor_msgs/msg/Temperature", "degC", "1 per tick", "data", PLANT,
            (*CONTROLLERS, *_SUP(s), RECORDER) if s == "t_g" else ("mpc_controller", *_SUP(s), RECORDER),
            _SENSOR_DOC[s] + "; variance = sensor noise^2 (K^2)") for s in SENSOR_NAMES),
    Topic(SETPOINT, "sensor_msgs/msg/Temperature", "degC", "1 per tick", "data", SUPERVISOR,
          (PLANT, *CONTROLLERS, RECORDER),
          "gun temperature set point T_g,SP: the operator's (ramped), the supervisor's answer to /clock t_k"),
    Topic(TRUTH_T_G, "sensor_msgs/msg/Temperature", "degC", "1 per tick", "data", PLANT,
          (LLRF, RECORDER), "noise-free T_g (evaluation; the LLRF's detuning follows the real cavity)"),
    Topic(ACTUATORS, "sensor_msgs/msg/JointState", "1 (fractions 0..1)", "1 per tick", "data", PLANT,
          (*CONTROLLERS, SUPERVISOR, RECORDER),
          "readback of alpha_v, alpha_h, alpha_p applied over [t_k-1, t_k) (k = 0: initial); names cold_water_valve, heater, pump"),
    Topic(FORWARD_POWER, "sensor_msgs/msg/JointState", "W", "1 per tick (10 RF pulses)", "command", LLRF,
          (PLANT, "mpc_controller", SUPERVISOR, RECORDER), "average forward power P_for over [t_k, t_k+1) (eq. 36), name forward_power; cavity_power = P_for / (1 + tan^2 psi) at the tick's detuning (the MPC's feedforward, variant offset_free_ff)"),
    Topic(LLRF_DETUNING, "sensor_msgs/msg/JointState", "rad; K", "1 per tick (10 RF pulses)", "data", LLRF,
          (RECORDER,), "measured detuning of the tick [t_k, t_k+1): detuning_angle = mean psi over the pulses with RF (eq. 18, from forward/probe phase), detuning_K = tan(psi)/alpha = T_g - T_res; NaN if no pulse had RF"),
    Topic(LLRF_RF_STATE, "sensor_msgs/msg/JointState", "1 (code; fraction 0..1)", "1 per tick", "data", LLRF,
          (SUPERVISOR, RECORDER), "RF state of the tick's last pulse: rf_state_code 0 off, 1 on, 2 tripped, 3 restarting; field_fraction = amplitude set point 0..1 (restart ramp)"),
    Topic(VALVE_COMMAND, "sensor_msgs/msg/JointState", "1 (fraction 0..1)", "1 per tick", "command",
          "pid_controller or mpc_controller or supervisor", (PLANT, RECORDER),
          "cold-water valve command alpha_v answering the measurements stamped t_k; frame_id = the commander "
          "(the active one of the supervisor's mode)"),
    Topic(HEATER_COMMAND, "sensor_msgs/msg/JointState", "1 (fraction 0..1 of 6 kW)", "1 per tick", "command",
          SUPERVISOR, (PLANT, RECORDER),
          "heater command alpha_h answering /clock t_k, joint heater; applied only from plant_sim's "
          "heater_commander (frame_id), checked like the valve (non-finite rejected, clamped, slew limit "
          "max_heater_step); without a heater_commander the scenario's heater"),
    Topic(SHADOW_VALVE_COMMAND, "sensor_msgs/msg/JointState", "1 (fraction 0..1)", "1 per replayed tick",
          "command", "pid_controller or mpc_controller (shadow mode)", (RECORDER,),
          "valve command the shadow controller would have given (rfgun replay; never applied)"),
    Topic(MPC_PREDICTION, "std_msgs/msg/Float64MultiArray", "degC", "1 per tick", "data", "mpc_controller",
          (RECORDER,), "MPC predicted T_g over the horizon, t_k+1 .. t_k+Hp (one sample per Ts)"),
    Topic(RECORDER_PROGRESS, "rosgraph_msgs/msg/Clock", "s (sim time)", "every progress_every_ticks ticks",
          "command", RECORDER, (PLANT, RECORDER),
          "the last /clock the recorder has written to the bag: the plant's lockstep flow control keeps the "
          "graph at most recorder_window_ticks ahead of it"),
    Topic(SUPERVISOR_MODE, "std_msgs/msg/String", "-", "on change", "latched", SUPERVISOR, ("mpc_controller", RECORDER),
          "the mode in effect: the operator's AUTO, BACKUP, MANUAL or HOLD, or the supervisor's own STANDBY, "
          "RECOVERY or STARTUP (issue #11; latched: a late joiner gets the current one)"),
    Topic(DIAGNOSTICS, "diagnostic_msgs/msg/DiagnosticArray", "-", "every diagnostics_period_s", "diagnostics",
          "every node", (SUPERVISOR, RECORDER), "health and figures of each node; the supervisor's audit"),
)

TOPIC_BY_NAME = {t.name: t for t in TOPICS}

EPICS_GATEWAY = "epics_gateway"
#: nodes that run only on request, with the topics they subscribe to (the ``subscribers`` of
#: TOPICS are the nodes of every run: a graph check waits for them). The EPICS gateway (``rfgun
#: sim --epics-port``, launch ``epics_port:=PORT``) with the shipped PV map config/epics_pvs.yaml
#: (test/bridge/test_bridge_sim_epics.py checks this against the map and msg_conventions.md);
#: /clock because it runs on sim time in the graph.
OPTIONAL_SUBSCRIPTIONS: dict[str, tuple[str, ...]] = {
    EPICS_GATEWAY: (CLOCK, *SENSOR_TOPICS.values(), SETPOINT, TRUTH_T_G, ACTUATORS, FORWARD_POWER, LLRF_DETUNING,
                    LLRF_RF_STATE, VALVE_COMMAND, DIAGNOSTICS),
}


def qos(kind: str):
    """rclpy QoSProfile for a QOS_PROFILES key (imports rclpy)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    rel, dur, hist, depth = QOS_PROFILES[kind]
    return QoSProfile(
        reliability=ReliabilityPolicy.RELIABLE if rel == "reliable" else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.VOLATILE if dur == "volatile" else DurabilityPolicy.TRANSIENT_LOCAL,
        history=HistoryPolicy.KEEP_LAST if hist == "keep_last" else HistoryPolicy.KEEP_ALL,
        depth=depth)


def recorder_qos(kind: str):
    """The recorder's subscription QoS for a QOS_PROFILES kind: the publishers' reliability and
    durability, history KEEP_ALL (a reader never overwrites a sample the recorder has not yet
    written). ``RFGUN_LEGACY_RECORDER_QOS=1`` restores the KEEP_LAST reader of before the fix
    (only for the stress test that reproduces the loss, test/faults/test_faults_recorder_load.py)."""
    import os

    from rclpy.qos import HistoryPolicy
    prof = qos(kind)
    if os.environ.get("RFGUN_LEGACY_RECORDER_QOS") != "1":
        prof.history = HistoryPolicy.KEEP_ALL
    return prof


def topic_qos(name: str):
    return qos(TOPIC_BY_NAME[name].qos)


def msg_class(type_name: str):
    """The Python message class of ``pkg/msg/Name`` (imports the ROS message package)."""
    pkg, _, cls = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), cls)


# ---- stamps ------------------------------------------------------------------------------------
def ns_to_stamp(t_ns: int):
    from builtin_interfaces.msg import Time
    return Time(sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))


def stamp_to_ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def seconds_to_ns(t_s: float) -> int:
    return int(round(t_s * 1e9))


# ---- message builders --------------------------------------------------------------------------
def temperature(t_ns: int, value_degC: float, variance_K2: float, frame_id: str):
    from sensor_msgs.msg import Temperature
    m = Temperature()
    m.header.stamp = ns_to_stamp(t_ns)
    m.header.frame_id = frame_id
    m.temperature = float(value_degC)
    m.variance = float(variance_K2)
    return m


def joint_state(t_ns: int, names, positions, frame_id: str = ""):
    from sensor_msgs.msg import JointState
    m = JointState()
    m.header.stamp = ns_to_stamp(t_ns)
    m.header.frame_id = frame_id
    m.name = list(names)
    m.position = [float(p) for p in positions]
    return m


def joint_value(msg, name: str) -> float | None:
    """Position of joint ``name`` in a JointState, or None if absent/malformed."""
    try:
        return float(msg.position[list(msg.name).index(name)])
    except (ValueError, IndexError):
        return None
