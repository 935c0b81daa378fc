"""``dahl-gym tune``: the learned controller for an arm, by one command (agents.tune,
docs/tune.md). Bad input exits with 2 before the arm moves; Ctrl-C with 130 (the arm at zero
torque, the state saved: rerun the same command to continue); a fault of the arm side with 1
(the state saved).
"""

from __future__ import annotations

import argparse
import sys

from .common import add_no_progress_option


def add_tune_parser(sub) -> None:
    from dahl_gym.cli_options import add_number

    p = sub.add_parser(
        "tune",
        help="identify an arm, tune its classical controller, learn a residual on top and deploy the better one (extra rl)",
        description="""Eight stages, each resumable (state in --out/tune.json; a rerun continues
        after the last finished stage): 1 identify the arm (--out/model.yaml); 2 training and
        validation rigs around the identified model, ranges from the identification's own
        uncertainty (--out/scenario.yaml); 3 tune the classical reference pd-dahl+dob on those
        rigs; 4 learn a feed-forward on top of it on the arm (the observer's d_hat on training
        references regressed on state and reference: --out/feedforward.npz); 5 train SAC residuals on top of it in simulation
        (several seeds, the seed chosen on validation); 6 fine-tune on the arm for the rest of
        --arm-minutes; 7 accept on the arm: each candidate (policy, feed-forward) vs classical on
        held-out references, paired, a candidate deployed only if better with 95 % confidence
        over the candidates; 8 --out/summary.json, report.md, policy.npz and the `dahl-gym
        run` command. --backend sim runs the same pipeline against the emulator of --scenario in
        lockstep. docs/tune.md.""",
    )
    p.add_argument(
        "--backend",
        required=True,
        metavar="sim|udp://HOST:PORT",
        help="the arm (`dahl-gym serve`) or sim",
    )
    p.add_argument("--scenario", metavar="NAME|FILE", help="--backend sim: the rig to emulate")
    p.add_argument(
        "--out",
        required=True,
        metavar="DIR",
        help="the run folder (new, empty, or an earlier tune run to continue)",
    )
    add_number(p, "--arm-minutes", 20.0, "arm time for everything on the arm, min")
    add_number(p, "--sim-steps", 120_000, "training budget per seed, agent steps")
    add_number(p, "--seeds", 3, "training seeds")
    add_number(p, "--workers", 2, "training runs side by side")
    add_number(p, "--acceptance-references", 6, "held-out references of the acceptance")
    add_number(
        p,
        "--feedforward-references",
        8,
        "training references of the feed-forward stage on the arm",
        note="; 0: no feed-forward",
        metavar="N",
    )
    p.add_argument("--feedforward-iterations", type=int, default=2, metavar="N",
                   help="fits of the feed-forward, each tried on every reference (default 2; the stage takes "
                        "N_refs x (N + 1) x 10 s of arm time)")  # fmt: skip
    add_number(p, "--seed", 0, "the first training seed, identification and fine-tuning seed")
    add_number(p, "--timeout", 5.0, "s to wait for the arm side")
    p.add_argument(
        "--stop-after",
        metavar="STAGE",
        help="end after this stage (identify, ranges, classical, feedforward, train, finetune, accept); a rerun continues",
    )
    p.add_argument("--client-cpus", metavar="N[,N]",
                   help="pin the arm stages' 1 ms loop (and fine-tuning's actor) to these CPUs, e.g. 1 beside `serve --cpu 0` (not the server's CPU)")  # fmt: skip
    p.add_argument("--client-rt-priority", type=int, metavar="P",
                   help="run that loop at SCHED_FIFO priority P (needs the privilege; below `serve --rt-priority`)")  # fmt: skip
    add_no_progress_option(p, "no progress bars (the stage lines stay)")
    p.set_defaults(func=cmd_tune)


def cmd_tune(args: argparse.Namespace) -> int:
    from .common import InputError, extra_needed

    with extra_needed("tune needs the rl and identify extras (pip install -e '.[rl,identify]'): "):
        from agents.tune.pipeline import TuneArmFault, TuneConfig, TuneError, Tuner

        from .finetune import _cpus
    config = TuneConfig(backend=args.backend, out=args.out, scenario=args.scenario, arm_minutes=args.arm_minutes,
                        sim_steps=args.sim_steps, seeds=args.seeds, workers=args.workers,
                        acceptance_count=args.acceptance_references, seed=args.seed, progress=not args.no_progress,
                        feedforward_references=args.feedforward_references, feedforward_iterations=args.feedforward_iterations,
                        timeout=args.timeout, stop_after=args.stop_after, client_rt_priority=args.client_rt_priority,
                        client_cpus=_cpus(args.client_cpus, "--client-cpus", InputError))  # fmt: skip
    import signal

    from dahl_gym.arm import ArmError

    # SIGTERM (a job scheduler, `kill`) takes the Ctrl-C path: zero torque, the emulator and the
    # training workers stopped, the state saved; without this the children were orphaned. The
    # handler raises KeyboardInterrupt itself: a background job (`cmd &`) inherits SIGINT
    # ignored, and a SIGINT sent to itself would then be lost with the SIGTERM
    previous = signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        return Tuner(config).run()
    except TuneError as exc:
        raise InputError(str(exc)) from None
    except (
        TuneArmFault,
        ArmError,
    ) as exc:  # the arm side faulted: zero torque, state saved, rerun to continue
        print(f"dahl-gym tune: arm error: {exc}", file=sys.stderr)
        return 1
    finally:
        signal.signal(signal.SIGTERM, previous)
