"""Generated data sets: deterministic, and a bag round trip gives the same arrays."""
import numpy as np
import pytest

from rfgun_ros.errors import BagError
from rfgun_ros.estimation.dataset import load_bag, write_bag
from rfgun_ros.estimation.generate import GenerationSpec, generate

pytest.importorskip("rclpy.serialization")

SPEC = GenerationSpec("t", 1500.0, seed=5)


def test_generation_is_deterministic_and_bag_round_trip(tmp_path):
    a, cmd = generate(SPEC)
    b, _ = generate(SPEC)
    for k in a.signals:
        assert np.array_equal(a[k], b[k])
    path = tmp_path / "x.mcap"
    n = write_bag(a, path, valve_command=cmd)
    assert n == a.n * 12      # clock, 6 sensors, set point, truth, actuators, P_for, command
    back = load_bag(path)
    assert back.n == a.n
    for k in a.signals:
        assert np.array_equal(back[k], a[k]), k
    assert back.variance["t_g"] == pytest.approx(1e-6)


def test_too_short_bag_names_the_limit(tmp_path):
    a, _ = generate(SPEC)
    path = tmp_path / "short.mcap"
    write_bag(a.slice(0, 300), path)
    with pytest.raises(BagError, match="only 299 s of data"):
        load_bag(path)


def test_bag_bytes_are_reproducible(tmp_path):
    """Zero-filled CDR padding: the same data give the same file, byte for byte."""
    a, cmd = generate(GenerationSpec("b", 1300.0, seed=5))
    p1, p2 = tmp_path / "1.mcap", tmp_path / "2.mcap"
    write_bag(a, p1, valve_command=cmd)
    write_bag(a, p2, valve_command=cmd)
    assert p1.read_bytes() == p2.read_bytes()


def test_actuator_readback_convention(tmp_path):
    """/rfgun/actuators stamped t_k = positions applied over [t_k-1, t_k); row 0 = initial positions."""
    from rfgun_ros import topics as T
    from rfgun_ros.bag import read_messages
    a, cmd = generate(GenerationSpec("c", 1300.0, seed=5))
    path = tmp_path / "c.mcap"
    write_bag(a, path, valve_command=cmd)
    rb = [T.joint_value(m, T.VALVE_JOINT) for _, _, _, m in read_messages(str(path), topics=[T.ACTUATORS])]
    assert rb[0] == a["valve"][0]
    assert np.array_equal(np.array(rb[1:]), a["valve"][:-1])
