"""Test environment for rfgun_ros: keep every ROS 2 participant of a test run to itself.

At import (i.e. once per pytest process, before any test imports rclpy):

* ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless already set (DDS stays on loopback);
* ``ROS_DOMAIN_ID`` = a domain in 1..101 held by this pytest process (see below);
* ``ROS_LOG_DIR`` = a temporary directory (removed at exit), so rcl never writes to ~/.ros;
* ``AMENT_PREFIX_PATH`` = ``sys.prefix`` unless set (the venv holds the ament index).

The ``ros_env`` fixture gives the environment for node subprocesses of one test, with a domain
id of its own for the test's duration, so tests that run concurrently never see each other's
nodes.

Domains are *held*, not only spread: each id has a lock file in the temporary directory
(``rfgun_ros_test_domains/<id>.lock``, an exclusive ``flock``; test/ros_domains.py), which the session (for its
lifetime) or a test (until its teardown) holds while it uses the id; the kernel releases it when
the process ends, however it ends. So no two pytest processes on the machine -- the xdist
workers of one run, or two runs started side by side -- ever use the same domain at the same
time. (Before, two runs side by side each cycled through all ids from a rotation of their pid,
and did meet: one test's supervisor audited another run's requests.) A process tries the ids in a
rotated order (from its pid) and goes on from the last one it took, so a test does not get the
domain the previous test just left.
"""

import atexit
import os
import shutil
import sys
import tempfile

import pytest

from ros_domains import DomainPool   # (test/ros_domains.py)

_POOL = DomainPool()
_SESSION_DOMAIN, _SESSION_LOCK = _POOL.acquire()     # held until the process ends


def _setup_session_env() -> str:
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ['ROS_DOMAIN_ID'] = str(_SESSION_DOMAIN)
    log_dir = tempfile.mkdtemp(prefix='rfgun_ros_test_log_')
    atexit.register(shutil.rmtree, log_dir, ignore_errors=True)
    os.environ['ROS_LOG_DIR'] = log_dir
    if not os.environ.get('AMENT_PREFIX_PATH'):
        os.environ['AMENT_PREFIX_PATH'] = sys.prefix
    return log_dir


SESSION_LOG_DIR = _setup_session_env()


@pytest.fixture(scope='session', autouse=True)
def ros_session_env():
    """The session's ROS environment (already applied to os.environ at conftest import)."""
    return {k: os.environ[k] for k in
            ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID', 'ROS_LOG_DIR',
             'AMENT_PREFIX_PATH')}


@pytest.fixture
def ros_env(tmp_path):
    """Environment dict for node subprocesses of this test: a ROS_DOMAIN_ID held by this test
    until its teardown (no other test, of this run or another, has it meanwhile), loopback
    discovery, logs under ``tmp_path/ros_log`` and unbuffered Python output."""
    domain, lock = _POOL.acquire()
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain)    # (never the session's: that one is held)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE',
                                                          'LOCALHOST')
    log_dir = tmp_path / 'ros_log'
    log_dir.mkdir(exist_ok=True)
    env['ROS_LOG_DIR'] = str(log_dir)
    env['AMENT_PREFIX_PATH'] = os.environ.get('AMENT_PREFIX_PATH') or sys.prefix
    env['PYTHONUNBUFFERED'] = '1'
    try:
        yield env
    finally:
        _POOL.release(lock)


# ---- pytest-xdist (``make test`` runs ``-n 2 --dist loadgroup``) ---------------------------------
#: Test files whose checks depend on wall-clock timing (a real-time plant, sampled controllers, a
#: link cut of so many wall s, deliberate CPU hogs): with xdist they form one group, run by one
#: worker one after the other, so that two of them never load the cores at the same time (the
#: other worker meanwhile runs lockstep and pure tests, whose results do not depend on speed).
TIMING_GROUP = 'timing'
TIMING_FILES = frozenset({
    'test/multihost/test_multihost_faults.py',      # link cuts of 3-8 wall s (6 s DDS lease), real-time plant
    'test/faults/test_faults_recorder_load.py',     # two spinning processes saturate both cores
    'test/nodes/test_nodes_sampled.py',             # controllers on their own timers (wall time)
    'test/nodes/test_nodes_epics_gateway.py',       # real-time plant, CA monitors at the tick rate
})
# (test/integration/test_integration_graph.py's real-time run and test/test_replay.py's paced
# player check what cannot depend on load -- the trajectory up to the first missed deadline, one
# answer per tick -- and need no group)


def _test_file(item) -> str:
    return item.nodeid.split('::', 1)[0]


def pytest_collection_modifyitems(config, items):
    """Work units of xdist's loadgroup scheduling: every test file is one unit (its module
    fixtures are computed once, by one worker), the TIMING_FILES are one unit together, and a
    test's own ``xdist_group`` mark wins. The timing unit is put first: it is the longest, so it
    must not start last. (Without xdist the marks do nothing; the order only moves these files
    to the front.)"""
    for item in items:
        if item.get_closest_marker('xdist_group') is None:
            f = _test_file(item)
            item.add_marker(pytest.mark.xdist_group(TIMING_GROUP if f in TIMING_FILES else f))
    items.sort(key=lambda it: _test_file(it) not in TIMING_FILES)    # (a stable sort)
