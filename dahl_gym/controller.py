"""The one sample interface of a controller: what the loop (:func:`dahl_gym.runner.run_loop`),
the envs and the hardware call, the counterpart of :class:`dahl_gym.arm.Arm`.

:class:`AbstractController` declares the optional hooks as no-ops (as DFKI double_pendulum's
``AbstractController`` does), so the loop calls them on every controller and never probes:
a controller that previews the reference overrides :meth:`~AbstractController.set_reference`,
one with a disturbance observer :meth:`~AbstractController.held_period`. The four baselines
(:class:`baselines.Controller`), the residual controllers and the identification experiments
implement it; this module imports none of them.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np


class AbstractController(ABC):
    """A discrete-time controller of ``num_envs`` rows, one :meth:`step` per sample.

    Subclasses implement :meth:`reset` and :meth:`step`; :meth:`step_into`, the loops'
    unchecked fast path, defaults to :meth:`step`.
    """

    name: str = "controller"
    num_envs: int = 1

    @abstractmethod
    def reset(self, num_envs: int | None = None, mask=None) -> None:
        """Zero the state (of the rows of ``mask`` (n,) only), at a new size ``num_envs``."""

    @abstractmethod
    def step(self, w_d, wdot_d, q, qdot) -> np.ndarray:
        """One sample: w_d rad/s, wdot_d rad/s^2, measured q rad and qdot rad/s, each (n, 2);
        returns the torque (n, 2) Nm. Checks its inputs."""

    def step_into(self, w_d: np.ndarray, wdot_d: np.ndarray, q: np.ndarray, qdot: np.ndarray,
                  out: np.ndarray) -> None:  # fmt: skip
        """:meth:`step` for a caller that passes C-contiguous float64 (n, 2) arrays of the
        controller's size and a torque buffer ``out`` (n, 2), filled here; no checks, no
        allocation in a controller that overrides it (the loops' fast path)."""
        out[...] = self.step(w_d, wdot_d, q, qdot)

    def set_reference(self, w_d, wdot_d=None) -> None:
        """The whole reference before a trial, w_d (T + 1, n, 2) rad/s (and wdot_d): for a
        controller that previews it. Default: ignored."""

    def skip_to(self, k: int) -> None:
        """The loop skipped samples (a real-time arm drained a late period's measurement):
        the next :meth:`step` is sample ``k`` of the trial (counted from the loop's start),
        not the one after the last step. For a controller that indexes a table by the
        sample (a feed-forward, a reference preview). Default: ignored."""

    def held_period(self, applied_torque: np.ndarray) -> None:
        """The arm held an older command over the previous period (``MEAS_HELD``, a real-time
        miss); ``applied_torque`` (n, 2) Nm is what was applied. Called before this sample's
        step. Default: ignored (a controller without an observer of its own torque)."""
