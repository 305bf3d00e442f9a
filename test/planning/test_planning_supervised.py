"""The supervisor's controller on scenario files (rfgun_ros.planning.supervised): RF status from the
LLRF's report, the resonance tracker in the closed loop (first-order removal of an unknown
resonance offset), the recovery-time definition, the results section of docs/results.md."""
from __future__ import annotations

import math

import numpy as np
import pytest

from rfgun_ros.control.results import RECOVERY_BEGIN, RECOVERY_END, recovery_section, write_recovery_section
from rfgun_ros.loop import Measurement
from rfgun_ros.planning.planner import OPERATION
from rfgun_ros.planning.rig import recovery_time_full_s
from rfgun_ros.planning.supervised import rf_status, run_supervised
from rfgun_ros.scenario import scenario_from_mapping


def _m(code, f, p_for=30000.0):
    return Measurement(0.0, 61.35, 57.0, 57.0, 57.0, 57.0, 40.0, 61.35, 0.4, 0.1, 1.0, p_for, 61.35,
                       rf_state_code=code, field_fraction=f)


def test_rf_status_from_the_llrf_report():
    assert rf_status(_m(1, 1.0)) == rf_status(_m(1, 1.0)) and rf_status(_m(1, 1.0)).on
    off, tripped, ramp = rf_status(_m(0, 0.0)), rf_status(_m(2, 0.0)), rf_status(_m(3, 0.4))
    assert (off.on, off.state) == (False, "off")
    assert (tripped.on, tripped.state) == (False, "off")        # the RF-off interval lasts through the delay
    assert (ramp.on, ramp.field_fraction, ramp.state) == (True, 0.4, "restarting")
    assert rf_status(_m(-1, math.nan, p_for=0.0)).on is False   # no report: from the forward power


def test_recovery_time_needs_the_full_field():
    t = np.arange(10.0)
    tg = np.full(10, 61.35)
    full = np.array([0, 0, 0, 1, 1, 1, 1, 1, 1, 1], bool)
    assert recovery_time_full_s(t, tg, 61.35, 1.0, full) == 2.0       # inside the band, but field at 3 s
    tg[6] = 61.365
    assert recovery_time_full_s(t, tg, 61.35, 1.0, full) == 6.0
    tg[-1] = 61.37
    assert recovery_time_full_s(t, tg, 61.35, 1.0, full) == math.inf


def test_tracker_removes_an_unknown_resonance_offset_in_the_closed_loop():
    # the cavity is resonant 10 mK above the set point, unknown to the controllers; with the tracker
    # (tau 600 s) the set point follows the resonance as a first-order lag: after 1200 s the offset
    # is 10 mK (1 - e^-2) = 8.6 mK, up to the inner loop's settling (the MPC follows within a minute)
    sc = scenario_from_mapping({"name": "res+10", "duration_s": 1500, "seed": 3, "sensor_noise_std_K": 0.001,
                                "resonance_drift": [{"type": "constant", "value": 0.010}]}, where="test")
    run = run_supervised(sc, tracker=True)
    assert set(run.modes) == {OPERATION} and run.trips == 0
    off = run.setpoint - 61.35
    assert off[1199] == pytest.approx(0.010 * (1 - math.exp(-1200 / 600)), abs=0.0010)
    assert off[-1] == pytest.approx(0.010 * (1 - math.exp(-1500 / 600)), abs=0.0010)
    assert np.all(np.diff(off) <= 1e-5 + 1e-12)                     # the rate limit holds
    # the measured detuning shrinks with it (T_g - T_res: -10 mK at the start)
    d = np.tan(run.log.detuning_rad) / -26.0
    assert abs(np.mean(d[-60:])) < 0.3 * abs(np.mean(d[:60]))


def test_results_file_keeps_and_replaces_only_the_recovery_section(tmp_path):
    md = tmp_path / "results.md"
    md.write_text("# Closed-loop results\n\n| a | b |\n", encoding="utf-8")
    write_recovery_section(md, "## RF trips\n\nfirst")
    write_recovery_section(md, "## RF trips\n\nsecond")
    text = md.read_text(encoding="utf-8")
    assert text.count(RECOVERY_BEGIN) == 1 and text.count(RECOVERY_END) == 1
    assert "second" in text and "first" not in text and text.startswith("# Closed-loop results")
    assert recovery_section(md).startswith(RECOVERY_BEGIN) and "second" in recovery_section(md)
    # notes written after the end marker: kept by the operation table's rewrite (with_notes) up to
    # the next heading, left alone by the recovery table's
    md.write_text(text.rstrip() + "\n\n**A note** on the table.\n\n## Next section\n", encoding="utf-8")
    kept = recovery_section(md, with_notes=True)
    assert kept.startswith(RECOVERY_BEGIN) and kept.endswith("**A note** on the table.") and "Next" not in kept
    write_recovery_section(md, "## RF trips\n\nthird")
    text = md.read_text(encoding="utf-8")
    assert "third" in text and "**A note** on the table." in text and "## Next section" in text


def test_with_the_tracker_the_planner_resonance_follows_the_tracker_set_point():
    # else a drift beyond 25 mK from the model's T_res sends a held gun into recovery (measured)
    import dataclasses
    from rfgun_ros.planning.supervised import make_supervised
    sc = scenario_from_mapping({"name": "s", "duration_s": 10, "sensor_noise_std_K": 0.0}, where="test")
    ctl = make_supervised(sc, tracker=True)
    ctl.reset(0.4, 0.1)
    ctl.tracker.reset(offset_K=0.03)
    m = dataclasses.replace(_m(1, 1.0), detuning_K=-0.001, t_g=61.38, t_g_true=61.38)
    ctl.update(m)
    assert ctl.planner.t_res == ctl.tracker.setpoint_degC
    assert ctl.planner.t_res == pytest.approx(61.38, abs=1e-5)
    assert ctl.setpoints[-1] == ctl.tracker.setpoint_degC


def test_results_planner_is_the_edge_ramp_by_default_and_the_planner_before_on_request():
    """``make_supervised`` (``rfgun results --recovery``): by default the interlock's pausing ramp and the
    hot-edge configuration of the graph's ``make_planner``, the glide's state spread = the scenario's
    sensor noise; ``edge_ramp=False`` (``--no-edge-ramp``): the clock profile and the plain configuration."""
    from rfgun_ros.planning.planner import PlannerConfig
    from rfgun_ros.planning.restart import PausingRamp, RampRestart
    from rfgun_ros.planning.supervised import make_supervised
    from rfgun_ros.supervision.operating import edge_ramp_config, make_planner
    sc = scenario_from_mapping({"name": "s", "duration_s": 10, "sensor_noise_std_K": 0.0015}, where="test")
    on = make_supervised(sc).planner
    assert isinstance(on.restart, PausingRamp) and on.restart.ramp_s == sc.rf_interlock.ramp_s
    assert on.cfg == edge_ramp_config(sigma_K=0.0015) == make_planner(sc).cfg
    assert on.cfg.edge_paced_ramp and on.cfg.glide_state_sigma_K == 0.0015
    off = make_supervised(sc, edge_ramp=False).planner
    assert isinstance(off.restart, RampRestart) and not isinstance(off.restart, PausingRamp)
    assert off.cfg == PlannerConfig() and not off.cfg.edge_paced_ramp


def test_results_cli_selects_the_planner_before_only_on_request():
    """``rfgun results --recovery``: the hot-edge ramp; ``--no-edge-ramp``: the planner before."""
    import argparse
    from rfgun_ros.control.cli import register
    ap = argparse.ArgumentParser()
    register(ap.add_subparsers())
    assert ap.parse_args(["results", "--recovery"]).edge_ramp is True
    assert ap.parse_args(["results", "--recovery", "--no-edge-ramp"]).edge_ramp is False
    from rfgun_ros.planning.supervised import recovery_doc
    assert "the hot-edge ramp, the default" in recovery_doc("TABLE", 60.0)
    before = recovery_doc("TABLE", 60.0, edge_ramp=False)
    assert "`--no-edge-ramp`" in before and "the hot-edge ramp, the default" not in before


def test_edge_ramp_glide_start_is_robust_to_the_sensor_noise():
    """docs/recovery.md "Why the results path tripped": on the hot edge the field the ramp reaches is
    the capture edge of T_g, so the glide's outcome amplifies the T_g sensor's noise ~30 times; the
    glide starts only if its prediction lands also from T_g -+ the noise sigma. trip_1s through the
    results path with the edge ramp started the glide on a measurement 1.07 mK below the true gun
    and tripped the RF a second time (recovery 940 s); with the check (the default planner of
    ``rfgun results --recovery``): no second trip, back inside +-10 mK for good."""
    from rfgun_ros.planning.supervised import make_supervised, scenario_row
    from rfgun_ros.scenario import load_scenario
    sc = load_scenario("trip_1s")
    assert make_supervised(sc).planner.cfg.glide_state_sigma_K == sc.sensor_noise_std_K > 0.0
    run = run_supervised(sc)
    assert run.trips == 1          # the scenario's own trip only
    code = np.asarray(run.log.rf_state_code)
    assert code[-1] == 1
    row = scenario_row(run)
    assert row["second_trips"] == 0 and row["back"] and math.isfinite(row["recovery_s"])
