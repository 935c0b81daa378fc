"""Gymnasium environments of the arm: direct torque and residual on a baseline.

Single envs (:class:`DahlArmTorqueEnv`, :class:`DahlArmResidualEnv`), their vector
counterparts and the SB3 adapter (``agents.vec_env``) are views of one batch-first core,
:class:`dahl_gym.envs.core.ArmBatch`. ``import dahl_gym`` registers the ids in
:data:`ENV_IDS`; see ``docs/envs.md``.
"""

from .measurement import MeasurementObservation
from .registration import ENV_IDS, register_envs
from .residual_env import DahlArmResidualEnv
from .torque_env import DahlArmTorqueEnv
from .vector_env import DahlArmResidualVectorEnv, DahlArmTorqueVectorEnv

__all__ = [
    "ENV_IDS",
    "DahlArmResidualEnv",
    "DahlArmResidualVectorEnv",
    "DahlArmTorqueEnv",
    "DahlArmTorqueVectorEnv",
    "MeasurementObservation",
    "register_envs",
]
