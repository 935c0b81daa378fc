"""Stable-Baselines3 ``VecEnv`` over the arm's batch core (SB3 is imported here only).

SB3 cannot consume a Gymnasium ``VectorEnv``; :class:`DahlArmVecEnv` exposes the same
batch (:class:`dahl_gym.envs.core.ArmBatch`, through the id's vector env) with SB3's
conventions: ``step`` returns ``(obs, rewards, dones, infos)`` with ``infos`` a list of
dicts; a finished row is reset in the same step, its last observation is in
``infos[i]["terminal_observation"]`` and ``infos[i]["TimeLimit.truncated"]`` tells a
time limit from a safety termination. The episode metrics of the env (``l2t``,
``peak_error_deg_s``, ...) are in the same info.

    from agents.vec_env import DahlArmVecEnv
    venv = DahlArmVecEnv("DahlArmResidual-v0", num_envs=8, scenario="randomized")
    model = stable_baselines3.SAC("MlpPolicy", venv)
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

try:
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvObs, VecEnvStepReturn
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "agents.vec_env needs stable-baselines3 (the 'rl' extra): pip install torch==2.13.0 && pip install -e '.[rl]'"
    ) from exc

import dahl_gym  # noqa: F401  (registers the ids)
from dahl_gym.envs.vector_env import ArmVectorEnv


class DahlArmVecEnv(VecEnv):
    """SB3 ``VecEnv`` of ``num_envs`` rows of a registered arm env id.

    Args:
        env_id: a registered id (``dahl_gym.ENV_IDS``), or an :class:`ArmVectorEnv` to wrap.
        num_envs: batch size.
        **kwargs: the env's arguments (``scenario``, ``baseline``, ``action_period``, ...).

    Seeding follows SB3: ``venv.seed(s)`` makes the next ``reset`` seed row i with
    ``s + i``, as ``DummyVecEnv`` does, so row i equals ``gym.make(env_id)`` reset with
    that seed.
    """

    def __init__(self, env_id: "str | ArmVectorEnv" = "DahlArmResidual-v0", num_envs: int = 1, **kwargs: Any) -> None:
        if isinstance(env_id, ArmVectorEnv):
            if kwargs:
                raise ValueError("pass the env's arguments to the vector env, not to DahlArmVecEnv, when wrapping one")
            self.venv = env_id
        else:
            self.venv = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs)
        if not isinstance(self.venv.unwrapped, ArmVectorEnv):
            raise TypeError(f"{env_id!r} is not an arm env (expected one of dahl_gym.ENV_IDS)")
        self._actions: np.ndarray | None = None
        super().__init__(self.venv.num_envs, self.venv.single_observation_space, self.venv.single_action_space)

    @property
    def core(self):
        """The shared :class:`dahl_gym.envs.core.ArmBatch`."""
        return self.venv.unwrapped.core

    # --- the VecEnv API -------------------------------------------------------------------
    def reset(self) -> VecEnvObs:
        seeds = self._seeds
        seed = None if all(s is None for s in seeds) else [int(s) if s is not None else None for s in seeds]
        if seed is not None and any(s is None for s in seed):
            raise ValueError("seed every row or none (use venv.seed(s))")
        obs, _ = self.venv.reset(seed=seed)
        self.reset_infos = [{} for _ in range(self.num_envs)]
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait() called before step_async()")
        obs, rewards, terminated, truncated, vinfo = self.venv.step(np.asarray(self._actions).reshape(self.num_envs, 2))
        self._actions = None
        dones = terminated | truncated
        infos: list[dict[str, Any]] = [{"TimeLimit.truncated": False} for _ in range(self.num_envs)]
        if dones.any():
            final_obs, final_info = vinfo["final_obs"], vinfo["final_info"]
            for i in np.flatnonzero(dones):
                info = infos[i]
                info["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
                info["terminal_observation"] = final_obs[i]
                for key, value in final_info.items():
                    if not key.startswith("_"):
                        info[key] = value[i]
        return obs, rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_images(self) -> Sequence[np.ndarray | None]:
        frames = self.venv.render()
        return list(frames) if frames is not None else [None] * self.num_envs

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        value = getattr(self.venv, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        method = getattr(self.venv, method_name)
        return [method(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

