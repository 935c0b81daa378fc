"""``dahl-gym serve`` (the arm side): its arguments and its body.

:mod:`dahl_gym_cli` holds the sub-parser and the entry point; ``python -m dahl_gym.hardware``
runs the same server without the CLI package (what :class:`~dahl_gym.hardware.launch.ServerProcess`
starts). Bad input raises the caller's ``input_error`` (exit code 2).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import signal
import sys

from ..cli_options import add_flag, add_number, add_string

DEFAULT_PORT = 5005


def _floats(text: str, count: int, what: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != count or any(math.isnan(v) for v in values):
        raise argparse.ArgumentTypeError(
            f"{what}: expected {count} comma-separated numbers, got {text!r}"
        )
    return values


def _optional(parse):
    """An argparse type: ``off`` (None) or what ``parse`` makes of the text."""

    def parse_or_off(text: str):
        if text.strip().lower() in ("off", "none"):
            return None
        try:
            return parse(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number or 'off', got {text!r}") from None

    return parse_or_off


def add_serve_arguments(p: argparse.ArgumentParser) -> None:
    from .safety import SafetyLimits

    d = SafetyLimits()
    p.add_argument("--driver", default="emulator",
                   help="emulator (default), mit-can (MIT-protocol motors on CAN), moteus, or package.module:ClassName of a driver")  # fmt: skip
    p.add_argument(
        "--rig",
        metavar="FILE",
        help="the rig file of mit-can / moteus: bus, motor ids, models, limits (docs/hardware.md)",
    )
    from ..scenarios import scenario_help

    p.add_argument(
        "--scenario",
        default="paper",
        metavar="NAME|FILE",
        help=f"the emulator's scenario: {scenario_help()}",
    )
    p.add_argument(
        "--mode",
        choices=("realtime", "lockstep"),
        default="realtime",
        help="real time at 1 ms (default) or lockstep (emulator only)",
    )
    add_string(p, "--host", "127.0.0.1", "bind address", note="; any other needs --key-file")
    add_number(p, "--port", DEFAULT_PORT, "UDP port", note="; 0 = any free port, printed")
    p.add_argument(
        "--key-file",
        help="shared key (hex or raw, >= 16 bytes, mode 600: head -c 32 /dev/urandom > KEY && chmod 600 KEY); every packet is then HMAC-SHA256 signed",
    )
    p.add_argument("--torque-limit", type=lambda s: _floats(s, 2, "--torque-limit"), default=d.torque_limit, metavar="T1,T2",
                   help=f"per-joint clip, Nm (default {d.torque_limit[0]:g},{d.torque_limit[1]:g})")  # fmt: skip
    p.add_argument("--velocity-limit", type=lambda s: _floats(s, 2, "--velocity-limit"), default=d.velocity_limit, metavar="V1,V2",
                   help=f"trip on |measured qdot|, rad/s (default {d.velocity_limit[0]:g},{d.velocity_limit[1]:g})")  # fmt: skip
    p.add_argument("--joint-range", type=lambda s: _floats(s, 4, "--joint-range"), default=d.flat_joint_range, metavar="MIN1,MAX1,MIN2,MAX2",
                   help="trip outside these angles, rad (default -pi,pi,-pi,pi)")  # fmt: skip
    add_number(
        p,
        "--watchdog",
        d.watchdog_periods,
        "periods without a valid command before zero torque and a latched fault",
        metavar="N",
    )
    add_number(
        p,
        "--lockstep-timeout",
        d.lockstep_timeout,
        "the watchdog in lockstep mode, s of wall time",
        metavar="S",
    )
    p.add_argument("--torque-rate-limit", type=_optional(lambda s: _floats(s, 2, "--torque-rate-limit")), metavar="R1,R2|off",
                   help="largest change of the torque per joint, Nm/s (default off; e.g. 2000,500: 2 Nm per ms on joint 1)")  # fmt: skip
    p.add_argument("--miss-ratio-limit", type=_optional(float), default=d.miss_ratio_limit, metavar="RATIO|off",
                   help=f"latch a fault when more than RATIO of the last --miss-window periods had no fresh command (default {d.miss_ratio_limit:g})")  # fmt: skip
    add_number(p, "--miss-window", d.miss_window, "periods of the miss-ratio limit", metavar="N")
    p.add_argument(
        "--log-dir",
        metavar="DIR",
        help="write each episode as DIR/episode-NNNN.csv (replayable by simulate)",
    )
    add_number(p, "--seed", 0, "the emulator's rig seed when a client gives none")
    p.add_argument(
        "--rt-priority",
        type=int,
        metavar="P",
        help="run the loop at SCHED_FIFO priority P (needs the privilege)",
    )
    add_flag(p, "--mlock", "lock the server's memory (mlockall; a warning where not permitted)")
    p.add_argument(
        "--cpu",
        metavar="N[,M]",
        help="pin the server to these CPUs (e.g. an isolated core)",
    )


def serve(args: argparse.Namespace, input_error: type[Exception]) -> int:
    from ..params import ParameterError
    from .drivers import load_driver
    from .placement import lock_memory, set_cpu_affinity, set_realtime_priority
    from .protocol import load_key, require_key_for
    from .safety import SafetyLimits
    from .server import STOP_SIGNALS, ArmServer
    from .udp import PortInUse

    try:
        key = load_key(args.key_file) if args.key_file else None
        require_key_for(args.host, key, "--host")
        j = args.joint_range
        limits = SafetyLimits(
            torque_limit=args.torque_limit, velocity_limit=args.velocity_limit, joint_range=((j[0], j[1]), (j[2], j[3])),
            watchdog_periods=args.watchdog, lockstep_timeout=args.lockstep_timeout,
            torque_rate_limit=args.torque_rate_limit, miss_ratio_limit=args.miss_ratio_limit, miss_window=args.miss_window,
        )  # fmt: skip
        driver = load_driver(
            args.driver, scenario=args.scenario, seed=args.seed, rig=getattr(args, "rig", None)
        )
        rig_limit = getattr(getattr(driver, "rig", None), "torque_limit", None)
        if rig_limit is not None:  # the rig file's limits bound the server's clip too
            limits = dataclasses.replace(
                limits,
                torque_limit=tuple(min(a, b) for a, b in zip(limits.torque_limit, rig_limit)),
            )
    except (ParameterError, ValueError, OSError, ImportError) as exc:
        raise input_error(str(exc)) from None
    try:
        server = ArmServer(
            driver,
            mode=args.mode,
            host=args.host,
            port=args.port,
            key=key,
            limits=limits,
            log_dir=args.log_dir,
        )
    except ValueError as exc:
        raise input_error(str(exc)) from None
    except PortInUse as exc:  # its message names the port
        raise input_error(f"cannot start: {exc.strerror}") from None
    except OSError as exc:
        raise input_error(f"cannot bind {args.host}:{args.port}: {exc}") from None
    problems = []
    if getattr(args, "cpu", None):
        try:
            cpus = {int(c) for c in args.cpu.split(",")}
        except ValueError:
            raise input_error(
                f"--cpu: expected CPU numbers like 1 or 0,1, got {args.cpu!r}"
            ) from None
        problems.append(set_cpu_affinity(cpus))
    if getattr(args, "mlock", False):
        problems.append(lock_memory())
    if args.rt_priority is not None:
        problems.append(set_realtime_priority(args.rt_priority))
    for problem in filter(None, problems):
        print(f"dahl-gym serve: warning: {problem}", file=sys.stderr, flush=True)
    for sig in (
        STOP_SIGNALS
    ):  # SIGHUP, SIGQUIT, ... too: every catchable end goes through the zero-torque stop
        signal.signal(sig, server.request_stop)
    print(
        f"dahl-gym serve: listening on {server.uri} ({driver.describe()}, {args.mode}, "
        f"watchdog {limits.watchdog_periods} periods, {'HMAC' if key else 'no key'})",
        flush=True,
    )
    server.run()  # an exception propagates after the zero write and the disable
    for sig in STOP_SIGNALS:  # the arm is safe now; a second signal must not kill the exit
        signal.signal(sig, signal.SIG_IGN)
    print("dahl-gym serve: stopped with zero torque, driver disabled", flush=True)
    return 0
