"""Two emulated moteus controllers on python-can's ``virtual`` bus, driven by the simulated plant.

They answer moteus's register protocol as the boards do (CAN-FD frames, arbitration id
``0x8000 | source << 8 | destination`` for a request that wants a reply, the reply
``motor << 8 | host``; the command parsed with ``moteus.protocol.parse_registers``, the
reply written as multiplex RESPONSE subframes of the registers queried), so
:class:`~.moteus_driver.MoteusDriver` runs against them through moteus's own PythonCan
transport. Modes: STOPPED (no torque), POSITION (``kp_scale (position error) + kd_scale
(velocity error) + feedforward``, only ``feedforward_torque`` is used with scales 0, clipped
to ``maximum_torque``). The plant advances one period when both boards have their
command of the round; both then reply with the state after it.

Fault injection per joint (0, 1): ``drop[j]`` replies to drop, ``fault[j]`` a fault code
(the board then replies in mode FAULT), ``unplugged``.

The boards' watchdog, as moteus documents it (``docs/reference/configuration.md``,
``servo.default_timeout_s``; ``docs/protocol/registers.md``, register 0x027 "Watchdog
timeout": 0 uses the default, NaN none), on with ``watchdog=True`` (a lockstep rehearsal
pauses between commands as long as the client likes, so it is off by default): a position-mode board that receives no command
within the command's timeout (``default_timeout`` s, 0.1 as the firmware's default, when
the command gives 0 or none) enters mode 11 TIMEOUT: zero torque here (``servo.timeout_mode``
0, "stopped"), latched until a stop command; a position command does not leave it.
"""

from __future__ import annotations

import math
import struct
import threading

import numpy as np

from .emulated_plant import EmulatedPlant
from .rigfile import RigConfig

MODE, POSITION, VELOCITY, TORQUE, FAULT = 0x000, 0x001, 0x002, 0x003, 0x00F
COMMAND_POSITION, COMMAND_VELOCITY, COMMAND_FEEDFORWARD, COMMAND_KP, COMMAND_KD, COMMAND_MAX_TORQUE = 0x020, 0x021, 0x022, 0x023, 0x024, 0x025
COMMAND_WATCHDOG = 0x027  # s; 0: servo.default_timeout_s, NaN: none
MODE_POSITION, MODE_TIMEOUT = 10, 11
TYPES = ("<b", "<h", "<i", "<f")
INT_SCALES = {POSITION: (0.01, 0.0001, 0.00001), VELOCITY: (0.1, 0.00025, 0.00001), TORQUE: (0.5, 0.01, 0.001)}


def _varuint(value: int) -> bytes:
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        out.append(byte | (0x80 if value else 0))
        if not value:
            return bytes(out)


def encode_response(values: dict[int, tuple[int, float]]) -> bytes:
    """Multiplex RESPONSE subframes for ``{register: (resolution, value)}`` (runs of
    consecutive registers of one resolution share a subframe, as the firmware writes)."""
    out = bytearray()
    registers = sorted(values)
    i = 0
    while i < len(registers):
        start, resolution = registers[i], values[registers[i]][0]
        run = [registers[i]]
        while i + len(run) < len(registers) and registers[i + len(run)] == start + len(run) and values[registers[i + len(run)]][0] == resolution:
            run.append(registers[i + len(run)])
        count = len(run)
        out.append(0x20 | (resolution << 2) | (count if count <= 3 else 0))
        if count > 3:
            out += _varuint(count)
        out += _varuint(start)
        for reg in run:
            value = values[reg][1]
            if resolution == 3:
                out += struct.pack("<f", value)
            else:
                scale = INT_SCALES.get(reg, (1, 1, 1))[resolution]
                raw = int(round(value / scale)) if isinstance(value, float) else int(value)
                limit = (127, 32767, 2**31 - 1)[resolution]
                out += struct.pack(TYPES[resolution], max(-limit, min(limit, raw)))
        i += count
    return bytes(out)


class EmulatedMoteus(EmulatedPlant):
    """Two moteus boards of ``rig`` on its virtual bus (see the module docstring)."""

    def __init__(self, rig: RigConfig, scenario="paper", seed: int = 0, watchdog: bool = False,
                 default_timeout: float | None = 0.1) -> None:  # fmt: skip
        import time

        import can
        from moteus.protocol import parse_registers

        from ...rig import Rig
        from ...scenarios import get_scenario

        if rig.interface != "virtual":
            raise ValueError("emulated moteus boards need bus.interface: virtual")
        self._can, self._parse = can, parse_registers
        self._rig_type = Rig
        self.joints = rig.joints
        self.ids = (rig.joints[0].id, rig.joints[1].id)
        self.scenario = get_scenario(scenario) if isinstance(scenario, str) else scenario
        self.seed = int(seed)
        self.bus = can.Bus(interface="virtual", channel=rig.channel, receive_own_messages=False)
        self.drop = [0, 0]
        self.fault = [0, 0]
        self.unplugged = False
        self.mode = [0, 0]
        self._clock = time.monotonic
        self.watchdog = bool(watchdog)
        self.default_timeout = default_timeout  # s: servo.default_timeout_s (None: nan, no watchdog)
        self.timeouts = [0, 0]
        self._watchdog_deadline: list[float | None] = [None, None]  # monotonic s at which board j times out
        self.periods = 0
        self.last_torque = np.zeros((1, 2))
        self._pending: list[tuple | None] = [None, None]
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self.reset()
        self.rig.apply(np.zeros((1, 2)))  # compile / load the plant's kernels now, not inside a bounded wait
        self.reset()


    def start(self) -> "EmulatedMoteus":
        self._thread = threading.Thread(target=self._serve, name="emulated-moteus", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
        self.bus.shutdown()

    def _serve(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.005 if self.watchdog else 0.05)
            with self._lock:
                if msg is not None and not self.unplugged:
                    self._handle(msg)
                self._check_watchdog(self._clock())

    def _check_watchdog(self, now: float) -> None:
        """A position-mode board past its command's timeout enters mode TIMEOUT (zero torque)."""
        for j in (0, 1):
            deadline = self._watchdog_deadline[j]
            if self.mode[j] == MODE_POSITION and deadline is not None and now > deadline:
                self.mode[j] = MODE_TIMEOUT
                self.timeouts[j] += 1
                self.last_torque[0, j] = 0.0
                self._watchdog_deadline[j] = None

    def _arm_watchdog(self, j: int, command) -> None:
        if not self.watchdog:
            return
        timeout = command.get(COMMAND_WATCHDOG, 0.0)
        timeout = float(timeout) if timeout is not None else 0.0
        if timeout == 0.0:
            timeout = self.default_timeout if self.default_timeout is not None else math.nan
        self._watchdog_deadline[j] = None if not math.isfinite(timeout) or timeout < 0 else self._clock() + timeout

    def _state(self, j: int) -> tuple[float, float]:
        """(position rev, velocity rev/s) of board j's output."""
        joint = self.joints[j]
        q, v = self.rig.plant.q[0, j], self.rig.plant.qdot[0, j]
        return (joint.direction * (q - joint.zero_offset) * joint.gear_ratio / (2 * math.pi),
                joint.direction * v * joint.gear_ratio / (2 * math.pi))  # fmt: skip

    def _reply(self, j: int, source: int, query, torque: float) -> None:
        if self.drop[j] > 0:
            self.drop[j] -= 1
            return
        position, velocity = self._state(j)
        mode = 1 if self.fault[j] else self.mode[j]
        known = {MODE: mode, POSITION: position, VELOCITY: velocity, TORQUE: torque, FAULT: self.fault[j]}
        values = {reg: (res, known.get(reg, 0)) for reg, res in query}
        data = encode_response(values)
        data += b"\x50" * (-len(data) % 4)  # NOP padding (FD lengths)
        self.bus.send(self._can.Message(arbitration_id=(self.ids[j] << 8) | source, data=data, is_extended_id=True, is_fd=True))

    def _handle(self, msg) -> None:
        destination, source = msg.arbitration_id & 0x7F, (msg.arbitration_id >> 8) & 0x7F
        if destination not in self.ids:
            return
        j = self.ids.index(destination)
        parsed = self._parse(bytes(msg.data))
        command, query = parsed.command, parsed.query
        wants_reply = bool(msg.arbitration_id & 0x8000)
        if MODE in command:
            mode = int(command[MODE])
            if not (self.mode[j] == MODE_TIMEOUT and mode == MODE_POSITION):  # TIMEOUT is left by a stop only
                self.mode[j] = mode
            if self.mode[j] == MODE_POSITION:
                self._arm_watchdog(j, command)
        if self.mode[j] == 10 and COMMAND_FEEDFORWARD in command:  # position mode: a torque round
            self._pending[j] = (command, source, query if wants_reply else [])
            if self._pending[0] is None or self._pending[1] is None:
                return
            torques = [0.0, 0.0]
            for k in (0, 1):
                cmd = self._pending[k][0]
                t = float(cmd.get(COMMAND_FEEDFORWARD, 0.0))
                limit = cmd.get(COMMAND_MAX_TORQUE)
                if limit is not None and math.isfinite(limit):
                    t = max(-limit, min(limit, t))
                torques[k] = t if self.mode[k] == 10 and not self.fault[k] else 0.0
                joint = self.joints[k]
                self.last_torque[0, k] = joint.direction * joint.gear_ratio * torques[k]
            pending, self._pending = self._pending, [None, None]
            self.rig.apply(self.last_torque)
            self.periods += 1
            for k in (0, 1):
                if pending[k][2]:
                    self._reply(k, pending[k][1], pending[k][2], torques[k])
            return
        if wants_reply:  # a stop or a query: answer at once, no period passes
            self._reply(j, source, query, 0.0)
