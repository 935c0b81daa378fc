"""``dahl-gym run``: the paper's trial on any arm (the simulated rig or ``dahl-gym serve``),
the reproduce table plus the arm side's timing. Bad input raises ``InputError`` (exit
code 2); an arm failure (no server, a latched fault) exits with code 1.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from .common import InputError, add_model_option, atomic_write_text, model_arg


def add_run_parser(sub) -> None:
    p = sub.add_parser(
        "run",
        help="run the paper's 10 s trial on a backend (simulator or `dahl-gym serve`) and print the table",
        description="""Run baselines (or an exported residual policy) for the paper's trial on
        --backend (sim, or udp://HOST:PORT of a `dahl-gym serve`), print the same table as
        reproduce and the arm side's timing statistics (deadline misses, period jitter p50/p99/max,
        dropped packets). Exit code 1 if the backend fails (no server, a latched fault).""",
    )
    add_run_arguments(p)
    p.set_defaults(func=cmd_run)


def cmd_run(args: argparse.Namespace) -> int:
    """The paper's trial on an arm: the reproduce table plus the arm side's timing statistics."""
    model_arg(args)
    return run(args, InputError)


CONTROLLER_CHOICES = ("id-static", "id-dahl", "pd-static", "pd-dahl")


def add_dob_arguments(p: argparse.ArgumentParser) -> None:
    """The +dob options (make_controller's names; docs/classical.md), for every ``NAME+dob``."""
    p.add_argument(
        "--observer-bandwidth",
        type=float,
        metavar="K_O",
        help="+dob controllers: the observer bandwidth K_O, 1/s (default: the model file's dob section, else 50)",
    )
    p.add_argument(
        "--filter-bandwidth",
        type=float,
        metavar="K_F",
        help="+dob controllers: the observer's second low-pass K_F, 1/s (default: the model's, else 50)",
    )
    p.add_argument("--action-period", type=int, metavar="P",
                   help="+dob controllers: samples of 1 ms between updates of the correction (default: the model's, else 10)")  # fmt: skip
    p.add_argument("--feedforward", metavar="FILE",
                   help="+dob controllers: a learned feed-forward on top (feedforward.npz, written by dahl-gym tune)")  # fmt: skip


def dob_arguments(args: argparse.Namespace, input_error: type[Exception]) -> dict:
    """The given +dob options as make_controller keywords, checked (bad values: input_error)."""
    out = {}
    for key in ("observer_bandwidth", "filter_bandwidth", "action_period"):
        value = getattr(args, key, None)
        if value is None:
            continue
        if not (math.isfinite(value) and value > 0) or (key == "action_period" and value < 1):
            flag = "--" + key.replace("_", "-")
            raise input_error(
                f"{flag} must be > 0{' (a whole number of samples)' if key == 'action_period' else ' (1/s)'}, got {value}"
            )
        out[key] = value
    if getattr(args, "feedforward", None) is not None:
        from baselines.feedforward import load_feedforward

        try:
            out["feedforward"] = load_feedforward(args.feedforward)[0]
        except ValueError as exc:
            raise input_error(f"--feedforward: {exc}") from None
    return out


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    from dahl_gym.cli_options import add_number

    p.add_argument(
        "--backend",
        default="sim",
        metavar="sim|udp://HOST:PORT",
        help="the simulator (default) or a `dahl-gym serve` server",
    )
    p.add_argument("--controller", default="all", metavar="NAME[,NAME...]|all",
                   help=f"baseline(s): {', '.join(CONTROLLER_CHOICES)}, each also +dob (pd-dahl+dob), or all (default)")  # fmt: skip
    p.add_argument(
        "--policy",
        metavar="FILE",
        help="an exported residual policy (policy.npz) instead of a bare baseline",
    )
    add_model_option(p, "the baselines'")
    p.add_argument(
        "--scenario",
        metavar="NAME|FILE",
        help="--backend sim only (default paper); a server runs its own",
    )
    add_number(p, "--duration", 10.0, "trial length, s", note=", the paper's T")
    add_number(p, "--seed", 0, "the simulated rig's seed: draws and noise", note=", as reproduce")
    p.add_argument(
        "--key-file",
        help="shared key for a non-loopback server (or DAHL_GYM_KEY_FILE)",
    )
    add_number(p, "--timeout", 2.0, "s to wait for the server before giving up")
    p.add_argument(
        "--out",
        metavar="DIR",
        help="write results.json and a replayable log NAME.csv per controller",
    )
    add_dob_arguments(p)
    p.add_argument(
        "--rt-priority",
        type=int,
        metavar="P",
        help="run this client at SCHED_FIFO priority P (needs the privilege)",
    )


def find_policy_loader():
    """``agents.ResidualController`` (the exported-policy runner, numpy only), or None if the
    ``agents`` package cannot be imported here."""
    try:
        from agents.controller import ResidualController
    except ImportError:
        return None
    return ResidualController


def load_policy(path: str, input_error: type[Exception]):
    loader = find_policy_loader()
    if loader is None:
        raise input_error(
            "--policy: running an exported residual policy (`dahl-gym export`) needs agents.ResidualController, "
            "and the agents package could not be imported. Run a baseline with --controller."
        )
    if not Path(path).is_file():
        raise input_error(f"--policy: {path}: no such file")
    load = getattr(loader, "load", None) or loader
    try:
        return load(path)
    except (ValueError, OSError, KeyError) as exc:
        raise input_error(f"--policy: {path}: {exc}") from None


def run(args: argparse.Namespace, input_error: type[Exception]) -> int:
    from baselines import is_controller_name, make_controller
    from dahl_gym import ArmError, open_arm
    from dahl_gym.hardware.protocol import load_key
    from dahl_gym.params import ParameterError
    from dahl_gym.runner import run_trial

    names = (
        CONTROLLER_CHOICES
        if args.controller == "all"
        else tuple(n.strip() for n in args.controller.split(","))
    )
    unknown = [
        n for n in names if not is_controller_name(n)
    ]  # what evaluate takes: the four, each also +dob
    if unknown:
        raise input_error(f"--controller: unknown {', '.join(unknown)}; valid: {', '.join(CONTROLLER_CHOICES)} "
                          "(each also with +dob, e.g. pd-dahl+dob) or all")  # fmt: skip
    dob = dob_arguments(args, input_error)
    if dob and not any(n.endswith("+dob") for n in names):
        raise input_error(
            "--observer-bandwidth, --filter-bandwidth, --action-period and --feedforward apply to a NAME+dob --controller"
        )
    policy = load_policy(args.policy, input_error) if args.policy else None
    if not (math.isfinite(args.duration) and args.duration > 0):
        raise input_error(f"--duration must be > 0 s, got {args.duration}")
    if args.backend != "sim" and args.scenario is not None:
        raise input_error(
            "--scenario applies to --backend sim; a server runs the scenario given to `dahl-gym serve --scenario`"
        )
    try:
        key = load_key(args.key_file) if args.key_file else None
        extra = (
            {"scenario": args.scenario or "paper"}
            if args.backend == "sim"
            else {"key": key, "timeout": args.timeout}
        )
        arm = open_arm(args.backend, **extra)
    except ParameterError as exc:
        raise input_error(f"--scenario: {exc}") from None
    except (ValueError, OSError) as exc:
        raise input_error(f"--backend: {exc}") from None
    except ArmError as exc:
        print(f"dahl-gym run: error: {exc}", file=sys.stderr)
        return 1
    if args.rt_priority is not None:
        from dahl_gym.hardware.placement import set_realtime_priority

        problem = set_realtime_priority(args.rt_priority)
        if problem:
            print(f"dahl-gym run: warning: {problem}", file=sys.stderr, flush=True)
    results = {}
    try:
        controllers = ({getattr(policy, "name", "policy"): policy} if policy is not None
                       else {n: make_controller(n, model=args.model_file, **(dob if n.endswith("+dob") else {}))
                             for n in names})  # fmt: skip
        for name, controller in controllers.items():
            results[name] = run_trial(controller, arm, duration=args.duration, seed=args.seed)
    except ArmError as exc:
        print(f"dahl-gym run: error: {exc}", file=sys.stderr)
        return 1
    finally:
        arm.close()
    if args.backend == "sim":
        scenario_name = arm.scenario.name
    else:
        driver = getattr(arm, "driver", "")
        scenario_name = (
            driver.split(":", 1)[1] if driver.startswith("emulator:") else f"hardware ({driver})"
        )
    print(format_run_table(results, scenario_name or "paper", arm.name))
    if args.out:
        _write_run_outputs(Path(args.out), results, arm.name, scenario_name)
    return 0


def format_run_table(trials: dict, scenario_name: str, arm_name: str) -> str:
    """The table of ``dahl-gym reproduce`` (all four controllers: the same text; fewer:
    their rows), then the arm and the arm side's timing statistics."""
    from baselines.compare import PAPER_PEAKS_DEG_S, Comparison, format_table
    from dahl_gym.runner import format_timing_table
    from dahl_gym.scenarios import Scenario, get_scenario

    try:
        scenario = get_scenario(scenario_name)
    except ValueError:  # a server's scenario file, or a real arm: only its name is known here
        scenario = Scenario(name=scenario_name)
    if set(trials) == set(PAPER_PEAKS_DEG_S):
        table = format_table(
            Comparison(scenario=scenario, trials={k: trials[k] for k in PAPER_PEAKS_DEG_S}, seed=0)
        )
    else:
        lines = [
            f"Scenario: {scenario_name}",
            "",
            "| controller | L2_T (rad/s) | peak w~1 (deg/s) | peak w~2 (deg/s) | paper peak w~1 | paper peak w~2 |",
            "|---|---:|---:|---:|---:|---:|",
        ]
        for name, trial in trials.items():
            p1, p2 = trial.peaks_deg_s()[0]
            h1, h2 = PAPER_PEAKS_DEG_S.get(name, ("-", "-"))
            lines.append(
                f"| {name} | {float(trial.l2t()[0]):.5f} | {p1:.3f} | {p2:.3f} | {h1} | {h2} |"
            )
        table = "\n".join(lines)
    scored = {t.scored_on for t in trials.values()}
    return "\n".join([table, "", f"Backend: {arm_name}; L2_T on the {'/'.join(sorted(scored))} velocity", "",
                      format_timing_table(trials)])  # fmt: skip


def _write_run_outputs(
    out: Path, results: dict, backend_name: str, scenario_name: str | None
) -> None:
    out.mkdir(parents=True, exist_ok=True)
    summary = {
        "backend": backend_name,
        "scenario": scenario_name,
        "controllers": {
            name: {"l2t": float(r.l2t()[0]), "peak_deg_s": r.peaks_deg_s()[0].tolist(), "scored_on": r.scored_on, "missing_samples": r.missing, "timing": r.stats}
            for name, r in results.items()
        },
    }  # fmt: skip
    for name, r in results.items():
        atomic_write_text(out / f"{name}.csv", r.log_csv())
    atomic_write_text(out / "results.json", json.dumps(summary, indent=2) + "\n")
    print(
        f"\nwrote {out / 'results.json'} and the logs {', '.join(f'{n}.csv' for n in results)} to {out}/"
    )
