"""``rfgun report`` / ``rfgun bag info`` on synthetic bags whose figures are known in closed form.

The bags are written with BagWriter + rclpy serialization (rclpy only here, to make the CDR
bytes). Signals, tick k = 0..N-1, t_k = T0_S + k * DT_S:

* T_g,true - T_g,SP = A * sin(2 pi k / P) with N a multiple of P, so over whole periods
  sum sin^2 = N / 2 exactly and RMS = A / sqrt(2); peak = A (k = P/4 hits sin = 1);
* the *sensor* T_g carries a 5 mK offset that the report must NOT use (figures are on the truth);
* valve = a triangle rising and falling by DV per tick, so the travel is (N - 1) * DV.
"""
import json
import math

import pytest

rclpy_serialization = pytest.importorskip("rclpy.serialization")
from sensor_msgs.msg import JointState, Temperature  # noqa: E402

from rfgun_ros import cli, topics  # noqa: E402
from rfgun_ros.bag import BagWriter  # noqa: E402
from rfgun_ros.errors import BagError  # noqa: E402
from rfgun_ros.report import bag_labels, report_rows, write_report  # noqa: E402

serialize = rclpy_serialization.serialize_message

N, P = 400, 100            # ticks, period in ticks (N / P = 4 whole periods)
DT_S, T0_S = 1.0, 1000.0   # tick, first stamp (s of plant time)
SP = 61.35                 # degC
V0, DV = 0.3, 0.0005       # valve triangle: start, step per tick


def _time_ns(k):
    return int(round((T0_S + k * DT_S) * 1e9))


def _temp(k, value):
    m = Temperature()
    m.header.stamp = topics.ns_to_stamp(_time_ns(k))
    m.temperature = float(value)
    m.variance = 1e-6
    return serialize(m)


def _joint(k, name, value):
    m = JointState()
    m.header.stamp = topics.ns_to_stamp(_time_ns(k))
    m.name = [name]
    m.position = [float(value)]
    return serialize(m)


def valve_at(k):
    """Triangle: up by DV per tick until N/2, then down by DV per tick (N - 1 steps of DV)."""
    return V0 + DV * (k if k <= N // 2 else N - k)


def make_bag(path, amp_mK, compression="zstd", extra_topic=False):
    """Write the synthetic run; returns {topic: count}."""
    with BagWriter(path, compression=compression) as w:
        for name, type_name in ((topics.TRUTH_T_G, "sensor_msgs/msg/Temperature"),
                                (topics.SENSOR_TOPICS["t_g"], "sensor_msgs/msg/Temperature"),
                                (topics.SETPOINT, "sensor_msgs/msg/Temperature"),
                                (topics.SENSOR_TOPICS["t_cw"], "sensor_msgs/msg/Temperature"),
                                (topics.ACTUATORS, "sensor_msgs/msg/JointState"),
                                (topics.FORWARD_POWER, "sensor_msgs/msg/JointState")):
            w.add_topic(name, type_name)
        if extra_topic:
            w.add_topic("/unused", "sensor_msgs/msg/Temperature")  # registered, no messages
        for k in range(N):
            e = amp_mK * 1e-3 * math.sin(2 * math.pi * k / P)
            t = _time_ns(k)
            w.write_raw(topics.TRUTH_T_G, _temp(k, SP + e), t)
            w.write_raw(topics.SENSOR_TOPICS["t_g"], _temp(k, SP + e + 0.005), t)
            w.write_raw(topics.SETPOINT, _temp(k, SP), t)
            w.write_raw(topics.SENSOR_TOPICS["t_cw"], _temp(k, 20.0), t)
            w.write_raw(topics.ACTUATORS, _joint(k, topics.VALVE_JOINT, valve_at(k)), t)
            # every other tick only: the count of this topic differs from the others
            if k % 2 == 0:
                w.write_raw(topics.FORWARD_POWER, _joint(k, topics.FORWARD_POWER_JOINT, 5.0e3), t)
        return dict(w.counts)


def _inside_count(amp_mK, band_mK, ks):
    """#k with |amp sin(2 pi k/P)| <= band, for band/amp = 1/2: |sin| <= 1/2 <=> the angle
    mod 180 deg is in [0, 30] or [150, 180); angle in tenths of a degree = 3600 k / P (exact
    integer for P = 100), so the count is exact integer arithmetic."""
    assert band_mK * 2 == amp_mK and 3600 % P == 0
    return sum(1 for k in ks if (3600 // P * k) % 1800 <= 300 or (3600 // P * k) % 1800 >= 1500)


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    d = tmp_path_factory.mktemp("bags")
    small, large = d / "pid.mcap", d / "mpc.mcap"
    make_bag(small, 2.0)
    make_bag(large, 20.0)
    return small, large


def test_figures_match_closed_form(bags):
    small, large = bags
    rows = {r["label"]: r for r in report_rows([small, large])}
    assert set(rows) == {"pid", "mpc"}
    s, g = rows["pid"], rows["mpc"]
    # RMS of A sin over whole periods = A / sqrt(2); peak = A
    assert s["rms_mK"] == pytest.approx(2.0 / math.sqrt(2), rel=1e-9)
    assert g["rms_mK"] == pytest.approx(20.0 / math.sqrt(2), rel=1e-9)
    assert s["peak_mK"] == pytest.approx(2.0, rel=1e-9)
    assert g["peak_mK"] == pytest.approx(20.0, rel=1e-9)
    assert s["inside_band_pct"] == 100.0
    assert g["inside_band_pct"] == pytest.approx(100.0 * _inside_count(20.0, 10.0, range(N)) / N, abs=1e-12)
    # settling to +-1 mK for the 2 mK run: first tick after the last one with |sin| > 1/2
    last_out = max(k for k in range(N) if 300 < (3600 // P * k) % 1800 < 1500)
    assert s["settling_time_s"] == pytest.approx((last_out + 1) * DT_S, abs=1e-6)
    # valve travel: N - 1 steps of DV each
    assert s["valve_travel"] == pytest.approx((N - 1) * DV, rel=1e-9)
    assert s["samples"] == N and g["samples"] == N
    assert s["duration_s"] == pytest.approx((N - 1) * DT_S, abs=1e-9)


def test_skip_keeps_whole_periods(bags):
    small, _ = bags
    (r,) = report_rows([small], skip_s=P * DT_S)  # drop the first period: 3 whole periods left
    assert r["samples"] == N - P
    assert r["rms_mK"] == pytest.approx(math.sqrt(2), rel=1e-9)
    assert r["duration_s"] == pytest.approx((N - P - 1) * DT_S, abs=1e-9)


def test_cli_report_writes_table_json_plot(bags, tmp_path, capsys):
    small, large = bags
    out = tmp_path / "rep"
    assert cli.main(["report", str(small), str(large), "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "pid" in printed and "mpc" in printed
    doc = json.loads((out / "report.json").read_text())
    assert [r["label"] for r in doc["runs"]] == ["pid", "mpc"]
    assert doc["runs"][0]["rms_mK"] == pytest.approx(math.sqrt(2), rel=1e-9)
    md = (out / "report.md").read_text()
    assert f"| pid | {math.sqrt(2):.3f} | 2.000 | 100.00 |" in md
    assert (out / "report.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_not_settled_is_null_in_json(tmp_path):
    bag = tmp_path / "wide.mcap"
    make_bag(bag, 20.0)
    # the last tick k = N-1 has |e| = 20 sin(2 pi / P) = 1.25 mK > 1 mK: never settles
    assert 20.0 * abs(math.sin(2 * math.pi * (N - 1) / P)) > 1.0
    doc = write_report([bag], tmp_path / "o", plot=False)
    assert doc["runs"][0]["settling_time_s"] is None
    assert json.loads((tmp_path / "o" / "report.json").read_text())["runs"][0]["settling_time_s"] is None
    assert not (tmp_path / "o" / "report.png").exists()


def test_labels_from_file_names():
    assert bag_labels(["a/pid.mcap", "b/mpc.mcap"]) == ["pid", "mpc"]
    assert bag_labels(["runs/x/run.mcap", "runs/y/run.mcap"]) == ["x/run", "y/run"]
    assert bag_labels(["x/run.mcap", "x/run.mcap"]) == ["x/run#1", "x/run#2"]


@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_bag_info_counts_exact(tmp_path, capsys, compression):
    bag = tmp_path / "info.mcap"
    counts = make_bag(bag, 2.0, compression=compression, extra_topic=True)
    assert cli.main(["bag", "info", str(bag), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert {t: d["count"] for t, d in info["topics"].items()} == {**counts, "/unused": 0}
    assert info["topics"][topics.FORWARD_POWER]["count"] == N // 2
    assert info["message_count"] == 5 * N + N // 2
    assert info["start_time_ns"] == _time_ns(0) and info["end_time_ns"] == _time_ns(N - 1)
    assert info["compression"] == compression
    assert info["size_bytes"] == bag.stat().st_size
    assert info["topics"][topics.ACTUATORS]["type"] == "sensor_msgs/msg/JointState"
    assert cli.main(["bag", "info", str(bag)]) == 0
    text = capsys.readouterr().out
    assert f"Messages:          {5 * N + N // 2}\n" in text
    assert f"Duration:          {(N - 1) * DT_S:.9f} s" in text
    line = next(ln for ln in text.splitlines() if f"Topic: {topics.FORWARD_POWER} " in ln)
    assert f"Count: {N // 2} " in line and "Type: sensor_msgs/msg/JointState" in line


def test_errors_are_one_line(tmp_path, capsys):
    missing = tmp_path / "nope.mcap"
    assert cli.main(["bag", "info", str(missing)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "does not exist" in err and str(missing) in err
    assert cli.main(["report", str(missing), "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(missing) in err
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not a bag at all")
    assert cli.main(["bag", "info", str(junk)]) == 2
    assert "not an MCAP file" in capsys.readouterr().err
    # a bag cut short (recorder killed): report refuses with BagError naming the file
    good = tmp_path / "good.mcap"
    make_bag(good, 2.0)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(BagError, match="cut.mcap"):
        report_rows([cut])
    # a bag without the plant's truth topic is not a run
    other = tmp_path / "other.mcap"
    with BagWriter(other) as w:
        w.add_topic("/x", "sensor_msgs/msg/Temperature")
        w.write_raw("/x", _temp(0, 1.0), 1)
    with pytest.raises(BagError, match="not a plant_sim run"):
        report_rows([other])


def test_rosbag2_directory_accepted(tmp_path, capsys):
    d = tmp_path / "rosbag2_dir"
    d.mkdir()
    make_bag(d / "rosbag2_dir_0.mcap", 2.0)
    (r,) = report_rows([d])
    assert r["rms_mK"] == pytest.approx(math.sqrt(2), rel=1e-9)
    (d / "second.mcap").write_bytes((d / "rosbag2_dir_0.mcap").read_bytes())
    assert cli.main(["bag", "info", str(d)]) == 2
    assert "2 .mcap files" in capsys.readouterr().err
