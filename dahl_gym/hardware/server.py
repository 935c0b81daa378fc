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
Any exit path (stop request, any signal in :data:`STOP_SIGNALS`, an exception, ``sys.exit``)
writes zero torque and disables the driver.
"""

from __future__ import annotations

import collections
import errno
import gc
import math
import os
import secrets
import select
import signal
import socket
import struct
import sys
import time
from pathlib import Path

from ..params import SAMPLE_PERIOD
from . import protocol as P
from .drivers import Driver, Reading
from .loglimit import RateLimitedLog
from .safety import ZERO, SafetyLimits, SafetySupervisor
from .timing import TimingStats

LOG_COLUMNS = (
    "t",
    "tau1",
    "tau2",
    "q1",
    "q2",
    "dq1",
    "dq2",
    "cmd1",
    "cmd2",
    "sample",
    "wall",
    "flags",
)
TRUTH_COLUMNS = ("true_q1", "true_q2", "true_dq1", "true_dq2")
LOG_FLAG_HELD, LOG_FLAG_LIMITED, LOG_FLAG_FAULT = 1, 2, 4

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

RECEIVE_BUFFER_BYTES = 1 << 20  # SO_RCVBUF asked for (the kernel caps it at net.core.rmem_max)
FOREIGN_BATCH = 8  # datagrams read from the shared socket per period while armed (~20 us); the kernel drops the rest
POLL_BATCH = (
    64  # datagrams handled per wake-up of the loop (a burst costs one select, not one each)
)
REPLY_BURST, REPLY_RATE = (
    8,
    100.0,
)  # per-source status replies that are rate-limited: burst, then per s
FOREIGN_REPLY_BURST, FOREIGN_REPLY_RATE = 16, 200.0  # all sources other than the session's together
_SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40 if sys.platform.startswith("linux") else None)
_CONTROL_SIZES = (P.HEADER_SIZE + 32, P.HEADER_SIZE + 32 + P.MAC_SIZE)  # a HELLO is one of these
_NO_DROPS = (0,) * P.DROP_SLOTS


def _log_to_stderr(msg: str) -> None:
    try:
        print(f"dahl-gym serve: {msg}", file=sys.stderr, flush=True)
    except (
        OSError,
        ValueError,
    ):  # the terminal is gone (SIGHUP): the log must not stop the zero write
        pass


class _Bucket:
    """A token bucket: ``burst`` events at once, then ``rate`` per second."""

    __slots__ = ("tokens", "stamp", "burst", "rate")

    def __init__(self, burst: int, rate: float) -> None:
        self.tokens, self.stamp, self.burst, self.rate = float(burst), now_ns(), float(burst), rate

    def take(self, t_ns: int) -> bool:
        self.tokens = min(self.burst, self.tokens + (t_ns - self.stamp) * 1e-9 * self.rate)
        self.stamp = t_ns
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False


def _set_timer_slack(ns: int = 1) -> None:
    """Ask Linux for 1 ns timer slack (sleeps wake closer to their deadline); best effort."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL(None).prctl(29, ns, 0, 0, 0)  # PR_SET_TIMERSLACK
        except (OSError, AttributeError):  # pragma: no cover
            pass


def lock_memory() -> str | None:
    """``mlockall(MCL_CURRENT | MCL_FUTURE)``: no page of the server is swapped out or
    faulted in lazily mid-period; returns an error message (not permitted here) or None."""
    if not sys.platform.startswith("linux"):
        return "mlockall: Linux only"
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        if libc.mlockall(1 | 2) != 0:  # MCL_CURRENT | MCL_FUTURE
            return f"mlockall refused: {os.strerror(ctypes.get_errno())} (needs CAP_IPC_LOCK or a large RLIMIT_MEMLOCK)"
    except (OSError, AttributeError) as exc:  # pragma: no cover
        return f"mlockall unavailable: {exc}"
    return None


def set_cpu_affinity(cpus) -> str | None:
    """Pin this process to ``cpus`` (a set of CPU numbers); an error message or None."""
    try:
        os.sched_setaffinity(0, set(cpus))
    except (AttributeError, OSError, ValueError) as exc:
        return f"could not pin to CPU(s) {sorted(cpus)}: {exc}"
    return None


class PortInUse(OSError):
    """The server's UDP port is held by another socket (another ``dahl-gym serve``?)."""


def _proc_address(family: int, ip: str) -> str:
    """``ip`` as /proc/net/udp{,6} prints it (native-endian 32-bit words in hex)."""
    if family == socket.AF_INET:
        return f"{struct.unpack('=I', socket.inet_aton(ip))[0]:08X}"
    return "".join(f"{w:08X}" for w in struct.unpack("=4I", socket.inet_pton(socket.AF_INET6, ip)))


def sockets_sharing_port(sock: socket.socket) -> int | None:
    """How many other UDP sockets of this machine are bound to ``sock``'s port on its address
    (or a wildcard): Linux's /proc/net/udp and udp6; None where those cannot be read."""
    ip, port = sock.getsockname()[:2]
    mine = os.fstat(sock.fileno()).st_ino
    ours = _proc_address(sock.family, ip)
    wildcard_here = not int(ours, 16)
    others = 0
    try:
        for table in ("/proc/net/udp", "/proc/net/udp6"):
            with open(table) as fh:
                next(fh)
                for line in fh:
                    fields = line.split()
                    address, _, hex_port = fields[1].partition(":")
                    if int(hex_port, 16) != port or int(fields[9]) == mine:
                        continue
                    if address == ours or wildcard_here or not int(address, 16):
                        others += 1
    except (OSError, StopIteration, IndexError, ValueError):
        return None
    return others


def bind_exclusive(family: int, host: str, port: int, configure) -> tuple[socket.socket, bool]:
    """A UDP socket bound to (host, port) that no other socket shares; (socket, SO_REUSEPORT on).

    SO_REUSEPORT stays on (the session's own socket joins the port, docs/protocol.md), so
    the kernel would let a second server of the same user bind the port too, and even hand
    port 0 to a port in use: an explicit port is first probed without SO_REUSEPORT, and after
    the bind any other socket on the port (Linux: /proc/net/udp) refuses it (PortInUse) or,
    for port 0, makes the kernel choose again.
    """
    if port:
        probe = socket.socket(family, socket.SOCK_DGRAM)
        try:
            probe.bind((host, port))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise PortInUse(
                    errno.EADDRINUSE,
                    f"UDP port {port} on {host} is in use (another dahl-gym serve?)",
                ) from None
            raise
        finally:
            probe.close()
    for _ in range(64):
        sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            reuseport = configure(sock, reuse=True)
            sock.bind((host, port))
            shared = sockets_sharing_port(sock) if reuseport else 0
        except OSError:
            sock.close()
            raise
        if not shared:
            return sock, reuseport
        sock.close()
        if port:
            raise PortInUse(
                errno.EADDRINUSE, f"UDP port {port} on {host} is in use (another dahl-gym serve?)"
            )
    raise PortInUse(
        errno.EADDRINUSE, f"no free UDP port on {host}: the kernel kept choosing ports in use"
    )


class _Episode:
    """Bookkeeping of one armed episode (from ARM to disarm/fault/stop)."""

    def __init__(self, index: int, dt: float, truth: bool) -> None:
        self.index = index
        self.stats = TimingStats(dt)
        self.log_file = (
            None  # the episode's CSV (a .tmp until the episode ends), rows streamed to it
        )
        self.log_path: Path | None = None
        self.rows = 0  # rows written to log_file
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
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._family = family
        self.sock, self._reuseport = bind_exclusive(family, host, port, self._configure)
        self._session_sock: socket.socket | None = None  # connect()-ed to the session's client
        self._readable = (self.sock,)
        self.address = self.sock.getsockname()[:2]
        self._hellos = P.HelloGuard(hello_window) if self.key else None
        self._reply_buckets: dict = {}
        self._foreign_bucket = _Bucket(FOREIGN_REPLY_BURST, FOREIGN_REPLY_RATE)
        self.rate_limited = 0  # status replies not sent (rate limit)
        self.kernel_drops = (
            0  # datagrams the kernel dropped on the shared socket (its buffer was full)
        )
        self._ancillary = socket.CMSG_SPACE(4) if _SO_RXQ_OVFL is not None else 0
        self._buffer = bytearray(P.RECEIVE_BUFFER)
        self._view = memoryview(self._buffer)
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
        self._episode: _Episode | None = None
        self._last_episode: _Episode | None = None
        self._episodes = 0
        self._sample = 0
        self._prev_applied = ZERO
        self._prev_flags = 0
        self._reading: Reading | None = None
        self.uri = f"udp://{'[' + self.address[0] + ']' if family == socket.AF_INET6 else self.address[0]}:{self.address[1]}"

    @staticmethod
    def _configure(sock: socket.socket, reuse: bool) -> bool:
        """Non-blocking, a large receive buffer, kernel drop counts; True if SO_REUSEPORT is on
        (then the session's socket can share the port)."""
        sock.setblocking(False)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
        except OSError:  # pragma: no cover
            pass
        if _SO_RXQ_OVFL is not None:
            try:
                sock.setsockopt(socket.SOL_SOCKET, _SO_RXQ_OVFL, 1)
            except OSError:  # pragma: no cover
                pass
        if reuse and hasattr(socket, "SO_REUSEPORT"):
            try:  # only a process of the same user may then bind the port too (Linux checks the uid)
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
                return True
            except OSError:  # pragma: no cover
                pass
        return False

    # --- public ---------------------------------------------------------------------
    def request_stop(self, signum: int | None = None, frame=None) -> None:
        """Stop at the next loop iteration (safe to call from a signal handler: it is one)."""
        if signum is not None and not self._stop:
            self._stop_signal = signum
        self._stop = True

    def run(self) -> None:
        """Serve until :meth:`request_stop`; always ends at zero torque, driver disabled,
        also when the loop or the driver raises (the exception then propagates)."""
        _set_timer_slack()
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

    # --- network --------------------------------------------------------------------
    def _send(self, data: bytes, addr) -> None:
        if addr is None:
            return
        try:
            if addr == self.peer and self._session_sock is not None:
                self._session_sock.send(data)
            else:
                self.sock.sendto(data, addr)
        except OSError:  # the client's port is gone (ICMP); the watchdog handles the rest
            pass

    def _open_session_socket(self, addr) -> None:
        """A socket of the session's own on the server's port, connected to ``addr``: the
        kernel then puts that client's datagrams there and everyone else's on ``self.sock``."""
        self._close_session_socket()
        if not self._reuseport:
            return  # sender filtering on the shared socket only
        sock = socket.socket(self._family, socket.SOCK_DGRAM)
        try:
            self._configure(sock, reuse=True)
            sock.bind(self.sock.getsockname())
            sock.connect(addr)
        except OSError as exc:
            sock.close()
            self._log(f"no socket of its own for the session ({exc}); filtering by sender instead")
            return
        self._session_sock = sock
        self._readable = (sock, self.sock)

    def _close_session_socket(self) -> None:
        sock, self._session_sock = self._session_sock, None
        self._readable = (self.sock,)
        if sock is not None:
            sock.close()

    def _reply_allowed(self, addr) -> bool:
        """Rate limit of the replies that anyone can provoke (busy, STATUS, a repeated control)."""
        t = now_ns()
        if addr != self.peer and not self._foreign_bucket.take(t):
            self.rate_limited += 1
            return False
        bucket = self._reply_buckets.get(addr)
        if bucket is None:
            if (
                len(self._reply_buckets) >= 1024
            ):  # bounded: forget them all (the global bucket still holds)
                self._reply_buckets.clear()
            bucket = self._reply_buckets[addr] = _Bucket(REPLY_BURST, REPLY_RATE)
        if bucket.take(t):
            return True
        self.rate_limited += 1
        return False

    def _status_body(
        self, reply_to: int, op: int, result: P.Result, statistics: bool = True
    ) -> P.StatusBody:
        episode = (self._episode or self._last_episode) if statistics else None
        stats = episode.stats if episode else None
        lim = self.limits
        return P.StatusBody(
            reply_to=reply_to, op=op, result=int(result), state=int(self.safety.state), mode=int(self.mode),
            fault=int(self.safety.fault), watchdog_periods=lim.watchdog_periods, dt=self.dt,
            torque_limit=lim.torque_limit, velocity_limit=lim.velocity_limit, joint_range=lim.flat_joint_range,
            periods=stats.periods if stats else 0, deadline_misses=stats.deadline_misses if stats else 0,
            late_commands=stats.late_commands if stats else 0, overruns=stats.overruns if stats else 0,
            retransmissions=episode.retransmissions if episode else 0, limited=self.safety.limited,
            jitter_ns=stats.jitter_ns() if stats else (-1, -1, -1),
            dropped=tuple(self.drops.counts) if statistics else _NO_DROPS, driver=self.driver.describe(),
        )  # fmt: skip

    def _send_status(
        self, reply_to: int, op: int, result: P.Result, addr=None, session=None
    ) -> None:
        if reply_to and addr is None:
            self._last_reply = (reply_to, op, result)
        self._status_seq += 1
        body = self._status_body(reply_to, op, result, statistics=result != P.Result.BUSY)
        sid = self.session if session is None else session
        self._send(
            P.encode(P.Kind.STATUS, sid, self._status_seq, body, self.key), addr or self.peer
        )

    def _drop(self, reason: P.Drop) -> None:
        self.drops.add(reason)
        self.total_drops.add(reason)

    def _note(self, topic: str, message: str) -> None:
        """A log line anyone could provoke often (a HELLO, a refused ARM): rate-limited per topic."""
        self._limited_log.line(topic, message)

    def _poll(self, timeout_ns: int) -> None:
        """Wait up to ``timeout_ns`` for datagrams and handle what is queued (a bounded batch).

        While armed with a session socket only that socket is waited on; the shared one is
        read by :meth:`_drain_foreign`, once per period.
        """
        armed = self.safety.state == P.State.ARMED
        readable = (
            (self._session_sock,) if armed and self._session_sock is not None else self._readable
        )
        try:  # select, not a socket timeout: poll() would round the timeout up to whole milliseconds
            ready = select.select(readable, (), (), max(timeout_ns, 0) / 1e9)[0]
        except (
            InterruptedError
        ):  # pragma: no cover - PEP 475 retries; a stop request is seen by the caller
            return
        for sock in ready:
            if sock is self.sock and armed:
                self._drain_foreign(FOREIGN_BATCH)
            else:
                self._receive_batch(sock, POLL_BATCH)

    def _receive(self, sock: socket.socket):
        """One datagram (n, addr) from ``sock``, or None if none is queued; books kernel drops."""
        try:
            if sock is self.sock and self._ancillary:
                n, ancillary, _, addr = sock.recvmsg_into((self._buffer,), self._ancillary)
                for level, kind, data in ancillary:
                    if level == socket.SOL_SOCKET and kind == _SO_RXQ_OVFL and len(data) >= 4:
                        self.kernel_drops = struct.unpack_from("=I", data)[
                            0
                        ]  # the socket's running total
            else:
                n, addr = sock.recvfrom_into(self._buffer)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError:  # e.g. ICMP port unreachable from a client that went away
            return None
        return n, addr

    def _receive_batch(self, sock: socket.socket, limit: int) -> None:
        for _ in range(limit):
            got = self._receive(sock)
            if got is None:
                return
            n, addr = got
            if (
                self.safety.state == P.State.ARMED and addr != self.peer
            ):  # the sender first, then decode
                self._foreign(n, addr)
                continue
            self._decode_and_handle(n, addr)
            if self._stop:
                return

    def _drain_foreign(self, limit: int) -> None:
        """While armed: read up to ``limit`` datagrams from the shared socket, counted as
        foreign and not decoded (a HELLO there gets a rate-limited ``busy``)."""
        for _ in range(limit):
            got = self._receive(self.sock)
            if got is None:
                return
            n, addr = got
            if (
                addr == self.peer
            ):  # no session socket (or it was being connected): the session's own
                self._decode_and_handle(n, addr)
            else:
                self._foreign(n, addr)

    def _foreign(self, n: int, addr) -> None:
        if n in _CONTROL_SIZES and self._reply_allowed(
            addr
        ):  # maybe a HELLO: it is told busy (rate-limited)
            try:
                packet = P.decode(self._view[:n].tobytes(), self.key)
            except P.PacketError:
                packet = None
            if (
                packet is not None
                and packet.kind == P.Kind.CONTROL
                and packet.body.op == P.Op.HELLO
                and packet.session == 0
            ):
                return self._handle(packet, addr)
        self._drop(P.Drop.FOREIGN)

    def _decode_and_handle(self, n: int, addr) -> None:
        try:
            packet = P.decode(self._view[:n].tobytes(), self.key)
        except P.PacketError as exc:
            self._drop(exc.reason)
            return
        self._handle(packet, addr)

    def _fresh_hello(self, packet: P.Packet) -> bool:
        """With a key: the HELLO's timestamp is within the window and its nonce unseen."""
        return self._hellos is None or self._hellos.check(packet.seq, packet.timestamp_ns)

    def _handle(self, packet: P.Packet, addr) -> None:
        kind = packet.kind
        if kind == P.Kind.COMMAND:
            if addr != self.peer:
                return self._drop(P.Drop.FOREIGN)
            if packet.session != self.session:
                return self._drop(P.Drop.WRONG_SESSION)
            seq = packet.seq
            if (
                self.mode == P.Mode.LOCKSTEP
                and seq == self._last_accepted
                and seq == self._meas_seq - 1
                and seq
            ):
                self._drop(
                    P.Drop.REPLAYED
                )  # the client re-sent its command: our measurement was lost
                return self._send(self._pending_packet, self.peer)
            if self.safety.state != P.State.ARMED:
                return self._drop(P.Drop.UNEXPECTED)
            if seq > self._meas_seq:
                return self._drop(P.Drop.OUT_OF_ORDER)
            if seq == self._last_accepted:
                return self._drop(P.Drop.REPLAYED)
            if (
                seq < self._last_accepted
            ):  # older than the newest taken: out of order, as docs/protocol.md says
                return self._drop(P.Drop.OUT_OF_ORDER)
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
            if (
                addr == self.peer and packet.seq == self._hello_nonce
            ):  # a re-sent HELLO: same session
                self._drop(P.Drop.REPLAYED)
                if self._reply_allowed(addr):
                    self._send_status(packet.seq, body.op, P.Result.OK)
                return
            if not self._fresh_hello(packet):  # a recorded HELLO played again, or a stale one
                return self._drop(P.Drop.REPLAYED)
            if (
                self.safety.state == P.State.ARMED
            ):  # (a foreign HELLO got here through _foreign's rate limit)
                return self._send_status(packet.seq, body.op, P.Result.BUSY, addr=addr, session=0)
            self.session = secrets.randbits(32) or 1
            if addr != self.peer:
                self._open_session_socket(addr)
            self.peer, self._hello_nonce = addr, packet.seq
            self._controls = P.SequenceGuard(P.CONTROL_SEQ_WINDOW)
            self._estops_taken.clear()
            self._note("session", f"session {self.session:08x} with {addr[0]}:{addr[1]}")
            return self._send_status(packet.seq, body.op, P.Result.OK)
        if addr != self.peer:
            return self._drop(P.Drop.FOREIGN)
        if packet.session != self.session:
            return self._drop(P.Drop.WRONG_SESSION)
        reason = self._controls.check(packet.seq)
        if reason is not None:
            resent = (
                reason == P.Drop.REPLAYED and self._last_reply[0] == packet.seq
            )  # our answer was lost
            if body.op == P.Op.ESTOP and packet.seq not in self._estops_taken:
                # an e-stop acts whatever its seq (its session, sender and tag are checked); only a
                # copy of one already acted on is not (a re-send arriving after a CLEAR_FAULT)
                self._note("suspicious", f"ESTOP with seq {packet.seq} ({reason.name.lower()}; newest control taken "
                                         f"{self._controls.last}): acted on (a client bug or a forgery?)")  # fmt: skip
                return self._control(body, packet.seq)
            self._drop(reason)
            if self._controls.too_far_ahead(packet.seq):
                self._note("suspicious", f"{P.Op(body.op).name} with seq {packet.seq}, more than {P.CONTROL_SEQ_WINDOW} "
                                         f"ahead of the newest control taken ({self._controls.last}): dropped")  # fmt: skip
            if resent and self._reply_allowed(addr):
                self._send_status(*self._last_reply)  # answer again
            return
        self._control(body, packet.seq)

    def _control(self, body: P.ControlBody, seq: int) -> None:
        op, safety = body.op, self.safety
        if op == P.Op.ARM:
            if safety.state != P.State.DISARMED:
                return self._send_status(seq, op, P.Result.REFUSED)
            problem = self._arm_problem(body)
            if (
                problem is not None
            ):  # refused before anything reaches the driver; nothing is latched
                self._note("refused", f"ARM refused: {problem}")
                return self._send_status(seq, op, P.Result.REFUSED)
            if body.flags & P.CTRL_RESET:
                try:
                    self.driver.reset(
                        body.q0 if body.flags & P.CTRL_Q0 else None,
                        body.seed if body.flags & P.CTRL_SEED else None,
                    )
                except Exception as exc:  # noqa: BLE001 - a refused reset is a refused ARM, not a fault
                    self._note("refused", f"reset refused: {exc!r}")
                    self._restore_driver()
                    return self._send_status(seq, op, P.Result.REFUSED)
            try:  # the driver is still disabled: a failed read here refuses the ARM, it latches nothing
                reading = self.driver.read()
            except Exception as exc:  # noqa: BLE001
                self._note("refused", f"ARM refused: read after the reset failed: {exc!r}")
                self._restore_driver()
                return self._send_status(seq, op, P.Result.REFUSED)
            self._reading = reading
            bad = safety.violation(reading)
            if bad is not None:
                self._note("refused", f"ARM refused: {bad[1]}")
                if body.flags & P.CTRL_RESET:
                    self._restore_driver()
                return self._send_status(seq, op, P.Result.REFUSED)
            try:
                self.driver.enable()
            except Exception as exc:  # noqa: BLE001
                self._fault(P.Fault.DRIVER, f"enable failed: {exc}")
                return self._send_status(seq, op, P.Result.REFUSED)
            gc.collect()  # now, not in the middle of the episode (automatic GC is off while armed)
            gc.freeze()  # what survives is never scanned again while armed (a late manual collect stays cheap)
            safety.arm(now_ns())
            self._begin_episode()
            self._episode_periods = body.periods if body.flags & P.CTRL_PERIODS else 0
            self._reanchor = (
                True  # the reset took time: the episode's clock starts at the next tick
            )
            self._send_status(seq, op, P.Result.OK)
            if self.mode == P.Mode.LOCKSTEP:
                self._send_measurement(reading, 0.0)
            return
        if op == P.Op.DISARM:
            if safety.state == P.State.ARMED:
                safety.disarm()
                self._zero_and_disable()
                self._accepting = False
                self._end_episode(reply=(seq, op))
                return
            return self._send_status(seq, op, P.Result.OK)
        if op == P.Op.ESTOP:
            self._estops_taken.append(seq)
            if (
                safety.state == P.State.FAULT
            ):  # already at zero torque; the first fault stays latched
                return self._send_status(seq, op, P.Result.OK)
            safety.trip(P.Fault.ESTOP, "e-stop command")
            return self._after_fault(reply=(seq, op))
        if op == P.Op.CLEAR_FAULT:
            # after a driver fault the driver's own state may be what failed: start it afresh, and
            # clear only if that works: a real driver's reset is a status round every motor must
            # answer (a fresh reading of each), so an unplugged arm is not cleared on a stale one
            driver_fault = safety.state == P.State.FAULT and safety.fault in (
                P.Fault.DRIVER,
                P.Fault.DISABLE_FAILED,
            )
            if driver_fault and not (self._restore_driver() and self._safe_disable()):
                self._note(
                    "refused",
                    f"CLEAR_FAULT refused: the driver did not answer ({safety.fault.name} stays latched)",
                )
                return self._send_status(seq, op, P.Result.REFUSED)
            reading = self._read() if safety.state == P.State.FAULT else None
            if safety.state == P.State.FAULT and reading is None:  # the read faulted again
                return self._send_status(seq, op, P.Result.REFUSED)
            return self._send_status(seq, op, safety.clear_fault(reading))
        if op == P.Op.STATUS:
            if self._reply_allowed(self.peer):
                self._send_status(seq, op, P.Result.OK)
            return
        if op == P.Op.BYE:
            if safety.state == P.State.ARMED:
                safety.disarm()
                self._zero_and_disable()
                self._accepting = False
                self._end_episode()
            self._send_status(seq, op, P.Result.OK)
            self.peer, self.session = None, 0
            self._close_session_socket()
            return
        self._drop(P.Drop.UNEXPECTED)  # pragma: no cover - decode refuses unknown ops

    def _arm_problem(self, body: P.ControlBody) -> str | None:
        """Why an ARM's fields must not reach the driver, or None (``docs/protocol.md``)."""
        flags = body.flags
        if flags & (P.CTRL_Q0 | P.CTRL_SEED) and not flags & P.CTRL_RESET:
            return "q0 and seed need the reset flag"
        if flags & P.CTRL_Q0:
            for j, (q, (lo, hi)) in enumerate(zip(body.q0, self.limits.joint_range)):
                if not (math.isfinite(q) and lo <= q <= hi):
                    return f"q0[{j + 1}] = {q!r} rad is not inside the joint range [{lo:.4f}, {hi:.4f}]"
        if flags & P.CTRL_SEED and not 0 <= body.seed < 2**63:
            return f"seed {body.seed} outside [0, 2**63)"
        if flags & P.CTRL_PERIODS and not 1 <= body.periods < 2**32:
            return f"periods {body.periods} outside [1, 2**32)"
        return None

    def _restore_driver(self) -> bool:
        """After a refused reset or a failed read: the driver's default episode (best effort);
        False if the driver refused (a real driver's reset reads every motor: none answered)."""
        try:
            self.driver.reset()
        except Exception as exc:  # noqa: BLE001
            self._note("refused", f"driver reset to its default failed: {exc!r}")
            return False
        return True

    # --- episodes -------------------------------------------------------------------
    def _begin_episode(self) -> None:
        self._episodes += 1
        self._episode = _Episode(
            self._episodes,
            self.dt,
            truth=self._reading is not None and self._reading.true_q is not None,
        )
        self._open_log(self._episode)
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
            self._write_log(episode)  # before the answer: after DISARM returns, the log is there
        if reply is not None:
            self._send_status(reply[0], reply[1], P.Result.OK)
        if episode is not None:
            s = episode.stats
            p50, p99, peak = s.jitter_ns()
            jitter = (
                "n/a (lockstep)"
                if p50 < 0
                else f"jitter p50/p99/max {p50 / 1e3:.0f}/{p99 / 1e3:.0f}/{peak / 1e3:.0f} us"
            )
            self._log(
                f"episode {episode.index}: {s.periods} periods, {s.deadline_misses} deadline misses, "
                f"{s.late_commands} late, {s.overruns} overruns, {jitter}, dropped {self.drops.as_dict() or 0}"
                + (
                    f", {self.kernel_drops} dropped by the kernel so far (receive buffer full)"
                    if self.kernel_drops
                    else ""
                )
                + (
                    f", {self.rate_limited} replies rate-limited so far"
                    if self.rate_limited
                    else ""
                )
                + (f", longest run of misses {s.longest_miss_run}" if s.deadline_misses else "")
            )
            counters = getattr(self.driver, "counters", None)
            if counters is not None:  # the CAN drivers' lost, late, stale replies (cumulative)
                self._log(f"episode {episode.index}: driver counters {counters()}")
            self._limited_log.flush()
            gc.unfreeze()
            gc.enable()
            gc.collect()

    def _open_log(self, episode: _Episode) -> None:
        """Start the episode's CSV (``.csv.tmp`` until it ends); rows are streamed to it."""
        if self.log_dir is None:
            return
        try:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            episode.log_path = self.log_dir / f"episode-{episode.index:04d}.csv"
            episode.log_file = open(
                episode.log_path.with_suffix(".csv.tmp"), "w", buffering=1 << 16
            )  # noqa: SIM115
            episode.log_file.write(
                ",".join(LOG_COLUMNS + (TRUTH_COLUMNS if episode.truth else ())) + "\n"
            )
        except OSError as exc:
            self._log(f"cannot write the episode log: {exc}")
            episode.log_file = None

    def _write_log(self, episode: _Episode) -> None:
        """Close the episode's CSV and move it into place (none if no period ran)."""
        fh, episode.log_file = episode.log_file, None
        if fh is None:
            return
        tmp = episode.log_path.with_suffix(".csv.tmp")
        try:
            fh.close()
            if episode.rows:
                os.replace(tmp, episode.log_path)
                self._log(f"wrote {episode.log_path}")
            else:
                tmp.unlink()
        except OSError as exc:
            self._log(f"cannot write the episode log: {exc}")

    def _record(
        self, reading: Reading, t: float, wall: float, command, applied, flags: int
    ) -> None:
        """One log row, streamed to the episode's file (the file object's buffer bounds the memory)."""
        episode = self._episode
        if episode is None or episode.log_file is None:
            return
        cmd = command if command is not None else (math.nan, math.nan)
        row = (t, applied[0], applied[1], reading.q[0], reading.q[1], reading.qdot[0], reading.qdot[1], cmd[0], cmd[1],
               self._sample, wall, flags)  # fmt: skip
        if episode.truth:
            row += (
                reading.true_q[0],
                reading.true_q[1],
                reading.true_qdot[0],
                reading.true_qdot[1],
            )
        try:
            episode.log_file.write(
                ",".join(repr(v) if isinstance(v, float) else str(v) for v in row) + "\n"
            )
        except OSError as exc:  # a full disk ends the log, not the episode
            self._log(f"episode log stopped: {exc}")
            episode.log_file.close()
            episode.log_file = None
            return
        episode.rows += 1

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
            self.safety.disarm()
            self._zero_and_disable()
            self._accepting = False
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

    # --- the loops ------------------------------------------------------------------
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
            if self._session_sock is not None:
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
                if self._session_sock is not None:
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
                self._close_session_socket()
                self.sock.close()
                self._limited_log.flush()
                totals = self.total_drops.as_dict()
                self._log(f"{why}; {self._episodes} episode(s), dropped {totals or 0}")
