"""``dahl-gym identify``: identify an arm's model (dahl_gym.identification,
docs/identification.md)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .common import InputError, add_no_progress_option

DEFAULT_LOG_CUTOFF = 10.0  # Hz, fits.FILTER_CUTOFF (not imported: scipy is optional)


def add_identify_parser(sub) -> None:
    from dahl_gym.cli_options import add_number, add_string

    p = sub.add_parser(
        "identify",
        help="identify an arm's model (rigid body, Dahl friction with fc+/fc-) and write my_arm/model.yaml",
        description="""Run the identification experiments through the sample interface on --backend
        (the simulated rig of --scenario, or udp://HOST:PORT of a `dahl-gym serve`):
        constant-velocity friction plateaus per joint, presliding sinusoids and steps, a Fourier
        excitation and a held-out validation segment (about 2.3 min of arm time, announced, with
        progress). Fit friction (fc+, fc-, fv, Stribeck when the data show it), presliding
        stiffness sigma0 (and sigma1 when resolved) and the rigid-body base parameters, each with
        its standard error and 95 % interval; validate on the held-out segment; write model.yaml,
        report.md, the raw CSV data and figures to --out (all at once: nothing is written on an
        error). Or fit logs recorded elsewhere: --log FILE.csv [FILE.csv ...] --experiment NAME
        (columns t,tau1,tau2,q1,q2[,dq1,dq2], or the file's own names with --columns; non-uniform
        time is resampled to the median step, and said so). Rigid-body logs alone give the rigid
        body, the elbow rotor inertia when resolved, and Coulomb/viscous friction fitted with it.
        docs/identification.md.""",
    )
    p.add_argument("--backend", metavar="sim|udp://HOST:PORT", help="the arm (default sim)")
    p.add_argument(
        "--scenario",
        metavar="NAME|FILE",
        help="--backend sim: the rig (default paper)",
    )
    add_string(p, "--out", "my_arm", "output folder", metavar="DIR")
    p.add_argument(
        "--only",
        choices=("friction", "presliding", "rigid-body"),
        help="rerun one experiment; the others' data are read from --out/data",
    )
    p.add_argument(
        "--log",
        nargs="+",
        metavar="FILE.csv",
        help="fit recorded log(s) instead of running experiments; several rigid-body logs are fitted together",
    )
    p.add_argument(
        "--columns",
        metavar="MAP",
        help="--log: the file's own column names, t=COL,q1=COL,q2=COL,tau1=COL,tau2=COL[,dq1=COL,dq2=COL], or a "
        "preset: dfki (DFKI double_pendulum records, tau_meas), dfki-con (tau_con), dfki-short (time,pos1,..,tau1)",
    )
    add_number(
        p,
        "--cutoff",
        DEFAULT_LOG_CUTOFF,
        "--log rigid-body: the zero-phase low-pass of q and tau, Hz",
        note="; choose it on your development logs, docs/identification.md",
        metavar="HZ",
    )
    p.add_argument(
        "--experiment",
        choices=("friction", "presliding", "rigid-body"),
        help="--log: which experiment it holds",
    )
    add_number(p, "--seed", 0, "the simulated rig's noise seed")
    add_number(p, "--timeout", 20.0, "udp: s to wait for the arm side")
    add_no_progress_option(p, "no progress bars")
    p.set_defaults(func=cmd_identify)


def cmd_identify(args: argparse.Namespace) -> int:
    """Run the identification experiments on an arm (or fit a log) and write the model folder."""
    try:
        import scipy  # noqa: F401
    except ImportError:
        raise InputError(
            "identify needs scipy, in the 'identify' extra: pip install -e '.[identify]'"
        ) from None
    from dahl_gym.identification.fits import IdentificationError

    out = Path(args.out)
    try:
        if args.log is not None:
            _identify_logs(args, out)
        elif _identify_arm(args, out) != 0:
            return 1
    except IdentificationError as exc:
        raise InputError(str(exc)) from None
    print(f"wrote {out / 'model.yaml'}, report.md, data/ and figures/ to {out}/")
    return 0


def _identify_logs(args: argparse.Namespace, out: Path) -> None:
    """--log: fit recorded logs of one experiment (several rigid-body logs together)."""
    from dahl_gym.identification.experiments import EXPERIMENTS
    from dahl_gym.identification.report import identify, load_log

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


def _identify_arm(args: argparse.Namespace, out: Path) -> int:
    """The experiments on --backend (sim: --scenario's rig); 1 if the arm fails, else 0."""
    from dahl_gym.identification.report import identify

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
    return 0
