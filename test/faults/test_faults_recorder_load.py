"""The recorder under load loses nothing (issue #14), and a loss is never silent.

Stress: a calm 1500-tick scenario in lockstep with both cores saturated by two spinning processes
and the recorder slowed to 0.5 ms per message (``write_delay_s``, a slow disk), so it cannot keep
up with the graph. (The old settings' run used the default scenario's 7200 ticks until
2026-12-21: 63 s; 1500 ticks lose hundreds of messages per topic with them all the same -- 267 of
1500 on /rfgun/sensors/t_g, 645 on /diagnostics, in 26 s -- and the test only needs one.)

* Old settings (recorder reader KEEP_LAST 1000/100 via ``RFGUN_LEGACY_RECORDER_QOS=1``, no flow
  control ``recorder_window_ticks=0``, recorder at nice 0): messages are lost, and ``rfgun sim`` says so -- one error
  line per topic naming counts and missing stamps, exit code 1 -- and its summary prints no NaN.
* New settings (rfgun sim's defaults: KEEP_ALL reader, flow control window of 100 ticks, the
  recorder at nice 10 below the two spinning processes): the bag
  holds exactly what every publisher counted, per topic and stamp, and the plant waited for the
  recorder (its stats count the waits).
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from rfgun_ros import topics
from rfgun_ros.bag import read_messages
from rfgun_ros.bag.verify import bag_stamps, published_from_stats

pytestmark = [pytest.mark.integration, pytest.mark.slow]

HOG = "import time\nend = time.monotonic() + {s}\nwhile time.monotonic() < end:\n    pass\n"
SLOW_WRITE_S = 0.0005


#: both runs: 1500 ticks (of the default scenario's 7200) are enough for the recorder to fall a
#: flow-control window (100 ticks) behind many times over, and (old settings) its KEEP_LAST 1000
#: readers to overflow
SHORT_TICKS = 1500


def _short_scenario(tmp_path: Path) -> Path:
    doc = {"format": "rfgun_ros/scenario/1", "name": "recorder_stress", "duration_s": SHORT_TICKS,
           "control_period_s": 1.0, "seed": 3, "llrf_model": "amplitude_loop", "sensor_noise_std_K": 0.001,
           "cold_water_degC": [{"type": "constant", "value": 40.0}]}
    path = tmp_path / "recorder_stress.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return path


def _sim(env, run_dir: Path, *extra: str, scenario: str = "default") -> subprocess.CompletedProcess:
    hogs = [subprocess.Popen([sys.executable, "-c", HOG.format(s=400)]) for _ in range(2)]
    try:
        return subprocess.run(
            [sys.executable, "-m", "rfgun_ros.cli", "sim", scenario, "--controller", "pid", "--run-dir",
             str(run_dir), "--no-plot", "--param", f"mcap_recorder.write_delay_s={SLOW_WRITE_S}", *extra],
            env=env, capture_output=True, text=True, timeout=420)
    finally:
        for h in hogs:
            h.kill()
            h.wait()


def _stats_files(run_dir: Path):
    return sorted(run_dir.glob("*.stats.json"))


def test_old_settings_lose_messages_and_say_so(tmp_path, ros_env):
    env = dict(ros_env, RFGUN_LEGACY_RECORDER_QOS="1")
    run_dir = tmp_path / "old"
    # (and the recorder at the loop's priority, as before its ``nice`` parameter: at nice 10 against
    # the two spinning processes it only loses more, in a longer run)
    res = _sim(env, run_dir, "--param", "plant_sim.recorder_window_ticks=0", "--param", "mcap_recorder.nice=0",
               scenario=str(_short_scenario(tmp_path)))
    assert res.returncode == 1, res.stdout + res.stderr
    published = published_from_stats(_stats_files(run_dir), skip_nodes=["mcap_recorder"])
    recorded = bag_stamps(run_dir / "run.mcap")
    lost = {t: published[t].count - recorded.get(t).count for t in published
            if recorded.get(t) is None or recorded[t].count < published[t].count}
    assert lost, "the stress did not reproduce the loss"
    errors = [ln for ln in res.stderr.splitlines() if ln.startswith("rfgun sim: error: /")]
    # one error line per topic with a loss, naming the topic and its counts
    assert sorted(ln.split(": ")[2] for ln in errors) == sorted(lost)
    for ln in errors:
        topic = ln.split(": ")[2]
        assert f"{lost[topic]} of {published[topic].count} published" in ln
    assert "nan" not in res.stdout.lower()


def test_new_settings_record_every_message(tmp_path, ros_env):
    run_dir = tmp_path / "new"
    res = _sim(ros_env, run_dir, scenario=str(_short_scenario(tmp_path)))
    assert res.returncode == 0, res.stdout + res.stderr
    published = published_from_stats(_stats_files(run_dir), skip_nodes=["mcap_recorder"])
    recorded = bag_stamps(run_dir / "run.mcap")
    assert published["/clock"].count == SHORT_TICKS
    # /diagnostics also holds the recorder's own status messages (not counted above): leave them out
    # (every 5 wall s: a fast run may have none)
    own = sum(1 for _t, _ty, _l, m in read_messages(str(run_dir / "run.mcap"), topics=[topics.DIAGNOSTICS])
              if m.status[0].name == "rfgun/mcap_recorder")
    for topic, log in published.items():
        extra = own if topic == topics.DIAGNOSTICS else 0
        assert recorded[topic].count == log.count + extra, topic
        if not extra:
            assert recorded[topic].stamps() == log.stamps(), topic
        else:
            assert not log.stamps() - recorded[topic].stamps(), topic
    plant = json.loads((run_dir / "plant_sim.stats.json").read_text())
    # the recorder could not keep up: the plant waited for it (flow control), nothing was dropped
    assert plant["flow_control"]["recorder_waits"] > 0
    # ... at the shipped priority below the loop's, every thread and its own session's group
    log = (run_dir / "mcap_recorder.log").read_text()
    assert "nice 10 on" in log and "own session's scheduling group" in log and "nice 10)" in log, log[-2000:]
    assert "error" not in res.stderr
