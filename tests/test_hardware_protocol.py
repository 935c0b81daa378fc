"""The hardware link without sockets: packets, the parser under fuzzing, safety, timing, drivers."""

import hashlib
import hmac
import math
import re
import socket
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dahl_gym.hardware import protocol as P
from dahl_gym.hardware.drivers import EmulatorDriver, EncoderDriver
from dahl_gym.hardware.safety import SafetyLimits, SafetySupervisor
from dahl_gym.hardware.timing import TimingStats

KEY = bytes(range(32))
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
pairs = st.tuples(finite, finite)


def measurement(**kw):
    fields = dict(sample=3, state=1, mode=1, fault=0, flags=P.MEAS_TRUTH, time=0.003, counts=(10, -20), q=(0.1, 0.2),
                  qdot=(1.0, -1.0), applied=(2.0, 0.5), true_q=(0.1, 0.2), true_qdot=(1.0, -1.0))  # fmt: skip
    fields.update(kw)
    return P.MeasurementBody(**fields)


def status():
    return P.StatusBody(
        reply_to=7, op=P.Op.STATUS, result=0, state=0, mode=0, fault=0, watchdog_periods=10, dt=1e-3,
        torque_limit=(15.0, 4.0), velocity_limit=(10.0, 10.0), joint_range=(-3.0, 3.0, -3.0, 3.0), periods=5,
        deadline_misses=1, late_commands=2, overruns=0, retransmissions=0, limited=1, jitter_ns=(1000, 5000, 9000),
        dropped=tuple(range(P.DROP_SLOTS)), driver="emulator:paper",
    )  # fmt: skip


VALID = [
    (P.Kind.MEASUREMENT, measurement()),
    (P.Kind.COMMAND, P.CommandBody((1.5, -0.25))),
    (
        P.Kind.CONTROL,
        P.ControlBody(
            P.Op.ARM, P.CTRL_RESET | P.CTRL_SEED | P.CTRL_PERIODS, 42, (0.1, -0.1), 10_000
        ),
    ),
    (P.Kind.STATUS, status()),
]


@pytest.mark.parametrize("key", [None, KEY], ids=["plain", "hmac"])
@pytest.mark.parametrize("kind, body", VALID, ids=[k.name.lower() for k, _ in VALID])
def test_roundtrip_every_kind(kind, body, key):
    data = P.encode(kind, 0xDEADBEEF, 123456789, body, key, timestamp_ns=42)
    assert len(data) <= P.MAX_PACKET_SIZE
    packet = P.decode(data, key)
    assert (packet.kind, packet.session, packet.seq, packet.timestamp_ns) == (
        kind,
        0xDEADBEEF,
        123456789,
        42,
    )
    assert packet.body == body and packet.authenticated == bool(key)


@given(torque=pairs, seq=st.integers(0, 2**64 - 1), session=st.integers(0, 2**32 - 1))
def test_command_roundtrip_is_exact(torque, seq, session):
    packet = P.decode(P.encode(P.Kind.COMMAND, session, seq, P.CommandBody(torque), KEY), KEY)
    assert packet.body.torque == torque and packet.seq == seq and packet.session == session


@given(
    q=pairs,
    qdot=pairs,
    counts=st.tuples(st.integers(-(2**63), 2**63 - 1), st.integers(-(2**63), 2**63 - 1)),
)
def test_measurement_roundtrip_is_exact(q, qdot, counts):
    body = measurement(q=q, qdot=qdot, counts=counts, true_q=q, true_qdot=qdot)
    assert P.decode(P.encode(P.Kind.MEASUREMENT, 1, 1, body)).body == body


def _reason(data, key=None):
    with pytest.raises(P.PacketError) as exc:
        P.decode(data, key)
    return exc.value.reason


def _reseal(data: bytes) -> bytes:
    """Re-sign a tampered packet (what an attacker with the key could do)."""
    return data[: -P.MAC_SIZE] + hmac.digest(KEY, data[: -P.MAC_SIZE], hashlib.sha256)


def test_each_malformation_has_its_reason():
    good = P.encode(P.Kind.COMMAND, 5, 9, P.CommandBody((1.0, 2.0)), KEY)
    plain = P.encode(P.Kind.COMMAND, 5, 9, P.CommandBody((1.0, 2.0)))
    assert _reason(good[:10], KEY) == P.Drop.TRUNCATED
    assert _reason(good[:-1], KEY) == P.Drop.TRUNCATED
    assert _reason(good + b"\0", KEY) == P.Drop.BAD_LENGTH
    assert _reason(good + b"\0" * P.MAX_PACKET_SIZE, KEY) == P.Drop.OVERSIZED
    assert _reason(b"XXXX" + good[4:], KEY) == P.Drop.BAD_MAGIC
    assert _reason(good[:4] + bytes([P.VERSION + 1]) + good[5:], KEY) == P.Drop.BAD_VERSION
    assert (
        _reason(good[:4] + bytes([1]) + good[5:], KEY) == P.Drop.BAD_VERSION
    )  # version 1 (before issue 30's rules)
    assert _reason(good[:5] + bytes([9]) + good[6:], KEY) == P.Drop.BAD_KIND
    assert _reason(good[:12] + struct.pack("<I", 17) + good[16:], KEY) == P.Drop.BAD_LENGTH
    assert _reason(plain, KEY) == P.Drop.AUTH_MISSING
    assert _reason(good[:-1] + bytes([good[-1] ^ 1]), KEY) == P.Drop.AUTH_FAILED
    assert (
        _reason(good[:20] + bytes([good[20] ^ 1]) + good[21:], KEY) == P.Drop.AUTH_FAILED
    )  # seq changed
    assert _reason(good, bytes(32)) == P.Drop.AUTH_FAILED  # another key
    assert _reason(good, None) == P.Drop.AUTH_UNEXPECTED
    nan = P.encode(P.Kind.COMMAND, 5, 9, P.CommandBody((math.nan, 0.0)), KEY)
    assert _reason(nan, KEY) == P.Drop.BAD_VALUE
    inf = P.encode(P.Kind.COMMAND, 5, 9, P.CommandBody((0.0, math.inf)))
    assert _reason(inf) == P.Drop.BAD_VALUE
    bad_op = P.encode(P.Kind.CONTROL, 5, 9, P.ControlBody(P.Op.ARM), KEY)
    bad_op = _reseal(bad_op[: P.HEADER_SIZE] + bytes([99]) + bad_op[P.HEADER_SIZE + 1 :])
    assert _reason(bad_op, KEY) == P.Drop.BAD_VALUE


@settings(max_examples=400, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.binary(max_size=2 * P.MAX_PACKET_SIZE), key=st.sampled_from([None, KEY]))
def test_fuzz_random_bytes_never_crash_the_parser(data, key):
    try:
        packet = P.decode(data, key)
    except P.PacketError as exc:
        assert isinstance(exc.reason, P.Drop)
    else:  # random bytes that parse must at least be a well-formed packet
        assert data[:4] == P.MAGIC and packet.kind in P.Kind


@settings(max_examples=400, suppress_health_check=[HealthCheck.too_slow])
@given(
    which=st.integers(0, len(VALID) - 1),
    key=st.sampled_from([None, KEY]),
    edits=st.lists(st.tuples(st.integers(0, 600), st.integers(0, 255)), min_size=1, max_size=6),
    cut=st.one_of(st.none(), st.integers(0, 400)),
    extra=st.binary(max_size=64),
)
def test_fuzz_mutated_packets_are_dropped_or_exact(which, key, edits, cut, extra):
    kind, body = VALID[which]
    original = P.encode(kind, 77, 1000, body, key)
    data = bytearray(original)
    for pos, value in edits:
        if pos < len(data):
            data[pos] = value
    data = bytes(data[:cut] if cut is not None else data) + extra
    try:
        packet = P.decode(data, key)
    except P.PacketError as exc:
        assert isinstance(exc.reason, P.Drop)
        return
    if key is not None:  # with a key, only the untouched packet gets through
        assert data == original and packet.body == body


def test_sequence_guard_refuses_replayed_and_out_of_order():
    guard = P.SequenceGuard()
    assert guard.check(1) is None and guard.check(5) is None
    assert guard.check(5) == P.Drop.REPLAYED
    assert guard.check(3) == P.Drop.OUT_OF_ORDER
    assert guard.check(6) is None


def test_windowed_sequence_guard_refuses_a_jump_and_keeps_serving_the_next_seq():
    guard = P.SequenceGuard(window=P.CONTROL_SEQ_WINDOW)
    assert guard.check(1) is None and guard.check(2) is None
    assert guard.check(2**64 - 1) == P.Drop.OUT_OF_ORDER and guard.too_far_ahead(2**64 - 1)
    assert guard.check(3) is None  # one datagram far ahead changed nothing
    assert (
        guard.check(3 + P.CONTROL_SEQ_WINDOW) is None
    )  # a gap inside the window (lost controls) is fine
    assert guard.check(1) == P.Drop.OUT_OF_ORDER


def test_non_loopback_needs_a_key_and_nothing_opens_a_socket(monkeypatch):
    from dahl_gym.hardware.server import ArmServer

    for host in ("127.0.0.1", "127.5.5.5", "::1", "localhost"):
        P.require_key_for(host, None, "bind address")
    for host in ("192.0.2.1", "0.0.0.0", "example.org", "::"):
        with pytest.raises(ValueError, match="not loopback"):
            P.require_key_for(host, None, "bind address")
        P.require_key_for(host, KEY, "bind address")
    with pytest.raises(ValueError, match="at least 16 bytes"):
        P.require_key_for("127.0.0.1", b"short", "x")

    def no_socket(*a, **k):
        raise AssertionError("a socket was created before the address check")

    monkeypatch.setattr(socket, "socket", no_socket)
    with pytest.raises(ValueError, match="not loopback"):
        ArmServer(EmulatorDriver(), host="192.0.2.1")
    from dahl_gym.hardware.client import UdpArm

    with pytest.raises(ValueError, match="not loopback"):
        UdpArm("udp://192.0.2.1:5005")


def test_key_file_hex_or_raw(tmp_path):
    (tmp_path / "hex").write_text(KEY.hex() + "\n")
    (tmp_path / "raw").write_bytes(b"\xff" * 20)
    (tmp_path / "short").write_text("abcd")
    for name in ("hex", "raw", "short"):
        (tmp_path / name).chmod(
            0o600
        )  # a key open to group or others is refused (test_hardware_faults)
    assert P.load_key(tmp_path / "hex") == KEY
    assert P.load_key(tmp_path / "raw") == b"\xff" * 20
    with pytest.raises(ValueError, match="16 bytes"):
        P.load_key(tmp_path / "short")


@pytest.mark.parametrize(
    "uri, expected",
    [
        ("udp://127.0.0.1:5005", ("127.0.0.1", 5005)),
        ("udp://[::1]:7", ("::1", 7)),
        ("udp://localhost:9", ("localhost", 9)),
    ],
)
def test_parse_udp_uri(uri, expected):
    assert P.parse_udp_uri(uri) == expected


@pytest.mark.parametrize(
    "uri",
    ["tcp://127.0.0.1:5", "udp://127.0.0.1", "udp://127.0.0.1:0", "udp://127.0.0.1:5/x", "sim"],
)
def test_parse_udp_uri_refuses(uri):
    with pytest.raises(ValueError):
        P.parse_udp_uri(uri)


# --- safety -----------------------------------------------------------------------
class _Reading:
    def __init__(self, q=(0.0, 0.0), qdot=(0.0, 0.0)):
        self.q, self.qdot = q, qdot


def test_torque_is_clipped_to_the_limit():
    sup = SafetySupervisor(SafetyLimits(torque_limit=(15.0, 4.0)))
    assert sup.torque((1.0, 1.0))[0] == (0.0, 0.0)  # disarmed: zero whatever the command
    sup.arm()
    assert sup.torque((150.0, -40.0)) == ((15.0, -4.0), False, True)
    assert sup.torque((-1e300, 1e300)) == ((-15.0, 4.0), False, True)
    assert sup.torque((3.0, -2.0)) == ((3.0, -2.0), False, False)
    assert sup.limited == 2


def test_watchdog_holds_then_zeroes_and_latches():
    sup = SafetySupervisor(SafetyLimits(watchdog_periods=3), dt=1e-3)
    ms = 1_000_000
    sup.arm(0)
    sup.torque((2.0, 1.0), 900_000)  # periods of 1 ms, each torque formed at its deadline
    assert sup.torque(None, 1 * ms + 900_000) == ((2.0, 1.0), True, False)
    assert sup.torque(None, 2 * ms + 900_000) == ((2.0, 1.0), True, False)
    assert sup.torque(None, 3 * ms + 900_000)[0] == (
        0.0,
        0.0,
    )  # the third period without a command: 3 ms
    assert sup.state == P.State.FAULT and sup.fault == P.Fault.WATCHDOG
    assert sup.torque((1.0, 1.0))[0] == (0.0, 0.0)  # latched: a new command does not move the arm
    assert sup.arm() == P.Result.REFUSED
    assert sup.clear_fault(_Reading()) == P.Result.OK and sup.arm() == P.Result.OK


@pytest.mark.parametrize(
    "reading, fault",
    [(_Reading(qdot=(11.0, 0.0)), P.Fault.VELOCITY), (_Reading(qdot=(0.0, -10.5)), P.Fault.VELOCITY),
     (_Reading(q=(0.0, 3.5)), P.Fault.JOINT_RANGE), (_Reading(q=(-3.2, 0.0)), P.Fault.JOINT_RANGE),
     (_Reading(q=(math.nan, 0.0)), P.Fault.NONFINITE)],
)  # fmt: skip
def test_trips_latch_and_clearing_is_refused_while_they_hold(reading, fault):
    sup = SafetySupervisor(SafetyLimits())
    sup.arm()
    assert sup.check_reading(_Reading()) is True
    assert sup.check_reading(reading) is False
    assert sup.state == P.State.FAULT and sup.fault == fault
    assert sup.clear_fault(reading) == P.Result.REFUSED
    assert sup.clear_fault(_Reading()) == P.Result.OK and sup.state == P.State.DISARMED


def test_estop_keeps_the_first_fault():
    sup = SafetySupervisor()
    sup.arm()
    sup.trip(P.Fault.ESTOP)
    sup.trip(P.Fault.WATCHDOG)
    assert sup.fault == P.Fault.ESTOP and sup.torque((1.0, 1.0))[0] == (0.0, 0.0)


@pytest.mark.parametrize("kwargs", [{"torque_limit": (0.0, 1.0)}, {"torque_limit": (math.inf, 1.0)}, {"watchdog_periods": 0},
                                    {"joint_range": ((1.0, -1.0), (0.0, 1.0))}, {"lockstep_timeout": 0.0}])  # fmt: skip
def test_safety_limits_validate(kwargs):
    with pytest.raises(ValueError):
        SafetyLimits(**kwargs)


# --- timing -------------------------------------------------------------------------
def test_timing_percentiles_from_the_histogram():
    stats = TimingStats(1e-3)
    periods = [1_000_000 + d for d in [0] * 90 + [5_000] * 9 + [2_500_000]]
    for p in periods:
        stats.add_period(p)
    p50, p99, peak = stats.jitter_ns()
    assert p50 <= 1_000 and 5_000 <= p99 <= 6_000 and peak == 2_500_000
    assert TimingStats(1e-3).jitter_ns() == (-1, -1, -1)


# --- drivers --------------------------------------------------------------------------
class FakeBoard(EncoderDriver):
    """An EncoderDriver over a list of count readings, recording what it is told."""

    def __init__(self, counts, **kw):
        super().__init__(**kw)
        self.counts, self.written, self.enabled = list(counts), [], False

    def read_counts(self):
        return self.counts.pop(0)

    def write_torque(self, torque):
        self.written.append(torque)

    def enable(self):
        self.enabled = True

    def disable(self):
        self.enabled = False


def test_encoder_driver_counts_to_angles_and_difference_velocity():
    board = FakeBoard(
        [(0, 0), (1000, -500), (3000, -500)],
        counts_per_revolution=(655360, 4096),
        direction=(1, -1),
    )
    board.reset()
    r0, r1, r2 = board.read(), board.read(), board.read()
    step1 = 2 * math.pi / 655360
    assert r0.qdot == (0.0, 0.0) and r0.true_q is None
    assert r1.q == pytest.approx((1000 * step1, 500 * 2 * math.pi / 4096))
    assert r1.qdot == pytest.approx((1000 * step1 / 1e-3, 500 * 2 * math.pi / 4096 / 1e-3))
    assert r2.qdot == pytest.approx((2000 * step1 / 1e-3, 0.0))
    assert board.write((1.0, 2.0)) == (1.0, 2.0) and board.written == [(1.0, -2.0)]
    with pytest.raises(Exception, match="cannot move the arm"):
        board.reset(q0=(0.5, 0.0))


def test_emulator_driver_lockstep_matches_the_rig():
    from dahl_gym.rig import Rig

    driver, rig = EmulatorDriver("lab", seed=3), Rig("lab", rng=3)
    driver.reset(seed=3)
    driver.enable()
    for k in range(20):
        reading = driver.read()
        meas = rig.measure()
        q, qdot = meas.q, meas.qdot
        assert (
            reading.q == tuple(q[0])
            and reading.qdot == tuple(qdot[0])
            and reading.true_qdot == tuple(rig.plant.qdot[0])
        )
        torque = (np.sin(k), 0.3)
        assert driver.write(torque) == tuple(rig.apply(np.array([torque]))[0])
    driver.disable()
    driver.write((5.0, 5.0))  # the lab's one-sample delay still applies the last torque here
    assert driver.write((5.0, 5.0)) == (0.0, 0.0)  # disabled: zero


def test_documented_driver_skeleton_runs():
    """The skeleton in docs/hardware.md is a working EncoderDriver once its board calls are stubbed."""
    text = (Path(__file__).parents[1] / "docs" / "hardware.md").read_text()
    code = re.search(r"```python[^\n]*\n(# my_lab/pelican_driver.py.*?)```", text, re.S).group(1)

    class Board:  # the vendor library the skeleton talks to
        def __init__(self, *a, **k):
            self.counts, self.out, self.on = [(0, 0), (100, 200)], [], None

        def read_encoders(self):
            return self.counts.pop(0)

        def write_dac(self, volts):
            self.out.append(volts)

        def set_enable(self, on):
            self.on = on

        def arm_watchdog(
            self, timeout_ms, on_expiry, latch
        ):  # the board's own watchdog (SIGKILL, a dead host)
            self.watchdog = (timeout_ms, on_expiry, latch)
            self.kicks = 0

        def kick_watchdog(self):
            self.kicks += 1

        def disarm_watchdog(self):
            self.watchdog = None

    namespace = {"__name__": "pelican_driver"}
    exec(
        compile(code.replace("import vendor_daq", "vendor_daq = None"), "hardware.md", "exec"),
        namespace,
    )
    namespace["vendor_daq"] = type("vendor_daq", (), {"Board": Board})
    driver = namespace["PelicanDriver"]()
    assert isinstance(driver, EncoderDriver)
    driver.enable()
    assert driver.board.on is True
    driver.reset()
    driver.read()
    assert driver.read().q[0] > 0
    driver.write((1.0, -0.5))
    assert (
        driver.board.watchdog[0] <= 10 and driver.board.kicks == 1
    )  # armed at enable, kicked at every write
    driver.disable()
    assert driver.board.on is False and len(driver.board.out) >= 2 and driver.board.watchdog is None
