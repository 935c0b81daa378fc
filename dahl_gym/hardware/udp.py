"""The arm side's UDP sockets (``docs/protocol.md``): one bound to the server's port that no
other socket shares, and during a session one of the session's own, connected to its client.

The session's socket is bound to the same port with SO_REUSEPORT and ``connect()``-ed, so
the kernel puts that client's datagrams on it and everyone else's on the shared one: while
armed the server waits on the session's socket only. Datagrams the kernel dropped on the
shared socket (its receive buffer full) are counted (SO_RXQ_OVFL).
"""

from __future__ import annotations

import errno
import os
import socket
import struct
import sys
import time

from . import protocol as P

RECEIVE_BUFFER_BYTES = 1 << 20  # SO_RCVBUF asked for (the kernel caps it at net.core.rmem_max)
_SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40 if sys.platform.startswith("linux") else None)


class PortInUse(OSError):
    """The server's UDP port is held by another socket (another ``dahl-gym serve``?)."""


class TokenBucket:
    """A token bucket: ``burst`` events at once, then ``rate`` per second."""

    __slots__ = ("tokens", "stamp", "burst", "rate")

    def __init__(self, burst: int, rate: float) -> None:
        self.tokens, self.stamp = float(burst), time.monotonic_ns()
        self.burst, self.rate = float(burst), rate

    def take(self, t_ns: int) -> bool:
        self.tokens = min(self.burst, self.tokens + (t_ns - self.stamp) * 1e-9 * self.rate)
        self.stamp = t_ns
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False


def configure_socket(sock: socket.socket, reuse: bool) -> bool:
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
    in_use = f"UDP port {port} on {host} is in use (another dahl-gym serve?)"
    if port:
        probe = socket.socket(family, socket.SOCK_DGRAM)
        try:
            probe.bind((host, port))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise PortInUse(errno.EADDRINUSE, in_use) from None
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
            raise PortInUse(errno.EADDRINUSE, in_use)
    raise PortInUse(
        errno.EADDRINUSE, f"no free UDP port on {host}: the kernel kept choosing ports in use"
    )


class ServerSockets:
    """The shared socket on (host, port) and the session's own; one receive buffer.

    Attributes: ``shared`` (the bound socket), ``session`` (the session's socket or None),
    ``readable`` (what an idle server waits on), ``address`` (host, port), ``uri``,
    ``kernel_drops`` (the shared socket's running total of datagrams the kernel dropped),
    ``view`` (a memoryview of the last datagram's buffer).
    """

    def __init__(self, host: str, port: int, log) -> None:
        self.family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.shared, self.reuseport = bind_exclusive(self.family, host, port, configure_socket)
        self.session: socket.socket | None = None  # connect()-ed to the session's client
        self.readable = (self.shared,)
        self.address = self.shared.getsockname()[:2]
        ip = f"[{self.address[0]}]" if self.family == socket.AF_INET6 else self.address[0]
        self.uri = f"udp://{ip}:{self.address[1]}"
        self.kernel_drops = 0
        self._log = log
        self._ancillary = socket.CMSG_SPACE(4) if _SO_RXQ_OVFL is not None else 0
        self._buffer = bytearray(P.RECEIVE_BUFFER)
        self.view = memoryview(self._buffer)

    def send(self, data: bytes, addr, peer) -> None:
        """To ``addr`` (the session's socket if ``addr`` is the session's ``peer``); a client
        whose port is gone (ICMP) is not an error: the watchdog handles the rest."""
        if addr is None:
            return
        try:
            if addr == peer and self.session is not None:
                self.session.send(data)
            else:
                self.shared.sendto(data, addr)
        except OSError:
            pass

    def open_session(self, addr) -> None:
        """A socket of the session's own on the server's port, connected to ``addr``: the
        kernel then puts that client's datagrams there and everyone else's on ``shared``."""
        self.close_session()
        if not self.reuseport:
            return  # sender filtering on the shared socket only
        sock = socket.socket(self.family, socket.SOCK_DGRAM)
        try:
            configure_socket(sock, reuse=True)
            sock.bind(self.shared.getsockname())
            sock.connect(addr)
        except OSError as exc:
            sock.close()
            self._log(f"no socket of its own for the session ({exc}); filtering by sender instead")
            return
        self.session = sock
        self.readable = (sock, self.shared)

    def close_session(self) -> None:
        sock, self.session = self.session, None
        self.readable = (self.shared,)
        if sock is not None:
            sock.close()

    def receive(self, sock: socket.socket):
        """One datagram (n, addr) from ``sock`` into ``view``, or None if none is queued;
        books the kernel's drops on the shared socket."""
        try:
            if sock is self.shared and self._ancillary:
                n, ancillary, _, addr = sock.recvmsg_into((self._buffer,), self._ancillary)
                for level, kind, data in ancillary:
                    if level == socket.SOL_SOCKET and kind == _SO_RXQ_OVFL and len(data) >= 4:
                        self.kernel_drops = struct.unpack_from("=I", data)[0]  # a running total
            else:
                n, addr = sock.recvfrom_into(self._buffer)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError:  # e.g. ICMP port unreachable from a client that went away
            return None
        return n, addr

    def close(self) -> None:
        self.close_session()
        self.shared.close()
