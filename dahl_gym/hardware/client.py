"""The hardware client: :class:`UdpArm`, one arm behind ``dahl-gym serve``.

It implements the sample interface :class:`dahl_gym.arm.Arm`, so trials, envs and
evaluation run on it as on the simulated rig::

    with UdpArm("udp://127.0.0.1:5005") as arm:          # HELLO: a session with the server
        m = arm.reset(seed=0)                             # ARM (+ reset): sample 0
        torque = controller.step(w_d, wdot_d, m.q, m.qdot)
        applied = arm.apply(torque)                       # command for sample 0, wait for sample 1
        print(arm.disarm())                               # the episode's timing statistics

``apply`` sends the command answering the current measurement and blocks until the next
measurement arrives, so the loop is paced by the arm (real time) or advances the
emulator one period per call (lockstep). In real time, measurements that queued up
while the client was slow are skipped (the newest is used, ``skipped`` counts them).
Everything received is checked (:func:`~dahl_gym.hardware.protocol.decode`, session,
sequence); a fault notice from the arm side raises :class:`~dahl_gym.arm.ArmFault`.
"""

from __future__ import annotations

import gc
import math
import os
import secrets
import socket
import time

import numpy as np

from ..arm import Arm, ArmError, ArmFault, Measurement
from . import protocol as P
from .timing import TimingStats, timing_summary

KEY_FILE_ENV = "DAHL_GYM_KEY_FILE"
RESEND_INTERVAL = 0.05  # s: lockstep re-sends an unanswered command this often


def fault_message(uri: str, fault: int) -> str:
    """The client's words for a latched fault: what happened and, where it matters, what to do."""
    name = P.Fault(fault).name
    advice = P.FAULT_ADVICE.get(P.Fault(fault))
    return f"{uri}: the arm side latched fault {name}" + (
        f": {advice}" if advice else "; torque is zero"
    )


class UdpArm(Arm):
    """A session with the arm-side server at ``uri`` (``udp://HOST:PORT``): one arm.

    key: the shared key (required unless HOST is loopback; default from the file named
    by ``DAHL_GYM_KEY_FILE``). timeout: s to wait for any answer before
    :class:`~dahl_gym.arm.ArmError`. Controls are retried ``attempts`` times within the
    timeout. ``current`` is the latest measurement in the client's own (1, 2) arrays,
    overwritten as each new one arrives (no allocation per sample).
    """

    def __init__(
        self, uri: str, key: bytes | None = None, timeout: float = 2.0, attempts: int = 4
    ) -> None:
        host, port = P.parse_udp_uri(uri)
        if key is None and os.environ.get(KEY_FILE_ENV):
            key = P.load_key(os.environ[KEY_FILE_ENV])
        P.require_key_for(host, key, "server")  # before any socket exists
        if not (timeout > 0) or attempts < 1:
            raise ValueError("timeout must be > 0 s and attempts >= 1")
        self.uri = uri
        self.key = key or None
        self.timeout = float(timeout)
        self.attempts = int(attempts)
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        self.sock.connect((host.strip("[]"), port))  # only the server's datagrams reach us
        self._buffer = bytearray(P.RECEIVE_BUFFER)
        self._view = memoryview(self._buffer)
        self.drops = P.DropCounter()
        self.session = 0
        self._control_seq = 0
        self._statuses = P.SequenceGuard()
        self._replies: dict[int, P.StatusBody] = {}
        self._latest: tuple[int, P.MeasurementBody] | None = (
            None  # (seq, body) of the newest measurement
        )
        self._current: tuple[int, P.MeasurementBody] | None = None  # the one being answered
        self._live: Measurement | None = None  # the current measurement's own arrays
        self._command: tuple[int, bytes] | None = None  # (seq, packet) of the last command sent
        self._armed = False
        self._fault_notice: P.StatusBody | None = None
        self.duplicates = 0  # re-sent measurements seen (lockstep retransmissions)
        self.skipped = 0  # measurements passed over because a newer one was queued (real time)
        self.response = TimingStats(
            0.0
        )  # client time from a measurement's arrival to its command, ns
        self._arrival_ns = 0
        self.last_status: P.StatusBody | None = None
        try:
            self._hello()
        except BaseException:
            self.sock.close()
            raise

    # --- receiving ---------------------------------------------------------------------
    def _receive(self, timeout: float) -> bool:
        """Handle at most one datagram within ``timeout`` s; False on timeout."""
        self.sock.settimeout(timeout)
        try:
            n = self.sock.recv_into(self._buffer)
        except (TimeoutError, BlockingIOError):
            return False
        except ConnectionRefusedError:
            self._refused()
        self._dispatch(n)
        return True

    def _refused(self) -> None:
        """The server's port is closed (ICMP). Linux reports that before datagrams still
        queued, so read those first: a shutdown notice among them is what to report."""
        self.sock.setblocking(False)
        try:
            for _ in range(256):
                try:
                    n = self.sock.recv_into(self._buffer)
                except OSError:  # nothing more queued (or the refusal again)
                    break
                self._dispatch(n)
        finally:
            self.sock.setblocking(True)
        self._check_fault()
        last = self.last_status
        if last is not None and last.state == P.State.FAULT and last.fault == P.Fault.SHUTDOWN:
            raise ArmFault(
                P.Fault.SHUTDOWN,
                f"{self.uri}: the server shut down (its notice came first); torque is zero",
            )
        raise ArmError(f"{self.uri}: no server (connection refused)") from None

    def _dispatch(self, n: int) -> None:
        try:
            packet = P.decode(self._view[:n].tobytes(), self.key)
        except P.PacketError as exc:
            self.drops.add(exc.reason)
            return
        kind = packet.kind
        if kind == P.Kind.STATUS:
            body: P.StatusBody = packet.body
            if body.op == P.Op.HELLO and body.reply_to == self._hello_nonce:
                if body.result == P.Result.OK:
                    self.session = packet.session
                self._replies[body.reply_to] = body
                return
            if packet.session != self.session:
                return self.drops.add(P.Drop.WRONG_SESSION)
            reason = self._statuses.check(packet.seq)
            if reason is not None:
                return self.drops.add(reason)
            self.last_status = body
            if body.reply_to:
                self._replies[body.reply_to] = body
            elif body.state == P.State.FAULT:
                self._fault_notice = body
            return
        if packet.session != self.session:
            return self.drops.add(P.Drop.WRONG_SESSION)
        if kind != P.Kind.MEASUREMENT:
            return self.drops.add(P.Drop.UNEXPECTED)
        seq = packet.seq
        latest = self._latest[0] if self._latest else 0
        if seq > latest:
            self._latest = (seq, packet.body)
            self._arrival_ns = time.monotonic_ns()
        elif (
            seq == latest
        ):  # a re-sent measurement (lockstep); our own timer re-sends a lost command
            self.duplicates += 1
        else:
            self.drops.add(P.Drop.OUT_OF_ORDER)

    def _send(self, data: bytes) -> None:
        try:
            self.sock.send(data)
        except ConnectionRefusedError:
            self._refused()

    def _check_fault(self) -> None:
        notice, self._fault_notice = self._fault_notice, None
        if notice is not None:
            self._armed = False
            gc.unfreeze()
            gc.enable()
            if notice.fault == P.Fault.SHUTDOWN:
                raise ArmFault(
                    notice.fault,
                    f"{self.uri}: the server shut down (shutdown notice); torque is zero",
                )
            raise ArmFault(notice.fault, fault_message(self.uri, notice.fault))

    # --- controls ------------------------------------------------------------------------
    def _hello(self) -> None:
        self._hello_nonce = secrets.randbits(63) or 1
        stamp = (
            time.time_ns()
        )  # Unix time: with a key the server takes a HELLO only within its window, once
        packet = P.encode(
            P.Kind.CONTROL,
            0,
            self._hello_nonce,
            P.ControlBody(P.Op.HELLO),
            self.key,
            timestamp_ns=stamp,
        )
        reply = self._exchange(packet, self._hello_nonce)
        if reply.result == P.Result.BUSY:
            raise ArmError(f"{self.uri}: the arm is armed by another client")
        self.mode = P.Mode(reply.mode)
        self.dt = reply.dt
        self.driver = reply.driver
        self.name = f"{self.uri} ({reply.driver}, {self.mode.name.lower()})"
        self.knows_truth = reply.driver.startswith("emulator")
        self.last_status = reply

    def _exchange(self, packet: bytes, reply_to: int) -> P.StatusBody:
        """Send a control and wait for its status, re-sending up to ``attempts`` times."""
        wait = self.timeout / self.attempts
        for _ in range(self.attempts):
            self._send(packet)
            deadline = time.monotonic() + wait
            while reply_to not in self._replies:
                remaining = deadline - time.monotonic()
                if remaining <= 0 or not self._receive(remaining):
                    break
            if reply_to in self._replies:
                return self._replies.pop(reply_to)
        raise ArmError(
            f"{self.uri}: no answer within {self.timeout} s (is `dahl-gym serve` running?)"
        )

    def _request(
        self, op: P.Op, flags: int = 0, seed: int = 0, q0=(0.0, 0.0), periods: int = 0
    ) -> P.StatusBody:
        self._control_seq += 1
        body = P.ControlBody(op, flags, seed, q0, periods)
        return self._exchange(
            P.encode(P.Kind.CONTROL, self.session, self._control_seq, body, self.key),
            self._control_seq,
        )

    def status(self) -> P.StatusBody:
        """The server's state, limits and the current or last episode's statistics."""
        return self._request(P.Op.STATUS)

    def estop(self) -> None:
        """E-stop: zero torque and a latched ESTOP fault on the arm side."""
        self._armed = False
        self._request(P.Op.ESTOP)

    def clear_fault(self) -> bool:
        """Clear a latched fault (the explicit re-arm; ``reset()`` arms again). False if refused."""
        return self._request(P.Op.CLEAR_FAULT).result == P.Result.OK

    def disarm(self) -> dict:
        """End the episode (zero torque); return its statistics (:meth:`episode_stats`)."""
        try:
            self._request(P.Op.DISARM)
        finally:
            self._armed = False
            self._current = None
            gc.unfreeze()
            gc.enable()
        return self.episode_stats()

    # --- the backend interface ---------------------------------------------------------
    def reset(self, q0=None, seed=None, mask=None, periods: int | None = None) -> Measurement:
        """ARM with a reset (see :meth:`dahl_gym.arm.Arm.reset`). periods: the episode's length;
        the arm side then disarms by itself at sample ``periods`` (no command is due for it).
        seed: the emulator's rig seed, an int >= 0 (or one per row: a one-element sequence;
        a Generator gives the seed it was made from, as ``default_rng(s)`` would)."""
        seed = seed_of(seed)
        if mask is not None and not np.all(mask):
            raise ValueError("a UDP backend is one arm: reset(mask=...) must select it")
        if self._armed:
            self.disarm()
        flags = P.CTRL_RESET
        if periods is not None:
            if isinstance(periods, bool) or int(periods) != periods or not 1 <= periods < 2**32:
                raise ValueError(f"periods must be a positive integer, got {periods!r}")
            flags |= P.CTRL_PERIODS
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
                raise ValueError(
                    f"seed must be an int >= 0 over UDP (the emulator's rig seed), got {seed!r}"
                )
            flags |= P.CTRL_SEED
        q = (0.0, 0.0)
        if q0 is not None:
            arr = np.asarray(q0, dtype=np.float64).reshape(-1)
            if arr.shape != (2,) or not np.all(np.isfinite(arr)):
                raise ValueError(f"q0 must be two finite angles in rad, got {q0!r}")
            q, flags = (float(arr[0]), float(arr[1])), flags | P.CTRL_Q0
        self._fault_notice = None
        gc.collect()  # before ARM: the watchdog runs from the first measurement on
        after = (
            self._latest[0] if self._latest else 0
        )  # before ARM: measurement 0 may come right after the reply
        reply = self._request(P.Op.ARM, flags, int(seed or 0), q, int(periods or 0))
        if reply.result != P.Result.OK:
            state, fault = P.State(reply.state).name, P.Fault(reply.fault).name
            advice = P.FAULT_ADVICE.get(P.Fault(reply.fault))
            raise ArmError(f"the arm side refused ARM (state {state}, fault {fault}); clear_fault() re-arms after a fault"
                           + (f"; {advice}" if advice else ""))  # fmt: skip
        self._armed = True
        gc.freeze()  # the objects alive now are never scanned while armed
        gc.disable()  # no collector pauses inside the episode (the server does the same); on again at disarm
        self.response.reset()
        self.duplicates = self.skipped = 0
        self.drops.reset()
        self._command = None
        return self._next_measurement(after).copy()

    @property
    def lockstep(self) -> bool:
        """The server runs in lockstep (a period per command: reproducible)."""
        return self.mode == P.Mode.LOCKSTEP

    @property
    def armed(self) -> bool:
        """An episode is running on the arm side (until :meth:`disarm` or a fault)."""
        return self._armed

    @property
    def current(self) -> Measurement:
        if self._live is None:
            raise ArmError("no measurement: call reset() first")
        return self._live

    def apply(self, torque) -> np.ndarray:
        if not self._armed or self._current is None:
            self._check_fault()
            raise ArmError("the arm is not armed: call reset() first")
        t = np.asarray(torque, dtype=np.float64).reshape(-1)
        if t.shape != (2,):
            raise ValueError(f"torque must have shape (1, 2) or (2,), got {np.shape(torque)}")
        t1, t2 = float(t[0]), float(t[1])
        if not (math.isfinite(t1) and math.isfinite(t2)):
            raise ValueError("torque contains NaN or inf")
        seq = self._current[0]
        packet = P.encode(P.Kind.COMMAND, self.session, seq, P.CommandBody((t1, t2)), self.key)
        self._command = (seq, packet)
        self._send(packet)
        self.response.add_period(time.monotonic_ns() - self._arrival_ns)
        return self._next_measurement(seq).applied_torque.copy()

    def _next_measurement(self, after_seq: int) -> Measurement:
        start = time.monotonic()
        deadline = start + self.timeout
        resend = start + RESEND_INTERVAL
        lockstep = self.mode == P.Mode.LOCKSTEP
        while self._latest is None or self._latest[0] <= after_seq:
            self._check_fault()
            now = time.monotonic()
            if now >= deadline:
                raise ArmError(f"{self.uri}: no measurement within {self.timeout} s")
            if (
                lockstep and now >= resend and self._command is not None
            ):  # our command or its answer was lost
                self._send(self._command[1])
                resend = now + RESEND_INTERVAL
            wait = deadline - now
            if (
                lockstep and self._command is not None
            ):  # no command yet (right after ARM): nothing to re-send
                wait = min(wait, resend - now)
            self._receive(max(wait, 1e-4))
        self._check_fault()
        if self.mode == P.Mode.REALTIME:  # use the newest: drain what queued up
            before = self._latest[1].sample
            self.sock.setblocking(False)
            try:
                while True:
                    try:
                        n = self.sock.recv_into(self._buffer)
                    except (BlockingIOError, ConnectionRefusedError):
                        break
                    self._dispatch(n)
            finally:
                self.sock.setblocking(True)
            self.skipped += self._latest[1].sample - before
            self._check_fault()
        self._current = self._latest
        return self._store(self._current[1])

    def _store(self, body: P.MeasurementBody) -> Measurement:
        """Copy ``body`` into the live measurement's arrays (built at an episode's first)."""
        truth = bool(body.flags & P.MEAS_TRUTH)
        m = self._live
        if m is None or (m.true_q is not None) != truth:
            m = self._live = Measurement(
                sample=np.zeros(1, dtype=np.int64), time=np.zeros(1), q=np.zeros((1, 2)), qdot=np.zeros((1, 2)),
                applied_torque=np.zeros((1, 2)), state=np.zeros(1, dtype=np.int64), fault=np.zeros(1, dtype=np.int64),
                flags=np.zeros(1, dtype=np.int64), true_q=np.zeros((1, 2)) if truth else None,
                true_qdot=np.zeros((1, 2)) if truth else None, encoder_counts=np.zeros((1, 2), dtype=np.int64),
            )  # fmt: skip
        m.sample[0], m.time[0], m.state[0], m.fault[0], m.flags[0] = (
            body.sample,
            body.time,
            body.state,
            body.fault,
            body.flags,
        )
        m.q[0], m.qdot[0], m.applied_torque[0], m.encoder_counts[0] = (
            body.q,
            body.qdot,
            body.applied,
            body.counts,
        )
        if truth:
            m.true_q[0], m.true_qdot[0] = body.true_q, body.true_qdot
        return m

    def episode_stats(self) -> dict:
        """The arm side's statistics of the current or last episode, and the client's."""
        status = self.status() if self._armed else (self.last_status or self.status())
        return status_summary(status, client={
            "duplicates": self.duplicates, "skipped": self.skipped, "dropped": self.drops.as_dict(),
            "response_p50_us": _us(self.response.percentile_ns(50)), "response_p99_us": _us(self.response.percentile_ns(99)),
            "response_max_us": _us(self.response.max_ns if self.response.measured else -1),
        })  # fmt: skip

    def close(self) -> None:
        try:
            if self._armed:
                self.disarm()
            if self.session:
                self._control_seq += 1
                self._send(
                    P.encode(
                        P.Kind.CONTROL,
                        self.session,
                        self._control_seq,
                        P.ControlBody(P.Op.BYE),
                        self.key,
                    )
                )
        except (ArmError, OSError):
            pass
        finally:
            self.session = 0
            self.sock.close()


def seed_of(seed):
    """An int seed for the emulator from what :meth:`dahl_gym.arm.Arm.reset` takes (None, an
    int, a Generator, one per row): a fresh ``default_rng(s)`` gives back ``s``."""
    if seed is None or isinstance(seed, (int, np.integer)):
        return seed
    if not isinstance(seed, np.random.Generator):
        seeds = list(seed)
        if len(seeds) != 1:
            raise ValueError(f"a UDP arm is one arm: got {len(seeds)} seeds")
        return seed_of(seeds[0])
    entropy = getattr(getattr(seed.bit_generator, "seed_seq", None), "entropy", None)
    if isinstance(entropy, int) and 0 <= entropy < 2**63:
        return entropy
    return int(seed.integers(2**63))


def _us(ns: int) -> float | None:
    return None if ns < 0 else ns / 1e3


def status_summary(status: P.StatusBody, **extra) -> dict:
    """A status packet's episode statistics as the timing dict of :func:`timing_summary`."""
    dropped = {P.Drop(i).name.lower(): c for i, c in enumerate(status.dropped) if c}
    return timing_summary(
        status.periods, status.deadline_misses, status.late_commands, status.overruns, status.jitter_ns, dropped,
        mode=P.Mode(status.mode).name.lower(), state=P.State(status.state).name.lower(), fault=P.Fault(status.fault).name.lower(),
        retransmissions=status.retransmissions, limited=status.limited, driver=status.driver, **extra,
    )  # fmt: skip
