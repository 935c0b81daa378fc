"""``dahl-gym export``: a run's deterministic actor (or an ensemble of runs) as plain arrays."""

from __future__ import annotations

import argparse

from .common import InputError, extra_needed


def add_export_parser(sub) -> None:
    p = sub.add_parser(
        "export",
        help="export a run's deterministic actor to a plain-array .npz",
        description="""Write the deterministic actor (weights, activation, observation
        normalisation, action scaling) and JSON metadata (baseline and gains, scenario, action
        period, versions) into one .npz without pickled objects, for agents.ResidualController
        (numpy only; the hardware backend).""",
    )
    p.add_argument("run", nargs="+", metavar="RUN",
                   help="training run folder (or an exported .npz); several: one ensemble file, whose action is the "
                        "members' mean (same baseline, action period, bound and observation)")  # fmt: skip
    p.add_argument("--out", required=True, metavar="POLICY.npz", help="file to write")
    p.add_argument(
        "--model", default="best", help="best (default), final, latest or a .zip in the run"
    )
    p.set_defaults(func=cmd_export)


def cmd_export(args: argparse.Namespace) -> int:
    with extra_needed():
        from agents.policy_io import EnsemblePolicy, PolicyFileError
        from agents.validation import ValidationError, load_entry
    if len(args.run) > 1 and len(set(args.run)) != len(args.run):
        raise InputError(f"an ensemble lists each run once, got {' '.join(args.run)}")
    try:
        policies = [load_entry(r, args.model) for r in args.run]
        if any(isinstance(p, EnsemblePolicy) for p in policies):
            raise InputError(
                "export takes runs or single-policy .npz files (an ensemble file is exported already)"
            )
        policy = policies[0] if len(policies) == 1 else EnsemblePolicy(policies)
    except (ValidationError, PolicyFileError) as exc:
        raise InputError(str(exc)) from None
    path = policy.save(args.out)
    m = policy.metadata
    if len(policies) == 1:
        print(
            f"exported {m['algo']} on {m['baseline']} ({m['steps']} steps, {m['model_file']}) to {path}"
        )
    else:
        print(f"exported an ensemble of {len(policies)} ({m['algo']}) on {m['baseline']} to {path}")
    return 0
