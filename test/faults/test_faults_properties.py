"""Property-based robustness (hypothesis): arbitrary input never crashes a config loader or a
node callback, and never corrupts the state the fault handling relies on.

* Config loaders (scenario, plant parameters, MPC and PID tuning, the plant's ``sensor_faults``):
  any YAML-like document either loads or raises ConfigError -- no other exception.
* Node callbacks, called in-process on real node objects (rclpy, no peer needed): plant_sim's
  valve / forward-power callbacks and the PID controller's temperature / actuator callbacks with
  arbitrary stamps, names and values (NaN, inf, huge, empty, duplicate names). Invariants: no
  exception; the plant never holds a non-finite or out-of-range valve answer or a non-finite /
  negative power; every command the controller publishes is finite and in [0, 1].
"""
from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rfgun_ros.control.config import mpc_config_from_mapping, pid_gains_from_mapping
from rfgun_ros.errors import ConfigError
from rfgun_ros.model.parameters import params_from_mapping
from rfgun_ros.scenario import scenario_from_mapping

FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**12, 10**12),
                    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12))
KEYS = ["format", "name", "duration_s", "control_period_s", "seed", "llrf_model", "sensor_noise_std_K",
        "cold_water_degC", "type", "value", "time_s", "amplitude", "gains", "kp_per_K", "ti_s", "u_max",
        "horizons", "prediction", "weights", "q_per_mK2", "constraints", "valve_max", "variant", "variants",
        "parameters", "unit", "source", "water_density_kg_m3", "estimator", "solver", "plant_mismatch"]
keys = st.one_of(st.sampled_from(KEYS), st.text(max_size=8))
docs = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                     st.dictionaries(keys, inner, max_size=6)), max_leaves=20)


def _loads_or_config_error(fn, doc):
    try:
        fn(doc)
    except ConfigError:
        pass


@FAST
@given(docs)
def test_scenario_loader_total(doc):
    _loads_or_config_error(lambda d: scenario_from_mapping(d), doc)


@FAST
@given(st.dictionaries(keys, docs, max_size=5))
def test_mpc_loader_total(doc):
    _loads_or_config_error(lambda d: mpc_config_from_mapping(d), doc)


@FAST
@given(docs)
def test_pid_loader_total(doc):
    _loads_or_config_error(lambda d: pid_gains_from_mapping(d), doc)


@FAST
@given(st.dictionaries(keys, docs, max_size=4))
def test_plant_params_loader_total(doc):
    _loads_or_config_error(lambda d: params_from_mapping(d), doc)


@FAST
@given(st.text(alphabet=st.sampled_from(list("t_g1234cw:;.-naifrozedpoutgeinf ")), max_size=40))
def test_sensor_fault_spec_total(text):
    from rfgun_ros.nodes.plant_sim import parse_sensor_faults
    try:
        out = parse_sensor_faults(text)
    except ConfigError:
        return
    for sensor, kind, t0, t1 in out:
        assert 0 <= t0 < t1 and math.isfinite(t1)


# ---- node callbacks ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def rclpy_ctx():
    import rclpy
    rclpy.init()
    yield rclpy
    rclpy.try_shutdown()


stamps = st.tuples(st.integers(0, 2**31 - 1), st.integers(0, 10**9 - 1))
values = st.floats(allow_nan=True, allow_infinity=True)
names = st.lists(st.sampled_from(["cold_water_valve", "forward_power", "heater", "pump", "", "x"]), max_size=4)


def _joint(stamp, nm, pos, frame=""):
    from sensor_msgs.msg import JointState
    m = JointState()
    m.header.stamp.sec, m.header.stamp.nanosec = stamp
    m.header.frame_id = frame
    m.name = nm
    m.position = pos
    return m


@pytest.fixture(scope="module")
def plant(rclpy_ctx, tmp_path_factory):
    import yaml
    from rclpy.parameter import Parameter
    from rfgun_ros.nodes.plant_sim import PlantSim
    scn = tmp_path_factory.mktemp("prop") / "p.yaml"
    scn.write_text(yaml.safe_dump({"format": "rfgun_ros/scenario/1", "name": "p", "duration_s": 100000,
                                   "seed": 1, "cold_water_degC": 40.0}))

    class Plant(PlantSim):
        def __init__(self):
            import rclpy.node
            orig = rclpy.node.Node.__init__

            def init(node_self, name, **kw):
                orig(node_self, name, parameter_overrides=[Parameter("scenario", value=str(scn)),
                                                           Parameter("controller_node", value="ctrl")], **kw)
            rclpy.node.Node.__init__ = init
            try:
                super().__init__()
            finally:
                rclpy.node.Node.__init__ = orig
    node = Plant()
    node.controller = "ctrl"
    node._publish_tick()
    yield node
    node.destroy_node()


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.data())
def test_plant_callbacks_never_crash_or_apply_garbage(plant, data):
    t_ns = plant._t_ns()
    stamp = data.draw(st.one_of(stamps, st.just((t_ns // 10**9, t_ns % 10**9))))
    nm = data.draw(names)
    pos = data.draw(st.lists(values, min_size=0, max_size=len(nm) + 1))
    frame = data.draw(st.sampled_from(["ctrl", "ctrl", "intruder", ""]))
    which = data.draw(st.sampled_from(["valve", "pfor"]))
    before = dict(plant.counts)
    k_before = plant.runner.k
    msg = _joint(stamp, nm, pos, frame)
    try:
        (plant._on_valve if which == "valve" else plant._on_pfor)(msg)
    except (ValueError, AssertionError) as exc:   # rclpy rejects a malformed message at construction
        raise AssertionError(f"callback raised {exc!r}") from exc
    assert all(plant.counts[k] >= before[k] for k in before)
    assert plant.runner.k in (k_before, k_before + 1)
    valve, pfor = plant.ans.value["valve_command"], plant.ans.value["forward_power"]
    if valve is not None:
        assert math.isfinite(valve) and 0.0 <= valve <= 1.0
    if pfor is not None:
        assert math.isfinite(pfor) and pfor >= 0.0
    assert math.isfinite(plant.last_valve) and 0.0 <= plant.last_valve <= 1.0
    assert math.isfinite(plant.runner.sim.x[0])


def _capture(node, pub_attr: str) -> list:
    """Wrap ``node.publish`` so the positions sent on ``node.<pub_attr>`` are collected."""
    sent = []
    orig = node.publish

    def publish(pub, msg):
        if pub is getattr(node, pub_attr):
            sent.append(list(msg.position))
        orig(pub, msg)
    node.publish = publish
    return sent


@pytest.fixture(scope="module")
def pid(rclpy_ctx):
    from rfgun_ros.nodes.pid_controller import PidControllerNode
    node = PidControllerNode()
    node.published_cmds = _capture(node, "pub_cmd")
    yield node
    node.destroy_node()


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.data())
def test_controller_callbacks_never_crash_or_command_garbage(pid, data):
    from sensor_msgs.msg import Temperature
    k = data.draw(st.integers(0, 50))
    stamp = (k, 0)
    kind = data.draw(st.sampled_from(["t_g", "setpoint", "actuators"]))
    if kind == "actuators":
        nm = data.draw(st.lists(st.sampled_from(["cold_water_valve", "heater", "pump", "z"]), max_size=4))
        msg = _joint(stamp, nm, data.draw(st.lists(values, min_size=len(nm), max_size=len(nm))))
        pid._on_act(msg)
    else:
        m = Temperature()
        m.header.stamp.sec, m.header.stamp.nanosec = stamp
        m.temperature = data.draw(st.one_of(values, st.floats(61.3, 61.4)))
        m.variance = data.draw(st.one_of(values, st.just(1e-6)))
        pid._on_temp(kind, m)
    pid._check_pending()
    for cmd in pid.published_cmds:
        assert len(cmd) == 1 and math.isfinite(cmd[0]) and 0.0 <= cmd[0] <= 1.0, cmd


def _temperature(stamp, value, variance=1e-6):
    from sensor_msgs.msg import Temperature
    m = Temperature()
    m.header.stamp.sec, m.header.stamp.nanosec = stamp
    m.temperature = value
    m.variance = variance
    return m


@pytest.fixture(scope="module")
def llrf(rclpy_ctx):
    from rfgun_ros.nodes.llrf_emulator import LlrfEmulator
    node = LlrfEmulator()
    node.sent = _capture(node, "pub")
    yield node
    node.destroy_node()


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.data())
def test_llrf_callbacks_never_crash_or_publish_garbage(llrf, data):
    """Arbitrary temperatures and stamps on the LLRF's inputs: no exception, and every answer it
    publishes is a finite, non-negative power no larger than the klystron limit."""
    k = data.draw(st.integers(0, 40))
    value = data.draw(st.one_of(values, st.floats(61.3, 61.4)))
    llrf._on_tg(_temperature((k, 0), value))   # (the LLRF answers the true T_g alone: no set point)
    p_max = llrf.runner.params.klystron_max_power_W
    for p_for, p_cav in llrf.sent:
        assert math.isfinite(p_for) and 0.0 <= p_for <= p_max * (1 + 1e-12), (p_for, p_cav)
        assert math.isfinite(p_cav) and 0.0 <= p_cav <= p_for * (1 + 1e-12), (p_for, p_cav)


@pytest.fixture(scope="module")
def mpc_node(rclpy_ctx):
    from rfgun_ros.nodes.mpc_controller import MpcControllerNode
    node = MpcControllerNode()
    node.published_cmds = _capture(node, "pub_cmd")
    yield node
    node.destroy_node()


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.data())
def test_mpc_node_callbacks_never_crash_or_command_garbage(mpc_node, data):
    """Arbitrary values on every input of the MPC node (all sensors, set point, actuators, the
    LLRF's answer fed forward): no exception, and every command it publishes is a finite valve
    position in [0, 1]."""
    k = data.draw(st.integers(0, 30))
    kind = data.draw(st.sampled_from(["t_g", "t_1", "t_2", "t_3", "t_4", "t_cw", "setpoint", "actuators", "llrf"]))
    if kind in ("actuators", "llrf"):
        names = ["cold_water_valve", "heater", "pump", "z"] if kind == "actuators" else \
            ["forward_power", "cavity_power", "z"]
        nm = data.draw(st.lists(st.sampled_from(names), max_size=4))
        msg = _joint((k, 0), nm, data.draw(st.lists(values, min_size=len(nm), max_size=len(nm))))
        (mpc_node._on_act if kind == "actuators" else mpc_node._on_llrf)(msg)
    else:
        mpc_node._on_temp(kind, _temperature((k, 0), data.draw(st.one_of(values, st.floats(40.0, 62.0)))))
    mpc_node._check_pending()
    for cmd in mpc_node.published_cmds:
        assert len(cmd) == 1 and math.isfinite(cmd[0]) and 0.0 <= cmd[0] <= 1.0, cmd


def test_llrf_and_mpc_fixtures_answer_a_valid_tick(llrf, mpc_node):
    """The property tests above are not vacuous: a complete valid tick gets exactly one answer."""
    n0 = len(llrf.sent)
    llrf._on_tg(_temperature((1000, 0), 61.35))
    assert len(llrf.sent) == n0 + 1
    m0 = len(mpc_node.published_cmds)
    for s, v in (("t_g", 61.35), ("t_1", 57.37), ("t_2", 57.37), ("t_3", 57.48), ("t_4", 53.42),
                 ("t_cw", 40.0), ("setpoint", 61.35)):
        mpc_node._on_temp(s, _temperature((1000, 0), v))
    mpc_node._on_act(_joint((1000, 0), ["cold_water_valve", "heater", "pump"], [0.4237, 0.1, 0.7]))
    mpc_node._check_pending()
    assert len(mpc_node.published_cmds) == m0       # the shipped variant also waits for the LLRF
    mpc_node._on_llrf(_joint((1000, 0), ["forward_power", "cavity_power"], [30000.0, 30000.0]))
    assert len(mpc_node.published_cmds) == m0 + 1


# ---- mcap_recorder: raw bytes on arbitrary topics -------------------------------------------
#: topic types the recorder can record (installed) and ones it must skip (missing, malformed,
#: not a message, an attribute of a message module that is not a class)
GOOD_TYPES = ["std_msgs/msg/String", "sensor_msgs/msg/Temperature", "diagnostic_msgs/msg/DiagnosticArray",
              "sensor_msgs/msg/JointState"]
BAD_TYPES = ["std_msgs/msg/Nope", "nope_msgs/msg/X", "std_msgs/srv/String", "std_msgs/String", "std_msgs",
             "std_msgs/msg/__name__", "std_msgs/msg/_string", "", ".x/msg/Y", "os/msg/path"]
STRICT_NAME = r"/[a-z][a-z0-9_]{0,6}(/[a-z][a-z0-9]{0,6}){0,2}"
graph_names = st.one_of(st.from_regex(STRICT_NAME, fullmatch=True), st.text(max_size=10).map(lambda s: "/" + s),
                        st.sampled_from(["/rosout", "/parameter_events", "/a//b", "/~x", "/{x}", "/9"]))
graph_types = st.one_of(st.sampled_from(GOOD_TYPES + BAD_TYPES), st.text(max_size=16))
graphs = st.lists(st.tuples(graph_names, st.lists(graph_types, max_size=2)), max_size=6)
raw_msgs = st.lists(st.tuples(st.integers(0, 50), st.binary(max_size=200)), max_size=40)


@pytest.fixture(scope="module")
def recorder_run(rclpy_ctx, tmp_path_factory):
    """run(graph, msgs, tamper=None) -> messages recorded: an in-process mcap_recorder (its own
    bag, chunk_size 256 so chunks fill up) that sees ``graph`` as the topic list, gets each
    ``(i, data)`` of ``msgs`` through the subscription callback of its i-th (mod n) recorded topic,
    is shut down like at SIGINT, and is checked: every message handed to a callback is in the bag
    exactly once, byte for byte, in order; the bag is complete (summary) and the stats file counts
    what it holds; a topic that appears once with a good name and an installed type is recorded,
    one with a bad type is not."""
    import itertools
    import json
    import re
    from collections import Counter

    from rclpy.parameter import Parameter
    from rfgun_ros.bag import bag_info, read_raw, read_raw_tolerant
    from rfgun_ros.nodes.mcap_recorder import McapRecorder

    root = tmp_path_factory.mktemp("recorder_prop")
    serial = itertools.count()

    class Recorder(McapRecorder):
        fake_graph: list = []

        def get_topic_names_and_types(self, no_demangle=False):
            return list(self.fake_graph)

    def run(graph, msgs, tamper=None) -> int:
        k = next(serial)
        bag, stats = root / f"r{k}.mcap", root / f"r{k}.json"
        Recorder.fake_graph = graph
        node = Recorder(parameter_overrides=[Parameter("output", value=str(bag)),
                                             Parameter("stats_file", value=str(stats)),
                                             Parameter("chunk_size", value=256)])
        try:
            if tamper is not None:
                tamper(node.writer)
            recorded = [n for n, sub in node.subs.items() if sub is not None]
            sent = []
            for i, data in msgs:
                if recorded:
                    name = recorded[i % len(recorded)]
                    node.subs[name].callback(data)
                    sent.append((name, data))
            node.shutdown_hook()
        finally:
            node.destroy_node()
        # which topics: decided independently of the node's code for the unambiguous entries
        once = Counter(n for n, _t in graph)
        for name, types in graph:
            if once[name] == 1 and len(types) == 1 and name != "/parameter_events":
                # (the node's own /rosout (Log) and /diagnostics cannot take another type in its process)
                own = {"/rosout": "rcl_interfaces/msg/Log", "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray"}
                if re.fullmatch(STRICT_NAME, name) and types[0] in GOOD_TYPES and own.get(name, types[0]) == types[0]:
                    assert name in recorded, (name, types)
                if types[0] in BAD_TYPES:
                    assert name not in recorded, (name, types)
        got = [(t, d) for t, _ty, _lt, _pt, d in read_raw_tolerant(str(bag))]
        assert got == sent
        assert Counter((t, d) for t, _ty, _lt, _pt, d in read_raw(str(bag))) == Counter(sent)
        info = bag_info(str(bag))
        assert info["complete"] and info["message_count"] == len(sent)
        assert set(info["topics"]) == set(recorded)
        st_doc = json.loads(stats.read_text())
        assert st_doc["recorded"] == {n: sum(1 for t, _d in sent if t == n) for n in recorded}
        assert st_doc["received"] == len(sent) and st_doc["dropped_after_error"] == 0
        assert st_doc["write_error"] is None
        bag.unlink()
        return len(sent)
    return run


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(graphs, raw_msgs)
def test_recorder_callback_writes_every_message_once(recorder_run, graph, msgs):
    """Arbitrary topic lists (names and types as a DDS graph could announce them) and arbitrary
    raw payloads through the recorder's subscription callbacks: no exception; every message is in
    the (complete) bag exactly once, byte for byte, in arrival order; the stats count it."""
    recorder_run(graph, msgs)


def test_recorder_property_check_is_not_vacuous(recorder_run):
    """The check above records messages, and fails when a message is written twice or lost."""
    graph = [("/a", ["std_msgs/msg/String"]), ("/b", ["sensor_msgs/msg/Temperature"]), ("/c", ["nope/msg/X"])]
    msgs = [(i, bytes([i]) * (i * 7)) for i in range(30)]
    assert recorder_run(graph, msgs) == 30

    def twice(writer):
        orig = writer.write_raw

        def write_raw(topic, data, **kw):
            orig(topic, data, **kw)
            orig(topic, data, **kw)
        writer.write_raw = write_raw

    def lose_one(writer):
        orig, seen = writer.write_raw, []

        def write_raw(topic, data, **kw):
            seen.append(topic)
            if len(seen) != 17:
                orig(topic, data, **kw)
        writer.write_raw = write_raw

    for tamper in (twice, lose_one):
        with pytest.raises(AssertionError):
            recorder_run(graph, msgs, tamper)
