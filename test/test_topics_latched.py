"""The latched mode topic delivers every change to a loaded recorder (rfgun_ros/topics.py,
QOS_PROFILES["latched"]).

CI, 2026-12-21: the bag of test_rf_trip_in_the_graph_recovered_as_in_process held the modes
AUTO, RECOVERY, AUTO -- STANDBY, published 20 ticks before RECOVERY, was missing, while the
supervisor's own transitions (on /diagnostics, depth 100) had it. A reliable writer repairs a
dropped datagram only from its history; with depth 1 the next change had replaced it. Here a
writer publishes 50 changes, each behind a burst of large samples that the reader (the recorder's
KEEP_ALL QoS) takes slowly: with the project's latched QoS every change arrives, in order; with
depth 1 (the QoS before the fix) some are lost (38-46 of 50 arrived in five runs on 2 cores).
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from rfgun_ros import topics

PROBE = str(Path(__file__).with_name("latched_probe.py"))
N = 50


def _exchange(env: dict, depth: int) -> list[str]:
    reader = subprocess.Popen([sys.executable, PROBE, "reader", str(N)], env=env, stdout=subprocess.PIPE, text=True)
    try:
        subprocess.run([sys.executable, PROBE, "writer", str(depth), str(N)], env=env, check=True, timeout=60)
        out, _ = reader.communicate(timeout=60)
    finally:
        if reader.poll() is None:
            reader.kill()
            reader.wait()
    assert reader.returncode == 0
    return json.loads(out)


def test_every_mode_change_reaches_a_loaded_recorder(ros_env):
    depth = topics.QOS_PROFILES["latched"][3]
    assert depth >= N      # (else the exchange below could lose changes by design)
    assert _exchange(ros_env, depth) == [str(i) for i in range(N)]


def test_depth_one_loses_changes_in_the_same_exchange(ros_env):
    """The control: the exchange does drop datagrams, so the test above can fail (three tries, as
    an idle fast host may repair every drop in time)."""
    runs = [_exchange(ros_env, 1) for _ in range(3)]
    assert any(len(got) < N for got in runs), [len(g) for g in runs]
    for got in runs:     # what arrives is in order and ends with the current mode
        assert got == sorted(got, key=int) and got[-1] == str(N - 1)
