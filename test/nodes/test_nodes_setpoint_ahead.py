"""Supervisor ``setpoint_ahead`` (lockstep, msg_conventions.md step 2): the set point of t_k+1 is
published as soon as t_k's is, with the value and stamp it would have had at /clock t_k+1, one
per tick and none after the scenario's last tick. In-process nodes (no DDS traffic needed): /clock
is fed to the callback, the published set points are captured. And the planner an operating
supervisor node builds (in-process node, no DDS traffic)."""
from __future__ import annotations

import pytest
import yaml

S = 1_000_000_000
N_TICKS = 40


def _scenario(tmp_path):
    """A set point step at 10 s (ramped at the default 1 mK/s, so the values change every tick)."""
    scn = tmp_path / "sp_step.yaml"
    scn.write_text(yaml.safe_dump({
        "format": "rfgun_ros/scenario/1", "name": "sp_step", "duration_s": N_TICKS, "seed": 1,
        "setpoint_degC": [{"type": "constant", "value": 61.35}, {"type": "step", "time_s": 10.0, "amplitude": 0.02}]}))
    return scn


def _run(scn, ahead: bool, feed) -> list:
    """A set-point-only supervisor (``setpoint_ahead`` = ``ahead``) fed by ``feed(node)``; the set
    points it published: [(stamp ns, degC, frame_id)]. Always shut down."""
    import rclpy

    from rfgun_ros.nodes.supervisor import Supervisor
    rclpy.init(args=["--ros-args", "-p", f"scenario:={scn}", "-p", "manage_controllers:=false",
                     "-p", f"setpoint_ahead:={str(ahead).lower()}"])
    node = None
    try:
        node = Supervisor()
        sent = []
        orig = node.publish

        def publish(pub, msg):
            if pub is node.pub_sp:
                sent.append((msg.header.stamp.sec * S + msg.header.stamp.nanosec, msg.temperature,
                             msg.header.frame_id))
            orig(pub, msg)
        node.publish = publish
        node.sent = sent
        feed(node)
        return sent
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


def _clock(node, k: int) -> None:
    from rosgraph_msgs.msg import Clock
    msg = Clock()
    msg.clock.sec = k
    node._on_clock(msg)


def test_setpoint_of_the_next_tick_goes_out_with_this_one(tmp_path):
    scn = _scenario(tmp_path)
    seen = []

    def feed(node):
        for k in range(N_TICKS):
            before = len(node.sent)
            _clock(node, k)
            seen.append([t for t, _v, _w in node.sent[before:]])
        _clock(node, N_TICKS - 1)      # a re-sent /clock (the plant's answer timeout)
        seen.append([t for t, _v, _w in node.sent[-1:]])
    on = _run(scn, True, feed)
    # tick 0: the period is not known yet, answered at /clock; tick 1: answered, and tick 2 ahead;
    # from then on /clock t_k sends only t_k+1's; nothing after the scenario's last tick
    assert seen[0] == [0] and seen[1] == [S, 2 * S]
    assert all(seen[k] == [(k + 1) * S] for k in range(2, N_TICKS - 1)), seen
    assert seen[N_TICKS - 1] == []
    assert seen[N_TICKS] == [(N_TICKS - 1) * S]   # the re-sent tick gets its own set point again
    on = on[:-1]
    # one set point per tick, in stamp order, the same values as without ahead (bit for bit)
    off = _run(scn, False, lambda node: [_clock(node, k) for k in range(N_TICKS)])
    assert [t for t, _v, _w in on] == [k * S for k in range(N_TICKS)]
    assert on == off
    values = [v for _t, v, _w in on]
    assert values[9] == 61.35 and values[-1] > values[11] > values[10] > 61.35   # ramped


@pytest.mark.parametrize("with_scenario", [True, False])
def test_operating_supervisor_plans_with_the_hot_edge_ramp(tmp_path, with_scenario):
    """The supervisor node's planner (``operating_modes``) is make_planner's default, the hot-edge
    ramp with the pausing field ramp: with a scenario its glide's state spread is the scenario's
    sensor noise, without one (a real plant) the node's ``t_g_noise_std_K``."""
    import rclpy

    from rfgun_ros.model.rf_state import load_rf_params
    from rfgun_ros.nodes.supervisor import Supervisor
    from rfgun_ros.planning.restart import PausingRamp
    from rfgun_ros.scenario import load_scenario
    from rfgun_ros.supervision.operating import edge_ramp_config
    scn = _scenario(tmp_path)
    args = ["--ros-args", "-p", "operating_modes:=true",
            "-p", "t_g_noise_std_K:=0.0025"]
    if with_scenario:
        args += ["-p", f"scenario:={scn}"]
    rclpy.init(args=args)
    node = None
    try:
        node = Supervisor()
        pl = node.planner
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    sigma = load_scenario(scn).sensor_noise_std_K if with_scenario else 0.0025
    assert sigma != 0.0025 or not with_scenario      # (the two sources can be told apart)
    assert pl.cfg == edge_ramp_config(sigma_K=sigma)
    assert isinstance(pl.restart, PausingRamp) and pl.restart.ramp_s == load_rf_params().ramp_s
