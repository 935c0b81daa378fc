"""Residual RL on the paper's controllers (docs/agents.md).

``agents.controller.ResidualController`` and ``agents.policy_io`` need numpy only (what
the hardware backend loads); ``agents.training`` and ``agents.vec_env`` need the ``rl``
extra (torch, stable-baselines3); ``agents.sweep --ray`` the ``ray`` extra.
"""

from .controller import ResidualController
from .policy_io import EnsemblePolicy, NumpyPolicy, PolicyFileError, load_policy

__all__ = ["EnsemblePolicy", "NumpyPolicy", "PolicyFileError", "ResidualController", "load_policy"]
