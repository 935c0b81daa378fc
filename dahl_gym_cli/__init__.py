"""The ``dahl-gym`` command line: the one package that ties ``dahl_gym``, ``baselines`` and
``agents`` together (none of them imports it; docs/architecture.md).

    dahl-gym reproduce [--scenario NAME|FILE] [--out DIR]   the four-controller comparison
    dahl-gym simulate --torque IN.csv --out OUT.csv   open-loop replay of a torque log
    dahl-gym check [ID ...] [--allow-skip]            the env sanity suite (exit 1 on failure or skip, 2 on bad input)
    dahl-gym serve [--driver emulator] [--mode realtime|lockstep]   the arm side of the hardware link
    dahl-gym run --backend sim|udp://HOST:PORT [--controller NAME]  the paper's trial on a backend
    dahl-gym train --baseline pd-dahl --algo sac --out runs/NAME    train a residual policy (extra rl)
    dahl-gym evaluate [RUN|POLICY.npz ...] [--scenarios lab,paper]  baselines and policies, over seeds
    dahl-gym export runs/NAME --out policy.npz                      the deterministic actor as plain arrays
    dahl-gym export RUN RUN ... --out ens.npz                       an ensemble of runs (their mean action)
    dahl-gym validate RUN|POLICY.npz [--ensemble A,B,...]           L2_T on the runs' validation set
    dahl-gym sweep CONFIG [--ray ADDRESS]                           seeds x baselines x algos x scenarios
    dahl-gym curves RUN [RUN ...] [--out FIG.png]                   learning curves (validation, report rigs)
    dahl-gym identify --backend sim|udp://HOST:PORT --out my_arm/   identify an arm's model (or --log FILE.csv)
    dahl-gym tune-classical --model my_arm/model.yaml               tune pd-dahl+dob on validation rigs (its dob: section)
    dahl-gym tune --backend udp://HOST:PORT --out DIR               identify, tune, learn, accept, deploy (extra rl)

``--model my_arm/model.yaml`` on reproduce, run, evaluate and train gives the baselines an
identified model instead of the paper's (docs/identification.md).

Exit codes: 0 success, 2 bad input (a message names the problem; no output written).
"""

from __future__ import annotations

import argparse
import sys

from .check import add_check_parser
from .common import InputError
from .curves import add_curves_parser
from .doctor import add_doctor_parser
from .evaluate import add_evaluate_parser
from .export import add_export_parser
from .finetune import add_finetune_parser
from .identify import add_identify_parser
from .reproduce import add_reproduce_parser
from .run import add_run_parser
from .serve import add_serve_parser
from .simulate import add_simulate_parser
from .sweep import add_sweep_parser
from .train import add_train_parser
from .tune import add_tune_parser
from .tune_classical import add_tune_classical_parser
from .validate import add_validate_parser

# One module a subcommand; this order is the order of `dahl-gym --help`.
SUBCOMMANDS = (
    add_reproduce_parser,
    add_simulate_parser,
    add_check_parser,
    add_serve_parser,
    add_run_parser,
    add_train_parser,
    add_evaluate_parser,
    add_export_parser,
    add_validate_parser,
    add_sweep_parser,
    add_curves_parser,
    add_identify_parser,
    add_finetune_parser,
    add_tune_classical_parser,
    add_tune_parser,
    add_doctor_parser,
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dahl-gym",
        description="Velocity control of a 2-DOF direct-drive arm with Dahl joint friction "
        "(Moreno, Kelly & Campa 2003): simulator, the paper's four controllers, and tools.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for add_parser in SUBCOMMANDS:
        add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except InputError as exc:
        print(f"dahl-gym {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except (ValueError, TypeError) as exc:
        print(f"dahl-gym {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # e.g. a second Ctrl-C while train saves its checkpoint: no traceback
        print(f"\ndahl-gym {args.command}: interrupted", file=sys.stderr)
        return 130
