"""The emulated CAN motors' own timeouts (issue 30, item 11): a silent host leaves them at zero.

MIT firmware (bgkatz/motorcontrol ``fsm.c``): in motor mode, no command frame for longer
than the CAN timeout zeroes the command; moteus (``servo.default_timeout_s``, register
0x027): a position-mode board without a command within its timeout enters mode 11 TIMEOUT,
latched until a stop.
"""

from __future__ import annotations

import itertools
import time

import pytest

can = pytest.importorskip("can")

from driver_helpers import enabled  # noqa: E402 (tests/driver_helpers.py)

from dahl_gym.hardware.drivers import DriverError  # noqa: E402
from dahl_gym.hardware.drivers.mit_can import MitCanDriver  # noqa: E402
from dahl_gym.hardware.drivers.rigfile import load_rig  # noqa: E402

_channels = itertools.count()
MODELS = (
    {"p_max": 12.5, "v_max": 10.0, "t_max": 15.0},
    {"p_max": 12.5, "v_max": 10.0, "t_max": 4.0},
)


def mit_rig(**emulate):
    return {"bus": {"interface": "virtual", "channel": f"test-can-timeout-mit-{next(_channels)}"}, "reply_timeout": 0.2,
            "max_lost_replies": 5, "emulate": {"scenario": "paper", **emulate},
            "joints": [{"id": 1, "model": dict(MODELS[0])}, {"id": 2, "model": dict(MODELS[1])}]}  # fmt: skip


def wait_for(condition, seconds=2.0):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and not condition():
        time.sleep(0.005)
    return condition()


@pytest.mark.parametrize("can_timeout", [0.02, 0.0], ids=["timeout-20ms", "no-timeout"])
def test_emulated_mit_motors_zero_their_command_after_the_can_timeout(can_timeout):
    """The firmware keeps running when the host goes silent: its next loop after the CAN
    timeout applies a zeroed command (fsm.c zero_commands); with CAN timeout 0 it holds."""
    driver = MitCanDriver(load_rig(mit_rig(can_timeout=can_timeout)))
    motors = driver.emulator
    try:
        driver.reset()
        driver.enable()
        driver.write((3.0, 1.0))
        assert motors.motor_torque[0] == pytest.approx(3.0, abs=0.02) and motors.motor_torque[
            1
        ] == pytest.approx(1.0, abs=0.01)
        time.sleep(0.1)  # the host goes silent: five times the timeout
        with motors._lock:
            motors._complete_round()  # a period of the firmware's own loop, no command in it
        if can_timeout == 0.0:  # a firmware with CAN timeout 0: the last command stays
            assert motors.motor_torque[0] == pytest.approx(3.0, abs=0.02)
            return
        assert motors.motor_torque == [0.0, 0.0] and motors.motor_mode == [True, True]
        driver.write((2.0, 0.5))  # the next command frame is applied again
        assert motors.motor_torque[0] == pytest.approx(2.0, abs=0.02)
    finally:
        driver.disable()
        driver.close()


def test_emulated_mit_can_timeout_is_validated():
    with pytest.raises(ValueError, match="can_timeout"):
        MitCanDriver(load_rig(mit_rig(can_timeout=-1.0)))


def test_emulated_moteus_boards_enter_timeout_mode_when_commands_stop():
    pytest.importorskip("moteus")
    from dahl_gym.hardware.drivers.moteus_driver import MoteusDriver
    from dahl_gym.hardware.drivers.moteus_emulator import MODE_TIMEOUT

    rig = {"driver": "moteus", "bus": {"interface": "virtual", "channel": f"test-can-timeout-moteus-{next(_channels)}"},
           "reply_timeout": 0.5, "max_lost_replies": 5, "emulate": {"scenario": "paper", "watchdog": True},
           "joints": [{"id": 1, "torque_limit": 15.0}, {"id": 2, "torque_limit": 4.0}]}  # fmt: skip
    with enabled(MoteusDriver(load_rig(rig))) as driver:
        boards = driver.emulator
        driver.write((3.0, 1.0))  # each command carries watchdog_timeout = 10 ms (register 0x027)
        assert boards.last_torque[0, 0] == pytest.approx(3.0, abs=1e-3)
        assert wait_for(lambda: boards.mode == [MODE_TIMEOUT, MODE_TIMEOUT])  # the host went silent
        assert boards.last_torque[0].tolist() == [0.0, 0.0] and boards.timeouts == [1, 1]
        with pytest.raises(DriverError, match="watchdog expired"):
            driver.write((3.0, 1.0))  # latched: a position command does not leave TIMEOUT
        assert boards.last_torque[0].tolist() == [0.0, 0.0]
        driver.disable()  # a stop clears it
        driver.enable()
        driver.write((1.0, 0.5))
        assert boards.last_torque[0, 0] == pytest.approx(1.0, abs=1e-3)
