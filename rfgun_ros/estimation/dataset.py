"""Measurement data sets for identification: bags <-> aligned arrays on the sample grid.

A :class:`Dataset` holds N samples at ``t_k = t_0 + k dt`` (dt about 1 s at FLASH, Sec. 4):
the six temperatures (degC, measured at t_k), the set point (degC), the applied actuator
fractions and the average forward power (W), both acting over [t_k, t_k+1) (topics and
conventions: ``rfgun_ros/topics.py``). Reading needs no rclpy (:func:`rfgun_ros.bag.read_messages`);
:func:`write_bag` serializes with rclpy.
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
              T.FORWARD_POWER: "forward_power", T.TRUTH_T_G: "truth"}
    series: dict[str, dict[int, float]] = {k: {} for k in (*SENSORS, "setpoint", "valve", "heater", "pump",
                                                           "forward_power", "truth")}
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
    """Write ``ds`` as a bag with the node graph's topics (imports rclpy); returns the message count."""
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock

    from rfgun_ros.bag import BagWriter, qos_profiles_yaml

    def q(kind: str) -> str:
        rel, dur, hist, depth = T.QOS_PROFILES[kind]
        return qos_profiles_yaml(rel, dur, hist, depth)

    s = ds.signals
    with BagWriter(path, overwrite=overwrite) as w:
        w.add_topic(T.CLOCK, "rosgraph_msgs/msg/Clock", q("clock"))
        for sensor in SENSORS:
            w.add_topic(T.SENSOR_TOPICS[sensor], "sensor_msgs/msg/Temperature", q("data"))
        w.add_topic(T.SETPOINT, "sensor_msgs/msg/Temperature", q("data"))
        if ds.truth_t_g is not None:
            w.add_topic(T.TRUTH_T_G, "sensor_msgs/msg/Temperature", q("data"))
        w.add_topic(T.ACTUATORS, "sensor_msgs/msg/JointState", q("data"))
        w.add_topic(T.FORWARD_POWER, "sensor_msgs/msg/JointState", q("command"))
        if valve_command is not None:
            w.add_topic(T.VALVE_COMMAND, "sensor_msgs/msg/JointState", q("command"))
        for k in range(ds.n):
            t_ns = t0_ns + T.seconds_to_ns(float(ds.t_s[k]))
            clock = Clock()
            clock.clock = T.ns_to_stamp(t_ns)
            w.write_raw(T.CLOCK, serialize_message(clock), t_ns)
            for sensor in SENSORS:
                msg = T.temperature(t_ns, s[sensor][k], ds.variance.get(sensor, 0.0), sensor)
                w.write_raw(T.SENSOR_TOPICS[sensor], serialize_message(msg), t_ns)
            w.write_raw(T.SETPOINT, serialize_message(T.temperature(t_ns, s["setpoint"][k], 0.0, "setpoint")), t_ns)
            if ds.truth_t_g is not None:
                w.write_raw(T.TRUTH_T_G, serialize_message(T.temperature(t_ns, ds.truth_t_g[k], 0.0, "t_g")), t_ns)
            w.write_raw(T.ACTUATORS, serialize_message(T.joint_state(
                t_ns, T.ACTUATOR_JOINTS, (s["valve"][k], s["heater"][k], s["pump"][k]))), t_ns)
            w.write_raw(T.FORWARD_POWER, serialize_message(T.joint_state(
                t_ns, (T.FORWARD_POWER_JOINT,), (s["forward_power"][k],))), t_ns)
            if valve_command is not None:
                w.write_raw(T.VALVE_COMMAND, serialize_message(T.joint_state(
                    t_ns, (T.VALVE_JOINT,), (valve_command[k],))), t_ns)
        return w.message_count
