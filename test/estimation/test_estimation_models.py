"""The batched identification models against the reference Simulator and closed forms."""
import numpy as np
import pytest

from rfgun_ros.estimation import models as M
from rfgun_ros.model.parameters import load_nominal
from rfgun_ros.model.plant import GunPlant
from rfgun_ros.model.simulate import Simulator
from rfgun_ros.model.trim import trim


def _reference(plant, op, u, tick):
    sim = Simulator(plant, op.state)
    ys = []
    for k in range(u.shape[0]):
        ys.append(sim.outputs(u[k]))
        sim.step(u[k], 1.0, detune_degC=sim.x[0] if tick else None)
    return np.array(ys).T


# the valve step closes the valve (hot side, self-regulating): opening it with P_for held runs
# the gun away on the cold side (eq. (19)), where the Simulator splits stiff steps and the
# batched model (not made for that regime) differs during the collapse
@pytest.mark.parametrize("col,amp,tick", [(3, -0.002, True), (2, 0.2, False), (4, 0.1, True), (1, 300.0, False)])
def test_overall_replicates_simulator(col, amp, tick):
    p = load_nominal()
    plant = GunPlant(p)
    op = trim(plant)
    u = np.tile(op.inputs, (300, 1))
    u[50:, col] += amp
    ref = _reference(plant, op, u, tick)
    pp = M.batch_params(p, ["tank_volume_m3"], np.array([[p.tank_volume_m3], [1.1 * p.tank_volume_m3]]))
    out = M.simulate_overall(pp, u, 1.0, y0=op.outputs, detune_per_tick=tick)
    assert np.max(np.abs(out[0] - ref)) < 1e-9
    assert np.max(np.abs(out[1] - ref)) > 1e-5      # the perturbed column really differs


def test_steady_state_is_fixed_point_of_all_models():
    p = load_nominal()
    op = trim(GunPlant(p))
    u = np.tile(op.inputs, (200, 1))
    pp = M.batch_params(p, [], np.zeros((1, 0)))
    y = np.array(op.outputs)
    gun = M.simulate_gun(pp, u, np.full(200, y[4]), 1.0, y0=op.outputs)
    circ = M.simulate_circuit(pp, u, np.full(200, y[1]), 1.0, y0=op.outputs)
    assert np.max(np.abs(gun[0] - y[:2, None])) < 1e-9
    assert np.max(np.abs(circ[0] - y[2:, None])) < 1e-9


def test_circuit_valve_lag_and_delay_closed_form():
    """valve_filt follows 1 - exp(-t/T_v) (eq. 29); T_2 is T_1 shifted by T_d21 (eq. 20)."""
    p = load_nominal()
    inv_tv = np.array([1.0 / p.valve_time_constant_s])
    valve = np.r_[np.zeros(5), np.ones(20)]
    vf = M.valve_filtered(valve, 0.0, inv_tv, 1.0)[0]
    t = np.arange(25) - 5.0
    expected = np.where(t > 0, 1.0 - np.exp(-t / p.valve_time_constant_s), 0.0)
    assert np.max(np.abs(vf - expected)) < 1e-12
    op = trim(GunPlant(p))
    u = np.tile(op.inputs, (100, 1))
    t1 = 57.0 + 0.01 * np.arange(100)
    circ = M.simulate_circuit(M.batch_params(p, [], np.zeros((1, 0))), u, t1, 1.0, y0=op.outputs)
    k = np.arange(20, 100)
    assert np.max(np.abs(circ[0, 0, k] - (57.0 + 0.01 * (k - p.delay_21_s)))) < 1e-12
