"""A classical reference for the residual policies: a baseline plus disturbance-observer
compensation, ``tau = tau_base - gain * d_hat``.

``d_hat`` is :class:`dahl_gym.disturbance.DisturbanceObserver` (the baseline's own model),
the very estimate a residual policy observes with ``observe_disturbance=True``. The
correction goes through the residual policies' own component
(:class:`dahl_gym.residual.ResidualControl`): a "policy" whose action is
``-gain * d_hat / bound``, updated every ``action_period`` samples (default 2 ms), held in
between and clipped to the bound ``residual_scale`` x the torque limit (defaults from
:mod:`dahl_gym.defaults`: 0.2 x (15, 4) Nm, the residual policies' training default). So
``"pd-dahl+dob"`` is exactly the residual env fed ``-d_hat`` (tested); a policy that
beats it has learned more than the observer gives.

The observer and the update are options (docs/classical.md): ``observer_bandwidth`` K_O
and ``filter_bandwidth`` K_F (1/s, default 140 and 166.5) and ``action_period`` P (samples
of 1 ms, default 2): the tuning rule's choice on the project's validation set with the
paper's model (:mod:`dahl_gym.defaults`; the earlier 50, 50, 10 is
``make_controller("pd-dahl+dob", **LEGACY_DOB)``). ``dahl-gym tune-classical`` chooses them
on validation rigs and writes them into a model file's ``dob:`` section, which
``make_controller("pd-dahl+dob", model=FILE)`` then uses. The residual env's
``compensate_disturbance`` with ``compensation_period=P`` and the same bandwidths has
action 0 equal to this controller, bit for bit (tested).

>>> from baselines import make_controller
>>> ctrl = make_controller("pd-dahl+dob")     # or DisturbanceCompensated(make_controller("pd-dahl"))
>>> tuned = make_controller("pd-dahl+dob", observer_bandwidth=150, filter_bandwidth=150, action_period=1)
"""

from __future__ import annotations

import numpy as np

from dahl_gym.defaults import (
    DOB_ACTION_PERIOD,
    DOB_FILTER_BANDWIDTH,
    DOB_OBSERVER_BANDWIDTH,
    RESIDUAL_SCALE,
    TORQUE_LIMIT,
)

from .base import Controller
from .residual import ResidualBaseline

DOB_SUFFIX = "+dob"


class DisturbanceCompensated(ResidualBaseline):
    """``base`` + the held, bounded ``-gain * d_hat`` (see the module docstring).

    Args:
        base: the controller to wrap (its model feeds the observer).
        gain: fraction of the estimate compensated (default 1).
        action_period: samples between updates of the correction (default 2).
        residual_scale, torque_limit: the bound, ``residual_scale * torque_limit`` Nm.
        observer_bandwidth: K_O, 1/s (default 140). filter_bandwidth: K_F, 1/s (default 166.5).
        velocity_lag: (2,) s, the measured velocity's lag compensated from the reference
            (default None: none; :class:`dahl_gym.residual.ResidualControl`).

    The defaults are :data:`dahl_gym.defaults.DOB_OBSERVER_BANDWIDTH` etc., chosen by the
    tuning rule on the validation set; the earlier (50, 50, 10) is ``LEGACY_DOB``.
    """

    def __init__(self, base: Controller, gain: float = 1.0, action_period: int = DOB_ACTION_PERIOD,
                 residual_scale: float = RESIDUAL_SCALE, torque_limit=TORQUE_LIMIT,
                 observer_bandwidth: float = DOB_OBSERVER_BANDWIDTH,
                 filter_bandwidth: float = DOB_FILTER_BANDWIDTH, velocity_lag=None) -> None:  # fmt: skip
        if not isinstance(base, Controller):
            raise TypeError(f"base must be a Controller, got {base!r}")
        if not (np.isfinite(gain) and gain >= 0):
            raise ValueError(f"gain must be a number >= 0, got {gain!r}")
        self.gain = float(gain)
        self.name = base.name + DOB_SUFFIX
        self._act = np.zeros((1, 2))
        super().__init__(base, residual_scale, torque_limit, action_period, observer=True,
                         observer_bandwidth=observer_bandwidth, filter_bandwidth=filter_bandwidth,
                         velocity_lag=velocity_lag)  # fmt: skip

    @property
    def observer_bandwidth(self) -> float:
        """K_O, 1/s."""
        return self.control.observer.observer_bandwidth

    @property
    def filter_bandwidth(self) -> float:
        """K_F, 1/s."""
        return self.control.observer.filter_bandwidth

    @property
    def velocity_lag(self) -> tuple[float, float] | None:
        """The velocity lag compensated, (2,) s, or None."""
        return self.control.velocity_lag

    @property
    def base(self) -> Controller:
        return self.baseline

    @property
    def bound(self) -> np.ndarray:
        """The correction's bound, (2,) Nm."""
        return self.action_scale

    def _action(self, w_d, wdot_d, q, qdot) -> np.ndarray:
        d = self.control.disturbance
        if self._act.shape != d.shape:
            self._act = np.zeros(d.shape)
        # -gain * d_hat / bound, into a buffer (no allocation per sample at action_period 1)
        np.multiply(d, -self.gain, out=self._act)
        return np.divide(self._act, self.action_scale, out=self._act)

    def gains(self) -> dict:
        lag = {} if self.velocity_lag is None else {"velocity_lag": list(self.velocity_lag)}
        return {**self.baseline.gains(), "dob_gain": [self.gain], "action_period": [float(self.action_period)],
                "observer_bandwidth": [self.observer_bandwidth], "filter_bandwidth": [self.filter_bandwidth], **lag}  # fmt: skip

    def dob_options(self) -> dict:
        """The options that rebuild this correction: ``make_controller(base name + "+dob", **them)``."""
        lag = {} if self.velocity_lag is None else {"velocity_lag": list(self.velocity_lag)}
        return {"observer_bandwidth": self.observer_bandwidth, "filter_bandwidth": self.filter_bandwidth,
                "action_period": self.action_period, **lag}  # fmt: skip

    def __repr__(self) -> str:
        return (f"DisturbanceCompensated({self.baseline!r}, gain={self.gain}, K_O={self.observer_bandwidth:g}, "
                f"K_F={self.filter_bandwidth:g}, action_period={self.action_period}"
                + ("" if self.velocity_lag is None else f", velocity_lag={list(self.velocity_lag)}") + ")")  # fmt: skip
