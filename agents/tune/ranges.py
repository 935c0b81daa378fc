"""Training and validation rigs around an identified model: the range rule of ``dahl-gym tune``.

``dahl-gym tune`` trains and validates on rigs drawn around the arm's identified model
(``DIR/scenario.yaml``: ``base: randomized``, ``base_model: model.yaml`` and a
``randomize:`` block). How wide to draw comes from the identification itself, by one rule
(:func:`mismatch_half_width`), never from a hand-written file:

For each model parameter the scenario can vary (the rigid body's five base parameters and,
per joint, sigma0, the Coulomb levels and the viscous coefficient), the relative half-width
``h`` of its mismatch range ``[-h, +h]`` is

    h = max(FLOOR, INTERVAL_FACTOR * ci / |value|, RESIDUAL_FACTOR * r)

* ``ci``: the larger distance from the value to an end of its 95 % interval (for the
  Coulomb levels the larger of fc+ and fc-). ``INTERVAL_FACTOR`` 4: the intervals are
  statistical; off the model class (position-dependent or drifting friction, cogging,
  Stribeck) the truth lies outside them (docs/identification.md "Limits"): the errors
  identification made on frozen development draws (``python -m benchmarks.identification
  errors``, behind agents/sweeps/*-identified-tight.yaml: 0.05-0.4 relative) are several
  times its intervals. 4 is a design choice fixed before any ``tune`` score, not fitted.
* ``r``: the held-out validation segment's relative RMS torque-prediction error of the
  joint the parameter acts on (both joints' larger one for the coupling term): a model
  that misses held-out torque by r is not known better than that.
* ``FLOOR``: 0.05 for the rigid body, 0.15 for friction (friction moves with temperature
  and position, which constant levels cannot hold, even when the fit is tight).
* capped by the ``randomized`` range of that parameter (the widest the project trains on).

A parameter the experiments do not pin down gets the ``randomized`` range itself, the
floor of what is known: one that was not identified (``source: nominal`` or ``fixed``, no
interval), or whose relative interval exceeds :data:`NOT_EXCITED` (0.5: the data barely
moved it). The payload is drawn only when the rigid body was not identified (an identified
rigid body already holds what the arm carries). What the model class has no parameter for
(Stribeck, bristle damping, position-dependent and drifting friction, cogging ripple) and
the sensing and actuation keep the ``randomized`` ranges, except Stribeck's static ratio and
velocity where the identification resolved them (then the same rule, as absolute ranges
``value (1 +- h)`` inside randomized's) and the Coulomb asymmetry on top of the identified
fc+/fc-, drawn within the Coulomb levels' own ``+- h``.

The velocity estimate (when its lag was fitted from the identification's logs,
:mod:`dahl_gym.identification.sensing_lag`): the filter time constant is drawn in
``tau (1 +- SENSING_H)`` (the mean over the joints; the scenario's filter is one number) and
the velocity noise in ``noise (1 +- SENSING_H)`` per joint, each inside randomized's range;
so the validation rigs have the arm's own sensing chain, the one a lag compensation is
tuned for, instead of any filter from none to 2 ms.

numpy only (no torch): tested in the default suite.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from dahl_gym.identification.model_file import IdentifiedModel, load_model

INTERVAL_FACTOR = 4.0
RESIDUAL_FACTOR = 1.0
FLOOR_RIGID = 0.05
FLOOR_FRICTION = 0.15
NOT_EXCITED = 0.5  # a relative 95 % interval wider than this: the experiment did not pin it down
SENSING_H = (
    0.1  # the fitted velocity lag and noise: +- 10 % (a design choice fixed before any score)
)

#: scenario mismatch key -> (model keys, joint of the residual: 0, 1 or None for both)
RIGID_KEYS = {
    "inertia_11": (("arm.inertia_11",), 0),
    "inertia_22": (("arm.inertia_22",), 1),
    "coupling": (("arm.coupling",), None),
    "gravity_moment_1": (("arm.gravity_moment_1",), 0),
    "gravity_moment_2": (("arm.gravity_moment_2",), 1),
}
FRICTION_KEYS = {
    "sigma0": ("sigma0",),
    "coulomb": ("coulomb_positive", "coulomb_negative"),
    "viscous": ("viscous",),
}


def relative_interval(estimate) -> float | None:
    """The larger distance from the value to an end of its 95 % interval, relative to
    ``|value|``; None when the parameter was not identified (no interval)."""
    if estimate is None or estimate.ci95 is None or estimate.source != "identified":
        return None
    value = abs(float(estimate.value))
    if value == 0.0:
        return math.inf
    lo, hi = (float(v) for v in estimate.ci95)
    return max(abs(float(estimate.value) - lo), abs(hi - float(estimate.value))) / value


def mismatch_half_width(
    intervals: list[float | None], residual: float | None, floor: float
) -> float | None:
    """The rule's ``h`` (relative) from the parameter's relative intervals (one per model
    key; None: not identified) and the validation residual; None: not pinned down (the
    caller uses the randomized range)."""
    if not intervals or any(v is None or v > NOT_EXCITED for v in intervals):
        return None
    h = max(floor, INTERVAL_FACTOR * max(intervals))
    if residual is not None and math.isfinite(residual):
        h = max(h, RESIDUAL_FACTOR * float(residual))
    return float(h)


def _capped(h: float, wide: tuple[float, float]) -> list[float]:
    """``[-h, h]`` inside the randomized range ``wide`` (relative mismatch)."""
    return [round(max(-h, wide[0]), 4), round(min(h, wide[1]), 4)]


def _pairs(value) -> list:
    """A randomized range as per-joint pairs ``[[lo1, hi1], [lo2, hi2]]``."""
    lo, hi = value
    lo = list(lo) if isinstance(lo, (list, tuple)) else [lo, lo]
    hi = list(hi) if isinstance(hi, (list, tuple)) else [hi, hi]
    return [[float(lo[0]), float(hi[0])], [float(lo[1]), float(hi[1])]]


def _wide() -> dict[str, Any]:
    from dahl_gym.scenarios import get_scenario

    return {key: (r.low, r.high) for key, r in get_scenario("randomized").ranges.items()}


def ranges_from_identification(model: IdentifiedModel | str) -> tuple[dict, list[dict]]:
    """The ``randomize:`` block of rigs around ``model`` (see the module docstring) and one
    row per parameter saying how its range came about (for the report).

    Returns ``(randomize, rows)``: ``randomize`` maps sections to ``{name: range}`` (relative
    mismatch for ``mismatch``, absolute values for ``friction``); each row has ``key``,
    ``range``, ``rule`` (``interval``, ``residual``, ``floor`` or ``not pinned down``) and
    the numbers it used."""
    model = load_model(model)
    wide = _wide()
    est = model.estimates()
    residual = list(model.validation.get("torque_rms_relative") or [None, None])
    rows: list[dict] = []
    mismatch: dict[str, Any] = {}

    def rule_of(h, intervals, r, floor, cap=None) -> str:
        if h is None:
            return "not pinned down"
        if cap is not None and h > cap:
            return "randomized range (cap)"
        if h == floor:
            return "floor"
        if r is not None and h == RESIDUAL_FACTOR * r and h > INTERVAL_FACTOR * max(intervals):
            return "residual"
        return "interval"

    for key, (model_keys, joint) in RIGID_KEYS.items():
        intervals = [relative_interval(est.get(k)) for k in model_keys]
        res = [v for v in (residual if joint is None else [residual[joint]]) if v is not None]
        r = max(res) if res else None
        h = mismatch_half_width(intervals, r, FLOOR_RIGID)
        w = wide[f"mismatch.{key}"]
        mismatch[key] = [float(w[0]), float(w[1])] if h is None else _capped(h, w)
        cap = max(-w[0], w[1])
        rows.append({"key": f"mismatch.{key}", "range": mismatch[key], "rule": rule_of(h, intervals, r, FLOOR_RIGID, cap),
                     "relative_ci95": intervals, "residual": r})  # fmt: skip
    coulomb_h: list[float | None] = [None, None]
    for key, names in FRICTION_KEYS.items():
        w = _pairs(wide[f"mismatch.{key}"])
        pair = []
        for j, joint in enumerate(("joint1", "joint2")):
            intervals = [relative_interval(est.get(f"friction.{joint}.{n}")) for n in names]
            r = residual[j]
            h = mismatch_half_width(intervals, r, FLOOR_FRICTION)
            if key == "coulomb":
                coulomb_h[j] = h
            pair.append(w[j] if h is None else _capped(h, tuple(w[j])))
            cap = max(-w[j][0], w[j][1])
            rows.append({"key": f"mismatch.{key}[{j + 1}]", "range": pair[-1], "rule": rule_of(h, intervals, r, FLOOR_FRICTION, cap),
                         "relative_ci95": intervals, "residual": r})  # fmt: skip
        mismatch[key] = pair
    rigid_identified = all(
        est[k].source == "identified" for k in ("arm.inertia_11", "arm.inertia_22", "arm.coupling")
    )
    mismatch["payload"] = (
        [0.0, 0.0] if rigid_identified else [float(v) for v in wide["mismatch.payload"]]
    )
    rows.append({"key": "mismatch.payload", "range": mismatch["payload"],
                 "rule": "identified rigid body" if rigid_identified else "not pinned down"})  # fmt: skip
    friction: dict[str, Any] = {}
    for name in ("static_ratio", "stribeck_velocity"):
        w = _pairs(wide[f"friction.{name}"])
        pair = []
        for j, joint in enumerate(("joint1", "joint2")):
            e = est.get(f"friction.{joint}.{name}")
            rel = relative_interval(e)
            h = mismatch_half_width([rel], residual[j], FLOOR_FRICTION) if rel is not None else None
            if h is None:
                pair.append(w[j])
            else:
                v = float(e.value)
                lo, hi = max(v * (1 - h), w[j][0]), min(v * (1 + h), w[j][1])
                pair.append([round(lo, 4), round(hi, 4)] if lo < hi else w[j])
            rows.append({"key": f"friction.{name}[{j + 1}]", "range": pair[-1], "rule": rule_of(h, [rel or 0.0], residual[j], FLOOR_FRICTION),
                         "relative_ci95": [rel]})  # fmt: skip
        friction[name] = pair
    w = _pairs(wide["friction.coulomb_asymmetry"])
    friction["coulomb_asymmetry"] = [
        w[j] if coulomb_h[j] is None else _capped(coulomb_h[j], tuple(w[j])) for j in range(2)
    ]
    for j in range(2):
        rows.append({"key": f"friction.coulomb_asymmetry[{j + 1}]", "range": friction["coulomb_asymmetry"][j],
                     "rule": "not pinned down" if coulomb_h[j] is None else "the Coulomb levels' h"})  # fmt: skip
    return {"mismatch": mismatch, "friction": friction}, rows


def sensing_ranges(lag) -> tuple[dict, list[dict]]:
    """The ``randomize: sensing:`` block of a fitted velocity lag (a
    :class:`~dahl_gym.identification.sensing_lag.VelocityLag`) and its rows (module docstring)."""
    wide = _wide()
    lo_w, hi_w = wide["sensing.velocity_filter_time_constant"]
    tau = float(np.mean(lag.tau))
    filt = [round(max(tau * (1 - SENSING_H), lo_w), 6), round(min(tau * (1 + SENSING_H), hi_w), 6)]
    if filt[0] > filt[1]:  # the arm's filter lies outside randomized's: the nearest end
        filt = [filt[1], filt[1]] if tau > hi_w else [filt[0], filt[0]]
    noise_w = _pairs(wide["sensing.velocity_noise"])
    noise = []
    for j in range(2):
        lo, hi = (
            max(lag.noise[j] * (1 - SENSING_H), noise_w[j][0]),
            min(lag.noise[j] * (1 + SENSING_H), noise_w[j][1]),
        )
        noise.append([round(lo, 6), round(hi, 6)] if lo <= hi else [noise_w[j][1]] * 2)
    rows = [{"key": "sensing.velocity_filter_time_constant", "range": filt, "rule": "fitted velocity lag",
             "fitted": [float(v) for v in lag.tau]},
            *({"key": f"sensing.velocity_noise[{j + 1}]", "range": noise[j], "rule": "fitted velocity noise",
               "fitted": float(lag.noise[j])} for j in range(2))]  # fmt: skip
    return {"velocity_filter_time_constant": filt, "velocity_noise": noise}, rows


def scenario_around(
    model_file: str,
    model: IdentifiedModel | str | None = None,
    name: str = "around-my-arm",
    lag=None,
) -> tuple[dict, list[dict]]:
    """The scenario file's contents (a plain dict, loadable by :func:`dahl_gym.scenarios.get_scenario`
    once written beside ``model_file``) and the rule's rows. ``model_file``: the path the
    scenario names as ``base_model`` (relative to the scenario file). lag: the fitted
    velocity lag (:func:`sensing_ranges`), or None (randomized's sensing ranges)."""
    randomize, rows = ranges_from_identification(model if model is not None else model_file)
    if lag is not None:
        randomize["sensing"], more = sensing_ranges(lag)
        rows += more
    data = {
        "name": name,
        "base": "randomized",
        "base_model": str(model_file),
        "description": "Rigs drawn around the identified model with ranges from the identification's own uncertainty "
        "(agents/tune/ranges.py: 95 % intervals, held-out validation residuals, floors); written by dahl-gym tune.",
        "randomize": randomize,
    }
    return data, rows
