"""What the rig's sensors give the controller: encoders and a velocity estimate.

Per joint and per 1 ms sample, in this order (each step inert at its default)::

    x      = q + position_noise * N(0, 1)                 rad, optional noise
    q_meas = round(x / r) * r,   r = 2 pi / encoder_counts  encoder quantisation
    v      = qdot                  (velocity = "ideal": the plant's velocity)
           | (q_meas - q_meas_prev) / h   (velocity = "difference": backward difference)
    v      = v_prev_f + alpha (v - v_prev_f), alpha = 1 - exp(-h / tau)   optional low-pass
    qdot_meas = v + velocity_noise * N(0, 1)              rad/s, optional noise

With ``encoder_counts`` r and ``velocity = "difference"`` and no filter or noise, every
measured velocity is an integer multiple of ``r / h``. At a reset the difference and the
filter restart from the reset sample (the arm is at rest, so the first velocity is 0).

Noise: each row has a 64-bit noise key, drawn from the numpy ``Generator`` that resets
the row, and N(0, 1) sample k of joint j is a counter-based function of (key, k, j)
(splitmix64 + Box-Muller, compiled). So a row's noise depends only on its own key, not
on the other rows of the batch or on how many samples they took.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numba import njit

from .specs import Section, spec_field

VELOCITY_MODES = ("ideal", "difference")


@dataclass(frozen=True)
class SensingParams(Section):
    """Encoders and velocity estimation (section ``sensing``). Defaults: ideal sensing."""

    section: ClassVar[str] = "sensing"

    encoder_counts: tuple[int, int] = spec_field(
        (0, 0),
        "int_pair",
        "counts/rev",
        "encoder resolution; 0 = ideal (no quantisation)",
        within="[0, 1e9]",
        log=True,
    )
    velocity: str = spec_field(
        "ideal",
        "choice",
        "-",
        "'ideal' = the plant's velocity, 'difference' = backward difference of the measured q",
        choices=VELOCITY_MODES,
        randomizable=False,
    )
    velocity_filter_time_constant: float = spec_field(
        0.0, "float", "s", "first-order low-pass on the velocity estimate; 0 = off", within="[0, 1]"
    )
    position_noise: tuple[float, float] = spec_field(
        (0.0, 0.0),
        "pair",
        "rad",
        "std of Gaussian noise added to q before quantisation",
        within="[0, 1]",
    )
    velocity_noise: tuple[float, float] = spec_field(
        (0.0, 0.0),
        "pair",
        "rad/s",
        "std of Gaussian noise added to the velocity estimate",
        within="[0, 100]",
    )


_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX_1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX_2 = np.uint64(0x94D049BB133111EB)
_SECOND = np.uint64(0xD1B54A32D192ED03)


@njit(cache=True, inline="always")
def _splitmix(x):
    x = (x ^ (x >> np.uint64(30))) * _MIX_1
    x = (x ^ (x >> np.uint64(27))) * _MIX_2
    return x ^ (x >> np.uint64(31))


@njit(cache=True, inline="always")
def _standard_normal(key, counter, channel):
    """N(0, 1) number ``channel`` of sample ``counter`` of the stream ``key`` (all uint64)."""
    base = key + (counter * np.uint64(4) + channel) * _GOLDEN
    u1 = (np.float64(_splitmix(base) >> np.uint64(11)) + 1.0) * 2.0**-53  # (0, 1]
    u2 = np.float64(_splitmix(base ^ _SECOND) >> np.uint64(11)) * 2.0**-53
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


def standard_normal(key: int, counter: int, channel: int) -> float:
    """The sensors' N(0, 1) draw for (row key, sample counter, channel 0-3), for tests."""
    return float(_standard_normal(np.uint64(key), np.uint64(counter), np.uint64(channel)))


@njit(cache=True)
def _sense(
    q, qdot, rows, restart, resolution, from_position, alpha, position_std, velocity_std,
    noise_key, counter, dt, last_position, filtered, q_out, qdot_out,
):  # fmt: skip
    """One measurement of the rows where ``rows`` is True; see the module docstring."""
    for i in range(q.shape[0]):
        if not rows[i]:
            continue
        if restart[i]:
            counter[i] = 0
        sample = np.uint64(counter[i])
        key = noise_key[i]
        for j in range(2):
            x = q[i, j]
            if position_std[i, j] > 0.0:
                x += position_std[i, j] * _standard_normal(key, sample, np.uint64(j))
            r = resolution[i, j]
            if r > 0.0:
                x = math.floor(x / r + 0.5) * r
            if from_position[i]:
                v = 0.0 if restart[i] else (x - last_position[i, j]) / dt
            else:
                v = qdot[i, j]
            if alpha[i] < 1.0:
                if not restart[i]:
                    v = filtered[i, j] + alpha[i] * (v - filtered[i, j])
                filtered[i, j] = v
            if velocity_std[i, j] > 0.0:
                v += velocity_std[i, j] * _standard_normal(key, sample, np.uint64(2 + j))
            last_position[i, j] = x
            q_out[i, j] = x
            qdot_out[i, j] = v
        counter[i] += 1


class Sensors:
    """Encoders and velocity estimators of ``num_envs`` rigs, each with its own parameters.

    :meth:`configure` sets the parameters of some rows from per-env arrays (the
    ``sensing.*`` entries of :meth:`dahl_gym.scenarios.Scenario.values`); :meth:`sample`
    takes one measurement. The latest measurement is ``q`` (rad) and ``qdot`` (rad/s),
    each (n, 2).
    """

    def __init__(self, num_envs: int, dt: float) -> None:
        n = self.num_envs = int(num_envs)
        self.dt = float(dt)
        self.resolution = np.zeros((n, 2))  # rad per count, 0 = ideal
        self.from_position = np.zeros(n, dtype=np.bool_)
        self.alpha = np.ones(n)  # low-pass coefficient, 1 = off
        self.position_std = np.zeros((n, 2))
        self.velocity_std = np.zeros((n, 2))
        self.noise_key = np.zeros(n, dtype=np.uint64)  # per-row noise stream, set at reset
        self._counter = np.zeros(n, dtype=np.int64)  # samples since the row's reset
        self._last_position = np.zeros((n, 2))
        self._filtered = np.zeros((n, 2))
        self.q = np.zeros((n, 2))
        self.qdot = np.zeros((n, 2))
        self._every = np.ones(n, dtype=np.bool_)
        self._none = np.zeros(n, dtype=np.bool_)

    def configure(self, rows: np.ndarray, values: dict[str, np.ndarray]) -> None:
        """Set the parameters of ``rows`` (bool (n,)) from ``values``: ``sensing.*`` key ->
        array with one entry per selected row ((k,) or (k, 2))."""
        counts = values["sensing.encoder_counts"].astype(np.float64)
        self.resolution[rows] = np.where(
            counts > 0, 2.0 * np.pi / np.where(counts > 0, counts, 1.0), 0.0
        )
        self.from_position[rows] = values["sensing.velocity"] == "difference"
        tau = values["sensing.velocity_filter_time_constant"]
        self.alpha[rows] = np.where(tau > 0, -np.expm1(-self.dt / np.where(tau > 0, tau, 1.0)), 1.0)
        self.position_std[rows] = values["sensing.position_noise"]
        self.velocity_std[rows] = values["sensing.velocity_noise"]

    def sample(self, q: np.ndarray, qdot: np.ndarray, rows=None, restart=None) -> None:
        """Measure the plant state q (rad), qdot (rad/s) (n, 2) into ``self.q``, ``self.qdot``.

        rows: (n,) bool, only these rows (default all). restart: (n,) bool, rows whose
        difference, filter and noise counter start afresh (after a reset); set their
        ``noise_key`` first.
        """
        rows = self._every if rows is None else rows
        restart = self._none if restart is None else restart
        _sense(
            q, qdot, rows, restart, self.resolution, self.from_position, self.alpha, self.position_std,
            self.velocity_std, self.noise_key, self._counter, self.dt, self._last_position, self._filtered,
            self.q, self.qdot,
        )  # fmt: skip
