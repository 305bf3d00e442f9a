"""Robustness of the recovery over noise seeds (docs/recovery.md, "Robustness: second trips after a
restart"): the scenario run in process with the graph's planner and MPC
(:func:`rfgun_ros.supervision.operating.run_graph_twin`; nominal plant, sensor noise 1 mK, the RF
interlock of config/rf_interlock.yaml), one run per seed. Per run: the number of second trips (the
LLRF's report back to ``tripped`` after its first restart began), the recovery time from the RF-off
end (until |T_g - T_res| <= 10 mK for good, s), the worst |T_g - T_res| after the field reached 1
while the ramp was running (mK). The sweeps of the doc (with the default planner; ``--no-edge-ramp``
for the figures of the planner before)::

    nice -n 19 .venv/bin/python bench/bench_recovery_seeds.py --off 60:70 --seeds 41:301
    nice -n 19 .venv/bin/python bench/bench_recovery_seeds.py --off 55:155 --seeds 1:81
    nice -n 19 .venv/bin/python bench/bench_recovery_seeds.py --off 60:61 --seeds 1:31     # also 60:150, 60:660

The planner is the graph's default, the hot-edge ramp (``make_planner()``: heat beyond the hot edge,
ride it, glide in; docs/recovery.md "Robustness"). ``--no-edge-ramp``: the planner before
(``make_planner(edge_ramp=False)``, the landing law alone through the field ramp), with
``--pausing-ramp`` and ``--valve-braking`` the experimental options of that planner measured in the doc.

About 3 s per seed (one process; run it alone on a loaded machine).
"""
from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

from rfgun_ros.planning.rig import recovery_time_s
from rfgun_ros.scenario import scenario_from_mapping
from rfgun_ros.supervision.operating import run_graph_twin

TRIPPED, RESTARTING, ON = 2, 3, 1


def scenario(seed: int, off: tuple[float, float], duration_s: int = 1500, noise_K: float = 0.001):
    return scenario_from_mapping({"format": "rfgun_ros/scenario/1", "name": f"seed{seed}", "duration_s": duration_s,
                                  "control_period_s": 1.0, "seed": seed, "llrf_model": "amplitude_loop",
                                  "sensor_noise_std_K": noise_K, "rf_off": [list(off)]})


def run_seed(seed: int, off: tuple[float, float], duration_s: int = 1500, **planner_kw) -> dict:
    sc = scenario(seed, off, duration_s)
    lg, _twin = run_graph_twin(sc, **planner_kw)
    code = lg.rf_state_code
    k3 = int(np.argmax(code == RESTARTING)) if np.any(code == RESTARTING) else len(code)
    trips = int(np.sum((code[k3:-1] != TRIPPED) & (code[k3 + 1:] == TRIPPED)))
    dev = lg.t_g_true - lg.t_res
    k_on = k3 + int(np.argmax(code[k3:] == ON)) if np.any(code[k3:] == ON) else len(code)
    rec = recovery_time_s(lg.t_s, lg.t_g_true, float(lg.t_res[-1]), off[1])
    return {"seed": seed, "second_trips": trips, "recovery_s": rec,
            "dev_at_on_mK": float(dev[k_on] * 1e3) if k_on < len(dev) else math.nan,
            "ramp_s": float(k_on - k3)}


def _range(text: str) -> tuple[float, float]:
    a, b = text.split(":")
    return float(a), float(b)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--off", type=_range, default=(60.0, 70.0), help="RF-off window START:END (s)")
    ap.add_argument("--seeds", type=_range, default=(41, 301), help="seeds FIRST:END (END excluded)")
    ap.add_argument("--duration", type=int, default=1500, help="scenario length (s)")
    ap.add_argument("--pausing-ramp", action="store_true",
                    help="plan with the interlock's pausing ramp (make_planner(pausing_ramp=True))")
    ap.add_argument("--valve-braking", action="store_true", help="PlannerConfig(valve_braking=True)")
    ap.add_argument("--no-edge-ramp", dest="edge_ramp", action="store_false",
                    help="without the hot-edge ramp (the default): make_planner(edge_ramp=False)")
    a = ap.parse_args(argv)
    if a.edge_ramp and (a.pausing_ramp or a.valve_braking):
        ap.error("--pausing-ramp and --valve-braking are options of the planner without the hot-edge ramp: "
                 "add --no-edge-ramp")
    kw = {"pausing_ramp": a.pausing_ramp, "edge_ramp": a.edge_ramp}
    if a.valve_braking:
        from rfgun_ros.planning.planner import PlannerConfig
        kw["config"] = PlannerConfig(valve_braking=True)
    seeds = range(int(a.seeds[0]), int(a.seeds[1]))
    t0 = time.time()
    rows = []
    for s in seeds:
        r = run_seed(s, a.off, a.duration, **kw)
        rows.append(r)
        print(f"seed {s:4d}: second trips {r['second_trips']}, recovery {r['recovery_s']:6.0f} s, "
              f"T_g - T_res at full field {r['dev_at_on_mK']:+6.1f} mK, ramp {r['ramp_s']:3.0f} s", flush=True)
    tripped = [r["seed"] for r in rows if r["second_trips"]]
    rec = np.array([r["recovery_s"] for r in rows])
    fin = rec[np.isfinite(rec)]
    print(f"RF off {a.off[0]:g}-{a.off[1]:g} s, seeds {seeds.start}-{seeds.stop - 1}: second trips in "
          f"{len(tripped)} of {len(rows)} ({tripped}); never back {int(np.sum(~np.isfinite(rec)))}; "
          f"recovery s median {np.median(fin):.0f}, min {fin.min():.0f}, max {fin.max():.0f}; "
          f"wall {time.time() - t0:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
