"""The MIT-protocol CAN driver against emulated motors on python-can's virtual bus.

The motors (:class:`EmulatedMitMotors`) answer in the protocol's byte format, driven by
the simulated plant; faults are injected on the motor side. No hardware, no timing
assertion (the bounded waits are generous: a loaded machine must not fail a test).
"""

import csv
import itertools
import math

import numpy as np
import pytest

can = pytest.importorskip("can")

from driver_helpers import enabled, lockstep_trials  # noqa: E402 (tests/driver_helpers.py)

from dahl_gym.hardware import ArmError, ArmFault, UdpArm  # noqa: E402
from dahl_gym.hardware import protocol as P  # noqa: E402
from dahl_gym.hardware.drivers import DriverError, load_driver  # noqa: E402
from dahl_gym.hardware.drivers.mit_can import (  # noqa: E402
    ENTER_MOTOR_MODE,
    MitCanDriver,
    float_to_uint,
    pack_command,
    pack_reply,
    quantisation,
    uint_to_float,
    uint_to_midpoint,
    unpack_command,
    unpack_reply,
)
from dahl_gym.hardware.drivers.mit_emulator import EmulatedMitMotors  # noqa: E402
from dahl_gym.hardware.drivers.rigfile import MIT_MODELS, load_rig  # noqa: E402

AK80_6 = MIT_MODELS["AK80-6"]
#: A firmware configured for the paper's arm (|qdot| < 10 rad/s, torque limits 15 / 4 Nm).
PAPER_MODELS = (
    {"p_max": 12.5, "v_max": 10.0, "t_max": 15.0},
    {"p_max": 12.5, "v_max": 10.0, "t_max": 4.0},
)
_channels = itertools.count()


def rig_dict(channel=None, emulate=True, timeout=0.2, max_lost=5, **joint):
    rig = {
        "bus": {"interface": "virtual", "channel": channel or f"test-mit-{next(_channels)}"},
        "reply_timeout": timeout,
        "max_lost_replies": max_lost,
        "joints": [
            {"id": 1, "model": dict(PAPER_MODELS[0]), **joint},
            {"id": 2, "model": dict(PAPER_MODELS[1]), **joint},
        ],
    }
    if emulate:
        rig["emulate"] = {"scenario": "paper"}
    return rig


@pytest.fixture
def driver():
    with enabled(MitCanDriver(load_rig(rig_dict()))) as d:
        yield d


def bits(*fields):
    """Concatenate (value, width) bit fields, most significant first (the reference's BitArray)."""
    word, width = 0, 0
    for value, w in fields:
        assert 0 <= value < 1 << w
        word, width = (word << w) | value, width + w
    return word.to_bytes(width // 8, "big")


# --- the byte format ------------------------------------------------------------------
@pytest.mark.parametrize(
    "x, expected", [(-12.0, 0), (12.0, 4095), (-1e9, 0), (1e9, 4095), (0.0, 2048)]
)
def test_twelve_bit_field_at_its_limits(x, expected):
    assert float_to_uint(x, 12.0, 12) == expected


@pytest.mark.parametrize("position, velocity, kp, kd, torque", [
    (-12.5, -76.0, 0.0, 0.0, -12.0), (12.5, 76.0, 500.0, 5.0, 12.0), (0.0, 0.0, 0.0, 0.0, 0.0), (1.0, -3.0, 20.0, 0.5, 2.5),
])  # fmt: skip
def test_command_bytes_match_the_reference_bit_layout(position, velocity, kp, kd, torque):
    data = pack_command(AK80_6, position, velocity, kp, kd, torque)
    p, v = float_to_uint(position, 12.5, 16), float_to_uint(velocity, 76.0, 12)
    k1, k2 = float_to_uint(kp - 250, 250, 12), float_to_uint(kd - 2.5, 2.5, 12)
    t = float_to_uint(torque, 12.0, 12)
    assert data == bits((p, 16), (v, 12), (k1, 12), (k2, 12), (t, 12))
    decoded = unpack_command(AK80_6, data)
    steps = (25 / 65535, 152 / 4095, 500 / 4095, 5 / 4095, 24 / 4095)
    for got, want, step in zip(decoded, (position, velocity, kp, kd, torque), steps):
        assert abs(got - want) <= step / 2 + 1e-12


def test_command_at_the_range_ends_is_all_zeros_or_all_ones_and_clips_beyond():
    low = pack_command(AK80_6, -12.5, -76, 0, 0, -12)
    high = pack_command(AK80_6, 12.5, 76, 500, 5, 12)
    assert low == bytes(8) and high == b"\xff" * 8
    assert pack_command(AK80_6, -99, -999, -1, -1, -99) == low
    assert pack_command(AK80_6, 99, 999, 9999, 99, 99) == high


@pytest.mark.parametrize(
    "position, velocity, current", [(-12.5, -76.0, -12.0), (12.5, 76.0, 12.0), (0.3, -0.2, 0.01)]
)
@pytest.mark.parametrize("temperature", [None, 41])
def test_reply_round_trip_is_within_one_step_and_the_midpoint_within_half(
    position, velocity, current, temperature
):
    data = pack_reply(AK80_6, 7, position, velocity, current, temperature, error=0)
    assert len(data) == (6 if temperature is None else 8) and data[0] == 7
    motor_id, p, v, i, error = unpack_reply(AK80_6, data)
    assert (motor_id, error) == (7, 0)
    for got, want, x_max, nbits in (
        (p, position, 12.5, 16),
        (v, velocity, 76.0, 12),
        (i, current, 12.0, 12),
    ):
        step = 2 * x_max / ((1 << nbits) - 1)
        assert want - step - 1e-12 <= got <= want + 1e-12  # the firmware truncates
    raw_v = (data[3] << 4) | (data[4] >> 4)
    if 0 < raw_v < 4095:
        assert abs(uint_to_midpoint(raw_v, 76.0, 12) - velocity) <= 76.0 / 4095 + 1e-12
    assert uint_to_float(0, 76.0, 12) == -76.0 and uint_to_float(4095, 76.0, 12) == 76.0


def test_rig_file_is_validated_with_a_message(tmp_path):
    bad = rig_dict()
    bad["joints"][1]["id"] = 1
    with pytest.raises(ValueError, match="different motor ids"):
        load_rig(bad)
    with pytest.raises(ValueError, match="unknown motor model"):
        load_rig(
            {
                **rig_dict(emulate=False),
                "joints": [{"id": 1, "model": "AK99"}, {"id": 2, "model": "AK80-6"}],
            }
        )
    with pytest.raises(ValueError, match="exceeds"):
        load_rig(
            {
                **rig_dict(emulate=False),
                "joints": [
                    {"id": 1, "model": "AK80-6", "torque_limit": 13},
                    {"id": 2, "model": "AK80-6"},
                ],
            }
        )
    path = tmp_path / "rig.yaml"
    path.write_text(
        "driver: mit-can\nbus: {interface: socketcan, channel: can9}\njoints:\n  - {id: 1, model: AK80-6}\n  - {id: 2, model: AK80-9, direction: -1}\n"
    )
    rig = load_rig(path)
    assert (
        rig.joints[1].model.name == "AK80-9"
        and rig.joints[1].direction == -1
        and rig.torque_limit == (12.0, 18.0)
    )
    with pytest.raises(ValueError, match="needs --rig"):
        load_driver("mit-can")
    from pathlib import Path

    example = load_rig(
        Path(__file__).parents[1] / "docs" / "rig.example.yaml"
    )  # the bring-up guide's file
    assert (
        example.torque_limit == (15.0, 4.0)
        and example.interface == "socketcan"
        and example.emulate is None
    )
    rehearsal = load_rig(Path(__file__).parents[1] / "docs" / "rig-emulated.yaml")
    assert rehearsal.emulate == {"scenario": "paper"} and rehearsal.interface == "virtual"


def test_the_core_and_the_driver_package_import_no_can_library():
    import subprocess
    import sys

    code = ("import sys, dahl_gym, dahl_gym.hardware, dahl_gym.hardware.drivers; "
            "bad = [m for m in ('can', 'moteus') if m in sys.modules]; assert not bad, bad")  # fmt: skip
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


# --- the driver against the emulated motors ----------------------------------------------
def test_torque_reaches_the_plant_quantised_and_the_state_comes_back(driver):
    applied = driver.write((1.0, -0.5))
    assert applied == pytest.approx((1.0, -0.5), abs=15 / 4095)
    np.testing.assert_allclose(
        driver.emulator.last_torque[0], applied, atol=1e-12
    )  # what the motors decoded
    for _ in range(50):
        driver.write((1.0, -0.5))
    r = driver.read()
    steps = quantisation(driver.joints[0])
    assert (
        abs(r.q[0] - r.true_q[0]) <= steps["position"] / 2 + 1e-12
        and abs(r.qdot[1] - r.true_qdot[1]) <= steps["velocity"] / 2 + 1e-12
    )
    assert r.qdot[0] > 0 > r.qdot[1]
    assert driver.counters()["lost_replies"] == (0, 0)


def test_direction_gear_and_zero_offset_map_motor_to_joint():
    d = MitCanDriver(load_rig(rig_dict(direction=-1, gear_ratio=2.0, zero_offset=0.25)))
    try:
        d.reset()
        assert d.read().q == pytest.approx((0.0, 0.0), abs=1e-3)  # the plant at rest at 0
        assert d.emulator.motor_state(0)[0] == pytest.approx(
            0.5
        )  # the motor reads -1 * (0 - 0.25) * 2
        d.enable()
        applied = d.write((1.0, 0.5))
        assert d.emulator.motor_torque == pytest.approx(
            [-0.5, -0.25], abs=15 / 4095
        )  # -1 * tau / 2 at the motor
        np.testing.assert_allclose(d.emulator.last_torque[0], applied, atol=1e-12)
        for _ in range(30):
            d.write((1.0, 0.5))
        r = d.read()
        assert r.q[0] == pytest.approx(r.true_q[0], abs=1e-3) and r.qdot[0] == pytest.approx(
            r.true_qdot[0], abs=0.01
        )
        assert (
            r.qdot[0] > 0 and d.emulator.motor_state(0)[1] < 0
        )  # the joint turns one way, the motor the other
    finally:
        d.disable()
        d.close()


def test_replies_out_of_order_are_matched_by_id(driver):
    driver.emulator.reverse = True
    for _ in range(20):
        driver.write((0.5, 0.1))
    assert driver.counters()["lost_replies"] == (0, 0)
    r = driver.read()
    assert r.q[0] == pytest.approx(r.true_q[0], abs=1e-3) and r.q[1] == pytest.approx(
        r.true_q[1], abs=1e-3
    )


def test_a_reply_under_a_wrong_id_is_ignored_and_the_joint_holds(driver):
    for _ in range(100):
        driver.write((3.0, 1.0))  # the arm moves: q changes by many steps per period
    before = driver.read()
    driver.emulator.wrong_id[1] = 9
    driver.write((3.0, 1.0))
    driver.emulator.wrong_id[1] = None
    r = driver.read()
    assert (
        r.q[1] == before.q[1] and r.qdot[1] == before.qdot[1] and r.q[0] != before.q[0]
    )  # joint 2 held its last measurement
    c = driver.counters()
    assert c["foreign_frames"] == 1 and c["lost_replies"] == (0, 1)


def test_lost_replies_hold_then_fault_after_max_lost(driver):
    driver.emulator.drop[0] = driver.max_lost - 1
    for _ in range(driver.max_lost - 1):
        driver.write((0.2, 0.0))  # held, not yet a fault
    driver.write((0.2, 0.0))  # the reply is back: the count restarts
    assert driver.counters()["lost_replies"] == (driver.max_lost - 1, 0)
    driver.emulator.drop[0] = driver.max_lost
    for _ in range(driver.max_lost - 1):
        driver.write((0.2, 0.0))
    with pytest.raises(DriverError, match=f"no valid reply for {driver.max_lost} consecutive"):
        driver.write((0.2, 0.0))


def test_a_late_reply_is_counted_and_never_taken_for_a_fresh_one():
    d = MitCanDriver(load_rig(rig_dict(timeout=0.02)))
    try:
        d.reset()
        d.enable()
        d.emulator.delay[1] = 0.06  # past the bounded wait
        d.write((0.3, 0.3))
        d.emulator.delay[1] = 0.0
        assert d.counters()["lost_replies"] == (0, 1)
        import time

        time.sleep(0.1)  # the late reply is queued now
        d.write((0.3, 0.3))
        c = d.counters()
        assert c["late_replies"] >= 1 and c["lost_replies"] == (0, 1)
        r = d.read()
        assert r.q[1] == pytest.approx(r.true_q[1], abs=1e-3)
    finally:
        d.disable()
        d.close()


def test_a_motor_error_flag_is_a_driver_error(driver):
    driver.emulator.error[1] = 0x05
    with pytest.raises(DriverError, match="id 2.*error code 0x05"):
        driver.write((0.0, 0.0))


def test_enable_without_an_answer_is_refused():
    d = MitCanDriver(load_rig(rig_dict(timeout=0.05)))
    try:
        d.reset()
        d.emulator.unplugged = True
        with pytest.raises(DriverError, match="enter motor mode: no reply"):
            d.enable()
    finally:
        d.close()


def test_the_emulator_advances_once_per_round_and_answers_a_motor_commanded_alone():
    rig = load_rig(rig_dict(emulate=False))
    with EmulatedMitMotors(rig) as motors, can.Bus(interface="virtual", channel=rig.channel) as bus:
        model = rig.joints[0].model

        def command(motor_id: int) -> None:  # 1 Nm feed-forward, no gains
            frame = pack_command(model, 0, 0, 0, 0, 1.0)
            bus.send(can.Message(arbitration_id=motor_id, data=frame, is_extended_id=False))

        bus.send(can.Message(arbitration_id=1, data=ENTER_MOTOR_MODE, is_extended_id=False))
        assert unpack_reply(model, bus.recv(2).data)[0] == 1
        command(1)
        command(5)
        reply = bus.recv(2)  # joint 2 holds its last command: the firmware answers joint 1 alone
        assert unpack_reply(model, reply.data)[0] == 1 and bus.recv(0.05) is None  # id 5: nobody
        assert (
            motors.periods == 1 and motors.last_torque[0, 1] == 0.0
        )  # joint 2 is not in motor mode
        command(1)
        command(2)
        ids = sorted(unpack_reply(model, bus.recv(2).data)[0] for _ in range(2))
        assert ids == [1, 2] and motors.periods == 2  # a full round: one period


# --- through the server -----------------------------------------------------------------
def read_log(path):
    with open(path) as fh:
        return list(csv.DictReader(fh))


@pytest.fixture
def served(tmp_path):
    """An in-process lockstep ArmServer over the MIT driver and emulated motors (a thread)."""
    import threading

    from dahl_gym.hardware import ArmServer, SafetyLimits

    driver = MitCanDriver(load_rig(rig_dict(timeout=0.05, max_lost=5)))
    server = ArmServer(
        driver,
        mode="lockstep",
        limits=SafetyLimits(lockstep_timeout=30.0),
        log_dir=tmp_path / "logs",
        log=lambda msg: None,
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    yield server, driver
    server.request_stop()
    thread.join(10)
    assert not thread.is_alive()


def test_cable_pulled_mid_episode_zero_torque_within_the_watchdog_and_a_latched_fault(served):
    server, driver = served
    with UdpArm(server.uri, timeout=20) as arm:
        arm.reset(periods=1000)
        with pytest.raises(ArmFault) as info:
            for k in range(1000):
                if k == 200:
                    driver.emulator.unplugged = True  # the cable is pulled
                arm.apply(np.array([[0.5, 0.1]]))
        assert (
            info.value.fault == P.Fault.DISABLE_FAILED
        )  # the driver failed, and so did its disable: the operator must know
        assert (
            server.safety.state == P.State.FAULT
        )  # latched: the next ARM is refused until cleared
        with pytest.raises(ArmError, match="refused ARM"):
            arm.reset(periods=10)
    rows = read_log(next((server.log_dir).glob("episode-*.csv")))
    # periods 200 .. 200 + max_lost - 1 lose their replies; the write of the last one raises:
    # the server latches the fault there, writes no torque again and disables the driver
    assert len(rows) == 200 + driver.max_lost - 1 < 200 + server.limits.watchdog_periods
    assert all(float(r["tau1"]) != 0.0 for r in rows)
    assert server.safety.fault == P.Fault.DISABLE_FAILED and not driver._enabled
    assert server.safety.output((1.0, 1.0)) == (0.0, 0.0)
    assert driver.counters()["lost_replies"][0] >= driver.max_lost


@pytest.mark.slow
def test_lockstep_paper_comparison_over_the_mit_driver_within_the_quantisation(tmp_path):
    """The reproduce table over CAN: each controller's L2_T within the tolerance derived
    from the 12-bit velocity field (docs/hardware.md, "Quantisation"):
    |L2_T(can) - L2_T(sim)| <= sqrt(2) * dv, dv = 2 v_max / 4095 (the reading is off by at
    most dv / 2 per joint, the velocity loop amplifies a measurement error by at most 2)."""
    lockstep = rig_dict(timeout=0.1)
    lockstep["emulate"]["wire_time"] = (
        False  # the table does not depend on it (test_hardware_mit_firmware)
    )
    tolerance = math.sqrt(2) * quantisation(load_rig(rig_dict()).joints[0])["velocity"]
    for name, (over_can, simulated) in lockstep_trials("mit-can", lockstep, tmp_path).items():
        error = abs(over_can.l2t()[0] - simulated.l2t()[0])
        assert error <= tolerance, (name, over_can.l2t(), simulated.l2t(), tolerance)


@pytest.mark.parametrize("args, message", [
    (["--driver", "mit-can"], "needs --rig"),
    (["--driver", "moteus"], "needs --rig"),
    (["--driver", "mit-can", "--rig", "no-such-rig.yaml"], "cannot read the rig file"),
    (["--driver", "emulator", "--rig", "rig.yaml"], "--rig is for the CAN drivers"),
])  # fmt: skip
def test_serve_refuses_a_can_driver_without_a_usable_rig_file(args, message):
    import subprocess
    import sys

    done = subprocess.run(
        [sys.executable, "-m", "dahl_gym.hardware", *args],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2 and message in done.stderr, done.stderr


def test_serve_refuses_a_bus_it_cannot_open(tmp_path):
    import subprocess
    import sys

    rig = tmp_path / "rig.yaml"
    rig.write_text(
        "bus: {interface: socketcan, channel: dahl-no-such-can}\njoints:\n  - {id: 1, model: AK80-6}\n  - {id: 2, model: AK80-6}\n"
    )
    done = subprocess.run([sys.executable, "-m", "dahl_gym.hardware", "--driver", "mit-can", "--rig", str(rig)],
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert done.returncode == 2 and "cannot open the CAN bus" in done.stderr, done.stderr
