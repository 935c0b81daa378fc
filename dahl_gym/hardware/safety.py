"""Arm-side safety: limits, trips, watchdog and the latched fault (``docs/hardware.md``).

The server runs every torque through one :class:`SafetySupervisor`; no client can reach
the driver around it. Per period, in this order:

1. The measurement is checked (:meth:`SafetySupervisor.check_reading`): a non-finite
   value, ``|qdot_i| > velocity_limit_i`` or ``q_i`` outside ``joint_range_i`` trips a
   latched fault.
2. The torque for the period is formed (:meth:`SafetySupervisor.torque`): zero unless
   armed; a fresh valid command is clipped to ``+-torque_limit_i`` and becomes the held
   command; without one the held command is applied again (a deadline miss), and after
   ``watchdog_periods`` consecutive periods without one the torque is zero and the
   WATCHDOG fault is latched in that same period. A non-finite command, whatever path
   it came by, is zero torque and a latched NONFINITE fault.
3. Every value on its way to the driver passes :meth:`SafetySupervisor.output` (zero
   unless armed, non-finite -> zero and a fault, clipped): defence in depth behind 2.

A latched fault (watchdog, e-stop, a trip, a driver error, shutdown) keeps the torque at
zero until the client clears it explicitly (CLEAR_FAULT, refused while the trip
condition still holds) and arms again (ARM): that pair is the re-arm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..defaults import TORQUE_LIMIT, VELOCITY_LIMIT
from .protocol import Fault, Result, State

Pair = tuple[float, float]


def _pair(name: str, value, positive: bool = True) -> Pair:
    try:
        pair = tuple(float(v) for v in value)
    except TypeError:
        pair = (float(value), float(value))
    if len(pair) != 2 or any(math.isnan(v) for v in pair) or (positive and not all(v > 0 for v in pair)):
        raise ValueError(f"{name} must be a pair of numbers{' > 0' if positive else ''} (joint 1, joint 2), got {value!r}")
    return pair  # type: ignore[return-value]


@dataclass(frozen=True)
class SafetyLimits:
    """What the arm side enforces. Defaults: the motor model's peaks (docs/physics.md) and
    limits the paper's trial stays well inside (peak |qdot| 4.3 rad/s, q in [-0.14, 2.23] rad).

    torque_limit: per-joint clip, Nm (finite). velocity_limit: trip on |measured qdot|,
    rad/s. joint_range: ((min1, max1), (min2, max2)) rad, trip outside.
    watchdog_periods: consecutive periods without a valid command before the WATCHDOG
    fault (real-time mode). lockstep_timeout: the same in lockstep mode, s of wall time.
    """

    torque_limit: Pair = TORQUE_LIMIT  # Nm
    velocity_limit: Pair = VELOCITY_LIMIT  # rad/s
    joint_range: tuple[Pair, Pair] = ((-math.pi, math.pi), (-math.pi, math.pi))  # rad
    watchdog_periods: int = 10
    lockstep_timeout: float = 2.0  # s

    def __post_init__(self) -> None:
        torque = _pair("torque_limit", self.torque_limit)
        if not all(math.isfinite(v) for v in torque):
            raise ValueError(f"torque_limit must be finite, got {self.torque_limit!r}")
        object.__setattr__(self, "torque_limit", torque)
        object.__setattr__(self, "velocity_limit", _pair("velocity_limit", self.velocity_limit))
        try:
            ranges = tuple(_pair(f"joint_range[{j}]", r, positive=False) for j, r in enumerate(self.joint_range))
        except TypeError:
            ranges = ()
        if len(ranges) != 2 or not all(lo < hi for lo, hi in ranges):
            raise ValueError(f"joint_range must be ((min1, max1), (min2, max2)) rad with min < max, got {self.joint_range!r}")
        object.__setattr__(self, "joint_range", ranges)
        if isinstance(self.watchdog_periods, bool) or int(self.watchdog_periods) != self.watchdog_periods or self.watchdog_periods < 1:
            raise ValueError(f"watchdog_periods must be a positive integer, got {self.watchdog_periods!r}")
        object.__setattr__(self, "watchdog_periods", int(self.watchdog_periods))
        if not (math.isfinite(self.lockstep_timeout) and self.lockstep_timeout > 0):
            raise ValueError(f"lockstep_timeout must be > 0 s, got {self.lockstep_timeout!r}")

    @property
    def flat_joint_range(self) -> tuple[float, float, float, float]:
        (a, b), (c, d) = self.joint_range
        return (a, b, c, d)


ZERO: Pair = (0.0, 0.0)


class SafetySupervisor:
    """The state machine DISARMED / ARMED / FAULT and the torque of every period."""

    def __init__(self, limits: SafetyLimits = SafetyLimits()) -> None:
        self.limits = limits
        self.state = State.DISARMED
        self.fault = Fault.NONE
        self.fault_detail = ""
        self.held: Pair = ZERO  # the last valid command, clipped
        self.missing = 0  # consecutive periods without a valid command
        self.limited = 0  # periods whose command was clipped (this episode)

    # --- state changes ------------------------------------------------------------
    def arm(self) -> Result:
        if self.state != State.DISARMED:
            return Result.REFUSED
        self.state = State.ARMED
        self.held, self.missing, self.limited = ZERO, 0, 0
        return Result.OK

    def disarm(self) -> None:
        if self.state == State.ARMED:
            self.state = State.DISARMED
        self.held = ZERO

    def trip(self, fault: Fault, detail: str = "") -> None:
        """Latch ``fault`` (the first one is kept until cleared); the torque is zero from now."""
        if self.state != State.FAULT:
            self.fault, self.fault_detail = fault, detail
        self.state = State.FAULT
        self.held = ZERO

    def clear_fault(self, reading=None) -> Result:
        """FAULT -> DISARMED, refused while ``reading`` still trips a limit."""
        if self.state != State.FAULT:
            return Result.OK if self.state == State.DISARMED else Result.REFUSED
        if reading is not None and self.violation(reading) is not None:
            return Result.REFUSED
        self.state, self.fault, self.fault_detail = State.DISARMED, Fault.NONE, ""
        return Result.OK

    # --- per period -----------------------------------------------------------------
    def violation(self, reading) -> tuple[Fault, str] | None:
        """The fault a reading (``q``, ``qdot`` pairs) trips, or None."""
        lim = self.limits
        for j in range(2):
            q, v = reading.q[j], reading.qdot[j]
            if not (math.isfinite(q) and math.isfinite(v)):
                return Fault.NONFINITE, f"joint {j + 1}: q = {q}, qdot = {v}"
            if abs(v) > lim.velocity_limit[j]:
                return Fault.VELOCITY, f"joint {j + 1}: |qdot| = {abs(v):.3f} > {lim.velocity_limit[j]} rad/s"
            lo, hi = lim.joint_range[j]
            if not lo <= q <= hi:
                return Fault.JOINT_RANGE, f"joint {j + 1}: q = {q:.4f} outside [{lo:.4f}, {hi:.4f}] rad"
        return None

    def check_reading(self, reading) -> bool:
        """Trip on a bad reading while armed; True if the arm may continue."""
        if self.state != State.ARMED:
            return self.state != State.FAULT
        bad = self.violation(reading)
        if bad is not None:
            self.trip(*bad)
            return False
        return True

    def torque(self, command: Pair | None) -> tuple[Pair, bool, bool]:
        """The torque for this period from a fresh valid command (or None).

        Returns (torque (Nm, Nm), held, limited): ``held`` when the last command was
        applied again, ``limited`` when the command was clipped.
        """
        if self.state != State.ARMED:
            return ZERO, False, False
        if command is None:
            self.missing += 1
            if self.missing >= self.limits.watchdog_periods:
                self.trip(Fault.WATCHDOG, f"no valid command for {self.missing} periods")
                return ZERO, False, False
            return self.held, True, False
        self.missing = 0
        l1, l2 = self.limits.torque_limit
        t1, t2 = command
        if not (math.isfinite(t1) and math.isfinite(t2)):  # NaN passes the clip's comparisons unchanged
            self.trip(Fault.NONFINITE, f"non-finite torque command ({t1}, {t2}) Nm")
            return ZERO, False, False
        c1 = l1 if t1 > l1 else (-l1 if t1 < -l1 else t1)
        c2 = l2 if t2 > l2 else (-l2 if t2 < -l2 else t2)
        limited = c1 != t1 or c2 != t2
        if limited:
            self.limited += 1
        self.held = (c1, c2)
        return self.held, False, limited

    def output(self, torque: Pair) -> Pair:
        """The last gate before the driver, for every value the server writes: zero unless
        armed; a non-finite value becomes zero and a latched NONFINITE fault; anything
        else is clipped to the limit (a no-op for what :meth:`torque` returned)."""
        if self.state != State.ARMED:
            return ZERO
        t1, t2 = torque
        if not (math.isfinite(t1) and math.isfinite(t2)):
            self.trip(Fault.NONFINITE, f"non-finite torque ({t1}, {t2}) Nm on its way to the driver")
            return ZERO
        l1, l2 = self.limits.torque_limit
        return (l1 if t1 > l1 else (-l1 if t1 < -l1 else t1), l2 if t2 > l2 else (-l2 if t2 < -l2 else t2))
