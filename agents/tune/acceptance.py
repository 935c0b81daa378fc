"""Stage 6 of ``dahl-gym tune``: the candidate against the tuned classical reference, on the arm.

Both controllers track the same ``count`` held-out validation references on the arm
(:func:`acceptance_references`: draws of the training family held out from the paper
trajectory, with a seed of their own that no training, model choice or fine-tuning
evaluation uses; never the paper trajectory), each reference once per controller, in an
order that alternates per reference (classical first on the 1st, 3rd, ..., the candidate first on
the 2nd, 4th, ...), so a slow drift of the arm (warm-up) does not favour either. Each trial is the
standard one (:func:`dahl_gym.runner.run_trial`: from rest at q = 0, 10 s), scored by the arm
score (:meth:`dahl_gym.runner.Trial.arm_l2t`: L2_T with the velocity estimated offline from
the encoder, what a real arm has; also on the emulator, whose truth is only reported beside).

**The test** (:func:`paired_test`): per reference the log ratio
``d_i = ln(L2_T candidate_i / L2_T classical_i)``; the candidate is deployed only if the
one-sided 95 % upper confidence bound of the mean log ratio,
``mean(d) + t_{0.95, n-1} sd(d) / sqrt(n)`` (Student's t, paired), is below 0: better with
95 % confidence. Otherwise the classical controller is deployed. Log ratios because an
arm's L2_T varies by reference by more than the controllers differ, and the ratio is the
figure the targets are stated in; the report gives the mean ratio ``exp(mean d)`` with its
two-sided 95 % interval. A candidate identical to the reference (every ``d_i = 0``) and
any trial that ended early (inf) are never "better".
"""

from __future__ import annotations

import math

import numpy as np

from dahl_gym.defaults import TORQUE_LIMIT
from dahl_gym.params import SAMPLE_PERIOD

ACCEPTANCE_SEED = 36_000_006  # the references' draw: not a training (seed), validation (1000003+i, 20261217) or report seed
ACCEPTANCE_COUNT = 6
CONFIDENCE = 0.95


def acceptance_references(count: int = ACCEPTANCE_COUNT, family: str = "sines-heldout", seed: int = ACCEPTANCE_SEED,
                          duration: float = 10.0, dt: float = SAMPLE_PERIOD, torque_limit=TORQUE_LIMIT) -> list:  # fmt: skip
    """``count`` held-out references ``(w_d, wdot_d)``, each (N + 1, 2), of ``family``."""
    from dahl_gym.envs.references import HELDOUT_REFERENCES, draw_reference

    if family not in HELDOUT_REFERENCES:
        raise ValueError(
            f"the acceptance references must be a held-out family ({', '.join(HELDOUT_REFERENCES)}), got {family!r}"
        )
    rng = np.random.default_rng([seed, 6])
    return [draw_reference(family, rng, duration, dt, torque_limit) for _ in range(count)]


def t_quantile(p: float, dof: int) -> float:
    """Student's t quantile (scipy)."""
    from scipy import stats

    return float(stats.t.ppf(p, dof))


def paired_test(
    candidate: list[float], reference: list[float], confidence: float = CONFIDENCE
) -> dict:
    """The one-sided paired test of the module docstring on per-reference L2_T (rad/s).

    Returns ``better`` (bool), ``n``, ``mean_log_ratio``, ``upper_bound`` (the one-sided
    bound of the mean log ratio), ``ratio`` (``exp(mean)``), ``ratio_ci95`` (two-sided), and
    ``reason`` (a sentence for the report)."""
    c, r = np.asarray(candidate, dtype=np.float64), np.asarray(reference, dtype=np.float64)
    if c.shape != r.shape or c.ndim != 1 or len(c) < 2:
        raise ValueError(
            f"paired test: two equally long lists of >= 2 L2_T values, got {c.shape} and {r.shape}"
        )
    out: dict = {
        "n": len(c),
        "confidence": confidence,
        "candidate": c.tolist(),
        "reference": r.tolist(),
    }
    if not (np.all(np.isfinite(c)) and np.all(np.isfinite(r)) and np.all(c > 0) and np.all(r > 0)):
        bad = "the candidate" if not np.all(np.isfinite(c)) else "the classical controller"
        out.update(better=False, mean_log_ratio=None, upper_bound=None, ratio=None, ratio_ci95=None,
                   reason=f"a trial of {bad} ended early (safety) or gave no score")  # fmt: skip
        return out
    d = np.log(c / r)
    n = len(d)
    mean, sd = float(np.mean(d)), float(np.std(d, ddof=1))
    se = sd / math.sqrt(n)
    upper = mean + t_quantile(confidence, n - 1) * se
    half = t_quantile(0.5 + confidence / 2, n - 1) * se
    better = bool(upper < 0.0)
    ratio = math.exp(mean)
    out.update(better=better, mean_log_ratio=mean, upper_bound=upper, ratio=ratio,
               ratio_ci95=[math.exp(mean - half), math.exp(mean + half)], ratio_upper=math.exp(upper))  # fmt: skip
    pct = f"{100 * confidence:g} %"
    if better:
        out["reason"] = (f"the candidate's L2_T is {ratio:.3f}x the classical controller's (one-sided {pct} bound "
                         f"{math.exp(upper):.3f}x < 1) on {n} held-out references: better with {pct} confidence")  # fmt: skip
    else:
        out["reason"] = (f"the candidate's L2_T is {ratio:.3f}x the classical controller's, but its one-sided {pct} bound "
                         f"is {math.exp(upper):.3f}x >= 1 on {n} held-out references: not better with {pct} confidence")  # fmt: skip
    return out


def run_acceptance(
    arm, candidate, classical, references: list, log=None, confidence: float = CONFIDENCE
) -> dict:
    """The candidate(s) and the classical controller on ``arm`` (an :class:`~dahl_gym.arm.Arm`,
    e.g. ``open_arm("udp://...")``) over ``references``; the arm is at zero torque between
    trials and after (each trial disarms it, also on an error or Ctrl-C).

    ``candidate``: one controller, or a dict ``{name: controller}`` of several. Returns
    ``{"candidate": [score], "classical": [score], "dtau_rms": ..., "trials": count, "arm_s": s,
    "test": paired_test(...)}`` (scores: arm scores, rad/s; ``"truth"``: the true L2_T too when
    the arm reports its truth); with several, also ``"candidates": {name: {"scores", "dtau_rms",
    "test"}}`` and ``"chosen"``: each candidate is tested at the Bonferroni level
    ``1 - (1 - confidence) / m`` (so that the family of m tests keeps ``confidence``), and the
    chosen one is the better-with-confidence candidate of the lowest mean ratio (else the one
    of the lowest bound, not better); ``candidate`` and ``test`` are the chosen one's."""
    from dahl_gym.runner import run_trial

    several = isinstance(candidate, dict)
    candidates = dict(candidate) if several else {"candidate": candidate}
    if not candidates or "classical" in candidates:
        raise ValueError(
            f"acceptance candidates: a non-empty dict without 'classical', got {list(candidates)}"
        )
    scores: dict = {name: [] for name in ("classical", *candidates)}
    dtau: dict = {name: [] for name in scores}
    truth: dict = {name: [] for name in scores}
    arm_s = 0.0
    for i, (w_d, wdot_d) in enumerate(references):
        order = [("classical", classical), *candidates.items()]
        for name, ctrl in order if i % 2 == 0 else order[::-1]:
            duration = (len(w_d) - 1) * arm.dt
            trial = run_trial(ctrl, arm, duration=duration, reference=(w_d, wdot_d))
            value = float(trial.arm_l2t()[0])
            scores[name].append(value if math.isfinite(value) else math.inf)
            if trial.scored_on == "truth":  # the emulator's truth: reported, never tested
                truth[name].append(float(trial.l2t()[0]) if math.isfinite(value) else math.inf)
            torque = trial.commanded_torque[:, 0]
            dtau[name].append(np.sqrt(np.mean(np.diff(torque, axis=0) ** 2, axis=0)).tolist())
            arm_s += duration
            if log is not None:
                log(
                    f"accept: reference {i + 1}/{len(references)} {name}: arm score {value:.5f} rad/s"
                )
    level = 1.0 - (1.0 - confidence) / len(candidates)
    tests = {name: paired_test(scores[name], scores["classical"], level) for name in candidates}
    better = [n for n in candidates if tests[n]["better"]]
    if better:
        chosen = min(better, key=lambda n: tests[n]["ratio"])
    else:
        chosen = min(
            candidates,
            key=lambda n: (
                tests[n]["upper_bound"] if tests[n]["upper_bound"] is not None else math.inf
            ),
        )
    result = {"candidate": scores[chosen], "classical": scores["classical"], "dtau_rms": {"candidate": dtau[chosen],
              "classical": dtau["classical"]}, "trials": len(scores) * len(references), "arm_s": arm_s,
              "test": tests[chosen]}  # fmt: skip
    if all(len(v) == len(references) for v in truth.values()):
        result["truth"] = {"candidate": truth[chosen], "classical": truth["classical"]}
    if several:
        result["candidates"] = {
            n: {
                "scores": scores[n],
                "dtau_rms": dtau[n],
                "test": tests[n],
                **({"truth": truth[n]} if "truth" in result else {}),
            }
            for n in candidates
        }
        result["chosen"] = chosen
        result["dtau_rms"]["classical"] = dtau["classical"]
    return result
