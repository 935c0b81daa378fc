"""Tuning the classical reference ``+dob`` on validation data: :func:`tune_classical`.

The rule (docs/classical.md, "The tuning rule"):

1. **Validation set.** ``rows`` episodes of ``scenario`` (default ``randomized``: the
   training ranges; or the rigs drawn around an identified arm), row i seeded
   ``VALIDATION_SEED + i`` as the residual policies' validation rows are
   (``agents.training.EVAL_SEED``), each on a held-out family reference
   (``family-heldout``, never the paper trajectory), ``duration`` s. Every candidate runs on
   the same rows (the same rigs, references and sensor noise).
2. **Chatter budget.** A candidate is *feasible* when on every row its torque's
   sample-to-sample change on joint 1 (``dtau1``: the RMS of the commanded torque's change
   per 1 ms sample, the envs' ``dtau_rms`` and ``dahl-gym evaluate``'s ``dtau1 RMS``) is at
   most ``chatter_budget`` (1.5) times the base controller's (``pd-dahl`` with the same
   model) on that row, and no row was ended by the safety rule.
3. **Choice.** Among feasible candidates, the lowest mean validation L2_T (rad/s).
4. **Search.** Stage 1: K_O = K_F = K on :data:`COARSE_BANDWIDTHS` for every P in
   :data:`PERIODS` (P must divide the 10 ms action period). Then ``refine`` stages of a
   local search around the best feasible candidate: K_O and K_F each times
   ``2^(+-s)`` (all eight neighbours), at its P, with s = 1/2, then 1/4. The earlier
   default (50, 50, 10) and +dob's defaults (140, 166.5, 2, chosen by this rule with the
   paper's model on ``randomized``) are always candidates, so the choice is never worse
   than either on validation.
5. **Velocity lag.** Given a ``velocity_lag`` (the arm's measured-velocity lag, fitted from
   its identification logs: :mod:`dahl_gym.identification.sensing_lag`), stage 1 runs
   twice, without and with its compensation (:class:`dahl_gym.residual.ResidualControl`'s
   ``velocity_lag``), and the refinement keeps the best candidate's choice; so the
   compensation is used only where the validation rows support it.

Each candidate is one batched episode of the residual env's batch core with action 0 and
``compensate_disturbance`` (:class:`dahl_gym.envs.core.ArmBatch`), which *is*
``make_controller(base + "+dob", observer_bandwidth=K_O, filter_bandwidth=K_F,
action_period=P)`` bit for bit (tests/test_residual.py). numpy and numba only (no torch).

>>> from agents.tuning import tune_classical
>>> tuning = tune_classical(model="my_arm/model.yaml")          # doctest: +SKIP
>>> make_controller("pd-dahl+dob", model="my_arm/model.yaml", **tuning.controller_options())
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from dahl_gym.defaults import (
    ACTION_PERIOD,
    DOB_ACTION_PERIOD,
    DOB_FILTER_BANDWIDTH,
    DOB_OBSERVER_BANDWIDTH,
    LEGACY_DOB,
    RESIDUAL_SCALE,
    VALIDATION_SEED,
)

#: Stage 1's bandwidths K (1/s), K_O = K_F = K: a log grid (ratio about sqrt 2).
COARSE_BANDWIDTHS = (35.0, 50.0, 70.0, 100.0, 140.0, 200.0, 280.0)
#: Correction periods P tried, samples of 1 ms (divisors of the 10 ms action period).
PERIODS = (1, 2, 5, 10)
#: The chatter budget: dtau1 at most this times the base controller's (issue 36's rule).
CHATTER_BUDGET = 1.5
#: Validation rows, reference family and episode length by default.
VALIDATION_ROWS = 8
VALIDATION_REFERENCE = "family-heldout"
VALIDATION_DURATION = 10.0  # s
#: The earlier +dob (the continuity setting, 50, 50, 10) and +dob's defaults (chosen by this
#: rule on the project's validation set): K_O, K_F in 1/s, P in samples; both always candidates.
LEGACY_SETTING = (
    LEGACY_DOB["observer_bandwidth"],
    LEGACY_DOB["filter_bandwidth"],
    LEGACY_DOB["action_period"],
)
DEFAULT_SETTING = (DOB_OBSERVER_BANDWIDTH, DOB_FILTER_BANDWIDTH, DOB_ACTION_PERIOD)

RULE = (
    "lowest mean validation L2_T among candidates whose joint-1 torque change (dtau1 RMS, Nm/sample) is at most "
    "chatter_budget x the base controller's on every validation row (no row ended by the safety rule); "
    "search: K_O = K_F on COARSE_BANDWIDTHS x PERIODS (without and, given the arm's fitted velocity lag, with its "
    "compensation), then local refinement of K_O, K_F by 2^(+-1/2), 2^(+-1/4)"
)


@dataclass(frozen=True)
class ClassicalTuning:
    """The chosen +dob and how it was chosen.

    observer_bandwidth, filter_bandwidth: K_O, K_F, 1/s. action_period: P, samples of 1 ms.
    base: the base controller (``pd-dahl``). validation_l2t: the choice's mean validation
    L2_T, rad/s; validation_dtau1: its mean dtau1, Nm per sample; base_dtau1: the base's;
    dtau1_ratio: the largest per-row ratio of the two (<= chatter_budget). default_l2t:
    the earlier +dob (50, 50, 10: :data:`dahl_gym.defaults.LEGACY_DOB`) on the same rows. candidates: every candidate tried (dicts with
    the three settings, ``l2t``, ``l2t_rows``, ``dtau1``, ``dtau1_ratio``, ``feasible``,
    ``stage``). validation: the set (scenario, model, rows, seed, reference, duration).
    velocity_lag: the compensated velocity lag (2,) s when the choice uses it, else None.
    """

    observer_bandwidth: float
    filter_bandwidth: float
    action_period: int
    base: str = "pd-dahl"
    validation_l2t: float = math.nan
    validation_dtau1: float = math.nan
    base_dtau1: float = math.nan
    dtau1_ratio: float = math.nan
    default_l2t: float = math.nan
    chatter_budget: float = CHATTER_BUDGET
    candidates: tuple = ()
    validation: dict = field(default_factory=dict)
    rule: str = RULE
    velocity_lag: tuple | None = None

    @property
    def name(self) -> str:
        """The controller's name, e.g. ``pd-dahl+dob``."""
        return self.base + "+dob"

    def controller_options(self) -> dict[str, Any]:
        """``make_controller(self.name, **options)`` keywords (and a model file's ``dob:``)."""
        lag = (
            {}
            if self.velocity_lag is None
            else {"velocity_lag": [float(v) for v in self.velocity_lag]}
        )
        return {"observer_bandwidth": float(self.observer_bandwidth), "filter_bandwidth": float(self.filter_bandwidth),
                "action_period": int(self.action_period), **lag}  # fmt: skip

    def make_controller(self, model=None):
        """The tuned controller (with ``model``: the model it was tuned with, a model file)."""
        from baselines import make_controller

        return make_controller(self.name, model=model, **self.controller_options())

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["candidates"] = [dict(c) for c in self.candidates]
        return out

    @classmethod
    def from_dict(cls, data: dict) -> ClassicalTuning:
        if not isinstance(data, dict):
            raise ValueError(f"a ClassicalTuning is a mapping, got {type(data).__name__}")
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown ClassicalTuning keys: {', '.join(unknown)}")
        values = dict(data)
        values["candidates"] = tuple(dict(c) for c in values.get("candidates", ()))
        values["action_period"] = int(values["action_period"])
        if values.get("velocity_lag") is not None:
            values["velocity_lag"] = tuple(float(v) for v in values["velocity_lag"])
        return cls(**values)


def choose(candidates: list[dict], chatter_budget: float = CHATTER_BUDGET) -> dict:
    """The rule's choice: the feasible candidate (every row's dtau1 ratio <= ``chatter_budget``,
    every L2_T finite) with the lowest mean L2_T. Marks ``feasible`` on each candidate.
    ValueError when none is feasible."""
    best = None
    for c in candidates:
        c["feasible"] = bool(np.isfinite(c["l2t"]) and c["dtau1_ratio"] <= chatter_budget)
        if c["feasible"] and (best is None or c["l2t"] < best["l2t"]):
            best = c
    if best is None:
        raise ValueError(
            f"no candidate keeps dtau1 within {chatter_budget} x the base controller's on every validation row"
        )
    return best


class _Validation:
    """The validation rows: one batched episode per candidate (the residual env's core, action 0)."""

    def __init__(self, base, model, scenario, rows, seed, reference, duration, velocity_lag=None):
        from dahl_gym.envs._scenario import ScenarioAdapter

        self.velocity_lag = None if velocity_lag is None else tuple(float(v) for v in velocity_lag)
        self.base, self.model, self.rows, self.seed = base, model, int(rows), int(seed)
        self.reference, self.duration = reference, float(duration)
        self.scenario = (
            scenario if isinstance(scenario, ScenarioAdapter) else ScenarioAdapter(scenario)
        )
        self.base_l2t, self.base_dtau1 = self._episode(None)

    def _episode(self, setting) -> tuple[np.ndarray, np.ndarray]:
        """(L2_T (rows,) rad/s, inf where the safety rule ended the row; dtau1 (rows,) Nm/sample)."""
        from gymnasium.utils import seeding

        from dahl_gym.envs.core import ArmBatch, EnvConfig

        extra = {}
        if setting is not None:
            k_o, k_f, period = setting[:3]
            extra = {"compensate_disturbance": True, "compensation_period": int(period), "observer_bandwidth": float(k_o),
                     "filter_bandwidth": float(k_f)}  # fmt: skip
            if len(setting) > 3 and setting[3]:
                extra["velocity_lag"] = self.velocity_lag
        config = EnvConfig.build("residual", scenario=self.scenario, baseline=self.base, residual_scale=RESIDUAL_SCALE,
                                 action_period=ACTION_PERIOD, reference=self.reference, duration=self.duration,
                                 model=self.model, **extra)  # fmt: skip
        core = ArmBatch(config, self.rows)
        core.rngs = [
            seeding.np_random(self.seed + i)[0] for i in range(self.rows)
        ]  # as the vector env seeds row i
        core.reset()
        action = np.zeros((self.rows, 2))
        ended = np.zeros(self.rows, dtype=bool)
        for _ in range(core.horizon):
            core.step(action)
            ended |= core.terminated
        metrics = [core.episode_metrics(i) for i in range(self.rows)]
        l2t = np.array([math.inf if ended[i] else m["l2t"] for i, m in enumerate(metrics)])
        return l2t, np.array([m["dtau_rms"][0] for m in metrics])

    def candidate(self, setting, stage: str) -> dict:
        l2t, dtau1 = self._episode(setting)
        ratio = dtau1 / np.maximum(self.base_dtau1, 1e-12)
        lag = bool(len(setting) > 3 and setting[3])
        return {"observer_bandwidth": float(setting[0]), "filter_bandwidth": float(setting[1]), "action_period": int(setting[2]),
                "velocity_lag": list(self.velocity_lag) if lag else None,
                "l2t": float(np.mean(l2t)), "l2t_rows": [float(v) for v in l2t], "dtau1": float(np.mean(dtau1)),
                "dtau1_ratio": float(np.max(ratio)), "stage": stage}  # fmt: skip


def _check(rows, duration, reference, chatter_budget, periods, bandwidths, refine) -> None:
    from dahl_gym.envs.references import REFERENCES

    if isinstance(rows, bool) or int(rows) != rows or rows < 1:
        raise ValueError(f"rows must be a whole number >= 1, got {rows!r}")
    if reference == "paper" or reference not in REFERENCES:
        valid = ", ".join(r for r in REFERENCES if r != "paper")
        raise ValueError(
            f"reference must be a validation family ({valid}), never the paper trajectory; got {reference!r}"
        )
    samples = round(duration * 1000)
    if (
        not (math.isfinite(duration) and duration > 0)
        or abs(samples - duration * 1000) > 1e-6
        or samples % ACTION_PERIOD
    ):
        raise ValueError(
            f"duration must be a positive whole number of {ACTION_PERIOD} ms periods, got {duration!r}"
        )
    if not (math.isfinite(chatter_budget) and chatter_budget > 0):
        raise ValueError(
            f"chatter_budget must be > 0 (a multiple of the base's dtau1), got {chatter_budget!r}"
        )
    if not periods:
        raise ValueError("periods must name at least one update period")
    for p in periods:
        if isinstance(p, bool) or int(p) != p or p < 1 or ACTION_PERIOD % int(p):
            raise ValueError(
                f"periods must divide the {ACTION_PERIOD}-sample action period, got {p!r}"
            )
    if not bandwidths or any(
        isinstance(k, bool) or not (math.isfinite(k) and k > 0) for k in bandwidths
    ):
        raise ValueError(f"bandwidths must be numbers > 0 (1/s), got {bandwidths!r}")
    if isinstance(refine, bool) or int(refine) != refine or refine < 0:
        raise ValueError(f"refine must be a whole number >= 0, got {refine!r}")


def tune_classical(
    model=None,
    scenario="randomized",
    *,
    base: str = "pd-dahl",
    rows: int = VALIDATION_ROWS,
    seed: int = VALIDATION_SEED,
    reference: str = VALIDATION_REFERENCE,
    duration: float = VALIDATION_DURATION,
    chatter_budget: float = CHATTER_BUDGET,
    periods=PERIODS,
    bandwidths=COARSE_BANDWIDTHS,
    refine: int = 2,
    progress: bool = True,
    velocity_lag=None,
) -> ClassicalTuning:
    """Choose K_O, K_F and P of ``base+dob`` by the module's rule on validation rows.

    model: the controllers' model (a ``model.yaml`` path or an IdentifiedModel; None: the
        scenario's ``base_model``, else the paper's). scenario: the validation rigs (a name,
        a scenario file, a Scenario). rows, seed, reference, duration: the validation set
        (see the module docstring). chatter_budget: the dtau1 multiple allowed. periods,
        bandwidths: stage 1's grid; refine: local-search stages after it. progress: a tqdm
        bar. velocity_lag: the arm's measured-velocity lag (2,) s (rule step 5; None: no
        compensation tried). Raises ValueError for bad arguments (a bad scenario or model
        file: its own error, naming the problem) or when no candidate is feasible.
    """
    from baselines import CONTROLLERS

    if base not in CONTROLLERS:
        raise ValueError(f"unknown base controller {base!r}; valid: {', '.join(CONTROLLERS)}")
    _check(rows, duration, reference, chatter_budget, periods, bandwidths, refine)
    periods, bandwidths = tuple(int(p) for p in periods), tuple(float(k) for k in bandwidths)
    if velocity_lag is not None:
        from dahl_gym.residual import lag_alpha

        lag_alpha(velocity_lag, 1e-3)  # checks it
    lags = (False,) if velocity_lag is None else (False, True)
    coarse = [(k, k, p, lag) for lag in lags for p in periods for k in bandwidths]
    for setting in (LEGACY_SETTING, DEFAULT_SETTING):
        if (*setting, False) not in coarse:
            coarse.append((*setting, False))
    bar = _progress(len(coarse) + 1 + 8 * int(refine), progress)
    validation = _Validation(base, model, scenario, rows, seed, reference, duration, velocity_lag)
    bar.update(1)
    done: dict[tuple, dict] = {}

    def run(settings, stage):
        for s in settings:
            key = (
                round(s[0], 1),
                round(s[1], 1),
                int(s[2]),
                bool(s[3]),
            )  # 0.1 /s: a readable table
            if key not in done:
                done[key] = validation.candidate(key, stage)
                bar.set_postfix_str(f"K_O {key[0]:g} K_F {key[1]:g} P {key[2]}{' lag' if key[3] else ''}: "
                                    f"L2_T {done[key]['l2t']:.4f}")  # fmt: skip
            bar.update(1)

    try:
        run(coarse, "coarse")
        step = 0.5
        for stage in range(int(refine)):
            best = choose(list(done.values()), chatter_budget)
            k_o, k_f, p = (
                best["observer_bandwidth"],
                best["filter_bandwidth"],
                best["action_period"],
            )
            lag = best["velocity_lag"] is not None
            f = 2.0**step
            run([(k_o * a, k_f * b, p, lag) for a in (1 / f, 1.0, f) for b in (1 / f, 1.0, f) if (a, b) != (1.0, 1.0)],
                f"refine {stage + 1}")  # fmt: skip
            step /= 2
    finally:
        bar.close()
    table = list(done.values())
    best = choose(table, chatter_budget)
    default = done[
        (round(LEGACY_SETTING[0], 1), round(LEGACY_SETTING[1], 1), LEGACY_SETTING[2], False)
    ]
    chosen_dtau1 = best["dtau1"]
    return ClassicalTuning(
        observer_bandwidth=best["observer_bandwidth"], filter_bandwidth=best["filter_bandwidth"],
        action_period=best["action_period"], base=base, validation_l2t=best["l2t"], validation_dtau1=chosen_dtau1,
        base_dtau1=float(np.mean(validation.base_dtau1)), dtau1_ratio=best["dtau1_ratio"], default_l2t=default["l2t"],
        chatter_budget=float(chatter_budget), candidates=tuple(sorted(table, key=lambda c: c["l2t"])),
        validation={"scenario": validation.scenario.scenario.name, "model": _model_name(model), "rows": int(rows),
                    "seed": int(seed), "reference": reference, "duration": float(duration),
                    "base_l2t": float(np.mean(validation.base_l2t))},
        velocity_lag=None if best["velocity_lag"] is None else tuple(best["velocity_lag"]),
    )  # fmt: skip


def _model_name(model) -> str:
    if model is None:
        return "nominal"
    path = getattr(model, "path", None) if not isinstance(model, (str, bytes)) else model
    return str(path) if path else "given"


class _NoBar:
    def update(self, n=1):
        pass

    def set_postfix_str(self, s):
        pass

    def close(self):
        pass


def _progress(total: int, enabled: bool):
    if not enabled:
        return _NoBar()
    try:
        from tqdm import tqdm
    except ImportError:  # the bar is a convenience
        return _NoBar()
    return tqdm(total=total, desc="tune-classical", unit="candidate", leave=False)


def format_table(tuning: ClassicalTuning, top: int = 12) -> str:
    """Markdown: the choice, today's default, the budget, and the best candidates."""
    v = tuning.validation
    lines = [
        f"Classical tuning of {tuning.name} on {v.get('rows')} validation rows of {v.get('scenario')} "
        f"({v.get('reference')}, {v.get('duration')} s, model {v.get('model')}); chatter budget dtau1 <= "
        f"{tuning.chatter_budget} x {tuning.base}'s ({tuning.base_dtau1:.4f} Nm/sample mean)",
        "",
        f"chosen: K_O {tuning.observer_bandwidth:g} /s, K_F {tuning.filter_bandwidth:g} /s, P {tuning.action_period} ms"
        + (
            ""
            if tuning.velocity_lag is None
            else f", velocity lag {[round(v * 1e3, 3) for v in tuning.velocity_lag]} ms compensated"
        )
        + ": "
        f"validation L2_T {tuning.validation_l2t:.5f} rad/s (the earlier 50/50/10: {tuning.default_l2t:.5f}), "
        f"dtau1 {tuning.validation_dtau1:.4f} Nm/sample ({tuning.dtau1_ratio:.2f} x {tuning.base}'s, worst row)",
        "",
        "| K_O (1/s) | K_F (1/s) | P (ms) | lag compensated | L2_T (rad/s) | dtau1 (Nm/sample) | dtau1 / base (worst row) | feasible | stage |",
        "|---:|---:|---:|:--:|---:|---:|---:|:--:|---|",
    ]
    for c in list(tuning.candidates)[:top]:
        lines.append(f"| {c['observer_bandwidth']:g} | {c['filter_bandwidth']:g} | {c['action_period']} | "
                     f"{'no' if c.get('velocity_lag') is None else 'yes'} | {c['l2t']:.5f} | "
                     f"{c['dtau1']:.4f} | {c['dtau1_ratio']:.2f} | {'yes' if c.get('feasible') else 'no'} | {c['stage']} |")  # fmt: skip
    return "\n".join(lines) + "\n"
