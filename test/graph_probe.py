"""The graph tests' own rclpy node (test/ is on pytest's path): one context in the test's ROS
domain, a single-threaded executor, bounded waits, the plant's start service and atomic
parameter requests. Test files subclass it for what they watch."""
from __future__ import annotations

import time


class GraphProbe:
    """A node ``name`` in the domain of ``ros_env``; always :meth:`close` it (a fixture's finally)."""

    #: wall s per spin of :meth:`wait_for` between two checks of its condition
    WAIT_STEP_S = 0.02

    def __init__(self, ros_env, name: str):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        self.rclpy = rclpy
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=int(ros_env["ROS_DOMAIN_ID"]))
        self.node = rclpy.create_node(name, context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)

    def spin(self, seconds: float) -> None:
        """Spin for ``seconds`` of wall time (at least once)."""
        end = time.monotonic() + seconds
        while True:
            self.ex.spin_once(timeout_sec=min(0.01, max(0.0, end - time.monotonic())))
            if time.monotonic() >= end:
                return

    def wait_for(self, cond, timeout_s: float, what: str) -> None:
        """Spin until ``cond()``; fails the test after ``timeout_s`` wall s naming ``what``."""
        end = time.monotonic() + timeout_s
        while not cond():
            assert time.monotonic() < end, f"timed out waiting for {what}"
            self.spin(self.WAIT_STEP_S)

    def subscribers(self, topic: str) -> set[str]:
        return {i.node_name for i in self.node.get_subscriptions_info_by_topic(topic)}

    def start_plant(self, timeout_s: float = 20.0) -> None:
        """Call /plant_sim/start (std_srvs/Trigger) and wait for its answer."""
        from std_srvs.srv import Trigger
        cli = self.node.create_client(Trigger, "/plant_sim/start")
        assert cli.wait_for_service(timeout_sec=20.0)
        fut = cli.call_async(Trigger.Request())
        self.wait_for(fut.done, timeout_s, "/plant_sim/start")
        self.node.destroy_client(cli)

    def set(self, node: str, who: str | None = None, **values):
        """One atomic set_parameters call on ``node`` (``who``: also ``requested_by``); returns
        the SetParametersResult."""
        from rcl_interfaces.srv import SetParametersAtomically
        from rclpy.parameter import Parameter
        cli = self.node.create_client(SetParametersAtomically, f"/{node}/set_parameters_atomically")
        assert cli.wait_for_service(timeout_sec=20.0), node
        req = SetParametersAtomically.Request()
        if who is not None:
            values = {**values, "requested_by": who}
        req.parameters = [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
        fut = cli.call_async(req)
        self.wait_for(fut.done, 20.0, f"set_parameters on {node}")
        self.node.destroy_client(cli)
        return fut.result().result

    def finish(self, la, timeout_s: float) -> None:
        """Spin until the plant of launcher ``la`` ends (exit 0, within ``timeout_s`` wall s: a
        bound on a hung graph), then stop every node, the recorder last."""
        plant = next(p for p in la.procs if p.name == "plant_sim")
        end = time.monotonic() + timeout_s
        while plant.proc.poll() is None:
            assert time.monotonic() < end, "plant did not finish in time:\n" + la.tail(plant)
            self.spin(0.05)
        assert plant.proc.returncode == 0, la.tail(plant)
        la.stop_recorder_last()

    def close(self) -> None:
        self.ex.shutdown()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.ctx)
