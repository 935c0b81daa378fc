"""Timing of the hardware link at 1 kHz on loopback: deadline misses and period jitter.

For each controller it starts ``dahl-gym serve`` (real time, the emulator of the paper's
arm) in a subprocess on 127.0.0.1, runs the paper's trial through
:class:`~dahl_gym.hardware.UdpArm` from this process, and prints the arm side's
statistics side by side, with the client's compute time relative to the first row:

* ``pd-dahl``: a baseline.
* ``pd-dahl+policy``: an exported residual policy (``agents.ResidualController``) on the
  same baseline: ``--policy FILE`` for a trained ``dahl-gym export``, otherwise a
  stand-in in the same format (an MLP of SAC's default size, 2 x 256, the residual env's
  10 ms action period, the training defaults' disturbance observer and gate, its last layer zero so the arm follows the baseline while every
  matrix product is computed). Without ``agents.ResidualController`` in the tree the row
  is skipped with a note.
* ``pd-dahl+dob+ff``: the tuned ``+dob`` with a learned feed-forward (``dahl-gym tune``'s
  stage 4) of random small weights: the 54 features and their product every 1 ms sample.
* ``--controller module:factory`` adds any other controller (``factory()`` returns an
  object with ``reset(n)`` and ``step(w_d, wdot_d, q, qdot)``), so another policy slots
  in without changing this file.

``--rt`` runs both the server and this client at SCHED_FIFO priority (needs the
privilege; the note says if it was refused), the server also with ``--mlock``.

**The machine's floor, in the same run.** Beside each row, ``cyclictest`` (Debian's
rt-tests; skipped with a note when it is not installed) wakes every 1 ms for the same
number of periods, at the loop's own scheduling policy (SCHED_FIFO at the server's
priority with ``--rt``, SCHED_OTHER otherwise). Printed side by side: the loop's deadline
misses against cyclictest's share of wakeups later than the loop's deadline (the period
minus the server's 100 us guard), and the loop's p99 period jitter against cyclictest's
p99 wake-up latency. Targets (the issue's): misses within 1.5x the platform's share,
p99 within 100 us of cyclictest's, client compute p99 under 150 us per controller.

``--soak`` runs pd-dahl alone for 10**6 periods (about 17 min) and reports misses,
jitter p50/p99/max, the longest run of consecutive misses (the server's episode line),
and the resident memory of server and client at the start and the end.

    python -m benchmarks.hardware_timing [--duration 10] [--rt] [--policy policy.npz] [--soak]
        [--server-cpu N --client-cpu M] [--rig rig-emulated.yaml]
"""

from __future__ import annotations

import importlib
import os
import re
import shutil
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from baselines import make_controller
from dahl_gym.cli_options import add_flag, add_number
from dahl_gym.defaults import TORQUE_LIMIT
from dahl_gym.hardware import ArmError, UdpArm
from dahl_gym.hardware.launch import ServerProcess
from dahl_gym.runner import run_trial
from dahl_gym_cli.run import find_policy_loader

from . import cli_parser

SERVER_PRIORITY, CLIENT_PRIORITY = 50, 49


def stand_in_policy(
    path: Path, baseline: str = "pd-dahl", hidden: int = 256, action_period: int = 10
) -> Path:
    """A policy.npz of the exported format with random hidden layers and a zero output layer."""
    from agents.policy_io import NumpyPolicy

    rng = np.random.default_rng(0)
    # the training defaults: 18 inputs (with the disturbance estimate) and the mismatch gate,
    # so the controller also runs its disturbance observer at every sample
    weights = [
        rng.normal(size=(hidden, 18)) / 4,
        rng.normal(size=(hidden, hidden)) / 16,
        np.zeros((2, hidden)),
    ]
    biases = [np.zeros(hidden), np.zeros(hidden), np.zeros(2)]
    meta = {"algo": "stand-in", "baseline": baseline, "baseline_gains": {}, "action_period": action_period,
            "residual_scale": 0.1, "torque_limit": list(TORQUE_LIMIT), "observe_disturbance": True,
            "residual_gate": 0.05}  # fmt: skip
    return NumpyPolicy(weights, biases, "relu", "tanh", metadata=meta).save(path)


def stand_in_feedforward():
    """The tuned +dob with a feed-forward of random small weights (tune's stage 4, per 1 ms)."""
    from baselines.feedforward import NUM_FEATURES

    weights = np.random.default_rng(0).normal(scale=0.01, size=(NUM_FEATURES, 2))
    return make_controller("pd-dahl+dob", feedforward=weights)


def controllers(args, workdir: Path) -> tuple[dict, list[str]]:
    notes, found = [], {"pd-dahl": lambda: make_controller("pd-dahl")}
    loader = find_policy_loader()
    if loader is None:
        notes.append(
            "pd-dahl+policy skipped: no agents.ResidualController in this tree (exported policies: the agents issue)"
        )
    else:
        policy = (
            Path(args.policy) if args.policy else stand_in_policy(workdir / "stand-in-policy.npz")
        )
        label = (
            "pd-dahl+policy" if args.policy else "pd-dahl+policy (stand-in, 2x256 MLP every 10 ms)"
        )
        found[label] = lambda: loader(policy)
    found["pd-dahl+dob+ff (stand-in weights, every 1 ms)"] = stand_in_feedforward
    for spec in args.controller:
        module, _, attr = spec.partition(":")
        found[spec] = getattr(importlib.import_module(module), attr)
    return found, notes


#: the server's lines a failed row prints (the fault's detail names its cause: a driver's
#: lost replies, a board's watchdog, ...; the episode line has the jitter max, the stall)
FAULT_LINES = re.compile(r": fault |: episode \d+: ")
DEADLINE_US = 900  # the server's deadline within a 1 ms period (deadline_guard 100 us)
HISTOGRAM_US = 20_000


def start_cyclictest(periods: int, rt: bool):
    """cyclictest at 1 ms for ``periods`` wakeups, in the background; None if not installed."""
    exe = shutil.which("cyclictest")
    if exe is None:
        return None
    cmd = [
        exe,
        "-m",
        "-q",
        "-i",
        "1000",
        "-l",
        str(periods),
        "-h",
        str(HISTOGRAM_US),
        "-p",
        str(SERVER_PRIORITY if rt else 0),
    ]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def cyclictest_summary(proc) -> dict | None:
    """p99 wake-up latency (us) and the share of wakeups later than DEADLINE_US (%)."""
    if proc is None:
        return None
    out, _ = proc.communicate()
    bins = [int(m.group(2)) for m in re.finditer(r"^(\d{6}) (\d+)$", out, re.M)]
    overflow = re.search(r"# Histogram Overflows: (\d+)", out)
    peak = re.search(r"# Max Latencies: (\d+)", out)
    if not bins:
        return {"error": out.strip().splitlines()[-1] if out.strip() else f"exit {proc.returncode}"}
    over = int(overflow.group(1)) if overflow else 0
    total = sum(bins) + over
    cumulative, p99 = 0, None
    for latency, count in enumerate(bins):
        cumulative += count
        if cumulative >= 0.99 * total:
            p99 = latency
            break
    late = sum(bins[DEADLINE_US + 1 :]) + over
    return {"wakeups": total, "p99": p99 if p99 is not None else HISTOGRAM_US, "late_percent": 100.0 * late / total,
            "max": int(peak.group(1)) if peak else None}  # fmt: skip


def rss_kib(pid: int | str = "self") -> int | None:
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    m = re.search(r"VmRSS:\s+(\d+) kB", text)
    return int(m.group(1)) if m else None


def run_one(name: str, factory, args, notes: list[str], duration: float | None = None) -> dict:
    duration = args.duration if duration is None else duration
    prefix = ["chrt", "-f", str(SERVER_PRIORITY)] if args.rt else []
    controller = factory()
    memory = {}
    server_args = (
        ["--watchdog", str(args.watchdog)]
        + (["--mlock"] if args.rt else [])
        + (["--cpu", args.server_cpu] if args.server_cpu else [])
    )
    if args.rig:
        from dahl_gym.yamlio import load_yaml

        kind = (load_yaml(Path(args.rig)) or {}).get("driver", "mit-can")
        server_args += ["--driver", kind, "--rig", args.rig]
    with ServerProcess(server_args, prefix=prefix) as server:
        pid = server.proc.pid
        with UdpArm(server.uri, timeout=10) as arm:
            floor = start_cyclictest(int(round(duration * 1000)), args.rt)
            sampler = None
            if args.soak:  # the memory a few seconds in (armed, warmed up), then at the end

                def sample():
                    time.sleep(5.0)
                    memory["start"] = (rss_kib(pid), rss_kib())

                sampler = threading.Thread(target=sample, daemon=True)
                sampler.start()
            failed = False
            try:
                result = run_trial(controller, arm, duration=duration)
            except (
                ArmError
            ) as exc:  # a fault of the arm side (e.g. a driver's lost replies): a note, not a crash
                notes.append(f"{name}: {exc}")
                if floor is not None:
                    floor.kill()
                failed = True
            if not failed:
                memory["end"] = (rss_kib(pid), rss_kib())
            if sampler is not None:
                sampler.join()
        platform = None if failed else cyclictest_summary(floor)
    if failed:  # the server's own account (it has stopped): the fault's detail, the episode
        said = [line for line in server.stderr.splitlines() if FAULT_LINES.search(line)]
        notes += [f"{name}: the server said: {line.strip()}" for line in said[-6:]]
        return None
    counters = re.findall(r"driver counters (\{.*\})", server.stderr)
    if counters:
        notes.append(f"{name}: the CAN driver's counters at the end: {counters[-1]}")
    match = re.search(r"longest run of misses (\d+)", server.stderr)
    stats = result.stats
    client = stats["client"]
    return {
        "platform": platform,
        "longest_miss_run": int(match.group(1)) if match else 0,
        "memory": memory,
        "name": name,
        "periods": stats["periods"],
        "misses": stats["deadline_misses"],
        "miss_percent": stats["deadline_miss_percent"],
        "p50": stats["jitter_p50_us"],
        "p99": stats["jitter_p99_us"],
        "max": stats["jitter_max_us"],
        "overruns": stats["overruns"],
        "late": stats["late_commands"],
        "fault": stats["fault"],
        "response_p50": client["response_p50_us"],
        "response_p99": client["response_p99_us"],
        "l2t": float(result.l2t()[0]),
    }


def main(argv=None) -> int:
    parser = cli_parser("benchmarks.hardware_timing", __doc__)
    add_number(parser, "--duration", 10.0, "trial length, s")
    parser.add_argument("--policy", help="a trained policy.npz (default: the stand-in)")
    parser.add_argument(
        "--controller",
        action="append",
        default=[],
        metavar="module:factory",
        help="another controller",
    )
    add_flag(parser, "--rt", "SCHED_FIFO for server and client (and the server's memory locked)")
    add_number(
        parser, "--watchdog", 1000, "server watchdog, periods", note=": measure, do not trip"
    )
    add_flag(parser, "--soak", "pd-dahl alone for 10**6 periods (about 17 min)")
    parser.add_argument("--server-cpu", metavar="N", help="pin the server to CPU N (serve --cpu)")
    parser.add_argument("--client-cpu", metavar="N", help="pin this client to CPU N")
    parser.add_argument(
        "--rig",
        metavar="FILE",
        help="serve a CAN driver's rig file instead of the emulator (e.g. emulated motors)",
    )
    args = parser.parse_args(argv)
    notes = []
    if args.client_cpu is not None:
        os.sched_setaffinity(0, {int(args.client_cpu)})
    if args.rt:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(CLIENT_PRIORITY))
        except (AttributeError, OSError) as exc:
            notes.append(f"--rt refused for the client ({exc}); running at normal priority")
            args.rt = False
    if shutil.which("cyclictest") is None:
        notes.append(
            "cyclictest not installed (apt-get install rt-tests): no platform floor beside the loop"
        )
    duration = 1000.0 if args.soak else args.duration
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        if args.soak:
            found = {"pd-dahl": lambda: make_controller("pd-dahl")}
        else:
            found, more = controllers(args, Path(tmp))
            notes += more
        rows = [
            row
            for name, factory in found.items()
            if (row := run_one(name, factory, args, notes, duration)) is not None
        ]
    if not rows:
        for note in notes:
            print(f"note: {note}")
        return 1
    load = os.getloadavg()
    policy = "SCHED_FIFO" if args.rt else "normal priority"
    arm_side = f"rig file {args.rig}" if args.rig else "emulator:paper"
    print(f"1 kHz real time on loopback, {arm_side}, {duration:g} s trial ({int(duration * 1000)} periods), {policy}; "
          f"load average {load_before[0]:.2f} before, {load[0]:.2f} after, on {os.cpu_count()} CPUs (shared machine)\n")  # fmt: skip
    print(
        "| controller | periods | deadline misses | misses % | longest miss run | jitter p50 (us) | jitter p99 (us) | jitter max (us) | overruns | late | client compute p50 / p99 (us) | compute p50 vs first row | L2_T (rad/s) |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    base = rows[0]["response_p50"] or float("nan")
    for r in rows:
        ratio = (r["response_p50"] or float("nan")) / base
        fault = "" if r["fault"] == "none" else f" (fault {r['fault']})"
        print(
            f"| {r['name']}{fault} | {r['periods']} | {r['misses']} | {r['miss_percent']:.3f} | {r['longest_miss_run']} | {r['p50']:.0f} | {r['p99']:.0f} | "
            f"{r['max']:.0f} | {r['overruns']} | {r['late']} | {r['response_p50']:.0f} / {r['response_p99']:.0f} | {ratio:.2f}x | {r['l2t']:.5f} |"
        )
    print(
        f"\nThe loop beside the platform's floor (cyclictest -i 1000, {policy}, same number of periods, run concurrently):\n"
    )
    print(
        f"| controller | loop misses % | cyclictest wakeups > {DEADLINE_US} us % | misses target (<= 1.5x) | loop jitter p99 (us) | cyclictest p99 (us) | cyclictest max (us) | p99 target (<= +100 us) | compute p99 target (< 150 us) |"
    )
    print("|---|---:|---:|---|---:|---:|---:|---|---|")
    status = lambda ok: "met" if ok else "not met"  # noqa: E731
    for r in rows:
        f = r["platform"]
        compute = status(r["response_p99"] < 150)
        if not f or "error" in f:
            why = "not run" if not f else f"failed: {f['error']}"
            print(
                f"| {r['name']} | {r['miss_percent']:.3f} | {why} | - | {r['p99']:.0f} | - | - | - | {compute} |"
            )
            continue
        misses_ok = r["miss_percent"] <= 1.5 * f["late_percent"] or r["misses"] == 0
        print(f"| {r['name']} | {r['miss_percent']:.3f} | {f['late_percent']:.3f} | {status(misses_ok)} | {r['p99']:.0f} | {f['p99']} | "
              f"{f['max']} | {status(r['p99'] <= f['p99'] + 100)} | {compute} |")  # fmt: skip
    if args.soak:
        r = rows[0]
        mem = r["memory"]
        fmt = lambda pair: "n/a" if not pair else f"server {pair[0]} KiB, client {pair[1]} KiB"  # noqa: E731
        print(
            f"\nsoak: resident memory a few seconds in: {fmt(mem.get('start'))}; at the end: {fmt(mem.get('end'))}"
        )
    for note in notes:
        print(f"note: {note}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
