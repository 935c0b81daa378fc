"""MIT mini-cheetah protocol on CAN (T-Motor AK series, CubeMars, mini-cheetah firmware).

The byte format follows dfki-ric-underactuated-lab/mini-cheetah-tmotor-python-can,
``src/motor_driver/canmotorlib.py`` (the driver of the DFKI double pendulum on AK80-6):

* special frames, 8 bytes to the motor's id: ``FF FF FF FF FF FF FF FC`` enter motor
  mode, ``... FD`` exit motor mode, ``... FE`` set the current position as zero; each is
  answered with a status reply;
* command, 8 bytes, big-endian bit fields: position 16 bits, velocity 12, kp 12, kd 12,
  feed-forward torque 12 (``p[15:8] | p[7:0] | v[11:4] | v[3:0] kp[11:8] | kp[7:0] |
  kd[11:4] | kd[3:0] t[11:8] | t[7:0]``);
* reply, 6 bytes: motor id, position 16 bits, velocity 12, current/torque 12
  (``id | p[15:8] | p[7:0] | v[11:4] | v[3:0] i[11:8] | i[7:0]``); the firmwares that add
  temperature and an error code send 8 (``... | temperature | error``), and a non-zero
  error code is a fault here; bgkatz/motorcontrol's firmware sends 7 (``... | bus
  voltage``, ``Core/Src/can.c:137,154-166``), read here as a 6-byte reply;
* the firmware does not clip what it packs (``Core/Src/math_ops.c:44-49``): a position
  past ``p_max`` wraps around (+12.6 rad reads -12.40 rad). A jump of more than half the
  range between two replies is that wrap and a DriverError; ``enable`` refuses a motor
  within 10 % of the end of its range;
* each field maps ``[-max, max]`` linearly onto ``[0, 2**bits - 1]``
  (``uint = (x - min) (2**bits - 1) / span``); the firmware truncates when it encodes,
  this host rounds to the nearest value when it encodes a command (half a step of error
  instead of one; the motor decodes both the same way) and decodes a reply to the middle
  of the truncation's interval (unbiased, half a step at most: :func:`uint_to_midpoint`).

The bounded wait ``reply_timeout`` defaults to the exchange's wire time (two 8-byte
commands, two 8-byte replies, worst-case bit stuffing at ``bus.bitrate``: 540 us at
1 Mbit/s, :mod:`.cantime`) plus 0.2 ms of firmware and adapter latency; a wait shorter
than the wire time, or (on a real bus) one that leaves the loop no time in the period,
is refused with the numbers. Set zero waits 1.5 s, as canmotorlib does.

The driver commands pure torque (kp = kd = 0: the controllers compute the whole torque)
and runs one request-reply round per period in :meth:`MitCanDriver.write`: both
commands are sent, then both replies are awaited until ``reply_timeout``; the replies
are the measurement :meth:`MitCanDriver.read` returns at the next period. A joint whose
reply is missing (lost, late, from a wrong id, a velocity at the end of its field) keeps its last
measurement; ``max_lost_replies`` consecutive periods without it raise
:class:`~.base.DriverError`, which the server turns into zero torque, disable and a
latched ``driver`` fault. A reply that arrives after its round is drained at the next
round and counted as late, never taken for a fresh one. In real time the server asks for
the exchange pipelined (:meth:`MitCanDriver.pipeline`): ``write`` only sends, the next
``read`` takes the replies (waiting at most ``base.PIPELINE_WAIT`` at the tick), so the
540 us of wire time overlap the period instead of following the command.
"""

from __future__ import annotations

import time

from .base import CanDriver, DriverError, Pair, Reading
from .cantime import check_exchange, mit_exchange
from .rigfile import JointConfig, MitModel, RigConfig

ENTER_MOTOR_MODE = bytes.fromhex("FFFFFFFFFFFFFFFC")
EXIT_MOTOR_MODE = bytes.fromhex("FFFFFFFFFFFFFFFD")
SET_ZERO = bytes.fromhex("FFFFFFFFFFFFFFFE")
POSITION_BITS, FIELD_BITS = 16, 12
#: s, the wait for set zero's answers: canmotorlib.py:143 ``set_zero_sleep = 1.5`` ("Motor
#: takes extra time to set zero").
SET_ZERO_WAIT = 1.5
#: s, the default wait's slack on top of the exchange's wire time: the firmware's polling
#: (two 25 us loops, bgkatz/motorcontrol Core/Inc/hw_config.h:48) and a USB adapter's latency.
REPLY_SLACK = 0.0002
#: The fraction of +-p_max beyond which enable refuses: the firmware wraps the position past
#: p_max (bgkatz/motorcontrol Core/Src/math_ops.c:44-49 does not clip), so an arm this close
#: to the end of the range could cross it.
WRAP_MARGIN = 0.9


def default_timeout(rig: RigConfig) -> float:
    """The bounded wait of ``rig``'s bus: the exchange's worst-case wire time (8-byte replies,
    the longest a firmware sends) plus ``REPLY_SLACK`` (0.74 ms at 1 Mbit/s)."""
    return mit_exchange(rig.bitrate, 8).wire + REPLY_SLACK


def emulate_process(rig: RigConfig) -> bool:
    """``emulate: {process: true}``: the emulated motors run in a process of their own
    (:mod:`.emulator_process`), else in a thread of the server's."""
    value = (rig.emulate or {}).get("process", False)
    if not isinstance(value, bool):
        raise ValueError(f"emulate: process must be true or false, got {value!r}")
    return value


def require_can():
    """python-can, or an ImportError naming the extra."""
    try:
        import can
    except ImportError:  # pragma: no cover - the extra is installed in CI
        raise ImportError('the mit-can driver needs python-can: pip install -e ".[can]"') from None
    return can


def float_to_uint(x: float, x_max: float, bits: int) -> int:
    """The host's encoding of ``x`` in ``[-x_max, x_max]`` (clipped) on ``bits`` bits, rounded."""
    top = (1 << bits) - 1
    x = -x_max if x < -x_max else (x_max if x > x_max else x)
    return int((x + x_max) * top / (2 * x_max) + 0.5)


def float_to_uint_truncated(x: float, x_max: float, bits: int) -> int:
    """The firmware's encoding (truncation, as in the cited canmotorlib and the motor's code)."""
    top = (1 << bits) - 1
    x = -x_max if x < -x_max else (x_max if x > x_max else x)
    return min(top, int((x + x_max) * top / (2 * x_max)))


def uint_to_float(u: int, x_max: float, bits: int) -> float:
    return u * (2 * x_max) / ((1 << bits) - 1) - x_max


def uint_to_midpoint(u: int, x_max: float, bits: int) -> float:
    """The middle of the interval the firmware's truncation mapped to ``u``: its values
    lie in ``[uint_to_float(u), uint_to_float(u + 1))``, so this is unbiased and off by at
    most half a step (``uint_to_float`` alone reads 0 rad/s as -half a step, always)."""
    return (u + 0.5) * (2 * x_max) / ((1 << bits) - 1) - x_max


def pack_command(
    model: MitModel, position: float, velocity: float, kp: float, kd: float, torque: float
) -> bytes:
    """The 8-byte MIT command (motor units: rad, rad/s, Nm/rad, Nm s/rad, Nm)."""
    p = float_to_uint(position, model.p_max, POSITION_BITS)
    v = float_to_uint(velocity, model.v_max, FIELD_BITS)
    # kp, kd have the range [0, max]: encode them as x - max/2 on a symmetric range
    kp_u = float_to_uint(kp - model.kp_max / 2, model.kp_max / 2, FIELD_BITS)
    kd_u = float_to_uint(kd - model.kd_max / 2, model.kd_max / 2, FIELD_BITS)
    t = float_to_uint(torque, model.t_max, FIELD_BITS)
    return bytes(
        (
            p >> 8,
            p & 0xFF,
            v >> 4,
            ((v & 0xF) << 4) | (kp_u >> 8),
            kp_u & 0xFF,
            kd_u >> 4,
            ((kd_u & 0xF) << 4) | (t >> 8),
            t & 0xFF,
        )
    )


def unpack_command(model: MitModel, data: bytes) -> tuple[float, float, float, float, float]:
    """(position, velocity, kp, kd, torque) of an 8-byte command, as the motor decodes it."""
    p = (data[0] << 8) | data[1]
    v = (data[2] << 4) | (data[3] >> 4)
    kp = ((data[3] & 0xF) << 8) | data[4]
    kd = (data[5] << 4) | (data[6] >> 4)
    t = ((data[6] & 0xF) << 8) | data[7]
    return (
        uint_to_float(p, model.p_max, POSITION_BITS),
        uint_to_float(v, model.v_max, FIELD_BITS),
        uint_to_float(kp, model.kp_max / 2, FIELD_BITS) + model.kp_max / 2,
        uint_to_float(kd, model.kd_max / 2, FIELD_BITS) + model.kd_max / 2,
        uint_to_float(t, model.t_max, FIELD_BITS),
    )


def pack_reply(model: MitModel, motor_id: int, position: float, velocity: float, current: float,
               temperature: int | None = None, error: int = 0) -> bytes:  # fmt: skip
    """A motor's status reply (the firmware's truncating encoding); 8 bytes with a temperature."""
    p = float_to_uint_truncated(position, model.p_max, POSITION_BITS)
    v = float_to_uint_truncated(velocity, model.v_max, FIELD_BITS)
    i = float_to_uint_truncated(current, model.reply_max, FIELD_BITS)
    data = bytes((motor_id & 0xFF, p >> 8, p & 0xFF, v >> 4, ((v & 0xF) << 4) | (i >> 8), i & 0xFF))
    if temperature is not None:
        data += bytes((int(temperature) & 0xFF, int(error) & 0xFF))
    return data


def unpack_reply_raw(data) -> tuple[int, int, int, int, int]:
    """(motor id, position, velocity, current raw integers, error code) of a 6- or 8-byte reply."""
    error = data[7] if len(data) >= 8 else 0
    return (
        data[0],
        (data[1] << 8) | data[2],
        (data[3] << 4) | (data[4] >> 4),
        ((data[4] & 0xF) << 8) | data[5],
        error,
    )


def unpack_reply(model: MitModel, data) -> tuple[int, float, float, float, int]:
    """(motor id, position rad, velocity rad/s, current (reply unit), error code)."""
    motor_id, p, v, i, error = unpack_reply_raw(data)
    return (motor_id, uint_to_float(p, model.p_max, POSITION_BITS), uint_to_float(v, model.v_max, FIELD_BITS),
            uint_to_float(i, model.reply_max, FIELD_BITS), error)  # fmt: skip


def quantisation(joint: JointConfig) -> dict[str, float]:
    """One step of each field at the joint (rad, rad/s, Nm): the protocol's resolution."""
    m, g = joint.model, joint.gear_ratio
    return {
        "position": 2 * m.p_max / ((1 << POSITION_BITS) - 1) / g,
        "velocity": 2 * m.v_max / ((1 << FIELD_BITS) - 1) / g,
        "torque": 2 * m.t_max / ((1 << FIELD_BITS) - 1) * g,
        "reply_torque": 2 * m.reply_max / ((1 << FIELD_BITS) - 1) * joint.torque_constant * g,
    }


class MitCanDriver(CanDriver):
    """Two MIT-protocol motors on one CAN bus (see the module docstring and ``docs/hardware.md``).

    Args:
        rig: a :class:`~.rigfile.RigConfig` (:func:`~.rigfile.load_rig` of ``rig.yaml``).
        bus: an open python-can bus to use instead of opening ``rig``'s (tests).
        seed: the emulated plant's seed (``emulate:`` rig files only).

    Counters (per driver, cumulative): ``rounds``, ``lost_replies`` (per joint),
    ``late_replies`` (arrived after their round), ``foreign_frames`` (wrong id or
    malformed), ``saturated_replies`` (a velocity at the end of its field: the true value may be past it).
    With ``emulate:`` in the rig file, :class:`~.mit_emulator.EmulatedMitMotors` answer on
    the virtual bus, the driver then supports lockstep and reports the plant's truth
    (flag ``MEAS_TRUTH``), so a rehearsal is scored like ``dahl-gym reproduce``.
    """

    def __init__(self, rig: RigConfig, bus=None, seed: int = 0) -> None:
        can = require_can()
        self._can = can
        self.rig = rig
        self.joints = rig.joints
        for j in self.joints:
            if j.model is None:
                raise ValueError(f"joint {j.id}: the MIT driver needs a motor model")
        self.ids = (self.joints[0].id, self.joints[1].id)
        self.exchange = mit_exchange(rig.bitrate, 8)  # 8-byte replies: the longest a firmware sends
        self.timeout = default_timeout(rig) if rig.reply_timeout is None else rig.reply_timeout
        check_exchange(self.exchange, self.timeout, rig.period, real_bus=rig.interface != "virtual")
        self.max_lost = rig.max_lost_replies
        self.emulator = None
        self._own_bus = bus is None
        own_process = rig.emulate is not None and emulate_process(rig)
        if own_process and bus is None:
            from .emulator_process import EmulatorProcess

            self.emulator = EmulatorProcess(
                "mit-can", rig, scenario=rig.emulate.get("scenario", "paper"), seed=seed
            )
            bus = self.emulator.bus
        if bus is None:
            try:
                bus = can.Bus(interface=rig.interface, channel=rig.channel, **rig.bus_options)
            except (can.CanError, OSError, ValueError, ImportError) as exc:
                raise ValueError(
                    f"cannot open the CAN bus {rig.interface}:{rig.channel}: {exc}"
                ) from None
        self.bus = self._bus = bus
        if rig.emulate is not None:
            if self.emulator is None:
                from .mit_emulator import EmulatedMitMotors

                self.emulator = EmulatedMitMotors(
                    rig, scenario=rig.emulate.get("scenario", "paper"), seed=seed
                )
                self.emulator.start()
            self.supports_lockstep = True
        self._messages = tuple(
            can.Message(arbitration_id=i, data=bytes(8), is_extended_id=False) for i in self.ids
        )
        self.rounds = 0
        self.lost_replies = [0, 0]
        self.late_replies = 0
        self.foreign_frames = 0
        self.saturated_replies = 0
        self._consecutive = [0, 0]
        self._enabled = False
        self._q = [0.0, 0.0]
        self._qdot = [0.0, 0.0]
        self._counts = [0, 0]  # the replies' raw 16-bit position fields (Reading.counts)
        self._last_raw: list[int | None] = [
            None,
            None,
        ]  # the last position field, for wrap detection
        self._torque = [0.0, 0.0]  # the reply's torque at the joint, Nm
        # per joint, no valid reply to the open round yet (a saturated one is not valid)
        self._missing = self._waiting = [False, False]
        self._open_round = False  # a pipelined write's replies are not taken yet
        self._deadline = 0.0
        self._pipelined = False
        self.stale_reads = 0  # pipelined reads whose replies were not there (measurement held)

    def describe(self) -> str:
        return f"mit-can:{self.rig.interface}:{self.rig.channel}"[:32]

    # --- frames ---------------------------------------------------------------------
    def _send(self, joint: int, data: bytes) -> None:
        msg = self._messages[joint]
        msg.data[:] = data
        try:
            self.bus.send(msg, timeout=self.timeout)
        except self._can.CanError as exc:
            raise DriverError(
                f"joint {joint + 1} (id {self.ids[joint]}): CAN send failed: {exc}"
            ) from None

    def _take(self, msg) -> None:
        """Book one received frame: a reply of a joint still missing updates its measurement."""
        data = msg.data
        if msg.is_error_frame or msg.dlc < 6 or len(data) < 6:
            self.foreign_frames += 1
            return
        motor_id = data[0]
        if motor_id == self.ids[0]:
            j = 0
        elif motor_id == self.ids[1]:
            j = 1
        else:
            self.foreign_frames += 1
            return
        if not self._missing[j]:
            self.late_replies += 1  # a duplicate, or a reply of an earlier round
            return
        joint = self.joints[j]
        model = joint.model
        _, p_raw, v_raw, i_raw, error = unpack_reply_raw(data)
        if error:
            raise DriverError(f"joint {j + 1} (id {motor_id}) reports error code {error:#04x}")
        last = self._last_raw[j]
        if last is not None and abs(p_raw - last) > 1 << (POSITION_BITS - 1):
            before = uint_to_midpoint(last, model.p_max, POSITION_BITS)
            now = uint_to_midpoint(p_raw, model.p_max, POSITION_BITS)
            raise DriverError(
                f"joint {j + 1} (id {motor_id}): the position jumped from {before:+.2f} to {now:+.2f} rad in one "
                f"reply: the motor left the firmware's range +-{model.p_max:g} rad and its position wrapped "
                "around; set the motor's zero inside the arm's range (docs/hardware.md, bring-up)"
            )
        self._last_raw[j] = p_raw
        if v_raw in (0, 0xFFF):
            self.saturated_replies += (
                1  # the true value may be anywhere past the range: not a measurement
            )
            return
        d, g = joint.sign, joint.gear_ratio
        self._counts[j] = p_raw
        self._q[j] = d * uint_to_midpoint(p_raw, model.p_max, POSITION_BITS) / g + joint.zero_offset
        self._qdot[j] = d * uint_to_midpoint(v_raw, model.v_max, FIELD_BITS) / g
        self._torque[j] = (
            d * g * joint.torque_constant * uint_to_midpoint(i_raw, model.reply_max, FIELD_BITS)
        )
        self._missing[j] = False

    def _round(self, frames: tuple[bytes, bytes]) -> None:
        """Send both frames, await both replies until the timeout, count what is missing."""
        self._start_round(frames)
        self._finish_round()

    def _start_round(self, frames: tuple[bytes, bytes]) -> None:
        """Send both frames (after taking what has come of an open round's replies)."""
        if self._open_round:
            self._finish_round(wait=False)
        recv = self.bus.recv
        while True:  # whatever is queued now belongs to an earlier round
            msg = recv(0.0)
            if msg is None:
                break
            if msg.dlc >= 6 and msg.data[0] in self.ids:
                self.late_replies += 1
            else:
                self.foreign_frames += 1
        self._send(0, frames[0])
        self._send(1, frames[1])
        missing = self._missing
        missing[0] = missing[1] = True
        self._deadline = time.perf_counter() + self.timeout
        self._open_round = True

    def pipeline(self, on: bool = True) -> None:
        """``write`` returns once the commands are sent and the next ``read`` takes the
        replies (due before the next tick when the command was on time;
        :meth:`~.base.CanDriver._read_pipelined`): the exchange's wire time overlaps the
        rest of the period instead of following the command, so a period costs the loop its
        compute, not compute + exchange. The real-time loop asks for it."""
        if not on and self._open_round:
            self._finish_round()
        self._pipelined = bool(on)

    def _until_answered(self, frames: tuple[bytes, bytes], attempts: int) -> list[str]:
        """Send ``frames`` until each motor has answered once, in at most ``attempts``
        rounds (one lost frame is not a silent motor; the frames here, zero torque and
        the mode changes, mean the same sent twice); the ids still silent."""
        answered = [False, False]
        for _ in range(attempts):
            self._consecutive = [0, 0]
            self._round(frames)
            answered = [answered[j] or not self._missing[j] for j in (0, 1)]
            if answered[0] and answered[1]:
                return []
        return [str(self.ids[j]) for j in (0, 1) if not answered[j]]

    def _special(self, code: bytes, what: str, wait: float | None = None, attempts=None) -> None:
        timeout, self.timeout = self.timeout, max(self.timeout, wait or 0.0)
        try:
            missing = self._until_answered((code, code), attempts or self.max_lost)
        finally:
            self.timeout = timeout
        if missing:
            raise DriverError(f"{what}: no reply from motor id {', '.join(missing)}")

    # --- the driver interface -----------------------------------------------------------
    def enable(self) -> None:
        """Enter motor mode (both motors answer, or DriverError). First a zero command to
        both: the firmware stores a command in any mode (bgkatz/motorcontrol
        Core/Src/stm32f4xx_it.c:316-318) and runs the stored one on entering motor mode,
        the "initial kick" canmotorlib works around (canmotorlib.py:273-278, there by
        setting the zero, which would move this rig's zero). Refused if a motor reads
        within 10 % of the end of its position range, where the firmware wraps."""
        if self._open_round:
            self._finish_round()
        missing = self._until_answered((self._zero_frame(0), self._zero_frame(1)), self.max_lost)
        if missing:
            raise DriverError(
                f"enter motor mode: no reply from motor id {', '.join(missing)} to the zero command"
            )
        for j in (0, 1):
            model, raw = self.joints[j].model, self._last_raw[j]
            p = uint_to_midpoint(raw, model.p_max, POSITION_BITS)
            if abs(p) > WRAP_MARGIN * model.p_max:
                raise DriverError(
                    f"joint {j + 1} (id {self.ids[j]}) reads {p:+.2f} rad at the motor, within "
                    f"{100 - 100 * WRAP_MARGIN:.0f} % of the firmware's +-{model.p_max:g} rad where the position wraps; "
                    "set the motor's zero with the arm at rest (docs/hardware.md, bring-up)"
                )
        self._special(ENTER_MOTOR_MODE, "enter motor mode")
        self._enabled = True

    def disable(self) -> None:
        """Zero torque, then exit motor mode; safe at any time and more than once. Raises
        DriverError if a motor did not answer (the server logs it; a pulled cable leaves
        the motors to their own CAN timeout, see docs/hardware.md)."""
        was_enabled, self._enabled = self._enabled, False
        errors = []
        if self._open_round:
            try:
                self._finish_round()
            except DriverError as exc:
                errors.append(str(exc))
        rounds = ((self._zero_frame(0), self._zero_frame(1)), (EXIT_MOTOR_MODE, EXIT_MOTOR_MODE))
        for frames in rounds if was_enabled else rounds[1:]:
            try:
                missing = self._until_answered(frames, self.max_lost)
            except DriverError as exc:
                errors.append(str(exc))
                continue
            if missing:
                errors.append(f"no reply from motor id {', '.join(missing)}")
        if errors:
            raise DriverError("disable: " + "; ".join(dict.fromkeys(errors)))

    def set_zero(self) -> None:
        """Make the current position each motor's zero (the arm at rest at the joints'
        ``zero_offset``; bring-up only, never while armed)."""
        if self._enabled:
            raise DriverError("set zero while in motor mode: disable first")
        self._special(SET_ZERO, "set zero", wait=SET_ZERO_WAIT, attempts=1)
        self._last_raw = [None, None]  # the position jumps to zero: no wrap

    def reset(self, q0: Pair | None = None, seed: int | None = None) -> None:
        """A real arm: refuses ``q0`` and reads the state (an exit-motor-mode round, which
        the motors answer with their status and which keeps them off). Emulated motors:
        a fresh plant at ``q0`` with ``seed`` first."""
        super().reset(q0, seed)
        self._last_raw = [None, None]  # a fresh emulated plant may start anywhere
        if not self._enabled:
            self._special(EXIT_MOTOR_MODE, "read the state")

    def read(self) -> Reading:
        """The motors' last replies (of the previous period's round). Out of motor mode, a
        status round first (exit motor mode: the motors stay off), so the disarmed loop
        still sees the arm and a silent bus."""
        if self._open_round:  # a pipelined write's replies, due before this tick
            self._read_pipelined()
        if not self._enabled:
            self._round((EXIT_MOTOR_MODE, EXIT_MOTOR_MODE))
        q, v = self._q, self._qdot
        if self.emulator is not None:
            tq, tv = self.emulator.truth()
            return Reading((self._counts[0], self._counts[1]), (q[0], q[1]), (v[0], v[1]), tq, tv)
        return Reading((self._counts[0], self._counts[1]), (q[0], q[1]), (v[0], v[1]))

    def _zero_frame(self, j: int) -> bytes:
        return pack_command(self.joints[j].model, 0.0, 0.0, 0.0, 0.0, 0.0)

    def write(self, torque: Pair) -> Pair:
        """Command ``torque`` (Nm at the joints, clipped to the rig's limits) in MIT mode with
        kp = kd = 0; return the torque the motors decode from it (12-bit quantised)."""
        if not self._enabled:
            return (0.0, 0.0)
        limited = self._limited(torque)
        applied = [0.0, 0.0]
        frames = [b"", b""]
        for j in (0, 1):
            joint = self.joints[j]
            motor = joint.sign * limited[j] / joint.gear_ratio
            m = joint.model
            frames[j] = pack_command(m, 0.0, 0.0, 0.0, 0.0, motor)
            u = float_to_uint(motor, m.t_max, FIELD_BITS)
            applied[j] = joint.sign * joint.gear_ratio * uint_to_float(u, m.t_max, FIELD_BITS)
        if self._pipelined:
            self._start_round((frames[0], frames[1]))
        else:
            self._round((frames[0], frames[1]))
        return (applied[0], applied[1])

    def counters(self) -> dict:
        return {"rounds": self.rounds, "lost_replies": tuple(self.lost_replies), "late_replies": self.late_replies,
                "foreign_frames": self.foreign_frames, "saturated_replies": self.saturated_replies,
                "stale_reads": self.stale_reads}  # fmt: skip

    def close(self) -> None:
        if self.emulator is not None:
            self.emulator.stop()
        if self._own_bus:
            try:
                self.bus.shutdown()
            except Exception:  # noqa: BLE001 - closing a dead bus must not mask the stop
                pass
