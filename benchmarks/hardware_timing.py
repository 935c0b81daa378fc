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
* ``--controller module:factory`` adds any other controller (``factory()`` returns an
  object with ``reset(n)`` and ``step(w_d, wdot_d, q, qdot)``), so another policy slots
  in without changing this file.

``--rt`` runs both the server and this client at SCHED_FIFO priority (needs the
privilege; the note says if it was refused). The issue's aim: under 0.1 % deadline
misses and p99 jitter under 200 us.

    python -m benchmarks.hardware_timing [--duration 10] [--rt] [--policy policy.npz]
"""

from __future__ import annotations

import argparse
import importlib
import os
import tempfile
from pathlib import Path

import numpy as np

from baselines import make_controller
from dahl_gym.defaults import TORQUE_LIMIT
from dahl_gym.hardware import UdpArm
from dahl_gym.runner import run_trial
from dahl_gym_cli.run import find_policy_loader
from dahl_gym.hardware.launch import ServerProcess

SERVER_PRIORITY, CLIENT_PRIORITY = 50, 49


def stand_in_policy(path: Path, baseline: str = "pd-dahl", hidden: int = 256, action_period: int = 10) -> Path:
    """A policy.npz of the exported format with random hidden layers and a zero output layer."""
    from agents.policy_io import NumpyPolicy

    rng = np.random.default_rng(0)
    # the training defaults: 18 inputs (with the disturbance estimate) and the mismatch gate,
    # so the controller also runs its disturbance observer at every sample
    weights = [rng.normal(size=(hidden, 18)) / 4, rng.normal(size=(hidden, hidden)) / 16, np.zeros((2, hidden))]
    biases = [np.zeros(hidden), np.zeros(hidden), np.zeros(2)]
    meta = {"algo": "stand-in", "baseline": baseline, "baseline_gains": {}, "action_period": action_period,
            "residual_scale": 0.1, "torque_limit": list(TORQUE_LIMIT), "observe_disturbance": True,
            "residual_gate": 0.05}  # fmt: skip
    return NumpyPolicy(weights, biases, "relu", "tanh", metadata=meta).save(path)


def controllers(args, workdir: Path) -> tuple[dict, list[str]]:
    notes, found = [], {"pd-dahl": lambda: make_controller("pd-dahl")}
    loader = find_policy_loader()
    if loader is None:
        notes.append("pd-dahl+policy skipped: no agents.ResidualController in this tree (exported policies: the agents issue)")
    else:
        policy = Path(args.policy) if args.policy else stand_in_policy(workdir / "stand-in-policy.npz")
        label = "pd-dahl+policy" if args.policy else "pd-dahl+policy (stand-in, 2x256 MLP every 10 ms)"
        found[label] = lambda: loader(policy)
    for spec in args.controller:
        module, _, attr = spec.partition(":")
        found[spec] = getattr(importlib.import_module(module), attr)
    return found, notes


def run_one(name: str, factory, args, notes: list[str]) -> dict:
    prefix = ["chrt", "-f", str(SERVER_PRIORITY)] if args.rt else []
    controller = factory()
    with ServerProcess(["--watchdog", str(args.watchdog)], prefix=prefix) as server:
        with UdpArm(server.uri, timeout=10) as arm:
            result = run_trial(controller, arm, duration=args.duration)
    stats = result.stats
    client = stats["client"]
    return {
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
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=10.0, help="trial length, s (default 10)")
    parser.add_argument("--policy", default=None, help="a trained policy.npz (default: the stand-in)")
    parser.add_argument("--controller", action="append", default=[], metavar="module:factory", help="another controller")
    parser.add_argument("--rt", action="store_true", help="SCHED_FIFO for server and client")
    parser.add_argument("--watchdog", type=int, default=1000, help="server watchdog, periods (default 1000: measure, do not trip)")
    args = parser.parse_args(argv)
    notes = []
    if args.rt:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(CLIENT_PRIORITY))
        except (AttributeError, OSError) as exc:
            notes.append(f"--rt refused for the client ({exc}); running at normal priority")
            args.rt = False
    with tempfile.TemporaryDirectory() as tmp:
        found, more = controllers(args, Path(tmp))
        notes += more
        rows = [run_one(name, factory, args, notes) for name, factory in found.items()]
    load = os.getloadavg()
    print(f"1 kHz real time on loopback, emulator:paper, {args.duration:g} s trial, "
          f"{'SCHED_FIFO' if args.rt else 'normal priority'}; load average {load[0]:.2f} on {os.cpu_count()} CPUs\n")  # fmt: skip
    print("| controller | periods | deadline misses | misses % | jitter p50 (us) | jitter p99 (us) | jitter max (us) | overruns | late | client compute p50 / p99 (us) | compute p50 vs first row | L2_T (rad/s) |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    base = rows[0]["response_p50"] or float("nan")
    for r in rows:
        ratio = (r["response_p50"] or float("nan")) / base
        fault = "" if r["fault"] == "none" else f" (fault {r['fault']})"
        print(
            f"| {r['name']}{fault} | {r['periods']} | {r['misses']} | {r['miss_percent']:.3f} | {r['p50']:.0f} | {r['p99']:.0f} | "
            f"{r['max']:.0f} | {r['overruns']} | {r['late']} | {r['response_p50']:.0f} / {r['response_p99']:.0f} | {ratio:.2f}x | {r['l2t']:.5f} |"
        )
    aim = all(r["miss_percent"] < 0.1 and r["p99"] < 200 for r in rows)
    print(f"\naim (misses < 0.1 %, p99 jitter < 200 us): {'met' if aim else 'not met'} on this machine")
    for note in notes:
        print(f"note: {note}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
