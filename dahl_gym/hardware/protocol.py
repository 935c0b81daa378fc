"""The arm link's binary protocol over UDP (``docs/protocol.md``), version 1.

Every datagram is a 32-byte header, a fixed-size payload for its kind, and (when a key is
configured) an HMAC-SHA256 tag over header + payload. All fields are little-endian::

    offset size field
    0      4    magic      b"DAHL"
    4      1    version    1
    5      1    kind       1 measurement, 2 command, 3 control, 4 status
    6      2    flags      bit 0: an HMAC-SHA256 tag (32 bytes) follows the payload
    8      4    session    chosen by the server at HELLO (0 in a HELLO)
    12     4    length     payload length in bytes (the tag not included)
    16     8    seq        sequence number (see below)
    24     8    timestamp  sender's monotonic clock, ns

Sequence numbers: a measurement's ``seq`` counts up over the session; a command carries
the ``seq`` of the measurement it answers; controls carry the client's own counter
(strictly increasing, a HELLO carries a random nonce); a status carries the server's
counter and names the control it answers in ``reply_to``.

:func:`decode` checks everything a single datagram can be checked for (size, magic,
version, kind, length, tag, field values) and raises :class:`PacketError` with a
:class:`Drop` reason; the receivers check session, sender and sequence on top
(:class:`SequenceGuard`) and count every drop by reason (:class:`DropCounter`).
"""

from __future__ import annotations

import hashlib
import hmac
import math
import struct
import time
from dataclasses import dataclass
from enum import IntEnum
from typing import NamedTuple

MAGIC = b"DAHL"
VERSION = 2
HEADER = struct.Struct("<4sBBHIIQq")
HEADER_SIZE = HEADER.size  # 32
MAC_SIZE = 32  # HMAC-SHA256
MAX_PACKET_SIZE = 512  # bytes; anything longer is dropped as oversized
RECEIVE_BUFFER = 2048  # read this much so that an oversized datagram is seen as such
FLAG_AUTH = 0x0001
KNOWN_FLAGS = FLAG_AUTH
MIN_KEY_BYTES = 16


class Kind(IntEnum):
    MEASUREMENT = 1  # server -> client, every period while armed
    COMMAND = 2  # client -> server, the torque answering one measurement
    CONTROL = 3  # client -> server: hello, arm, disarm, e-stop, clear fault, status, bye
    STATUS = 4  # server -> client: the answer to a control, or a fault notice


class Op(IntEnum):
    HELLO = 1
    ARM = 2
    DISARM = 3
    ESTOP = 4
    CLEAR_FAULT = 5
    STATUS = 6
    BYE = 7


class State(IntEnum):
    DISARMED = 0  # zero torque, amplifiers off
    ARMED = 1  # commands are applied (within the limits)
    FAULT = 2  # latched: zero torque until CLEAR_FAULT (the explicit re-arm) and ARM


class Mode(IntEnum):
    REALTIME = 0  # the server's 1 ms clock rules
    LOCKSTEP = 1  # the emulator advances one period per command


class Fault(IntEnum):
    NONE = 0
    WATCHDOG = 1  # no valid command for the watchdog limit
    ESTOP = 2  # e-stop command
    VELOCITY = 3  # |measured qdot| beyond the velocity limit
    JOINT_RANGE = 4  # measured q outside the joint range
    DRIVER = 5  # the driver raised an error
    SHUTDOWN = 6  # the server stopped while armed (a stop signal, an exception, sys.exit)
    NONFINITE = 7  # NaN or inf from the driver, or a non-finite torque on its way to it
    MISS_RATIO = (
        8  # too many of the last periods without a fresh command (SafetyLimits.miss_ratio_limit)
    )
    DISABLE_FAILED = 9  # the driver's disable failed: the motors may still be energized


#: What an operator does about a fault, in the client's error and on the server's terminal.
FAULT_ADVICE = {
    Fault.DRIVER: "the arm side's driver failed (a read, write or enable: a CAN bus or motor problem); "
    "the motors were disabled; check the cable and the motors' power, then clear_fault() and reset()",
    Fault.DISABLE_FAILED: "the arm side could not disable the motors (no answer: the bus or the motors' power is lost): "
    "THE MOTORS MAY STILL BE ENERGIZED; cut the amplifier power (the hardware e-stop) before "
    "going near the arm, then check the CAN cable and the motors",
    Fault.MISS_RATIO: "the client missed most deadlines (too slow for the period, or the machine is overloaded)",
}


class Result(IntEnum):
    OK = 0
    REFUSED = 1  # not allowed in the current state (e.g. ARM while a fault is latched)
    BUSY = 2  # another client holds the armed session


class Drop(IntEnum):
    """Why a datagram was dropped (the index into the status packet's counters)."""

    TRUNCATED = 0  # shorter than its header/kind says
    OVERSIZED = 1  # longer than MAX_PACKET_SIZE
    BAD_MAGIC = 2
    BAD_VERSION = 3
    BAD_KIND = 4  # unknown kind, or unknown flag bits
    BAD_LENGTH = 5  # payload length wrong for the kind, or trailing bytes
    AUTH_MISSING = 6  # a key is configured and the packet has no tag
    AUTH_FAILED = 7  # wrong tag
    AUTH_UNEXPECTED = 8  # a tag but no key configured here
    BAD_VALUE = 9  # NaN/inf torque, unknown op/state/mode/fault code
    WRONG_SESSION = 10
    REPLAYED = (
        11  # the newest seq seen again (a duplicate), or a HELLO seen before / outside the window
    )
    OUT_OF_ORDER = 12  # seq older than the newest taken, a control too far ahead of it, a command for a future measurement
    LATE = 13  # a command that arrived after its deadline (real-time mode)
    FOREIGN = 14  # from an address that is not the session's client (not decoded while armed)
    UNEXPECTED = 15  # a valid packet of a kind this end does not take in its state


DROP_SLOTS = 16
assert len(Drop) == DROP_SLOTS


class PacketError(ValueError):
    """A datagram that must be dropped; ``reason`` is a :class:`Drop`."""

    def __init__(self, reason: Drop, detail: str = "") -> None:
        super().__init__(f"{reason.name.lower()}: {detail}" if detail else reason.name.lower())
        self.reason = reason


# --- payloads ------------------------------------------------------------------------
class MeasurementBody(NamedTuple):
    """What the arm side measured at sample ``sample`` of the episode (SI units)."""

    sample: int  # k, samples since the episode's ARM
    state: int  # State
    mode: int  # Mode
    fault: int  # Fault
    flags: int  # MEAS_* bits
    time: float  # s since the episode start (k h in lockstep; the server clock in real time)
    counts: tuple[int, int]  # raw encoder counts
    q: tuple[float, float]  # rad, measured
    qdot: tuple[float, float]  # rad/s, measured (estimated)
    applied: tuple[float, float]  # Nm, the torque held over the previous period (0 at sample 0)
    true_q: tuple[float, float]  # rad, the emulator's truth (valid if MEAS_TRUTH)
    true_qdot: tuple[float, float]  # rad/s, the emulator's truth (valid if MEAS_TRUTH)


MEAS_TRUTH = 0x1  # true_q / true_qdot are valid (emulator)
MEAS_HELD = 0x2  # the previous period's torque was the held last command (no command in time)
MEAS_LIMITED = 0x4  # the previous period's command was clipped to the torque limit
KNOWN_MEAS_FLAGS = MEAS_TRUTH | MEAS_HELD | MEAS_LIMITED


class CommandBody(NamedTuple):
    torque: tuple[float, float]  # Nm, for the period after the measurement it answers


CTRL_RESET = 0x1  # ARM: start a new episode (the emulator resets its rig)
CTRL_SEED = 0x2  # ARM: ``seed`` is valid (the emulator's draws and noise)
CTRL_Q0 = 0x4  # ARM: ``q0`` is valid (the emulator's initial angles)
CTRL_PERIODS = (
    0x8  # ARM: the episode ends (disarms) after ``periods`` periods, at measurement ``periods``
)
KNOWN_CTRL_FLAGS = CTRL_RESET | CTRL_SEED | CTRL_Q0 | CTRL_PERIODS


class ControlBody(NamedTuple):
    op: int  # Op
    flags: int = 0  # CTRL_* bits
    seed: int = 0
    q0: tuple[float, float] = (0.0, 0.0)  # rad
    periods: int = 0  # ARM with CTRL_PERIODS: the episode's length in periods


class StatusBody(NamedTuple):
    """The server's state, limits and the current (or last) episode's statistics."""

    reply_to: int  # seq of the control answered; 0 for an unsolicited notice
    op: int  # the op answered (0 for a notice)
    result: int  # Result
    state: int
    mode: int
    fault: int
    watchdog_periods: int
    dt: float  # s
    torque_limit: tuple[float, float]  # Nm
    velocity_limit: tuple[float, float]  # rad/s
    joint_range: tuple[float, float, float, float]  # rad: min1, max1, min2, max2
    periods: int
    deadline_misses: int
    late_commands: int
    overruns: int
    retransmissions: int
    limited: int  # periods whose command was clipped
    jitter_ns: tuple[int, int, int]  # p50, p99, max of |period - dt|; -1 = not measured (lockstep)
    dropped: tuple[int, ...]  # DROP_SLOTS counters, by Drop reason
    driver: str  # e.g. "emulator:paper"


Body = MeasurementBody | CommandBody | ControlBody | StatusBody

_MEASUREMENT = struct.Struct("<IBBHId2q10d")
_COMMAND = struct.Struct("<2d")
_CONTROL = struct.Struct("<BBHIq2d")
_STATUS = struct.Struct(f"<QBBBBHHd2d2d4d6I3q{DROP_SLOTS}I32s")
PAYLOAD = {
    Kind.MEASUREMENT: _MEASUREMENT,
    Kind.COMMAND: _COMMAND,
    Kind.CONTROL: _CONTROL,
    Kind.STATUS: _STATUS,
}
BODY_TYPE = {
    Kind.MEASUREMENT: MeasurementBody,
    Kind.COMMAND: CommandBody,
    Kind.CONTROL: ControlBody,
    Kind.STATUS: StatusBody,
}
DRIVER_NAME_BYTES = 32
_U32 = 2**32 - 1


@dataclass(frozen=True)
class Packet:
    kind: Kind
    session: int
    seq: int
    timestamp_ns: int
    body: Body
    authenticated: bool = False


def _pack_body(kind: Kind, body: Body) -> bytes:
    if kind == Kind.MEASUREMENT:
        b = body
        return _MEASUREMENT.pack(
            b.sample & _U32,
            b.state,
            b.mode,
            b.fault,
            b.flags,
            b.time,
            *b.counts,
            *b.q,
            *b.qdot,
            *b.applied,
            *b.true_q,
            *b.true_qdot,
        )
    if kind == Kind.COMMAND:
        return _COMMAND.pack(*body.torque)
    if kind == Kind.CONTROL:
        return _CONTROL.pack(body.op, body.flags, 0, body.periods & _U32, body.seed, *body.q0)
    b = body
    name = b.driver.encode("utf-8")[:DRIVER_NAME_BYTES]
    dropped = tuple(min(int(v), _U32) for v in b.dropped)
    if len(dropped) != DROP_SLOTS:
        raise ValueError(f"status needs {DROP_SLOTS} drop counters, got {len(dropped)}")
    counters = (
        b.periods,
        b.deadline_misses,
        b.late_commands,
        b.overruns,
        b.retransmissions,
        b.limited,
    )
    return _STATUS.pack(
        b.reply_to, b.op, b.result, b.state, b.mode, b.fault, min(b.watchdog_periods, 0xFFFF), b.dt, *b.torque_limit,
        *b.velocity_limit, *b.joint_range, *(min(int(c), _U32) for c in counters), *b.jitter_ns, *dropped, name,
    )  # fmt: skip


def encode(
    kind: Kind,
    session: int,
    seq: int,
    body: Body,
    key: bytes | None = None,
    timestamp_ns: int | None = None,
) -> bytes:
    """One datagram: header, payload and, with ``key``, the HMAC-SHA256 tag."""
    payload = _pack_body(Kind(kind), body)
    flags = FLAG_AUTH if key else 0
    stamp = time.monotonic_ns() if timestamp_ns is None else timestamp_ns
    header = HEADER.pack(MAGIC, VERSION, int(kind), flags, session & _U32, len(payload), seq, stamp)
    data = header + payload
    if key:
        data += hmac.digest(key, data, hashlib.sha256)
    return data


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def _unpack_body(kind: Kind, payload: bytes) -> Body:
    v = PAYLOAD[kind].unpack(payload)
    if kind == Kind.MEASUREMENT:
        sample, state, mode, fault, flags, t = v[:6]
        counts, floats = v[6:8], v[8:]
        if state not in State._value2member_map_ or mode not in Mode._value2member_map_:
            raise PacketError(Drop.BAD_VALUE, "unknown state or mode")
        if fault not in Fault._value2member_map_ or flags & ~KNOWN_MEAS_FLAGS:
            raise PacketError(Drop.BAD_VALUE, "unknown fault code or flags")
        if not _finite(t, *floats[:8]) or (flags & MEAS_TRUTH and not _finite(*floats[8:])):
            raise PacketError(Drop.BAD_VALUE, "NaN or inf in a measurement")
        return MeasurementBody(
            sample,
            state,
            mode,
            fault,
            flags,
            t,
            counts,
            floats[0:2],
            floats[2:4],
            floats[4:6],
            floats[6:8],
            floats[8:10],
        )
    if kind == Kind.COMMAND:
        if not _finite(*v):
            raise PacketError(Drop.BAD_VALUE, "NaN or inf torque")
        return CommandBody(v)
    if kind == Kind.CONTROL:
        op, flags, _, periods, seed, q1, q2 = v
        if op not in Op._value2member_map_ or flags & ~KNOWN_CTRL_FLAGS:
            raise PacketError(Drop.BAD_VALUE, "unknown op or control flags")
        if not _finite(q1, q2):
            raise PacketError(Drop.BAD_VALUE, "NaN or inf q0")
        if flags & CTRL_SEED and seed < 0:
            raise PacketError(Drop.BAD_VALUE, "negative seed")
        if flags & CTRL_PERIODS and periods < 1:
            raise PacketError(Drop.BAD_VALUE, "an episode needs at least one period")
        return ControlBody(op, flags, seed, (q1, q2), periods)
    reply_to, op, result, state, mode, fault, watchdog, dt = v[:8]
    limits = v[8:16]
    counters = v[16:22]
    jitter = v[22:25]
    dropped = v[25 : 25 + DROP_SLOTS]
    name = v[25 + DROP_SLOTS]
    if (op and op not in Op._value2member_map_) or result not in Result._value2member_map_:
        raise PacketError(Drop.BAD_VALUE, "unknown op or result")
    if (
        state not in State._value2member_map_
        or mode not in Mode._value2member_map_
        or fault not in Fault._value2member_map_
    ):
        raise PacketError(Drop.BAD_VALUE, "unknown state, mode or fault")
    if not (math.isfinite(dt) and dt > 0) or any(math.isnan(x) for x in limits):
        raise PacketError(Drop.BAD_VALUE, "bad period or NaN limit")
    try:
        driver = name.rstrip(b"\0").decode("utf-8")
    except UnicodeDecodeError:
        raise PacketError(Drop.BAD_VALUE, "driver name is not UTF-8") from None
    return StatusBody(
        reply_to,
        op,
        result,
        state,
        mode,
        fault,
        watchdog,
        dt,
        limits[0:2],
        limits[2:4],
        limits[4:8],
        *counters,
        jitter,
        dropped,
        driver,
    )


def decode(data: bytes, key: bytes | None = None) -> Packet:
    """Parse and check one datagram; raise :class:`PacketError` (never anything else).

    key: the shared key. With a key every packet must carry a valid tag; without one a
    tagged packet is refused (the two ends disagree on the configuration).
    """
    n = len(data)
    if n > MAX_PACKET_SIZE:
        raise PacketError(Drop.OVERSIZED, f"{n} bytes > {MAX_PACKET_SIZE}")
    if n < HEADER_SIZE:
        raise PacketError(Drop.TRUNCATED, f"{n} bytes < header {HEADER_SIZE}")
    magic, version, kind, flags, session, length, seq, stamp = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise PacketError(Drop.BAD_MAGIC)
    if version != VERSION:
        raise PacketError(Drop.BAD_VERSION, f"version {version}, this end speaks {VERSION}")
    if kind not in Kind._value2member_map_ or flags & ~KNOWN_FLAGS:
        raise PacketError(Drop.BAD_KIND, f"kind {kind}, flags {flags:#x}")
    kind = Kind(kind)
    expected = PAYLOAD[kind].size
    if length != expected:
        raise PacketError(
            Drop.BAD_LENGTH,
            f"{kind.name.lower()} payload is {expected} bytes, header says {length}",
        )
    authenticated = bool(flags & FLAG_AUTH)
    total = HEADER_SIZE + expected + (MAC_SIZE if authenticated else 0)
    if n < total:
        raise PacketError(Drop.TRUNCATED, f"{n} bytes < {total}")
    if n > total:
        raise PacketError(Drop.BAD_LENGTH, f"{n - total} trailing bytes")
    signed = HEADER_SIZE + expected
    if key:
        if not authenticated:
            raise PacketError(Drop.AUTH_MISSING)
        if not hmac.compare_digest(hmac.digest(key, data[:signed], hashlib.sha256), data[signed:]):
            raise PacketError(Drop.AUTH_FAILED)
    elif authenticated:
        raise PacketError(
            Drop.AUTH_UNEXPECTED, "the packet is signed but no key is configured here"
        )
    body = _unpack_body(kind, bytes(data[HEADER_SIZE:signed]))
    return Packet(kind, session, seq, stamp, body, authenticated)


CONTROL_SEQ_WINDOW = (
    64  # a control more than this far ahead of the newest taken is dropped (docs/protocol.md)
)


class SequenceGuard:
    """Accepts strictly increasing sequence numbers: a replay or duplicate (seq seen)
    and an out-of-order packet (older than the newest) are refused.

    ``window``: with it, a seq more than ``window`` ahead of the newest taken is refused
    too (``out_of_order``) and not remembered, so one datagram with seq 2^64 - 1 cannot
    move the newest past every later seq of its sender (the server's rule for controls).
    """

    __slots__ = ("last", "window")

    def __init__(self, window: int | None = None) -> None:
        self.last = -1 if window is None else 0  # windowed: the first seq is 1 .. window
        self.window = window

    def check(self, seq: int) -> Drop | None:
        """None if ``seq`` is new (and remember it), else the drop reason."""
        if seq > self.last:
            if self.window is not None and seq - self.last > self.window:
                return Drop.OUT_OF_ORDER
            self.last = seq
            return None
        return Drop.REPLAYED if seq == self.last else Drop.OUT_OF_ORDER

    def too_far_ahead(self, seq: int) -> bool:
        """True if ``seq`` was (or would be) refused for being beyond the window."""
        return self.window is not None and seq - self.last > self.window


HELLO_WINDOW = (
    60.0  # s: with a key, a HELLO's timestamp (Unix time) must be this close to the server's clock
)


class HelloGuard:
    """Freshness of HELLOs (``docs/protocol.md``, Authentication): with a key a signed HELLO
    carries the sender's Unix time in ns; it is taken only within ``window`` s of this
    clock and only once (its nonce is remembered for as long as it is inside the window).

    Only authenticated HELLOs reach :meth:`check`, so the cache holds legitimate nonces
    only and cannot be filled by someone without the key; ``capacity`` still bounds it.
    """

    __slots__ = ("window_ns", "capacity", "_seen", "clock")

    def __init__(
        self, window: float = HELLO_WINDOW, capacity: int = 4096, clock=time.time_ns
    ) -> None:
        self.window_ns = int(window * 1e9)
        self.capacity = int(capacity)
        self._seen: dict[
            int, int
        ] = {}  # nonce -> its timestamp, ns (insertion order = arrival order)
        self.clock = clock

    def check(self, nonce: int, timestamp_ns: int) -> bool:
        """True (and remember ``nonce``) if the HELLO is fresh; False for a replay or a stale one."""
        now = self.clock()
        if abs(now - timestamp_ns) > self.window_ns or nonce in self._seen:
            return False
        seen = self._seen
        for old in [
            n for n, t in seen.items() if now - t > self.window_ns
        ]:  # outside the window: refused anyway
            del seen[old]
        if len(seen) >= self.capacity:
            return False  # more fresh HELLOs within the window than any client makes: refuse, never forget one
        seen[nonce] = timestamp_ns
        return True


class DropCounter:
    """Dropped datagrams by :class:`Drop` reason."""

    __slots__ = ("counts",)

    def __init__(self) -> None:
        self.counts = [0] * DROP_SLOTS

    def add(self, reason: Drop) -> None:
        self.counts[reason] += 1

    def reset(self) -> None:
        self.counts = [0] * DROP_SLOTS

    @property
    def total(self) -> int:
        return sum(self.counts)

    def as_dict(self) -> dict[str, int]:
        """Non-zero counters by reason name."""
        return {Drop(i).name.lower(): c for i, c in enumerate(self.counts) if c}


# --- keys and addresses ------------------------------------------------------------
def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and ``localhost``; any other name counts as remote."""
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def check_key(key: bytes, where: str = "the shared key") -> None:
    """Raise ValueError for a key too short or all zero bytes (a placeholder, not a secret)."""
    if len(key) < MIN_KEY_BYTES:
        raise ValueError(
            f"{where}: the shared key must be at least {MIN_KEY_BYTES} bytes, got {len(key)}"
        )
    if not any(key):
        raise ValueError(
            f"{where}: the shared key is all zero bytes; make one with `head -c 32 /dev/urandom > KEY && chmod 600 KEY`"
        )


def require_key_for(host: str, key: bytes | None, what: str) -> None:
    """Raise ValueError if ``host`` is not loopback and there is no key (before any socket)."""
    if key is not None:
        check_key(key)
    if not is_loopback(host) and not key:
        raise ValueError(
            f"{what} {host!r} is not loopback: a shared key is required (--key-file, or DAHL_GYM_KEY_FILE); "
            "every packet is then signed with HMAC-SHA256"
        )


MAX_KEY_FILE_BYTES = 4096  # a key file is a few dozen bytes; a larger file is not one


def load_key(path) -> bytes:
    """The shared key from a file: hex text (e.g. from ``openssl rand -hex 32``) or raw bytes.

    Refused, like ssh refuses a private key, if the file is readable or writable by group
    or others (``chmod 600`` it), shorter than 16 bytes or all zero bytes; refused too if it
    is not a regular file (a FIFO would block the read forever) or larger than 4 KiB.
    """
    import os
    import stat

    # O_NONBLOCK: opening a FIFO (or a device) must not wait for a writer; fstat then refuses it
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    with os.fdopen(fd, "rb") as fh:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise ValueError(
                f"{path}: not a regular file (a FIFO, device or directory): a key must be a file"
            )
        mode = stat.S_IMODE(st.st_mode)
        if os.name == "posix" and mode & 0o077:
            raise ValueError(
                f"{path}: permissions {mode:04o} are too open: a key must not be accessible by group or others; "
                f"run `chmod 600 {path}`"
            )
        raw = fh.read(MAX_KEY_FILE_BYTES + 1)
    if len(raw) > MAX_KEY_FILE_BYTES:
        raise ValueError(f"{path}: larger than {MAX_KEY_FILE_BYTES} bytes: not a key file")
    text = raw.strip()
    try:
        key = bytes.fromhex(text.decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        key = raw
    check_key(key, str(path))
    return key


def parse_udp_uri(uri: str) -> tuple[str, int]:
    """``udp://HOST:PORT`` (``udp://[::1]:PORT`` for IPv6) -> (host, port)."""
    from urllib.parse import urlsplit

    parts = urlsplit(uri)
    if parts.scheme != "udp" or not parts.hostname:
        raise ValueError(f"backend must be 'sim' or 'udp://HOST:PORT', got {uri!r}")
    try:
        port = parts.port
    except ValueError:
        port = None
    if not port:
        raise ValueError(f"{uri!r}: missing or bad port (udp://HOST:PORT, port 1-65535)")
    if parts.path not in ("", "/") or parts.query or parts.fragment:
        raise ValueError(f"{uri!r}: expected udp://HOST:PORT and nothing else")
    return parts.hostname, port
