"""The paper's four velocity controllers, usable alone, in the env and on hardware.

>>> from baselines import make_controller
>>> ctrl = make_controller("pd-dahl", k0=0.5)
>>> ctrl.reset(num_envs=1)
>>> torque = ctrl.step(w_d, wdot_d, q, qdot)   # each (1, 2); torque (1, 2) Nm
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import numpy as np

from dahl_gym.controller_registry import register_controller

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
    policies' classical reference), with the options :data:`DOB_OPTIONS`:
    ``observer_bandwidth`` K_O and ``filter_bandwidth`` K_F (1/s, default 140 and 166.5),
    ``action_period`` P (samples of 1 ms between updates of the correction, default 2;
    the defaults were chosen by the tuning rule, docs/classical.md; the earlier 50, 50, 10
    is :data:`dahl_gym.defaults.LEGACY_DOB`),
    ``dob_gain`` (default 1), ``residual_scale`` (the bound, fraction of the torque limit),
    ``velocity_lag`` ((2,) s: the measured velocity's lag compensated from the reference,
    :class:`dahl_gym.residual.ResidualControl`; default none).
    A model file's ``dob:`` section (``dahl-gym tune-classical``, ``dahl-gym tune``) supplies
    K_O, K_F, P and the lag where they are not given; the keywords win (docs/classical.md).
    ``feedforward`` (a ``+dob`` name only): a learned feed-forward on top of it, a
    ``feedforward.npz`` path that ``dahl-gym tune`` writes or its (54, 2) weights
    (:class:`baselines.feedforward.FeedForward`).
    """
    model = gains.pop("model", None)
    feedforward = gains.pop("feedforward", None)
    is_dob = (
        isinstance(name, str)
        and name.endswith(DOB_SUFFIX)
        and name[: -len(DOB_SUFFIX)] in CONTROLLERS
    )
    dob = {
        k: gains.pop(k) if k == "velocity_lag" else _scalar(k, gains.pop(k))
        for k in DOB_OPTIONS
        if k in gains
    }
    if feedforward is not None and not is_dob:
        raise TypeError(
            f"bad argument for controller {name!r}: feedforward applies to a {DOB_SUFFIX!r} controller only"
        )
    if dob and not is_dob:
        raise TypeError(
            f"bad argument for controller {name!r}: {', '.join(dob)} apply to a {DOB_SUFFIX!r} controller only"
        )
    if model is not None:
        from dahl_gym.identification.model_file import controller_arguments, dob_options

        if "arm" in gains or "friction" in gains:
            raise ValueError("give either model= or arm=/friction=, not both")
        gains.update(controller_arguments(model))
        if is_dob:
            dob = {**dob_options(model), **dob}
    if is_dob:
        if "action_period" in dob:
            period = dob["action_period"]
            if isinstance(period, bool) or int(period) != period or period < 1:
                raise ValueError(
                    f"action_period must be a whole number of samples >= 1, got {period!r}"
                )
            dob["action_period"] = int(period)
        for key in ("observer_bandwidth", "filter_bandwidth", "dob_gain", "residual_scale"):
            if key in dob:
                dob[key] = float(dob[key])
        gain = dob.pop("dob_gain", 1.0)
        try:
            base = make_controller(name[: -len(DOB_SUFFIX)], **gains)
            if feedforward is not None:
                from .feedforward import FeedForward, load_feedforward

                if isinstance(feedforward, (str, Path)):
                    feedforward = load_feedforward(feedforward)[0]
                return FeedForward(base, weights=feedforward, gain=gain, **dob)
            return DisturbanceCompensated(base, gain=gain, **dob)
        except TypeError as exc:
            raise TypeError(f"bad argument for controller {name!r}: {exc}") from None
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


#: The options of a ``+dob`` controller (besides the base's gains and model).
DOB_OPTIONS = (
    "observer_bandwidth",
    "filter_bandwidth",
    "action_period",
    "dob_gain",
    "residual_scale",
    "velocity_lag",
)


def _scalar(name: str, value):
    """A +dob option given as a number, or as the one-element list :meth:`Controller.gains` writes."""
    if isinstance(value, (list, tuple)) and len(value) == 1:
        value = value[0]
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    return value


def is_controller_name(name: str) -> bool:
    """Whether :func:`make_controller` knows ``name`` (one of the four, optionally ``+dob``)."""
    return isinstance(name, str) and (
        name in CONTROLLERS
        or (name.endswith(DOB_SUFFIX) and name[: -len(DOB_SUFFIX)] in CONTROLLERS)
    )


def register_controllers() -> None:
    """Register the four controllers by name in :mod:`dahl_gym.controller_registry` (the
    residual env's ``baseline=``); done on import, and by the ``dahl_gym.controllers`` entry
    point (pyproject.toml) for a user who imports only ``dahl_gym``."""
    for name in CONTROLLERS:
        register_controller(name, partial(make_controller, name))


register_controllers()

__all__ = [
    "CONTROLLERS", "DOB_OPTIONS", "MEASUREMENT_FIELDS", "Controller", "DisturbanceCompensated", "IDDahl", "IDStatic", "PDDahl", "PDStatic",
    "ResidualBaseline", "is_controller_name", "make_controller", "register_controllers",
]  # fmt: skip
