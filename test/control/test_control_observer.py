"""Disturbance model + steady-state Kalman filter (rfgun_ros.control.observer)."""
import numpy as np
import pytest

from rfgun_ros.control.config import load_mpc_config
from rfgun_ros.control.discretize import discretize
from rfgun_ros.control.linearize import linearize
from rfgun_ros.control.observer import KalmanFilter, augment, offset_free_rank
from rfgun_ros.errors import ConfigError
from rfgun_ros.model.parameters import load_nominal

DIST = ("T_cw", "Q_gun", "Q_heater", "bias_T_1", "bias_T_2")


@pytest.fixture(scope="module")
def model():
    return discretize(linearize(load_nominal(), llrf="fit"), 1.0, delays=True)


def _kf(model, names=DIST):
    aug = augment(model, names)
    q = np.full(aug.n, 1e-10)
    q[model.n:] = [1e-4, 100.0, 25.0, 1e-10, 1e-10][: len(names)]
    return aug, KalmanFilter(aug, q, np.full(5, 1e-6))


def test_control_shipped_disturbance_model_is_offset_free(model):
    for v in ("offset_free", "offset_free_ff"):
        names = load_mpc_config(variant=v).disturbances
        assert len(names) == 5                       # n_d = n_y
        rank, full = offset_free_rank(model, names)
        assert rank == full
    # two output biases on the same physical quantity cannot be told apart from T_1 only
    rank, full = offset_free_rank(model, ("T_cw", "Q_gun", "bias_T_1", "bias_T_2", "bias_T_3"))
    assert rank == full
    with pytest.raises(ConfigError, match="bias_T_9"):
        augment(model, ("bias_T_9",))


def test_control_riccati_solution_satisfies_the_dare(model):
    aug, kf = _kf(model)
    a, c, p = aug.A, aug.C, kf.P_prior
    q = np.diag(np.r_[np.full(model.n, 1e-10), [1e-4, 100.0, 25.0, 1e-10, 1e-10]])
    r = np.eye(5) * 1e-6
    rhs = a @ p @ a.T - a @ p @ c.T @ np.linalg.solve(c @ p @ c.T + r, c @ p @ a.T) + q
    assert np.max(np.abs(rhs - p)) < 1e-8 * np.max(np.abs(p))
    assert kf.spectral_radius < 1.0


def test_control_kalman_recovers_constant_disturbance(model):
    """Noise-free data of the augmented model with a cold-water offset of 0.2 K and 300 W into
    the gun: the estimate converges to the true disturbances and to zero innovation."""
    aug, kf = _kf(model)
    d_true = np.array([0.2, 300.0, 0.0, 0.0, 0.0])
    x = np.zeros(aug.n)
    x[model.n:] = d_true
    w = np.zeros(3)
    for _ in range(3000):
        y = aug.C @ x
        kf.correct(y, w)
        kf.predict(0.0, w)
        x = aug.A @ x
    est = kf.x_post[model.n:]
    assert est[0] == pytest.approx(0.2, abs=1e-4)
    assert est[1] == pytest.approx(300.0, abs=0.5)
    assert np.max(np.abs(aug.C @ x - aug.C @ kf.x_prior)) < 1e-6
