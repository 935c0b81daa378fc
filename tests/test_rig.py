"""The Rig: paper = plant bit for bit, sensing, actuation, drift, per-row resets."""

import numpy as np
import pytest

from dahl_gym.params import PlantParams
from dahl_gym.plant import ArmPlant
from dahl_gym.rig import Rig
from dahl_gym.runner import run_trial
from dahl_gym.scenarios import LAB, PAPER, Scenario
from dahl_gym.trajectory import desired_acceleration, desired_velocity

N_ENVS = 3


def _torques(steps, n=N_ENVS, seed=0, scale=(6.0, 2.0), offset=(0.0, 0.0)):
    """Random torques (steps, n, 2) Nm; an offset makes the arm travel."""
    return np.asarray(offset) + np.random.default_rng(seed).normal(scale=scale, size=(steps, n, 2))


# --- every effect off = the paper's plant -------------------------------------------
@pytest.mark.parametrize(
    "scenario",
    ["paper", PAPER, Scenario(), PlantParams()],
    ids=["name", "PAPER", "Scenario()", "PlantParams"],
)
def test_all_effects_off_is_the_paper_plant_bit_for_bit(scenario):
    rig = Rig(scenario, num_envs=N_ENVS)
    plant = ArmPlant(PlantParams(), num_envs=N_ENVS)
    q0 = np.array([[0.1, -0.2], [0.0, 0.0], [-0.3, 0.4]])
    rig.reset(q0=q0)
    plant.reset(q=q0)
    for torque in _torques(300):
        applied = rig.apply(torque)
        plant.step(torque)
        np.testing.assert_array_equal(applied, torque)
        meas = rig.measure()
        q_meas, qdot_meas = meas.q, meas.qdot
        np.testing.assert_array_equal(q_meas, plant.q)
        np.testing.assert_array_equal(qdot_meas, plant.qdot)
    np.testing.assert_array_equal(rig.plant.z, plant.z)


def test_paper_trial_equals_the_plain_plant_loop_bit_for_bit():
    from baselines import make_controller

    trial = run_trial(make_controller("id-dahl"), "paper", duration=1.0)
    ctrl, plant = make_controller("id-dahl"), ArmPlant()
    ctrl.reset(1)
    for k in range(1000):
        t = k * 1e-3
        np.testing.assert_array_equal(trial.qdot[k], plant.qdot)
        torque = ctrl.step(
            desired_velocity(t)[None], desired_acceleration(t)[None], plant.q, plant.qdot
        )
        np.testing.assert_array_equal(trial.torque[k], torque)
        plant.step(torque)


# --- sensing ----------------------------------------------------------------------
def _rig(num_envs=1, **values):
    return Rig(Scenario().with_values(values), num_envs=num_envs, rng=0)


def test_encoder_quantises_position_and_difference_velocity_is_multiple_of_resolution_over_h():
    counts = np.array([4096, 10000])
    rig = _rig(
        N_ENVS, **{"sensing.encoder_counts": tuple(counts), "sensing.velocity": "difference"}
    )
    resolution = 2 * np.pi / counts
    for torque in _torques(200, scale=(8.0, 3.0), offset=(4.0, 1.5)):
        rig.apply(torque)
        meas = rig.measure()
        q_meas, qdot_meas = meas.q, meas.qdot
        counts_q = q_meas / resolution
        np.testing.assert_allclose(counts_q, np.round(counts_q), atol=1e-6)
        assert np.all(np.abs(q_meas - rig.plant.q) <= resolution / 2 + 1e-12)
        steps = qdot_meas / (resolution / rig.dt)
        np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)
    assert np.all(np.abs(rig.plant.q) > 20 * resolution)  # the arm really moved


def test_ideal_velocity_with_encoder_passes_the_true_velocity():
    rig = _rig(**{"sensing.encoder_counts": (4096, 4096)})
    for torque in _torques(50, n=1):
        rig.apply(torque)
    np.testing.assert_array_equal(rig.measure().qdot, rig.plant.qdot)


def test_velocity_low_pass_is_the_documented_first_order_filter():
    tau = 0.005
    raw = _rig(**{"sensing.velocity": "difference"})
    filtered = _rig(
        **{"sensing.velocity": "difference", "sensing.velocity_filter_time_constant": tau}
    )
    alpha = 1 - np.exp(-1e-3 / tau)
    expected = np.zeros((1, 2))
    for torque in np.full((100, 1, 2), [3.0, 1.5]):
        raw.apply(torque)
        filtered.apply(torque)
        expected = expected + alpha * (raw.measure().qdot - expected)
        np.testing.assert_allclose(filtered.measure().qdot, expected, rtol=1e-12, atol=1e-15)
    assert np.all(filtered.measure().qdot < raw.measure().qdot)  # lags an accelerating joint


def test_noise_is_seeded_reproducible_and_has_the_given_size():
    values = {"sensing.position_noise": (1e-3, 2e-3), "sensing.velocity_noise": (0.05, 0.1)}
    runs = []
    for seed in (7, 7, 8):
        rig = Rig(Scenario().with_values(values), num_envs=200)
        rig.reset(seed=np.random.default_rng(seed))
        meas = rig.measure()
        q_meas, qdot_meas = meas.q, meas.qdot
        runs.append((q_meas - rig.plant.q, qdot_meas - rig.plant.qdot))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    assert not np.array_equal(runs[0][0], runs[2][0])
    np.testing.assert_allclose(runs[0][0].std(axis=0), [1e-3, 2e-3], rtol=0.2)
    np.testing.assert_allclose(runs[0][1].std(axis=0), [0.05, 0.1], rtol=0.2)


def test_reset_rows_restart_the_velocity_difference():
    rig = _rig(2, **{"sensing.encoder_counts": (65536, 65536), "sensing.velocity": "difference"})
    for torque in _torques(100, n=2, offset=(4.0, 1.5)):
        rig.apply(torque)
    moving = rig.measure().qdot.copy()
    assert np.all(moving[1] != 0)
    rig.reset(mask=np.array([True, False]), q0=[0.3, -0.2])
    meas = rig.measure()
    q_meas, qdot_meas = meas.q, meas.qdot
    np.testing.assert_array_equal(qdot_meas[0], 0.0)  # at rest, difference restarted
    np.testing.assert_array_equal(qdot_meas[1], moving[1])  # untouched row
    np.testing.assert_allclose(q_meas[0], [0.3, -0.2], atol=2 * np.pi / 65536)
    assert rig.time[0] == 0 and rig.time[1] > 0


# --- actuation --------------------------------------------------------------------
def test_saturation_bounds_the_applied_torque():
    rig = _rig(N_ENVS, **{"actuation.torque_limit": (15.0, 4.0)})
    for command in _torques(100, scale=(30.0, 10.0)):
        applied = rig.apply(command)
        assert np.all(np.abs(applied) <= [15.0, 4.0])
        np.testing.assert_array_equal(applied, np.clip(command, [-15.0, -4.0], [15.0, 4.0]))


def test_dac_quantises_the_applied_torque():
    rig = _rig(**{"actuation.torque_limit": (15.0, 4.0), "actuation.dac_bits": 8})
    lsb = 2 * np.array([15.0, 4.0]) / 2**8
    for command in _torques(50, n=1):
        applied = rig.apply(command)
        np.testing.assert_allclose(applied / lsb, np.round(applied / lsb), atol=1e-9)
        assert np.all(np.abs(applied - np.clip(command, [-15, -4], [15, 4])) <= lsb / 2 + 1e-12)


def test_one_sample_delay_applies_the_previous_command():
    rig = _rig(**{"actuation.delay": 1})
    commands = _torques(20, n=1)
    applied = [rig.apply(c) for c in commands]
    np.testing.assert_array_equal(applied[0], 0.0)
    for k in range(1, 20):
        np.testing.assert_array_equal(applied[k], commands[k - 1])
    rig.reset()
    np.testing.assert_array_equal(rig.apply(commands[0]), 0.0)  # the delay line restarts


def test_apply_rejects_bad_torque():
    rig = Rig(num_envs=2)
    with pytest.raises(ValueError, match="shape"):
        rig.apply(np.zeros((1, 2)))
    with pytest.raises(ValueError, match="NaN"):
        rig.apply(np.full((2, 2), np.nan))
    with pytest.raises(ValueError, match="mask"):
        rig.reset(mask=np.ones(3, bool))


# --- drift, truth parameters, batches ---------------------------------------------------
def test_friction_drift_follows_the_warm_up_law_and_lets_the_arm_speed_up():
    drift = {
        "friction.drift_coulomb": (-0.3, -0.3),
        "friction.drift_viscous": (-0.2, -0.2),
        "friction.drift_time_constant": 0.5,
    }
    scenario = Scenario().with_values(drift)
    rig, still = Rig(scenario), Rig("paper")
    torque = np.array([[0.0, 1.5]])
    for _ in range(1000):
        rig.apply(torque)
        still.apply(torque)
    now = rig.truth_params(0)
    expected = scenario.truth_params(time=1.0)
    np.testing.assert_allclose(now.friction.coulomb, expected.friction.coulomb, rtol=1e-12)
    np.testing.assert_allclose(now.friction.viscous, expected.friction.viscous, rtol=1e-12)
    factor = 1 - 0.3 * (1 - np.exp(-1.0 / 0.5))
    np.testing.assert_allclose(
        now.friction.coulomb, np.array(PlantParams().friction.coulomb) * factor, rtol=1e-12
    )
    assert rig.plant.qdot[0, 1] > still.plant.qdot[0, 1]  # less friction, same torque: faster
    rig.reset()
    np.testing.assert_allclose(
        rig.truth_params(0).friction.coulomb, PlantParams().friction.coulomb, rtol=1e-15
    )


def test_truth_params_of_a_fixed_scenario_match_its_packed_rig():
    rig = Rig(LAB, num_envs=2)
    from dahl_gym.plant import pack_params

    for env in range(2):
        np.testing.assert_array_equal(
            pack_params(rig.truth_params(env))[1], pack_params(LAB.truth_params())[1]
        )
        np.testing.assert_array_equal(
            pack_params(rig.truth_params(env))[0], pack_params(LAB.truth_params())[0]
        )


def test_batch_rows_equal_single_rigs_in_lab():
    batch, single = Rig("lab", num_envs=N_ENVS), Rig("lab", num_envs=1)
    for torque in _torques(200):
        batch.apply(torque)
        single.apply(torque[:1])
    np.testing.assert_array_equal(batch.measure().qdot[0], single.measure().qdot[0])
    np.testing.assert_array_equal(batch.plant.q[0], single.plant.q[0])


def test_randomized_rows_get_their_own_parameters_and_masked_reset_redraws_only_those():
    rig = Rig("randomized", num_envs=4, rng=3)
    before = {k: v.copy() for k, v in rig.values.items()}
    assert len({tuple(r) for r in rig.values["friction.static_ratio"]}) == 4
    arms = np.array([rig.truth_params(i).arm.inertia_11 for i in range(4)])
    assert len(set(arms)) == 4
    mask = np.array([False, True, False, True])
    rig.reset(mask=mask)
    for key in ("friction.static_ratio", "mismatch.payload", "sensing.encoder_counts"):
        np.testing.assert_array_equal(rig.values[key][~mask], before[key][~mask])
        assert not np.array_equal(rig.values[key][mask], before[key][mask])


def test_a_row_reset_with_its_own_generator_equals_a_single_rig():
    """Per-row generators: draws and sensor noise of a row do not depend on the batch."""
    noisy = Scenario().with_values(
        {"sensing.position_noise": (1e-4, 1e-4), "sensing.velocity_noise": (0.01, 0.01)}
    )
    for scenario in ("randomized", noisy):
        batch, single = Rig(scenario, num_envs=3), Rig(scenario, num_envs=1)
        batch.reset(seed=[np.random.default_rng(s) for s in (5, 6, 7)])
        single.reset(seed=[np.random.default_rng(6)])
        torques = _torques(100)
        for k, torque in enumerate(torques):
            if k == 50:  # another row's episode ends: row 1 must not notice
                batch.reset(mask=np.array([True, False, False]), seed=[np.random.default_rng(9)])
            batch.apply(torque)
            single.apply(torque[1:2])
            np.testing.assert_array_equal(batch.measure().q[1], single.measure().q[0])
            np.testing.assert_array_equal(batch.measure().qdot[1], single.measure().qdot[0])
        np.testing.assert_array_equal(batch.plant.qdot[1], single.plant.qdot[0])
    with pytest.raises(ValueError, match="2 seeds for 3 reset rows"):
        batch.reset(seed=[1, 2])
