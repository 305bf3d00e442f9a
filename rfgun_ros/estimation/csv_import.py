"""CSV archive exports -> identification bag (``rfgun import-csv``).

The CSV has one header row; every column header states its unit in brackets, e.g.
``time [s], TGUN [degC], PFOR [kW], VALVE [%]``. ``--map COLUMN=SIGNAL`` ties a column
(header name without the unit) to a signal of :data:`SIGNALS` below. Units are converted to
the bag's (degC, W, fractions 0..1, s). Conventions of the written bag (``dataset`` module):

* actuator columns are the **readback** at t_k (positions applied over [t_k-1, t_k)), written
  as they are to ``/rfgun/actuators``;
* ``forward_power`` is the average over [t_k, t_k+1) (eq. (36)); ``forward_power_peak`` is the
  peak power, converted with P_for = P_peak tau f_rep (eq. (36), tau and f_rep from the plant
  parameter file); ``cavity_power`` (optional) is the LLRF probe power in forward-power units.

Bad rows -- wrong number of fields, a field that is not a finite number, time not increasing,
a gap (a time step more than 1.5 x the median) -- are all reported with their line numbers
and nothing is written. Pure module except the bag writing (ROS message classes).
"""
from __future__ import annotations

import csv
import logging
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from rfgun_ros.errors import BagError, ConfigError
from rfgun_ros.estimation.dataset import SENSORS, write_topics
from rfgun_ros.model.parameters import PlantParams, load_nominal

log = logging.getLogger(__name__)

_TEMP = {"degC": (1.0, 0.0), "C": (1.0, 0.0), "K": (1.0, -273.15)}
_FRAC = {"1": 1.0, "%": 0.01}
_POW = {"W": 1.0, "kW": 1e3, "MW": 1e6}
_TIME = {"s": 1.0, "ms": 1e-3, "min": 60.0}
#: signal -> (kind, unit table, description)
SIGNALS: dict[str, tuple[str, dict, str]] = {
    "time": ("time", _TIME, "sample time (relative or since the epoch)"),
    **{s: ("temperature", _TEMP, f"sensor {s}") for s in SENSORS},
    "setpoint": ("temperature", _TEMP, "set point T_g,SP"),
    "valve": ("fraction", _FRAC, "cold-water valve readback alpha_v"),
    "heater": ("fraction", _FRAC, "heater readback alpha_h"),
    "pump": ("fraction", _FRAC, "pump readback alpha_p"),
    "forward_power": ("power", _POW, "average forward power P_for"),
    "forward_power_peak": ("power", _POW, "peak forward power (eq. (36))"),
    "cavity_power": ("power", _POW, "cavity (probe) power in forward-power units"),
}
REQUIRED = ("time", *SENSORS, "setpoint", "valve", "heater", "pump")
MAX_REPORTED = 25
_HEADER = re.compile(r"^\s*(.*?)\s*\[\s*([^\]]*)\s*\]\s*$")


@dataclass
class CsvData:
    """Converted columns: signal -> (N,) array in bag units; ``lines`` = CSV line of each row."""

    signals: dict[str, np.ndarray]
    lines: np.ndarray


def parse_map(items: Sequence[str]) -> dict[str, str]:
    """``["TGUN=t_g", ...]`` -> {column: signal}; ConfigError for a malformed or unknown entry."""
    out: dict[str, str] = {}
    for item in items:
        col, sep, sig = item.partition("=")
        col, sig = col.strip(), sig.strip()
        if not sep or not col or not sig:
            raise ConfigError(f"--map {item!r}: expected COLUMN=SIGNAL")
        if sig not in SIGNALS:
            raise ConfigError(f"--map {item!r}: unknown signal {sig!r}; known: {', '.join(SIGNALS)}")
        if sig in out.values():
            raise ConfigError(f"--map {item!r}: signal {sig!r} is mapped twice")
        out[col] = sig
    return out


def read_csv(path: str | Path, mapping: Mapping[str, str], *, params: PlantParams | None = None,
             gap_factor: float = 1.5) -> CsvData:
    """Read and convert the mapped columns; raise :class:`BagError` listing every bad row."""
    p = Path(path)
    try:
        fh = p.open(newline="", encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"CSV file {str(p)!r}: cannot read ({exc.strerror})") from None
    with fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise BagError(f"{p}: empty file (expected a header row 'name [unit], ...')")
    header = rows[0]
    cols: dict[str, tuple[int, str]] = {}
    for j, h in enumerate(header):
        m = _HEADER.match(h)
        if m:
            cols[m.group(1)] = (j, m.group(2))
        else:
            cols[h.strip()] = (j, "")
    problems: list[str] = []
    scale: dict[str, tuple[int, float, float]] = {}
    for col, sig in mapping.items():
        if col not in cols:
            raise ConfigError(f"{p}: --map {col}={sig}: no column {col!r} in the header "
                              f"(columns: {', '.join(cols)})")
        j, unit = cols[col]
        kind, table, _ = SIGNALS[sig]
        if not unit:
            raise ConfigError(f"{p}: column {col!r} states no unit; write it as '{col} [unit]' "
                              f"(one of {', '.join(table)})")
        if unit not in table:
            raise ConfigError(f"{p}: column {col!r} has unit {unit!r}; {sig} ({kind}) takes one of "
                              f"{', '.join(table)}")
        f = table[unit]
        scale[sig] = (j, *(f if isinstance(f, tuple) else (f, 0.0)))
    mapped = set(mapping.values())
    missing = [s for s in REQUIRED if s not in mapped]
    if not mapped & {"forward_power", "forward_power_peak"}:
        missing.append("forward_power (or forward_power_peak)")
    if missing:
        raise ConfigError(f"{p}: no column mapped to " + ", ".join(
            f"{s} [{'/'.join(SIGNALS[s][1]) if s in SIGNALS else 'W/kW/MW'}]" for s in missing))
    values = {s: [] for s in scale}
    lines: list[int] = []
    for ln, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(header):
            problems.append(f"line {ln}: {len(row)} fields, the header has {len(header)}")
            continue
        ok = True
        parsed = {}
        for s, (j, f, off) in scale.items():
            try:
                v = float(row[j])
            except ValueError:
                v = math.nan
            if not math.isfinite(v):
                problems.append(f"line {ln}: column {header[j].strip()!r} = {row[j]!r} is not a finite number")
                ok = False
                continue
            parsed[s] = v * f + off
        if ok:
            for s, v in parsed.items():
                values[s].append(v)
            lines.append(ln)
    # time: increasing, no gaps; a bad row is excluded from the comparisons (its hole is no gap)
    t_raw = np.array(values["time"])
    bad_lines = {int(x.split(":")[0].split()[1]) for x in problems}
    keep = np.ones(t_raw.size, dtype=bool)
    pos = np.diff(t_raw)
    pos = pos[pos > 0]
    med = float(np.median(pos)) if pos.size else 0.0
    last = None
    for i in range(t_raw.size):
        if last is None:
            last = i
            continue
        if t_raw[i] <= t_raw[last]:
            problems.append(f"line {lines[i]}: time {t_raw[i]:.6g} s does not increase "
                            f"(line {lines[last]}: {t_raw[last]:.6g} s)")
            bad_lines.add(lines[i])
            keep[i] = False
            continue
        hole = any(lines[last] < b < lines[i] for b in bad_lines)
        if not hole and med > 0 and t_raw[i] - t_raw[last] > gap_factor * med:
            problems.append(f"line {lines[i]}: gap of {t_raw[i] - t_raw[last]:.6g} s after line {lines[last]} "
                            f"(sampling {med:.6g} s)")
        last = i
    problems.sort(key=lambda x: int(x.split(":")[0].split()[1]))
    values = {k: [v for v, ok in zip(vs, keep) if ok] for k, vs in values.items()}
    lines = [ln for ln, ok in zip(lines, keep) if ok]
    t = np.array(values["time"])
    ln_arr = np.array(lines, dtype=int)
    if problems:
        shown = problems[:MAX_REPORTED]
        more = f"\n  ... and {len(problems) - len(shown)} more" if len(problems) > len(shown) else ""
        raise BagError(f"{p}: {len(problems)} bad row(s):\n  " + "\n  ".join(shown) + more)
    if t.size < 2:
        raise BagError(f"{p}: {t.size} data row(s); need a time series")
    sig = {s: np.array(v) for s, v in values.items()}
    for s in ("valve", "heater", "pump"):
        bad = np.flatnonzero((sig[s] < 0) | (sig[s] > 1))
        if bad.size:
            raise BagError(f"{p}: line {ln_arr[bad[0]]}: {s} = {sig[s][bad[0]]:.6g} outside [0, 1] after unit "
                           f"conversion ({bad.size} row(s))")
    if "forward_power" not in sig:
        pp = params or load_nominal()
        sig["forward_power"] = sig.pop("forward_power_peak") * pp.rf_flattop_s * pp.rf_repetition_Hz  # eq. (36)
    else:
        sig.pop("forward_power_peak", None)
    return CsvData(sig, ln_arr)


def csv_to_bag(path: str | Path, mapping: Mapping[str, str], out: str | Path, *, sensor_noise_K: float = 1e-3,
               overwrite: bool = False, params: PlantParams | None = None) -> int:
    """Convert ``path`` to the bag ``out``; returns the number of messages written."""
    data = read_csv(path, mapping, params=params)
    s = data.signals
    t = s["time"]
    rel = t - t[0] if t[0] < 1e9 else t                  # epoch seconds stay absolute
    t_ns = np.round(rel * 1e9).astype(np.int64)
    act = np.column_stack([s["valve"], s["heater"], s["pump"]])
    var = {k: sensor_noise_K ** 2 for k in SENSORS}
    return write_topics(out, t_ns, {k: s[k] for k in SENSORS}, s["setpoint"], act, s["forward_power"],
                        variance=var, cavity_power_W=s.get("cavity_power"), overwrite=overwrite)
