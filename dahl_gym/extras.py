"""The optional extras (pyproject.toml ``[project.optional-dependencies]``) and the one way a
missing one is reported: ``with needs("training needs torch", "rl"): import torch``."""

from __future__ import annotations

import contextlib

#: How to install each extra this message names.
INSTALL = {
    "rl": "pip install torch==2.13.0 && pip install -e '.[rl]'",
    "jax": "pip install -e '.[jax]'",
    "identify": "pip install -e '.[identify]'",
}


@contextlib.contextmanager
def needs(what: str, extra: str | None = None, *, hint: str = ""):
    """An ImportError inside becomes one that says ``what`` needs and how to install it:
    ``"{what} (the '{extra}' extra): {INSTALL[extra]}"``, or ``"{what}: {hint}"`` for a
    package that is not an extra (a core dependency missing from a broken install)."""
    try:
        yield
    except ImportError as exc:
        how = f" (the '{extra}' extra): {INSTALL[extra]}" if extra is not None else f": {hint}"
        raise ImportError(what + how) from exc
