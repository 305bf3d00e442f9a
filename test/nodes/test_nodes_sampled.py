"""Sampled timing (#12 item 3) as processes: the MPC on its own clock (sample at t_k + 0.1 s, revise at
t_k + 0.3 s) against plant_sim in real-time mode with /clock every 0.1 s, sensor jitter 0-0.3 s (plant
time, on the clock grid), T_1 every 2nd and T_cw every 5th tick and a T_g dropout; the plant applies
each command from its stamp. One graph (the lockstep comparison is in-process:
test/supervision/test_supervision_sampling.py and bench/bench_sampled.py)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from rfgun_ros import topics
from test_nodes_supervisor import S, Operator, _by_stamp, _commands, _graph, _scenario  # noqa: E402

pytestmark = pytest.mark.integration

N = 90                      # ticks (1 s)
DROP = (70, 76)             # T_g not published for 70 <= t < 76 s


def test_sampled_mpc_stamps_dropout_and_rates(tmp_path, ros_env):
    """Behaviour that holds under any load (nothing here is a wall-clock band):
    - commands only from the mode's commander, stamped with sample instants on the node clock (the
      plant's 0.1 s grid), one per sample plus one per revision; the plant counted every command
      it got while running;
    - a sensor at another rate is used at its own rate: T_cw (every 5 s, max age 12.5 s) is never
      stale by the age rule after t = 0, T_1 (every 2nd tick) never either (a sample is also stale
      when its reading is still on its way: under load; the node counts those, `stale_late`, and
      they are not the age rule's);
    - a stale signal is a dropout with the lockstep rules: T_g missing 70-75 s (last reading 69 s,
      max age 2.5 s) is stale by age at exactly the samples of 72-75 s -> the valve is held at each
      sample with T_g stale (by age or late);
    - no runaway through a +0.5 K cold-water step."""
    scn = _scenario(tmp_path, N, "smp", cw_step=(40.0, 0.5))
    ctrl = {"timing": "sampled", "sample_phase_s": 0.1, "resample_phase_s": 0.3, "max_age_per_signal": "t_cw:12.5"}
    plant = {"mode": "realtime", "rate_factor": 10.0, "command_timing": "latest", "clock_substeps": 10,
             "integration_step_s": 0.1, "sensor_jitter_s": 0.3, "sensor_every_ticks": "t_1:2;t_cw:5",
             "sensor_faults": f"t_g:dropout:{DROP[0]}:{DROP[1]}"}
    la, bag = _graph(tmp_path, ros_env, scn, "AUTO", plant_extra=plant, mpc_extra=ctrl, pid_extra=ctrl,
                     supervisor_extra={"tick_grid_s": 1.0})
    op = Operator(ros_env)
    try:
        op.ready(la)
        op.start_plant()
        op.finish(la)
    finally:
        op.close()
        la.stop()
    st = json.loads((tmp_path / "plant_sim.json").read_text())
    mpc = json.loads((tmp_path / "mpc_controller.json").read_text())
    truth = _by_stamp(bag, topics.TRUTH_T_G)
    sp = _by_stamp(bag, topics.SETPOINT)
    assert len(truth) == N and set(truth) == {k * S for k in range(N)}
    dev = np.array([truth[k] - sp[k] for k in sorted(truth)]) * 1e3
    print(f"peak {np.max(np.abs(dev)):.3f} mK, rms {np.sqrt(np.mean(dev ** 2)):.3f} mK, plant {st['command_timing']}, "
          f"missed {st['missed']}, mpc {mpc['sampled']}, held {mpc['held_ticks']}")
    assert np.max(np.abs(dev)) < 38.0                               # no runaway (capture range)
    cmds = _commands(bag)
    assert cmds and {c[1] for c in cmds} == {"mpc_controller"}
    stamps = [c[0] for c in cmds]
    assert stamps == sorted(set(stamps)) and all(t % (S // 10) == 0 for t in stamps)   # node clock: the 0.1 s grid
    # every sample answered once, plus its revisions: nothing else is published
    assert len(cmds) == mpc["ticks"] + mpc["sampled"]["revisions"], (len(cmds), mpc["ticks"], mpc["sampled"])
    assert mpc["sampled"]["revisions"] > 0
    during = [c for c in cmds if c[0] < (N - 1) * S]               # (the last period's may come after the end)
    assert len(during) <= st["command_timing"]["commands"] <= len(cmds)
    # stale by the age rule: stale samples less those a reading arrived for after the sample
    # (load: the reading was on its way; counted by the node, `stale_late`)
    stale, late = mpc["sampled"]["stale"], mpc["sampled"]["stale_late"]
    by_age = {k: stale[k] - late[k] for k in stale}
    assert by_age["t_cw"] <= 1 and by_age["t_1"] <= 1, (stale, late)   # (at most the very first sample)
    # T_g stale by age: the samples of 72-75 s (at 76 s or 0 s only if that reading came late)
    assert by_age["t_g"] == 4, (stale, late)
    assert mpc["held_ticks"] == stale["t_g"]                       # each stale T_g sample held the valve
