"""The session and its protocol, the half of :class:`~dahl_gym.hardware.server.ArmServer`
that handles datagrams (``docs/protocol.md``): waiting on the sockets, the sender, session
and sequence rules, HELLO and the controls (ARM, DISARM, ESTOP, CLEAR_FAULT, STATUS, BYE),
the commands of an armed episode, STATUS replies and their rate limits, and the drop counts.

Everything received is checked by :func:`~dahl_gym.hardware.protocol.decode` and these rules;
anything else is dropped and counted, never applied. While armed, traffic from any other
address than the session's is read once per period in a bounded batch and counted as
``foreign`` (a HELLO among it gets a rate-limited ``busy``).
"""

from __future__ import annotations

import gc
import math
import secrets
import select
import socket
import time

from . import protocol as P
from .udp import TokenBucket

now_ns = time.monotonic_ns

FOREIGN_BATCH = 8  # datagrams read from the shared socket per period while armed (~20 us); the kernel drops the rest
POLL_BATCH = (
    64  # datagrams handled per wake-up of the loop (a burst costs one select, not one each)
)
REPLY_BURST, REPLY_RATE = (
    8,
    100.0,
)  # per-source status replies that are rate-limited: burst, then per s
FOREIGN_REPLY_BURST, FOREIGN_REPLY_RATE = 16, 200.0  # all sources other than the session's together
_CONTROL_SIZES = (P.HEADER_SIZE + 32, P.HEADER_SIZE + 32 + P.MAC_SIZE)  # a HELLO is one of these
_NO_DROPS = (0,) * P.DROP_SLOTS


class SessionProtocol:
    """Datagram handling of :class:`~dahl_gym.hardware.server.ArmServer` (its base class):
    it works on the server's sockets (``_net``), supervisor (``safety``), driver and episode,
    and calls the server's ``_fault``, ``_after_fault``, ``_begin_episode``, ``_end_episode``,
    ``_zero_and_disable``, ``_safe_disable``, ``_read`` and ``_send_measurement``."""

    def _send(self, data: bytes, addr) -> None:
        self._net.send(data, addr, self.peer)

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
            bucket = self._reply_buckets[addr] = TokenBucket(REPLY_BURST, REPLY_RATE)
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
            (self._net.session,) if armed and self._net.session is not None else self._net.readable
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

    def _receive_batch(self, sock: socket.socket, limit: int) -> None:
        for _ in range(limit):
            got = self._net.receive(sock)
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
            got = self._net.receive(self.sock)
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
                packet = P.decode(self._net.view[:n].tobytes(), self.key)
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
            packet = P.decode(self._net.view[:n].tobytes(), self.key)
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
            return self._handle_command(packet, addr)
        if kind != P.Kind.CONTROL:
            return self._drop(P.Drop.UNEXPECTED)
        body: P.ControlBody = packet.body
        if body.op == P.Op.HELLO:
            return self._handle_hello(packet, addr)
        if addr != self.peer:
            return self._drop(P.Drop.FOREIGN)
        if packet.session != self.session:
            return self._drop(P.Drop.WRONG_SESSION)
        reason = self._controls.check(packet.seq)
        if reason is not None:
            return self._refused_sequence(packet, addr, reason)
        self._control(body, packet.seq)

    def _handle_command(self, packet: P.Packet, addr) -> None:
        """A command of the armed episode: taken if it answers the newest measurement in time."""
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
            self._drop(P.Drop.REPLAYED)  # the client re-sent its command: our measurement was lost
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

    def _handle_hello(self, packet: P.Packet, addr) -> None:
        """A HELLO: a new session (its own socket), the same one again, or ``busy`` while armed."""
        op = packet.body.op
        if packet.session != 0:
            return self._drop(P.Drop.WRONG_SESSION)
        if addr == self.peer and packet.seq == self._hello_nonce:  # a re-sent HELLO: same session
            self._drop(P.Drop.REPLAYED)
            if self._reply_allowed(addr):
                self._send_status(packet.seq, op, P.Result.OK)
            return
        if not self._fresh_hello(packet):  # a recorded HELLO played again, or a stale one
            return self._drop(P.Drop.REPLAYED)
        if (
            self.safety.state == P.State.ARMED
        ):  # (a foreign HELLO got here through _foreign's rate limit)
            return self._send_status(packet.seq, op, P.Result.BUSY, addr=addr, session=0)
        self.session = secrets.randbits(32) or 1
        if addr != self.peer:
            self._net.open_session(addr)
        self.peer, self._hello_nonce = addr, packet.seq
        self._controls = P.SequenceGuard(P.CONTROL_SEQ_WINDOW)
        self._estops_taken.clear()
        self._note("session", f"session {self.session:08x} with {addr[0]}:{addr[1]}")
        return self._send_status(packet.seq, op, P.Result.OK)

    def _refused_sequence(self, packet: P.Packet, addr, reason: P.Drop) -> None:
        """A control whose seq the guard refused: dropped (answered again if our answer was
        lost), except an e-stop not yet acted on."""
        body: P.ControlBody = packet.body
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

    def _control(self, body: P.ControlBody, seq: int) -> None:
        op, safety = body.op, self.safety
        if op == P.Op.ARM:
            return self._arm(body, seq)
        if op == P.Op.DISARM:
            if safety.state == P.State.ARMED:
                self._disarm()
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
            return self._clear_fault(seq, op)
        if op == P.Op.STATUS:
            if self._reply_allowed(self.peer):
                self._send_status(seq, op, P.Result.OK)
            return
        if op == P.Op.BYE:
            if safety.state == P.State.ARMED:
                self._disarm()
                self._end_episode()
            self._send_status(seq, op, P.Result.OK)
            self.peer, self.session = None, 0
            self._net.close_session()
            return
        self._drop(P.Drop.UNEXPECTED)  # pragma: no cover - decode refuses unknown ops

    def _disarm(self) -> None:
        """Disarmed by the client (DISARM, BYE) or the episode's last sample: zero, disable."""
        self.safety.disarm()
        self._zero_and_disable()
        self._accepting = False

    def _arm(self, body: P.ControlBody, seq: int) -> None:
        """ARM: the fields checked, the driver reset (if asked) and read, the reading checked,
        then enabled; any refusal before the enable reaches nothing and latches nothing."""
        op, safety = body.op, self.safety
        if safety.state != P.State.DISARMED:
            return self._send_status(seq, op, P.Result.REFUSED)
        problem = self._arm_problem(body)
        if problem is not None:  # refused before anything reaches the driver; nothing is latched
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
        self._reanchor = True  # the reset took time: the episode's clock starts at the next tick
        self._send_status(seq, op, P.Result.OK)
        if self.mode == P.Mode.LOCKSTEP:
            self._send_measurement(reading, 0.0)

    def _clear_fault(self, seq: int, op: int) -> None:
        # after a driver fault the driver's own state may be what failed: start it afresh, and
        # clear only if that works: a real driver's reset is a status round every motor must
        # answer (a fresh reading of each), so an unplugged arm is not cleared on a stale one
        safety = self.safety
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
