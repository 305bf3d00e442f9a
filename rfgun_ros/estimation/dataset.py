"""Measurement data sets for identification: bags <-> aligned arrays on the sample grid.

A :class:`Dataset` holds N samples at ``t_k = t_0 + k dt`` (dt about 1 s at FLASH, Sec. 4):
the six temperatures (degC, measured at t_k), the set point (degC), the applied actuator
fractions and the average forward power (W), both acting over [t_k, t_k+1) (row k of the
model inputs).

Bag conventions (topics: ``rfgun_ros/topics.py``, as ``plant_sim`` publishes them):

* ``/rfgun/actuators`` stamped t_k is the **readback**: the positions applied over
  [t_k-1, t_k) (for k = 0 the initial ones). Row k of the Dataset is therefore the readback
  stamped t_k+1; the last row takes the valve command stamped t_N-1 (clamped to [0, 1]) if the
  bag has one, else it holds the last readback.
* ``/rfgun/valve/command`` stamped t_k is applied over [t_k, t_k+1).
* ``/rfgun/llrf/forward_power`` stamped t_k is the average over [t_k, t_k+1).

Reading needs no rclpy (:func:`rfgun_ros.bag.read_messages`); :func:`write_bag` builds the
messages with the ROS message classes and encodes them with ``mcap_ros2``'s CDR encoder, which
zero-fills the alignment padding (rclpy's serializer leaves it uninitialised), so the same
data give the same bytes.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from rfgun_ros import topics as T
from rfgun_ros.bag import read_messages
from rfgun_ros.errors import BagError

log = logging.getLogger(__name__)

SENSORS = T.SENSOR_NAMES                      # t_g, t_1, t_2, t_3, t_4, t_cw
#: signals a Dataset carries: name -> (unit, description)
SIGNALS = {
    "t_g": ("degC", "gun body T_g"), "t_1": ("degC", "return water T_1"), "t_2": ("degC", "T_2"),
    "t_3": ("degC", "heater outlet T_3"), "t_4": ("degC", "gun inlet T_4"), "t_cw": ("degC", "cold water T_cw"),
    "setpoint": ("degC", "set point T_g,SP"), "valve": ("1", "applied alpha_v over [t_k, t_k+1)"),
    "heater": ("1", "applied alpha_h"), "pump": ("1", "applied alpha_p"),
    "forward_power": ("W", "average P_for over [t_k, t_k+1)"),
}
REQUIRED = tuple(SIGNALS)
#: optional: the cavity power in forward-power units, P_for cos^2 psi = P_for / (1 + tan^2 psi)
#: (eqs. (15), (19)): what an amplitude-loop LLRF holds, measured by its probe channel; carried
#: as a second joint of the forward-power JointState
CAVITY_POWER_JOINT = "cavity_power"
OPTIONAL = {"cavity_power": ("W", "cavity power P_for cos^2 psi over [t_k, t_k+1) (LLRF probe)")}
#: the shortest data set accepted: a few tank time constants plus the loop delay, s
MIN_DURATION_S = 1200.0


@dataclass
class Dataset:
    """Aligned samples; every signal array is (N,). ``variance`` holds sensor noise^2 (K^2)."""

    t_s: np.ndarray
    signals: dict[str, np.ndarray]
    variance: dict[str, float] = field(default_factory=dict)
    truth_t_g: np.ndarray | None = None
    source: str = ""
    t0_ns: int = 0                     # absolute time of t_s = 0 (ns since the epoch or sim start)

    @property
    def n(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def dt_s(self) -> float:
        return float(np.median(np.diff(self.t_s)))

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0]) if self.n else 0.0

    def __getitem__(self, name: str) -> np.ndarray:
        return self.signals[name]

    def inputs(self) -> np.ndarray:
        """Model inputs (N, 6) of eq. (34): T_sp, P_for, alpha_h, alpha_v, T_cw, alpha_p."""
        s = self.signals
        return np.column_stack([s["setpoint"], s["forward_power"], s["heater"], s["valve"], s["t_cw"], s["pump"]])

    def outputs(self) -> np.ndarray:
        """Measured (5, N): T_g, T_1, T_2, T_3, T_4 in degC."""
        return np.vstack([self.signals[k] for k in ("t_g", "t_1", "t_2", "t_3", "t_4")])

    def first_outputs(self) -> tuple[float, ...]:
        return tuple(float(self.signals[k][0]) for k in ("t_g", "t_1", "t_2", "t_3", "t_4"))

    def slice(self, start: int, stop: int) -> "Dataset":
        return Dataset(self.t_s[start:stop].copy(), {k: v[start:stop].copy() for k, v in self.signals.items()},
                       dict(self.variance), None if self.truth_t_g is None else self.truth_t_g[start:stop].copy(),
                       self.source, self.t0_ns)

    def check(self, min_duration_s: float = MIN_DURATION_S) -> None:
        """Raise :class:`BagError` for missing signals, gaps, non-finite values or too little data."""
        where = self.source or "data set"
        missing = [k for k in REQUIRED if k not in self.signals]
        if missing:
            raise BagError(f"{where}: missing signal(s) " + ", ".join(f"{k} [{SIGNALS[k][0]}]" for k in missing))
        if self.n < 3:
            raise BagError(f"{where}: {self.n} samples; identification needs at least "
                           f"{min_duration_s:.0f} s of data at about 1 s")
        d = np.diff(self.t_s)
        dt = float(np.median(d))
        bad = np.flatnonzero(np.abs(d - dt) > 0.05 * dt)
        if bad.size:
            raise BagError(f"{where}: sampling not uniform (dt = {dt} s): {bad.size} gap(s)/jitter, first at "
                           f"t = {self.t_s[bad[0]]:.3f} s (step {d[bad[0]]:.3f} s); split the data at gaps")
        if self.duration_s < min_duration_s:
            raise BagError(f"{where}: only {self.duration_s:.0f} s of data; identification needs at least "
                           f"{min_duration_s:.0f} s (tank time constant ~143 s, loop delay ~30 s)")
        for k in REQUIRED:
            v = self.signals[k]
            if not np.all(np.isfinite(v)):
                raise BagError(f"{where}: signal {k} [{SIGNALS[k][0]}] has {int(np.sum(~np.isfinite(v)))} "
                               f"non-finite sample(s)")
        if np.any(self.signals["pump"] <= 0):
            raise BagError(f"{where}: pump signal alpha_p must stay > 0 (no circuit flow otherwise)")


def _stamp_ns(msg, log_time_ns: int) -> int:
    try:
        return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
    except AttributeError:
        return int(log_time_ns)


def load_bag(path: str | Path, *, min_duration_s: float = MIN_DURATION_S) -> Dataset:
    """Read one bag into a :class:`Dataset` aligned on the T_g sample stamps.

    Topics and message types: ``rfgun_ros/topics.py``. Raises :class:`BagError` naming the
    topic that is missing or short, and for gaps or too little data.
    """
    path = str(path)
    wanted = {**{T.SENSOR_TOPICS[s]: s for s in SENSORS}, T.SETPOINT: "setpoint", T.ACTUATORS: "actuators",
              T.FORWARD_POWER: "forward_power", T.TRUTH_T_G: "truth", T.VALVE_COMMAND: "command"}
    series: dict[str, dict[int, float]] = {k: {} for k in (*SENSORS, "setpoint", "valve", "heater", "pump",
                                                           "forward_power", "truth", "command",
                                                           "cavity_power")}
    variance: dict[str, list[float]] = {s: [] for s in SENSORS}
    for topic, _type, log_ns, msg in read_messages(path, topics=list(wanted)):
        key = wanted[topic]
        t_ns = _stamp_ns(msg, log_ns)
        if key == "actuators":
            for joint, name in zip(T.ACTUATOR_JOINTS, ("valve", "heater", "pump")):
                v = T.joint_value(msg, joint)
                if v is not None:
                    series[name][t_ns] = v
        elif key == "forward_power":
            v = T.joint_value(msg, T.FORWARD_POWER_JOINT)
            if v is not None:
                series["forward_power"][t_ns] = v
            v = T.joint_value(msg, CAVITY_POWER_JOINT)
            if v is not None:
                series["cavity_power"][t_ns] = v
        elif key == "command":
            v = T.joint_value(msg, T.VALVE_JOINT)
            if v is not None:
                series["command"][t_ns] = v
        else:
            series[key][t_ns] = float(msg.temperature)
            if key in variance:
                variance[key].append(float(msg.variance))
    topic_of = {**{s: T.SENSOR_TOPICS[s] for s in SENSORS}, "setpoint": T.SETPOINT,
                "valve": f"{T.ACTUATORS} ({T.ACTUATOR_JOINTS[0]})", "heater": f"{T.ACTUATORS} ({T.ACTUATOR_JOINTS[1]})",
                "pump": f"{T.ACTUATORS} ({T.ACTUATOR_JOINTS[2]})",
                "forward_power": f"{T.FORWARD_POWER} ({T.FORWARD_POWER_JOINT})"}
    empty = [topic_of[k] for k in REQUIRED if not series[k]]
    if empty:
        raise BagError(f"bag {path}: no messages on " + ", ".join(empty) + " (needed for identification)")
    grid = np.array(sorted(series["t_g"]), dtype=np.int64)
    signals = {}
    keep = np.ones(grid.shape[0], dtype=bool)
    for k in REQUIRED:
        d = series[k]
        vals = np.array([d.get(int(t), np.nan) for t in grid])
        if k in ("valve", "heater", "pump") and vals.size:
            # readback stamped t_k+1 = applied over [t_k, t_k+1); last row: command or hold
            last = vals[-1]
            if k == "valve" and int(grid[-1]) in series["command"]:
                c = series["command"][int(grid[-1])]
                last = min(max(c, 0.0), 1.0) if np.isfinite(c) else last
            vals = np.append(vals[1:], last)
        miss = ~np.isfinite(vals)
        if miss.any():
            log.warning("%s: %s has no sample at %d of %d stamps of %s", path, topic_of[k], int(miss.sum()),
                        grid.shape[0], T.SENSOR_TOPICS["t_g"])
        keep &= ~miss
        signals[k] = vals
    # use the longest leading run of complete samples
    if not keep.all():
        first_bad = int(np.argmin(keep))
        if first_bad == 0:
            raise BagError(f"bag {path}: the first sample is incomplete (signals do not share stamps)")
        log.warning("%s: truncating at the first incomplete sample (t = %.3f s)", path, grid[first_bad] * 1e-9)
        grid = grid[:first_bad]
        signals = {k: v[:first_bad] for k, v in signals.items()}
    if series["cavity_power"]:
        cp = np.array([series["cavity_power"].get(int(t), np.nan) for t in grid])
        if np.all(np.isfinite(cp)):
            signals["cavity_power"] = cp
        else:
            log.warning("%s: %s has gaps; not used", path, CAVITY_POWER_JOINT)
    truth = None
    if series["truth"]:
        tv = np.array([series["truth"].get(int(t), np.nan) for t in grid])
        truth = tv if np.all(np.isfinite(tv)) else None
    ds = Dataset((grid - grid[0]) * 1e-9 if grid.size else grid.astype(float), signals,
                 {k: float(np.median(v)) for k, v in variance.items() if v}, truth, path,
                 int(grid[0]) if grid.size else 0)
    ds.check(min_duration_s)
    return ds


def load_bags(paths: Iterable[str | Path], *, min_duration_s: float = MIN_DURATION_S) -> list[Dataset]:
    return [load_bag(p, min_duration_s=min_duration_s) for p in paths]


def write_bag(ds: Dataset, path: str | Path, *, t0_ns: int = 0, valve_command: Sequence[float] | None = None,
              overwrite: bool = False) -> int:
    """Write ``ds`` as a bag with the node graph's topics; returns the message count.

    Row k's actuators (applied over [t_k, t_k+1)) go out as the readback stamped t_k+1; the
    readback stamped t_0 repeats row 0 (initial positions). Needs the ROS message classes.
    """
    s = ds.signals
    act = np.column_stack([s["valve"], s["heater"], s["pump"]])
    readback = np.vstack([act[:1], act[:-1]])
    return write_topics(path, t0_ns + np.array([T.seconds_to_ns(float(t)) for t in ds.t_s], dtype=np.int64),
                        {k: s[k] for k in SENSORS}, s["setpoint"], readback, s["forward_power"],
                        variance=ds.variance, truth_t_g=ds.truth_t_g, valve_command=valve_command,
                        cavity_power_W=s.get("cavity_power"), overwrite=overwrite)


def _encoder(type_name: str):
    """CDR encoder of ``pkg/msg/Name`` that zero-fills padding (mcap_ros2)."""
    from mcap_ros2._dynamic import serialize_dynamic

    from rfgun_ros.bag import message_definition
    return serialize_dynamic(type_name, message_definition(type_name))[type_name]


def write_topics(path: str | Path, t_ns: np.ndarray, sensors: dict[str, np.ndarray], setpoint: np.ndarray,
                 actuators_readback: np.ndarray, forward_power_W: np.ndarray, *,
                 variance: dict[str, float] | None = None, truth_t_g: np.ndarray | None = None,
                 valve_command: Sequence[float] | None = None, cavity_power_W: np.ndarray | None = None,
                 overwrite: bool = False) -> int:
    """Write the identification topics at stamps ``t_ns`` (N,) int ns; returns the message count.

    ``sensors``: the six temperatures (N,) degC by name; ``actuators_readback`` (N, 3):
    valve, heater, pump applied over [t_k-1, t_k); ``forward_power_W`` (N,): average over
    [t_k, t_k+1); ``cavity_power_W`` (N,) optional, written as joint ``cavity_power`` of the
    same message. Deterministic bytes (zero-filled CDR padding).
    """
    from rosgraph_msgs.msg import Clock

    from rfgun_ros.bag import BagWriter, qos_profiles_yaml
    variance = variance or {}
    enc_clock = _encoder("rosgraph_msgs/msg/Clock")
    enc_temp = _encoder("sensor_msgs/msg/Temperature")
    enc_joint = _encoder("sensor_msgs/msg/JointState")

    def serialize_message(msg) -> bytes:
        name = type(msg).__name__
        return {"Clock": enc_clock, "Temperature": enc_temp, "JointState": enc_joint}[name](msg)

    def q(kind: str) -> str:
        rel, dur, hist, depth = T.QOS_PROFILES[kind]
        return qos_profiles_yaml(rel, dur, hist, depth)

    with BagWriter(path, overwrite=overwrite) as w:
        w.add_topic(T.CLOCK, "rosgraph_msgs/msg/Clock", q("clock"))
        for sensor in SENSORS:
            w.add_topic(T.SENSOR_TOPICS[sensor], "sensor_msgs/msg/Temperature", q("data"))
        w.add_topic(T.SETPOINT, "sensor_msgs/msg/Temperature", q("data"))
        if truth_t_g is not None:
            w.add_topic(T.TRUTH_T_G, "sensor_msgs/msg/Temperature", q("data"))
        w.add_topic(T.ACTUATORS, "sensor_msgs/msg/JointState", q("data"))
        w.add_topic(T.FORWARD_POWER, "sensor_msgs/msg/JointState", q("command"))
        if valve_command is not None:
            w.add_topic(T.VALVE_COMMAND, "sensor_msgs/msg/JointState", q("command"))
        for k in range(int(t_ns.shape[0])):
            tk = int(t_ns[k])
            clock = Clock()
            clock.clock = T.ns_to_stamp(tk)
            w.write_raw(T.CLOCK, serialize_message(clock), tk)
            for sensor in SENSORS:
                msg = T.temperature(tk, float(sensors[sensor][k]), variance.get(sensor, 0.0), sensor)
                w.write_raw(T.SENSOR_TOPICS[sensor], serialize_message(msg), tk)
            w.write_raw(T.SETPOINT, serialize_message(T.temperature(tk, float(setpoint[k]), 0.0, "setpoint")), tk)
            if truth_t_g is not None:
                w.write_raw(T.TRUTH_T_G, serialize_message(T.temperature(tk, float(truth_t_g[k]), 0.0, "t_g")), tk)
            w.write_raw(T.ACTUATORS, serialize_message(T.joint_state(
                tk, T.ACTUATOR_JOINTS, tuple(float(v) for v in actuators_readback[k]))), tk)
            if cavity_power_W is None:
                pf_msg = T.joint_state(tk, (T.FORWARD_POWER_JOINT,), (float(forward_power_W[k]),))
            else:
                pf_msg = T.joint_state(tk, (T.FORWARD_POWER_JOINT, CAVITY_POWER_JOINT),
                                       (float(forward_power_W[k]), float(cavity_power_W[k])))
            w.write_raw(T.FORWARD_POWER, serialize_message(pf_msg), tk)
            if valve_command is not None:
                w.write_raw(T.VALVE_COMMAND, serialize_message(T.joint_state(
                    tk, (T.VALVE_JOINT,), (float(valve_command[k]),))), tk)
        return w.message_count
