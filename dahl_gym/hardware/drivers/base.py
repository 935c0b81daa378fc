"""The driver interface and the two drivers without extra dependencies (``docs/hardware.md``).

The server calls a driver from its 1 ms loop only, through five methods:
``enable()``, ``disable()``, ``reset(q0, seed)``, ``read() -> Reading`` and
``write(torque) -> applied``. Two implementations ship:

* :class:`EmulatorDriver`: the simulated rig (:class:`dahl_gym.rig.Rig`) of any scenario;
  ``write`` holds the torque for one period and advances the plant. It also reports the
  plant's true q, qdot (flag ``MEAS_TRUTH``), so a rehearsal scores L2_T exactly as
  ``dahl-gym reproduce`` does.
* :class:`EncoderDriver`: the base of a real driver. A subclass implements four methods
  (``read_counts``, ``write_torque``, ``enable``, ``disable``); counts become angles and a
  backward-difference velocity here. The skeleton in ``docs/hardware.md`` shows one.

The CAN motor drivers (:mod:`.mit_can`, :mod:`.moteus_driver`) live beside this file and
need an extra each; :func:`dahl_gym.hardware.drivers.load_driver` builds any of them.

Drivers take and give plain tuples of two floats (joint 1, joint 2): the loop runs at
1 kHz in Python and one arm is not a batch.
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from typing import NamedTuple

import numpy as np

from ...defaults import ENCODER_COUNTS
from ...params import SAMPLE_PERIOD

Pair = tuple[float, float]
DEFAULT_COUNTS_PER_REVOLUTION = ENCODER_COUNTS  # the motor model's encoders (docs/physics.md)
PIPELINE_WAIT = 0.0001  # s: a CAN driver's pipelined read's longest wait at the tick for a reply


class DriverError(RuntimeError):
    """A driver cannot do what was asked (a refused reset, a board error)."""


class Reading(NamedTuple):
    """One measurement of the arm: what the encoders (and the emulator's truth) say."""

    counts: tuple[int, int]  # raw encoder counts
    q: Pair  # rad
    qdot: Pair  # rad/s
    true_q: Pair | None = None  # rad, emulator only
    true_qdot: Pair | None = None  # rad/s, emulator only


class Driver(ABC):
    """The server's view of an arm. Every method is called from the server loop only.

    ``disable`` must be safe to call at any time and more than once: it is what the
    server calls on a fault, on shutdown and on exit, whatever state the driver is in.
    """

    #: True if the driver can advance on demand (lockstep mode); a real arm cannot.
    supports_lockstep: bool = False

    def describe(self) -> str:
        """A short name for status packets and logs, e.g. ``emulator:paper`` (<= 32 bytes)."""
        return type(self).__name__

    @abstractmethod
    def enable(self) -> None:
        """Power the amplifiers (the torque written so far is zero)."""

    @abstractmethod
    def disable(self) -> None:
        """Zero torque and amplifiers off."""

    def reset(self, q0: Pair | None = None, seed: int | None = None) -> None:
        """Start an episode at rest at ``q0`` (rad). A real arm cannot be moved here: the
        default accepts no ``q0`` at all and only restarts the velocity estimate."""
        if q0 is not None:
            raise DriverError(
                f"{self.describe()} cannot move the arm to q0 = {q0}; move it there, then arm without q0"
            )

    @abstractmethod
    def read(self) -> Reading:
        """The measurement now (the start of the period)."""

    @abstractmethod
    def write(self, torque: Pair) -> Pair:
        """Apply ``torque`` (Nm, already limited by the server) for the period; return
        the torque actually applied (e.g. after the amplifier's own quantisation)."""

    def pipeline(self, on: bool = True) -> None:
        """Let ``write`` return once the command is on its way and the next ``read`` take
        the answer (the CAN drivers: the bus's exchange then overlaps the rest of the
        period instead of following the command). The real-time loop asks for it; the
        default ignores it (a driver whose ``write`` is quick)."""

    def close(self) -> None:
        """Release the hardware (after ``disable``)."""


class CanDriver(Driver):
    """What the two CAN motor drivers (:mod:`.mit_can`, :mod:`.moteus_driver`) share: the
    bookkeeping of a *round* (one command per joint, then each board's reply) and the
    torque check of ``write``.

    A subclass sets ``joints``, ``ids``, ``timeout``, ``max_lost``, ``emulator`` and the
    per-joint lists ``_waiting`` (no reply to the open round yet) and ``_missing`` (no
    valid reply yet), ``_bus`` (the python-can bus of its rounds) and ``_torque`` (the
    boards' last torque, Nm at the joints); it implements ``_take(msg)``, which books one
    received frame and clears the joint's ``_waiting`` / ``_missing``. A joint without a
    valid reply in ``max_lost`` rounds in a row is a :class:`DriverError`.
    """

    #: how a DriverError names a board: ``joint 1 (id 3)``
    id_label = "id"

    def _collect(self, until: float) -> None:
        """Take the open round's replies that are queued and those arriving until ``until``."""
        recv, waiting = self._bus.recv, self._waiting
        while waiting[0] or waiting[1]:
            remaining = until - time.perf_counter()
            msg = recv(remaining if remaining > 0 else 0.0)
            if msg is None:
                return
            self._take(msg)

    def _finish_round(self, wait: bool = True) -> None:
        """Close the open round: its replies queued, and with ``wait`` those arriving until
        the deadline (``timeout`` after the commands); count what is missing."""
        self._collect(self._deadline if wait else 0.0)
        self._open_round = False
        self._count_round(self._missing)

    def _read_pipelined(self) -> None:
        """At the tick, the open round of a pipelined write: its replies, waiting for a
        missing one at most ``PIPELINE_WAIT``. All there: the round is booked. Otherwise
        the last measurement holds (``stale_reads``) and the round stays open: the next
        write takes what came by then and counts the rest lost, so a late write (a held
        command, written at the deadline) costs the next period a measurement one period
        old, never a wait that would make that period late too."""
        self._collect(min(self._deadline, time.perf_counter() + PIPELINE_WAIT))
        if self._waiting[0] or self._waiting[1]:
            self.stale_reads += 1
        else:  # booked without collecting again
            self._open_round = False
            self._count_round(self._missing)

    def _count_round(self, missing) -> None:
        """One round done: joints without a valid reply (``missing``, per joint) are lost,
        ``max_lost`` in a row a DriverError."""
        self.rounds += 1
        for j in (0, 1):
            if missing[j]:
                self.lost_replies[j] += 1
                self._consecutive[j] += 1
                if self._consecutive[j] >= self.max_lost:
                    raise DriverError(
                        f"joint {j + 1} ({self.id_label} {self.ids[j]}): no valid reply for {self._consecutive[j]} consecutive periods"
                    )
            else:
                self._consecutive[j] = 0

    def _limited(self, torque: Pair) -> Pair:
        """``torque`` (Nm at the joints) clipped to each joint's limit; a non-finite entry is
        a DriverError."""
        t1, t2 = torque
        if not (math.isfinite(t1) and math.isfinite(t2)):
            j = 0 if not math.isfinite(t1) else 1
            raise DriverError(f"joint {j + 1}: non-finite torque {torque[j]}")
        l1, l2 = self.joints[0].torque_limit, self.joints[1].torque_limit
        return (
            l1 if t1 > l1 else (-l1 if t1 < -l1 else t1),
            l2 if t2 > l2 else (-l2 if t2 < -l2 else t2),
        )

    @property
    def measured_torque(self) -> Pair:
        """The torque the boards last reported, Nm at the joints."""
        return (self._torque[0], self._torque[1])

    def reset(self, q0: Pair | None = None, seed: int | None = None) -> None:
        """Close an open round; emulated motors: a fresh plant at ``q0`` with ``seed``, a
        real arm: :meth:`Driver.reset` (refuses ``q0``); the lost-reply runs restart."""
        if self._open_round:
            self._finish_round()
        if self.emulator is not None:
            self.emulator.reset(q0, seed)
        else:
            super().reset(q0, seed)
        self._consecutive = [0, 0]


class EmulatorDriver(Driver):
    """The simulated arm of ``scenario`` behind the server (real-time or lockstep).

    Each ``reset`` builds a fresh :class:`~dahl_gym.rig.Rig` with ``rng=seed`` (default 0,
    like :func:`dahl_gym.runner.run_trial`), so a lockstep episode is the simulated
    trial sample for sample. ``write`` advances the plant one period with the torque
    (zero while disabled); ``read`` gives the rig's sensing (its encoders, velocity
    estimate, noise) and the plant's truth.
    """

    supports_lockstep = True

    def __init__(
        self,
        scenario="paper",
        dt: float = SAMPLE_PERIOD,
        substeps: int | None = None,
        seed: int = 0,
    ) -> None:
        from ...plant import DEFAULT_SUBSTEPS
        from ...rig import Rig
        from ...scenarios import get_scenario

        self._rig_type = Rig
        self.scenario = scenario if not isinstance(scenario, str) else get_scenario(scenario)
        self.dt = float(dt)
        self.substeps = DEFAULT_SUBSTEPS if substeps is None else int(substeps)
        self.seed = int(seed)
        self.enabled = False
        self._torque = np.zeros((1, 2))
        self.reset()
        self.rig.apply(self._torque)  # compile / load the kernels now, not at the first deadline
        self.reset()

    def describe(self) -> str:
        return f"emulator:{getattr(self.scenario, 'name', 'custom')}"[:32]

    def reset(self, q0: Pair | None = None, seed: int | None = None) -> None:
        self.rig = self._rig_type(
            self.scenario,
            num_envs=1,
            dt=self.dt,
            substeps=self.substeps,
            rng=self.seed if seed is None else int(seed),
        )
        if q0 is not None:
            self.rig.reset(
                q0=np.asarray(q0, dtype=np.float64), seed=self.seed if seed is None else int(seed)
            )
        self._q, self._qdot = self.rig.sensors.q, self.rig.sensors.qdot
        self._true_q, self._true_qdot = self.rig.plant.q, self.rig.plant.qdot
        resolution = self.rig.sensors.resolution[0]
        self._rad_per_count = tuple(
            float(r) if r > 0 else 2 * math.pi / c
            for r, c in zip(resolution, DEFAULT_COUNTS_PER_REVOLUTION)
        )

    def enable(self) -> None:
        self.enabled = True

    def disable(self) -> None:
        self.enabled = False

    def read(self) -> Reading:
        q, v, tq, tv = self._q[0], self._qdot[0], self._true_q[0], self._true_qdot[0]
        q1, q2 = float(q[0]), float(q[1])
        r1, r2 = self._rad_per_count
        return Reading(
            (int(round(q1 / r1)), int(round(q2 / r2))),
            (q1, q2),
            (float(v[0]), float(v[1])),
            (float(tq[0]), float(tq[1])),
            (float(tv[0]), float(tv[1])),
        )

    def write(self, torque: Pair) -> Pair:
        t = self._torque
        if self.enabled:
            t[0, 0], t[0, 1] = torque
        else:
            t[0, 0] = t[0, 1] = 0.0
        applied = self.rig.apply(t)
        return float(applied[0, 0]), float(applied[0, 1])


class EncoderDriver(Driver):
    """Base of a real arm's driver: incremental encoders in, torque commands out.

    A subclass implements :meth:`read_counts`, :meth:`write_torque`, :meth:`enable` and
    :meth:`disable`. This class turns counts into angles,
    ``q = sign (counts - zero_counts) 2 pi / counts_per_revolution``, and estimates the
    velocity by the backward difference of consecutive readings over the period, with an
    optional first-order low-pass (time constant ``velocity_filter`` s), the way the
    ``difference`` sensing of the lab scenario does. ``write`` passes the torque on
    (sign-corrected) and reports it as applied.
    """

    def __init__(
        self,
        counts_per_revolution: tuple[int, int] = DEFAULT_COUNTS_PER_REVOLUTION,
        zero_counts: tuple[int, int] = (0, 0),
        direction: tuple[int, int] = (1, 1),
        dt: float = SAMPLE_PERIOD,
        velocity_filter: float = 0.0,
    ) -> None:
        if len(counts_per_revolution) != 2 or min(counts_per_revolution) <= 0:
            raise ValueError(
                f"counts_per_revolution must be two positive integers, got {counts_per_revolution!r}"
            )
        if tuple(abs(d) for d in direction) != (1, 1):
            raise ValueError(f"direction must be +1 or -1 per joint, got {direction!r}")
        if not (dt > 0 and velocity_filter >= 0):
            raise ValueError("dt must be > 0 and velocity_filter >= 0 s")
        self.rad_per_count = tuple(
            d * 2 * math.pi / c for d, c in zip(direction, counts_per_revolution)
        )
        self.zero_counts = tuple(int(z) for z in zero_counts)
        self.direction = tuple(int(d) for d in direction)
        self.dt = float(dt)
        self.alpha = 1.0 if velocity_filter == 0 else -math.expm1(-dt / velocity_filter)
        self._last: Pair | None = None
        self._velocity: Pair = (0.0, 0.0)

    # --- what a subclass implements -------------------------------------------------
    @abstractmethod
    def read_counts(self) -> tuple[int, int]:
        """Raw encoder counts of joint 1 and joint 2 (integers, may wrap past 2**31)."""

    @abstractmethod
    def write_torque(self, torque: Pair) -> None:
        """Command the amplifiers: torque in Nm per joint (convert to volts/amps here)."""

    # --- provided ---------------------------------------------------------------------
    def reset(self, q0: Pair | None = None, seed: int | None = None) -> None:
        super().reset(q0, seed)
        self._last = None
        self._velocity = (0.0, 0.0)

    def read(self) -> Reading:
        c1, c2 = self.read_counts()
        counts = (int(c1), int(c2))
        q = (
            (counts[0] - self.zero_counts[0]) * self.rad_per_count[0],
            (counts[1] - self.zero_counts[1]) * self.rad_per_count[1],
        )
        if self._last is None:
            velocity = (0.0, 0.0)  # first sample after a reset: the arm is at rest
        else:
            raw = ((q[0] - self._last[0]) / self.dt, (q[1] - self._last[1]) / self.dt)
            a = self.alpha
            velocity = (
                self._velocity[0] + a * (raw[0] - self._velocity[0]),
                self._velocity[1] + a * (raw[1] - self._velocity[1]),
            )
        self._last, self._velocity = q, velocity
        return Reading(counts, q, velocity)

    def write(self, torque: Pair) -> Pair:
        signed = (torque[0] * self.direction[0], torque[1] * self.direction[1])
        self.write_torque(signed)
        return (float(torque[0]), float(torque[1]))
