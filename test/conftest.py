"""Test environment for rfgun_ros: keep every ROS 2 participant of a test run to itself.

At import (i.e. once per pytest process, before any test imports rclpy):

* ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless already set (DDS stays on loopback);
* ``ROS_DOMAIN_ID`` = a domain of this pytest process in 1..101 (see below);
* ``ROS_LOG_DIR`` = a temporary directory (removed at exit), so rcl never writes to ~/.ros;
* ``AMENT_PREFIX_PATH`` = ``sys.prefix`` unless set (the venv holds the ament index).

The ``ros_env`` fixture gives the environment for node subprocesses of one test, with a *fresh*
domain id (different from the session's and from every other test's of this process, until the
process has used all of its domains), so tests that run concurrently never see each other's nodes.

Domains of a run: the 101 ids are taken in a rotated order (the rotation from the pid, or with
pytest-xdist from the run's uid, so that two concurrent pytest runs are unlikely to use the same
id at the same time) and dealt out to the xdist workers in turn (worker w of n gets the ids at
positions w, w + n, w + 2n, ...): the workers of one run never share a domain. Without xdist the
one process has them all.
"""

import atexit
import itertools
import os
import shutil
import sys
import tempfile
import zlib

import pytest

#: Domain ids used by the tests: 1..101 (0 is avoided; Fast DDS on localhost accepts these).
DOMAIN_MIN, DOMAIN_COUNT = 1, 101


def _worker_domains() -> list[int]:
    """The domain ids of this pytest process (an xdist worker or the only process), in the order
    of use: the first is the session's, the others are dealt out to the tests in turn."""
    run_uid = os.environ.get('PYTEST_XDIST_TESTRUNUID')
    offset = (zlib.crc32(run_uid.encode()) if run_uid else os.getpid()) % DOMAIN_COUNT
    worker = os.environ.get('PYTEST_XDIST_WORKER', 'gw0')      # 'gw0', 'gw1', ... (xdist)
    count = int(os.environ.get('PYTEST_XDIST_WORKER_COUNT', '1'))
    index = int(worker.removeprefix('gw'))
    if not 0 <= index < count or DOMAIN_COUNT // count < 2:
        raise RuntimeError(f"test/conftest.py: xdist worker {worker} of {count}: at most "
                           f"{DOMAIN_COUNT // 2} workers can have two ROS domains each")
    return [DOMAIN_MIN + (offset + k) % DOMAIN_COUNT for k in range(index, DOMAIN_COUNT, count)]


_DOMAINS = _worker_domains()
_per_test = itertools.count(0)


def _domain(k: int) -> int:
    """The k-th domain id of this process (k = 0 is the session's own, k >= 1 cycles over the
    others)."""
    return _DOMAINS[0] if k == 0 else _DOMAINS[1 + (k - 1) % (len(_DOMAINS) - 1)]


def _setup_session_env() -> str:
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ['ROS_DOMAIN_ID'] = str(_domain(0))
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
    """Environment dict for node subprocesses of this test: a fresh ROS_DOMAIN_ID, loopback
    discovery, logs under ``tmp_path/ros_log`` and unbuffered Python output."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(_domain(1 + next(_per_test)))    # never the session's domain
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE',
                                                          'LOCALHOST')
    log_dir = tmp_path / 'ros_log'
    log_dir.mkdir(exist_ok=True)
    env['ROS_LOG_DIR'] = str(log_dir)
    env['AMENT_PREFIX_PATH'] = os.environ.get('AMENT_PREFIX_PATH') or sys.prefix
    env['PYTHONUNBUFFERED'] = '1'
    return env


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
