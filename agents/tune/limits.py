"""What limits the tuned classical reference of a ``dahl-gym tune`` run (docs/results/tune.md).

    python -m agents.tune.limits runs/tune/rig-h-s0 [runs/tune/rig-i-s0 ...] [--seeds 3]

The tuned ``pd-dahl+dob`` of a run (its ``model.yaml`` with the ``dob:`` section) is run on
its rig with one source of error taken away at a time, so the table says how much of the
reference's L2_T any friction compensator could remove and how much is the sensing's:

* ``as is``: the rig;
* ``plant = model``: the plant is exactly the identified model (no friction, ripple or
  rigid-body error the model misses; the rig's sensing and actuation kept). A perfect
  compensator of everything the model misses, in the same loop, reaches this, not more;
* ``no velocity filter``: the rig's low-pass on its velocity estimate turned off (the
  lag a controller that differentiates the encoder itself would not have);
* ``true velocity``: the controller sees the plant's velocity (no difference, filter or
  velocity noise; encoders as they are);
* ``plant = model, true velocity``: both, the floor of the feedback structure itself.

A reference that compensates the fitted velocity lag (``dob.velocity_lag``) runs the two
variants without the filter without that compensation (:func:`removes_filter`); a deployed
policy keeps its own metadata. Two sets per run: its **validation rows** (the classical stage's own: the run's
``scenario.yaml`` rigs, its seed, reference family and duration; the set the issue asks
the question on) and, for reporting only, the **test**: the paper trajectory of the rig
(``--backend sim`` runs, or ``--scenario RIG`` for a udp:// run) for the tuned reference
and the deployed controller. A variant pins its parameters (a randomized one to a range of
zero width), so every other draw of a validation row stays the same. numpy only.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

from dahl_gym.cli_options import add_number

VARIANTS = (
    "as is",
    "plant = model",
    "no velocity filter",
    "true velocity",
    "plant = model, true velocity",
)


def pin(scenario, values: dict):
    """``scenario`` with ``values`` (dotted key -> value) set; a randomized key's range is
    replaced by one of zero width at that value, so the other keys' draws do not move."""
    from dahl_gym.scenarios import PARAMETERS

    ranges = {r.key: r for r in scenario.randomize}
    for key, value in values.items():
        if key in ranges:
            pair = PARAMETERS[key].is_pair
            ranges[key] = [[v, v] for v in value] if pair else [value, value]
    fixed = {k: v for k, v in values.items() if PARAMETERS[k].kind != "choice" or k not in ranges}
    return dataclasses.replace(scenario.with_values(fixed), randomize=ranges)


def variant(scenario, name: str, model: str):
    """The rig ``scenario`` with the error sources of variant ``name`` (:data:`VARIANTS`)
    taken away; ``model``: the identified model file the plant becomes in ``plant = model``."""
    from dahl_gym.params import FrictionEffects, ModelMismatch, RippleEffects
    from dahl_gym.scenarios import PARAMETERS

    if name not in VARIANTS:
        raise ValueError(f"unknown variant {name!r}; valid: {', '.join(VARIANTS)}")
    values: dict = {}
    if "plant = model" in name:
        scenario = dataclasses.replace(scenario, base_model=str(model))
        inert = {
            "friction": FrictionEffects(),
            "ripple": RippleEffects(),
            "mismatch": ModelMismatch(),
        }
        for key in PARAMETERS:
            section, field = key.split(".")
            if section in inert:
                values[key] = getattr(inert[section], field)
    if "velocity filter" in name or "true velocity" in name:
        values["sensing.velocity_filter_time_constant"] = 0.0
    if "true velocity" in name:
        values["sensing.velocity"] = "ideal"
        values["sensing.velocity_noise"] = (0.0, 0.0)
    return pin(scenario, values)


def validation_l2t(run: Path, scenarios: dict) -> dict:
    """Mean L2_T (rad/s) of the run's tuned reference on its classical stage's validation
    rows, per variant scenario."""
    from agents.tuning import _Validation

    summary = json.loads((run / "summary.json").read_text())
    choice = summary["stages"]["classical"]["choice"]
    opts, v = choice["options"], choice["validation_set"]
    lag = opts.get("velocity_lag")
    out = {}
    for name, scenario in scenarios.items():
        compensated = lag is not None and not removes_filter(name)
        setting = (
            opts["observer_bandwidth"],
            opts["filter_bandwidth"],
            opts["action_period"],
            compensated,
        )
        rows = _Validation("pd-dahl", str(run / "model.yaml"), scenario, v["rows"], v["seed"],
                           v["reference"], v["duration"], lag)  # fmt: skip
        out[name] = float(np.mean(rows._episode(setting)[0]))
    return out


def removes_filter(name: str) -> bool:
    """Whether variant ``name`` takes the velocity filter away (then a reference that
    compensates the fitted lag runs without that compensation: there is no lag to undo)."""
    return "velocity filter" in name or "true velocity" in name


def limits(run: Path, seeds: int = 3, scenario: str | None = None) -> dict:
    """``{"validation": {variant: L2_T}, "test": {controller: {variant: L2_T}}}`` of ``run``."""
    from agents.tune.targets import controllers_of, score
    from dahl_gym.scenarios import get_scenario

    summary = json.loads((run / "summary.json").read_text())
    if summary["backend"] != "sim" and scenario is None:
        raise ValueError(f"{run}: not a --backend sim run: give --scenario RIG for a udp:// run")
    model = str((run / "model.yaml").resolve())
    around = get_scenario(str(run / "scenario.yaml"))
    validation = validation_l2t(run, {n: variant(around, n, model) for n in VARIANTS})
    rig = get_scenario(scenario or summary["scenario"])
    picked = controllers_of(run, summary)
    unlagged = controllers_of(run, summary, velocity_lag=None)
    test = {
        label: {n: score((unlagged if removes_filter(n) else picked)[key], variant(rig, n, model), seeds)[0]
                for n in VARIANTS}
        for label, key in (("tuned reference", "+dob tuned"), ("deployed", "deployed"))
    }  # fmt: skip
    return {"run": str(run), "validation": validation, "test": test}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m agents.tune.limits", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("runs", nargs="+", help="dahl-gym tune run folders")
    add_number(parser, "--seeds", 3, "noise seeds per controller on the test trajectory")
    parser.add_argument("--scenario", metavar="RIG", help="the rig behind a udp:// run")
    parser.add_argument("--json", help="also write the rows as JSON")
    args = parser.parse_args(argv)
    try:
        rows = [limits(Path(r), args.seeds, args.scenario) for r in args.runs]
    except (ValueError, FileNotFoundError, KeyError) as exc:
        parser.error(str(exc))
    print("L2_T (rad/s) and its ratio to `as is`, per variant (agents/tune/limits.py)\n")
    print("| run | set | controller | " + " | ".join(VARIANTS) + " |")
    print("|---|---|---|" + "---:|" * len(VARIANTS))
    for r in rows:
        lines = [("validation rows", "tuned reference", r["validation"])]
        lines += [("paper trajectory", c, v) for c, v in r["test"].items()]
        for where, controller, values in lines:
            base = values["as is"]
            cells = [f"{values[n]:.4f} ({values[n] / base:.2f})" for n in VARIANTS]
            print(f"| {Path(r['run']).name} | {where} | {controller} | " + " | ".join(cells) + " |")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
