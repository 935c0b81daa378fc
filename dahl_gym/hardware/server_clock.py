"""The clock of :class:`~dahl_gym.hardware.server.ArmServer`: its two loops.

* real time: at tick k (the monotonic clock, absolute schedule) read the driver, check the
  reading, send measurement k and wait for command k until the deadline (the next tick minus
  ``deadline_guard``). A command in time is clipped and written at once; otherwise the held
  command is written again (a deadline miss) until the watchdog latches a fault. Period
  jitter, misses and overruns go to :class:`~dahl_gym.hardware.timing.TimingStats`; a loop
  that did not run for longer than the watchdog (a stall) is an expiry.
* lockstep (emulator only): the driver advances one period per command; the pending
  measurement is re-sent every ``retransmit_interval`` until it is answered.
"""

from __future__ import annotations

import time

from . import protocol as P
from .safety import ZERO
from .server_session import FOREIGN_BATCH

now_ns = time.monotonic_ns


class Clock:
    """The loops of :class:`~dahl_gym.hardware.server.ArmServer` (its base class)."""

    def _wait_until(self, deadline_ns: int) -> None:
        """Handle packets until ``spin`` before the deadline, then busy-wait to it (armed only)."""
        spin = self.spin_ns if self.safety.state == P.State.ARMED else 0
        remaining = deadline_ns - now_ns() - spin
        if (
            remaining <= 0 and not self._stop
        ):  # a late loop (a driver slower than the period) still reads what is queued
            self._poll(0)
        while not self._stop:
            remaining = deadline_ns - now_ns() - spin
            if remaining <= 0:
                break
            self._poll(remaining)
        while now_ns() < deadline_ns:
            pass

    def _run_realtime(self) -> None:
        dt, safety = self.dt_ns, self.safety
        next_tick = now_ns() + dt
        prev_tick = None
        while not self._stop:
            self._wait_until(next_tick)
            if self._stop:
                break
            tick = now_ns()
            armed = safety.state == P.State.ARMED
            if tick - next_tick > dt:  # more than a period late: count it, re-anchor the schedule
                if armed and self._episode is not None and not self._reanchor:
                    self._episode.stats.overruns += 1
                next_tick = tick
            self._reanchor = False
            if armed and prev_tick is not None and self._sample > 0:
                self._episode.stats.add_period(tick - prev_tick)
            prev_tick = tick
            if armed and self._stall_expired(tick):
                next_tick += dt
                continue
            reading = self._read()
            if not armed or reading is None:
                self._write(
                    ZERO
                )  # disarmed or faulted: the amplifiers hold zero (the emulator coasts)
                next_tick += dt
                continue
            episode = self._episode
            if self._sample == 0:
                episode.start_ns = tick
            wall = (tick - episode.start_ns) / 1e9
            if (
                safety.violation(reading) is not None
            ):  # a trip: this period's torque is zero, then the fault
                self._period(reading, self._sample * self.dt, wall, None)
                next_tick += dt
                continue
            self._send_measurement(reading, wall)
            deadline = next_tick + dt - self.guard_ns
            while self._command is None and safety.state == P.State.ARMED and not self._stop:
                remaining = deadline - now_ns()
                if remaining <= 0:
                    break
                self._poll(remaining)
            self._accepting = False
            if (
                safety.state != P.State.ARMED or self._stop
            ):  # disarmed, e-stopped or stopping during the wait
                if not self._stop:
                    self._write(ZERO)
                next_tick += dt
                continue
            command = self._command
            if command is None:
                episode.stats.miss()
            else:
                episode.stats.miss_run = 0
            self._period(reading, self._sample * self.dt, wall, command)
            if self._net.session is not None:
                self._drain_foreign(
                    FOREIGN_BATCH
                )  # the torque is written: now the shared socket, bounded
            next_tick += dt

    def _stall_expired(self, tick: int) -> bool:
        """The loop did not run for longer than the watchdog (SIGSTOP, a frozen host): the
        amplifiers held the last torque all that time. Zero first, then the latched fault."""
        stall = self.safety.stalled_ns(tick)
        if not stall:
            return False
        self._write(ZERO)  # still armed: the zero reaches the driver before anything else
        self._fault(P.Fault.WATCHDOG, f"the server did not run for {stall / 1e6:.1f} ms, longer than the watchdog "
                                      f"({self.safety.watchdog_ns / 1e6:g} ms): a stall is an expiry")  # fmt: skip
        return True

    def _run_lockstep(self) -> None:
        safety, timeout_ns = self.safety, int(self.limits.lockstep_timeout * 1e9)
        while not self._stop:
            if safety.state != P.State.ARMED:
                self._poll(50_000_000)
                continue
            t = now_ns()
            wake = min(self._pending_sent_ns + self.retransmit_ns, self._last_valid_ns + timeout_ns)
            self._poll(wake - t)
            if safety.state != P.State.ARMED:
                continue
            command = self._command
            if command is not None:
                self._last_valid_ns = now_ns()
                reading = self._reading
                t_k = self._sample * self.dt
                self._period(reading, t_k, (now_ns() - self._episode.start_ns) / 1e9, command)
                if safety.state != P.State.ARMED:
                    continue
                reading = self._read()
                if reading is None:
                    continue
                if not safety.check_reading(reading):  # nothing advances in lockstep: just latch
                    self._after_fault()
                    continue
                self._send_measurement(reading, self._sample * self.dt)
                if self._net.session is not None:
                    self._drain_foreign(FOREIGN_BATCH)
            elif now_ns() >= self._last_valid_ns + timeout_ns:
                self._fault(
                    P.Fault.WATCHDOG,
                    f"no valid command for {self.limits.lockstep_timeout} s (lockstep)",
                )
            elif now_ns() >= self._pending_sent_ns + self.retransmit_ns:
                self._pending_sent_ns = now_ns()
                self._episode.retransmissions += 1
                self._send(self._pending_packet, self.peer)
