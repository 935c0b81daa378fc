"""Tools to attack the arm link from the same machine: a raw client and a flooder.

Written from ``docs/protocol.md`` alone (packets through :mod:`~dahl_gym.hardware.protocol`,
no client code), as an attacker would write them. Used by ``tests/test_hardware_faults.py``
and ``python -m benchmarks.faults``; loopback only.

* :class:`RawClient`: HELLO, controls, and :meth:`RawClient.episode`, a legitimate armed
  episode that answers every measurement with a constant command at once.
* :func:`flood` / ``python -m dahl_gym.hardware.faults flood HOST:PORT RATE SECONDS KIND``:
  datagrams at ``RATE`` per s, paced in 1 ms batches, from one socket.
"""

from __future__ import annotations

import os
import secrets
import socket
import sys
import time

from ..defaults import TORQUE_LIMIT
from . import protocol as P

LOOPBACK = "127.0.0.1"


class RawClient:
    """One UDP socket connected to the server at ``address`` (loopback)."""

    def __init__(self, address, key: bytes | None = None, timeout: float = 5.0) -> None:
        if not P.is_loopback(address[0]):
            raise ValueError("fault tools talk to loopback servers only")
        self.address = tuple(address)
        self.key = key
        self.timeout = timeout
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.connect(self.address)
        self.session = 0
        self.seq = 0
        self.hello_packet = b""  # the last HELLO sent (what a sniffer would have recorded)
        self.notices: list[P.StatusBody] = []

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> RawClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def receive(
        self, kind: P.Kind | None = None, reply_to: int | None = None, timeout: float | None = None
    ) -> P.Packet | None:
        """The next valid packet of ``kind`` (answering ``reply_to``), or None on timeout."""
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            self.sock.settimeout(remaining)
            try:
                data = self.sock.recv(P.RECEIVE_BUFFER)
            except (TimeoutError, ConnectionRefusedError):
                return None
            try:
                packet = P.decode(data, self.key)
            except P.PacketError:
                continue
            if packet.kind == P.Kind.STATUS and packet.body.reply_to == 0:
                self.notices.append(packet.body)
            if (kind is None or packet.kind == kind) and (
                reply_to is None or packet.body.reply_to == reply_to
            ):
                return packet

    def measurement(self, after_seq: int = 0, timeout: float | None = None) -> P.Packet | None:
        """The next measurement newer than ``after_seq`` (lockstep re-sends are skipped)."""
        while True:
            packet = self.receive(P.Kind.MEASUREMENT, timeout=timeout)
            if packet is None or packet.seq > after_seq:
                return packet

    def hello(self, timeout: float | None = None) -> P.StatusBody | None:
        nonce = secrets.randbits(63) or 1
        self.hello_packet = P.encode(
            P.Kind.CONTROL,
            0,
            nonce,
            P.ControlBody(P.Op.HELLO),
            self.key,
            timestamp_ns=time.time_ns(),
        )
        self.sock.send(self.hello_packet)
        reply = self.receive(P.Kind.STATUS, reply_to=nonce, timeout=timeout)
        if reply is None:
            return None
        if reply.body.result == P.Result.OK:
            self.session, self.seq = reply.session, 0
        return reply.body

    def send_control(
        self, op: P.Op, flags: int = 0, seed: int = 0, q0=(0.0, 0.0), periods: int = 0
    ) -> int:
        self.seq += 1
        self.sock.send(
            P.encode(
                P.Kind.CONTROL,
                self.session,
                self.seq,
                P.ControlBody(op, flags, seed, q0, periods),
                self.key,
            )
        )
        return self.seq

    def control(self, op: P.Op, timeout: float | None = None, **fields) -> P.StatusBody | None:
        seq = self.send_control(op, **fields)
        reply = self.receive(P.Kind.STATUS, reply_to=seq, timeout=timeout)
        return None if reply is None else reply.body

    def episode(
        self, periods: int, torque=(0.5, 0.1), time_limit: float = 60.0, q0=None, seed=None
    ) -> dict:
        """ARM (reset, ``periods``) and answer every measurement with ``torque`` at once.

        Returns ``{"result", "periods", "fault", "deadline_misses", "seconds", "measurements"}``
        from the arm side's status after the episode (``fault`` 0 if it ended by itself).
        """
        flags = P.CTRL_RESET | P.CTRL_PERIODS
        flags |= P.CTRL_Q0 if q0 is not None else 0
        flags |= P.CTRL_SEED if seed is not None else 0
        start = time.monotonic()
        reply = self.control(
            P.Op.ARM, flags=flags, periods=periods, q0=q0 or (0.0, 0.0), seed=seed or 0
        )
        if reply is None or reply.result != P.Result.OK:
            return {
                "result": None if reply is None else P.Result(reply.result),
                "periods": 0,
                "fault": None,
            }
        seen = last_seq = 0
        deadline = start + time_limit
        fault = 0
        while time.monotonic() < deadline:
            packet = self.receive(timeout=max(deadline - time.monotonic(), 0.001))
            if packet is None:
                break
            if (
                packet.kind == P.Kind.STATUS and packet.body.state == P.State.FAULT
            ):  # a notice, or the answer to an ESTOP
                fault = packet.body.fault
                break
            if packet.kind != P.Kind.MEASUREMENT or packet.seq <= last_seq:  # (a lockstep re-send)
                continue
            last_seq = packet.seq
            seen += 1
            if packet.body.sample >= periods:  # the final sample: the arm side disarms by itself
                break
            self.sock.send(
                P.encode(
                    P.Kind.COMMAND, self.session, packet.seq, P.CommandBody(tuple(torque)), self.key
                )
            )
        seconds = time.monotonic() - start
        status = None
        for _ in range(20):  # the status may be rate-limited after an attack: ask again
            status = self.control(P.Op.STATUS, timeout=0.2)
            if status is not None:
                break
        return {
            "result": P.Result.OK,
            "periods": status.periods if status else None,
            "fault": fault or (status.fault if status else None),
            "deadline_misses": status.deadline_misses if status else None,
            "dropped": dict(zip((d.name.lower() for d in P.Drop), status.dropped))
            if status
            else {},
            "seconds": seconds,
            "measurements": seen,
        }


def garbage(kind: str, session: int = 0, key: bytes | None = None) -> bytes:
    """One attack datagram: ``garbage`` (random bytes), ``hello`` (unsigned HELLO),
    ``command`` (a well-formed command for session ``session``, at the torque limit),
    ``status`` (a STATUS control)."""
    if kind == "garbage":
        return os.urandom(64)
    if kind == "hello":
        return P.encode(
            P.Kind.CONTROL, 0, secrets.randbits(63) or 1, P.ControlBody(P.Op.HELLO), key
        )
    if kind == "command":
        return P.encode(
            P.Kind.COMMAND, session, secrets.randbits(40), P.CommandBody(TORQUE_LIMIT), key
        )
    if kind == "status":
        return P.encode(
            P.Kind.CONTROL, session, secrets.randbits(40), P.ControlBody(P.Op.STATUS), key
        )
    raise ValueError(f"unknown datagram kind {kind!r}")


def flood(address, rate: float, seconds: float, kind: str = "garbage", session: int = 0) -> int:
    """Send ``kind`` datagrams to ``address`` at ``rate`` per s for ``seconds`` (1 ms batches);
    returns the number sent. A pool of 64 datagrams is made first, so sending costs little."""
    if not P.is_loopback(address[0]):
        raise ValueError("flood only loopback addresses")
    pool = [garbage(kind, session) for _ in range(64)]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setblocking(False)
    sent, start = 0, time.monotonic()
    end = start + seconds
    while True:
        now = time.monotonic()
        if now >= end:
            break
        due = int((now - start) * rate)
        while sent < due:
            try:
                sock.sendto(pool[sent & 63], address)
            except (
                OSError
            ):  # a full buffer (ENOBUFS, EAGAIN) or a refusal: the datagram is lost, as in a flood
                pass
            sent += 1
        time.sleep(0.001)
    sock.close()
    return sent


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if len(argv) not in (5, 6) or argv[0] != "flood":
        print(
            "usage: python -m dahl_gym.hardware.faults flood HOST:PORT RATE SECONDS KIND [SESSION]",
            file=sys.stderr,
        )
        return 2
    host, port = argv[1].rsplit(":", 1)
    sent = flood(
        (host, int(port)),
        float(argv[2]),
        float(argv[3]),
        argv[4],
        int(argv[5]) if len(argv) == 6 else 0,
    )
    print(sent, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
