"""``rfgun identify`` (parameter estimation, Sec. 4) and ``rfgun import-csv``.

``rfgun identify BAG [BAG ...] --validate BAG -o PARAMS.yaml [--metrics-json PATH]``:
componentwise fits (Sec. 4.1: detuning from the LLRF powers, circuit part, gun part), then the
closed-circuit fine-tuning (Sec. 4.2), fit figures on the identification and validation data,
Figs. 8-12 as PNG, and a parameter file in the format of ``config/plant_nominal.yaml`` (values
with ``stderr`` and ``ci95``) that ``rfgun sim --plant-params/--model-params`` read.

``rfgun import-csv FILE --map COLUMN=SIGNAL ... -o BAG``: CSV export -> identification bag.
"""
from __future__ import annotations

import json
import logging
import sys
import time
from pathlib import Path

from rfgun_ros.errors import ConfigError
from rfgun_ros.model.parameters import PARAMETER_SPECS, dump_plant_params, load_nominal, load_plant_params

log = logging.getLogger(__name__)


class Progress:
    """One status line on stderr per batched simulation (stage, evaluation count, cost)."""

    def __init__(self, stream=None, enabled: bool = True):
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.stage = None
        self.t0 = time.monotonic()

    def __call__(self, stage: str, n: int, cost: float) -> None:
        if not self.enabled:
            return
        if stage != self.stage and self.stage is not None:
            self.stream.write("\n")
        self.stage = stage
        self.stream.write(f"\ridentify: {stage:8s} evaluation {n:3d}  cost {cost:14.6g}  "
                          f"{time.monotonic() - self.t0:7.1f} s")
        self.stream.flush()

    def done(self) -> None:
        if self.enabled and self.stage is not None:
            self.stream.write("\n")
            self.stream.flush()


def _check_output(path: Path, what: str) -> None:
    d = path.parent if str(path.parent) else Path(".")
    if not d.is_dir():
        raise ConfigError(f"{what} {str(path)!r}: directory {str(d)!r} does not exist")


def run_identify(args) -> int:
    from rfgun_ros.estimation import componentwise as C
    from rfgun_ros.estimation.dataset import load_bag
    from rfgun_ros.estimation.overall import identify

    out = Path(args.output)
    _check_output(out, "-o")
    if args.metrics_json:
        _check_output(Path(args.metrics_json), "--metrics-json")
    start = load_plant_params(args.start_params) if args.start_params else load_nominal()
    t0 = time.monotonic()
    ident = [load_bag(b) for b in args.bags]
    val = load_bag(args.validate) if args.validate else None
    prog = Progress(enabled=not args.quiet)
    res = identify(ident, start, validation=val, overall=not args.no_overall, window_s=args.overall_window_s,
                   step_s=args.overall_step_s, progress=prog)
    prog.done()
    elapsed = time.monotonic() - t0
    fitted = {}
    for st in res.stages:
        for n in st.names:
            fitted[n] = st          # the last stage that fitted n wins
    sources, extra, table = {}, {}, {}
    bags = ", ".join(Path(b).name for b in args.bags)
    for name in fitted:
        v, se, lo, hi, stage = res.final(name)
        unit = PARAMETER_SPECS[name].unit
        sources[name] = (f"identified ({stage} stage, Sec. {'4.2' if stage == 'overall' else '4.1'}) from {bags}; "
                         f"95 % interval [{lo:.6g}, {hi:.6g}] {unit}")
        extra[name] = {"stderr": float(se), "ci95": [float(lo), float(hi)]}
        table[name] = {"value": v, "unit": unit, "stderr": se, "ci95": [lo, hi], "stage": stage,
                       "start": float(getattr(start, name))}
    for name, why in C.FIXED_PARAMS.items():
        sources[name] = f"fixed at the start value (not identifiable: {why})"
    header = (f"Identified by `rfgun identify` from {bags}"
              + (f", validated on {Path(args.validate).name}" if args.validate else "")
              + ".\nFormat of config/plant_nominal.yaml; identified entries carry stderr and ci95 (95 %).")
    dump_plant_params(res.params, out, sources=sources, extra=extra, header=header)
    fig = {}
    for label, ev in res.evaluation.items():
        fig[label] = {"fit": ev["fit"], "noise_limited_fit": ev["noise_limited_fit"]}
        if "truth_fit" in ev:
            fig[label]["truth_fit"] = ev["truth_fit"]
    plots = []
    if not args.no_plots:
        from rfgun_ros.estimation.plots import validation_plots
        pdir = Path(args.plot_dir) if args.plot_dir else out.with_name(out.stem + "_plots")
        label = "validation" if val is not None else "identification[0]"
        ds = val if val is not None else ident[0]
        plots = [str(p) for p in validation_plots(ds, res.evaluation[label], pdir, title=Path(ds.source).name)]
    doc = {"identification_bags": list(args.bags), "validation_bag": args.validate, "elapsed_s": elapsed,
           "parameters": table, "fixed": {k: {"value": float(getattr(res.params, k)), "reason": r}
                                          for k, r in C.FIXED_PARAMS.items()},
           "stages": [st.as_dict() for st in res.stages], "figures": fig, "plots": plots}
    if args.metrics_json:
        Path(args.metrics_json).write_text(json.dumps(doc, indent=2, default=float) + "\n", encoding="utf-8")
    # summary on stdout
    print(f"identified {len(table)} parameters in {elapsed:.1f} s -> {out}")
    for name, row in table.items():
        print(f"  {name:28s} {row['value']:12.6g} {row['unit']:9s} 95 % [{row['ci95'][0]:.6g}, "
              f"{row['ci95'][1]:.6g}]  ({row['stage']}; start {row['start']:.6g})")
    for label, f in fig.items():
        parts = []
        for model, sig in f["fit"].items():
            parts.append(model + " " + " ".join(f"{k} {v['fit_percent']:.1f}%" for k, v in sig.items()))
        print(f"  fit {label}: " + "; ".join(parts))
    if plots:
        print(f"  plots: {Path(plots[0]).parent}")
    return 0


def run_import_csv(args) -> int:
    from rfgun_ros.estimation.csv_import import csv_to_bag, parse_map

    out = Path(args.output)
    _check_output(out, "-o")
    n = csv_to_bag(args.file, parse_map(args.map), out, sensor_noise_K=args.sensor_noise_mK * 1e-3,
                   overwrite=args.overwrite)
    print(f"{out}: {n} messages")
    return 0


def register(sub) -> None:
    """Add ``identify`` and ``import-csv`` to ``rfgun``."""
    p = sub.add_parser("identify", help="estimate the plant parameters from recorded bags (Sec. 4)",
                       description=__doc__.split("\n\n")[1])
    p.add_argument("bags", nargs="+", metavar="BAG", help="identification bag(s) (MCAP)")
    p.add_argument("--validate", metavar="BAG", help="validation bag (cross-validation figures and plots)")
    p.add_argument("-o", "--output", required=True, metavar="PARAMS.yaml", help="parameter file to write")
    p.add_argument("--metrics-json", metavar="PATH", help="fit figures, fitted values and 95 %% intervals")
    p.add_argument("--start-params", metavar="YAML", help="start values and fixed parameters (default: nominal)")
    p.add_argument("--plot-dir", metavar="DIR", help="directory for fig08..fig12 PNGs (default: PARAMS_plots)")
    p.add_argument("--no-plots", action="store_true", help="write no PNGs")
    p.add_argument("--no-overall", action="store_true", help="componentwise fits only (Sec. 4.1)")
    p.add_argument("--overall-window-s", type=float, default=3 * 3600.0,
                   help="seconds of data (from the first bag on) used by the overall fine-tuning (default 10800)")
    p.add_argument("--overall-step-s", type=float, default=0.5,
                   help="integration step of the closed-circuit model, s (default 0.5)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=run_identify)
    q = sub.add_parser("import-csv", help="CSV archive export -> identification bag",
                       description="CSV with a header 'name [unit], ...' -> bag with the documented topics "
                                   "(docs/identification.md)")
    q.add_argument("file", metavar="FILE", help="CSV file")
    q.add_argument("--map", action="append", required=True, metavar="COLUMN=SIGNAL",
                   help="column -> signal (time, t_g, t_1, t_2, t_3, t_4, t_cw, setpoint, valve, heater, pump, "
                        "forward_power | forward_power_peak, cavity_power); repeat")
    q.add_argument("-o", "--output", required=True, metavar="BAG", help="bag to write")
    q.add_argument("--sensor-noise-mK", type=float, default=1.0,
                   help="sensor noise std written as the variance, mK (default 1)")
    q.add_argument("--overwrite", action="store_true", help="replace an existing bag")
    q.set_defaults(func=run_import_csv)
