"""``dahl-gym sweep``: seeds x baselines x algorithms x scenarios, then their evaluation."""

from __future__ import annotations

import argparse

from dahl_gym.cli_options import add_flag

from .common import InputError


def add_sweep_parser(sub) -> None:
    p = sub.add_parser(
        "sweep",
        help="train seeds x baselines x algorithms x scenarios, then evaluate them",
        description="""Run the jobs of a sweep CONFIG (YAML, see docs/agents.md) on a local process
        pool, or as Ray tasks on an existing cluster with --ray ADDRESS, then write the evaluation
        table to its out folder. One line per job start and finish with the sweep's ETA. A rerun
        skips finished jobs and resumes interrupted ones from their newest checkpoint with the rest
        of their wall-clock budget. Ctrl-C: the running jobs save a checkpoint and stop, no new one
        starts (exit 130); a second Ctrl-C quits at once.""",
    )
    p.add_argument("config", metavar="CONFIG", help="sweep YAML")
    p.add_argument("--ray", metavar="ADDRESS", help="Ray cluster address (e.g. 127.0.0.1:6379)")
    p.add_argument("--workers", type=int, help="local pool size (default: the config's)")
    p.add_argument("--out", metavar="DIR", help="override the config's out folder")
    add_flag(p, "--force", "re-run finished jobs")
    add_flag(
        p,
        "--keep-buffer",
        "keep finished runs' replay buffers (default: deleted once a run finishes)",
    )
    p.set_defaults(func=cmd_sweep)


def cmd_sweep(args: argparse.Namespace) -> int:
    """Train the sweep's jobs, then evaluate; exit 130 after Ctrl-C (checkpoints saved, a rerun resumes)."""
    from agents.sweep import SweepConfigError, SweepInterrupted, load_config, run_sweep

    try:
        config = load_config(args.config)
    except SweepConfigError as exc:
        raise InputError(str(exc)) from None
    if args.out:
        config["out"] = args.out
    if args.workers is not None:
        config["workers"] = args.workers
    if args.keep_buffer:
        config["keep_buffer"] = True
    try:
        run_sweep(config, ray_address=args.ray, force=args.force)
    except SweepInterrupted:
        return 130
    except RuntimeError as exc:
        raise InputError(str(exc)) from None
    return 0
