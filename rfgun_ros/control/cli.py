"""``rfgun results`` and ``rfgun export-model`` (registered by rfgun_ros.cli). Pure: no rclpy."""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from rfgun_ros.errors import ConfigError


def _recovery_results(args) -> int:
    import sys
    import time

    from rfgun_ros.control.results import write_recovery_section
    from rfgun_ros.planning.supervised import RECOVERY_SCENARIOS, recovery_markdown, run_recovery_table

    names = RECOVERY_SCENARIOS
    if args.scenario:
        names = tuple((n, t) for n, t in RECOVERY_SCENARIOS if n in args.scenario)
        unknown = sorted(set(args.scenario) - {n for n, _ in RECOVERY_SCENARIOS})
        if unknown:
            raise ConfigError(f"--scenario {unknown} with --recovery: expected names from "
                              f"{sorted({n for n, _ in RECOVERY_SCENARIOS})}")
    t0 = time.perf_counter()

    def progress(msg: str) -> None:
        print(f"  [{time.perf_counter() - t0:6.0f} s] {msg}", file=sys.stderr, flush=True)

    rows = run_recovery_table(names, progress=progress, edge_ramp=args.edge_ramp)
    table = recovery_markdown(rows)
    print(table)
    if not args.no_write:
        from rfgun_ros.planning.supervised import recovery_doc
        write_recovery_section(Path(args.output), recovery_doc(table, time.perf_counter() - t0, rows,
                                                                edge_ramp=args.edge_ramp))
        print(f"wrote the recovery section of {args.output}")
    return 0


def _results(args) -> int:
    from rfgun_ros.control.results import CONTROLLERS, SCENARIOS, run_results, write_results

    if args.recovery:
        return _recovery_results(args)

    scen = tuple(args.scenario) if args.scenario else SCENARIOS
    bad = [c for c in (args.controller or []) if c not in CONTROLLERS]
    if bad:
        raise ConfigError(f"--controller {bad}: expected names from {CONTROLLERS}")
    ctrls = tuple(args.controller) if args.controller else CONTROLLERS
    res = run_results(scen, ctrls, mpc_path=args.mpc_config, pid_path=args.pid_config)
    write_results(res, Path(args.output), Path(args.img_dir), "rfgun results")
    for r in res:
        print(f"{r.scenario:9s} {r.controller:15s} {r.quality.summary()}")
    print(f"wrote {args.output} and {len(scen)} plot(s) under {args.img_dir}")
    return 0


def _export(args) -> int:
    from rfgun_ros.control.config import load_mpc_config
    from rfgun_ros.control.mpc import MpcController
    from rfgun_ros.model.parameters import load_nominal, load_plant_params

    cfg = load_mpc_config(args.mpc_config, variant=args.variant)
    params = load_plant_params(args.params) if args.params else load_nominal()
    ctrl = MpcController(cfg, params)
    out = Path(args.output)
    if out.suffix != ".npz":
        raise ConfigError(f"-o {str(out)!r}: expected a file name ending in .npz")
    try:
        np.savez(out, **ctrl.export_arrays())
    except OSError as exc:
        raise ConfigError(f"-o {str(out)!r}: cannot write ({exc.strerror})") from None
    print(f"wrote {out}: variant {cfg.variant}, {ctrl.model.n} states, Hp={cfg.prediction_horizon}, "
          f"Hu={cfg.control_horizon}")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("results", help="run PID and the MPC variants on the scenario set; write docs/results.md",
                              formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--scenario", action="append", help="scenario name or file (repeatable; default: the set)")
    p.add_argument("--controller", action="append", help="PID, paper, offset_free, offset_free_ff (repeatable)")
    p.add_argument("--mpc-config", default=None, help="MPC tuning file (default config/mpc.yaml)")
    p.add_argument("--pid-config", default=None, help="PID tuning file (default config/pid.yaml)")
    p.add_argument("-o", "--output", default="docs/results.md", help="Markdown file to write")
    p.add_argument("--img-dir", default="docs/img", help="directory for the PNG plots")
    p.add_argument("--recovery", action="store_true",
                   help="issue #11: RF trips, RF off 8 h, start-up, resonance drift (with and without the "
                        "resonance tracker), set point steps, with the supervisor (recovery planner) against "
                        "the computed minimum; replaces only that section of the output file (about 1 h)")
    p.add_argument("--no-write", action="store_true", help="with --recovery: print the table only")
    p.add_argument("--no-edge-ramp", dest="edge_ramp", action="store_false",
                   help="with --recovery: the planner without the hot-edge ramp (the landing law alone through the "
                        "field ramp, the default before; docs/recovery.md, \"Robustness\"); the default is the "
                        "hot-edge ramp")
    p.set_defaults(func=_results)
    e = subparsers.add_parser("export-model", help="export the MPC's discrete model and tuning to an .npz")
    e.add_argument("-o", "--output", required=True, help="output file FILE.npz")
    e.add_argument("--variant", default=None, help="MPC variant (default: the config file's)")
    e.add_argument("--mpc-config", default=None, help="MPC tuning file (default config/mpc.yaml)")
    e.add_argument("--params", default=None, help="plant parameter file of the controller's model")
    e.set_defaults(func=_export)
