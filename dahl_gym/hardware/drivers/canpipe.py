"""A point-to-point python-can bus between two processes: the emulated motors' own process.

python-can's ``virtual`` bus lives in one process, so emulated motors on it are a thread
of the server and share its interpreter lock: every reply is a hand-over between the
loop's thread and theirs (``docs/results/hardware-timing.md``, "Where the time goes").
:class:`PipeBus` is a :class:`can.BusABC` on one end of a connected ``AF_UNIX``
``SOCK_SEQPACKET`` socket pair (reliable, ordered, one frame per datagram, no host-wide
name: nothing else on the machine can join it, unlike ``udp_multicast``, which also
delivers a bus's own frames back to it), so the drivers and moteus's ``PythonCan``
transport talk to it as to any python-can bus, and the emulated motors run in a process
of their own (:mod:`.emulator_process`).

Each frame is ``<d d I B B`` (the sender's ``time.perf_counter()``, the time it is due
at the receiver, the arbitration id, flags, the data length) and the data.
``Message.timestamp`` of a received frame is the *sender's* ``time.perf_counter()``
(CLOCK_MONOTONIC, one clock for every process on the host): the emulator starts a
frame's wire time when the host sent it, as a real bus does. ``send(msg, deliver_at=t)``
(the emulator's replies: ``t`` the end of the frame on the emulated wire) sends at once,
and the receiver does not see the frame before ``t``: it sleeps until then (within its
``recv`` timeout) instead of the sender, so a reply costs one wake-up, not two.
"""

from __future__ import annotations

import select
import socket
import struct
import time

from .mit_can import require_can

HEADER = struct.Struct("<ddIBB")
EXTENDED, FD, BRS, ERROR, REMOTE, ESI = 1, 2, 4, 8, 16, 32
MAX_FRAME = HEADER.size + 64


def _bus_class():
    can = require_can()

    class PipeBus(can.BusABC):
        """One end of a socket pair as a python-can bus (see the module docstring)."""

        #: received timestamps are the sender's ``time.perf_counter()``
        monotonic_timestamps = True

        def __init__(self, channel=None, sock: socket.socket | None = None, **kwargs) -> None:
            if sock is None:
                raise ValueError("PipeBus needs sock=, one end of pipe_pair()")
            super().__init__(channel=channel or f"pipe:{sock.fileno()}", **kwargs)
            self.channel_info = f"dahl-gym pipe bus fd {sock.fileno()}"
            self._can_protocol = can.CanProtocol.CAN_FD
            self._sock = sock
            self._sock.setblocking(False)
            self._message = can.Message
            self._wait = [sock]
            self._held: bytes | None = None  # a frame received before it is due

        def _recv_internal(self, timeout: float | None):
            raw = self._held
            if raw is None:
                raw = self._receive(timeout)
                if raw is None:
                    return None, False
            stamp, due, arbitration_id, flags, dlc = HEADER.unpack_from(raw)
            wait = due - time.perf_counter()
            if wait > 0:  # still on the emulated wire
                if timeout is not None and wait > timeout:
                    self._held = raw
                    if timeout > 0:
                        time.sleep(timeout)
                    return None, False
                time.sleep(wait)
            self._held = None
            msg = self._message(
                timestamp=stamp, arbitration_id=arbitration_id, is_extended_id=bool(flags & EXTENDED),
                is_fd=bool(flags & FD), bitrate_switch=bool(flags & BRS), is_error_frame=bool(flags & ERROR),
                is_remote_frame=bool(flags & REMOTE), error_state_indicator=bool(flags & ESI), dlc=dlc,
                data=raw[HEADER.size :], is_rx=True, check=False,
            )  # fmt: skip
            return msg, False

        def _receive(self, timeout: float | None) -> bytes | None:
            sock = self._sock
            try:
                raw = sock.recv(MAX_FRAME)
            except BlockingIOError:
                if timeout is not None and timeout <= 0:
                    return None
                # select, not poll: poll's timeout is whole milliseconds (a 0.3 ms wait
                # would last 1 ms), select's is microseconds
                if not select.select(self._wait, (), (), timeout)[0]:
                    return None
                try:
                    raw = sock.recv(MAX_FRAME)
                except BlockingIOError:
                    return None
            except OSError as exc:
                raise can.CanOperationError(f"pipe bus: {exc}") from None
            if not raw:
                raise can.CanOperationError("pipe bus: the other end closed")
            return raw

        def send(self, msg, timeout: float | None = None, deliver_at: float = 0.0) -> None:
            flags = (
                (EXTENDED if msg.is_extended_id else 0) | (FD if msg.is_fd else 0)
                | (BRS if msg.bitrate_switch else 0) | (ERROR if msg.is_error_frame else 0)
                | (REMOTE if msg.is_remote_frame else 0) | (ESI if msg.error_state_indicator else 0)
            )  # fmt: skip
            data = bytes(msg.data)
            header = HEADER.pack(
                time.perf_counter(), deliver_at, msg.arbitration_id, flags, msg.dlc
            )
            packet = header + data
            try:
                self._sock.send(packet)
            except BlockingIOError:  # the other end is behind by a socket buffer: wait
                if not select.select([], [self._sock], [], timeout)[1]:
                    raise can.CanOperationError("pipe bus: send timed out") from None
                self._sock.send(packet)
            except OSError as exc:
                raise can.CanOperationError(f"pipe bus: {exc}") from None

        def fileno(self) -> int:
            return self._sock.fileno()  # an asyncio can.Notifier reads it without a thread

        def shutdown(self) -> None:
            super().shutdown()
            try:
                self._sock.close()
            except OSError:
                pass

    return PipeBus


_PIPE_BUS = None


def pipe_bus(sock: socket.socket, channel=None):
    """A :class:`PipeBus` on ``sock`` (one end of :func:`pipe_pair`)."""
    global _PIPE_BUS
    if _PIPE_BUS is None:
        _PIPE_BUS = _bus_class()
    return _PIPE_BUS(channel=channel, sock=sock)


def pipe_pair() -> tuple[socket.socket, socket.socket]:
    """Two connected sockets for two :class:`PipeBus` ends (one may go to a child process)."""
    return socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
