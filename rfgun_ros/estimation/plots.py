"""Validation plots like the paper's Figs. 8-12 (PNG, matplotlib with the Agg backend).

* fig08_gun.png -- gun part (Sec. 4.1) on the validation data: T_g - T_g,SP and T_1, measured vs.
  simulated (fed with the measured T_4, flow, set point and RF power);
* fig09_gun_zoom.png -- the same, 20 min around the largest T_g excursion;
* fig10_circuit.png -- circuit part: T_2, T_3, T_4 (fed with the measured T_1, T_cw, actuators);
* fig11_overall_gun.png, fig12_overall_circuit.png -- the closed-circuit model (Sec. 4.2).

Pure module (no rclpy); matplotlib is imported when a plot is made.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from rfgun_ros.errors import ConfigError
from rfgun_ros.estimation.dataset import Dataset

log = logging.getLogger(__name__)

FIGURES = ("fig08_gun.png", "fig09_gun_zoom.png", "fig10_circuit.png", "fig11_overall_gun.png",
           "fig12_overall_circuit.png")


def _panel(ax, t_min, meas, sim, label, unit, fit):
    ax.plot(t_min, meas, lw=0.6, color="0.5", label="measured")
    ax.plot(t_min, sim, lw=1.0, color="C0", label=f"simulated (fit {fit:.1f} %)")
    ax.set_ylabel(f"{label} [{unit}]")
    ax.legend(loc="best", fontsize=7)
    ax.grid(alpha=0.3)


def validation_plots(ds: Dataset, evaluation: dict, out_dir: str | Path, *, title: str = "") -> list[Path]:
    """Write the five figures for ``ds`` and its :func:`overall.evaluate` result; returns the paths."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:                      # optional dependency
        raise ConfigError(f"plots need matplotlib ({exc}); pass --no-plots") from None
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"plot directory {str(out)!r}: cannot create ({exc.strerror})") from None
    t = ds.t_s / 60.0
    sp = ds["setpoint"]
    sim, fit = evaluation["sim"], evaluation["fit"]
    paths = []

    def save(fig, name):
        p = out / name
        fig.suptitle(f"{title} {name[:5]}".strip(), fontsize=9)
        fig.tight_layout()
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)

    def gun_fig(sl, name):
        fig, axs = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
        _panel(axs[0], t[sl], 1e3 * (ds["t_g"] - sp)[sl], 1e3 * (sim["gun"][0] - sp)[sl], "T_g - T_g,SP", "mK",
               fit["gun"]["t_g"]["fit_percent"])
        _panel(axs[1], t[sl], ds["t_1"][sl], sim["gun"][1][sl], "T_1", "degC", fit["gun"]["t_1"]["fit_percent"])
        axs[1].set_xlabel("time [min]")
        save(fig, name)

    gun_fig(slice(None), FIGURES[0])
    k = int(np.argmax(np.abs(ds["t_g"] - np.median(ds["t_g"]))))
    half = int(600 / ds.dt_s)
    gun_fig(slice(max(k - half, 0), min(k + half, ds.n)), FIGURES[1])
    fig, axs = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for i, key in enumerate(("t_2", "t_3", "t_4")):
        _panel(axs[i], t, ds[key], sim["circuit"][i], key.upper(), "degC", fit["circuit"][key]["fit_percent"])
    axs[-1].set_xlabel("time [min]")
    save(fig, FIGURES[2])
    fig, ax = plt.subplots(1, 1, figsize=(8, 3.2))
    _panel(ax, t, 1e3 * (ds["t_g"] - sp), 1e3 * (sim["overall"][0] - sp), "T_g - T_g,SP", "mK",
           fit["overall"]["t_g"]["fit_percent"])
    ax.set_xlabel("time [min]")
    save(fig, FIGURES[3])
    fig, axs = plt.subplots(4, 1, figsize=(8, 8.5), sharex=True)
    for i, key in enumerate(("t_1", "t_2", "t_3", "t_4")):
        _panel(axs[i], t, ds[key], sim["overall"][i + 1], key.upper(), "degC", fit["overall"][key]["fit_percent"])
    axs[-1].set_xlabel("time [min]")
    save(fig, FIGURES[4])
    return paths
