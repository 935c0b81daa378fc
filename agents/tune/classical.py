"""Stage 3 of ``dahl-gym tune``: the tuned classical reference, written into DIR/model.yaml.

:func:`tune_classical_reference` is the one place the pipeline asks for the classical
controller. It runs :func:`agents.tuning.tune_classical` (docs/classical.md: K_O, K_F
and the update period P of ``pd-dahl+dob`` chosen on the validation rigs of
DIR/scenario.yaml, on held-out references of the training family, under the chatter
budget dtau1 <= 1.5 x pd-dahl's on every row) and writes the choice into the model file's
``dob:`` section, which every later stage reads: training's residual env (its zero is that
controller: ``compensate_disturbance`` with the model's K_O, K_F and compensation period),
the acceptance's classical controller and the deployed ``dahl-gym run --model``.

numpy only (no torch).
"""

from __future__ import annotations


def tune_classical_reference(
    model_file: str,
    scenario: str,
    family: str,
    seed: int | None = None,
    progress: bool = False,
    velocity_lag=None,
) -> dict:
    """Tune, write ``model_file``'s ``dob:`` section (atomically), return the stage's record:
    ``controller``, ``options`` (``make_controller`` keywords), ``cli`` (``dahl-gym run``
    flags: empty, the model file carries them), ``validation`` (the choice's mean L2_T, rad/s,
    and dtau1, Nm/sample), velocity_lag: the arm's fitted velocity lag (2,) s, whose
    compensation the rule also tries (None: not tried), ``default_validation`` (the earlier default 50/50/10 on the same rows),
    ``pd_dahl_validation`` (dtau1 only), ``candidates`` (label, L2_T, dtau1 ratio, feasible)."""
    import os
    import tempfile
    from pathlib import Path

    from agents.tuning import RULE, tune_classical
    from dahl_gym.defaults import VALIDATION_SEED
    from dahl_gym.identification.model_file import with_dob

    tuning = tune_classical(model=model_file, scenario=scenario, reference=family,
                            seed=VALIDATION_SEED if seed is None else seed, progress=progress,
                            velocity_lag=velocity_lag)  # fmt: skip
    keys = (
        "observer_bandwidth",
        "filter_bandwidth",
        "action_period",
        "velocity_lag",
        "l2t",
        "dtau1",
        "dtau1_ratio",
        "feasible",
        "stage",
    )
    record = {k: v for k, v in tuning.to_dict().items() if k != "candidates"}
    record["candidates"] = [{k: c[k] for k in keys} for c in tuning.candidates]
    text = with_dob(model_file, tuning.controller_options(), tuning=record).to_yaml()
    path = Path(model_file)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "w") as fh:
        fh.write(text)
    os.replace(tmp, path)
    best = sorted(tuning.candidates, key=lambda c: c["l2t"])
    table = [{"label": f"K_O {c['observer_bandwidth']:g} K_F {c['filter_bandwidth']:g} P {c['action_period']}"
              + ("" if c.get("velocity_lag") is None else " lag comp.") + ("" if c["feasible"] else " (over budget)"), "l2t": c["l2t"], "dtau1_ratio": c["dtau1_ratio"],
              "feasible": c["feasible"]} for c in best[:10]]  # fmt: skip
    return {
        "controller": tuning.name,
        "options": tuning.controller_options(),
        "cli": {},
        "method": RULE,
        "validation": {
            "l2t": tuning.validation_l2t,
            "dtau1": tuning.validation_dtau1,
            "dtau1_ratio": tuning.dtau1_ratio,
        },
        "default_validation": {"l2t": tuning.default_l2t},
        "pd_dahl_validation": {"dtau1": tuning.base_dtau1},
        "validation_set": tuning.validation,
        "candidates": table,
    }


def classical_controller(choice: dict, model_file: str):
    """The classical controller of a :func:`tune_classical_reference` record."""
    from baselines import make_controller

    return make_controller(choice["controller"], model=model_file, **choice.get("options", {}))
