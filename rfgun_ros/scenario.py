"""Scenario files (``config/scenarios/*.yaml``) -> input time series. Pure module: no rclpy.

A scenario fixes everything the plant sees from outside the control loop: duration, set point,
cold-water temperature, RF (nominal forward power and trips), heater and pump, sensor noise,
and how the *true* plant differs from the controller's model (mismatch factors).

Each profile is a list of components that are **summed**::

    cold_water_degC:
      - {type: constant, value: 40.0}                      # degC
      - {type: step, time_s: 1800, amplitude: 0.5}         # +0.5 K from t = 1800 s
      - {type: ramp, start_s: 0, end_s: 3600, amplitude: -0.2}
      - {type: sine, amplitude: 0.3, period_s: 86400, phase_s: 0}   # daily drift
      - {type: random_walk, std_per_sqrt_s: 1.0e-4, seed: 7}        # K / sqrt(s), seeded

``rf_off`` lists ``[start_s, end_s]`` trip requests: the RF interlock trips at ``start_s`` and
stays tripped until ``end_s``; the RF then comes back after the restart delay and a field ramp
(:mod:`rfgun_ros.model.rf_state`; with ``rf_interlock: {restart_delay_s: 0, ramp_s: 0}`` the
window is exactly an RF-off interval, the paper's model).

Optional keys of issue #11 (none changes a scenario that does not use it):

* ``resonance_drift`` -- a profile (K) added to the plant's resonance temperature
  ``resonance_temperature_degC`` (eq. (18) extended: tan psi = alpha (T_g - T_res)); unknown to
  the controllers, whose model has the resonance at the set point.
* ``rf_operator_off`` -- ``[start_s, end_s]`` windows: the operator switches the RF off at
  ``start_s`` and on again at ``end_s`` (a ramp, no interlock delay). A window from 0 starts the
  run with the RF off.
* ``rf_interlock`` -- overrides of ``config/rf_interlock.yaml`` (``restart_delay_s`` s,
  ``ramp_s`` s, ``trip_after_unheld_pulses``).
* ``initial_circuit_degC`` -- start from a circuit (gun body and all water) at this uniform
  temperature, valve closed, instead of the steady state at the set point (a cold start).
* ``llrf_cavity_power_error`` -- a calibration error of the LLRF's cavity (probe) power against
  its forward power (relative, 1): the LLRF reports (1 + error) times the power the cavity takes;
  the plant heats with the true one (directional couplers: +-0.1 dB, i.e. +-2.3 %).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import yaml

from rfgun_ros.errors import ConfigError
from rfgun_ros.model.llrf import LLRF_MODELS
from rfgun_ros.model.parameters import PARAMETER_SPECS, PlantParams, load_plant_params
from rfgun_ros.model.rf_state import RfStateParams, load_rf_params, rf_params_from_mapping
from rfgun_ros.resources import config_path
from rfgun_ros.validation import require_number as _num

FORMAT_TAG = "rfgun_ros/scenario/1"
_COMPONENT_KEYS = {
    "constant": {"value"},
    "step": {"time_s", "amplitude"},
    "ramp": {"start_s", "end_s", "amplitude"},
    "sine": {"amplitude", "period_s", "phase_s"},
    "random_walk": {"std_per_sqrt_s", "seed"},
}


@dataclass(frozen=True)
class Component:
    kind: str
    args: Mapping[str, float]


@dataclass
class Profile:
    """Sum of components; evaluated at time ``t`` (s from the scenario start)."""

    name: str
    unit: str
    components: tuple[Component, ...]
    grid_s: float = 1.0
    duration_s: float = 0.0
    _walks: list[np.ndarray] = field(default_factory=list, repr=False)

    def __post_init__(self) -> None:
        n = int(math.ceil(self.duration_s / self.grid_s)) + 2
        for c in self.components:
            if c.kind == "random_walk":
                rng = np.random.default_rng(int(c.args["seed"]))
                steps = rng.standard_normal(n) * c.args["std_per_sqrt_s"] * math.sqrt(self.grid_s)
                steps[0] = 0.0
                self._walks.append(np.cumsum(steps))

    def value(self, t: float) -> float:
        v = 0.0
        walk = 0
        for c in self.components:
            a = c.args
            if c.kind == "constant":
                v += a["value"]
            elif c.kind == "step":
                v += a["amplitude"] if t >= a["time_s"] else 0.0
            elif c.kind == "ramp":
                if t >= a["end_s"]:
                    v += a["amplitude"]
                elif t > a["start_s"]:
                    v += a["amplitude"] * (t - a["start_s"]) / (a["end_s"] - a["start_s"])
            elif c.kind == "sine":
                v += a["amplitude"] * math.sin(2.0 * math.pi * (t + a.get("phase_s", 0.0)) / a["period_s"])
            else:  # random_walk: piecewise constant on the control grid
                w = self._walks[walk]
                walk += 1
                v += float(w[min(max(int(t / self.grid_s + 1e-9), 0), len(w) - 1)])
        return v


@dataclass(frozen=True)
class ScenarioInputs:
    """The exogenous inputs at one instant (units in the names)."""

    setpoint_degC: float
    cold_water_degC: float
    forward_power_W: float     # nominal average forward power asked of the LLRF (0 if RF off)
    rf_on: bool
    heater_fraction: float
    pump_fraction: float


@dataclass
class Scenario:
    name: str
    description: str
    duration_s: float
    control_period_s: float
    seed: int
    llrf_model: str
    sensor_noise_std_K: float
    plant_params_file: Path
    plant_mismatch: dict[str, float]
    setpoint: Profile
    cold_water: Profile
    forward_power: Profile
    heater: Profile
    pump: Profile
    rf_off: tuple[tuple[float, float], ...]
    source: Path | None = None
    resonance_drift: Profile | None = None      # K added to T_res; None = no drift
    rf_operator_off: tuple[tuple[float, float], ...] = ()
    rf_interlock: RfStateParams = field(default_factory=RfStateParams)
    initial_circuit_degC: float | None = None   # degC: uniform cold start; None = trim at the set point
    llrf_cavity_power_error: float = 0.0        # 1: the LLRF reports (1 + this) x the cavity's power

    def resonance_offset_K(self, t: float) -> float:
        """Drift of the cavity's resonance temperature at ``t`` (K; 0 without ``resonance_drift``)."""
        return 0.0 if self.resonance_drift is None else self.resonance_drift.value(t)

    def operator_off_at(self, t: float) -> bool:
        """Inside an ``rf_operator_off`` window at ``t`` (operator has the RF off)."""
        return any(a <= t < b for a, b in self.rf_operator_off)

    def nominal_forward_power_W(self, t: float) -> float:
        """The forward power profile at ``t`` (W), whatever the RF state (the full-field value)."""
        return self.forward_power.value(t)

    @property
    def n_ticks(self) -> int:
        """Number of control periods in the scenario."""
        return int(round(self.duration_s / self.control_period_s))

    def rf_on_at(self, t: float) -> bool:
        return not any(a <= t < b for a, b in self.rf_off)

    def inputs_at(self, t: float) -> ScenarioInputs:
        on = self.rf_on_at(t)
        return ScenarioInputs(
            setpoint_degC=self.setpoint.value(t),
            cold_water_degC=self.cold_water.value(t),
            forward_power_W=self.forward_power.value(t) if on else 0.0,
            rf_on=on,
            heater_fraction=min(max(self.heater.value(t), 0.0), 1.0),
            pump_fraction=min(max(self.pump.value(t), 0.0), 1.0),
        )

    def model_params(self) -> PlantParams:
        """The parameters the controller's model assumes (the parameter file as is)."""
        return load_plant_params(self.plant_params_file)

    def true_params(self, model_params: PlantParams | None = None) -> PlantParams:
        """The simulated plant's parameters: the model's times the mismatch factors."""
        base = model_params or self.model_params()
        return base.scaled(self.plant_mismatch)


def _profile(where: str, raw: Any, unit: str, default: float, grid_s: float, duration_s: float) -> Profile:
    if raw is None:
        raw = [{"type": "constant", "value": default}]
    if isinstance(raw, (int, float)) and not isinstance(raw, bool):
        raw = [{"type": "constant", "value": raw}]
    if not isinstance(raw, list):
        raise ConfigError(f"{where} = {raw!r}: expected a number or a list of components ({unit})")
    comps = []
    for i, item in enumerate(raw):
        w = f"{where}[{i}]"
        if not isinstance(item, Mapping) or "type" not in item:
            raise ConfigError(f"{w} = {item!r}: expected a mapping with 'type' in {sorted(_COMPONENT_KEYS)}")
        kind = item["type"]
        if kind not in _COMPONENT_KEYS:
            raise ConfigError(f"{w}.type = {kind!r}: expected one of {sorted(_COMPONENT_KEYS)}")
        keys = set(item) - {"type"}
        need = _COMPONENT_KEYS[kind] - ({"phase_s"} if kind == "sine" else set())
        if need - keys:
            raise ConfigError(f"{w} ({kind}): missing {sorted(need - keys)}")
        if keys - _COMPONENT_KEYS[kind]:
            raise ConfigError(f"{w} ({kind}): unknown key(s) {sorted(keys - _COMPONENT_KEYS[kind])}")
        args = {}
        for k in keys:
            u = "s" if k.endswith("_s") else (unit if k in ("value", "amplitude") else
                                               f"{unit}/sqrt(s)" if k == "std_per_sqrt_s" else "1")
            args[k] = _num(f"{w}.{k}", item[k], u, positive=k == "period_s", nonneg=k == "std_per_sqrt_s")
        if kind == "ramp" and not args["end_s"] > args["start_s"]:
            raise ConfigError(f"{w}: end_s = {args['end_s']} s must be after start_s = {args['start_s']} s")
        comps.append(Component(kind, args))
    return Profile(where, unit, tuple(comps), grid_s, duration_s)


_TOP_KEYS = {"format", "name", "description", "duration_s", "control_period_s", "seed", "llrf_model",
             "sensor_noise_std_K", "plant_params", "plant_mismatch", "setpoint_degC", "cold_water_degC",
             "forward_power_W", "heater_fraction", "pump_fraction", "rf_off", "resonance_drift",
             "rf_operator_off", "rf_interlock", "initial_circuit_degC", "llrf_cavity_power_error"}


def _windows(where: str, raw: Any) -> tuple[tuple[float, float], ...]:
    """``[[start_s, end_s], ...]`` validated (end after start, both >= 0, in s)."""
    raw = raw or []
    if not isinstance(raw, list):
        raise ConfigError(f"{where} = {raw!r}: expected a list of [start_s, end_s]")
    out = []
    for i, iv in enumerate(raw):
        if not (isinstance(iv, list) and len(iv) == 2):
            raise ConfigError(f"{where}[{i}] = {iv!r}: expected [start_s, end_s]")
        a = _num(f"{where}[{i}][0]", iv[0], "s", nonneg=True)
        b = _num(f"{where}[{i}][1]", iv[1], "s", nonneg=True)
        if b <= a:
            raise ConfigError(f"{where}[{i}] = {iv!r}: end must be after start (s)")
        out.append((a, b))
    return tuple(out)


def scenario_from_mapping(doc: Any, *, where: str = "scenario", base_dir: Path | None = None) -> Scenario:
    """Validate a parsed scenario document; every error names key, value and unit."""
    if not isinstance(doc, Mapping):
        raise ConfigError(f"{where}: expected a mapping, got {type(doc).__name__}")
    unknown = sorted(set(doc) - _TOP_KEYS)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(_TOP_KEYS)}")
    if doc.get("format", FORMAT_TAG) != FORMAT_TAG:
        raise ConfigError(f"{where}.format = {doc.get('format')!r}: expected {FORMAT_TAG!r}")
    if "duration_s" not in doc:
        raise ConfigError(f"{where}: missing duration_s (s)")
    duration = _num(f"{where}.duration_s", doc["duration_s"], "s", positive=True)
    period = _num(f"{where}.control_period_s", doc.get("control_period_s", 1.0), "s", positive=True)
    if abs(duration / period - round(duration / period)) > 1e-9:
        raise ConfigError(f"{where}.duration_s = {duration}: expected a whole number of control periods ({period} s)")
    seed = doc.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"{where}.seed = {seed!r}: expected an integer >= 0")
    llrf = doc.get("llrf_model", "amplitude_loop")
    if llrf not in LLRF_MODELS:
        raise ConfigError(f"{where}.llrf_model = {llrf!r}: expected one of {LLRF_MODELS}")
    noise = _num(f"{where}.sensor_noise_std_K", doc.get("sensor_noise_std_K", 0.001), "K", nonneg=True)
    pp = doc.get("plant_params")
    if pp is None:
        params_file = config_path("plant_nominal.yaml")
    else:
        if not isinstance(pp, str):
            raise ConfigError(f"{where}.plant_params = {pp!r}: expected a file path")
        cand = Path(pp)
        if not cand.is_absolute():
            for root in ([base_dir] if base_dir else []) + [config_path()]:
                if (root / cand).is_file():
                    cand = root / cand
                    break
        if not cand.is_file():
            raise ConfigError(f"{where}.plant_params = {pp!r}: file not found")
        params_file = cand
    mismatch_raw = doc.get("plant_mismatch") or {}
    if not isinstance(mismatch_raw, Mapping):
        raise ConfigError(f"{where}.plant_mismatch = {mismatch_raw!r}: expected a mapping name -> factor")
    mismatch = {}
    for k, v in mismatch_raw.items():
        if k not in PARAMETER_SPECS:
            raise ConfigError(f"{where}.plant_mismatch.{k}: unknown plant parameter")
        mismatch[k] = _num(f"{where}.plant_mismatch.{k}", v, "1 (factor)", positive=True)
    nominal = load_plant_params(params_file)
    rf_off = _windows(f"{where}.rf_off", doc.get("rf_off"))
    operator_off = _windows(f"{where}.rf_operator_off", doc.get("rf_operator_off"))
    interlock = load_rf_params()
    if doc.get("rf_interlock") is not None:
        interlock = rf_params_from_mapping(doc["rf_interlock"], base=interlock, where=f"{where}.rf_interlock")
    t_init = doc.get("initial_circuit_degC")
    if t_init is not None:
        # water circuit: liquid between freezing and boiling (degC)
        t_init = _num(f"{where}.initial_circuit_degC", t_init, "degC", lo=1.0, hi=99.0)

    # a calibration error beyond +-50 % is no calibration (couplers are specified to +-2.3 %)
    cal = _num(f"{where}.llrf_cavity_power_error", doc.get("llrf_cavity_power_error", 0.0),
               "1 (relative error)", lo=-0.5, hi=0.5)

    def prof(key, unit, default):
        return _profile(f"{where}.{key}", doc.get(key), unit, default, period, duration)

    sc = Scenario(
        name=str(doc.get("name", "unnamed")), description=str(doc.get("description", "")),
        duration_s=duration, control_period_s=period, seed=seed, llrf_model=llrf,
        sensor_noise_std_K=noise, plant_params_file=params_file, plant_mismatch=mismatch,
        setpoint=prof("setpoint_degC", "degC", nominal.setpoint_degC),
        cold_water=prof("cold_water_degC", "degC", nominal.cold_water_degC),
        forward_power=prof("forward_power_W", "W", nominal.forward_power_W),
        heater=prof("heater_fraction", "1", nominal.heater_fraction),
        pump=prof("pump_fraction", "1", nominal.pump_fraction),
        rf_off=tuple(rf_off),
        resonance_drift=(prof("resonance_drift", "K", 0.0) if doc.get("resonance_drift") is not None else None),
        rf_operator_off=operator_off, rf_interlock=interlock, initial_circuit_degC=t_init,
        llrf_cavity_power_error=cal,
    )
    sc.true_params(nominal)  # validates the mismatch (a factor may make a value non-physical)
    return sc


def resolve_scenario_path(name_or_path: str | Path) -> Path:
    """A path, or the name of a shipped scenario (``default`` -> config/scenarios/default.yaml)."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    # a shipped name may contain dots ("trip0.5"): only .yaml/.yml count as a suffix
    fname = p.name if p.suffix in (".yaml", ".yml") else f"{p.name}.yaml"
    cand = config_path("scenarios", fname)
    if p.parent == Path(".") and cand.is_file():
        return cand
    shipped = sorted(q.stem for q in config_path("scenarios").glob("*.yaml"))
    raise ConfigError(f"scenario {str(name_or_path)!r}: no such file and no shipped scenario of that name "
                      f"(shipped: {', '.join(shipped)})")


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load and validate a scenario file or shipped scenario name."""
    path = resolve_scenario_path(name_or_path)
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise ConfigError(f"scenario {str(path)!r}: malformed YAML: {exc}") from None
    except OSError as exc:
        raise ConfigError(f"scenario {str(path)!r}: cannot read ({exc.strerror})") from None
    sc = scenario_from_mapping(doc, where=path.name, base_dir=path.parent)
    sc.source = path
    return sc
