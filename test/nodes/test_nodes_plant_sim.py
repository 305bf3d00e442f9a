"""plant_sim's start and drill protocol: tick 0 of a real-time run is re-sent when its answer is
missing (the readers' side of the start race), and ``pause_at_s`` is refused where it cannot work.

The pause itself is exercised by the graph tests that use it (test_nodes_supervisor: requests take
effect at exactly the paused ticks; test_faults_graph: the LLRF dies at the paused tick)."""
from __future__ import annotations

import json
import subprocess
import sys
import time

import yaml

from rfgun_ros import topics
from rfgun_ros.launcher import Launcher, write_params


def test_pause_in_real_time_is_a_config_error_naming_parameter_and_value(ros_env):
    cmd = [sys.executable, "-m", "rfgun_ros.nodes.plant_sim", "--ros-args",
           "-p", "mode:=realtime", "-p", "pause_at_s:=12.5"]
    res = subprocess.run(cmd, env=ros_env, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2, (res.stdout, res.stderr)
    assert "plant_sim.pause_at_s = 12.5 s needs mode = 'lockstep'" in res.stdout, res.stdout
    assert "Traceback" not in res.stdout + res.stderr


def test_a_pause_time_that_is_not_a_plant_time_is_refused(ros_env):
    res = subprocess.run([sys.executable, "-m", "rfgun_ros.nodes.plant_sim", "--ros-args", "-p", "pause_at_s:=-3.0"],
                         env=ros_env, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2, (res.stdout, res.stderr)
    assert "plant_sim.pause_at_s = -3.0" in res.stdout and "expected -1 (never)" in res.stdout, res.stdout


def _realtime_run(tmp_path, ros_env, ignore_first_tick0: bool) -> tuple[dict, list[int], str]:
    """A real-time plant (20x) whose only answerer is this test's controller: it answers every
    /clock with the trim valve, except (``ignore_first_tick0``) the first tick 0 it hears, as if
    that sample had been lost to it. Returns the plant's stats, the stamps (s) answered, its log."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rosgraph_msgs.msg import Clock
    n = 8
    scn = tmp_path / "rt.yaml"
    scn.write_text(yaml.safe_dump({"format": "rfgun_ros/scenario/1", "name": "rt", "duration_s": n,
                                   "control_period_s": 1.0, "seed": 3, "sensor_noise_std_K": 0.001,
                                   "cold_water_degC": [{"type": "constant", "value": 40.0}]}))
    valve = 0.42     # (any valid command: the answer is what is checked, not the control)
    stats = tmp_path / "plant.json"
    pf = tmp_path / "params.yaml"
    write_params(pf, {"plant_sim": {"scenario": str(scn), "mode": "realtime", "rate_factor": 20.0,
                                    "autostart": True, "controller_node": "rt_controller", "require_llrf": False,
                                    "require_supervisor": False, "answer_timeout_s": 1.0, "linger_s": 0.5,
                                    "stats_file": str(stats)}})
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(ros_env["ROS_DOMAIN_ID"]))
    ex = SingleThreadedExecutor(context=ctx)
    node = rclpy.create_node("rt_controller", context=ctx)
    ex.add_node(node)
    pub = node.create_publisher(topics.msg_class("sensor_msgs/msg/JointState"), topics.VALVE_COMMAND,
                                topics.topic_qos(topics.VALVE_COMMAND))
    heard: list[int] = []
    answered: list[int] = []

    def on_clock(msg) -> None:
        t_ns = topics.stamp_to_ns(msg.clock)
        heard.append(t_ns)
        if ignore_first_tick0 and t_ns == 0 and heard.count(0) == 1:
            return
        answered.append(t_ns // 1_000_000_000)
        pub.publish(topics.joint_state(t_ns, [topics.VALVE_JOINT], [valve], frame_id="rt_controller"))
    node.create_subscription(Clock, topics.CLOCK, on_clock, topics.topic_qos(topics.CLOCK))
    la = Launcher(tmp_path, ros_env, pf)
    try:
        p = la.start("plant_sim", "rfgun_ros.nodes.plant_sim")
        end = time.monotonic() + 60.0
        while p.proc.poll() is None and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        assert p.proc.poll() == 0, f"the real-time run did not end within 60 s:\n{la.tail(p)}"
    finally:
        la.stop()
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    return json.loads(stats.read_text()), answered, p.log_path.read_text()


def test_real_time_tick_0_is_re_sent_when_its_answer_is_missing(tmp_path, ros_env):
    """Before: a real-time plant waited for tick 0's answers without end (no re-send outside
    lockstep), so a tick-0 sample lost to a reader at start hung the run (CI: no ticks in 30 s)."""
    st, answered, log = _realtime_run(tmp_path, ros_env, ignore_first_tick0=True)
    assert st["ticks"] == 8 and st["resent"] == 1
    assert "tick 0 (t = 0 s): still waiting for valve_command after" in log and "re-sending" in log
    assert answered[0] == 0 and answered == sorted(answered)


def test_real_time_tick_0_answered_is_not_re_sent(tmp_path, ros_env):
    """The control: the same run answered from the first tick 0 has no re-send."""
    st, answered, log = _realtime_run(tmp_path, ros_env, ignore_first_tick0=False)
    assert st["ticks"] == 8 and st["resent"] == 0 and "re-sending" not in log
