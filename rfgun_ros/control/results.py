"""The results table of docs/results.md: every controller on every scenario, in-process.

:func:`run_results` runs PID and the three MPC variants through
:func:`rfgun_ros.loop.run_closed_loop` (the lockstep order of the node graph) on the scenario set
and computes :func:`rfgun_ros.metrics.control_quality` on the true T_g;
:func:`write_results` writes the Markdown table and one PNG per scenario like the paper's
Fig. 16 (T_g - T_g,SP in mK over time, all controllers). Pure module: no rclpy.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rfgun_ros.control.config import VARIANTS, load_mpc_config, load_pid_gains
from rfgun_ros.control.mpc import MpcController
from rfgun_ros.control.pid import PidController
from rfgun_ros.loop import LoopLog, run_closed_loop
from rfgun_ros.metrics import BAND_mK, ControlQuality, control_quality
from rfgun_ros.scenario import Scenario, load_scenario

log = logging.getLogger(__name__)

SCENARIOS = ("cw_step", "cw_drift", "rf_step", "noise", "mismatch")
CONTROLLERS = ("PID",) + VARIANTS


@dataclass
class RunResult:
    scenario: str
    controller: str
    quality: ControlQuality
    log: LoopLog
    wall_s: float
    mpc_failures: int = 0


def disturbance_times(sc: Scenario) -> list[float]:
    """Times (s) of the steps of the scenario's cold water and forward power (for settling)."""
    times = []
    for prof in (sc.cold_water, sc.forward_power):
        for c in prof.components:
            if c.kind == "step":
                times.append(float(c.args["time_s"]))
            elif c.kind == "ramp":
                times.append(float(c.args["end_s"]))
    return sorted(times)


def make_controller(name: str, sc: Scenario, mpc_path=None, pid_path=None):
    if name == "PID":
        return PidController(load_pid_gains(pid_path))
    return MpcController(load_mpc_config(mpc_path, variant=name), sc.model_params())


def run_results(scenarios=SCENARIOS, controllers=CONTROLLERS, *, mpc_path=None, pid_path=None) -> list[RunResult]:
    out = []
    for sname in scenarios:
        sc = load_scenario(sname)
        for cname in controllers:
            ctrl = make_controller(cname, sc, mpc_path, pid_path)
            t0 = time.perf_counter()
            lg = run_closed_loop(sc, ctrl)
            wall = time.perf_counter() - t0
            q = control_quality(lg.t_s, lg.t_g_true, lg.setpoint, lg.valve, disturbance_times_s=disturbance_times(sc))
            fails = getattr(getattr(ctrl, "last_info", None), "failures", 0)
            log.info("%s / %s: %s (%.1f s)", sname, cname, q.summary(), wall)
            out.append(RunResult(sname, cname, q, lg, wall, fails))
    return out


def _fmt_settle(s: float) -> str:
    return "never" if not np.isfinite(s) else f"{s:.0f}"


def markdown_table(results: list[RunResult]) -> str:
    lines = ["| scenario | controller | RMS mK | peak mK | inside +-10 mK % | settling s | valve travel | MPC failed solves |",
             "|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in results:
        q = r.quality
        lines.append(f"| {r.scenario} | {r.controller} | {q.rms_mK:.3f} | {q.peak_mK:.2f} | {q.inside_band_pct:.2f} | "
                     f"{_fmt_settle(q.settling_time_s)} | {q.valve_travel:.3f} | "
                     f"{'-' if r.controller == 'PID' else r.mpc_failures} |")
    return "\n".join(lines)


def goal_check(results: list[RunResult]) -> list[str]:
    """Lines comparing the best MPC (lowest peak) per scenario with PID and `paper` (computed)."""
    out = ["## Goal check (computed from the table)", "",
           "Goal: the best MPC inside +-10 mK all the time, RMS <= 1 mK, peak <= 1/3 of the PID's and",
           "<= 1/2 of the `paper` variant's.", ""]
    for s in dict.fromkeys(r.scenario for r in results):
        rs = {r.controller: r.quality for r in results if r.scenario == s}
        mpcs = {k: v for k, v in rs.items() if k in ("offset_free", "offset_free_ff")}
        if not mpcs:
            continue
        best = min(mpcs, key=lambda k: mpcs[k].peak_mK)
        b = mpcs[best]
        checks = [f"inside band {b.inside_band_pct:.1f} % ({'ok' if b.inside_band_pct >= 100.0 else 'NOT met'})",
                  f"RMS {b.rms_mK:.2f} mK ({'ok' if b.rms_mK <= 1.0 else 'NOT met'})"]
        if "PID" in rs:
            ratio = b.peak_mK / rs["PID"].peak_mK
            checks.append(f"peak/PID peak {ratio:.2f} ({'ok' if ratio <= 1 / 3 else 'NOT met'})")
        if "paper" in rs:
            ratio = b.peak_mK / rs["paper"].peak_mK
            checks.append(f"peak/paper peak {ratio:.3f} ({'ok' if ratio <= 0.5 else 'NOT met'})")
        if "PID" in rs and rs["PID"].valve_travel > 0:
            checks.append(f"valve travel {b.valve_travel / rs['PID'].valve_travel:.2f} of the PID's (not a goal)")
        out.append(f"- **{s}**, best MPC `{best}`: " + "; ".join(checks))
    lines = [line for line in out if line.startswith("- **")]
    met = sum("NOT met" not in line for line in lines)
    out += ["", f"**Goal met in {met} of {len(lines)} scenarios.**"]
    return out


def rf_heating_rate_mK_s(sc: Scenario) -> float:
    """Initial heating rate of the gun after the scenario's forward-power step(s), mK/s:
    ``(R_L/R_sh) Delta P_for / C_g`` (eqs. (6), (19) at zero detuning); 0 without a step."""
    p = sc.true_params()
    dp = sum(float(c.args["amplitude"]) for c in sc.forward_power.components if c.kind == "step")
    return p.coupling_ratio * dp / p.gun_heat_capacity_J_K * 1e3


LIMITS = """## What limits the goal (read with the table)

- **RF step** (`rf_step`): no MPC variant measures the RF power change; it is seen only through
  T_g, which rises at {rate:.1f} mK/s from the first RF pulse of the step (the amplitude loop holds
  |V_cav|, so P_diss steps with the nominal power): a few mK pass before the 1 mK-noisy reading
  shows the step, whatever the controller. The MPC's Q_gun disturbance then needs a few samples
  to pick it up; the PID's peak here is hardly above its own noise-only peak (`noise` row), its
  fast derivative action pays off on this step. Feeding the measured forward power forward does
  **not** help with the physical LLRF: the amplitude loop adds P_for,0 tan^2(psi) to P_for for
  any detuning (20 W at 1 mK, 500 W at 5 mK), so P_for is a strong function of the true T_g;
  removing that needs T_g to ~0.1 mK. Tried (2026-12-13, rf_step, cw_step, noise) with tan psi
  from the measured and from the estimated T_g: the loop ran away into the cold-side fold under
  1 mK sensor noise every time; even with the true T_g it ran away after the RF step (the
  tick-average P_for and the end-of-tick T_g disagree by hundreds of W while T_g moves at mK/s).
  Without sensor noise the feedforward halves the rf_step peak. A usable feedforward signal
  would be the LLRF's nominal power / flattop setting, which the node graph does not publish.
- **Noise floor** (`noise`, `cw_drift`): the estimator must be fast enough for the RF step
  (Q_gun noise >= 5 W per sample, config/mpc.yaml), and that turns the 1 mK sensor noise into
  T_g ripple; the `paper` variant has no disturbance model, so in a noise-only run it is the
  calmest possible controller (its peak is its start-up transient at t < 15 s) -- half of it is out of reach
  for any estimator that also rejects steps. In `cw_drift` (no step, a slow drift) the peak is
  that noise floor too.
- **PID baseline**: config/pid.yaml (grid search, noise RMS <= 1 mK). It moves the valve 4-5x as
  much as the best MPC (last column of the goal check). Its valve travel is not unrealistic for
  a valve with T_v = 3 s (~1 % of stroke per second), so the table keeps it. At the MPC's valve
  travel the PID cannot hold the band: with the noise run's travel limited to 8 full strokes per
  hour (the offset-free MPCs: 6.8-7.6), the best PID of the grid (K_p 1.5/K, T_i 80 s, T_d 0)
  peaks at 18.9 mK after the cold-water step and the others leave the band or run away
  (2026-12-13, `python -m rfgun_ros.control.tuning --max-noise-travel 8`, see config/pid.yaml).
"""


def plot_scenario(results: list[RunResult], scenario: str, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4.2))
    for r in results:
        if r.scenario != scenario:
            continue
        e = (r.log.t_g_true - r.log.setpoint) * 1e3
        ax.plot(r.log.t_s / 60.0, np.clip(e, -60, 60), lw=0.8, label=r.controller)
    ax.axhspan(-BAND_mK, BAND_mK, color="0.9", zorder=0)
    ax.set_xlabel("time / min")
    ax.set_ylabel("T_g - T_g,SP / mK (clipped at +-60)")
    ax.set_title(f"{scenario}: gun temperature deviation (true T_g), cf. Fig. 16")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_results(results: list[RunResult], md_path: Path, img_dir: Path, command: str) -> None:
    img_dir.mkdir(parents=True, exist_ok=True)
    scen = list(dict.fromkeys(r.scenario for r in results))
    for s in scen:
        plot_scenario(results, s, img_dir / f"results_{s}.png")
    rel = Path(img_dir.name) if img_dir.parent == md_path.parent else img_dir
    parts = [
        "# Closed-loop results",
        "",
        f"Produced by `{command}` (in-process, `rfgun_ros.loop.run_closed_loop`, the lockstep order of the",
        "node graph; true plant = nonlinear model with the physical LLRF amplitude loop and the scenario's",
        "mismatch; controllers' model = the parameter file). Figures of merit from `rfgun_ros.metrics` on the",
        "**true** T_g: RMS and peak of |T_g - T_g,SP|, share of samples inside +-10 mK, settling time after the",
        "last disturbance into +-1 mK (`never` = still leaves +-1 mK at the end, e.g. from noise), valve travel",
        "= sum |Delta alpha_v|. Controllers: PID (config/pid.yaml), MPC `paper` / `offset_free` /",
        "`offset_free_ff` (config/mpc.yaml). Scenarios: config/scenarios/<name>.yaml.",
        "",
        markdown_table(results),
        "",
    ]
    parts += goal_check(results) + [""]
    rf = [rf_heating_rate_mK_s(load_scenario(s)) for s in scen if s == "rf_step"]
    parts += [LIMITS.format(rate=rf[0] if rf else float("nan")), ""]
    for s in scen:
        parts += [f"![{s}]({rel / f'results_{s}.png'})", ""]
    md_path.parent.mkdir(parents=True, exist_ok=True)
    md_path.write_text("\n".join(parts), encoding="utf-8")
