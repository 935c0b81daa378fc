"""Gymnasium ``VectorEnv`` views over the same batch core as the single envs.

``gym.make_vec(id, num_envs=N)`` builds these through the ids' ``vector_entry_point``:
one :class:`dahl_gym.envs.core.ArmBatch` of N rows, stepped by compiled kernels, no
per-env Python loop per step.

Autoreset (``autoreset_mode``, declared in ``metadata["autoreset_mode"]``; see
https://farama.org/Vector-Autoreset-Mode):

* ``NEXT_STEP`` (default, as Gymnasium's ``sync``/``async`` vector envs of the same id):
  the step that ends a row's episode returns its last observation, reward, flags and
  the episode's info (``l2t``, ... with ``_l2t`` masks); the next ``step`` ignores that
  row's action, resets it and returns the new episode's first observation with reward
  0 and both flags False. Gymnasium's vector wrappers (``NormalizeObservation``,
  ``NormalizeReward``, ``RecordEpisodeStatistics``, ...) accept this mode.
* ``SAME_STEP`` (the SB3 adapter :class:`agents.vec_env.DahlArmVecEnv` uses it): the row
  is reset inside the ending ``step``; its last observation and info are in
  ``infos["final_obs"]`` / ``infos["final_info"]`` (with the ``_final_obs`` /
  ``_final_info`` masks) and the returned row is the new episode's first.

Seeding: ``reset(seed=s)`` seeds row i with ``s + i`` (or ``seed[i]`` for a list), so
row i equals ``gym.make(id)`` reset with that seed, step for step (and the whole batch
equals ``gym.make_vec(id, vectorization_mode="sync")`` in the same autoreset mode).
"""

from __future__ import annotations

import inspect
from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv

from .arm_env import RENDER_FPS, RENDER_MODE, action_space, observation_space
from .core import ArmBatch, env_config, forward_options

#: The autoreset modes a vector env offers (DISABLED would need ``reset(options={"reset_mask": ...})``).
AUTORESET_MODES = (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP)


def _autoreset_mode(mode: AutoresetMode | str) -> AutoresetMode:
    """``AutoresetMode.NEXT_STEP``, ``"NextStep"`` or ``"next_step"`` -> the enum member; else ValueError."""
    if isinstance(mode, str) and not isinstance(mode, AutoresetMode):
        by_name = {m.name.lower(): m for m in AUTORESET_MODES} | {
            m.value.lower(): m for m in AUTORESET_MODES
        }
        mode = by_name.get(mode.lower(), mode)
    if mode not in AUTORESET_MODES:
        raise ValueError(
            f"autoreset_mode must be one of {[m.value for m in AUTORESET_MODES]}, got {mode!r}"
        )
    return AutoresetMode(mode)


class ArmVectorEnv(VectorEnv):
    """A batch of ``num_envs`` arms; see :class:`DahlArmTorqueVectorEnv`, :class:`DahlArmResidualVectorEnv`."""

    metadata = {
        "render_modes": ["human", "rgb_array"],
        "render_fps": RENDER_FPS,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    mode: str  # "torque" or "residual", set by the subclass

    def __init__(
        self,
        num_envs: int = 1,
        *,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        **options,
    ) -> None:
        """``options``: the keywords of :class:`dahl_gym.envs.core.EnvConfig` this mode takes."""
        config = env_config(self.mode, options, type(self).__name__)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}"
            )
        self.autoreset_mode = _autoreset_mode(autoreset_mode)
        self.metadata = {
            **self.metadata,
            "autoreset_mode": self.autoreset_mode,
        }  # per instance, not the class's
        self.config = config
        self.core = ArmBatch(config, num_envs)
        self.num_envs = self.core.num_envs
        self.single_action_space = action_space()
        self.action_space = action_space(self.num_envs)
        self.single_observation_space = observation_space(config)
        self.observation_space = observation_space(config, self.num_envs)
        self.render_mode = render_mode
        if max_episode_steps is not None and (
            int(max_episode_steps) != max_episode_steps or max_episode_steps < 1
        ):
            raise ValueError(
                f"max_episode_steps must be a positive integer or None, got {max_episode_steps!r}"
            )
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self._step_limit = (
            self.max_episode_steps is not None and self.max_episode_steps < self.core.horizon
        )
        self._renderers: list = []
        self._autoreset = np.zeros(
            self.num_envs, dtype=np.bool_
        )  # NEXT_STEP: rows to reset at the next step
        self._seeded_once = False  # the first unseeded reset draws fresh entropy

    # --- seeding ----------------------------------------------------------------------
    def _seed_rows(self, seed) -> None:
        core = self.core
        if seed is None:
            if not self._seeded_once:
                core.rngs = [seeding.np_random(None)[0] for _ in range(self.num_envs)]
        else:
            seeds = (
                [seed + i for i in range(self.num_envs)]
                if isinstance(seed, (int, np.integer))
                else list(seed)
            )
            if len(seeds) != self.num_envs:
                raise ValueError(
                    f"seed must be an int or a list of {self.num_envs} ints, got {seed!r}"
                )
            core.rngs = [seeding.np_random(s)[0] for s in seeds]
        self._seeded_once = True

    def reset(self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed if isinstance(seed, (int, np.integer)) or seed is None else None)
        self._seed_rows(seed)
        self.core.reset()
        self._autoreset[:] = False
        if self.render_mode == "human":
            self.render()
        return self.core.obs.copy(), {}

    # --- stepping ---------------------------------------------------------------------
    def step(self, actions):
        actions = np.asarray(actions)
        core = self.core
        if actions.shape != (self.num_envs, 2):
            raise ValueError(f"actions must have shape ({self.num_envs}, 2), got {actions.shape}")
        pending = self._autoreset  # NEXT_STEP: rows whose episode ended at the previous step
        if not pending.all():
            # One batch step for every row: a pending row is stepped too (a wasted action
            # period, nothing more: its own random stream is untouched) and reset below.
            core.action_in[...] = actions
            core.step(core.action_in)
            if self._step_limit:
                core.truncated |= (core.steps >= self.max_episode_steps) & ~core.terminated
        if pending.any():
            core.reset(pending)  # reward 0, flags False, sample 0 observed
        obs = core.obs.copy()
        rewards = core.reward.copy()
        terminated = core.terminated.copy()
        truncated = core.truncated.copy()
        infos: dict[str, Any] = {}
        done = terminated | truncated
        if self.autoreset_mode is AutoresetMode.SAME_STEP:
            if done.any():
                for i in np.flatnonzero(done):
                    infos = self._add_info(
                        infos, {"final_obs": obs[i].copy(), "final_info": core.final_info(i)}, i
                    )
                core.reset(done)
                obs[done] = core.obs[done]
        else:
            for i in np.flatnonzero(done):  # the single env's info at its episode's end
                infos = self._add_info(infos, core.final_info(i), i)
            self._autoreset = done
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terminated, truncated, infos

    # --- rendering --------------------------------------------------------------------
    def render(self):
        if self.render_mode is None:
            return None
        from .rendering import ArmRenderer

        core = self.core
        rows = range(self.num_envs) if self.render_mode == "rgb_array" else range(1)
        while len(self._renderers) < len(rows):
            self._renderers.append(ArmRenderer(self.render_mode, RENDER_FPS, self.config.duration))
        frames = []
        for i in rows:
            k = int(min(core.k[i], core.last))
            frames.append(
                self._renderers[i].render(
                    core.rig.current.scoring_q[i], core.err_hist[i, : k + 1], core.dt
                )
            )
        return tuple(frames) if self.render_mode == "rgb_array" else None

    def close_extras(self, **kwargs: Any) -> None:
        self.core.rig.close()  # a hardware backend's connection (a no-op on a simulated rig)
        for renderer in self._renderers:
            renderer.close()
        self._renderers = []


_VECTOR_KEYWORDS = (
    inspect.Parameter("num_envs", inspect.Parameter.POSITIONAL_OR_KEYWORD, default=1),
    inspect.Parameter("max_episode_steps", inspect.Parameter.KEYWORD_ONLY, default=None),
    RENDER_MODE,
    inspect.Parameter(
        "autoreset_mode", inspect.Parameter.KEYWORD_ONLY, default=AutoresetMode.NEXT_STEP
    ),
)


@forward_options("torque", *_VECTOR_KEYWORDS)
class DahlArmTorqueVectorEnv(ArmVectorEnv):
    """``num_envs`` copies of :class:`dahl_gym.envs.DahlArmTorqueEnv` in one batch: the same
    options, and ``max_episode_steps``, ``render_mode``, ``autoreset_mode`` (module docstring).

    {options}
    """

    mode = "torque"


@forward_options("residual", *_VECTOR_KEYWORDS)
class DahlArmResidualVectorEnv(ArmVectorEnv):
    """``num_envs`` copies of :class:`dahl_gym.envs.DahlArmResidualEnv` in one batch: the same
    options, and ``max_episode_steps``, ``render_mode``, ``autoreset_mode`` (module docstring).

    {options}
    """

    mode = "residual"
