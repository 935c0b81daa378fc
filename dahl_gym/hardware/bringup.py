"""The bring-up check of a CAN arm (``dahl-gym doctor --rig rig.yaml``, docs/hardware.md).

What a lab checks before it arms a new rig, each failure with what to change in
``rig.yaml``: the interface (up, bitrate, CAN FD), every motor id answers, the round trip
against ``reply_timeout`` and the period, the zero position at rest, and per joint in
turn (after the user's confirmation) a small low-torque move that shows the encoder
counting, the joint's direction and the torque's sign (and swapped joints).
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import time
from dataclasses import dataclass, field

from .drivers import release
from .drivers.base import DriverError

OK, FAIL, SKIP = "ok", "FAIL", "skip"


@dataclass
class Check:
    name: str
    status: str
    message: str
    fix: str = ""


@dataclass
class Report:
    checks: list[Check] = field(default_factory=list)

    def add(self, name: str, status: str, message: str, fix: str = "") -> Check:
        check = Check(name, status, message, fix)
        self.checks.append(check)
        return check

    @property
    def passed(self) -> bool:
        return all(c.status != FAIL for c in self.checks)

    def format(self) -> str:
        lines = []
        for c in self.checks:
            lines.append(f"[{c.status:>4}] {c.name}: {c.message}")
            if c.fix:
                lines.append(f"       fix: {c.fix}")
        skipped = sum(c.status == SKIP for c in self.checks)
        note = f" ({skipped} skipped: not a pass for what they check)" if skipped else ""
        lines.append(
            (
                "all checks passed"
                if self.passed
                else f"{sum(c.status == FAIL for c in self.checks)} check(s) failed"
            )
            + note
        )
        return "\n".join(lines)


def ip_link_command(rig) -> str:
    """The ``ip link`` line that sets the interface up for ``rig`` (moteus: CAN FD, its
    sample points; github mjbots/moteus docs/platforms/socketcan.md)."""
    if rig.fd:
        return (
            f"sudo ip link set {rig.channel} down; sudo ip link set {rig.channel} up type can bitrate {rig.bitrate:.0f} "
            f"dbitrate {rig.data_bitrate:.0f} sjw 10 dsjw 5 sample-point 0.666 dsample-point 0.666 restart-ms 1000 fd on"
        )
    return f"sudo ip link set {rig.channel} down; sudo ip link set {rig.channel} up type can bitrate {rig.bitrate:.0f} restart-ms 100"


def check_socketcan(info: dict, rig) -> tuple[str, str, str]:
    """(status, message, fix) of one interface's ``ip -details -json link show`` entry."""
    fix = ip_link_command(rig)
    state = info.get("operstate", "?")
    data = info.get("linkinfo", {}).get("info_data", {})
    if "UP" not in info.get("flags", []) and state not in ("UP", "UNKNOWN"):
        return FAIL, f"{rig.channel} is {state}", fix
    bitrate = data.get("bittiming", {}).get("bitrate")
    if bitrate != int(rig.bitrate):
        return (
            FAIL,
            f"{rig.channel} runs at {bitrate} bit/s, rig.yaml says bus.bitrate {rig.bitrate:.0f}",
            f"{fix}  (or set bus.bitrate: {bitrate} if that is the motors')",
        )
    fd = "FD" in data.get("ctrlmode", [])
    if rig.fd and not fd:
        return FAIL, f"{rig.channel} is not in CAN FD mode (moteus needs it)", fix
    if rig.fd:
        dbitrate = data.get("data_bittiming", {}).get("bitrate")
        if dbitrate != int(rig.data_bitrate):
            return (
                FAIL,
                f"{rig.channel}'s data bitrate is {dbitrate}, rig.yaml says bus.data_bitrate {rig.data_bitrate:.0f}",
                fix,
            )
    can_state = data.get("state", "?")
    if can_state not in ("ERROR-ACTIVE", "?"):
        return (
            FAIL,
            f"{rig.channel} is {can_state} (bus errors: a wrong bitrate, no termination, a motor unpowered)",
            fix,
        )
    return (
        OK,
        f"{rig.channel} up at {bitrate} bit/s{' FD ' + str(data.get('data_bittiming', {}).get('bitrate')) if rig.fd else ''}",
        "",
    )


def check_interface(report: Report, rig) -> None:
    if rig.interface == "virtual":
        report.add(
            "interface",
            SKIP,
            f"python-can virtual bus {rig.channel!r} (emulated motors: nothing to set up)",
        )
        return
    if rig.interface != "socketcan":
        report.add(
            "interface",
            SKIP,
            f"{rig.interface}: bitrate not checked here (set it in the adapter's tool)",
        )
        return
    if shutil.which("ip") is None:
        report.add("interface", SKIP, "`ip` (iproute2) not found: bitrate not checked")
        return
    out = subprocess.run(
        ["ip", "-details", "-json", "link", "show", rig.channel], capture_output=True, text=True
    )
    if out.returncode != 0:
        report.add(
            "interface",
            FAIL,
            f"no interface {rig.channel}: {out.stderr.strip()}",
            f"plug the adapter in (`ip link` lists it), or set bus.channel; then {ip_link_command(rig)}",
        )
        return
    status, message, fix = check_socketcan(json.loads(out.stdout)[0], rig)
    report.add("interface", status, message, fix)


def _open(rig, seed: int):
    if rig.driver == "mit-can":
        from .drivers.mit_can import MitCanDriver

        return MitCanDriver(rig, seed=seed)
    from .drivers.moteus_driver import MoteusDriver

    return MoteusDriver(rig, seed=seed)


def _status_round(driver, wait: float) -> float:
    """One disarmed status exchange with a bounded wait of ``wait``; its duration (s), or inf."""
    start = time.perf_counter()
    if hasattr(driver, "_special"):  # MIT: exit motor mode (keeps the motors off)
        from .drivers.mit_can import EXIT_MOTOR_MODE

        timeout, driver.timeout = driver.timeout, wait
        try:
            driver._round((EXIT_MOTOR_MODE, EXIT_MOTOR_MODE))
        finally:
            driver.timeout = timeout
        missing = driver._missing[0] or driver._missing[1]
    else:
        missing = any(driver._cycle([c.make_stop(query=True) for c in driver.controllers], wait))
    return math.inf if missing else time.perf_counter() - start


def _scan_mit_ids(driver, ids=range(0, 33)) -> list[int]:
    """The ids that answer an exit-motor-mode frame (safe: it keeps a motor off)."""
    from .drivers.mit_can import EXIT_MOTOR_MODE

    can = driver._can
    for i in ids:
        driver.bus.send(can.Message(arbitration_id=i, data=EXIT_MOTOR_MODE, is_extended_id=False))
    found, deadline = set(), time.perf_counter() + 0.2
    while time.perf_counter() < deadline:
        msg = driver.bus.recv(0.02)
        if msg is not None and not msg.is_error_frame and msg.dlc >= 6:
            found.add(msg.data[0])
    return sorted(found)


def _error_frames(driver) -> int:
    return getattr(driver, "foreign_frames", 0)


def run_checks(
    rig,
    *,
    confirm=lambda question: False,
    observe=lambda joint, phase: None,
    driver=None,
    rest=(0.0, 0.0),
    zero_tolerance: float = 0.1,
    test_torque: float | None = None,
    move_time: float = 0.5,
    rounds: int = 200,
    seed: int = 0,
    log=print,
) -> Report:
    """Run the bring-up checks on ``rig`` (a RigConfig); ``confirm(question) -> bool`` asks the
    user before each joint moves. ``rest``: the joint angles (rad) of the arm at rest.
    ``test_torque``: Nm at the joint, at most ``TEST_FRACTION`` of its torque limit (the
    default). ``observe(joint, phase)`` is called with phase "start" before and "end"
    after each move; at "end" it returns what the user saw: "1+", "1-", "2+", "2-"
    (which joint turned, which way in the joint's positive sense), "none", or None (not
    observed: the direction then rests on the rig file). ``driver``: an open driver of
    ``rig`` to use (tests)."""
    report = Report()
    check_interface(report, rig)
    if driver is None:
        try:
            driver = _open(rig, seed)
        except ValueError as exc:
            report.add("timing", FAIL, str(exc), "change what the message names in rig.yaml")
            return report
    try:
        _run(
            report,
            driver,
            rig,
            confirm,
            observe,
            rest,
            zero_tolerance,
            test_torque,
            move_time,
            rounds,
            log,
        )
    finally:
        release(driver)
    return report


def _run(
    report, driver, rig, confirm, observe, rest, zero_tolerance, test_torque, move_time, rounds, log
) -> None:
    us = 1e6
    report.add(
        "timing",
        OK,
        f"{driver.exchange.description}: {driver.exchange.wire * us:.0f} us on the wire "
        f"(worst case); reply_timeout {driver.timeout * us:.0f} us; period {rig.period * us:.0f} us",
    )
    # every motor id answers (a generous wait: the round trip is judged below)
    timeout, driver.timeout = driver.timeout, max(0.05, driver.timeout)
    try:
        driver.reset()
    except DriverError as exc:
        text = str(exc)
        if rig.driver == "moteus":  # moteus's cycle returns both boards or neither: ask each alone
            gone = []
            for j, c in enumerate(driver.controllers):
                driver._consecutive = [0, 0]
                if driver._cycle([c.make_stop(query=True)], 0.2)[j]:
                    gone.append(driver.ids[j])
            text = f"no reply from moteus id {', '.join(str(i) for i in gone)}" if gone else text
        missing = (
            [int(i) for i in text.rsplit("id ", 1)[-1].split(", ") if i.strip().isdigit()]
            if "no reply" in text
            else []
        )
        if len(missing) == 2 and _error_frames(driver):
            report.add(
                "motor ids",
                FAIL,
                f"no motor answers and the bus reports {_error_frames(driver)} error frame(s)",
                f"the motors' bitrate is not bus.bitrate ({rig.bitrate:.0f}): set bus.bitrate to the motors' "
                f"(1000000 for AK / mini-cheetah firmware and moteus) and the interface ({ip_link_command(rig)})",
            )
            return
        found = _scan_mit_ids(driver) if rig.driver == "mit-can" else []
        others = [i for i in found if i not in driver.ids]
        hint = f"; ids that answer: {found}" if found else ""
        if missing and others:
            fix = f"set joints[{driver.ids.index(missing[0])}].id: {others[0]} in rig.yaml (or give that motor id {missing[0]})"
        else:
            fix = (
                "check the motor's power, cable, termination and id (the firmware's setup menu / moteus_tool "
                "--info), then set joints[*].id in rig.yaml"
            )
        report.add("motor ids", FAIL, f"{text}{hint}", fix)
        return
    finally:
        driver.timeout = timeout
    report.add("motor ids", OK, f"ids {driver.ids[0]} and {driver.ids[1]} answer")
    # round trip against the wait and the period
    times = sorted(_status_round(driver, max(0.05, driver.timeout)) for _ in range(rounds))
    lost = sum(math.isinf(t) for t in times)
    answered = [t for t in times if math.isfinite(t)]
    if not answered:
        report.add(
            "round trip",
            FAIL,
            f"no exchange of {rounds} completed",
            "check the bus (see motor ids)",
        )
        return
    p99, worst = answered[min(len(answered) - 1, int(0.99 * len(answered)))], answered[-1]
    message = f"{rounds} exchanges: p50 {answered[len(answered) // 2] * us:.0f} us, p99 {p99 * us:.0f} us, max {worst * us:.0f} us, {lost} lost"
    if p99 > driver.timeout or lost:
        wanted = 1.2 * p99
        if wanted + 0.0001 > rig.period and rig.interface != "virtual":
            fix = (
                f"the round trip does not fit the {rig.period * us:.0f} us period: a faster adapter (socketcan, "
                "not USB-serial), or fewer frames on this bus"
            )
        else:
            fix = f"set reply_timeout: {wanted:.6f} in rig.yaml (1.2 x the p99 round trip)"
        report.add(
            "round trip", FAIL, f"{message}; reply_timeout is {driver.timeout * us:.0f} us", fix
        )
        report.add(
            "joint moves",
            SKIP,
            "not tried: the armed loop would lose replies (fix the round trip first)",
        )
        return
    else:
        report.add("round trip", OK, message + f" (reply_timeout {driver.timeout * us:.0f} us)")
    # the zero position at rest
    reading = driver.read()
    offsets = [reading.q[j] - rest[j] for j in (0, 1)]
    bad = [j for j in (0, 1) if abs(offsets[j]) > zero_tolerance]
    q_text = f"q = ({reading.q[0]:+.3f}, {reading.q[1]:+.3f}) rad at rest, expected ({rest[0]:+.3f}, {rest[1]:+.3f})"
    if bad:
        fixes = [
            f"joints[{j}].zero_offset: {rig.joints[j].zero_offset - offsets[j]:+.4f}" for j in bad
        ]
        report.add(
            "zero position",
            FAIL,
            q_text,
            f"set {', '.join(fixes)} in rig.yaml (or set the motor's zero "
            "with the arm at rest: docs/hardware.md, bring-up)",
        )
    else:
        report.add("zero position", OK, q_text)
    # per joint: a small move with positive torque
    moves = []
    for j in (0, 1):
        torque = (
            TEST_FRACTION * rig.joints[j].torque_limit
            if test_torque is None
            else min(test_torque, TEST_FRACTION * rig.joints[j].torque_limit)
        )
        question = f"move joint {j + 1} with +{torque:.2f} Nm for {move_time:.1f} s (the arm free to swing)?"
        if not confirm(question):
            report.add(f"joint {j + 1} move", SKIP, "not confirmed (pass --yes, or answer y)")
            moves.append(None)
            continue
        observe(j + 1, "start")
        try:
            move = _move(
                driver, j, torque, move_time, rig.period, on_moved=lambda: observe(j + 1, "end")
            )
        except DriverError as exc:
            report.add(
                f"joint {j + 1} move",
                FAIL,
                f"the driver stopped the move: {exc}",
                "fix what the message names",
            )
            moves.append(None)
            continue
        moves.append(move)
    _judge_moves(report, driver, rig, moves)


def _paced(driver, torque, periods: int, period: float, on_period=None) -> None:
    start = time.perf_counter()
    for k in range(periods):
        driver.write(torque)
        if on_period is not None and on_period():
            return
        if not driver.supports_lockstep:
            delay = start + (k + 1) * period - time.perf_counter()
            if delay > 0:
                time.sleep(delay)


def _move(
    driver,
    j: int,
    torque: float,
    move_time: float,
    period: float,
    on_moved=lambda: None,
    settle: float = 5.0,
):
    """``torque`` on joint j for ``move_time``, then zero torque until the arm is at rest
    (|qdot| < 0.02 rad/s for 0.1 s, at most ``settle`` s), motors enabled throughout."""
    before = driver.read()
    driver.enable()
    command = [0.0, 0.0]
    command[j] = torque
    measured = []
    try:
        _paced(
            driver,
            tuple(command),
            int(round(move_time / period)),
            period,
            lambda: measured.append(driver.measured_torque[j]),
        )
        moved = driver.read()
        seen = on_moved()
        still = [0]

        def at_rest() -> bool:
            v = driver.read().qdot
            still[0] = still[0] + 1 if max(abs(v[0]), abs(v[1])) < 0.02 else 0
            return still[0] * period >= 0.1

        _paced(driver, (0.0, 0.0), int(round(settle / period)), period, at_rest)
    finally:
        driver.disable()
    return {
        "torque": torque,
        "dq": (moved.q[0] - before.q[0], moved.q[1] - before.q[1]),
        "dcounts": (moved.counts[0] - before.counts[0], moved.counts[1] - before.counts[1]),
        "measured": sum(measured) / max(1, len(measured)),
        "seen": seen,
    }


TEST_FRACTION = 0.2  # the test torque's share of each joint's torque limit, at most
MIN_MOVE = 0.002  # rad: less is no move (friction holds the arm)


def _judge_moves(report, driver, rig, moves) -> None:
    for j, move in enumerate(moves):
        if move is None:
            continue
        name = f"joint {j + 1} move"
        dq = move["dq"][j]
        counts = f", {move['dcounts'][j]:+d} counts" if rig.driver == "mit-can" else ""
        text = f"+{move['torque']:.2f} Nm on joint {j + 1}: dq = ({move['dq'][0]:+.4f}, {move['dq'][1]:+.4f}) rad{counts}"
        seen = move.get("seen")
        if seen is not None and seen not in ("1+", "1-", "2+", "2-", "none"):
            seen = None
        if seen is not None and seen != "none" and seen[0] != str(j + 1):
            report.add(
                name,
                FAIL,
                text + f": the user saw joint {seen[0]} turn",
                f"the joints are swapped: exchange joints[0].id ({rig.joints[0].id}) and joints[1].id "
                f"({rig.joints[1].id}) in rig.yaml",
            )
        elif abs(dq) < MIN_MOVE or seen == "none":
            report.add(
                name,
                FAIL,
                text + ": the joint did not move",
                "raise --test-torque (friction holds it), free the joint, or check the motor's phases",
            )
        elif dq < 0:
            report.add(
                name,
                FAIL,
                text + ": the encoder turned against the torque",
                f"the reply's sense is reversed against the command's: check the model (axis_direction) of joints[{j}]",
            )
        elif seen is not None and seen[1] == "-":
            report.add(
                name,
                FAIL,
                text + f": the user saw joint {j + 1} turn in its negative sense",
                f"the motor is mounted the other way round: set joints[{j}].direction: {-rig.joints[j].direction} "
                "in rig.yaml",
            )
        elif move["measured"] * move["torque"] < 0:
            report.add(
                name,
                FAIL,
                text + f": the reported torque {move['measured']:+.3f} Nm has the opposite sign",
                f"the reply's torque field is reversed against the command: check joints[{j}]'s model",
            )
        else:
            observed = "" if seen is not None else " (direction not observed: --yes)"
            report.add(name, OK, text + f"; reported torque {move['measured']:+.3f} Nm{observed}")
