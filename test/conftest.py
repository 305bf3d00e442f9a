"""Test environment for rfgun_ros: keep every ROS 2 participant of a test run to itself.

At import (i.e. once per pytest process, before any test imports rclpy):

* ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless already set (DDS stays on loopback);
* ``ROS_DOMAIN_ID`` = a domain unique to this pytest run, derived from the pid, in 1..101;
* ``ROS_LOG_DIR`` = a temporary directory (removed at exit), so rcl never writes to ~/.ros;
* ``AMENT_PREFIX_PATH`` = ``sys.prefix`` unless set (the venv holds the ament index).

The ``ros_env`` fixture gives the environment for node subprocesses of one test, with a *fresh*
domain id (different from the session's and from every other test's of this run), so tests
that run concurrently never see each other's nodes.
"""

import atexit
import itertools
import os
import shutil
import sys
import tempfile

import pytest

#: Domain ids used by the tests: 1..101 (0 is avoided; Fast DDS on localhost accepts these).
DOMAIN_MIN, DOMAIN_COUNT = 1, 101

_SESSION_OFFSET = os.getpid() % DOMAIN_COUNT
_per_test = itertools.count(1)


def _domain(k: int) -> int:
    """The k-th domain id of this run (k = 0 is the session's own)."""
    return DOMAIN_MIN + (_SESSION_OFFSET + k) % DOMAIN_COUNT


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
    # k cycles over 1..100, never 0 (the session's domain)
    env['ROS_DOMAIN_ID'] = str(_domain(1 + (next(_per_test) - 1) % (DOMAIN_COUNT - 1)))
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE',
                                                          'LOCALHOST')
    log_dir = tmp_path / 'ros_log'
    log_dir.mkdir(exist_ok=True)
    env['ROS_LOG_DIR'] = str(log_dir)
    env['AMENT_PREFIX_PATH'] = os.environ.get('AMENT_PREFIX_PATH') or sys.prefix
    env['PYTHONUNBUFFERED'] = '1'
    return env
