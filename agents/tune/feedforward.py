"""Stage 4 of ``dahl-gym tune``: a feed-forward learned on the arm, on top of the tuned +dob.

What a lab can fit from a few minutes of its own arm (docs/tune.md), numpy only:

1. **Iterative learning control** on ``count`` training references of the arm
   (:func:`feedforward_references`: draws of the training family with a seed of their own,
   disjoint from the acceptance's and the validation's; never the paper trajectory). Per
   reference, a torque table ``u(k)`` (Nm, (T, 2)) on top of the tuned classical controller
   is updated after each trial from the error the controller *measured*:
   ``u += smooth(alpha Kv e(k + lead))`` (``e = w_d - qdot_measured``, Kv the base's gains,
   a zero-phase moving average over ``width`` samples), ``iterations`` times. The table kept
   is the one whose trial *measured* the lowest error, not the last: on an arm whose sensing
   the update's lead does not match (a velocity filter, a delay), the iteration can turn and
   climb again after a few trials, and a fit of the last tables would learn that.
2. **Ridge regression** of those tables on the features of their trial
   (:func:`baselines.feedforward.features`: measured position, the reference now, 5 ms and
   10-40 ms ahead, the observer's model bristle): ``u ~ features @ W``. The ridge is chosen by
   leave-one-reference-out prediction of the tables (the mean squared error in Nm^2 of
   each reference's table predicted by the fit on the others), nothing else.

The result is ``DIR/feedforward.npz`` (:func:`baselines.feedforward.save_feedforward`), a
candidate of the acceptance beside the RL policy. Each reference's ILC is saved as it
finishes (``DIR/feedforward/ref-I.npz``): an interrupted stage continues with the next one.

On the validation rows of the classical tuning (outside the pipeline,
``python -m benchmarks.feedforward_headroom``, which runs this stage's ILC and fit), this
fit from 8 references gave 0.73-0.87x the tuned +dob, mean 0.81x
(docs/results/classical-reference.md, where the stage's settings were chosen).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

FEEDFORWARD_SEED = 36_000_012  # the training references' draw (not the acceptance's 36 000 006)
REFERENCES = 8  # the defaults: the headroom study's 8 references x 8 iterations
ITERATIONS = 8
RIDGES = (1e-6, 1e-5, 1e-4, 1e-3, 1e-2, 1e-1)
#: the ILC's gain, lead (samples), smoothing width (samples) and the samples from rest the fit
#: leaves out: chosen on the validation rows, measured error (docs/results/classical-reference.md)
ALPHA, LEAD, WIDTH, SKIP = 0.7, 2, 15, 100


def feedforward_references(
    count: int, family: str = "sines-heldout", seed: int = FEEDFORWARD_SEED
) -> list:
    """``count`` training references ``(w_d, wdot_d)`` of ``family``, each (N + 1, 2)."""
    from .acceptance import acceptance_references

    return acceptance_references(count, family, seed=seed)


def arm_seconds(references: int, iterations: int, duration: float = 10.0) -> float:
    """Arm time of the stage, s: every reference tracked ``iterations + 1`` times."""
    return references * (iterations + 1) * duration


def smooth(x: np.ndarray, width: int) -> np.ndarray:
    """Zero-phase moving average (forward and backward) of (T, 2) over ``width`` samples."""
    if width <= 1:
        return x
    kernel = np.ones(width) / width
    return np.stack([np.convolve(np.convolve(x[:, j], kernel, "same")[::-1], kernel, "same")[::-1]
                     for j in range(x.shape[1])], axis=1)  # fmt: skip


def ilc(arm, make_controller, reference, iterations: int, kv, alpha: float = ALPHA, lead: int = LEAD,
        width: int = WIDTH, on_trial=None) -> dict:  # fmt: skip
    """ILC on one reference (module docstring) on ``arm`` (an :class:`~dahl_gym.arm.Arm` or a
    scenario); ``make_controller(table=..., record=...)`` builds the
    :class:`~baselines.feedforward.FeedForward` of the classical controller. Returns
    ``table`` (T, 2) Nm, the one of the trial that measured the lowest L2_T, ``features``
    (T, 54) of that trial, ``best`` its index, ``levels`` (iterations + 1,) the measured L2_T
    of every trial, rad/s, ``arm_s``. ``on_trial(seconds)`` is called after every trial (the
    arm-time book)."""
    from dahl_gym.runner import run_trial

    w_d, wdot_d = reference
    steps = len(w_d) - 1
    table = np.zeros((steps, 2))
    kv = np.asarray(kv, dtype=np.float64).reshape(2)
    levels, arm_s, best = [], 0.0, None
    for i in range(iterations + 1):
        ctrl = make_controller(table=table, record=True)
        trial = run_trial(ctrl, arm, duration=steps * arm.dt, reference=(w_d, wdot_d))
        arm_s += steps * arm.dt
        if on_trial is not None:
            on_trial(steps * arm.dt)
        e = trial.measured_velocity_error[:, 0]  # (T + 1, 2) rad/s: what the controller saw
        levels.append(float(np.sqrt(np.mean(e[1:] ** 2)) if np.all(np.isfinite(e)) else math.inf))
        if best is None or levels[-1] < levels[best["best"]]:
            rows = ctrl.recorded_features(steps)[:, 0]
            best = {"table": table, "features": rows, "best": i}
        if i == iterations:
            return {**best, "levels": np.array(levels), "arm_s": arm_s}
        if not np.all(np.isfinite(e)):
            raise RuntimeError(
                f"ILC trial {i + 1} ended early (the safety stopped it); the feed-forward stops here"
            )
        table = table + smooth(alpha * kv * e[np.minimum(np.arange(steps) + lead, steps)], width)
    raise AssertionError("unreachable")


def _moments(table, row, skip: int) -> tuple:
    """(count, sum x, sum x^2, X^T X, X^T U) of one reference's rows past ``skip``: what the
    ridge fits need, so that leave-one-out folds are sums, not new products of the data."""
    x, u = row[skip:], table[skip:]
    return len(x), x.sum(axis=0), (x**2).sum(axis=0), x.T @ x, x.T @ u


def _solve(moments, ridge: float) -> np.ndarray:
    """The ridge fit of the summed moments, features scaled to unit deviation (column 0, the
    constant, unscaled)."""
    n, s, ss, g, b = (sum(m[k] for m in moments) for k in range(5))
    scale = np.sqrt(np.maximum(ss / n - (s / n) ** 2, 0.0))
    scale = np.maximum(scale, 1e-9)
    scale[0] = 1.0
    gn = g / np.outer(scale, scale)
    w = np.linalg.solve(gn + ridge * n * np.eye(len(scale)), b / scale[:, None])
    return w / scale[:, None]


def fit_weights(tables, rows, ridge: float, skip: int = SKIP) -> np.ndarray:
    """Ridge fit (54, 2) of the tables (T, 2) on their features (T, 54), the first ``skip``
    samples of each left out (the start from rest); features scaled to unit deviation."""
    return _solve([_moments(t, r, skip) for t, r in zip(tables, rows)], ridge)


def choose_ridge(tables, rows, ridges=RIDGES, skip: int = SKIP) -> tuple[float, dict]:
    """The ridge with the lowest leave-one-reference-out mean squared error (Nm^2) of the
    predicted tables; returns (ridge, {ridge: error}). Needs >= 2 references."""
    if len(tables) < 2:
        raise ValueError("choosing the ridge needs at least 2 references")
    moments = [_moments(t, r, skip) for t, r in zip(tables, rows)]
    errors = {}
    for ridge in ridges:
        se, count = 0.0, 0
        for i in range(len(tables)):
            w = _solve(moments[:i] + moments[i + 1 :], ridge)
            residual = tables[i][skip:] - rows[i][skip:] @ w
            se += float(np.sum(residual**2))
            count += residual.size
        errors[float(ridge)] = se / count
    return min(errors, key=errors.get), errors


def with_harmonics(rows, harmonics: int) -> list:
    """Each (T, 54) feature array with the :func:`~baselines.feedforward.position_harmonics`
    of its positions appended, (T, 54 + 4 H); ``harmonics`` 0 leaves them as they are."""
    from baselines.feedforward import position_harmonics, positions

    if not harmonics:
        return list(rows)
    return [np.hstack([r, position_harmonics(positions(r), harmonics)]) for r in rows]


def choose_model(tables, rows, ridges=RIDGES, harmonics=None, skip: int = SKIP) -> dict:
    """The feature set (without or with ``HARMONICS`` position harmonics) and ridge with the
    lowest leave-one-reference-out error of the predicted tables (Nm^2): the one rule for
    both. Returns ``harmonics``, ``ridge``, ``errors`` ({H: {ridge: error}}), ``weights``
    (54 + 4 H, 2) fitted on all references."""
    from baselines.feedforward import HARMONICS

    harmonics = (0, HARMONICS) if harmonics is None else tuple(harmonics)
    best, errors = None, {}
    for h in harmonics:
        x = with_harmonics(rows, h)
        ridge, errors[int(h)] = choose_ridge(tables, x, ridges, skip)
        if best is None or errors[int(h)][ridge] < best[2]:
            best = (int(h), ridge, errors[int(h)][ridge], x)
    h, ridge, _, x = best
    return {"harmonics": h, "ridge": ridge, "errors": errors,
            "weights": fit_weights(tables, x, ridge, skip)}  # fmt: skip


def learn_feedforward(arm, make_controller, references: list, iterations: int, kv, folder: Path,
                      ridges=RIDGES, on_trial=None, log=None) -> dict:  # fmt: skip
    """Stages 1-2 of the module docstring; returns ``weights`` (54, 2) and the record
    (per reference the measured L2_T of the first and last trial, the ridge choice).
    Each reference's ILC is saved in ``folder`` as it finishes and reused on a rerun."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    tables, rows, per_ref = [], [], []
    for i, reference in enumerate(references):
        path = folder / f"ref-{i + 1}.npz"
        if path.is_file():
            with np.load(path) as data:
                result = {k: np.array(data[k]) for k in ("table", "features", "levels")}
                result["best"] = (
                    int(data["best"]) if "best" in data.files else len(result["levels"]) - 1
                )
        else:
            result = ilc(arm, make_controller, reference, iterations, kv, on_trial=on_trial)
            tmp = folder / f".ref-{i + 1}.tmp.npz"
            np.savez(
                tmp,
                table=result["table"],
                features=result["features"],
                levels=result["levels"],
                best=result["best"],
            )
            tmp.replace(path)
        levels = result["levels"]
        if log is not None:
            log(f"feedforward: reference {i + 1}/{len(references)}: measured L2_T {levels[0]:.5f} -> "
                f"{levels[result['best']]:.5f} rad/s (ILC trial {result['best']} of {len(levels) - 1}, kept)")  # fmt: skip
        tables.append(result["table"])
        rows.append(result["features"])
        per_ref.append(
            {
                "first": float(levels[0]),
                "last": float(levels[-1]),
                "best": int(result["best"]),
                "kept": float(levels[result["best"]]),
                "levels": levels.tolist(),
            }  # fmt: skip
        )
    model = choose_model(tables, rows, ridges)
    return {"weights": model["weights"], "ridge": model["ridge"], "harmonics": model["harmonics"],
            "ridge_errors": model["errors"][model["harmonics"]],
            "model_errors": {str(h): e for h, e in model["errors"].items()}, "references": per_ref,
            "rule": "feature set and ridge by leave-one-reference-out prediction of the ILC tables (Nm^2)"}  # fmt: skip
