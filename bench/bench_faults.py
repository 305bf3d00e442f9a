"""Measured figures of the fault tests (issue #7): peak deviation of the true T_g during each
fault, time to detect, messages lost.

Runs the topic-level fault tests (test/faults/test_faults_graph.py, real processes, real DDS on
loopback) with ``RFGUN_FAULT_FIGURES`` set, so that each test appends what it measured, and
prints one Markdown table (the source of the table in docs/faults.md). ``--soak-s`` sets the
soak's plant time (RFGUN_SOAK_S; default the suite's 900 s).

    .venv/bin/python bench/bench_faults.py [--soak-s 86400] [-o figures.jsonl]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ORDER = ("bad_commands_and_intruder", "bad_forward_power", "controller_killed_then_restarted", "llrf_lost_means_rf_off",
         "sensor_faults_on_t_g", "stuck_valve_is_reported", "mpc_water_sensor_faults_and_hidden_stuck_valve",
         "mpc_solver_timeouts",
         "soak_random_faults")


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.2f}" if abs(v) < 1e4 else f"{v:.3g}"
    return str(v)


def table(rows: list[dict]) -> str:
    out = ["| test | fault | measured |", "|---|---|---|"]
    rows = sorted(rows, key=lambda r: ORDER.index(r["test"]) if r["test"] in ORDER else len(ORDER))
    for r in rows:
        figs = "; ".join(f"{k} {_fmt(v)}" for k, v in r.items() if k not in ("test", "fault"))
        out.append(f"| `{r['test']}` | {r.get('fault', '')} | {figs} |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--soak-s", type=int, default=900, help="plant s of the soak (RFGUN_SOAK_S)")
    ap.add_argument("-o", "--output", default="", help="keep the JSON lines here (default: a temporary file)")
    args = ap.parse_args(argv)
    if args.soak_s < 300:
        print(f"error: --soak-s = {args.soak_s} s: expected at least 300 s of plant time", file=sys.stderr)
        return 2
    fd, tmp = tempfile.mkstemp(suffix=".jsonl")
    os.close(fd)
    path = Path(args.output) if args.output else Path(tmp)
    if path.exists():
        path.unlink()
    env = dict(os.environ, RFGUN_FAULT_FIGURES=str(path), RFGUN_SOAK_S=str(args.soak_s))
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-o", f"timeout={max(300, args.soak_s // 10)}",
           str(ROOT / "test" / "faults" / "test_faults_graph.py")]
    print("running", " ".join(cmd[2:]), f"(soak {args.soak_s} s of plant time)", flush=True)
    res = subprocess.run(cmd, cwd=ROOT, env=env)
    rows = [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines()] if path.exists() else []
    print()
    print(table(rows))
    if res.returncode != 0:
        print(f"\nsome fault tests failed (pytest exit {res.returncode}); the table has the ones that passed",
              file=sys.stderr)
    return res.returncode


if __name__ == "__main__":
    raise SystemExit(main())
