"""The paper's four velocity controllers, usable alone, in the env and on hardware.

>>> from baselines import make_controller
>>> ctrl = make_controller("pd-dahl", k0=0.5)
>>> ctrl.reset(num_envs=1)
>>> torque = ctrl.step(w_d, wdot_d, q, qdot)   # each (1, 2); torque (1, 2) Nm
"""

from __future__ import annotations

from .base import MEASUREMENT_FIELDS, Controller
from .dob import DOB_SUFFIX, DisturbanceCompensated
from .id_dahl import IDDahl
from .id_static import IDStatic
from .pd_dahl import PDDahl
from .pd_static import PDStatic
from .residual import ResidualBaseline

#: Registered controllers by name, in the paper's order.
CONTROLLERS: dict[str, type[Controller]] = {c.name: c for c in (IDStatic, IDDahl, PDStatic, PDDahl)}


def make_controller(name: str, **gains) -> Controller:
    """Build a controller by name (``id-static``, ``id-dahl``, ``pd-static``, ``pd-dahl``).

    Keyword arguments override the paper's gains (and the model: ``arm``, ``friction``).
    ``model``: an identified model instead of the paper's (a ``model.yaml`` path, a
    :class:`dahl_gym.identification.IdentifiedModel`, or the plain dict a controller's
    :meth:`~baselines.Controller.gains` carries): its rigid body and its Dahl numbers
    with fc± (docs/identification.md). A name with the suffix ``+dob`` (e.g. ``pd-dahl+dob``) is that baseline with
    disturbance-observer compensation (:class:`DisturbanceCompensated`, the residual
    policies' classical reference); ``dob_gain`` sets its gain (default 1).
    """
    model = gains.pop("model", None)
    if model is not None:
        from dahl_gym.identification.model_file import controller_arguments

        if "arm" in gains or "friction" in gains:
            raise ValueError("give either model= or arm=/friction=, not both")
        gains.update(controller_arguments(model))
    if isinstance(name, str) and name.endswith(DOB_SUFFIX) and name[: -len(DOB_SUFFIX)] in CONTROLLERS:
        dob_gain = gains.pop("dob_gain", 1.0)
        return DisturbanceCompensated(make_controller(name[: -len(DOB_SUFFIX)], **gains), gain=dob_gain)
    try:
        cls = CONTROLLERS[name]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown controller {name!r}; valid names: {', '.join(CONTROLLERS)} (each also with {DOB_SUFFIX!r})"
        ) from None
    try:
        return cls(**gains)
    except TypeError as exc:
        raise TypeError(f"bad argument for controller {name!r}: {exc}") from None


def is_controller_name(name: str) -> bool:
    """Whether :func:`make_controller` knows ``name`` (one of the four, optionally ``+dob``)."""
    return isinstance(name, str) and (name in CONTROLLERS or (name.endswith(DOB_SUFFIX) and name[: -len(DOB_SUFFIX)] in CONTROLLERS))


__all__ = [
    "CONTROLLERS", "MEASUREMENT_FIELDS", "Controller", "DisturbanceCompensated", "IDDahl", "IDStatic", "PDDahl", "PDStatic",
    "ResidualBaseline", "is_controller_name", "make_controller",
]  # fmt: skip
