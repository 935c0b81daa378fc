"""A classical reference for the residual policies: a baseline plus disturbance-observer
compensation, ``tau = tau_base - gain * d_hat``.

``d_hat`` is :class:`dahl_gym.disturbance.DisturbanceObserver` (the baseline's own model),
the very estimate a residual policy observes with ``observe_disturbance=True``. The
correction goes through the residual policies' own component
(:class:`dahl_gym.residual.ResidualControl`): a "policy" whose action is
``-gain * d_hat / bound``, updated every ``action_period`` samples (default 10 ms), held in
between and clipped to the bound ``residual_scale`` x the torque limit (defaults from
:mod:`dahl_gym.defaults`: 0.2 x (15, 4) Nm, the residual policies' training default). So
``"pd-dahl+dob"`` is exactly the residual env fed ``-d_hat`` (tested); a policy that
beats it has learned more than the observer gives.

>>> from baselines import make_controller
>>> ctrl = make_controller("pd-dahl+dob")     # or DisturbanceCompensated(make_controller("pd-dahl"))
"""

from __future__ import annotations

import numpy as np

from dahl_gym.defaults import ACTION_PERIOD, RESIDUAL_SCALE, TORQUE_LIMIT

from .base import Controller
from .residual import ResidualBaseline

DOB_SUFFIX = "+dob"


class DisturbanceCompensated(ResidualBaseline):
    """``base`` + the held, bounded ``-gain * d_hat`` (see the module docstring).

    Args:
        base: the controller to wrap (its model feeds the observer).
        gain: fraction of the estimate compensated (default 1).
        action_period: samples between updates of the correction (default 10).
        residual_scale, torque_limit: the bound, ``residual_scale * torque_limit`` Nm.
    """

    def __init__(self, base: Controller, gain: float = 1.0, action_period: int = ACTION_PERIOD,
                 residual_scale: float = RESIDUAL_SCALE, torque_limit=TORQUE_LIMIT) -> None:  # fmt: skip
        if not isinstance(base, Controller):
            raise TypeError(f"base must be a Controller, got {base!r}")
        if not (np.isfinite(gain) and gain >= 0):
            raise ValueError(f"gain must be a number >= 0, got {gain!r}")
        self.gain = float(gain)
        self.name = base.name + DOB_SUFFIX
        super().__init__(base, residual_scale, torque_limit, action_period, observer=True)

    @property
    def base(self) -> Controller:
        return self.baseline

    @property
    def bound(self) -> np.ndarray:
        """The correction's bound, (2,) Nm."""
        return self.action_scale

    def _action(self, w_d, wdot_d, q, qdot) -> np.ndarray:
        return -self.gain * self.control.disturbance / self.action_scale

    def gains(self) -> dict:
        return {**self.baseline.gains(), "dob_gain": [self.gain], "action_period": [float(self.action_period)]}

    def __repr__(self) -> str:
        return f"DisturbanceCompensated({self.baseline!r}, gain={self.gain})"
