import numpy as np
import pytest

from dahl_gym.dynamics import coriolis_matrix, gravity_torque, mass_matrix, total_energy
from dahl_gym.params import ArmParams
from dahl_gym.plant import ArmPlant


def test_mass_matrix_paper_values():
    m = mass_matrix([[0.3, 0.0]])[0]
    np.testing.assert_allclose(
        m, [[0.3353 + 0.02436, 0.01267 + 0.01218], [0.01267 + 0.01218, 0.01267]]
    )


def test_mass_matrix_symmetric_positive_definite(q_grid):
    m = mass_matrix(q_grid)
    np.testing.assert_array_equal(m, np.swapaxes(m, 1, 2))
    assert np.all(np.linalg.eigvalsh(m) > 0)


def test_mdot_minus_2c_is_skew_symmetric(q_grid):
    rng = np.random.default_rng(0)
    qdot = rng.normal(scale=3.0, size=q_grid.shape)
    eps = 1e-6
    mdot = (mass_matrix(q_grid + eps * qdot) - mass_matrix(q_grid - eps * qdot)) / (2 * eps)
    n = mdot - 2 * coriolis_matrix(q_grid, qdot)
    np.testing.assert_allclose(n, -np.swapaxes(n, 1, 2), atol=1e-8)
    # and it is not trivially zero: the test can fail
    assert np.max(np.abs(n)) > 1e-3


def test_gravity_paper_values():
    q = np.array([[0.4, -0.9]])
    g1 = 9.81 * (1.1731 * np.sin(0.4) + 0.04685 * np.sin(-0.5))
    np.testing.assert_allclose(gravity_torque(q)[0], [g1, 9.81 * 0.04685 * np.sin(-0.5)])


def test_gravity_is_gradient_of_potential(q_grid):
    from dahl_gym.dynamics import potential_energy

    eps = 1e-6
    for j in range(2):
        d = np.zeros(2)
        d[j] = eps
        grad = (potential_energy(q_grid + d) - potential_energy(q_grid - d)) / (2 * eps)
        np.testing.assert_allclose(grad, gravity_torque(q_grid)[:, j], atol=1e-7)


def test_energy_conserved_without_friction_and_torque(frictionless):
    plant = ArmPlant(frictionless, num_envs=3)
    q0 = np.array([[1.0, -0.5], [2.5, 1.0], [0.2, 3.0]])
    v0 = np.array([[0.0, 0.0], [1.0, -2.0], [-3.0, 4.0]])
    plant.reset(q=q0, qdot=v0)
    e0 = total_energy(q0, v0)
    for _ in range(1000):  # 1 s
        plant.step(np.zeros((3, 2)))
    assert np.max(np.abs(plant.q - q0)) > 0.1  # it did move
    drift = np.abs(total_energy(plant.q, plant.qdot) - e0) / np.abs(e0)
    assert np.all(drift < 1e-6), drift


def test_payload_changes_inertia_and_gravity_consistently():
    arm = ArmParams().with_payload(0.5)
    assert arm.inertia_11 == pytest.approx(0.3353 + 0.5 * 2 * 0.26**2)
    assert arm.gravity_moment_2 == pytest.approx(0.04685 + 0.5 * 0.26)
    with pytest.raises(ValueError, match="payload"):
        ArmParams().with_payload(-1.0)


def test_bad_shapes_and_nan_are_clear_errors():
    with pytest.raises(ValueError, match=r"q must have shape \(num_envs, 2\)"):
        mass_matrix(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="NaN"):
        gravity_torque([[np.nan, 0.0]])
