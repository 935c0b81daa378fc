"""The project's one YAML reader: scenario files, hyperparameter files, sweep files, ``--hp`` values.

PyYAML implements YAML 1.1, whose float rule needs a dot, so ``1e-3`` would be read as
the *string* ``"1e-3"``. :func:`load_yaml` reads it as the float YAML 1.2 (and every
reader of these files) means; everything else is PyYAML's ``SafeLoader``.
"""

from __future__ import annotations

import functools
import os
import re
from pathlib import Path
from typing import Any

# The YAML 1.2 core schema's float, which also takes an exponent without a dot.
_FLOAT = re.compile(
    r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
    |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
    |[-+]?\.(?:inf|Inf|INF)
    |\.(?:nan|NaN|NAN))$""",
    re.X,
)


class YamlError(ValueError):
    """Text that is not valid YAML, or a file that cannot be read; the message names the file."""


@functools.cache
def yaml_loader() -> type:
    """The loader class: PyYAML's ``SafeLoader`` that also reads ``1e-3`` as a float."""
    import yaml

    class Loader(yaml.SafeLoader):
        """SafeLoader that also reads ``1e-3`` as a float (YAML 1.1 would read a string)."""

    Loader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT, list("-+0123456789."))
    return Loader


def load_yaml(source: str | os.PathLike[str]) -> Any:
    """The data of a YAML file (a ``Path`` or other path-like) or of YAML text (a ``str``).

    Returns what the document holds (``None`` for an empty one). Raises
    :class:`YamlError` (a ``ValueError``) naming the file for a missing or unreadable
    file and for invalid YAML.
    """
    import yaml

    if isinstance(source, str):
        text, where = source, "YAML text"
    elif isinstance(source, os.PathLike):
        path = Path(source)
        where = str(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise YamlError(f"{path}: {exc.strerror or exc}") from None
    else:
        raise TypeError(
            f"load_yaml takes YAML text (str) or a path (pathlib.Path), got {type(source).__name__}"
        )
    try:
        return yaml.load(text, Loader=yaml_loader())  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        raise YamlError(f"{where}: {exc}") from None
