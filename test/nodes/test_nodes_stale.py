"""Controller nodes skip measurements that arrive stale (stale_after_s): the resent backlog after
a link outage is not worked through (in-process node, callbacks fed directly with the message
info rclpy would pass)."""
from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def pid():
    import rclpy
    # on at start: the node subscribes with the message info (SingleThreadedExecutor)
    rclpy.init(args=["--ros-args", "-p", "stale_after_s:=0.5"])
    from rfgun_ros.nodes.pid_controller import PidControllerNode
    node = PidControllerNode()
    sent = []
    orig = node.publish

    def publish(pub, msg):
        if pub is node.pub_cmd:
            sent.append(msg.header.stamp.sec)
        orig(pub, msg)
    node.publish = publish
    node.sent = sent
    yield node
    node.destroy_node()
    rclpy.try_shutdown()


def _tick(node, k: int, age_s: float) -> None:
    from sensor_msgs.msg import JointState, Temperature
    sent_ns = 1_000_000_000_000 + k * 1_000_000_000
    info = {"source_timestamp": sent_ns, "received_timestamp": sent_ns + int(age_s * 1e9)}
    for key, value in (("t_g", 61.35), ("setpoint", 61.35)):
        m = Temperature()
        m.header.stamp.sec = k
        m.temperature, m.variance = value, 1e-6
        node._on_temp(key, m, info)
    a = JointState()
    a.header.stamp.sec = k
    a.name, a.position = ["cold_water_valve", "heater", "pump"], [0.42, 0.5, 1.0]
    node._on_act(a, info)


def test_stale_measurements_are_skipped_and_counted(pid):
    from rclpy.parameter import Parameter
    assert pid.set_parameters([Parameter("stale_after_s", value=0.5)])[0].successful
    _tick(pid, 0, 0.01)
    _tick(pid, 1, 2.0)       # resent after an outage: 2 s old on arrival
    _tick(pid, 2, 0.6)
    _tick(pid, 3, 0.4)
    assert pid.sent == [0, 3]
    assert pid.stale_messages == 6
    # off (lockstep): every tick is answered, however old
    assert pid.set_parameters([Parameter("stale_after_s", value=0.0)])[0].successful
    _tick(pid, 4, 5.0)
    assert pid.sent == [0, 3, 4]
    assert pid.stale_messages == 6


def test_stale_after_s_is_validated(pid):
    from rclpy.parameter import Parameter
    res = pid.set_parameters([Parameter("stale_after_s", value=-1.0)])[0]
    assert not res.successful and "stale_after_s" in res.reason and "expected a number >= 0" in res.reason


def test_stale_after_s_needs_the_message_info_from_the_start():
    """Started with stale_after_s = 0 the node subscribes without the message info (so that
    rclpy's EventsExecutor can serve it): turning the check on later is refused with the reason.
    A node in sampled timing keeps the SingleThreadedExecutor."""
    import rclpy
    from rclpy.parameter import Parameter
    from rfgun_ros.nodes.common import make_executor
    from rfgun_ros.nodes.pid_controller import PidControllerNode
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = None
    try:
        node = PidControllerNode(context=ctx)
        assert node.message_info is False
        assert type(make_executor(node)).__name__ != "SingleThreadedExecutor"
        res = node.set_parameters([Parameter("stale_after_s", value=0.5)])[0]
        assert not res.successful and "set it at start" in res.reason
        assert node.p("stale_after_s") == 0.0
        node.destroy_node()
        # sampled timing (a timer on sim time, which the EventsExecutor does not keep exactly)
        node = PidControllerNode(context=ctx, parameter_overrides=[Parameter("timing", value="sampled")])
        assert type(make_executor(node)).__name__ == "SingleThreadedExecutor"
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=ctx)
