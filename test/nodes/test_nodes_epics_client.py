"""The test CA client (epics_client.py) against the gateway's CA server alone (no ROS): every
monitored PV gets its first value, even when pyepics makes a subscription late.

pyepics makes a PV's subscription in libca's callback thread (its connection callback, after it
marked the PV connected), where libca only queues the request; it goes out at the next flush,
which must come from another thread (a flush inside a callback is refused: ECA_EVDISALLOW). A
client whose main thread had made its last CA call by then never sent it: one of five PVs without
a single monitor callback in three suite runs, and about one in twenty clients of
wip/caroot/repro_loop.sh. Here the subscriptions are made 0.3 s late (ca.create_subscription
wrapped in the client process), so every one is queued after the main thread saw its PV connected.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from rfgun_ros.bridge.ca_server import CaServer
from rfgun_ros.bridge.signal_map import load_signal_map

from test_nodes_epics_gateway import ca_environment, free_port_pair   # (test/nodes/)

CLIENT_DIR = Path(__file__).parent
NAMES = ["RFGUN:T_G", "RFGUN:TICK:TIME", "RFGUN:T_1", "RFGUN:PID:SENSORS", "RFGUN:SP"]
# the client, its subscriptions made late: each one queued in libca after its PV was marked
# connected. It counts the channels it makes per PV (stderr, at exit): one each, none made again.
LATE_CLIENT = f"""
import atexit, collections, json, sys, time
from epics import ca
made, create = ca.create_subscription, ca.create_channel
channels = collections.Counter()
def late(*args, **kw):
    time.sleep(0.3)
    return made(*args, **kw)
def counted(pvname, *args, **kw):
    channels[pvname] += 1
    return create(pvname, *args, **kw)
ca.create_subscription, ca.create_channel = late, counted
atexit.register(lambda: print("CHANNELS " + json.dumps(channels), file=sys.stderr, flush=True))
import epics_client     # (test/nodes/, on PYTHONPATH: client_env)
raise SystemExit(epics_client.main(sys.argv[1:]))
"""


def client_env(env: dict) -> dict:
    """The late client's environment: the CA settings of ``env``, test/nodes/ first on PYTHONPATH."""
    path = os.pathsep.join(p for p in (str(CLIENT_DIR), env.get("PYTHONPATH", "")) if p)
    return dict(env, RFGUN_CA_CONNECT_S="10", PYTHONPATH=path)


@pytest.fixture
def ca_server(monkeypatch):
    """The gateway's CA server (shipped PV map, no updates posted) on 127.0.0.1, a port of its own;
    yields the clients' environment."""
    port = free_port_pair()
    env = ca_environment(dict(os.environ), port)
    for key in ("EPICS_CA_SERVER_PORT", "EPICS_CAS_SERVER_PORT", "EPICS_CAS_BEACON_PORT", "EPICS_CAS_INTF_ADDR_LIST",
                "EPICS_CAS_AUTO_BEACON_ADDR_LIST", "EPICS_CAS_BEACON_ADDR_LIST"):
        monkeypatch.setenv(key, env[key])      # CaServer sets them in this process: restored after the test
    srv = CaServer(load_signal_map(), interfaces=["127.0.0.1"], port=port, beacon_port=port + 1)
    srv.start()
    try:
        yield env
    finally:
        srv.stop()


def channels_made(err: str) -> dict:
    return json.loads(next(x for x in err.splitlines() if x.startswith("CHANNELS "))[len("CHANNELS "):])


def test_late_subscriptions_are_sent(ca_server):
    """Every PV's first value, on the one channel the client made for it."""
    proc = subprocess.run([sys.executable, "-c", LATE_CLIENT, "monitor", "0.2", *NAMES],
                          env=client_env(ca_server), stdin=subprocess.DEVNULL, capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert lines[0] == "READY", proc.stdout + proc.stderr
    events = json.loads(lines[-1])["events"]
    assert {n for n in NAMES if not events[n]} == set(), events
    assert all(events[n][0][2] == 17 for n in NAMES), events     # UDF: the value of a PV never written
    assert channels_made(proc.stderr) == {n: 1 for n in NAMES}, proc.stderr


def test_stalled_client_is_ready_once_subscribed(ca_server):
    """The stall command says READY only once every subscription delivered (then blocks)."""
    proc = subprocess.Popen([sys.executable, "-c", LATE_CLIENT, "stall", *NAMES],
                            env=client_env(ca_server), stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()      # bounded: the client exits after RFGUN_CA_CONNECT_S without them
        assert line.strip() == "READY", line + proc.stderr.read()
    finally:
        proc.kill()
        proc.wait(5)
