"""Gymnasium environments of the arm: direct torque and residual on a baseline.

Single envs (:class:`DahlArmTorqueEnv`, :class:`DahlArmResidualEnv`), their vector
counterparts and the SB3 adapter (``agents.vec_env``) are views of one batch-first core,
:class:`dahl_gym.envs.core.ArmBatch`. ``import dahl_gym`` registers the ids in
:data:`ENV_IDS`; see ``docs/envs.md``.
"""

from __future__ import annotations

import importlib

from .registration import ENV_IDS, register_envs

# The env classes load on first use (PEP 562), so ``import dahl_gym`` (which registers the
# ids) does not import the env modules: a deployed controller never loads them.
_LAZY = {
    "DahlArmResidualEnv": "residual_env",
    "DahlArmTorqueEnv": "torque_env",
    "DahlArmResidualVectorEnv": "vector_env",
    "DahlArmTorqueVectorEnv": "vector_env",
    "MeasurementObservation": "measurement",
}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["ENV_IDS", "register_envs", *_LAZY]
