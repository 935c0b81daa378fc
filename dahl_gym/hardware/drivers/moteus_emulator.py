"""Two emulated moteus controllers on python-can's ``virtual`` bus, driven by the simulated plant.

They answer moteus's register protocol as the boards do (CAN-FD frames, arbitration id
``0x8000 | source << 8 | destination`` for a request that wants a reply, the reply
``motor << 8 | host``; the command parsed as ``moteus.protocol.parse_registers`` does
(:func:`.moteus_frames.parse_registers`, equal to it and a fraction of its cost), the
reply written as multiplex RESPONSE subframes of the registers queried), so moteus's own
``Controller`` over its ``PythonCan`` transport drives them, and so does
:class:`~.moteus_driver.MoteusDriver`. What the register reference says
(github mjbots/moteus ``docs/protocol/registers.md``, ``docs/reference/configuration.md``),
the boards do:

* modes (register 0x000): 0 stopped (no torque; a stop clears a fault and the timeout),
  9 current (``q_current * kt``), 10 position (``kp kp_scale (position - p) + kd kd_scale
  (velocity - v) + feedforward``; a NaN position means "the current position", so no
  proportional term; clipped to ``maximum_torque`` and the board's ``max_torque``),
  11 timeout, 15 brake (the phases shorted: ``-brake_damping v``), 1 fault;
* the watchdog (0x027, ``servo.default_timeout_s`` when unset): a position-mode board
  that receives no command for that long latches mode 11, where it damps the output
  (``servo.timeout_mode`` 12, zero velocity: ``-kd v`` within ``timeout_max_torque``)
  until a stop;
* the fault register 0x00f: in mode 1 the fault code; in a control mode the limit being
  applied (102 "the commanded maximum torque", 99 ``servo.max_current_A``), not a fault;
* voltage 0x00d, board temperature 0x00e, motor temperature 0x00a, q/d current 0x004/5;
* each board answers alone: a board commanded without its partner is answered once
  ``HOLD_WINDOW`` has passed (the plant needs both boards' torques for a period; the
  partner holds its last command); a frame with only NOP answers empty (discovery).

The plant advances one period when both boards have their command of the round; both
then reply with the state after it. Wiring that differs from the rig file, through
``emulate:`` or the constructor: ``ids``, ``direction`` (per joint), ``kp``, ``kd`` (the
board gains, Nm/rev and Nm s/rev), ``kt`` (Nm/A), ``max_torque`` (Nm), ``voltage`` (V),
``watchdog`` (false: no mode 11), ``default_timeout`` (s).

Fault injection per joint (0, 1): ``drop[j]`` replies to drop, ``fault[j]`` a fault code
(the board then replies in mode FAULT), ``unplugged``.
"""

from __future__ import annotations

import math
import struct
import time

import numpy as np

from .cantime import fd_length
from .emulated_plant import EmulatedPlant
from .moteus_frames import _varuint
from .rigfile import RigConfig

MODE, POSITION, VELOCITY, TORQUE, FAULT = 0x000, 0x001, 0x002, 0x003, 0x00F
(
    COMMAND_POSITION,
    COMMAND_VELOCITY,
    COMMAND_FEEDFORWARD,
    COMMAND_KP,
    COMMAND_KD,
    COMMAND_MAX_TORQUE,
) = 0x020, 0x021, 0x022, 0x023, 0x024, 0x025
TYPES = ("<b", "<h", "<i", "<f")
#: The integer mappings of registers.md "Mappings" (int8, int16, int32 LSB).
INT_SCALES = {POSITION: (0.01, 0.0001, 0.00001), VELOCITY: (0.1, 0.00025, 0.00001), TORQUE: (0.5, 0.01, 0.001),
              0x004: (1.0, 0.1, 0.001), 0x005: (1.0, 0.1, 0.001), 0x00A: (1.0, 0.1, 0.001),
              0x00D: (0.5, 0.1, 0.001), 0x00E: (1.0, 0.1, 0.001)}  # fmt: skip
Q_CURRENT, D_CURRENT, MOTOR_TEMPERATURE, VOLTAGE, TEMPERATURE = 0x004, 0x005, 0x00A, 0x00D, 0x00E
COMMAND_Q_CURRENT, COMMAND_TIMEOUT = 0x01C, 0x027
STOPPED, FAULTED, CURRENT, POSITION_MODE, TIMEOUT, BRAKE = 0, 1, 9, 10, 11, 15
MODE_TIMEOUT = TIMEOUT  # the name docs/hardware.md and the CAN-timeout tests use
LIMIT_MAX_CURRENT, LIMIT_MAX_TORQUE = 99, 102  # registers.md, 0x00f: limits, not faults
HOLD_WINDOW = 0.02  # s: a board commanded without its partner is answered after this


def encode_response(values: dict[int, tuple[int, float]]) -> bytes:
    """Multiplex RESPONSE subframes for ``{register: (resolution, value)}`` (runs of
    consecutive registers of one resolution share a subframe, as the firmware writes)."""
    out = bytearray()
    registers = sorted(values)
    i = 0
    while i < len(registers):
        start, resolution = registers[i], values[registers[i]][0]
        run = [registers[i]]
        while (
            i + len(run) < len(registers)
            and registers[i + len(run)] == start + len(run)
            and values[registers[i + len(run)]][0] == resolution
        ):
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

    thread_name = "emulated-moteus"

    def __init__(self, rig: RigConfig, scenario="paper", seed: int = 0, bus=None, **wiring) -> None:
        import can

        from ...rig import Rig
        from ...scenarios import get_scenario
        from .moteus_frames import parse_registers

        if rig.interface != "virtual":
            raise ValueError("emulated moteus boards need bus.interface: virtual")
        options = {**(rig.emulate or {}), **wiring}
        known = {"process", "process_priority", "process_cpus", "scenario", "ids", "direction", "kp", "kd", "kt", "max_torque", "voltage", "watchdog", "default_timeout",
                 "brake_damping", "timeout_max_torque"}  # fmt: skip
        unknown = set(options) - known
        if unknown:
            raise ValueError(f"emulate: unknown key(s) {sorted(unknown)}; known: {sorted(known)}")
        self._can, self._parse = can, parse_registers
        self._rig_type = Rig
        self.joints = rig.joints
        self.ids = tuple(int(i) for i in options.get("ids", (rig.joints[0].id, rig.joints[1].id)))
        mount = tuple(int(d) for d in options.get("direction", (1, 1)))
        self.sign = tuple(m * j.direction for m, j in zip(mount, rig.joints))
        self.kp = float(options.get("kp", 4.0))  # Nm/rev, the board's pid_position gains
        self.kd = float(options.get("kd", 0.1))  # Nm s/rev
        self.kt = float(options.get("kt", 0.1))  # Nm/A
        self.max_torque = float(options.get("max_torque", 30.0))  # Nm, servo.max_current_A * kt
        self.voltage = float(options.get("voltage", 24.0))
        self.watchdog = bool(options.get("watchdog", True))
        self.default_timeout = float(
            options.get("default_timeout", 0.1)
        )  # s, servo.default_timeout_s
        self.brake_damping = float(options.get("brake_damping", 0.5))  # Nm s/rev, shorted phases
        self.timeout_max_torque = float(
            options.get("timeout_max_torque", 5.0)
        )  # Nm, servo.timeout_max_torque_Nm
        self.scenario = get_scenario(scenario) if isinstance(scenario, str) else scenario
        self.seed = int(seed)
        if bus is None:
            bus = can.Bus(interface="virtual", channel=rig.channel, receive_own_messages=False)
        self.bus = bus
        # a pipe bus stamps a frame with the host's send time (the watchdog's clock: _arrival)
        self._sent_at = bool(getattr(bus, "monotonic_timestamps", False))
        self.drop = [0, 0]
        self.fault = [0, 0]
        self.unplugged = False
        self.mode = [STOPPED, STOPPED]
        self.commands: list[dict] = [{}, {}]  # each board's last command registers
        self.limit = [0, 0]  # the limit code of the last period (0x00f in a control mode)
        self.torque = [0.0, 0.0]  # each board's output torque over the last period, Nm
        self.deadline: list[float | None] = [None, None]  # the watchdog's expiry, host time
        self.timeouts = [0, 0]  # watchdog expiries counted per board
        self.periods = 0
        self.last_torque = np.zeros((1, 2))
        self._pending: list[tuple | None] = [None, None]
        self._round_deadline: float | None = None
        self._load_plant()

    def _wait(self) -> float:
        """s to wait for the next frame: until the round's or a watchdog's deadline, 50 ms at most."""
        wakeups = [t for t in (self._round_deadline, *self.deadline) if t is not None]
        return 0.05 if not wakeups else min(0.05, max(0.0, min(wakeups) - time.perf_counter()))

    def _arrival(self, msg) -> float:
        """Host time (``time.perf_counter``) at which ``msg`` reached the boards: on a pipe
        bus (:mod:`.canpipe`, the boards' own process) the time the host sent it, else (or
        with no frame) now. A board reads a frame when it is on the wire; the boards'
        process, descheduled for 20 ms with the host's commands queued for it, must judge
        its watchdog by when they were sent, or a stall of the emulator, which real boards
        do not have, latches mode 11 for commands that came in time (a host that sent
        nothing for that long still trips it)."""
        now = time.perf_counter()
        if msg is not None and self._sent_at and msg.timestamp < now:
            return msg.timestamp
        return now

    def _tick(self, msg) -> None:
        self._check_watchdog(self._arrival(msg))

    def _check_watchdog(self, now: float) -> None:
        """Latch mode 11 on a board whose watchdog expired before host time ``now``."""
        for j in (0, 1):
            if (
                self.deadline[j] is not None
                and now >= self.deadline[j]
                and self.mode[j] == POSITION_MODE
            ):
                self.mode[j] = (
                    TIMEOUT  # latched until a stop (configuration.md, servo.default_timeout_s)
                )
                self.deadline[j] = None
                self.timeouts[j] += 1
                self.last_torque[0, j] = (
                    0.0  # the torque round no longer comes from the host's command
                )

    def _state(self, j: int) -> tuple[float, float]:
        """(position rev, velocity rev/s) of board j's output."""
        joint = self.joints[j]
        q, v = self.rig.plant.q[0, j], self.rig.plant.qdot[0, j]
        return (self.sign[j] * (q - joint.zero_offset) * joint.gear_ratio / (2 * math.pi),
                self.sign[j] * v * joint.gear_ratio / (2 * math.pi))  # fmt: skip

    def _board_torque(self, j: int) -> tuple[float, int]:
        """Board j's output torque (Nm) over the next period and the limit code applied."""
        mode, cmd = self.mode[j], self.commands[j]
        if self.fault[j] or mode in (STOPPED, FAULTED):
            return 0.0, 0
        p, v = self._state(j)
        if mode == CURRENT:
            t = float(cmd.get(COMMAND_Q_CURRENT, 0.0)) * self.kt
        elif mode == BRAKE:
            t = -self.brake_damping * v
        elif mode == TIMEOUT:
            t = max(-self.timeout_max_torque, min(self.timeout_max_torque, -self.kd * v))
        elif mode == POSITION_MODE:
            position = cmd.get(COMMAND_POSITION, 0.0)
            position = p if position is None or math.isnan(position) else float(position)
            velocity = cmd.get(COMMAND_VELOCITY, 0.0)
            velocity = 0.0 if velocity is None or math.isnan(velocity) else float(velocity)
            kp_scale = float(cmd.get(COMMAND_KP, 1.0))
            kd_scale = min(
                float(cmd.get(COMMAND_KD, 1.0)), kp_scale
            )  # registers.md 0x024: no more than kp scale
            t = (
                self.kp * kp_scale * (position - p)
                + self.kd * kd_scale * (velocity - v)
                + float(cmd.get(COMMAND_FEEDFORWARD, 0.0))
            )
            limit = cmd.get(COMMAND_MAX_TORQUE)
            if limit is not None and math.isfinite(limit) and abs(t) > limit:
                return math.copysign(float(limit), t), LIMIT_MAX_TORQUE
        else:
            return 0.0, 0
        if abs(t) > self.max_torque:
            return math.copysign(self.max_torque, t), LIMIT_MAX_CURRENT
        return t, 0

    def _reply(self, j: int, source: int, query) -> None:
        if self.drop[j] > 0:
            self.drop[j] -= 1
            return
        position, velocity = self._state(j)
        mode = FAULTED if self.fault[j] else self.mode[j]
        fault = (
            self.fault[j]
            if self.fault[j]
            else (self.limit[j] if mode in (CURRENT, POSITION_MODE) else 0)
        )
        known = {MODE: mode, POSITION: position, VELOCITY: velocity, TORQUE: self.torque[j], FAULT: fault,
                 Q_CURRENT: self.torque[j] / self.kt, D_CURRENT: 0.0, VOLTAGE: self.voltage, TEMPERATURE: 30.0,
                 MOTOR_TEMPERATURE: 30.0}  # fmt: skip
        values = {reg: (res, known.get(reg, 0)) for reg, res in query}
        data = encode_response(values)
        data += b"\x50" * (fd_length(len(data)) - len(data))  # NOP padding to an FD length
        destination = self.ids[j]
        self.bus.send(
            self._can.Message(
                arbitration_id=(destination << 8) | source,
                data=data,
                is_extended_id=True,
                is_fd=True,
            )
        )

    def _board(self, msg) -> int | None:
        destination = msg.arbitration_id & 0x7F
        return (
            None
            if msg.is_error_frame or destination not in self.ids
            else self.ids.index(destination)
        )

    def _handle(self, msg) -> None:
        destination, source = msg.arbitration_id & 0x7F, (msg.arbitration_id >> 8) & 0x7F
        if destination not in self.ids or msg.is_error_frame:
            return
        j = self.ids.index(destination)
        parsed = self._parse(bytes(msg.data))
        command, query = parsed.command, parsed.query
        wants_reply = bool(msg.arbitration_id & 0x8000) and self._answer
        if MODE in command:
            mode = int(command[MODE])
            if mode == STOPPED:
                self.fault[j], self.mode[j], self.deadline[j] = (
                    0,
                    STOPPED,
                    None,
                )  # a stop clears faults and the timeout
            elif self.mode[j] not in (TIMEOUT, FAULTED) and not self.fault[j]:
                self.mode[j] = mode
            self.commands[j] = dict(command)
            if self.mode[j] == POSITION_MODE and self.watchdog:
                timeout = command.get(COMMAND_TIMEOUT)
                timeout = (
                    self.default_timeout if timeout is None or timeout == 0 else float(timeout)
                )
                self.deadline[j] = None if math.isnan(timeout) else self._arrival(msg) + timeout
        if (
            self.mode[j] in (CURRENT, POSITION_MODE, BRAKE)
            and MODE in command
            and self.mode[j] == int(command[MODE])
        ):
            if (
                self._pending[j] is not None
            ):  # commanded twice without the partner: close the round first
                self._complete_round()
            self._pending[j] = (source, query if wants_reply else [])
            if self._pending[1 - j] is None:
                self._round_deadline = time.perf_counter() + HOLD_WINDOW
                return
            self._complete_round()
            return
        if wants_reply:  # a stop or a query: answer at once, no period passes
            self._reply(j, source, query)

    def _complete_round(self) -> None:
        for k in (0, 1):
            self.torque[k], self.limit[k] = self._board_torque(k)
            joint = self.joints[k]
            self.last_torque[0, k] = self.sign[k] * joint.gear_ratio * self.torque[k]
        pending, self._pending, self._round_deadline = self._pending, [None, None], None
        self.rig.apply(self.last_torque)
        self.periods += 1
        self._stepped()
        for k in (0, 1):
            if pending[k] is not None and pending[k][1]:
                self._reply(k, pending[k][0], pending[k][1])
