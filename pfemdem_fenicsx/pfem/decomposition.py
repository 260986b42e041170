"""A spatial decomposition of a particle cloud over the ranks: recursive coordinate bisection.

Each rank owns a box; the boxes tile all of space (the outer ones reach to infinity, so a
particle that moves out of the cloud's bounding box still has an owner). ``bisect`` cuts
collectively: every rank passes its own points and their costs, and every rank gets the same
boxes. The pure functions ``owners`` and ``halo`` then say, for any points, whose box holds
each one and which other boxes lie within a distance of it. Any dimension.
"""

from __future__ import annotations

from dataclasses import dataclass

from mpi4py import MPI

import numpy as np


@dataclass(frozen=True)
class Decomposition:
    """Box ``r`` = [lo[r], hi[r]) is rank ``r``'s (components may be infinite)."""

    lo: np.ndarray  # (P, d)
    hi: np.ndarray  # (P, d)

    @property
    def size(self) -> int:
        return len(self.lo)

    def owners(self, x: np.ndarray) -> np.ndarray:
        """The rank whose box holds each point of x (N, d)."""
        return owners(self, x)

    def halo(self, x: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray]:
        """(rows, ranks): every pair of a point of x and another rank's box within ``width``."""
        return halo(self, x, width)


def whole(d: int) -> Decomposition:
    """One box, all of space (a one-rank decomposition)."""
    return Decomposition(np.full((1, d), -np.inf), np.full((1, d), np.inf))


def owners(dec: Decomposition, x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    out = np.full(len(x), -1, dtype=np.int32)
    for r in range(dec.size):  # a loop over the ranks' boxes, not over points
        inside = (x >= dec.lo[r]).all(axis=1) & (x < dec.hi[r]).all(axis=1)
        out[inside] = r
    if (out < 0).any():
        raise ValueError("points outside every box (non-finite coordinates?)")
    return out


def box_distance(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Euclidean distance from each point of x (N, d) to the box [lo, hi] (0 inside)."""
    gap = np.maximum(np.maximum(lo - x, x - hi), 0.0)
    return np.sqrt((gap * gap).sum(axis=1))


def halo(dec: Decomposition, x: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(x, dtype=float)
    own = owners(dec, x)
    rows, ranks = [], []
    for r in range(dec.size):
        cand = np.flatnonzero(own != r)
        near = cand[box_distance(x[cand], dec.lo[r], dec.hi[r]) <= width]
        rows.append(near)
        ranks.append(np.full(len(near), r, dtype=np.int32))
    rows, ranks = np.concatenate(rows), np.concatenate(ranks)
    order = np.lexsort((ranks, rows))
    return rows[order], ranks[order]


def bisect(comm: MPI.Comm, x: np.ndarray, cost: np.ndarray | None = None,
           iterations: int = 60) -> Decomposition:  # fmt: skip
    """Recursive coordinate bisection of the points x (N, d; this rank's) into ``comm.size``
    boxes of equal total ``cost`` (default 1 per point), collective. A group of k ranks is cut
    across the longest side of its points' bounding box into groups of k // 2 and k - k // 2
    ranks, at the coordinate where the cost below is k // 2 / k of the group's: a bisection
    of that coordinate, ``iterations`` halvings, every group of a level at once."""
    x = np.asarray(x, dtype=float)
    d = x.shape[1]
    cost = np.ones(len(x)) if cost is None else np.asarray(cost, dtype=float)
    size = comm.size
    lo, hi = np.full((size, d), -np.inf), np.full((size, d), np.inf)
    # groups: (first rank, number of ranks); every point in one group
    groups = [(0, size)]
    member = np.zeros(len(x), dtype=np.int64)
    while any(k > 1 for _, k in groups):
        g = len(groups)
        # the groups' bounding boxes over all ranks
        bmin = np.full((g, d), np.inf)
        bmax = np.full((g, d), -np.inf)
        for j in range(d):
            np.minimum.at(bmin[:, j], member, x[:, j])
            np.maximum.at(bmax[:, j], member, x[:, j])
        bmin, bmax = _allreduce(comm, bmin, MPI.MIN), _allreduce(comm, bmax, MPI.MAX)
        total = _allreduce(comm, np.bincount(member, cost, minlength=g), MPI.SUM)
        ext = np.where(np.isfinite(bmax - bmin), bmax - bmin, 0.0)
        axis = np.argmax(ext, axis=1)
        frac = np.array([(k // 2) / k for _, k in groups])
        a = np.where(np.isfinite(bmin[np.arange(g), axis]), bmin[np.arange(g), axis], 0.0)
        b = np.where(np.isfinite(bmax[np.arange(g), axis]), bmax[np.arange(g), axis], 0.0)
        coord = x[np.arange(len(x)), axis[member]] if len(x) else np.empty(0)
        for _ in range(iterations):
            mid = 0.5 * (a + b)
            below = np.bincount(member, cost * (coord < mid[member]), minlength=g)
            below = _allreduce(comm, below, MPI.SUM)
            low = below < frac * total
            a, b = np.where(low, mid, a), np.where(low, b, mid)
        # inside the group's box (a group with no points has no bounding box to cut)
        first = np.array([f for f, _ in groups])
        cut = np.clip(0.5 * (a + b), lo[first, axis], hi[first, axis])
        new_groups, new_member = [], np.empty_like(member)
        for j, (first, k) in enumerate(groups):  # a loop over the groups of ranks
            if k == 1:
                new_member[member == j] = len(new_groups)
                new_groups.append((first, k))
                continue
            k1 = k // 2
            ranks1, ranks2 = slice(first, first + k1), slice(first + k1, first + k)
            hi[ranks1, axis[j]] = cut[j]
            lo[ranks2, axis[j]] = cut[j]
            mine = member == j
            upper = mine & (coord >= cut[j])
            new_member[mine & ~upper] = len(new_groups)
            new_member[upper] = len(new_groups) + 1
            new_groups += [(first, k1), (first + k1, k - k1)]
        groups, member = new_groups, new_member
    return Decomposition(lo, hi)


def _allreduce(comm: MPI.Comm, a: np.ndarray, op: MPI.Op) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=float)
    out = np.empty_like(a)
    comm.Allreduce(a, out, op=op)
    return out


def imbalance(comm: MPI.Comm, cost: float) -> float:
    """The largest rank's ``cost`` over the mean, minus one (0: balanced), collective."""
    costs = comm.allgather(float(cost))
    mean = sum(costs) / len(costs)
    return max(costs) / mean - 1.0 if mean > 0 else 0.0
