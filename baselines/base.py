"""What every controller shares: the sample interface and the model-based terms.

A controller is a small discrete-time system (python-control style): ``reset`` it,
then call :meth:`Controller.step` once per sample with what a real rig measures
(the reference sample, encoder q, velocity qdot) and get the torque back. It never
sees the plant's bristle state.
"""

from __future__ import annotations

import math
from abc import abstractmethod
from functools import partial
from typing import Any, ClassVar

import numpy as np
from numba import njit

from dahl_gym.controller import AbstractController
from dahl_gym.dynamics import _coriolis_times, _gravity, _inertia, as_batch
from dahl_gym.params import SAMPLE_PERIOD, ArmParams, DahlParams

#: Column layout of the flat measurement vector accepted by :meth:`Controller.predict`.
MEASUREMENT_FIELDS = ("w_d1", "w_d2", "wdot_d1", "wdot_d2", "q1", "q2", "qdot1", "qdot2")


@njit(cache=True, inline="always")
def _model_torque(arm, q1, q2, qd1, qd2, acc1, acc2, c1, c2):
    """``M(q) acc + C(q, qdot) c + g(q)`` with the controller's model, Nm."""
    m11, m12, m22 = _inertia(arm, q2)
    cc1, cc2 = _coriolis_times(arm, q2, qd1, qd2, c1, c2)
    g1, g2 = _gravity(arm, q1, q2)
    return m11 * acc1 + m12 * acc2 + cc1 + g1, m12 * acc1 + m22 * acc2 + cc2 + g2


def _gain(name: str, value, *, positive: bool = False) -> np.ndarray:
    """A diagonal gain given as a pair (or a scalar for both joints), validated."""
    arr = np.array(np.broadcast_to(np.asarray(value, dtype=np.float64), (2,)))
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"gain {name} must be finite, got {value!r}")
    if np.any(arr < 0) or (positive and np.any(arr <= 0)):
        raise ValueError(f"gain {name} must be {'> 0' if positive else '>= 0'}, got {value!r}")
    return arr


class Controller(AbstractController):
    """Base class of the four baselines (and of anything that acts like one): an
    :class:`~dahl_gym.controller.AbstractController` with a model.

    Args:
        arm: the controller's rigid-body model (the paper's by default).
        friction: the controller's friction model (the paper's Dahl numbers by default).
        dt: sample period in s (the paper's 1 ms).

    Subclasses set ``name``, ``state_size`` and implement :meth:`_step`.
    """

    name: ClassVar[str]
    state_size: ClassVar[int]

    def __init__(
        self,
        arm: ArmParams = ArmParams(),
        friction: DahlParams = DahlParams(),
        dt: float = SAMPLE_PERIOD,
    ):
        if not isinstance(arm, ArmParams) or not isinstance(friction, DahlParams):
            raise TypeError("arm must be ArmParams and friction DahlParams")
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt}")
        self.arm, self.friction, self.dt = arm, friction, float(dt)
        self._arm = arm.as_array()
        self._friction = friction.as_array()
        self.reset(1)

    # --- the sample interface -------------------------------------------------
    def reset(self, num_envs: int | None = None, mask=None) -> None:
        """Zero the internal state (integrators, observers).

        num_envs: new batch size (default: keep). mask: (num_envs,) bool, reset only
        those rows (used at episode boundaries of a batch).
        """
        if num_envs is not None:
            if int(num_envs) != num_envs or num_envs < 1:
                raise ValueError(f"num_envs must be a positive integer, got {num_envs}")
            self.num_envs = int(num_envs)
            self.state = np.zeros((self.num_envs, self.state_size))
        elif mask is None:
            self.state[...] = 0.0
        if mask is not None:
            mask = np.asarray(mask, dtype=bool)
            if mask.shape != (self.num_envs,):
                raise ValueError(f"mask must have shape ({self.num_envs},), got {mask.shape}")
            self.state[mask] = 0.0

    def step(self, w_d, wdot_d, q, qdot) -> np.ndarray:
        """One sample: desired velocity w_d (rad/s), its derivative wdot_d (rad/s^2),
        measured q (rad) and qdot (rad/s), each (n, 2). Returns torque (n, 2) Nm."""
        args = [
            as_batch(x, name)
            for x, name in ((w_d, "w_d"), (wdot_d, "wdot_d"), (q, "q"), (qdot, "qdot"))
        ]
        for arr, name in zip(args, ("w_d", "wdot_d", "q", "qdot")):
            if arr.shape[0] != self.num_envs:
                raise ValueError(
                    f"{name} has {arr.shape[0]} rows but the controller was reset for {self.num_envs}"
                )
        torque = np.empty((self.num_envs, 2))
        self._step(*args, torque)
        return torque

    def step_into(self, w_d: np.ndarray, wdot_d: np.ndarray, q: np.ndarray, qdot: np.ndarray,
                  out: np.ndarray) -> None:  # fmt: skip
        """The loops' fast path (see :meth:`dahl_gym.controller.AbstractController.step_into`):
        :meth:`_step` on inputs the caller guarantees, nothing checked or allocated."""
        self._step(w_d, wdot_d, q, qdot, out)

    @abstractmethod
    def _step(
        self, w_d: np.ndarray, wdot_d: np.ndarray, q: np.ndarray, qdot: np.ndarray, out: np.ndarray
    ) -> None:
        """Fill ``out`` (n, 2) with the torque and advance ``self.state``; inputs are checked."""

    # --- SB3 compatibility -----------------------------------------------------
    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """SB3-style ``predict`` on the flat measurement vector.

        observation: (n, 8) or (8,) with columns :data:`MEASUREMENT_FIELDS`.
        episode_start: (n,) bool; rows that start an episode are reset first.
        Returns (torque (n, 2) Nm, None).
        """
        obs = np.asarray(observation, dtype=np.float64)
        single = obs.ndim == 1
        obs = obs.reshape(1, -1) if single else obs
        if obs.ndim != 2 or obs.shape[1] != len(MEASUREMENT_FIELDS):
            raise ValueError(
                f"observation must have shape (n, {len(MEASUREMENT_FIELDS)}), got {np.shape(observation)}"
            )
        if obs.shape[0] != self.num_envs:
            self.reset(obs.shape[0])
        if episode_start is not None:
            self.reset(mask=np.asarray(episode_start, dtype=bool).reshape(self.num_envs))
        torque = self.step(obs[:, 0:2], obs[:, 2:4], obs[:, 4:6], obs[:, 6:8])
        return (torque[0] if single else torque), None

    def gains(self) -> dict[str, list[float]]:
        """The controller's gains as plain lists (for results files and exports), and its
        ``model`` (plain values) when it is not the paper's, so ``make_controller(name,
        **gains())`` rebuilds the same controller (an exported residual policy's base)."""
        from dahl_gym.identification.model_file import model_of_controller

        out = {k[3:]: v.tolist() for k, v in vars(self).items() if k.startswith("_g_")}
        model = model_of_controller(self.arm, self.friction)
        if model is not None:
            out["model"] = model
        return out

    def __repr__(self) -> str:
        gains = ", ".join(f"{k}={v}" for k, v in self.gains().items())
        return f"{type(self).__name__}({gains})"


class KernelController(Controller):
    """A baseline whose sample is one compiled kernel,
    ``kernel(arm, friction, *gains, dt, state, w_d, wdot_d, q, qdot, out)``.

    Subclasses set ``kernel`` (a ``staticmethod`` of the numba function) and pass their
    validated gains, in the kernel's order, as ``gains``; ``model`` is
    :class:`Controller`'s ``arm``, ``friction`` and ``dt``.
    """

    kernel: ClassVar[Any]

    def __init__(self, gains: dict[str, np.ndarray], **model) -> None:
        for name, value in gains.items():
            setattr(self, f"_g_{name}", value)  # read back by gains()
        super().__init__(**model)
        # Bound once: the model and gains never change; the state may be swapped (ResidualControl).
        self._kernel_call = partial(
            self.kernel, self._arm, self._friction, *gains.values(), self.dt
        )

    def _step(self, w_d, wdot_d, q, qdot, out):
        self._kernel_call(self.state, w_d, wdot_d, q, qdot, out)
