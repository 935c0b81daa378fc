"""``dahl-gym train``: train a residual policy (agents.training.Trainer; extra rl)."""

from __future__ import annotations

import argparse
from pathlib import Path

from .common import InputError, add_model_option, add_no_progress_option, extra_needed, model_arg


def add_train_parser(sub) -> None:
    from dahl_gym.cli_options import add_flag, add_number, add_string

    p = sub.add_parser(
        "train",
        help="train a residual policy on a baseline (SAC, TD3, PPO, TQC or CrossQ; extra rl)",
        description="""Train a residual policy on DahlArmResidual-v0 over --baseline on --scenario
        (references --reference, default family-heldout: the paper trajectory is never seen).
        Progress bar, TensorBoard logs (if installed), evaluation by L2_T on --eval-scenario every
        eval_freq steps (best model kept), checkpoints, --resume, a wall-clock --budget-min (a
        total over the run's sessions) and a final summary line (L2_T on the validation set: the
        eval scenario's held-out family trajectories). Ctrl-C saves a checkpoint (exit 130); a
        finished run deletes its replay buffers unless --keep-buffer. Hyperparameters:
        agents/hyperparams/ALGO.yml, overridden by --hp key=value.""",
    )
    add_string(p, "--algo", "sac", "algorithm", choices=("sac", "td3", "ppo", "tqc", "crossq"))
    add_string(p, "--baseline", "pd-dahl", "base controller")
    add_string(
        p,
        "--scenario",
        "randomized",
        "training scenario, or a mixture of rows 'NAME[:ROWS],...'",
        note=": per-episode draws; lab is a test rig, see README 'How results are chosen'",
        metavar="NAME|FILE[,...]",
    )
    add_string(
        p,
        "--eval-scenario",
        "randomized",
        "the validation set, where the best model is chosen",
        note=": eval_episodes rigs of the randomized ranges with fixed seeds, on held-out family references; never a test rig",
        metavar="NAME|FILE",
    )
    p.add_argument("--report-scenarios", metavar="NAME|FILE[,...]",
                   help="test rigs scored at every evaluation on the paper trajectory, for the learning curves only "
                        "(evaluations.json 'report'; never used to choose a model), e.g. lab")  # fmt: skip
    add_string(
        p,
        "--reference",
        "family-heldout",
        "training references",
        note="; sines-heldout: the paper's form, its constants drawn; the validation set then uses the same family",
        choices=("paper", "family", "family-heldout", "sines", "sines-heldout"),
    )
    p.add_argument("--steps", type=int, help="total env steps (default: the YAML's n_timesteps)")
    p.add_argument("--budget-min", type=float, metavar="MIN", help="wall-clock budget in minutes")
    add_number(p, "--seed", 0, "seed")
    p.add_argument("--out", required=True, metavar="DIR", help="run folder, e.g. runs/NAME")
    p.add_argument(
        "--hp",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="hyperparameter override (repeatable)",
    )
    p.add_argument("--hyperparams", metavar="FILE", help="another hyperparameter YAML file")
    p.add_argument("--backend", dest="learner_backend", choices=("torch", "jax"),
                   help="the learner's framework (default: the YAML's backend, torch): jax runs SBX's SAC, TQC, TD3 "
                        "or CrossQ (extra jax: sbx-rl); the export is the same numpy policy.npz")  # fmt: skip
    p.add_argument(
        "--resume",
        nargs="?",
        const="latest",
        metavar="CKPT|DIR",
        help="continue from a checkpoint (default: the newest in --out), keeping the step count",
    )
    add_flag(p, "--overwrite", "start afresh in an --out that holds a run")
    add_no_progress_option(p)
    add_flag(
        p,
        "--keep-buffer",
        "keep the replay buffer (~49 MB) once the run has finished (default: deleted then; an interrupted "
        "run always keeps it, to resume)",
    )
    add_model_option(p, "the baseline's (and observer's)")
    p.set_defaults(func=cmd_train)


def cmd_train(args: argparse.Namespace) -> int:
    """Train a residual policy (agents.training.Trainer); exit 130 after Ctrl-C (checkpoint saved)."""
    with extra_needed():
        from agents.training import Trainer
    from agents.hyperparams import HyperparameterError
    from dahl_gym.params import ParameterError

    out = Path(args.out)
    if args.resume is None and (out / "config.json").is_file() and not args.overwrite:
        raise InputError(
            f"--out {out} already holds a run; use --resume {out} to continue it or --overwrite"
        )
    resume = args.resume
    if resume == "latest":
        resume = str(out)
    try:
        trainer = Trainer(
            out=out, algo=args.algo, baseline=args.baseline, scenario=args.scenario, eval_scenario=args.eval_scenario,
            reference=args.reference, steps=args.steps, seed=args.seed, hyperparams_file=args.hyperparams,
            hp=args.hp + ([f"backend={args.learner_backend}"] if args.learner_backend else []),
            budget_min=args.budget_min, resume=resume, progress=not args.no_progress, keep_buffer=args.keep_buffer,
            baseline_kwargs={"model": model} if (model := model_arg(args)) is not None else None,
            report_scenarios=args.report_scenarios,
        )  # fmt: skip
    except (
        HyperparameterError,
        ParameterError,
        ValueError,
        ImportError,
    ) as exc:  # ImportError: --backend jax without its extra
        raise InputError(str(exc)) from None
    try:
        result = trainer.run()
    except FileNotFoundError as exc:
        raise InputError(str(exc)) from None
    print(result.line())
    return 130 if result.interrupted else 0
