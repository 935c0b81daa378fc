"""``dahl-gym serve`` and ``dahl-gym run``: their arguments and their bodies.

:mod:`dahl_gym_cli` holds the two sub-parsers and the ``cmd_*`` entry points; the work
is here so that the CLI module stays small. Bad input raises the CLI's ``InputError``
(exit code 2); a backend failure (no server, a latched fault) exits with code 1.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
from pathlib import Path

DEFAULT_PORT = 5005
CONTROLLER_CHOICES = ("id-static", "id-dahl", "pd-static", "pd-dahl")


def _floats(text: str, count: int, what: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != count or any(math.isnan(v) for v in values):
        raise argparse.ArgumentTypeError(f"{what}: expected {count} comma-separated numbers, got {text!r}")
    return values


def add_serve_arguments(p: argparse.ArgumentParser) -> None:
    from .safety import SafetyLimits

    d = SafetyLimits()
    p.add_argument("--driver", default="emulator", help="emulator (default) or package.module:ClassName of a real driver")
    p.add_argument("--scenario", default="paper", metavar="NAME|FILE", help="the emulator's scenario: paper (default), lab, randomized or a file")
    p.add_argument("--mode", choices=("realtime", "lockstep"), default="realtime", help="real time at 1 ms (default) or lockstep (emulator only)")
    p.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1; any other needs --key-file)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"UDP port (default {DEFAULT_PORT}; 0 = any free port, printed)")
    p.add_argument("--key-file", default=None, help="shared key (hex or raw, >= 16 bytes, mode 600: head -c 32 /dev/urandom > KEY && chmod 600 KEY); every packet is then HMAC-SHA256 signed")
    p.add_argument("--torque-limit", type=lambda s: _floats(s, 2, "--torque-limit"), default=d.torque_limit, metavar="T1,T2",
                   help=f"per-joint clip, Nm (default {d.torque_limit[0]:g},{d.torque_limit[1]:g})")  # fmt: skip
    p.add_argument("--velocity-limit", type=lambda s: _floats(s, 2, "--velocity-limit"), default=d.velocity_limit, metavar="V1,V2",
                   help=f"trip on |measured qdot|, rad/s (default {d.velocity_limit[0]:g},{d.velocity_limit[1]:g})")  # fmt: skip
    p.add_argument("--joint-range", type=lambda s: _floats(s, 4, "--joint-range"), default=d.flat_joint_range, metavar="MIN1,MAX1,MIN2,MAX2",
                   help="trip outside these angles, rad (default -pi,pi,-pi,pi)")  # fmt: skip
    p.add_argument("--watchdog", type=int, default=d.watchdog_periods, metavar="N",
                   help=f"periods without a valid command before zero torque and a latched fault (default {d.watchdog_periods})")  # fmt: skip
    p.add_argument("--lockstep-timeout", type=float, default=d.lockstep_timeout, metavar="S", help="the watchdog in lockstep mode, s of wall time (default 2)")
    p.add_argument("--log-dir", default=None, metavar="DIR", help="write each episode as DIR/episode-NNNN.csv (replayable by simulate)")
    p.add_argument("--seed", type=int, default=0, help="the emulator's rig seed when a client gives none (default 0)")
    p.add_argument("--rt-priority", type=int, default=None, metavar="P", help="run the loop at SCHED_FIFO priority P (needs the privilege)")


def serve(args: argparse.Namespace, input_error: type[Exception]) -> int:
    from ..params import ParameterError
    from .drivers import load_driver
    from .protocol import load_key, require_key_for
    from .safety import SafetyLimits
    from .server import STOP_SIGNALS, ArmServer, set_realtime_priority

    try:
        key = load_key(args.key_file) if args.key_file else None
        require_key_for(args.host, key, "--host")
        j = args.joint_range
        limits = SafetyLimits(
            torque_limit=args.torque_limit, velocity_limit=args.velocity_limit, joint_range=((j[0], j[1]), (j[2], j[3])),
            watchdog_periods=args.watchdog, lockstep_timeout=args.lockstep_timeout,
        )  # fmt: skip
        driver = load_driver(args.driver, scenario=args.scenario, seed=args.seed)
    except (ParameterError, ValueError, OSError) as exc:
        raise input_error(str(exc)) from None
    try:
        server = ArmServer(driver, mode=args.mode, host=args.host, port=args.port, key=key, limits=limits, log_dir=args.log_dir)
    except ValueError as exc:
        raise input_error(str(exc)) from None
    except OSError as exc:
        raise input_error(f"cannot bind {args.host}:{args.port}: {exc}") from None
    if args.rt_priority is not None:
        problem = set_realtime_priority(args.rt_priority)
        if problem:
            print(f"dahl-gym serve: warning: {problem}", file=sys.stderr, flush=True)
    for sig in STOP_SIGNALS:  # SIGHUP, SIGQUIT, ... too: every catchable end goes through the zero-torque stop
        signal.signal(sig, server.request_stop)
    print(
        f"dahl-gym serve: listening on {server.uri} ({driver.describe()}, {args.mode}, "
        f"watchdog {limits.watchdog_periods} periods, {'HMAC' if key else 'no key'})",
        flush=True,
    )
    server.run()  # an exception propagates after the zero write and the disable
    for sig in STOP_SIGNALS:  # the arm is safe now; a second signal must not kill the exit
        signal.signal(sig, signal.SIG_IGN)
    print("dahl-gym serve: stopped with zero torque, driver disabled", flush=True)
    return 0


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--backend", default="sim", metavar="sim|udp://HOST:PORT", help="the simulator (default) or a `dahl-gym serve` server")
    p.add_argument("--controller", default="all", metavar="NAME[,NAME...]|all",
                   help=f"baseline(s): {', '.join(CONTROLLER_CHOICES)} or all (default)")  # fmt: skip
    p.add_argument("--policy", default=None, metavar="FILE", help="an exported residual policy (policy.npz) instead of a bare baseline")
    p.add_argument("--scenario", default=None, metavar="NAME|FILE", help="--backend sim only (default paper); a server runs its own")
    p.add_argument("--duration", type=float, default=10.0, help="trial length, s (default 10, the paper's T)")
    p.add_argument("--seed", type=int, default=0, help="the simulated rig's seed: draws and noise (default 0, as reproduce)")
    p.add_argument("--key-file", default=None, help="shared key for a non-loopback server (or DAHL_GYM_KEY_FILE)")
    p.add_argument("--timeout", type=float, default=2.0, help="s to wait for the server before giving up (default 2)")
    p.add_argument("--out", default=None, metavar="DIR", help="write results.json and a replayable log NAME.csv per controller")
    p.add_argument("--rt-priority", type=int, default=None, metavar="P", help="run this client at SCHED_FIFO priority P (needs the privilege)")


def find_policy_loader():
    """``agents.ResidualController`` (the exported-policy runner, numpy only), or None if the
    ``agents`` package of this distribution cannot be imported."""
    import importlib

    for module in ("agents", "agents.residual", "agents.residual_controller", "agents.export", "agents.controller"):
        try:
            mod = importlib.import_module(module)
        except ImportError:
            continue
        loader = getattr(mod, "ResidualController", None)
        if loader is not None:
            return loader
    return None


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
    from baselines import make_controller

    from ..arm import ArmError, open_arm
    from ..params import ParameterError
    from ..runner import run_trial
    from .protocol import load_key

    names = CONTROLLER_CHOICES if args.controller == "all" else tuple(n.strip() for n in args.controller.split(","))
    unknown = [n for n in names if n not in CONTROLLER_CHOICES]
    if unknown:
        raise input_error(f"--controller: unknown {', '.join(unknown)}; valid: {', '.join(CONTROLLER_CHOICES)} or all")
    policy = load_policy(args.policy, input_error) if args.policy else None
    if not (math.isfinite(args.duration) and args.duration > 0):
        raise input_error(f"--duration must be > 0 s, got {args.duration}")
    if args.backend != "sim" and args.scenario is not None:
        raise input_error("--scenario applies to --backend sim; a server runs the scenario given to `dahl-gym serve --scenario`")
    try:
        key = load_key(args.key_file) if args.key_file else None
        extra = {"scenario": args.scenario or "paper"} if args.backend == "sim" else {"key": key, "timeout": args.timeout}
        arm = open_arm(args.backend, **extra)
    except ParameterError as exc:
        raise input_error(f"--scenario: {exc}") from None
    except (ValueError, OSError) as exc:
        raise input_error(f"--backend: {exc}") from None
    except ArmError as exc:
        print(f"dahl-gym run: error: {exc}", file=sys.stderr)
        return 1
    if args.rt_priority is not None:
        from .server import set_realtime_priority

        problem = set_realtime_priority(args.rt_priority)
        if problem:
            print(f"dahl-gym run: warning: {problem}", file=sys.stderr, flush=True)
    results = {}
    try:
        controllers = {getattr(policy, "name", "policy"): policy} if policy is not None else {n: make_controller(n) for n in names}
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
        scenario_name = driver.split(":", 1)[1] if driver.startswith("emulator:") else f"hardware ({driver})"
    print(format_run_table(results, scenario_name or "paper", arm.name))
    if args.out:
        _write_run_outputs(Path(args.out), results, arm.name, scenario_name)
    return 0


def format_run_table(trials: dict, scenario_name: str, arm_name: str) -> str:
    """The table of ``dahl-gym reproduce`` (all four controllers: the same text; fewer:
    their rows), then the arm and the arm side's timing statistics."""
    from baselines.compare import PAPER_PEAKS_DEG_S, Comparison, format_table

    from ..runner import format_timing_table
    from ..scenarios import SCENARIOS, Scenario

    scenario = SCENARIOS.get(scenario_name) or Scenario(name=scenario_name)
    if set(trials) == set(PAPER_PEAKS_DEG_S):
        table = format_table(Comparison(scenario=scenario, trials={k: trials[k] for k in PAPER_PEAKS_DEG_S}, seed=0))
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
            lines.append(f"| {name} | {float(trial.l2t()[0]):.5f} | {p1:.3f} | {p2:.3f} | {h1} | {h2} |")
        table = "\n".join(lines)
    scored = {t.scored_on for t in trials.values()}
    return "\n".join([table, "", f"Backend: {arm_name}; L2_T on the {'/'.join(sorted(scored))} velocity", "",
                      format_timing_table(trials)])  # fmt: skip


def _write_run_outputs(out: Path, results: dict, backend_name: str, scenario_name: str | None) -> None:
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
        _atomic(out / f"{name}.csv", r.log_csv())
    _atomic(out / "results.json", json.dumps(summary, indent=2) + "\n")
    print(f"\nwrote {out / 'results.json'} and the logs {', '.join(f'{n}.csv' for n in results)} to {out}/")


def _atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
