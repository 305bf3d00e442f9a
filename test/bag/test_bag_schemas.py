"""Schema text (ros2msg, rosbag2 layout) from rfgun_ros.bag.schemas. No rclpy needed here."""
import os
import re
import sys

import pytest
from mcap.records import Schema
from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic
from mcap_ros2.decoder import DecoderFactory

from rfgun_ros.bag import schemas
from rfgun_ros.bag.schemas import DELIMITER, message_definition
from rfgun_ros.errors import BagError, ConfigError

SEP = '\n' + '=' * 80 + '\n'


def _msg_path(pkg, name):
    path = schemas.find_msg_file(pkg, name)
    assert path is not None, f'{pkg}/{name} not in the ament index'
    return path


def _read(pkg, name):
    with open(_msg_path(pkg, name), encoding='utf-8') as f:
        return f.read()


def test_delimiter_is_80_equals():
    assert DELIMITER == '=' * 80


def test_temperature_layout_exact():
    text = message_definition('sensor_msgs/msg/Temperature')
    expected = (_read('sensor_msgs', 'Temperature')
                + SEP + 'MSG: std_msgs/Header\n' + _read('std_msgs', 'Header')
                + SEP + 'MSG: builtin_interfaces/Time\n' + _read('builtin_interfaces', 'Time'))
    assert text == expected


def test_temperature_dependencies_once_each():
    text = message_definition('sensor_msgs/msg/Temperature')
    msg_lines = re.findall(r'^MSG: (\S+)$', text, flags=re.MULTILINE)
    assert msg_lines == ['std_msgs/Header', 'builtin_interfaces/Time']
    assert text.count('\nMSG: std_msgs/Header\n') == 1
    assert text.count('\nMSG: builtin_interfaces/Time\n') == 1
    assert len(re.findall(r'^={80}$', text, flags=re.MULTILINE)) == 2
    # the root comes first, without a delimiter
    assert text.startswith(_read('sensor_msgs', 'Temperature'))


def test_both_name_forms_and_cache():
    a = message_definition('sensor_msgs/msg/Temperature')
    b = message_definition('sensor_msgs/Temperature')
    assert a == b
    assert message_definition('sensor_msgs/msg/Temperature') is a  # cached


def test_temperature_decodable_by_mcap_ros2():
    """mcap_ros2 builds a decoder from our text and round-trips a message with its encoder."""
    text = message_definition('sensor_msgs/msg/Temperature')
    enc = serialize_dynamic('sensor_msgs/msg/Temperature', text)['sensor_msgs/msg/Temperature']
    data = enc({'header': {'stamp': {'sec': 12, 'nanosec': 345}, 'frame_id': 'gun_iris'},
                'temperature': 61.35, 'variance': 1e-4})
    schema = Schema(id=1, name='sensor_msgs/msg/Temperature', encoding='ros2msg',
                    data=text.encode())
    msg = DecoderFactory().decoder_for('cdr', schema)(data)
    assert msg.header.frame_id == 'gun_iris'
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (12, 345)
    assert msg.temperature == 61.35 and msg.variance == 1e-4


@pytest.mark.parametrize('type_name', [
    'rosgraph_msgs/msg/Clock', 'sensor_msgs/msg/JointState',
    'diagnostic_msgs/msg/DiagnosticArray', 'std_msgs/msg/Float64MultiArray',
    'geometry_msgs/msg/PoseWithCovarianceStamped', 'std_msgs/msg/String'])
def test_common_types_parse(type_name):
    text = message_definition(type_name)
    decoders = generate_dynamic(type_name, text)
    assert type_name in decoders
    names = re.findall(r'^MSG: (\S+)$', text, flags=re.MULTILINE)
    assert len(names) == len(set(names))


def test_diagnostic_array_dependencies():
    text = message_definition('diagnostic_msgs/DiagnosticArray')
    names = re.findall(r'^MSG: (\S+)$', text, flags=re.MULTILINE)
    # sorted per message, depth first, same-package names qualified, each once
    assert names == ['diagnostic_msgs/DiagnosticStatus', 'diagnostic_msgs/KeyValue',
                     'std_msgs/Header', 'builtin_interfaces/Time']


# --- a synthetic package exercising the .msg syntax -------------------------------------------

ROOT = """\
# Root of a synthetic package: comments, constants, defaults, bounds and arrays.
int32 MAX_ITEMS=5      # constant
string GREETING="hi # not a comment"
float64 gain 1.5       # field with a default
string<=5 name
string<=5[<=3] names
uint8[16] uuid
float64[] data
bool[] flags
Inner inner            # same-package reference
fake_msgs/Leaf leaf
fake_msgs/Leaf[2] two_leaves
Leaf[<=4] some_leaves
builtin_interfaces/Time t
"""
INNER = """\
Leaf leaf
std_msgs/Header header
"""
LEAF = """\
float32 x
"""


@pytest.fixture
def fake_prefix(tmp_path, monkeypatch):
    msg_dir = tmp_path / 'share' / 'fake_msgs' / 'msg'
    msg_dir.mkdir(parents=True)
    (msg_dir / 'Root.msg').write_text(ROOT)
    (msg_dir / 'Inner.msg').write_text(INNER)
    (msg_dir / 'Leaf.msg').write_text(LEAF)
    (msg_dir / 'Broken.msg').write_text('Missing thing\n')
    monkeypatch.setenv('AMENT_PREFIX_PATH',
                       str(tmp_path) + os.pathsep + (os.environ.get('AMENT_PREFIX_PATH')
                                                     or sys.prefix))
    schemas.clear_cache()
    yield tmp_path
    schemas.clear_cache()


def _expected_root():
    return (ROOT
            + SEP + 'MSG: builtin_interfaces/Time\n' + _read('builtin_interfaces', 'Time')
            + SEP + 'MSG: fake_msgs/Inner\n' + INNER
            + SEP + 'MSG: fake_msgs/Leaf\n' + LEAF
            + SEP + 'MSG: std_msgs/Header\n' + _read('std_msgs', 'Header'))


def test_synthetic_fallback_scan(fake_prefix):
    """No ament index marker: found by scanning AMENT_PREFIX_PATH."""
    assert message_definition('fake_msgs/msg/Root') == _expected_root()


def test_synthetic_via_ament_index(fake_prefix):
    marker = fake_prefix / 'share' / 'ament_index' / 'resource_index' / 'packages'
    marker.mkdir(parents=True)
    (marker / 'fake_msgs').write_text('')
    from ament_index_python.packages import get_package_share_directory
    assert get_package_share_directory('fake_msgs') == str(fake_prefix / 'share' / 'fake_msgs')
    assert message_definition('fake_msgs/Root') == _expected_root()


def test_synthetic_dependencies_parser():
    assert schemas.msg_dependencies(ROOT, 'fake_msgs') == [
        'builtin_interfaces/Time', 'fake_msgs/Inner', 'fake_msgs/Leaf']
    assert schemas.msg_dependencies(INNER, 'fake_msgs') == ['fake_msgs/Leaf', 'std_msgs/Header']
    assert schemas.msg_dependencies('Header h\n', 'my_pkg') == ['my_pkg/Header']
    other = ('bool[] flags [true, false]\nwstring wide\nwstring<=3[] w3\n'
             'int8[<=2] small [1, 2]\n  # indented comment Foo bar\n\n'
             'byte B=1\nchar C=2\n')
    assert schemas.msg_dependencies(other, 'p') == []
    with pytest.raises(BagError, match='cannot parse'):
        schemas.msg_dependencies('9bad name\n', 'p')


def test_synthetic_roundtrip_through_mcap_ros2(fake_prefix):
    text = message_definition('fake_msgs/msg/Root')
    enc = serialize_dynamic('fake_msgs/msg/Root', text)['fake_msgs/msg/Root']
    leaf = {'x': 2.5}
    value = {
        'gain': 3.0, 'name': 'abc', 'names': ['a', 'bb'], 'uuid': list(range(16)),
        'data': [1.0, 2.0], 'flags': [True],
        'inner': {'leaf': {'x': 1.0},
                  'header': {'stamp': {'sec': 1, 'nanosec': 2}, 'frame_id': 'f'}},
        'leaf': leaf, 'two_leaves': [leaf, leaf], 'some_leaves': [leaf],
        't': {'sec': 7, 'nanosec': 8},
    }
    data = enc(value)
    decoded = generate_dynamic('fake_msgs/msg/Root', text)['fake_msgs/msg/Root'](data)
    assert decoded.inner.header.frame_id == 'f'
    assert [leaf.x for leaf in decoded.two_leaves] == [2.5, 2.5]
    assert decoded.t.sec == 7


def test_missing_type_names_it(fake_prefix):
    with pytest.raises(BagError, match='fake_msgs/msg/Nope'):
        message_definition('fake_msgs/msg/Nope')
    with pytest.raises(BagError, match='fake_msgs/msg/Missing.*fake_msgs/Broken'):
        message_definition('fake_msgs/msg/Broken')
    with pytest.raises(BagError, match='no_such_pkg'):
        message_definition('no_such_pkg/msg/Thing')


@pytest.mark.parametrize('bad', ['Temperature', 'sensor_msgs/srv/Temperature', 'a/b/c/d', '',
                                 'sensor_msgs/msg/'])
def test_bad_type_names(bad):
    with pytest.raises(BagError):
        message_definition(bad)


def test_error_hierarchy():
    assert issubclass(BagError, OSError)
    assert issubclass(ConfigError, ValueError)
    from rfgun_ros.errors import ModelError, SolverError
    assert issubclass(ModelError, RuntimeError) and issubclass(SolverError, RuntimeError)


def test_bag_package_does_not_import_rclpy():
    import subprocess
    code = ('import sys, rfgun_ros, rfgun_ros.bag, rfgun_ros.errors; '
            'bad = [m for m in sys.modules if m == "rclpy" or m.startswith("rclpy.")]; '
            'print(bad); sys.exit(1 if bad else 0)')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
