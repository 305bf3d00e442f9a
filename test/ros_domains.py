"""The ROS domain ids of the test suite, held through lock files (test/conftest.py uses it).

A module of its own (not in conftest.py) so that a test can import it by a unique name: with
several conftest.py files under test/, ``import conftest`` may give any of them.
"""
from __future__ import annotations

import fcntl
import os
import tempfile
from pathlib import Path

#: Domain ids used by the tests: 1..101 (0 is avoided; Fast DDS on localhost accepts these).
DOMAIN_MIN, DOMAIN_COUNT = 1, 101
LOCK_DIR = Path(tempfile.gettempdir()) / "rfgun_ros_test_domains"


class DomainPool:
    """The ROS domain ids of this pytest process, each held through an exclusive lock file while
    in use (test/conftest.py's docstring says why)."""

    def __init__(self) -> None:
        LOCK_DIR.mkdir(exist_ok=True)
        self.next = os.getpid() % DOMAIN_COUNT

    def acquire(self) -> tuple[int, int]:
        """(domain id, lock fd): the first free id from where the last search stopped."""
        for k in range(DOMAIN_COUNT):
            idx = (self.next + k) % DOMAIN_COUNT
            fd = os.open(LOCK_DIR / f"{DOMAIN_MIN + idx}.lock", os.O_CREAT | os.O_RDWR, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                continue
            self.next = idx + 1
            return DOMAIN_MIN + idx, fd
        raise RuntimeError(f"test/conftest.py: all {DOMAIN_COUNT} ROS domains ({DOMAIN_MIN}.."
                           f"{DOMAIN_MIN + DOMAIN_COUNT - 1}) are held by other test processes "
                           f"(lock files in {LOCK_DIR})")

    @staticmethod
    def release(fd: int) -> None:
        os.close(fd)     # (closing the descriptor drops the flock)
