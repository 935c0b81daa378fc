"""Small helpers for the text the tools print."""

from __future__ import annotations


def plural(count: int, noun: str, nouns: str | None = None) -> str:
    """``"1 seed"``, ``"3 seeds"``, ``"0 seeds"``: the count with the noun in its number
    (``nouns`` for an irregular plural; default ``noun + "s"``)."""
    return f"{count} {noun if count == 1 else (nouns or noun + 's')}"
