"""The identification acceptance tables (docs/results/identification.md).

    python -m benchmarks.identification coverage [--seeds 10]      paper plant, lab sensing/actuation
    python -m benchmarks.identification control [--rigs lab,rig-a,rig-b]   L2_T: nominal / identified / oracle
    python -m benchmarks.identification errors [--rigs randomized@11,...,randomized@16]   the model's errors
    python -m benchmarks.identification real [--torque meas|con] [--cutoff HZ]  a real arm's logs (DFKI)

``coverage``: ``dahl-gym identify`` on ``dahl_gym/data/identification/paper-lab-io.yaml``
(the paper's plant, so the model class contains the truth) for each noise seed; per
parameter the worst relative error and how often the truth is inside the reported 95 %
interval; the fit's CPU time. ``control``: per rig, identify it (seed 0), then each of
the four baselines on the paper trajectory (seed 0, as ``dahl-gym reproduce``) with the
paper's model (nominal), the identified model, and the oracle (the rig's own truth arm
and Dahl numbers with fc±, from ``Scenario.truth_params()``); the share of the oracle's
gain that identification reaches, ``(nominal - identified) / (nominal - oracle)``.
``errors``: per rig, identify it (seed 0) and print each model parameter's relative error
against the rig's truth (``truth / identified - 1``: the scenario file's ``mismatch``
convention, with the Coulomb level the mean of fc+ and fc-), then the largest |error| over
the rigs rounded up to 0.05: ranges for training around an identified model that are as
wide as identification has been seen to be wrong (``agents/sweeps/*-identified-tight.yaml``).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from agents.sweep import scenario_label  # a scenario file's stem, never its path
from baselines import CONTROLLERS, make_controller
from dahl_gym import open_arm
from dahl_gym.cli_options import add_flag
from dahl_gym.identification.fits import IdentificationError
from dahl_gym.identification.report import identify
from dahl_gym.params import DahlParams
from dahl_gym.runner import run_trial
from dahl_gym.scenarios import SCENARIO_DATA, get_scenario

from . import cli_parser

PAPER_LAB_IO = (
    Path(__file__).resolve().parent.parent
    / "dahl_gym"
    / "data"
    / "identification"
    / "paper-lab-io.yaml"
)
RIGS = {
    "lab": "lab",
    "rig-a": str(SCENARIO_DATA / "rig-a.yaml"),
    "rig-b": str(SCENARIO_DATA / "rig-b.yaml"),
}


def frozen_draw(seed: int):
    """One ``randomized`` draw (``default_rng(seed)``) frozen into a fixed rig named ``randomized@SEED``."""
    import dataclasses

    import numpy as np

    scenario = get_scenario("randomized")
    values = scenario.sample(np.random.default_rng(int(seed)))
    row = {
        k: (
            tuple(v[0].tolist())
            if np.ndim(v[0])
            else v[0].item()
            if hasattr(v[0], "item")
            else v[0]
        )
        for k, v in values.items()
    }
    return dataclasses.replace(scenario, randomize=(), name=f"randomized@{int(seed)}").with_values(
        row
    )


def rig(name: str):
    """A rig by name: ``lab``, ``rig-a``, ``rig-b``, ``randomized@SEED`` (a frozen draw) or a scenario file."""
    if name.startswith("randomized@"):
        return frozen_draw(int(name.partition("@")[2]))
    return RIGS.get(name, name)


def truth_values(scenario) -> dict[str, float]:
    """The truth of every identified parameter (flat keys as IdentifiedModel.estimates)."""
    truth = get_scenario(scenario).truth_params()
    out = {
        f"arm.{k}": getattr(truth.arm, k)
        for k in ("inertia_11", "inertia_22", "coupling", "gravity_moment_1", "gravity_moment_2")
    }
    for j in range(2):
        p = f"friction.joint{j + 1}."
        out[p + "sigma0"] = truth.friction.sigma0[j]
        out[p + "coulomb_positive"] = truth.friction.coulomb[j]
        out[p + "coulomb_negative"] = truth.coulomb_negative[j]
        out[p + "viscous"] = truth.friction.viscous[j]
    return out


def coverage(seeds: int) -> str:
    truth = truth_values(PAPER_LAB_IO)
    rows: dict[str, list] = {k: [] for k in truth}
    seconds, extra = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(seeds):
            arm = open_arm("sim", scenario=str(PAPER_LAB_IO), rng=seed)
            model = identify(arm, out=Path(tmp) / f"s{seed}", seed=seed, progress=False)
            seconds.append(model.experiments["fit_compute_s"])
            for key, e in model.estimates().items():
                if key in truth:
                    rows[key].append(
                        (e.value / truth[key] - 1.0, e.ci95[0] <= truth[key] <= e.ci95[1])
                    )
                elif e.source == "identified":
                    extra.append(key)
    lines = [f"Paper plant with lab sensing and actuation (paper-lab-io), {seeds} noise seeds", "",
             "| parameter | truth | worst error | mean error | truth inside the 95 % interval |", "|---|---:|---:|---:|---:|"]  # fmt: skip
    inside = total = 0
    worst = 0.0
    for key, vals in rows.items():
        err = np.array([v[0] for v in vals])
        hits = sum(v[1] for v in vals)
        inside += hits
        total += len(vals)
        worst = max(worst, float(np.abs(err).max()))
        lines.append(
            f"| {key} | {truth[key]:.6g} | {100 * err[np.argmax(np.abs(err))]:+.3f} % | {100 * err.mean():+.3f} % | {hits}/{len(vals)} |"
        )
    lines += ["", f"Worst error over all parameters and seeds: {100 * worst:.3f} % (target <= 2 %); truth inside the 95 % interval: "
              f"{inside}/{total} = {100 * inside / total:.1f} % (target >= 90 %).",
              f"Other parameters reported as identified (not in the truth's model class): {sorted(set(extra)) or 'none'}.",
              f"Fit compute (CPU, the fits and the validation, not arm time): mean {np.mean(seconds):.2f} s, max {np.max(seconds):.2f} s "
              "(target < 10 s)."]  # fmt: skip
    return "\n".join(lines)


def oracle_arguments(scenario) -> dict:
    truth = get_scenario(scenario).truth_params()
    fc_neg = truth.coulomb_negative
    friction = DahlParams(truth.friction.sigma0, truth.friction.coulomb, truth.friction.viscous,
                          coulomb_negative=None if fc_neg == truth.friction.coulomb else fc_neg)  # fmt: skip
    return {"arm": truth.arm, "friction": friction}


def control(rigs: list[str], out: Path | None = None, reuse: bool = False, echo=None) -> str:
    """The control tables; ``reuse``: take a rig's ``out/RIG/model.yaml`` when it is there
    (the same seeds give the same model) instead of identifying it again; ``echo``: called
    with each rig's table as it is done."""
    from dahl_gym.identification import load_model

    lines, summary = [], []
    for name in rigs:
        scenario = rig(name)
        start = len(lines)
        with tempfile.TemporaryDirectory() as tmp:
            folder = Path(out) / scenario_label(name) if out else Path(tmp) / scenario_label(name)
            try:
                if reuse and (folder / "model.yaml").is_file():
                    model = load_model(folder / "model.yaml")
                else:
                    model = identify(
                        open_arm("sim", scenario=scenario, rng=0),
                        out=folder,
                        seed=0,
                        progress=False,
                    )
            except IdentificationError as exc:  # one rig failing does not stop the table
                lines += [f"Rig `{name}`: identification fails: {exc}", ""]
                summary.append(f"| `{name}` | identification fails: {str(exc)[:80]} | | | | | | |")
                continue
        l2t = {}
        for ctrl in CONTROLLERS:
            for label, kwargs in (
                ("nominal", {}),
                ("identified", {"model": model}),
                ("oracle", oracle_arguments(scenario)),
            ):
                trial = run_trial(make_controller(ctrl, **kwargs), scenario, seed=0)
                l2t[ctrl, label] = float(trial.l2t()[0])
        lines += [f"Rig `{name}` (identified from seed 0; trials seed 0, the paper trajectory)", "",
                  "| controller | nominal L2_T (rad/s) | identified | oracle | share of the oracle's gain |", "|---|---:|---:|---:|---:|"]  # fmt: skip
        shares = []
        for ctrl in CONTROLLERS:
            n, i, o = l2t[ctrl, "nominal"], l2t[ctrl, "identified"], l2t[ctrl, "oracle"]
            share = (n - i) / (n - o) if abs(n - o) > 1e-12 else float("nan")
            shares.append(f"{100 * share:.0f} %")
            lines.append(f"| {ctrl} | {n:.4f} | {i:.4f} | {o:.4f} | {100 * share:.0f} % |")
        check = model.validation.get("rigid_body_check", {}).get("used", "identified")
        replaced = model.experiments.get("friction", {}).get("replacement_speeds_rad_s") or {}
        extra = ", ".join(f"{k}: {len(v)}" for k, v in replaced.items()) or "none"
        n, i = l2t["pd-dahl", "nominal"], l2t["pd-dahl", "identified"]
        summary.append(
            f"| `{name}` | {' | '.join(shares)} | {n:.3f} → {i:.3f} | {check} | {extra} |"
        )
        v = model.validation
        lines += ["", f"Validation segment: torque RMS error {v['torque_rms_nm'][0]:.3g} / {v['torque_rms_nm'][1]:.3g} Nm, open-loop "
                  f"velocity RMS error {v['open_loop_velocity_rms_rad_s'][0]:.3g} / {v['open_loop_velocity_rms_rad_s'][1]:.3g} rad/s; "
                  f"fit compute {model.experiments['fit_compute_s']:.2f} s.", ""]  # fmt: skip
        if echo is not None:
            echo("\n".join(lines[start:] + [summary[-1], ""]))
    lines += ["Summary: share of the oracle's gain per controller", "",
              "| rig | id-static | id-dahl | pd-static | pd-dahl | pd-dahl L2_T nominal → identified (rad/s) | rigid body | replacement plateaus |",
              "|---|---:|---:|---:|---:|---:|---|---|", *summary]  # fmt: skip
    return "\n".join(lines)


#: ``errors``: the default rigs, frozen draws outside every test set (the unseen test draws are seeds 20000+i).
ERROR_RIGS = ",".join(f"randomized@{k}" for k in range(11, 17))
MISMATCH_KEYS = (
    "inertia_11",
    "inertia_22",
    "coupling",
    "gravity_moment_1",
    "gravity_moment_2",
    "sigma0",
    "coulomb",
    "viscous",
)


def model_errors(rigs: list[str]) -> str:
    """The ``errors`` table: relative model errors per rig, the worst, a ``randomize`` block."""
    rows: dict[str, list[float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in rigs:
            scenario = rig(name)
            truth = truth_values(scenario)
            model = identify(
                open_arm("sim", scenario=scenario, rng=0),
                out=Path(tmp) / scenario_label(name),
                seed=0,
                progress=False,
            )
            est = {k: e.value for k, e in model.estimates().items()}
            for key in MISMATCH_KEYS[:5]:
                rows.setdefault(key, []).append(truth[f"arm.{key}"] / est[f"arm.{key}"] - 1.0)
            for j in (1, 2):
                p = f"friction.joint{j}."
                level = lambda d: 0.5 * (d[p + "coulomb_positive"] + d[p + "coulomb_negative"])  # noqa: E731
                for key, err in (("sigma0", truth[p + "sigma0"] / est[p + "sigma0"] - 1.0),
                                 ("coulomb", level(truth) / level(est) - 1.0),
                                 ("viscous", truth[p + "viscous"] / est[p + "viscous"] - 1.0)):  # fmt: skip
                    rows.setdefault(f"{key}.joint{j}", []).append(err)
    worst = {k: float(np.abs(v).max()) for k, v in rows.items()}
    width = {k: float(np.ceil(w / 0.05 - 1e-9) * 0.05) for k, w in worst.items()}
    lines = [f"Relative error of the identified model (truth / identified - 1), seed 0, rigs {', '.join(rigs)}", "",
             "| parameter | " + " | ".join(rigs) + " | worst | range |", "|---|" + "---:|" * (len(rigs) + 2)]  # fmt: skip
    for key, vals in rows.items():
        lines.append(
            f"| {key} | "
            + " | ".join(f"{100 * v:+.1f} %" for v in vals)
            + f" | {100 * worst[key]:.1f} % | +-{width[key]:.2f} |"
        )
    lines += ["", "randomize:", "  mismatch:"]
    for key in MISMATCH_KEYS:
        if key in width:
            lines.append(f"    {key}: [{-width[key]:.2f}, {width[key]:.2f}]")
        else:
            w1, w2 = width[f"{key}.joint1"], width[f"{key}.joint2"]
            lines.append(f"    {key}: [[{-w1:.2f}, {w1:.2f}], [{-w2:.2f}, {w2:.2f}]]")
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = cli_parser("benchmarks.identification", __doc__)
    sub = parser.add_subparsers(dest="table", required=True)
    p = sub.add_parser("coverage")
    p.add_argument("--seeds", type=int, default=10)
    p = sub.add_parser("control")
    p.add_argument(
        "--rigs",
        default="lab,rig-a,rig-b",
        help="comma-separated: lab, rig-a, rig-b, randomized@SEED (a frozen draw), files",
    )
    p.add_argument("--out", help="keep each rig's identification folder here")
    add_flag(
        p,
        "--reuse",
        "take a rig's model.yaml from --out when it is there instead of identifying it again",
    )
    p = sub.add_parser(
        "real",
        help="DFKI double_pendulum logs: fit on the development logs, predict the acceptance logs",
    )
    p.add_argument(
        "--data",
        help="folder of the DFKI records (default: the excerpt in benchmarks/data)",
    )
    p.add_argument(
        "--torque",
        default="meas",
        choices=("meas", "con"),
        help="the trajectory files' torque column (default tau_meas)",
    )
    p.add_argument(
        "--cutoff",
        type=float,
        help="low-pass cutoff, Hz (default the one chosen on the development logs)",
    )
    p = sub.add_parser("errors")
    p.add_argument(
        "--rigs",
        default=ERROR_RIGS,
        help="comma-separated rigs whose truth is known (as for control)",
    )
    args = parser.parse_args(argv)
    if args.table == "coverage":
        print(coverage(args.seeds))
    elif args.table == "real":
        from benchmarks import identification_real as real

        print(real.real(Path(args.data) if args.data else real.DATA, args.torque, args.cutoff))
    elif args.table == "errors":
        print(model_errors(args.rigs.split(",")))
    else:
        import sys

        def echo(
            text: str,
        ) -> None:  # each rig's table as it is done (stderr: stdout gets the whole at the end)
            print(text, file=sys.stderr, flush=True)

        print(
            control(
                args.rigs.split(","),
                Path(args.out) if args.out else None,
                reuse=args.reuse,
                echo=echo,
            )
        )


if __name__ == "__main__":
    main()
