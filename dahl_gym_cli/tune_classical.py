"""``dahl-gym tune-classical``: choose the classical reference's observer and update period
(K_O, K_F, P of ``pd-dahl+dob``) on validation rigs and write them into a model file's
``dob:`` section (:mod:`agents.tuning`, docs/classical.md). Bad input exits with code 2
before anything is written; the model file is replaced atomically.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .common import add_no_progress_option


def add_tune_classical_parser(sub) -> None:
    from agents.tuning import (
        CHATTER_BUDGET,
        COARSE_BANDWIDTHS,
        PERIODS,
        VALIDATION_DURATION,
        VALIDATION_ROWS,
    )
    from dahl_gym.cli_options import add_number, add_string

    p = sub.add_parser(
        "tune-classical",
        help="tune pd-dahl+dob's observer (K_O, K_F) and update period P on validation rigs; write the model's dob: section",
        description="""Choose K_O, K_F and P of pd-dahl+dob by the documented rule
        (docs/classical.md): the lowest mean L2_T on validation rows of --scenario (held-out family
        references, never the paper trajectory) among candidates whose joint-1 torque change (dtau1
        RMS) stays within --chatter-budget x pd-dahl's on every row. Writes the choice and the
        candidate table into the model file's dob: section (--out; default: the --model file
        itself), which make_controller('pd-dahl+dob', model=FILE), run/evaluate --model and
        training with --model then use.""",
    )
    p.add_argument("--model", default="nominal", metavar="MODEL.yaml|nominal",
                   help="the controllers' model: an identified arm's model.yaml (dahl-gym identify) or nominal (the "
                        "paper's; default)")  # fmt: skip
    add_string(
        p,
        "--scenario",
        "randomized",
        "the validation rigs: a scenario name or file",
        note=", the training ranges",
        metavar="NAME|FILE",
    )
    p.add_argument(
        "--out",
        metavar="MODEL.yaml",
        help="model file to write (default: the --model file; required with --model nominal)",
    )
    add_number(p, "--rows", VALIDATION_ROWS, "validation rows")
    add_number(p, "--duration", VALIDATION_DURATION, "s per validation episode")
    add_number(p, "--chatter-budget", CHATTER_BUDGET, "dtau1 at most this x pd-dahl's on every row")
    add_string(
        p,
        "--bandwidths",
        ",".join(f"{k:g}" for k in COARSE_BANDWIDTHS),
        "stage 1's bandwidths K = K_O = K_F, 1/s",
        metavar="K,K,...",
    )
    add_string(
        p,
        "--periods",
        ",".join(str(k) for k in PERIODS),
        "update periods tried, samples of 1 ms dividing 10",
        metavar="P,P,...",
    )
    add_number(p, "--refine", 2, "local-search stages after stage 1")
    p.add_argument(
        "--seed",
        type=int,
        help="first validation row's seed (default: the validation set's)",
    )
    p.add_argument(
        "--json",
        metavar="FILE.json",
        help="also write the whole tuning (candidates) here",
    )
    add_no_progress_option(p)
    p.set_defaults(func=cmd_tune_classical)


def cmd_tune_classical(args: argparse.Namespace) -> int:
    from agents.tuning import format_table, tune_classical
    from dahl_gym.defaults import VALIDATION_SEED
    from dahl_gym.identification.model_file import (
        ModelFileError,
        load_model,
        nominal_model,
        with_dob,
    )
    from dahl_gym.scenarios import get_scenario

    from .common import InputError, atomic_write_text

    nominal = args.model == "nominal"
    if nominal and args.out is None:
        raise InputError(
            "--model nominal: give --out MODEL.yaml, the file to write the choice into"
        )
    try:
        model = nominal_model() if nominal else load_model(args.model)
    except ModelFileError as exc:
        raise InputError(f"--model: {exc}") from None
    out = Path(args.out) if args.out is not None else Path(model.path)
    if out.is_dir():
        out = out / "model.yaml"
    if out.suffix.lower() not in (".yaml", ".yml"):
        raise InputError(f"--out must be a .yaml model file, got {out}")
    if out.exists() and (nominal or Path(model.path).resolve() != out.resolve()):
        try:
            load_model(out)
        except ModelFileError as exc:
            raise InputError(
                f"--out {out} holds something that is not a model file ({exc}); not overwritten"
            ) from None
    try:
        scenario = get_scenario(args.scenario)
    except ValueError as exc:
        raise InputError(f"--scenario: {exc}") from None
    try:
        bandwidths = [float(v) for v in args.bandwidths.split(",")]
        periods = [float(v) for v in args.periods.split(",")]
    except ValueError:
        raise InputError(
            f"--bandwidths and --periods are comma-separated numbers, got {args.bandwidths!r}, {args.periods!r}"
        ) from None
    if args.json is not None and Path(args.json).is_dir():
        raise InputError(f"--json {args.json} is a folder")
    try:
        tuning = tune_classical(None if nominal else model, scenario, rows=args.rows, duration=args.duration,
                                chatter_budget=args.chatter_budget, bandwidths=bandwidths, periods=periods, refine=args.refine,
                                seed=VALIDATION_SEED if args.seed is None else args.seed,
                                progress=not args.no_progress)  # fmt: skip
    except ValueError as exc:
        raise InputError(str(exc)) from None
    print(format_table(tuning))
    record = {k: v for k, v in tuning.to_dict().items() if k not in ("candidates",)}
    record["candidates"] = [{k: c[k] for k in ("observer_bandwidth", "filter_bandwidth", "action_period", "l2t", "dtau1",
                                               "dtau1_ratio", "feasible", "stage")} for c in tuning.candidates]  # fmt: skip
    updated = with_dob(model, tuning.controller_options(), tuning=record)
    atomic_write_text(out, updated.to_yaml())
    if args.json is not None:
        atomic_write_text(Path(args.json), json.dumps(tuning.to_dict(), indent=2) + "\n")
    print(f"wrote the dob: section (K_O {tuning.observer_bandwidth:g} /s, K_F {tuning.filter_bandwidth:g} /s, "
          f"P {tuning.action_period}) to {out}; use it with --model {out} (run, evaluate, train)", file=sys.stdout)  # fmt: skip
    return 0
