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
The session's client gets a socket of its own (bound to the same port, ``connect()``-ed
to the client), so while armed the loop waits on that socket only and traffic from any
other address never reaches the decoder: it is read once per period in a bounded batch
and counted as ``foreign`` (a HELLO among it gets a rate-limited ``busy``).
The server is three parts: :mod:`~dahl_gym.hardware.server_session` (datagrams, the
session, the controls), :mod:`~dahl_gym.hardware.server_clock` (the two loops) and this
module (the driver, faults, episodes and the zero-torque end); the sockets are
:mod:`~dahl_gym.hardware.udp`, an episode's statistics and log
:mod:`~dahl_gym.hardware.episodes`, OS placement :mod:`~dahl_gym.hardware.placement`.
Any exit path (stop request, any signal in :data:`STOP_SIGNALS`, an exception, ``sys.exit``)
writes zero torque and disables the driver.
"""

from __future__ import annotations

import collections
import gc
import math
import signal
import sys
import time
from pathlib import Path

from ..params import SAMPLE_PERIOD
from . import protocol as P
from .drivers import Driver, Reading
from .episodes import (
    LOG_COLUMNS,
    LOG_FLAG_FAULT,
    LOG_FLAG_HELD,
    LOG_FLAG_LIMITED,
    TRUTH_COLUMNS,
    Episode,
)
from .loglimit import RateLimitedLog
from .placement import lock_memory, set_cpu_affinity, set_timer_slack
from .safety import ZERO, SafetyLimits, SafetySupervisor
from .server_clock import Clock
from .server_session import (
    FOREIGN_BATCH,
    FOREIGN_REPLY_BURST,
    FOREIGN_REPLY_RATE,
    POLL_BATCH,
    REPLY_BURST,
    REPLY_RATE,
    SessionProtocol,
)
from .udp import PortInUse, ServerSockets, TokenBucket, bind_exclusive, sockets_sharing_port

__all__ = [
    "FOREIGN_BATCH", "FOREIGN_REPLY_BURST", "FOREIGN_REPLY_RATE", "LOG_COLUMNS", "LOG_FLAG_FAULT",
    "LOG_FLAG_HELD", "LOG_FLAG_LIMITED", "POLL_BATCH", "REPLY_BURST", "REPLY_RATE", "STOP_SIGNALS",
    "TRUTH_COLUMNS", "ArmServer", "PortInUse", "bind_exclusive", "lock_memory", "set_cpu_affinity",
    "sockets_sharing_port",
]  # fmt: skip

now_ns = time.monotonic_ns

#: Signals that end ``dahl-gym serve`` through the zero-torque stop: every signal whose
#: default action ends the process and that Python can catch, and the job-control stops
#: (SIGTSTP: Ctrl-Z; SIGTTIN, SIGTTOU: a background read or write of the terminal), whose
#: default would freeze the process with the last torque applied. SIGKILL and SIGSTOP
#: cannot be caught: see docs/hardware.md on the amplifier's own watchdog, and the stall
#: rule of the watchdog (a stopped server expires on resume).
_STOP_SIGNAL_NAMES = ("SIGINT", "SIGTERM", "SIGHUP", "SIGQUIT", "SIGUSR1", "SIGUSR2", "SIGALRM", "SIGXCPU",
                      "SIGVTALRM", "SIGPROF", "SIGPWR", "SIGTSTP", "SIGTTIN", "SIGTTOU")  # fmt: skip
STOP_SIGNALS = tuple(getattr(signal, name) for name in _STOP_SIGNAL_NAMES if hasattr(signal, name))


def _log_to_stderr(msg: str) -> None:
    try:
        print(f"dahl-gym serve: {msg}", file=sys.stderr, flush=True)
    except (
        OSError,
        ValueError,
    ):  # the terminal is gone (SIGHUP): the log must not stop the zero write
        pass


class ArmServer(SessionProtocol, Clock):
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
            ``dahl-gym simulate``; rows are streamed to the file (bounded memory), and
            without ``log_dir`` none are kept.
        hello_window: with a key, a HELLO's Unix timestamp must be within this many s of
            the server's clock, and each HELLO is taken once (``docs/protocol.md``).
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
        hello_window: float = P.HELLO_WINDOW,
    ) -> None:
        if mode not in ("realtime", "lockstep"):
            raise ValueError(f"mode must be 'realtime' or 'lockstep', got {mode!r}")
        if mode == "lockstep" and not driver.supports_lockstep:
            raise ValueError(
                f"driver {driver.describe()} cannot run in lockstep mode (only an emulator can)"
            )
        if mode == "realtime":
            driver.pipeline(True)  # a CAN exchange overlaps the period (Driver.pipeline)
        if (
            not (math.isfinite(dt) and dt > 0)
            or not (0 <= deadline_guard < dt)
            or not (0 <= spin < dt)
        ):
            raise ValueError("need dt > 0 and 0 <= deadline_guard, spin < dt")
        P.require_key_for(host, key, "bind address")  # before any socket exists
        self.driver = driver
        self.mode = P.Mode.REALTIME if mode == "realtime" else P.Mode.LOCKSTEP
        self.key = key or None
        self.limits = limits
        watchdog = limits.watchdog_periods * dt if mode == "realtime" else limits.lockstep_timeout
        self.safety = SafetySupervisor(limits, watchdog=watchdog, dt=dt)
        self.dt = float(dt)
        self.dt_ns = int(round(dt * 1e9))
        self.guard_ns = int(round(deadline_guard * 1e9))
        self.spin_ns = int(round(spin * 1e9))
        self.retransmit_ns = int(round(retransmit_interval * 1e9))
        self.log_dir = None if log_dir is None else Path(log_dir)
        self._log = log or _log_to_stderr
        self._limited_log = RateLimitedLog(
            self._log
        )  # the lines that anyone can provoke, per topic
        self._net = ServerSockets(host, port, self._log)
        self.sock = self._net.shared  # the socket bound to the server's port
        self.address = self._net.address
        self.uri = self._net.uri
        self._hellos = P.HelloGuard(hello_window) if self.key else None
        self._reply_buckets: dict = {}
        self._foreign_bucket = TokenBucket(FOREIGN_REPLY_BURST, FOREIGN_REPLY_RATE)
        self.rate_limited = 0  # status replies not sent (rate limit)
        self._stop = False
        self._stop_signal: int | None = None
        self._crash: BaseException | None = None
        self._reanchor = False
        self._episode_periods = 0  # 0 = until DISARM
        self.driver_errors = 0
        self.peer = None
        self.session = 0
        self._controls = P.SequenceGuard(P.CONTROL_SEQ_WINDOW)
        self._estops_taken: collections.deque[int] = collections.deque(
            maxlen=16
        )  # seqs of the ESTOPs acted on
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
        self._episode: Episode | None = None
        self._last_episode: Episode | None = None
        self._episodes = 0
        self._sample = 0
        self._prev_applied = ZERO
        self._prev_flags = 0
        self._reading: Reading | None = None

    @property
    def kernel_drops(self) -> int:
        """Datagrams the kernel dropped on the shared socket (its receive buffer was full)."""
        return self._net.kernel_drops

    # --- public ---------------------------------------------------------------------
    def request_stop(self, signum: int | None = None, frame=None) -> None:
        """Stop at the next loop iteration (safe to call from a signal handler: it is one)."""
        if signum is not None and not self._stop:
            self._stop_signal = signum
        self._stop = True

    def run(self) -> None:
        """Serve until :meth:`request_stop`; always ends at zero torque, driver disabled,
        also when the loop or the driver raises (the exception then propagates)."""
        set_timer_slack()
        try:
            self._safe_disable()
            if self.mode == P.Mode.REALTIME:
                self._run_realtime()
            else:
                self._run_lockstep()
        except BaseException as exc:
            self._crash = exc
            raise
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
        torque = self.safety.output(
            torque
        )  # zero unless armed; non-finite -> zero and a latched fault
        try:
            applied = self.driver.write(torque)
        except Exception as exc:  # noqa: BLE001
            self._fault(P.Fault.DRIVER, f"write failed: {exc}")
            return ZERO
        a1, a2 = applied
        if not (
            math.isfinite(a1) and math.isfinite(a2)
        ):  # the driver reports nonsense: stop the arm
            self._fault(
                P.Fault.NONFINITE, f"the driver reports a non-finite applied torque ({a1}, {a2}) Nm"
            )
            return ZERO
        return applied

    def _safe_disable(self) -> bool:
        """Disable the driver; if that fails the motors may still be energized: the latched
        fault becomes DISABLE_FAILED (the client is told) and the terminal says what to do."""
        try:
            self.driver.disable()
            return True
        except BaseException as exc:  # noqa: BLE001 - even sys.exit from a driver must not skip the rest
            self._note("disable-failed", f"driver disable raised {exc!r}")
            self._note("disable-failed", f"ACTION NEEDED: {P.FAULT_ADVICE[P.Fault.DISABLE_FAILED]}")
            if self.safety.fault != P.Fault.DISABLE_FAILED:
                self.safety.escalate(P.Fault.DISABLE_FAILED, f"driver disable failed: {exc}")
            return False

    def _zero_and_disable(self) -> bool:
        """Every armed end: zero torque written first (the supervisor outputs zero once it is
        not armed), then the driver disabled; False if the disable failed."""
        self._write(ZERO)
        return self._safe_disable()

    def _fault(self, fault: P.Fault, detail: str = "") -> None:
        """Latch a fault: zero torque from now on, driver disabled, the client told (once)."""
        if self.safety.state == P.State.FAULT:
            self.driver_errors += 1  # already latched: keep the first fault, do not flood the log
            return
        self.safety.trip(fault, detail)
        self._after_fault()

    def _after_fault(self, reply: tuple[int, int] | None = None) -> None:
        self._zero_and_disable()  # the supervisor outputs zero once latched
        self._accepting = False
        fault = self.safety.fault
        advice = P.FAULT_ADVICE.get(fault)
        self._log(
            f"fault {fault.name}: {self.safety.fault_detail}" + (f" -- {advice}" if advice else "")
        )
        self._end_episode()
        self._send_status(*(reply or (0, 0)), P.Result.OK)

    # --- episodes -------------------------------------------------------------------
    def _begin_episode(self) -> None:
        self._episodes += 1
        self._episode = Episode(
            self._episodes,
            self.dt,
            truth=self._reading is not None and self._reading.true_q is not None,
        )
        self._episode.open_log(self.log_dir, self._log)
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
            self._drain_foreign(FOREIGN_BATCH)  # count what the flood left queued
            episode.limited = self.safety.limited
            self._last_episode = episode
            episode.close_log(
                self._log
            )  # before the answer: after DISARM returns, the log is there
        if reply is not None:
            self._send_status(reply[0], reply[1], P.Result.OK)
        if episode is not None:
            self._log(episode.summary(self.drops.as_dict(), self.kernel_drops, self.rate_limited))
            counters = getattr(self.driver, "counters", None)
            if counters is not None:  # the CAN drivers' lost, late, stale replies (cumulative)
                self._log(f"episode {episode.index}: driver counters {counters()}")
            self._limited_log.flush()
            gc.unfreeze()
            gc.enable()
            gc.collect()

    def _record(
        self, reading: Reading, t: float, wall: float, command, applied, flags: int
    ) -> None:
        """One log row of the current episode (if it keeps a log)."""
        if self._episode is not None:
            self._episode.record(reading, t, wall, command, applied, self._sample, flags, self._log)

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
        if self._sample == 0:
            self.safety.restart_watchdog(
                now_ns()
            )  # the watchdog runs from the episode's first measurement
        self._pending_packet = packet
        self._pending_sent_ns = now_ns()
        self._command = None
        self._accepting = True
        self._send(packet, self.peer)
        if (
            self._episode_periods and self._sample >= self._episode_periods
        ):  # the final sample: no command is due
            self._disarm()
            self._end_episode()

    def _period(self, reading: Reading, t: float, wall: float, command) -> None:
        """Form, write and book the torque of the current period (zero if the reading tripped)."""
        if self.safety.state == P.State.ARMED and not self.safety.check_reading(reading):
            torque, held, limited = ZERO, False, False
        else:
            torque, held, limited = self.safety.torque(
                command, now_ns(), count_miss=self.mode == P.Mode.REALTIME
            )
        faulted = self.safety.state == P.State.FAULT
        applied = self._write(torque)
        flags = (
            (LOG_FLAG_HELD if held else 0)
            | (LOG_FLAG_LIMITED if limited else 0)
            | (LOG_FLAG_FAULT if faulted else 0)
        )
        self._record(reading, t, wall, command, applied, flags)
        if self._episode is not None:
            self._episode.stats.periods += 1
        self._prev_applied = applied
        self._prev_flags = (P.MEAS_HELD if held else 0) | (P.MEAS_LIMITED if limited else 0)
        self._sample += 1
        if faulted:
            self._after_fault()

    # --- the end --------------------------------------------------------------------
    def _why_stopped(self) -> str:
        if self._crash is not None:
            return f"crashed: {self._crash!r}"
        if self._stop_signal is not None:
            return f"stopped by {signal.Signals(self._stop_signal).name}"
        return "stopped"

    def _shutdown(self) -> None:
        """Zero torque, driver disabled, the client told, the log written, sockets closed.

        Each step is guarded on its own (a driver may raise anything, even SystemExit), so
        the zero write and the disable happen whatever came before them.
        """
        why = self._why_stopped()
        armed = self.safety.state == P.State.ARMED
        try:
            if armed:
                self.safety.trip(P.Fault.SHUTDOWN, f"server {why}")
            applied, zero_written = ZERO, False
            if armed or self.mode == P.Mode.REALTIME:
                errors = (
                    self.driver_errors
                )  # _write counts a failed write there (the fault is latched)
                try:
                    applied = self._write(ZERO)
                    zero_written = self.driver_errors == errors
                except BaseException as exc:  # noqa: BLE001
                    self._log(f"the zero write raised {exc!r}; disabling")
            self._safe_disable()
            if armed:
                done = "zero torque written" if zero_written else "the zero-torque write FAILED"
                self._log(f"{why} while armed: {done}, driver disabled")
                try:
                    reading = self._reading
                    if reading is not None and self._episode is not None:
                        wall = (now_ns() - self._episode.start_ns) / 1e9
                        self._record(
                            reading, self._sample * self.dt, wall, None, applied, LOG_FLAG_FAULT
                        )
                    self._end_episode()
                    self._send_status(0, 0, P.Result.OK)
                except BaseException as exc:  # noqa: BLE001
                    self._log(f"after the zero write: {exc!r}")
        finally:
            gc.enable()
            try:
                self.driver.close()
            except BaseException as exc:  # noqa: BLE001
                self._log(f"driver close raised {exc!r}")
            finally:
                self._net.close()
                self._limited_log.flush()
                totals = self.total_drops.as_dict()
                self._log(f"{why}; {self._episodes} episode(s), dropped {totals or 0}")
