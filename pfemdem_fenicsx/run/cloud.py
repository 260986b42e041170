"""The particle-cloud phase of a PFEM run: the fluid particles, the remesher and the
finite-element mesh it builds each step (the paper's Figure 4, points 1-5 and 9).

The particles, the triangulation, the area budget and the remesher's memory live on rank 0
(``None`` elsewhere); the mesh is split over the ranks and built on each directly.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

from mpi4py import MPI

import dolfinx
import numpy as np

from pfemdem_fenicsx.case import Case
from pfemdem_fenicsx.fluid import metrics
from pfemdem_fenicsx.fluid.solver import FluidSolver
from pfemdem_fenicsx.pfem import alpha_shape
from pfemdem_fenicsx.pfem.budget import BUDGET_TERMS, AreaBudget, VolumeTarget
from pfemdem_fenicsx.pfem.cloud import (
    adapt_particles,
    advect_particles,
    initial_particles,
    mesh_arrays,
    remesh_particles,
)
from pfemdem_fenicsx.pfem.friction import wall_friction
from pfemdem_fenicsx.pfem.mesh import ParticleMap, create_mesh_with_facet_tags
from pfemdem_fenicsx.pfem.remesh import FluidMemory
from pfemdem_fenicsx.pfem.surface import surface_elevation
from pfemdem_fenicsx.pfem.walls import WallSet, wall_velocity
from pfemdem_fenicsx.run.build import remesh_settings_for
from pfemdem_fenicsx.run.progress import on_root
from pfemdem_fenicsx.tags import Boundary
from pfemdem_fenicsx.timing import StageTimer


@dataclass
class FEMesh:
    """This step's finite-element mesh, its facet tags, the particle-to-dof maps and the
    solver's named fields on it (``u_n``: the velocity at the start of the step)."""

    msh: dolfinx.mesh.Mesh
    ft: dolfinx.mesh.MeshTags
    vmap: ParticleMap
    qmap: ParticleMap
    fields: dict[str, dolfinx.fem.Function]
    t: float  # the time the mesh is at (the step's start)
    number: int = field(default=0)  # which mesh of the run (a phase's caches key on it)

    @cached_property
    def area(self) -> float:
        """The mesh's area (collective, computed once)."""
        return metrics.fluid_area(self.msh)


def mesh_columns(fe: FEMesh, density: float, gravity: np.ndarray) -> dict:
    """metrics.csv's columns of a step's mesh and the velocity at its start (collective)."""
    n_nodes, n_cells = metrics.sizes(fe.msh)
    u_n = fe.fields["u_n"]
    ke = metrics.kinetic_energy(u_n, density)
    pe = metrics.potential_energy(fe.msh, density, gravity)
    return {"n_nodes": n_nodes, "n_cells": n_cells, "fluid_area": fe.area,
            "kinetic_energy": ke, "potential_energy": pe, "mechanical_energy": ke + pe,
            "max_speed": metrics.max_abs(u_n)}  # fmt: skip


def front_columns(t: float, front_x: float, metric, gravity: np.ndarray) -> dict:
    """The front in the case's units (``metrics.front_length`` > 0): T = t sqrt(2 g / a) and
    Z = (x_front - x_0) / a; none without a front length."""
    if metric.front_length <= 0:
        return {}
    a, gmag = metric.front_length, float(np.linalg.norm(gravity))
    return {"T": t * np.sqrt(2 * gmag / a), "Z": (front_x - metric.front_origin) / a}


class CloudPhase:
    """The fluid particles and the remesher. Per step: ``remesh`` (adapt, triangulate,
    alpha-shape, colour), ``mesh`` (the dolfinx mesh, the solver on it, u^n, p^n and the
    walls' velocity on its nodes), ``advect`` (eq 22, the wall projection and the volume
    correction). Collective unless said otherwise."""

    local = False  # the particle arrays live on rank 0 only
    collective_state = False  # ``state`` is rank 0's

    def __init__(self, case: Case, comm: MPI.Comm, walls: WallSet, timer: StageTimer,
                 fill: bool = True):  # fmt: skip
        """``fill=False``: no particles yet (a restart puts them back)."""
        pf = case.pfem
        self.comm, self.walls, self.timer = comm, walls, timer
        self.settings = remesh_settings_for(case)
        self.adapt_now, self.cfl = pf.adapt_now, pf.cfl
        self.correction = pf.volume_correction
        self.correction_cap = pf.volume_correction_cap * pf.h_min
        self.scheme = pf.advection
        self.gravity = np.asarray(case.physics.gravity, dtype=float)
        self.density = case.fluid.density
        self.metrics = case.metrics
        # the one-off initial fill under a stage of its own, so that the per-step stages do
        # not carry it
        with timer("fill"):
            regions = [pf.region, *pf.more_regions]
            self.parts = (on_root(comm, initial_particles, regions, walls, self.settings,
                                  pf.initial_velocity, pf.initial_velocity_gradient)
                          if fill else None)  # fmt: skip
        self.tri = None  # this step's triangulation, in particle numbering (rank 0)
        self.inserted = self.removed = 0  # by the adaptation of this step's cloud
        self.inverted = 0  # cells the advection turned inside out, summed over the run
        self.budget = AreaBudget()
        self.volume_target = VolumeTarget()
        self.memory = None if self.settings.fill_air else FluidMemory(self.settings.air_memory)
        self.area0: float | None = None  # the mesh area of the first output
        self.meshes = 0

    @property
    def count(self) -> int:
        """Rank 0: the number of particles (0 elsewhere)."""
        return self.parts.n if self.parts is not None else 0

    def remesh(self, t: float) -> None:
        """Figure 4 points 1-4 with the walls where they are at ``t``: adapt the cloud on the
        last step's elements (section 4.4; with ``pfem.adapt_now`` after the triangulation
        instead), triangulate, alpha-shape and colour it."""
        self.walls.move_to(t)

        def on_rank0():
            if self.tri is not None and not self.adapt_now:
                self.parts, self.inserted, self.removed = adapt_particles(
                    self.parts, self.tri, self.settings, self.walls
                )
            self.parts, self.tri, *counts = remesh_particles(
                self.parts, self.walls, self.settings, self.budget, self.adapt_now, self.memory
            )
            if self.adapt_now:
                self.inserted, self.removed = counts

        with self.timer("remesh"):
            on_root(self.comm, on_rank0)

    def mesh(self, solver: FluidSolver, t: float) -> FEMesh:
        """Figure 4 point 5: the dolfinx mesh of this step's triangulation (split over the
        ranks), the solver's spaces and forms on it, the particle maps, and u^n, p^n and the
        walls' velocity on its nodes."""
        with self.timer("remesh"):
            arrays = on_root(self.comm, mesh_arrays, self.parts, self.tri)
            pts, cells, edges, colours, used = arrays if arrays is not None else (None,) * 5
        with self.timer("mesh"):
            msh, ft = create_mesh_with_facet_tags(self.comm, pts, cells, edges, colours)
        with self.timer("setup"):
            parts = self.parts
            solver.set_mesh(msh, ft)
            vmap, qmap = ParticleMap(solver.V, used), ParticleMap(solver.Q, used)
            vmap.to_function(parts.u if parts is not None else None, solver.fields["u_n"])
            qmap.to_function(parts.p if parts is not None else None, solver.p)
            tol = self.settings.wall_tol * self.settings.h_max
            w = on_root(self.comm, lambda: wall_velocity(parts.x, self.walls, tol))
            vmap.to_function(w, solver.fields["w"])
            if "k_wall" in solver.fields:  # Manning's friction on rough walls, lagged to u^n
                qmap.to_function(on_root(self.comm, self._friction, solver, tol),
                                 solver.fields["k_wall"])  # fmt: skip
        self.meshes += 1
        return FEMesh(msh, ft, vmap, qmap, solver.fields, t, self.meshes)

    def _friction(self, solver: FluidSolver, tol: float) -> np.ndarray:
        """Rank 0: the rough walls' friction coefficient at the particles (``pfem.friction``),
        from the velocity at the start of the step and the depth over each wall node."""
        pr, parts, tri = solver.properties, self.parts, self.tri
        g = float(np.linalg.norm(pr.gravity))
        return wall_friction(parts.x, parts.u, tri.used, tri.edges, self.walls, tol, pr.density,
                             g, self.settings.h_min)  # fmt: skip

    def advect(self, u_new: np.ndarray, p_new: np.ndarray, t_end: float, dt: float,
               immersed: float) -> None:  # fmt: skip
        """With the walls where the step ends (``t_end``): advect the particles (eq 22), free
        ones ballistically, give back the area the remeshing lost (``pfem.volume_correction``;
        ``immersed``: the grains' area in this step's mesh) and put back on the walls those
        that went through one (Figure 9)."""
        self.walls.move_to(t_end)

        def on_rank0():
            target = None
            if self.correction:
                target = self.volume_target.area(self.budget.mesh_area, immersed)
            return advect_particles(self.parts, self.tri, u_new, p_new, dt, self.gravity,
                                    self.walls, self.scheme, self.budget, target,
                                    self.correction_cap)  # fmt: skip

        with self.timer("advection"):
            before = self.parts
            self.parts = on_root(self.comm, on_rank0)
            if self.comm.rank == 0:
                self.inverted += alpha_shape.inverted_cells(before.x, self.parts.x, self.tri.cells)

    def surface_heights(self, at: list[float]) -> np.ndarray:
        """The free surface's height above each abscissa of ``at`` (wave gauges)."""

        def heights():
            free = self.tri.edges[self.tri.colours == Boundary.FREE_SURFACE]
            return surface_elevation(self.parts.x, free, at)

        return self.comm.bcast(on_root(self.comm, heights), root=0)

    def columns(self, fe: FEMesh) -> dict:
        """The columns of metrics.csv for this step's mesh and the velocities at its start:
        sizes, area, energies, the cloud's front, height, regions, quality and counts, the
        front in the case's units, and the area's change and budget since the first output."""
        comm, metric = self.comm, self.metrics

        def of_cloud():
            parts, tri = self.parts, self.tri
            xs = parts.x[tri.used]
            up = -self.gravity / max(float(np.linalg.norm(self.gravity)), 1e-300)
            return dict(
                front_x=float(xs[:, 0].max()),
                top_height=float((xs @ up).max()),  # the fluid's highest point against gravity
                n_regions=alpha_shape.n_regions(tri.cells, parts.n),
                n_holes=alpha_shape.n_holes(tri.cells, parts.n),
                min_quality=float(alpha_shape.quality(parts.x, tri.cells).min()),
                n_free=len(tri.free),
                inserted=self.inserted,
                removed=self.removed,
                inverted=self.inverted,
            )

        local = comm.bcast(on_root(comm, of_cloud), root=0)
        row = {**mesh_columns(fe, self.density, self.gravity), **local,
               **front_columns(fe.t, local["front_x"], metric, self.gravity)}  # fmt: skip
        self.area0 = fe.area if self.area0 is None else self.area0
        shares = on_root(comm, lambda: {f"area_{k}": getattr(self.budget, k) / self.area0
                                        for k in BUDGET_TERMS})  # fmt: skip
        return {**row, "area_change": fe.area / self.area0 - 1, **comm.bcast(shares, root=0)}

    def state(self) -> dict:
        return {"parts": self.parts, "tri": self.tri, "inserted": self.inserted,
                "removed": self.removed, "inverted": self.inverted, "budget": self.budget,
                "volume_target": self.volume_target, "memory": self.memory,
                "area0": self.area0}  # fmt: skip

    def restore(self, state: dict) -> None:
        """Every rank: the area of the first output; rank 0: the cloud and its budget."""
        self.area0 = state["area0"]
        if self.comm.rank == 0:
            self.parts, self.tri = state["parts"], state["tri"]
            self.inserted, self.removed = state["inserted"], state["removed"]
            self.inverted = state.get("inverted", 0)  # checkpoints written before it was kept
            self.budget, self.volume_target = state["budget"], state["volume_target"]
            self.memory = state["memory"]
