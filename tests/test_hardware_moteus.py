"""The moteus driver against emulated moteus boards on python-can's virtual bus, through
moteus's own PythonCan transport (no hardware; generous waits, no timing assertion)."""

import itertools
import math
import threading

import numpy as np
import pytest

pytest.importorskip("can")
moteus = pytest.importorskip("moteus")

from driver_helpers import enabled, lockstep_trials  # noqa: E402 (tests/driver_helpers.py)
from moteus.protocol import Register, parse_registers  # noqa: E402

from dahl_gym.hardware import ArmFault, ArmServer, SafetyLimits, UdpArm  # noqa: E402
from dahl_gym.hardware import protocol as P  # noqa: E402
from dahl_gym.hardware.drivers import DriverError, load_driver  # noqa: E402
from dahl_gym.hardware.drivers.moteus_driver import MoteusDriver  # noqa: E402
from dahl_gym.hardware.drivers.moteus_emulator import encode_response  # noqa: E402
from dahl_gym.hardware.drivers.rigfile import load_rig  # noqa: E402

_channels = itertools.count()


def rig_dict(timeout=0.5, max_lost=5, **joint):
    return {
        "driver": "moteus", "bus": {"interface": "virtual", "channel": f"test-moteus-{next(_channels)}"},
        "reply_timeout": timeout, "max_lost_replies": max_lost, "emulate": {"scenario": "paper", "watchdog": False},
        "joints": [{"id": 1, "torque_limit": 15.0, **joint}, {"id": 2, "torque_limit": 4.0, **joint}],
    }  # fmt: skip


@pytest.fixture(params=["direct", "library"])
def driver(request):
    """Enabled, on each exchange path: the direct one (moteus_frames) and moteus's cycle."""
    with enabled(MoteusDriver(load_rig(rig_dict()), direct=request.param == "direct")) as d:
        assert d.exchange_path == request.param
        yield d


def test_the_command_is_pure_torque_with_zero_gains_and_a_board_watchdog():
    c = moteus.Controller(id=3)  # the command MoteusDriver.write builds, field by field
    cmd = c.make_position(position=math.nan, velocity=0.0, feedforward_torque=-2.5, kp_scale=0.0, kd_scale=0.0,
                          maximum_torque=4.0, watchdog_timeout=0.01, query=True)  # fmt: skip
    parsed = parse_registers(cmd.data)
    assert parsed.command[Register.MODE] == 10 and math.isnan(
        parsed.command[Register.COMMAND_POSITION]
    )
    assert (
        parsed.command[Register.COMMAND_KP_SCALE] == 0.0
        and parsed.command[Register.COMMAND_KD_SCALE] == 0.0
    )
    assert parsed.command[Register.COMMAND_FEEDFORWARD_TORQUE] == -2.5 and cmd.reply_required
    assert {r for r, _ in parsed.query} >= {
        Register.MODE,
        Register.POSITION,
        Register.VELOCITY,
        Register.TORQUE,
        Register.FAULT,
    }


@pytest.mark.parametrize("resolution, values", [(0, (127, -127, 0)), (3, (1e6, -1e6, 0.25))])
def test_reply_encoding_parses_back_at_the_range_limits(resolution, values):
    regs = {Register.MODE: (0, 10), Register.FAULT: (0, 42)}
    if resolution == 3:
        regs.update(
            {
                Register.POSITION: (3, values[0]),
                Register.VELOCITY: (3, values[1]),
                Register.TORQUE: (3, values[2]),
            }
        )
    else:
        regs.update(
            {
                Register.POSITION: (0, values[0] * 0.01),
                Register.VELOCITY: (0, values[1] * 0.1),
                Register.TORQUE: (0, values[2]),
            }
        )
    parsed = parse_registers(encode_response(regs)).response
    assert parsed[Register.MODE] == 10 and parsed[Register.FAULT] == 42
    scales = (1.0, 1.0, 1.0) if resolution == 3 else (0.01, 0.1, 0.5)
    for reg, v, s in zip((Register.POSITION, Register.VELOCITY, Register.TORQUE), values, scales):
        assert parsed[reg] == pytest.approx(v * s)


def test_torque_reaches_the_plant_and_the_state_comes_back(driver):
    for _ in range(30):
        applied = driver.write((2.0, -0.5))
    assert applied == (2.0, -0.5)
    np.testing.assert_allclose(driver.emulator.last_torque[0], applied)
    r = driver.read()
    assert r.q == pytest.approx(r.true_q, abs=1e-6) and r.qdot == pytest.approx(
        r.true_qdot, abs=1e-5
    )  # float32 on the wire
    assert driver.measured_torque == pytest.approx(applied, abs=1e-6)
    assert driver.write((99.0, -99.0)) == (15.0, -4.0)  # the rig's limits


def test_direction_and_gear_map_board_to_joint():
    d = MoteusDriver(load_rig(rig_dict(direction=-1, gear_ratio=3.0)))
    try:
        d.reset()
        d.enable()
        for _ in range(30):
            d.write((1.0, 0.5))
        np.testing.assert_allclose(d.emulator.last_torque[0], (1.0, 0.5))
        r = d.read()
        assert r.q == pytest.approx(r.true_q, abs=1e-5) and d.emulator._state(0)[1] * r.qdot[0] < 0
    finally:
        d.disable()
        d.close()


def test_lost_replies_hold_then_fault(driver):
    driver.timeout = 0.05
    driver.emulator.drop[1] = driver.max_lost - 1
    for _ in range(driver.max_lost):
        driver.write((0.1, 0.1))
    # moteus's cycle returns its batch whole or, past the bounded wait, not at all: a lost
    # reply of one board costs both joints that period (they hold), then the count restarts;
    # the direct exchange loses only the silent board's
    lost = driver.max_lost - 1
    expected = (0, lost) if driver.exchange_path == "direct" else (lost, lost)
    assert driver.counters()["lost_replies"] == expected
    driver.emulator.drop[1] = driver.max_lost
    with pytest.raises(DriverError, match="consecutive"):
        for _ in range(driver.max_lost):
            driver.write((0.1, 0.1))


def test_a_board_fault_is_a_driver_error(driver):
    driver.emulator.fault[0] = 33
    with pytest.raises(DriverError, match="moteus id 1.*fault 33"):
        driver.write((0.0, 0.0))


def test_load_driver_builds_it_from_a_rig_file(tmp_path):
    import yaml

    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(rig_dict()))
    d = load_driver("moteus", rig=str(path))
    try:
        assert (
            isinstance(d, MoteusDriver)
            and d.supports_lockstep
            and d.describe().startswith("moteus:virtual")
        )
    finally:
        d.close()


def test_cable_pulled_mid_episode_latches_a_driver_fault():
    driver = MoteusDriver(load_rig(rig_dict(timeout=0.05)))
    server = ArmServer(
        driver, mode="lockstep", limits=SafetyLimits(lockstep_timeout=30.0), log=lambda msg: None
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        with UdpArm(server.uri, timeout=20) as arm:
            arm.reset(periods=300)
            with pytest.raises(ArmFault) as info:
                for k in range(300):
                    if k == 50:
                        driver.emulator.unplugged = True
                    arm.apply(np.array([[0.5, 0.1]]))
            assert (
                info.value.fault == P.Fault.DISABLE_FAILED and k < 50 + driver.max_lost
            )  # (its stop went unanswered too)
            assert server.safety.state == P.State.FAULT and server.safety.output((1.0, 1.0)) == (
                0.0,
                0.0,
            )
    finally:
        server.request_stop()
        thread.join(10)


@pytest.mark.slow
def test_lockstep_paper_comparison_over_moteus_equals_the_simulation_to_float32(tmp_path):
    """moteus carries position, velocity and torque as float32: each value is off by at
    most 2**-24 relative (6e-8). The reproduce table over the driver and emulated boards
    must then agree with the simulated one to 1e-5 relative per controller (measured:
    1.4e-9 to 1.0e-6 over the four, 10 s each)."""
    for name, (over_moteus, simulated) in lockstep_trials("moteus", rig_dict(), tmp_path).items():
        assert over_moteus.l2t()[0] == pytest.approx(simulated.l2t()[0], rel=1e-5), name
