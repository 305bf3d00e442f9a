"""The start handshake of ParamNode.publish (rfgun_ros/nodes/common.py): a node's first message on a
topic waits for the readers its launcher named (RFGUN_EXPECTED_READERS), so that a reader the node
discovers late -- the recorder on a starved host -- still gets the first tick.

Two processes: a publisher whose only message goes out at once, and a reader that appears 3 s
later (longer than the 2 s the first message waits for the readers of the node's own graph).
With the reader named in the environment it receives the message; without (the control) it
cannot (volatile: a reader matched after the write gets nothing)."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from rfgun_ros.errors import ConfigError
from rfgun_ros.nodes.common import EXPECTED_READERS_ENV, FIRST_PUBLISH_WAIT_S, expected_readers

pytestmark = pytest.mark.integration

READER_DELAY_S = FIRST_PUBLISH_WAIT_S + 1.0

PUBLISHER = """
import rclpy
from sensor_msgs.msg import Temperature
from rfgun_ros.nodes.common import ParamNode
rclpy.init()
node = ParamNode("probe_pub")
pub = node.create_publisher(Temperature, "/probe", 10)
msg = Temperature(temperature=61.35)
msg.header.stamp.sec = 1
node.publish(pub, msg)
print("published", flush=True)
node.wait_acked(10.0)
node.destroy_node()
rclpy.try_shutdown()
"""

READER = """
import time
import rclpy
from sensor_msgs.msg import Temperature
time.sleep({delay})
rclpy.init()
node = rclpy.create_node("late_reader")
got = []
node.create_subscription(Temperature, "/probe", got.append, 10)
end = time.monotonic() + 6.0
while time.monotonic() < end and not got:
    rclpy.spin_once(node, timeout_sec=0.1)
print("received", len(got), flush=True)
node.destroy_node()
rclpy.try_shutdown()
"""


def _run(env: dict) -> tuple[str, str]:
    pub = subprocess.Popen([sys.executable, "-c", PUBLISHER], env=env, stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, text=True)
    reader = subprocess.Popen([sys.executable, "-c", READER.format(delay=READER_DELAY_S)], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        r_out, _ = reader.communicate(timeout=60)
        p_out, _ = pub.communicate(timeout=60)
    finally:
        for p in (pub, reader):
            if p.poll() is None:
                p.kill()
                p.wait()
    return p_out, r_out


def test_first_message_waits_for_the_reader_the_launcher_named(ros_env):
    env = dict(ros_env, **{EXPECTED_READERS_ENV: json.dumps({"/probe": ["late_reader"]})})
    p_out, r_out = _run(env)
    assert "published" in p_out, p_out
    assert "received 1" in r_out, (p_out, r_out)
    assert "first message on /probe waited" in p_out, p_out


def test_without_the_named_reader_the_first_message_is_lost(ros_env):
    """The control: the same two processes, no RFGUN_EXPECTED_READERS."""
    env = {k: v for k, v in ros_env.items() if k != EXPECTED_READERS_ENV}
    p_out, r_out = _run(env)
    assert "published" in p_out, p_out
    assert "received 0" in r_out, (p_out, r_out)


def test_expected_readers_text():
    assert expected_readers(None) == {} and expected_readers("") == {}
    assert expected_readers('{"/a": ["x", "y"]}') == {"/a": frozenset({"x", "y"})}
    for bad in ("[1]", '{"/a": "x"}', "{not json", '{"/a": [1]}'):
        with pytest.raises(ConfigError, match=EXPECTED_READERS_ENV):
            expected_readers(bad)


STOPPING = """
from sensor_msgs.msg import Temperature
from rfgun_ros.nodes.common import ParamNode, run

class Late(ParamNode):
    def __init__(self):
        super().__init__("probe_pub")
        self.pub = self.create_publisher(Temperature, "/probe", 10)
        self.sent = False
        self.create_timer(0.2, self.tick)

    def tick(self):
        if not self.sent:
            self.sent = True
            print("publishing", flush=True)
            self.publish(self.pub, Temperature(temperature=61.35))

raise SystemExit(run(Late))
"""


def test_a_stop_signal_ends_the_wait_for_a_named_reader(ros_env):
    """A node waiting in a callback for a named reader that is not there (the nodes that read
    the recorder's first /diagnostics had been stopped before it) ends at SIGINT, not after
    EXPECTED_READERS_WAIT_S: CI lost a bag's footer when the launcher killed such a recorder."""
    import signal
    import time
    from rfgun_ros.nodes.common import EXPECTED_READERS_WAIT_S
    env = dict(ros_env, **{EXPECTED_READERS_ENV: json.dumps({"/probe": ["never_there"]})})
    p = subprocess.Popen([sys.executable, "-c", STOPPING], env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True)
    try:
        assert p.stdout.readline().strip() == "publishing"
        time.sleep(1.0)
        assert p.poll() is None
        t0 = time.monotonic()
        p.send_signal(signal.SIGINT)
        out, _ = p.communicate(timeout=EXPECTED_READERS_WAIT_S + 30)
        took = time.monotonic() - t0
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 0, out
    assert "first message on /probe: stopping; published without waiting for never_there" in out, out
    assert "publishing anyway" not in out, out      # (the 30 s wait had not run out by itself)
    assert took < EXPECTED_READERS_WAIT_S / 3, f"{took:.1f} s from SIGINT to exit"
