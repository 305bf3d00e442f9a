"""A writer and a recorder-like reader of the latched mode topic's QoS, for
test/test_topics_latched.py (run as a script: ``latched_probe.py writer DEPTH N`` or
``latched_probe.py reader N``).

The writer publishes N changes "0" .. "N-1" on /probe/mode with topics.qos("latched") (its depth
replaced by DEPTH), each behind a burst of large samples on /probe/bulk that the reader takes
slowly (a loaded recorder): a datagram of a change can then be dropped and is repaired only from
what the writer's history still holds. The reader subscribes as the recorder does
(topics.recorder_qos: KEEP_ALL), stops once it got "N-1" (the last change is never replaced) and
prints what it got as JSON.
"""
from __future__ import annotations

import json
import os
import sys
import time

import rclpy
from rclpy.duration import Duration
from std_msgs.msg import String

from rfgun_ros import topics
from rfgun_ros.nodes.common import use_dds_profile

BULK_PER_CHANGE = 20          # large samples ahead of every change
BULK_BYTES = 60_000           # each: fragmented into many datagrams
READ_DELAY_S = 0.001          # the reader's time per large sample
TIMEOUT_S = 30.0              # wall s, each side


def writer(depth: int, n: int) -> None:
    node = rclpy.create_node("latched_probe_writer")
    prof = topics.qos("latched")
    prof.depth = depth
    pub = node.create_publisher(String, "/probe/mode", prof)
    bulk = node.create_publisher(String, "/probe/bulk", topics.qos("data"))
    end = time.monotonic() + TIMEOUT_S
    while (pub.get_subscription_count() < 1 or bulk.get_subscription_count() < 1) and time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    time.sleep(0.5)           # (discovery of both directions completes)
    payload = "x" * BULK_BYTES
    for i in range(n):
        for _ in range(BULK_PER_CHANGE):
            bulk.publish(String(data=payload))
        pub.publish(String(data=str(i)))
    pub.wait_for_all_acked(Duration(seconds=10))
    bulk.wait_for_all_acked(Duration(seconds=10))
    node.destroy_node()


def reader(n: int) -> None:
    node = rclpy.create_node("latched_probe_reader")
    got: list[str] = []
    node.create_subscription(String, "/probe/mode", lambda m: got.append(m.data), topics.recorder_qos("latched"))
    node.create_subscription(String, "/probe/bulk", lambda _m: time.sleep(READ_DELAY_S), topics.recorder_qos("data"))
    end = time.monotonic() + TIMEOUT_S
    while str(n - 1) not in got and time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    print(json.dumps(got), flush=True)
    node.destroy_node()


if __name__ == "__main__":
    use_dds_profile(os.environ)
    rclpy.init()
    try:
        if sys.argv[1] == "writer":
            writer(int(sys.argv[2]), int(sys.argv[3]))
        else:
            reader(int(sys.argv[2]))
    finally:
        rclpy.try_shutdown()
