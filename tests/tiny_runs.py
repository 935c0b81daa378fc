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
