"""Typed parameters: a dataclass field with its default, check, unit and meaning (``spec``),
and the checks the case sections and the closure share."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import MISSING, field, fields
from typing import Any

Check = Callable[[Any], str | None]


def positive(x) -> str | None:
    return None if x > 0 else f"must be positive, got {x}"


def nonnegative(x) -> str | None:
    return None if x >= 0 else f"must be non-negative, got {x}"


def one_of(*choices: str) -> Check:
    def check(x):
        return None if x in choices else f"must be one of {', '.join(choices)}; got {x!r}"

    return check


def in_range(lo: float, hi: float) -> Check:
    def check(x):
        return None if lo <= x <= hi else f"must be in [{lo}, {hi}], got {x}"

    return check


def spec(default=MISSING, check: Check | None = None, doc: str = "", unit: str = ""):
    """A case field: default (MISSING = required), a value check, a description and unit."""
    md = {"check": check, "doc": doc, "unit": unit}
    if isinstance(default, list | dict):
        return field(default_factory=lambda d=default: type(d)(d), metadata=md)
    return field(default=default, metadata=md)


def field_problems(obj) -> list[str]:
    """The problems of a ``spec`` dataclass instance's values, by their fields' checks."""
    out = []
    for f in fields(obj):
        check = f.metadata.get("check")
        if check is not None and (msg := check(getattr(obj, f.name))) is not None:
            out.append(f"{f.name}: {msg}")
    return out
