"""A baseline plus a held residual, as a controller: the shape of ``+dob`` and of the
deployed residual policies.

:class:`ResidualBaseline` wraps :class:`dahl_gym.residual.ResidualControl` (the component
the residual env steps) in the :class:`~baselines.base.Controller` interface, so
``run_trial``, ``evaluate`` and the hardware run it like any baseline. A subclass says
only what the residual is: :meth:`ResidualBaseline._action`, called every
``action_period`` samples, returns the action in [-1, 1] (units of the bound). Two ship:
:class:`baselines.DisturbanceCompensated` (``-d_hat``) and :class:`agents.ResidualController`
(an exported policy).
"""

from __future__ import annotations

from abc import abstractmethod

import numpy as np

from dahl_gym.defaults import ACTION_PERIOD, RESIDUAL_SCALE, TORQUE_LIMIT
from dahl_gym.disturbance import FILTER_BANDWIDTH, OBSERVER_BANDWIDTH
from dahl_gym.residual import ResidualControl

from .base import Controller


class ResidualBaseline(Controller):
    """``baseline`` + the held residual ``_action(...) * residual_scale * torque_limit``.

    Args:
        baseline: the controller to correct (its model feeds the observer).
        residual_scale: the bound, a fraction of ``torque_limit`` (default
            :data:`dahl_gym.defaults.RESIDUAL_SCALE`).
        torque_limit: (2,) Nm (default :data:`dahl_gym.defaults.TORQUE_LIMIT`).
        action_period: samples between actions (default 10).
        observer: run the disturbance observer (``self.control.disturbance``).
        gate: the mismatch-gate threshold (0: no gate).
        compensate: add the observer's ``-d_hat`` to the residual (the policy corrects
            ``baseline+dob``; :class:`dahl_gym.residual.ResidualControl`).
        ramp: ramp the residual linearly to each new value over the period (not a step).
        observer_bandwidth, filter_bandwidth: the observer's K_O, K_F (1/s; default 50, 50).
        compensation_period: with ``compensate``, samples between refreshes of ``-d_hat``
            (default: ``action_period``); see :class:`dahl_gym.residual.ResidualControl`.
        velocity_lag: (2,) s, the measured velocity's lag compensated from the reference
            (default None: none); see :class:`dahl_gym.residual.ResidualControl`.

    ``state`` columns: xi (2, rad), the integral of the measured velocity error.
    ``control`` is the :class:`~dahl_gym.residual.ResidualControl`.
    """

    state_size = 2

    def __init__(self, baseline: Controller, residual_scale: float = RESIDUAL_SCALE, torque_limit=TORQUE_LIMIT,
                 action_period: int = ACTION_PERIOD, observer: bool = False, gate: float = 0.0,
                 compensate: bool = False, ramp: bool = False, observer_bandwidth: float = OBSERVER_BANDWIDTH,
                 filter_bandwidth: float = FILTER_BANDWIDTH, compensation_period: int | None = None,
                 velocity_lag=None) -> None:  # fmt: skip
        if not isinstance(baseline, Controller):
            raise TypeError(f"baseline must be a Controller, got {baseline!r}")
        self.baseline = baseline
        self.torque_limit = np.array(
            np.broadcast_to(np.asarray(torque_limit, dtype=np.float64), (2,))
        )
        if not (np.isfinite(residual_scale) and residual_scale > 0) or not np.all(
            np.isfinite(self.torque_limit) & (self.torque_limit > 0)
        ):
            raise ValueError(
                f"residual_scale and torque_limit must be > 0, got {residual_scale!r} and {torque_limit!r}"
            )
        self.residual_scale = float(residual_scale)
        self.control = ResidualControl(baseline, self.residual_scale * self.torque_limit, action_period, observer=observer,
                                       gate=gate, compensate=compensate, ramp=ramp, observer_bandwidth=observer_bandwidth,
                                       filter_bandwidth=filter_bandwidth, compensation_period=compensation_period,
                                       velocity_lag=velocity_lag)  # fmt: skip
        super().__init__(baseline.arm, baseline.friction, baseline.dt)

    @property
    def action_period(self) -> int:
        return self.control.action_period

    @property
    def action_scale(self) -> np.ndarray:
        """Nm per unit action, (2,): the residual bound."""
        return self.control.action_scale

    def reset(self, num_envs: int | None = None, mask=None) -> None:
        super().reset(num_envs, mask)
        self.control.reset(self.num_envs if num_envs is not None else None, mask)

    def held_period(self, applied_torque: np.ndarray) -> None:
        """The observer takes the torque the arm held (:meth:`ResidualControl.held_period`)."""
        self.control.held_period(applied_torque)

    def skip_to(self, k: int) -> None:
        """The loop skipped samples (real time): the sample counter, which sets the action
        period's phase and the index a reference preview reads, jumps to ``k`` as the arm's
        sample did (without it a preview lags one sample per skip)."""
        self.control.count[:] = int(k)

    def action(self, w_d, wdot_d, q, qdot) -> np.ndarray:
        """The residual's action (n, 2) of this sample, units of the bound (:meth:`_action`;
        after this sample's step: fine-tuning's final observation)."""
        return self._action(w_d, wdot_d, q, qdot)

    def _step(self, w_d, wdot_d, q, qdot, out) -> None:
        control = self.control
        control.update(w_d, wdot_d, q, qdot)
        due = control.due()
        if due.any():
            control.hold(self._action(w_d, wdot_d, q, qdot), rows=due)
        self.state[:, 0:2] += self.dt * (w_d - qdot)
        control.command(out)

    @abstractmethod
    def _action(self, w_d, wdot_d, q, qdot) -> np.ndarray:
        """The action (n, 2) float64 in units of the bound (clipped to [-1, 1] after), from
        this sample's inputs and ``self.control`` (``base``, ``disturbance``) and ``state``
        (xi before this sample's update). Only the rows that are due are used."""

    def residual_torque(self) -> np.ndarray:
        """The residual being held, (n, 2) Nm."""
        return self.control.held.copy()
