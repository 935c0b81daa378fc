"""``dahl-gym doctor --rig rig.yaml``: the bring-up check of a CAN arm before it is armed
(dahl_gym.hardware.bringup, docs/hardware.md "Bring up your arm"). Exit code 0: every
check passed; 1: a check failed (each says what to change in rig.yaml); 2: bad input."""

from __future__ import annotations

import argparse
import sys


def add_doctor_parser(sub) -> None:
    from dahl_gym.cli_options import add_flag, add_number, add_string

    p = sub.add_parser(
        "doctor",
        help="check a CAN arm before arming it: bus, motor ids, round trip, zero, direction (needs --rig)",
        description="""Check the rig of --rig: the interface (up, bitrate, CAN FD), every motor id
        answers, the round trip against reply_timeout and the period, the zero position at rest,
        then per joint (after you confirm) a small low-torque move: you say which joint turned and
        which way; the encoder counts, the direction and the torque's sign are checked. Each
        failure says what to change in rig.yaml.""",
    )
    p.add_argument("--rig", required=True, help="the rig file (docs/hardware.md)")
    add_flag(p, "--yes", "move without asking and do not ask what was seen (tests)")
    add_string(p, "--rest", "0,0", "joint angles of the arm at rest, rad", metavar="Q1,Q2")
    add_number(p, "--zero-tolerance", 0.1, "rad")
    p.add_argument(
        "--test-torque",
        type=float,
        help="Nm per joint for the moves (default and cap: 20 %% of its limit)",
    )
    add_number(p, "--rounds", 200, "status exchanges timed for the round trip")
    p.set_defaults(func=cmd_doctor)


def _ask(question: str) -> str:
    print(question, end=" ", flush=True)
    return sys.stdin.readline().strip().lower()


def cmd_doctor(args: argparse.Namespace) -> int:
    from dahl_gym.hardware.bringup import run_checks
    from dahl_gym.hardware.drivers.rigfile import load_rig

    rig = load_rig(args.rig)  # ValueError: exit 2 with the message
    try:
        rest = tuple(float(x) for x in args.rest.split(","))
    except ValueError:
        rest = ()
    if len(rest) != 2 or args.rounds < 1 or args.zero_tolerance <= 0:
        raise ValueError(
            "--rest must be two angles Q1,Q2 (rad); --rounds >= 1; --zero-tolerance > 0"
        )

    def confirm(question: str) -> bool:
        return args.yes or _ask(question + " [y/N]") in ("y", "yes")

    def observe(joint: int, phase: str):
        if args.yes or phase == "start":
            return None
        answer = _ask(
            "which joint turned, which way (its positive sense, docs/hardware.md)? [1+/1-/2+/2-/none]"
        )
        return answer or None

    report = run_checks(
        rig,
        confirm=confirm,
        observe=observe,
        rest=rest,
        zero_tolerance=args.zero_tolerance,
        test_torque=args.test_torque,
        rounds=args.rounds,
    )
    print(report.format())
    return 0 if report.passed else 1
