"""BagWriter refuses what it must refuse, with BagError (an OSError) naming the path."""
import os
import subprocess
import sys
import textwrap

import pytest

from rfgun_ros.bag import BagWriter, bag_info, read_raw
from rfgun_ros.errors import BagError, ConfigError


def _small_bag(path, n=3):
    with BagWriter(path) as w:
        w.add_topic('/x', 'std_msgs/msg/Float64')
        for i in range(n):
            w.write_raw('/x', b'\x00\x01\x00\x00' + float(i).hex().encode()[:8], 1000 + i)
    return path


def test_overwrite_refused_and_file_untouched(tmp_path):
    path = _small_bag(tmp_path / 'a.mcap')
    before = path.read_bytes()
    with pytest.raises(BagError) as err:
        BagWriter(path)
    assert str(path) in str(err.value)
    assert isinstance(err.value, OSError)
    assert path.read_bytes() == before


def test_overwrite_allowed_when_asked(tmp_path):
    path = _small_bag(tmp_path / 'a.mcap', n=3)
    _ = path.read_bytes()
    with BagWriter(path, overwrite=True) as w:
        w.add_topic('/y', 'std_msgs/Float64')
    info = bag_info(path)
    assert info['message_count'] == 0 and list(info['topics']) == ['/y']


def test_missing_directory_refused(tmp_path):
    path = tmp_path / 'no' / 'such' / 'dir' / 'b.mcap'
    with pytest.raises(BagError, match='does not exist'):
        BagWriter(path)


def test_parent_is_a_file_refused(tmp_path):
    blocker = tmp_path / 'file'
    blocker.write_text('x')
    with pytest.raises(BagError):
        BagWriter(blocker / 'b.mcap')


def test_path_is_a_directory_refused(tmp_path):
    with pytest.raises(BagError, match='directory'):
        BagWriter(tmp_path, overwrite=True)


UNWRITABLE_CHILD = textwrap.dedent('''
    import sys
    from rfgun_ros.bag import BagWriter
    from rfgun_ros.errors import BagError
    try:
        BagWriter(sys.argv[1])
    except BagError as exc:
        print('BagError:', exc)
        sys.exit(0)
    print('no error')
    sys.exit(3)
''')


def _drop_dac_capabilities():
    """preexec_fn: drop CAP_DAC_OVERRIDE and CAP_DAC_READ_SEARCH from the bounding set, so
    the exec'd child (still uid 0) is subject to permission bits like any user."""
    import ctypes
    libc = ctypes.CDLL(None, use_errno=True)
    PR_CAPBSET_DROP = 24
    for cap in (1, 2):  # CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH
        if libc.prctl(PR_CAPBSET_DROP, cap, 0, 0, 0) != 0:
            os._exit(77)


def test_unwritable_directory_refused(tmp_path):
    """A directory without write permission: BagError at construction, naming the path.

    Root ignores permission bits, so as root (CI) the check runs in a child process without
    the DAC override capabilities; otherwise it runs in this process."""
    locked = tmp_path / 'locked'
    locked.mkdir()
    target = locked / 'c.mcap'
    os.chmod(locked, 0o555)
    try:
        if os.geteuid() != 0:
            with pytest.raises(BagError) as err:
                BagWriter(target)
            assert str(target) in str(err.value)
        else:
            res = subprocess.run([sys.executable, '-c', UNWRITABLE_CHILD, str(target)],
                                 preexec_fn=_drop_dac_capabilities, capture_output=True,
                                 text=True, timeout=120)
            if res.returncode == 77:
                pytest.skip('cannot drop capabilities here (prctl refused)')
            assert res.returncode == 0, res.stdout + res.stderr
            assert 'BagError' in res.stdout and str(target) in res.stdout
            assert 'not writable' in res.stdout or 'Permission denied' in res.stdout
        assert not target.exists()
    finally:
        os.chmod(locked, 0o755)


def test_write_on_unregistered_topic_and_after_close(tmp_path):
    w = BagWriter(tmp_path / 'd.mcap')
    with pytest.raises(BagError, match='/nope'):
        w.write_raw('/nope', b'', 1)
    w.add_topic('/x', 'std_msgs/msg/Float64')
    w.close()
    w.close()  # idempotent
    with pytest.raises(BagError, match='closed'):
        w.write_raw('/x', b'', 1)


def test_topic_reregistration(tmp_path):
    with BagWriter(tmp_path / 'e.mcap') as w:
        a = w.add_topic('/x', 'std_msgs/msg/Float64')
        assert w.add_topic('/x', 'std_msgs/Float64') == a
        b = w.add_topic('/y', 'std_msgs/msg/Float64', 'qos: yaml')
        assert b != a
        with pytest.raises(BagError, match='/x'):
            w.add_topic('/x', 'std_msgs/msg/String')
        with pytest.raises(BagError, match='no_such_pkg'):
            w.add_topic('/z', 'no_such_pkg/msg/Thing')
    info = bag_info(tmp_path / 'e.mcap')
    assert info['topics']['/y']['offered_qos_profiles'] == 'qos: yaml'
    assert info['topics']['/x']['offered_qos_profiles'] == ''
    assert set(info['topics']) == {'/x', '/y'}


def test_bad_options(tmp_path):
    with pytest.raises(ConfigError, match='compression'):
        BagWriter(tmp_path / 'f.mcap', compression='gzip')
    with pytest.raises(ConfigError, match='chunk_size'):
        BagWriter(tmp_path / 'f.mcap', chunk_size=0)
    assert not (tmp_path / 'f.mcap').exists()


def test_reader_errors(tmp_path):
    with pytest.raises(BagError, match='does not exist'):
        list(read_raw(tmp_path / 'missing.mcap'))
    junk = tmp_path / 'junk.mcap'
    junk.write_bytes(b'not an mcap file at all' * 10)
    with pytest.raises(BagError):
        list(read_raw(junk))
    with pytest.raises(BagError):
        bag_info(junk)


def test_qos_profiles_yaml():
    import yaml
    from rfgun_ros.bag import qos_profiles_yaml
    (profile,) = yaml.safe_load(qos_profiles_yaml('best_effort', 'transient_local', depth=1))
    assert profile['reliability'] == 'best_effort'
    assert profile['durability'] == 'transient_local'
    assert profile['history'] == 'keep_last' and profile['depth'] == 1
    assert profile['deadline'] == {'sec': 0, 'nsec': 0}
    assert profile['avoid_ros_namespace_conventions'] is False
    with pytest.raises(ConfigError, match='reliability'):
        qos_profiles_yaml('sometimes')
