"""The host's steal time beside a fine-tuning run's deadline misses (a shared VM's noise).

``python -m benchmarks.steal record --out steal.log`` samples ``/proc/stat`` once a second
(per CPU: steal and iowait, in clock ticks, USER_HZ = 100: one tick is 10 ms of the vCPU
taken away by the hypervisor) until stopped; start it before ``dahl-gym finetune``.

``python -m benchmarks.steal finetune RUN [RUN ...] --log steal.log`` maps each run's
episodes (``episodes.csv``, arm minutes) to wall time through its checkpoints (written at
every ``checkpoint_every`` arm s; their file times give the offset) and prints, per run,
the steal ticks of CPU ``--cpu`` (the loop's) per episode in the episodes with more than
``--burst`` deadline misses and in the others. Misses that come with steal are the host's,
not the learner's: the learner runs on the other CPU.
"""

from __future__ import annotations

import csv
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from dahl_gym.cli_options import add_number

from . import cli_parser


def record(out: Path, interval: float = 1.0) -> None:
    with open(out, "a") as fh:
        while True:
            fields = []
            with open("/proc/stat") as stat:
                for line in stat:
                    name = line.split(maxsplit=1)[0]
                    if name.startswith("cpu") and name != "cpu":
                        v = line.split()
                        fields += [name, v[8], v[5]]  # steal, iowait (ticks)
            fh.write(f"{time.time():.3f} {' '.join(fields)}\n")
            fh.flush()
            time.sleep(interval)


def load_log(path: Path, cpu: int) -> tuple[np.ndarray, np.ndarray]:
    """(t (n,) s, steal ticks of ``cpu`` in the second before each sample (n,))."""
    times, steal = [], []
    for line in Path(path).read_text().splitlines():
        parts = line.split()
        if len(parts) < 4:
            continue
        names = parts[1::3]
        if f"cpu{cpu}" not in names:
            raise ValueError(f"{path}: no cpu{cpu} column")
        i = names.index(f"cpu{cpu}")
        times.append(float(parts[0]))
        steal.append(float(parts[2 + 3 * i]))
    if len(times) < 2:
        raise ValueError(f"{path}: fewer than two samples")
    t, s = np.array(times), np.array(steal)
    return t[1:], np.diff(s)


def run_offset(run: Path) -> float:
    """Wall time (s since the epoch) minus arm time (s) of ``run``, from its checkpoints."""
    config = json.loads((run / "config.json").read_text())
    every = float(config["checkpoint_every"])
    files = sorted((run / "checkpoints").glob("ft_*_steps.zip"), key=os.path.getmtime)
    if not files:
        raise ValueError(f"{run}: no checkpoints to place its episodes in wall time")
    wall = np.array([os.path.getmtime(f) for f in files])
    return float(np.median(wall - every * np.arange(1, len(files) + 1)))


def finetune_table(runs, log: Path, cpu: int, burst: int) -> str:
    t, steal = load_log(log, cpu)
    lines = [f"| run | episodes with > {burst} misses | their steal (ms / episode) | other episodes | their steal (ms / episode) | "
             f"steal in the run (s) |", "|---|---:|---:|---:|---:|---:|"]  # fmt: skip
    for run in map(Path, runs):
        off = run_offset(run)
        with open(run / "episodes.csv") as fh:
            episodes = list(csv.DictReader(fh))
        groups: dict[bool, list[float]] = {True: [], False: []}
        for e in episodes:
            a, b = float(e["start_min"]) * 60 + off, float(e["end_min"]) * 60 + off
            groups[int(e["misses"]) > burst].append(10.0 * steal[(t >= a) & (t < b)].sum())
        end = float(episodes[-1]["end_min"]) * 60 + off if episodes else off
        inside = (t >= off) & (t < end)
        if not inside.any():
            raise ValueError(f"{run}: the steal log does not cover this run")
        mean = lambda v: f"{np.mean(v):.1f}" if v else "n/a"  # noqa: E731
        lines.append(f"| {run.parent.name}/{run.name} | {len(groups[True])} | {mean(groups[True])} | {len(groups[False])} | "
                     f"{mean(groups[False])} | {steal[inside].sum() / 100:.2f} |")  # fmt: skip
    return "\n".join(lines)


def main(argv=None) -> int:
    p = cli_parser("benchmarks.steal", __doc__)
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record", help="sample /proc/stat every second into --out until stopped")
    r.add_argument("--out", required=True)
    f = sub.add_parser(
        "finetune", help="steal time in the fine-tuning runs' episodes with and without miss bursts"
    )
    f.add_argument("runs", nargs="+")
    f.add_argument("--log", required=True)
    add_number(f, "--cpu", 0, "the loop's CPU")
    add_number(f, "--burst", 30, "an episode with more misses than this is a burst")
    args = p.parse_args(argv)
    try:
        if args.cmd == "record":
            record(Path(args.out))
        else:
            print(finetune_table(args.runs, Path(args.log), args.cpu, args.burst))
    except KeyboardInterrupt:
        return 0
    except (OSError, ValueError, KeyError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
