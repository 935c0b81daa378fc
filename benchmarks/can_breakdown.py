"""Where one CAN exchange of a rehearsal spends its time, segment by segment (issue 33, item 8).

The MIT driver's synchronous exchange (``write``: two commands, two replies) against the
emulated motors at the firmware's timing (1 Mbit/s: two 8-byte commands and two 6-byte
replies are 500 us on the wire, plus the firmware's 25 us loop), paced at 1 ms, with
``time.perf_counter_ns`` stamps at each hand-over:

* ``thread``: the emulated motors a thread of this process on python-can's ``virtual``
  bus (the old rehearsal). Stamps on both sides: the driver's sends, the emulator's
  receipt of each command, the start of the plant step, the reply's due time (the end of
  its frame on the emulated wire), the emulator's sends, the driver's receipt.
* ``process``: the emulated motors in their own process on the pipe bus
  (``emulate: {process: true}``), which send each reply at once, held at the driver's
  end until it is due. Stamps on the driver's side, and the reply's own timestamp (the
  emulator's ``perf_counter`` when it sent it: one clock for both processes).

``--driver moteus``: the moteus driver against emulated boards in their own process,
pipelined as the real-time server runs it (per period ``read`` at the tick, then
``write``, then sleep to the next tick), once through moteus's library (its asyncio
``Transport.cycle``) and once through the direct exchange (:mod:`dahl_gym.hardware.
drivers.moteus_frames`), in one run: the time ``read`` and ``write`` take, the process's
CPU time per period (``time.process_time``: every thread of this process), and the
ratio of the direct path's p50 to the library's.

Printed: p50, p99 and max (us) per segment. Run it at SCHED_FIFO (``chrt -f 50``) to
see the code rather than the scheduler; timings on a shared machine are noisy.

    python -m benchmarks.can_breakdown [--rounds 3000] [--driver mit-can|moteus]
"""

from __future__ import annotations

import bisect
import itertools
import time
from collections import defaultdict

import numpy as np

from . import cli_parser

ns = time.perf_counter_ns
_channels = itertools.count()


def _rig(process: bool):
    from dahl_gym.hardware.drivers.rigfile import load_rig

    return load_rig({
        "driver": "mit-can",
        "bus": {"interface": "virtual", "channel": f"bench-breakdown-{next(_channels)}"},
        "reply_timeout": 0.05,
        "emulate": {"scenario": "paper", "process": process},
        "joints": [{"id": 1, "model": {"p_max": 12.5, "v_max": 10.0, "t_max": 15.0}},
                   {"id": 2, "model": {"p_max": 12.5, "v_max": 10.0, "t_max": 4.0}}],
    })  # fmt: skip


def _wrap(obj, name: str, events: list, tag: str, before: str | None = None) -> None:
    inner = getattr(obj, name)

    def wrapped(*args, **kwargs):
        if before:
            events.append((before, ns()))
        result = inner(*args, **kwargs)
        if name != "recv" or result is not None:
            events.append((tag, ns()))
            if name == "recv" and tag == "driver got":
                events.append(("reply stamp", int(result.timestamp * 1e9)))
        return result

    setattr(obj, name, wrapped)


def _run(process: bool, rounds: int) -> dict[str, list[float]]:
    from dahl_gym.hardware.drivers.mit_can import MitCanDriver

    d = MitCanDriver(_rig(process))
    events: list = []
    _wrap(d.bus, "send", events, "driver sent")
    _wrap(d.bus, "recv", events, "driver got")
    if not process:
        em = d.emulator
        _wrap(em.bus, "recv", events, "emulator got")
        _wrap(em.bus, "send", events, "emulator sent", before="emulator sends")
        step = em._complete_round

        def complete():
            events.append(("plant", ns()))
            step()

        em._complete_round = complete
        flush = em._flush

        def flushed():
            if em._outbox:
                events.append(("due", int(max(t for t, _ in em._outbox) * 1e9)))
            flush()

        em._flush = flushed
    d.reset()
    d.enable()
    starts = []
    start = ns()
    for k in range(rounds):
        starts.append(ns())
        d.write((0.1, 0.0))
        events.append(("end", ns()))
        delay = start + (k + 1) * 1_000_000 - ns()
        if delay > 0:
            time.sleep(delay / 1e9)
    d.disable()
    d.close()
    by_round = defaultdict(lambda: defaultdict(list))
    for tag, t in events:
        k = bisect.bisect_right(starts, t) - 1
        if 0 <= k < rounds:
            by_round[k][tag].append(t)
    rows = defaultdict(list)
    for k in range(10, rounds):  # the first rounds warm up
        e, s = by_round[k], starts[k]
        if len(e["driver sent"]) < 2 or len(e["driver got"]) < 2:
            continue
        sent, got = e["driver sent"], e["driver got"]
        rows["driver: both commands sent (2x bus.send)"].append(sent[1] - s)
        if not process:
            if len(e["emulator got"]) < 2 or len(e["emulator sent"]) < 2 or not e["due"]:
                continue
            rows["command 1 sent -> emulator has it"].append(e["emulator got"][0] - sent[0])
            rows["command 2 sent -> emulator has it"].append(e["emulator got"][1] - sent[1])
            rows["emulator: command 2 -> plant step"].append(e["plant"][0] - e["emulator got"][1])
            rows["emulated wire: reply 2 due - command 1 sent"].append(e["due"][0] - sent[0])
            rows["emulator: reply 1 sent late by (its sleep)"].append(
                e["emulator sends"][0] - e["due"][0]
            )
            rows["emulator: 2x bus.send (deepcopy, queue)"].append(
                e["emulator sent"][1] - e["emulator sends"][0]
            )
            rows["reply 2 sent -> driver has it"].append(got[1] - e["emulator sent"][1])
        else:  # the replies leave at once, held at the driver's end until due
            rows["command 1 sent -> emulator sent reply 2"].append(e["reply stamp"][1] - sent[0])
        rows["command 1 sent -> driver has reply 2 (525 due)"].append(got[1] - sent[0])
        rows["driver: reply 2 -> write returns"].append(e["end"][0] - got[1])
        rows["exchange (write)"].append(e["end"][0] - s)
    return rows


def _moteus_run(direct: bool, rounds: int) -> tuple[dict[str, list[float]], dict]:
    """The moteus driver's pipelined periods (emulated boards in their own process)."""
    from dahl_gym.hardware.drivers.moteus_driver import MoteusDriver
    from dahl_gym.hardware.drivers.rigfile import load_rig

    rig = load_rig({
        "driver": "moteus",
        "bus": {"interface": "virtual", "channel": f"bench-breakdown-{next(_channels)}"},
        "max_lost_replies": 10**9,  # measure, do not trip
        "emulate": {"scenario": "paper", "process": True, "watchdog": False},
        "joints": [{"id": 1, "torque_limit": 15.0}, {"id": 2, "torque_limit": 4.0}],
    })  # fmt: skip
    d = MoteusDriver(rig, direct=direct)
    rows = defaultdict(list)
    try:
        d.reset()
        d.enable()
        d.pipeline(True)
        start = ns()
        for k in range(rounds):
            tick, cpu = ns(), time.process_time_ns()
            d.read()
            middle = ns()
            d.write((0.1, 0.0))
            end = ns()
            if k >= 10:  # the first periods warm up
                rows["read at the tick"].append(middle - tick)
                rows["write (commands sent)"].append(end - middle)
                rows["read + write"].append(end - tick)
            delay = start + (k + 1) * 1_000_000 - ns()
            if delay > 0:
                time.sleep(delay / 1e9)
            if k >= 10:
                rows["CPU time of the process per period"].append(time.process_time_ns() - cpu)
        d.pipeline(False)
        d.disable()
        return rows, d.counters()
    finally:
        d.close()


def _moteus_main(rounds: int) -> int:
    p50 = {}
    for direct in (False, True):
        rows, counters = _moteus_run(direct, rounds)
        path = "direct exchange (moteus_frames)" if direct else "moteus's library (Transport.cycle)"
        print(f"\nmoteus driver, emulated boards in their own process, {path}, pipelined")
        print(f"{'segment':<48}{'p50 us':>8}{'p99 us':>8}{'max us':>8}")
        for name, values in rows.items():
            v = np.asarray(values) / 1e3
            p50[direct, name] = np.percentile(v, 50)
            print(f"{name:<48}{np.percentile(v, 50):8.0f}{np.percentile(v, 99):8.0f}{v.max():8.0f}")
        print(f"counters: {counters}")
    print("\np50 of the direct exchange / p50 of the library's cycle")
    for name in rows:
        print(f"{name:<48}{p50[True, name] / p50[False, name]:8.2f}")
    return 0


def main(argv=None) -> int:
    parser = cli_parser("benchmarks.can_breakdown", __doc__)
    parser.add_argument("--rounds", type=int, default=3000)
    parser.add_argument("--driver", choices=("mit-can", "moteus"), default="mit-can")
    args = parser.parse_args(argv)
    if args.driver == "moteus":
        return _moteus_main(args.rounds)
    for process in (False, True):
        rows = _run(process, args.rounds)
        n = len(rows["exchange (write)"])
        where = "process (pipe bus)" if process else "thread (virtual bus)"
        print(f"\nemulated MIT motors in a {where}, {n} exchanges; wire + firmware = 525 us")
        print(f"{'segment':<48}{'p50 us':>8}{'p99 us':>8}{'max us':>8}")
        for name, values in rows.items():
            v = np.asarray(values) / 1e3
            print(f"{name:<48}{np.percentile(v, 50):8.0f}{np.percentile(v, 99):8.0f}{v.max():8.0f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
