"""Boundary colours: the facet tags the remesher writes and the fluid solver reads."""

from __future__ import annotations

from enum import IntEnum


class Boundary(IntEnum):
    """Facet tag values. Walls and moving walls are free-slip (u.n = w.n)."""

    WALL = 1
    MOVING_WALL = 2
    FREE_SURFACE = 3
    NO_SLIP = 4
    OPEN = 5

    @classmethod
    def from_name(cls, name: str) -> Boundary:
        try:
            return cls[name.upper().replace("-", "_")]
        except KeyError:
            names = ", ".join(m.name.lower() for m in cls)
            raise ValueError(f"unknown boundary kind {name!r}; expected one of {names}") from None
