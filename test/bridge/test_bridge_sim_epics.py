"""``rfgun sim --epics-port``: the options, their validation and the gateway's parameters (pure;
the running gateway is tested in test/nodes/test_nodes_epics_gateway.py)."""
from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest

from rfgun_ros import topics
from rfgun_ros.bridge import sim_epics
from rfgun_ros.bridge.signal_map import load_signal_map
from rfgun_ros.errors import ConfigError
from rfgun_ros.sim_cli import register


def _args(*argv):
    ap = argparse.ArgumentParser()
    register(ap.add_subparsers())
    return ap.parse_args(["sim", *argv])


def test_without_the_option_nothing_changes(tmp_path):
    a = _args()
    assert a.epics_port is None
    sim_epics.validate(a)
    assert sim_epics.params(a, tmp_path) == {}
    exp = {"/rfgun/sensors/t_g": {"mcap_recorder"}}
    sim_epics.expect(a, exp)
    assert exp == {"/rfgun/sensors/t_g": {"mcap_recorder"}}


def test_the_gateway_serves_loopback_on_the_given_port(tmp_path):
    a = _args("--epics-port", "47000")
    sim_epics.validate(a)
    p = sim_epics.params(a, tmp_path)["epics_gateway"]
    assert p == {"server_port": 47000, "interfaces": "127.0.0.1", "use_sim_time": True, "pv_file": "",
                 "stats_file": str(tmp_path / "epics_gateway.stats.json")}
    exp = {"/rfgun/sensors/t_g": {"mcap_recorder"}}
    sim_epics.expect(a, exp)
    # rfgun sim waits for every subscription of the gateway before tick 0
    gw = topics.OPTIONAL_SUBSCRIPTIONS["epics_gateway"]
    assert exp == {t: {"epics_gateway"} | ({"mcap_recorder"} if t == "/rfgun/sensors/t_g" else set()) for t in gw}


def test_the_declared_subscriptions_are_those_of_the_shipped_map():
    """topics.OPTIONAL_SUBSCRIPTIONS: the topics the shipped PV map reads, /diagnostics (alarms,
    supervisor and MPC state) and /clock (sim time in the graph), each once; msg_conventions.md
    lists the same ones."""
    gw = topics.OPTIONAL_SUBSCRIPTIONS["epics_gateway"]
    assert len(gw) == len(set(gw))
    assert set(gw) == set(load_signal_map().topic_pvs()) | {topics.DIAGNOSTICS, topics.CLOCK}
    doc = (Path(__file__).resolve().parents[2] / "msg_conventions.md").read_text(encoding="utf-8")
    line = next(x for x in doc.splitlines() if x.startswith("Optional subscriber `epics_gateway`"))
    assert re.findall(r"`(/[^`]*)`", line) == list(gw)


@pytest.mark.parametrize("argv,words", [
    (["--epics-port", "0"], ["--epics-port = 0", "1..65534"]),
    (["--epics-port", "65535"], ["--epics-port = 65535", "PORT+1"]),
    (["--epics-pvs", "x.yaml"], ["--epics-pvs x.yaml", "--epics-port"]),
    (["--epics-port", "47000", "--epics-pvs", "/nonexistent.yaml"], ["/nonexistent.yaml", "cannot read"]),
])
def test_mistakes_are_config_errors(argv, words):
    with pytest.raises(ConfigError) as ei:
        sim_epics.validate(_args(*argv))
    for w in words:
        assert w in str(ei.value)
