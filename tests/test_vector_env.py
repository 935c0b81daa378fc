"""The vector envs' autoreset modes: ``gym.make_vec(id, vectorization_mode="vector_entry_point")``
equals Gymnasium's ``sync`` vector env of the same id step for step across episode ends
(both modes), and Gymnasium's vector wrappers accept it and see what they see on ``sync``."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from gymnasium.wrappers import vector as vector_wrappers

from dahl_gym import ENV_IDS
from dahl_gym.envs.vector_env import ArmVectorEnv

NUM_ENVS = 3
#: Short episodes: 5 policy steps on either id (1 ms direct-torque, 10 ms residual action period).
SHORT = {"DahlArmTorque-v0": {"duration": 0.005}, "DahlArmResidual-v0": {"duration": 0.05}}
#: A speed limit the paper trajectory reaches after a few steps on the rows pushed hardest
#: (random actions), so rows end at different steps (safety terminations mid-episode).
STAGGERED = {"DahlArmTorque-v0": {"duration": 0.03, "velocity_limit": (0.02, 0.02)},
             "DahlArmResidual-v0": {"duration": 0.3, "velocity_limit": (0.05, 0.05)}}  # fmt: skip
MODES = (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP)


def _pair(env_id: str, mode: AutoresetMode, kwargs: dict, wrap=lambda env: env):
    """(vector entry point, sync) of ``env_id`` in autoreset ``mode``, each wrapped by ``wrap``."""
    kwargs = {
        "scenario": "randomized",
        **kwargs,
    }  # per-episode draws: a mixed-up random stream shows
    ours = gym.make_vec(
        env_id, NUM_ENVS, vectorization_mode="vector_entry_point", autoreset_mode=mode, **kwargs
    )
    sync = gym.make_vec(
        env_id,
        NUM_ENVS,
        vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": mode},
        **kwargs,
    )
    return wrap(ours), wrap(sync)


def _assert_same(a, b, where: str) -> None:
    if isinstance(a, dict):
        assert isinstance(b, dict) and sorted(a) == sorted(b), (
            f"{where}: keys {sorted(a)} != {sorted(b)}"
        )
        for key in a:
            _assert_same(a[key], b[key], f"{where}[{key!r}]")
    elif isinstance(a, (tuple, list)):
        assert isinstance(b, (tuple, list)) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, np.ndarray) and a.dtype == object:  # final_obs: one array per row or None
        assert isinstance(b, np.ndarray) and a.shape == b.shape, where
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_same(x, y, f"{where}[{i}]")
    elif a is None:
        assert b is None, where
    else:
        assert np.asarray(a).dtype == np.asarray(b).dtype, (
            f"{where}: dtype {np.asarray(a).dtype} != {np.asarray(b).dtype}"
        )
        np.testing.assert_array_equal(a, b, err_msg=where)


def _without_wall_times(info: dict) -> dict:
    """RecordEpisodeStatistics' ``episode["t"]`` is wall-clock time: equal only by chance."""
    if "episode" in info:
        info = {
            **info,
            "episode": {k: v for k, v in info["episode"].items() if k not in ("t", "_t")},
        }
    return info


def _lockstep(ours, sync, steps: int, seed: int = 7, low: float = -1.0, high: float = 1.0) -> list:
    """Step both with the same random actions, assert every returned value equal; the ``done`` flags."""
    _assert_same(ours.reset(seed=seed), sync.reset(seed=seed), "reset")
    actions = (
        np.random.default_rng(seed).uniform(low, high, (steps, NUM_ENVS, 2)).astype(np.float32)
    )
    dones = []
    for t, action in enumerate(actions):
        got, want = list(ours.step(action)), list(sync.step(action))
        got[4], want[4] = _without_wall_times(got[4]), _without_wall_times(want[4])
        for name, x, y in zip(("obs", "reward", "terminated", "truncated", "info"), got, want):
            _assert_same(x, y, f"step {t} {name}")
        dones.append(got[2] | got[3])
    ours.close()
    sync.close()
    return dones


# --- the mode ----------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_autoreset_mode_defaults_to_next_step_as_sync(env_id):
    venv = gym.make_vec(env_id, 2, vectorization_mode="vector_entry_point")
    sync = gym.make_vec(env_id, 2, vectorization_mode="sync")
    assert isinstance(venv.unwrapped, ArmVectorEnv)
    assert (
        venv.metadata["autoreset_mode"]
        is sync.metadata["autoreset_mode"]
        is AutoresetMode.NEXT_STEP
    )
    same = gym.make_vec(
        env_id, 2, vectorization_mode="vector_entry_point", autoreset_mode="SameStep"
    )
    assert (
        same.metadata["autoreset_mode"] is same.unwrapped.autoreset_mode is AutoresetMode.SAME_STEP
    )
    assert (
        venv.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    )  # per instance, not the class's
    assert (
        gym.make_vec(env_id, 2, autoreset_mode="same_step").metadata["autoreset_mode"]
        is AutoresetMode.SAME_STEP
    )
    with pytest.raises(ValueError, match="autoreset_mode"):
        gym.make_vec(env_id, 2, autoreset_mode=AutoresetMode.DISABLED)
    with pytest.raises(ValueError, match="autoreset_mode"):
        gym.make_vec(env_id, 2, autoreset_mode="later")
    for env in (venv, sync, same):
        env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_next_step_returns_the_last_observation_then_the_reset_one(env_id):
    envs = [gym.make_vec(env_id, 2, **SHORT[env_id]) for _ in range(2)]
    zero = np.zeros((2, 2))
    for venv in envs:
        venv.reset(seed=3)
        for _ in range(4):
            _, _, terminated, truncated, infos = venv.step(zero)
            assert not (terminated | truncated).any() and not infos
        _, reward, terminated, truncated, infos = venv.step(zero)
        assert truncated.all() and not terminated.any() and (reward != 0).all()
        assert (
            infos["_l2t"].all() and "final_obs" not in infos
        )  # the episode's own info, as the single env's
        np.testing.assert_array_equal(venv.unwrapped.core.steps, [5, 5])  # not reset yet
    # The step after the end resets the rows and ignores their actions.
    first = [venv.step(action) for venv, action in zip(envs, (zero, np.ones((2, 2))))]
    for obs, reward, terminated, truncated, infos in first:
        np.testing.assert_array_equal(reward, [0.0, 0.0])
        assert not (terminated | truncated).any() and not infos
        np.testing.assert_array_equal(obs, first[0][0])
    for venv in envs:
        np.testing.assert_array_equal(venv.unwrapped.core.steps, [0, 0])
        venv.close()


# --- step for step against sync ------------------------------------------------------------------
@pytest.mark.parametrize("mode", MODES, ids=lambda m: m.value)
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_equals_sync_across_episode_ends(env_id, mode):
    dones = _lockstep(*_pair(env_id, mode, SHORT[env_id]), steps=17)  # 3 episodes and a bit
    assert sum(d.all() for d in dones) == 3


@pytest.mark.parametrize("mode", MODES, ids=lambda m: m.value)
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_equals_sync_when_rows_end_at_different_steps(env_id, mode):
    dones = np.array(_lockstep(*_pair(env_id, mode, STAGGERED[env_id]), steps=30))
    ends = [tuple(np.flatnonzero(d)) for d in dones if d.any()]
    assert any(0 < len(e) < NUM_ENVS for e in ends), f"no staggered episode ends: {ends}"
    assert dones.sum() >= NUM_ENVS + 2  # several autoresets, some rows ending while others run


# --- Gymnasium's vector wrappers -----------------------------------------------------------------
WRAPPERS = {
    "NormalizeObservation": vector_wrappers.NormalizeObservation,
    "NormalizeReward": lambda env: vector_wrappers.NormalizeReward(env, gamma=0.9),
    "RecordEpisodeStatistics": vector_wrappers.RecordEpisodeStatistics,
    "ClipAction": vector_wrappers.ClipAction,
}


@pytest.mark.parametrize("wrapper", WRAPPERS)
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_vector_wrappers_see_what_they_see_on_sync(env_id, wrapper):
    ours, sync = _pair(env_id, AutoresetMode.NEXT_STEP, STAGGERED[env_id], WRAPPERS[wrapper])
    # Actions beyond the bounds: ClipAction's work shows (the env clips too, so the rest agree).
    _lockstep(ours, sync, steps=30, low=-1.5, high=1.5)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_record_episode_statistics_counts_each_episode_once(env_id):
    venv = vector_wrappers.RecordEpisodeStatistics(gym.make_vec(env_id, 2, **SHORT[env_id]))
    venv.reset(seed=0)
    returns, ends = np.zeros(2), []
    for _ in range(18):  # 3 episodes of 5 steps plus their 3 reset steps
        _, reward, terminated, truncated, infos = venv.step(np.zeros((2, 2)))
        returns += reward
        if (terminated | truncated).any():
            ends.append(infos["episode"])
            np.testing.assert_allclose(infos["episode"]["r"], returns)
            np.testing.assert_array_equal(infos["episode"]["l"], [5, 5])
            returns[:] = 0.0
    assert len(ends) == 3 and venv.episode_count == 6 and len(venv.return_queue) == 6
    venv.close()


def test_normalize_observation_refuses_same_step_and_takes_next_step():
    with pytest.raises(ValueError, match="NEXT_STEP"):
        vector_wrappers.NormalizeObservation(
            gym.make_vec("DahlArmTorque-v0", 2, autoreset_mode="SameStep")
        )
    vector_wrappers.NormalizeObservation(gym.make_vec("DahlArmTorque-v0", 2)).close()
