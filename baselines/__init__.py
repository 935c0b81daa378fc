"""The paper's four velocity controllers, usable alone, in the env and on hardware.

>>> from baselines import make_controller
>>> ctrl = make_controller("pd-dahl", k0=0.5)
>>> ctrl.reset(num_envs=1)
>>> torque = ctrl.step(w_d, wdot_d, q, qdot)   # each (1, 2); torque (1, 2) Nm
"""

from __future__ import annotations

from .base import MEASUREMENT_FIELDS, Controller
from .id_dahl import IDDahl
from .id_static import IDStatic
from .pd_dahl import PDDahl
from .pd_static import PDStatic

#: Registered controllers by name, in the paper's order.
CONTROLLERS: dict[str, type[Controller]] = {c.name: c for c in (IDStatic, IDDahl, PDStatic, PDDahl)}


def make_controller(name: str, **gains) -> Controller:
    """Build a controller by name (``id-static``, ``id-dahl``, ``pd-static``, ``pd-dahl``).

    Keyword arguments override the paper's gains (and the model: ``arm``, ``friction``).
    """
    try:
        cls = CONTROLLERS[name]
    except KeyError:
        raise ValueError(f"unknown controller {name!r}; valid names: {', '.join(CONTROLLERS)}") from None
    try:
        return cls(**gains)
    except TypeError as exc:
        raise TypeError(f"bad argument for controller {name!r}: {exc}") from None


__all__ = ["CONTROLLERS", "MEASUREMENT_FIELDS", "Controller", "IDDahl", "IDStatic", "PDDahl", "PDStatic", "make_controller"]
