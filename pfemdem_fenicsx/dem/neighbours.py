"""The contact candidates of a step and the Verlet list of disc pairs they come from."""

from __future__ import annotations

import secrets
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree


# -- contacts ----------------------------------------------------------------------------------
@dataclass
class Contacts:
    """Candidate contacts of one step: bodies (j = -1 for a wall), normal, gap, and for wall
    contacts the wall velocity."""

    i: np.ndarray
    j: np.ndarray
    n: np.ndarray
    gap: np.ndarray
    wall_velocity: np.ndarray
    mu: np.ndarray
    key: np.ndarray  # identifies the pair across steps: i, and j or the wall segment
    wall_segment: np.ndarray  # segment index for wall contacts, -1 otherwise
    p_n: np.ndarray = field(default=None)
    p_t: np.ndarray = field(default=None)
    colour: np.ndarray = field(default=None)  # Gauss-Seidel colour (-1: not coloured yet)
    dt: float = 0.0  # the step the impulses belong to
    pair: np.ndarray | None = None  # disc contacts: index in the Verlet list (walls: -1)
    listing: tuple | None = None  # (token, build) of the Verlet list the pair indices refer to

    def __post_init__(self):
        if self.p_n is None:
            self.p_n = np.zeros(len(self.i))
            self.p_t = np.zeros(len(self.i))
        if self.colour is None:
            self.colour = np.full(len(self.i), -1, dtype=np.int64)

    @property
    def count(self) -> int:
        return len(self.i)

    @property
    def active(self) -> int:
        """Contacts that carry an impulse."""
        return int(np.count_nonzero(self.p_n > 0))


class NeighbourList:
    """Disc pairs within 2 r_max + ``skin`` of one another when the list was built (a Verlet
    list), reused until some disc has moved more than (skin - margin) / 2 since: until then
    every pair with a gap below ``margin`` is on it (a pair off it was farther apart than
    2 r_max + skin, and each of its discs has moved less than half the difference)."""

    def __init__(self, skin: float):
        if not skin > 0:
            raise ValueError(f"the Verlet skin must be positive, got {skin}")
        self.skin = skin
        self.token = secrets.randbits(63)  # names this list across pickling (a restart)
        self.pairs = np.empty((0, 2), dtype=np.int64)
        self.y0 = None
        self.r0 = None
        self.builds = 0
        self.uses = 0

    def pairs_for(self, y: np.ndarray, r: np.ndarray, margin: float) -> np.ndarray:
        """The listed pairs, rebuilt first if the discs moved too far (or changed)."""
        if margin >= self.skin:
            raise ValueError(
                f"detection margin {margin:.3g} m exceeds the Verlet skin {self.skin:.3g} m"
            )
        stale = self.y0 is None or len(y) != len(self.y0) or not np.array_equal(r, self.r0)
        if not stale:
            d = y - self.y0
            stale = (
                float(np.einsum("nd,nd->n", d, d).max(initial=0.0))
                > (0.5 * (self.skin - margin)) ** 2
            )
        if stale:
            pairs = _pairs_within(y, 2 * float(r.max(initial=0.0)) + self.skin)
            # from the top down: the order the compiled Gauss-Seidel sweeps the contacts in
            top = np.maximum(y[pairs[:, 0], 1], y[pairs[:, 1], 1])
            self.pairs = np.ascontiguousarray(pairs[np.argsort(-top, kind="stable")])
            self.y0, self.r0 = y.copy(), r.copy()
            self.builds += 1
        self.uses += 1
        return self.pairs


def _pairs_within(y: np.ndarray, reach: float) -> np.ndarray:
    if len(y) < 2:
        return np.empty((0, 2), dtype=np.int64)
    return cKDTree(y).query_pairs(reach, output_type="ndarray")
