"""Stage 4 of ``dahl-gym tune``: a feed-forward learned on the arm, on top of the tuned +dob.

A model of what the identified model misses, fitted from a few minutes of the lab's own arm
(docs/tune.md), numpy only. The tuned classical controller's observer already measures it:
its ``d_hat`` is the torque the model does not explain (:mod:`dahl_gym.disturbance`), but
through two low-passes (K_O, K_F), so it lags by ~10 ms. A fit of ``d_hat`` on state and
reference *through the same low-passes* (:func:`observer_lowpass`, linear) is a fit of the
disturbance itself, with no lag; added every 1 ms sample, it acts where the observer is late
(the velocity reversals, the ripple at speed), and the observer cleans up what it misses.

1. **Rounds on the arm** on ``count`` training references (:func:`feedforward_references`:
   draws of the training family with a seed of their own, disjoint from the acceptance's
   and the validation's; never the paper trajectory). Round 0 tracks each with the tuned
   classical controller and records, per sample, the features and ``d_hat``; round r > 0
   tracks them with the weights of fit r. The observer takes the feed-forward as
   disturbance, so each trial's target is ``d_hat - L(u_ff)`` (:func:`disturbance_targets`).
2. **Ridge regression** of the targets of every round so far on the low-passed features
   (:func:`baselines.feedforward.features`: measured position, the reference now, 5 ms and
   10-40 ms ahead, the observer's model bristle; with or without the position block of 64
   harmonics and 8 direction-signed ones, the ripple and the angle-dependent friction). The
   feature set and ridge are chosen by leave-one-reference-out prediction (Nm^2; a fold is a
   reference, all its rounds), nothing else; the weights are minus the fit.
3. **The weights kept** are those of the round whose trials scored the lowest mean arm score
   (zero weights, the classical controller itself, if no fit beat round 0). The arm score
   (:meth:`dahl_gym.runner.Trial.arm_l2t`) is L2_T with the velocity estimated offline from
   the encoder by a 21 ms zero-phase fit, what a real arm can score itself by: the 1 ms
   measured velocity carries encoder noise that, on a coarse encoder, is larger than the
   error itself and hid halvings of the true L2_T (validation rig rows, docs/results/tune.md).

The result is ``DIR/feedforward.npz`` (:func:`baselines.feedforward.save_feedforward`), a
candidate of the acceptance beside the RL policy. Each trial is saved as it finishes
(``DIR/feedforward/round-R-ref-I.npz``): an interrupted stage continues with the next one.

Chosen on validation rigs (``python -m benchmarks.feedforward_validation``: draws of a
run's ``scenario.yaml``, each as the lab's arm, 8 training references, 2 fits, unseen
references to score; docs/results/tune.md): 0.64-0.88x the tuned +dob's true L2_T on nine
rows, where a regression of per-reference ILC
tables (this stage before) carried 0.93-1.20x to the arm's held-out references. The ILC
itself stays in ``python -m benchmarks.feedforward_headroom``, the bound of a feed-forward
along one reference.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

FEEDFORWARD_SEED = 36_000_012  # the training references' draw (not the acceptance's 36 000 006)
REFERENCES = 8  # the defaults: 8 training references, 2 fits (3 rounds, 240 s of arm time)
ITERATIONS = 2
RIDGES = (1e-6, 1e-5, 1e-4, 1e-3, 1e-2, 1e-1, 1.0)
POOL = 8  # draws per training reference kept (the coverage choice)
COVERAGE_CELL = (0.1, 0.25)  # rad, rad/s: the (position, velocity) grid of the coverage choice
SKIP = 100  # samples from rest every fit leaves out (the start of each trial)


def trial_digest(reference, weights) -> str:
    """A short hash of a trial's inputs, the reference's ``w_d`` and the weights (None: round 0):
    a saved trial is reused only for the same reference and weights."""
    import hashlib

    h = hashlib.sha256(np.ascontiguousarray(reference[0], dtype=np.float64).tobytes())
    if weights is not None:
        h.update(np.ascontiguousarray(weights, dtype=np.float64).tobytes())
    return h.hexdigest()[:16]


def coverage_cells(reference, dt: float = 0.001, cell=COVERAGE_CELL) -> set:
    """The cells of the per-joint (q_d, w_d) grid a reference ``(w_d, wdot_d)`` visits:
    {(joint, q cell, w cell)}, q_d the integral of w_d from 0 (rad), ``cell`` (rad, rad/s)."""
    w_d = np.asarray(reference[0], dtype=np.float64)
    q_d = np.cumsum(w_d, axis=0) * dt
    qi, wi = np.floor(q_d / cell[0]).astype(int), np.floor(w_d / cell[1]).astype(int)
    return {(j, a, b) for j in range(w_d.shape[1]) for a, b in zip(qi[:, j], wi[:, j])}


def feedforward_references(
    count: int, family: str = "sines-heldout", seed: int = FEEDFORWARD_SEED, duration: float = 10.0,
    pool: int = POOL, dt: float = 0.001,
) -> list:  # fmt: skip
    """``count`` training references ``(w_d, wdot_d)`` of ``family``, each (N + 1, 2), ``duration`` s.

    Chosen to cover the arm's workspace: of ``pool x count`` draws (seed ``seed``), greedily
    the one that adds the most cells of the per-joint (position, velocity) grid
    (:func:`coverage_cells`) to those already visited, ``count`` times. A fit only knows the
    states its references visit; plain draws of the family leave its fast and wide corners
    (the family's own limits: ``MAX_SPEED``, the torque margin) to a few percent of draws.
    ``pool = 1``: the first ``count`` draws."""
    from .acceptance import acceptance_references

    candidates = acceptance_references(
        count * max(int(pool), 1), family, seed=seed, duration=duration, dt=dt
    )
    if pool <= 1:
        return candidates
    cells = [coverage_cells(c, dt) for c in candidates]
    chosen: list[int] = []
    seen: set = set()
    for _ in range(count):
        gains = [-1 if i in chosen else len(c - seen) for i, c in enumerate(cells)]
        best = int(np.argmax(gains))
        chosen.append(best)
        seen |= cells[best]
    return [candidates[i] for i in chosen]


def arm_seconds(references: int, iterations: int, duration: float = 10.0) -> float:
    """Arm time of the stage, s: every reference tracked ``iterations + 1`` times."""
    return references * (iterations + 1) * duration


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
    """Each (T, 54) feature array with the :func:`~baselines.feedforward.position_block` of
    its positions and reference appended, (T, :func:`~baselines.feedforward.num_features`
    (H)); ``harmonics`` 0 leaves them as they are."""
    from baselines.feedforward import with_position_block

    return [with_position_block(r, harmonics) for r in rows]


def choose_model(
    tables, rows, ridges=RIDGES, harmonics=None, skip: int = SKIP, design=None
) -> dict:
    """The feature set (without or with ``HARMONICS`` position harmonics) and ridge with the
    lowest leave-one-reference-out error of the predicted tables (Nm^2): the one rule for
    both. Returns ``harmonics``, ``ridge``, ``errors`` ({H: {ridge: error}}), ``weights``
    (num_features(H), 2) fitted on all references. ``design(H)``, if given, makes the
    regressors of each reference instead of :func:`with_harmonics` of ``rows``."""
    from baselines.feedforward import HARMONICS

    harmonics = (0, HARMONICS) if harmonics is None else tuple(harmonics)
    best, errors = None, {}
    for h in harmonics:
        x = with_harmonics(rows, h) if design is None else design(h)
        ridge, errors[int(h)] = choose_ridge(tables, x, ridges, skip)
        if best is None or errors[int(h)][ridge] < best[2]:
            best = (int(h), ridge, errors[int(h)][ridge], x)
    h, ridge, _, x = best
    return {"harmonics": h, "ridge": ridge, "errors": errors,
            "weights": fit_weights(tables, x, ridge, skip)}  # fmt: skip


def observer_lowpass(
    x, observer_bandwidth: float, filter_bandwidth: float, dt: float
) -> np.ndarray:
    """``x`` (T, ...) through the observer's two low-passes, along axis 0: what the momentum
    observer makes of a disturbance ``x`` (:mod:`dahl_gym.disturbance`, its discrete form:
    ``r_k = (1 - K_O h) r_{k-1} + K_O h x_k``, then ``d_k = d_{k-1} + (1 - e^{-K_F h})
    (r_k - d_{k-1})``, both from 0). Linear, so a fit of d_hat on the low-passed features is
    a fit of the disturbance on the features themselves."""
    from scipy.signal import lfilter

    a = float(observer_bandwidth) * dt
    b = 1.0 - math.exp(-float(filter_bandwidth) * dt)
    r = lfilter([a], [1.0, -(1.0 - a)], np.asarray(x, dtype=np.float64), axis=0)
    return lfilter([b], [1.0, -(1.0 - b)], r, axis=0)


def disturbance_trial(arm, make_controller, reference, weights) -> dict:
    """One trial of the tuned classical controller plus ``features @ weights`` ((54 or 342, 2)
    Nm; None: no feed-forward) on ``reference``: ``features`` (T, 54) and ``disturbance``
    (T, 2) Nm (the observer's d_hat) per sample, the ``applied`` feed-forward (T, 2) Nm, and
    the ``score`` (rad/s, :meth:`~dahl_gym.runner.Trial.arm_l2t`, from the encoder alone; inf
    if the safety ended it)."""
    from baselines.feedforward import harmonics_of, with_position_block
    from dahl_gym.runner import run_trial

    w_d, wdot_d = reference
    steps = len(w_d) - 1
    if weights is None:
        ctrl = make_controller(table=np.zeros((steps, 2)), record=True)
    else:
        ctrl = make_controller(weights=weights, record=True)
    trial = run_trial(ctrl, arm, duration=steps * arm.dt, reference=(w_d, wdot_d))
    score = float(trial.arm_l2t()[0])
    x = ctrl.recorded_features(steps)[:, 0]
    d = ctrl.recorded_disturbance(steps)[:, 0]
    if weights is None:
        applied = np.zeros((steps, 2))
    else:
        applied = with_position_block(x, harmonics_of(weights)) @ weights
    return {"features": x, "disturbance": d, "applied": applied, "score": score}


def disturbance_targets(trial: dict, lowpass) -> np.ndarray:
    """(T, 2) Nm: the low-passed disturbance the features must explain in ``trial``. The
    observer takes the feed-forward applied over [k, k + 1) as disturbance at sample k + 1,
    so ``d_hat = L(d + u_ff)`` and ``L(d) = d_hat - L(u_ff shifted by a sample)``."""
    u = np.vstack([np.zeros((1, 2)), trial["applied"][:-1]])
    return trial["disturbance"] - observer_lowpass(u, *lowpass)


def learn_feedforward(arm, make_controller, references: list, iterations: int, lowpass, folder: Path,
                      ridges=RIDGES, harmonics=None, on_trial=None, log=None) -> dict:  # fmt: skip
    """The stage (module docstring): ``iterations`` fits, each followed by a round of
    trials of every reference with the new weights; round 0 is the classical controller.
    ``lowpass`` = (K_O, K_F, dt) of its observer; ``harmonics``: the feature sets offered
    (:func:`choose_model`; default without and with the position block). Each trial is saved in ``folder``
    (``round-R-ref-I.npz``) and reused on a rerun. Returns ``weights`` (the round whose
    trials scored the lowest mean arm score; zeros if none beat round 0), ``harmonics``,
    ``ridge`` and the record."""
    from baselines.feedforward import NUM_FEATURES, with_position_block

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    xs: list[list] = [[] for _ in references]  # per reference, per round: features (T, 54)
    ys: list[list] = [[] for _ in references]  # ... the low-passed disturbance (T, 2)
    weights, rounds, fits = None, [], []
    for r in range(int(iterations) + 1):
        levels = []
        for i, reference in enumerate(references):
            path = folder / f"round-{r}-ref-{i + 1}.npz"
            digest = trial_digest(reference, weights)
            trial = None
            if path.is_file():
                with np.load(path) as data:
                    saved = str(data["reference"]) if "reference" in data.files else None
                    if saved == digest and "score" in data.files:
                        trial = {
                            k: np.array(data[k]) for k in ("features", "disturbance", "applied")
                        }
                        trial["score"] = float(data["score"])
                if trial is None and log is not None:
                    log(
                        f"feed-forward: {path.name} was tracked on another reference or weights; tracking it again"
                    )
            if trial is None:
                trial = disturbance_trial(arm, make_controller, reference, weights)
                if on_trial is not None:
                    on_trial((len(reference[0]) - 1) * arm.dt)
                if not math.isfinite(trial["score"]):
                    raise RuntimeError(
                        f"round {r}, reference {i + 1} ended early (the safety stopped it); "
                        "the feed-forward stops here"
                    )
                tmp = folder / f".round-{r}-ref-{i + 1}.tmp.npz"
                np.savez(tmp, **{k: trial[k] for k in ("features", "disturbance", "applied")},
                         score=trial["score"], reference=digest)  # fmt: skip
                tmp.replace(path)
            levels.append(trial["score"])
            xs[i].append(trial["features"])
            ys[i].append(disturbance_targets(trial, lowpass))
        rounds.append({"weights": weights, "levels": levels, "mean": float(np.mean(levels))})
        if log is not None:
            log(f"feedforward: round {r}/{iterations}: arm score {np.mean(levels):.5f} rad/s "
                f"(mean of {len(references)} references)")  # fmt: skip
        if r == int(iterations):
            break

        # one fold per reference, all its rounds: a fold is a reference the fit has not seen
        def design(h):
            return [np.vstack([observer_lowpass(with_position_block(x, h), *lowpass)[SKIP:] for x in trials])
                    for trials in xs]  # fmt: skip

        targets = [np.vstack([y[SKIP:] for y in trials]) for trials in ys]
        model = choose_model(targets, None, ridges, harmonics, skip=0, design=design)
        weights = -model["weights"]
        fits.append({"harmonics": model["harmonics"], "ridge": model["ridge"],
                     "errors": {str(h): e for h, e in model["errors"].items()}})  # fmt: skip
    best = min(range(len(rounds)), key=lambda k: rounds[k]["mean"])
    kept = rounds[best]["weights"]
    fit = fits[best - 1] if best > 0 else {"harmonics": 0, "ridge": None, "errors": {}}
    if kept is None:  # no fit beat the classical controller: zero weights are that controller
        kept = np.zeros((NUM_FEATURES, 2))
    return {"weights": kept, "kept_round": best, "harmonics": fit["harmonics"], "ridge": fit["ridge"],
            "model_errors": fit["errors"], "rounds": [{"levels": r["levels"], "mean": r["mean"]} for r in rounds],
            "references": [{"first": rounds[0]["levels"][i], "kept": rounds[best]["levels"][i]} for i in range(len(references))],
            "rule": "d_hat on the observer-low-passed features; feature set and ridge by leave-one-reference-out "
                    "prediction (Nm^2); the round whose trials scored the lowest mean arm score (L2_T of the encoder's smoothed velocity) kept"}  # fmt: skip
