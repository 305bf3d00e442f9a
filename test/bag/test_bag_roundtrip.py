"""Write CDR bytes from rclpy into an MCAP bag and read them back (rclpy used only here)."""
import math

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

rclpy_serialization = pytest.importorskip('rclpy.serialization')
from builtin_interfaces.msg import Time  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState, Temperature  # noqa: E402

from rfgun_ros.bag import (BagWriter, bag_info, read_messages, read_raw,  # noqa: E402
                           read_raw_tolerant)

serialize_message = rclpy_serialization.serialize_message
deserialize_message = rclpy_serialization.deserialize_message

N = 150
T0 = 1_700_000_000_000_000_000


def _stamp(i):
    return Time(sec=1000 + i // 10, nanosec=(i % 10) * 100_000_000)


def make_temperature(i):
    m = Temperature()
    m.header.stamp = _stamp(i)
    m.header.frame_id = 'gun_iris'
    m.temperature = 61.35 + 0.001 * i
    m.variance = 1e-6 * (i + 1)
    return m


def make_clock(i):
    m = Clock()
    m.clock = _stamp(i)
    return m


def make_joint_state(i):
    m = JointState()
    m.header.stamp = _stamp(i)
    m.name = ['alpha_v', 'alpha_h', 'alpha_p'][: 1 + i % 3]
    m.position = [0.1 * i + k for k in range(len(m.name))]
    m.velocity = [] if i % 2 else [-1.0 * i]
    m.effort = [math.pi] * (i % 4)
    return m


def make_diagnostics(i):
    m = DiagnosticArray()
    m.header.stamp = _stamp(i)
    for k in range(i % 3):
        s = DiagnosticStatus()
        s.level = bytes([k])
        s.name = f'rfgun/{k}'
        s.message = 'ok' if k == 0 else f'warn {i}'
        s.hardware_id = 'gun'
        s.values = [KeyValue(key='T_g', value=f'{61.35 + i:.3f}'), KeyValue(key='i', value=str(i))]
        m.status.append(s)
    return m


TOPICS = {
    '/gun/temperature': ('sensor_msgs/msg/Temperature', make_temperature),
    '/clock': ('rosgraph_msgs/Clock', make_clock),
    '/actuators': ('sensor_msgs/msg/JointState', make_joint_state),
    '/diagnostics': ('diagnostic_msgs/msg/DiagnosticArray', make_diagnostics),
}
FULL_TYPE = {'/gun/temperature': 'sensor_msgs/msg/Temperature',
             '/clock': 'rosgraph_msgs/msg/Clock',
             '/actuators': 'sensor_msgs/msg/JointState',
             '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray'}


def _log_time(topic_index, i):
    return T0 + i * 100_000_000 + topic_index * 1000


@pytest.fixture(scope='module')
def written(tmp_path_factory):
    """A bag with N messages on each of four topics, several chunks, interleaved topics."""
    path = tmp_path_factory.mktemp('bag') / 'roundtrip.mcap'
    originals = {topic: [] for topic in TOPICS}
    with BagWriter(path, chunk_size=16 * 1024) as w:
        for topic, (type_name, _) in TOPICS.items():
            w.add_topic(topic, type_name)
        for i in range(N):
            for k, (topic, (_, make)) in enumerate(TOPICS.items()):
                msg = make(i)
                data = serialize_message(msg)
                w.write_raw(topic, data, _log_time(k, i), publish_time_ns=_log_time(k, i) + 7)
                originals[topic].append((_log_time(k, i), msg, data))
        assert w.counts == {topic: N for topic in TOPICS}
    return path, originals


def _time_eq(decoded, t):
    return decoded.sec == t.sec and decoded.nanosec == t.nanosec


def _check_decoded(topic, d, m):
    if topic == '/gun/temperature':
        assert _time_eq(d.header.stamp, m.header.stamp)
        assert d.header.frame_id == m.header.frame_id
        assert d.temperature == m.temperature and d.variance == m.variance
    elif topic == '/clock':
        assert _time_eq(d.clock, m.clock)
    elif topic == '/actuators':
        assert _time_eq(d.header.stamp, m.header.stamp)
        assert list(d.name) == list(m.name)
        assert list(d.position) == list(m.position)
        assert list(d.velocity) == list(m.velocity)
        assert list(d.effort) == list(m.effort)
    elif topic == '/diagnostics':
        assert _time_eq(d.header.stamp, m.header.stamp)
        assert len(d.status) == len(m.status)
        for ds, ms in zip(d.status, m.status):
            assert ds.level == ms.level[0]
            assert (ds.name, ds.message, ds.hardware_id) == (ms.name, ms.message, ms.hardware_id)
            assert [(kv.key, kv.value) for kv in ds.values] == \
                [(kv.key, kv.value) for kv in ms.values]
    else:  # pragma: no cover
        raise AssertionError(topic)


def test_read_messages_equal_fields_and_times(written):
    path, originals = written
    got = {topic: [] for topic in TOPICS}
    for topic, type_name, log_time, decoded in read_messages(path):
        assert type_name == FULL_TYPE[topic]
        got[topic].append((log_time, decoded))
    for topic in TOPICS:
        assert len(got[topic]) == N
        for (t_got, d), (t_exp, m, _) in zip(got[topic], originals[topic]):
            assert t_got == t_exp
            _check_decoded(topic, d, m)


def test_read_messages_in_log_time_order_and_topic_filter(written):
    path, _ = written
    times = [t for _, _, t, _ in read_messages(path)]
    assert times == sorted(times) and len(times) == 4 * N
    only = list(read_messages(path, topics=['/clock']))
    assert len(only) == N and {t for t, *_ in only} == {'/clock'}


def test_read_raw_bytes_identical_and_rclpy_deserializes(written):
    path, originals = written
    got = {topic: [] for topic in TOPICS}
    for topic, type_name, log_time, publish_time, data in read_raw(path):
        assert type_name == FULL_TYPE[topic]
        assert publish_time == log_time + 7
        got[topic].append((log_time, data))
    classes = {'/gun/temperature': Temperature, '/clock': Clock, '/actuators': JointState,
               '/diagnostics': DiagnosticArray}
    for topic in TOPICS:
        assert [t for t, _ in got[topic]] == [t for t, _, _ in originals[topic]]
        assert [d for _, d in got[topic]] == [d for _, _, d in originals[topic]]
        for (_, data), (_, msg, _) in zip(got[topic][:5], originals[topic][:5]):
            assert deserialize_message(data, classes[topic]) == msg


def test_readable_by_plain_mcap_reader(written):
    path, originals = written
    counts = {topic: 0 for topic in TOPICS}
    with open(path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        assert header.profile == 'ros2'
        assert 'rfgun_ros' in header.library
        summary = reader.get_summary()
        assert len(summary.chunk_indexes) > 1  # multi-chunk
        assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
        assert len(summary.schemas) == 4  # one schema per type
        for ch in summary.channels.values():
            assert ch.message_encoding == 'cdr'
            assert 'offered_qos_profiles' in ch.metadata
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            assert schema.name == FULL_TYPE[channel.topic]
            counts[channel.topic] += 1
    assert counts == {topic: N for topic in TOPICS}


def test_bag_info_counts(written):
    path, originals = written
    info = bag_info(path)
    assert info['complete'] is True
    assert info['message_count'] == 4 * N
    assert {t: v['count'] for t, v in info['topics'].items()} == {t: N for t in TOPICS}
    assert {t: v['type'] for t, v in info['topics'].items()} == FULL_TYPE
    all_times = [t for topic in TOPICS for t, _, _ in originals[topic]]
    assert info['start_time_ns'] == min(all_times)
    assert info['end_time_ns'] == max(all_times)
    assert info['duration_ns'] == max(all_times) - min(all_times)
    assert info['compression'] == 'zstd'
    assert info['size_bytes'] == path.stat().st_size
    assert info['chunk_count'] > 1
    assert info['profile'] == 'ros2' and 'rfgun_ros' in info['library']


def test_tolerant_reader_on_complete_file_reads_everything(written):
    path, originals = written
    got = list(read_raw_tolerant(path))
    assert len(got) == 4 * N
    by_topic = {}
    for topic, _, _, _, data in got:
        by_topic.setdefault(topic, []).append(data)
    for topic in TOPICS:
        assert by_topic[topic] == [d for _, _, d in originals[topic]]


@pytest.mark.parametrize('compression', ['none', 'lz4', 'zstd'])
def test_compressions(tmp_path, compression):
    path = tmp_path / f'{compression}.mcap'
    with BagWriter(path, compression=compression, chunk_size=4096) as w:
        w.add_topic('/t', 'sensor_msgs/msg/Temperature')
        for i in range(50):
            w.write_raw('/t', serialize_message(make_temperature(i)), T0 + i)
    info = bag_info(path)
    assert info['compression'] == compression
    assert info['topics']['/t']['count'] == 50
    temps = [d.temperature for _, _, _, d in read_messages(path)]
    assert temps == [make_temperature(i).temperature for i in range(50)]
