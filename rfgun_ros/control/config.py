"""Load and validate ``config/mpc.yaml`` and ``config/pid.yaml`` into dataclasses.

Every error is a :class:`~rfgun_ros.errors.ConfigError` naming the key, the value and the
expected unit or range. Pure module: no rclpy.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping

import yaml

from rfgun_ros.control.linearize import LLRF_CHOICES
from rfgun_ros.control.observer import DISTURBANCE_NAMES
from rfgun_ros.control.pid import PidGains
from rfgun_ros.control.power_filter import MIN_DIFFERENCES
from rfgun_ros.errors import ConfigError
from rfgun_ros.validation import require_number as _num
from rfgun_ros.resources import config_path

MPC_FORMAT = "rfgun_ros/mpc/1"
PID_FORMAT = "rfgun_ros/pid/1"
VARIANTS = ("paper", "offset_free", "offset_free_ff")


@dataclass(frozen=True)
class MpcConfig:
    """Resolved tuning of one MPC variant (units in the field names; see config/mpc.yaml)."""

    variant: str = "offset_free_ff"
    sample_time_s: float = 1.0
    model_llrf: str = "fit"                 # linearized LLRF: eq. (40) fit or constant power
    model_delays: bool = True               # transport delays as shift registers
    prediction_horizon: int = 90            # H_p, samples
    control_horizon: int = 5                # H_u, samples
    q_per_mK2: float = 1.0                  # weight of (T_g - T_g,SP)^2, eq. (48), per mK^2
    r_per_permille2: float = 1.0            # weight of (Delta alpha_v)^2, eq. (49), per (0.001)^2
    valve_min: float = 0.0                  # eq. (46)
    valve_max: float = 1.0
    max_move_per_step: float | None = None  # |Delta alpha_v| limit per sample (None = none)
    feedforward_cold_water: bool = False    # measured T_cw as a known input
    feedforward_cavity_power: bool = False  # measured LLRF cavity power of the last tick as known
                                            # gun heat (needs model_llrf = constant_power)
    disturbances: tuple[str, ...] = ()
    sensor_noise_K: float = 0.001           # std of each temperature sensor
    state_noise_K: float = 1.0e-5           # process-noise std per sample on model temperatures
    disturbance_noise: Mapping[str, float] = field(default_factory=dict)  # std per sample, unit of d
    residual_window_samples: int = 30       # model-residual monitor: window of the mean NIS, samples
    residual_nis_threshold: float = 3.0     # alarm when the windowed mean NIS exceeds this (1 = as modelled)
    startup_average_samples: int = 0        # samples the valve is held at start while the sensors
                                            # are averaged; the estimator is converged on the mean
    cavity_power_walk_W: float | None = None  # feed-forward cavity power filtered (control.power_filter):
                                            # std of the true power's change per sample, W; None = as read
    cavity_power_noise_window_samples: int = 120  # second differences of the filter's noise estimate
    eps_abs: float = 1.0e-6
    eps_rel: float = 1.0e-6
    max_iter: int = 4000
    polishing: bool = False
    source: str = ""


def _read(path: Path, what: str) -> Any:
    try:
        return yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"{what} file {str(path)!r}: cannot read ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{what} file {str(path)!r}: malformed YAML: {exc}") from None


def _bool(key: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(f"{key} = {value!r}: expected true or false")
    return value


_VARIANT_KEYS = {"model_llrf", "model_delays", "feedforward_cold_water", "feedforward_cavity_power", "disturbances", "prediction_horizon",
                 "control_horizon", "q_per_mK2", "r_per_permille2", "disturbance_noise", "state_noise_K",
                 "sensor_noise_K", "startup_average_samples", "cavity_power_walk_W",
                 "cavity_power_noise_window_samples"}
_SECTION_KEYS = {"horizons": {"prediction", "control"}, "weights": {"q_per_mK2", "r_per_permille2"},
                 "constraints": {"valve_min", "valve_max", "max_move_per_step"},
                 "estimator": {"sensor_noise_K", "state_noise_K", "disturbance_noise", "startup_average_samples",
                               "residual_window_samples", "residual_nis_threshold", "cavity_power_walk_W",
                               "cavity_power_noise_window_samples"},
                 "solver": {"eps_abs", "eps_rel", "max_iter", "polishing"}, "variants": set(VARIANTS)}
_TOP_KEYS = {"format", "variant", "sample_time_s", "horizons", "weights", "constraints", "estimator", "solver",
             "variants"}


def mpc_config_from_mapping(doc: Any, *, variant: str | None = None, where: str = "mpc") -> MpcConfig:
    """Validate a parsed mpc.yaml; ``variant`` overrides the file's ``variant`` key."""
    if not isinstance(doc, Mapping):
        raise ConfigError(f"{where}: expected a mapping, got {type(doc).__name__}")
    unknown = sorted(set(doc) - _TOP_KEYS)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(_TOP_KEYS)}")
    if doc.get("format", MPC_FORMAT) != MPC_FORMAT:
        raise ConfigError(f"{where}.format = {doc.get('format')!r}: expected {MPC_FORMAT!r}")
    var = variant or doc.get("variant", "offset_free_ff")
    if var not in VARIANTS:
        raise ConfigError(f"{where}.variant = {var!r}: expected one of {VARIANTS}")
    kw: dict[str, Any] = {"variant": var}
    kw["sample_time_s"] = _num(f"{where}.sample_time_s", doc.get("sample_time_s", 1.0), "s", positive=True)

    def section(name):
        s = doc.get(name) or {}
        if not isinstance(s, Mapping):
            raise ConfigError(f"{where}.{name} = {s!r}: expected a mapping")
        bad_keys = sorted(set(s) - _SECTION_KEYS[name])
        if bad_keys:
            raise ConfigError(f"{where}.{name}: unknown key(s) {bad_keys}; allowed: {sorted(_SECTION_KEYS[name])}")
        return s

    h, w, c, e, s = (section(k) for k in ("horizons", "weights", "constraints", "estimator", "solver"))
    merged: dict[str, Any] = {}
    if "prediction" in h:
        merged["prediction_horizon"] = h["prediction"]
    if "control" in h:
        merged["control_horizon"] = h["control"]
    for k in ("q_per_mK2", "r_per_permille2"):
        if k in w:
            merged[k] = w[k]
    for k in ("sensor_noise_K", "state_noise_K", "disturbance_noise", "startup_average_samples",
              "residual_window_samples", "residual_nis_threshold", "cavity_power_walk_W",
              "cavity_power_noise_window_samples"):
        if k in e:
            merged[k] = e[k]
    variants = section("variants")
    vsec = variants.get(var) or {}
    if not isinstance(vsec, Mapping):
        raise ConfigError(f"{where}.variants.{var} = {vsec!r}: expected a mapping")
    bad = sorted(set(vsec) - _VARIANT_KEYS)
    if bad:
        raise ConfigError(f"{where}.variants.{var}: unknown key(s) {bad}; allowed: {sorted(_VARIANT_KEYS)}")
    merged.update(vsec)
    vw = f"{where}.variants.{var}"
    if "prediction_horizon" in merged:
        kw["prediction_horizon"] = int(_num(f"{vw}.prediction_horizon", merged["prediction_horizon"], "samples",
                                            integer=True))
    if "control_horizon" in merged:
        kw["control_horizon"] = int(_num(f"{vw}.control_horizon", merged["control_horizon"], "samples",
                                         integer=True))
    hp = kw.get("prediction_horizon", MpcConfig.prediction_horizon)
    hu = kw.get("control_horizon", MpcConfig.control_horizon)
    if hu > hp:
        raise ConfigError(f"{vw}.control_horizon = {hu}: must not exceed prediction_horizon = {hp} (samples)")
    if "q_per_mK2" in merged:
        kw["q_per_mK2"] = _num(f"{vw}.q_per_mK2", merged["q_per_mK2"], "1/mK^2", positive=True)
    if "r_per_permille2" in merged:
        kw["r_per_permille2"] = _num(f"{vw}.r_per_permille2", merged["r_per_permille2"], "1/(0.001)^2",
                                     nonneg=True)
    if "model_llrf" in merged:
        if merged["model_llrf"] not in LLRF_CHOICES:
            raise ConfigError(f"{vw}.model_llrf = {merged['model_llrf']!r}: expected one of {LLRF_CHOICES}")
        kw["model_llrf"] = merged["model_llrf"]
    if "model_delays" in merged:
        kw["model_delays"] = _bool(f"{vw}.model_delays", merged["model_delays"])
    if "feedforward_cold_water" in merged:
        kw["feedforward_cold_water"] = _bool(f"{vw}.feedforward_cold_water", merged["feedforward_cold_water"])
    if "feedforward_cavity_power" in merged:
        kw["feedforward_cavity_power"] = _bool(f"{vw}.feedforward_cavity_power",
                                               merged["feedforward_cavity_power"])
        if kw["feedforward_cavity_power"] and kw.get("model_llrf", MpcConfig.model_llrf) != "constant_power":
            raise ConfigError(f"{vw}.feedforward_cavity_power = true needs model_llrf = constant_power "
                              f"(got {kw.get('model_llrf', MpcConfig.model_llrf)!r}): the measured cavity power "
                              "already contains the LLRF's response to the detuning, the fit (40) would count "
                              "it twice")
    if "disturbances" in merged:
        d = merged["disturbances"] or []
        if not isinstance(d, list) or any(x not in DISTURBANCE_NAMES for x in d) or len(set(d)) != len(d):
            raise ConfigError(f"{vw}.disturbances = {d!r}: expected a list of distinct names from {DISTURBANCE_NAMES}")
        kw["disturbances"] = tuple(d)
    if "residual_window_samples" in merged:
        kw["residual_window_samples"] = int(_num(f"{where}.estimator.residual_window_samples",
                                                 merged["residual_window_samples"], "samples", integer=True))
    if "residual_nis_threshold" in merged:
        kw["residual_nis_threshold"] = _num(f"{where}.estimator.residual_nis_threshold",
                                            merged["residual_nis_threshold"], "1 (mean NIS, 1 = as modelled)", lo=1.0001)
    if "startup_average_samples" in merged:
        n_avg = merged["startup_average_samples"]
        if isinstance(n_avg, bool) or not isinstance(n_avg, int) or n_avg < 0:
            raise ConfigError(f"{vw}.startup_average_samples = {n_avg!r}: expected an integer >= 0 (samples)")
        kw["startup_average_samples"] = n_avg
    if merged.get("cavity_power_walk_W") is not None:
        kw["cavity_power_walk_W"] = _num(f"{vw}.cavity_power_walk_W", merged["cavity_power_walk_W"],
                                         "W per sample (or null: the cavity power as read)", positive=True)
    if "cavity_power_noise_window_samples" in merged:
        n_win = merged["cavity_power_noise_window_samples"]
        if isinstance(n_win, bool) or not isinstance(n_win, int) or n_win < MIN_DIFFERENCES:
            raise ConfigError(f"{vw}.cavity_power_noise_window_samples = {n_win!r}: expected an integer "
                              f">= {MIN_DIFFERENCES} (samples)")
        kw["cavity_power_noise_window_samples"] = n_win
    if "sensor_noise_K" in merged:
        kw["sensor_noise_K"] = _num(f"{where}.estimator.sensor_noise_K", merged["sensor_noise_K"], "K", positive=True)
    if "state_noise_K" in merged:
        kw["state_noise_K"] = _num(f"{vw}.state_noise_K", merged["state_noise_K"], "K", positive=True)
    dn = merged.get("disturbance_noise", {}) or {}
    if not isinstance(dn, Mapping):
        raise ConfigError(f"{where}.estimator.disturbance_noise = {dn!r}: expected a mapping name -> std")
    noise = {}
    for k, v in dn.items():
        if k not in DISTURBANCE_NAMES:
            raise ConfigError(f"{where}.estimator.disturbance_noise.{k}: unknown disturbance; known {DISTURBANCE_NAMES}")
        unit = "W" if k.startswith("Q_") else "K"
        noise[k] = _num(f"{where}.estimator.disturbance_noise.{k}", v, f"{unit} per sample", positive=True)
    missing = [d for d in kw.get("disturbances", ()) if d not in noise]
    if missing:
        raise ConfigError(f"{where}.estimator.disturbance_noise: missing std for {missing}")
    kw["disturbance_noise"] = noise
    vmin = _num(f"{where}.constraints.valve_min", c.get("valve_min", 0.0), "1 (valve fraction)", lo=0.0, hi=1.0)
    vmax = _num(f"{where}.constraints.valve_max", c.get("valve_max", 1.0), "1 (valve fraction)", lo=0.0, hi=1.0)
    if not vmin < vmax:
        raise ConfigError(f"{where}.constraints.valve_min/valve_max = {vmin}/{vmax}: expected valve_min < valve_max")
    kw["valve_min"], kw["valve_max"] = vmin, vmax
    mm = c.get("max_move_per_step")
    kw["max_move_per_step"] = None if mm is None else _num(
        f"{where}.constraints.max_move_per_step", mm, "1 (valve fraction per sample)", positive=True)
    kw["eps_abs"] = _num(f"{where}.solver.eps_abs", s.get("eps_abs", 1e-6), "1", positive=True)
    kw["eps_rel"] = _num(f"{where}.solver.eps_rel", s.get("eps_rel", 1e-6), "1", positive=True)
    kw["max_iter"] = int(_num(f"{where}.solver.max_iter", s.get("max_iter", 4000), "iterations", integer=True))
    kw["polishing"] = _bool(f"{where}.solver.polishing", s.get("polishing", False))
    return MpcConfig(**kw)


def default_mpc_path() -> Path:
    return config_path("mpc.yaml")


def load_mpc_config(path: str | Path | None = None, *, variant: str | None = None) -> MpcConfig:
    """Load ``config/mpc.yaml`` (or ``path``) and resolve ``variant`` (default: the file's)."""
    p = Path(path) if path is not None else default_mpc_path()
    cfg = mpc_config_from_mapping(_read(p, "MPC config"), variant=variant, where=p.name)
    return replace(cfg, source=str(p))


_PID_KEYS = {"kp_per_K", "ti_s", "td_s", "derivative_filter_n", "tracking_time_s", "u_min", "u_max", "period_s"}


def pid_gains_from_mapping(doc: Any, where: str = "pid") -> PidGains:
    if not isinstance(doc, Mapping):
        raise ConfigError(f"{where}: expected a mapping, got {type(doc).__name__}")
    if doc.get("format", PID_FORMAT) != PID_FORMAT:
        raise ConfigError(f"{where}.format = {doc.get('format')!r}: expected {PID_FORMAT!r}")
    gains = doc.get("gains")
    if not isinstance(gains, Mapping):
        raise ConfigError(f"{where}.gains = {gains!r}: expected a mapping of PID gains")
    bad = sorted(set(gains) - _PID_KEYS)
    if bad:
        raise ConfigError(f"{where}.gains: unknown key(s) {bad}; allowed {sorted(_PID_KEYS)}")
    units = {"kp_per_K": "1/K", "ti_s": "s", "td_s": "s", "derivative_filter_n": "1", "tracking_time_s": "s",
             "u_min": "1", "u_max": "1", "period_s": "s"}
    kw = {k: _num(f"{where}.gains.{k}", v, units[k]) for k, v in gains.items()}
    return PidGains(**kw)   # PidGains validates ranges (ConfigError with key and value)


def load_pid_gains(path: str | Path | None = None) -> PidGains:
    """Load ``config/pid.yaml`` (or ``path``) into :class:`PidGains`."""
    p = Path(path) if path is not None else config_path("pid.yaml")
    return pid_gains_from_mapping(_read(p, "PID config"), where=p.name)
