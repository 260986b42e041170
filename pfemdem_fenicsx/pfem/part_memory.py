"""The memory of recent fluid (``pfem.fill_air = false``) spread over the ranks.

One rank's run keeps the elements of the last ``air_memory`` triangulations by particle id
(``remesh.FluidMemory``); an element of the alpha shape whose centroid lies in none of them,
on their particles' current positions, is air and dropped. Spread over the ranks:

- each rank remembers the elements it owned, with their vertices' positions then;
- before a triangulation, each remembered element goes to the rank whose box holds its
  centroid and to every rank whose box lies within ``memory_width`` of it
  (``gather_recent``);
- each rank tests the elements with a vertex of its own (every one it decides) against the
  elements it received, on the current positions of its particles and its halo (the halo is
  ``memory_width`` wide when the memory is on), and on the remembered positions of the
  particles that it does not hold (those the adaptation removed).

An element with a vertex of a rank's lies within alpha h_max of its box. A remembered
element that holds its centroid has every vertex within its own size of it, which after
``air_memory`` steps of advection is still below alpha h_max in all but torn elements: the
halo of 2 ``halo_width`` then holds its particles and the routing finds it, and the ranks'
tests are the serial test (``tests/test_distributed_remesh.py`` checks the union over
steps of a falling drop).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from mpi4py import MPI

import numpy as np

from pfemdem_fenicsx.pfem.decomposition import Decomposition
from pfemdem_fenicsx.pfem.migration import send_rows
from pfemdem_fenicsx.pfem.remesh import FluidMemory, RemeshSettings


def memory_width(s: RemeshSettings) -> float:
    """How far from a rank's box the remembered elements it may need lie: twice the
    alpha-shape halo (``distributed.halo_width``), 4 alpha h_max."""
    return 4.0 * s.alpha * s.h_max


@dataclass
class PartMemory:
    """The elements this rank owned in the last ``steps`` triangulations, by particle id,
    with their vertices' positions at the time (oldest first)."""

    steps: int
    cells: list[np.ndarray] = field(default_factory=list)  # each (M, d + 1) particle ids
    x: list[np.ndarray] = field(default_factory=list)  # each (M, d + 1, d)

    @property
    def empty(self) -> bool:
        """No triangulation remembered yet (the same on every rank)."""
        return not self.cells

    def remember(self, cell_ids: np.ndarray, cell_x: np.ndarray) -> None:
        """Learn a triangulation's elements (this rank's): their vertices' ids and positions."""
        if self.steps <= 0:
            return
        self.cells = [*self.cells, np.asarray(cell_ids, dtype=np.int64)][-self.steps :]
        self.x = [*self.x, np.asarray(cell_x, dtype=float)][-self.steps :]

    def records(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every remembered element: ids (K, d + 1), positions (K, d + 1, d) and age (K,),
        the index of its triangulation, 0 the oldest."""
        if self.empty:
            return np.empty((0, 3), dtype=np.int64), np.empty((0, 3, 2)), np.empty(0, int)
        age = np.concatenate([np.full(len(c), k, dtype=np.int64) for k, c in enumerate(self.cells)])
        return np.concatenate(self.cells), np.concatenate(self.x), age


def recent_region(
    cell_ids: np.ndarray,
    cell_x: np.ndarray,
    age: np.ndarray,
    steps: int,
    ids: np.ndarray,
    x: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The remembered elements (``PartMemory.records``, from any rank) as a mesh (points,
    cells) on the points x with particle ids ``ids`` (this rank's own and halo), as
    ``FluidMemory.region`` builds it: the points are x, then the newest remembered positions
    of the particles x does not hold."""
    memory = FluidMemory(steps)
    d = x.shape[1]
    for k in range(int(age.max(initial=-1)) + 1):
        at = age == k
        c, p = cell_ids[at], cell_x[at].reshape(-1, d)
        node_ids, first = np.unique(c.ravel(), return_index=True)
        memory.cells.append(c)
        memory.nodes.append((node_ids, p[first]))
    if not memory.cells:
        return x, np.empty((0, d + 1), dtype=np.int64)
    return memory.region(x, ids)


def gather_recent(
    comm: MPI.Comm, dec: Decomposition, memory: PartMemory, width: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The remembered elements of every rank whose centroid lies in this rank's box or
    within ``width`` of it (collective), as ``PartMemory.records``, in a fixed order."""
    ids, x, age = memory.records()
    k, d = x.shape[1], x.shape[2]
    rows = np.arange(len(ids))
    dest = dec.owners(x.mean(axis=1)) if len(ids) else np.empty(0, dtype=np.int32)
    near, ranks = dec.halo(x.mean(axis=1), width) if len(ids) else (rows, dest)
    take = np.concatenate([rows, near])
    got = send_rows(comm, np.concatenate([dest, ranks]),
                    {"ids": ids[take], "x": x[take].reshape(len(take), k * d),
                     "age": age[take]})  # fmt: skip
    g_ids = got["ids"]
    order = np.lexsort((*np.sort(g_ids, axis=1).T[::-1], got["age"]))
    return g_ids[order], got["x"][order].reshape(-1, k, d), got["age"][order]
