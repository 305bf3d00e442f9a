"""Bags cut short (writer killed): every message of every complete chunk is still read."""
import signal
import subprocess
import sys
import textwrap

import pytest
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk
from mcap_ros2._dynamic import serialize_dynamic

from rfgun_ros.bag import BagWriter, bag_info, message_definition, read_raw, read_raw_tolerant
from rfgun_ros.errors import BagError

TYPE = 'sensor_msgs/msg/Temperature'
T0 = 1_700_000_000_000_000_000


def _encoder():
    return serialize_dynamic(TYPE, message_definition(TYPE))[TYPE]


def _payloads(n):
    enc = _encoder()
    return [enc({'header': {'stamp': {'sec': i, 'nanosec': 0}, 'frame_id': f'sensor{i % 7}'},
                 'temperature': 61.35 + 1e-3 * i, 'variance': 0.0}) for i in range(n)]


def _write(path, payloads, chunk_size=2048, compression='zstd'):
    with BagWriter(path, chunk_size=chunk_size, compression=compression) as w:
        w.add_topic('/a', TYPE)
        w.add_topic('/b', TYPE)
        for i, data in enumerate(payloads):
            w.write_raw('/a' if i % 3 else '/b', data, T0 + i * 1000)
    return path


def _chunks(path):
    """(start, end, n_messages) of every chunk, from the complete file's chunk index."""
    out = []
    with open(path, 'rb') as f:
        summary = make_reader(f).get_summary()
        for ci in summary.chunk_indexes:
            f.seek(ci.chunk_start_offset + 1 + 8)
            chunk = Chunk.read(ReadDataStream(f))
            n = sum(isinstance(r, Message) for r in breakup_chunk(chunk))
            out.append((ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length, n))
    return out


@pytest.fixture(scope='module', params=['zstd', 'none'])
def full_bag(tmp_path_factory, request):
    path = tmp_path_factory.mktemp('tolerant') / f'full_{request.param}.mcap'
    payloads = _payloads(600)
    _write(path, payloads, compression=request.param)
    chunks = _chunks(path)
    assert len(chunks) >= 8, 'test needs a multi-chunk bag'
    assert sum(n for *_, n in chunks) == len(payloads)
    return path, payloads, chunks


def _cut(src, dst, nbytes):
    with open(src, 'rb') as f:
        dst.write_bytes(f.read(nbytes))
    return dst


@pytest.mark.parametrize('fraction', [0.6, 0.25, 0.5, 0.9, 0.999])
def test_truncated_copy_yields_all_complete_chunks(full_bag, tmp_path, fraction):
    path, payloads, chunks = full_bag
    cut = int(path.stat().st_size * fraction)
    part = _cut(path, tmp_path / 'part.mcap', cut)
    expected = sum(n for start, end, n in chunks if end <= cut)
    assert 0 < expected <= len(payloads)
    got = list(read_raw_tolerant(part))
    assert len(got) == expected
    # they are exactly the first `expected` messages written, in order, bytes intact
    assert [g[4] for g in got] == payloads[:expected]
    assert [g[2] for g in got] == [T0 + i * 1000 for i in range(expected)]
    assert {g[1] for g in got} == {TYPE}
    info = bag_info(part)
    assert info['complete'] is False
    assert info['message_count'] == expected
    assert sum(v['count'] for v in info['topics'].values()) == expected
    with pytest.raises(BagError, match='read_raw_tolerant'):
        list(read_raw(part))


def test_cut_exactly_at_chunk_boundaries(full_bag, tmp_path):
    path, payloads, chunks = full_bag
    for k in (1, 3, len(chunks) - 1):
        end = chunks[k - 1][1]
        part = _cut(path, tmp_path / f'b{k}.mcap', end)
        expected = sum(n for *_, n in chunks[:k])
        assert len(list(read_raw_tolerant(part))) == expected
        # one byte less: the k-th chunk is incomplete
        part = _cut(path, tmp_path / f'c{k}.mcap', end - 1)
        assert len(list(read_raw_tolerant(part))) == expected - chunks[k - 1][2]


def test_corrupt_chunk_stops_there(full_bag, tmp_path):
    path, payloads, chunks = full_bag
    data = bytearray(path.read_bytes())
    start, end, _ = chunks[4]
    data[end - 10] ^= 0xFF  # inside the compressed data of chunk 5
    bad = tmp_path / 'bad.mcap'
    bad.write_bytes(bytes(data[: chunks[6][1]]))
    assert len(list(read_raw_tolerant(bad))) == sum(n for *_, n in chunks[:4])


def test_topics_filter(full_bag, tmp_path):
    path, payloads, chunks = full_bag
    got = list(read_raw_tolerant(path, topics=['/b']))
    assert len(got) == len(range(0, len(payloads), 3))
    assert {g[0] for g in got} == {'/b'}


def test_not_an_mcap(tmp_path):
    p = tmp_path / 'x.mcap'
    p.write_bytes(b'\x00' * 100)
    with pytest.raises(BagError, match='not an MCAP'):
        list(read_raw_tolerant(p))


KILLED_WRITER = textwrap.dedent('''
    import os, signal, sys
    from rfgun_ros.bag import BagWriter
    path, n, chunk_size = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    w = BagWriter(path, chunk_size=chunk_size)
    w.add_topic('/a', 'std_msgs/msg/Float64')
    for i in range(n):
        w.write_raw('/a', bytes([0, 1, 0, 0]) + i.to_bytes(8, 'little'), 10**9 + i)
    os.kill(os.getpid(), signal.SIGKILL)
''')


def test_sigkilled_writer_leaves_finished_chunks(tmp_path, ros_env):
    """A real writer process killed with SIGKILL (no close): every chunk it finished is on
    disk. The chunks are known from an identical run that was closed normally."""
    n, chunk_size = 3000, 4096
    ref = tmp_path / 'ref.mcap'
    with BagWriter(ref, chunk_size=chunk_size) as w:
        w.add_topic('/a', 'std_msgs/msg/Float64')
        for i in range(n):
            w.write_raw('/a', bytes([0, 1, 0, 0]) + i.to_bytes(8, 'little'), 10**9 + i)
    with open(ref, 'rb') as f:
        indexes = make_reader(f).get_summary().chunk_indexes
    counts = [c[2] for c in _chunks(ref)]
    assert len(counts) >= 10
    # chunks finished while writing: all but the last, unless the last one filled up too
    finished = sum(counts[:-1]) + (counts[-1] if indexes[-1].uncompressed_size > chunk_size
                                   else 0)
    assert finished < n

    killed = tmp_path / 'killed.mcap'
    res = subprocess.run([sys.executable, '-c', KILLED_WRITER, str(killed), str(n),
                          str(chunk_size)], env=ros_env, capture_output=True, timeout=120)
    assert res.returncode == -signal.SIGKILL, res.stderr
    got = list(read_raw_tolerant(killed))
    assert len(got) == finished
    assert [g[4][4:] for g in got] == [i.to_bytes(8, 'little') for i in range(finished)]
    assert bag_info(killed)['topics']['/a']['count'] == finished
