"""The particle-cloud phase spread over the ranks (``pfem.spread = true``): each rank owns
the particles in its box of a recursive coordinate bisection, adapts them, triangulates them
with a halo of its neighbours', builds its part of the mesh, and advects them
(``pfem/distributed.py``; docs/parallel.md). The same interface as ``cloud.CloudPhase``;
one rank's run is that phase's, so ``run.loop`` takes this one on several ranks only.

What it does not spread yet, and refuses (``limits.spread_problems``): grains stepped on
rank 0 (grains need ``contacts.spread``, and then every rank projects them on its own
elements, ``run.part_exchange``), rough walls, probes, pressure sensors, wall loads and
``adapt_now``.
"""

from __future__ import annotations

from mpi4py import MPI

import numpy as np

from pfemdem_fenicsx.case import Case
from pfemdem_fenicsx.fluid.solver import FluidSolver
from pfemdem_fenicsx.pfem import alpha_shape, migration
from pfemdem_fenicsx.pfem.budget import AreaBudget, VolumeTarget
from pfemdem_fenicsx.pfem.cloud import initial_particles
from pfemdem_fenicsx.pfem.decomposition import bisect, imbalance
from pfemdem_fenicsx.pfem.distributed import (
    Halo,
    OwnParticleMap,
    PartTriangulation,
    adapt_part,
    new_ids,
    part_mesh,
    triangulate_distributed,
    update_halo,
)
from pfemdem_fenicsx.pfem.migration import send_particles
from pfemdem_fenicsx.pfem.part_memory import PartMemory
from pfemdem_fenicsx.pfem.particles import FluidParticles, advect
from pfemdem_fenicsx.pfem.remesh import offset_rate, protection, size_field, surface_offsets
from pfemdem_fenicsx.pfem.walls import WallSet, left_normals, project_crossings, wall_velocity
from pfemdem_fenicsx.run.build import remesh_settings_for
from pfemdem_fenicsx.run.cloud import FEMesh
from pfemdem_fenicsx.run.spread_report import SpreadReporting
from pfemdem_fenicsx.tags import Boundary
from pfemdem_fenicsx.timing import StageTimer


def _sum(comm: MPI.Comm, v: float) -> float:
    return comm.allreduce(float(v), op=MPI.SUM)


class SpreadCloudPhase(SpreadReporting):
    """The fluid particles and the remesher, spread over the ranks (collective calls)."""

    local = True  # every rank holds particle arrays: its own
    collective_state = True  # ``state`` gathers the ranks' parts on rank 0

    def __init__(self, case: Case, comm: MPI.Comm, walls: WallSet, timer: StageTimer,
                 fill: bool = True):  # fmt: skip
        pf = case.pfem
        self.comm, self.walls, self.timer = comm, walls, timer
        self.settings = remesh_settings_for(case)
        self.scheme = pf.advection
        self.rebalance = pf.rebalance
        self.gravity = np.asarray(case.physics.gravity, dtype=float)
        self.density = case.fluid.density
        self.metrics = case.metrics
        self.tol = self.settings.wall_tol * self.settings.h_max
        with timer("fill"):
            regions = [pf.region, *pf.more_regions]
            whole = (initial_particles(regions, walls, self.settings, pf.initial_velocity,
                                       pf.initial_velocity_gradient)
                     if fill and comm.rank == 0 else None)  # fmt: skip
            if whole is None:
                whole = FluidParticles(x=np.empty((0, 2)), u=np.empty((0, 2)), p=np.empty(0),
                                       h=np.empty(0), ids=np.empty(0, dtype=np.int64))  # fmt: skip
            self.dec = bisect(comm, whole.x)
            self.parts = send_particles(comm, self.dec.owners(whole.x), whole)
        self.part: PartTriangulation | None = None  # this step's, in local numbering
        self.halo: Halo | None = None
        self.halo_x: np.ndarray | None = None  # the halo's positions after the advection
        self.protected: np.ndarray | None = None  # the own particles' (``remesh.protection``)
        self.inserted = self.removed = 0
        self.inverted = 0
        self.rebalanced = 0
        self.steps = 0  # remeshes, and the traffic at the last columns
        self._traffic_at = (0, dict(migration.TRAFFIC))
        self.budget = AreaBudget()
        self.correction = pf.volume_correction
        self.correction_cap = pf.volume_correction_cap * pf.h_min
        self.volume_target = VolumeTarget()  # the same on every rank
        # fill_air = false: the elements this rank owned in the last steps (part_memory)
        self.memory = None if self.settings.fill_air else PartMemory(self.settings.air_memory)
        self.area0: float | None = None
        self.meshes = 0

    @property
    def count(self) -> int:
        """The number of particles over all ranks (collective)."""
        return self.comm.allreduce(self.parts.n)

    # -- the step ------------------------------------------------------------------------
    def remesh(self, t: float) -> None:
        """Adapt each rank's particles on the last elements, send them to their boxes'
        ranks (a new bisection when the particle counts are more than ``pfem.rebalance``
        apart), triangulate, alpha-shape and colour with halos, and set the size field
        from the free surface."""
        self.walls.move_to(t)
        comm, s = self.comm, self.settings
        self.steps += 1
        with self.timer("remesh"):
            if self.part is not None:
                self._adapt()
            self._migrate()
            parts = self.parts
            part, halo = triangulate_distributed(comm, self.dec, parts.x, parts.h, parts.ids,
                                                 self.walls, s, self.memory)  # fmt: skip
            xl = np.concatenate([parts.x, halo.x])
            area = _sum(comm, alpha_shape.signed_areas(xl, part.cells).sum())
            if self.budget.last_area is not None:
                self.budget.add(alpha=area - self.budget.last_area)
            self.budget.mesh_area = area
            fs = part.edges[part.colours == Boundary.FREE_SURFACE]
            surface = np.concatenate(comm.allgather(xl[np.unique(fs)]))
            parts.h = size_field(parts.x, surface, s)
            # the flags the next adaptation needs at its own particles (all of whose elements
            # and edges this rank has) and, through the halo, at its neighbours'
            n = parts.n
            near_fs = part.near_edges[part.near_colours == Boundary.FREE_SURFACE]
            on_surface = np.zeros(len(xl), dtype=bool)
            on_surface[near_fs.ravel()] = True
            on_surface[n:] = update_halo(comm, halo, parts.ids, on_surface[:n])
            protected = protection(part.near, part.near_edges, np.flatnonzero(on_surface),
                                   len(xl))  # fmt: skip
            self.protected = protected[:n]
            self.part, self.halo = part, halo

    def _adapt(self) -> None:
        comm, parts, halo, n = self.comm, self.parts, self.halo, self.parts.n
        own = np.column_stack([parts.h, parts.u, parts.p, parts.dudt, parts.dpdt,
                               self.protected])  # fmt: skip
        hv = update_halo(comm, halo, parts.ids, own)
        cat = lambda a, b: np.concatenate([a, b])  # noqa: E731
        fields = {"u": cat(parts.u, hv[:, 1:3]), "p": cat(parts.p, hv[:, 3]),
                  "h": cat(parts.h, hv[:, 0]), "dudt": cat(parts.dudt, hv[:, 4:6]),
                  "dpdt": cat(parts.dpdt, hv[:, 6])}  # fmt: skip
        xl = cat(parts.x, self.halo_x)
        ids = cat(parts.ids, halo.ids)
        protected = cat(self.protected, hv[:, 7] > 0.5)
        kept, x, f, pairs = adapt_part(xl, fields, fields["h"], ids, n, self.part.near,
                                       protected, self.settings, self.walls)  # fmt: skip
        self.inserted = comm.allreduce(len(pairs))
        self.removed = comm.allreduce(n - len(kept))
        new = FluidParticles.from_fields(x, f)
        new.ids = cat(parts.ids[kept], new_ids(comm, parts.ids, len(pairs)))
        self.parts = new

    def _migrate(self) -> None:
        comm = self.comm
        dest = self.dec.owners(self.parts.x)
        if comm.allreduce(int((dest != comm.rank).sum())):
            self.parts = send_particles(comm, dest, self.parts)
        if imbalance(comm, self.parts.n) > self.rebalance:
            self.dec = bisect(comm, self.parts.x)
            self.parts = send_particles(comm, self.dec.owners(self.parts.x), self.parts)
            self.rebalanced += 1

    def mesh(self, solver: FluidSolver, t: float) -> FEMesh:
        """This rank's part of the mesh (built on each rank from its own elements), the
        solver's spaces and forms on it, and u^n, p^n and the walls' velocity on its nodes."""
        parts, halo = self.parts, self.halo
        with self.timer("mesh"):
            msh, ft = part_mesh(self.comm, self.part, parts.x, halo)
        with self.timer("setup"):
            solver.set_mesh(msh, ft)
            vmap, qmap = (
                OwnParticleMap(solver.V, parts.ids, halo),
                OwnParticleMap(solver.Q, parts.ids, halo),
            )
            vmap.to_function(parts.u, solver.fields["u_n"])
            qmap.to_function(parts.p, solver.p)
            xl = np.concatenate([parts.x, halo.x])
            vmap.to_function_local(wall_velocity(xl, self.walls, self.tol), solver.fields["w"])
        self.meshes += 1
        return FEMesh(msh, ft, vmap, qmap, solver.fields, t, self.meshes)

    def advect(self, u_new: np.ndarray, p_new: np.ndarray, t_end: float, dt: float,
               immersed: float) -> None:  # fmt: skip
        """Each rank's particles (eq 22; free ones ballistically; the area the remeshing lost
        given back, ``pfem.volume_correction``, with ``immersed`` the grains' area in this
        step's mesh; those that went through a wall put back on it, Figure 9), with the walls
        where the step ends."""
        self.walls.move_to(t_end)
        comm, parts, part, halo, budget = self.comm, self.parts, self.part, self.halo, self.budget
        with self.timer("advection"):
            n = parts.n
            in_mesh = np.zeros(n + halo.n, dtype=bool)
            in_mesh[part.near.ravel()] = True
            free = np.flatnonzero(~in_mesh[:n])
            u_new[free] = parts.u[free] + dt * self.gravity
            p_new[free] = 0.0
            x_new = advect(parts.x, parts.u, u_new, dt, self.scheme)
            x_new[free] = advect(parts.x[free], parts.u[free], u_new[free], dt, "trapezoidal")
            area_before, budget.mesh_area = budget.mesh_area, None
            moved = np.concatenate([x_new, update_halo(comm, halo, parts.ids, x_new)])
            area_moved = _sum(comm, alpha_shape.signed_areas(moved, part.cells).sum())
            budget.add(advection=area_moved - area_before)
            if self.correction:
                target = self.volume_target.area(area_before, immersed)
                x_new = x_new + self._restore(moved, target - area_moved)
                moved = np.concatenate([x_new, update_halo(comm, halo, parts.ids, x_new)])
                area_corrected = _sum(comm, alpha_shape.signed_areas(moved, part.cells).sum())
                budget.add(correction=area_corrected - area_moved)
                area_moved = area_corrected
            x_new, hit, seg = project_crossings(self.walls, parts.x, x_new, dt)
            if len(hit):
                nrm = left_normals(self.walls.a[seg], self.walls.b[seg])
                rel = u_new[hit] - self.walls.velocity(seg, x_new[hit])
                u_new[hit] -= np.minimum(np.einsum("kd,kd->k", rel, nrm), 0.0)[:, None] * nrm
            self.halo_x = update_halo(comm, halo, parts.ids, x_new)
            xl_new = np.concatenate([x_new, self.halo_x])
            area_projected = _sum(comm, alpha_shape.signed_areas(xl_new, part.cells).sum())
            budget.add(walls=area_projected - area_moved)
            budget.last_area = area_projected
            xl_old = np.concatenate([parts.x, halo.x])
            self.inverted += comm.allreduce(alpha_shape.inverted_cells(xl_old, xl_new, part.cells))
            self.parts = FluidParticles(x=x_new, u=u_new, p=p_new, h=parts.h, ids=parts.ids,
                                        dudt=(u_new - parts.u) / dt,
                                        dpdt=(p_new - parts.p) / dt)  # fmt: skip

    def _restore(self, xl: np.ndarray, deficit: float) -> np.ndarray:
        """``remesh.restore_area`` over the ranks: the displacements of this rank's own
        particles (xl: its own and its halo's advected positions). Each rank has every
        boundary edge at its own nodes (``near_edges``) and owns each edge once (``edges``)."""
        comm, part, halo, n = self.comm, self.part, self.halo, self.parts.n
        out = np.zeros((n, xl.shape[1]))
        fs = comm.allreduce(int((part.colours == Boundary.FREE_SURFACE).sum()))
        if fs == 0 or deficit == 0.0:
            return out
        m = surface_offsets(xl, part.near_edges, part.near_colours)[:n]
        ml = np.concatenate([m, update_halo(comm, halo, self.parts.ids, m)])
        rate = _sum(comm, offset_rate(xl, part.edges, part.colours, ml))
        if rate <= 0.0:
            return out
        return float(np.clip(deficit / rate, -self.correction_cap, self.correction_cap)) * m

    # -- checkpoints -----------------------------------------------------------------------
    def state(self) -> list[dict] | None:
        """Rank 0: every rank's state, in rank order (collective); None elsewhere."""
        mine = {"parts": self.parts, "part": self.part, "halo": self.halo,
                "halo_x": self.halo_x, "protected": self.protected, "dec": self.dec,
                "inserted": self.inserted, "removed": self.removed,
                "inverted": self.inverted, "budget": self.budget, "area0": self.area0,
                "memory": self.memory, "volume_target": self.volume_target,
                "rebalanced": self.rebalanced, "steps": self.steps}  # fmt: skip
        steps0, t0 = self._traffic_at
        mine["traffic_since"] = (self.steps - steps0, migration.TRAFFIC["rows"] - t0["rows"],
                                 migration.TRAFFIC["bytes"] - t0["bytes"])  # fmt: skip
        return self.comm.gather(mine, root=0)

    def restore(self, state: list[dict]) -> None:
        from pfemdem_fenicsx.errors import SimulationError

        if not isinstance(state, list) or len(state) != self.comm.size:
            got = len(state) if isinstance(state, list) else "one (not spread)"
            raise SimulationError(f"--restart: the checkpoint holds {got} rank(s)' particles; "
                                  f"a spread run restarts on as many ranks, not "
                                  f"{self.comm.size}")  # fmt: skip
        mine = dict(state[self.comm.rank])
        steps, rows, sent = mine.pop("traffic_since")
        for k, v in mine.items():
            setattr(self, k, v)
        now = migration.TRAFFIC
        self._traffic_at = (self.steps - steps, {**now, "rows": now["rows"] - rows,
                                                 "bytes": now["bytes"] - sent})  # fmt: skip
