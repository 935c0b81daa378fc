"""Two emulated MIT-protocol motors on python-can's ``virtual`` bus, driven by the simulated plant.

Each motor answers as the firmware does (bgkatz/motorcontrol, the mini-cheetah motor
firmware T-Motor's AK series derives from; line numbers of commit 3586419), so
:class:`~.mit_can.MitCanDriver` runs against them as against a real arm, without hardware
(CI, rehearsals: ``emulate:`` in the rig file):

* every frame addressed to the motor's id is answered with one status reply, special
  frames too (``Core/Src/stm32f4xx_it.c:300-304``: the reply is packed for any received
  frame), from the arbitration id ``CAN_MASTER`` = 0 (``Core/Src/can.c:140``) with the
  motor's id in byte 0;
* the reply is packed the firmware's way (``Core/Src/can.c:154-166``, ``math_ops.c:44-49``):
  float32 arithmetic, truncation toward zero, **no clipping**, each byte stored in a
  ``uint8_t``: a position past ``p_max`` wraps around (+12.6 rad reads -12.40 rad), a
  velocity or current past its range corrupts its field (:func:`firmware_pack_reply`);
* the reply has the firmware's length: 6 bytes (T-Motor AK V1/V2, canmotorlib reads 6),
  7 (bgkatz firmware: the bus voltage, ``can.c:137`` ``DLC = 7``) or 8 (temperature and
  error code, the AK10-9's); ``reply_bytes`` of the model unless ``emulate`` says;
* a command is stored whatever the mode (``stm32f4xx_it.c:316-318``) and drives the
  motor in motor mode only; exit motor mode zeroes it (``fsm.c:152``);
* the replies leave after the wire time of the frames at the motors' bitrate (worst-case
  bit stuffing, :mod:`.cantime`) plus the firmware's latency (one 25 us loop,
  ``hw_config.h:48``), one frame at a time as on a real bus; a motor whose bitrate is not
  the bus's answers nothing and the bus reports error frames (no ACK, stuff errors);
* the firmware's CAN timeout: a motor in motor mode whose last command is older than
  ``can_timeout`` (default 25 ms: ``CAN_TIMEOUT`` 1000 loops of 25 us, ``Core/Src/main.c:166``)
  zeroes its command (``Core/Src/fsm.c:62-65``) and stays in motor mode; 0: none;
* set zero answers after ``zero_delay`` (canmotorlib waits 1.5 s: "Motor takes extra time
  to set zero", canmotorlib.py:143).

The plant is a :class:`dahl_gym.rig.Rig` of a scenario (joint coordinates). A command is
the MIT law ``t = kp (p_des - p) + kd (v_des - v) + t_ff`` (clipped to ``t_max``) at the
motor. The plant advances one period when both motors have their command of the round
(lockstep by construction: one round, one period) and both then reply with the state
after it; a motor commanded alone is answered once ``HOLD_WINDOW`` has passed without its
partner's command (the partner holds its last command, as the firmware does).

What is wired differently from the rig file (``emulate:`` keys, or the constructor's):
``bitrate`` (the motors'), ``ids`` (the ids of the motors at joint 1 and joint 2:
``[2, 1]`` is a swapped pair, an id not in the rig file a missing motor), ``direction``
(per joint, ``-1``: the motor is mounted the other way round than the rig file says),
``zero`` (rad at each motor: its encoder's zero is off by this), ``reply_bytes``,
``latency`` (s, the firmware's and adapter's), ``wire_time`` (false: reply at once),
``can_timeout`` (s), ``zero_delay`` (s).

Fault injection, per joint (index 0, 1), set from a test or a benchmark: ``drop[j]``
replies to drop, ``delay[j]`` s before replying (late), ``wrong_id[j]`` (reply under
another id), ``error[j]`` (an 8-byte reply with this error code), ``reverse`` (joint 2
replies first), ``unplugged`` (nothing is received or answered: a pulled cable).
"""

from __future__ import annotations

import time

import numpy as np

from .cantime import classic_frame_time
from .emulated_plant import EmulatedPlant
from .mit_can import (
    ENTER_MOTOR_MODE,
    EXIT_MOTOR_MODE,
    SET_ZERO,
    require_can,
    unpack_command,
)
from .rigfile import RigConfig

HOLD_WINDOW = 0.02  # s: a command without its partner's is answered after this
FIRMWARE_LATENCY = 25e-6  # s: one control loop, bgkatz/motorcontrol Core/Inc/hw_config.h:48
CAN_TIMEOUT = (
    1000 * 25e-6
)  # s: Core/Src/main.c:166 (CAN_TIMEOUT = 1000 loops) x hw_config.h:48 (DT)
ZERO_DELAY = 0.2  # s: the time set zero takes before the answer (an AK80-6 V2 is slow to answer)
BUS_VOLTAGE = 24.0  # V, reported in the 7-byte reply
F32 = np.float32


def firmware_float_to_uint(x: float, x_min: float, x_max: float, bits: int) -> int:
    """``math_ops.c:44-49``: ``(int) ((x - offset) * ((float)((1 << bits) - 1)) / span)`` in
    float32, truncated toward zero, not clipped (may be negative or past ``2**bits - 1``)."""
    span = F32(x_max) - F32(x_min)
    return int(np.trunc((F32(x) - F32(x_min)) * F32((1 << bits) - 1) / span))


def firmware_pack_reply(motor_id: int, position: float, velocity: float, current: float, p_max: float,
                        v_max: float, i_max: float, length: int = 6, voltage: float = BUS_VOLTAGE,
                        temperature: int = 40, error: int = 0) -> bytes:  # fmt: skip
    """The status reply as ``can.c:154-166`` packs it: every byte is the C expression stored in
    a ``uint8_t`` (mod 256), so out-of-range values wrap instead of saturating. ``length``
    6 (T-Motor), 7 (+ bus voltage on 8 bits of [0, 40] V), 8 (+ temperature, error code)."""
    p = firmware_float_to_uint(position, -p_max, p_max, 16)
    v = firmware_float_to_uint(velocity, -v_max, v_max, 12)
    t = firmware_float_to_uint(current, -i_max, i_max, 12)
    data = [motor_id, p >> 8, p, v >> 4, ((v & 0xF) << 4) + (t >> 8), t]
    if length == 7:
        data.append(
            firmware_float_to_uint(voltage, 0.0, 40.0, 8)
        )  # can.h:47-48 VB_MIN 0, VB_MAX 40
    elif length == 8:
        data += [temperature, error]
    return bytes(b & 0xFF for b in data)


class EmulatedMitMotors(EmulatedPlant):
    """The two motors of ``rig`` answering on its virtual bus (see the module docstring).
    Keyword arguments override ``rig.emulate``'s wiring keys."""

    thread_name = "emulated-mit-motors"

    def __init__(
        self,
        rig: RigConfig,
        scenario="paper",
        seed: int = 0,
        temperature: int | None = None,
        bus=None,
        **wiring,
    ) -> None:
        can = require_can()
        from ...rig import Rig
        from ...scenarios import get_scenario

        if rig.interface != "virtual":
            raise ValueError("emulated motors need bus.interface: virtual")
        options = {**(rig.emulate or {}), **wiring}
        unknown = set(options) - {
            "process",
            "process_priority",
            "process_cpus",
            "scenario",
            "bitrate",
            "ids",
            "direction",
            "zero",
            "reply_bytes",
            "latency",
            "wire_time",
            "zero_delay",
            "can_timeout",
        }
        if unknown:
            raise ValueError(f"emulate: unknown key(s) {sorted(unknown)}")
        self._can = can
        self._rig_type = Rig
        self.rig_config = rig
        self.joints = rig.joints
        self.ids = tuple(int(i) for i in options.get("ids", (rig.joints[0].id, rig.joints[1].id)))
        mount = tuple(int(d) for d in options.get("direction", (1, 1)))
        self.sign = tuple(
            m * j.sign for m, j in zip(mount, rig.joints)
        )  # the true motor sense per joint
        self.zero = [float(z) for z in options.get("zero", (0.0, 0.0))]  # encoder zero offsets, rad
        self.bitrate = float(options.get("bitrate", rig.bitrate))
        self.latency = float(options.get("latency", FIRMWARE_LATENCY))
        self.wire_time = bool(options.get("wire_time", True))
        self.zero_delay = float(options.get("zero_delay", ZERO_DELAY))
        self.can_timeout = float(options.get("can_timeout", CAN_TIMEOUT))
        if not 0 <= self.can_timeout < float("inf"):
            raise ValueError(
                f"emulate: can_timeout must be >= 0 s (0: none), got {options.get('can_timeout')!r}"
            )
        self.last_command = [0.0, 0.0]  # host time of each motor's last command
        self.scenario = get_scenario(scenario) if isinstance(scenario, str) else scenario
        self.seed = int(seed)
        length = options.get("reply_bytes")
        if temperature is not None:
            length = 8
        self.reply_bytes = tuple(int(length or j.model.reply_bytes) for j in rig.joints)
        self.temperature = 40 if temperature is None else int(temperature)
        if bus is None:
            bus = can.Bus(interface="virtual", channel=rig.channel, receive_own_messages=False)
        self.bus = bus
        # a pipe bus (canpipe, the emulator's own process): a command's wire time starts
        # when the host sent it (its timestamp), a reply is held at the host until it is due
        self._sent_at = bool(getattr(bus, "monotonic_timestamps", False))
        self.drop = [0, 0]
        self.delay = [0.0, 0.0]
        self.wrong_id: list[int | None] = [None, None]
        self.error = [0, 0]
        self.reverse = False
        self.unplugged = False
        self.motor_mode = [False, False]
        self.commands = [
            (0.0, 0.0, 0.0, 0.0, 0.0),
            (0.0, 0.0, 0.0, 0.0, 0.0),
        ]  # held (p, v, kp, kd, t_ff)
        self.commands_received = [0, 0]
        self.frames_received = [0, 0]
        self.error_frames = 0
        self.periods = 0
        self.last_torque = np.zeros((1, 2))  # joint torque applied over the last period, Nm
        self.motor_torque = [0.0, 0.0]  # the same at each motor's output, Nm
        self._pending: list[tuple | None] = [None, None]
        self._quiet = [False, False]  # the pending command is superseded: no reply
        self._round_deadline: float | None = None
        self._outbox: list = []  # (due, frame) replies of the round being answered
        self._bus_free = 0.0  # host time at which the emulated wire is free again
        self._load_plant()

    # --- the plant --------------------------------------------------------------------

    def motor_state(self, j: int) -> tuple[float, float]:
        """(position rad, velocity rad/s) of motor j's output shaft, in the firmware's sense."""
        joint = self.joints[j]
        q, v = self.rig.plant.q[0, j], self.rig.plant.qdot[0, j]
        p = self.sign[j] * (q - joint.zero_offset) * joint.gear_ratio - self.zero[j]
        return float(p), float(self.sign[j] * v * joint.gear_ratio)

    # --- the bus ----------------------------------------------------------------------
    def _on_wire(self, n: int, sent: float | None = None) -> float:
        """Book one frame of ``n`` bytes on the emulated wire from ``sent`` (the host time
        the frame was sent; default now); the host time it ends."""
        now = time.perf_counter()
        if not self.wire_time:
            return now
        if sent is not None and sent < now:
            now = sent
        self._bus_free = max(now, self._bus_free) + classic_frame_time(n, self.bitrate)
        return self._bus_free

    def _reply(
        self, j: int, motor_torque: float = 0.0, not_before: float = 0.0, batch: bool = False
    ) -> None:
        if self.drop[j] > 0:
            self.drop[j] -= 1
            return
        joint = self.joints[j]
        model = joint.model
        p, v = self.motor_state(j)
        motor_id = self.ids[j] if self.wrong_id[j] is None else self.wrong_id[j]
        length = 8 if self.error[j] else self.reply_bytes[j]
        data = firmware_pack_reply(motor_id, p, v, motor_torque / joint.torque_constant, model.p_max, model.v_max,
                                   model.reply_max, length, temperature=self.temperature, error=self.error[j])  # fmt: skip
        self._bus_free = max(self._bus_free, not_before + (self.latency if self.wire_time else 0.0))
        due = self._on_wire(len(data)) + self.delay[j]
        self._outbox.append(
            (due, self._can.Message(arbitration_id=0, data=data, is_extended_id=False))
        )
        if not batch:
            self._flush()

    def _flush(self) -> None:
        """Send the queued replies, each never before it is due. Replies due within 1 ms
        of each other leave together after one sleep (not a spin) until the last of them:
        on a loaded machine each sleep costs a wake-up, and one late by the OS's wake-up
        matters less than two."""
        outbox, self._outbox = sorted(self._outbox, key=lambda item: item[0]), []
        if self._sent_at:  # a pipe bus holds each frame at the receiver until it is due
            for due, msg in outbox:
                self.bus.send(msg, deliver_at=due)
            return
        while outbox:
            cluster = [outbox.pop(0)]
            while outbox and outbox[0][0] - cluster[-1][0] < 0.001:
                cluster.append(outbox.pop(0))
            remaining = cluster[-1][0] - time.perf_counter()
            if remaining > 0:
                time.sleep(remaining)
            for _, msg in cluster:
                self.bus.send(msg)

    def _board(self, msg) -> int | None:
        if msg.is_error_frame or msg.is_extended_id or msg.arbitration_id not in self.ids:
            return None
        return self.ids.index(msg.arbitration_id)

    def _handle(self, msg) -> None:
        if msg.is_error_frame:
            return
        if (
            self.bitrate != self.rig_config.bitrate
        ):  # nobody samples the frame right: no ACK, error frames
            self.error_frames += 1
            self.bus.send(
                self._can.Message(is_error_frame=True, arbitration_id=0x004, data=bytes(8))
            )
            return
        if msg.arbitration_id not in self.ids or msg.is_extended_id:
            return  # not addressed to these motors
        j = self.ids.index(msg.arbitration_id)
        self.frames_received[j] += 1
        end = self._on_wire(msg.dlc, msg.timestamp if self._sent_at else None)
        data = bytes(msg.data)
        if len(data) != 8:
            if self._answer:  # the firmware answers any frame; it reads 8 bytes regardless
                self._reply(j, not_before=end)
            return
        if data in (ENTER_MOTOR_MODE, EXIT_MOTOR_MODE, SET_ZERO):
            if data == ENTER_MOTOR_MODE:
                self.motor_mode[j] = True
            elif data == EXIT_MOTOR_MODE:
                self.motor_mode[j] = False
                self.commands[j] = (
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                )  # fsm.c:152 zero_commands on leaving motor mode
            elif not self.motor_mode[j]:
                self.zero[j] += self.motor_state(j)[0]
                end += self.zero_delay
            if self._answer:
                self._reply(j, not_before=end)
            return
        self.commands_received[j] += 1
        self.commands[j] = unpack_command(self.joints[j].model, data)
        self.last_command[j] = time.perf_counter()
        if (
            self._pending[j] is not None
        ):  # a second command without the partner's: close the round first
            self._complete_round()
        self._pending[j] = end
        self._quiet[j] = not self._answer  # superseded in the queue (EmulatedPlant._serve)
        if self._pending[1 - j] is None:
            self._round_deadline = time.perf_counter() + HOLD_WINDOW
            return
        self._complete_round()

    def _complete_round(self) -> None:
        """One period with each motor's held command; answer the motors commanded in it."""
        motor_torque = [0.0, 0.0]
        joint_torque = self.last_torque
        now = time.perf_counter()
        for k in (0, 1):
            joint = self.joints[k]
            if self.can_timeout > 0 and now - self.last_command[k] > self.can_timeout:
                self.commands[k] = (0.0, 0.0, 0.0, 0.0, 0.0)  # fsm.c:62-65: zero_commands
            p_des, v_des, kp, kd, t_ff = self.commands[k]
            p, v = self.motor_state(k)
            t = kp * (p_des - p) + kd * (v_des - v) + t_ff if self.motor_mode[k] else 0.0
            t_max = joint.model.t_max
            t = t_max if t > t_max else (-t_max if t < -t_max else t)
            motor_torque[k] = t
            joint_torque[0, k] = self.sign[k] * joint.gear_ratio * t
        pending, self._pending, self._round_deadline = self._pending, [None, None], None
        self.motor_torque = motor_torque
        self.rig.apply(joint_torque)
        self.periods += 1
        self._stepped()
        for k in (1, 0) if self.reverse else (0, 1):
            if pending[k] is not None and not self._quiet[k]:
                self._reply(k, motor_torque[k], not_before=pending[k], batch=True)
        self._flush()
