"""Emulated motors in a process of their own (``emulate: {process: true}`` in the rig file).

In the server's process the emulated motors are a thread: they share the interpreter
lock with the 1 kHz loop, and every command and reply of an exchange is a hand-over
between the two threads (``docs/results/hardware-timing.md``, "Where the time goes").
Here they run in a child process (``python -m`` of this module), behind a
:class:`~.canpipe.PipeBus` of a socket pair: the driver sends and receives python-can
messages as on any bus; the firmware-faithful behaviour (wire time from the bitrate,
reply latency, wrap-around, watchdogs) is that of the same emulator classes
(:class:`~.mit_emulator.EmulatedMitMotors`, :class:`~.moteus_emulator.EmulatedMoteus`).

The driver's side (:class:`EmulatorProcess`) has the methods the drivers call on an
in-process emulator: ``reset(q0, seed)`` (a request over a control pipe, answered when
done), ``truth()`` (the plant's true state, which the child publishes after each period
into shared memory under a sequence counter, so a read never waits for the child) and
``stop()``. Fault injection (``drop``, ``delay``, ...) needs the in-process emulator.
The child ends when the server does (its control pipe closes). Where it runs
(:func:`placement`): by default it inherits the server's scheduling policy (``chrt -f``)
and CPUs; ``emulate: {process_priority: N}`` puts it at SCHED_FIFO ``N`` (0: SCHED_OTHER)
and ``process_cpus: [C, ...]`` pins it, e.g. below the client's priority so that the
motors' stand-in does not preempt the 1 kHz loop it stands beside (real motors cost the
host no CPU).
"""

from __future__ import annotations

import gc
import mmap
import os
import socket
import subprocess
import sys
import time
from multiprocessing.connection import Connection

from .canpipe import pipe_bus, pipe_pair
from .rigfile import RigConfig

STARTUP_TIMEOUT = 120.0  # s: the child imports the plant and compiles its kernels
REQUEST_TIMEOUT = 10.0  # s: a reset
TRUTH_BYTES = 5 * 8  # sequence counter, q1, q2, qdot1, qdot2 (float64)
PLACEMENT_KEYS = ("process_priority", "process_cpus")  # emulate: keys read here


def placement(rig: RigConfig) -> tuple[int | None, tuple[int, ...] | None]:
    """``rig.emulate``'s ``process_priority`` (SCHED_FIFO 1-99, 0: SCHED_OTHER; None:
    inherit the server's) and ``process_cpus`` (CPU numbers; None: the server's), checked."""
    emulate = rig.emulate or {}
    priority, cpus = emulate.get("process_priority"), emulate.get("process_cpus")
    if (priority is not None or cpus is not None) and emulate.get("process") is not True:
        raise ValueError("emulate: process_priority and process_cpus need process: true")
    if priority is not None and (
        isinstance(priority, bool) or not isinstance(priority, int) or not 0 <= priority <= 99
    ):
        raise ValueError(
            f"emulate: process_priority must be 0 (SCHED_OTHER) or a SCHED_FIFO priority 1-99, got {priority!r}"
        )
    if cpus is not None:
        if isinstance(cpus, int) and not isinstance(cpus, bool):
            cpus = [cpus]
        if (
            not isinstance(cpus, list | tuple)
            or not cpus
            or any(isinstance(c, bool) or not isinstance(c, int) or c < 0 for c in cpus)
        ):
            raise ValueError(
                f"emulate: process_cpus must be a list of CPU numbers (e.g. [1]), got {cpus!r}"
            )
        cpus = tuple(sorted(set(cpus)))
    return priority, cpus


def _place(priority: int | None, cpus: tuple[int, ...] | None) -> None:
    """Put this process (the child) where :func:`placement` says; raises OSError if refused."""
    if cpus is not None:
        os.sched_setaffinity(0, cpus)
    if priority == 0:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    elif priority is not None:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))


def _serve_child(bus_fd: int, control_fd: int, truth_fd: int) -> None:
    """The child process: the emulator on its end of the pipe bus, until "stop" or EOF."""
    conn = Connection(control_fd)
    shared = mmap.mmap(truth_fd, TRUTH_BYTES)
    truth = memoryview(shared).cast("d")
    _, kind, rig, scenario, seed = conn.recv()
    try:
        try:
            _place(*placement(rig))
        except OSError as exc:
            priority, cpus = placement(rig)
            raise ValueError(
                f"emulate: cannot place the emulator process (process_priority {priority}, "
                f"process_cpus {cpus}): {exc}"
            ) from None
        if kind == "mit-can":
            from .mit_emulator import EmulatedMitMotors as Emulator
        else:
            from .moteus_emulator import EmulatedMoteus as Emulator
        sock = socket.socket(fileno=bus_fd)
        emulator = Emulator(rig, scenario=scenario, seed=seed, bus=pipe_bus(sock))
    except Exception as exc:  # noqa: BLE001 - reported to the driver, which raises it
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return

    def publish(q, qdot) -> None:  # a sequence lock: odd while writing
        truth[0] += 1.0
        truth[1], truth[2], truth[3], truth[4] = q[0], q[1], qdot[0], qdot[1]
        truth[0] += 1.0

    emulator.on_step = publish
    emulator._stepped()
    # The child never stops for a full collection of its ~130 000 objects (the plant's and
    # moteus's imports; ~0.1 s on the shared 2-core machine, 100 silent periods: the
    # 10^6-period moteus soak latched 50 consecutive lost replies at one): what is alive
    # now is frozen, so a collection scans only what the periods allocate.
    gc.collect()
    gc.freeze()
    emulator.start()
    conn.send(("ready", None))
    try:
        while True:
            try:
                request = conn.recv()
            except (EOFError, OSError):
                break
            if request[0] == "reset":
                try:
                    emulator.reset(request[1], request[2])
                    conn.send(("ok", None))
                except Exception as exc:  # noqa: BLE001
                    conn.send(("error", f"{type(exc).__name__}: {exc}"))
            elif request[0] == "stats":
                conn.send(("ok", {"frozen_objects": gc.get_freeze_count(), "policy": os.sched_getscheduler(0),
                                  "priority": os.sched_getparam(0).sched_priority,
                                  "cpus": tuple(sorted(os.sched_getaffinity(0)))}))  # fmt: skip
            elif request[0] == "stop":
                break
    finally:
        emulator.stop()


class EmulatorProcess:
    """The emulated motors of ``rig`` (``kind``: ``mit-can`` or ``moteus``) in a child
    process; ``bus`` is the driver's end of their pipe bus."""

    def __init__(self, kind: str, rig: RigConfig, scenario="paper", seed: int = 0) -> None:
        if kind not in ("mit-can", "moteus"):
            raise ValueError(f"no emulator for driver {kind!r}")
        placement(rig)  # a bad value is refused before a process starts
        ours, theirs = pipe_pair()
        control, control_child = socket.socketpair()
        truth_fd = os.memfd_create("dahl-gym-emulated-truth")
        os.ftruncate(truth_fd, TRUTH_BYTES)
        self._shared = mmap.mmap(truth_fd, TRUTH_BYTES)
        self._truth = memoryview(self._shared).cast("d")
        fds = (theirs.fileno(), control_child.fileno(), truth_fd)
        self._proc = subprocess.Popen(
            [sys.executable, "-m", __name__, *(str(fd) for fd in fds)], pass_fds=fds
        )
        for fd in (theirs, control_child):
            fd.close()
        os.close(truth_fd)
        self._conn = Connection(control.detach())
        self.bus = pipe_bus(ours, channel=f"emulated-{kind}")
        try:
            self._conn.send(("init", kind, rig, scenario, int(seed)))
            self._answer(STARTUP_TIMEOUT, "start the emulated motors")
        except Exception:
            self.stop()
            raise

    @property
    def pid(self) -> int:
        return self._proc.pid

    def _answer(self, timeout: float, what: str):
        try:
            if not self._conn.poll(timeout):
                raise ValueError(f"{what}: the emulator process did not answer in {timeout:g} s")
            status, value = self._conn.recv()
        except (EOFError, OSError):
            raise ValueError(
                f"{what}: the emulator process ended (exit code {self._proc.poll()})"
            ) from None
        if status == "error":
            raise ValueError(f"{what}: {value}")
        return value

    def start(self) -> EmulatorProcess:
        return self  # started in __init__ (the drivers call start() on a thread emulator)

    def reset(self, q0=None, seed: int | None = None) -> None:
        """A fresh plant of the scenario at rest at ``q0`` (rad, 2), with ``seed``."""
        q0 = None if q0 is None else [float(q0[0]), float(q0[1])]
        self._conn.send(("reset", q0, None if seed is None else int(seed)))
        self._answer(REQUEST_TIMEOUT, "reset the emulated plant")

    def stats(self) -> dict:
        """The child's own figures: ``frozen_objects``, the objects it froze out of the
        collector's scans at start (``gc.freeze``); ``policy``, ``priority`` and ``cpus``,
        where it runs (:func:`placement`)."""
        self._conn.send(("stats",))
        return self._answer(REQUEST_TIMEOUT, "the emulator process's stats")

    def truth(self):
        """The plant's true (q rad, qdot rad/s), each a pair, after its last period."""
        t = self._truth
        while True:
            before = t[0]
            q, qdot = (t[1], t[2]), (t[3], t[4])
            if before == t[0] and int(before) % 2 == 0:
                return q, qdot
            time.sleep(0)

    def stop(self) -> None:
        """End the child (it stops its emulator and closes its end of the bus)."""
        if self._proc.poll() is None:
            try:
                self._conn.send(("stop",))
            except (OSError, ValueError):
                pass
            try:
                self._proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait(timeout=5)
        self._conn.close()
        try:
            self.bus.shutdown()
        except Exception:  # noqa: BLE001 - closing a dead bus must not mask the stop
            pass


if __name__ == "__main__":
    _serve_child(*(int(a) for a in sys.argv[1:4]))
