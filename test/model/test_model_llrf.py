"""Both LLRF models (Sec. 3.3 eq. (15), Sec. 5.1 eq. (40); NOTES.md erratum 5). P_for in W average."""
import math

import numpy as np
import pytest

from rfgun_ros.errors import ConfigError
from rfgun_ros.model import GunPlant, load_nominal
from rfgun_ros.model import cavity
from rfgun_ros.model.llrf import AmplitudeLoop, LlrfFit, make_llrf


@pytest.fixture(scope="module")
def params():
    return load_nominal()


def test_fit_has_the_analytic_first_order_step_response(params):
    """Eq. (40): y(t) = K_LLRF alpha dT (1 - exp(-t/T_LLRF)) for a held detuning dT."""
    fit = make_llrf("fit", params)
    assert isinstance(fit, LlrfFit)
    sp, p0, d_t = params.setpoint_degC, params.forward_power_W, 0.004
    dt = 1.0 / params.rf_repetition_Hz                         # one RF pulse, eq. (36)
    target = params.llrf_fit_gain_W * params.detuning_coeff_per_K * d_t
    out = np.array([fit.step(dt, sp + d_t, sp, p0) for _ in range(50)])
    t = dt * np.arange(1, 51)
    assert np.allclose(out, p0 + target * (1.0 - np.exp(-t / params.llrf_fit_time_constant_s)), rtol=0, atol=1e-9)
    # 10 pulses of 0.1 s = one step of 1 s (exact discretisation)
    one = make_llrf("fit", params)
    assert one.step(1.0, sp + d_t, sp, p0) == pytest.approx(out[9], abs=1e-9)
    # steady state is the static gain
    for _ in range(200):
        fit.step(dt, sp + d_t, sp, p0)
    assert fit.deviation_W == pytest.approx(target, rel=1e-12)


def test_amplitude_loop_holds_cavity_voltage_while_unsaturated(params):
    """P_req = P_0 (1 + tan^2 psi) keeps |V_cav| (eq. (15)) and so P_diss (eq. (7)) constant."""
    p = params
    sp, p0, alpha = p.setpoint_degC, p.forward_power_W, p.detuning_coeff_per_K
    v0 = cavity.voltage_for_power_V(p0, p.loaded_impedance_ohm)
    limit = math.sqrt(p.klystron_max_power_W / p0 - 1.0) / abs(alpha)   # |tan psi| at P_max: 38.5 mK
    assert limit == pytest.approx(1.0 / 26.0, rel=1e-12)
    for d_t in np.linspace(-0.95 * limit, 0.95 * limit, 21):
        loop = make_llrf("amplitude_loop", p)
        assert isinstance(loop, AmplitudeLoop)
        for _ in range(200):                                  # 20 s of pulses: settled (T_LLRF = 0.8 s)
            pw = loop.step(0.1, sp + d_t, sp, p0)
        assert not loop.saturated(sp + d_t, sp, p0)
        assert pw == pytest.approx(p0 * (1.0 + (alpha * d_t) ** 2), rel=1e-9)
        v = cavity.cavity_voltage_V(pw, sp + d_t, sp, alpha, p.loaded_impedance_ohm)
        assert v == pytest.approx(v0, rel=1e-9)
        assert cavity.dissipated_power_W(pw, sp + d_t, sp, alpha, p.coupling_ratio) == \
            pytest.approx(p.coupling_ratio * p0, rel=1e-9)


def test_amplitude_loop_tracks_with_its_time_constant(params):
    p = params
    sp, p0 = p.setpoint_degC, p.forward_power_W
    loop = make_llrf("amplitude_loop", p)
    d_t = 0.02
    target = loop.required_power_W(sp + d_t, sp, p0)
    out = np.array([loop.step(0.1, sp + d_t, sp, p0) for _ in range(30)])
    t = 0.1 * np.arange(1, 31)
    expect = target + (p0 - target) * np.exp(-t / p.llrf_amplitude_time_constant_s)
    assert np.allclose(out, expect, rtol=0, atol=1e-9)


def test_amplitude_loop_saturates_at_the_klystron_limit(params):
    p = params
    sp, p0, alpha = p.setpoint_degC, p.forward_power_W, p.detuning_coeff_per_K
    for d_t in (-0.06, 0.05, 0.1):
        loop = make_llrf("amplitude_loop", p)
        for _ in range(300):
            pw = loop.step(0.1, sp + d_t, sp, p0)
        assert loop.saturated(sp + d_t, sp, p0)
        assert pw == pytest.approx(p.klystron_max_power_W, rel=1e-9)
        p_diss = cavity.dissipated_power_W(pw, sp + d_t, sp, alpha, p.coupling_ratio)
        assert p_diss == pytest.approx(p.coupling_ratio * p.klystron_max_power_W / (1 + (alpha * d_t) ** 2))
        assert p_diss < p.coupling_ratio * p0                   # voltage (and heat) drop once saturated


def test_plant_with_held_detuning_keeps_dissipated_power(params):
    """GunPlant.derivatives(t_detune=...): P_diss = (R_L/R_sh) min(P_for/(1+tan^2 psi_k), P_max/(1+tan^2 psi))."""
    p = params
    plant = GunPlant(p)
    sp, p0, alpha = p.setpoint_degC, p.forward_power_W, p.detuning_coeff_per_K
    c_g = p.gun_heat_capacity_J_K
    x = [sp, sp - 4.0, 0.4, 57.0, 57.0]
    for d_t in (-0.03, -0.01, 0.0, 0.02, 0.035):
        t_g = sp + d_t
        x[0] = t_g
        p_req = p0 * (1 + (alpha * d_t) ** 2)
        u = (sp, p_req, 0.1, 0.4, 40.0, 0.7)
        d = plant.derivatives(x, u, 57.0, t_detune=t_g)
        # eq. (6) with P_diss = (R_L/R_sh) P_0, independent of the detuning
        expect = (p.coupling_ratio * p0 + p.k_pipe_gun_W_K * (x[1] - t_g)
                  - p.k_gun_env_W_K * (t_g - p.env_temperature_degC)) / c_g
        assert d[0] == pytest.approx(expect, rel=1e-12)
    # beyond the limit the klystron caps it (power asked above P_max)
    t_g = sp + 0.06
    x[0] = t_g
    u = (sp, p0 * (1 + (alpha * 0.06) ** 2), 0.1, 0.4, 40.0, 0.7)
    d = plant.derivatives(x, u, 57.0, t_detune=t_g)
    p_diss = p.coupling_ratio * p.klystron_max_power_W / (1 + (alpha * 0.06) ** 2)
    expect = (p_diss + p.k_pipe_gun_W_K * (x[1] - t_g) - p.k_gun_env_W_K * (t_g - p.env_temperature_degC)) / c_g
    assert d[0] == pytest.approx(expect, rel=1e-12)


def test_unknown_llrf_model_is_refused(params):
    with pytest.raises(ConfigError, match="bogus"):
        make_llrf("bogus", params)
