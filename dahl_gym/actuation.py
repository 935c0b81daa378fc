"""From the controller's torque command to the torque the motors hold for one period.

Per joint and per 1 ms sample, in this order (each step inert at its default)::

    u = clip(command, -L, L)                        saturation, L = torque_limit (Nm)
    u = clip(round(u / s) * s, -L, L)               DAC, s = 2 L / 2**dac_bits (Nm per LSB)
    applied_k = u_k            (delay = 0)
              | u_{k-1}        (delay = 1: one-sample computation delay; 0 after a reset)

The applied torque is what the plant integrates (zero-order hold over the period) and
what :meth:`dahl_gym.rig.Rig.apply` returns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numba import njit

from .specs import ParameterError, Section, spec_field


@dataclass(frozen=True)
class ActuationParams(Section):
    """Amplifiers, DAC and computation delay (section ``actuation``). Defaults: ideal."""

    section: ClassVar[str] = "actuation"

    torque_limit: tuple[float, float] | None = spec_field(
        None,
        "pair_or_none",
        "Nm",
        "saturation per joint; none (null or omitted) = unlimited; motor model: 15 shoulder, 4 elbow",
        within="(0, inf)",
    )
    dac_bits: int = spec_field(
        0, "int", "bits", "DAC over [-L, L]; 0 = ideal (needs torque_limit)", within="[0, 32]"
    )
    delay: int = spec_field(
        0,
        "int",
        "samples",
        "computation delay: 1 = the torque is applied one sample late",
        within="[0, 1]",
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.dac_bits > 0 and self.torque_limit is None:
            raise ParameterError(
                "actuation.dac_bits: a DAC needs actuation.torque_limit (its range is [-L, L])"
            )


@njit(cache=True, inline="always")
def _all_finite(values):
    """True if every entry of ``values`` (n, 2) is finite (no NaN, no inf)."""
    for i in range(values.shape[0]):
        for j in range(2):
            if not math.isfinite(values[i, j]):
                return False
    return True


@njit(cache=True)
def _actuate(command, limit, dac_step, delay, pending, out):
    """Saturate, quantise and (optionally) delay ``command`` (n, 2) into ``out``.

    Returns False (and changes nothing) if the command has a NaN or inf.
    """
    if not _all_finite(command):
        return False
    for i in range(command.shape[0]):
        for j in range(2):
            u = command[i, j]
            bound = limit[i, j]
            if u > bound:
                u = bound
            elif u < -bound:
                u = -bound
            step = dac_step[i, j]
            if step > 0.0:
                u = min(max(math.floor(u / step + 0.5) * step, -bound), bound)
            if delay[i]:
                out[i, j] = pending[i, j]
                pending[i, j] = u
            else:
                out[i, j] = u
    return True


class Actuators:
    """Torque path of ``num_envs`` rigs, each with its own parameters (see module docstring)."""

    def __init__(self, num_envs: int) -> None:
        n = self.num_envs = int(num_envs)
        self.limit = np.full((n, 2), np.inf)  # Nm
        self.dac_step = np.zeros((n, 2))  # Nm per LSB, 0 = ideal
        self.delay = np.zeros(n, dtype=np.bool_)
        self._pending = np.zeros((n, 2))  # the command waiting one sample (delay = 1)

    def configure(self, rows: np.ndarray, values: dict[str, np.ndarray]) -> None:
        """Set the parameters of ``rows`` (bool (n,)) from ``actuation.*`` per-row arrays."""
        limit = values["actuation.torque_limit"]
        bits = values["actuation.dac_bits"]
        self.limit[rows] = limit
        steps = np.where(
            bits[:, None] > 0, 2.0 * limit / np.exp2(bits.astype(np.float64))[:, None], 0.0
        )
        self.dac_step[rows] = np.where(np.isfinite(steps), steps, 0.0)
        self.delay[rows] = values["actuation.delay"] > 0

    def reset(self, rows: np.ndarray) -> None:
        """Forget the pending (delayed) command of ``rows``: the first applied torque is 0."""
        self._pending[rows] = 0.0

    def apply(self, command: np.ndarray, out: np.ndarray) -> bool:
        """Fill ``out`` (n, 2) Nm with the torque applied for the command (n, 2) Nm.

        Returns False, leaving ``out`` and the delay line unchanged, for a non-finite command.
        """
        return _actuate(command, self.limit, self.dac_step, self.delay, self._pending, out)
