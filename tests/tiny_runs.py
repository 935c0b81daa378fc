"""Tiny training hyperparameters shared by the tests that run real (short) training jobs."""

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


def dob_model_file(path, observer_bandwidth: float, filter_bandwidth: float, action_period: int):
    """Write the nominal model with a dob: section (K_O, K_F in 1/s; P in samples) to ``path``."""
    from dahl_gym.identification.model_file import nominal_model, with_dob

    options = {"observer_bandwidth": observer_bandwidth, "filter_bandwidth": filter_bandwidth,
               "action_period": action_period}  # fmt: skip
    path.write_text(with_dob(nominal_model(), options).to_yaml())
    return path
