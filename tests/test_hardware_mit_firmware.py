"""The MIT driver and its emulator against the firmware, not against this project's own code.

The reference below is written from bgkatz/motorcontrol (commit 3586419) with C's types
(ctypes' float32, int and uint8): ``Core/Src/math_ops.c:44-57`` (float_to_uint,
uint_to_float), ``Core/Src/can.c:154-199`` (pack_reply, unpack_cmd). It shares no code with
``dahl_gym.hardware.drivers`` (neither the driver's packing nor the emulator's).
"""

import ctypes
import itertools
import random
import threading
import time

import pytest

can = pytest.importorskip("can")

from dahl_gym.hardware.drivers import DriverError  # noqa: E402
from dahl_gym.hardware.drivers.cantime import classic_frame_bits, mit_exchange  # noqa: E402
from dahl_gym.hardware.drivers.mit_can import MitCanDriver, default_timeout  # noqa: E402
from dahl_gym.hardware.drivers.mit_emulator import EmulatedMitMotors  # noqa: E402
from dahl_gym.hardware.drivers.rigfile import MIT_MODELS, load_rig  # noqa: E402

_channels = itertools.count()
f32 = ctypes.c_float


# --- the reference, from the firmware's C ---------------------------------------------------
def c_float_to_uint(x, x_min, x_max, bits):
    """math_ops.c:44-49, in float32; the (int) cast truncates toward zero."""
    span = f32(f32(x_max).value - f32(x_min).value).value
    scaled = f32(
        f32(f32(x).value - f32(x_min).value).value * f32(float((1 << bits) - 1)).value
    ).value
    return ctypes.c_int(int(f32(scaled / span).value)).value


def c_uint_to_float(x_int, x_min, x_max, bits):
    """math_ops.c:52-57."""
    span = f32(x_max - x_min).value
    return f32(
        f32(float(x_int) * span).value / f32(float((1 << bits) - 1)).value + f32(x_min).value
    ).value


def u8(x):
    return ctypes.c_uint8(x).value  # msg->data[k] = ... stores into a uint8_t


def ref_pack_reply(motor_id, p, v, t, p_max, v_max, t_max, vb=None):
    """can.c:154-166 (the 6 bytes every firmware shares; ``vb``: the 7th)."""
    p_int, v_int = c_float_to_uint(p, -p_max, p_max, 16), c_float_to_uint(v, -v_max, v_max, 12)
    t_int = c_float_to_uint(t, -t_max, t_max, 12)
    data = [
        u8(motor_id),
        u8(p_int >> 8),
        u8(p_int & 0xFF),
        u8(v_int >> 4),
        u8(((v_int & 0xF) << 4) + (t_int >> 8)),
        u8(t_int & 0xFF),
    ]
    if vb is not None:
        data.append(u8(c_float_to_uint(vb, 0.0, 40.0, 8)))
    return bytes(data)


def ref_unpack_cmd(data, p_max, v_max, kp_max, kd_max, t_max):
    """can.c:184-199."""
    p_int = (data[0] << 8) | data[1]
    v_int = (data[2] << 4) | (data[3] >> 4)
    kp_int = ((data[3] & 0xF) << 8) | data[4]
    kd_int = (data[5] << 4) | (data[6] >> 4)
    t_int = ((data[6] & 0xF) << 8) | data[7]
    return (
        c_uint_to_float(p_int, -p_max, p_max, 16),
        c_uint_to_float(v_int, -v_max, v_max, 12),
        c_uint_to_float(kp_int, 0.0, kp_max, 12),
        c_uint_to_float(kd_int, 0.0, kd_max, 12),
        c_uint_to_float(t_int, -t_max, t_max, 12),
    )


def ref_pack_cmd(p, v, kp, kd, t, p_max, v_max, kp_max, kd_max, t_max):
    """The host side of can.c:168-183's layout, with the firmware's own float_to_uint."""
    p_int, v_int = c_float_to_uint(p, -p_max, p_max, 16), c_float_to_uint(v, -v_max, v_max, 12)
    kp_int, kd_int = c_float_to_uint(kp, 0.0, kp_max, 12), c_float_to_uint(kd, 0.0, kd_max, 12)
    t_int = c_float_to_uint(t, -t_max, t_max, 12)
    return bytes(
        (
            p_int >> 8,
            p_int & 0xFF,
            v_int >> 4,
            ((v_int & 0xF) << 4) | (kp_int >> 8),
            kp_int & 0xFF,
            kd_int >> 4,
            ((kd_int & 0xF) << 4) | (t_int >> 8),
            t_int & 0xFF,
        )
    )


# --- helpers ----------------------------------------------------------------------------
MODEL = {"p_max": 12.5, "v_max": 10.0, "t_max": 15.0}


def rig(timeout=0.2, emulate=None, models=(MODEL, MODEL), **top):
    r = {
        "bus": {"interface": "virtual", "channel": f"test-mitfw-{next(_channels)}"},
        "reply_timeout": timeout,
        "joints": [{"id": 1, "model": models[0]}, {"id": 2, "model": models[1]}],
        **top,
    }
    if emulate is not None:
        r["emulate"] = {"scenario": "paper", **emulate}
    return load_rig(r)


def exchange(bus, motor_id, data, timeout=2.0):
    bus.send(can.Message(arbitration_id=motor_id, data=data, is_extended_id=False))
    reply = bus.recv(timeout)
    assert reply is not None, f"no reply from id {motor_id}"
    return reply


# --- the emulator against the reference -------------------------------------------------------
def test_the_emulator_packs_replies_as_the_firmware_and_decodes_the_references_commands():
    config = rig()
    m = config.joints[0].model
    rng = random.Random(5)
    with (
        EmulatedMitMotors(config, wire_time=False) as motors,
        can.Bus(interface="virtual", channel=config.channel) as bus,
    ):
        exchange(bus, 1, bytes.fromhex("FFFFFFFFFFFFFFFC"))  # motor mode, joint 1
        for _ in range(40):
            p, v = rng.uniform(-12.5, 12.5), rng.uniform(-10, 10)
            kp, kd, t = rng.uniform(0, 500), rng.uniform(0, 5), rng.uniform(-15, 15)
            data = ref_pack_cmd(p, v, kp, kd, t, m.p_max, m.v_max, m.kp_max, m.kd_max, m.t_max)
            bus.send(can.Message(arbitration_id=1, data=data, is_extended_id=False))
            bus.send(
                can.Message(
                    arbitration_id=2,
                    data=ref_pack_cmd(0, 0, 0, 0, 0, 12.5, 10, 500, 5, 15),
                    is_extended_id=False,
                )
            )
            replies = {r.data[0]: bytes(r.data) for r in (bus.recv(2), bus.recv(2))}
            decoded = motors.commands[0]
            assert decoded == pytest.approx(
                ref_unpack_cmd(data, m.p_max, m.v_max, m.kp_max, m.kd_max, m.t_max),
                rel=1e-6,
                abs=1e-5,
            )
            position, velocity = motors.motor_state(0)
            want = ref_pack_reply(
                1, position, velocity, motors.motor_torque[0], m.p_max, m.v_max, m.t_max
            )
            assert replies[1] == want


@pytest.mark.parametrize("true_position, reads", [(12.6, -12.40), (-12.6, 12.40), (12.49, 12.49)])
def test_a_position_past_p_max_wraps_as_in_the_firmware(true_position, reads):
    config = rig()
    with (
        EmulatedMitMotors(config, wire_time=False, zero=(-true_position, 0.0)) as motors,
        can.Bus(interface="virtual", channel=config.channel) as bus,
    ):
        assert motors.motor_state(0)[0] == pytest.approx(true_position)  # the arm at rest at q = 0
        data = bytes(exchange(bus, 1, bytes.fromhex("FFFFFFFFFFFFFFFD")).data)
        assert data == ref_pack_reply(1, true_position, 0.0, 0.0, 12.5, 10.0, 15.0)
        raw = (data[1] << 8) | data[2]
        assert raw * 25 / 65535 - 12.5 == pytest.approx(reads, abs=0.01)


@pytest.mark.parametrize("length, vb", [(6, None), (7, 24.0)])
def test_replies_have_the_firmwares_length(length, vb):
    config = rig()
    with (
        EmulatedMitMotors(config, wire_time=False, reply_bytes=length) as motors,
        can.Bus(interface="virtual", channel=config.channel) as bus,
    ):
        reply = exchange(bus, 2, bytes.fromhex("FFFFFFFFFFFFFFFD"))
        p, v = motors.motor_state(1)
        assert reply.dlc == length and bytes(reply.data) == ref_pack_reply(
            2, p, v, 0.0, 12.5, 10.0, 15.0, vb
        )
        assert reply.arbitration_id == 0  # CAN_MASTER (can.c:140)


def test_replies_leave_after_the_wire_time_of_the_exchange():
    config = rig()
    with (
        EmulatedMitMotors(config) as motors,
        can.Bus(interface="virtual", channel=config.channel) as bus,
    ):
        zero = ref_pack_cmd(0, 0, 0, 0, 0, 12.5, 10, 500, 5, 15)
        times = []
        for _ in range(20):
            start = time.perf_counter()
            bus.send(can.Message(arbitration_id=1, data=zero, is_extended_id=False))
            bus.send(can.Message(arbitration_id=2, data=zero, is_extended_id=False))
            assert bus.recv(2) is not None and bus.recv(2) is not None
            times.append(time.perf_counter() - start)
            time.sleep(0.002)
        wire = mit_exchange(1e6, 6).wire  # 2 x 135 + 2 x 115 bits at 1 Mbit/s
        assert (
            wire == pytest.approx(500e-6) and min(times) >= wire
        )  # a lower bound: no upper one on a loaded machine
        assert motors.periods == 20


def test_a_motor_at_another_bitrate_answers_nothing_and_the_bus_reports_errors():
    config = rig(emulate={"bitrate": 500_000})
    d = MitCanDriver(config)
    try:
        with pytest.raises(DriverError, match="no reply from motor id 1, 2"):
            d.reset()
        assert d.emulator.error_frames >= 2 and d.foreign_frames >= 2
    finally:
        d.close()


# --- the driver: the defects of issue 33 --------------------------------------------------------
def test_the_wait_is_derived_from_the_bus_and_a_wait_below_the_wire_time_is_refused():
    assert classic_frame_bits(8) == 135 and classic_frame_bits(6) == 115  # Davis et al. 2007, eq. 2
    real = {
        "bus": {"interface": "socketcan", "channel": "can0"},
        "joints": [{"id": 1, "model": "AK80-6"}, {"id": 2, "model": "AK80-6"}],
    }
    assert default_timeout(load_rig(real)) == pytest.approx(
        540e-6 + 200e-6
    )  # 8-byte replies: the longest
    with pytest.raises(
        ValueError, match=r"reply_timeout 400 us is shorter than the exchange.*540 us"
    ):
        MitCanDriver(load_rig({**real, "reply_timeout": 0.0004}), bus=object())  # the old default
    with pytest.raises(ValueError, match=r"cannot carry one period's exchange.*4320 us"):
        MitCanDriver(load_rig({**real, "bus": {**real["bus"], "bitrate": 125000}}), bus=object())
    with pytest.raises(ValueError, match="leaves less than 100 us"):
        MitCanDriver(load_rig({**real, "reply_timeout": 0.00095}), bus=object())


def test_a_position_that_wraps_is_a_driver_error_not_a_measurement():
    d = MitCanDriver(rig(emulate={"wire_time": False}))
    try:
        d.reset()
        d.enable()
        d.emulator.zero[0] = -12.45  # the motor turns towards +p_max (12.5 rad)
        d.write((0.0, 0.0))
        assert d.read().q[0] == pytest.approx(12.45, abs=1e-3)
        d.emulator.zero[0] = -12.6  # it crosses +p_max: it reads -12.40 rad
        with pytest.raises(DriverError, match=r"jumped from \+12.45 to -12.40 rad.*wrapped"):
            d.write((0.0, 0.0))
    finally:
        d.close()


def test_enable_refuses_a_motor_next_to_the_wrap():
    d = MitCanDriver(rig(emulate={"wire_time": False, "zero": (0.0, 11.5)}))
    try:
        d.reset()
        with pytest.raises(DriverError, match=r"joint 2 \(id 2\) reads -11.50 rad.*wraps"):
            d.enable()
    finally:
        d.close()


def test_set_zero_waits_for_a_slow_motor():
    d = MitCanDriver(rig(timeout=0.05, emulate={"zero_delay": 0.4, "zero": (0.3, -0.2)}))
    try:
        d.reset()
        assert d.read().q[0] == pytest.approx(-0.3, abs=1e-3)
        d.set_zero()  # the motors answer after 0.4 s: past reply_timeout, within canmotorlib's 1.5 s
        d.reset()
        assert d.read().q == pytest.approx((0.0, 0.0), abs=1e-3)
    finally:
        d.close()


def test_enable_commands_zero_torque_before_motor_mode():
    config = rig(emulate={"wire_time": False})
    d = MitCanDriver(config)
    sniffer = can.Bus(interface="virtual", channel=config.channel)
    try:
        d.reset()
        while sniffer.recv(0.05) is not None:
            pass
        d.enable()
        frames = []
        while (msg := sniffer.recv(0.05)) is not None:
            if msg.arbitration_id == 1:
                frames.append(bytes(msg.data))
        assert frames[-1] == bytes.fromhex("FFFFFFFFFFFFFFFC") and len(frames) == 2
        p, v, kp, kd, t = ref_unpack_cmd(frames[0], 12.5, 10.0, 500.0, 5.0, 15.0)
        assert kp == 0.0 and kd == 0.0 and abs(t) <= 15 / 4095 + 1e-6 and abs(p) < 1e-3
    finally:
        d.disable()
        d.close()
        sniffer.shutdown()


def reference_motor(channel, motor_id, position, stop):
    """A motor of the reference: answers every frame to ``motor_id`` with ``position``."""
    with can.Bus(interface="virtual", channel=channel) as bus:
        while not stop.is_set():
            msg = bus.recv(0.02)
            if msg is not None and msg.arbitration_id == motor_id:
                data = ref_pack_reply(motor_id, position, 0.0, 0.0, 12.5, 22.5, 12.0)
                bus.send(can.Message(arbitration_id=0, data=data, is_extended_id=False))


@pytest.mark.parametrize(
    "model, reads", [("AK80-6-V1.1", -1.0), ("AK10-9", -1.0), ("AK80-6", 1.0), ("AK80-9-V1.1", 1.0)]
)
def test_the_firmwares_canmotorlib_flips_are_flipped_here(model, reads):
    config = rig(timeout=0.2, models=(model, "AK80-6"))
    stop = threading.Event()
    threads = [
        threading.Thread(target=reference_motor, args=(config.channel, i, 1.0, stop), daemon=True)
        for i in (1, 2)
    ]
    for t in threads:
        t.start()
    time.sleep(0.05)
    d = MitCanDriver(config)
    try:
        d.reset()  # canmotorlib.py:389-396: position * AXIS_DIRECTION
        assert d.read().q[0] == pytest.approx(reads, abs=25 / 65535)
    finally:
        stop.set()
        d.close()


def test_the_models_canmotorlib_lists_are_all_here():
    v1 = MIT_MODELS["AK80-6-V1"]
    assert (v1.p_max, v1.v_max, v1.t_max, v1.axis_direction) == (
        95.5,
        45.0,
        18.0,
        -1,
    )  # canmotorlib.py:31-43
    v11 = MIT_MODELS["AK80-9-V1.1"]
    assert (v11.p_max, v11.v_max, v11.t_max, v11.axis_direction) == (12.5, 22.5, 18.0, 1)  # :76-88
    assert MIT_MODELS["AK10-9"].reply_bytes == 8 and MIT_MODELS["AK80-6"].axis_direction == 1


def test_the_exchange_benchmark_runs(capsys):
    pytest.importorskip("moteus")
    from benchmarks.can_exchange import main

    assert main(["--rounds", "3", "--free"]) == 0
    out = capsys.readouterr().out
    for row in (
        "virtual bus + echo",
        "plant step alone",
        "emulated MIT, wire time",
        "emulated moteus",
    ):
        assert row in out


def test_the_firmwares_can_timeout_zeroes_a_silent_motors_command():
    config = rig()
    zero = ref_pack_cmd(0, 0, 0, 0, 0, 12.5, 10, 500, 5, 15)
    push = ref_pack_cmd(0, 0, 0, 0, 1.0, 12.5, 10, 500, 5, 15)
    with (
        EmulatedMitMotors(config, wire_time=False) as motors,
        can.Bus(interface="virtual", channel=config.channel) as bus,
    ):
        for i in (1, 2):
            exchange(bus, i, bytes.fromhex("FFFFFFFFFFFFFFFC"))
        bus.send(can.Message(arbitration_id=1, data=push, is_extended_id=False))
        exchange(bus, 2, zero)
        bus.recv(2)
        assert motors.last_torque[0, 0] == pytest.approx(1.0, abs=0.01)  # 1 Nm on joint 1
        start = time.perf_counter()
        while (
            time.perf_counter() - start < 0.06
        ):  # only motor 2 is commanded: motor 1 holds, then times out
            exchange(bus, 2, zero)
            time.sleep(0.001)
        assert motors.motor_mode[0] and motors.last_torque[0, 0] == 0.0  # main.c:166 default, 25 ms


@pytest.mark.parametrize(
    "bus, message",
    [
        ({"bitrate": "fast"}, "bitrate must be a number"),
        ({"fd": "yes"}, "bus.fd must be true or false"),
        ({"data_bitrate": 0}, "data_bitrate must be a number"),
    ],
)
def test_the_bus_timing_fields_are_validated(bus, message):
    with pytest.raises(ValueError, match=message):
        load_rig(
            {
                "bus": {"interface": "socketcan", **bus},
                "joints": [{"id": 1, "model": "AK80-6"}, {"id": 2, "model": "AK80-6"}],
            }
        )
