"""The node graph on three hosts (network namespaces joined by veth links, DDS over UDP between
them, unicast discovery to the named peers): same figures as on one host, and no multicast.

Hosts (test/multihost/conftest.py): ``plant`` = plant_sim + llrf_emulator, ``ctrl`` =
mpc_controller, ``rec`` = mcap_recorder + the start tool. Independent answers: the same scenario
run by ``rfgun sim`` on one host (loopback) and the in-process loop
(rfgun_ros.loop.run_closed_loop) with the same MPC.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from rfgun_ros import topics
from rfgun_ros.bag import bag_info
from rfgun_ros.runlog import read_run
from rfgun_ros.scenario import load_scenario

from .harness import check_unicast_only, discovery_sockets, make_graph, start_sniffer

pytestmark = pytest.mark.integration

# 600 ticks, cold-water step at 120 s; RFGUN_MULTIHOST_SCENARIO=default for the 2 h default scenario
SCENARIO = os.environ.get("RFGUN_MULTIHOST_SCENARIO", "short")


# A recorder subscription may match its publisher a moment after the publisher matched it (DDS
# discovery is per side; the start protocol checks the publishers' side): the first tick of a
# topic can be missing from a bag, on one host as on three (seen once in about 15 runs each).
START_RACE = 1


def _same(x: np.ndarray, y: np.ndarray, what: str) -> None:
    """Equal bit for bit where both bags have the tick; a tick missing from one bag (NaN) only
    at the start (START_RACE)."""
    miss = np.isnan(x) | np.isnan(y)
    assert set(np.flatnonzero(miss)) <= set(range(START_RACE)), f"{what}: ticks missing {np.flatnonzero(miss)[:10]}"
    np.testing.assert_array_equal(x[~miss], y[~miss], err_msg=what)


def _series(bag, n: int) -> dict[str, np.ndarray]:
    """The bag's per-tick signals (rfgun_ros.runlog.read_run) on ticks 0..n-1, NaN where missing."""
    s = read_run(bag)
    idx = np.rint(s.t_s).astype(int)          # control period 1 s
    assert idx.min() >= 0 and idx.max() < n and len(set(idx)) == len(idx)
    out = {}
    for field in ("t_g_true", "valve_command", "valve", "p_for_W"):
        col = np.full(n, np.nan)
        col[idx] = getattr(s, field)
        out[field] = col
    return out


def _published(graph) -> dict[str, int]:
    out: dict[str, int] = {}
    for node in ("plant_sim", "llrf_emulator", "controller", "supervisor", "backup_controller"):
        for t, n in json.loads(graph.stats[node].read_text())["published"].items():
            out[t] = out.get(t, 0) + n
    return out


def test_three_hosts_lockstep_equal_one_host_bit_for_bit(lab, ros_env, tmp_path):
    # tcpdump-like count of every frame on the links (the bridge's namespace sees all of them)
    sniff_out = tmp_path / "sniff.json"
    g = make_graph(tmp_path / "three", ros_env, lab, SCENARIO, expect_readers=True)
    try:
        g.extra.append(start_sniffer(lab, sniff_out))
        g.start_nodes()
        g.start_plant()
        sockets = discovery_sockets(lab)
        g.wait_plant(timeout_s=60.0 + load_scenario(SCENARIO).n_ticks / 20.0)
    finally:
        g.close()        # (the sniffer too: SIGINT, it writes its summary)
    # one host: the same scenario through rfgun sim (loopback)
    one = tmp_path / "one"
    res = subprocess.run([sys.executable, "-m", "rfgun_ros.cli", "sim", SCENARIO, "--controller", "mpc",
                          "--run-dir", str(one), "--no-plot"], env=ros_env, capture_output=True, text=True,
                         timeout=120 + load_scenario(SCENARIO).n_ticks / 10)
    assert res.returncode == 0, res.stderr

    n = load_scenario(SCENARIO).n_ticks
    # every tick's LLRF answer reached the MPC in both runs (a tick completed without it after
    # sensor_wait_s changes the cavity-power filter's history; make_graph(expect_readers=True))
    for stats in (g.stats["controller"], one / "controller.stats.json"):
        assert json.loads(stats.read_text())["llrf_missing_ticks"] == 0, stats
    a, b = _series(g.bag, n), _series(one / "run.mcap", n)
    for field in ("t_g_true", "valve_command", "valve", "p_for_W"):
        _same(a[field], b[field], field)       # bit for bit
    # and the in-process loop with the same controller: the truth exactly
    from rfgun_ros.control.config import load_mpc_config
    from rfgun_ros.control.mpc import MpcController
    from rfgun_ros.loop import run_closed_loop
    sc = load_scenario(SCENARIO)
    ref = run_closed_loop(sc, MpcController(load_mpc_config(), sc.model_params()))
    _same(a["t_g_true"], ref.t_g_true, "t_g_true (in-process)")

    # every message published on the three hosts is in the bag on the recorder host
    info = bag_info(str(g.bag))
    assert info["complete"]
    rec = {t: v["count"] for t, v in info["topics"].items()}
    for t, k in _published(g).items():
        if t != topics.DIAGNOSTICS:          # (the recorder's own diagnostics add to it)
            assert k - START_RACE <= rec.get(t, 0) <= k, f"{t}: recorded {rec.get(t)} != published {k}"
    assert rec[topics.VALVE_COMMAND] >= n - START_RACE

    # no multicast on the links: every IPv4 packet went to a host of the lab (unicast), no IGMP;
    # no socket of a node listens on the DDS multicast port or joined a group
    check_unicast_only(lab, json.loads(sniff_out.read_text()), sockets, int(ros_env["ROS_DOMAIN_ID"]))
