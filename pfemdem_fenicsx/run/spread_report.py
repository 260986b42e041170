"""What the outputs read from a spread particle cloud (``spread_cloud.SpreadCloudPhase``):
the metrics reduced over the ranks, the free surface for the wave gauges, and the traffic
between the ranks."""

from __future__ import annotations

from mpi4py import MPI

import numpy as np

from pfemdem_fenicsx.pfem import alpha_shape, migration
from pfemdem_fenicsx.pfem.budget import BUDGET_TERMS
from pfemdem_fenicsx.pfem.decomposition import imbalance
from pfemdem_fenicsx.pfem.surface import surface_elevation
from pfemdem_fenicsx.run.cloud import FEMesh, front_columns, mesh_columns
from pfemdem_fenicsx.tags import Boundary


class SpreadReporting:
    """The outputs' side of ``SpreadCloudPhase`` (collective calls)."""

    def _free_surface(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Rank 0: the free-surface edges of all ranks, as points and index pairs."""
        part, xl = self.part, np.concatenate([self.parts.x, self.halo.x])
        fs = part.edges[part.colours == Boundary.FREE_SURFACE]
        ends = self.comm.gather(xl[fs].reshape(-1, 2), root=0)
        if self.comm.rank != 0:
            return None
        pts = np.concatenate(ends)
        return pts, np.arange(len(pts)).reshape(-1, 2)

    def surface_heights(self, at: list[float]) -> np.ndarray:
        got = self._free_surface()
        h = surface_elevation(got[0], got[1], at) if got is not None else None
        return self.comm.bcast(h, root=0)

    def columns(self, fe: FEMesh) -> dict:
        """The columns of ``CloudPhase.columns``, reduced over the ranks (the regions and
        holes counted on rank 0 from the gathered elements)."""
        comm, parts, part = self.comm, self.parts, self.part
        xl = np.concatenate([parts.x, self.halo.x])
        in_mesh = np.zeros(len(xl), dtype=bool)
        in_mesh[part.near.ravel()] = True
        xs = parts.x[in_mesh[: parts.n]]
        up = -self.gravity / max(float(np.linalg.norm(self.gravity)), 1e-300)
        ids = np.concatenate([parts.ids, self.halo.ids])
        cells = comm.gather(ids[part.cells], root=0)
        topo = None
        if comm.rank == 0:
            all_cells = np.concatenate(cells)
            _, compact = np.unique(all_cells, return_inverse=True)
            compact = compact.reshape(-1, 3)
            m = int(compact.max()) + 1 if compact.size else 0
            topo = (alpha_shape.n_regions(compact, m), alpha_shape.n_holes(compact, m))
        n_regions, n_holes = comm.bcast(topo, root=0)
        big = -np.inf
        q = alpha_shape.quality(xl, part.cells)
        row_cloud = dict(
            front_x=comm.allreduce(float(xs[:, 0].max()) if len(xs) else big, op=MPI.MAX),
            top_height=comm.allreduce(float((xs @ up).max()) if len(xs) else big, op=MPI.MAX),
            n_regions=n_regions,
            n_holes=n_holes,
            min_quality=comm.allreduce(float(q.min()) if len(q) else np.inf, op=MPI.MIN),
            n_free=comm.allreduce(int((~in_mesh[: parts.n]).sum())),
            inserted=self.inserted,
            removed=self.removed,
            inverted=self.inverted,
            rebalanced=self.rebalanced,
            imbalance=imbalance(comm, parts.n),
            **self._traffic(),
        )
        row = {**mesh_columns(fe, self.density, self.gravity), **row_cloud,
               **front_columns(fe.t, row_cloud["front_x"], self.metrics, self.gravity)}  # fmt: skip
        self.area0 = fe.area if self.area0 is None else self.area0
        shares = {f"area_{k}": getattr(self.budget, k) / self.area0 for k in BUDGET_TERMS}
        return {**row, "area_change": fe.area / self.area0 - 1, **shares}

    def _traffic(self) -> dict:
        """Rows and kB that all ranks sent one another per step since the last call (the
        halo, the migration, the values to and from the mesh), collective."""
        steps0, t0 = self._traffic_at
        now = dict(migration.TRAFFIC)
        steps = max(self.steps - steps0, 1)
        rows = self.comm.allreduce(now["rows"] - t0["rows"]) / steps
        kb = self.comm.allreduce(now["bytes"] - t0["bytes"]) / steps / 1e3
        self._traffic_at = (self.steps, now)
        return {"sent_rows_per_step": rows, "sent_kb_per_step": kb}
