"""The single-env view over :class:`dahl_gym.envs.core.ArmBatch` (one row), shared by both modes."""

from __future__ import annotations

import inspect
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .core import OBS_CLIP, ArmBatch, EnvConfig, env_config

RENDER_FPS = 50
#: The ``render_mode`` keyword of every env class (beside the options of ``EnvConfig``).
RENDER_MODE = inspect.Parameter("render_mode", inspect.Parameter.KEYWORD_ONLY, default=None)


def observation_space(config: EnvConfig, num_envs: int | None = None) -> spaces.Box:
    """Box of the normalised observation: sin/cos in [-1, 1], every other entry in [-OBS_CLIP, OBS_CLIP]."""
    high = np.full(config.obs_size, OBS_CLIP, dtype=np.float32)
    high[:4] = 1.0
    if num_envs is not None:
        high = np.tile(high, (num_envs, 1))
    return spaces.Box(-high, high, dtype=np.float32)


def action_space(num_envs: int | None = None) -> spaces.Box:
    shape = (2,) if num_envs is None else (num_envs, 2)
    return spaces.Box(-1.0, 1.0, shape=shape, dtype=np.float32)


class ArmEnv(gym.Env[np.ndarray, np.ndarray]):
    """Common single-env machinery; see :class:`DahlArmTorqueEnv` and :class:`DahlArmResidualEnv`."""

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": RENDER_FPS}
    mode: str  # "torque" or "residual", set by the subclass

    def __init__(self, *, render_mode: str | None = None, **options) -> None:
        """``options``: the keywords of :class:`dahl_gym.envs.core.EnvConfig` this mode takes."""
        config = env_config(self.mode, options, type(self).__name__)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}"
            )
        self.config = config
        self.core = ArmBatch(config, 1)
        self.action_space = action_space()
        self.observation_space = observation_space(config)
        self.render_mode = render_mode
        self._renderer = None
        self._ended = False

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        core = self.core
        core.rngs[0] = self.np_random
        core.reset()
        self._ended = False
        if self.render_mode == "human":
            self.render()
        return core.obs[0].copy(), {}

    def step(self, action):
        if action.__class__ is not np.ndarray:
            action = np.asarray(action)
        if action.shape != (2,):
            raise ValueError(f"action must have shape (2,), got {action.shape}")
        if self._ended:
            raise RuntimeError(
                "the episode has ended (terminated or truncated); call reset() first"
            )
        core = self.core
        core.action_in[0] = action
        core.step(core.action_in)
        _, terminated, truncated = core.flags[0].tolist()
        info = {}
        if terminated or truncated:
            self._ended = True
            info = core.final_info(0)
        if self.render_mode == "human":
            self.render()
        return core.obs[0].copy(), float(core.reward[0]), terminated, truncated, info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn(
                "You are calling render() without a render_mode; pass render_mode='rgb_array' or 'human' to gym.make."
            )
            return None
        if self._renderer is None:
            from .rendering import ArmRenderer

            self._renderer = ArmRenderer(self.render_mode, RENDER_FPS, self.config.duration)
        core = self.core
        k = int(min(core.k[0], core.last))
        return self._renderer.render(
            core.rig.current.scoring_q[0], core.err_hist[0, : k + 1], core.dt
        )

    def close(self) -> None:
        self.core.rig.close()  # a hardware backend's connection (a no-op on a simulated rig)
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
