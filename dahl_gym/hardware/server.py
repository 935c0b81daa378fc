"""The arm-side server: owns the 1 ms clock, the safety supervisor and the driver.

    server = ArmServer(EmulatorDriver("lab"), mode="realtime")   # binds 127.0.0.1, port 0
    print(server.address)
    server.run()            # until request_stop() (SIGINT/SIGTERM in ``dahl-gym serve``)

One client at a time holds a session (HELLO). While armed the server sends a
measurement every period and applies the command answering it (``docs/protocol.md``):

* real-time mode: at tick k (the monotonic clock, absolute schedule) it reads the
  driver, checks the reading, sends measurement k and waits for command k until the
  deadline (the next tick minus ``deadline_guard``). A command in time is clipped and
  written at once; otherwise the held command is written again (a deadline miss) until
  the watchdog latches a fault. Period jitter, misses and overruns go to
  :class:`~dahl_gym.hardware.timing.TimingStats`.
* lockstep mode (emulator only): the driver advances one period per command, so an
  episode is the simulated trial sample for sample whatever the client's speed; the
  pending measurement is re-sent every ``retransmit_interval`` until it is answered.

Everything received is checked by :func:`~dahl_gym.hardware.protocol.decode` and the
session/sender/sequence rules; anything else is dropped and counted, never applied.
Any exit path (stop request, exception) writes zero torque and disables the driver.
"""

from __future__ import annotations

import gc
import math
import os
import secrets
import select
import socket
import sys
import time
from pathlib import Path

from ..params import SAMPLE_PERIOD
from . import protocol as P
from .drivers import Driver, DriverError, Reading
from .safety import ZERO, SafetyLimits, SafetySupervisor
from .timing import TimingStats

LOG_COLUMNS = ("t", "tau1", "tau2", "q1", "q2", "dq1", "dq2", "cmd1", "cmd2", "sample", "wall", "flags")
TRUTH_COLUMNS = ("true_q1", "true_q2", "true_dq1", "true_dq2")
LOG_FLAG_HELD, LOG_FLAG_LIMITED, LOG_FLAG_FAULT = 1, 2, 4

now_ns = time.monotonic_ns


def _set_timer_slack(ns: int = 1) -> None:
    """Ask Linux for 1 ns timer slack (sleeps wake closer to their deadline); best effort."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL(None).prctl(29, ns, 0, 0, 0)  # PR_SET_TIMERSLACK
        except (OSError, AttributeError):  # pragma: no cover
            pass


def set_realtime_priority(priority: int) -> str | None:
    """SCHED_FIFO at ``priority`` for this process; returns an error message or None."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError, ValueError) as exc:
        return f"could not set SCHED_FIFO priority {priority}: {exc}"
    return None


class _Episode:
    """Bookkeeping of one armed episode (from ARM to disarm/fault/stop)."""

    def __init__(self, index: int, dt: float, truth: bool) -> None:
        self.index = index
        self.stats = TimingStats(dt)
        self.rows: list[tuple] = []
        self.retransmissions = 0
        self.truth = truth
        self.start_ns = 0
        self.limited = 0


class ArmServer:
    """UDP server of one arm. See the module docstring and ``docs/hardware.md``.

    Args:
        driver: the arm (an :class:`~dahl_gym.hardware.drivers.Driver`).
        mode: ``"realtime"`` or ``"lockstep"`` (the driver must support lockstep).
        host, port: where to bind; 127.0.0.1 by default, port 0 picks a free port. A
            non-loopback address requires ``key``.
        key: shared key (>= 16 bytes); with it every packet must carry a valid HMAC.
        limits: :class:`~dahl_gym.hardware.safety.SafetyLimits`.
        dt: period, s. deadline_guard: time before the next tick after which a command
            is late, s. spin: busy-wait before each tick, s (sleep precision).
        retransmit_interval: lockstep re-send of an unanswered measurement, s.
        log_dir: write one CSV per episode there (``episode-0001.csv``...), replayable by
            ``dahl-gym simulate``.
    """

    def __init__(
        self,
        driver: Driver,
        mode: str = "realtime",
        host: str = "127.0.0.1",
        port: int = 0,
        key: bytes | None = None,
        limits: SafetyLimits = SafetyLimits(),
        dt: float = SAMPLE_PERIOD,
        deadline_guard: float = 100e-6,
        spin: float = 50e-6,
        retransmit_interval: float = 0.01,
        log_dir: str | Path | None = None,
        log=None,
    ) -> None:
        if mode not in ("realtime", "lockstep"):
            raise ValueError(f"mode must be 'realtime' or 'lockstep', got {mode!r}")
        if mode == "lockstep" and not driver.supports_lockstep:
            raise ValueError(f"driver {driver.describe()} cannot run in lockstep mode (only an emulator can)")
        if not (math.isfinite(dt) and dt > 0) or not (0 <= deadline_guard < dt) or not (0 <= spin < dt):
            raise ValueError("need dt > 0 and 0 <= deadline_guard, spin < dt")
        P.require_key_for(host, key, "bind address")  # before any socket exists
        self.driver = driver
        self.mode = P.Mode.REALTIME if mode == "realtime" else P.Mode.LOCKSTEP
        self.key = key or None
        self.limits = limits
        self.safety = SafetySupervisor(limits)
        self.dt = float(dt)
        self.dt_ns = int(round(dt * 1e9))
        self.guard_ns = int(round(deadline_guard * 1e9))
        self.spin_ns = int(round(spin * 1e9))
        self.retransmit_ns = int(round(retransmit_interval * 1e9))
        self.log_dir = None if log_dir is None else Path(log_dir)
        self._log = log or (lambda msg: print(f"dahl-gym serve: {msg}", file=sys.stderr, flush=True))
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, port))
        except OSError:
            self.sock.close()
            raise
        self.sock.setblocking(False)
        self._readable = (self.sock,)
        self.address = self.sock.getsockname()[:2]
        self._buffer = bytearray(P.RECEIVE_BUFFER)
        self._view = memoryview(self._buffer)
        self._stop = False
        self._reanchor = False
        self._episode_periods = 0  # 0 = until DISARM
        self.driver_errors = 0
        self.peer = None
        self.session = 0
        self._controls = P.SequenceGuard()
        self._hello_nonce = -1
        self._last_reply: tuple[int, int, P.Result] = (0, 0, P.Result.OK)
        self._status_seq = 0
        self._meas_seq = 0
        self._last_accepted = 0
        self._accepting = False
        self._command: tuple[float, float] | None = None
        self._pending_packet = b""
        self._pending_sent_ns = 0
        self._last_valid_ns = 0
        self.drops = P.DropCounter()
        self.total_drops = P.DropCounter()
        self._episode: _Episode | None = None
        self._last_episode: _Episode | None = None
        self._episodes = 0
        self._sample = 0
        self._prev_applied = ZERO
        self._prev_flags = 0
        self._reading: Reading | None = None
        self.uri = f"udp://{'[' + self.address[0] + ']' if family == socket.AF_INET6 else self.address[0]}:{self.address[1]}"

    # --- public ---------------------------------------------------------------------
    def request_stop(self) -> None:
        """Stop at the next loop iteration (safe to call from a signal handler)."""
        self._stop = True

    def run(self) -> None:
        """Serve until :meth:`request_stop`; always ends at zero torque, driver disabled."""
        _set_timer_slack()
        try:
            self._safe_disable()
            if self.mode == P.Mode.REALTIME:
                self._run_realtime()
            else:
                self._run_lockstep()
        finally:
            self._shutdown()

    # --- driver access, every error is a fault ----------------------------------------
    def _read(self) -> Reading | None:
        try:
            reading = self.driver.read()
        except Exception as exc:  # noqa: BLE001 - any driver failure must stop the arm, not the server
            self._fault(P.Fault.DRIVER, f"read failed: {exc}")
            return None
        self._reading = reading
        return reading

    def _write(self, torque) -> tuple[float, float]:
        try:
            return self.driver.write(torque)
        except Exception as exc:  # noqa: BLE001
            self._fault(P.Fault.DRIVER, f"write failed: {exc}")
            return ZERO

    def _safe_disable(self) -> None:
        try:
            self.driver.disable()
        except Exception as exc:  # noqa: BLE001
            self._log(f"driver disable raised {exc!r}")

    def _fault(self, fault: P.Fault, detail: str = "") -> None:
        """Latch a fault: zero torque from now on, driver disabled, the client told (once)."""
        if self.safety.state == P.State.FAULT:
            self.driver_errors += 1  # already latched: keep the first fault, do not flood the log
            return
        self.safety.trip(fault, detail)
        self._after_fault()

    def _after_fault(self, reply: tuple[int, int] | None = None) -> None:
        self._safe_disable()
        self._accepting = False
        self._log(f"fault {self.safety.fault.name}: {self.safety.fault_detail}")
        self._end_episode()
        self._send_status(*(reply or (0, 0)), P.Result.OK)

    # --- network --------------------------------------------------------------------
    def _send(self, data: bytes, addr) -> None:
        if addr is None:
            return
        try:
            self.sock.sendto(data, addr)
        except OSError:  # the client's port is gone (ICMP); the watchdog handles the rest
            pass

    def _status_body(self, reply_to: int, op: int, result: P.Result) -> P.StatusBody:
        episode = self._episode or self._last_episode
        stats = episode.stats if episode else None
        lim = self.limits
        return P.StatusBody(
            reply_to=reply_to, op=op, result=int(result), state=int(self.safety.state), mode=int(self.mode),
            fault=int(self.safety.fault), watchdog_periods=lim.watchdog_periods, dt=self.dt,
            torque_limit=lim.torque_limit, velocity_limit=lim.velocity_limit, joint_range=lim.flat_joint_range,
            periods=stats.periods if stats else 0, deadline_misses=stats.deadline_misses if stats else 0,
            late_commands=stats.late_commands if stats else 0, overruns=stats.overruns if stats else 0,
            retransmissions=episode.retransmissions if episode else 0, limited=self.safety.limited,
            jitter_ns=stats.jitter_ns() if stats else (-1, -1, -1), dropped=tuple(self.drops.counts),
            driver=self.driver.describe(),
        )  # fmt: skip

    def _send_status(self, reply_to: int, op: int, result: P.Result, addr=None, session=None) -> None:
        if reply_to and addr is None:
            self._last_reply = (reply_to, op, result)
        self._status_seq += 1
        body = self._status_body(reply_to, op, result)
        sid = self.session if session is None else session
        self._send(P.encode(P.Kind.STATUS, sid, self._status_seq, body, self.key), addr or self.peer)

    def _drop(self, reason: P.Drop) -> None:
        self.drops.add(reason)
        self.total_drops.add(reason)

    def _poll(self, timeout_ns: int) -> None:
        """Receive and handle at most one datagram, waiting up to ``timeout_ns``."""
        sock = self.sock
        try:  # select, not a socket timeout: poll() would round the timeout up to whole milliseconds
            if not select.select(self._readable, (), (), max(timeout_ns, 0) / 1e9)[0]:
                return
            n, addr = sock.recvfrom_into(self._buffer)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:  # e.g. ICMP port unreachable from a client that went away
            return
        try:
            packet = P.decode(self._view[:n].tobytes(), self.key)
        except P.PacketError as exc:
            self._drop(exc.reason)
            return
        self._handle(packet, addr)

    def _handle(self, packet: P.Packet, addr) -> None:
        kind = packet.kind
        if kind == P.Kind.COMMAND:
            if addr != self.peer:
                return self._drop(P.Drop.FOREIGN)
            if packet.session != self.session:
                return self._drop(P.Drop.WRONG_SESSION)
            seq = packet.seq
            if self.mode == P.Mode.LOCKSTEP and seq == self._last_accepted and seq == self._meas_seq - 1 and seq:
                self._drop(P.Drop.REPLAYED)  # the client re-sent its command: our measurement was lost
                return self._send(self._pending_packet, self.peer)
            if self.safety.state != P.State.ARMED:
                return self._drop(P.Drop.UNEXPECTED)
            if seq > self._meas_seq:
                return self._drop(P.Drop.OUT_OF_ORDER)
            if seq <= self._last_accepted:
                return self._drop(P.Drop.REPLAYED)
            if seq < self._meas_seq or not self._accepting:
                if self._episode:
                    self._episode.stats.late_commands += 1
                return self._drop(P.Drop.LATE)
            self._last_accepted = seq
            self._command = packet.body.torque
            return
        if kind != P.Kind.CONTROL:
            return self._drop(P.Drop.UNEXPECTED)
        body: P.ControlBody = packet.body
        if body.op == P.Op.HELLO:
            if packet.session != 0:
                return self._drop(P.Drop.WRONG_SESSION)
            if addr == self.peer and packet.seq == self._hello_nonce:  # a re-sent HELLO: same session
                self._drop(P.Drop.REPLAYED)
                return self._send_status(packet.seq, body.op, P.Result.OK)
            if self.safety.state == P.State.ARMED:
                return self._send_status(packet.seq, body.op, P.Result.BUSY, addr=addr, session=0)
            self.session = secrets.randbits(32) or 1
            self.peer, self._hello_nonce = addr, packet.seq
            self._controls = P.SequenceGuard()
            self._log(f"session {self.session:08x} with {addr[0]}:{addr[1]}")
            return self._send_status(packet.seq, body.op, P.Result.OK)
        if addr != self.peer:
            return self._drop(P.Drop.FOREIGN)
        if packet.session != self.session:
            return self._drop(P.Drop.WRONG_SESSION)
        reason = self._controls.check(packet.seq)
        if reason is not None:
            self._drop(reason)
            if reason == P.Drop.REPLAYED and self._last_reply[0] == packet.seq:  # our answer was lost: answer again
                self._send_status(*self._last_reply)
            return
        self._control(body, packet.seq)

    def _control(self, body: P.ControlBody, seq: int) -> None:
        op, safety = body.op, self.safety
        if op == P.Op.ARM:
            if safety.state != P.State.DISARMED:
                return self._send_status(seq, op, P.Result.REFUSED)
            if body.flags & P.CTRL_RESET:
                try:
                    self.driver.reset(body.q0 if body.flags & P.CTRL_Q0 else None, body.seed if body.flags & P.CTRL_SEED else None)
                except (DriverError, ValueError) as exc:
                    self._log(f"reset refused: {exc}")
                    return self._send_status(seq, op, P.Result.REFUSED)
            reading = self._read()
            if reading is None or safety.violation(reading) is not None:
                return self._send_status(seq, op, P.Result.REFUSED)
            try:
                self.driver.enable()
            except Exception as exc:  # noqa: BLE001
                self._fault(P.Fault.DRIVER, f"enable failed: {exc}")
                return self._send_status(seq, op, P.Result.REFUSED)
            gc.collect()  # now, not in the middle of the episode (automatic GC is off while armed)
            safety.arm()
            self._begin_episode()
            self._episode_periods = body.periods if body.flags & P.CTRL_PERIODS else 0
            self._reanchor = True  # the reset took time: the episode's clock starts at the next tick
            self._send_status(seq, op, P.Result.OK)
            if self.mode == P.Mode.LOCKSTEP:
                self._send_measurement(reading, 0.0)
            return
        if op == P.Op.DISARM:
            if safety.state == P.State.ARMED:
                safety.disarm()
                self._safe_disable()
                self._accepting = False
                self._end_episode(reply=(seq, op))
                return
            return self._send_status(seq, op, P.Result.OK)
        if op == P.Op.ESTOP:
            if safety.state == P.State.FAULT:  # already at zero torque; the first fault stays latched
                return self._send_status(seq, op, P.Result.OK)
            safety.trip(P.Fault.ESTOP, "e-stop command")
            return self._after_fault(reply=(seq, op))
        if op == P.Op.CLEAR_FAULT:
            reading = self._read() if safety.state == P.State.FAULT else None
            if safety.state == P.State.FAULT and reading is None:  # the read faulted again
                return self._send_status(seq, op, P.Result.REFUSED)
            return self._send_status(seq, op, safety.clear_fault(reading))
        if op == P.Op.STATUS:
            return self._send_status(seq, op, P.Result.OK)
        if op == P.Op.BYE:
            if safety.state == P.State.ARMED:
                safety.disarm()
                self._safe_disable()
                self._accepting = False
                self._end_episode()
            self._send_status(seq, op, P.Result.OK)
            self.peer, self.session = None, 0
            return
        self._drop(P.Drop.UNEXPECTED)  # pragma: no cover - decode refuses unknown ops

    # --- episodes -------------------------------------------------------------------
    def _begin_episode(self) -> None:
        self._episodes += 1
        self._episode = _Episode(self._episodes, self.dt, truth=self._reading is not None and self._reading.true_q is not None)
        self._episode.start_ns = now_ns()
        self.drops.reset()
        self._sample = 0
        self._prev_applied = ZERO
        self._prev_flags = 0
        self._command = None
        self._accepting = False
        self._last_valid_ns = now_ns()
        gc.disable()

    def _end_episode(self, reply: tuple[int, int] | None = None) -> None:
        episode, self._episode = self._episode, None
        if episode is not None:
            episode.limited = self.safety.limited
            self._last_episode = episode
            self._write_log(episode)  # before the answer: after DISARM returns, the log is there
        if reply is not None:
            self._send_status(reply[0], reply[1], P.Result.OK)
        if episode is not None:
            s = episode.stats
            p50, p99, peak = s.jitter_ns()
            jitter = "n/a (lockstep)" if p50 < 0 else f"jitter p50/p99/max {p50 / 1e3:.0f}/{p99 / 1e3:.0f}/{peak / 1e3:.0f} us"
            self._log(
                f"episode {episode.index}: {s.periods} periods, {s.deadline_misses} deadline misses, "
                f"{s.late_commands} late, {s.overruns} overruns, {jitter}, dropped {self.drops.as_dict() or 0}"
            )
            gc.enable()
            gc.collect()

    def _write_log(self, episode: _Episode) -> None:
        if self.log_dir is None or not episode.rows:
            return
        self.log_dir.mkdir(parents=True, exist_ok=True)
        path = self.log_dir / f"episode-{episode.index:04d}.csv"
        columns = LOG_COLUMNS + (TRUTH_COLUMNS if episode.truth else ())
        lines = [",".join(columns)]
        lines += [",".join(repr(v) if isinstance(v, float) else str(v) for v in row) for row in episode.rows]
        tmp = path.with_suffix(".csv.tmp")
        tmp.write_text("\n".join(lines) + "\n")
        os.replace(tmp, path)
        self._log(f"wrote {path}")

    def _record(self, reading: Reading, t: float, wall: float, command, applied, flags: int) -> None:
        episode = self._episode
        if episode is None:
            return
        cmd = command if command is not None else (math.nan, math.nan)
        row = (t, applied[0], applied[1], reading.q[0], reading.q[1], reading.qdot[0], reading.qdot[1], cmd[0], cmd[1],
               self._sample, wall, flags)  # fmt: skip
        if episode.truth:
            row += (reading.true_q[0], reading.true_q[1], reading.true_qdot[0], reading.true_qdot[1])
        episode.rows.append(row)

    def _send_measurement(self, reading: Reading, t: float) -> None:
        self._meas_seq += 1
        truth = reading.true_q is not None
        body = P.MeasurementBody(
            sample=self._sample, state=int(self.safety.state), mode=int(self.mode), fault=int(self.safety.fault),
            flags=self._prev_flags | (P.MEAS_TRUTH if truth else 0), time=t, counts=reading.counts, q=reading.q,
            qdot=reading.qdot, applied=self._prev_applied, true_q=reading.true_q if truth else ZERO,
            true_qdot=reading.true_qdot if truth else ZERO,
        )  # fmt: skip
        packet = P.encode(P.Kind.MEASUREMENT, self.session, self._meas_seq, body, self.key)
        self._pending_packet = packet
        self._pending_sent_ns = now_ns()
        self._command = None
        self._accepting = True
        self._send(packet, self.peer)
        if self._episode_periods and self._sample >= self._episode_periods:  # the final sample: no command is due
            self.safety.disarm()
            self._safe_disable()
            self._accepting = False
            self._end_episode()

    def _period(self, reading: Reading, t: float, wall: float, command) -> None:
        """Form, write and book the torque of the current period (zero if the reading tripped)."""
        if self.safety.state == P.State.ARMED and not self.safety.check_reading(reading):
            torque, held, limited = ZERO, False, False
        else:
            torque, held, limited = self.safety.torque(command)
        faulted = self.safety.state == P.State.FAULT
        applied = self._write(torque)
        flags = (LOG_FLAG_HELD if held else 0) | (LOG_FLAG_LIMITED if limited else 0) | (LOG_FLAG_FAULT if faulted else 0)
        self._record(reading, t, wall, command, applied, flags)
        if self._episode is not None:
            self._episode.stats.periods += 1
        self._prev_applied = applied
        self._prev_flags = (P.MEAS_HELD if held else 0) | (P.MEAS_LIMITED if limited else 0)
        self._sample += 1
        if faulted:
            self._after_fault()

    # --- the loops ------------------------------------------------------------------
    def _wait_until(self, deadline_ns: int) -> None:
        """Handle packets until ``spin`` before the deadline, then busy-wait to it (armed only)."""
        spin = self.spin_ns if self.safety.state == P.State.ARMED else 0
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
            reading = self._read()
            if not armed or reading is None:
                self._write(ZERO)  # disarmed or faulted: the amplifiers hold zero (the emulator coasts)
                next_tick += dt
                continue
            episode = self._episode
            if self._sample == 0:
                episode.start_ns = tick
            wall = (tick - episode.start_ns) / 1e9
            if safety.violation(reading) is not None:  # a trip: this period's torque is zero, then the fault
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
            if safety.state != P.State.ARMED or self._stop:  # disarmed, e-stopped or stopping during the wait
                if not self._stop:
                    self._write(ZERO)
                next_tick += dt
                continue
            command = self._command
            if command is None:
                episode.stats.deadline_misses += 1
            self._period(reading, self._sample * self.dt, wall, command)
            next_tick += dt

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
            elif now_ns() >= self._last_valid_ns + timeout_ns:
                self._fault(P.Fault.WATCHDOG, f"no valid command for {self.limits.lockstep_timeout} s (lockstep)")
            elif now_ns() >= self._pending_sent_ns + self.retransmit_ns:
                self._pending_sent_ns = now_ns()
                self._episode.retransmissions += 1
                self._send(self._pending_packet, self.peer)

    def _shutdown(self) -> None:
        """Zero torque, driver disabled, the client told, the log written, sockets closed."""
        try:
            if self.safety.state == P.State.ARMED:
                reading = self._reading
                self.safety.trip(P.Fault.SHUTDOWN, "server stopped")
                applied = self._write(ZERO)
                if reading is not None and self._episode is not None:
                    wall = (now_ns() - self._episode.start_ns) / 1e9
                    self._record(reading, self._sample * self.dt, wall, None, applied, LOG_FLAG_FAULT)
                self._safe_disable()
                self._log("stopped while armed: zero torque written, driver disabled")
                self._end_episode()
                self._send_status(0, 0, P.Result.OK)
            else:
                if self.mode == P.Mode.REALTIME:
                    self._write(ZERO)
                self._safe_disable()
        finally:
            gc.enable()
            try:
                self.driver.close()
            finally:
                self.sock.close()
                totals = self.total_drops.as_dict()
                self._log(f"stopped; {self._episodes} episode(s), dropped {totals or 0}")
