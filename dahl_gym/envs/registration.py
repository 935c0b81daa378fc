"""Gymnasium ids of the arm environments, registered by ``import dahl_gym``.

Each id has an ``entry_point`` (the single env, for ``gym.make``) and a
``vector_entry_point`` (the batched env over the same core, for ``gym.make_vec``);
``max_episode_steps`` makes the episodes 10 s at the default action period.
"""

from __future__ import annotations

import gymnasium as gym

# id -> (single env, vector env, max_episode_steps, kwargs)
_SPECS = {
    "DahlArmTorque-v0": ("DahlArmTorqueEnv", "DahlArmTorqueVectorEnv", 10_000, {}),
    "DahlArmResidual-v0": ("DahlArmResidualEnv", "DahlArmResidualVectorEnv", 1_000, {}),
}

#: Every registered id (tests and ``dahl-gym check`` iterate over these).
ENV_IDS: tuple[str, ...] = tuple(_SPECS)

_MODULES = {
    "DahlArmTorqueEnv": "dahl_gym.envs.torque_env",
    "DahlArmResidualEnv": "dahl_gym.envs.residual_env",
    "DahlArmTorqueVectorEnv": "dahl_gym.envs.vector_env",
    "DahlArmResidualVectorEnv": "dahl_gym.envs.vector_env",
}


def register_envs() -> None:
    """Register every id in :data:`ENV_IDS` (idempotent)."""
    for env_id, (single, vector, max_steps, kwargs) in _SPECS.items():
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id,
            entry_point=f"{_MODULES[single]}:{single}",
            vector_entry_point=f"{_MODULES[vector]}:{vector}",
            max_episode_steps=max_steps,
            kwargs=dict(kwargs),
        )
