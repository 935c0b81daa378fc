"""``python -m benchmarks.env_step_ab REV_OR_DIR [--blocks B] [--control] [--quick]``: did a
change slow the envs down? This checkout's env steps beside another version's, in one run.

One live worker process per version (``PYTHONPATH`` its tree; the other version is a folder,
or a git revision written out with ``git archive``) steps the same envs with the same random
actions; the two are asked for short blocks in turn (ABBA...), each block timed in the
worker's CPU time (``time.process_time``), so that load drift on a shared machine falls on
both alike. Printed per env: the median CPU time per step of each and the median of the
per-block ratios (this / other). ``--control`` adds the same table for two workers of the
*other* version (A/A): the ratio spread that noise alone gives on this machine.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from dahl_gym.cli_options import add_flag, add_number

ROOT = Path(__file__).resolve().parents[1]

#: name -> (env id, options, num_envs (None: gym.make), env steps per block)
CASES = {
    "DahlArmTorque-v0": ("DahlArmTorque-v0", {}, None, 5000),
    "DahlArmResidual-v0": ("DahlArmResidual-v0", {}, None, 2000),
    "DahlArmResidual-v0 (observe_disturbance + residual_gate)": (
        "DahlArmResidual-v0", {"observe_disturbance": True, "residual_gate": 0.05}, None, 2000),
    "DahlArmResidual-v0, gym.make_vec 64": ("DahlArmResidual-v0", {}, 64, 20),
}  # fmt: skip


def _worker() -> None:
    """Build every case, warm it up, then answer ``CASE_INDEX STEPS`` lines with s per env step."""
    import gymnasium as gym
    import numpy as np

    import dahl_gym  # noqa: F401  (registers the ids)

    rng = np.random.default_rng(0)
    envs = []
    for env_id, options, num_envs, _ in CASES.values():
        env = (gym.make(env_id, **options) if num_envs is None
               else gym.make_vec(env_id, num_envs=num_envs, **options))  # fmt: skip
        env.reset(seed=0)
        shape = (1000, 2) if num_envs is None else (1000, num_envs, 2)
        envs.append((env, rng.uniform(-1, 1, shape).astype(np.float32), num_envs or 1))

    def block(index: int, steps: int) -> float:
        env, actions, rows = envs[index]
        start = time.process_time()
        for k in range(steps):
            _, _, terminated, truncated, _ = env.step(actions[k % len(actions)])
            if rows == 1 and (terminated or truncated):
                env.reset()
        return (time.process_time() - start) / (steps * rows)

    for index, (*_, steps) in enumerate(CASES.values()):
        block(index, max(steps // 10, 1))  # compile, caches
    print("ready", flush=True)
    for line in sys.stdin:
        index, steps = map(int, line.split())
        print(block(index, steps), flush=True)


class _Worker:
    def __init__(self, tree: Path) -> None:
        env = dict(os.environ, PYTHONPATH=str(tree))
        self.process = subprocess.Popen([sys.executable, __file__, "--worker"], cwd=tree, env=env,
                                        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)  # fmt: skip
        if self.process.stdout.readline().strip() != "ready":
            raise RuntimeError(f"the env worker of {tree} did not start (see its error above)")

    def ask(self, index: int, steps: int) -> float:
        self.process.stdin.write(f"{index} {steps}\n")
        self.process.stdin.flush()
        return float(self.process.stdout.readline())

    def close(self) -> None:
        self.process.stdin.close()
        self.process.wait()


def compare(this: Path, other: Path, blocks: int, scale: float = 1.0) -> str:
    """The Markdown table of this tree's env steps against ``other``'s, ``blocks`` blocks each."""
    workers = {"this": _Worker(this), "other": _Worker(other)}
    lines = ["| env, random actions | other: us/step | this: us/step | this / other (median) |",
             "|---|---:|---:|---:|"]  # fmt: skip
    try:
        for index, (name, (*_, steps)) in enumerate(CASES.items()):
            steps = max(int(steps * scale), 1)
            times = {"this": [], "other": []}
            for b in range(blocks):
                for who in ("this", "other") if b % 2 == 0 else ("other", "this"):
                    times[who].append(workers[who].ask(index, steps))
            ratio = statistics.median(t / o for t, o in zip(times["this"], times["other"]))
            lines.append(f"| {name} | {statistics.median(times['other']) * 1e6:.2f} | "
                         f"{statistics.median(times['this']) * 1e6:.2f} | {ratio:.3f} |")  # fmt: skip
    finally:
        for worker in workers.values():
            worker.close()
    return "\n".join(lines)


def _tree_of(rev_or_dir: str, scratch: Path) -> Path:
    """A folder as it is, or a git revision of this checkout written out into ``scratch``."""
    if Path(rev_or_dir).is_dir():
        return Path(rev_or_dir).resolve()
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", "--format=tar", rev_or_dir],
                             capture_output=True, check=False)  # fmt: skip
    if archive.returncode:
        raise SystemExit(f"env_step_ab: {rev_or_dir!r} is neither a folder nor a git revision: "
                         f"{archive.stderr.decode().strip()}")  # fmt: skip
    subprocess.run(["tar", "-x", "-C", str(scratch)], input=archive.stdout, check=True)
    return scratch


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.env_step_ab", description=__doc__)
    parser.add_argument("other", help="the version to compare with: a folder or a git revision")
    add_number(parser, "--blocks", 15, "timed blocks per env")
    add_flag(parser, "--control", "also the other version against itself (the noise level)")
    add_flag(parser, "--quick", "tiny blocks: checks that it runs")
    args = parser.parse_args(argv)
    if args.blocks < 1:
        parser.error(f"--blocks must be >= 1, got {args.blocks}")
    scale = 0.01 if args.quick else 1.0
    with tempfile.TemporaryDirectory(prefix="env_step_ab-") as scratch:
        other = _tree_of(args.other, Path(scratch))
        print(f"# env steps: this checkout ({ROOT}) / {args.other}, CPU time, "
              f"{args.blocks} interleaved blocks\n")  # fmt: skip
        print(compare(ROOT, other, args.blocks, scale))
        if args.control:
            print(f"\nControl, {args.other} against itself (noise alone):\n")
            print(compare(other, other, args.blocks, scale))
    print(f"\nLoad average {os.getloadavg()[0]:.2f} at the end, {os.cpu_count()} CPUs.")


if __name__ == "__main__":
    if sys.argv[1:] == ["--worker"]:
        _worker()
    else:
        main()
