"""FLASH-like measurement sets for identification (facility data are not available to us).

The plant is run in closed loop (:func:`rfgun_ros.loop.run_closed_loop`: true plant, physical
LLRF amplitude loop at 10 pulses per tick, seeded sensor noise) with

* a **true parameter set** that differs from ``config/plant_nominal.yaml`` by the factors of
  :data:`TRUE_MISMATCH` (a few to 30 %, on every parameter that the data can identify; the
  unidentifiable ones of :data:`rfgun_ros.estimation.componentwise.FIXED_PARAMS` stay nominal,
  so that the flow scale and the environment losses are the reference, except the klystron
  limit, which never acts in the data);
* the cold-water valve under PI control (the facility's controller) plus small **test moves**:
  a seeded random sequence of valve offsets of +-``move_amplitude`` held 60-300 s;
* **RF**: forward-power steps of +-3-5 % and short trips (RF off for a few seconds);
* **heater** steps of +-0.05 (300 W) and a **cold-water drift** (slow sine, random walk, step);
* 1 mK sensor noise, 1 s sampling.

Everything is seeded: the same call gives the same arrays bit for bit. Pure except
:func:`write_dataset_bag` (rclpy serialization).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable

import numpy as np

from rfgun_ros.control.pid import PidController, PidGains
from rfgun_ros.errors import BagError
from rfgun_ros.estimation.dataset import Dataset, write_bag
from rfgun_ros.loop import Measurement, run_closed_loop
from rfgun_ros.model.parameters import PlantParams, load_nominal
from rfgun_ros.scenario import Scenario, scenario_from_mapping

log = logging.getLogger(__name__)

#: true plant = nominal x these factors (unlisted parameters are nominal)
TRUE_MISMATCH = {
    "pipe_water_volume_m3": 1.10,
    "k_pipe_gun_W_K": 0.92,
    "gun_copper_volume_m3": 1.06,
    "loaded_impedance_ohm": 0.97,     # coupling / power-meter calibration: 3 % less heat per W
    "detuning_coeff_per_K": 1.10,
    "delay_21_s": 1.15,
    "delay_32_s": 0.90,
    "heater_volume_m3": 0.85,
    "heater_max_power_W": 0.95,
    "tank_volume_m3": 1.20,
    "valve_time_constant_s": 1.30,
    # not identifiable from temperatures (acts only when the amplitude loop saturates); a larger
    # headroom (+-67 mK instead of +-38 mK) keeps the PI loop of the data runs off the cold branch
    "klystron_max_power_W": 2.0,
}


@dataclass(frozen=True)
class GenerationSpec:
    """What one data set looks like; ``seed`` drives every random choice."""

    name: str
    duration_s: float
    seed: int
    noise_std_K: float = 0.001
    move_amplitude: float = 0.0002
    trips: int = 0
    mismatch: tuple[tuple[str, float], ...] = tuple(sorted(TRUE_MISMATCH.items()))
    #: real RF trips (start_s, length_s): scenario trip requests with the RF state machine
    #: (interlock delay, field ramp); the gun falls to the cold branch and the supervisor's
    #: recovery planner (on the true parameters) brings it back with heater and valve
    real_trips: tuple[tuple[float, float], ...] = ()


# seeds chosen among those whose run stays within +-20 mK: most closed-loop runs of a few hours
# leave the set point for the cold branch (see docs/identification.md, "data generation")
IDENT_SPEC = GenerationSpec("ident", 3 * 3600.0, seed=5)
VALIDATION_SPEC = GenerationSpec("validation", 2 * 3600.0, seed=14)
#: the identification set of IDENT_SPEC with two real trips and restarts (issue #11; same length,
#: same seed and inputs until the first trip): a 10 s trip at 1 h and a 90 s trip at 2 h
IDENT_TRIPS_SPEC = GenerationSpec("ident_trips", 3 * 3600.0, seed=5, real_trips=((3600.0, 10.0), (7200.0, 90.0)))


def true_params(spec: GenerationSpec, nominal: PlantParams | None = None) -> PlantParams:
    return (nominal or load_nominal()).scaled(dict(spec.mismatch))


def _scenario(spec: GenerationSpec) -> Scenario:
    rng = np.random.default_rng(spec.seed)
    nom = load_nominal()
    dur = spec.duration_s
    # forward power (W): steps up by 3-5 % of nominal, back down by 10-min ramps (a step down of
    # more than ~300 W cools the gun past the klystron headroom of 38 mK -> cold-side runaway)
    pf = [{"type": "constant", "value": nom.forward_power_W}]
    t = rng.uniform(600, 1200)
    while t < dur - 1800:
        amp = float(rng.uniform(0.002, 0.003) * nom.forward_power_W)
        pf.append({"type": "step", "time_s": float(round(t)), "amplitude": amp})
        t_down = t + rng.uniform(900, 1800)
        pf.append({"type": "ramp", "start_s": float(round(t_down)), "end_s": float(round(t_down)) + 600.0,
                   "amplitude": -amp})
        t = t_down + 600.0 + rng.uniform(600, 1500)
    # heater steps +-0.05
    ht = [{"type": "constant", "value": nom.heater_fraction}]
    t, level = rng.uniform(900, 1800), 0.0
    while t < dur - 600:
        new = float(rng.choice([-0.01, 0.01])) if level == 0 else 0.0
        ht.append({"type": "step", "time_s": float(round(t)), "amplitude": new - level})
        level = new
        t += rng.uniform(1200, 2400)
    # cold water: slow drift + random walk + one step
    cw = [{"type": "constant", "value": nom.cold_water_degC},
          {"type": "sine", "amplitude": 0.3, "period_s": 6 * 3600.0, "phase_s": float(rng.uniform(0, 6 * 3600))},
          {"type": "random_walk", "std_per_sqrt_s": 2.0e-4, "seed": int(rng.integers(0, 2**31))},
          {"type": "ramp", "start_s": float(round(0.4 * dur)), "end_s": float(round(0.4 * dur)) + 1800.0,
           "amplitude": 0.1}]
    # trips: single missed RF pulses (0.1 s); a longer trip leaves the model gun on the cold
    # branch of eq. (19), from which the RF cannot reheat it (docs/identification.md)
    trips = []
    for i in range(spec.trips):
        a = float(round((i + 1) * dur / (spec.trips + 1) + rng.uniform(-300, 300))) + 0.5
        trips.append([a, a + 0.1])
    trips += [[float(a), float(a) + float(length)] for a, length in spec.real_trips]
    doc = {
        "format": "rfgun_ros/scenario/1", "name": f"identification-{spec.name}",
        "description": f"FLASH-like identification data set {spec.name} (rfgun_ros.estimation.generate)",
        "duration_s": dur, "control_period_s": 1.0, "seed": spec.seed, "llrf_model": "amplitude_loop",
        "sensor_noise_std_K": spec.noise_std_K, "plant_mismatch": dict(spec.mismatch),
        "forward_power_W": pf, "heater_fraction": ht, "cold_water_degC": cw, "rf_off": trips,
    }
    return scenario_from_mapping(doc, where=f"generate.{spec.name}")


class TestMoveController:
    """PI valve control plus a seeded sequence of small valve offsets (test moves)."""

    def __init__(self, spec: GenerationSpec):
        self.pid = PidController(PidGains(kp_per_K=0.5, ti_s=600.0))  # stable with 1 mK noise
        rng = np.random.default_rng(spec.seed + 1000)
        n = int(spec.duration_s) + 1
        moves = np.zeros(n)
        t = int(rng.uniform(300, 600))
        while t < n:
            length = int(rng.uniform(60, 300))
            moves[t:t + length] = rng.choice([-1.0, 0.0, 1.0]) * spec.move_amplitude
            t += length
        self.moves = moves

    def reset(self, valve: float) -> None:
        self.pid.reset(valve)

    def update(self, m: Measurement) -> float:
        k = min(int(round(m.t_s)), self.moves.shape[0] - 1)
        return min(max(self.pid.update(m) + float(self.moves[k]), 0.0), 1.0)


class TripTestController:
    """:class:`TestMoveController` in operation; the supervisor's recovery planner (valve and
    heater, on the true parameters) while the RF is off and until it hands back after a real
    trip (the PI then restarts bumplessly from the applied valve). The heater follows the
    scenario's steps in operation."""

    def __init__(self, spec: GenerationSpec, sc: Scenario):
        from rfgun_ros.planning.planner import OPERATION, RecoveryPlanner
        from rfgun_ros.planning.restart import RampRestart
        from rfgun_ros.planning.supervised import rf_status
        self._op, self._rf_status = OPERATION, rf_status
        self.sc = sc
        self.test = TestMoveController(spec)
        self.planner = RecoveryPlanner(sc.true_params(), restart=RampRestart(0.0, sc.rf_interlock.ramp_s))
        self._was_op = True

    def reset(self, valve: float) -> None:
        self.test.reset(valve)
        self.planner.reset(valve, self.sc.inputs_at(0.0).heater_fraction)
        self._was_op = True

    def update(self, m: Measurement) -> tuple[float, float]:
        v_pl, h_pl = self.planner.update(m, self._rf_status(m))
        if self.planner.mode != self._op:
            self._was_op = False
            return v_pl, h_pl
        if not self._was_op:                 # hand-back: the PI starts from the applied valve
            self.test.reset(m.valve_applied)
            self._was_op = True
        return self.test.update(m), self.sc.inputs_at(m.t_s).heater_fraction


def generate(spec: GenerationSpec, progress: Callable[[int, int], None] | None = None) -> tuple[Dataset, np.ndarray]:
    """Run the closed loop for ``spec``; returns the data set and the valve commands (N,)."""
    sc = _scenario(spec)
    ctrl = TripTestController(spec, sc) if spec.real_trips else TestMoveController(spec)
    logd = run_closed_loop(sc, ctrl, progress=progress)
    ms = logd.measurements
    sig = {name: np.array([getattr(m, name) for m in ms]) for name in ("t_g", "t_1", "t_2", "t_3", "t_4", "t_cw")}
    sig["setpoint"] = logd.setpoint.copy()
    sig["valve"] = logd.valve.copy()                       # applied over [t_k, t_k+1)
    sig["heater"] = logd.heater.copy()                     # applied over [t_k, t_k+1) (scenario or commanded)
    sig["pump"] = np.array([sc.inputs_at(m.t_s).pump_fraction for m in ms])
    sig["forward_power"] = logd.p_for_W.copy()             # average over [t_k, t_k+1)
    # the LLRF probe: cavity power in forward-power units, P_for / (1 + tan^2 psi(T_g(t_k)))
    # (eqs. (15), (18), (19)); the plant dissipates R_L/R_sh times this while not saturated
    tp = true_params(spec)
    tan = tp.detuning_coeff_per_K * (logd.t_g_true - logd.t_res)     # against the cavity's resonance
    sig["cavity_power"] = logd.p_for_W / (1.0 + tan * tan)
    var = {s: spec.noise_std_K ** 2 for s in ("t_g", "t_1", "t_2", "t_3", "t_4", "t_cw")}
    ds = Dataset(logd.t_s.copy(), sig, var, logd.t_g_true.copy(), f"generated:{spec.name}")
    return ds, logd.valve.copy()


def write_dataset_bag(spec: GenerationSpec, path, *, overwrite: bool = True) -> int:
    """Generate ``spec`` and write it as a bag (deterministic bytes); returns the message count."""
    ds, cmd = generate(spec)
    return write_bag(ds, path, valve_command=cmd, overwrite=overwrite)


def main(argv: list[str] | None = None) -> int:
    """``python -m rfgun_ros.estimation.generate [OUT_DIR]``: regenerate bags/ident.mcap, bags/validation.mcap."""
    import argparse
    from pathlib import Path
    ap = argparse.ArgumentParser(description=main.__doc__)
    ap.add_argument("out_dir", nargs="?", default="bags")
    ap.add_argument("--with-trips", action="store_true",
                    help="also write ident_trips.mcap: the identification set with two real RF trips and restarts")
    args = ap.parse_args(argv)
    out = Path(args.out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
        for spec in (IDENT_SPEC, VALIDATION_SPEC) + ((IDENT_TRIPS_SPEC,) if args.with_trips else ()):
            n = write_dataset_bag(spec, out / f"{spec.name}.mcap")
            print(f"{out / (spec.name + '.mcap')}: {n} messages, {spec.duration_s / 3600:.1f} h, seed {spec.seed}")
    except (BagError, OSError) as exc:
        print(f"error: {exc}")
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
