"""What the emulated motors (MIT and moteus) share: the simulated arm behind them and the
thread that serves their bus."""

from __future__ import annotations

import threading
import time
from typing import TypeVar

import numpy as np

_E = TypeVar("_E", bound="EmulatedPlant")


class EmulatedPlant:
    """A one-row simulated rig (``self.rig``) that emulated motors drive.

    The subclass sets ``_rig_type``, ``scenario``, ``seed``, ``bus`` (python-can) and
    ``unplugged``, ends its constructor with :meth:`_load_plant`, calls :meth:`_stepped` after
    each period, and implements ``_handle(msg)`` (a frame from the host) and
    ``_complete_round()`` (the period's deadline passed). ``on_step``: called with the plant's
    truth after each reset and period (the emulator process publishes it to the driver,
    :mod:`.emulator_process`)."""

    on_step = None
    thread_name = "emulated-motors"  # the bus thread's name

    def _load_plant(self) -> None:
        """The serving thread's state, then a fresh rig, with the plant's kernels compiled /
        loaded now (not inside a bounded wait)."""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self.reset()
        self.rig.apply(np.zeros((1, 2)))
        self.reset()

    # --- the bus ----------------------------------------------------------------------
    def start(self: _E) -> _E:
        self._thread = threading.Thread(target=self._serve, name=self.thread_name, daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
        self.bus.shutdown()

    def __enter__(self: _E) -> _E:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _wait(self) -> float:
        """s to wait for the next frame: until the round's deadline, else 50 ms."""
        if self._round_deadline is None:
            return 0.05
        return max(0.0, self._round_deadline - time.perf_counter())

    def _tick(self, msg) -> None:
        """Called under the lock at every wake-up of the bus thread, with the frame received
        (None: the wait ran out); moteus: its watchdog."""

    #: False while the frame being handled is superseded (:meth:`_serve`): its reply is not sent
    _answer = True

    def _board(self, msg) -> int | None:
        """The index (0, 1) of the motor ``msg`` is addressed to, or None."""
        return None

    def _serve(self) -> None:
        """Serve the bus: each frame is handled with what is queued behind it. Frames queue
        only when this thread (or the emulator's process) was behind the host, e.g. stopped
        by the machine for 20 ms: the host has gone on sending, a command a period, and has
        closed the rounds of all but its newest commands. A motor's reply to a command
        superseded by a later one to it in the queue is not sent (:attr:`_answer` False
        while it is handled; its period is still run): the host would drain it as late, or
        take it for the answer to its newest command, a measurement as old as the backlog;
        and answering the whole backlog kept the emulator behind for as many periods again
        (``tests/test_hardware_emulator_process.py``, the stall tests). On a real bus a
        motor answers each command within its period, so no such queue forms."""
        recv, board = self.bus.recv, self._board
        while not self._stop.is_set():
            msg = recv(self._wait())
            batch = [msg]
            if msg is not None:
                while (queued := recv(0.0)) is not None:
                    batch.append(queued)
            newest = {board(m): i for i, m in enumerate(batch)} if len(batch) > 1 else None
            with self._lock:
                for i, msg in enumerate(batch):
                    self._tick(msg)
                    if msg is None:
                        if (
                            self._round_deadline is not None
                            and time.perf_counter() >= self._round_deadline
                        ):
                            self._complete_round()
                        continue
                    if self.unplugged:
                        continue
                    if newest is not None:
                        j = board(msg)
                        self._answer = j is None or newest[j] == i
                    self._handle(msg)
                    self._answer = True

    def reset(self, q0=None, seed: int | None = None) -> None:
        """A fresh rig of the scenario with ``seed`` (default the emulator's), at rest at ``q0``."""
        with self._lock:
            seed = self.seed if seed is None else int(seed)
            self.rig = self._rig_type(self.scenario, num_envs=1, rng=seed)
            if q0 is not None:
                self.rig.reset(q0=np.asarray(q0, dtype=np.float64), seed=seed)
            self._pending = [None, None]
            self._round_deadline = None
            self._stepped()

    def _stepped(self) -> None:
        if self.on_step is not None:
            self.on_step(*self.truth())

    def truth(self):
        """The plant's true (q rad, qdot rad/s), each a pair."""
        q, v = self.rig.plant.q[0], self.rig.plant.qdot[0]
        return (float(q[0]), float(q[1])), (float(v[0]), float(v[1]))
