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
