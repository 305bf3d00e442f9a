"""``rfgun sim [SCENARIO] --controller pid|mpc --bag PATH``: the closed loop as a node graph.

Validates every input first (scenario, parameter files: a mistake is one line and exit code
2 before any node runs), starts recorder, LLRF emulator, controller and plant as separate
processes (rfgun_ros.launcher), waits until the graph is connected, runs the scenario with a
progress line, stops everything cleanly (also on Ctrl-C), and prints the control quality
computed from the bag. Exit code 1 if any node died.
"""
from __future__ import annotations

import json
import os
import sys
import time
from datetime import datetime
from pathlib import Path

from rfgun_ros import topics
from rfgun_ros.bridge import sim_epics
from rfgun_ros.errors import BagError, ConfigError
from rfgun_ros.model.llrf import LLRF_MODELS
from rfgun_ros.model.parameters import load_plant_params
from rfgun_ros.scenario import load_scenario

CONTROLLER_MODULES = {"pid": "rfgun_ros.nodes.pid_controller", "mpc": "rfgun_ros.nodes.mpc_controller"}
DEFAULT_CONTROLLER = "mpc"
#: lockstep flow control: the plant runs at most this many ticks ahead of the recorder's written
#: /clock (the recorder reports every 10): far below the 1000-sample histories, so nothing can be
#: overwritten however slow the recorder is, and large enough that a recorder keeping up never
#: stalls the graph (docs/faults.md, recorder losses)
RECORDER_WINDOW_TICKS = 100


def register(sub) -> None:
    p = sub.add_parser("sim", help="run a scenario in closed loop as a ROS 2 node graph, record an MCAP bag",
                       description=__doc__)
    p.add_argument("scenario", nargs="?", default="default",
                   help="scenario name (config/scenarios/NAME.yaml) or path (default: default)")
    p.add_argument("--controller", choices=[*CONTROLLER_MODULES, "none"], default=DEFAULT_CONTROLLER,
                   help=f"valve controller (default {DEFAULT_CONTROLLER}; none = valve held at trim)")
    p.add_argument("--bag", help="bag to write (default RUN_DIR/run.mcap); never overwritten")
    p.add_argument("--run-dir", help="directory for bag, logs, plot (default runs/DATE-TIME-SCENARIO)")
    p.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep",
                   help="lockstep: as fast as the graph goes, deterministic; realtime: wall clock x --rate")
    p.add_argument("--rate", type=float, default=1.0, help="real-time mode: plant s per wall s (default 1)")
    p.add_argument("--timing", choices=["lockstep", "sampled"], default="lockstep",
                   help="controllers' timing: lockstep (answer each tick) or sampled (own timer, latest samples; "
                   "needs --mode realtime: the plant applies the latest command)")
    p.add_argument("--llrf-model", choices=LLRF_MODELS, help="override the scenario's LLRF model")
    p.add_argument("--plant-params", help="plant parameter YAML (default: the scenario's)")
    p.add_argument("--mpc-variant", choices=["paper", "offset_free", "offset_free_ff"],
                   help="MPC variant (default: config/mpc.yaml's)")
    p.add_argument("--model-params", help="parameter YAML of the controller's model (mpc; default: plant's)")
    p.add_argument("--tuning", help="controller tuning YAML: an mpc.yaml (rfgun_ros/mpc/1) for --controller mpc, "
                   "a pid.yaml (rfgun_ros/pid/1) for --controller pid (default: config/mpc.yaml; PID: the "
                   "node's gain parameters)")
    p.add_argument("--param", action="append", default=[], metavar="NODE.KEY=VALUE",
                   help="set a parameter of one node of the graph (repeatable; VALUE in YAML, e.g. "
                   "plant_sim.sensor_faults='t_g:dropout:100:130' for a drill); overrides what rfgun sim sets")
    p.add_argument("--metrics-json", help="write the control-quality figures here")
    p.add_argument("--no-plot", action="store_true", help="do not write RUN_DIR/run.png")
    p.add_argument("--startup-timeout", type=float, default=30.0, help="wall s for the graph to connect")
    sim_epics.add_arguments(p)   # --epics-port, --epics-pvs (EPICS gateway, issue #13)
    p.set_defaults(func=run_sim)


def _status(line: str) -> None:
    if sys.stderr.isatty():
        sys.stderr.write("\r" + line.ljust(100))
    else:
        sys.stderr.write(line + "\n")
    sys.stderr.flush()


def validate_inputs(args):
    """Every file the graph will read, checked before any node runs: the scenario, the plant and
    model parameter files and the controller tuning (MPC: the given or shipped mpc.yaml with the
    chosen variant; PID: the given pid.yaml). A mistake raises ConfigError naming the file, the
    key, the value and the unit (the cli prints it and exits 2). Returns the scenario."""
    if not args.rate > 0:
        raise ConfigError(f"--rate = {args.rate}: expected a positive rate factor (plant s per wall s)")
    if getattr(args, "timing", "lockstep") == "sampled" and args.mode != "realtime":
        raise ConfigError("--timing sampled needs --mode realtime (lockstep waits for the answers of each tick)")
    if not args.startup_timeout > 0:
        raise ConfigError(f"--startup-timeout = {args.startup_timeout}: expected a positive time in s")
    sc = load_scenario(args.scenario)
    sim_epics.validate(args)
    for opt in ("plant_params", "model_params"):
        if getattr(args, opt):
            load_plant_params(getattr(args, opt))
    tuning = getattr(args, "tuning", None)
    if args.controller == "mpc":
        import importlib.util
        if importlib.util.find_spec(CONTROLLER_MODULES["mpc"]) is None:
            raise ConfigError("--controller mpc: the mpc_controller node is not part of this build; use pid")
        from rfgun_ros.control.config import load_mpc_config
        load_mpc_config(tuning, variant=args.mpc_variant)
    elif args.controller == "pid" and tuning:
        from rfgun_ros.control.config import load_pid_gains
        load_pid_gains(tuning)
    elif tuning:
        raise ConfigError(f"--tuning {tuning}: --controller none has no tuning")
    return sc


def parse_node_params(items, nodes) -> dict[str, dict]:
    """``["plant_sim.seed=4", ...]`` -> ``{"plant_sim": {"seed": 4}}`` (values parsed as YAML);
    ConfigError naming the entry if the form is wrong or the node is not part of the graph."""
    import yaml
    out: dict[str, dict] = {}
    for item in items:
        head, eq, value = item.partition("=")
        node, dot, key = head.partition(".")
        if not (eq and dot and node and key):
            raise ConfigError(f"--param {item!r}: expected NODE.KEY=VALUE, e.g. plant_sim.seed=4")
        if node not in nodes:
            raise ConfigError(f"--param {item!r}: node {node!r} is not part of this graph ({', '.join(sorted(nodes))})")
        try:
            out.setdefault(node, {})[key] = yaml.safe_load(value)
        except yaml.YAMLError as exc:
            raise ConfigError(f"--param {item!r}: the value is not valid YAML ({exc})") from None
    return out


def run_sim(args) -> int:
    from rfgun_ros.launcher import GraphWatcher, Launcher, graph_links, ros_environment, verify_recording, write_params
    from rfgun_ros.runlog import plot_runs, quality_lines, read_run, run_quality

    sc = validate_inputs(args)   # before anything is created or started
    run_dir = Path(args.run_dir or Path("runs") / f"{datetime.now():%Y%m%d-%H%M%S}-{sc.name}").resolve()
    run_dir.mkdir(parents=True, exist_ok=True)
    bag = Path(args.bag).resolve() if args.bag else run_dir / "run.mcap"
    if bag.exists():
        raise ConfigError(f"--bag {bag}: file exists; refusing to overwrite (choose another path)")
    scenario_path = str(sc.source)
    # issue #11: the supervisor's operating modes (recovery planner, heater) in a lockstep-answered
    # supervised graph; sampled controllers keep #12's modes (the planner needs every tick's inputs)
    operating = args.controller != "none" and args.timing != "sampled"
    model_file = args.model_params or args.plant_params
    stats = {n: str(run_dir / f"{n}.stats.json") for n in ("plant_sim", "llrf_emulator", "controller", "mcap_recorder",
                                                           "supervisor", "backup_controller")}
    params = {
        "mcap_recorder": {"output": str(bag), "use_sim_time": True, "stats_file": stats["mcap_recorder"]},
        "llrf_emulator": {"scenario": scenario_path, "model": args.llrf_model or "", "use_sim_time": True,
                          "stats_file": stats["llrf_emulator"]},
        "plant_sim": {"scenario": scenario_path, "mode": args.mode, "rate_factor": float(args.rate),
                      "autostart": False, "stats_file": stats["plant_sim"],
                      "recorder_window_ticks": RECORDER_WINDOW_TICKS if args.mode == "lockstep" else 0,
                      "require_controller": args.controller != "none",
                      # supervised graph: the active one of the supervisor's commanders is applied
                      "controller_node": ",".join(topics.COMMANDERS) if args.controller != "none" else "",
                      "command_timing": "latest" if args.timing == "sampled" else "tied",
                      # sampled: /clock every 0.1 s and commands applied from their stamps at 0.1 s
                      # resolution (the controllers' sample phases 0.1 / 0.3 s, msg_conventions.md)
                      **({"clock_substeps": 10, "integration_step_s": 0.1} if args.timing == "sampled" else {}),
                      "heater_commander": "supervisor" if operating else "",
                      "plant_params_file": str(Path(args.plant_params).resolve()) if args.plant_params else ""},
        # the supervisor (#12): set point from the scenario's profile; AUTO = mpc, BACKUP = pid
        # (no use_sim_time: it works on the stamps of /clock and saves the time source's copy)
        "supervisor": {"scenario": scenario_path, "use_sim_time": False, "stats_file": stats["supervisor"],
                       "mode": "AUTO" if args.controller == "mpc" else "BACKUP",
                       "manage_controllers": args.controller != "none", "operating_modes": operating,
                       "model_params_file": str(Path(model_file).resolve()) if model_file else "",
                       # lockstep without the operating modes: the next tick's set point goes out
                       # ahead (off the critical path); the operating modes answer after the sensors
                       "setpoint_ahead": args.mode == "lockstep" and not operating,
                       **({"tick_grid_s": load_scenario(scenario_path).control_period_s}
                          if args.timing == "sampled" else {})},
    }
    # both controllers run as managed nodes, configured and inactive until the supervisor
    # activates one (#12)
    if args.controller != "none":
        for kind in CONTROLLER_MODULES:
            cparams = {"use_sim_time": True, "initial_state": "inactive", "timing": args.timing,
                       "stats_file": stats["controller" if kind == args.controller else "backup_controller"]}
            if kind == "mpc":
                model = args.model_params or args.plant_params
                cparams.update({"scenario": scenario_path, "variant": args.mpc_variant or "",
                                "model_params_file": str(Path(model).resolve()) if model else ""})
            if args.tuning and kind == args.controller:
                cparams["tuning_file"] = str(Path(args.tuning).resolve())
            params[f"{kind}_controller"] = cparams
    params.update(sim_epics.params(args, run_dir))
    for node, kv in parse_node_params(args.param, params).items():
        params[node].update(kv)
    params_file = run_dir / "params.yaml"
    write_params(params_file, params)
    env = ros_environment(run_dir)
    for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOG_DIR", "AMENT_PREFIX_PATH"):
        os.environ[k] = env[k]
    launcher = Launcher(run_dir, env, params_file)
    watcher = None
    t0 = time.monotonic()
    interrupted = False
    failed: list = []
    # the recorder must hold a subscription on every topic of the graph before tick 0, and each
    # node's first message on a topic waits until these readers are matched (start race)
    exp_subs, exp_pubs = graph_links(controllers=args.controller != "none")
    sim_epics.expect(args, exp_subs)
    if args.controller == "none":   # a set-point-only supervisor hears neither readback nor health
        for name in (topics.ACTUATORS, topics.DIAGNOSTICS):
            exp_subs[name].discard("supervisor")
    launcher.expect_readers(exp_subs)
    try:
        launcher.start("mcap_recorder", "rfgun_ros.nodes.mcap_recorder")
        launcher.start("llrf_emulator", "rfgun_ros.nodes.llrf_emulator")
        ctrls: set[str] = set()
        launcher.start("supervisor", "rfgun_ros.nodes.supervisor")
        if args.controller != "none":
            ctrls = {f"{kind}_controller" for kind in CONTROLLER_MODULES}
            for kind, module in CONTROLLER_MODULES.items():
                launcher.start(f"{kind}_controller", module)
        sim_epics.start(launcher, args)
        launcher.start("plant_sim", "rfgun_ros.nodes.plant_sim")
        watcher = GraphWatcher()
        deadline = time.monotonic() + args.startup_timeout
        while True:
            watcher.spin(0.1)
            failed = launcher.dead()
            if failed:
                break
            missing = watcher.missing_links(exp_subs, exp_pubs)
            if not missing:
                break
            if time.monotonic() > deadline:
                print(f"rfgun sim: the graph did not connect within {args.startup_timeout:.0f} s: "
                      + "; ".join(missing[:6]), file=sys.stderr)
                return 1
        if not failed:
            if not watcher.start_plant():
                print("rfgun sim: plant_sim did not accept /plant_sim/start", file=sys.stderr)
                return 1
            t_start = time.monotonic()
            _status(f"started {args.controller} on '{sc.name}' ({sc.duration_s:.0f} s plant time, {args.mode})")
            plant = next(p for p in launcher.procs if p.name == "plant_sim")
            last_print = 0.0
            while plant.proc.poll() is None:
                watcher.spin(0.2)
                failed = launcher.dead()
                if failed:
                    break
                now = time.monotonic()
                if now - last_print >= 1.0 and watcher.progress:
                    last_print = now
                    pr = watcher.progress
                    t_sim = float(pr.get("sim_time_s", 0.0))
                    _status(f"t = {t_sim:7.0f} / {sc.duration_s:.0f} s ({100 * t_sim / sc.duration_s:5.1f} %), "
                            f"{t_sim / max(now - t_start, 1e-9):6.0f}x real time, "
                            f"T_g - SP = {float(pr.get('t_g_true_minus_setpoint_mK', 'nan')):+.3f} mK")
            if sys.stderr.isatty():
                sys.stderr.write("\n")
            if plant.proc.poll() not in (None, 0):
                failed = [plant]
    except KeyboardInterrupt:
        interrupted = True
        print("\nrfgun sim: interrupted; stopping the nodes (the recorder last)", file=sys.stderr)
    finally:
        if watcher is not None:
            watcher.close()
            interrupted = interrupted or watcher.interrupted     # (a Ctrl-C after the last spin)
        launcher.stop_recorder_last(bag)
    wall = time.monotonic() - t0
    launcher.report_died("rfgun sim", failed)
    launcher.report_unclean_stops("rfgun sim")
    if not bag.exists():
        print("rfgun sim: no bag was written", file=sys.stderr)
        return 1
    try:
        series = read_run(bag)
    except (BagError, OSError, ValueError) as exc:  # unreadable bag: a failed run, with its reason
        print(f"rfgun sim: cannot read {bag}: {exc}", file=sys.stderr)
        return 1
    complete = verify_recording("rfgun sim", bag, stats.values())
    q = run_quality(series)
    print(f"controller {args.controller}, scenario {sc.name}: {q.summary()}")
    for line in quality_lines(series, q):
        print(line)
    print(f"bag: {bag}  (wall {wall:.1f} s, {series.t_s[-1] / max(wall, 1e-9):.0f}x real time overall)")
    if args.metrics_json:
        doc = {"scenario": sc.name, "controller": args.controller, "mode": args.mode, "bag": str(bag),
               "wall_s": wall, **q.as_dict()}
        Path(args.metrics_json).write_text(json.dumps(doc, indent=1), encoding="utf-8")
    if not args.no_plot:
        png = plot_runs({args.controller: series}, run_dir / "run.png",
                        title=f"{sc.name}: {args.controller}, T_g - T_g,SP (true)")
        print(f"plot: {png}")
    if interrupted:
        return 130
    return 1 if failed or not complete else 0
