"""The residual component (dahl_gym.residual): one object behind the env, the deployed
controller and +dob, so they agree by construction; these tests guard it."""

import gymnasium as gym
import numpy as np
import pytest

import dahl_gym  # noqa: F401  (registers the envs)
from baselines import make_controller
from dahl_gym.defaults import ACTION_PERIOD, RESIDUAL_SCALE, TORQUE_LIMIT
from dahl_gym.residual import ResidualControl
from dahl_gym.runner import run_trial


@pytest.mark.parametrize("scenario", ["lab", "randomized"])
def test_dob_equals_the_residual_env_fed_minus_d_hat(scenario):
    env = gym.make("DahlArmResidual-v0", scenario=scenario, baseline="pd-dahl", residual_scale=RESIDUAL_SCALE,
                   observe_disturbance=True, duration=2.0).unwrapped  # fmt: skip
    env.reset(seed=3)
    core = env.core
    commanded, done = [], False
    while not done:
        action = -core.disturbance[0] / core.config.action_scale  # what +dob's "policy" returns
        _, _, terminated, truncated, info = env.step(action)
        commanded.append(core.torque[0].copy())
        done = terminated or truncated
    trial = run_trial(make_controller("pd-dahl+dob"), scenario, duration=2.0, seed=np.random.default_rng(int(core.episode_seeds[0])))
    assert info["l2t"] == trial.l2t()[0]
    np.testing.assert_array_equal(np.array(commanded), trial.commanded_torque[ACTION_PERIOD - 1 :: ACTION_PERIOD, 0])
    assert np.abs(trial.commanded_torque - run_trial(make_controller("pd-dahl"), scenario, duration=2.0,
                  seed=np.random.default_rng(int(core.episode_seeds[0]))).commanded_torque).max() > 0.05  # fmt: skip


def test_dob_bound_is_the_shared_default():
    dob = make_controller("pd-dahl+dob")
    np.testing.assert_array_equal(dob.bound, RESIDUAL_SCALE * np.asarray(TORQUE_LIMIT))
    assert dob.action_period == ACTION_PERIOD


def test_component_holds_clipped_scaled_gated_actions_and_counts():
    control = ResidualControl(make_controller("pd-dahl"), action_scale=(3.0, 0.8), action_period=4, num_envs=2)
    z = np.zeros((2, 2))
    out = np.empty((2, 2))
    for k in range(9):
        control.update(z + 0.1, z, z, z)
        assert control.due().tolist() == [k % 4 == 0] * 2
        if control.due().any():
            control.hold(np.array([[2.0, -0.5], [np.float64(k), 0.0]]))
        control.command(out)
        np.testing.assert_array_equal(out, control.base + control.held)
        np.testing.assert_array_equal(control.previous, out)
    np.testing.assert_array_equal(control.held, [[3.0, -0.4], [3.0, 0.0]])  # clipped to [-1, 1], times the bound
    assert control.count.tolist() == [9, 9]
    with pytest.raises(ValueError, match="NaN or inf"):
        control.hold(np.array([[np.nan, 0.0], [0.0, 0.0]]))
    control.reset(mask=np.array([True, False]))
    assert control.count.tolist() == [0, 9] and np.all(control.held[0] == 0) and control.held[1, 0] == 3.0


def test_gate_shut_on_a_plant_the_model_explains():
    control = ResidualControl(make_controller("pd-dahl"), action_scale=(3.0, 0.8), gate=0.05)
    z = np.zeros((1, 2))
    control.update(z, z, z, z)
    control.hold(np.ones((1, 2)))  # the envelope is zero: the gate is shut
    np.testing.assert_array_equal(control.held, [[0.0, 0.0]])


@pytest.mark.parametrize("compensate", [False, True])
def test_gate_threshold_pinned_shut_just_below_open_just_above(compensate):
    """The gate opens at envelope = threshold x bound (either joint) and is fully open at
    twice that (dahl_gym.disturbance.mismatch_gate); pinned on both hold paths, so a
    threshold scaled on one of them cannot pass."""
    scale, threshold = np.array([3.0, 0.8]), 0.05
    ratios = np.array([0.99, 1.01, 1.5, 2.5])  # envelope / (threshold x bound) on the larger joint
    control = ResidualControl(make_controller("pd-dahl"), action_scale=scale, gate=threshold,
                              compensate=compensate, num_envs=4)  # fmt: skip
    z = np.zeros((4, 2))
    control.update(z, z, z, z)
    control.observer.estimate[:] = 0.0  # no compensation: the gated part alone
    envelope = np.zeros((4, 2))
    envelope[:2, 0] = ratios[:2] * threshold * scale[0]  # joint 1 decides rows 0-1, joint 2 rows 2-3
    envelope[2:, 1] = ratios[2:] * threshold * scale[1]
    envelope[2:, 0] = 0.5 * threshold * scale[0]
    control.observer.envelope[:] = envelope
    control.hold(np.full((4, 2), 0.5))
    gate = np.array([0.0, 0.01, 0.5, 1.0])
    np.testing.assert_allclose(control.held, 0.5 * gate[:, None] * scale[None, :], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("scenario", ["lab", "randomized"])
def test_compensated_residual_at_zero_is_dob_and_a_policy_corrects_on_top(scenario):
    """compensate_disturbance: action 0 is pd-dahl+dob bit for bit (with the gate on, which
    acts on the policy's part only); a constant action shifts the held torque by action x bound
    wherever the sum stays inside the bound."""
    def episode(action):
        env = gym.make("DahlArmResidual-v0", scenario=scenario, baseline="pd-dahl", residual_scale=RESIDUAL_SCALE,
                       observe_disturbance=True, compensate_disturbance=True, residual_gate=0.05, duration=2.0).unwrapped  # fmt: skip
        env.reset(seed=3)
        core, held, done = env.core, [], False
        while not done:
            _, _, terminated, truncated, info = env.step(np.asarray(action, dtype=np.float64))
            held.append((core.held[0].copy(), core.disturbance[0].copy(), core.envelope[0].copy()))
            done = terminated or truncated
        return info, held, int(core.episode_seeds[0])

    info, _, seed = episode([0.0, 0.0])
    trial = run_trial(make_controller("pd-dahl+dob"), scenario, duration=2.0, seed=np.random.default_rng(seed))
    assert info["l2t"] == trial.l2t()[0]
    _, held, _ = episode([0.3, -0.2])
    bound = RESIDUAL_SCALE * np.asarray(TORQUE_LIMIT)
    shifted = 0
    for k in range(1, len(held)):  # held at step k was set from d_hat and the envelope at the end of step k - 1
        h, (_, d, env) = held[k][0], held[k - 1]
        from dahl_gym.disturbance import mismatch_gate

        gate = mismatch_gate(env[None], 0.05, bound)[0]
        expect = np.clip(np.array([0.3, -0.2]) * gate - d / bound, -1, 1) * bound
        np.testing.assert_allclose(h, expect, rtol=0, atol=1e-12)
        shifted += gate > 0
    assert shifted > 0  # the gate opened somewhere, so the policy's part was seen


def test_compensate_is_a_residual_option_only():
    from dahl_gym.envs.core import EnvConfig

    with pytest.raises(ValueError, match="compensate_disturbance is an option of the residual env"):
        EnvConfig.build("torque", compensate_disturbance=True)
    with pytest.raises(ValueError, match="compensate_disturbance must be True or False"):
        gym.make("DahlArmResidual-v0", compensate_disturbance="yes")


def test_ramp_moves_linearly_to_each_new_residual_over_the_period():
    control = ResidualControl(make_controller("pd-dahl"), action_scale=(2.0, 1.0), action_period=4, ramp=True, num_envs=1)
    z = np.zeros((1, 2))
    out, applied = np.empty((1, 2)), []
    actions = {0: [0.5, -1.0], 4: [-0.5, 1.0], 8: [0.25, 0.0]}
    for k in range(12):
        control.update(z + 0.1, z, z, z)
        if control.due().any():
            control.hold(np.array([actions[k]]))
        control.command(out)
        np.testing.assert_array_equal(control.previous, out)
        applied.append(out[0] - control.base[0])
    applied = np.array(applied)
    targets = np.array([actions[k] for k in (0, 4, 8)]) * [2.0, 1.0]
    starts = np.vstack([[0.0, 0.0], targets[:-1]])
    for p in range(3):  # period p: from the last applied value to the new target, reached at its last sample
        expect = starts[p] + np.arange(1, 5)[:, None] / 4 * (targets[p] - starts[p])
        np.testing.assert_allclose(applied[4 * p : 4 * p + 4], expect, rtol=0, atol=1e-15)
    # the largest sample-to-sample change is a quarter of the largest step
    assert np.abs(np.diff(applied, axis=0, prepend=0.0)).max() <= np.abs(np.diff(np.vstack([[0, 0], targets]), axis=0)).max() / 4 + 1e-15


def test_ramp_in_the_env_equals_the_deployed_controller_and_smooths_the_torque():
    from agents.controller import ResidualController
    from agents.policy_io import NumpyPolicy

    taken = []

    class Wobble(NumpyPolicy):
        def act(self, obs):
            a = np.where(len(taken) % 2, 0.8, -0.8) * np.ones((obs.shape[0], 2), np.float32)
            taken.append(a)
            return a

    w = [np.zeros((4, 16), np.float32), np.zeros((2, 4), np.float32)]
    b = [np.zeros(4, np.float32), np.zeros(2, np.float32)]
    meta = {"algo": "sac", "baseline": "pd-dahl", "baseline_gains": make_controller("pd-dahl").gains(), "action_period": 10,
            "residual_scale": 0.2, "torque_limit": [15.0, 4.0], "observe_disturbance": False, "residual_gate": 0.0,
            "residual_ramp": True}  # fmt: skip
    controller = ResidualController(Wobble(w, b, "relu", "tanh", metadata=meta))
    trial = run_trial(controller, "lab", duration=1.0)
    del taken[0]  # run_trial's warm-up step
    env = gym.make("DahlArmResidual-v0", scenario="lab", baseline="pd-dahl", residual_scale=0.2, residual_ramp=True,
                   duration=1.0).unwrapped  # fmt: skip
    env.reset(seed=0)
    for a in taken:
        *_, info = env.step(a[0].astype(np.float64))
    assert info["l2t"] == trial.l2t()[0]
    stepped = ResidualController(Wobble(w, b, "relu", "tanh", metadata={**meta, "residual_ramp": False}))
    taken.clear()
    hard = run_trial(stepped, "lab", duration=1.0)
    rate = lambda t: np.sqrt(np.mean(np.diff(t.commanded_torque[:, 0, 0]) ** 2))  # noqa: E731
    assert rate(trial) < 0.5 * rate(hard)  # the same +-0.8 square wave, ramped
