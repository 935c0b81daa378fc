"""Arm-side safety: limits, trips, watchdog and the latched fault (``docs/hardware.md``).

The server runs every torque through one :class:`SafetySupervisor`; no client can reach
the driver around it. Per period, in this order:

1. The measurement is checked (:meth:`SafetySupervisor.check_reading`): a non-finite
   value, ``|qdot_i| > velocity_limit_i`` or ``q_i`` outside ``joint_range_i`` trips a
   latched fault.
2. The torque for the period is formed (:meth:`SafetySupervisor.torque`): zero unless
   armed; a fresh valid command is clipped to ``+-torque_limit_i`` (and, if a
   ``torque_rate_limit`` is set, moved at most ``rate_i h`` from the previous period's
   torque) and becomes the held command; without one the held command is applied again
   (a deadline miss). The watchdog runs on the monotonic clock, not on periods: when
   ``watchdog`` s (``watchdog_periods`` h) have passed since the last valid command was
   taken, the torque is zero and the WATCHDOG fault is latched in that same period; and
   when the server itself did not run for longer than the watchdog between two periods
   (SIGSTOP, a host that froze), the first thing on resume is zero torque, then the
   latched WATCHDOG fault (a stall is an expiry). More than ``miss_ratio_limit`` of the
   last ``miss_window`` periods without a fresh command latches MISS_RATIO (a client
   that answers one period in nine never trips the watchdog, but is not controlling the
   arm). A non-finite command, whatever path it came by, is zero torque and a latched
   NONFINITE fault.
3. Every value on its way to the driver passes :meth:`SafetySupervisor.output` (zero
   unless armed, non-finite -> zero and a fault, clipped): defence in depth behind 2.

A latched fault (watchdog, e-stop, a trip, a driver error, shutdown) keeps the torque at
zero until the client clears it explicitly (CLEAR_FAULT, refused while the trip
condition still holds) and arms again (ARM): that pair is the re-arm.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from ..defaults import TORQUE_LIMIT, VELOCITY_LIMIT
from ..params import SAMPLE_PERIOD
from .protocol import Fault, Result, State

Pair = tuple[float, float]


def _pair(name: str, value, positive: bool = True) -> Pair:
    try:
        pair = tuple(float(v) for v in value)
    except TypeError:
        pair = (float(value), float(value))
    if (
        len(pair) != 2
        or any(math.isnan(v) for v in pair)
        or (positive and not all(v > 0 for v in pair))
    ):
        raise ValueError(
            f"{name} must be a pair of numbers{' > 0' if positive else ''} (joint 1, joint 2), got {value!r}"
        )
    return pair  # type: ignore[return-value]


@dataclass(frozen=True)
class SafetyLimits:
    """What the arm side enforces. Defaults: the motor model's peaks (docs/physics.md) and
    limits the paper's trial stays well inside (peak |qdot| 4.3 rad/s, q in [-0.14, 2.23] rad).

    torque_limit: per-joint clip, Nm (finite). velocity_limit: trip on |measured qdot|,
    rad/s. joint_range: ((min1, max1), (min2, max2)) rad, trip outside.
    watchdog_periods: the watchdog in real-time mode, in periods of the server's h: the
    WATCHDOG fault when ``watchdog_periods h`` s of monotonic time pass without a valid
    command, or the server does not run for that long. lockstep_timeout: the same in
    lockstep mode, s of wall time.
    torque_rate_limit: optional per-joint limit of the torque's change, Nm/s (None: off,
    the default; a command is then moved at most ``rate h`` from the previous period's
    torque, and the period counts as clipped).
    miss_ratio_limit, miss_window: the MISS_RATIO fault when more than this fraction of
    the last ``miss_window`` periods had no fresh command (real time; None: off). On by
    default at 0.5 of 1000 periods (1 s).
    """

    torque_limit: Pair = TORQUE_LIMIT  # Nm
    velocity_limit: Pair = VELOCITY_LIMIT  # rad/s
    joint_range: tuple[Pair, Pair] = ((-math.pi, math.pi), (-math.pi, math.pi))  # rad
    watchdog_periods: int = 10
    lockstep_timeout: float = 2.0  # s
    torque_rate_limit: Pair | None = None  # Nm/s; None: off
    miss_ratio_limit: float | None = 0.5  # fraction of miss_window; None: off
    miss_window: int = 1000  # periods

    def __post_init__(self) -> None:
        torque = _pair("torque_limit", self.torque_limit)
        if not all(math.isfinite(v) for v in torque):
            raise ValueError(f"torque_limit must be finite, got {self.torque_limit!r}")
        object.__setattr__(self, "torque_limit", torque)
        object.__setattr__(self, "velocity_limit", _pair("velocity_limit", self.velocity_limit))
        try:
            ranges = tuple(
                _pair(f"joint_range[{j}]", r, positive=False)
                for j, r in enumerate(self.joint_range)
            )
        except TypeError:
            ranges = ()
        if len(ranges) != 2 or not all(lo < hi for lo, hi in ranges):
            raise ValueError(
                f"joint_range must be ((min1, max1), (min2, max2)) rad with min < max, got {self.joint_range!r}"
            )
        object.__setattr__(self, "joint_range", ranges)
        self._positive_integer("watchdog_periods")
        if not (math.isfinite(self.lockstep_timeout) and self.lockstep_timeout > 0):
            raise ValueError(f"lockstep_timeout must be > 0 s, got {self.lockstep_timeout!r}")
        if self.torque_rate_limit is not None:
            rate = _pair("torque_rate_limit", self.torque_rate_limit)
            if not all(math.isfinite(v) for v in rate):
                raise ValueError(
                    f"torque_rate_limit must be finite Nm/s (or None: off), got {self.torque_rate_limit!r}"
                )
            object.__setattr__(self, "torque_rate_limit", rate)
        if self.miss_ratio_limit is not None and not (0 < self.miss_ratio_limit < 1):
            raise ValueError(
                f"miss_ratio_limit must be in (0, 1) (or None: off), got {self.miss_ratio_limit!r}"
            )
        self._positive_integer("miss_window", " of periods")

    def _positive_integer(self, name: str, unit: str = "") -> None:
        """Field ``name`` made an int, or a ValueError naming it (a bool is no integer)."""
        value = getattr(self, name)
        if isinstance(value, bool) or int(value) != value or value < 1:
            raise ValueError(f"{name} must be a positive integer{unit}, got {value!r}")
        object.__setattr__(self, name, int(value))

    @property
    def flat_joint_range(self) -> tuple[float, float, float, float]:
        (a, b), (c, d) = self.joint_range
        return (a, b, c, d)


ZERO: Pair = (0.0, 0.0)


class SafetySupervisor:
    """The state machine DISARMED / ARMED / FAULT and the torque of every period.

    watchdog: the watchdog, s of monotonic time (default ``limits.watchdog_periods * dt``;
    the server gives the lockstep timeout in lockstep mode). ``now_ns`` arguments are the
    monotonic clock (``time.monotonic_ns()`` when omitted).
    """

    def __init__(
        self,
        limits: SafetyLimits = SafetyLimits(),
        watchdog: float | None = None,
        dt: float = SAMPLE_PERIOD,
    ) -> None:
        self.limits = limits
        self.dt = float(dt)
        self.watchdog_ns = int(
            round((limits.watchdog_periods * dt if watchdog is None else watchdog) * 1e9)
        )
        rate = limits.torque_rate_limit
        self.max_step: Pair | None = (
            None if rate is None else (rate[0] * dt, rate[1] * dt)
        )  # Nm per period
        self.state = State.DISARMED
        self.fault = Fault.NONE
        self.fault_detail = ""
        self.held: Pair = ZERO  # the last valid command, clipped
        self.applied: Pair = ZERO  # the torque formed last period (the rate limit's reference)
        self.command_ns = 0  # when the last valid command was taken (or the watchdog started)
        self.output_ns: int | None = None  # when the last torque was formed (None: none yet)
        self.limited = 0  # periods whose command was clipped (this episode)
        self._misses = bytearray(
            limits.miss_window
        )  # ring of the last periods: 1 = no fresh command
        self._miss_at = 0
        self.recent_misses = 0  # misses in the ring
        self._miss_trip = (
            math.inf
            if limits.miss_ratio_limit is None
            else limits.miss_ratio_limit * limits.miss_window
        )

    # --- state changes ------------------------------------------------------------
    def arm(self, now_ns: int | None = None) -> Result:
        if self.state != State.DISARMED:
            return Result.REFUSED
        self.state = State.ARMED
        self.held, self.applied, self.limited = ZERO, ZERO, 0
        self._misses[:] = bytes(len(self._misses))
        self._miss_at = self.recent_misses = 0
        self.restart_watchdog(now_ns)
        return Result.OK

    def restart_watchdog(self, now_ns: int | None = None) -> None:
        """Start the watchdog's clock now (the server: at sample 0 of an episode)."""
        self.command_ns = time.monotonic_ns() if now_ns is None else now_ns
        self.output_ns = None

    def stalled_ns(self, now_ns: int) -> int:
        """How long since the last torque was formed, if longer than the watchdog (else 0):
        the server did not run, and the amplifiers held that torque all along."""
        if self.state != State.ARMED or self.output_ns is None:
            return 0
        gap = now_ns - self.output_ns
        return gap if gap > self.watchdog_ns else 0

    def disarm(self) -> None:
        if self.state == State.ARMED:
            self.state = State.DISARMED
        self.held = self.applied = ZERO

    def trip(self, fault: Fault, detail: str = "") -> None:
        """Latch ``fault`` (the first one is kept until cleared); the torque is zero from now."""
        if self.state != State.FAULT:
            self.fault, self.fault_detail = fault, detail
        self.state = State.FAULT
        self.held = self.applied = ZERO

    def escalate(self, fault: Fault, detail: str) -> None:
        """Latch ``fault`` in place of the latched one (e.g. the disable itself failed:
        that is what the operator must know first)."""
        self.state, self.fault, self.fault_detail = State.FAULT, fault, detail
        self.held = self.applied = ZERO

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
                return (
                    Fault.VELOCITY,
                    f"joint {j + 1}: |qdot| = {abs(v):.3f} > {lim.velocity_limit[j]} rad/s",
                )
            lo, hi = lim.joint_range[j]
            if not lo <= q <= hi:
                return (
                    Fault.JOINT_RANGE,
                    f"joint {j + 1}: q = {q:.4f} outside [{lo:.4f}, {hi:.4f}] rad",
                )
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

    def torque(
        self, command: Pair | None, now_ns: int | None = None, count_miss: bool = True
    ) -> tuple[Pair, bool, bool]:
        """The torque for this period from a fresh valid command (or None).

        Returns (torque (Nm, Nm), held, limited): ``held`` when the last command was
        applied again, ``limited`` when the command was clipped (limit or rate).
        ``count_miss``: book a missing command for the miss-ratio limit (real time only).
        """
        if self.state != State.ARMED:
            return ZERO, False, False
        now = time.monotonic_ns() if now_ns is None else now_ns
        stall = self.stalled_ns(now)
        self.output_ns = now
        if stall:
            self.trip(Fault.WATCHDOG, f"the server did not run for {stall / 1e6:.1f} ms, longer than the watchdog "
                                      f"({self.watchdog_ns / 1e6:g} ms): a stall is an expiry (SIGSTOP, a frozen host)")  # fmt: skip
            return ZERO, False, False
        if count_miss and self._book_miss(command is None):
            self.trip(Fault.MISS_RATIO, f"{self.recent_misses} of the last {len(self._misses)} periods without a fresh command "
                                        f"(limit {self.limits.miss_ratio_limit:g})")  # fmt: skip
            return ZERO, False, False
        if command is None:
            if now - self.command_ns >= self.watchdog_ns:
                self.trip(Fault.WATCHDOG, f"no valid command for {(now - self.command_ns) / 1e6:.1f} ms "
                                          f"(the watchdog: {self.watchdog_ns / 1e6:g} ms)")  # fmt: skip
                return ZERO, False, False
            return self.held, True, False
        self.command_ns = now
        l1, l2 = self.limits.torque_limit
        t1, t2 = command
        if not (
            math.isfinite(t1) and math.isfinite(t2)
        ):  # NaN passes the clip's comparisons unchanged
            self.trip(Fault.NONFINITE, f"non-finite torque command ({t1}, {t2}) Nm")
            return ZERO, False, False
        c1 = l1 if t1 > l1 else (-l1 if t1 < -l1 else t1)
        c2 = l2 if t2 > l2 else (-l2 if t2 < -l2 else t2)
        if (
            self.max_step is not None
        ):  # the rate limit: at most max_step from the previous period's torque
            (s1, s2), (p1, p2) = self.max_step, self.applied
            c1 = p1 + s1 if c1 > p1 + s1 else (p1 - s1 if c1 < p1 - s1 else c1)
            c2 = p2 + s2 if c2 > p2 + s2 else (p2 - s2 if c2 < p2 - s2 else c2)
        limited = c1 != t1 or c2 != t2
        if limited:
            self.limited += 1
        self.held = self.applied = (c1, c2)
        return self.held, False, limited

    def _book_miss(self, miss: bool) -> bool:
        """Enter this period in the miss ring; True if the misses are now over the limit."""
        ring, at = self._misses, self._miss_at
        self.recent_misses += miss - ring[at]
        ring[at] = miss
        self._miss_at = at + 1 if at + 1 < len(ring) else 0
        return self.recent_misses > self._miss_trip

    def output(self, torque: Pair) -> Pair:
        """The last gate before the driver, for every value the server writes: zero unless
        armed; a non-finite value becomes zero and a latched NONFINITE fault; anything
        else is clipped to the limit (a no-op for what :meth:`torque` returned)."""
        if self.state != State.ARMED:
            return ZERO
        t1, t2 = torque
        if not (math.isfinite(t1) and math.isfinite(t2)):
            self.trip(
                Fault.NONFINITE, f"non-finite torque ({t1}, {t2}) Nm on its way to the driver"
            )
            return ZERO
        l1, l2 = self.limits.torque_limit
        return (
            l1 if t1 > l1 else (-l1 if t1 < -l1 else t1),
            l2 if t2 > l2 else (-l2 if t2 < -l2 else t2),
        )
