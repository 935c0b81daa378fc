"""The moteus driver's direct exchange (dahl_gym/hardware/drivers/moteus_frames.py) against
moteus's own library as the oracle: its frames are ``Controller.make_position``'s as moteus's
python-can device would send them, bit for bit; its reply decoder gives what moteus's
``protocol.parse_message`` gives, on emulator replies and random ones; fault and limit
handling on it is the library path's."""

import itertools
import math
import struct
import time

import numpy as np
import pytest

pytest.importorskip("can")
moteus = pytest.importorskip("moteus")

import can  # noqa: E402
from moteus import Register  # noqa: E402
from moteus.protocol import parse_message, parse_registers  # noqa: E402

from dahl_gym.hardware.drivers import DriverError  # noqa: E402
from dahl_gym.hardware.drivers.moteus_driver import WATCHDOG_TIMEOUT, MoteusDriver, bus_transport  # noqa: E402
from dahl_gym.hardware.drivers.moteus_frames import ReplyDecoder, TorqueFrame, write_offsets  # noqa: E402
from dahl_gym.hardware.drivers.moteus_frames import parse_registers as fast_parse  # noqa: E402
from dahl_gym.hardware.drivers.rigfile import load_rig  # noqa: E402

_channels = itertools.count()


def rig(process=False, **emulate):
    return load_rig({
        "driver": "moteus",
        "bus": {"interface": "virtual", "channel": f"test-moteus-direct-{next(_channels)}"},
        "reply_timeout": 0.2,
        "joints": [{"id": 1, "torque_limit": 15.0}, {"id": 2, "torque_limit": 4.0}],
        "emulate": {"scenario": "paper", "process": process, "watchdog": False, **emulate},
    })  # fmt: skip


def library_message(transport, device, controller, **fields):
    """The CAN message moteus's library sends for ``make_position(**fields, query=True)``."""
    command = controller.make_position(query=True, **fields)
    return device._frame_to_can_message(transport._command_to_frame(command))


def wire(msg) -> tuple:
    """What of a python-can message goes on the wire (a copy: the driver reuses its messages)."""
    return (
        msg.arbitration_id,
        msg.is_extended_id,
        msg.is_fd,
        msg.bitrate_switch,
        msg.dlc,
        bytes(msg.data),
    )


def same_message(a, b) -> bool:
    return wire(a) == wire(b)


def same_values(a: dict, b: dict) -> bool:
    """Equal register dicts, nan equal to nan, and of the same types (int stays int)."""
    if a.keys() != b.keys():
        return False
    for k in a:
        x, y = a[k], b[k]
        if type(x) is not type(y):
            return False
        if not (x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y))):
            return False
    return True


def random_float32s(rng, n):
    """Finite float32 values spread over every exponent (random bit patterns), as Python floats."""
    bits = rng.integers(0, 2**32, size=4 * n, dtype=np.uint64).astype(np.uint32)
    values = bits.view(np.float32)
    return [float(v) for v in values[np.isfinite(values)][:n]]


# --- the command frame ------------------------------------------------------------------
def test_the_feedforward_offset_is_read_from_the_register_encoding():
    c = moteus.Controller(id=5)
    command = c.make_position(position=math.nan, velocity=0.0, feedforward_torque=-1.25, kp_scale=0.0,
                              kd_scale=0.0, maximum_torque=3.0, watchdog_timeout=0.01, query=True)  # fmt: skip
    offsets = write_offsets(command.data)
    written = parse_registers(command.data).command  # moteus's parser: the registers written
    assert set(offsets) == set(written)
    for register, (offset, resolution) in offsets.items():
        assert resolution == 3 or register == Register.MODE
        fmt = "<f" if resolution == 3 else "<b"
        value = struct.unpack_from(fmt, command.data, offset)[0]
        assert value == written[register] or (math.isnan(value) and math.isnan(written[register]))


def test_the_direct_frames_are_make_positions_bit_for_bit():
    """5150 commands over 50 random boards (id, torque limit): the template patched in
    place equals a fresh ``make_position`` as moteus's device turns it into a message."""
    rng = np.random.default_rng(33)
    transport, device = bus_transport(
        interface="virtual", channel=f"test-direct-frames-{next(_channels)}"
    )
    try:
        inner = transport._transport
        checked = 0
        for _ in range(50):
            controller = moteus.Controller(id=int(rng.integers(1, 128)), transport=transport)
            fields = dict(position=math.nan, velocity=0.0, kp_scale=0.0, kd_scale=0.0,
                          maximum_torque=float(rng.uniform(0.1, 60.0)), watchdog_timeout=WATCHDOG_TIMEOUT)  # fmt: skip
            frame = TorqueFrame(controller, inner, device, **fields)
            limit = fields["maximum_torque"]
            torques = [0.0, -0.0, 1e-45, -limit, limit, *rng.uniform(-limit, limit, 50),
                       *random_float32s(rng, 48)]  # fmt: skip
            for t in torques:
                frame.set(t)
                assert same_message(frame.message, library_message(inner, device, controller,
                                                                   feedforward_torque=t, **fields)), t  # fmt: skip
                checked += 1
        assert checked == 5150
    finally:
        transport.close()


def test_what_the_driver_sends_is_make_positions_message():
    """On the wire: every frame the armed driver sends equals moteus's own for the board
    torque it applied (sign, gear ratio, limits of a rig with a reversed, geared joint)."""
    config = load_rig({**_rig_dict(), "joints": [{"id": 7, "torque_limit": 15.0, "direction": -1, "gear_ratio": 3.0},
                                                 {"id": 9, "torque_limit": 4.0}]})  # fmt: skip
    d = MoteusDriver(config)
    sent = []
    try:
        d.reset()
        d.enable()
        assert d.exchange_path == "direct"
        send = d._bus.send
        d._bus.send = lambda msg, timeout=None: (sent.append(wire(msg)), send(msg, timeout))
        rng = np.random.default_rng(1)
        applied = [d.write(tuple(rng.uniform(-20, 20, 2))) for _ in range(100)]
        d._bus.send = send
        assert len(sent) == 200
        inner, device = d.transport._transport, d._device
        for k, torque in enumerate(applied):
            for j in (0, 1):
                joint = d.joints[j]
                board = joint.sign * torque[j] / joint.gear_ratio
                expected = library_message(inner, device, d.controllers[j], feedforward_torque=board,
                                           **d._position_fields(j))  # fmt: skip
                assert sent[2 * k + j] == wire(expected)
        assert d.counters()["lost_replies"] == (0, 0)
    finally:
        d.close()


def _rig_dict():
    return {
        "driver": "moteus",
        "bus": {"interface": "virtual", "channel": f"test-moteus-direct-{next(_channels)}"},
        "reply_timeout": 0.2,
        "emulate": {"scenario": "paper", "watchdog": False},
    }


# --- the reply decoder ------------------------------------------------------------------
def _decoder():
    c = moteus.Controller(id=1)
    command = c.make_position(position=math.nan, velocity=0.0, feedforward_torque=0.0, kp_scale=0.0,
                              kd_scale=0.0, maximum_torque=4.0, watchdog_timeout=0.01, query=True)  # fmt: skip
    return ReplyDecoder(parse_registers(command.data).query), command


def _library(data: bytes) -> dict:
    return parse_message(
        can.Message(arbitration_id=0x100, data=data, is_extended_id=True, is_fd=True)
    ).values


def test_the_decoder_equals_moteus_parser_on_random_replies():
    """Replies in the firmware's layout with random raw values (every int8 incl. the nan
    value -128, float32 bit patterns incl. nan and inf), then the same replies mutated
    (a byte changed, cut short, something after the padding): the decoder gives moteus's
    values or None (moteus's parser is then used), never different values."""
    decoder, command = _decoder()
    assert decoder.size == command.expected_reply_size == 22
    rng = np.random.default_rng(8)
    layout = struct.Struct("<2sb2s4s4s4s2sbbb")
    replies = []
    for _ in range(3000):
        i8 = [int(x) for x in rng.integers(-128, 128, 4)]
        f32 = [bytes(rng.integers(0, 256, 4, dtype=np.uint8)) for _ in range(3)]
        if rng.random() < 0.1:
            f32[int(rng.integers(0, 3))] = struct.pack("<f", math.nan)
        data = layout.pack(b"\x21\x00", i8[0], b"\x2f\x01", *f32, b"\x23\x0d", *i8[1:])
        replies.append(data + b"\x50" * 2)  # NOP padding to the FD length 24
    decoded = 0
    for data in replies:
        values = decoder(bytearray(data))
        assert values is not None and same_values(values, _library(data)), data.hex()
        decoded += 1
    fallbacks = 0
    for data in replies[:2000]:
        mutated = bytearray(data)
        kind = rng.integers(0, 3)
        if kind == 0:
            mutated[int(rng.integers(0, len(mutated)))] = int(rng.integers(0, 256))
        elif kind == 1:
            mutated = mutated[: int(rng.integers(0, len(mutated)))]
        else:
            mutated[22:] = bytes([0x21, 0x00]) + bytes([int(rng.integers(0, 256))])  # another MODE
        values = decoder(mutated)
        if values is None:
            fallbacks += 1
            continue
        try:
            library = _library(bytes(mutated))
        except Exception:  # noqa: BLE001 - moteus's parser refused it; the decoder must have too
            pytest.fail(f"decoded a reply moteus's parser refuses: {bytes(mutated).hex()}")
        assert same_values(values, library), bytes(mutated).hex()
    assert decoded == 3000 and 500 < fallbacks < 2000  # both outcomes were exercised


def test_the_decoder_equals_moteus_parser_on_emulator_replies():
    """Every reply the emulated boards send the armed driver (torques up to the boards'
    limit: code 99 in the fault register) decodes as moteus parses it, on
    the decoder's own path (no fallback)."""
    d = MoteusDriver(rig(max_torque=2.0))
    received = []
    try:
        d.reset()
        d.enable()
        recv = d._bus.recv

        def recording(timeout=None):
            msg = recv(timeout)
            if msg is not None:
                received.append(msg)
            return msg

        d._bus.recv = recording
        rng = np.random.default_rng(2)
        for _ in range(300):
            d.write(tuple(rng.uniform(-16, 16, 2)))
        d._bus.recv = recv
        assert d.counters()["limited_replies"] > 0
    finally:
        d.close()
    assert len(received) == 600
    faults = set()
    for msg in received:
        j = 0 if d._frames[0].accepts(msg) else 1
        assert d._frames[j].accepts(msg)
        values = d._frames[j].decode(msg.data)
        assert values is not None and same_values(values, parse_message(msg).values)
        faults.add(values[Register.FAULT])
    assert {0, 99} <= faults


def same_parsed(a, b) -> bool:
    return (same_values(a.command, b.command) and same_values(a.response, b.response)
            and a.query == b.query and a.errors == b.errors)  # fmt: skip


def _random_commands(rng, n):
    """Frames moteus's Controller builds: position commands with a random subset of fields
    at random resolutions and random queries, stops, queries, current and brake commands."""
    fields = ["position", "velocity", "feedforward_torque", "kp_scale", "kd_scale", "maximum_torque",
              "stop_position", "watchdog_timeout", "velocity_limit", "accel_limit"]  # fmt: skip
    query_fields = ["mode", "position", "velocity", "torque", "q_current", "d_current", "voltage",
                    "temperature", "fault", "motor_temperature", "trajectory_complete"]  # fmt: skip
    out = []
    for _ in range(n):
        position_resolution = moteus.PositionResolution()
        for f in fields:
            setattr(position_resolution, f, int(rng.integers(0, 4)))
        query = moteus.QueryResolution()
        for f in query_fields:
            setattr(query, f, int(rng.integers(0, 5)))
        c = moteus.Controller(id=int(rng.integers(1, 128)), position_resolution=position_resolution,
                              query_resolution=query)  # fmt: skip
        kind = rng.integers(0, 5)
        if kind == 0:
            chosen = {f: float(rng.choice([rng.uniform(-50, 50), math.nan, 0.0]))
                      for f in fields if rng.random() < 0.6}  # fmt: skip
            out.append(c.make_position(query=bool(rng.random() < 0.8), **chosen).data)
        elif kind == 1:
            out.append(c.make_stop(query=True).data)
        elif kind == 2:
            out.append(c.make_query().data)
        elif kind == 3:
            out.append(c.make_current(q_A=float(rng.uniform(-20, 20)), d_A=0.0, query=True).data)
        else:
            out.append(c.make_brake(query=True).data)
    return out


def test_the_emulators_command_parser_equals_moteus_parse_registers():
    """The emulated boards' parser (moteus_frames.parse_registers) against moteus's own on
    2000 frames moteus builds (int8/16/32 and float32 fields, nan, random queries), padded
    as on the wire, on random replies, and on mutated frames (equal, or both raise)."""
    from moteus.protocol import parse_registers as library

    rng = np.random.default_rng(5)
    frames = [bytes(f) + b"\x50" * int(rng.integers(0, 6)) for f in _random_commands(rng, 2000)]
    decoder, _ = _decoder()
    frames += [struct.pack("<2sb2s4s4s4s2sbbb", b"\x21\x00", int(rng.integers(-128, 128)), b"\x2f\x01",
                           *(bytes(rng.integers(0, 256, 4, dtype=np.uint8)) for _ in range(3)), b"\x23\x0d",
                           *(int(x) for x in rng.integers(-128, 128, 3))) for _ in range(500)]  # fmt: skip
    for data in frames:
        assert same_parsed(fast_parse(data), library(data)), data.hex()
    raised = 0
    for data in frames[:1000]:
        mutated = bytearray(data)
        mutated[int(rng.integers(0, len(mutated)))] = int(rng.integers(0, 256))
        if rng.random() < 0.3:
            mutated = mutated[: int(rng.integers(0, len(mutated)))]
        subframes = itertools.islice(moteus.multiplex.parse_frame(bytes(mutated)), 200)
        try:
            if sum(1 for _ in subframes) == 200:
                continue  # a mutated count of up to 2**35 registers: moteus's parser would hang
        except Exception:  # noqa: BLE001
            pass
        try:
            expected = library(bytes(mutated))
        except Exception:  # noqa: BLE001 - moteus refuses it: so must the fast parser
            raised += 1
            with pytest.raises(Exception):  # noqa: B017
                fast_parse(bytes(mutated))
            continue
        assert same_parsed(fast_parse(bytes(mutated)), expected), bytes(mutated).hex()
    assert raised > 0


# --- faults, limits and lost replies on the direct path ---------------------------------
@pytest.mark.parametrize("direct", [True, False], ids=["direct", "library"])
def test_limit_codes_96_to_103_are_counted_and_mode_1_is_a_fault(direct):
    d = MoteusDriver(rig(), direct=direct)
    try:
        d.reset()
        d.enable()
        assert d.exchange_path == ("direct" if direct else "library")
        torque = d.emulator._board_torque
        for code in range(96, 104):  # registers.md 0x00f: limits "during valid control modes"
            d.emulator._board_torque = lambda k, code=code: (0.0, code)
            before = d.limited_replies
            d.write((0.1, 0.1))
            assert d.limited_replies == before + 2 and d.last_values[1][Register.FAULT] == code
        d.emulator._board_torque = torque
        d.write((0.1, 0.1))
        d.emulator.fault[1] = 33
        with pytest.raises(DriverError, match=r"joint 2 \(moteus id 2\) reports fault 33 \(mode 1"):
            d.write((0.0, 0.0))
    finally:
        d.close()


@pytest.mark.parametrize("direct", [True, False], ids=["direct", "library"])
def test_mode_11_while_enabled_is_a_fault(direct):
    d = MoteusDriver(rig(watchdog=True), direct=direct)
    try:
        d.reset()
        d.enable()
        d.write((0.1, 0.1))
        time.sleep(0.1)  # the commands carry a 10 ms watchdog
        with pytest.raises(DriverError, match="watchdog expired"):
            d.write((0.1, 0.1))
    finally:
        d.close()


@pytest.mark.parametrize("process", [False, True], ids=["thread", "process"])
def test_the_bus_goes_back_and_forth_between_the_direct_exchange_and_moteus(process):
    """enable -> direct writes (pipelined and not) -> disable (moteus's stop cycle) -> reads
    while disabled (moteus's cycle) -> enable again: no reply lost or misrouted."""
    d = MoteusDriver(rig(process=process))
    try:
        d.reset()
        for _ in range(2):
            d.enable()
            for _ in range(20):
                d.write((0.2, -0.1))
            d.pipeline(True)
            for _ in range(20):
                r = d.read()
                d.write((0.2, -0.1))
                time.sleep(0.005)
            d.pipeline(False)
            d.disable()
            r = d.read()
            assert r.q == pytest.approx(r.true_q, abs=1e-5)
        counters = d.counters()
        # a reply later than its round (a loaded machine) is counted lost, then late when it
        # comes: never booked for another round, never taken by moteus's cycle
        assert sum(counters["lost_replies"]) == counters["late_replies"], counters
        assert counters["foreign_replies"] == 0 and sum(counters["lost_replies"]) < 10, counters
        assert counters["rounds"] == 1 + 2 * (1 + 40 + 1 + 1)
    finally:
        d.close()


def test_a_late_reply_is_taken_by_the_next_write_or_counted_late():
    """Pipelined: a read before the replies have come holds the measurement (stale), the
    next write takes the replies that came since; a reply arriving twice is late."""
    d = MoteusDriver(rig())
    try:
        d.reset()
        d.enable()
        d.pipeline(True)
        d.write((0.3, 0.1))
        rounds = d.rounds
        d._waiting[0] = d._waiting[1] = True  # as if nothing had come by the tick
        d._collect = lambda until: None
        d.read()
        assert d.stale_reads == 1 and d.rounds == rounds
        del d._collect
        time.sleep(0.05)
        d.write((0.3, 0.1))  # takes the first round's replies
        assert d.rounds == rounds + 1 and d.counters()["lost_replies"] == (0, 0)
        time.sleep(0.05)
        d._waiting[0] = d._waiting[1] = False  # replies of the second round now count as duplicates
        d._missing[0] = d._missing[1] = False
        d.write((0.3, 0.1))
        assert d.counters()["late_replies"] == 2
    finally:
        d.close()
