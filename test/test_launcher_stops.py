"""A node that does not stop on SIGINT is terminated, and the launcher says where it hung.

CI once lost a bag's footer because the recorder stood still after SIGINT and was killed, with
nothing in its log to say where it stood. Since then a node's main() (nodes.common.run) dumps
the Python stacks of its threads on SIGUSR1, the launcher asks for them before it escalates to
SIGTERM, and ``rfgun sim`` / ``rfgun replay`` print each such node with the end of its log.
"""
from __future__ import annotations

import subprocess
import sys
import textwrap
import time

from rfgun_ros import launcher as launcher_mod
from rfgun_ros.launcher import Launcher

# a real rclpy node through the package's main(): its shutdown hook hangs (stuck=1) or returns
NODE = textwrap.dedent("""
    import time
    from rfgun_ros.nodes.common import Param, ParamNode, run

    class Hanger(ParamNode):
        PARAMS = {"stuck": Param(0, "1: the shutdown hook never returns")}

        def __init__(self):
            super().__init__("hanger")
            self.get_logger().info("up")

        def shutdown_hook(self):
            if self.p("stuck"):
                hang_in_shutdown_hook()

    def hang_in_shutdown_hook():
        while True:
            time.sleep(0.05)

    if __name__ == "__main__":
        raise SystemExit(run(Hanger))
""")


def _run_one(tmp_path, ros_env, stuck: int, monkeypatch) -> tuple[Launcher, str]:
    (tmp_path / "hanger_node.py").write_text(NODE)
    params = tmp_path / "params.yaml"
    params.write_text(f"hanger:\n  ros__parameters:\n    stuck: {stuck}\n")
    env = dict(ros_env, PYTHONPATH=str(tmp_path))
    monkeypatch.setattr(launcher_mod, "STOP_WAIT_S", (2.0, 1.0))
    la = Launcher(tmp_path, env, params)
    p = la.start("hanger", "hanger_node")
    try:
        deadline = 60.0
        end = time.monotonic() + deadline
        while not la.logged("hanger", "]: up"):
            assert p.proc.poll() is None, f"the node died at start:\n{la.tail(p)}"
            assert time.monotonic() < end, f"the node did not come up within {deadline} s:\n{la.tail(p)}"
            time.sleep(0.1)
    finally:
        la.stop()
    return la, p.log_path.read_text(errors="replace")


def test_a_node_stuck_in_its_shutdown_is_killed_and_its_stacks_are_logged(tmp_path, ros_env, monkeypatch, capsys):
    la, log = _run_one(tmp_path, ros_env, 1, monkeypatch)
    p = la.procs[0]
    assert p.proc.returncode is not None, "the stuck node is still running"
    # SIGTERM only sets the stop flag (the node is already stopping): SIGKILL ended it
    assert p.escalated == "SIGKILL"
    assert "hang_in_shutdown_hook" in log and "shutdown_hook" in log, log[-2000:]
    assert la.report_unclean_stops("rfgun sim") == [p]
    err = capsys.readouterr().err
    assert "rfgun sim: node hanger did not stop on SIGINT" in err and "SIGKILL" in err
    assert "hang_in_shutdown_hook" in err


def test_a_node_that_stops_on_sigint_is_not_reported(tmp_path, ros_env, monkeypatch, capsys):
    """The control: the same node with a hook that returns ends on SIGINT (exit 0), no stacks."""
    la, log = _run_one(tmp_path, ros_env, 0, monkeypatch)
    p = la.procs[0]
    assert p.proc.returncode == 0 and p.escalated is None
    assert "Thread 0x" not in log and "Current thread" not in log
    assert la.report_unclean_stops("rfgun sim") == []
    assert capsys.readouterr().err == ""


WATCHER = """
import os, signal, threading, traceback
# as under an interactive shell (a background job of a non-interactive shell starts with SIGINT
# ignored, and Python then leaves it ignored)
signal.signal(signal.SIGINT, signal.default_int_handler)
from rfgun_ros.launcher import GraphWatcher
w = GraphWatcher()
threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGINT)).start()
try:
    w.spin(10.0)
    print("not interrupted")
except KeyboardInterrupt:
    print("raised in", traceback.extract_tb(__import__("sys").exc_info()[2])[-1].name)
w.close()
print("restored", signal.getsignal(signal.SIGINT) is signal.default_int_handler)
"""


def test_ctrl_c_while_watching_is_raised_between_spins_not_inside_rclpy(ros_env):
    """The launcher's watcher defers SIGINT to a flag and raises KeyboardInterrupt from its own
    check between two rclpy spins (a KeyboardInterrupt inside rclpy's executor could leave its
    work tracker counted, and rclpy's shutdown then waited for ever: `rfgun sim` ignored a
    Ctrl-C); after close() Python's own handler is back."""
    res = subprocess.run([sys.executable, "-c", WATCHER], env=ros_env, capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "raised in _check_interrupt" in res.stdout, res.stdout + res.stderr
    assert "restored True" in res.stdout, res.stdout
