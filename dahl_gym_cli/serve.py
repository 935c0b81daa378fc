"""``dahl-gym serve``: the arm side of the hardware link (dahl_gym.hardware, docs/hardware.md)."""

from __future__ import annotations

import argparse

from .common import InputError


def add_serve_parser(sub) -> None:
    from dahl_gym.hardware.commands import add_serve_arguments

    p = sub.add_parser(
        "serve",
        help="run the arm side of the hardware link (the emulator or a real driver) over UDP",
        description="""Serve one arm over UDP (docs/protocol.md): a measurement every 1 ms period,
        the client's command applied within per-joint torque limits, velocity and joint-range
        trips, a watchdog and e-stop with a latched fault, zero torque on SIGINT/SIGTERM. --driver
        emulator runs the simulated rig of --scenario in real time or in lockstep. Binds 127.0.0.1
        unless --host is given; a non-loopback address needs --key-file. Prints 'listening on
        udp://HOST:PORT' first.""",
    )
    add_serve_arguments(p)
    p.set_defaults(func=cmd_serve)


def cmd_serve(args: argparse.Namespace) -> int:
    """The arm-side server: a driver (the emulator or a real one) behind UDP, until SIGINT/SIGTERM."""
    from dahl_gym.hardware.commands import serve

    return serve(args, InputError)
