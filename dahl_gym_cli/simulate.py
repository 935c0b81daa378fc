"""``dahl-gym simulate``: open-loop replay of a torque log through the plant."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from .common import InputError, atomic_write_text

SIM_IN_COLUMNS = ("t", "tau1", "tau2")
SIM_OUT_COLUMNS = ("t", "q1", "q2", "dq1", "dq2", "z1", "z2")


def add_simulate_parser(sub) -> None:
    from dahl_gym.cli_options import add_number
    from dahl_gym.plant import DEFAULT_SUBSTEPS

    p = sub.add_parser(
        "simulate",
        help="replay a torque log open-loop through the plant",
        description="""Read a CSV with columns t,tau1,tau2 (s, Nm; uniform time step), hold each
        row's torque for one period, and write t,q1,q2,dq1,dq2,z1,z2: one row per input row, the
        state after that row's torque was held (its t is the input t plus one period).""",
    )
    p.add_argument(
        "--torque", required=True, metavar="IN.csv", help="torque log, columns t,tau1,tau2"
    )
    p.add_argument("--out", required=True, metavar="OUT.csv", help="state log to write")
    p.add_argument(
        "--q0",
        metavar="Q1,Q2",
        help="initial joint angles in rad (default 0,0: hanging down)",
    )
    add_number(p, "--substeps", DEFAULT_SUBSTEPS, "plant sub-steps per period")
    p.set_defaults(func=cmd_simulate)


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
    atomic_write_text(Path(args.out), "\n".join(lines) + "\n")
    print(f"simulated {len(t)} periods of {period * 1e3:g} ms; wrote {args.out}")
    return 0
