"""The recorder's disk fills up (or the file hits a size limit) after the start (issue #7).

* Pure: a BagWriter whose file refuses every byte beyond a limit (ENOSPC, with the partial last
  write the kernel does), for *every* limit from the end of the header to the size of the complete
  bag: the error is BagWriteError naming the path and the OS error; nothing is written after it;
  the file ends exactly at a record boundary; ``read_raw_tolerant`` returns exactly
  ``written_counts`` messages, byte-identical to the first ones written; a limit the complete bag
  fits in gives the complete bag.
* Graph: a real ``mcap_recorder`` process under ``RLIMIT_FSIZE`` (SIGXFSZ ignored, so a write
  beyond the limit fails with EFBIG -- a true mid-run write failure, no root needed) records a
  test publisher's topic: it logs one error naming the path and the OS error, publishes an ERROR
  diagnostic, drops what arrives later, shuts itself down with exit code 1 and no traceback, and
  its bag prefix holds exactly the messages its stats file counts as recorded.
"""
from __future__ import annotations

import errno
import json
import os
import resource
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rfgun_ros.bag import BagWriteError, BagWriter, bag_info, read_raw, read_raw_tolerant
from rfgun_ros.bag.reader import _MAGIC
from rfgun_ros.launcher import write_params


class _FullDisk:
    """A raw file that takes bytes up to ``limit`` only: the write crossing it is partial, the
    next one raises ENOSPC (what write(2) does on a full file system)."""

    def __init__(self, raw, limit: int) -> None:
        self._raw = raw
        self.limit = limit

    def write(self, data) -> int:
        room = self.limit - self._raw.tell()
        if room <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return self._raw.write(bytes(data)[:room])

    def __getattr__(self, name):
        return getattr(self._raw, name)


def _records_end_exactly_at_eof(path: Path) -> int:
    """Walk the top-level MCAP records; assert the last one ends at the end of the file (no
    torn record). Returns the number of records."""
    data = path.read_bytes()
    assert data[:8] == _MAGIC
    pos, n = 8, 0
    while pos < len(data):
        if data[pos:] == _MAGIC:   # the closing magic after the footer of a complete bag
            return n
        assert pos + 9 <= len(data), f"torn record header at byte {pos} of {len(data)}"
        _op, length = struct.unpack_from("<BQ", data, pos)
        assert pos + 9 + length <= len(data), f"torn record at byte {pos}: {length} bytes, file {len(data)}"
        pos += 9 + length
        n += 1
    return n


TOPICS = ("/a", "/b")
N_MSG = 20


def _payload(i: int) -> bytes:
    # a CDR header and a body whose length varies, so records straddle the limits differently
    return b"\x00\x01\x00\x00" + i.to_bytes(4, "little") + bytes(range(i % 23)) * 3


def _write_until_error(path: Path, limit: int | None):
    """Write TOPICS' messages (alternating) to a bag limited to ``limit`` bytes after the header.
    Returns (writer, sent [(topic, bytes)] accepted before the error, error or None)."""
    w = BagWriter(path, chunk_size=200, compression="none")
    if limit is not None:
        w._sink._raw = _FullDisk(w._sink._raw, limit)
    sent, error = [], None
    try:
        for t in TOPICS:
            w.add_topic(t, "std_msgs/msg/String")
        for i in range(N_MSG):
            t = TOPICS[i % 2]
            w.write_raw(t, _payload(i), log_time_ns=1000 + i)
            sent.append((t, _payload(i)))
    except BagWriteError as exc:
        error = exc
    if error is None:
        try:
            w.close()
        except BagWriteError as exc:   # the last chunk or the summary did not fit
            error = exc
    return w, sent, error


def test_write_error_at_every_byte_keeps_every_complete_chunk(tmp_path):
    full = tmp_path / "full.mcap"
    _w, sent_all, err = _write_until_error(full, None)
    assert err is None and len(sent_all) == N_MSG
    size = full.stat().st_size
    header_end = len(_MAGIC) + 9 + struct.unpack_from("<Q", full.read_bytes(), 9)[0]
    outcomes = set()
    for limit in range(header_end, size + 1):
        path = tmp_path / f"l{limit}.mcap"
        w, sent, error = _write_until_error(path, limit)
        w.close()   # a failed writer only closes the file; never raises again
        assert path.stat().st_size <= limit
        _records_end_exactly_at_eof(path)
        got = [(t, data) for t, _ty, _lt, _pt, data in read_raw_tolerant(str(path))]
        written = w.written_counts
        assert {t: sum(1 for g in got if g[0] == t) for t in TOPICS} == {t: written.get(t, 0) for t in TOPICS}
        # exactly the first messages written, in order (every complete chunk, nothing else)
        assert got == sent_all[:len(got)]
        if limit == size:
            assert error is None and bag_info(str(path))["complete"] and len(got) == N_MSG
            assert [(t, d) for t, _ty, _lt, _pt, d in read_raw(str(path))] == sent_all
            outcomes.add("complete")
            continue
        assert isinstance(error, BagWriteError) and error.errno == errno.ENOSPC, (limit, error)
        assert str(path) in str(error) and "No space left on device (ENOSPC)" in str(error)
        assert w.failed and w.error is error
        with pytest.raises(BagWriteError):
            w.write_raw(TOPICS[0], b"\x00\x01\x00\x00", log_time_ns=5000)
        with pytest.raises(BagWriteError):
            w.add_topic("/c", "std_msgs/msg/String")
        # accepted: every message sent, and the one whose write failed (in the lost chunk)
        during_writes = len(sent) < N_MSG
        assert sum(w.counts.values()) == len(sent) + during_writes
        outcomes.add("during writes" if during_writes else "while closing")
        path.unlink()
    assert outcomes == {"complete", "during writes", "while closing"}


def test_failed_writer_counts_the_message_of_a_chunk_that_was_written(tmp_path):
    """The message completing a chunk whose record was written but whose message index was not
    (the limit is the end of that chunk record): it is in the file and counted as written."""
    probe = tmp_path / "probe.mcap"
    w = BagWriter(probe, chunk_size=200, compression="none")
    w.add_topic("/a", "std_msgs/msg/String")
    k = 0
    while w.written_counts["/a"] == 0:
        w.write_raw("/a", _payload(k), log_time_ns=k)
        k += 1
    w.close()
    data = probe.read_bytes()
    pos = len(_MAGIC) + 9 + struct.unpack_from("<Q", data, 9)[0]   # after the header record
    assert data[pos] == 0x06   # the first chunk
    chunk_end = pos + 9 + struct.unpack_from("<Q", data, pos + 1)[0]
    path = tmp_path / "cut.mcap"
    w = BagWriter(path, chunk_size=200, compression="none")
    w._sink._raw = _FullDisk(w._sink._raw, chunk_end)
    w.add_topic("/a", "std_msgs/msg/String")
    for i in range(k - 1):
        w.write_raw("/a", _payload(i), log_time_ns=i)
    with pytest.raises(BagWriteError):
        w.write_raw("/a", _payload(k - 1), log_time_ns=k - 1)
    assert w.written_counts == {"/a": k} and path.stat().st_size == chunk_end
    w.close()
    assert [d for _t, _ty, _lt, _pt, d in read_raw_tolerant(str(path))] == [_payload(i) for i in range(k)]


# ---- the real recorder process ------------------------------------------------------------------
#: the file size limit of the recorder process: above Fast DDS's shared-memory segment (0.55 MB in
#: /dev/shm, also subject to RLIMIT_FSIZE), so DDS keeps its transports; the bag reaches it mid-run
FSIZE_LIMIT = 1 << 20
PAYLOAD_TOPIC = "/fault_test/payload"


def _limit_file_size():
    resource.setrlimit(resource.RLIMIT_FSIZE, (FSIZE_LIMIT, FSIZE_LIMIT))
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)


@pytest.mark.integration
def test_recorder_write_error_mid_run(tmp_path, ros_env):
    bag, stats = tmp_path / "run.mcap", tmp_path / "recorder.json"
    pf = tmp_path / "params.yaml"
    write_params(pf, {"mcap_recorder": {"output": str(bag), "stats_file": str(stats), "compression": "none",
                                        "chunk_size": 16384, "error_linger_s": 1.0}})
    cmd = [sys.executable, "-m", "rfgun_ros.nodes.mcap_recorder", "--ros-args", "--params-file", str(pf)]
    # started before this process has its own DDS participant (preexec_fn runs between fork and exec)
    with open(tmp_path / "stdout.txt", "wb") as out, open(tmp_path / "stderr.txt", "wb") as err:
        proc = subprocess.Popen(cmd, stdout=out, stderr=err, stdin=subprocess.DEVNULL, env=ros_env,
                                preexec_fn=_limit_file_size, start_new_session=True)
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from rfgun_ros import topics
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(ros_env["ROS_DOMAIN_ID"]))
    node = rclpy.create_node("fault_publisher", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    diags = []
    node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS,
                             lambda m: diags.extend(s for s in m.status if s.name == "rfgun/mcap_recorder"),
                             topics.qos("diagnostics"))
    pub = node.create_publisher(String, PAYLOAD_TOPIC, topics.qos("data"))
    published: list[bytes] = []
    try:
        end = time.monotonic() + 30.0
        while pub.get_subscription_count() < 1:
            assert proc.poll() is None, (tmp_path / "stderr.txt").read_text()
            assert time.monotonic() < end, "the recorder did not subscribe"
            ex.spin_once(timeout_sec=0.05)
        # 4 kB messages, about 2 MB per second: the 1 MiB limit is reached after ~250 of them;
        # keep publishing until the recorder has gone (it exits by itself), at most 3000
        end = time.monotonic() + 60.0
        while proc.poll() is None and len(published) < 3000:
            assert time.monotonic() < end, "the recorder did not exit after its write error"
            msg = String(data=f"{len(published):06d}" + "x" * 4000)
            pub.publish(msg)
            published.append(serialize_message(msg))
            ex.spin_once(timeout_sec=0.002)
        rc = proc.wait(timeout=20.0)
        settle = time.monotonic() + 1.0
        while time.monotonic() < settle:
            ex.spin_once(timeout_sec=0.05)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    stderr = (tmp_path / "stderr.txt").read_text(errors="replace")
    stdout = (tmp_path / "stdout.txt").read_text(errors="replace")
    assert rc == 1, stderr
    assert len(published) < 3000, "the recorder did not stop by itself"
    assert "Traceback" not in stderr + stdout, stderr
    errors = [ln for ln in stderr.splitlines() if "[ERROR]" in ln]
    assert len(errors) == 1, errors
    assert f"cannot write bag {bag}: File too large (EFBIG)" in errors[0], errors[0]
    st = json.loads(stats.read_text())
    assert st["write_error"] == f"cannot write bag {bag}: File too large (EFBIG)"
    assert st["dropped_after_error"] > 0
    assert st["received"] == sum(st["recorded"].values()) + st["lost_in_failed_write"] + st["dropped_after_error"]
    # the bag: cut at the limit, ending at a record boundary, no summary
    assert bag.stat().st_size <= FSIZE_LIMIT
    _records_end_exactly_at_eof(bag)
    info = bag_info(str(bag))
    assert not info["complete"]
    got: dict[str, list[bytes]] = {}
    for t, _ty, _lt, _pt, data in read_raw_tolerant(str(bag)):
        got.setdefault(t, []).append(data)
    assert {t: len(v) for t, v in got.items()} == {t: n for t, n in st["recorded"].items() if n}
    # the payload topic: the first messages published, in order (reliable), byte for byte up to
    # the wire's alignment padding (the CDR on the wire is padded to 4 bytes with zeros), and
    # most of the file (so the failure was mid-run, not at the start)
    rec = got[PAYLOAD_TOPIC]
    assert len(rec) <= len(published)
    for k, (data, sent) in enumerate(zip(rec, published)):
        assert data[:len(sent)] == sent and data[len(sent):] == bytes(len(data) - len(sent)), k
        assert len(data) - len(sent) < 4, k
    assert len(rec) * 4000 > FSIZE_LIMIT // 2, len(rec)
    # the ERROR diagnostic reached the graph, naming the path
    errs = [s for s in diags if (s.level[0] if isinstance(s.level, bytes) else int(s.level)) == 2]
    assert errs and str(bag) in errs[0].message and "EFBIG" in errs[0].message, diags
