"""A loopback UDP proxy that drops, delays and duplicates packets: rehearse a bad link.

    proxy = FaultProxy(server_address, drop=0.05, delay=0.0003, jitter=0.0005, seed=1)
    proxy.start()
    backend = UdpArm(proxy.uri)          # the client talks to the proxy
    ...
    proxy.stop(); print(proxy.counts)

It forwards between one client and the server (both on loopback) in a thread. Faults
apply to the datagram kinds in ``kinds`` (by default measurements and commands, the
periodic stream; controls pass untouched unless listed), in both directions, drawn from
``numpy.random.default_rng(seed)``. Used by the tests and for rehearsals; never binds or
forwards anything that is not loopback.
"""

from __future__ import annotations

import heapq
import select
import socket
import threading
import time

import numpy as np

from .protocol import MAGIC, RECEIVE_BUFFER, Kind, is_loopback


class FaultProxy:
    """Forward ``client <-> server`` with injected loss, delay and duplication.

    drop, duplicate: probabilities per datagram. delay: s added to every affected
    datagram, plus a uniform ``[0, jitter)`` s. kinds: :class:`Kind` values affected.
    """

    def __init__(
        self,
        server: tuple[str, int],
        drop: float = 0.0,
        delay: float = 0.0,
        jitter: float = 0.0,
        duplicate: float = 0.0,
        kinds=(Kind.MEASUREMENT, Kind.COMMAND),
        seed: int = 0,
        host: str = "127.0.0.1",
    ) -> None:
        if not (is_loopback(server[0]) and is_loopback(host)):
            raise ValueError("FaultProxy is for loopback rehearsals only")
        if not (0 <= drop <= 1 and 0 <= duplicate <= 1 and delay >= 0 and jitter >= 0):
            raise ValueError("need 0 <= drop, duplicate <= 1 and delay, jitter >= 0")
        self.server = server
        self.drop, self.delay, self.jitter, self.duplicate = drop, delay, jitter, duplicate
        self.kinds = {int(k) for k in kinds}
        self.rng = np.random.default_rng(seed)
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.front = socket.socket(family, socket.SOCK_DGRAM)
        self.front.bind((host, 0))
        self.back = socket.socket(
            socket.AF_INET6 if ":" in server[0] else socket.AF_INET, socket.SOCK_DGRAM
        )
        self.back.connect(server)
        self.address = self.front.getsockname()[:2]
        self.uri = (
            f"udp://{host}:{self.address[1]}"
            if family == socket.AF_INET
            else f"udp://[{host}]:{self.address[1]}"
        )
        self.client = None
        self.counts = {"forwarded": 0, "dropped": 0, "delayed": 0, "duplicated": 0}
        self._queue: list[tuple[float, int, bool, bytes]] = []  # (due, order, to_server, data)
        self._order = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="FaultProxy", daemon=True)

    def start(self) -> FaultProxy:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.front.close()
        self.back.close()

    def __enter__(self) -> FaultProxy:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _affected(self, data: bytes) -> bool:
        return len(data) > 5 and data[:4] == MAGIC and data[5] in self.kinds

    def _schedule(self, data: bytes, to_server: bool) -> None:
        if self._affected(data):
            if self.rng.random() < self.drop:
                self.counts["dropped"] += 1
                return
            copies = 2 if self.rng.random() < self.duplicate else 1
            self.counts["duplicated"] += copies - 1
            for _ in range(copies):
                lag = self.delay + (self.rng.random() * self.jitter if self.jitter else 0.0)
                if lag > 0:
                    self.counts["delayed"] += 1
                self._order += 1
                heapq.heappush(self._queue, (time.monotonic() + lag, self._order, to_server, data))
            return
        self._order += 1
        heapq.heappush(self._queue, (time.monotonic(), self._order, to_server, data))

    def _flush(self) -> None:
        now = time.monotonic()
        while self._queue and self._queue[0][0] <= now:
            _, _, to_server, data = heapq.heappop(self._queue)
            try:
                if to_server:
                    self.back.send(data)
                elif self.client is not None:
                    self.front.sendto(data, self.client)
                self.counts["forwarded"] += 1
            except OSError:
                pass

    def _run(self) -> None:
        sockets = [self.front, self.back]
        while not self._stop.is_set():
            timeout = 0.01 if not self._queue else max(0.0, self._queue[0][0] - time.monotonic())
            try:
                readable = select.select(sockets, [], [], timeout)[0]
            except (OSError, ValueError):
                return
            for sock in readable:
                try:
                    data, addr = sock.recvfrom(RECEIVE_BUFFER)
                except OSError:
                    continue
                if sock is self.front:
                    self.client = addr
                    self._schedule(data, True)
                else:
                    self._schedule(data, False)
            self._flush()
