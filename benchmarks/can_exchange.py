"""Where one period's CAN exchange spends its time in a rehearsal (issue 33, item 8).

One run, the same machine, each row a driver's exchange (``write``: two commands, two
replies) timed ``--rounds`` times, paced at the 1 ms period (``--free`` for back to back):

* ``virtual bus + echo``: the MIT driver against a thread that answers each frame at once
  with a fixed reply (python-can's virtual bus and the driver's own exchange, no plant);
* ``plant step alone``: the simulated arm's one-period step (``Rig.apply``), no bus;
* ``emulated MIT, no wire time``: the emulated motors (bus + plant, answering at once);
* ``emulated MIT, wire time``: the same at the firmware's timing (the frames' worst-case
  wire time at 1 Mbit/s, 540 us for 8-byte replies, 500 us for the emulator's 6);
* ``emulated moteus``: the moteus driver's batched cycle through moteus's library;
* ``..., own process``: the same emulated motors in a process of their own
  (``emulate: {process: true}``, :mod:`dahl_gym.hardware.drivers.emulator_process`).

``--breakdown`` prints instead where one MIT exchange spends its time, segment by
segment, with the emulated motors a thread (python-can's virtual bus) and a process
(the pipe bus): ``benchmarks.can_breakdown``.

Printed: p50, p99 and max (us) and the p50 ratio to the first row. Timings on a shared
machine are noisy: compare rows of one run, not runs.

    python -m benchmarks.can_exchange [--rounds 2000] [--free]
"""

from __future__ import annotations

import itertools
import threading
import time

import numpy as np

from dahl_gym.cli_options import add_flag

from . import cli_parser

_channels = itertools.count()
MODEL = {"p_max": 12.5, "v_max": 10.0, "t_max": 15.0}


def _rig(driver="mit-can", emulate=None, timeout=0.2):
    from dahl_gym.hardware.drivers.rigfile import load_rig

    if driver == "mit-can":
        joints = [{"id": 1, "model": MODEL}, {"id": 2, "model": {**MODEL, "t_max": 4.0}}]
    else:
        joints = [{"id": 1, "torque_limit": 15.0}, {"id": 2, "torque_limit": 4.0}]
    r = {
        "driver": driver,
        "bus": {"interface": "virtual", "channel": f"bench-can-{next(_channels)}"},
        "reply_timeout": timeout,
        "joints": joints,
    }
    if emulate is not None:
        r["emulate"] = {"scenario": "paper", **emulate}
    return load_rig(r)


def _echo(channel: str, stop: threading.Event, ready: threading.Event) -> None:
    import can

    from dahl_gym.hardware.drivers.mit_emulator import firmware_pack_reply

    replies = {i: firmware_pack_reply(i, 0.0, 0.0, 0.0, 12.5, 10.0, 15.0) for i in (1, 2)}
    with can.Bus(interface="virtual", channel=channel) as bus:
        ready.set()
        while not stop.is_set():
            msg = bus.recv(0.02)
            if msg is not None and msg.arbitration_id in replies:
                bus.send(
                    can.Message(
                        arbitration_id=0, data=replies[msg.arbitration_id], is_extended_id=False
                    )
                )


def _time(step, rounds: int, paced: bool) -> np.ndarray:
    out = np.empty(rounds)
    start = time.perf_counter()
    for k in range(rounds):
        t0 = time.perf_counter()
        step()
        out[k] = time.perf_counter() - t0
        if paced:
            delay = start + (k + 1) * 0.001 - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
    return out


def _driver_rows(rounds: int, paced: bool):
    from dahl_gym.hardware.drivers.mit_can import MitCanDriver
    from dahl_gym.hardware.drivers.moteus_driver import MoteusDriver
    from dahl_gym.rig import Rig
    from dahl_gym.scenarios import get_scenario

    stop = threading.Event()
    rig = _rig()
    ready = threading.Event()
    echo = threading.Thread(target=_echo, args=(rig.channel, stop, ready), daemon=True)
    echo.start()
    ready.wait(10)
    d = MitCanDriver(rig)
    d.reset()
    d.enable()
    yield "virtual bus + echo", _time(lambda: d.write((0.1, 0.0)), rounds, paced)
    d.close()
    stop.set()
    plant = Rig(get_scenario("paper"), num_envs=1, rng=0)
    torque = np.zeros((1, 2))
    plant.apply(torque)
    yield "plant step alone", _time(lambda: plant.apply(torque), rounds, paced)
    for name, emulate in (
        ("emulated MIT, no wire time", {"wire_time": False}),
        ("emulated MIT, wire time", {}),
        ("emulated MIT, own process", {"process": True}),
    ):
        d = MitCanDriver(_rig(emulate=emulate))
        d.reset()
        d.enable()
        yield name, _time(lambda: d.write((0.1, 0.0)), rounds, paced)
        d.disable()
        d.close()
    for name, process in (("emulated moteus", False), ("emulated moteus, own process", True)):
        d = MoteusDriver(_rig("moteus", emulate={"watchdog": False, "process": process}))
        d.reset()
        d.enable()
        yield name, _time(lambda: d.write((0.1, 0.0)), rounds, paced)
        d.disable()
        d.close()


def main(argv=None) -> int:
    parser = cli_parser("benchmarks.can_exchange", __doc__)
    parser.add_argument("--rounds", type=int, default=2000)
    add_flag(parser, "--free", "exchanges back to back instead of paced at 1 ms")
    parser.add_argument(
        "--switch-interval",
        type=float,
        help="sys.setswitchinterval (s) for this run: the GIL hand-over between the driver's and the "
        "emulator's threads (Python's default 0.005)",
    )
    add_flag(parser, "--breakdown", "where one MIT exchange spends its time (can_breakdown)")
    args = parser.parse_args(argv)
    if args.breakdown:
        from benchmarks.can_breakdown import main as breakdown

        return breakdown(["--rounds", str(args.rounds)])
    if args.switch_interval is not None:
        import sys

        sys.setswitchinterval(args.switch_interval)
    us = 1e6
    base = None
    print(f"{'row':<32} {'p50 us':>8} {'p99 us':>8} {'max us':>8} {'p50 / bus':>10}")
    for name, times in _driver_rows(args.rounds, not args.free):
        p50, p99, worst = np.percentile(times, 50), np.percentile(times, 99), times.max()
        base = p50 if base is None else base
        print(f"{name:<32} {p50 * us:8.0f} {p99 * us:8.0f} {worst * us:8.0f} {p50 / base:10.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
