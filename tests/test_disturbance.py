"""The momentum disturbance observer: C^T, exactness on the model plant, a known load,
quantisation noise, masked resets, bad input, and the env observation built from it."""

import gymnasium as gym
import numpy as np
import pytest
from numba import njit

import dahl_gym  # noqa: F401
from baselines import make_controller
from dahl_gym.disturbance import DisturbanceObserver
from dahl_gym.dynamics import _coriolis_transpose_times, coriolis_matrix
from dahl_gym.params import ArmParams
from dahl_gym.runner import run_trial


@njit(cache=True)
def _ct_batch(arm, q, v, w, out):
    for i in range(q.shape[0]):
        out[i, 0], out[i, 1] = _coriolis_transpose_times(
            arm, q[i, 1], v[i, 0], v[i, 1], w[i, 0], w[i, 1]
        )


def test_coriolis_transpose_is_the_transpose_of_c(q_grid):
    rng = np.random.default_rng(0)
    v, w = rng.normal(size=q_grid.shape), rng.normal(size=q_grid.shape)
    out = np.empty_like(q_grid)
    _ct_batch(ArmParams().as_array(), q_grid, v, w, out)
    np.testing.assert_allclose(
        out, np.einsum("nji,nj->ni", coriolis_matrix(q_grid, v), w), atol=1e-12
    )


def _replay(trial, offset=(0.0, 0.0)):
    """The observer over a recorded trial, told the commanded torque + offset: (T+1, 2) Nm."""
    obs = DisturbanceObserver()
    q, qdot, tau = (
        trial.q_measured[:, 0],
        trial.qdot_measured[:, 0],
        trial.commanded_torque[:, 0] + np.asarray(offset),
    )
    out = [obs.update(q[:1], qdot[:1], np.zeros((1, 2)))[0]]
    for k in range(1, len(q)):
        out.append(obs.update(q[k : k + 1], qdot[k : k + 1], tau[k - 1 : k])[0])
    return np.array(out)


def test_estimate_is_small_on_the_model_plant_and_finds_a_known_load():
    trial = run_trial(make_controller("pd-dahl"), "paper", duration=3.0)
    d = _replay(trial)
    rms = np.sqrt(np.mean(d**2, axis=0))
    assert np.all(rms < 0.001), rms  # the plant is the model: only the sampling error (~0.0002 Nm)
    # tell the observer the motors gave 0.3 / -0.1 Nm more than they did: it must see a
    # disturbance of -0.3 / +0.1 Nm (after its ~40 ms of filtering)
    d = _replay(trial, offset=(0.3, -0.1))
    np.testing.assert_allclose(d[300:].mean(axis=0), [-0.3, 0.1], atol=0.01)
    assert np.abs(d[300:] - [-0.3, 0.1]).max() < 0.08


def test_filters_remove_the_encoder_quantisation():
    from dataclasses import replace

    from dahl_gym.scenarios import get_scenario

    coarse = replace(get_scenario("paper"), name="coarse", sensing=get_scenario("lab").sensing)
    d = _replay(run_trial(make_controller("pd-dahl"), coarse, duration=3.0))
    assert np.all(np.sqrt(np.mean(d**2, axis=0)) < 0.03)


def test_lab_estimate_is_large_and_masked_reset_restarts_rows():
    trial = run_trial(make_controller("pd-dahl"), "lab", duration=2.0)
    assert np.sqrt(np.mean(_replay(trial) ** 2, axis=0)).min() > 0.1
    obs = DisturbanceObserver(num_envs=2)
    q, v = np.array([[0.1, 0.2], [0.3, -0.1]]), np.array([[0.5, -0.2], [0.1, 0.4]])
    obs.update(q, v, np.zeros((2, 2)))
    obs.update(q + 1e-3 * v, v, np.ones((2, 2)))
    before = obs.state.copy()
    obs.reset(mask=np.array([True, False]))
    assert np.all(obs.state[0] == 0) and np.array_equal(obs.state[1], before[1])
    assert obs.update(q, v, np.ones((2, 2)))[0].tolist() == [
        0.0,
        0.0,
    ]  # a restarted row starts at zero


@pytest.mark.parametrize(
    "kwargs, message",
    [({"observer_bandwidth": 0.0}, "observer_bandwidth"), ({"filter_bandwidth": float("nan")}, "filter_bandwidth"),
     ({"num_envs": 0}, "num_envs")],
)  # fmt: skip
def test_bad_arguments_are_clear_errors(kwargs, message):
    with pytest.raises(ValueError, match=message):
        DisturbanceObserver(**kwargs)
    obs = DisturbanceObserver(num_envs=2)
    with pytest.raises(ValueError, match="shape"):
        obs.update(np.zeros((3, 2)), np.zeros((3, 2)), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="NaN"):
        obs.update(np.full((2, 2), np.nan), np.zeros((2, 2)), np.zeros((2, 2)))


def test_residual_env_observes_the_estimate():
    env = gym.make("DahlArmResidual-v0", scenario="lab", observe_disturbance=True, duration=2.0)
    assert env.observation_space.shape == (18,)
    obs, _ = env.reset(seed=0)
    assert np.all(obs[16:] == 0)
    seen = [env.step(np.zeros(2))[0] for _ in range(150)]
    estimate = np.array(seen)[:, 16:] * np.array([1.5, 0.4])  # in units of the residual bound
    trial = run_trial(make_controller("pd-dahl"), "lab", duration=2.0)
    np.testing.assert_allclose(estimate[-1], _replay(trial)[1500], rtol=0, atol=1e-6)
    with pytest.raises(
        TypeError, match="observe_disturbance"
    ):  # not an argument of the direct-torque env
        gym.make("DahlArmTorque-v0", observe_disturbance=True)
    with pytest.raises(ValueError, match="True or False"):
        gym.make("DahlArmResidual-v0", observe_disturbance="yes")


def test_mismatch_gate_shuts_on_the_model_plant_and_opens_on_lab():
    from dahl_gym.disturbance import mismatch_gate

    np.testing.assert_allclose(mismatch_gate([[0.0, 0.0], [0.1, 0.0], [0.2, 0.0], [0.0, 0.5]], 0.05, [1.5, 0.4]),
                                  [0.0, 0.1 / 0.075 - 1.0, 1.0, 1.0])  # fmt: skip
    assert mismatch_gate([[0.0, 0.0]], 0.0, [1.5, 0.4])[0] == 1.0  # no threshold: open

    def episode(scenario, gate):
        env = gym.make("DahlArmResidual-v0", scenario=scenario, residual_gate=gate, duration=2.0)
        env.reset(seed=0)
        rng = np.random.default_rng(1)
        while True:
            *_, terminated, truncated, info = env.step(rng.uniform(-1, 1, 2))
            if terminated or truncated:
                return info["l2t"]

    paper = run_trial(make_controller("pd-dahl"), "paper", duration=2.0).l2t()[0]
    assert episode("paper", 0.05) == paper  # random residuals, shut out: the baseline bit for bit
    assert episode("paper", None) > 2 * paper  # without the gate they act
    lab = run_trial(make_controller("pd-dahl"), "lab", duration=2.0).l2t()[0]
    assert episode("lab", 0.05) != lab  # the model is wrong there: the gate opens
    with pytest.raises(ValueError, match="residual_gate"):
        gym.make("DahlArmResidual-v0", residual_gate=-1.0)


def test_env_sanity_suite_passes_with_the_observer_and_the_gate():
    from dahl_gym.envs.checks import format_report, run_checks

    results = run_checks(
        ["DahlArmResidual-v0"], observe_disturbance=True, residual_gate=0.05, scenario="lab"
    )
    assert all(r.status == "pass" for r in results), format_report(results)
