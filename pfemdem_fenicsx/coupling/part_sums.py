"""The sums of the grain-fluid exchange when the mesh is spread over the ranks.

Each rank computes the exchange (``exchange.grain_exchange``) on the elements it owns, whose
nodes are its own particles and some of its halo's, for every grain (each rank holds all of
them). What the exchange sums then comes in pieces:

- a grain's sums over its pieces (its immersed area, the averages of u and grad p): each rank
  has the pieces in its own elements, and ``grains`` adds the ranks' (an allreduce);
- a node's sums over its elements (the lumped mass, the projections, the pressure gradient,
  the surface loads): the halo's rows go to the particles' owners and are added there, and
  the totals come back to every rank that holds the node (``nodes``; dolfinx's scatter
  reverse with add and forward, on the particles' halo);
- sums over the nodes (the force the fluid receives): over each rank's own particles
  (``total``).

``SummedOverlaps`` puts the first two in an ``Overlaps``, so that the exchange's own code
runs unchanged on a rank's part. One rank's exchange passes no sums and is untouched.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from mpi4py import MPI

import numpy as np

if TYPE_CHECKING:  # the halo's messages need PETSc: imported when a spread run sums
    from pfemdem_fenicsx.pfem.distributed import Halo


class PartSums:
    """The exchange's sums over the ranks (collective calls). The local nodes are this
    rank's own particles (the first ``len(ids)``), then its halo."""

    def __init__(self, comm: MPI.Comm, ids: np.ndarray, halo: Halo):
        self.comm, self.ids, self.halo, self.n_own = comm, ids, halo, len(ids)

    def grains(self, a: np.ndarray) -> np.ndarray:
        """Per-grain values summed over the ranks (every rank holds every grain's row)."""
        a = np.ascontiguousarray(a, dtype=float)
        out = np.empty_like(a)
        self.comm.Allreduce(a, out, op=MPI.SUM)
        return out

    def nodes(self, a: np.ndarray) -> np.ndarray:
        """Per-node values summed over the ranks' elements, at every local node (own and
        halo: the owner's total)."""
        from pfemdem_fenicsx.pfem.distributed import update_halo
        from pfemdem_fenicsx.pfem.migration import send_rows

        a = np.asarray(a, dtype=float)
        n, halo = self.n_own, self.halo
        own = a[:n].copy()
        got = send_rows(self.comm, halo.rank, {"row": halo.row, "v": a[n:]})
        np.add.at(own, got["row"], got["v"])
        return np.concatenate([own, update_halo(self.comm, halo, self.ids, own)])

    def total(self, a: np.ndarray) -> np.ndarray:
        """The sum over the nodes (axis 0) of per-node values, each node counted once: its
        owner's."""
        s = np.ascontiguousarray(np.asarray(a, dtype=float)[: self.n_own].sum(axis=0))
        out = np.empty_like(s)
        self.comm.Allreduce(s, out, op=MPI.SUM)
        return out

    def count(self, mask: np.ndarray) -> int:
        """How many nodes, over the ranks, ``mask`` holds (own nodes)."""
        return self.comm.allreduce(int(np.count_nonzero(mask[: self.n_own])))


class SummedOverlaps:
    """An ``Overlaps`` (or ``Projection``) of a rank's pieces whose grain sums
    (``grain_area``, ``restrict``) and node sums (``project``) are over all ranks' pieces
    (``PartSums``). ``areas_summed``: its grain areas are over all ranks already (a bump
    projection's, scaled to the grains' immersed areas)."""

    def __init__(self, ov, sums: PartSums, areas_summed: bool = False):
        self.ov, self.sums, self.areas_summed = ov, sums, areas_summed

    def __getattr__(self, name):
        return getattr(self.ov, name)

    def grain_area(self, n_grains: int | None = None) -> np.ndarray:
        area = self.ov.grain_area(n_grains)
        return area if self.areas_summed else self.sums.grains(area)

    def restrict(self, x, cells, nodal: np.ndarray, n_grains: int) -> np.ndarray:
        return self.sums.grains(self.ov.restrict(x, cells, nodal, n_grains))

    def project(self, x, cells, values: np.ndarray) -> np.ndarray:
        return self.sums.nodes(self.ov.project(x, cells, values))
