"""The results table of docs/results.md: every controller on every scenario, in-process.

:func:`run_results` runs PID and the three MPC variants through
:func:`rfgun_ros.loop.run_closed_loop` (the lockstep order of the node graph) on the scenario set
and computes :func:`rfgun_ros.metrics.control_quality` on the true T_g;
:func:`write_results` writes the Markdown table and one PNG per scenario like the paper's
Fig. 16 (T_g - T_g,SP in mK over time, all controllers). Pure module: no rclpy.
"""
from __future__ import annotations

import logging
import math
import re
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
    scenario: str            # the scenario's ``name`` (tables, plot file names)
    controller: str
    quality: ControlQuality
    log: LoopLog
    wall_s: float
    mpc_failures: int = 0
    source: Path | None = None   # the scenario file (for its disturbance times in the plot)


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
            log.info("%s / %s: %s (%.1f s)", sc.name, cname, q.summary(), wall)
            out.append(RunResult(sc.name, cname, q, lg, wall, fails, source=sc.source))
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


LIMITS = """## How the best MPC gets there, and what limits it (read with the table)

- **Measured disturbances fed forward** (`offset_free_ff`): the cold-water temperature T_cw
  (Fig. 3) and the LLRF's cavity power of the tick (the probe power P_for cos^2 psi of its answer,
  topic `/rfgun/llrf/forward_power`). With the physical amplitude loop the LLRF holds |V_cav|, so
  the gun's RF heat (R_L/R_sh) P_cav is a measured input; the controller's model then needs no
  LLRF model (`model_llrf: constant_power`), and its disturbance states only have to absorb the
  unmeasured rest (model error), so they can be slow (Q_gun 0.2 W per sample instead of 5-10 W):
  the 1 mK sensor noise hardly reaches the valve (valve travel 1/14 of the PID's).
- **RF step** (`rf_step`): T_g rises at {rate:.1f} mK/s from the first RF pulse of the step. The
  feedforward moves the valve in the same tick, but the cooling acts through the valve lag (3 s)
  and the pipe water, so about 2.2 mK pass before the heat balance is restored: that is the floor of
  any controller that does not know the step in advance. Without the cavity power (`offset_free`)
  the step is seen only through the noisy T_g (9.5 mK peak). Feeding the *forward* power forward
  does not work with the physical LLRF (tried 2026-12-13): the amplitude loop adds
  P_for,0 tan^2(psi) to P_for for any detuning (20 W at 1 mK, 500 W at 5 mK), so P_for is a strong
  function of T_g itself and the loop ran away under 1 mK sensor noise; the cavity power is not.
  Robustness (same tuning, in-process, 2026-12-13, `bench/bench_robustness.py`): +-1 kW steps peak at 13.8 / 17.6 mK (PID
  22.5 / 29.5 mK; `offset_free` 28 mK and runs away at -1 kW), +3 kW at 37.5 mK (PID 38.1 mK).
  These large steps are limited by the valve drive's slew limit (0.05 of the stroke per tick,
  `max_valve_step`, docs/faults.md; the MPC plans with it, `max_move_per_step`): without it the
  +-1 kW peaks were 7.2 / 7.4 mK, but one garbage command could collapse the gun.
- **A noisy power reading** (`cavity_power_walk_W`, rfgun_ros/control/power_filter.py): the
  fed-forward cavity power passes a local-level filter. The filter estimates the reading's noise
  from the readings themselves (the robust scale of their second differences) and passes a step
  within a few samples. An exact reading passes as it is, so this table is the same with and
  without the filter. With each tick's power x (1 + REL N(0, 1)), over the default scenario and
  rf_step, seeds 42-44 (`bench/bench_power_noise.py --sweep`), the median T_g RMS is:
  - 0.87 -> 0.37 mK at 0.1 %;
  - 2.75 -> 0.51 mK at 0.3 %;
  - at 1 % the gun was lost in 6 of 6 runs and is now held in all (peak up to 28 mK: rf_step's +1 %
    step is the size of the noise and is found only after about 50 samples).
  docs/recovery.md, "The fed-forward cavity power is filtered".
- **Start-up**: the offset-free variants hold the applied valve for 30 s and converge their
  estimator on the mean reading (`startup_average_samples`); converged on one noisy reading the
  slow disturbance states took the noise for a real offset and moved the gun by ~0.9 mK for
  minutes.
- **Noise floor and the `paper` variant** (`noise`): the `paper` variant has no disturbance model,
  so when nothing disturbs the plant it is the calmest possible controller; its noise-run peak
  (1.2 mK) is its start-up transient (t < 15 s, started on one reading as in the paper). Given the
  same start-up averaging it would peak at 0.14 mK (RMS 0.05 mK, `bench/bench_robustness.py`), and the best MPC's 0.45 mK would
  be 3x it: the goal's "half of the paper's peak" holds in `noise` only against the paper's
  start-up. In every scenario with a disturbance the `paper` variant leaves an offset of 14-40 mK;
  since the RF interlock trips when the field cannot be held for 10 pulses (issue #11, RF state
  machine: |T_g - T_res| > 38.5 mK at full field) an offset beyond that trips the RF and the gun
  falls to the cold branch of eq. (19) (cw_step, rf_step, mismatch: peaks of 5.9 K; before the
  interlock existed these runs peaked at 38-45 mK). The `paper` variant has no heater and no
  recovery; the supervisor (docs/recovery.md) is what brings a gun back from there.
- **PID baseline**: config/pid.yaml (grid search, noise RMS <= 1 mK). It moves the valve ~14x as
  much as the best MPC (last column of the goal check). Its valve travel is not unrealistic for
  a valve with T_v = 3 s (~1 % of stroke per second), so the table keeps it. At the MPC's valve
  travel the PID cannot hold the band: with the noise run's travel limited to 8 full strokes per
  hour, the best PID of the grid (K_p 1.5/K, T_i 80 s, T_d 0) peaks at 18.9 mK after the
  cold-water step and the others leave the band or run away
  (2026-12-13, `python -m rfgun_ros.control.tuning --max-noise-travel 8`, see config/pid.yaml).
"""


def plot_scenario(results: list[RunResult], scenario: str, path: Path) -> None:
    """Like the paper's Fig. 16: T_g - T_g,SP (true T_g, mK) of every controller over the whole
    run (top) and zoomed on the first disturbance (bottom: -60 s .. +600 s, +-12 mK; without a
    disturbance the first 10 min)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [r for r in results if r.scenario == scenario]
    times = disturbance_times(load_scenario(runs[0].source or scenario)) if runs else []
    t0 = (times[0] - 60.0) if times else 0.0
    fig, (ax, az) = plt.subplots(2, 1, figsize=(9, 6.4), gridspec_kw={"height_ratios": [1.2, 1]})
    for r in runs:
        e = (r.log.t_g_true - r.log.setpoint) * 1e3
        ax.plot(r.log.t_s / 60.0, np.clip(e, -60, 60), lw=0.8, label=r.controller)
        win = (r.log.t_s >= t0) & (r.log.t_s <= t0 + 660.0)
        az.plot(r.log.t_s[win], e[win], lw=0.9, label=r.controller)
    for a in (ax, az):
        a.axhspan(-BAND_mK, BAND_mK, color="0.9", zorder=0)
        a.grid(alpha=0.3)
    ax.set_xlabel("time / min")
    ax.set_ylabel("T_g - T_g,SP / mK\n(clipped at +-60)")
    ax.set_title(f"{scenario}: gun temperature deviation (true T_g), cf. Fig. 16")
    ax.legend(loc="upper right", fontsize=8)
    az.set_ylim(-12, 12)
    az.set_xlabel("time / s" + (" (zoom on the first disturbance)" if times else " (zoom on the start)"))
    az.set_ylabel("T_g - T_g,SP / mK")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_file_name(scenario: str) -> str:
    """``results_<name>.png`` of a scenario's ``name`` (characters other than letters, digits,
    ``.``, ``_`` and ``-`` become ``_``, so a name never makes a path)."""
    return "results_" + (re.sub(r"[^A-Za-z0-9._-]", "_", scenario).strip(".") or "unnamed") + ".png"


#: markers of the issue #11 section of docs/results.md (``rfgun results --recovery``); a run of the
#: operation table keeps the section, a recovery run replaces only it
RECOVERY_BEGIN = "<!-- begin: rfgun results --recovery -->"
RECOVERY_END = "<!-- end: rfgun results --recovery -->"


def recovery_section(md_path: Path, with_notes: bool = False) -> str:
    """The marked recovery section of ``md_path`` (with its markers), or '' if absent.
    ``with_notes``: and the hand-written notes after its end marker, up to the next heading or
    plot (what ``rfgun results`` keeps when it rewrites the operation table; ``rfgun results
    --recovery`` replaces only the marked part)."""
    try:
        text = Path(md_path).read_text(encoding="utf-8")
    except OSError:
        return ""
    i, j = text.find(RECOVERY_BEGIN), text.find(RECOVERY_END)
    if not 0 <= i < j:
        return ""
    end = j + len(RECOVERY_END)
    if with_notes:
        stops = [k for k in (text.find("\n## ", end), text.find("\n![", end)) if k >= 0]
        end = min(stops) if stops else len(text)
    return text[i:end].rstrip()


def write_recovery_section(md_path: Path, body: str) -> None:
    """Replace (or append) the marked recovery section of ``md_path`` by ``body``."""
    block = f"{RECOVERY_BEGIN}\n{body.rstrip()}\n{RECOVERY_END}"
    md_path = Path(md_path)
    try:
        text = md_path.read_text(encoding="utf-8")
    except OSError:
        text = "# Closed-loop results\n"
    old = recovery_section(md_path)
    text = text.replace(old, block) if old else text.rstrip() + "\n\n" + block + "\n"
    md_path.parent.mkdir(parents=True, exist_ok=True)
    md_path.write_text(text, encoding="utf-8")


def previous_figures(md_path: Path) -> dict[tuple[str, str], tuple[float, float]]:
    """(scenario, controller) -> (RMS mK, peak mK) of the operation table ``md_path`` holds now."""
    try:
        text = Path(md_path).read_text(encoding="utf-8")
    except OSError:
        return {}
    out = {}
    for line in text.splitlines():
        if line.startswith("## "):
            break              # the operation table comes before the first section
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 8 and cells[1] in CONTROLLERS:
            try:
                out[(cells[0], cells[1])] = (float(cells[2]), float(cells[3]))
            except ValueError:
                continue
    return out


def comparison_table(results: list[RunResult], previous: dict, tolerance: float = 0.10) -> list[str]:
    """Side by side with the previous figures: RMS and peak, ratio now / before, within ``tolerance``."""
    lines = ["| scenario | controller | RMS mK before | RMS mK now | ratio | peak mK before | peak mK now | ratio |",
             "|---|---|---:|---:|---:|---:|---:|---:|"]
    n = ok = 0
    for r in results:
        key = (r.scenario, r.controller)
        if key not in previous:
            continue
        rms0, pk0 = previous[key]
        q = r.quality
        a, b = q.rms_mK / rms0 if rms0 > 0 else math.inf, q.peak_mK / pk0 if pk0 > 0 else math.inf
        n += 1
        ok += abs(a - 1.0) <= tolerance and abs(b - 1.0) <= tolerance
        lines.append(f"| {r.scenario} | {r.controller} | {rms0:.3f} | {q.rms_mK:.3f} | {a:.3f} | {pk0:.2f} | "
                     f"{q.peak_mK:.2f} | {b:.3f} |")
    lines += ["", f"**RMS and peak within {tolerance:.0%} of the previous figures in {ok} of {n} runs.**"]
    return lines if n else []


def write_results(results: list[RunResult], md_path: Path, img_dir: Path, command: str) -> None:
    img_dir.mkdir(parents=True, exist_ok=True)
    scen = list(dict.fromkeys(r.scenario for r in results))
    for s in scen:
        plot_scenario(results, s, img_dir / plot_file_name(s))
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
    cmp = comparison_table(results, previous_figures(md_path))
    if cmp:
        parts += ["## Against the previous figures", "",
                  "RMS and peak of this run against the table this file held before it (issue #11: the five",
                  "operation scenarios keep their figures within 10 % with the supervisor's set point ramp, the",
                  "heater as an actuator and the resonance parameter in the loop).", ""] + cmp + [""]
    kept = recovery_section(md_path, with_notes=True)
    if kept:
        parts += [kept, ""]
    rf = [rf_heating_rate_mK_s(load_scenario(r.source or r.scenario)) for r in results if r.scenario == "rf_step"][:1]
    parts += [LIMITS.format(rate=rf[0] if rf else float("nan")), ""]
    for s in scen:
        parts += [f"![{s}]({rel / plot_file_name(s)})", ""]
    md_path.parent.mkdir(parents=True, exist_ok=True)
    md_path.write_text("\n".join(parts), encoding="utf-8")
