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

The planner and the MPC take the gun's RF heat from the LLRF's cavity power (eqs. (7), (19)) and
learn its calibration from the gun's heat balance (rfgun_ros.control.heat_calibration).
``--cavity-power-error E``: the scenario's ``llrf_cavity_power_error`` (the LLRF reports (1 + E)
times the cavity's power; the plant heats with the true one); ``--power-noise REL`` multiplies
each reported power (forward and cavity) by 1 + REL N(0, 1) per tick (seeded by the run's seed),
for the controllers only::

    nice -n 19 .venv/bin/python bench/bench_recovery_seeds.py --off 60:70 --seeds 41:101 --cavity-power-error -0.02

About 3 s per seed (one process; run it alone on a loaded machine).
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time

import numpy as np

from rfgun_ros.errors import ConfigError
from rfgun_ros.planning.rig import recovery_time_s
from rfgun_ros.scenario import scenario_from_mapping
from rfgun_ros.supervision.operating import GraphTwin, make_planner, run_graph_twin

TRIPPED, RESTARTING, ON = 2, 3, 1


def scenario(seed: int, off: tuple[float, float], duration_s: int = 1500, noise_K: float = 0.001,
             cavity_power_error: float = 0.0):
    return scenario_from_mapping({"format": "rfgun_ros/scenario/1", "name": f"seed{seed}", "duration_s": duration_s,
                                  "control_period_s": 1.0, "seed": seed, "llrf_model": "amplitude_loop",
                                  "sensor_noise_std_K": noise_K, "rf_off": [list(off)],
                                  "llrf_cavity_power_error": cavity_power_error})


class PowerNoise:
    """The graph twin fed the LLRF's powers with noise (relative std ``noise``, 1):
    ``p_cav_W (1 + noise N)``, ``p_for_W (1 + noise N)``; the plant sees the true powers."""

    def __init__(self, twin, noise: float, seed: int):
        self.twin, self.noise = twin, noise
        self.rng = np.random.default_rng([seed, 11])

    def reset(self, valve: float) -> None:
        self.twin.reset(valve)

    def update(self, m):
        e = self.rng.standard_normal(2) * self.noise
        return self.twin.update(dataclasses.replace(m, p_cav_W=m.p_cav_W * (1.0 + e[0]),
                                                    p_for_W=m.p_for_W * (1.0 + e[1])))


def run_seed(seed: int, off: tuple[float, float], duration_s: int = 1500, *, cavity_power_error: float = 0.0,
             noise: float = 0.0, **planner_kw) -> dict:
    sc = scenario(seed, off, duration_s, cavity_power_error=cavity_power_error)
    if noise:
        from rfgun_ros.loop import run_closed_loop
        lg = run_closed_loop(sc, PowerNoise(GraphTwin(make_planner(sc, **planner_kw)), noise, seed))
    else:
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
    ap.add_argument("--cavity-power-error", type=float, default=0.0, metavar="E",
                    help="the scenario's llrf_cavity_power_error: the LLRF reports (1 + E) x the cavity's power "
                         "(relative, -0.5..0.5, e.g. -0.02)")
    ap.add_argument("--power-noise", type=float, default=0.0, metavar="REL",
                    help="relative noise (std) of each reported LLRF power per tick, 0..0.2, e.g. 0.01")
    a = ap.parse_args(argv)
    if not 0.0 <= a.power_noise < 0.2:
        ap.error(f"--power-noise {a.power_noise!r}: expected a relative std (1) in 0..0.2")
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
        try:
            r = run_seed(s, a.off, a.duration, cavity_power_error=a.cavity_power_error, noise=a.power_noise, **kw)
        except ConfigError as exc:
            print(f"bench_recovery_seeds: {exc}", file=sys.stderr)
            return 2
        rows.append(r)
        print(f"seed {s:4d}: second trips {r['second_trips']}, recovery {r['recovery_s']:6.0f} s, "
              f"T_g - T_res at full field {r['dev_at_on_mK']:+6.1f} mK, ramp {r['ramp_s']:3.0f} s", flush=True)
    tripped = [r["seed"] for r in rows if r["second_trips"]]
    rec = np.array([r["recovery_s"] for r in rows])
    fin = rec[np.isfinite(rec)]
    print(f"cavity power error {a.cavity_power_error:g}, power noise {a.power_noise:g}; "
          f"RF off {a.off[0]:g}-{a.off[1]:g} s, seeds {seeds.start}-{seeds.stop - 1}: second trips in "
          f"{len(tripped)} of {len(rows)} ({tripped}); never back {int(np.sum(~np.isfinite(rec)))}; "
          f"recovery s median {np.median(fin):.0f}, min {fin.min():.0f}, max {fin.max():.0f}; "
          f"wall {time.time() - t0:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
