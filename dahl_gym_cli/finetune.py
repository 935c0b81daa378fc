"""``dahl-gym finetune``: keep training a simulation-trained residual policy on the arm
(agents.finetune, docs/finetune.md). Bad input exits with code 2, a fault of the arm side
or a failed actor with 1, Ctrl-C with 130 (the arm at zero torque, the model and policy saved).
"""

from __future__ import annotations

import argparse
import json

from .common import add_no_progress_option


def add_finetune_parser(sub) -> None:
    from dahl_gym.cli_options import add_flag, add_number, add_string

    p = sub.add_parser(
        "finetune",
        help="fine-tune a simulation-trained SAC/TQC residual policy on the arm (dahl-gym serve, extra rl)",
        description="""Fine-tune RUN_OR_POLICY (a `dahl-gym train` run folder, or a policy.npz
        whose metadata names one) on the arm behind --backend for --minutes of arm time: the 1 kHz
        loop runs in a process of its own with the policy's current weights and streams
        transitions; the learner (SB3, one torch thread, lower OS priority) trains on them and
        publishes new weights without ever blocking the loop. Between episodes the arm is homed to
        the start pose under the baseline and waits until at rest (no teleport). An episode whose
        velocity error or torque leaves the safety envelope is cut and the arm homed; a watchdog
        trip or fault ends the run with the model saved. Progress bar in arm time, TensorBoard
        (--out/tb), checkpoints; L2_T on the paper trajectory before and after (standard trial).
        Ctrl-C: zero torque, model saved, exit 130.""",
    )
    p.add_argument(
        "source",
        metavar="RUN_OR_POLICY",
        help="training run folder (SAC or TQC) or an exported policy.npz of one",
    )
    p.add_argument(
        "--backend",
        required=True,
        metavar="udp://HOST:PORT",
        help="the arm: a `dahl-gym serve` server (real time or lockstep)",
    )
    p.add_argument(
        "--minutes",
        type=float,
        required=True,
        help="arm time to fine-tune for, min (episodes, homing and evaluations)",
    )
    add_string(p, "--out", "runs/ft", "output folder")
    add_number(p, "--seed", 0, "exploration, references and learner seed")
    p.add_argument(
        "--which", default="best", help="the run's model: best (default), final, latest or a .zip"
    )
    add_number(p, "--utd", 1.0, "gradient steps per transition")
    add_number(
        p, "--learning-starts", 1000, "transitions on the arm before the first gradient step"
    )
    p.add_argument("--batch-size", type=int, help="default: the run's")
    p.add_argument("--learning-rate", type=float, help="default: the run's")
    add_number(
        p, "--sim-buffer", 0, "seed the replay buffer with N simulated transitions of the policy"
    )
    p.add_argument(
        "--eval-every",
        type=float,
        default=90.0,
        help="arm s between evaluation episodes, plus one at the end (0: none; default 90)",
    )
    p.add_argument(
        "--reference",
        metavar="{family-heldout,sines-heldout}",
        help="the training episodes' references and the validation reference's family (default: the family "
        "the run was trained on, held out: family-heldout or sines-heldout)",
    )
    p.add_argument(
        "--eval-reference",
        choices=("validation", "paper"),
        default="validation",
        help="what the evaluation episodes track: a fixed held-out validation reference (default) or the paper trajectory",
    )
    p.add_argument(
        "--keep",
        choices=("best", "last"),
        default="best",
        help="the fine-tuned policy.npz: the weights of the best evaluation episode (default; needs the validation "
        "reference) or the last weights",
    )
    add_number(p, "--checkpoint-every", 150.0, "arm s between checkpoints")
    add_number(p, "--velocity-envelope", 0.6, "cut an episode when |w_d - qdot| > this, rad/s")
    add_number(
        p, "--torque-envelope", 1.5, "cut an episode when |torque| > this x the torque limit"
    )
    add_number(p, "--quiet-every", 120.0, "arm s between the learner's quiet windows")
    add_number(
        p,
        "--settle-timeout",
        5.0,
        "s after a homing move for the arm to come to rest; within the position tolerance but not still by then (a stick-slip limit cycle), the homing ends unsettled; outside it, the session ends (HomingError), so too short a timeout can end a session whose arm was still converging",
    )
    add_number(
        p,
        "--hold-window",
        0.5,
        "s, the homing's limit-cycle rule: once a whole window after the move stays within the position tolerance and its peak error no longer shrinks (below 0.8 x the window before's), the homing ends unsettled instead of waiting out the settle timeout",
        note="; 0: off",
    )
    add_number(
        p,
        "--quiet-for",
        12.0,
        "arm s the learner sleeps per window: the misses without it",
        note="; 0: none",
    )
    add_number(p, "--sync-every", 20, "lockstep: transitions between actor/learner barriers")
    add_number(p, "--learner-nice", 5, "the learner's OS niceness increment")
    add_number(
        p,
        "--learner-duty",
        1.0,
        "real time: the share of wall time the learner computes, idle in short gaps after each gradient step",
        metavar="D",
    )
    p.add_argument(
        "--actor-cpus",
        metavar="N[,N]",
        help="pin the loop's process to these CPUs (e.g. 0, with `serve --cpu 0`)",
    )
    p.add_argument(
        "--learner-cpus",
        metavar="N[,N]",
        help="pin the learner to these CPUs (e.g. 1): it never competes with the loop",
    )
    p.add_argument(
        "--actor-rt-priority",
        type=int,
        metavar="P",
        help="run the loop's process at SCHED_FIFO priority P (needs the privilege; below `serve --rt-priority`)",
    )
    p.add_argument(
        "--baselines",
        default="pd-dahl,pd-dahl+dob",
        help="controllers scored beside the policy ('' for none)",
    )
    p.add_argument(
        "--sim-scenario",
        metavar="NAME|FILE",
        help="also score before/after on this simulated rig",
    )
    add_flag(p, "--no-evaluate", "skip the before/after trials")
    add_number(p, "--timeout", 2.0, "s to wait for the server")
    add_no_progress_option(p)
    add_flag(p, "--overwrite", "write into an --out that already holds a run")
    p.set_defaults(func=cmd_finetune)


def cmd_finetune(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .common import InputError, extra_needed

    with extra_needed("fine-tuning needs the rl extra (pip install -e '.[rl]'): "):
        from agents.finetune.learner import FinetuneConfig, FinetuneError, Finetuner
    out = Path(args.out)
    if (out / "summary.json").is_file() and not args.overwrite:
        raise InputError(
            f"--out {out} already holds a fine-tuning run; pass --overwrite or another folder"
        )
    config = FinetuneConfig(
        source=args.source, backend=args.backend, minutes=args.minutes, out=str(out), seed=args.seed, which=args.which,
        utd=args.utd, learning_starts=args.learning_starts, batch_size=args.batch_size, learning_rate=args.learning_rate,
        sim_buffer=args.sim_buffer, reference=args.reference, eval_every=args.eval_every, eval_reference=args.eval_reference, keep=args.keep,
        checkpoint_every=args.checkpoint_every,
        velocity_envelope=args.velocity_envelope, torque_envelope=args.torque_envelope, quiet_every=args.quiet_every,
        quiet_for=args.quiet_for, settle_timeout=args.settle_timeout, hold_window=args.hold_window, sync_every=args.sync_every, learner_nice=args.learner_nice, learner_duty=args.learner_duty,
        baselines=[b for b in args.baselines.split(",") if b], sim_scenario=args.sim_scenario, evaluate=not args.no_evaluate,
        timeout=args.timeout, progress=not args.no_progress, actor_cpus=_cpus(args.actor_cpus, "--actor-cpus", InputError),
        learner_cpus=_cpus(args.learner_cpus, "--learner-cpus", InputError), actor_rt_priority=args.actor_rt_priority,
    )  # fmt: skip
    try:
        finetuner = Finetuner(config)
    except FinetuneError as exc:
        raise InputError(str(exc)) from None
    from dahl_gym.arm import ArmError

    try:
        summary = finetuner.run()
    except ArmError as exc:
        print(f"dahl-gym finetune: arm error: {exc}")
        return 1
    line = {
        k: summary.get(k)
        for k in (
            "arm_minutes",
            "transitions",
            "gradient_steps",
            "cuts",
            "fault",
            "interrupted",
            "change_percent",
        )
    }
    if "before" in summary:
        line["before_l2t"] = summary["before"]["policy"]["l2t"]
    if "after" in summary:
        line["after_l2t"] = summary["after"]["policy"]["l2t"]
    kept = summary.get("kept") or {}
    if kept.get("episode") is not None:
        line["kept_arm_minutes"] = kept["arm_minutes"]
    line["misses_percent_learning_quiet"] = [
        summary["deadline_misses"]["learning"]["percent"],
        summary["deadline_misses"]["quiet"]["percent"],
    ]
    print(f"dahl-gym finetune: {json.dumps(line, default=float)} -> {out}")
    if summary.get("error") and not summary.get("fault"):
        print(f"dahl-gym finetune: the actor failed: {summary['error']}")
        return 1
    if summary.get("fault"):
        print(
            f"dahl-gym finetune: the arm side latched fault {summary['fault']}; model and policy saved in {out}"
        )
        return 1
    return 130 if summary.get("interrupted") else 0


def _cpus(text, flag, input_error):
    if text is None:
        return None
    try:
        cpus = tuple(int(c) for c in text.split(","))
    except ValueError:
        raise input_error(f"{flag}: expected CPU numbers like 0 or 0,1, got {text!r}") from None
    if not cpus or min(cpus) < 0:
        raise input_error(f"{flag}: expected CPU numbers >= 0, got {text!r}")
    return cpus
