"""One lockstep hop on loopback DDS, per rclpy executor: two processes play ping-pong; ``ping``
publishes ``--fan`` Temperature messages on as many topics (a tick's sensors), ``pong`` answers
with one message once it has all of them (a controller's command). Wall time per round trip and
CPU per round trip of each process, for rclpy's SingleThreadedExecutor and EventsExecutor, in
the same run (interleaved). What a tick of the graph costs per message and per wake-up.

    .venv/bin/python bench/bench_executor.py [--rounds 2000] [--fan 1 8]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time


def _role(role: str, executor: str, rounds: int, fan: int) -> None:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import Temperature

    from rfgun_ros import topics
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = Node(f"bench_{role}")
    q = topics.qos("data")
    st = {"i": 0}
    if role == "ping":
        pubs = [node.create_publisher(Temperature, f"/bench/ping{j}", q) for j in range(fan)]

        def send():
            for p in pubs:
                m = Temperature()
                m.header.stamp.sec = st["i"]
                p.publish(m)

        def on_pong(_m):
            st["i"] += 1
            if st["i"] < rounds:
                send()
        node.create_subscription(Temperature, "/bench/pong", on_pong, q)
    else:
        pub = node.create_publisher(Temperature, "/bench/pong", q)
        got: dict[int, int] = {}

        def on_ping(m, j):
            got[j] = m.header.stamp.sec
            if len(got) == fan and len(set(got.values())) == 1:
                got.clear()
                pub.publish(m)
        for j in range(fan):
            node.create_subscription(Temperature, f"/bench/ping{j}", lambda m, j=j: on_ping(m, j), q)
    if executor == "events":
        from rclpy.experimental import EventsExecutor
        ex = EventsExecutor()
    else:
        ex = SingleThreadedExecutor()
    ex.add_node(node)
    if role == "ping":
        while node.count_subscribers(f"/bench/ping{fan - 1}") < 1 or node.count_publishers("/bench/pong") < 1:
            ex.spin_once(timeout_sec=0.05)
        time.sleep(0.5)
        c0, t0 = time.process_time(), time.monotonic()
        send()
        while st["i"] < rounds:
            ex.spin_once(timeout_sec=0.1)
        wall, cpu = time.monotonic() - t0, time.process_time() - c0
        print(json.dumps({"wall_us": 1e6 * wall / rounds, "ping_cpu_us": 1e6 * cpu / rounds}), flush=True)
    else:
        while node.count_publishers("/bench/ping0") < 1:
            ex.spin_once(timeout_sec=0.05)
        c0 = time.process_time()
        while node.count_publishers("/bench/ping0") > 0:
            ex.spin_once(timeout_sec=0.05)
        print(json.dumps({"pong_cpu_s": time.process_time() - c0}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=2000)
    ap.add_argument("--fan", type=int, nargs="+", default=[1, 8])
    ap.add_argument("--role", choices=["ping", "pong"], help=argparse.SUPPRESS)
    ap.add_argument("--executor", default="single", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.role:
        _role(a.role, a.executor, a.rounds, a.fan[0])
        return 0
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["ROS_DOMAIN_ID"] = str(100 + os.getpid() % 50)
    out = {"load_avg_before": [round(x, 2) for x in os.getloadavg()], "rounds": a.rounds, "results": []}
    for fan in a.fan:
        for ex in ("single", "events"):
            args = [sys.executable, __file__, "--rounds", str(a.rounds), "--fan", str(fan), "--executor", ex]
            pong = subprocess.Popen(args + ["--role", "pong"], env=env, stdout=subprocess.PIPE, text=True)
            ping = subprocess.run(args + ["--role", "ping"], env=env, capture_output=True, text=True, timeout=600)
            pong_out, _ = pong.communicate(timeout=60)
            r = {"executor": ex, "fan": fan, **json.loads(ping.stdout.strip().splitlines()[-1])}
            r["pong_cpu_us"] = 1e6 * json.loads(pong_out.strip().splitlines()[-1])["pong_cpu_s"] / a.rounds
            out["results"].append({k: round(v, 1) if isinstance(v, float) else v for k, v in r.items()})
    out["load_avg_after"] = [round(x, 2) for x in os.getloadavg()]
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
