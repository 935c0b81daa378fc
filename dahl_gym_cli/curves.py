"""``dahl-gym curves``: learning curves of training runs (agents.curves)."""

from __future__ import annotations

import argparse

from .common import InputError


def add_curves_parser(sub) -> None:
    p = sub.add_parser(
        "curves",
        help="learning curves of training runs: validation L2_T vs wall clock and env steps, one line per algorithm",
        description="""Draw L2_T on the validation set against wall-clock minutes and env steps
        (one line per algorithm, the seeds' band, the baseline and +dob levels) and, for runs
        trained with --report-scenarios, the test rig's L2_T of the model chosen on validation;
        print the minutes each algorithm takes to reach the +dob level and -70 % on the report
        scenarios. RUN: a run folder, or a folder of runs (a sweep's out).""",
    )
    p.add_argument(
        "runs", nargs="+", metavar="RUN", help="training run folders (or folders holding runs)"
    )
    p.add_argument("--out", metavar="FIG.png",
                   help="figure path (default: curves.png in the run, or the runs' common folder); the report "
                        "scenarios' figures go beside it as FIG_report_NAME.png")  # fmt: skip
    p.set_defaults(func=cmd_curves)


def cmd_curves(args: argparse.Namespace) -> int:
    """Learning curves of training runs (agents.curves); exit 2 for a folder that is not a run."""
    from agents.curves import CurvesError, curves

    try:
        result = curves(args.runs, args.out)
    except CurvesError as exc:
        raise InputError(str(exc)) from None
    print("\n".join(result.lines))
    return 0
