"""The floor of the rehearsal's shape: a 1 kHz loop of three Python processes that compute
nothing, beside cyclictest in the same run (issue 33, item 8).

The CAN rehearsal (``benchmarks.hardware_timing --rt --rig``) is three processes a period
depends on in turn: the server wakes at the tick, reads the motors' replies and sends the
measurement; the client wakes, computes and sends its command, which must reach the
server by the deadline (the tick + 900 us); the server writes two frames to the emulated
motors' process, which wakes and answers before the next tick. cyclictest is one thread's
one wake-up per period. This benchmark is the same chain with the work taken out: the
same sockets (UDP on loopback for client and server, an ``AF_UNIX`` ``SOCK_SEQPACKET``
pair for the motors, as :mod:`dahl_gym.hardware.drivers.canpipe`), the same schedule (the
server's absolute ticks, a select until 50 us before the tick, then a spin), the same
deadline, and a busy-wait of ``--client-us`` (the client's compute) and ``--motors-us``
(the emulated motors' handling of a round) in place of the work. Its deadline misses
beside cyclictest's share (wake-ups later than 900 us), both in one run, are what this
machine gives the shape at no cost; ``--no-motors`` leaves the third process out (the
UDP emulator's shape: two processes).

    python -m benchmarks.loop_floor [--duration 10] [--rt] [--server-us 0] [--client-us 50]
        [--motors-us 50] [--motors-priority N] [--no-motors]
"""

from __future__ import annotations

import os
import select
import socket
import struct
import subprocess
import sys
import time

from dahl_gym.cli_options import add_flag, add_number

from . import cli_parser
from .hardware_timing import CLIENT_PRIORITY, SERVER_PRIORITY, cyclictest_summary, start_cyclictest

PERIOD_NS, DEADLINE_NS, SPIN_NS = 1_000_000, 900_000, 50_000
now_ns = time.monotonic_ns
FRAME = struct.Struct("<q")


def busy(us: float) -> None:
    end = now_ns() + int(us * 1000)
    while now_ns() < end:
        pass


def client(fd: int, compute_us: float) -> None:
    """Answer each measurement after ``compute_us`` of busy work (the controller)."""
    sock = socket.socket(fileno=fd)
    sock.send(b"ready")
    while True:
        data, addr = sock.recvfrom(64)
        if not data:
            return
        busy(compute_us)
        sock.sendto(data, addr)


def motors(fd: int, handle_us: float) -> None:
    """Answer each pair of command frames after ``handle_us`` of busy work (the emulator)."""
    sock = socket.socket(fileno=fd)
    sock.send(b"ready")
    try:
        while True:
            first = sock.recv(64)
            second = sock.recv(64)
            if not first or not second:
                return
            busy(handle_us)
            sock.send(first)
            sock.send(second)
    except ConnectionError:  # the server has ended
        return


def server(
    periods: int,
    child_us: float,
    motors_us: float,
    motors_priority,
    with_motors: bool,
    server_us: float = 0.0,
):
    """The server's shape for ``periods``; returns (misses, longest run of misses, overruns)."""
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.bind(("127.0.0.1", 0))
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    udp.connect(peer.getsockname())
    peer.connect(udp.getsockname())
    me = [sys.executable, "-m", "benchmarks.loop_floor"]
    children = [
        subprocess.Popen(
            me + ["--role", "client", "--fd", str(peer.fileno()), "--client-us", str(child_us)],
            pass_fds=[peer.fileno()],
        )  # fmt: skip
    ]
    bus = None
    if with_motors:
        bus, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        extra = [] if motors_priority is None else ["--motors-priority", str(motors_priority)]
        children.append(subprocess.Popen(me + ["--role", "motors", "--fd", str(theirs.fileno()),
                                               "--motors-us", str(motors_us), *extra],
                                         pass_fds=[theirs.fileno()]))  # fmt: skip
        theirs.close()
        bus.setblocking(False)
    peer.close()
    try:
        for sock in (udp, bus) if bus is not None else (udp,):  # the children are up
            sock.settimeout(60.0)
            if sock.recv(64) != b"ready":
                raise RuntimeError("a child of the null loop did not start")
            sock.setblocking(False)
        return _periods(udp, bus, periods, server_us)
    finally:  # the children end with the server, also when it fails
        if bus is not None:
            bus.close()
        udp.close()
        for child in children:
            child.kill()
            child.wait()


def _periods(udp, bus, periods: int, server_us: float) -> tuple[int, int, int]:
    """The server's loop: (misses, longest run of misses, overruns)."""
    misses = run = longest = overruns = 0
    frame = bytearray(8)
    wait = [udp]
    next_tick = now_ns() + PERIOD_NS
    for k in range(periods):
        remaining = next_tick - now_ns() - SPIN_NS
        if remaining > 0:
            select.select((), (), (), remaining / 1e9)
        while now_ns() < next_tick:
            pass
        tick = now_ns()
        if tick - next_tick > PERIOD_NS:
            overruns += 1
            next_tick = tick
        if bus is not None:  # the replies of the last round, waiting at most 100 us
            for _ in range(2):
                if select.select((bus,), (), (), 100e-6)[0]:
                    bus.recv(64)
        busy(server_us)  # the driver's read, the reading's checks, the packet
        FRAME.pack_into(frame, 0, k)
        udp.send(frame)
        deadline = next_tick + DEADLINE_NS
        answered = False
        while True:
            left = deadline - now_ns()
            if left <= 0 or not select.select(wait, (), (), left / 1e9)[0]:
                break
            try:
                data = udp.recv(64)
            except BlockingIOError:
                continue
            if FRAME.unpack(data)[0] == k:
                answered = True
                break
        if answered:
            run = 0
        else:
            misses += 1
            run += 1
            longest = max(longest, run)
        busy(server_us)  # the torque's checks, the write, the log row
        if bus is not None:  # as canpipe.PipeBus: a full socket waits for the motors
            for _ in range(2):
                try:
                    bus.send(frame)
                except BlockingIOError:
                    select.select((), (bus,), ())
                    bus.send(frame)
        next_tick += PERIOD_NS
    return misses, longest, overruns


def main(argv=None) -> int:
    parser = cli_parser("benchmarks.loop_floor", __doc__)
    add_number(parser, "--duration", 10.0, "s (1000 periods per s)")
    add_flag(parser, "--rt", "SCHED_FIFO as the rehearsal's --rt")
    add_number(parser, "--client-us", 50.0, "the client's busy work per period, us")
    add_number(parser, "--motors-us", 50.0, "the motors process's busy work per round, us")
    add_number(
        parser,
        "--server-us",
        0.0,
        "the server's busy work before the measurement and again before the write, us",
    )
    parser.add_argument(
        "--motors-priority", type=int, help="the motors' SCHED_FIFO priority (default inherited)"
    )
    add_flag(parser, "--no-motors", "two processes, no motors")
    parser.add_argument("--role", choices=["client", "motors"], help=argparse_hidden())
    parser.add_argument("--fd", type=int, help=argparse_hidden())
    args = parser.parse_args(argv)
    if args.role == "client":
        if args.rt or os.sched_getscheduler(0) == os.SCHED_FIFO:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(CLIENT_PRIORITY))
        client(args.fd, args.client_us)
        return 0
    if args.role == "motors":
        if args.motors_priority is not None:
            policy = os.SCHED_FIFO if args.motors_priority else os.SCHED_OTHER
            os.sched_setscheduler(0, policy, os.sched_param(args.motors_priority))
        motors(args.fd, args.motors_us)
        return 0
    if args.rt:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(SERVER_PRIORITY))
    periods = int(round(args.duration * 1000))
    load = os.getloadavg()
    floor = start_cyclictest(periods, args.rt)
    misses, longest, overruns = server(
        periods, args.client_us, args.motors_us, args.motors_priority, not args.no_motors,
        args.server_us,
    )  # fmt: skip
    platform = cyclictest_summary(floor)
    shape = "client + server" + ("" if args.no_motors else " + motors")
    print(f"null loop ({shape}), {periods} periods, {'SCHED_FIFO' if args.rt else 'normal'}, "
          f"server {args.server_us:g} us, client {args.client_us:g} us, motors {args.motors_us:g} us; load {load[0]:.2f} -> {os.getloadavg()[0]:.2f}")  # fmt: skip
    late = platform["late_percent"] if platform and "error" not in platform else float("nan")
    print("| loop misses % | longest miss run | overruns | cyclictest > 900 us % | ratio |")
    print("|---:|---:|---:|---:|---:|")
    ratio = 100.0 * misses / periods / late if late else float("inf")
    print(f"| {100.0 * misses / periods:.3f} | {longest} | {overruns} | {late:.3f} | {ratio:.1f} |")
    return 0


def argparse_hidden():
    import argparse

    return argparse.SUPPRESS


if __name__ == "__main__":
    raise SystemExit(main())
