"""``dahl-gym evaluate``: baselines and policies on scenarios over seeds."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .common import MODEL_SUFFIXES, InputError, atomic_write_text, model_arg
from .run import add_dob_arguments, dob_arguments


def add_evaluate_parser(sub) -> None:
    from dahl_gym.cli_options import add_flag, add_number, add_string

    p = sub.add_parser(
        "evaluate",
        help="compare the baselines and residual policies on scenarios over seeds",
        description="""Run the four baselines (--baselines) and each policy (a run folder or an
        exported .npz; --group A,B,C pools several runs, e.g. training seeds, into one row) on the
        paper trajectory of each scenario for --seeds seeds, all through the same trial loop.
        Prints a Markdown table (mean L2_T with 95 % CI; beside it the torque's smoothness per
        joint: dtau RMS, the RMS of the applied torque's sample-to-sample change in Nm per 1 ms
        sample, and the share of the torque's power above 50 Hz; peaks per joint, RMS torque,
        change against the base controller), writes evaluation.json, evaluation.md, Fig. 10-style
        bars and error histories to --out, named by each scenario's name (a scenario file's name,
        not its path). Scenario lab-matched = lab with the model's friction.""",
    )
    p.add_argument("policies", nargs="*", metavar="RUN|POLICY.npz", help="policies, one row each")
    p.add_argument(
        "--group",
        dest="policy_group",
        action="append",
        default=[],
        metavar="A,B,...",
        help="several runs/npz pooled into one row (sample i uses run i mod n)",
    )
    add_string(p, "--scenarios", "lab,paper", "comma-separated")
    add_number(p, "--seeds", 5, "seeds per entry")
    p.add_argument(
        "--baselines", default="id-static,id-dahl,pd-static,pd-dahl", help="baselines to include"
    )
    add_flag(p, "--no-baselines", "only the policies (and their bases, for the change)")
    p.add_argument(
        "--model",
        default="best",
        help="for run folders: best (default), final, latest or a .zip; a "
        "MODEL.yaml (dahl-gym identify) instead gives the baselines that identified model",
    )
    p.add_argument(
        "--backend",
        metavar="udp://HOST:PORT",
        help="also evaluate on this arm (a `dahl-gym serve` emulator or real arm), one trial per seed",
    )
    add_number(p, "--timeout", 20.0, "--backend: s to wait for the arm side")
    add_string(p, "--out", "runs/evaluate", "output folder", metavar="DIR")
    add_dob_arguments(p)
    p.set_defaults(func=cmd_evaluate)


def cmd_evaluate(args: argparse.Namespace) -> int:
    """Baselines and policies on scenarios over seeds: L2_T (mean, 95 % CI) and beside it the
    torque's smoothness per joint (RMS of the applied torque's sample-to-sample change, Nm per
    1 ms sample; share of its power above 50 Hz), peaks, RMS torque, change vs the base;
    outputs named by each scenario's name. A file that is not a policy export is exit 2."""
    from agents import evaluation
    from dahl_gym import ArmError

    entries = _entries(args)
    scenarios = _scenarios(args)
    arm = None
    try:
        if args.backend:
            arm = _open_backend(args)
            scenarios.append(arm)
        result = evaluation.evaluate(entries, scenarios, seeds=args.seeds)
    except ArmError as exc:
        print(f"dahl-gym evaluate: error: {exc}", file=sys.stderr)
        return 1
    finally:
        if arm is not None:
            arm.close()
    table, gaps = evaluation.table_and_gaps(result)
    print(table)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "evaluation.json", evaluation.to_json(result | {"gap_closure": gaps}))
    atomic_write_text(out / "evaluation.md", table)
    figs = evaluation.write_figures(result, out)
    print(f"wrote {out / 'evaluation.json'}, evaluation.md and {len(figs)} figures to {out}/")
    return 0


def _entries(args: argparse.Namespace) -> list:
    """The baselines' and the policies' entries, with distinct labels (bad input: InputError)."""
    from agents.evaluation import baseline_entries, policy_entry
    from agents.policy_io import PolicyFileError

    baselines = [] if args.no_baselines else args.baselines.split(",")
    if str(args.model).lower().endswith(MODEL_SUFFIXES):  # an identified model, not a checkpoint
        args.model_file, args.model = args.model, "best"
    base_model = model_arg(args)
    dob = dob_arguments(args, InputError)
    try:
        entries = baseline_entries(baselines, model=base_model, dob=dob)
        groups = args.policy_group or []
        for path in args.policies:
            groups.append([path])
        for group in groups:
            paths = group if isinstance(group, list) else group.split(",")
            entries.append(policy_entry(paths, which=args.model))
    except (PolicyFileError, FileNotFoundError, ValueError) as exc:
        raise InputError(str(exc)) from None
    labels = [e.label for e in entries]
    for i, e in enumerate(entries):  # distinct labels for several policies on one baseline
        if labels.count(e.label) > 1:
            e.label = f"{e.label} #{labels[: i + 1].count(e.label)}"
    return entries


def _scenarios(args: argparse.Namespace) -> list:
    """--scenarios, each checked to resolve (an unknown one: InputError)."""
    from dahl_gym.scenarios import get_scenario

    scenarios = args.scenarios.split(",")
    for name in scenarios:
        try:
            get_scenario(name)
        except ValueError as exc:
            raise InputError(f"--scenarios: {exc}") from None
    return scenarios


def _open_backend(args: argparse.Namespace):
    """The arm of --backend udp://HOST:PORT (a bad address: InputError; no arm: ArmError)."""
    from dahl_gym import open_arm

    if not args.backend.startswith("udp://"):
        raise InputError(
            f"--backend must be udp://HOST:PORT (the simulated scenarios are --scenarios), got {args.backend!r}"
        )
    try:
        return open_arm(args.backend, timeout=args.timeout)
    except (ValueError, OSError) as exc:
        raise InputError(f"--backend: {exc}") from None
