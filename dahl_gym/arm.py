"""The one sample interface for everything that holds an arm.

The simulated rig (:class:`dahl_gym.rig.Rig`, batch-first), the UDP link to
``dahl-gym serve`` (:class:`dahl_gym.hardware.client.UdpArm`: the emulator or a real
driver) and any future driver implement :class:`Arm`. Trials
(:func:`dahl_gym.runner.run_trial`), the envs, evaluation and ``dahl-gym run`` take an
``Arm`` (or a spec string resolved by :func:`dahl_gym.arms.open_arm`, beside the
implementations, the one place that knows the schemes; this module imports none)::

    arm = open_arm("lab", num_envs=4)               # or open_arm("udp://127.0.0.1:5005")
    m = arm.reset(seed=0)                           # sample 0: a Measurement
    for k in range(10_000):
        torque = controller.step(w_d[k], wdot_d[k], m.q, m.qdot)   # (n, 2) Nm
        arm.apply(torque)                           # held over [t_k, t_k+1)
        m = arm.measure()                           # sample k + 1
    arm.close()

Loops that must not allocate read :attr:`Arm.current` instead of :meth:`Arm.measure`:
the same measurement, in the arm's own arrays, updated in place by every ``apply`` (so
read it at once). From a ``reset`` to the next one an arm keeps the same array objects,
so a loop may bind ``current.q``, ``.qdot``, ``.true_qdot`` once after each reset.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, replace

import numpy as np

from .params import SAMPLE_PERIOD

#: Measurement flag bit: the measurement carries the plant's truth (simulator, emulator).
MEAS_TRUTH = 0x1
MEAS_HELD = 0x2  # the torque over the previous period was an older command, held (a real-time miss)


class ArmError(RuntimeError):
    """The arm cannot continue (no server, a timeout, a refused request)."""


class ArmFault(ArmError):
    """The arm side latched a fault (watchdog, e-stop, trip, shutdown): torque is zero.

    ``fault`` is a :class:`~dahl_gym.hardware.protocol.Fault` (an int here, so this module
    needs no hardware import); clear it with ``arm.clear_fault()``, then ``reset()`` again.
    """

    def __init__(self, fault: int, message: str = "") -> None:
        try:
            from .hardware.protocol import Fault

            fault = Fault(fault)
            name = fault.name
        except (ImportError, ValueError):
            name = str(int(fault))
        super().__init__(message or f"the arm side latched fault {name}")
        self.fault = fault
        self.fault_name = name  # the Fault's name (its number if unknown)


@dataclass(frozen=True)
class Measurement:
    """What an arm gives at one sample, batch-first (n rows; n = 1 for a real arm).

    sample: (n,) int64, k since the episode's reset; time: (n,) s since the reset (k h on
    the simulator and in lockstep, the arm side's clock in real time).
    q: (n, 2) rad and qdot: (n, 2) rad/s, measured.
    applied_torque: (n, 2) Nm, the torque held over the previous period (0 at sample 0).
    state, fault, flags: (n,) int, the arm side's
    :class:`~dahl_gym.hardware.protocol.State`, :class:`~dahl_gym.hardware.protocol.Fault`
    and ``MEAS_*`` bits (a simulated rig: ARMED, no fault, :data:`MEAS_TRUTH`).
    true_q, true_qdot: (n, 2) the plant's truth when the arm knows it (simulator,
    emulator), else None. L2_T is scored on :attr:`scoring_qdot`.
    encoder_counts: (n, 2) int64 counts as the encoders gave them, or None where q is
    the counts times ``resolution`` ((n, 2) rad per count, 0 for ideal sensing);
    :attr:`counts` gives them either way.
    """

    sample: np.ndarray
    time: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    applied_torque: np.ndarray
    state: np.ndarray
    fault: np.ndarray
    flags: np.ndarray
    true_q: np.ndarray | None = None
    true_qdot: np.ndarray | None = None
    encoder_counts: np.ndarray | None = None
    resolution: np.ndarray | None = None

    @property
    def scoring_qdot(self) -> np.ndarray:
        """The velocity the metric uses: the truth if known, else the measurement, (n, 2) rad/s."""
        return self.true_qdot if self.true_qdot is not None else self.qdot

    @property
    def scoring_q(self) -> np.ndarray:
        """The position of the record: the truth if known, else the measurement, (n, 2) rad."""
        return self.true_q if self.true_q is not None else self.q

    @property
    def counts(self) -> np.ndarray:
        """Encoder counts (n, 2) int64 (for ideal sensing: q at the default encoder resolution)."""
        if self.encoder_counts is not None:
            return self.encoder_counts
        from .defaults import ENCODER_COUNTS

        default = 2 * np.pi / np.asarray(ENCODER_COUNTS, dtype=np.float64)
        res = (
            default
            if self.resolution is None
            else np.where(self.resolution > 0, self.resolution, default)
        )
        return np.rint(self.q / res).astype(np.int64)

    def copy(self) -> Measurement:
        """A measurement with arrays of its own (for one taken from :attr:`Arm.current`)."""
        return replace(
            self, **{k: (None if v is None else np.array(v)) for k, v in vars(self).items()}
        )


class Arm(ABC):
    """An arm (or a batch of simulated ones) stepped at a fixed period.

    Attributes: ``num_envs`` (rows), ``dt`` (s), ``name`` (for tables and logs),
    ``knows_truth`` (measurements carry the plant's truth), ``current`` (the latest
    :class:`Measurement` in the arm's own arrays; see the module docstring),
    ``lockstep`` (the arm side steps only when commanded: a run is reproducible),
    ``armed`` (an arm side's episode is running, :meth:`disarm` ends it), ``bristle_state``
    (the plant's Dahl bristle states z (n, 2) rad when the arm knows them, else None).
    The optional ones default to what a simulated arm has (False, False, None), and
    :meth:`disarm` and :meth:`close` are no-ops, so callers never probe for them.
    """

    num_envs: int = 1
    dt: float = SAMPLE_PERIOD
    name: str = "arm"
    knows_truth: bool = False
    lockstep: bool = False
    armed: bool = False
    bristle_state: np.ndarray | None = None
    current: Measurement

    @abstractmethod
    def reset(self, q0=None, seed=None, mask=None, periods: int | None = None) -> Measurement:
        """Start an episode at rest at ``q0`` ((2,) or (n, 2) rad, default 0); return sample 0.

        seed: the simulated rig's draws and noise: an int or a numpy Generator for the
        reset rows together, or a sequence with one per reset row (row i's draws then
        come from its own seed only); None: the arm's current generator (a real arm
        ignores it). mask: (n,) bool, reset only those rows (batched arms).
        periods: the episode's length if known (a real-time arm side ends it by itself).
        """

    def measure(self) -> Measurement:
        """The measurement at the current sample (after the last ``apply``), arrays of its own."""
        return self.current.copy()

    @abstractmethod
    def apply(self, torque) -> np.ndarray:
        """Command ``torque`` (n, 2) Nm for the current period; return the torque applied
        over it (n, 2) Nm (after limits, amplifier, delay). Advances one sample."""

    def apply_into(self, torque: np.ndarray) -> np.ndarray:
        """:meth:`apply` for a caller that passes a C-contiguous float64 (n, 2) array and
        reads the result at once (an arm may return its own buffer); the loops' fast path."""
        return self.apply(torque)

    def episode_stats(self) -> dict:
        """Timing and packet statistics of the current (or last) episode; {} if none."""
        return {}

    def disarm(self) -> dict:
        """End the episode now (zero torque on an arm side) and return :meth:`episode_stats`;
        a simulated arm has nothing to end."""
        return self.episode_stats()

    def close(self) -> None:
        """Stop (zero torque) and release the arm."""

    def __enter__(self) -> Arm:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
