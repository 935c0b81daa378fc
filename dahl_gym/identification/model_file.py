"""The identified model file (``my_arm/model.yaml``): read, check, write.

One file holds an arm's rigid-body base parameters and per-joint friction, each with its
unit, standard error and 95 % interval, plus the experiments' settings, the validation
errors and the software version (docs/identification.md, "The model file")::

    format: dahl-gym-model/1
    software: {dahl_gym: 0.1.0, numpy: ..., scipy: ...}
    arm:
      inertia_11: {value: 0.3353, unit: kg m^2, se: 1.2e-4, ci95: [0.3351, 0.3355]}
      ...                                   # inertia_22, coupling, gravity_moment_1/2
      gravity: {value: 9.81, unit: m/s^2}   # fixed: no se
    friction:
      joint1:
        sigma0: {value: 1757, unit: Nm/rad, se: 12, ci95: [...]}
        coulomb_positive / coulomb_negative: Nm; viscous: Nm s/rad
        static_ratio: {value: 1.3, unit: fs/fc, ...}   # only when the data show Stribeck
        stribeck_velocity: rad/s; bristle_damping: Nm s/rad   # when resolved
      joint2: ...
    dob:                    # optional: the tuned +dob (dahl-gym tune-classical, docs/classical.md)
      observer_bandwidth: 150     # K_O, 1/s
      filter_bandwidth: 150       # K_F, 1/s
      action_period: 1            # P, samples of 1 ms between updates of the correction
      tuning: {...}               # free-form: how it was chosen (rule, candidates, budget)
    experiments: {...}      # settings of each experiment, free-form
    validation: {...}       # free-form
    source: {...}           # free-form

A parameter without ``se`` is fixed (gravity, or a value not identified, e.g. the paper's
when only one experiment was run: then ``source: nominal``). The loader rejects an
unknown key, a wrong unit and a non-physical value (a negative stiffness, level or
inertia) with a :class:`ModelFileError` naming the file and the key.

numpy and PyYAML only (no scipy): the controllers and envs load these files.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..params import ArmParams, DahlParams, PlantParams
from ..specs import ParameterError

FORMAT = "dahl-gym-model/1"

#: Rigid-body parameter -> unit (the five base parameters of M, C, g, and the fixed g).
ARM_UNITS: dict[str, str] = {
    "inertia_11": "kg m^2",
    "inertia_22": "kg m^2",
    "coupling": "kg m^2",
    "gravity_moment_1": "kg m",
    "gravity_moment_2": "kg m",
    "gravity": "m/s^2",
    "rotor_inertia_1": "kg m^2",
    "rotor_inertia_2": "kg m^2",
}
#: Arm keys a file may leave out (0: a direct-drive joint, no reflected rotor inertia).
OPTIONAL_ARM = ("gravity", "rotor_inertia_1", "rotor_inertia_2")
#: Per-joint friction parameter -> unit; the first four are required.
FRICTION_UNITS: dict[str, str] = {
    "sigma0": "Nm/rad",
    "coulomb_positive": "Nm",
    "coulomb_negative": "Nm",
    "viscous": "Nm s/rad",
    "static_ratio": "fs/fc",
    "stribeck_velocity": "rad/s",
    "bristle_damping": "Nm s/rad",
}
REQUIRED_FRICTION = ("sigma0", "coulomb_positive", "coulomb_negative", "viscous")
_STRICTLY_POSITIVE = {
    "inertia_11",
    "inertia_22",
    "gravity",
    "sigma0",
    "coulomb_positive",
    "coulomb_negative",
    "stribeck_velocity",
}
_NONNEGATIVE = {
    "viscous",
    "bristle_damping",
    "gravity_moment_1",
    "gravity_moment_2",
    "rotor_inertia_1",
    "rotor_inertia_2",
}
_ENTRY_KEYS = ("value", "unit", "se", "ci95", "source")
_TOP_KEYS = (
    "format",
    "software",
    "arm",
    "friction",
    "dob",
    "experiments",
    "validation",
    "source",
    "created",
)
#: The ``dob:`` section's settings (the +dob options a model file may carry) and ``tuning``.
DOB_KEYS = ("observer_bandwidth", "filter_bandwidth", "action_period", "velocity_lag")
JOINTS = ("joint1", "joint2")


class ModelFileError(ParameterError):
    """A model file that cannot be used; the message names the file and the key."""


@dataclass(frozen=True)
class Estimate:
    """One parameter: value, unit, standard error and 95 % interval (None when fixed)."""

    value: float
    unit: str
    se: float | None = None
    ci95: tuple[float, float] | None = None
    source: str = "identified"

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"value": float(self.value), "unit": self.unit}
        if self.se is not None:
            out["se"] = float(self.se)
            out["ci95"] = [float(self.ci95[0]), float(self.ci95[1])]
        if self.source != "identified" or self.se is None:
            out["source"] = self.source
        return out


@dataclass(frozen=True)
class IdentifiedModel:
    """An arm's identified model: rigid body + per-joint friction, with uncertainties.

    arm: ``{name: Estimate}`` over :data:`ARM_UNITS`; friction: ``(joint1, joint2)``,
    each ``{name: Estimate}`` over :data:`FRICTION_UNITS` (the four required ones always).
    ``experiments``, ``validation``, ``source``, ``software``: plain data for the record.
    """

    arm: dict[str, Estimate]
    friction: tuple[dict[str, Estimate], dict[str, Estimate]]
    experiments: dict = field(default_factory=dict)
    validation: dict = field(default_factory=dict)
    source: dict = field(default_factory=dict)
    software: dict = field(default_factory=dict)
    path: str | None = None
    dob: dict = field(
        default_factory=dict
    )  # the +dob settings (DOB_KEYS) and ``tuning``; {} = defaults

    # --- what the controllers, the envs and the plant take ---------------------------
    def arm_params(self) -> ArmParams:
        """The rigid body as :class:`ArmParams` (nominal link lengths, for drawing only)."""
        return ArmParams(**{k: float(e.value) for k, e in self.arm.items()})

    def _pair(self, name: str, default: float) -> tuple[float, float]:
        return tuple(float(f[name].value) if name in f else default for f in self.friction)  # type: ignore[return-value]

    def dahl_params(self) -> DahlParams:
        """The controllers' friction model: sigma0, fc+ (``coulomb``), fc- (``coulomb_negative``), fv."""
        fc_pos, fc_neg = self._pair("coulomb_positive", 0.0), self._pair("coulomb_negative", 0.0)
        return DahlParams(
            sigma0=self._pair("sigma0", 0.0), coulomb=fc_pos, viscous=self._pair("viscous", 0.0),
            coulomb_negative=None if fc_pos == fc_neg else fc_neg,
        )  # fmt: skip

    def plant_params(self) -> PlantParams:
        """The identified model as a plant (for the validation replay): Dahl, or LuGre with
        the Stribeck level and sigma1 where they were identified."""
        dahl = self.dahl_params()
        return PlantParams(
            arm=self.arm_params(), friction=DahlParams(dahl.sigma0, dahl.coulomb, dahl.viscous),
            coulomb_negative=dahl.coulomb_levels[1], static_ratio=self._pair("static_ratio", 1.0),
            stribeck_velocity=self._pair("stribeck_velocity", 0.01), bristle_damping=self._pair("bristle_damping", 0.0),
        )  # fmt: skip

    def controller_model(self) -> dict[str, Any]:
        """Plain values a controller is built from (``make_controller(name, model=...)`` takes it
        back; residual-policy metadata carries it)."""
        dahl = self.dahl_params()
        return {
            "arm": {k: float(e.value) for k, e in self.arm.items()},
            "friction": {"sigma0": list(dahl.sigma0), "coulomb": list(dahl.coulomb), "viscous": list(dahl.viscous),
                         "coulomb_negative": list(dahl.coulomb_levels[1])},
        }  # fmt: skip

    def estimates(self) -> dict[str, Estimate]:
        """Every parameter by a flat key (``arm.inertia_11``, ``friction.joint1.sigma0``)."""
        out = {f"arm.{k}": e for k, e in self.arm.items()}
        for joint, entries in zip(JOINTS, self.friction):
            out.update({f"friction.{joint}.{k}": e for k, e in entries.items()})
        return out

    # --- the file ---------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "software": dict(self.software),
            "source": dict(self.source),
            "arm": {k: e.to_dict() for k, e in self.arm.items()},
            "friction": {
                j: {k: e.to_dict() for k, e in f.items()} for j, f in zip(JOINTS, self.friction)
            },
            **({"dob": dict(self.dob)} if self.dob else {}),
            "experiments": dict(self.experiments),
            "validation": dict(self.validation),
        }

    def to_yaml(self) -> str:
        import yaml

        header = "# dahl-gym identified model (docs/identification.md); load with --model or make_controller(..., model=)\n"
        return header + yaml.safe_dump(
            _plain(self.to_dict()), sort_keys=False, default_flow_style=None, width=110
        )

    @classmethod
    def from_dict(cls, data: Any, where: str = "model") -> IdentifiedModel:
        def fail(key: str, message: str) -> None:
            raise ModelFileError(f"{where}: {key}: {message}")

        if not isinstance(data, Mapping):
            raise ModelFileError(
                f"{where}: a model file must be a mapping with keys {', '.join(_TOP_KEYS)}"
            )
        for key in data:
            if key not in _TOP_KEYS:
                fail(str(key), f"unknown key; valid top-level keys: {', '.join(_TOP_KEYS)}")
        if data.get("format", FORMAT) != FORMAT:
            fail("format", f"expected {FORMAT!r}, got {data.get('format')!r}")
        arm_data = data.get("arm")
        if not isinstance(arm_data, Mapping):
            fail("arm", "missing or not a mapping of the rigid-body parameters")
        arm = {}
        for key, entry in arm_data.items():
            if key not in ARM_UNITS:
                fail(f"arm.{key}", f"unknown key; valid keys: {', '.join(ARM_UNITS)}")
            arm[key] = _estimate(entry, ARM_UNITS[key], f"arm.{key}", fail)
        missing = [k for k in ARM_UNITS if k not in arm and k not in OPTIONAL_ARM]
        if missing:
            fail(f"arm.{missing[0]}", "missing")
        arm.setdefault("gravity", Estimate(9.81, "m/s^2", source="fixed"))
        fr_data = data.get("friction")
        if not isinstance(fr_data, Mapping):
            fail("friction", "missing or not a mapping with joint1, joint2")
        for key in fr_data:
            if key not in JOINTS:
                fail(f"friction.{key}", f"unknown key; valid keys: {', '.join(JOINTS)}")
        friction = []
        for joint in JOINTS:
            entries = fr_data.get(joint)
            if not isinstance(entries, Mapping):
                fail(f"friction.{joint}", "missing or not a mapping of parameters")
            out = {}
            for key, entry in entries.items():
                if key not in FRICTION_UNITS:
                    fail(
                        f"friction.{joint}.{key}",
                        f"unknown key; valid keys: {', '.join(FRICTION_UNITS)}",
                    )
                out[key] = _estimate(entry, FRICTION_UNITS[key], f"friction.{joint}.{key}", fail)
            for key in REQUIRED_FRICTION:
                if key not in out:
                    fail(f"friction.{joint}.{key}", "missing")
            if "static_ratio" in out and out["static_ratio"].value < 1.0:
                fail(
                    f"friction.{joint}.static_ratio",
                    f"must be >= 1 (fs/fc), got {out['static_ratio'].value:g}",
                )
            friction.append(out)
        for key in ("experiments", "validation", "source", "software"):
            if not isinstance(data.get(key, {}) or {}, Mapping):
                fail(key, "must be a mapping")
        dob = _dob_section(data.get("dob"), fail)
        model = cls(
            arm=arm, friction=(friction[0], friction[1]), experiments=dict(data.get("experiments") or {}),
            validation=dict(data.get("validation") or {}), source=dict(data.get("source") or {}),
            software=dict(data.get("software") or {}), path=None, dob=dob,
        )  # fmt: skip
        try:
            model.arm_params()
            model.dahl_params()
        except ValueError as exc:
            raise ModelFileError(f"{where}: {exc}") from None
        return model


def _dob_section(data: Any, fail) -> dict:
    """The checked ``dob:`` section: K_O, K_F > 0 (1/s), action_period a whole number >= 1,
    velocity_lag two time constants in [0, 1] s (the measured velocity's lag compensated)."""
    if data is None:
        return {}
    if not isinstance(data, Mapping):
        fail("dob", f"must be a mapping with keys {', '.join(DOB_KEYS)} (and tuning)")
    out: dict[str, Any] = {}
    for key, value in data.items():
        if key == "tuning":
            if not isinstance(value, Mapping):
                fail("dob.tuning", "must be a mapping")
            out["tuning"] = dict(value)
            continue
        if key not in DOB_KEYS:
            fail(f"dob.{key}", f"unknown key; valid keys: {', '.join(DOB_KEYS)}, tuning")
        if key == "velocity_lag":
            if not isinstance(value, (list, tuple)) or len(value) != 2:
                fail(
                    "dob.velocity_lag",
                    f"must be two time constants in s (one per joint), got {value!r}",
                )
            pair = [_number(v, "dob.velocity_lag", fail) for v in value]
            if not all(0 <= v <= 1 for v in pair):
                fail("dob.velocity_lag", f"must lie in [0, 1] s, got {value!r}")
            out[key] = pair
            continue
        number = _number(value, f"dob.{key}", fail)
        if key == "action_period":
            if number != int(number) or number < 1:
                fail("dob.action_period", f"must be a whole number of samples >= 1, got {value!r}")
            out[key] = int(number)
        else:
            if not number > 0:
                fail(f"dob.{key}", f"must be > 0 (a bandwidth in 1/s), got {value!r}")
            out[key] = number
    return out


def _estimate(entry: Any, unit: str, key: str, fail) -> Estimate:
    if not isinstance(entry, Mapping):
        fail(key, f"expected a mapping {{value, unit, se, ci95}}, got {entry!r}")
    for k in entry:
        if k not in _ENTRY_KEYS:
            fail(f"{key}.{k}", f"unknown key; valid keys: {', '.join(_ENTRY_KEYS)}")
    if "value" not in entry:
        fail(key, "missing value")
    if entry.get("unit") != unit:
        fail(f"{key}.unit", f"wrong unit {entry.get('unit')!r}: must be {unit!r}")
    value = _number(entry["value"], f"{key}.value", fail)
    name = key.rsplit(".", 1)[-1]
    if name in _STRICTLY_POSITIVE and not value > 0:
        what = (
            "a stiffness"
            if name == "sigma0"
            else "a level"
            if name.startswith("coulomb")
            else "a physical parameter"
        )
        fail(key, f"must be > 0 ({what}), got {value:g}")
    if name in _NONNEGATIVE and value < 0:
        fail(key, f"must be >= 0, got {value:g}")
    se = entry.get("se")
    ci = entry.get("ci95")
    if se is not None:
        se = _number(se, f"{key}.se", fail)
        if se < 0:
            fail(f"{key}.se", f"a standard error must be >= 0, got {se:g}")
    if ci is not None:
        if not isinstance(ci, (list, tuple)) or len(ci) != 2:
            fail(f"{key}.ci95", f"expected [low, high], got {ci!r}")
        ci = (_number(ci[0], f"{key}.ci95", fail), _number(ci[1], f"{key}.ci95", fail))
        if ci[0] > ci[1]:
            fail(f"{key}.ci95", f"low {ci[0]:g} is above high {ci[1]:g}")
    if (se is None) != (ci is None):
        fail(key, "se and ci95 go together (both, or neither for a fixed value)")
    source = entry.get("source", "identified" if se is not None else "fixed")
    if not isinstance(source, str):
        fail(f"{key}.source", f"expected a string, got {source!r}")
    return Estimate(value, unit, se, ci, source)


def _number(value: Any, key: str, fail) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        fail(key, f"expected a finite number, got {value!r}")
    return float(value)


def _plain(obj: Any) -> Any:
    """numpy scalars/arrays and tuples -> plain Python for YAML."""
    import numpy as np

    if isinstance(obj, Mapping):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def load_model(source: str | Path | IdentifiedModel | Mapping) -> IdentifiedModel:
    """An :class:`IdentifiedModel` from a model file path, a parsed mapping, or as is."""
    if isinstance(source, IdentifiedModel):
        return source
    if isinstance(source, Mapping):
        return IdentifiedModel.from_dict(source)
    path = Path(source)
    if path.is_dir():
        path = path / "model.yaml"
    if not path.is_file():
        raise ModelFileError(f"{path}: no such model file")
    from ..yamlio import YamlError, load_yaml

    try:
        data = load_yaml(path)
    except YamlError as exc:
        raise ModelFileError(f"{path}: {exc}") from None
    model = IdentifiedModel.from_dict(data, where=str(path))
    object.__setattr__(model, "path", str(path))
    return model


def controller_arguments(model: Any) -> dict[str, Any]:
    """``{"arm": ArmParams, "friction": DahlParams}`` for a controller from ``model``: a model
    file path, an :class:`IdentifiedModel`, or the plain dict of
    :meth:`IdentifiedModel.controller_model` (what a residual policy's metadata carries)."""
    if (
        isinstance(model, Mapping)
        and set(model) == {"arm", "friction"}
        and "joint1" not in model["friction"]
    ):
        fr = dict(model["friction"])
        neg = fr.pop("coulomb_negative", None)
        friction = DahlParams(
            **fr, coulomb_negative=None if neg is None or list(neg) == list(fr["coulomb"]) else neg
        )
        return {"arm": ArmParams(**model["arm"]), "friction": friction}
    m = load_model(model)
    return {"arm": m.arm_params(), "friction": m.dahl_params()}


def nominal_model(
    arm: ArmParams = ArmParams(), friction: DahlParams = DahlParams()
) -> IdentifiedModel:
    """A model file's content for a given (arm, friction), every value fixed (``source:
    nominal``): by default the paper's model, what the controllers use without ``--model``
    (``dahl-gym tune-classical --model nominal`` writes its choice into one)."""
    fc_neg = friction.coulomb_levels[1]
    joints = tuple(
        {"sigma0": Estimate(friction.sigma0[j], "Nm/rad", source="nominal"),
         "coulomb_positive": Estimate(friction.coulomb[j], "Nm", source="nominal"),
         "coulomb_negative": Estimate(fc_neg[j], "Nm", source="nominal"),
         "viscous": Estimate(friction.viscous[j], "Nm s/rad", source="nominal")}
        for j in range(2)
    )  # fmt: skip
    rigid = {
        k: Estimate(float(getattr(arm, k)), u, source="fixed" if k == "gravity" else "nominal")
        for k, u in ARM_UNITS.items()
    }
    return IdentifiedModel(
        arm=rigid, friction=(joints[0], joints[1]), source={"model": "nominal (the paper's)"}
    )


def dob_options(model: Any) -> dict[str, Any]:
    """The +dob settings of ``model`` (its ``dob:`` section, :data:`DOB_KEYS`; {} when it has
    none): a model file path or an :class:`IdentifiedModel`. The plain controller dict a
    policy's metadata carries has no such section ({})."""
    if (
        isinstance(model, Mapping)
        and set(model) == {"arm", "friction"}
        and "joint1" not in model["friction"]
    ):
        return {}
    return {k: v for k, v in load_model(model).dob.items() if k in DOB_KEYS}


def with_dob(
    model: str | Path | IdentifiedModel, settings: Mapping, tuning: Mapping | None = None
) -> IdentifiedModel:
    """``model`` with its ``dob:`` section replaced by ``settings`` (:data:`DOB_KEYS`) and
    ``tuning`` (free-form); checked as the loader checks a file."""
    import dataclasses

    m = load_model(model)
    section = {k: settings[k] for k in DOB_KEYS if k in settings}
    if tuning is not None:
        section["tuning"] = dict(tuning)

    def fail(key: str, message: str) -> None:
        raise ModelFileError(f"{m.path or 'model'}: {key}: {message}")

    return dataclasses.replace(m, dob=_dob_section(_plain(section), fail))


def model_of_controller(arm: ArmParams, friction: DahlParams) -> dict[str, Any] | None:
    """The plain model dict of a controller's (arm, friction), or None for the paper's model."""
    if arm == ArmParams() and friction == DahlParams():
        return None
    return {
        "arm": {k: float(getattr(arm, k)) for k in ARM_UNITS if k not in OPTIONAL_ARM[1:] or getattr(arm, k)},
        "friction": {"sigma0": list(friction.sigma0), "coulomb": list(friction.coulomb), "viscous": list(friction.viscous),
                     "coulomb_negative": list(friction.coulomb_levels[1])},
    }  # fmt: skip
