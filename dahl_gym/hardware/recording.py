"""A driver that records every call and injects faults: the arm side's test double.

    dahl-gym serve --driver dahl_gym.hardware.recording:RecordingDriver     # DAHL_GYM_RECORD=calls.txt

:class:`RecordingDriver` is the emulator (the paper's plant, or ``DAHL_GYM_RECORD_SCENARIO``)
with every driver call written, as it happens, to the file named by ``DAHL_GYM_RECORD``
(one line per call, unbuffered, so the record survives the process being killed) and kept
in ``calls`` when no file is named. One line::

    <monotonic ns> <call> <enabled 0|1> [<tau1> <tau2> | <q0> <seed>]

``DAHL_GYM_INJECT`` (comma-separated ``what=N``) makes the N-th call of a kind misbehave:
``write_raise`` (a RuntimeError), ``write_exit`` (``sys.exit`` from inside the driver),
``write_interrupt`` (KeyboardInterrupt), ``read_raise``, ``applied_nan`` (write reports a
NaN applied torque), ``read_nan`` (a NaN angle), ``disable_raise`` (the N-th disable raises:
a bus that is gone). Only writes while enabled count for the
``write_*`` and ``applied_nan`` kinds. :func:`read_record` parses a record file back.
"""

from __future__ import annotations

import math
import os
import sys
import time
from typing import NamedTuple

from .drivers import EmulatorDriver, Pair, Reading

RECORD_ENV = "DAHL_GYM_RECORD"
INJECT_ENV = "DAHL_GYM_INJECT"
SCENARIO_ENV = "DAHL_GYM_RECORD_SCENARIO"
INJECTIONS = (
    "write_raise",
    "write_exit",
    "write_interrupt",
    "read_raise",
    "applied_nan",
    "read_nan",
    "disable_raise",
)


class Call(NamedTuple):
    t_ns: int  # monotonic clock (the same clock in every process of the machine)
    name: str  # enable, disable, reset, read, write, close
    enabled: bool  # the driver's state when called
    args: tuple  # write: (tau1, tau2) Nm; reset: (q0, seed) as text


def parse_injections(text: str) -> dict[str, int]:
    inject = {}
    for item in filter(None, (part.strip() for part in text.split(","))):
        what, _, n = item.partition("=")
        if what not in INJECTIONS or not n.isdigit() or int(n) < 1:
            raise ValueError(
                f"{INJECT_ENV}: {item!r}; expected WHAT=N (N >= 1) with WHAT one of {', '.join(INJECTIONS)}"
            )
        inject[what] = int(n)
    return inject


class RecordingDriver(EmulatorDriver):
    """The emulator, recording every call (see the module docstring)."""

    def __init__(
        self,
        scenario=None,
        record: str | None = None,
        inject: dict[str, int] | str | None = None,
        **kwargs,
    ) -> None:
        self.calls: list[Call] = []
        path = os.environ.get(RECORD_ENV) if record is None else record
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600) if path else None
        spec = os.environ.get(INJECT_ENV, "") if inject is None else inject
        self.inject = parse_injections(spec) if isinstance(spec, str) else dict(spec)
        self._counts = dict.fromkeys(("write", "read", "disable"), 0)
        self._recording = False  # the emulator's construction calls reset/apply: not driver calls
        super().__init__(scenario or os.environ.get(SCENARIO_ENV, "paper"), **kwargs)
        self._recording = True

    def describe(self) -> str:
        return f"recording:{getattr(self.scenario, 'name', 'custom')}"[:32]

    def _note(self, name: str, *args) -> None:
        if not self._recording:
            return
        call = Call(time.monotonic_ns(), name, self.enabled, args)
        if self._fd is None:
            self.calls.append(call)
        else:
            os.write(
                self._fd,
                f"{call.t_ns} {name} {int(call.enabled)} {', '.join(map(repr, args))}\n".encode(),
            )

    def enable(self) -> None:
        self._note("enable")
        super().enable()

    def disable(self) -> None:
        self._note("disable")
        self._counts["disable"] += 1
        if self.inject.get("disable_raise") == self._counts["disable"]:
            raise RuntimeError(
                f"injected: disable {self._counts['disable']} fails (no answer from the motors)"
            )
        super().disable()

    def reset(self, q0: Pair | None = None, seed: int | None = None) -> None:
        self._note("reset", q0, seed)
        super().reset(q0, seed)

    def read(self) -> Reading:
        self._note("read")
        self._counts["read"] += 1
        n = self._counts["read"]
        if self.inject.get("read_raise") == n:
            raise RuntimeError(f"injected: read {n} fails")
        reading = super().read()
        if self.inject.get("read_nan") == n:
            reading = reading._replace(q=(math.nan, reading.q[1]))
        return reading

    def write(self, torque: Pair) -> Pair:
        self._note("write", float(torque[0]), float(torque[1]))
        if self.enabled:
            self._counts["write"] += 1
            n = self._counts["write"]
            if self.inject.get("write_raise") == n:
                raise RuntimeError(f"injected: write {n} fails")
            if self.inject.get("write_exit") == n:
                sys.exit(f"injected: sys.exit from write {n}")
            if self.inject.get("write_interrupt") == n:
                raise KeyboardInterrupt
            if self.inject.get("applied_nan") == n:
                super().write(torque)
                return (math.nan, 0.0)
        return super().write(torque)

    def close(self) -> None:
        self._note("close")
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def read_record(path) -> list[Call]:
    """The calls in a record file, in order."""
    import ast

    calls = []
    with open(path) as fh:
        for line in fh:
            t, name, enabled, *rest = line.split(" ", 3)
            args = ast.literal_eval(f"({rest[0].strip()},)") if rest and rest[0].strip() else ()
            calls.append(Call(int(t), name, enabled == "1", tuple(args)))
    return calls
