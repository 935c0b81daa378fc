"""Physical parameters of the paper's arm, as frozen dataclasses in SI units.

Defaults are the values of Section 4 of Moreno, Kelly & Campa (2003). Make variations
with :func:`dataclasses.replace`; nothing here is ever mutated.

The plant kernel reads parameters as packed float64 arrays (:meth:`ArmParams.as_array`,
:meth:`PlantParams.friction_array`). The column layout is fixed by the ``ARM_*`` and
``FRICTION_*`` indices below; compiled code indexes with those names only.

The lab-scenario sections (:class:`FrictionEffects`, :class:`RippleEffects`,
:class:`ModelMismatch`, and ``SensingParams`` / ``ActuationParams`` in
:mod:`dahl_gym.sensing` / :mod:`dahl_gym.actuation`) declare each field with
:func:`~dahl_gym.specs.spec_field`: its kind, unit, allowed range and meaning live in one
place (:mod:`dahl_gym.specs`) and drive validation, scenario files, randomization and the
docs (``docs/scenarios.md``). :class:`PlantParams` validates its LuGre terms with the
same Specs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import ClassVar

import numpy as np

from .specs import ParameterError, Section, Spec, field_specs, spec_field  # noqa: F401 (ParameterError re-exported)

Pair = tuple[float, float]

# Columns of the packed arm array, shape (ARM_SIZE,).
(
    ARM_INERTIA_11,
    ARM_INERTIA_22,
    ARM_COUPLING,
    ARM_GRAVITY_1,
    ARM_GRAVITY_2,
    ARM_G,
    ARM_ROTOR_1,
    ARM_ROTOR_2,
) = range(8)
ARM_SIZE = 8

# Columns of the packed per-joint friction array, shape (2, FRICTION_SIZE).
(
    FRICTION_SIGMA0,
    FRICTION_COULOMB_POS,
    FRICTION_COULOMB_NEG,
    FRICTION_VISCOUS,
    FRICTION_SIGMA1,
    FRICTION_STATIC_RATIO,
    FRICTION_STRIBECK_VELOCITY,
    FRICTION_POSITION_AMPLITUDE,
    FRICTION_POSITION_PERIODS,
    FRICTION_POSITION_PHASE,
    FRICTION_RIPPLE_AMPLITUDE,
    FRICTION_RIPPLE_PERIODS,
) = range(12)
FRICTION_SIZE = 12

#: What each packed column holds, in column order: the :class:`ArmParams` field of an arm
#: column, and the :class:`PlantParams` field of a friction column (``friction.*``: of its
#: :class:`DahlParams`). Packing and unpacking both read these (one layout).
ARM_FIELDS = (
    "inertia_11",
    "inertia_22",
    "coupling",
    "gravity_moment_1",
    "gravity_moment_2",
    "gravity",
    "rotor_inertia_1",
    "rotor_inertia_2",
)
FRICTION_FIELDS = (
    "friction.sigma0",
    "friction.coulomb",
    "coulomb_negative",
    "friction.viscous",
    "bristle_damping",
    "static_ratio",
    "stribeck_velocity",
    "position_amplitude",
    "position_periods",
    "position_phase",
    "ripple_amplitude",
    "ripple_periods",
)


def _pair(name: str, value, *, positive: bool = False, nonnegative: bool = False) -> Pair:
    """Validate a per-joint pair: two finite floats, optionally (non)negative."""
    try:
        pair = tuple(float(v) for v in value)
    except TypeError as exc:
        raise TypeError(
            f"{name} must be a pair of numbers (joint 1, joint 2), got {value!r}"
        ) from exc
    if len(pair) != 2:
        raise ValueError(f"{name} must have 2 entries (one per joint), got {len(pair)}")
    if not all(math.isfinite(v) for v in pair):
        raise ValueError(f"{name} must be finite, got {pair}")
    if positive and not all(v > 0 for v in pair):
        raise ValueError(f"{name} must be > 0, got {pair}")
    if nonnegative and not all(v >= 0 for v in pair):
        raise ValueError(f"{name} must be >= 0, got {pair}")
    return pair  # type: ignore[return-value]


@dataclass(frozen=True)
class ArmParams:
    """Rigid-body model of the 2-DOF direct-drive arm (paper, Section 4).

    ``M11 = inertia_11 + 2 coupling cos q2``, ``M12 = inertia_22 + coupling cos q2``,
    ``M22 = inertia_22``; ``C`` is built from ``coupling`` (Christoffel form, so
    ``Mdot - 2C`` is skew-symmetric); ``g1 = g (gravity_moment_1 sin q1 +
    gravity_moment_2 sin(q1 + q2))``, ``g2 = g gravity_moment_2 sin(q1 + q2)``.
    ``q = 0`` is the arm hanging straight down.

    A geared joint adds its motor's reflected rotor inertia ``gr^2 Ir`` (kg m^2) to the
    diagonal: ``M11 += rotor_inertia_1``, ``M22 += rotor_inertia_2`` (zero for the paper's
    direct-drive arm, which then computes exactly as without them). A rotor riding on link 1
    (the elbow motor of DFKI's double pendulum) also puts ``+-gr Ir`` on M12; in these
    base parameters that is part of ``inertia_22`` (M12's constant term) and
    ``rotor_inertia_2`` is then ``M22 - M12`` at cos q2 = 0 (docs/identification.md).
    """

    inertia_11: float = 0.3353  # kg m^2
    inertia_22: float = 0.01267  # kg m^2
    coupling: float = 0.01218  # kg m^2
    gravity_moment_1: float = 1.1731  # kg m (m1 lc1 + m2 l1)
    gravity_moment_2: float = 0.04685  # kg m (m2 lc2)
    gravity: float = 9.81  # m/s^2
    link_length_1: float = 0.26  # m, used for a tip payload and for drawing
    link_length_2: float = 0.26  # m
    rotor_inertia_1: float = 0.0  # kg m^2, reflected rotor inertia on M11 (gr^2 Ir)
    rotor_inertia_2: float = 0.0  # kg m^2, on M22

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"ArmParams.{f.name} must be a finite number, got {value!r}")
        if self.inertia_11 <= 0 or self.inertia_22 <= 0:
            raise ValueError("ArmParams inertias must be > 0")
        if self.rotor_inertia_1 < 0 or self.rotor_inertia_2 < 0:
            raise ValueError("ArmParams rotor inertias must be >= 0")
        # M is positive definite for every q2 iff det(M) > 0 at cos q2 = +-1.
        for c in (1.0, -1.0):
            m11 = self.inertia_11 + 2 * self.coupling * c + self.rotor_inertia_1
            m12 = self.inertia_22 + self.coupling * c
            if m11 * (self.inertia_22 + self.rotor_inertia_2) - m12 * m12 <= 0:
                raise ValueError("ArmParams give an inertia matrix that is not positive definite")

    def with_payload(self, mass: float) -> ArmParams:
        """Arm carrying a point mass ``mass`` (kg) at the tip of link 2.

        Changes M and g consistently: the point mass at distance l1 (joint 1) and
        l2 (joint 2) adds ``m(l1^2 + l2^2)``, ``m l2^2``, ``m l1 l2``, ``m l1``, ``m l2``
        to the five coefficients.
        """
        if not math.isfinite(mass) or mass < 0:
            raise ValueError(f"payload mass must be finite and >= 0 kg, got {mass}")
        l1, l2 = self.link_length_1, self.link_length_2
        return ArmParams(
            inertia_11=self.inertia_11 + mass * (l1 * l1 + l2 * l2),
            inertia_22=self.inertia_22 + mass * l2 * l2,
            coupling=self.coupling + mass * l1 * l2,
            gravity_moment_1=self.gravity_moment_1 + mass * l1,
            gravity_moment_2=self.gravity_moment_2 + mass * l2,
            gravity=self.gravity,
            link_length_1=l1,
            link_length_2=l2,
            rotor_inertia_1=self.rotor_inertia_1,
            rotor_inertia_2=self.rotor_inertia_2,
        )

    def as_array(self) -> np.ndarray:
        """Packed coefficients, shape (ARM_SIZE,), in the ``ARM_*`` column order."""
        return np.array([getattr(self, name) for name in ARM_FIELDS], dtype=np.float64)


@dataclass(frozen=True)
class DahlParams:
    """Dahl friction per joint, eqs. (2)-(3): ``zdot = qdot - sigma0/fc |qdot| z``,
    ``f = sigma0 z + fv qdot``.

    This is the friction *model* the controllers use, and the plant's friction in the
    ``paper`` scenario. Each joint has its own ``sigma0`` (the paper's
    ``diag{sigma0, ..., sigma0}`` is a slip).

    ``coulomb_negative`` (Nm, optional): an asymmetric model, fc+ = ``coulomb`` for
    ``qdot >= 0`` and fc- = ``coulomb_negative`` for ``qdot < 0`` (an identified arm,
    docs/identification.md). The static compensators then use ``fc± sign(qdot)`` and the
    Dahl observers ``Psi = sigma0 / fc±(qdot) |qdot|``, so the bristle saturates at
    ``+fc+/sigma0`` moving forward and ``-fc-/sigma0`` moving back (as the plant's
    asymmetric level). None = symmetric (the paper's model).
    """

    sigma0: Pair = (1757.0, 2764.0)  # Nm/rad, bristle stiffness
    coulomb: Pair = (1.29, 0.965)  # Nm, Coulomb level fc (fc+ when coulomb_negative is set)
    viscous: Pair = (0.2741, 0.1713)  # Nm s/rad, fv
    coulomb_negative: Pair | None = None  # Nm, fc- for qdot < 0; None = coulomb

    def __post_init__(self) -> None:
        object.__setattr__(self, "sigma0", _pair("sigma0", self.sigma0, positive=True))
        object.__setattr__(self, "coulomb", _pair("coulomb", self.coulomb, positive=True))
        object.__setattr__(self, "viscous", _pair("viscous", self.viscous, nonnegative=True))
        if self.coulomb_negative is not None:
            object.__setattr__(
                self,
                "coulomb_negative",
                _pair("coulomb_negative", self.coulomb_negative, positive=True),
            )

    @property
    def coulomb_levels(self) -> tuple[Pair, Pair]:
        """(fc+, fc-) per joint, Nm (equal for a symmetric model)."""
        return (
            self.coulomb,
            self.coulomb if self.coulomb_negative is None else self.coulomb_negative,
        )

    def as_array(self) -> np.ndarray:
        """(2, 4) float64: columns sigma0 (Nm/rad), fc+ (Nm), fv (Nm s/rad), fc- (Nm) per joint."""
        return np.array(
            [self.sigma0, self.coulomb, self.viscous, self.coulomb_levels[1]], dtype=np.float64
        ).T.copy()


SAMPLE_PERIOD = 1e-3  # s, the paper's control period h
EPISODE_DURATION = 10.0  # s, the paper's trip time T


# --- Scenario sections of the truth plant ---------------------------------------------
@dataclass(frozen=True)
class FrictionEffects(Section):
    """Truth-plant friction beyond the controllers' Dahl model (section ``friction``).

    Every field is inert at its default. The plant friction per joint is LuGre
    (``f = sigma0 z + sigma1 zdot + fv qdot``, ``zdot = qdot - sigma0 |qdot| / g(qdot, q) z``)
    with the level ``g = fc± (1 + A sin(k q + phi)) (1 + (fs/fc - 1) exp(-(qdot/vs)^2))``,
    ``fc± = fc (1 ± coulomb_asymmetry)`` for ``qdot >= 0`` / ``< 0``, and a warm-up drift
    ``fc(t) = fc (1 + drift_coulomb (1 - exp(-t / drift_time_constant)))`` (the same for fv
    with ``drift_viscous``), t the time since the episode began.
    """

    section: ClassVar[str] = "friction"

    static_ratio: tuple[float, float] = spec_field(
        (1.0, 1.0),
        "pair",
        "fs/fc",
        "Stribeck: static (breakaway) level over the Coulomb level; 1 = no Stribeck",
        within="[1, inf)",
    )
    stribeck_velocity: tuple[float, float] = spec_field(
        (0.01, 0.01), "pair", "rad/s", "Stribeck velocity vs of exp(-(qdot/vs)^2)", within="(0, 10]"
    )
    bristle_damping: tuple[float, float] = spec_field(
        (0.0, 0.0),
        "pair",
        "Nm s/rad",
        "LuGre bristle damping sigma1 (the sigma1 zdot term)",
        within="[0, 100]",
    )
    coulomb_asymmetry: tuple[float, float] = spec_field(
        (0.0, 0.0),
        "pair",
        "relative",
        "fc+ = fc (1 + a) for qdot >= 0, fc- = fc (1 - a) for qdot < 0",
        within="(-1, 1)",
    )
    position_amplitude: tuple[float, float] = spec_field(
        (0.0, 0.0), "pair", "relative", "Coulomb level times 1 + A sin(k q + phi)", within="[0, 1)"
    )
    position_periods: tuple[int, int] = spec_field(
        (1, 1),
        "int_pair",
        "1/rev",
        "k: periods of the position-dependent friction per revolution",
        within="[1, 1000]",
    )
    position_phase: tuple[float, float] = spec_field(
        (0.0, 0.0), "pair", "rad", "phi of the position-dependent friction"
    )
    drift_coulomb: tuple[float, float] = spec_field(
        (0.0, 0.0),
        "pair",
        "relative",
        "warm-up: final relative change of fc (negative = friction falls)",
        within="(-1, 10]",
    )
    drift_viscous: tuple[float, float] = spec_field(
        (0.0, 0.0), "pair", "relative", "warm-up: final relative change of fv", within="[-1, 10]"
    )
    drift_time_constant: float = spec_field(
        60.0, "float", "s", "time constant of the warm-up drift", within="(0, inf)"
    )

    @property
    def drifts(self) -> bool:
        return any(self.drift_coulomb) or any(self.drift_viscous)


@dataclass(frozen=True)
class RippleEffects(Section):
    """Direct-drive motor torque ripple / cogging (section ``ripple``): a torque
    ``amplitude sin(periods q)`` opposing the motor at each joint. Inert at amplitude 0."""

    section: ClassVar[str] = "ripple"

    amplitude: tuple[float, float] = spec_field(
        (0.0, 0.0), "pair", "Nm", "ripple / cogging amplitude", within="[0, 10]"
    )
    periods: tuple[int, int] = spec_field(
        (1, 1), "int_pair", "1/rev", "ripple periods per revolution", within="[1, 10000]"
    )


_MISMATCH = "(-1, 10]"  # a relative model error: the truth value stays positive


@dataclass(frozen=True)
class ModelMismatch(Section):
    """Truth plant versus the controllers' nominal (paper) model (section ``mismatch``).

    Each entry is a relative error: the truth value is ``nominal (1 + error)``; then a tip
    payload (kg) is added with :meth:`ArmParams.with_payload`. All zero = the paper model.
    """

    section: ClassVar[str] = "mismatch"

    inertia_11: float = spec_field(
        0.0,
        "float",
        "relative",
        "error of ArmParams.inertia_11 (M11 constant term)",
        within=_MISMATCH,
    )
    inertia_22: float = spec_field(
        0.0, "float", "relative", "error of ArmParams.inertia_22 (M22)", within=_MISMATCH
    )
    coupling: float = spec_field(
        0.0,
        "float",
        "relative",
        "error of ArmParams.coupling (cos q2 terms of M, C)",
        within=_MISMATCH,
    )
    gravity_moment_1: float = spec_field(
        0.0, "float", "relative", "error of ArmParams.gravity_moment_1", within=_MISMATCH
    )
    gravity_moment_2: float = spec_field(
        0.0, "float", "relative", "error of ArmParams.gravity_moment_2", within=_MISMATCH
    )
    sigma0: tuple[float, float] = spec_field(
        (0.0, 0.0), "pair", "relative", "error of the bristle stiffness sigma0", within=_MISMATCH
    )
    coulomb: tuple[float, float] = spec_field(
        (0.0, 0.0), "pair", "relative", "error of the Coulomb level fc", within=_MISMATCH
    )
    viscous: tuple[float, float] = spec_field(
        (0.0, 0.0), "pair", "relative", "error of the viscous coefficient fv", within="[-1, 10]"
    )
    payload: float = spec_field(
        0.0, "float", "kg", "point mass at the tip of link 2", within="[0, 10]"
    )

    def apply(
        self, arm: ArmParams = ArmParams(), friction: DahlParams = DahlParams()
    ) -> tuple[ArmParams, DahlParams]:
        """The truth (arm, Dahl friction) for the nominal ``arm`` and ``friction``."""
        truth_arm = ArmParams(
            inertia_11=arm.inertia_11 * (1.0 + self.inertia_11),
            inertia_22=arm.inertia_22 * (1.0 + self.inertia_22),
            coupling=arm.coupling * (1.0 + self.coupling),
            gravity_moment_1=arm.gravity_moment_1 * (1.0 + self.gravity_moment_1),
            gravity_moment_2=arm.gravity_moment_2 * (1.0 + self.gravity_moment_2),
            gravity=arm.gravity,
            link_length_1=arm.link_length_1,
            link_length_2=arm.link_length_2,
            rotor_inertia_1=arm.rotor_inertia_1,
            rotor_inertia_2=arm.rotor_inertia_2,
        ).with_payload(self.payload)
        scale = lambda pair, err: tuple(v * (1.0 + e) for v, e in zip(pair, err))  # noqa: E731
        truth_friction = DahlParams(
            sigma0=scale(friction.sigma0, self.sigma0),
            coulomb=scale(friction.coulomb, self.coulomb),
            viscous=scale(friction.viscous, self.viscous),
        )
        return truth_arm, truth_friction


#: PlantParams field -> (section class, field) of the scenario parameter it holds; that
#: field's Spec validates both (one set of checks and ranges for each LuGre term).
LUGRE_FIELDS: dict[str, tuple[type, str]] = {
    "static_ratio": (FrictionEffects, "static_ratio"),
    "stribeck_velocity": (FrictionEffects, "stribeck_velocity"),
    "bristle_damping": (FrictionEffects, "bristle_damping"),
    "position_amplitude": (FrictionEffects, "position_amplitude"),
    "position_periods": (FrictionEffects, "position_periods"),
    "position_phase": (FrictionEffects, "position_phase"),
    "ripple_amplitude": (RippleEffects, "amplitude"),
    "ripple_periods": (RippleEffects, "periods"),
}


_LUGRE_SPECS: dict[str, Spec] = {
    name: field_specs(cls)[key] for name, (cls, key) in LUGRE_FIELDS.items()
}


@dataclass(frozen=True)
class PlantParams:
    """Everything the simulated (truth) plant needs.

    With the defaults this is exactly the paper's model: Dahl friction, no extra
    effects. The extra friction and ripple fields generalise Dahl to LuGre with a
    Stribeck curve; each is inert at its default (see ``docs/physics.md``) and is checked
    with the :class:`~dahl_gym.specs.Spec` of the scenario field it comes from
    (:data:`LUGRE_FIELDS`), so the plant and the scenario files accept the same values:

    * ``coulomb_negative``: Coulomb level for ``qdot < 0`` (Nm); ``None`` = symmetric.
    * ``static_ratio``: static level over Coulomb level, fs/fc >= 1 (1 = no Stribeck).
    * ``stribeck_velocity``: vs (rad/s) of ``fc + (fs - fc) exp(-(qdot/vs)^2)``.
    * ``bristle_damping``: sigma1 (Nm s/rad), LuGre's ``sigma1 zdot`` term.
    * ``position_amplitude``/``position_periods``/``position_phase``: the Coulomb level
      is multiplied by ``1 + A sin(k q + phi)`` (relative amplitude, periods per
      revolution, rad).
    * ``ripple_amplitude``/``ripple_periods``: motor torque ripple / cogging
      ``A sin(k q)`` (Nm, periods per revolution) acting against the motor torque.
    """

    arm: ArmParams = ArmParams()
    friction: DahlParams = DahlParams()
    coulomb_negative: Pair | None = None  # Nm
    static_ratio: Pair = (1.0, 1.0)  # fs / fc
    stribeck_velocity: Pair = (0.01, 0.01)  # rad/s
    bristle_damping: Pair = (0.0, 0.0)  # Nm s/rad
    position_amplitude: Pair = (0.0, 0.0)  # relative
    position_periods: Pair = (1.0, 1.0)  # per revolution
    position_phase: Pair = (0.0, 0.0)  # rad
    ripple_amplitude: Pair = (0.0, 0.0)  # Nm
    ripple_periods: Pair = (1.0, 1.0)  # per revolution

    def __post_init__(self) -> None:
        if not isinstance(self.arm, ArmParams):
            raise TypeError(f"arm must be ArmParams, got {type(self.arm).__name__}")
        if not isinstance(self.friction, DahlParams):
            raise TypeError(f"friction must be DahlParams, got {type(self.friction).__name__}")
        if self.coulomb_negative is not None:
            object.__setattr__(
                self,
                "coulomb_negative",
                _pair("coulomb_negative", self.coulomb_negative, positive=True),
            )
        for name, spec in _LUGRE_SPECS.items():
            value = spec.check(f"PlantParams.{name}", getattr(self, name))
            # floats throughout: the periods are columns of the packed float64 array
            object.__setattr__(self, name, tuple(float(v) for v in value))

    def friction_array(self) -> np.ndarray:
        """Packed per-joint friction, shape (2, FRICTION_SIZE), ``FRICTION_*`` columns
        (:data:`FRICTION_FIELDS`); fc- is fc where ``coulomb_negative`` is None."""
        out = np.zeros((2, FRICTION_SIZE), dtype=np.float64)
        for column, name in enumerate(FRICTION_FIELDS):
            if name == "coulomb_negative" and self.coulomb_negative is None:
                name = "friction.coulomb"
            owner, _, attr = name.rpartition(".")
            out[:, column] = getattr(self.friction if owner else self, attr)
        return out

    @classmethod
    def from_packed(cls, arm: np.ndarray, fric: np.ndarray, lengths: tuple[float, float]):
        """The inverse of :meth:`ArmParams.as_array` / :meth:`friction_array` for one packed
        row, ``arm`` (ARM_SIZE,) and ``fric`` (2, FRICTION_SIZE), value for value (with
        ``coulomb_negative`` always set); ``lengths``: the links' (l1, l2) m, not packed."""
        arm_values = {name: float(arm[column]) for column, name in enumerate(ARM_FIELDS)}
        values = {
            name: tuple(float(v) for v in fric[:, c]) for c, name in enumerate(FRICTION_FIELDS)
        }
        dahl = {
            name.removeprefix("friction."): values.pop(name)
            for name in FRICTION_FIELDS
            if name.startswith("friction.")
        }
        return cls(
            arm=ArmParams(**arm_values, link_length_1=lengths[0], link_length_2=lengths[1]),
            friction=DahlParams(**dahl),
            **values,
        )
