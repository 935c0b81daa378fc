"""``dahl-gym check``: the env sanity suite (exit 1 on a failure or a skip, 2 on bad input)."""

from __future__ import annotations

import argparse
import sys

from dahl_gym.cli_options import add_flag

from .common import InputError


def add_check_parser(sub) -> None:
    p = sub.add_parser(
        "check",
        help="run the environment sanity suite on registered env ids",
        description="""For each id (default: every id in dahl_gym.ENV_IDS): Gymnasium's check_env
        on the unwrapped env (warnings are errors), SB3's check_env, seeded determinism, single vs
        vector equivalence, zero residual equals the baseline's run_trial exactly, finite outputs
        under random actions, the return maps to info['l2t'], seeds honoured, episodes exactly the
        horizon long, the residual within its bound, the observation responding to the state.
        Prints a report; exit code 0 when every check passed, 1 if any check fails or could not run
        (SKIP) unless --allow-skip (checks that do not apply to an id are N/A), 2 on bad input (an
        unknown id, check or scenario; nothing is run).""",
    )
    p.add_argument(
        "ids", nargs="*", metavar="ID", help="env ids (default: all registered arm envs)"
    )
    p.add_argument(
        "--scenario",
        metavar="NAME|FILE",
        help="scenario for every env (default: the id's)",
    )
    p.add_argument("--only", metavar="CHECK[,CHECK]", help="run only these checks")
    add_flag(p, "--allow-skip", "exit 0 when checks were skipped (could not run) and none failed")
    p.set_defaults(func=cmd_check)


def cmd_check(args: argparse.Namespace) -> int:
    """Run the env sanity suite (dahl_gym.envs.checks); exit 1 if a check fails or was skipped
    (a check that could not run is not a pass) unless --allow-skip."""
    import gymnasium as gym

    from dahl_gym import ENV_IDS
    from dahl_gym.envs.checks import CHECKS, format_report, run_checks, suite_passed

    env_ids = args.ids or list(ENV_IDS)
    unknown = [i for i in env_ids if i not in gym.registry]
    if unknown:
        raise InputError(f"unknown env id {unknown[0]!r}; registered arm ids: {', '.join(ENV_IDS)}")
    checks = args.only.split(",") if args.only else None
    if checks and [c for c in checks if c not in CHECKS]:
        raise InputError(f"--only: unknown check; valid names: {', '.join(CHECKS)}")
    kwargs = {}
    if args.scenario:
        from dahl_gym.scenarios import get_scenario

        try:
            kwargs["scenario"] = get_scenario(args.scenario)
        except ValueError as exc:
            raise InputError(f"--scenario: {exc}") from None
    results = run_checks(env_ids, checks=checks, **kwargs)
    print(format_report(results))
    if any(r.status == "skip" for r in results) and not args.allow_skip:
        print(
            "a skipped check could not run and counts as not passed; pass --allow-skip to accept skips",
            file=sys.stderr,
        )
    return 0 if suite_passed(results, allow_skip=args.allow_skip) else 1
