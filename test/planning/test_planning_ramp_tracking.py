"""Warm restart (rfgun_ros.planning.ramp_tracking): the planned trajectory keeps the ramp's energy and
ends at the full-field capture equilibrium, the law inverts the model exactly on the plan, and in the
closed loop with the LLRF's RF state machine a restart after an hour of standby is held through the
whole ramp (no pause, no second trip) while cold restarts are not touched."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rfgun_ros.model.parameters import load_nominal
from rfgun_ros.model.plant import GunPlant
from rfgun_ros.planning.model import LandingLaw, LawTuning
from rfgun_ros.planning.planner import PlannerConfig, capture_half_width_K
from rfgun_ros.planning.ramp_tracking import RampReference, RampTrackingLaw, RampTuning, valve_filt_for
from rfgun_ros.scenario import scenario_from_mapping
from rfgun_ros.supervision.operating import run_graph_twin

P = load_nominal()
T_RES = P.resonance_temperature_degC
RAMP_S = 30.0


def test_reference_keeps_the_ramps_energy_and_ends_at_the_capture_equilibrium():
    w, dt = 6.0, 0.01
    ref = RampReference(P, T_RES, RAMP_S, w, dt_s=dt, tail_s=20.0)
    q_max = P.coupling_ratio * P.forward_power_W
    # the heat is the held ramp's, (R_L/R_sh) f^2 P_0 with f = s / ramp_s (eqs. (7), (15))
    assert np.interp(15.0, ref.s, ref.q_W) == pytest.approx(q_max * 0.25, rel=1e-6)
    # on the parabola a s^2 (a = q_max / ramp_s^2) a symmetric kernel adds a var(K): for the triangle of
    # base W on the grid (weights m+1-|j|, m = W / (2 dt)) var = m (m + 2) dt^2 / 6 (W^2 / 24 for dt -> 0)
    a = q_max / RAMP_S ** 2
    m = round(w / (2 * dt))
    mid = (ref.s > w) & (ref.s < RAMP_S - w)
    assert np.allclose(ref.qs_W[mid] - ref.q_W[mid], a * m * (m + 2) * dt * dt / 6.0, rtol=1e-6)
    # a symmetric kernel keeps the energy: after the ramp the gun is back at T_res and the water takes
    # the full heat (int (Q - Q_s) ds = (W^2/48) [Q']: zero over the whole ramp)
    late = ref.s > RAMP_S + w
    assert np.all(np.abs(ref.e_K[late]) < 2e-4)
    assert np.allclose(ref.qs_W[late], q_max)
    # ... with the return temperature of the full-field capture equilibrium (eq. (6), steady state)
    law = LandingLaw(GunPlant(P), T_RES, 0.7, 0.1, LawTuning())
    assert ref.t1_ref[-1] == pytest.approx(law.t1_equilibrium(1.0), abs=2e-4)
    assert ref.at(1e6)[2] == ref.t1_ref[-1] and ref.at(-5.0)[0] == 0.0
    # the excursion is the convexity's, a W^2/24 over the ramp, far inside the capture range
    assert -ref.e_K.min() == pytest.approx(a * w * w / 24.0 * (RAMP_S - w / 2) / P.gun_heat_capacity_J_K, rel=0.15)
    assert ref.excursion_K() == -ref.e_K.min() < 0.5 * capture_half_width_K(P, 1.0)
    # no smoothing: the plan is the ramp itself, the gun stays at T_res
    raw = RampReference(P, T_RES, RAMP_S, 0.0)
    assert np.allclose(raw.qs_W, raw.q_W) and np.allclose(raw.e_K, 0.0)


def test_law_inverts_the_model_on_the_plan():
    """On the plan (T_g = T_res + e, T_1 = T_1,ref, valve_filt = the plan's), the command of the law
    gives, through the forward model (GunPlant.derivatives, eqs. (4), (6), (29)), the plan's rates."""
    plant = GunPlant(P)
    tune = RampTuning(smoothing_s=6.0, lead_s=0.0)
    ref = RampReference(P, T_RES, RAMP_S, tune.smoothing_s, dt_s=0.01)
    law = RampTrackingLaw(P, ref, tune)
    pump, t_cw, t_x = P.pump_fraction, P.cold_water_degC, T_RES + 0.8
    vk = pump * P.pump_max_flow_m3_s
    # (outside the kink's window [ramp_s - W/2, ramp_s + W/2], where the law's central difference over
    # +-0.5 s is no longer the derivative to 2 %)
    for s in (5.0, 18.0, 25.0):
        e, de, t1, dt1 = ref.at(s)
        t_g = T_RES + e
        vf = valve_filt_for(P, t1, dt1, t_g, t_x, t_cw, vk)
        assert 0.0 < vf < 1.0
        x = (t_g, t1, vf, t_x, t_x)              # T_3 = T_x: the tank at rest
        q = float(np.interp(s, ref.s, ref.q_W))
        valve, heater = law(x, t_cw, pump, s, q, 0.3)
        assert heater == 0.3                     # held
        d = plant.derivatives(x, (T_RES, 0.0, 0.0, valve, t_cw, pump), t_x)
        # RF heat added by hand (P_for = 0 above): C_g dT_g/dt gains Q
        d_tg = d[0] + q / P.gun_heat_capacity_J_K
        assert d_tg == pytest.approx(de, abs=2e-5), s
        assert d[1] == pytest.approx(dt1, abs=2e-4), s
        dvf = (valve_filt_for(P, *ref.at(s + 0.01)[2:], T_RES + ref.at(s + 0.01)[0], t_x, t_cw, vk) -
               valve_filt_for(P, *ref.at(s - 0.01)[2:], T_RES + ref.at(s - 0.01)[0], t_x, t_cw, vk)) / 0.02
        assert d[2] == pytest.approx(dvf, rel=0.02, abs=1e-4), s


def _one_hour_trip(seed: int):
    return scenario_from_mapping({"format": "rfgun_ros/scenario/1", "name": f"warm{seed}", "duration_s": 3800,
                                  "control_period_s": 1.0, "seed": seed, "llrf_model": "amplitude_loop",
                                  "sensor_noise_std_K": 0.001, "rf_off": [[60.0, 3660.0]]}, where="test")


@pytest.mark.parametrize("seed", [1, 2])
def test_warm_restart_holds_every_pulse_of_the_ramp(seed):
    # after an hour of standby at T_res the interlock's ramp (10 s delay, 30 s) is held pulse by pulse:
    # it takes exactly ramp_s, no second trip, and the gun is inside +-10 mK for good within 5 s of the
    # full field (the old planner: the gun swung 35-60 mK hot, the ramp paused, the RF tripped again)
    lg, twin = run_graph_twin(_one_hour_trip(seed))
    code = lg.rf_state_code
    k3 = int(np.argmax(code == 3))
    k_on = k3 + int(np.argmax(code[k3:] == 1))
    assert k3 == 3670 and k_on - k3 == RAMP_S                     # no pause
    assert np.all(code[k3:] != 2)                                 # no second trip
    dev = lg.t_g_true - lg.t_res
    assert np.all(np.abs(dev[k3:k_on]) < capture_half_width_K(P, 1.0))
    assert np.all(np.abs(dev[k_on + 5:]) <= 0.010)


def test_warm_restart_is_the_same_with_and_without_the_hot_edge_ramp():
    # the default planner's hot-edge ramp acts only on a field ramp that starts outside the capture
    # range; after an hour of standby at T_res the warm plan engages first: the run of the planner
    # without it (edge_ramp=False) bit for bit
    sc = _one_hour_trip(1)
    on, twin = run_graph_twin(sc)
    off, _ = run_graph_twin(sc, edge_ramp=False)
    assert twin.planner.cfg.edge_paced_ramp
    assert np.any(on.rf_state_code == 3)
    assert np.array_equal(on.valve, off.valve) and np.array_equal(on.heater, off.heater)
    assert np.array_equal(on.t_g_true, off.t_g_true)


def test_cold_restart_is_not_planned_as_warm():
    # a 10 s trip: the gun is on the cold branch when the ramp starts (kelvins below T_res, outside the
    # capture range): the warm plan is not used and the run is that of the planner without it, bit for bit
    sc = scenario_from_mapping({"format": "rfgun_ros/scenario/1", "name": "cold", "duration_s": 400,
                                "control_period_s": 1.0, "seed": 5, "llrf_model": "amplitude_loop",
                                "sensor_noise_std_K": 0.001, "rf_off": [[60.0, 70.0]]}, where="test")
    on, _ = run_graph_twin(sc)
    off, _ = run_graph_twin(sc, config=dataclasses.replace(PlannerConfig(), warm_ramp=False))
    assert np.any(on.rf_state_code == 3)
    assert np.array_equal(on.valve, off.valve) and np.array_equal(on.heater, off.heater)
    assert np.array_equal(on.t_g_true, off.t_g_true)
    assert math.isfinite(float(on.t_g_true[-1]))


def test_plan_dropped_when_the_gun_leaves_the_capture_range():
    # the plan assumes every pulse held; a gun beyond the present field's capture range (eqs. (15), (18))
    # hands the tick back to the landing (heat from below), not to the plan
    from rfgun_ros.loop import Measurement
    from rfgun_ros.planning.model import Estimate
    from rfgun_ros.planning.planner import PlannerInfo, RecoveryPlanner
    from rfgun_ros.planning.restart import RampRestart
    from rfgun_ros.planning.rig import RfStatus
    pl = RecoveryPlanner(P, restart=RampRestart(0.0, RAMP_S))
    ref = RampReference(P, T_RES, RAMP_S, 4.5)
    x_op = pl.mpc.model.lin.x_op
    m = Measurement(100.0, T_RES, float(x_op[2]), float(x_op[2]), float(x_op[5]), float(x_op[2]), 40.0, T_RES,
                    0.5, 0.1, P.pump_fraction, 20000.0, T_RES)
    for dev, f, kept in ((0.0, 0.8, True), (-1.01 * capture_half_width_K(P, 0.8), 0.8, False)):
        pl._track, pl._track_checked, pl._track_s = RampTrackingLaw(P, ref), True, 20.0
        x = (T_RES + dev, float(x_op[2]), 0.5, float(x_op[4]), float(x_op[5]))
        est = Estimate(x, 40.0, P.pump_fraction, tuple([x[1]] * 40), 0.1, 0.5)
        out = pl._warm_ramp(m, RfStatus(True, f, "restarting"), est, PlannerInfo(), 20000.0)
        assert (out is not None) == kept and (pl._track is not None) == kept
        if not kept:
            assert pl.phase == "heat"
