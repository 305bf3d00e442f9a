"""Link cuts between the hosts of a real-time run (three network-namespace hosts, DDS over UDP).

One real-time run (plant mode realtime, rate 10: 1 plant s = 0.1 wall s) of a calm scenario,
every node with the test-only Fast DDS profile test/multihost/fastdds_short_lease.xml (the
deployment's writer heartbeat 0.2 s plus a participant lease of 6 wall s instead of Fast DDS's
20 s, so that a cut longer than the lease takes seconds, not minutes), with, in sequence (wall s;
``ip link set eth0 down`` on the host, then ``up``):

* the controller host cut for 4 s (longer than ``command_hold_s``, 3 wall s, shorter than the
  lease), then for 8 s (the lease expires: the hosts forget each other and discover each other
  again after the restore);
* the recorder host cut for 3 s, then for 8 s (longer than the lease).

Checked against the plant's fault rules (docs/faults.md) and the publishers' own records:

* controller lost: the plant holds the command from the first tick whose answer could not come,
  goes to the safe valve exactly ``command_hold_s`` later, resumes at the first answered tick
  after the link returns; the resumption is bumpless (no command step above the drive's slew
  limit, no rate-limited tick in the run); the gun stays inside the capture range;
* recorder lost: per topic, published (stats) = recorded + missing; a message is missing only if
  it was published while the recorder was cut off or before the first message reached it after
  the link came back; every message published during a cut is in the bag late or is missing;
* the lease: after a cut shorter than it, everything of the cut is resent (the recorder gets all
  of it late; the controller gets the backlog and skips it as stale); after a cut longer than it
  nothing is (the writers had dropped the forgotten host's readers: the recorder gets none of it,
  the controller no backlog), and the hosts find each other again (the controller answers, every
  topic reaches the recorder again);
* discovery stays unicast to the lab's hosts with this profile (a sniffer on the links' bridge:
  no multicast, no destination outside the lab; no multicast socket or group on any host).

``RFGUN_LINKCUT=issue`` runs issue #13's own cuts instead (controller host 5 s and 60 s, recorder
host 5 s and 23 s) with the deployment's profile (Fast DDS's 20 s lease): 114 wall s.

The measured figures (peak |T_g - SP|, detection and resumption times, messages late / never
per topic) are printed and appended to $RFGUN_FAULT_FIGURES if set (docs/faults.md table).
"""
from __future__ import annotations

import json
import os
import re
import time
from pathlib import Path

import pytest
import yaml

from rfgun_ros import topics
from rfgun_ros.bag import bag_info, read_messages
from rfgun_ros.loop import DEFAULT_MAX_VALVE_STEP
from rfgun_ros.resources import config_path

from .harness import (SHORT_LEASE_PROFILE, check_unicast_only, discovery_sockets, make_graph, participant_lease_s,
                      start_sniffer)

pytestmark = pytest.mark.integration

RATE = 10.0                 # plant s per wall s
COMMAND_HOLD_S = 30.0       # plant_sim default: hold, then the safe valve
CAPTURE_RANGE_K = 0.038     # |T_g - T_res| where the amplitude loop saturates (NOTES.md): the gun is lost beyond
LEASE_S = participant_lease_s(SHORT_LEASE_PROFILE)    # wall s (6): Fast DDS participant lease of every node
# a cut at least this far from the lease (wall s) is clearly shorter or longer than it: the hosts
# forget each other one lease after the last message received (measured: 5.95-5.98 s after the
# cut with the 6 s lease), and a short cut must leave room for a loaded machine
LEASE_MARGIN_S = 2.0
# (wall s after the start, host, cut length wall s): short cuts 4 s (controller: longer than
# command_hold_s = 3 wall s, so that the safe valve is reached) and 3 s, long cuts 8 s = lease + 2 s.
# The gaps keep the cuts' effects apart: the recovery after a short cut takes under 1 s, the
# rediscovery after a long one about 1 s (participant announcements every 1 s); after the long
# controller cut the recorder must find the controller host again and record its first answers
# before its own cut, and after the last cut every topic must reach the recorder again
SCHEDULE = [(3.0, "ctrl", 4.0), (9.0, "rec", 3.0), (14.0, "ctrl", 8.0), (26.0, "rec", 8.0)]
END_WALL_S = 37.0
PROFILE = SHORT_LEASE_PROFILE
#: RFGUN_LINKCUT=issue: issue #13's own cuts (controller host 5 s and 60 s, recorder host 5 s and
#: 23 s) with the deployment's profile (config/fastdds.xml: Fast DDS's 20 s lease), 114
#: wall s instead of 37 s; the 20 s table of docs/faults.md came from this schedule
if os.environ.get("RFGUN_LINKCUT") == "issue":
    PROFILE = config_path("fastdds.xml")
    LEASE_S = 20.0          # Fast DDS's default participant lease (the shipped profile leaves it)
    SCHEDULE = [(3.0, "ctrl", 5.0), (14.0, "rec", 5.0), (23.0, "ctrl", 60.0), (87.0, "rec", 23.0)]
    END_WALL_S = 114.0
# published on the plant host every tick; the set point (supervisor) and the valve command come
# from the controller host
PLANT_TOPICS = [topics.CLOCK, *topics.SENSOR_TOPICS.values(), topics.TRUTH_T_G, topics.ACTUATORS]
CTRL_TOPICS = [topics.SETPOINT, topics.VALVE_COMMAND]
TICK_TOPICS = PLANT_TOPICS + [topics.FORWARD_POWER] + CTRL_TOPICS
STATS = ("plant_sim", "llrf_emulator", "controller", "supervisor", "backup_controller")


def _scenario(tmp_path: Path) -> Path:
    doc = {"format": "rfgun_ros/scenario/1", "name": "linkcut", "duration_s": int(END_WALL_S * RATE),
           "control_period_s": 1.0, "seed": 21, "llrf_model": "amplitude_loop", "sensor_noise_std_K": 0.001,
           "cold_water_degC": [{"type": "constant", "value": 40.0}]}
    p = tmp_path / "linkcut.yaml"
    p.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return p


def _stamp(topic: str, msg) -> int:
    s = msg.clock if topic == topics.CLOCK else msg.header.stamp
    return topics.stamp_to_ns(s) // 1_000_000_000      # the tick (control period 1 s)


def _bag_ticks(bag: Path) -> dict[str, dict[int, tuple[int, float]]]:
    """{topic: {tick: (log time ns = recorder's wall clock at receipt, value)}} (first per tick)."""
    out: dict[str, dict[int, tuple[int, float]]] = {t: {} for t in TICK_TOPICS}
    for topic, _ty, log_ns, msg in read_messages(str(bag), topics=TICK_TOPICS):
        k = _stamp(topic, msg)
        if topic in (topics.VALVE_COMMAND, topics.ACTUATORS):
            v = topics.joint_value(msg, topics.VALVE_JOINT)
        elif topic in (topics.CLOCK, topics.FORWARD_POWER):
            v = 0.0
        else:
            v = msg.temperature
        out[topic].setdefault(k, (log_ns, v))
    return out


_STALE_RUN = re.compile(r"measurements fresh again; (\d+) stale ones skipped since t = ([0-9.]+) s")


def _stale_runs(log: str) -> list[tuple[int, int]]:
    """(first tick, number of messages) of each run of measurements the controller skipped as
    older than stale_after_s on arrival (its WARN when the run ends at the next answered tick)."""
    return [(round(float(t_s)), int(n)) for n, t_s in _STALE_RUN.findall(log)]


def _lease_expires(length_s: float) -> bool:
    """Whether a cut of ``length_s`` wall s outlasts the participant lease (False: it is shorter)."""
    return length_s > LEASE_S


def _analyse_ctrl_cut(d_ns, u_ns, tw, events, rec, setpoint, stale_runs):
    ks = [k for k, t in enumerate(tw) if d_ns <= t < u_ns]
    first = ks[0]
    valve_ev = [(k, e) for k, e, _d in events if e.startswith("valve_") and k >= first - 1]
    assert [e for _k, e in valve_ev[:3]] == ["valve_holding", "valve_safe", "valve_ok"], valve_ev
    (k_hold, _), (k_safe, _), (k_ok, _) = valve_ev[:3]
    truth = rec[topics.TRUTH_T_G]
    window = range(first, min(k_ok + 120, len(tw)))
    peak = max(abs(truth[k][1] - setpoint) for k in window if k in truth)
    before = max(abs(truth[k][1] - setpoint) for k in range(max(0, first - 60), first) if k in truth)
    cmd, act = rec[topics.VALVE_COMMAND], rec[topics.ACTUATORS]
    # |command - applied valve| of the first 30 answered ticks after the resumption that are in the
    # bag (the recorder may find the controller again later than the plant does: then the first
    # ones are missing) and the applied valve's steps (the drive's slew limit caps them)
    steps = [abs(cmd[k][1] - act[k][1]) for k in range(k_ok, k_ok + 60) if k in cmd and k in act][:30]
    moves = [abs(act[k + 1][1] - act[k][1]) for k in range(k_ok - 1, k_ok + 30) if k in act and k + 1 in act]
    # ticks published during the cut and answered after it (the controller skips measurements
    # older than stale_after_s = one period on arrival; only the last period's may be fresh)
    stale = [k for k in ks if k in cmd and tw[k] < u_ns - 1e9 / RATE]
    return {"cut_wall_s": (u_ns - d_ns) / 1e9, "ticks_during_cut": len(ks), "first_tick_cut": first,
            "hold_tick": k_hold, "detect_wall_s": (tw[k_hold + 1] - d_ns) / 1e9,
            "hold_ticks": k_safe - k_hold, "safe_ticks": k_ok - k_safe, "resume_tick": k_ok,
            "resume_after_restore_wall_s": (tw[k_ok] - u_ns) / 1e9,
            "first_recorded_command_step": steps[0], "max_command_step_30_ticks": max(steps),
            "max_applied_move_30_ticks": max(moves),
            "peak_mK": peak * 1e3, "peak_mK_before": before * 1e3,
            "stale_answers_recorded": len(stale),
            # measurements skipped as stale in the runs that began with a tick of the cut or just
            # before it (the one in flight; a run of single late ones may be open): after a cut
            # within the lease, the resent backlog
            "stale_skipped_of_cut": sum(n for k, n in stale_runs if first - 3 <= k <= ks[-1]),
            "unanswered_ticks": sum(1 for k in range(first, k_ok) if k not in cmd)}


def _analyse_rec_cut(d_ns, u_ns, tw, rec):
    ks = [k for k, t in enumerate(tw) if d_ns <= t < u_ns]
    per_topic = {}
    for t in TICK_TOPICS:
        got = rec[t]
        # the topic is back for the recorder when its first message arrives after the restore
        after_restore = [log for log, _v in got.values() if log >= u_ns]
        assert after_restore, (t, "nothing arrived after the restore")
        back_ns = min(after_restore)
        late = [k for k in ks if k in got and got[k][0] >= u_ns]
        never = [k for k in ks if k not in got]
        after = [k for k in range(ks[-1] + 1, len(tw)) if k not in got and tw[k] <= back_ns]
        per_topic[t] = {"published_during_cut": len(ks), "late": len(late), "never": len(never),
                        "never_ticks": [never[0], never[-1]] if never else [],
                        "missing_after_restore": len(after), "back_after_restore_wall_s": (back_ns - u_ns) / 1e9}
    return {"cut_wall_s": (u_ns - d_ns) / 1e9, "ticks_during_cut": len(ks), "ticks": [ks[0], ks[-1]],
            "per_topic": per_topic}


def test_link_cuts_controller_and_recorder_hosts(lab, ros_env, tmp_path):
    for _at, host, length in SCHEDULE:
        assert abs(length - LEASE_S) >= LEASE_MARGIN_S, (length, LEASE_S)    # clearly shorter or longer
        assert host == "rec" or length > COMMAND_HOLD_S / RATE + 0.5, length   # the safe valve is reached
    scn = _scenario(tmp_path)
    g = make_graph(tmp_path / "run", ros_env, lab, str(scn), mode="realtime", rate=RATE,
                   plant_extra={"tick_times_in_stats": True, "command_hold_s": COMMAND_HOLD_S},
                   recorder_sim_time=False,    # log time = the recorder's wall clock at receipt
                   fastdds_profile=PROFILE)
    sniff_out = tmp_path / "sniff.json"
    cuts = []
    try:
        g.extra.append(start_sniffer(lab, sniff_out))
        g.start_nodes()
        g.start_plant()
        # the cuts are timed from the real-time clock's start: tick 0 is answered first (the
        # warm-up; a tick-0 sample skipped as stale by the controller is re-sent after 5 s)
        end = time.monotonic() + 60.0
        while not g.launcher.logged("plant_sim", "the wall clock runs"):
            assert time.monotonic() < end, "tick 0 was not answered within 60 s:\n" + g.tails()
            time.sleep(0.05)
        t0 = time.monotonic()
        sockets = discovery_sockets(lab)
        for at, host, length in SCHEDULE:
            time.sleep(max(0.0, t0 + at - time.monotonic()))
            assert g.plant().proc.poll() is None, "plant ended before the cuts:\n" + g.tails()
            lab.cut(host)
            d = time.time_ns()
            time.sleep(length)
            u = time.time_ns()
            lab.restore(host)
            cuts.append((host, d, u))
        g.wait_plant(timeout_s=END_WALL_S + 60.0)
    finally:
        g.close()        # (the sniffer too: SIGINT, it writes its summary)

    (tmp_path / "cuts.json").write_text(json.dumps(cuts), encoding="utf-8")   # (host, down ns, up ns)
    # discovery stayed unicast to the lab's hosts with the short-lease participant profile
    check_unicast_only(lab, json.loads(sniff_out.read_text()), sockets, int(ros_env["ROS_DOMAIN_ID"]))
    _check(g, cuts)


def _check(g, cuts) -> None:
    st = json.loads(g.stats["plant_sim"].read_text())
    tw = st["tick_wall_ns"]
    n = len(tw)
    assert n == int(END_WALL_S * RATE)
    rec = _bag_ticks(g.bag)
    setpoint = next(iter(rec[topics.SETPOINT].values()))[1]    # (constant in this scenario)
    figures = {"lease_s": LEASE_S, "ctrl": [], "rec": []}
    stale_runs = _stale_runs(g.log("mpc_controller"))      # (the controller in AUTO)
    for host, d, u in cuts:
        expired = _lease_expires((u - d) / 1e9)
        if host == "ctrl":
            f = _analyse_ctrl_cut(d, u, tw, st["events"], rec, setpoint, stale_runs)
            # the hold starts at the first tick whose answer could not arrive (the tick published
            # just before the cut may or may not have been answered in time)
            assert f["first_tick_cut"] - 1 <= f["hold_tick"] <= f["first_tick_cut"], f
            assert f["hold_ticks"] == round(COMMAND_HOLD_S / 1.0), f     # then the safe valve, exactly
            assert f["resume_after_restore_wall_s"] > 0, f                  # resumed after the link came back
            assert f["max_command_step_30_ticks"] <= DEFAULT_MAX_VALVE_STEP, f   # bumpless
            assert f["peak_mK"] < CAPTURE_RANGE_K * 1e3, f
            assert f["stale_answers_recorded"] == 0, f       # the resent backlog was skipped
            if expired:
                # the plant's writers had dropped the forgotten controller host: nothing of the cut
                # was resent (a resent backlog is one message per tick and measurement topic; at
                # most a few single ones late under load); it answers again after the rediscovery
                assert f["stale_skipped_of_cut"] < f["ticks_during_cut"], f
            else:
                # the hosts kept each other: the cut's measurements came after the restore (at
                # least one topic's worth of its ticks) and were skipped as stale
                assert f["stale_skipped_of_cut"] >= f["ticks_during_cut"], f
        else:
            f = _analyse_rec_cut(d, u, tw, rec)
            for t, ft in f["per_topic"].items():
                if t in CTRL_TOPICS:
                    continue   # (the controller host does not answer every tick: counted by the stats only)
                # every message published during the cut arrived late or never
                assert ft["late"] + ft["never"] == ft["published_during_cut"], (t, ft)
                if expired:        # the writers had dropped the forgotten recorder: nothing resent
                    assert ft["late"] == 0, (t, ft)
                else:              # the hosts kept each other: everything resent, late
                    assert ft["never"] == 0, (t, ft)
        f["lease_expired"] = expired
        figures[host].append(f)
    assert st["faults"]["rate_limited_valve_command"] == 0        # no command step above the slew limit
    cst = json.loads(g.stats["controller"].read_text())
    assert cst["stale_messages"] > 0     # the 5 s cut's backlog came (resent) and was skipped

    # per topic: published = recorded + missing, and nothing is missing outside the recorder's cuts
    bi = bag_info(str(g.bag))
    assert bi["complete"]
    info = {t: v["count"] for t, v in bi["topics"].items()}
    published: dict[str, int] = {}
    for node in STATS:
        for t, k in json.loads(g.stats[node].read_text())["published"].items():
            published[t] = published.get(t, 0) + k
    lost = {t: published[t] - info.get(t, 0) for t in published if t != topics.DIAGNOSTICS}
    # per topic, the recorder was cut off from its last receipt before the cut (later messages
    # may have been in flight) until its first receipt after the restore (each topic's
    # subscription is matched again on its own), and it could not receive before its first
    # receipt (at the start the plant waits until its writers match the recorder's readers, but
    # the readers may match the writers a moment later): nothing is missing outside these windows
    for t in PLANT_TOPICS:
        missing = [k for k in range(n) if k not in rec[t]]
        assert lost[t] == len(missing), (t, lost[t], len(missing))
        logs = sorted(log for log, _v in rec[t].values())
        windows = [(max(x for x in logs if x < d), min(x for x in logs if x >= u))
                   for host, d, u in cuts if host == "rec"]
        windows.append((0, logs[0]))   # before the first receipt: the subscription not yet matched at the start
        outside = [k for k in missing if not any(a <= tw[k] <= b for a, b in windows)]
        assert outside == [], (t, outside[:10])
    figures["lost_per_topic"] = lost
    figures["published_per_topic"] = published
    figures["plant_missed"] = st["missed"]
    figures["plant_faults"] = st["faults"]
    print(json.dumps(figures, indent=1))
    out = os.environ.get("RFGUN_FAULT_FIGURES")
    if out:
        with open(out, "a", encoding="utf-8") as fh:
            fh.write(json.dumps({"test": "multihost_link_cuts", **figures}) + "\n")
