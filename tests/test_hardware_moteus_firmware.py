"""The emulated moteus boards driven by moteus's own ``Controller`` over its python-can
transport (``virtual`` interface, no hardware), as the register reference says the boards
behave (github mjbots/moteus docs/protocol/registers.md, docs/reference/configuration.md),
and the moteus driver's defects of issue 33 on them."""

import asyncio
import itertools
import math
import time

import pytest

pytest.importorskip("can")
moteus = pytest.importorskip("moteus")

from moteus import Register  # noqa: E402
from moteus.pythoncan_device import PythonCanDevice  # noqa: E402

from dahl_gym.hardware.drivers import DriverError  # noqa: E402
from dahl_gym.hardware.drivers.moteus_driver import MoteusDriver  # noqa: E402
from dahl_gym.hardware.drivers.moteus_emulator import EmulatedMoteus  # noqa: E402
from dahl_gym.hardware.drivers.rigfile import load_rig  # noqa: E402

_channels = itertools.count()


def rig(timeout=0.5, emulate=None, **top):
    r = {
        "driver": "moteus",
        "bus": {"interface": "virtual", "channel": f"test-moteusfw-{next(_channels)}"},
        "reply_timeout": timeout,
        "joints": [{"id": 1, "torque_limit": 15.0}, {"id": 2, "torque_limit": 4.0}],
        **top,
    }
    if emulate is not None:
        r["emulate"] = {"scenario": "paper", **emulate}
    return load_rig(r)


@pytest.fixture
def boards():
    """Emulated boards and moteus Controllers for ids 1, 2 on one PythonCan transport."""
    config = rig()
    with EmulatedMoteus(config, kp=4.0, kd=0.1, kt=0.1) as emulated:
        transport = moteus.PythonCan(interface="virtual", channel=config.channel)
        controllers = [moteus.Controller(id=i, transport=transport) for i in (1, 2)]
        loop = asyncio.new_event_loop()

        def run(coro, timeout=2.0):
            return loop.run_until_complete(asyncio.wait_for(coro, timeout))

        yield emulated, controllers, run
        loop.close()


def torque_only(controller, torque: float, **extra):
    """``set_position`` of a pure torque (Nm): no position term (nan) and kp, kd scales 0."""
    return controller.set_position(
        position=math.nan, feedforward_torque=torque, kp_scale=0.0, kd_scale=0.0, **extra
    )


def test_a_query_reports_mode_voltage_and_temperature(boards):
    emulated, (c1, _), run = boards
    values = run(c1.query()).values
    assert values[Register.MODE] == 0 and values[Register.VOLTAGE] == pytest.approx(24.0)
    assert values[Register.TEMPERATURE] == pytest.approx(30.0) and values[Register.FAULT] == 0


def test_one_board_commanded_alone_answers_and_a_period_passes(boards):
    emulated, (c1, _), run = boards
    result = run(torque_only(c1, 0.5, velocity=0.0, query=True))
    assert result.values[Register.MODE] == 10 and result.values[Register.TORQUE] == pytest.approx(
        0.5, abs=0.01
    )
    assert emulated.periods == 1 and emulated.last_torque[0, 0] == pytest.approx(0.5)


def test_position_mode_uses_kp_kd_and_the_commanded_position(boards):
    emulated, (c1, c2), run = boards
    p, v = emulated._state(0)
    result = run(
        c1.set_position(position=p + 0.1, velocity=0.0, kp_scale=1.0, kd_scale=0.0, query=True)
    )
    assert result.values[Register.TORQUE] == pytest.approx(
        4.0 * 0.1, abs=0.01
    )  # kp 4 Nm/rev x 0.1 rev
    result = run(
        c2.set_position(position=math.nan, velocity=1.0, kp_scale=1.0, kd_scale=1.0, query=True)
    )
    v2 = emulated._state(1)[1]
    assert (
        result.values[Register.TORQUE] == pytest.approx(0.1 * 1.0, abs=0.02) and abs(v2) < 0.1
    )  # no P term at nan


def test_the_commanded_maximum_torque_is_a_limit_code_not_a_fault(boards):
    emulated, (c1, _), run = boards
    result = run(torque_only(c1, 3.0, maximum_torque=1.0, query=True))
    values = result.values
    assert values[Register.MODE] == 10 and values[Register.FAULT] == 102  # registers.md 0x00f
    assert values[Register.TORQUE] == pytest.approx(1.0, abs=0.01)


def test_current_and_brake_modes_produce_torque(boards):
    emulated, (c1, c2), run = boards
    result = run(c1.set_current(q_A=2.0, d_A=0.0, query=True))
    assert result.values[Register.MODE] == 9 and result.values[Register.TORQUE] == pytest.approx(
        0.2, abs=0.01
    )
    assert emulated.last_torque[0, 0] == pytest.approx(0.2)
    run(c1.set_stop())
    for _ in range(100):  # 1 Nm on the elbow (current mode, alone): it swings
        run(c2.set_current(q_A=10.0, d_A=0.0, query=True))
    velocity = emulated._state(1)[1]  # rev/s, the state the brake command acts on
    result = run(c2.set_brake(query=True))
    assert result.values[Register.MODE] == 15 and abs(velocity) > 0.01
    assert result.values[Register.TORQUE] == pytest.approx(
        -emulated.brake_damping * velocity, abs=0.01
    )  # opposes


def test_the_watchdog_latches_mode_11_until_a_stop(boards):
    emulated, (c1, _), run = boards
    run(torque_only(c1, 0.2, watchdog_timeout=0.05))
    time.sleep(0.15)
    assert run(c1.query()).values[Register.MODE] == 11  # registers.md 0x027
    result = run(torque_only(c1, 0.2, query=True))
    assert result.values[Register.MODE] == 11  # latched: a position command does not resume
    assert run(c1.set_stop(query=True)).values[Register.MODE] == 0


# --- the driver ---------------------------------------------------------------------------
def test_a_limit_code_does_not_stop_the_run_and_a_fault_does():
    d = MoteusDriver(
        rig(emulate={"watchdog": False, "max_torque": 0.5})
    )  # servo.max_current_A limits at 0.5 Nm
    try:
        d.reset()
        d.enable()
        for _ in range(3):
            d.write((1.0, 0.2))  # joint 1 at the board's limit: code 99 in position mode
        assert d.counters()["limited_replies"] >= 3 and d.last_values[0][Register.FAULT] == 99
        assert d.emulator.last_torque[0, 0] == pytest.approx(0.5)
        d.emulator.fault[1] = 33  # motor driver fault: mode 1
        with pytest.raises(DriverError, match=r"joint 2 .*fault 33 \(mode 1"):
            d.write((0.0, 0.0))
    finally:
        d.close()


def test_the_boards_watchdog_expiring_is_a_driver_error():
    d = MoteusDriver(rig(emulate={}))
    try:
        d.reset()
        d.enable()
        d.write((0.1, 0.1))
        time.sleep(0.1)  # the driver's commands carry a 10 ms watchdog
        with pytest.raises(DriverError, match="watchdog expired"):
            d.write((0.1, 0.1))
    finally:
        d.close()


def test_with_several_can_devices_the_first_cycle_waits_for_discovery():
    config = rig(timeout=0.05, emulate={"watchdog": False})
    other = f"test-moteusfw-other-{next(_channels)}"
    devices = [
        PythonCanDevice(interface="virtual", channel=config.channel),
        PythonCanDevice(interface="virtual", channel=other),
    ]
    transport = moteus.Transport(
        devices
    )  # what transport: default builds on a pi3hat or with several interfaces
    d = MoteusDriver(config, transport=transport)
    try:
        d.reset()  # moteus discovers ids 1 and 2 (0.1 s each) inside this cycle: 0.05 s would cut it off
        d.enable()
        assert d.counters()["rounds"] == 2 and d.counters()["lost_replies"] == (0, 0)
    finally:
        d.disable()
        d.close()


def test_the_default_wait_is_derived_from_the_frames_and_refused_below_the_wire_time():
    real = {
        "driver": "moteus",
        "bus": {"interface": "socketcan", "channel": "can0"},
        "joints": [{"id": 1, "torque_limit": 4.0}, {"id": 2, "torque_limit": 4.0}],
    }
    exchange = MoteusDriver.exchange_time(load_rig(real))
    assert "48-byte command" in exchange.description and 400e-6 < exchange.wire < 700e-6
    default = MoteusDriver(load_rig(real), transport=object())  # a real bus, the default wait
    assert default.timeout == pytest.approx(min(exchange.wire + 0.0005, 0.0009))
    default._loop.close()
    with pytest.raises(ValueError, match=r"reply_timeout 400 us is shorter than the exchange"):
        MoteusDriver(load_rig({**real, "reply_timeout": 0.0004}), transport=object())
    with pytest.raises(ValueError, match="need CAN FD"):
        MoteusDriver(load_rig({**real, "bus": {**real["bus"], "fd": False}}), transport=object())
