"""A node started by the launcher ends when the launcher is killed without stopping it.

Before rfgun_ros.launcher.die_with_parent, a launcher (or a test running ``rfgun sim``) killed with
SIGKILL or by a time-out left its node processes running for good (orphans of init that keep
waiting for the next tick); a loaded CI machine collected dozens of them.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux only")

# the "launcher": starts a child the way Launcher.start does, prints its pid, then waits
LAUNCHER = """
import subprocess, sys, time
from rfgun_ros.launcher import die_with_parent
child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"], start_new_session=True,
                         preexec_fn={preexec})
print(child.pid, flush=True)
time.sleep(120)
"""


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ", 1)[1][0] != "Z"     # a zombie has ended
    except FileNotFoundError:
        return False


def _orphan_survives(preexec: str, wait_s: float) -> bool:
    launcher = subprocess.Popen([sys.executable, "-c", LAUNCHER.format(preexec=preexec)],
                                stdout=subprocess.PIPE, text=True)
    child = int(launcher.stdout.readline())
    try:
        assert _alive(child)
        launcher.send_signal(signal.SIGKILL)
        launcher.wait(timeout=10)
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline and _alive(child):
            time.sleep(0.05)
        return _alive(child)
    finally:
        if _alive(child):
            os.kill(child, signal.SIGKILL)


def test_child_ends_when_the_launcher_is_killed():
    assert not _orphan_survives("die_with_parent", wait_s=10.0)


def test_without_the_guard_the_child_is_orphaned():
    """The control: the same start without the guard leaves the child running (so the test above
    can fail)."""
    assert _orphan_survives("None", wait_s=1.0)
