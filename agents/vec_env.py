"""Stable-Baselines3 ``VecEnv`` over the arm's batch core (SB3 is imported here only).

SB3 cannot consume a Gymnasium ``VectorEnv``; :class:`DahlArmVecEnv` exposes the same
batch (:class:`dahl_gym.envs.core.ArmBatch`, through the id's vector env made with
``autoreset_mode=SAME_STEP``) with SB3's conventions: ``step`` returns ``(obs, rewards,
dones, infos)`` with ``infos`` a list of dicts; a finished row is reset in the same step,
its last observation is in ``infos[i]["terminal_observation"]`` and
``infos[i]["TimeLimit.truncated"]`` tells a time limit from a safety termination. The episode metrics of the env (``l2t``,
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
from gymnasium.vector import AutoresetMode

from dahl_gym.extras import needs

with needs("agents.vec_env needs stable-baselines3", "rl"):
    from stable_baselines3.common.vec_env.base_vec_env import (
        VecEnv,
        VecEnvIndices,
        VecEnvObs,
        VecEnvStepReturn,
    )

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

    def __init__(
        self, env_id: str | ArmVectorEnv = "DahlArmResidual-v0", num_envs: int = 1, **kwargs: Any
    ) -> None:
        if isinstance(env_id, ArmVectorEnv):
            if kwargs:
                raise ValueError(
                    "pass the env's arguments to the vector env, not to DahlArmVecEnv, when wrapping one"
                )
            self.venv = env_id
        else:
            kwargs.setdefault("autoreset_mode", AutoresetMode.SAME_STEP)
            self.venv = gym.make_vec(
                env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs
            )
        if not isinstance(self.venv.unwrapped, ArmVectorEnv):
            raise TypeError(f"{env_id!r} is not an arm env (expected one of dahl_gym.ENV_IDS)")
        if (
            self.venv.metadata.get("autoreset_mode") is not AutoresetMode.SAME_STEP
        ):  # step_wait reads final_obs
            raise ValueError(
                "DahlArmVecEnv needs a vector env with autoreset_mode=SAME_STEP (SB3's convention), got "
                f"{self.venv.metadata.get('autoreset_mode')}; make it with gym.make_vec(..., autoreset_mode='SameStep')"
            )
        self._actions: np.ndarray | None = None
        super().__init__(
            self.venv.num_envs, self.venv.single_observation_space, self.venv.single_action_space
        )

    @property
    def core(self):
        """The shared :class:`dahl_gym.envs.core.ArmBatch`."""
        return self.venv.unwrapped.core

    # --- the VecEnv API -------------------------------------------------------------------
    def reset(self) -> VecEnvObs:
        seeds = self._seeds
        seed = (
            None
            if all(s is None for s in seeds)
            else [int(s) if s is not None else None for s in seeds]
        )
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
        obs, rewards, terminated, truncated, vinfo = self.venv.step(
            np.asarray(self._actions).reshape(self.num_envs, 2)
        )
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

    # The rows are one batch (one vector env), so an attribute or a method is the same object
    # for every row: reading it returns that value once per requested row; setting it or
    # calling a method acts on all rows at once, so it is refused for a strict subset of
    # rows (it would change the others too) and done once, not once per row.
    def _rows(self, indices: VecEnvIndices) -> list[int]:
        rows = [int(i) for i in self._get_indices(indices)]
        bad = [i for i in rows if not -self.num_envs <= i < self.num_envs]
        if bad:
            raise IndexError(f"row index {bad[0]} out of range for {self.num_envs} rows")
        return [i % self.num_envs for i in rows]

    def _every_row(self, indices: VecEnvIndices, what: str) -> list[int]:
        rows = self._rows(indices)
        if set(rows) != set(range(self.num_envs)):
            raise ValueError(
                f"{what} for rows {rows} only: the {self.num_envs} rows share one batch, so it would act on every "
                "row; pass indices=None (all rows) or use a separate DahlArmVecEnv for rows that must differ"
            )
        return rows

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        value = getattr(self.venv, attr_name)
        return [value for _ in self._rows(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        self._every_row(indices, f"set_attr({attr_name!r})")
        setattr(self.venv, attr_name, value)

    def env_method(
        self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs
    ) -> list[Any]:
        rows = self._every_row(indices, f"env_method({method_name!r})")
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result for _ in rows]

    def env_is_wrapped(
        self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None
    ) -> list[bool]:
        return [False for _ in self._get_indices(indices)]


class MixedVecEnv(VecEnv):
    """Several :class:`DahlArmVecEnv` side by side as one SB3 ``VecEnv`` (a scenario mixture).

    ``MixedVecEnv([venv_a, venv_b])`` has ``venv_a.num_envs + venv_b.num_envs`` rows, in
    that order; each part keeps its own scenario (e.g. 3 rows on ``lab`` and 1 on
    ``paper``). Observation and action spaces must agree. ``seed(s)`` seeds the parts'
    rows ``s, s + 1, ...`` consecutively, as one ``DahlArmVecEnv`` of all rows would.
    """

    def __init__(self, parts: Sequence[DahlArmVecEnv]) -> None:
        parts = list(parts)
        if not parts:
            raise ValueError("MixedVecEnv needs at least one part")
        first = parts[0]
        for p in parts[1:]:
            if (
                p.observation_space != first.observation_space
                or p.action_space != first.action_space
            ):
                raise ValueError(
                    "the parts of a MixedVecEnv must have the same observation and action spaces"
                )
        self.parts = parts
        self._bounds = np.cumsum([0] + [p.num_envs for p in parts])
        super().__init__(int(self._bounds[-1]), first.observation_space, first.action_space)

    @property
    def core(self):
        """The first part's :class:`dahl_gym.envs.core.ArmBatch` (gains, action period)."""
        return self.parts[0].core

    def _slices(self):
        return [slice(int(a), int(b)) for a, b in zip(self._bounds[:-1], self._bounds[1:])]

    def seed(self, seed: int | None = None):
        for part, sl in zip(self.parts, self._slices()):
            part.seed(None if seed is None else seed + sl.start)
        return [None if seed is None else seed + i for i in range(self.num_envs)]

    def reset(self) -> VecEnvObs:
        obs = np.concatenate([p.reset() for p in self.parts])
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions).reshape(self.num_envs, -1)
        for part, sl in zip(self.parts, self._slices()):
            part.step_async(actions[sl])

    def step_wait(self) -> VecEnvStepReturn:
        results = [p.step_wait() for p in self.parts]
        obs = np.concatenate([r[0] for r in results])
        rewards = np.concatenate([r[1] for r in results])
        dones = np.concatenate([r[2] for r in results])
        infos = [info for r in results for info in r[3]]
        return obs, rewards, dones, infos

    def close(self) -> None:
        for p in self.parts:
            p.close()

    def _part_indices(self, indices: VecEnvIndices):
        for i in self._get_indices(indices):
            k = int(np.searchsorted(self._bounds, i, side="right") - 1)
            yield self.parts[k], i - int(self._bounds[k])

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [img for p in self.parts for img in p.get_images()]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [part.get_attr(attr_name, [j])[0] for part, j in self._part_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        by_part: dict[int, tuple[DahlArmVecEnv, list[int]]] = {}
        for part, j in self._part_indices(indices):
            by_part.setdefault(id(part), (part, []))[1].append(j)
        for (
            part,
            rows,
        ) in by_part.values():  # each part once, with its rows (it refuses a strict subset)
            part.set_attr(attr_name, value, rows)

    def env_method(
        self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs
    ) -> list[Any]:
        pairs = list(self._part_indices(indices))
        by_part: dict[int, tuple[DahlArmVecEnv, list[int]]] = {}
        for part, j in pairs:
            by_part.setdefault(id(part), (part, []))[1].append(j)
        results = {key: part.env_method(method_name, *method_args, indices=rows, **method_kwargs)[0]
                   for key, (part, rows) in by_part.items()}  # fmt: skip
        return [results[id(part)] for part, _ in pairs]

    def env_is_wrapped(
        self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None
    ) -> list[bool]:
        return [False for _ in self._get_indices(indices)]


def parse_mixture(spec: str, num_envs: int) -> list[tuple[str, int]]:
    """``"lab:3,paper:1"`` -> ``[("lab", 3), ("paper", 1)]``; a plain name takes every row.

    Each entry is ``SCENARIO[:ROWS]`` (a name or a scenario file); entries without a row
    count share the rows left by the others equally. The rows must add up to
    ``num_envs``. Raises ``ValueError`` naming the problem.
    """
    entries = [e.strip() for e in str(spec).split(",")]
    if any(not e for e in entries):
        raise ValueError(
            f"scenario mixture {spec!r}: an empty entry (expected e.g. 'lab:3,paper:1')"
        )
    parsed: list[tuple[str, int | None]] = []
    for e in entries:
        name, sep, rows = e.rpartition(":")
        if sep and rows.isdigit():
            if int(rows) < 1:
                raise ValueError(
                    f"scenario mixture {spec!r}: {e!r} has no rows (counts must be >= 1)"
                )
            parsed.append((name, int(rows)))
        else:
            parsed.append((e, None))
    fixed = sum(r for _, r in parsed if r is not None)
    free = [i for i, (_, r) in enumerate(parsed) if r is None]
    left = num_envs - fixed
    if free:
        if left < len(free):
            raise ValueError(
                f"scenario mixture {spec!r}: {num_envs} rows (n_envs) are too few for it"
            )
        share, extra = divmod(left, len(free))
        for k, i in enumerate(free):
            parsed[i] = (parsed[i][0], share + (1 if k < extra else 0))
    elif fixed != num_envs:
        raise ValueError(
            f"scenario mixture {spec!r} has {fixed} rows but n_envs is {num_envs}; make them agree"
        )
    return [(name, int(rows)) for name, rows in parsed]
