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
import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np


class InputError(Exception):
    """Bad user input; reported on stderr with exit code 2."""


def _atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` via a temporary file, so no half-written file remains."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


MODEL_SUFFIXES = (".yaml", ".yml")


def _model_arg(args: argparse.Namespace):
    """The --model file, checked before anything runs or is written (None if not given)."""
    path = getattr(args, "model_file", None)
    if path is None:
        return None
    from dahl_gym.identification.model_file import ModelFileError, load_model

    try:
        load_model(path)
    except ModelFileError as exc:
        raise InputError(f"--model: {exc}") from None
    return path


# --- reproduce -----------------------------------------------------------------------
REPRODUCE_OUT = Path("runs/reproduce")


def _reproduce_out(model_file: str | None) -> Path:
    """The default --out: runs/reproduce for the paper's model; with --model a fresh folder
    runs/reproduce-NAME[-2, -3, ...] (NAME: the model's folder, or its file's stem), said on
    stdout, so that another model's results never overwrite the paper model's."""
    if model_file is None:
        return REPRODUCE_OUT
    path = Path(model_file)
    name = (
        path.parent.name
        if path.name in ("model.yaml", "model.yml") and path.parent.name
        else path.stem
    )
    out, k = REPRODUCE_OUT.with_name(f"reproduce-{name}"), 1
    while out.exists():
        k += 1
        out = REPRODUCE_OUT.with_name(f"reproduce-{name}-{k}")
    print(
        f"--out not given: writing to {out}/ (a fresh folder: {REPRODUCE_OUT}/ holds the paper model's results)"
    )
    return out


def cmd_reproduce(args: argparse.Namespace) -> int:
    from baselines.compare import compare_baselines, format_table, torque_ramp_response
    from dahl_gym import figures
    from dahl_gym.params import ParameterError
    from dahl_gym.scenarios import get_scenario
    from dahl_gym.trajectory import desired_velocity

    model = _model_arg(args)
    try:
        scenario = get_scenario(args.scenario)  # before any output: a bad scenario writes nothing
    except ParameterError as exc:
        raise InputError(f"--scenario: {exc}") from None
    out = Path(args.out) if args.out is not None else _reproduce_out(model)
    result = compare_baselines(scenario, substeps=args.substeps, seed=args.seed, model=model)
    print(format_table(result))
    # Everything goes to a staging folder first, then moves into place.
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out, prefix=".staging-") as staging:
        stage = Path(staging)
        first = next(iter(result.trials.values()))
        figures.desired_velocity_figure(
            first.t, desired_velocity(first.t), stage / "fig5_desired_velocity.png"
        )
        titles = {
            "id-static": "fig6_id_static",
            "id-dahl": "fig7_id_dahl",
            "pd-static": "fig8_pd_static",
            "pd-dahl": "fig9_pd_dahl",
        }
        for name, trial in result.trials.items():
            figures.velocity_error_figure(
                trial.t,
                trial.velocity_error[:, 0],
                f"Velocity error, {name} on {scenario.name}",
                stage / f"{titles[name]}.png",
                color=figures.CONTROLLER_COLORS.get(name),
            )
        names = list(result.trials)
        figures.l2t_bar_figure(names, [result.l2t(n) for n in names], stage / "fig10_l2t.png",
                               title=f"$L_2^T$ norm on {scenario.name}, paper trajectory (as paper Fig. 10; seed {args.seed})")  # fmt: skip
        t, velocities, torque = torque_ramp_response()
        figures.torque_ramp_figure(t, velocities, torque, stage / "fig1_torque_ramp.png")
        (stage / "results.json").write_text(json.dumps(result.to_dict(), indent=2) + "\n")
        for f in stage.iterdir():
            os.replace(f, out / f.name)
    print(f"\nwrote {out / 'results.json'} and figures fig1, fig5-fig10 to {out}/")
    return 0


# --- simulate ------------------------------------------------------------------------
SIM_IN_COLUMNS = ("t", "tau1", "tau2")
SIM_OUT_COLUMNS = ("t", "q1", "q2", "dq1", "dq2", "z1", "z2")


def read_torque_log(path: Path) -> tuple[np.ndarray, np.ndarray, float]:
    """Read a ``t,tau1,tau2`` CSV; return t (T,) s, torque (T, 2) Nm, period (s).

    Raises InputError for a missing file, missing columns, NaN/non-numeric values,
    an empty log or non-uniform time steps.
    """
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    text = path.read_text().strip().splitlines()
    if not text:
        raise InputError(f"{path}: empty file")
    header = [h.strip() for h in text[0].split(",")]
    missing = [c for c in SIM_IN_COLUMNS if c not in header]
    if missing:
        raise InputError(
            f"{path}: missing column(s) {', '.join(missing)} (need {','.join(SIM_IN_COLUMNS)}, got {','.join(header)})"
        )
    rows = [line for line in text[1:] if line.strip()]
    if not rows:
        raise InputError(f"{path}: no data rows")
    idx = [header.index(c) for c in SIM_IN_COLUMNS]
    data = np.empty((len(rows), 3))
    for r, line in enumerate(rows, start=2):
        cells = line.split(",")
        if len(cells) != len(header):
            raise InputError(f"{path}:{r}: expected {len(header)} values, got {len(cells)}")
        try:
            data[r - 2] = [float(cells[i]) for i in idx]
        except ValueError:
            raise InputError(f"{path}:{r}: non-numeric value in {line.strip()!r}") from None
        if not np.all(np.isfinite(data[r - 2])):
            raise InputError(f"{path}:{r}: NaN or inf in {line.strip()!r}")
    t = data[:, 0]
    if len(t) >= 2:
        steps = np.diff(t)
        period = float(np.median(steps))
        if period <= 0 or np.max(np.abs(steps - period)) > 1e-6 * max(period, 1e-12) + 1e-12:
            raise InputError(
                f"{path}: time steps must be uniform and increasing (got steps from {steps.min():g} to {steps.max():g} s)"
            )
    else:
        from dahl_gym.params import SAMPLE_PERIOD

        period = SAMPLE_PERIOD
    return t, data[:, 1:], period


def cmd_simulate(args: argparse.Namespace) -> int:
    from dahl_gym.params import PlantParams
    from dahl_gym.plant import ArmPlant

    t, torque, period = read_torque_log(Path(args.torque))
    q0 = np.zeros(2)
    if args.q0 is not None:
        try:
            q0 = np.array([float(v) for v in args.q0.split(",")])
        except ValueError:
            raise InputError(f"--q0 must be two numbers 'q1,q2' in rad, got {args.q0!r}") from None
        if q0.shape != (2,) or not np.all(np.isfinite(q0)):
            raise InputError(f"--q0 must be two finite numbers 'q1,q2' in rad, got {args.q0!r}")
    plant = ArmPlant(PlantParams(), dt=period, substeps=args.substeps)
    plant.reset(q=q0)
    q, qdot, z = plant.rollout(torque)
    table = np.column_stack([t + period, q[:, 0], qdot[:, 0], z[:, 0]])
    lines = [",".join(SIM_OUT_COLUMNS)] + [",".join(f"{v:.10g}" for v in row) for row in table]
    _atomic_write_text(Path(args.out), "\n".join(lines) + "\n")
    print(f"simulated {len(t)} periods of {period * 1e3:g} ms; wrote {args.out}")
    return 0


# --- check ---------------------------------------------------------------------------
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


# --- serve / run (the hardware backend: dahl_gym.hardware, docs/hardware.md) ----------
def cmd_serve(args: argparse.Namespace) -> int:
    """The arm-side server: a driver (the emulator or a real one) behind UDP, until SIGINT/SIGTERM."""
    from dahl_gym.hardware.commands import serve

    return serve(args, InputError)


def cmd_run(args: argparse.Namespace) -> int:
    """The paper's trial on an arm: the reproduce table plus the arm side's timing statistics."""
    from .run import run

    args.model = _model_arg(argparse.Namespace(model_file=args.model))
    return run(args, InputError)


# --- train / evaluate / export / sweep (residual policies: agents/, docs/agents.md) -------
def cmd_train(args: argparse.Namespace) -> int:
    """Train a residual policy (agents.training.Trainer); exit 130 after Ctrl-C (checkpoint saved)."""
    try:
        from agents.training import Trainer
    except ImportError as exc:
        raise InputError(str(exc)) from None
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
            baseline_kwargs={"model": model} if (model := _model_arg(args)) is not None else None,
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


def cmd_evaluate(args: argparse.Namespace) -> int:
    """Baselines and policies on scenarios over seeds: L2_T (mean, 95 % CI) and beside it the
    torque's smoothness per joint (RMS of the applied torque's sample-to-sample change, Nm per
    1 ms sample; share of its power above 50 Hz), peaks, RMS torque, change vs the base;
    outputs named by each scenario's name. A file that is not a policy export is exit 2."""
    from agents.evaluation import (
        baseline_entries,
        evaluate,
        format_table,
        gap_closure,
        policy_entry,
        to_json,
        write_figures,
    )
    from agents.policy_io import PolicyFileError

    baselines = [] if args.no_baselines else args.baselines.split(",")
    if str(args.model).lower().endswith(MODEL_SUFFIXES):  # an identified model, not a checkpoint
        args.model_file, args.model = args.model, "best"
    base_model = _model_arg(args)
    from .run import dob_arguments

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
    from dahl_gym import ArmError, open_arm
    from dahl_gym.scenarios import get_scenario

    scenarios = args.scenarios.split(",")
    for name in scenarios:
        try:
            get_scenario(name)
        except ValueError as exc:
            raise InputError(f"--scenarios: {exc}") from None
    arm = None
    if args.backend:
        if not args.backend.startswith("udp://"):
            raise InputError(
                f"--backend must be udp://HOST:PORT (the simulated scenarios are --scenarios), got {args.backend!r}"
            )
        try:
            arm = open_arm(args.backend, timeout=args.timeout)
        except (ValueError, OSError) as exc:
            raise InputError(f"--backend: {exc}") from None
        except ArmError as exc:
            print(f"dahl-gym evaluate: error: {exc}", file=sys.stderr)
            return 1
        scenarios.append(arm)
    try:
        result = evaluate(entries, scenarios, seeds=args.seeds)
    except ArmError as exc:
        print(f"dahl-gym evaluate: error: {exc}", file=sys.stderr)
        return 1
    finally:
        if arm is not None:
            arm.close()
    table = format_table(result)
    gaps = gap_closure(result)
    if gaps:
        table += (
            "\n"
            + "\n".join(
                f"Gap to the model-matched plant closed by {k} on lab: {100 * v:.1f} %"
                for k, v in gaps.items()
            )
            + "\n"
        )
    print(table)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    _atomic_write_text(out / "evaluation.json", to_json(result | {"gap_closure": gaps}))
    _atomic_write_text(out / "evaluation.md", table)
    figs = write_figures(result, out)
    print(f"wrote {out / 'evaluation.json'}, evaluation.md and {len(figs)} figures to {out}/")
    return 0


def cmd_curves(args: argparse.Namespace) -> int:
    """Learning curves of training runs (agents.curves); exit 2 for a folder that is not a run."""
    from agents.curves import CurvesError, curves

    try:
        result = curves(args.runs, args.out)
    except CurvesError as exc:
        raise InputError(str(exc)) from None
    print("\n".join(result.lines))
    return 0


def _add_curves_parser(sub) -> None:
    p = sub.add_parser(
        "curves",
        help="learning curves of training runs: validation L2_T vs wall clock and env steps, one line per algorithm",
        description="Draw L2_T on the validation set against wall-clock minutes and env steps (one line per algorithm, "
        "the seeds' band, the baseline and +dob levels) and, for runs trained with --report-scenarios, the test rig's "
        "L2_T of the model chosen on validation; print the minutes each algorithm takes to reach the +dob level and "
        "-70 % on the report scenarios. RUN: a run folder, or a folder of runs (a sweep's out).",
    )
    p.add_argument(
        "runs", nargs="+", metavar="RUN", help="training run folders (or folders holding runs)"
    )
    p.add_argument("--out", default=None, metavar="FIG.png",
                   help="figure path (default: curves.png in the run, or the runs' common folder); the report "
                        "scenarios' figures go beside it as FIG_report_NAME.png")  # fmt: skip
    p.set_defaults(func=cmd_curves)


def cmd_export(args: argparse.Namespace) -> int:
    try:
        from agents.policy_io import EnsemblePolicy, PolicyFileError
        from agents.validation import ValidationError, load_entry
    except ImportError as exc:
        raise InputError(str(exc)) from None
    if len(args.run) > 1 and len(set(args.run)) != len(args.run):
        raise InputError(f"an ensemble lists each run once, got {' '.join(args.run)}")
    try:
        policies = [load_entry(r, args.model) for r in args.run]
        if any(isinstance(p, EnsemblePolicy) for p in policies):
            raise InputError(
                "export takes runs or single-policy .npz files (an ensemble file is exported already)"
            )
        policy = policies[0] if len(policies) == 1 else EnsemblePolicy(policies)
    except (ValidationError, PolicyFileError) as exc:
        raise InputError(str(exc)) from None
    path = policy.save(args.out)
    m = policy.metadata
    if len(policies) == 1:
        print(
            f"exported {m['algo']} on {m['baseline']} ({m['steps']} steps, {m['model_file']}) to {path}"
        )
    else:
        print(f"exported an ensemble of {len(policies)} ({m['algo']}) on {m['baseline']} to {path}")
    return 0


def cmd_validate(args: argparse.Namespace) -> int:
    """Score policies on the validation set their runs chose on (agents/validation.py)."""
    try:
        from agents.policy_io import EnsemblePolicy, PolicyFileError
        from agents.validation import ValidationError, format_results, load_entry, validate
    except ImportError as exc:
        raise InputError(str(exc)) from None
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
        _atomic_write_text(
            out, json.dumps([{"policy": label, **r} for label, r in results], indent=1) + "\n"
        )
        print(f"wrote {out}")
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    """Train the sweep's jobs, then evaluate; exit 130 after Ctrl-C (checkpoints saved, a rerun resumes)."""
    from agents.sweep import SweepConfigError, SweepInterrupted, load_config, run_sweep

    try:
        config = load_config(args.config)
    except SweepConfigError as exc:
        raise InputError(str(exc)) from None
    if args.out:
        config["out"] = args.out
    if args.workers is not None:
        config["workers"] = args.workers
    if args.keep_buffer:
        config["keep_buffer"] = True
    try:
        run_sweep(config, ray_address=args.ray, force=args.force)
    except SweepInterrupted:
        return 130
    except RuntimeError as exc:
        raise InputError(str(exc)) from None
    return 0


# --- parser --------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    from dahl_gym.plant import DEFAULT_SUBSTEPS
    from dahl_gym.scenarios import scenario_help

    parser = argparse.ArgumentParser(
        prog="dahl-gym",
        description="Velocity control of a 2-DOF direct-drive arm with Dahl joint friction "
        "(Moreno, Kelly & Campa 2003): simulator, the paper's four controllers, and tools.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser(
        "reproduce",
        help="run the paper's four controllers and print the L2_T / peak-error table",
        description="Run id-static, id-dahl, pd-static and pd-dahl for the paper's 10 s trial "
        "(h = 1 ms, arm at rest at q = 0) on a scenario's rig, print the table beside the paper's "
        "hardware figures, and write results.json (with the scenario's full parameter set) and "
        "figures (Figs. 1, 5-10) to --out.",
    )
    p.add_argument(
        "--out",
        default=None,
        help="output folder (default: runs/reproduce; with --model a fresh "
        "runs/reproduce-NAME[-N], printed)",
    )
    p.add_argument(
        "--scenario",
        default="paper",
        metavar="NAME|FILE",
        help=scenario_help(),
    )
    p.add_argument(
        "--seed", type=int, default=0, help="seed of the randomized draws and noise (default 0)"
    )
    p.add_argument(
        "--substeps",
        type=int,
        default=DEFAULT_SUBSTEPS,
        help=f"plant sub-steps per 1 ms (default {DEFAULT_SUBSTEPS})",
    )
    p.add_argument(
        "--model",
        dest="model_file",
        default=None,
        metavar="MODEL.yaml",
        help="the controllers' model: an identified arm (dahl-gym identify) instead of the paper's",
    )
    p.set_defaults(func=cmd_reproduce)

    p = sub.add_parser(
        "simulate",
        help="replay a torque log open-loop through the plant",
        description="Read a CSV with columns t,tau1,tau2 (s, Nm; uniform time step), hold each row's "
        "torque for one period, and write t,q1,q2,dq1,dq2,z1,z2: one row per input row, the state "
        "after that row's torque was held (its t is the input t plus one period).",
    )
    p.add_argument(
        "--torque", required=True, metavar="IN.csv", help="torque log, columns t,tau1,tau2"
    )
    p.add_argument("--out", required=True, metavar="OUT.csv", help="state log to write")
    p.add_argument(
        "--q0",
        default=None,
        metavar="Q1,Q2",
        help="initial joint angles in rad (default 0,0: hanging down)",
    )
    p.add_argument(
        "--substeps",
        type=int,
        default=DEFAULT_SUBSTEPS,
        help=f"plant sub-steps per period (default {DEFAULT_SUBSTEPS})",
    )
    p.set_defaults(func=cmd_simulate)
    p = sub.add_parser(
        "check",
        help="run the environment sanity suite on registered env ids",
        description="For each id (default: every id in dahl_gym.ENV_IDS): Gymnasium's check_env on the "
        "unwrapped env (warnings are errors), SB3's check_env, seeded determinism, single vs vector "
        "equivalence, zero residual equals the baseline's run_trial exactly, finite outputs under random "
        "actions, the return maps to info['l2t'], seeds honoured, episodes exactly the horizon long, the "
        "residual within its bound, the observation responding to the state. Prints a report; exit code 0 when "
        "every check passed, 1 if any check fails or could not run (SKIP) unless --allow-skip (checks that do not "
        "apply to an id are N/A), 2 on bad input (an unknown id, check or scenario; nothing is run).",
    )
    p.add_argument(
        "ids", nargs="*", metavar="ID", help="env ids (default: all registered arm envs)"
    )
    p.add_argument(
        "--scenario",
        default=None,
        metavar="NAME|FILE",
        help="scenario for every env (default: the id's)",
    )
    p.add_argument("--only", default=None, metavar="CHECK[,CHECK]", help="run only these checks")
    p.add_argument(
        "--allow-skip",
        action="store_true",
        help="exit 0 when checks were skipped (could not run) and none failed",
    )
    p.set_defaults(func=cmd_check)

    from dahl_gym.hardware.commands import add_serve_arguments

    from .run import add_run_arguments

    p = sub.add_parser(
        "serve",
        help="run the arm side of the hardware link (the emulator or a real driver) over UDP",
        description="Serve one arm over UDP (docs/protocol.md): a measurement every 1 ms period, the "
        "client's command applied within per-joint torque limits, velocity and joint-range trips, a "
        "watchdog and e-stop with a latched fault, zero torque on SIGINT/SIGTERM. --driver emulator runs "
        "the simulated rig of --scenario in real time or in lockstep. Binds 127.0.0.1 unless --host is "
        "given; a non-loopback address needs --key-file. Prints 'listening on udp://HOST:PORT' first.",
    )
    add_serve_arguments(p)
    p.set_defaults(func=cmd_serve)

    p = sub.add_parser(
        "run",
        help="run the paper's 10 s trial on a backend (simulator or `dahl-gym serve`) and print the table",
        description="Run baselines (or an exported residual policy) for the paper's trial on --backend "
        "(sim, or udp://HOST:PORT of a `dahl-gym serve`), print the same table as reproduce and the arm "
        "side's timing statistics (deadline misses, period jitter p50/p99/max, dropped packets). "
        "Exit code 1 if the backend fails (no server, a latched fault).",
    )
    add_run_arguments(p)
    p.set_defaults(func=cmd_run)
    _add_agent_parsers(sub)
    _add_curves_parser(sub)
    _add_identify_parser(sub)
    from .finetune import add_finetune_parser
    from .tune import add_tune_parser
    from .tune_classical import add_tune_classical_parser

    add_finetune_parser(sub)
    add_tune_classical_parser(sub)
    add_tune_parser(sub)
    from .doctor import add_doctor_parser

    add_doctor_parser(sub)
    return parser


def _add_agent_parsers(sub) -> None:
    """train / evaluate / export / sweep (docs/agents.md)."""
    p = sub.add_parser(
        "train",
        help="train a residual policy on a baseline (SAC, TD3, PPO, TQC or CrossQ; extra rl)",
        description="Train a residual policy on DahlArmResidual-v0 over --baseline on --scenario (references "
        "--reference, default family-heldout: the paper trajectory is never seen). Progress bar, TensorBoard logs "
        "(if installed), evaluation by L2_T on --eval-scenario every eval_freq steps (best model kept), "
        "checkpoints, --resume, a wall-clock --budget-min (a total over the run's sessions) and a final summary line "
        "(L2_T on the validation set: the eval scenario's held-out family trajectories). Ctrl-C saves a checkpoint "
        "(exit 130); a finished run deletes its replay buffers unless --keep-buffer. Hyperparameters: agents/hyperparams/ALGO.yml, overridden by --hp key=value.",
    )
    p.add_argument(
        "--algo",
        default="sac",
        choices=("sac", "td3", "ppo", "tqc", "crossq"),
        help="algorithm (default sac)",
    )
    p.add_argument("--baseline", default="pd-dahl", help="base controller (default pd-dahl)")
    p.add_argument("--scenario", default="randomized", metavar="NAME|FILE[,...]",
                   help="training scenario, or a mixture of rows 'NAME[:ROWS],...' (default randomized: per-episode "
                        "draws; lab is a test rig, see README 'How results are chosen')")  # fmt: skip
    p.add_argument(
        "--eval-scenario",
        default="randomized",
        metavar="NAME|FILE",
        help="the validation set, where the best model is chosen (default randomized: eval_episodes rigs of "
        "the randomized ranges with fixed seeds, on held-out family references; never a test rig)",
    )
    p.add_argument("--report-scenarios", default=None, metavar="NAME|FILE[,...]",
                   help="test rigs scored at every evaluation on the paper trajectory, for the learning curves only "
                        "(evaluations.json 'report'; never used to choose a model), e.g. lab")  # fmt: skip
    p.add_argument(
        "--reference",
        default="family-heldout",
        choices=("paper", "family", "family-heldout", "sines", "sines-heldout"),
        help="training references (default family-heldout; sines-heldout: the paper's form, its constants "
        "drawn; the validation set then uses the same family)",
    )
    p.add_argument(
        "--steps", type=int, default=None, help="total env steps (default: the YAML's n_timesteps)"
    )
    p.add_argument(
        "--budget-min", type=float, default=None, metavar="MIN", help="wall-clock budget in minutes"
    )
    p.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    p.add_argument("--out", required=True, metavar="DIR", help="run folder, e.g. runs/NAME")
    p.add_argument(
        "--hp",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="hyperparameter override (repeatable)",
    )
    p.add_argument(
        "--hyperparams", default=None, metavar="FILE", help="another hyperparameter YAML file"
    )
    p.add_argument("--backend", dest="learner_backend", default=None, choices=("torch", "jax"),
                   help="the learner's framework (default: the YAML's backend, torch): jax runs SBX's SAC, TQC, TD3 "
                        "or CrossQ (extra jax: sbx-rl); the export is the same numpy policy.npz")  # fmt: skip
    p.add_argument(
        "--resume",
        nargs="?",
        const="latest",
        default=None,
        metavar="CKPT|DIR",
        help="continue from a checkpoint (default: the newest in --out), keeping the step count",
    )
    p.add_argument(
        "--overwrite", action="store_true", help="start afresh in an --out that holds a run"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--keep-buffer", action="store_true",
                   help="keep the replay buffer (~49 MB) once the run has finished (default: deleted then; an interrupted "
                        "run always keeps it, to resume)")  # fmt: skip
    p.add_argument(
        "--model",
        dest="model_file",
        default=None,
        metavar="MODEL.yaml",
        help="the baseline's (and observer's) model: an identified arm (dahl-gym identify) instead of the paper's",
    )
    p.set_defaults(func=cmd_train)

    p = sub.add_parser(
        "evaluate",
        help="compare the baselines and residual policies on scenarios over seeds",
        description="Run the four baselines (--baselines) and each policy (a run folder or an exported .npz; "
        "--group A,B,C pools several runs, e.g. training seeds, into one row) on the paper trajectory of each "
        "scenario for --seeds seeds, all through the same trial loop. Prints a Markdown table (mean L2_T with 95 % "
        "CI; beside it the torque's smoothness per joint: dtau RMS, the RMS of the applied torque's sample-to-sample "
        "change in Nm per 1 ms sample, and the share of the torque's power above 50 Hz; peaks per joint, RMS torque, "
        "change against the base controller), writes evaluation.json, evaluation.md, Fig. 10-style bars and error "
        "histories to --out, named by each scenario's name (a scenario file's name, not its path). "
        "Scenario lab-matched = lab with the model's friction.",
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
    p.add_argument("--scenarios", default="lab,paper", help="comma-separated (default lab,paper)")
    p.add_argument("--seeds", type=int, default=5, help="seeds per entry (default 5)")
    p.add_argument(
        "--baselines", default="id-static,id-dahl,pd-static,pd-dahl", help="baselines to include"
    )
    p.add_argument(
        "--no-baselines",
        action="store_true",
        help="only the policies (and their bases, for the change)",
    )
    p.add_argument(
        "--model",
        default="best",
        help="for run folders: best (default), final, latest or a .zip; a "
        "MODEL.yaml (dahl-gym identify) instead gives the baselines that identified model",
    )
    p.add_argument(
        "--backend",
        default=None,
        metavar="udp://HOST:PORT",
        help="also evaluate on this arm (a `dahl-gym serve` emulator or real arm), one trial per seed",
    )
    p.add_argument(
        "--timeout",
        type=float,
        default=20.0,
        help="--backend: s to wait for the arm side (default 20)",
    )
    p.add_argument(
        "--out",
        default="runs/evaluate",
        metavar="DIR",
        help="output folder (default runs/evaluate)",
    )
    from .run import add_dob_arguments

    add_dob_arguments(p)
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser(
        "export",
        help="export a run's deterministic actor to a plain-array .npz",
        description="Write the deterministic actor (weights, activation, observation normalisation, action "
        "scaling) and JSON metadata (baseline and gains, scenario, action period, versions) into one .npz "
        "without pickled objects, for agents.ResidualController (numpy only; the hardware backend).",
    )
    p.add_argument("run", nargs="+", metavar="RUN",
                   help="training run folder (or an exported .npz); several: one ensemble file, whose action is the "
                        "members' mean (same baseline, action period, bound and observation)")  # fmt: skip
    p.add_argument("--out", required=True, metavar="POLICY.npz", help="file to write")
    p.add_argument(
        "--model", default="best", help="best (default), final, latest or a .zip in the run"
    )
    p.set_defaults(func=cmd_export)

    p = sub.add_parser(
        "validate",
        help="score policies on the validation set their runs chose on (never a test rig)",
        description="Score each policy (a run folder, an exported .npz or ensemble) and --ensemble A,B,... groups "
        "(the members' mean action) on the validation set of their training runs, rebuilt from each run's "
        "config.json: eval_episodes rigs of the eval scenario seeded eval_seed + i, on held-out family "
        "references. Prints mean L2_T (rad/s), the mean per-row ratio to the baseline (zero residual) and "
        "joint 1's torque-change ratio; --out writes the rows as JSON. For choices made after training.",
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
    p.add_argument("--out", default=None, metavar="FILE.json", help="also write the results here")
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser(
        "sweep",
        help="train seeds x baselines x algorithms x scenarios, then evaluate them",
        description="Run the jobs of a sweep CONFIG (YAML, see docs/agents.md) on a local process pool, or as "
        "Ray tasks on an existing cluster with --ray ADDRESS, then write the evaluation table to its out folder. "
        "One line per job start and finish with the sweep's ETA. A rerun skips finished jobs and resumes interrupted "
        "ones from their newest checkpoint with the rest of their wall-clock budget. Ctrl-C: the running jobs save a "
        "checkpoint and stop, no new one starts (exit 130); a second Ctrl-C quits at once.",
    )
    p.add_argument("config", metavar="CONFIG", help="sweep YAML")
    p.add_argument(
        "--ray", default=None, metavar="ADDRESS", help="Ray cluster address (e.g. 127.0.0.1:6379)"
    )
    p.add_argument(
        "--workers", type=int, default=None, help="local pool size (default: the config's)"
    )
    p.add_argument("--out", default=None, metavar="DIR", help="override the config's out folder")
    p.add_argument("--force", action="store_true", help="re-run finished jobs")
    p.add_argument(
        "--keep-buffer",
        action="store_true",
        help="keep finished runs' replay buffers (default: deleted once a run finishes)",
    )
    p.set_defaults(func=cmd_sweep)


# --- identify (dahl_gym.identification, docs/identification.md) ---------------------------
DEFAULT_LOG_CUTOFF = 10.0  # Hz, fits.FILTER_CUTOFF (not imported: scipy is optional)


def cmd_identify(args: argparse.Namespace) -> int:
    """Run the identification experiments on an arm (or fit a log) and write the model folder."""
    try:
        import scipy  # noqa: F401
    except ImportError:
        raise InputError(
            "identify needs scipy, in the 'identify' extra: pip install -e '.[identify]'"
        ) from None
    from dahl_gym.identification.experiments import EXPERIMENTS
    from dahl_gym.identification.fits import IdentificationError
    from dahl_gym.identification.report import identify, load_log

    out = Path(args.out)
    try:
        if args.log is not None:
            if args.backend is not None or args.only is not None:
                raise InputError(
                    "--log fits a recorded log; it takes --experiment, not --backend or --only"
                )
            if args.experiment is None:
                raise InputError(f"--log needs --experiment ({'|'.join(EXPERIMENTS)})")
            from dahl_gym.identification.logfile import parse_columns, read_any_log
            from dahl_gym.identification.report import identify_logs

            columns = parse_columns(args.columns)
            if args.experiment == "rigid-body":
                # rigid-body logs alone (one or several, fitted together): friction fitted with the rigid body
                logs = [read_any_log(path, "rigid-body", columns) for path in args.log]
                for lg in logs:
                    print(f"dahl-gym identify: {lg.note}", file=sys.stderr)
                identify_logs(logs, out=out, cutoff=args.cutoff, source={"log": [str(p) for p in args.log], "experiment": args.experiment,
                                                                         "columns": args.columns})  # fmt: skip
            else:
                if len(args.log) > 1:
                    raise InputError(
                        f"--log: several logs are fitted together for --experiment rigid-body only, not {args.experiment}"
                    )
                if args.cutoff != DEFAULT_LOG_CUTOFF:
                    raise InputError("--cutoff is for --experiment rigid-body logs")
                if columns:
                    log = read_any_log(args.log[0], args.experiment, columns)
                    print(f"dahl-gym identify: {log.note}", file=sys.stderr)
                else:
                    log = load_log(args.log[0], args.experiment)
                identify(None, out=out, logs={args.experiment: log}, source={"log": str(args.log[0]), "experiment": args.experiment},
                         progress=not args.no_progress)  # fmt: skip
        else:
            if args.experiment is not None:
                raise InputError(
                    "--experiment names a --log's experiment; to rerun one experiment on the arm use --only"
                )
            from dahl_gym import ArmError, open_arm

            backend = args.backend or "sim"
            if backend != "sim" and not backend.startswith("udp://"):
                raise InputError(f"--backend must be sim or udp://HOST:PORT, got {backend!r}")
            if backend != "sim" and args.scenario is not None:
                raise InputError("--scenario is for --backend sim (a server runs its own scenario)")
            scenario = args.scenario or "paper"
            if backend == "sim":
                from dahl_gym.scenarios import get_scenario

                try:
                    get_scenario(scenario)
                except ValueError as exc:
                    raise InputError(f"--scenario: {exc}") from None
            try:
                arm = (
                    open_arm("sim", scenario=scenario, rng=args.seed)
                    if backend == "sim"
                    else open_arm(backend, timeout=args.timeout)
                )
            except (ValueError, OSError) as exc:
                raise InputError(f"--backend: {exc}") from None
            except ArmError as exc:
                print(f"dahl-gym identify: error: {exc}", file=sys.stderr)
                return 1
            try:
                identify(arm, out=out, only=args.only, seed=args.seed, progress=not args.no_progress,
                         source={"backend": backend, "scenario": scenario if backend == "sim" else None, "seed": args.seed})  # fmt: skip
            except ArmError as exc:
                print(f"dahl-gym identify: error: {exc}", file=sys.stderr)
                return 1
            finally:
                arm.close()
    except IdentificationError as exc:
        raise InputError(str(exc)) from None
    print(f"wrote {out / 'model.yaml'}, report.md, data/ and figures/ to {out}/")
    return 0


def _add_identify_parser(sub) -> None:
    p = sub.add_parser(
        "identify",
        help="identify an arm's model (rigid body, Dahl friction with fc+/fc-) and write my_arm/model.yaml",
        description="Run the identification experiments through the sample interface on --backend (the simulated "
        "rig of --scenario, or udp://HOST:PORT of a `dahl-gym serve`): constant-velocity friction plateaus per joint, "
        "presliding sinusoids and steps, a Fourier excitation and a held-out validation segment (about 2.3 min of arm "
        "time, announced, with progress). Fit friction (fc+, fc-, fv, Stribeck when the data show it), presliding "
        "stiffness sigma0 (and sigma1 when resolved) and the rigid-body base parameters, each with its standard error "
        "and 95 % interval; validate on the held-out segment; write model.yaml, report.md, the raw CSV data and "
        "figures to --out (all at once: nothing is written on an error). Or fit logs recorded elsewhere: --log FILE.csv "
        "[FILE.csv ...] --experiment NAME (columns t,tau1,tau2,q1,q2[,dq1,dq2], or the file's own names with --columns; "
        "non-uniform time is resampled to the median step, and said so). Rigid-body logs alone give the rigid body, the "
        "elbow rotor inertia when resolved, and Coulomb/viscous friction fitted with it. docs/identification.md.",
    )
    p.add_argument(
        "--backend", default=None, metavar="sim|udp://HOST:PORT", help="the arm (default sim)"
    )
    p.add_argument(
        "--scenario",
        default=None,
        metavar="NAME|FILE",
        help="--backend sim: the rig (default paper)",
    )
    p.add_argument("--out", default="my_arm", metavar="DIR", help="output folder (default my_arm)")
    p.add_argument(
        "--only",
        default=None,
        choices=("friction", "presliding", "rigid-body"),
        help="rerun one experiment; the others' data are read from --out/data",
    )
    p.add_argument(
        "--log",
        default=None,
        nargs="+",
        metavar="FILE.csv",
        help="fit recorded log(s) instead of running experiments; several rigid-body logs are fitted together",
    )
    p.add_argument(
        "--columns",
        default=None,
        metavar="MAP",
        help="--log: the file's own column names, t=COL,q1=COL,q2=COL,tau1=COL,tau2=COL[,dq1=COL,dq2=COL], or a "
        "preset: dfki (DFKI double_pendulum records, tau_meas), dfki-con (tau_con), dfki-short (time,pos1,..,tau1)",
    )
    p.add_argument(
        "--cutoff",
        type=float,
        default=DEFAULT_LOG_CUTOFF,
        metavar="HZ",
        help=f"--log rigid-body: the zero-phase low-pass of q and tau, Hz (default {DEFAULT_LOG_CUTOFF:g}; choose it "
        "on your development logs, docs/identification.md)",
    )
    p.add_argument(
        "--experiment",
        default=None,
        choices=("friction", "presliding", "rigid-body"),
        help="--log: which experiment it holds",
    )
    p.add_argument("--seed", type=int, default=0, help="the simulated rig's noise seed (default 0)")
    p.add_argument(
        "--timeout", type=float, default=20.0, help="udp: s to wait for the arm side (default 20)"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_identify)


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
