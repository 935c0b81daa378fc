"""A classical reference for the residual policies: a baseline plus disturbance-observer
compensation, ``tau = tau_base - gain * d_hat``.

``d_hat`` is :class:`dahl_gym.disturbance.DisturbanceObserver` (the baseline's own model),
the very estimate a residual policy observes with ``observe_disturbance=True``. The
correction is shaped like a residual policy's action: updated every ``action_period``
samples (default 10 ms) and held in between, clipped to ``residual_scale`` times the
torque limit (default 0.2 x (15, 4) Nm, the training default of the residual policies). So ``"pd-dahl+dob"`` is what a residual policy
would do if it had learned exactly ``-d_hat``; a policy that beats it has learned more
than the observer gives.

>>> from baselines import make_controller
>>> ctrl = make_controller("pd-dahl+dob")     # or DisturbanceCompensated(make_controller("pd-dahl"))
"""

from __future__ import annotations

import numpy as np

from dahl_gym.disturbance import DisturbanceObserver

from .base import Controller

DOB_SUFFIX = "+dob"
_HELD = slice(0, 2)  # held correction, Nm
_K = 2  # samples since reset
_PREV = slice(3, 5)  # torque commanded at the previous sample, Nm


class DisturbanceCompensated(Controller):
    """``base`` + the held, bounded ``-gain * d_hat`` (see the module docstring).

    Args:
        base: the controller to wrap (its model feeds the observer).
        gain: fraction of the estimate compensated (default 1).
        action_period: samples between updates of the correction (default 10).
        residual_scale, torque_limit: the bound, ``residual_scale * torque_limit`` Nm
            (default 0.2 x (15, 4), as the residual policies are trained with).

    ``state`` columns: held correction (2, Nm), sample counter (1), previous commanded
    torque (2, Nm).
    """

    state_size = 5

    def __init__(self, base: Controller, gain: float = 1.0, action_period: int = 10, residual_scale: float = 0.2,
                 torque_limit=(15.0, 4.0)) -> None:  # fmt: skip
        if not isinstance(base, Controller):
            raise TypeError(f"base must be a Controller, got {base!r}")
        if not (np.isfinite(gain) and gain >= 0):
            raise ValueError(f"gain must be a number >= 0, got {gain!r}")
        if int(action_period) != action_period or action_period < 1:
            raise ValueError(f"action_period must be a whole number of samples >= 1, got {action_period!r}")
        bound = float(residual_scale) * np.asarray(torque_limit, dtype=np.float64).reshape(2)
        if not np.all(np.isfinite(bound) & (bound > 0)):
            raise ValueError(f"residual_scale * torque_limit must be > 0, got {bound}")
        self.base, self.gain, self.action_period, self.bound = base, float(gain), int(action_period), bound
        self.name = base.name + DOB_SUFFIX
        self.observer = DisturbanceObserver(base.arm, base.friction, dt=base.dt)
        super().__init__(base.arm, base.friction, base.dt)

    def reset(self, num_envs: int | None = None, mask=None) -> None:
        super().reset(num_envs, mask)
        if hasattr(self, "observer"):
            self.base.reset(num_envs, mask)
            self.observer.reset_like(self.num_envs, mask)

    def _step(self, w_d, wdot_d, q, qdot, out) -> None:
        if self.base.num_envs != self.num_envs:
            self.base.reset(self.num_envs)
        if self.observer.num_envs != self.num_envs:
            self.observer.reset(self.num_envs)
        state = self.state
        d_hat = self.observer._update(q, qdot, state[:, _PREV])  # a strided view: numba takes it without a copy
        self.base._step(w_d, wdot_d, q, qdot, out)
        act = state[:, _K] % self.action_period == 0
        if act.any():
            state[act, _HELD] = np.clip(-self.gain * d_hat[act], -self.bound, self.bound)
        state[:, _K] += 1
        out += state[:, _HELD]
        state[:, _PREV] = out

    def gains(self) -> dict:
        return {**self.base.gains(), "dob_gain": [self.gain], "action_period": [float(self.action_period)]}

    def __repr__(self) -> str:
        return f"DisturbanceCompensated({self.base!r}, gain={self.gain})"
