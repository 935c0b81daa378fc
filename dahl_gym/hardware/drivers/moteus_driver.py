"""mjbots moteus controllers through the ``moteus`` library (``pip install -e ".[moteus]"``).

The API followed is moteus's own (github mjbots/moteus, ``lib/python/moteus/moteus.py``
and ``transport.py``): one :class:`moteus.Controller` per joint on one ``Transport``, and
per period both joints' position-mode commands with ``kp_scale = kd_scale = 0`` and
``position = nan`` (pure torque: the controllers compute the whole torque),
``feedforward_torque`` the torque, ``maximum_torque`` the rig's limit,
``watchdog_timeout`` the board's own watchdog (it stops the motor when commands stop
coming: the amplifier watchdog of ``docs/hardware.md``), and ``query=True``, so the
replies carry both joints' MODE, POSITION (rev), VELOCITY (rev/s), TORQUE (Nm) and
FAULT. ``make_stop`` disables; a stop cycle while disabled reads the state.

The armed loop's exchange is **direct** when the driver opened the python-can bus itself
(``transport: pythoncan``, the default, and the emulated boards): the frames are built
once by moteus's library and only the feed-forward float32 is rewritten per period, sent
and received on the python-can bus moteus's device uses, replies picked by moteus's own
reply filter and decoded by one ``struct`` unpack equal to moteus's parser
(:mod:`.moteus_frames`; moteus's asyncio ``Transport.cycle`` costs ~0.7 ms of CPU per
period, the direct exchange ~0.1 ms: ``python -m benchmarks.can_breakdown --driver
moteus``). While it runs, moteus's device's receive notifier is stopped; everything else
(reset, enable, disable, reading the state while disabled, discovery) is moteus's
``transport.cycle``, on a private asyncio loop. With ``transport: default`` (fdcanusb,
pi3hat, several interfaces) or a transport handed in, every exchange is moteus's cycle.

Each exchange has a bounded wait (``reply_timeout``); a joint without a reply keeps its
last measurement and ``max_lost_replies`` consecutive losses raise
:class:`~.base.DriverError`, as in :mod:`.mit_can` (the direct exchange counts each
board's reply; moteus's cycle returns its batch whole or, past that wait, not at all, so
there one board's lost reply costs both joints that period). A reply in mode 1 (fault)
is a DriverError naming the fault code, and so is mode 11 (the board's watchdog expired)
while enabled, as moteus's own ``set_position_wait_complete`` faults on those two modes
only (``moteus.py``). The fault register's codes 96-103 in a control mode are the limit
being applied (registers.md, 0x00f: 99 ``servo.max_current_A``, 102 "the commanded
maximum torque"): counted in ``limited_replies``, not a fault; a healthy arm at its
torque limit keeps running.

The bounded wait defaults to the exchange's wire time (two commands and two replies of
the lengths moteus builds, CAN FD at ``bus.bitrate`` / ``bus.data_bitrate``,
:mod:`.cantime`) plus 0.5 ms for the library's own cycle; configurations whose exchange
cannot fit the period are refused with the numbers. The cycles outside the armed loop
(reset, enable, disable) wait up to ``STARTUP_WAIT`` until the boards have answered once:
with several CAN devices (``transport: default`` on a pi3hat, or several interfaces)
moteus finds each id by a discovery of up to 0.1 s on first use (``transport.py``,
``_get_devices_for_command``), which a 1 ms wait would cut off every time.

The rig file has the shape of the MIT driver's (:mod:`.rigfile`; ``model`` and
``torque_constant`` are not used: moteus reports SI units). ``bus.transport`` picks the
moteus transport: ``pythoncan`` (default; the rest of ``bus`` goes to python-can, e.g.
``interface: socketcan, channel: can0``, or ``virtual`` for the emulated controllers of
``emulate:``) or ``default`` (moteus's own choice: fdcanusb, pi3hat, ...).
"""

from __future__ import annotations

import asyncio
import copy
import math
import struct
import time

from .base import PIPELINE_WAIT, CanDriver, DriverError, Pair, Reading
from .cantime import check_exchange, moteus_exchange
from .rigfile import RigConfig

TWO_PI = 2 * math.pi
WATCHDOG_TIMEOUT = 0.01  # s: the board stops the motor after 10 periods without a command
MODE_FAULT, MODE_TIMEOUT = 1, 11  # registers.md, 0x000
LIMIT_CODES = range(
    96, 104
)  # registers.md, 0x00f: "presented during valid control modes without a fault"
STARTUP_WAIT = 1.0  # s: the bounded wait until both boards answered once (moteus's discovery)
REPLY_SLACK = 0.0005  # s: the default wait's slack on top of the wire time (the library's cycle)
STOP_WAIT = 0.05  # s: the bounded wait of reset's, enable's and disable's stop cycle
NOTIFIER_POLL = 0.005  # s: the receive thread's poll of moteus's device (how long its stop takes)
SEND_STEPS = 5  # loop iterations a started cycle gets to send its frames (it needs two)
SETTLE_STEPS = 20  # loop iterations to take queued replies before the bounded wait


def require_moteus():
    try:
        import moteus
    except ImportError:  # pragma: no cover - the extra is installed in CI
        raise ImportError(
            'the moteus driver needs the moteus library: pip install -e ".[moteus]"'
        ) from None
    return moteus


def _device_class():
    """moteus's python-can device (``moteus.pythoncan_device.PythonCanDevice``, which
    ``moteus.PythonCan`` wraps) with two changes: it can be built on an open bus (the
    emulator process's :class:`~.canpipe.PipeBus` is not opened by name), and the driver
    can stop its receive notifier (:meth:`release`) while its own exchange reads the bus
    (:mod:`.moteus_frames`); the notifier is made again at the device's next send, with
    a short poll so that stopping its thread takes ``NOTIFIER_POLL``, not python-can's 1 s."""
    global _DEVICE_CLASS
    if _DEVICE_CLASS is not None:
        return _DEVICE_CLASS
    import can
    from moteus.pythoncan_device import PythonCanDevice

    class DriverCanDevice(PythonCanDevice):
        def __init__(self, bus=None, **kwargs) -> None:
            if bus is None:
                super().__init__(**kwargs)
                return
            super().__init__(interface="virtual", channel=f"dahl-gym-unused-{id(self)}")
            self._can.shutdown()
            self._can = bus
            self._log_prefix = bus.channel_info

        def _maybe_setup(self) -> None:
            if self._setup:
                return
            self._notifier = can.Notifier(
                self._can,
                [self._receive_handler],
                loop=asyncio.get_event_loop(),
                timeout=NOTIFIER_POLL,
            )
            self._setup = True

        def release(self) -> None:
            """Stop the notifier: the bus's frames are the driver's until the next send."""
            if self._notifier is not None:
                self._notifier.stop()
                self._notifier = None
            self._setup = False

    _DEVICE_CLASS = DriverCanDevice
    return DriverCanDevice


_DEVICE_CLASS = None


def bus_transport(bus=None, **bus_options):
    """(moteus ``Transport``, its python-can device) on an open python-can ``bus``, or on
    one the device opens from ``bus_options`` as ``moteus.PythonCan(**bus_options)`` does:
    moteus's own transport and device (:func:`_device_class`)."""
    from moteus.transport_wrapper import TransportWrapper

    device = _device_class()(bus=bus, **bus_options)
    return TransportWrapper(device), device


async def _settle(task, steps: int, timeout: float) -> None:
    """Let the loop run ``steps`` iterations (what is queued is taken) or until ``task`` is
    done, then wait for it up to ``timeout`` s."""
    for _ in range(steps):
        if task.done():
            return
        await asyncio.sleep(0)
    if timeout > 0 and not task.done():
        await asyncio.wait({task}, timeout=timeout)


class MoteusDriver(CanDriver):
    """Two moteus controllers (see the module docstring). ``transport``: a moteus
    Transport to use instead of building one from the rig file (tests); ``direct=False``:
    moteus's cycle for the armed exchange too (the comparison of
    ``benchmarks.can_breakdown --driver moteus``); :attr:`exchange_path` says which runs."""

    id_label = "moteus id"

    def __init__(self, rig: RigConfig, transport=None, seed: int = 0, direct: bool = True) -> None:
        moteus = require_moteus()
        self._moteus = moteus
        self.rig = rig
        self.joints = rig.joints
        self.ids = (rig.joints[0].id, rig.joints[1].id)
        if max(self.ids) > 0x7F:
            raise ValueError(f"moteus ids are 7 bits (1..127), got {self.ids}")
        self.exchange = self.exchange_time(rig)
        self.timeout = (
            min(self.exchange.wire + REPLY_SLACK, rig.period - 0.0001)
            if rig.reply_timeout is None
            else rig.reply_timeout
        )
        check_exchange(self.exchange, self.timeout, rig.period, real_bus=rig.interface != "virtual")
        self.max_lost = rig.max_lost_replies
        self.emulator = None
        options = dict(rig.bus_options)
        kind = options.pop("transport", "pythoncan")
        device = None  # moteus's python-can device when the driver built it (the direct path)
        if rig.emulate is not None:
            from .mit_can import emulate_process

            scenario = rig.emulate.get("scenario", "paper")
            if emulate_process(rig) and transport is None:
                from .emulator_process import EmulatorProcess

                self.emulator = EmulatorProcess("moteus", rig, scenario=scenario, seed=seed)
                transport, device = bus_transport(self.emulator.bus)
            else:
                from .moteus_emulator import EmulatedMoteus

                self.emulator = EmulatedMoteus(rig, scenario=scenario, seed=seed).start()
            self.supports_lockstep = True
        if transport is None:
            try:
                if kind == "pythoncan":
                    transport, device = bus_transport(
                        interface=rig.interface, channel=rig.channel, **options
                    )
                elif kind == "default":
                    transport = moteus.get_singleton_transport()
                else:
                    raise ValueError(f"bus.transport must be pythoncan or default, got {kind!r}")
            except Exception as exc:  # noqa: BLE001 - any transport failure is a refused start
                if self.emulator is not None:
                    self.emulator.stop()
                raise ValueError(
                    f"cannot open the moteus transport ({kind}, {rig.interface}:{rig.channel}): {exc}"
                ) from None
        self.transport = transport
        self.controllers = tuple(moteus.Controller(id=i, transport=transport) for i in self.ids)
        self._templates = tuple(self._template(j) for j in (0, 1))
        self._loop = asyncio.new_event_loop()
        self._register = moteus.Register
        self._enabled = False
        self._q = [0.0, 0.0]
        self._qdot = [0.0, 0.0]
        self._torque = [0.0, 0.0]
        self._consecutive = [0, 0]
        self.rounds = 0
        self.lost_replies = [0, 0]
        self.foreign_replies = 0
        self.late_replies = 0  # direct path: a reply after its round, or a duplicate
        self.limited_replies = 0
        self.last_values: list[dict] = [{}, {}]  # each board's last reply, register -> value
        self._answered = False  # both boards answered once (moteus's discovery is done)
        self._open = None  # a pipelined write's cycle, its replies not taken yet
        self._deadline = 0.0
        self._pipelined = False
        self.stale_reads = 0  # pipelined reads whose replies were not there (measurement held)
        # the direct path (module docstring): the armed exchange on the device's bus
        self._device = device
        self._frames = None
        if direct and device is not None:
            from .moteus_frames import TorqueFrame

            self._frames = tuple(
                TorqueFrame(self.controllers[j], transport._transport, device,
                            **self._position_fields(j))
                for j in (0, 1)
            )  # fmt: skip
        self.exchange_path = "direct" if self._frames is not None else "library"
        self._bus = device._can if self._frames is not None else None
        if self._frames is not None:
            import can

            self._can_error = can.CanError
        self._direct_on = False  # the driver, not moteus's notifier, reads the bus
        self._open_round = False  # a direct round whose replies are not all taken
        self._waiting = [False, False]  # no reply to the open round yet
        self._missing = [False, False]  # no valid measurement from the open round yet

    def _position_fields(self, j: int) -> dict:
        """Joint j's torque command but its feed-forward torque (kp = kd = 0, position nan,
        the joint's torque limit at the board, the watchdog)."""
        joint = self.joints[j]
        return dict(
            position=math.nan, velocity=0.0, kp_scale=0.0, kd_scale=0.0,
            maximum_torque=joint.torque_limit / joint.gear_ratio, watchdog_timeout=WATCHDOG_TIMEOUT,
        )  # fmt: skip

    def _position_command(self, j: int, feedforward: float):
        """Joint j's torque command: ``make_position`` with ``feedforward`` Nm (kp = kd = 0,
        position nan, the joint's torque limit, the watchdog, query)."""
        return self.controllers[j].make_position(
            feedforward_torque=feedforward, query=True, **self._position_fields(j)
        )

    def _template(self, j: int):
        """(command, byte offset of its feedforward float32) or None: ``make_position``
        costs ~85 us of Python per call, and per period only the feedforward changes, so
        the frame is built once and that float rewritten (the bytes are the library's:
        checked here against a second build, and byte for byte in the tests)."""
        probe = struct.unpack("<f", struct.pack("<f", 1.2345678))[0]  # four non-zero bytes
        zero, one = self._position_command(j, 0.0), self._position_command(j, probe)
        if len(zero.data) != len(one.data):
            return None
        for offset in range(len(one.data) - 3):
            end = offset + 4
            if (
                zero.data[:offset] == one.data[:offset]
                and zero.data[end:] == one.data[end:]
                and struct.unpack_from("<f", one.data, offset)[0] == probe
                and struct.unpack_from("<f", zero.data, offset)[0] == 0.0
            ):
                return zero, offset
        return None

    def _torque_command(self, j: int, feedforward: float):
        template = self._templates[j]
        if template is None:
            return self._position_command(j, feedforward)
        command, offset = copy.copy(template[0]), template[1]
        data = bytearray(command.data)
        struct.pack_into("<f", data, offset, feedforward)
        command.data = bytes(data)
        return command

    @staticmethod
    def exchange_time(rig: RigConfig):
        """The wire time of one period's exchange, from the frames moteus builds for it."""
        moteus = require_moteus()
        c = moteus.Controller(id=1)
        cmd = c.make_position(position=math.nan, velocity=0.0, feedforward_torque=0.0, kp_scale=0.0, kd_scale=0.0,
                              maximum_torque=1.0, watchdog_timeout=WATCHDOG_TIMEOUT, query=True)  # fmt: skip
        return moteus_exchange(
            len(cmd.data), cmd.expected_reply_size, rig.bitrate, rig.data_bitrate, fd=rig.fd
        )

    def describe(self) -> str:
        return f"moteus:{self.rig.interface}:{self.rig.channel}"[:32]

    # --- booking a reply ----------------------------------------------------------------
    def _book(self, j: int, values: dict) -> bool:
        """Board j's reply ``values`` (register -> value, as moteus parses them): a fault
        or an expired watchdog is a DriverError, a limit code is counted; True when it
        carries a valid measurement, which is then joint j's."""
        reg = self._register
        mode, fault = values.get(reg.MODE), values.get(reg.FAULT, 0)
        if mode == MODE_FAULT:
            raise DriverError(f"joint {j + 1} (moteus id {self.ids[j]}) reports fault {fault} (mode {mode}; "
                              "docs/protocol/registers.md of moteus, register 0x00f)")  # fmt: skip
        if fault in LIMIT_CODES:
            self.limited_replies += 1
        self.last_values[j] = values
        if mode == MODE_TIMEOUT and self._enabled:
            raise DriverError(
                f"joint {j + 1} (moteus id {self.ids[j]}): the board's watchdog expired (mode timeout)"
            )
        position, velocity = values.get(reg.POSITION), values.get(reg.VELOCITY)
        if (
            position is None
            or velocity is None
            or not (math.isfinite(position) and math.isfinite(velocity))
        ):
            return False
        joint = self.joints[j]
        d, g = joint.sign, joint.gear_ratio
        self._q[j] = d * TWO_PI * position / g + joint.zero_offset
        self._qdot[j] = d * TWO_PI * velocity / g
        self._torque[j] = d * g * float(values.get(reg.TORQUE, 0.0))
        return True

    # --- one batched cycle of moteus's library -------------------------------------------
    def _cycle(self, commands, wait: float | None = None) -> list[bool]:
        """Run one ``transport.cycle``; book the replies; return which joints are missing."""
        self._start_cycle(commands, wait)
        return self._finish_cycle()

    def _start_cycle(self, commands, wait: float | None = None) -> None:
        """Start ``transport.cycle(commands)`` on the driver's loop and run the loop until
        it has sent them (moteus's cycle sends before it awaits the first reply)."""
        if self._direct_on:
            self._give_bus()
        if self._open is not None:
            self._finish_cycle(wait=False)
        self._deadline = time.perf_counter() + (wait or self.timeout)
        self._open = self._loop.create_task(self.transport.cycle(commands))
        self._loop.run_until_complete(_settle(self._open, SEND_STEPS, 0.0))

    def _finish_cycle(self, wait: bool = True) -> list[bool]:
        """The open cycle's replies: those queued, and with ``wait`` those arriving until
        the deadline (``reply_timeout`` after the commands); then the cycle is cancelled
        (moteus's cycle returns its batch whole or not at all)."""
        task, self._open = self._open, None
        remaining = self._deadline - time.perf_counter() if wait else 0.0
        self._loop.run_until_complete(_settle(task, SETTLE_STEPS, max(remaining, 0.0)))
        if not task.done():
            task.cancel()
            self._loop.run_until_complete(asyncio.gather(task, return_exceptions=True))
            results = []
        elif task.exception() is not None:
            raise DriverError(f"moteus cycle failed: {task.exception()!r}") from None
        else:
            results = task.result()
        missing = [True, True]
        for result in results:
            motor_id = getattr(result, "id", None)
            if motor_id not in self.ids:
                self.foreign_replies += 1
                continue
            j = self.ids.index(motor_id)
            if self._book(j, result.values):
                missing[j] = False
        self._count_round(missing)
        return missing

    # --- the direct exchange (the armed loop's, without moteus's cycle) -------------------
    def _drain(self) -> None:
        """Whatever is queued on the bus now belongs to an earlier round: counted, dropped."""
        recv, frames = self._bus.recv, self._frames
        while True:
            msg = recv(0.0)
            if msg is None:
                return
            if frames[0].accepts(msg) or frames[1].accepts(msg):
                self.late_replies += 1
            else:
                self.foreign_replies += 1

    def _take_bus(self) -> None:
        """From moteus's cycle to the direct exchange: its notifier stops reading the bus."""
        if self._open is not None:
            self._finish_cycle(wait=False)
        self._device.release()
        self._drain()
        self._direct_on = True

    def _give_bus(self) -> None:
        """Back to moteus's cycle (its device reads the bus again from its next send)."""
        if self._open_round:
            self._finish_round()
        self._drain()
        self._direct_on = False

    def _take(self, msg) -> None:
        """Book one received frame: the first reply of each board to the open round (moteus's
        reply filter picks the board), decoded (:class:`~.moteus_frames.ReplyDecoder`, or
        moteus's parser for a reply of another shape)."""
        if msg.is_error_frame:
            self.foreign_replies += 1
            return
        for j in (0, 1):
            frame = self._frames[j]
            if frame.accepts(msg):
                if not self._waiting[j]:
                    self.late_replies += 1  # a duplicate, or a reply of an earlier round
                    return
                self._waiting[j] = False
                values = frame.decode(msg.data)
                if values is None:
                    values = frame.parse(msg).values
                self._missing[j] = not self._book(j, values)
                return
        self.foreign_replies += 1

    def _start_round(self, torque) -> None:
        """Send both joints' commands (feed-forward ``torque``, Nm at the boards), after
        taking what has come of an open round's replies."""
        if self._open_round:
            self._finish_round(wait=False)
        self._drain()
        frames, send = self._frames, self._bus.send
        for j in (0, 1):
            frames[j].set(torque[j])
            try:
                send(frames[j].message, timeout=self.timeout)
            except self._can_error as exc:
                raise DriverError(
                    f"joint {j + 1} (moteus id {self.ids[j]}): CAN send failed: {exc}"
                ) from None
        self._waiting[0] = self._waiting[1] = True
        self._missing[0] = self._missing[1] = True
        self._deadline = time.perf_counter() + self.timeout
        self._open_round = True

    # --- pipelining (the real-time loop) -------------------------------------------------
    def pipeline(self, on: bool = True) -> None:
        """``write`` returns once its commands are sent; the next ``read`` takes the replies
        (waiting for missing ones until ``reply_timeout`` after the commands), so the
        exchange and the reply parsing overlap the rest of the period instead of
        following the command. The real-time loop asks for it."""
        if not on:
            if self._open is not None:
                self._finish_cycle()
            if self._open_round:
                self._finish_round()
        self._pipelined = bool(on)

    def _read_pipelined_cycle(self) -> None:
        """At the tick: the open cycle's replies, waiting for them at most ``PIPELINE_WAIT``
        (as :meth:`~.base.CanDriver._read_pipelined` for a direct round): all there, the
        round is booked; otherwise the last measurement holds (``stale_reads``) and the
        next write takes the replies if they have come, else counts them lost."""
        task = self._open
        remaining = min(self._deadline - time.perf_counter(), PIPELINE_WAIT)
        self._loop.run_until_complete(_settle(task, SETTLE_STEPS, max(remaining, 0.0)))
        if task.done():
            self._finish_cycle(wait=False)
        else:
            self.stale_reads += 1

    def _stop_cycle(self, what: str, strict: bool) -> None:
        if not self._answered:
            wait = max(self.timeout, STARTUP_WAIT)
        else:  # outside the armed loop (reset, enable, disable): no period to keep
            wait = max(self.timeout, STOP_WAIT) if strict else None
        missing = self._cycle([c.make_stop(query=True) for c in self.controllers], wait)
        if not any(missing):
            self._answered = True
        if strict and any(missing):
            raise DriverError(
                f"{what}: no reply from moteus id {', '.join(str(self.ids[j]) for j in (0, 1) if missing[j])}"
            )

    # --- the driver interface -----------------------------------------------------------
    def enable(self) -> None:
        """Both controllers answer a stop (which also clears a latched board fault), then
        the position-mode torque commands of :meth:`write` drive them."""
        self._consecutive = [0, 0]
        self._stop_cycle("enable", strict=True)
        self._enabled = True

    def disable(self) -> None:
        self._enabled = False
        for finish, is_open in ((self._finish_cycle, self._open is not None),
                                (self._finish_round, self._open_round)):  # fmt: skip
            if is_open:
                try:
                    finish()
                except DriverError:
                    pass  # the stop below is what matters
        try:
            self._stop_cycle("disable", strict=True)
        finally:
            self._consecutive = [0, 0]

    def reset(self, q0: Pair | None = None, seed: int | None = None) -> None:
        if self._open is not None:
            self._finish_cycle()
        super().reset(q0, seed)
        if not self._enabled:
            self._stop_cycle("read the state", strict=True)

    def read(self) -> Reading:
        """The last exchange's replies (counts are 0: moteus reports revolutions, not counts)."""
        if self._open_round:  # a pipelined write's replies: a direct round or a cycle
            self._read_pipelined()
        elif self._open is not None:
            self._read_pipelined_cycle()
        if not self._enabled:
            self._stop_cycle("read", strict=False)
        q, v = self._q, self._qdot
        if self.emulator is not None:
            tq, tv = self.emulator.truth()
            return Reading((0, 0), (q[0], q[1]), (v[0], v[1]), tq, tv)
        return Reading((0, 0), (q[0], q[1]), (v[0], v[1]))

    def write(self, torque: Pair) -> Pair:
        """Both joints' torque (Nm, clipped to the rig's limits) in one exchange (the direct
        one, or moteus's batched cycle); the applied torque is the command (moteus takes
        it as a float32)."""
        if not self._enabled:
            return (0.0, 0.0)
        applied = self._limited(torque)
        one, two = self.joints
        board = [one.sign * applied[0] / one.gear_ratio, two.sign * applied[1] / two.gear_ratio]
        if self._frames is not None:
            if not self._direct_on:
                self._take_bus()
            self._start_round(board)
            if not self._pipelined:
                self._finish_round()
        else:
            commands = [self._torque_command(j, board[j]) for j in (0, 1)]
            if self._pipelined:
                self._start_cycle(commands)
            else:
                self._cycle(commands)
        return applied

    def counters(self) -> dict:
        return {"rounds": self.rounds, "lost_replies": tuple(self.lost_replies), "foreign_replies": self.foreign_replies,
                "late_replies": self.late_replies, "limited_replies": self.limited_replies,
                "stale_reads": self.stale_reads}  # fmt: skip

    def close(self) -> None:
        task, self._open = self._open, None
        if task is not None:
            task.cancel()
            self._loop.run_until_complete(asyncio.gather(task, return_exceptions=True))
        self._open_round = False
        if self.emulator is not None:  # first: its end of the bus is closed by it, not by EOF
            self.emulator.stop()
        try:
            close = getattr(self.transport, "close", None)
            if close is not None:
                close()
        except Exception:  # noqa: BLE001
            pass
        self._loop.close()
