"""``dahl-gym reproduce``: the paper's four controllers on a scenario's rig, the table and
the paper's figures."""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

from .common import InputError, add_model_option, model_arg

REPRODUCE_OUT = Path("runs/reproduce")


def add_reproduce_parser(sub) -> None:
    from dahl_gym.cli_options import add_number
    from dahl_gym.plant import DEFAULT_SUBSTEPS
    from dahl_gym.scenarios import scenario_help

    p = sub.add_parser(
        "reproduce",
        help="run the paper's four controllers and print the L2_T / peak-error table",
        description="""Run id-static, id-dahl, pd-static and pd-dahl for the paper's 10 s trial (h
        = 1 ms, arm at rest at q = 0) on a scenario's rig, print the table beside the paper's
        hardware figures, and write results.json (with the scenario's full parameter set) and
        figures (Figs. 1, 5-10) to --out.""",
    )
    p.add_argument(
        "--out",
        help="output folder (default: runs/reproduce; with --model a fresh "
        "runs/reproduce-NAME[-N], printed)",
    )
    p.add_argument(
        "--scenario",
        default="paper",
        metavar="NAME|FILE",
        help=scenario_help(),
    )
    add_number(p, "--seed", 0, "seed of the randomized draws and noise")
    add_number(p, "--substeps", DEFAULT_SUBSTEPS, "plant sub-steps per 1 ms")
    add_model_option(p, "the controllers'")
    p.set_defaults(func=cmd_reproduce)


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

    model = model_arg(args)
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
