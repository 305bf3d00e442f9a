"""Ctrl-C on ``rfgun sim`` under a wrapper that signals the whole process group (a shell, ``ros2
run``): the nodes are stopped in order (the recorder last), the bag is closed and complete for
what was published, the summary is printed, the exit code is 130 and nothing prints a traceback."""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading

import pytest

from rfgun_ros.bag import bag_info
from rfgun_ros.bag.verify import check_bag

pytestmark = pytest.mark.integration


def _default_sigint() -> None:
    """The child's SIGINT as in a terminal: a pytest-xdist worker ignores SIGINT, and an ignored
    signal stays ignored across exec (Python then installs no KeyboardInterrupt handler)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_sigint_to_the_process_group_stops_cleanly(tmp_path, ros_env):
    run_dir = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "rfgun_ros.cli", "sim", "default", "--controller", "pid",
                             "--run-dir", str(run_dir), "--no-plot"], env=ros_env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=_default_sigint)
    err_lines: list[str] = []
    running = threading.Event()

    def read_stderr() -> None:   # the progress lines ("t = ... / 7200 s") tell that the ticks run
        for line in proc.stderr:
            err_lines.append(line)
            m = re.match(r"t = +(\d+) /", line.strip())
            if m and int(m.group(1)) >= 100:
                running.set()

    reader = threading.Thread(target=read_stderr, daemon=True)
    reader.start()
    try:
        # wait until the scenario runs (the plant is past t = 100 s of 7200), then Ctrl-C the group
        assert running.wait(timeout=120), "rfgun sim did not start:\n" + "".join(err_lines)
        assert proc.poll() is None, "rfgun sim ended before the interrupt"
        os.killpg(proc.pid, signal.SIGINT)
        proc.wait(timeout=60)      # (stdout holds only the summary: it cannot fill the pipe)
        out = proc.stdout.read()
        reader.join(timeout=10)
        err = "".join(err_lines)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, out + err
    assert "Traceback" not in out + err
    assert "interrupted; stopping the nodes" in err
    assert "controller pid, scenario default:" in out
    info = bag_info(str(run_dir / "run.mcap"))
    assert info["complete"], "the bag has no summary: the recorder did not close it"
    losses, published = check_bag(run_dir / "run.mcap", sorted(run_dir.glob("*.stats.json")))
    assert losses == [] and 0 < published["/clock"] < 7200
    for log in run_dir.glob("*.log"):
        assert "Traceback" not in log.read_text(errors="replace"), log.name

