"""``rfgun replay BAG --controller pid|mpc``: shadow mode on recorded (facility or simulated) data.

The recorded measurements are replayed by ``mcap_player`` (recorded bytes, recorded timing x
``--rate``, ``/clock`` from the bag) to a controller that is *not in the loop*: its output is
remapped to ``/rfgun/shadow/valve/command`` (ROS ``-r``), so nothing listening on
``/rfgun/valve/command`` can take it for the applied command. The recorded
``/rfgun/valve/command`` (what was applied) is replayed too, and ``mcap_recorder`` writes both
side by side into the output bag. At the end the shadow commands are compared with the applied
ones on common stamps (RMS and largest difference, correlation) and plotted.

The controllers answer the measurements by stamp, so the player publishes in log-time order;
the controller starts bumplessly from the first replayed applied valve position, as it would
on the facility. Exit code 1 if a node died or the shadow controller answered no tick.
"""
from __future__ import annotations

import json
import math
import os
import re
import sys
import time
from dataclasses import asdict, dataclass
from datetime import datetime
from pathlib import Path

import numpy as np

from rfgun_ros import topics
from rfgun_ros.bag import bag_info, read_messages
from rfgun_ros.errors import BagError, ConfigError
from rfgun_ros.report import resolve_bag
from rfgun_ros.runlog import save_figure

CONTROLLER_MODULES = {"pid": "rfgun_ros.nodes.pid_controller", "mpc": "rfgun_ros.nodes.mpc_controller"}
#: topics each controller needs for a tick (rfgun_ros.nodes: ControllerNode.REQUIRED)
REQUIRED_TOPICS = {
    "pid": (topics.SENSOR_TOPICS["t_g"], topics.SETPOINT, topics.ACTUATORS),
    "mpc": (*topics.SENSOR_TOPICS.values(), topics.SETPOINT, topics.ACTUATORS),
}
#: recorded topics not replayed in shadow mode: node logs, the old run's diagnostics and MPC
#: prediction (the shadow controller publishes its own), an earlier shadow run's commands
REPLAY_EXCLUDE = ("^/rosout$", "^/parameter_events$", f"^{topics.DIAGNOSTICS}$", f"^{topics.MPC_PREDICTION}$",
                  f"^{topics.SHADOW_VALVE_COMMAND}$")
DEFAULT_RATE = 20.0
IDLE_TIMEOUT_S = 10.0


def register(sub) -> None:
    p = sub.add_parser("replay", help="shadow mode: feed a bag's measurements to a controller that is not in "
                       "the loop, record its commands next to the applied ones", description=__doc__)
    p.add_argument("bag", help="MCAP bag with the measurement topics (rfgun sim, a facility recording), "
                   "or a rosbag2 directory holding one .mcap")
    p.add_argument("--controller", choices=list(CONTROLLER_MODULES), default="mpc",
                   help="shadow controller (default mpc)")
    p.add_argument("--rate", type=float, default=DEFAULT_RATE,
                   help=f"replay rate factor, log s per wall s (default {DEFAULT_RATE:g})")
    p.add_argument("--start-offset", type=float, default=0.0, help="skip the first S seconds of the bag")
    p.add_argument("--run-dir", help="directory for the output bag, logs, plot (default runs/DATE-TIME-replay-BAG)")
    p.add_argument("--out", help="output bag (default RUN_DIR/shadow.mcap); never overwritten")
    p.add_argument("--mpc-variant", choices=["paper", "offset_free", "offset_free_ff"],
                   help="MPC variant (default: the tuning file's)")
    p.add_argument("--tuning", help="MPC tuning YAML (default config/mpc.yaml)")
    p.add_argument("--model-params", help="parameter YAML of the MPC's model (default nominal)")
    p.add_argument("--scenario", help="scenario whose parameter file is the MPC's model")
    p.add_argument("--pid-param", action="append", default=[], metavar="NAME=VALUE",
                   help="PID gain override, e.g. kp_per_K=0.5 (repeatable)")
    p.add_argument("--metrics-json", help="write the comparison figures here")
    p.add_argument("--no-plot", action="store_true", help="do not write RUN_DIR/shadow.png")
    p.add_argument("--startup-timeout", type=float, default=30.0, help="wall s for the graph to connect")
    p.set_defaults(func=run_replay)


# ---- pure part: what the bag holds, and the comparison ---------------------------------------
def _stamp_ns(msg) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def answerable_stamps(bag, required: tuple[str, ...]) -> list[int]:
    """Stamps (ns) at which the bag holds a message on every topic of ``required``, ascending:
    the ticks a controller can answer."""
    seen: dict[int, set[str]] = {}
    for topic, _type, _t, msg in read_messages(str(bag), topics=list(required)):
        seen.setdefault(_stamp_ns(msg), set()).add(topic)
    want = set(required)
    return sorted(k for k, s in seen.items() if s >= want)


def valve_commands(bag, topic: str) -> dict[int, float]:
    """``{stamp_ns: valve fraction}`` of a JointState command topic (a re-sent stamp keeps the last)."""
    out = {}
    for _topic, _type, _t, msg in read_messages(str(bag), topics=[topic]):
        v = topics.joint_value(msg, topics.VALVE_JOINT)
        if v is not None:
            out[_stamp_ns(msg)] = v
    return out


@dataclass(frozen=True)
class ShadowComparison:
    """Shadow vs applied valve commands on their common stamps (fractions 0..1)."""

    n_common: int
    n_shadow: int
    n_applied: int
    rms_difference: float        # sqrt(mean((shadow - applied)^2))
    max_abs_difference: float
    mean_difference: float       # mean(shadow - applied)
    correlation: float           # Pearson r; NaN when either series is constant or n < 2

    def summary(self) -> str:
        return (f"{self.n_common} common ticks (shadow {self.n_shadow}, applied {self.n_applied}): "
                f"RMS difference {self.rms_difference:.3e}, max |difference| {self.max_abs_difference:.3e}, "
                f"mean difference {self.mean_difference:+.3e}, correlation {self.correlation:.4f}")


def compare_commands(applied: dict[int, float], shadow: dict[int, float]) -> ShadowComparison:
    """Compare two ``{stamp_ns: valve}`` series on their common stamps; BagError if none."""
    common = sorted(set(applied) & set(shadow))
    if not common:
        raise BagError(f"no common stamps between {len(shadow)} shadow and {len(applied)} applied valve commands")
    a = np.array([applied[k] for k in common])
    s = np.array([shadow[k] for k in common])
    d = s - a
    corr = float("nan")
    if len(common) >= 2 and np.std(a) > 0 and np.std(s) > 0:
        corr = float(np.corrcoef(a, s)[0, 1])
    return ShadowComparison(len(common), len(shadow), len(applied), float(np.sqrt(np.mean(d ** 2))),
                            float(np.max(np.abs(d))), float(np.mean(d)), corr)


def plot_shadow(bag, applied: dict[int, float], shadow: dict[int, float], out_png, title: str = "") -> Path:
    """Applied and shadow valve commands, their difference (1e-3) and the measured T_g - T_g,SP (mK)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tg, sp = {}, {}
    for topic, _type, _t, msg in read_messages(str(bag), topics=[topics.SENSOR_TOPICS["t_g"], topics.SETPOINT]):
        (tg if topic == topics.SENSOR_TOPICS["t_g"] else sp)[_stamp_ns(msg)] = msg.temperature
    fig, ax = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    ka, ks = sorted(applied), sorted(shadow)
    ax[0].plot(np.array(ka) * 1e-9, [applied[k] for k in ka], lw=0.9, label="applied (recorded)")
    ax[0].plot(np.array(ks) * 1e-9, [shadow[k] for k in ks], lw=0.9, ls="--", label="shadow (not applied)")
    common = sorted(set(applied) & set(shadow))
    ax[1].plot(np.array(common) * 1e-9, [(shadow[k] - applied[k]) * 1e3 for k in common], lw=0.8, color="C3")
    kt = sorted(set(tg) & set(sp))
    ax[2].plot(np.array(kt) * 1e-9, [(tg[k] - sp[k]) * 1e3 for k in kt], lw=0.6, color="C2")
    ax[0].set_ylabel("valve alpha_v [1]")
    ax[0].legend(loc="best", fontsize=8)
    ax[1].set_ylabel("shadow - applied [1e-3]")
    ax[2].set_ylabel("T_g - T_g,SP measured [mK]")
    ax[2].set_xlabel("recorded time [s]")
    ax[0].set_title(title or "shadow mode: valve commands")
    return save_figure(fig, ax, out_png)


def _replayed_topics(info: dict) -> list[str]:
    return [t for t, v in info["topics"].items()
            if v["count"] and not any(re.search(p, t) for p in REPLAY_EXCLUDE)]


def _pid_params(items: list[str]) -> dict:
    from rfgun_ros.control.pid import PidGains
    names = set(PidGains.__dataclass_fields__)
    out = {}
    for it in items:
        key, sep, val = it.partition("=")
        try:
            value = float(val)
        except ValueError:
            value = float("nan")
        if not sep or key not in names or not math.isfinite(value):
            raise ConfigError(f"--pid-param {it!r}: expected NAME=NUMBER with NAME one of {sorted(names)}")
        out[key] = value
    return out


# ---- the run ---------------------------------------------------------------------------------
def _status(line: str) -> None:
    sys.stderr.write(("\r" + line.ljust(100)) if sys.stderr.isatty() else line + "\n")
    sys.stderr.flush()


def run_replay(args) -> int:
    from rfgun_ros.launcher import GraphWatcher, Launcher, ros_environment, verify_recording, write_params

    if not (args.rate > 0 and math.isfinite(args.rate)):
        raise ConfigError(f"--rate = {args.rate}: expected a positive rate factor (log s per wall s)")
    if not args.start_offset >= 0:
        raise ConfigError(f"--start-offset = {args.start_offset} s: expected >= 0 s")
    src = resolve_bag(args.bag).resolve()
    info = bag_info(src)
    required = REQUIRED_TOPICS[args.controller]
    missing = [t for t in required if not info["topics"].get(t, {}).get("count")]
    if missing:
        raise BagError(f"bag {src}: no messages on {', '.join(missing)}, which the {args.controller} controller "
                       "needs for every tick")
    # validate the controller's configuration before any node runs
    cparams: dict = {}
    if args.controller == "mpc":
        from rfgun_ros.control.config import load_mpc_config
        from rfgun_ros.model.parameters import load_plant_params
        from rfgun_ros.scenario import load_scenario
        if load_mpc_config(args.tuning, variant=args.mpc_variant).feedforward_cavity_power \
                and not info["topics"].get(topics.FORWARD_POWER, {}).get("count"):
            raise BagError(f"bag {src}: no messages on {topics.FORWARD_POWER}, whose cavity power the MPC "
                           "variant feeds forward (choose --mpc-variant offset_free for this bag)")
        if args.model_params:
            load_plant_params(args.model_params)
        scenario = str(load_scenario(args.scenario).source) if args.scenario else ""
        cparams = {"tuning_file": str(Path(args.tuning).resolve()) if args.tuning else "",
                   "variant": args.mpc_variant or "", "scenario": scenario,
                   "model_params_file": str(Path(args.model_params).resolve()) if args.model_params else ""}
    else:
        if args.tuning or args.mpc_variant or args.model_params or args.scenario:
            raise ConfigError("--tuning, --mpc-variant, --model-params and --scenario apply to --controller mpc")
        cparams = _pid_params(args.pid_param)
        if cparams:
            from rfgun_ros.control.pid import PidController, PidGains
            PidController(PidGains(**cparams))  # the gain combination is checked here
    expected = [k for k in answerable_stamps(src, required)
                if k >= info["start_time_ns"] + topics.seconds_to_ns(args.start_offset)]
    if not expected:
        raise BagError(f"bag {src}: no tick after --start-offset {args.start_offset} s holds every topic of "
                       f"{', '.join(required)}")

    run_dir = Path(args.run_dir or Path("runs") / f"{datetime.now():%Y%m%d-%H%M%S}-replay-{src.stem}").resolve()
    run_dir.mkdir(parents=True, exist_ok=True)
    out = Path(args.out).resolve() if args.out else run_dir / "shadow.mcap"
    if out.exists():
        raise ConfigError(f"--out {out}: file exists; refusing to overwrite (choose another path)")
    if out == src:
        raise ConfigError(f"--out {out}: is the replayed bag")
    ctrl = f"{args.controller}_controller"
    stats = {n: str(run_dir / f"{n}.stats.json") for n in ("mcap_player", ctrl, "mcap_recorder")}
    params = {
        "mcap_recorder": {"output": str(out), "use_sim_time": True, "stats_file": stats["mcap_recorder"]},
        ctrl: {"use_sim_time": True, "stats_file": stats[ctrl], **cparams},
        "mcap_player": {"bag": str(src), "rate_factor": float(args.rate), "start_offset_s": float(args.start_offset),
                        "autostart": False, "exclude": list(REPLAY_EXCLUDE), "stats_file": stats["mcap_player"]},
    }
    params_file = run_dir / "params.yaml"
    write_params(params_file, params)
    env = ros_environment(run_dir)
    for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOG_DIR", "AMENT_PREFIX_PATH"):
        os.environ[k] = env[k]
    replayed = _replayed_topics(info)
    launcher = Launcher(run_dir, env, params_file)
    watcher = None
    shadow_seen: dict[int, float] = {}
    failed: list = []
    interrupted = False
    t0 = time.monotonic()
    exp_subs = {t: {"mcap_recorder"} for t in replayed}
    for t in required:
        exp_subs.setdefault(t, set()).add(ctrl)
    exp_subs[topics.SHADOW_VALVE_COMMAND] = {"mcap_recorder"}
    exp_pubs = {topics.SHADOW_VALVE_COMMAND: {ctrl}, **{t: {"mcap_player"} for t in required}}
    # each node's first message on a topic waits for these readers (start race): also on what the
    # controller and the player publish besides (diagnostics, the MPC's prediction), which the
    # recorder records and the end-of-run check counts, but which the start does not wait for
    launcher.expect_readers({**exp_subs, topics.DIAGNOSTICS: {"mcap_recorder"},
                             topics.MPC_PREDICTION: {"mcap_recorder"}})
    try:
        launcher.start("mcap_recorder", "rfgun_ros.nodes.mcap_recorder")
        launcher.start(ctrl, CONTROLLER_MODULES[args.controller],
                       remaps={topics.VALVE_COMMAND: topics.SHADOW_VALVE_COMMAND})
        launcher.start("mcap_player", "rfgun_ros.nodes.mcap_player")
        watcher = GraphWatcher()
        from sensor_msgs.msg import JointState

        def on_shadow(msg) -> None:
            v = topics.joint_value(msg, topics.VALVE_JOINT)
            if v is not None:
                shadow_seen[topics.stamp_to_ns(msg.header.stamp)] = v

        watcher.node.create_subscription(JointState, topics.SHADOW_VALVE_COMMAND, on_shadow,
                                         topics.topic_qos(topics.SHADOW_VALVE_COMMAND))
        deadline = time.monotonic() + args.startup_timeout
        while True:
            watcher.spin(0.1)
            failed = launcher.dead()
            missing = watcher.missing_links(exp_subs, exp_pubs)
            if failed or not missing:
                break
            if time.monotonic() > deadline:
                print(f"rfgun replay: the graph did not connect within {args.startup_timeout:.0f} s: "
                      + "; ".join(missing[:6]), file=sys.stderr)
                return 1
        if not failed:
            if not watcher.trigger("/mcap_player/start"):
                print("rfgun replay: mcap_player did not accept /mcap_player/start", file=sys.stderr)
                return 1
            _status(f"replaying {src.name} x{args.rate:g} to the shadow {args.controller} controller "
                    f"({len(expected)} ticks)")
            player = next(p for p in launcher.procs if p.name == "mcap_player")
            last_print, last_count, last_change = 0.0, 0, time.monotonic()
            while True:
                watcher.spin(0.2)
                failed = [p for p in launcher.dead() if not (p.name == "mcap_player" and p.proc.returncode == 0)]
                if failed:
                    break
                now = time.monotonic()
                if len(shadow_seen) != last_count:
                    last_count, last_change = len(shadow_seen), now
                if player.proc.poll() is not None:
                    if player.proc.returncode != 0:
                        failed = [player]
                        break
                    # the bag is out: wait for the controller's answer to the last tick
                    if expected[-1] in shadow_seen or now - last_change > IDLE_TIMEOUT_S:
                        break
                if now - last_print >= 1.0:
                    last_print = now
                    _status(f"answered {len(shadow_seen)} / {len(expected)} ticks")
            if sys.stderr.isatty():
                sys.stderr.write("\n")
    except KeyboardInterrupt:
        interrupted = True
        print("\nrfgun replay: interrupted; stopping the nodes", file=sys.stderr)
    finally:
        if watcher is not None:
            watcher.close()
        launcher.stop_recorder_last(out)
    wall = time.monotonic() - t0
    launcher.report_died("rfgun replay", failed)
    if not out.exists():
        print("rfgun replay: no bag was written", file=sys.stderr)
        return 1
    try:
        shadow = valve_commands(out, topics.SHADOW_VALVE_COMMAND)
        applied = valve_commands(out, topics.VALVE_COMMAND)
    except (BagError, OSError, ValueError) as exc:
        print(f"rfgun replay: cannot read {out}: {exc}", file=sys.stderr)
        return 1
    complete = verify_recording("rfgun replay", out, stats.values())
    if not shadow:
        print(f"rfgun replay: the shadow {args.controller} controller answered no tick", file=sys.stderr)
        return 1
    missed = len(set(expected) - set(shadow))
    print(f"shadow {args.controller} on {src.name}: answered {len(set(expected) & set(shadow))} of "
          f"{len(expected)} ticks" + (f" ({missed} not answered: the controller fell behind or missed "
                                      "messages; try a lower --rate)" if missed else ""))
    doc = {"bag": str(src), "output": str(out), "controller": args.controller, "rate": args.rate,
           "wall_s": wall, "ticks": len(expected), "answered": len(set(expected) & set(shadow))}
    if applied:
        cmp_ = compare_commands(applied, shadow)
        print(f"shadow vs applied: {cmp_.summary()}")
        doc.update(asdict(cmp_))
    else:
        print(f"the bag has no {topics.VALVE_COMMAND}: nothing to compare the shadow commands with")
    print(f"bag: {out}  (wall {wall:.1f} s)")
    if args.metrics_json:
        Path(args.metrics_json).write_text(json.dumps(doc, indent=1, allow_nan=True), encoding="utf-8")
    if not args.no_plot:
        png = plot_shadow(out, applied, shadow, run_dir / "shadow.png",
                          title=f"shadow {args.controller} on {src.name}: applied vs shadow valve command")
        print(f"plot: {png}")
    if interrupted:
        return 130
    return 1 if failed or not complete else 0


