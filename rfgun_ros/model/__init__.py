"""The plant model library (pure numpy/scipy; never imports rclpy).

Kruppa et al. 2015, Sec. 3: parameters, cavity/LLRF physics, the nonlinear plant, exact
delays, trim and simulation. See docs/model.md for the equation -> function map.

The names below are loaded on first use (PEP 562): a node that needs only the parameters (the
PID, the LLRF emulator, the recorder) does not pay scipy.optimize's import (about 0.6 s of CPU
per process, bench/bench_imports.py).
"""
from __future__ import annotations

import importlib

_EXPORTS = {
    "PlantParams": "parameters", "load_plant_params": "parameters", "load_nominal": "parameters",
    "dump_plant_params": "parameters", "GunPlant": "plant", "OperatingPoint": "trim", "trim": "trim",
    "Simulator": "simulate", "SimResult": "simulate", "simulate": "simulate",
}

__all__ = list(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
