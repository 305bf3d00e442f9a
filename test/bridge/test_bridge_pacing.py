"""Paced takes and the lower CPU priority of the gateway (rfgun_ros/bridge/pacing.py; pure)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from rfgun_ros.bridge.pacing import Pacer, lower_priority, topic_interval_s
from rfgun_ros.bridge.signal_map import load_signal_map


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_interval_is_the_fastest_pv_of_the_topic_and_zero_if_one_takes_every_update():
    smap = load_signal_map()
    by_topic = smap.topic_pvs()
    # shipped map: every topic PV at 2 Hz -> one take per 0.5 s
    assert {t: topic_interval_s(s) for t, s in by_topic.items()} == {t: pytest.approx(0.5) for t in by_topic}
    t_g = by_topic["/rfgun/sensors/t_g"]
    fast = [type(t_g[0])(**{**t_g[0].__dict__, "max_rate_hz": 25.0}), *t_g[1:]]
    assert topic_interval_s(fast) == pytest.approx(0.04)
    every = [type(t_g[0])(**{**t_g[0].__dict__, "max_rate_hz": 0.0}), *t_g[1:]]
    assert topic_interval_s(every) == 0.0


def test_a_paced_key_waits_its_interval_after_each_take():
    clk = FakeClock()
    p = Pacer(clock=clk)
    p.add("a", 0.1)
    p.add("b", 0.0)
    assert p.paced("a") and not p.paced("b")
    assert p.ready("a") and p.ready("b") and p.ready("unknown")
    p.took("a")
    p.took("b")
    assert not p.ready("a") and p.ready("b")          # b takes every message
    clk.t += 0.099
    assert not p.ready("a")
    clk.t += 0.001
    assert p.ready("a")
    p.took("a")
    assert p.taken == {"a": 2, "b": 1}
    assert p.wake_period_s() == pytest.approx(0.025)   # a take is at most a quarter interval late
    with pytest.raises(ValueError):
        p.add("c", -1.0)


def test_nothing_paced_needs_no_wake_up():
    p = Pacer()
    p.add("b", 0.0)
    assert p.wake_period_s() is None


_CHILD = """
import json, os, threading, time
from rfgun_ros.bridge.pacing import lower_priority, restore_priority
ev = threading.Event()
t = threading.Thread(target=ev.wait, daemon=True)    # a thread that exists before: it is niced too
t.start()
text = lower_priority(7)
nices = {int(x): os.getpriority(os.PRIO_PROCESS, int(x)) for x in os.listdir('/proc/self/task')}
late = []
t2 = threading.Thread(target=lambda: late.append(os.getpriority(os.PRIO_PROCESS, 0)))  # inherits
t2.start(); t2.join()
group = open('/proc/self/autogroup').read().strip() if os.path.exists('/proc/self/autogroup') else ''
restored = restore_priority()
after = [os.getpriority(os.PRIO_PROCESS, int(x)) for x in os.listdir('/proc/self/task')]
group_after = open('/proc/self/autogroup').read().strip() if os.path.exists('/proc/self/autogroup') else ''
print(json.dumps({"text": text, "nices": list(nices.values()), "late": late[0], "group": group,
                  "restored": restored, "after": after, "group_after": group_after}))
ev.set()
"""


@pytest.mark.parametrize("own_session", [True, False])
def test_every_thread_is_niced_and_only_an_own_session_group(own_session):
    out = subprocess.run([sys.executable, "-c", _CHILD], capture_output=True, text=True, timeout=60,
                         start_new_session=own_session)
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout)
    assert len(r["nices"]) >= 2 and set(r["nices"]) == {7} and r["late"] == 7, r
    if not Path("/proc/self/autogroup").exists():
        assert "no session scheduling groups" in r["text"]
    elif own_session:
        assert r["group"].endswith("nice 7") and "own session's scheduling group" in r["text"], r
    else:     # the group of this test's session (pytest's) is left alone
        assert "shared with other processes" in r["text"], r
        assert r["group"] == Path("/proc/self/autogroup").read_text().strip()
    # at shutdown: the old priority back where allowed (root, or RLIMIT_NICE)
    base = os.getpriority(os.PRIO_PROCESS, 0)
    if r["restored"]:
        assert set(r["after"]) == {base}, r
        if own_session and r["group_after"]:
            assert r["group_after"].endswith(" nice 0"), r
    else:
        assert os.geteuid() != 0, r


def test_nice_zero_changes_nothing_and_out_of_range_is_refused():
    before = os.getpriority(os.PRIO_PROCESS, 0)
    assert lower_priority(0) == "scheduling priority unchanged (nice 0)"
    assert os.getpriority(os.PRIO_PROCESS, 0) == before
    for bad in (-1, 20):
        with pytest.raises(ValueError):
            lower_priority(bad)
