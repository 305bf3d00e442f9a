"""The test suite's ROS domain pool (test/ros_domains.py, used by test/conftest.py): an id held by one process is not given to
another until released -- two test runs side by side never share a domain."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import ros_domains

HOLDER = """
import sys
from ros_domains import DomainPool
pool = DomainPool()
pool.next = {start}
ids = [pool.acquire()[0] for _ in range({n})]
print(" ".join(map(str, ids)), flush=True)
sys.stdin.read()      # hold them until the test closes stdin
"""


def _holder(start: int, n: int) -> tuple[subprocess.Popen, list[int]]:
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).parent))      # (test/ros_domains.py)
    p = subprocess.Popen([sys.executable, "-c", HOLDER.format(start=start, n=n)], env=env,
                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    return p, [int(x) for x in p.stdout.readline().split()]


def test_another_process_never_gets_a_held_domain():
    """Two "runs" that start their search at the same id: the second gets other ids while the
    first holds its own, and the first's ids again once it has ended."""
    a, ids_a = _holder(40, 5)
    try:
        b, ids_b = _holder(40, 5)
        b.stdin.close()
        b.wait(timeout=30)
    finally:
        a.stdin.close()
        a.wait(timeout=30)
    assert len(set(ids_a)) == 5 and not set(ids_a) & set(ids_b), (ids_a, ids_b)
    c, ids_c = _holder(40, 5)      # released by the kernel when the holder ended
    c.stdin.close()
    c.wait(timeout=30)
    assert set(ids_c) & set(ids_a), (ids_a, ids_c)


def test_this_process_holds_its_session_domain():
    session = int(os.environ["ROS_DOMAIN_ID"])      # (set by test/conftest.py at import)
    pool = ros_domains.DomainPool()
    pool.next = session - ros_domains.DOMAIN_MIN
    got, fd = pool.acquire()
    try:
        assert got != session
    finally:
        pool.release(fd)
