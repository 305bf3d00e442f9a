"""The shipped parameter file config/nodes.yaml: every declared parameter of every node with its
default, generated from the declarations (rfgun_ros.nodes.defaults) and usable with
--ros-args --params-file by a real node process."""
import select
import signal
import subprocess
import sys
import time

import yaml

from rfgun_ros.nodes.defaults import node_params, render
from rfgun_ros.resources import config_path


def test_shipped_file_is_the_generated_one():
    assert config_path("nodes.yaml").read_text(encoding="utf-8") == render(), \
        "config/nodes.yaml is stale: python -m rfgun_ros.nodes.defaults -o config/nodes.yaml"


def test_every_declared_parameter_with_its_default():
    doc = yaml.safe_load(config_path("nodes.yaml").read_text(encoding="utf-8"))
    specs = node_params()
    assert set(doc) == set(specs) == {"plant_sim", "llrf_emulator", "pid_controller", "mpc_controller",
                                      "mcap_recorder", "mcap_player", "supervisor", "epics_gateway"}
    for node, params in specs.items():
        values = doc[node]["ros__parameters"]
        assert set(values) == set(params), node
        for key, spec in params.items():
            assert values[key] == spec.default and type(values[key]) is type(spec.default), (node, key)
            assert spec.description.strip(), (node, key)


def test_a_node_starts_from_the_shipped_file(ros_env, tmp_path):
    """llrf_emulator as its own process with --params-file config/nodes.yaml (scenario overridden):
    it comes up with the file's values and shuts down cleanly on SIGINT."""
    cmd = [sys.executable, "-m", "rfgun_ros.nodes.llrf_emulator", "--ros-args", "--params-file",
           str(config_path("nodes.yaml")), "-p", "scenario:=short"]
    proc = subprocess.Popen(cmd, env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    started = "LLRF model amplitude_loop, 10 pulses per tick"
    lines = []
    try:
        # SIGINT only once the node is up (its start-up line, bounded wait): a fixed sleep sent it
        # before the node's own handler was installed on a loaded machine
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and not any(started in ln for ln in lines):
            ready, _, _ = select.select([proc.stdout], [], [], 0.5)
            if ready:
                line = proc.stdout.readline()
                if not line:
                    break                   # the node ended
                lines.append(line)
        assert proc.poll() is None, "".join(lines) + proc.stdout.read()
        assert any(started in ln for ln in lines), "".join(lines)
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    out = "".join(lines) + (out or "")
    assert proc.returncode == 0, out
