"""The ``dahl-gym`` command line.

    dahl-gym reproduce [--out DIR]                    the paper's four-controller comparison
    dahl-gym simulate --torque IN.csv --out OUT.csv   open-loop replay of a torque log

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


# --- reproduce -----------------------------------------------------------------------
def cmd_reproduce(args: argparse.Namespace) -> int:
    from baselines.compare import compare_baselines, format_table, torque_ramp_response
    from dahl_gym import figures
    from dahl_gym.params import PlantParams
    from dahl_gym.trajectory import desired_velocity

    out = Path(args.out)
    result = compare_baselines(PlantParams(), scenario="paper", substeps=args.substeps)
    print(format_table(result))
    # Everything goes to a staging folder first, then moves into place.
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out, prefix=".staging-") as staging:
        stage = Path(staging)
        first = next(iter(result.trials.values()))
        figures.desired_velocity_figure(first.t, desired_velocity(first.t), stage / "fig5_desired_velocity.png")
        titles = {
            "id-static": "fig6_id_static",
            "id-dahl": "fig7_id_dahl",
            "pd-static": "fig8_pd_static",
            "pd-dahl": "fig9_pd_dahl",
        }
        for name, trial in result.trials.items():
            figures.velocity_error_figure(
                trial.t, trial.velocity_error[:, 0], f"Velocity error, {name} ({result.scenario})", stage / f"{titles[name]}.png"
            )
        names = list(result.trials)
        figures.l2t_bar_figure(names, [result.l2t(n) for n in names], stage / "fig10_l2t.png")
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
        raise InputError(f"{path}: missing column(s) {', '.join(missing)} (need {','.join(SIM_IN_COLUMNS)}, got {','.join(header)})")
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
            raise InputError(f"{path}: time steps must be uniform and increasing (got steps from {steps.min():g} to {steps.max():g} s)")
    else:
        period = 1e-3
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


# --- parser --------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    from dahl_gym.plant import DEFAULT_SUBSTEPS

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
        "(h = 1 ms, arm at rest at q = 0), print the table beside the paper's hardware figures, "
        "and write results.json and figures (Figs. 1, 5-10) to --out.",
    )
    p.add_argument("--out", default="runs/reproduce", help="output folder (default: runs/reproduce)")
    p.add_argument("--substeps", type=int, default=DEFAULT_SUBSTEPS, help=f"plant sub-steps per 1 ms (default {DEFAULT_SUBSTEPS})")
    p.set_defaults(func=cmd_reproduce)

    p = sub.add_parser(
        "simulate",
        help="replay a torque log open-loop through the plant",
        description="Read a CSV with columns t,tau1,tau2 (s, Nm; uniform time step), hold each row's "
        "torque for one period, and write t,q1,q2,dq1,dq2,z1,z2: one row per input row, the state "
        "after that row's torque was held (its t is the input t plus one period).",
    )
    p.add_argument("--torque", required=True, metavar="IN.csv", help="torque log, columns t,tau1,tau2")
    p.add_argument("--out", required=True, metavar="OUT.csv", help="state log to write")
    p.add_argument("--q0", default=None, metavar="Q1,Q2", help="initial joint angles in rad (default 0,0: hanging down)")
    p.add_argument("--substeps", type=int, default=DEFAULT_SUBSTEPS, help=f"plant sub-steps per period (default {DEFAULT_SUBSTEPS})")
    p.set_defaults(func=cmd_simulate)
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


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
