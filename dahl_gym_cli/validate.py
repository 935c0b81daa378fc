"""``dahl-gym validate``: policies scored on the validation set their runs chose on."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from .common import InputError, atomic_write_text, extra_needed


def add_validate_parser(sub) -> None:
    p = sub.add_parser(
        "validate",
        help="score policies on the validation set their runs chose on (never a test rig)",
        description="""Score each policy (a run folder, an exported .npz or ensemble) and
        --ensemble A,B,... groups (the members' mean action) on the validation set of their
        training runs, rebuilt from each run's config.json: eval_episodes rigs of the eval scenario
        seeded eval_seed + i, on held-out family references. Prints mean L2_T (rad/s), the mean
        per-row ratio to the baseline (zero residual) and joint 1's torque-change ratio; --out
        writes the rows as JSON. For choices made after training.""",
    )
    p.add_argument("policies", nargs="*", metavar="RUN|POLICY.npz", help="policies, one row each")
    p.add_argument(
        "--ensemble",
        action="append",
        default=[],
        metavar="A,B,...",
        help="runs/npz averaged into one ensemble row (repeatable)",
    )
    p.add_argument(
        "--model", default="best", help="for run folders: best (default), final, latest or a .zip"
    )
    p.add_argument("--out", metavar="FILE.json", help="also write the results here")
    p.set_defaults(func=cmd_validate)


def cmd_validate(args: argparse.Namespace) -> int:
    """Score policies on the validation set their runs chose on (agents/validation.py)."""
    with extra_needed():
        from agents.policy_io import EnsemblePolicy, PolicyFileError
        from agents.validation import ValidationError, format_results, load_entry, validate
    entries: list[tuple[str, object]] = []
    try:
        for source in args.policies:
            entries.append((source, load_entry(source, args.model)))
        for group in args.ensemble:
            members = [m.strip() for m in group.split(",") if m.strip()]
            policy = EnsemblePolicy([load_entry(m, args.model) for m in members])
            entries.append((f"ensemble of {len(members)} ({policy.metadata['algo']})", policy))
        if not entries:
            raise InputError(
                "nothing to validate: give policies (run folders or .npz) or --ensemble A,B,..."
            )
        results = [(label, validate(policy)) for label, policy in entries]
    except (ValidationError, PolicyFileError) as exc:
        raise InputError(str(exc)) from None
    table = format_results(results)
    print(table, end="")
    if args.out:
        out = Path(args.out)
        atomic_write_text(
            out, json.dumps([{"policy": label, **r} for label, r in results], indent=1) + "\n"
        )
        print(f"wrote {out}")
    return 0
