"""Lab scenarios: a truth plant, sensing and actuation that differ from the controllers' model.

A :class:`Scenario` is five frozen sections plus optional randomization ranges:

* ``friction`` (:class:`~dahl_gym.params.FrictionEffects`): LuGre/Stribeck, asymmetric
  and position-dependent Coulomb level, warm-up drift;
* ``ripple`` (:class:`~dahl_gym.params.RippleEffects`): motor torque ripple / cogging;
* ``mismatch`` (:class:`~dahl_gym.params.ModelMismatch`): truth vs nominal model, payload;
* ``sensing`` (:class:`~dahl_gym.sensing.SensingParams`): encoders, velocity, noise;
* ``actuation`` (:class:`~dahl_gym.actuation.ActuationParams`): saturation, DAC, delay.

Every field is inert at its default, so ``Scenario()`` is the paper's plant with ideal
sensing and actuation. The controllers always keep the nominal (paper) model: the
scenario only changes the rig they run on. Parameters are addressed by dotted keys
(``"friction.static_ratio"``); :data:`PARAMETERS` maps each key to its
:class:`~dahl_gym.specs.Spec` (kind, unit, interval, meaning).

Named scenarios are in :data:`SCENARIOS` (``paper``, ``lab``, ``randomized``,
``lab-matched``, ``lab-sensing``); ``lab`` and ``randomized`` ship as YAML files
(``dahl_gym/data/scenarios/``) read with :func:`load_scenario`, as users' YAML or TOML
files of the same shape are (``docs/scenarios.md``). The truth plant takes one route:
:func:`pack_truth` (values -> packed arrays), the drift, :func:`unpack_truth`::

    from dahl_gym.scenarios import get_scenario
    lab = get_scenario("lab")                  # or get_scenario("my_rig.yaml")
    truth = lab.truth_params()                 # PlantParams of the truth plant
    values = lab.sample(rng, num_envs=8)       # per-env values (draws if randomized)
    arm, fric = pack_truth(values)             # (8, ARM_SIZE), (8, 2, FRICTION_SIZE): the rig's
    unpack_truth(arm[0], fric[0])              # PlantParams of env 0
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit

from .actuation import ActuationParams
from .params import (
    ARM_FIELDS,
    ARM_SIZE,
    FRICTION_COULOMB_NEG,
    FRICTION_COULOMB_POS,
    FRICTION_FIELDS,
    FRICTION_SIZE,
    FRICTION_VISCOUS,
    ArmParams,
    DahlParams,
    FrictionEffects,
    ModelMismatch,
    PlantParams,
    RippleEffects,
)
from .sensing import SensingParams
from .specs import ParameterError, Spec, field_specs, section_to_dict

#: The sections of a scenario, by name, in file order.
SECTIONS: dict[str, type] = {
    cls.section: cls
    for cls in (FrictionEffects, RippleEffects, ModelMismatch, SensingParams, ActuationParams)
}

#: Every scenario parameter: dotted key -> Spec, in a fixed order (also the draw order).
PARAMETERS: dict[str, Spec] = {
    f"{section}.{name}": spec
    for section, cls in SECTIONS.items()
    for name, spec in field_specs(cls).items()
}

#: The controllers' nominal model; mismatch errors are relative to it.
NOMINAL_ARM = ArmParams()
NOMINAL_FRICTION = DahlParams()

_TOP_LEVEL_KEYS = ("name", "description", "base", "base_model", *SECTIONS, "randomize")


@dataclass(frozen=True)
class ParameterRange:
    """Uniform (or, for ``log`` fields, log-uniform) draw range of one parameter.

    For a per-joint parameter ``low`` and ``high`` are pairs (joint 1, joint 2) and the
    joints are drawn independently. Integer parameters are drawn as integers.
    """

    key: str
    low: Any
    high: Any

    @classmethod
    def parse(cls, key: str, value: Any) -> ParameterRange:
        """From ``[low, high]`` (both joints) or ``[[low1, high1], [low2, high2]]``, or a
        ParameterRange (re-validated)."""
        label = f"randomize.{key}"
        if key not in PARAMETERS:
            raise ParameterError(
                f"{label}: unknown parameter; valid keys: {', '.join(_randomizable())}"
            )
        spec = PARAMETERS[key]
        if not spec.randomizable:
            raise ParameterError(f"{label}: this parameter cannot be randomized")
        if isinstance(value, ParameterRange):
            low, high = value.low, value.high
        else:
            if (
                isinstance(value, (str, bytes, Mapping))
                or not hasattr(value, "__len__")
                or len(value) != 2
            ):
                raise ParameterError(
                    f"{label}: expected [low, high] or [[low1, high1], [low2, high2]], got {value!r}"
                )
            per_joint = spec.is_pair and all(
                hasattr(v, "__len__") and not isinstance(v, str) for v in value
            )
            if per_joint:
                pairs = [list(v) for v in value]
                if any(len(p) != 2 for p in pairs):
                    raise ParameterError(
                        f"{label}: expected [[low1, high1], [low2, high2]], got {value!r}"
                    )
                low, high = (pairs[0][0], pairs[1][0]), (pairs[0][1], pairs[1][1])
            else:
                low, high = value
        low = spec.check(f"{label} (low)", low)
        high = spec.check(f"{label} (high)", high)
        if low is None or high is None:
            raise ParameterError(f"{label}: range ends must be numbers")
        if np.any(np.asarray(low) > np.asarray(high)):
            raise ParameterError(f"{label}: low {low} is above high {high}")
        if spec.log and np.any(np.asarray(low) <= 0):
            raise ParameterError(
                f"{label}: drawn log-uniformly, so the range must be > 0, got low {low}"
            )
        return cls(key, low, high)

    def contains(self, value: Any) -> bool:
        """Whether ``value`` (a scenario value of this parameter) lies inside the range."""
        if value is None:
            return False
        v = np.asarray(value, dtype=np.float64)
        return bool(np.all(np.asarray(self.low) <= v) and np.all(v <= np.asarray(self.high)))

    @property
    def width(self) -> int:
        """Uniform numbers one draw takes: 2 for a per-joint parameter, else 1."""
        return 2 if PARAMETERS[self.key].is_pair else 1

    def from_uniform(self, uniform: np.ndarray) -> np.ndarray:
        """Draws from uniforms in [0, 1), (rows, width) -> (rows, 2) or (rows,).

        Uniform on [low, high]; log-uniform for ``log`` parameters; integer parameters
        take each integer of [low, high] with equal probability (log-spaced for ``log``).
        """
        spec = PARAMETERS[self.key]
        u = uniform if spec.is_pair else uniform[:, 0]
        low, high = np.asarray(self.low, dtype=np.float64), np.asarray(self.high, dtype=np.float64)
        if spec.log:
            values = np.exp(np.log(low) + u * (np.log(high) - np.log(low)))
            return (
                np.clip(np.rint(values), low, high).astype(np.int64) if spec.is_integer else values
            )
        if spec.is_integer:
            return np.minimum(np.floor(low + u * (high - low + 1.0)), high).astype(np.int64)
        return low + u * (high - low)

    def draw(self, rng: np.random.Generator, rows: int) -> np.ndarray:
        """``rows`` draws from ``rng``, shape (rows, 2) for per-joint parameters, else (rows,)."""
        return self.from_uniform(rng.random((rows, self.width)))

    def to_plain(self) -> list:
        """``[low, high]``, or ``[[low1, high1], [low2, high2]]`` when the joints differ."""
        if isinstance(self.low, tuple):
            if self.low[0] == self.low[1] and self.high[0] == self.high[1]:
                return [self.low[0], self.high[0]]
            return [[self.low[0], self.high[0]], [self.low[1], self.high[1]]]
        return [self.low, self.high]


def _randomizable() -> list[str]:
    return [k for k, s in PARAMETERS.items() if s.randomizable]


@dataclass(frozen=True)
class Scenario:
    """One rig: truth-plant effects, model mismatch, sensing, actuation, optional draws.

    Args:
        name, description: for tables and results files.
        friction, ripple, mismatch, sensing, actuation: the sections (defaults inert).
        randomize: ``{dotted key: range}`` drawn per episode (see :class:`ParameterRange`);
            the keys not listed keep the section values.
        base_model: an identified model file (``my_arm/model.yaml``,
            docs/identification.md) as the nominal model instead of the paper's: mismatch
            errors and randomization are relative to its rigid body and Dahl numbers (fc±
            included), and the controllers built for this scenario use it by default.

    A scenario is immutable; vary it with :func:`dataclasses.replace` or
    :meth:`with_values`.
    """

    name: str = "custom"
    description: str = ""
    friction: FrictionEffects = FrictionEffects()
    ripple: RippleEffects = RippleEffects()
    mismatch: ModelMismatch = ModelMismatch()
    sensing: SensingParams = SensingParams()
    actuation: ActuationParams = ActuationParams()
    randomize: tuple[ParameterRange, ...] = field(default=())
    base_model: str | None = None

    def __post_init__(self) -> None:
        if self.base_model is not None:
            from .identification.model_file import ModelFileError, load_model

            try:
                object.__setattr__(self, "base_model", str(self.base_model))
                load_model(self.base_model)
            except ModelFileError as exc:
                raise ParameterError(f"base_model: {exc}") from None
        if not isinstance(self.name, str) or not self.name:
            raise ParameterError(f"name: expected a non-empty string, got {self.name!r}")
        if not isinstance(self.description, str):
            raise ParameterError(f"description: expected a string, got {self.description!r}")
        for section, cls in SECTIONS.items():
            if not isinstance(getattr(self, section), cls):
                raise ParameterError(
                    f"{section}: expected {cls.__name__}, got {type(getattr(self, section)).__name__}"
                )
        ranges = self.randomize
        if isinstance(ranges, Mapping):
            ranges = [ParameterRange.parse(k, v) for k, v in ranges.items()]
        else:
            ranges = [
                ParameterRange.parse(r.key, r)
                if isinstance(r, ParameterRange)
                else ParameterRange.parse(*r)
                for r in ranges
            ]
        keys = [r.key for r in ranges]
        if len(set(keys)) != len(keys):
            raise ParameterError(f"randomize: a parameter is listed twice ({', '.join(keys)})")
        order = list(PARAMETERS)
        object.__setattr__(
            self, "randomize", tuple(sorted(ranges, key=lambda r: order.index(r.key)))
        )
        self._check_combinations()

    def _check_combinations(self) -> None:
        """Cross-field checks over the values and every corner of the ranges."""
        ranges = self.ranges
        bits_high = (
            ranges["actuation.dac_bits"].high
            if "actuation.dac_bits" in ranges
            else self.actuation.dac_bits
        )
        if (
            bits_high > 0
            and self.actuation.torque_limit is None
            and "actuation.torque_limit" not in ranges
        ):
            raise ParameterError(
                "actuation.dac_bits: a DAC needs actuation.torque_limit (its range is [-L, L])"
            )
        # det M = I22 (I11 - I22) - c^2 cos^2 q2 is smallest at a corner of the box of
        # inertia errors (and a payload only adds a positive semi-definite mass).
        ends = {}
        for name in ("inertia_11", "inertia_22", "coupling"):
            key = f"mismatch.{name}"
            ends[name] = (
                (ranges[key].low, ranges[key].high)
                if key in ranges
                else (getattr(self.mismatch, name),) * 2
            )
        for e11 in ends["inertia_11"]:
            for e22 in ends["inertia_22"]:
                for ec in ends["coupling"]:
                    try:
                        ModelMismatch(inertia_11=e11, inertia_22=e22, coupling=ec).apply(
                            *self.nominal()
                        )
                    except ValueError:
                        raise ParameterError(
                            f"mismatch.inertia_11/inertia_22/coupling: errors ({e11:g}, {e22:g}, {ec:g}) give an "
                            "inertia matrix that is not positive definite"
                        ) from None

    # --- views -------------------------------------------------------------------
    def nominal(self) -> tuple[ArmParams, DahlParams]:
        """The nominal model (arm, Dahl friction): the paper's, or ``base_model``'s."""
        if self.base_model is None:
            return NOMINAL_ARM, NOMINAL_FRICTION
        from .identification.model_file import load_model

        model = load_model(self.base_model)
        return model.arm_params(), model.dahl_params()

    @property
    def randomized(self) -> bool:
        """True if some parameter is drawn per episode."""
        return bool(self.randomize)

    @property
    def ranges(self) -> dict[str, ParameterRange]:
        """``{dotted key: ParameterRange}`` of the randomized parameters."""
        return {r.key: r for r in self.randomize}

    def parameters(self) -> dict[str, Any]:
        """Every section value by dotted key (pairs as tuples)."""
        return {
            key: getattr(getattr(self, key.split(".")[0]), key.split(".")[1]) for key in PARAMETERS
        }

    def with_values(self, values: Mapping[str, Any] | None = None, **kwargs: Any) -> Scenario:
        """A copy with some section values replaced, by dotted key, e.g.
        ``lab.with_values({"mismatch.payload": 0.5})``."""
        values = {**(values or {}), **kwargs}
        updates: dict[str, dict[str, Any]] = {}
        for key, value in values.items():
            if key not in PARAMETERS:
                raise ParameterError(
                    f"{key}: unknown parameter; valid keys: {', '.join(PARAMETERS)}"
                )
            section, name = key.split(".")
            updates.setdefault(section, {})[name] = value
        return replace(self, **{s: replace(getattr(self, s), **u) for s, u in updates.items()})

    # --- per-env values ----------------------------------------------------------
    def values(self, num_envs: int = 1) -> dict[str, np.ndarray]:
        """The section values for ``num_envs`` envs: key -> (n, 2) or (n,) array.

        A ``torque_limit`` of None is +inf; ``sensing.velocity`` is an array of str.
        """
        out = {}
        for key, value in self.parameters().items():
            spec = PARAMETERS[key]
            if spec.kind == "choice":
                out[key] = np.full(num_envs, value, dtype=object)
            elif spec.is_pair:
                pair = (math.inf, math.inf) if value is None else value
                out[key] = np.tile(
                    np.asarray(pair, dtype=np.int64 if spec.is_integer else np.float64),
                    (num_envs, 1),
                )
            else:
                out[key] = np.full(
                    num_envs, value, dtype=np.int64 if spec.is_integer else np.float64
                )
        return out

    @property
    def draw_width(self) -> int:
        """How many uniform numbers one env's draw takes (0 for a fixed scenario)."""
        return sum(r.width for r in self.randomize)

    def sample(self, rng: np.random.Generator, num_envs: int = 1) -> dict[str, np.ndarray]:
        """Like :meth:`values`, with every randomized parameter drawn (per env) from ``rng``.

        One call ``rng.random((num_envs, draw_width))``; so a seed fixes the draws, and
        an env's draws from its own generator do not depend on other envs.
        """
        return self.sample_from_uniform(rng.random((num_envs, self.draw_width)))

    def sample_from_uniform(self, uniform: np.ndarray) -> dict[str, np.ndarray]:
        """:meth:`sample` from given uniforms (num_envs, draw_width) in [0, 1), columns in
        :data:`PARAMETERS` order of the randomized keys (joint 1, joint 2 for pairs)."""
        uniform = np.asarray(uniform, dtype=np.float64)
        if uniform.ndim != 2 or uniform.shape[1] != self.draw_width:
            raise ValueError(
                f"uniform must have shape (num_envs, {self.draw_width}), got {uniform.shape}"
            )
        out = self.values(uniform.shape[0])
        column = 0
        for r in self.randomize:
            out[r.key] = r.from_uniform(uniform[:, column : column + r.width])
            column += r.width
        return out

    def truth_params(self, time: float = 0.0) -> PlantParams:
        """The truth plant of the section values (no draws) at ``time`` s into an episode.

        The same route as the rig's: :func:`pack_truth`, the warm-up drift at ``time``,
        then :func:`unpack_truth`.
        """
        values = self.values(1)
        arm, fric = pack_truth(values, self.nominal())
        if self.friction.drifts:
            drift_friction(fric, values, np.array([float(time)]))
        return unpack_truth(arm[0], fric[0])

    # --- files -------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (the file format; JSON-ready, ``torque_limit`` None -> null)."""
        out: dict[str, Any] = {"name": self.name, "description": self.description}
        if self.base_model is not None:
            out["base_model"] = self.base_model
        for section in SECTIONS:
            out[section] = section_to_dict(getattr(self, section))
        randomize: dict[str, dict[str, list]] = {}
        for r in self.randomize:
            section, name = r.key.split(".")
            randomize.setdefault(section, {})[name] = r.to_plain()
        out["randomize"] = randomize
        return out

    @classmethod
    def from_dict(
        cls, data: Any, default_name: str = "custom", folder: Path | None = None
    ) -> Scenario:
        """Build from the file format (see ``docs/scenarios.md``); errors name the key.

        ``base: NAME`` starts from a registered scenario; sections override it field by
        field and ``randomize`` entries are added to (or replace) its ranges.
        """
        if not isinstance(data, Mapping):
            raise ParameterError(
                f"a scenario must be a mapping with keys {', '.join(_TOP_LEVEL_KEYS)}, got {type(data).__name__}"
            )
        unknown = [k for k in data if k not in _TOP_LEVEL_KEYS]
        if unknown:
            raise ParameterError(
                f"{unknown[0]}: unknown key; valid top-level keys: {', '.join(_TOP_LEVEL_KEYS)}"
            )
        base_name = data.get("base", "paper")
        if not isinstance(base_name, str) or base_name not in SCENARIOS:
            raise ParameterError(f"base: must be one of {', '.join(SCENARIOS)}, got {base_name!r}")
        base = SCENARIOS[base_name]
        sections = {}
        for section, section_cls in SECTIONS.items():
            given = data.get(section) or {}
            if not isinstance(given, Mapping):
                raise ParameterError(
                    f"{section}: expected a mapping of parameters, got {type(given).__name__}"
                )
            valid = field_specs(section_cls)
            unknown = [k for k in given if k not in valid]
            if unknown:
                raise ParameterError(
                    f"{section}.{unknown[0]}: unknown key; valid keys: {', '.join(valid)}"
                )
            sections[section] = replace(
                getattr(base, section), **given
            )  # validates, naming the key
        ranges: dict[str, Any] = dict(base.ranges)
        given_ranges = data.get("randomize", {}) or {}
        if not isinstance(given_ranges, Mapping):
            raise ParameterError(
                f"randomize: expected a mapping of sections, got {type(given_ranges).__name__}"
            )
        for section, entries in given_ranges.items():
            if section not in SECTIONS:
                raise ParameterError(
                    f"randomize.{section}: unknown section; valid sections: {', '.join(SECTIONS)}"
                )
            if not isinstance(entries, Mapping):
                raise ParameterError(
                    f"randomize.{section}: expected a mapping of parameters, got {type(entries).__name__}"
                )
            for name, value in entries.items():
                key = f"{section}.{name}"
                if key not in PARAMETERS:
                    valid = ", ".join(
                        n for n, s in field_specs(SECTIONS[section]).items() if s.randomizable
                    )
                    raise ParameterError(f"randomize.{key}: unknown key; valid keys: {valid}")
                ranges[key] = ParameterRange.parse(key, value)
        name = data.get("name", default_name)
        description = data.get("description", base.description if "base" in data else "")
        base_model = data.get("base_model", base.base_model)
        if base_model is not None:
            if not isinstance(base_model, str):
                raise ParameterError(
                    f"base_model: expected a path to a model file, got {base_model!r}"
                )
            if (
                folder is not None and not Path(base_model).is_absolute()
            ):  # relative to the scenario file
                base_model = str(Path(folder) / base_model)
        return cls(
            name=name, description=description, randomize=ranges, base_model=base_model, **sections
        )


# --- vectorised truth parameters -----------------------------------------------------
def pack_truth(
    values: Mapping[str, np.ndarray], nominal: tuple[ArmParams, DahlParams] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Packed truth-plant arrays (arm (k, ARM_SIZE), friction (k, 2, FRICTION_SIZE)) from
    per-env values (:meth:`Scenario.values` / :meth:`Scenario.sample`), at time 0.

    The one route from scenario values to the truth plant: the rig packs with it, and
    :meth:`Scenario.truth_params` and :meth:`Rig.truth_params <dahl_gym.rig.Rig.truth_params>`
    read the packed rows back with :func:`unpack_truth`. The arithmetic is that of
    :meth:`ModelMismatch.apply` and :meth:`ArmParams.with_payload` (tested equal).
    nominal: (arm, Dahl friction) the errors are relative to (default the paper's; a
    scenario's :meth:`Scenario.nominal`); its fc- (if asymmetric) scales the negative level.
    """
    nominal, f = (NOMINAL_ARM, NOMINAL_FRICTION) if nominal is None else nominal
    payload = np.asarray(values["mismatch.payload"], dtype=np.float64)
    k = payload.shape[0]
    l1, l2 = nominal.link_length_1, nominal.link_length_2

    def scaled(nominal_value, key):
        return nominal_value * (1.0 + values[key])

    arm_columns = {  # by ArmParams field; packed in the ARM_FIELDS order below
        "inertia_11": scaled(nominal.inertia_11, "mismatch.inertia_11")
        + payload * (l1 * l1 + l2 * l2),
        "inertia_22": scaled(nominal.inertia_22, "mismatch.inertia_22") + payload * l2 * l2,
        "coupling": scaled(nominal.coupling, "mismatch.coupling") + payload * l1 * l2,
        "gravity_moment_1": scaled(nominal.gravity_moment_1, "mismatch.gravity_moment_1")
        + payload * l1,
        "gravity_moment_2": scaled(nominal.gravity_moment_2, "mismatch.gravity_moment_2")
        + payload * l2,
        "gravity": nominal.gravity,
        "rotor_inertia_1": nominal.rotor_inertia_1,
        "rotor_inertia_2": nominal.rotor_inertia_2,
    }
    arm = np.empty((k, ARM_SIZE))
    for column, name in enumerate(ARM_FIELDS):
        arm[:, column] = arm_columns[name]

    coulomb = scaled(np.asarray(f.coulomb), "mismatch.coulomb")
    coulomb_negative = scaled(np.asarray(f.coulomb_levels[1]), "mismatch.coulomb")
    asymmetry = values["friction.coulomb_asymmetry"]
    friction_columns = {  # by PlantParams field; packed in the FRICTION_FIELDS order below
        "friction.sigma0": scaled(np.asarray(f.sigma0), "mismatch.sigma0"),
        "friction.coulomb": coulomb * (1.0 + asymmetry),
        "coulomb_negative": coulomb_negative * (1.0 - asymmetry),
        "friction.viscous": scaled(np.asarray(f.viscous), "mismatch.viscous"),
        "bristle_damping": values["friction.bristle_damping"],
        "static_ratio": values["friction.static_ratio"],
        "stribeck_velocity": values["friction.stribeck_velocity"],
        "position_amplitude": values["friction.position_amplitude"],
        "position_periods": values["friction.position_periods"],
        "position_phase": values["friction.position_phase"],
        "ripple_amplitude": values["ripple.amplitude"],
        "ripple_periods": values["ripple.periods"],
    }
    fric = np.empty((k, 2, FRICTION_SIZE))
    for column, name in enumerate(FRICTION_FIELDS):
        fric[:, :, column] = friction_columns[name]
    m11, m22, m12 = arm_columns["inertia_11"], arm_columns["inertia_22"], arm_columns["coupling"]
    if not np.all(m22 * (m11 - m22) > m12**2):
        raise ParameterError(
            "mismatch: drawn inertia errors give an inertia matrix that is not positive definite"
        )
    return arm, fric


def unpack_truth(arm: np.ndarray, fric: np.ndarray) -> PlantParams:
    """The :class:`PlantParams` of one packed row: ``arm`` (ARM_SIZE,), ``fric`` (2, FRICTION_SIZE).

    The inverse of :meth:`PlantParams.friction_array` / :meth:`ArmParams.as_array` (with
    ``coulomb_negative`` always set, and the nominal link lengths), value for value.
    """
    return PlantParams.from_packed(
        arm, fric, (NOMINAL_ARM.link_length_1, NOMINAL_ARM.link_length_2)
    )


@njit(cache=True)
def _drift_friction(base, drift_coulomb, drift_viscous, time_constant, time, out):
    """Warm-up drift (:class:`FrictionEffects`): the Coulomb levels and fv of the packed
    ``base`` (k, 2, FRICTION_SIZE) scaled by ``1 + d (1 - e^{-t/tau})`` into ``out``, for
    row times ``time`` (k,) s; the other columns of ``out`` are left as they are."""
    for i in range(base.shape[0]):
        grow = -math.expm1(-time[i] / time_constant[i])
        for j in range(2):
            c = 1.0 + drift_coulomb[i, j] * grow
            out[i, j, FRICTION_COULOMB_POS] = base[i, j, FRICTION_COULOMB_POS] * c
            out[i, j, FRICTION_COULOMB_NEG] = base[i, j, FRICTION_COULOMB_NEG] * c
            out[i, j, FRICTION_VISCOUS] = base[i, j, FRICTION_VISCOUS] * (
                1.0 + drift_viscous[i, j] * grow
            )


def drift_friction(
    fric: np.ndarray, values: Mapping[str, np.ndarray], time: np.ndarray
) -> np.ndarray:
    """Apply the warm-up drift in place to packed friction rows ``fric`` (k, 2, FRICTION_SIZE)
    from :func:`pack_truth` (time 0), for row times ``time`` (k,) s; returns ``fric``."""
    _drift_friction(
        fric.copy(),
        np.ascontiguousarray(values["friction.drift_coulomb"], dtype=np.float64),
        np.ascontiguousarray(values["friction.drift_viscous"], dtype=np.float64),
        np.ascontiguousarray(values["friction.drift_time_constant"], dtype=np.float64),
        np.ascontiguousarray(time, dtype=np.float64),
        fric,
    )
    return fric


# --- the named scenarios -------------------------------------------------------------
PAPER = Scenario(
    name="paper",
    description="The paper's model as the plant (Dahl friction, no other effect), ideal sensing, no limits.",
)

#: Registered scenarios by name (``paper``, ``lab``, ``randomized``, ``lab-matched``, ``lab-sensing``).
SCENARIOS: dict[str, Scenario] = {PAPER.name: PAPER}

SCENARIO_FILE_SUFFIXES = (".yaml", ".yml", ".toml")


def get_scenario(name_or_path: str | Path | Scenario) -> Scenario:
    """A registered scenario by name, or one loaded from a ``.yaml``/``.yml``/``.toml`` file.

    Raises :class:`~dahl_gym.params.ParameterError` (a ``ValueError``) with a message
    naming the problem: unknown name, missing file, bad key, type or value.
    """
    if isinstance(name_or_path, Scenario):
        return name_or_path
    if isinstance(name_or_path, str) and name_or_path in SCENARIOS:
        return SCENARIOS[name_or_path]
    if isinstance(name_or_path, str) and name_or_path in shipped_rig_names():
        if name_or_path not in _SHIPPED_RIGS:  # read once, with the users' loader
            _SHIPPED_RIGS[name_or_path] = load_scenario(SCENARIO_DATA / f"{name_or_path}.yaml")
        return _SHIPPED_RIGS[name_or_path]
    path = Path(name_or_path)
    if path.suffix.lower() in SCENARIO_FILE_SUFFIXES:
        return load_scenario(path)
    raise ParameterError(
        f"unknown scenario {str(name_or_path)!r}; valid names: {', '.join(scenario_names())}, "
        f"or a scenario file ({', '.join(SCENARIO_FILE_SUFFIXES)})"
    )


def shipped_rig_names() -> list[str]:
    """The fixed rigs shipped as files beside ``lab`` (``rig-a``, ``rig-b``, ...), by name."""
    return sorted(p.stem for p in SCENARIO_DATA.glob("*.yaml") if p.stem not in SCENARIOS)


def scenario_names() -> list[str]:
    """Every name :func:`get_scenario` resolves: the registered scenarios, then the shipped rigs."""
    return list(SCENARIOS) + shipped_rig_names()


#: The shipped rigs read so far (get_scenario reads each file once).
_SHIPPED_RIGS: dict[str, Scenario] = {}


def scenario_help(default: str | None = "paper") -> str:
    """The ``--scenario NAME|FILE`` help of every command, naming what get_scenario resolves."""
    first = f"{default} (default), " if default else ""
    rest = ", ".join(n for n in scenario_names() if n != default)
    return f"{first}{rest}, or a scenario file (.yaml/.yml/.toml); see docs/scenarios.md"


def load_scenario(path: str | Path) -> Scenario:
    """Read a scenario file (YAML or TOML); the name defaults to the file's stem."""
    path = Path(path)
    if not path.is_file():
        raise ParameterError(f"{path}: no such scenario file")
    suffix = path.suffix.lower()
    try:
        if suffix == ".toml":
            with path.open("rb") as fh:
                data = tomllib.load(fh)
        elif suffix in (".yaml", ".yml"):
            from .yamlio import load_yaml

            data = load_yaml(path)
        else:
            raise ParameterError(
                f"{path}: a scenario file must end in {', '.join(SCENARIO_FILE_SUFFIXES)}"
            )
    except ParameterError:
        raise
    except Exception as exc:  # the parsers' own error types
        raise ParameterError(f"{path}: could not parse {suffix[1:].upper()}: {exc}") from None
    if data is None:
        raise ParameterError(f"{path}: empty scenario file")
    try:
        return Scenario.from_dict(data, default_name=path.stem, folder=path.parent)
    except ParameterError as exc:
        raise ParameterError(f"{path}: {exc}") from None


# --- the shipped scenarios (after load_scenario: they are read with it) -----------------
#: Where ``lab`` and ``randomized`` ship, as scenario files (package data).
SCENARIO_DATA = Path(__file__).parent / "data" / "scenarios"


def _register_file(name: str) -> Scenario:
    """Load a shipped scenario file with the users' loader and register it."""
    scenario = load_scenario(SCENARIO_DATA / f"{name}.yaml")
    SCENARIOS[scenario.name] = scenario
    return scenario


#: The lab rig, calibrated so that the four baselines' peak errors are each within a
#: factor of 2 of the paper's hardware peaks (docs/scenarios.md, "How lab was calibrated").
LAB = _register_file("lab")

#: Per-episode draws of every effect (``base: lab``); each range contains the lab value.
RANDOMIZED = _register_file("randomized")

#: ``lab`` with friction equal to the controllers' model (no LuGre effects, no friction
#: mismatch; rigid-body errors, payload, ripple, sensing and actuation as ``lab``): the
#: reference for how much of a policy's gain on ``lab`` is friction compensation.
LAB_MATCHED = replace(
    LAB,
    name="lab-matched",
    description="lab with the model's friction",
    friction=FrictionEffects(),
    mismatch=replace(LAB.mismatch, sigma0=(0.0, 0.0), coulomb=(0.0, 0.0), viscous=(0.0, 0.0)),
)
SCENARIOS[LAB_MATCHED.name] = LAB_MATCHED

#: The controllers' model plant itself (paper arm, paper Dahl friction: no LuGre/Stribeck
#: effect, no mismatch, no ripple, no payload, no drift) behind ``lab``'s sensing and
#: actuation (655 360-count encoders with differenced velocity, 16-bit DAC, 15/4 Nm, one-
#: sample delay): the part of ``lab``'s error that no friction compensation can remove
#: (pd-dahl: L2_T about 0.0106 rad/s on the paper trajectory).
LAB_SENSING = Scenario(
    name="lab-sensing",
    description="the model plant with lab's sensing and actuation",
    sensing=LAB.sensing,
    actuation=LAB.actuation,
)
SCENARIOS[LAB_SENSING.name] = LAB_SENSING


__all__ = [
    "LAB",
    "LAB_MATCHED",
    "LAB_SENSING",
    "PAPER",
    "PARAMETERS",
    "RANDOMIZED",
    "SCENARIOS",
    "SECTIONS",
    "ParameterError",
    "ParameterRange",
    "Scenario",
    "drift_friction",
    "get_scenario",
    "load_scenario",
    "pack_truth",
    "scenario_names",
    "unpack_truth",
]
