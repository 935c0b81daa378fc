"""Command-line option helpers shared by ``dahl-gym serve`` (:mod:`dahl_gym.hardware`), the
CLI (:mod:`dahl_gym_cli`) and the benchmarks.

This module depends on argparse only.
"""

from __future__ import annotations

import argparse
from typing import Any


def add_number(
    parser: argparse.ArgumentParser,
    flag: str,
    default: int | float,
    help: str,
    note: str = "",
    **kwargs: Any,
) -> None:
    """Declare ``flag``: a number of ``default``'s type (int or float), its help ``help``
    followed by ``(default N<note>)`` printed from ``default``, so the value is written once
    (``note``: e.g. ``"; 0: off"``). ``kwargs`` go to ``add_argument`` (``metavar``,
    ``dest``, ...)."""
    if isinstance(default, bool) or not isinstance(default, (int, float)):
        raise TypeError(f"{flag}: add_number takes an int or float default, got {default!r}")
    shown = f"{default:g}" if isinstance(default, float) else str(default)
    parser.add_argument(
        flag, type=type(default), default=default, help=f"{help} (default {shown}{note})", **kwargs
    )


def add_string(
    parser: argparse.ArgumentParser,
    flag: str,
    default: str,
    help: str,
    note: str = "",
    **kwargs: Any,
) -> None:
    """Declare ``flag``: a string, its help ``help`` followed by ``(default <default><note>)``
    printed from ``default`` (as :func:`add_number`). ``kwargs`` go to ``add_argument``
    (``metavar``, ``choices``, ...)."""
    if not isinstance(default, str):
        raise TypeError(f"{flag}: add_string takes a str default, got {default!r}")
    parser.add_argument(flag, default=default, help=f"{help} (default {default}{note})", **kwargs)


def add_flag(parser: argparse.ArgumentParser, flag: str, help: str, **kwargs: Any) -> None:
    """Declare ``flag``: an on/off switch, off unless given (``action="store_true"``).
    ``kwargs`` go to ``add_argument`` (``dest``, ...)."""
    parser.add_argument(flag, action="store_true", help=help, **kwargs)
