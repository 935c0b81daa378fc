"""The real-time rehearsal's pieces (issue 33, item 8): the socket-pair python-can bus, the
emulated motors in a process of their own, and the CAN drivers' pipelined exchange.

No timing assertion: "never before it is due" and "the replies are taken by the next
read" are orderings, not durations (the durations are in benchmarks.hardware_timing).
"""

import contextlib
import dataclasses
import gc
import itertools
import os
import time

import numpy as np
import pytest

can = pytest.importorskip("can")

from dahl_gym.hardware import ArmServer  # noqa: E402
from dahl_gym.hardware.drivers import DriverError, EmulatorDriver  # noqa: E402
from dahl_gym.hardware.drivers.canpipe import pipe_bus, pipe_pair  # noqa: E402
from dahl_gym.hardware.drivers.cantime import classic_frame_time  # noqa: E402
from dahl_gym.hardware.drivers.mit_can import MitCanDriver, quantisation  # noqa: E402
from dahl_gym.hardware.drivers.rigfile import load_rig  # noqa: E402

_channels = itertools.count()
MODELS = (
    {"p_max": 12.5, "v_max": 10.0, "t_max": 15.0},
    {"p_max": 12.5, "v_max": 10.0, "t_max": 4.0},
)


def mit_rig(process: bool, timeout=0.2, **emulate):
    return load_rig({
        "bus": {"interface": "virtual", "channel": f"test-process-{next(_channels)}"},
        "reply_timeout": timeout,
        "joints": [{"id": 1, "model": dict(MODELS[0])}, {"id": 2, "model": dict(MODELS[1])}],
        "emulate": {"scenario": "paper", "process": process, **emulate},
    })  # fmt: skip


def moteus_rig(process: bool):
    return load_rig({
        "driver": "moteus",
        "bus": {"interface": "virtual", "channel": f"test-process-{next(_channels)}"},
        "reply_timeout": 0.2,
        "joints": [{"id": 1, "torque_limit": 15.0}, {"id": 2, "torque_limit": 4.0}],
        "emulate": {"scenario": "paper", "process": process, "watchdog": False},
    })  # fmt: skip


@pytest.fixture
def buses():
    a, b = pipe_pair()
    host, motor = pipe_bus(a), pipe_bus(b)
    yield host, motor
    host.shutdown()
    motor.shutdown()


# --- the pipe bus ----------------------------------------------------------------------
def test_pipe_bus_carries_every_field_and_the_senders_send_time(buses):
    host, motor = buses
    sent = [
        can.Message(arbitration_id=0x12, data=bytes(range(8)), is_extended_id=False),
        can.Message(arbitration_id=0x8001, data=bytes(range(48)), is_extended_id=True, is_fd=True,
                    bitrate_switch=True),
        can.Message(arbitration_id=0x004, data=bytes(8), is_error_frame=True, is_extended_id=False),
    ]  # fmt: skip
    for msg in sent:
        before = time.perf_counter()
        host.send(msg)
        got = motor.recv(5.0)
        assert got is not None and before <= got.timestamp <= time.perf_counter()
        assert (got.arbitration_id, bytes(got.data), got.dlc, got.is_extended_id, got.is_fd,
                got.bitrate_switch, got.is_error_frame) == (
               msg.arbitration_id, bytes(msg.data), msg.dlc, msg.is_extended_id, msg.is_fd,
               msg.bitrate_switch, msg.is_error_frame)  # fmt: skip
    assert host.recv(0.0) is None  # point to point: a bus never hears its own frames
    assert motor.recv(0.01) is None


def test_a_frame_due_later_is_never_seen_before_it_is_due(buses):
    host, motor = buses
    due = time.perf_counter() + 0.05
    motor.send(
        can.Message(arbitration_id=0, data=b"\x01" * 6, is_extended_id=False), deliver_at=due
    )
    assert host.recv(0.0) is None  # queued, but still on the emulated wire
    got = host.recv(5.0)
    assert got is not None and time.perf_counter() >= due and bytes(got.data) == b"\x01" * 6


def test_the_other_end_closing_is_an_error_not_silence(buses):
    host, motor = buses
    motor.shutdown()
    with pytest.raises(can.CanOperationError, match="closed"):
        host.recv(1.0)


def test_the_emulator_books_a_command_from_the_hosts_send_time():
    rig = mit_rig(process=False)
    from dahl_gym.hardware.drivers.mit_emulator import EmulatedMitMotors

    motors = EmulatedMitMotors(rig)
    try:
        sent = time.perf_counter() - 0.01
        motors._bus_free = 0.0
        assert motors._on_wire(8, sent) == pytest.approx(
            sent + classic_frame_time(8, rig.bitrate), abs=1e-9
        )
        motors._bus_free = 0.0
        assert motors._on_wire(8) > sent + 0.005  # without a send time: from now
    finally:
        motors.stop()


# --- the emulated motors in their own process ---------------------------------------------
def _trajectory(driver, torques):
    driver.reset(q0=(0.1, -0.2), seed=3)
    first = driver.read()
    driver.enable()
    out = []
    for t in torques:
        driver.write(t)
        out.append(driver.read())
    driver.disable()
    return first, out


def test_mit_motors_in_their_own_process_are_the_thread_emulator_period_for_period():
    torques = [(3.0 * np.cos(k / 40), 1.0) for k in range(60)]
    runs = []
    for process in (False, True):
        d = MitCanDriver(mit_rig(process))
        try:
            runs.append(_trajectory(d, torques))
            if process:
                pid = d.emulator.pid
                os.kill(pid, 0)  # alive while the driver is
        finally:
            d.close()
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)  # and gone after close (waited for, so not a zombie)
    (first_t, thread), (first_p, process) = runs
    assert first_p.true_q == pytest.approx((0.1, -0.2)) and first_p.true_q == first_t.true_q
    assert [r.true_q for r in process] == [r.true_q for r in thread]
    assert [r.q for r in process] == [r.q for r in thread]  # the same replies, bit for bit
    steps = quantisation(mit_rig(True).joints[0])
    assert process[-1].q[0] == pytest.approx(process[-1].true_q[0], abs=steps["position"])
    assert abs(process[-1].true_q[0] - 0.1) > 1e-3  # the arm moved


def test_moteus_boards_in_their_own_process_are_the_thread_emulator_period_for_period():
    from dahl_gym.hardware.drivers.moteus_driver import MoteusDriver

    torques = [(0.3, -0.1)] * 30
    runs = []
    for process in (False, True):
        d = MoteusDriver(moteus_rig(process))
        try:
            runs.append(_trajectory(d, torques))
        finally:
            d.close()
    (_, thread), (_, process) = runs
    assert [r.true_q for r in process] == [r.true_q for r in thread]
    assert [r.q for r in process] == [r.q for r in thread]


def test_the_moteus_torque_command_is_make_positions_frame_byte_for_byte():
    from dahl_gym.hardware.drivers.moteus_driver import MoteusDriver

    d = MoteusDriver(moteus_rig(process=False))
    try:
        assert all(t is not None for t in d._templates)  # the fast path is the one in use
        rng = np.random.default_rng(0)
        for t in [0.0, -0.0, 1e-7, 3.9999, -15.0, *rng.uniform(-15, 15, 200)]:
            for j in (0, 1):
                fast, built = d._torque_command(j, float(t)), d._position_command(j, float(t))
                assert fast.data == built.data and fast.destination == built.destination
                assert fast.reply_required == built.reply_required
    finally:
        d.close()


def test_the_emulator_process_freezes_its_start_up_objects_out_of_the_collector():
    """A full collection of the child's ~130 000 start-up objects stops it ~0.1 s (100
    silent periods); frozen (gc.freeze), a collection scans only what the periods made."""
    d = MitCanDriver(mit_rig(process=True))
    try:
        assert d.emulator.stats()["frozen_objects"] > 50_000
    finally:
        d.close()


def test_emulate_process_must_be_a_boolean():
    with pytest.raises(ValueError, match="process must be true or false"):
        MitCanDriver(mit_rig("yes"))


def moteus_rig_with(**emulate):
    rig = moteus_rig(process=True)
    return dataclasses.replace(rig, emulate={**rig.emulate, **emulate})


@pytest.mark.parametrize("kind", ["mit-can", "moteus"])
def test_the_emulator_process_runs_where_the_rig_file_places_it(kind):
    """``process_cpus`` pins the child and ``process_priority`` sets its policy (the default:
    what the server has, inherited), through either driver's rig file."""
    from dahl_gym.hardware.drivers.moteus_driver import MoteusDriver

    ours = sorted(os.sched_getaffinity(0))
    if len(ours) < 2:
        pytest.skip("needs two CPUs to tell a pinned child from an inheriting one")

    def driver(**emulate):
        if kind == "mit-can":
            return MitCanDriver(mit_rig(process=True, **emulate))
        pytest.importorskip("moteus")
        return MoteusDriver(moteus_rig_with(**emulate))

    d = driver()
    try:
        inherited = d.emulator.stats()
        assert inherited["cpus"] == tuple(ours)
        assert inherited["policy"] == os.sched_getscheduler(0)
    finally:
        d.close()
    d = driver(process_cpus=[ours[-1]], process_priority=0)
    try:
        placed = d.emulator.stats()
        assert placed["cpus"] == (ours[-1],) and placed["policy"] == os.SCHED_OTHER
    finally:
        d.close()
    try:
        d = driver(process_priority=1)
    except ValueError as exc:  # no SCHED_FIFO privilege here: the refusal names it
        assert "cannot place the emulator process" in str(exc)
        pytest.skip(f"SCHED_FIFO not permitted: {exc}")
    try:
        placed = d.emulator.stats()
        assert placed["policy"] == os.SCHED_FIFO and placed["priority"] == 1
    finally:
        d.close()


@pytest.mark.parametrize(
    "emulate, message",
    [
        ({"process_priority": 100}, "process_priority must be 0"),
        ({"process_priority": "high"}, "process_priority must be 0"),
        ({"process_priority": True}, "process_priority must be 0"),
        ({"process_cpus": []}, "process_cpus must be a list"),
        ({"process_cpus": [-1]}, "process_cpus must be a list"),
        ({"process_cpus": ["1"]}, "process_cpus must be a list"),
        ({"process": False, "process_cpus": [0]}, "need process: true"),
    ],
)
def test_a_bad_emulator_process_placement_is_refused_before_a_process_starts(
    emulate, message, monkeypatch
):
    from dahl_gym.hardware.drivers import emulator_process

    def no_process(*args, **kwargs):
        raise AssertionError("a process was started for a rig file that is refused")

    monkeypatch.setattr(emulator_process.subprocess, "Popen", no_process)
    rig = mit_rig(**{"process": True, **emulate})
    with pytest.raises(ValueError, match=message):
        emulator_process.placement(rig)
    with pytest.raises(ValueError, match=message):
        emulator_process.EmulatorProcess("mit-can", rig)


# --- the pipelined exchange ---------------------------------------------------------------
@contextlib.contextmanager
def pipelined(driver):
    """``driver`` reset, enabled and pipelined; closed at the end."""
    try:
        driver.reset()
        driver.enable()
        driver.pipeline(True)
        yield driver
    finally:
        driver.close()


def write_and_wait_for_the_period(d, torque) -> None:
    """Write ``torque`` and wait (5 s at most) until the emulated motors have run its period,
    asserting that they did (the write sent the commands, no read was needed)."""
    periods = d.emulator.periods
    d.write(torque)
    time.sleep(0.01)  # the rest of the period
    deadline = time.monotonic() + 5
    while d.emulator.periods == periods and time.monotonic() < deadline:
        time.sleep(0.001)
    assert d.emulator.periods == periods + 1


def test_a_pipelined_write_sends_and_the_next_read_takes_the_replies():
    with pipelined(MitCanDriver(mit_rig(process=False))) as d:
        rounds = d.rounds
        write_and_wait_for_the_period(d, (1.0, 0.5))  # the commands reached the motors
        assert d.rounds == rounds  # ... and their replies are not taken yet
        r = d.read()
        assert d.rounds == rounds + 1 and d.counters()["lost_replies"] == (0, 0)
        assert r.q[0] == pytest.approx(r.true_q[0], abs=1e-3)
        d.emulator.drop[0] = d.max_lost
        with pytest.raises(DriverError, match=f"no valid reply for {d.max_lost} consecutive"):
            for _ in range(d.max_lost + 1):  # the fifth lost round is counted by the next write
                d.write((0.0, 0.0))
                d.read()
        assert d.stale_reads >= 1  # each read without the reply held the last measurement


def test_a_pipelined_moteus_write_sends_before_the_read():
    from dahl_gym.hardware.drivers.moteus_driver import MoteusDriver

    with pipelined(MoteusDriver(moteus_rig(process=False))) as d:
        write_and_wait_for_the_period(d, (0.5, 0.1))  # sent by write, the loop not run since
        rounds = d.rounds
        r = d.read()
        assert d.rounds == rounds + 1 and d.counters()["lost_replies"] == (0, 0)
        assert r.q[0] == pytest.approx(r.true_q[0], abs=1e-5)
        d.disable()


def test_the_real_time_server_pipelines_its_driver_and_lockstep_does_not():
    calls = []

    class Recording(EmulatorDriver):
        def pipeline(self, on=True):
            calls.append(on)

    ArmServer(Recording(), mode="lockstep").sock.close()
    assert calls == []
    ArmServer(Recording(), mode="realtime").sock.close()
    assert calls == [True]


def test_a_pipelined_read_does_not_wait_for_a_late_reply_and_the_next_write_takes_it():
    with pipelined(MitCanDriver(mit_rig(process=False))) as d:
        d.write((0.5, 0.0))
        time.sleep(0.01)  # the rest of the period: the replies are there at the read
        d.read()
        assert d.stale_reads == 0
        d.emulator.delay[1] = 0.02  # joint 2's reply comes 20 ms late
        d.write((0.5, 0.0))
        time.sleep(0.01)
        before = d.read()  # does not wait 20 ms: joint 2 holds its last measurement
        assert d.stale_reads == 1
        d.emulator.delay[1] = 0.0
        time.sleep(0.05)  # the late reply is queued now
        d.write((0.5, 0.0))  # takes it: the open round closes without a loss
        assert d.counters()["lost_replies"] == (0, 0) and d.counters()["late_replies"] == 0
        time.sleep(0.01)
        r = d.read()
        assert d.stale_reads == 1 and r.q[1] == pytest.approx(r.true_q[1], abs=1e-3)
        assert before.q[0] == pytest.approx(before.true_q[0], abs=1e-3)  # joint 1 was fresh


# --- a lost frame outside the loop is not a silent motor -------------------------------
def test_disable_and_enable_resend_to_a_motor_whose_reply_was_lost():
    d = MitCanDriver(mit_rig(process=False, timeout=0.05))
    try:
        d.reset()
        d.emulator.drop[1] = 1
        d.enable()  # the zero command's reply lost once: sent again, answered
        d.emulator.drop[0] = 1
        d.disable()  # the same for the exit-motor-mode frame
        assert not any(d.emulator.motor_mode)
        d.emulator.unplugged = True
        with pytest.raises(DriverError, match="no reply from motor id 1, 2"):
            d.disable()  # a motor that stays silent is still reported
    finally:
        d.emulator.unplugged = False
        d.close()


@pytest.mark.parametrize("name", ["rig-emulated-mit.yaml", "rig-emulated-moteus.yaml"])
def test_the_benchmarks_real_time_rig_files_emulate_in_a_process_at_the_derived_timeout(name):
    from pathlib import Path

    rig = load_rig(Path(__file__).parents[1] / "benchmarks" / "data" / name)
    assert rig.emulate["process"] is True and rig.reply_timeout is None


# --- a stall of the emulated motors' process ------------------------------------------------
STALL = 0.1  # s the child is stopped (SIGSTOP): its commands queue on the pipe bus meanwhile
BOARD_WATCHDOG = 0.05  # s: shorter than the stall, longer than this test's own scheduling gaps


def stall_rig(kind: str):
    spec = {
        "driver": kind,
        "bus": {"interface": "virtual", "channel": f"test-process-{next(_channels)}"},
        "max_lost_replies": 1000,  # count the losses, do not trip
        "emulate": {"scenario": "paper", "process": True},
    }
    if kind == "mit-can":
        spec["joints"] = [{"id": 1, "model": dict(MODELS[0])}, {"id": 2, "model": dict(MODELS[1])}]
    else:
        spec["joints"] = [{"id": 1, "torque_limit": 15.0}, {"id": 2, "torque_limit": 4.0}]
    return load_rig(spec)


def paced_rounds(d, count: int | None = None, until: float | None = None) -> int:
    """Pipelined rounds as the real-time server runs them (write, then the next period's
    read) every 1 ms, re-anchored as the server's clock is after this process was late by
    more than a period (no burst of rounds to catch up); ``count`` of them or until
    ``time.perf_counter() >= until``."""
    done, next_tick = 0, time.perf_counter()
    while (count is None or done < count) and (until is None or time.perf_counter() < until):
        d.write((0.2, 0.05))
        next_tick += 0.001
        now = time.perf_counter()
        if now - next_tick > 0.001:
            next_tick = now
        time.sleep(max(0.0, next_tick - now))
        d.read()
        done += 1
    return done


@pytest.mark.parametrize("kind", ["mit-can", "moteus"])
def test_a_stall_of_the_emulated_motors_costs_its_own_periods_and_the_rig_recovers(
    kind, monkeypatch
):
    """The shared machine stops a process for tens of ms now and then. The emulated motors'
    process stopped for STALL s while the host goes on sending (its commands queue on the
    pipe bus; on a real bus the motors had them in time): the rounds during the stall lose
    their replies, and within a few rounds after it every round is answered again.

    * The queued commands' periods are run but only each motor's newest is answered
      (``EmulatedPlant._serve``): answering the whole backlog sent the host two late
      replies per stalled round, and the first of them after each write was taken for the
      answer to the newest command, a measurement as old as the backlog.
    * moteus: the boards' watchdog (mode 11, latched until a stop, a DriverError for the
      driver) is judged by when each command was sent, so a stall of the emulator, which
      real boards do not have, does not trip it (it did: the first frame after the stall
      found the watchdog expired).

    Counts only, no timing as a pass condition. On the shared 2-core machine, the 300
    rounds after a 100-round stall: late replies 198-228 when every queued command is
    answered, 1-36 with the fix; lost replies 0-34 either way (the emulator catching up).
    """
    if kind == "moteus":
        pytest.importorskip("moteus")
        from dahl_gym.hardware.drivers import moteus_driver

        monkeypatch.setattr(moteus_driver, "WATCHDOG_TIMEOUT", BOARD_WATCHDOG)
        driver = moteus_driver.MoteusDriver(stall_rig(kind))
    else:
        driver = MitCanDriver(stall_rig(kind))
    gc.collect()  # a full collection of pytest's objects would stop the host, as the server's
    gc.disable()  # gc.freeze before arming keeps it from doing
    try:
        with pipelined(driver) as d:
            stalled, lost, lost_after, late_after = stall_and_count(d)
    finally:
        gc.enable()
    # not one late reply per queued command, and not as many periods again to catch up
    assert late_after <= stalled, (stalled, lost, lost_after, late_after)
    assert max(lost_after) <= stalled // 2, (stalled, lost, lost_after, late_after)


def stall_and_count(d) -> tuple[int, list[int], list[int], int]:
    """100 rounds, then the emulator process stopped (SIGSTOP) for STALL s of rounds, then
    300 rounds: (the stalled rounds, their lost replies per joint, the lost replies per
    joint and the late replies of the 300 after)."""
    import signal

    paced_rounds(d, count=100)
    before = d.counters()
    os.kill(d.emulator.pid, signal.SIGSTOP)
    try:
        stalled = paced_rounds(d, until=time.perf_counter() + STALL)
    finally:
        os.kill(d.emulator.pid, signal.SIGCONT)
    during = d.counters()
    lost = [during["lost_replies"][j] - before["lost_replies"][j] for j in (0, 1)]
    assert stalled > 10 and min(lost) >= stalled // 2  # the stall was silent for the driver
    paced_rounds(d, count=300)  # no DriverError (moteus: no mode 11)
    after = d.counters()
    lost_after = [after["lost_replies"][j] - during["lost_replies"][j] for j in (0, 1)]
    d.pipeline(False)
    d.disable()
    return stalled, lost, lost_after, after["late_replies"] - during["late_replies"]
