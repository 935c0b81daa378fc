"""Stage 3 of ``dahl-gym tune``: the classical reference, and the validation rigs' scores.

:func:`tune_classical_reference` is the one place the pipeline asks for the classical
controller; it returns ``{"controller": "pd-dahl+dob", "options": {...}, ...}`` where
``options`` are ``make_controller`` keyword arguments on top of ``model=``. It delegates to
``baselines.tuning.tune_classical`` when that exists (issue 36, part 1: the observer's
K_O, K_F and update period chosen on the validation rigs under the chatter budget), and
otherwise uses today's ``pd-dahl+dob`` defaults, scored on the same validation rigs.

numpy only (no torch).
"""

from __future__ import annotations

import numpy as np

from dahl_gym.defaults import TORQUE_LIMIT
from dahl_gym.params import SAMPLE_PERIOD

CONTROLLER = "pd-dahl+dob"
VALIDATION_ROWS = 8


def validation_references(rows: int, family: str, seed: int, torque_limit=TORQUE_LIMIT, duration: float = 10.0, dt: float = SAMPLE_PERIOD):
    """``rows`` held-out references stacked per row: (w_d, wdot_d), each (N + 1, rows, 2)."""
    from dahl_gym.envs.references import draw_reference

    refs = [draw_reference(family, np.random.default_rng([seed, i, 3]), duration, dt, torque_limit) for i in range(rows)]
    return np.stack([r[0] for r in refs], axis=1), np.stack([r[1] for r in refs], axis=1)


def validation_scores(controller, scenario: str, family: str, rows: int = VALIDATION_ROWS, seed: int = 1_000_003) -> dict:
    """L2_T (rad/s) and joint-1 dtau RMS (Nm per sample) of ``controller`` on ``rows`` rigs
    drawn from ``scenario`` (seeds ``seed + i``) on held-out references of ``family``."""
    from dahl_gym import open_arm
    from dahl_gym.runner import run_trial

    rig = open_arm(scenario, num_envs=rows)
    w_d, wdot_d = validation_references(rows, family, seed)
    trial = run_trial(controller, rig, seed=[seed + i for i in range(rows)], reference=(w_d, wdot_d), num_envs=rows)
    l2t = [float(v) for v in trial.l2t()]
    dtau1 = np.sqrt(np.mean(np.diff(trial.commanded_torque[:, :, 0], axis=0) ** 2, axis=0))
    return {"l2t_rows": l2t, "l2t": float(np.mean(l2t)), "dtau1_rows": dtau1.tolist(), "dtau1": float(np.mean(dtau1))}


def tune_classical_reference(model_file: str, scenario: str, family: str, seed: int = 0) -> dict:
    """The tuned classical reference for the arm of ``model_file`` on the validation rigs of
    ``scenario`` (see the module docstring)."""
    from baselines import make_controller

    try:
        from baselines.tuning import tune_classical  # part 1 of issue 36 (h36a)
    except ImportError:
        tune_classical = None
    if tune_classical is None:
        options: dict = {}
        scores = validation_scores(make_controller(CONTROLLER, model=model_file), scenario, family)
        base = validation_scores(make_controller("pd-dahl", model=model_file), scenario, family)
        return {"controller": CONTROLLER, "options": options, "method": "today's pd-dahl+dob defaults (baselines.tuning not available)",
                "validation": scores, "pd_dahl_validation": base, "candidates": []}  # fmt: skip
    raise NotImplementedError  # replaced when part 1 lands


def classical_controller(choice: dict, model_file: str):
    """The classical controller of a :func:`tune_classical_reference` result."""
    from baselines import make_controller

    return make_controller(choice["controller"], model=model_file, **choice.get("options", {}))
