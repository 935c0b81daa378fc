"""Fault injection and attacks on the arm side (issue 14), with a driver that records every call.

The attacker is a raw UDP client written from docs/protocol.md (dahl_gym.hardware.faults),
on loopback. Fast cases run by default; the floods and the memory soak are marked slow.
Pass conditions are counts and states (what reached the driver, what was latched, what was
answered), never timings, except the floods' "misses within 2x" target with a margin.
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from dahl_gym.defaults import ENCODER_COUNTS, TORQUE_LIMIT, VELOCITY_LIMIT
from dahl_gym.hardware import drivers
from dahl_gym.hardware import protocol as P
from dahl_gym.hardware.faults import RawClient, garbage
from dahl_gym.hardware.launch import ServerProcess
from dahl_gym.hardware.recording import RecordingDriver, read_record
from dahl_gym.hardware.safety import ZERO, SafetyLimits, SafetySupervisor
from dahl_gym.hardware.server import FOREIGN_REPLY_BURST, REPLY_BURST, ArmServer
from dahl_gym.hardware.timing import TimingStats

KEY = bytes(range(1, 33))
RECORDING = "dahl_gym.hardware.recording:RecordingDriver"


class InProcessServer:
    """An ArmServer with a RecordingDriver on a thread of this process (lockstep by default)."""

    def __init__(self, mode="lockstep", inject=None, **kwargs) -> None:
        self.driver = RecordingDriver(record="", inject=inject or {})
        self.log: list[str] = []
        kwargs.setdefault("limits", SafetyLimits(lockstep_timeout=30.0, watchdog_periods=1000))
        self.server = ArmServer(self.driver, mode=mode, log=self.log.append, **kwargs)
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self) -> InProcessServer:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.server.request_stop()
        self.thread.join(10)
        assert not self.thread.is_alive()

    @property
    def address(self):
        return self.server.address

    def writes(self, enabled_only=True):
        return [
            c.args
            for c in self.driver.calls
            if c.name == "write" and (c.enabled or not enabled_only)
        ]


def dropped(status: P.StatusBody) -> dict[str, int]:
    return {d.name.lower(): c for d, c in zip(P.Drop, status.dropped)}


def arm_and_answer(client: RawClient, n: int, torque=(0.5, 0.1)) -> P.Packet:
    """ARM (lockstep) and answer n measurements; returns the (n+1)-th, unanswered."""
    assert client.control(P.Op.ARM, flags=P.CTRL_RESET).result == P.Result.OK
    m = client.measurement()
    for _ in range(n):
        client.sock.send(
            P.encode(P.Kind.COMMAND, client.session, m.seq, P.CommandBody(torque), client.key)
        )
        m = client.measurement(m.seq)
    return m


def largest_torque(calls) -> tuple[float, float]:
    writes = [c.args for c in calls if c.name == "write" and c.enabled]
    return (
        max((abs(w[0]) for w in writes), default=0.0),
        max((abs(w[1]) for w in writes), default=0.0),
    )


def ends_safe(calls) -> bool:
    """After the last non-zero torque written, zero was written (enabled) and then the driver
    disabled, and it ends disabled."""
    last_torque = max(
        (
            i
            for i, c in enumerate(calls)
            if c.name == "write" and c.enabled and c.args != (0.0, 0.0)
        ),
        default=-1,
    )
    disables = [i for i, c in enumerate(calls) if c.name == "disable"]
    enables = [i for i, c in enumerate(calls) if c.name == "enable"]
    if not disables or (enables and disables[-1] < enables[-1]) or disables[-1] < last_torque:
        return False
    if last_torque < 0:  # no torque was ever applied
        return True
    disable = min(i for i in disables if i > last_torque)  # the first disable after the torque
    return any(
        c.name == "write" and c.enabled and c.args == (0.0, 0.0)
        for c in calls[last_torque + 1 : disable]
    )


# --- defaults -----------------------------------------------------------------------------
def test_safety_limits_and_encoders_read_the_project_defaults():
    assert (
        SafetyLimits().torque_limit == TORQUE_LIMIT
        and SafetyLimits().velocity_limit == VELOCITY_LIMIT
    )
    assert drivers.DEFAULT_COUNTS_PER_REVOLUTION == ENCODER_COUNTS


# --- 1. every catchable end of the server process ends in zero torque and disable -------------
def _serve_with_record(tmp_path, inject="", extra=()):
    record = tmp_path / "calls.txt"
    os.environ["DAHL_GYM_RECORD"], os.environ["DAHL_GYM_INJECT"] = str(record), inject
    try:
        server = ServerProcess(
            ["--driver", RECORDING, "--mode", "lockstep", "--lockstep-timeout", "30", *extra]
        ).start()
    finally:
        del os.environ["DAHL_GYM_RECORD"], os.environ["DAHL_GYM_INJECT"]
    return server, record


@pytest.mark.parametrize("signum", [signal.SIGHUP, signal.SIGQUIT, signal.SIGTERM, signal.SIGINT, signal.SIGUSR1,
                                    signal.SIGTSTP, signal.SIGTTIN, signal.SIGTTOU],  # Ctrl-Z and the job-control stops too
                         ids=lambda s: signal.Signals(s).name)  # fmt: skip
def test_stop_signal_while_armed_ends_in_zero_torque_and_disable(tmp_path, signum):
    server, record = _serve_with_record(tmp_path)
    try:
        with RawClient(server.address) as client:
            client.hello()
            m = arm_and_answer(client, 20, torque=(8.8, 2.2))
            client.sock.send(
                P.encode(P.Kind.COMMAND, client.session, m.seq, P.CommandBody((8.8, 2.2)))
            )
            client.measurement(m.seq)
            server.send_signal(signum)
            notice = client.receive(P.Kind.STATUS, reply_to=0)
    finally:
        code = server.stop()
    calls = read_record(record)
    assert code == 0, server.stderr
    assert largest_torque(calls) == (8.8, 2.2) and ends_safe(calls), calls[-5:]
    assert notice is not None and notice.body.fault == P.Fault.SHUTDOWN
    assert f"stopped by {signal.Signals(signum).name}" in server.stderr


@pytest.mark.parametrize("op", [P.Op.DISARM, P.Op.BYE])
def test_a_disarm_or_bye_while_armed_writes_zero_before_the_disable(op):
    """The client's own ends of an armed episode end as the faults do: zero torque written
    while still enabled, then the driver disabled (not a disable under the last torque)."""
    with (
        InProcessServer(limits=SafetyLimits(lockstep_timeout=30.0)) as srv,
        RawClient(srv.address) as client,
    ):
        client.hello()
        arm_and_answer(client, 5, torque=(3.0, 1.0))
        client.send_control(op)
        time.sleep(0.2)  # BYE has no answer: let the server handle it
        calls = list(srv.driver.calls)
    assert largest_torque(calls) == (3.0, 1.0) and ends_safe(calls), calls[-4:]
    assert [c.name for c in calls[-2:]] == ["write", "disable"] and calls[-2].args == (0.0, 0.0), (
        calls[-4:]
    )


@pytest.mark.parametrize("inject, survives", [
    ("write_raise=30", True),  # a driver error: a latched DRIVER fault, the server stays up
    ("write_exit=30", False),  # sys.exit from inside the driver
    ("write_interrupt=30", False),  # KeyboardInterrupt from inside the driver
])  # fmt: skip
def test_driver_raising_anything_ends_in_zero_torque_and_disable(tmp_path, inject, survives):
    server, record = _serve_with_record(tmp_path, inject)
    try:
        with RawClient(server.address, timeout=2) as client:
            client.hello()
            assert client.control(P.Op.ARM, flags=P.CTRL_RESET).result == P.Result.OK
            m = client.receive(P.Kind.MEASUREMENT)
            for _ in range(40):
                if m is None or m.kind != P.Kind.MEASUREMENT:
                    break
                client.sock.send(
                    P.encode(P.Kind.COMMAND, client.session, m.seq, P.CommandBody((3.0, 1.0)))
                )
                m = client.receive(timeout=2)
            if survives:
                status = client.control(P.Op.STATUS)
                assert status.state == P.State.FAULT and status.fault == P.Fault.DRIVER
                assert client.control(P.Op.CLEAR_FAULT).result == P.Result.OK  # clearable
        if not survives:
            server.proc.wait(20)
            assert server.returncode != 0
            assert "while armed: zero torque written, driver disabled" in server.stderr
    finally:
        server.stop()
    calls = read_record(record)
    assert ends_safe(calls), calls[-6:]
    assert max(largest_torque(calls)) <= 3.0


@pytest.mark.filterwarnings(
    "ignore::pytest.PytestUnhandledThreadExceptionWarning"
)  # the crash is the point
@pytest.mark.parametrize(
    "error",
    [TypeError("a bug in the loop"), SystemExit("sys.exit in the loop")],
    ids=["exception", "sys.exit"],
)
def test_unhandled_exception_or_exit_in_the_loop_ends_in_zero_torque_and_disable(error):
    def broken_period(*args):
        raise error

    with InProcessServer() as srv, RawClient(srv.address) as client:
        client.hello()
        m = arm_and_answer(client, 5, torque=(2.0, 1.0))
        srv.server._period = broken_period  # the next period raises
        client.sock.send(P.encode(P.Kind.COMMAND, client.session, m.seq, P.CommandBody((2.0, 1.0))))
        srv.thread.join(10)
        assert not srv.thread.is_alive() and srv.server._crash is error
        assert client.receive(P.Kind.STATUS, reply_to=0).body.fault == P.Fault.SHUTDOWN
    assert ends_safe(srv.driver.calls) and any("crashed" in line for line in srv.log)


@pytest.mark.parametrize(
    "zero_write_fails", [False, True], ids=["zero-written", "zero-write-fails"]
)
def test_armed_lockstep_stop_writes_zero_before_the_disable_and_says_so_only_if_it_did(
    zero_write_fails,
):
    """A stop while armed in lockstep writes zero, then disables; the log's "zero torque
    written" only when that write went through (a driver raising on it is logged as such)."""
    with InProcessServer() as srv, RawClient(srv.address) as client:
        client.hello()
        arm_and_answer(client, 5, torque=(2.0, 1.0))
        if zero_write_fails:
            srv.driver.inject["write_raise"] = len(srv.writes()) + 1  # the shutdown's zero write
        srv.server.request_stop()
        srv.thread.join(10)
        assert client.receive(P.Kind.STATUS, reply_to=0).body.fault == P.Fault.SHUTDOWN
    calls = srv.driver.calls
    assert ends_safe(calls), calls[-4:]
    assert [c.name for c in calls[-3:]] == ["write", "disable", "close"] and calls[-3].args == ZERO
    said = [line for line in srv.log if "while armed" in line]
    assert len(said) == 1, srv.log
    assert ("zero torque written" in said[0]) != zero_write_fails, said
    assert ("zero-torque write FAILED" in said[0]) == zero_write_fails, said


def test_lockstep_watchdog_expires_at_its_configured_timeout():
    """No command for lockstep_timeout: the watchdog latches WATCHDOG, not before the
    timeout (from the last command sent) and well before 10x it (generous: a loaded host)."""
    timeout = 0.5
    with InProcessServer(limits=SafetyLimits(lockstep_timeout=timeout, watchdog_periods=1000)) as srv, \
            RawClient(srv.address) as client:  # fmt: skip
        client.hello()
        m = arm_and_answer(client, 5, torque=(1.0, 0.5))
        client.sock.send(P.encode(P.Kind.COMMAND, client.session, m.seq, P.CommandBody((1.0, 0.5))))
        sent = time.monotonic()
        notice = client.receive(P.Kind.STATUS, reply_to=0, timeout=20 * timeout)
        waited = time.monotonic() - sent
        assert notice is not None and notice.body.fault == P.Fault.WATCHDOG, notice
        assert timeout <= waited < 5 * timeout, waited
    assert ends_safe(srv.driver.calls)


# --- 2. a bad ARM is refused before the driver, and nothing stays latched -------------------
@pytest.mark.parametrize("fields", [
    {"flags": P.CTRL_RESET | P.CTRL_Q0, "q0": (1e308, 1e308)},
    {"flags": P.CTRL_RESET | P.CTRL_Q0, "q0": (0.0, 4.0)},  # outside [-pi, pi]
    {"flags": P.CTRL_Q0, "q0": (0.1, 0.1)},  # q0 without the reset flag
    {"flags": P.CTRL_RESET | P.CTRL_SEED, "seed": -1},  # dropped by decode (bad_value): no answer
    {"flags": P.CTRL_RESET | P.CTRL_PERIODS, "periods": 0},  # dropped by decode
], ids=["q0-1e308", "q0-outside-range", "q0-without-reset", "negative-seed", "zero-periods"])  # fmt: skip
def test_bad_arm_is_refused_without_latching(fields):
    with (
        InProcessServer() as srv,
        RawClient(srv.address, timeout=2) as client,
    ):  # 1 s was too short on a loaded machine
        client.hello()
        reply = client.control(P.Op.ARM, **fields)
        assert reply is None or reply.result == P.Result.REFUSED
        status = client.control(P.Op.STATUS)
        assert status.state == P.State.DISARMED and status.fault == P.Fault.NONE
        assert not [
            c for c in srv.driver.calls if c.name in ("reset", "enable")
        ]  # it never reached the driver
        result = client.episode(50)  # the next ARM works, no restart needed
        assert result["result"] == P.Result.OK and result["periods"] == 50 and result["fault"] == 0


def test_a_failed_read_after_a_reset_refuses_the_arm_and_leaves_nothing_latched():
    with InProcessServer(inject={"read_raise": 1}) as srv, RawClient(srv.address) as client:
        client.hello()
        assert client.control(P.Op.ARM, flags=P.CTRL_RESET).result == P.Result.REFUSED
        assert client.control(P.Op.STATUS).fault == P.Fault.NONE
        assert client.episode(20)["periods"] == 20


def test_a_driver_fault_from_a_broken_driver_state_is_clearable():
    with InProcessServer(mode="realtime") as srv, RawClient(srv.address) as client:
        client.hello()
        srv.driver._true_q[0, 0] = (
            math.nan
        )  # the emulator's plant goes bad: every read fails from now on
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and client.control(P.Op.STATUS).fault != P.Fault.DRIVER:
            time.sleep(0.05)  # the disarmed real-time loop reads every period: read 200 fails
        assert client.control(P.Op.STATUS).fault == P.Fault.DRIVER
        assert (
            client.control(P.Op.CLEAR_FAULT).result == P.Result.OK
        )  # the driver is restarted, then read
        assert client.control(P.Op.STATUS).state == P.State.DISARMED
        assert client.control(P.Op.ARM, flags=P.CTRL_RESET).result == P.Result.OK
        assert client.control(P.Op.DISARM).result == P.Result.OK


# --- 3. bursts: cheap, rate-limited answers; the episode goes on -----------------------------
def test_hello_burst_from_another_port_gets_few_cheap_busy_replies():
    with (
        InProcessServer() as srv,
        RawClient(srv.address) as client,
        RawClient(srv.address, timeout=0.5) as attacker,
    ):
        client.hello()
        m = arm_and_answer(client, 10)
        for _ in range(64):
            attacker.sock.send(garbage("hello"))
        time.sleep(0.05)
        for _ in range(
            10
        ):  # the shared socket is read once per period, FOREIGN_BATCH (8) datagrams at most
            client.sock.send(
                P.encode(P.Kind.COMMAND, client.session, m.seq, P.CommandBody((0.5, 0.1)))
            )
            m = client.measurement(m.seq)
            assert m is not None  # the episode goes on
        replies = []
        while (reply := attacker.receive(P.Kind.STATUS, timeout=0.5)) is not None:
            replies.append(reply.body)
        status = client.control(P.Op.STATUS)
    assert 1 <= len(replies) <= FOREIGN_REPLY_BURST + 2
    assert all(
        r.result == P.Result.BUSY
        and r.periods == 0
        and r.jitter_ns == (-1, -1, -1)
        and not any(r.dropped)
        for r in replies
    )
    assert status.state == P.State.ARMED and dropped(status)["foreign"] == 64 - len(replies)


def test_status_burst_from_the_session_is_rate_limited_and_computes_statistics_once(monkeypatch):
    calls = []
    original = TimingStats.percentile_ns
    monkeypatch.setattr(
        TimingStats, "percentile_ns", lambda self, p: calls.append(p) or original(self, p)
    )
    # Replies wait up to 2 s (a loaded machine: two training runs beside CI took > 0.5 s once).
    with InProcessServer(mode="realtime") as srv, RawClient(srv.address, timeout=2.0) as client:
        client.hello()
        assert client.control(P.Op.ARM, flags=P.CTRL_RESET).result == P.Result.OK
        time.sleep(0.05)
        for _ in range(64):
            client.send_control(P.Op.STATUS)
        replies = 0
        while (reply := client.receive(P.Kind.STATUS, timeout=0.3)) is not None:
            replies += reply.body.reply_to != 0
        assert client.control(P.Op.DISARM).result == P.Result.OK
    assert 1 <= replies <= REPLY_BURST + 4  # (the bucket refills at 100/s)
    assert len(calls) <= 2 * (replies + 3)  # cached: p50 and p99 once per period at most


def test_timing_statistics_are_cached_until_the_next_period():
    stats = TimingStats(1e-3)
    for k in range(100):
        stats.add_period(1_000_000 + 1000 * (k % 7))
    first = stats.jitter_ns()
    stats.histogram[:] = 0  # a cached answer does not look at the histogram again
    assert stats.jitter_ns() == first
    stats.add_period(1_000_000)
    assert stats.jitter_ns() != first


# --- 4. the session's socket: foreign traffic never reaches the decoder while armed -----------
def test_foreign_traffic_while_armed_is_counted_as_foreign_and_never_decoded(monkeypatch):
    decoded = []
    original = P.decode
    server_thread = []

    def counting_decode(data, key=None):
        if (
            threading.current_thread() in server_thread
        ):  # the server's decodes, not this test client's
            decoded.append(len(data))
        return original(data, key)

    monkeypatch.setattr(P, "decode", counting_decode)
    with InProcessServer() as srv, RawClient(srv.address) as client:
        server_thread.append(srv.thread)
        client.hello()
        m = arm_and_answer(client, 5)
        attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for kind in ("garbage", "command"):
            for _ in range(100):
                attacker.sendto(garbage(kind, client.session), srv.address)
        attacker.close()
        time.sleep(0.1)
        decoded.clear()
        for _ in range(30):  # each period drains a bounded batch (8) of the shared socket
            client.sock.send(
                P.encode(P.Kind.COMMAND, client.session, m.seq, P.CommandBody((0.5, 0.1)))
            )
            m = client.measurement(m.seq)
        time.sleep(0.05)
        status = client.control(P.Op.STATUS)
    assert status.periods == 35 and status.state == P.State.ARMED
    assert (
        dropped(status)["foreign"] >= 200 - REPLY_BURST - 2
    )  # all counted (a few were looked at for a HELLO)
    # decoded: the session's 10 commands and its STATUS, and the few control-sized foreign
    # datagrams let through to look for a HELLO (the rate limit); the 100 commands never
    assert (
        decoded.count(48) == 30
        and decoded.count(64) <= 1 + REPLY_BURST + 2
        and len(decoded) == decoded.count(48) + decoded.count(64)
    )


# --- 5. a replayed signed HELLO is dropped and counted ---------------------------------------
def test_replayed_signed_hello_neither_answers_nor_takes_over():
    with (
        InProcessServer(key=KEY) as srv,
        RawClient(srv.address, key=KEY) as client,
        RawClient(srv.address, key=KEY, timeout=0.3) as attacker,
    ):
        assert client.hello().result == P.Result.OK
        sniffed = client.hello_packet
        m = arm_and_answer(client, 5)
        for _ in range(64):  # while armed
            attacker.sock.send(sniffed)
        client.sock.send(
            P.encode(P.Kind.COMMAND, client.session, m.seq, P.CommandBody((0.5, 0.1)), KEY)
        )
        assert client.measurement(m.seq) is not None
        assert client.control(P.Op.DISARM).result == P.Result.OK
        attacker.sock.send(sniffed)  # while idle: the session stays the client's
        assert attacker.receive(P.Kind.STATUS) is None
        stale = P.encode(
            P.Kind.CONTROL,
            0,
            12345,
            P.ControlBody(P.Op.HELLO),
            KEY,
            timestamp_ns=time.time_ns() - int(120e9),
        )
        attacker.sock.send(stale)  # signed, a new nonce, but two minutes old
        assert attacker.receive(P.Kind.STATUS) is None
        status = client.control(P.Op.STATUS)
        assert status is not None and srv.server.peer == client.sock.getsockname()
    counts = srv.server.total_drops.counts
    assert (
        counts[P.Drop.REPLAYED] >= 3
    )  # the decoded ones (rate limit while armed), the idle one, the stale one
    assert counts[P.Drop.REPLAYED] + counts[P.Drop.FOREIGN] == 66  # every one counted


def test_hello_guard_takes_each_fresh_nonce_once_within_the_window():
    now = [10**18]
    guard = P.HelloGuard(window=60.0, capacity=3, clock=lambda: now[0])
    assert guard.check(1, now[0]) and not guard.check(1, now[0])  # replay
    assert not guard.check(2, now[0] - int(61e9)) and not guard.check(
        3, now[0] + int(61e9)
    )  # outside the window
    assert (
        guard.check(4, now[0]) and guard.check(5, now[0]) and not guard.check(6, now[0])
    )  # full: refuse, never forget
    now[0] += int(120e9)
    assert guard.check(6, now[0])  # the old ones left the window


# --- 6. memory: rows are streamed, none kept without a log directory -------------------------
def test_no_rows_kept_without_log_dir_and_streamed_with_one(tmp_path):
    for log_dir in (None, tmp_path):
        with InProcessServer(log_dir=log_dir) as srv, RawClient(srv.address) as client:
            client.hello()
            assert client.episode(300)["periods"] == 300
            episode = srv.server._last_episode
        assert episode.rows == (0 if log_dir is None else 300) and not hasattr(
            episode.rows, "__len__"
        )
    lines = (tmp_path / "episode-0001.csv").read_text().splitlines()
    assert (
        lines[0].startswith("t,tau1,tau2")
        and len(lines) == 301
        and not list(tmp_path.glob("*.tmp"))
    )


# --- 7. key handling ----------------------------------------------------------------------
@pytest.mark.parametrize("mode", [0o666, 0o644, 0o640, 0o604])
def test_key_file_accessible_by_group_or_others_is_refused(tmp_path, mode):
    path = tmp_path / "key"
    path.write_bytes(os.urandom(32))
    path.chmod(mode)
    with pytest.raises(ValueError, match="too open.*chmod 600"):
        P.load_key(path)
    path.chmod(0o600)
    assert len(P.load_key(path)) == 32


@pytest.mark.parametrize("content", [bytes(32), b"00" * 32], ids=["raw-zeros", "hex-zeros"])
def test_all_zero_key_is_refused(tmp_path, content):
    path = tmp_path / "key"
    path.write_bytes(content)
    path.chmod(0o600)
    with pytest.raises(ValueError, match="all zero"):
        P.load_key(path)
    with pytest.raises(ValueError, match="all zero"):
        P.require_key_for("127.0.0.1", bytes(32), "server")


def test_serve_refuses_an_open_key_file_with_a_clear_message(tmp_path):
    path = tmp_path / "key"
    path.write_bytes(os.urandom(32))
    path.chmod(0o644)
    proc = subprocess.run([sys.executable, "-m", "dahl_gym_cli", "serve", "--port", "0", "--key-file", str(path)],
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert proc.returncode != 0 and "chmod 600" in proc.stderr and "listening" not in proc.stdout


def test_a_fifo_as_the_key_file_is_refused_not_waited_on(tmp_path):
    path = tmp_path / "key.fifo"
    os.mkfifo(path, 0o600)
    result: list = []
    thread = threading.Thread(
        target=lambda: result.append(pytest.raises(ValueError, P.load_key, path)), daemon=True
    )
    thread.start()
    thread.join(5)
    assert not thread.is_alive(), "load_key blocked on the FIFO"
    assert "not a regular file" in str(result[0].value)


def test_a_second_server_on_a_port_in_use_is_refused_naming_the_port(tmp_path):
    first = ArmServer(RecordingDriver(record=""))
    port = first.address[1]
    try:
        with pytest.raises(OSError, match=f"UDP port {port} on 127.0.0.1 is in use"):
            ArmServer(RecordingDriver(record=""), port=port).sock.close()
        proc = subprocess.run([sys.executable, "-m", "dahl_gym_cli", "serve", "--port", str(port)],
                              capture_output=True, text=True, timeout=180)  # fmt: skip
    finally:
        first.sock.close()
    assert (
        proc.returncode == 2
        and f"UDP port {port} on 127.0.0.1 is in use" in proc.stderr
        and "listening" not in proc.stdout
    )


# --- 8. the supervisor's own finite check ---------------------------------------------------
@pytest.mark.parametrize(
    "bad", [(math.nan, 0.0), (0.0, math.nan), (math.inf, 0.0), (0.0, -math.inf)]
)
def test_supervisor_turns_non_finite_torque_into_zero_and_a_latched_fault(bad):
    for gate in ("torque", "output"):
        safety = SafetySupervisor()
        safety.arm()
        safety.torque((1.0, 1.0))
        torque = getattr(safety, gate)(bad)
        torque = torque[0] if gate == "torque" else torque
        assert (
            torque == ZERO and safety.state == P.State.FAULT and safety.fault == P.Fault.NONFINITE
        )
        assert safety.torque((1.0, 1.0))[0] == ZERO  # latched
        assert safety.clear_fault() == P.Result.OK


def test_output_gate_clips_and_is_zero_unless_armed():
    safety = SafetySupervisor()
    assert safety.output((5.0, 5.0)) == ZERO
    safety.arm()
    assert safety.output((100.0, -100.0)) == (TORQUE_LIMIT[0], -TORQUE_LIMIT[1])
    assert safety.output((1.5, -0.5)) == (1.5, -0.5)


def test_a_driver_reporting_non_finite_applied_torque_latches_a_fault():
    with InProcessServer(inject={"applied_nan": 3}) as srv, RawClient(srv.address) as client:
        client.hello()
        result = client.episode(20, torque=(1.0, 0.5), time_limit=10)
        assert result["fault"] == P.Fault.NONFINITE
    writes = srv.writes()
    assert writes == [(1.0, 0.5)] * 3 + [ZERO] and ends_safe(
        srv.driver.calls
    )  # 3 applied, then zero


# --- 9. sequence-number reasons and the client's report at a shutdown -----------------------
def test_stale_command_is_out_of_order_and_a_repeat_is_replayed():
    with InProcessServer() as srv, RawClient(srv.address) as client:
        client.hello()
        first = arm_and_answer(client, 0)
        command = P.encode(P.Kind.COMMAND, client.session, first.seq, P.CommandBody((0.5, 0.1)))
        client.sock.send(command)
        second = client.measurement(first.seq)
        client.sock.send(
            P.encode(P.Kind.COMMAND, client.session, second.seq, P.CommandBody((0.5, 0.1)))
        )
        client.measurement(second.seq)
        client.sock.send(
            P.encode(P.Kind.COMMAND, client.session, second.seq, P.CommandBody((0.5, 0.1)))
        )  # repeat
        client.sock.send(command)  # older than the newest taken
        time.sleep(0.05)
        counts = dropped(client.control(P.Op.STATUS))
    assert counts["replayed"] == 1 and counts["out_of_order"] == 1


def test_estop_acts_whatever_its_seq_and_one_huge_seq_cannot_lock_out_the_controls():
    with InProcessServer() as srv, RawClient(srv.address) as client:
        client.hello()
        arm_and_answer(client, 3, torque=(2.0, 1.0))
        huge = 2**64 - 1  # one control from the session's own address with the largest seq
        client.sock.send(P.encode(P.Kind.CONTROL, client.session, huge, P.ControlBody(P.Op.STATUS)))
        time.sleep(0.05)
        status = client.control(P.Op.STATUS)  # the client's own counter goes on being served
        assert status is not None and status.state == P.State.ARMED
        assert dropped(status)["out_of_order"] == 1
        client.sock.send(
            P.encode(P.Kind.CONTROL, client.session, 1, P.ControlBody(P.Op.ESTOP))
        )  # a stale seq
        reply = client.receive(P.Kind.STATUS, reply_to=1)
        assert (
            reply is not None
            and reply.body.state == P.State.FAULT
            and reply.body.fault == P.Fault.ESTOP
        )
        assert (
            client.control(P.Op.CLEAR_FAULT).result == P.Result.OK
        )  # the session's controls still work
    assert ends_safe(srv.driver.calls)
    assert any("ESTOP with seq 1" in line and "acted on" in line for line in srv.log)
    assert any(f"seq {huge}" in line and "dropped" in line for line in srv.log)


def test_an_idle_hello_flood_gives_a_bounded_log_and_a_summary():
    hellos = 2000
    with InProcessServer() as srv, RawClient(srv.address, timeout=0.2) as attacker:
        for _ in range(hellos):
            attacker.sock.send(garbage("hello"))
        # A HELLO after the flood, from a socket of its own (the attacker's unread replies may
        # fill its receive buffer): answered once the server has handled the whole flood.
        with RawClient(srv.address, timeout=0.2) as client:
            reply = client.hello(timeout=30)
        assert reply is not None and reply.result == P.Result.OK
    session_lines = [line for line in srv.log if line.startswith("session ")]
    assert len(session_lines) <= 8, len(session_lines)  # (the old server wrote one line per HELLO)
    summaries = [line for line in srv.log if "more 'session' line(s) not shown" in line]
    # The log is bounded and says how much it left out. (How many HELLOs each became a new
    # session depends on timing: once the flooder holds the session, its HELLOs reach the
    # session's own receive path. So the count is bounded, not pinned.)
    summarised = sum(int(line.split()[1]) for line in summaries)
    assert summaries and len(session_lines) + summarised <= hellos + 1 and summarised >= 100, (
        summaries
    )
    assert len(srv.log) <= 12, srv.log[:20]


def _udp_client_class():
    from dahl_gym.hardware import client as module

    return getattr(module, "UdpArm", None) or module.UdpBackend


def test_client_reports_the_shutdown_notice_before_connection_refused():
    """A fake server answers HELLO, sends the shutdown notice and closes: the client must say so."""
    fake = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    fake.bind(("127.0.0.1", 0))
    fake.settimeout(5)
    uri = f"udp://127.0.0.1:{fake.getsockname()[1]}"
    lim = SafetyLimits()

    def status(reply_to, op, state, fault, seq, session):
        body = P.StatusBody(reply_to, op, 0, state, 0, fault, 10, 1e-3, lim.torque_limit, lim.velocity_limit,
                            lim.flat_joint_range, 0, 0, 0, 0, 0, 0, (-1, -1, -1), (0,) * P.DROP_SLOTS, "emulator:paper")  # fmt: skip
        return P.encode(P.Kind.STATUS, session, seq, body)

    def serve_once():
        data, addr = fake.recvfrom(P.RECEIVE_BUFFER)
        hello = P.decode(data)
        fake.sendto(status(hello.seq, P.Op.HELLO, P.State.DISARMED, P.Fault.NONE, 1, 7), addr)
        data, addr = fake.recvfrom(P.RECEIVE_BUFFER)  # the client's next control
        fake.sendto(
            status(0, 0, P.State.FAULT, P.Fault.SHUTDOWN, 2, 7), addr
        )  # the notice, then gone
        fake.close()

    thread = threading.Thread(target=serve_once)
    thread.start()
    arm = _udp_client_class()(uri, timeout=2)
    try:
        arm._control_seq += 1  # send one control whose answer never comes
        arm._send(
            P.encode(P.Kind.CONTROL, arm.session, arm._control_seq, P.ControlBody(P.Op.STATUS))
        )
        thread.join(5)
        arm._send(
            P.encode(P.Kind.CONTROL, arm.session, arm._control_seq + 1, P.ControlBody(P.Op.STATUS))
        )  # -> ICMP
        time.sleep(0.05)
        with pytest.raises(Exception, match="shut down") as error:
            arm.status()
        assert type(error.value).__name__ == "ArmFault" and error.value.fault == P.Fault.SHUTDOWN
    finally:
        arm.sock.close()


# --- slow: floods, a real-time burst, the soak ------------------------------------------------
def _legit_episode(address, periods, result):
    with RawClient(address, timeout=5) as client:
        assert client.hello().result == P.Result.OK
        result["client"] = client  # (an attack from the session's own address uses its socket)
        result.update(client.episode(periods, time_limit=60))


def _realtime_episode_under(server, periods, attack=None):
    result: dict = {}
    thread = threading.Thread(target=_legit_episode, args=(server.address, periods, result))
    thread.start()
    if attack is not None:
        time.sleep(0.3)
        attack(result["client"])
    thread.join(90)
    assert not thread.is_alive()
    return result


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["garbage", "command", "hello"])
def test_foreign_flood_of_20k_per_second_keeps_misses_within_1_5x_of_the_same_flood_at_another_port(
    kind,
):
    """Issue 30's target: the flood at the server against its control, the same flood at
    another port of this host (a socket that never reads), in interleaved episode pairs at
    one server so both share the machine's load (benchmarks.faults prints the same rows).
    The watchdog is 1000 periods and the miss-ratio limit off: this shared 2-core machine
    pauses processes for tens of ms with or without a flood, so a flood's cost is judged
    by the misses. The margin is this machine's noise between two equal runs."""
    from benchmarks.faults import episode_under_flood

    periods, rate, pairs = 3000, 20_000, 3
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    sink.bind(("127.0.0.1", 0))
    misses = {"control": [], "server": []}
    sent = 0
    try:
        with ServerProcess(["--watchdog", "1000", "--miss-ratio-limit", "off"]) as server:
            for _ in range(pairs):
                for name, target in (("control", sink.getsockname()), ("server", server.address)):
                    result, n = episode_under_flood(server.address, target, periods, rate, kind)
                    assert result["fault"] == 0 and result["periods"] == periods, result
                    if name == "server":
                        assert (
                            result["dropped"]["foreign"] > 0
                        )  # the flood reached the server and was counted
                        sent += n
                    misses[name].append(result["deadline_misses"])
    finally:
        sink.close()
    assert sent > 0.8 * pairs * rate * (periods / 1000 - 0.8)
    control, flooded = sum(misses["control"]), sum(misses["server"])
    margin = 0.02 * pairs * periods
    assert flooded <= 1.5 * control + margin, misses


@pytest.mark.slow
@pytest.mark.parametrize("source", ["another-port-hello", "session-status"])
def test_realtime_bursts_do_not_trip_the_watchdog(source):
    """10 bursts of 64 HELLOs from another port, or of 64 STATUS controls from the session's
    own client (the issue's trips within 11-26 ms of a watchdog of 10), against a watchdog
    of 20 periods: twice the issue's, for this machine's own pauses."""
    with (
        ServerProcess(["--watchdog", "20", "--miss-ratio-limit", "off"]) as server,
        RawClient(server.address, timeout=0.3) as attacker,
    ):

        def burst(client):
            for _ in range(10):
                for _ in range(64):
                    if source == "session-status":
                        client.send_control(P.Op.STATUS)
                    else:
                        attacker.sock.send(garbage("hello"))
                time.sleep(0.05)

        result = _realtime_episode_under(server, 2000, burst)
    assert result["fault"] == 0 and result["periods"] == 2000, result


@pytest.mark.slow
def test_soak_a_million_lockstep_periods_with_flat_memory():
    periods = 1_000_000
    with (
        ServerProcess(["--mode", "lockstep", "--lockstep-timeout", "30"]) as server,
        RawClient(server.address, timeout=30) as client,
    ):
        rss = []
        stop = threading.Event()

        def sample():
            while not stop.wait(1.0):
                with open(f"/proc/{server.proc.pid}/status") as fh:
                    rss.append(
                        next(int(line.split()[1]) for line in fh if line.startswith("VmRSS"))
                    )  # kB

        sampler = threading.Thread(target=sample, daemon=True)
        client.hello()
        sampler.start()
        result = client.episode(
            periods, torque=(0.0, 0.0), time_limit=600
        )  # 95-110 s alone, 190 s inside a full CI run
        stop.set()
        sampler.join()
    assert result["periods"] == periods, result
    assert len(rss) >= 10
    growth_kb = max(rss[len(rss) // 5 :]) - rss[len(rss) // 5]
    assert growth_kb < 16 * 1024, rss  # 316 B per period would be ~250 MB over 0.8 million periods


# --- issue 30: time, not periods; rate and miss limits; bus loss ----------------------------
def test_watchdog_expires_on_elapsed_time_not_on_periods():
    sup = SafetySupervisor(SafetyLimits(watchdog_periods=10), dt=1e-3)  # 10 ms
    ms = 1_000_000
    sup.arm(0)
    sup.torque((2.0, 1.0), 1 * ms)
    for k in range(2, 5):  # the loop runs late: a period every 3 ms
        assert sup.torque(None, 3 * k * ms - 5 * ms)[1] is True  # held at 1, 4, 7 ms
    assert (
        sup.torque(None, 11 * ms)[0] == ZERO and sup.fault == P.Fault.WATCHDOG
    )  # 10 ms after the command: 4 periods


def test_a_stall_longer_than_the_watchdog_is_an_expiry_even_with_a_fresh_command():
    sup = SafetySupervisor(SafetyLimits(watchdog_periods=10), dt=1e-3)
    ms = 1_000_000
    sup.arm(0)
    sup.torque((2.0, 1.0), 1 * ms)
    assert sup.torque((2.0, 1.0), 2 * ms)[0] == (2.0, 1.0)
    assert (
        sup.torque((2.0, 1.0), 302 * ms)[0] == ZERO
    )  # 300 ms without a period (SIGSTOP), then a fresh command
    assert (
        sup.state == P.State.FAULT and sup.fault == P.Fault.WATCHDOG and "stall" in sup.fault_detail
    )


def test_a_slow_loop_trips_the_watchdog_after_its_time_not_after_its_period_count():
    """The driver's write takes 10 ms (every period overruns): after the client goes silent the
    watchdog of 50 periods = 50 ms expires within 5-6 periods, not after 50 (the old count)."""
    with (
        InProcessServer(mode="realtime", limits=SafetyLimits(watchdog_periods=50)) as srv,
        RawClient(srv.address) as client,
    ):
        write = srv.driver.write

        def slow_write(torque):
            time.sleep(10e-3)
            return write(torque)

        client.hello()
        srv.driver.write = slow_write
        assert client.control(P.Op.ARM, flags=P.CTRL_RESET).result == P.Result.OK
        m = client.measurement(timeout=5)
        for _ in range(5):
            if m is None:
                break
            client.sock.send(
                P.encode(P.Kind.COMMAND, client.session, m.seq, P.CommandBody((0.5, 0.1)))
            )
            m = client.measurement(m.seq, timeout=5)
        notice = client.receive(P.Kind.STATUS, reply_to=0, timeout=10)  # silent now
        fault = (client.notices or [notice and notice.body])[0]
    assert fault is not None and fault.fault == P.Fault.WATCHDOG
    stats = srv.server._last_episode.stats
    assert 1 <= stats.longest_miss_run <= 7, (
        stats.longest_miss_run
    )  # 50 ms of >= 10 ms periods (the old count: 50)
    assert ends_safe(srv.driver.calls)


def test_sigstop_of_the_server_is_an_expiry_on_resume_zero_first_then_latched(tmp_path):
    record = tmp_path / "calls.txt"
    os.environ["DAHL_GYM_RECORD"], os.environ["DAHL_GYM_INJECT"] = str(record), ""
    try:
        server = ServerProcess(
            ["--driver", RECORDING, "--watchdog", "300", "--miss-ratio-limit", "off"]
        ).start()  # 300 ms
    finally:
        del os.environ["DAHL_GYM_RECORD"], os.environ["DAHL_GYM_INJECT"]
    result: dict = {}
    try:
        with RawClient(server.address, timeout=5) as client:
            client.hello()
            thread = threading.Thread(
                target=lambda: result.update(
                    client.episode(60_000, torque=(3.0, 1.0), time_limit=60)
                )
            )
            thread.start()
            time.sleep(1.0)
            server.proc.send_signal(signal.SIGSTOP)
            time.sleep(1.0)  # 1 s > the watchdog, with 3 / 1 Nm held by the amplifiers
            resumed = time.monotonic_ns()
            server.proc.send_signal(signal.SIGCONT)
            thread.join(60)
    finally:
        server.stop()
    calls = read_record(record)
    after = [c for c in calls if c.t_ns >= resumed]
    assert result.get("fault") == P.Fault.WATCHDOG, result
    assert (
        after and after[0].name == "write" and after[0].enabled and after[0].args == (0.0, 0.0)
    ), after[:3]  # zero first
    names = [c.name for c in after]
    assert "disable" in names, names[:5]  # then latched: disabled
    before = after[
        : names.index("disable")
    ]  # the stall's zero and the fault path's own zero before its disable
    assert 1 <= len(before) <= 2 and all(
        c.name == "write" and c.args == (0.0, 0.0) for c in before
    ), before
    assert not [c for c in after if c.name == "write" and c.enabled and c.args != (0.0, 0.0)]
    assert "a stall is an expiry" in server.stderr


def test_torque_rate_limit_moves_the_torque_at_most_rate_times_h_per_period():
    limits = SafetyLimits(
        torque_rate_limit=(2000.0, 500.0), lockstep_timeout=30.0
    )  # 2 / 0.5 Nm per ms
    with InProcessServer(limits=limits) as srv, RawClient(srv.address) as client:
        client.hello()
        assert client.control(P.Op.ARM, flags=P.CTRL_RESET).result == P.Result.OK
        m = client.measurement()
        for k in range(40):  # +-limit every period: a 30 Nm step per ms
            sign = 1 if k % 2 == 0 else -1
            client.sock.send(
                P.encode(
                    P.Kind.COMMAND, client.session, m.seq, P.CommandBody((sign * 15.0, sign * 4.0))
                )
            )
            m = client.measurement(m.seq)
        status = client.control(P.Op.STATUS)
    writes = [(0.0, 0.0)] + srv.writes()
    steps = [(abs(b[0] - a[0]), abs(b[1] - a[1])) for a, b in zip(writes, writes[1:])]
    assert max(s[0] for s in steps) <= 2.0 + 1e-12 and max(s[1] for s in steps) <= 0.5 + 1e-12
    assert status.limited == 40 and largest_torque(srv.driver.calls) == (
        2.0,
        0.5,
    )  # a triangle of +-2 / 0.5 Nm at most


def test_a_client_answering_one_period_in_nine_latches_the_miss_ratio_fault_by_default():
    # a watchdog of 1 s: this loaded machine stretches 9 periods past a short one
    with (
        InProcessServer(mode="realtime", limits=SafetyLimits(watchdog_periods=1000)) as srv,
        RawClient(srv.address) as client,
    ):
        client.hello()
        assert client.control(P.Op.ARM, flags=P.CTRL_RESET).result == P.Result.OK
        fault, answered, start = None, 0, time.monotonic()
        while time.monotonic() - start < 10:
            packet = client.receive(timeout=2)
            if packet is None:
                break
            if packet.kind == P.Kind.STATUS and packet.body.reply_to == 0:
                fault = packet.body.fault
                break
            if packet.kind == P.Kind.MEASUREMENT and packet.body.sample % 9 == 0:  # 89 % misses
                client.sock.send(
                    P.encode(P.Kind.COMMAND, client.session, packet.seq, P.CommandBody((0.5, 0.1)))
                )
                answered += 1
        status = client.control(P.Op.STATUS)
    assert fault == P.Fault.MISS_RATIO, (fault, status)
    assert (
        500 < status.periods < 1500 and status.deadline_misses > 500
    )  # the default: more than half of 1000 periods
    assert ends_safe(srv.driver.calls)


def test_a_failed_disable_is_reported_to_the_client_and_the_terminal_in_words_to_act_on():
    from dahl_gym.hardware import ArmFault, UdpArm

    # disable 1 is the server's start; read 30 fails (a bus gone), and so does the disable after it
    with (
        InProcessServer(inject={"read_raise": 30, "disable_raise": 2}) as srv,
        UdpArm(f"udp://127.0.0.1:{srv.address[1]}", timeout=5) as arm,
    ):
        arm.reset(periods=200)
        with pytest.raises(ArmFault) as info:
            for _ in range(200):
                arm.apply(np.array([[0.5, 0.1]]))
                arm.measure()
        assert info.value.fault == P.Fault.DISABLE_FAILED
        assert "MAY STILL BE ENERGIZED" in str(info.value) and "cut the amplifier power" in str(
            info.value
        )
        assert arm.status().fault == P.Fault.DISABLE_FAILED
        assert (
            arm.clear_fault()
        )  # the driver answers again: it is restarted and disabled, then cleared
    assert any(
        line.startswith("ACTION NEEDED") and "cut the amplifier power" in line for line in srv.log
    )
    assert any("fault DISABLE_FAILED" in line for line in srv.log)


def test_clear_fault_after_the_motors_are_unplugged_needs_a_fresh_reading_of_every_motor(tmp_path):
    pytest.importorskip("can")
    from dahl_gym.hardware import ArmFault, UdpArm
    from dahl_gym.hardware.drivers.mit_can import MitCanDriver
    from dahl_gym.hardware.drivers.rigfile import load_rig

    models = (
        {"p_max": 12.5, "v_max": 10.0, "t_max": 15.0},
        {"p_max": 12.5, "v_max": 10.0, "t_max": 4.0},
    )
    rig = {"bus": {"interface": "virtual", "channel": f"test-h30-{os.getpid()}"}, "reply_timeout": 0.05,
           "max_lost_replies": 5, "emulate": {"scenario": "paper"},
           "joints": [{"id": 1, "model": dict(models[0])}, {"id": 2, "model": dict(models[1])}]}  # fmt: skip
    driver = MitCanDriver(load_rig(rig))
    log: list[str] = []
    server = ArmServer(
        driver, mode="lockstep", limits=SafetyLimits(lockstep_timeout=30.0), log=log.append
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        with UdpArm(server.uri, timeout=20) as arm:
            arm.reset(periods=1000)
            with pytest.raises(ArmFault):
                for k in range(1000):
                    if k == 50:
                        driver.emulator.unplugged = True  # the cable is pulled
                    arm.apply(np.array([[0.5, 0.1]]))
                    arm.measure()
            assert (
                not arm.clear_fault()
            )  # no motor answers: refused (the old server cleared on a stale reading)
            assert server.safety.state == P.State.FAULT
            driver.emulator.unplugged = False  # plugged in again
            assert arm.clear_fault()
            arm.reset(periods=5)
    finally:
        server.request_stop()
        thread.join(10)
    assert any("CLEAR_FAULT refused" in line for line in log)


@pytest.mark.parametrize("field, unit", [("watchdog_periods", ""), ("miss_window", " of periods")])
@pytest.mark.parametrize("value", [0, -3, 2.5, True])
def test_safety_limits_refuse_a_period_count_that_is_not_a_positive_integer(field, unit, value):
    with pytest.raises(
        ValueError, match=rf"^{field} must be a positive integer{unit}, got {value!r}$"
    ):
        SafetyLimits(**{field: value})
    assert (
        type(getattr(SafetyLimits(**{field: 7.0}), field)) is int
    )  # a whole float is taken as int
