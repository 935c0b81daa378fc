"""Tiny training hyperparameters and the checks shared by the tests that run real (short)
training jobs (torch's SB3 and the JAX backend alike)."""

import numpy as np

#: 1 s episodes, a 2-row env, a small network and buffer: a run of a few hundred steps takes seconds.
TINY = {
    "n_envs": 2,
    "learning_starts": 50,
    "batch_size": 32,
    "buffer_size": 2000,
    "policy_kwargs.net_arch": [16, 16],
    "eval_freq": 150,
    "eval_episodes": 1,
    "checkpoint_freq": 100,
    "duration": 1.0,
}


def tiny_hp(**changes) -> dict:
    """:data:`TINY` with ``changes`` (e.g. ``eval_freq=100``)."""
    return {**TINY, **changes}


def dob_model_file(
    path, observer_bandwidth: float, filter_bandwidth: float, action_period: int, velocity_lag=None
):
    """Write the nominal model with a dob: section (K_O, K_F in 1/s; P in samples; the
    compensated velocity lag, [2] s, if given) to ``path``."""
    from dahl_gym.identification.model_file import nominal_model, with_dob

    options = {"observer_bandwidth": observer_bandwidth, "filter_bandwidth": filter_bandwidth,
               "action_period": action_period}  # fmt: skip
    if velocity_lag is not None:
        options["velocity_lag"] = list(velocity_lag)
    path.write_text(with_dob(nominal_model(), options).to_yaml())
    return path


def rollout(model, venv, steps=None):
    """A deterministic episode of ``model`` on ``venv`` (the first ``steps`` if given):
    (observations the env produced, un-normalised, (T, obs) ; actions (T, 2); the last info)."""
    norm = model.get_vec_normalize_env()
    venv.seed(0)
    obs = venv.reset()
    observations, actions = [], []
    k = 0
    while True:
        raw = norm.get_original_obs() if norm is not None else obs
        action, _ = model.predict(obs, deterministic=True)
        observations.append(np.array(raw))
        actions.append(action)
        obs, _, dones, infos = venv.step(action)
        k += 1
        if dones[0] or (steps is not None and k >= steps):
            return np.concatenate(observations), np.concatenate(actions), infos[0]


def assert_fresh_policy_is_the_baseline(model, venv, metadata: dict) -> None:
    """A fresh model's deterministic policy on a pd-dahl residual env on lab acts 0 everywhere:
    its episode and its export run as a controller (the deployed form, with ``metadata``)
    are the pd-dahl trial bit for bit."""
    from agents import ResidualController
    from agents.training import policy_from_model
    from baselines import make_controller
    from dahl_gym.runner import run_trial

    observations, actions, info = rollout(model, venv)
    assert np.all(actions == 0.0)
    expected = run_trial(make_controller("pd-dahl"), "lab")
    assert info["l2t"] == expected.l2t()[0]  # bit for bit
    policy = policy_from_model(model, metadata=metadata)
    assert np.all(policy.act(observations) == 0.0)
    trial = run_trial(ResidualController(policy), "lab")
    assert trial.l2t()[0] == expected.l2t()[0]
    np.testing.assert_array_equal(trial.torque, expected.torque)
