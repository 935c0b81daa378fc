import numpy as np
import pytest

from dahl_gym.friction import bristle_step, dahl_friction_torque, static_friction_torque
from dahl_gym.params import DahlParams, PlantParams
from dahl_gym.plant import ArmPlant

F = DahlParams()
Z_MAX = np.array(F.coulomb) / np.array(F.sigma0)


def test_exact_step_matches_fine_explicit_integration():
    z, v = np.array([[1e-4, -3e-4]]), np.array([[0.7, -0.05]])
    exact = bristle_step(z, v, 1e-3)
    fine = z.copy()
    for _ in range(100_000):
        fine = fine + 1e-8 * (v - np.array(F.sigma0) / np.array(F.coulomb) * np.abs(v) * fine)
    np.testing.assert_allclose(exact, fine, rtol=1e-4)


@pytest.mark.parametrize("dt", [1e-6, 1e-3, 1.0, 1e3])
def test_bristle_stays_inside_bound_at_any_step(dt):
    rng = np.random.default_rng(1)
    z = rng.uniform(-1, 1, size=(500, 2)) * Z_MAX
    for _ in range(20):
        v = rng.normal(scale=5.0, size=z.shape)
        z = bristle_step(z, v, dt)
        assert np.all(np.abs(z) <= Z_MAX * (1 + 1e-12))


def test_plant_bristle_stays_inside_bound_under_random_torque():
    plant = ArmPlant(num_envs=64)
    rng = np.random.default_rng(2)
    plant.reset(z=rng.uniform(-1, 1, size=(64, 2)) * Z_MAX)
    for _ in range(300):
        plant.step(rng.normal(scale=[8.0, 3.0], size=(64, 2)))
        assert np.all(np.abs(plant.z) <= Z_MAX * (1 + 1e-9))


@pytest.mark.parametrize("v", [-2.0, -0.3, 0.3, 2.0])
def test_constant_velocity_friction_settles_at_coulomb_plus_viscous(v):
    qdot = np.full((1, 2), v)
    z = np.zeros((1, 2))
    for _ in range(100):
        z = bristle_step(z, qdot, 1e-3)
    np.testing.assert_allclose(
        dahl_friction_torque(z, qdot), static_friction_torque(qdot), rtol=1e-9
    )


def test_presliding_is_a_spring_of_stiffness_sigma0(bench_arm):
    """A torque ramped slowly to 1 % of fc deflects the joint by tau / sigma0."""
    plant = ArmPlant(PlantParams(arm=bench_arm, friction=F))
    tau = 0.01 * np.array(F.coulomb)
    ramp = np.linspace(0.0, 1.0, 2000)[:, None] * tau  # 2 s, far slower than the ~470 rad/s spring
    plant.rollout(ramp)
    stiffness = tau / plant.q[0]
    np.testing.assert_allclose(stiffness, F.sigma0, rtol=0.02)
    assert np.all(np.abs(plant.qdot) < 1e-4)


def test_presliding_oscillation_frequency():
    """Released from a small deflection, a bench joint rings at sqrt(sigma0 / J)."""
    from dahl_gym.params import ArmParams

    arm = ArmParams(coupling=0.0, gravity=0.0)
    plant = ArmPlant(PlantParams(arm=arm, friction=DahlParams(viscous=(0.0, 0.0))), substeps=16)
    _, qdot, _ = plant.rollout(np.tile([0.0, 0.005], (200, 1)))
    v = qdot[:, 0, 1]
    crossings = np.nonzero(np.diff(np.sign(v)) != 0)[0]
    period = 2 * np.mean(np.diff(crossings)) * 1e-3
    expected = 2 * np.pi / np.sqrt(F.sigma0[1] / arm.inertia_22)
    assert period == pytest.approx(expected, rel=0.05)


# --- sub-stepping in the Stribeck band (docs/physics.md, "Integration") ---------------
LUGRE_WITHOUT_STRIBECK = PlantParams(
    bristle_damping=(2.0, 0.5),
    position_amplitude=(0.1, 0.15),
    ripple_amplitude=(0.2, 0.04),
    ripple_periods=(32, 32),
)


@pytest.mark.parametrize(
    "params", [PlantParams(), LUGRE_WITHOUT_STRIBECK], ids=["paper", "lugre-without-stribeck"]
)
def test_stribeck_refinement_leaves_plants_without_stribeck_bit_for_bit(params):
    torques = np.random.default_rng(6).normal(scale=(3.0, 1.0), size=(300, 16, 2))
    refined = ArmPlant(params, num_envs=16).rollout(torques)
    plain = ArmPlant(params, num_envs=16, stribeck_refine=1).rollout(torques)
    for a, b in zip(refined, plain):
        np.testing.assert_array_equal(a, b)


def test_stribeck_refinement_brings_a_stribeck_plant_closer_to_converged():
    """rig-a's truth (fs/fc 1.6 / 1.5 at vs 0.1 / 0.06 rad/s), random torque: the default's
    RMS velocity error against 64 sub-steps is about 13x smaller than one sub-step
    everywhere (0.03 % against 0.39 %)."""
    from dahl_gym.scenarios import SCENARIO_DATA, get_scenario

    params = get_scenario(SCENARIO_DATA / "rig-a.yaml").truth_params()
    torques = np.random.default_rng(3).normal(scale=(3.0, 1.0), size=(500, 8, 2))
    reference = ArmPlant(params, num_envs=8, substeps=64).rollout(torques)[1]

    def error(plant):
        return np.sqrt(
            np.mean((plant.rollout(torques)[1] - reference) ** 2) / np.mean(reference**2)
        )

    default, everywhere = (
        error(ArmPlant(params, num_envs=8)),
        error(ArmPlant(params, num_envs=8, stribeck_refine=1)),
    )
    assert default < 0.001 < everywhere
    with pytest.raises(ValueError, match="stribeck_refine"):
        ArmPlant(stribeck_refine=0)
