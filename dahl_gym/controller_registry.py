"""Controllers by name, for the residual env's ``baseline="pd-dahl"``: a registry that
``dahl_gym`` owns and the controller packages fill, so that ``dahl_gym`` imports none of them.

The dependency runs one way, ``dahl_gym`` <- ``baselines`` <- ``agents`` (docs/architecture.md):
``baselines`` registers its four controllers when it is imported
(:func:`register_controller`), and an installed dahl-gym declares it under the entry-point
group :data:`ENTRY_POINT_GROUP` (pyproject.toml), which :func:`make_registered` loads the first
time it meets a name it does not know (and, run from a source checkout, the same declaration
read from the checkout's pyproject.toml). So ``gym.make("DahlArmResidual-v0", baseline="pd-dahl")``
works after ``import dahl_gym`` alone, as Gymnasium's env plugins do, and a third package can
add a controller of its own the same way.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from importlib.metadata import EntryPoint, entry_points
from pathlib import Path

from .controller import AbstractController

#: The entry-point group whose entries (a module, or a callable taking no arguments) register
#: controllers when loaded.
ENTRY_POINT_GROUP = "dahl_gym.controllers"

_FACTORIES: dict[str, Callable[..., AbstractController]] = {}
_plugins_loaded = False


def register_controller(name: str, factory: Callable[..., AbstractController]) -> None:
    """Make ``factory(**kwargs)`` the controller called ``name`` (registering again replaces)."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"a controller name must be a non-empty string, got {name!r}")
    if not callable(factory):
        raise TypeError(f"the factory of controller {name!r} must be callable, got {factory!r}")
    _FACTORIES[name] = factory


def _entry_points() -> list[EntryPoint]:
    """The installed distributions' entry points of :data:`ENTRY_POINT_GROUP`, then those a
    source checkout declares in the pyproject.toml beside this package (run from the tree
    without installing it, or with an installed copy of older metadata)."""
    found = {entry.name: entry for entry in entry_points(group=ENTRY_POINT_GROUP)}
    for entry in _source_tree_entry_points(Path(__file__).resolve().parent.parent):
        found.setdefault(entry.name, entry)
    return list(found.values())


def _source_tree_entry_points(root: Path) -> list[EntryPoint]:
    """The entry points of :data:`ENTRY_POINT_GROUP` declared in ``root/pyproject.toml``."""
    try:
        import tomllib
    except ImportError:  # Python 3.10: no TOML reader in the standard library
        return []
    try:
        with open(root / "pyproject.toml", "rb") as file:
            declared = tomllib.load(file)["project"]["entry-points"][ENTRY_POINT_GROUP]
    except (OSError, KeyError, TypeError, tomllib.TOMLDecodeError):
        return []
    return [EntryPoint(name, value, ENTRY_POINT_GROUP) for name, value in declared.items()]


def _load_plugins() -> None:
    """Load every entry point of :data:`ENTRY_POINT_GROUP` once (a broken one is a warning)."""
    global _plugins_loaded
    if _plugins_loaded:
        return
    _plugins_loaded = True
    for entry in _entry_points():
        try:
            loaded = entry.load()
            if callable(loaded):
                loaded()
        except Exception as exc:  # a broken plugin must not hide the others
            warnings.warn(
                f"the {ENTRY_POINT_GROUP} entry point {entry.name!r} ({entry.value}) failed: {exc}",
                RuntimeWarning,
                stacklevel=3,
            )


def registered_controllers() -> tuple[str, ...]:
    """The names :func:`make_registered` knows, in registration order (plugins loaded)."""
    _load_plugins()
    return tuple(_FACTORIES)


def check_registered(name: str) -> None:
    """ValueError naming ``name`` and the registered names unless ``name`` is registered."""
    if name in _FACTORIES:
        return
    names = registered_controllers()
    if name in names:
        return
    if not names:
        raise ValueError(
            f"unknown baseline {name!r}: no controller is registered. The paper's four register "
            f"when the `baselines` package is imported, or through the {ENTRY_POINT_GROUP!r} "
            "entry point of an installed dahl-gym (pip install -e .)"
        )
    raise ValueError(f"unknown baseline {name!r}; valid names: {', '.join(names)}")


def make_registered(name: str, **kwargs) -> AbstractController:
    """A new controller ``name`` built by its registered factory with ``kwargs``."""
    check_registered(name)
    return _FACTORIES[name](**kwargs)
