"""The loop's deadline misses with the other CPU idle and busy, in one run: the platform's
own share of fine-tuning's "misses within 1.5x of the loop without the learner".

Fine-tuning on the real-time emulator puts the 1 kHz loop (server and actor at SCHED_FIFO)
on one CPU and the learner on the other. If the loop misses more while the learner works,
is it the learner's doing, or does any work on the other CPU cost the loop deadlines on this
machine (a VM's vCPUs share the host)? This benchmark answers the second question with no
learner at all: it runs ``dahl-gym serve`` (the emulator of the paper's arm, real time,
pinned to ``--loop-cpu`` at SCHED_FIFO ``--server-priority``) and pd-dahl on the paper
trajectory from this process (the same CPU, SCHED_FIFO ``--client-priority``) for
``--minutes``, and cycles ``--slice``-second slices of the other CPU (``--load-cpu``):

* ``idle``: nothing runs there;
* ``spin``: a Python loop that only burns the CPU (no memory traffic, no system calls);
* ``torch``: gradient steps of SAC's default size (actor and two critics of 2 x 256, Adam,
  batch 256, one thread), the learner's kind of work without its process or its data.

Each load is a subprocess, stopped (SIGSTOP) outside its slices, so the conditions
interleave finely and see the same host. A miss is what fine-tuning books: a period whose
torque the arm side held, or a measurement passed over. Printed: per condition the
periods, misses, rate, the ratio to ``idle`` with its exact 95 % interval
(:func:`agents.finetune.report.rate_ratio_interval`), and the host's steal time on the
loop's CPU in those slices (``/proc/stat``, 10 ms ticks).

    python -m benchmarks.coupling [--minutes 10] [--slice 5] [--load spin,torch]
        [--loop-cpu 0 --load-cpu 1] [--server-priority 60 --client-priority 50]

Timings are the machine's: run it with the machine otherwise idle, and read the ratios
(measured in one run), not the absolute rates.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time

from dahl_gym.arm import MEAS_HELD
from dahl_gym.cli_options import add_number
from dahl_gym.params import SAMPLE_PERIOD
from dahl_gym.runner import LoopCallback

from . import cli_parser

LOADS = {
    "spin": "while True:\n    t0 = time.perf_counter()\n    while time.perf_counter() - t0 < BUSY:\n        pass\n    REST\n",
    "torch": (
        "import torch\n"
        "torch.set_num_threads(1)\n"
        "def mlp(i, o):\n"
        "    return torch.nn.Sequential(torch.nn.Linear(i, 256), torch.nn.ReLU(), torch.nn.Linear(256, 256), torch.nn.ReLU(), torch.nn.Linear(256, o))\n"
        "actor, q1, q2 = mlp(18, 4), mlp(20, 1), mlp(20, 1)\n"
        "opt = torch.optim.Adam([*actor.parameters(), *q1.parameters(), *q2.parameters()], lr=3e-4)\n"
        "READY\n"
        "while True:\n"
        "    obs = torch.randn(256, 18)\n"
        "    act = torch.tanh(actor(obs)[:, :2])\n"
        "    x = torch.cat([obs, act], 1)\n"
        "    loss = (q1(x) - 1).pow(2).mean() + (q2(x) - 1).pow(2).mean() - q1(x).mean()\n"
        "    opt.zero_grad()\n"
        "    loss.backward()\n"
        "    opt.step()\n"
        "    REST\n"
    ),
}
#: s per busy stretch of a duty-cycled spin (``spin@0.8``: 8 ms busy, 2 ms asleep)
SPIN_CYCLE = 0.010


def parse_load(spec: str) -> tuple[str, float]:
    """``"torch"`` -> ("torch", 1.0); ``"spin@0.8"`` -> ("spin", 0.8): the load busy 80 % of
    the time (spin: 8 ms of every 10 ms; torch: after each gradient step of t s, t/4 s asleep)."""
    kind, _, duty = spec.partition("@")
    if kind not in LOADS:
        raise ValueError(
            f"unknown load {spec!r}: choose from {', '.join(LOADS)} (with an optional @DUTY, e.g. spin@0.8)"
        )
    try:
        d = float(duty) if duty else 1.0
    except ValueError:
        raise ValueError(f"load {spec!r}: the duty after '@' must be a number in (0, 1]") from None
    if not (0.0 < d <= 1.0):
        raise ValueError(f"load {spec!r}: the duty must be in (0, 1], got {d}")
    return kind, d


def _load_code(spec: str, cpu: int) -> str:
    kind, duty = parse_load(spec)
    body = LOADS[kind]
    ready = "print('ready', flush=True)\n"
    body = body.replace("READY\n", ready) if "READY\n" in body else ready + body
    if kind == "spin":
        body = body.replace("BUSY", repr(SPIN_CYCLE * duty))
        rest = f"time.sleep({SPIN_CYCLE * (1 - duty)!r})" if duty < 1 else "pass"
    else:  # asleep for (1 - duty) / duty of the step just taken
        body = body.replace("while True:\n", "while True:\n    t0 = time.perf_counter()\n", 1)
        rest = (
            f"time.sleep((time.perf_counter() - t0) * {(1 - duty) / duty!r})"
            if duty < 1
            else "pass"
        )
    body = body.replace("REST", rest)
    return f"import os, time\nos.sched_setaffinity(0, {{{cpu}}})\n" + body


def start_load(spec: str, cpu: int, code: str | None = None) -> subprocess.Popen:
    """The load ``spec`` (``kind[@duty]``) on CPU ``cpu``, started, ready, then stopped
    (SIGSTOP); RuntimeError with the load's last line of stderr if it exits before it is
    ready. ``code``: the load's program, if not the one ``spec`` names (tests)."""
    code = _load_code(spec, cpu) if code is None else code
    proc = subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    line = proc.stdout.readline()  # "ready", or "" once the load has exited
    if line.strip() != "ready":
        proc.kill()
        err = proc.stderr.read()
        proc.wait()
        raise RuntimeError(
            f"the {spec!r} load did not start: {(err.strip().splitlines() or ['no output'])[-1]}"
        )
    proc.send_signal(signal.SIGSTOP)
    return proc


def steal_ticks(cpu: int) -> int:
    """The host's steal time on CPU ``cpu`` so far (USER_HZ ticks, 10 ms)."""
    with open("/proc/stat") as fh:
        for line in fh:
            if line.startswith(f"cpu{cpu} "):
                return int(line.split()[8])
    return 0


class _Slices(LoopCallback):
    """The benchmark on the one loop: per sample, switch the other CPU's load at each slice's
    start and book the periods and misses of the slice's condition (as fine-tuning books them)."""

    def __init__(self, order, procs, counts, slice_periods, loop_cpu, minutes, dt, progress):
        self.order, self.procs, self.counts = order, procs, counts
        self.slice_periods = slice_periods
        self.loop_cpu, self.minutes, self.dt, self.progress = loop_cpu, minutes, dt, progress
        self.last, self.current, self.steal_at = -1, None, steal_ticks(loop_cpu)
        self.next_report = time.monotonic() + 60

    def _on_step(self, k: int, cur) -> bool:
        condition = self.order[(k // self.slice_periods) % len(self.order)]
        if condition != self.current:  # a slice starts: the other CPU's load changes now
            if self.current is not None:
                now = steal_ticks(self.loop_cpu)
                self.counts[self.current]["steal"] += now - self.steal_at
                self.steal_at = now
                if self.current in self.procs:
                    self.procs[self.current].send_signal(signal.SIGSTOP)
            if condition in self.procs:
                self.procs[condition].send_signal(signal.SIGCONT)
            self.counts[condition]["slices"] += 1
            self.current = condition
        if k != self.last:
            gap = k - self.last - 1 if self.last >= 0 else 0
            c = self.counts[condition]
            c["periods"] += 1 + gap
            c["misses"] += gap + (1 if k > 0 and cur.flags[0] & MEAS_HELD else 0)
            self.last = k
        if self.progress and k % 1000 == 0 and time.monotonic() > self.next_report:
            self.next_report += 60
            done = ", ".join(f"{n} {v['misses']}/{v['periods']}" for n, v in self.counts.items())
            minutes = f"{k * self.dt / 60:.0f} of {self.minutes:g} min"
            print(f"coupling: {minutes}; misses {done}", file=sys.stderr, flush=True)
        return True


def run(minutes: float, slice_s: float, loads: list[str], loop_cpu: int, load_cpu: int, server_priority: int,
        client_priority: int, progress: bool = True) -> tuple[dict[str, dict], dict, list[str]]:  # fmt: skip
    """``({condition: {slices, periods, misses, steal}}, the arm side's stats, notes)``."""
    from baselines import make_controller
    from dahl_gym.hardware import UdpArm
    from dahl_gym.hardware.launch import ServerProcess
    from dahl_gym.runner import run_trial

    notes: list[str] = []
    dt = SAMPLE_PERIOD
    steps = int(round(minutes * 60 / dt))
    slice_periods = int(round(slice_s / dt))
    procs: dict[str, subprocess.Popen] = {}
    affinity, policy, param = (
        os.sched_getaffinity(0),
        os.sched_getscheduler(0),
        os.sched_getparam(0),
    )
    try:
        for kind in loads:
            try:
                procs[kind] = start_load(kind, load_cpu)
            except RuntimeError as exc:
                notes.append(f"{exc}: the {kind!r} slices are left out")
        order = ["idle", *procs]
        counts = {c: {"slices": 0, "periods": 0, "misses": 0, "steal": 0} for c in order}
        os.sched_setaffinity(0, {loop_cpu})  # both put back at the end (the caller may be a test)
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(client_priority))
        except (AttributeError, OSError) as exc:
            notes.append(f"SCHED_FIFO refused for the client ({exc}): it runs at normal priority")
        slices = _Slices(order, procs, counts, slice_periods, loop_cpu, minutes, dt, progress)
        server_args = [
            "--cpu",
            str(loop_cpu),
            "--rt-priority",
            str(server_priority),
            "--watchdog",
            "1000",
            "--miss-ratio-limit",
            "off",
        ]
        with ServerProcess(server_args) as server, UdpArm(server.uri, timeout=10) as arm:
            controller = make_controller("pd-dahl")
            trial = run_trial(controller, arm, duration=steps * dt, seed=0, callback=slices)
            stats = trial.stats
        counts[slices.current]["steal"] += steal_ticks(loop_cpu) - slices.steal_at
    finally:
        for proc in procs.values():
            proc.send_signal(signal.SIGCONT)
            proc.kill()
            proc.wait()
        os.sched_setscheduler(0, policy, param)
        os.sched_setaffinity(0, affinity)
    return counts, stats, notes


def format_table(counts: dict[str, dict]) -> str:
    from agents.finetune.report import ratio_text

    idle = counts["idle"]
    lines = ["| other CPU | slices | periods | misses | rate (%) | against idle [95 % interval] | steal on the loop's CPU (s) |",
             "|---|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
    for name, c in counts.items():
        rate = 100.0 * c["misses"] / c["periods"] if c["periods"] else math.nan
        ratio = (
            "1"
            if name == "idle"
            else ratio_text(c["misses"], c["periods"], idle["misses"], idle["periods"])
        )
        lines.append(
            f"| {name} | {c['slices']} | {c['periods']} | {c['misses']} | {rate:.4f} | {ratio} | {c['steal'] / 100:.2f} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = cli_parser("benchmarks.coupling", __doc__)
    add_number(parser, "--minutes", 10.0, "length of the run, min")
    add_number(parser, "--slice", 5.0, "s per slice of one condition")
    parser.add_argument(
        "--load",
        default="spin,torch",
        help="loads on the other CPU, comma-separated: spin, torch, each with an optional @DUTY (busy share, e.g. torch@0.8; default: spin,torch)",
    )
    add_number(parser, "--loop-cpu", 0, "the loop's CPU: server and client")
    add_number(parser, "--load-cpu", 1, "the other CPU, where the loads run")
    add_number(parser, "--server-priority", 60, "the server's SCHED_FIFO priority")
    add_number(parser, "--client-priority", 50, "the client's SCHED_FIFO priority")
    args = parser.parse_args(argv)
    loads = [s.strip() for s in args.load.split(",") if s.strip()]
    for spec in loads:
        try:
            parse_load(spec)
        except ValueError as exc:
            parser.error(str(exc))
    if len(set(loads)) != len(loads):
        parser.error(f"--load names a load twice: {args.load}")
    if not (args.minutes > 0 and math.isfinite(args.minutes)):
        parser.error(f"--minutes must be > 0, got {args.minutes}")
    if not (args.slice >= 0.01 and math.isfinite(args.slice)) or args.slice * 1000 != round(
        args.slice * 1000
    ):
        parser.error(f"--slice must be a whole number of ms >= 0.01 s, got {args.slice}")
    cpus = os.sched_getaffinity(0)
    for name in ("loop_cpu", "load_cpu"):
        if getattr(args, name) not in cpus:
            parser.error(
                f"--{name.replace('_', '-')} {getattr(args, name)} is not one of this process's CPUs {sorted(cpus)}"
            )
    if args.loop_cpu == args.load_cpu:
        parser.error("--loop-cpu and --load-cpu must differ")
    counts, stats, notes = run(
        args.minutes,
        args.slice,
        loads,
        args.loop_cpu,
        args.load_cpu,
        args.server_priority,
        args.client_priority,
    )
    print(format_table(counts))
    print(f"\nthe arm side: {stats.get('periods')} periods, {stats.get('deadline_misses')} deadline misses, "
          f"{stats.get('late_commands')} late, jitter p99/max {stats.get('jitter_p99_us')}/{stats.get('jitter_max_us')} us, fault {stats.get('fault')}")  # fmt: skip
    for note in notes:
        print(f"note: {note}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
