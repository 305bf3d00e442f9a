"""The fitting machinery against closed forms: covariance, bounds/KKT, interval coverage, alpha regression."""
import numpy as np
import pytest

from rfgun_ros.estimation import componentwise as C
from rfgun_ros.estimation.dataset import Dataset
from rfgun_ros.estimation.fit import Z95, covariance, fit_output_error
from rfgun_ros.model.parameters import load_nominal

NOM = load_nominal()


def test_covariance_is_linear_regression_formula():
    rng = np.random.default_rng(1)
    jac = rng.standard_normal((200, 3))
    r = rng.standard_normal(200)
    cov, s2 = covariance(jac, r)
    assert s2 == pytest.approx(r @ r / 197)
    assert np.allclose(cov, s2 * np.linalg.inv(jac.T @ jac), rtol=1e-10, atol=0)


def _toy(seed, noise):
    """y(t) = A exp(-t / tau) with A = tank volume * 1e3, tau = heater volume * 1e4 (pure toy model)."""
    t = np.arange(0.0, 200.0)
    a_true, tau_true = 0.24, 0.0042
    y = 1e3 * a_true * np.exp(-t / (1e4 * tau_true))
    y = y + noise * np.random.default_rng(seed).standard_normal(t.size)

    def residuals(pp):
        sim = 1e3 * pp["tank_volume_m3"][:, None] * np.exp(-t[None, :] / (1e4 * pp["heater_volume_m3"][:, None]))
        return (sim - y[None, :]) / max(noise, 1e-3)
    return residuals, np.array([a_true, tau_true])


def test_toy_fit_exact_without_noise_and_gradient_zero():
    res_fn, truth = _toy(0, 0.0)
    res = fit_output_error("toy", NOM, ["tank_volume_m3", "heater_volume_m3"], res_fn)
    assert np.allclose(res.value, truth, rtol=1e-7)
    assert res.at_bound == []


def test_toy_interval_coverage_near_95_percent():
    """Over 60 noise realisations the 95 % intervals hold the truth 95 % of the time (binomial: 85-100 %)."""
    hits = []
    for seed in range(60):
        res_fn, truth = _toy(seed, 2.0)
        res = fit_output_error("toy", NOM, ["tank_volume_m3", "heater_volume_m3"], res_fn)
        hits.append((res.ci95_low <= truth) & (truth <= res.ci95_high))
        assert res.s2 == pytest.approx(1.0, abs=0.35)        # sigma was right: s^2 ~ chi2/dof
    rate = float(np.mean(hits))
    print(f"toy coverage {rate:.3f}")
    assert 0.85 <= rate <= 1.0


def test_bounds_are_respected():
    res_fn, _ = _toy(0, 0.0)
    res = fit_output_error("toy", NOM, ["tank_volume_m3", "heater_volume_m3"], res_fn, bound_factor=1.05)
    start = np.array([NOM.tank_volume_m3, NOM.heater_volume_m3])
    assert np.all(res.value <= start * 1.05 * (1 + 1e-12)) and np.all(res.value >= start / 1.05 * (1 - 1e-12))
    assert "tank_volume_m3" in res.at_bound          # truth 0.24 is beyond 0.2 * 1.05


def _detuning_set(alpha, sigma, seed, n=4000):
    rng = np.random.default_rng(seed)
    dt = 0.004 * np.sin(np.arange(n) / 300.0) + 0.002         # true T_g - T_g,SP, K
    p_cav = np.full(n, 30000.0)
    sig = {k: np.zeros(n) for k in ("t_1", "t_2", "t_3", "t_4", "t_cw", "valve", "heater", "pump")}
    sig.update(setpoint=np.full(n, 61.35), t_g=61.35 + dt + sigma * rng.standard_normal(n),
               cavity_power=p_cav, forward_power=p_cav * (1 + (alpha * dt) ** 2))          # eqs. (15), (19)
    return Dataset(np.arange(n, dtype=float), sig, {"t_g": sigma ** 2})


def test_detuning_regression_exact_and_covering():
    r = C.fit_detuning([_detuning_set(-28.6, 0.0, 0)], NOM)
    assert r.value[0] == pytest.approx(-28.6, rel=1e-12)
    hits = 0
    for seed in range(20):
        r = C.fit_detuning([_detuning_set(-28.6, 0.001, seed)], NOM)
        hits += r.ci95_low[0] <= -28.6 <= r.ci95_high[0]
        assert r.sd_log[0] * Z95 < 0.05
    assert hits >= 16


def test_detuning_regression_skips_rf_off_samples():
    # an RF trip in the data: no forward and no cavity power (0/0) and a gun far off the set point;
    # those samples carry no power ratio and must not enter the regression (exact alpha without noise)
    d = _detuning_set(-28.6, 0.0, 0)
    off = slice(1000, 1400)
    d["cavity_power"][off] = 0.0
    d["forward_power"][off] = 0.0
    d["t_g"][off] = 58.0
    r = C.fit_detuning([d], NOM)
    assert r.value[0] == pytest.approx(-28.6, rel=1e-12)
    assert r.n_residuals == 4000 - 400
