"""The remesher's side of a PFEM step on the particle arrays: the initial cloud, the remeshing
(Figure 4, points 1-4), the mesh-node numbering, and the advection of the particles with
their wall projection and volume correction (eq 22, Figure 9)."""

from __future__ import annotations

import numpy as np

from pfemdem_fenicsx.pfem import alpha_shape
from pfemdem_fenicsx.pfem.budget import AreaBudget
from pfemdem_fenicsx.pfem.particles import FluidParticles, advect
from pfemdem_fenicsx.pfem.polygons import polygon_points_cells
from pfemdem_fenicsx.pfem.remesh import (
    FluidMemory,
    RemeshSettings,
    Triangulation,
    adapt,
    colour_edges,
    restore_area,
    size_field,
    triangulate,
)
from pfemdem_fenicsx.pfem.walls import WallSet, left_normals, project_crossings
from pfemdem_fenicsx.tags import Boundary


# -- the remesher's side of a step (rank 0 arrays) ----------------------------------------------
def initial_particles(
    regions: list[np.ndarray],
    walls: WallSet,
    s: RemeshSettings,
    velocity: np.ndarray | None = None,
    gradient: np.ndarray | None = None,
) -> FluidParticles:
    """Particles at the nodes of gmsh meshes of the initial ``regions`` (polygons), fine at
    their free edges (the edges not lying on a wall), coarsening inwards as the size field
    does, moving at u(x) = ``velocity`` + ``gradient`` (x - x_c), x_c the first region's
    centroid (its vertices' mean)."""
    xs, surface = [], []
    for region in regions:
        region = np.asarray(region, dtype=float)
        ends = np.roll(region, -1, axis=0)
        tol = np.full(len(region), s.wall_tol * s.h_min)
        free = np.flatnonzero(colour_edges(region, ends, walls, tol) == Boundary.FREE_SURFACE)
        x, _ = polygon_points_cells(
            region, s.h_min, refine_edges=free, h_max=s.h_max, growth=s.growth
        )
        xs.append(x)
        for i in free:  # the same size field as gmsh's: distance to the free edges
            n_i = int(np.ceil(np.linalg.norm(ends[i] - region[i]) / s.h_min)) + 1
            surface.append(region[i] + np.linspace(0, 1, n_i)[:, None] * (ends[i] - region[i]))
    x = np.concatenate(xs)
    surface = np.concatenate(surface) if surface else np.empty((0, 2))
    n = len(x)
    centre = np.asarray(regions[0], dtype=float).mean(axis=0)
    u = np.zeros_like(x)
    if velocity is not None:
        u += np.asarray(velocity, dtype=float)
    if gradient is not None:
        u += (x - centre) @ np.asarray(gradient, dtype=float).T
    return FluidParticles(x=x, u=u, p=np.zeros(n), h=size_field(x, surface, s))


def remesh_particles(
    parts: FluidParticles,
    walls: WallSet,
    s: RemeshSettings,
    budget: AreaBudget | None = None,
    adapt_now: bool = False,
    memory: FluidMemory | None = None,
) -> tuple[FluidParticles, Triangulation, int, int]:
    """Triangulate, alpha-shape, colour and (with ``adapt_now``) adapt: Figure 4 points 1-4.
    Returns the cloud, its triangulation and the numbers of particles inserted and removed.

    The size field for the next adaptation is set from this step's free surface. With
    ``adapt_now`` the cloud is adapted here and triangulated a second time, which keeps the
    area budget's alpha-shape and adaptation terms apart; otherwise the run adapts the
    advected cloud on this step's elements before the next triangulation, and one
    triangulation per step serves (the alpha term then includes the re-triangulation of the
    adapted cloud). ``memory`` holds the last steps' elements for the ``fill_air = False``
    test and learns this one's.
    """
    budget = budget or AreaBudget()
    recent = memory.region(parts.x, parts.ids) if memory is not None else None
    tri = triangulate(parts.x, parts.h, walls, s, recent)
    area = alpha_shape.signed_areas(parts.x, tri.cells).sum()
    if budget.last_area is not None:
        budget.add(alpha=area - budget.last_area)
    parts.h = size_field(parts.x, parts.x[tri.free_surface_nodes], s)
    inserted = removed = 0
    if adapt_now:
        parts, inserted, removed = adapt_particles(parts, tri, s, walls)
        if inserted or removed:
            tri = triangulate(parts.x, parts.h, walls, s, recent)
            adapted = alpha_shape.signed_areas(parts.x, tri.cells).sum()
            budget.add(adaptation=adapted - area)
            area = adapted
    budget.mesh_area = float(area)
    if memory is not None:
        memory.remember(tri.cells, parts.ids, parts.x)
    return parts, tri, inserted, removed


def adapt_particles(
    parts: FluidParticles, tri: Triangulation, s: RemeshSettings, walls: WallSet
) -> tuple[FluidParticles, int, int]:
    """Insert and remove particles against the size field (section 4.4), using the elements
    of ``tri`` on the cloud's current positions."""
    x, f, source, inserted, removed = adapt(parts.x, parts.fields(), tri, parts.h, s, walls)
    if inserted or removed:
        new = source < 0
        ids = parts.ids[np.maximum(source, 0)]
        ids[new] = parts.ids.max() + 1 + np.arange(np.count_nonzero(new))
        parts = FluidParticles.from_fields(x, f)
        parts.ids = ids
    return parts, inserted, removed


def mesh_arrays(parts: FluidParticles, tri: Triangulation):
    """The triangulation in mesh-node numbering (the particles in elements only): points,
    cells, tagged boundary edges and their colours, and the particle behind each node."""
    used = tri.used
    local = np.full(parts.n, -1, dtype=np.int64)
    local[used] = np.arange(len(used))
    return parts.x[used], local[tri.cells], local[tri.edges], tri.colours, used


def advect_particles(
    parts: FluidParticles,
    tri: Triangulation,
    u_new: np.ndarray,
    p_new: np.ndarray,
    dt: float,
    g: np.ndarray,
    walls: WallSet,
    scheme: str,
    budget: AreaBudget,
    target_area: float | None = None,
    max_offset: float = 0.0,
) -> FluidParticles:
    """Advect the particles (eq 22), free ones ballistically, and put back on the walls
    (placed where they are at the end of the step) those that went through one (Figure 9),
    with their velocity made tangent to it. ``target_area``: then the free surface is moved
    along its normal (at most ``max_offset``) so that the mesh's area after advection is
    that (``remesh.restore_area``). Every change of area goes into ``budget``."""
    free = tri.free
    u_new[free] = parts.u[free] + dt * g
    p_new[free] = 0.0
    x_new = advect(parts.x, parts.u, u_new, dt, scheme)
    x_new[free] = advect(parts.x[free], parts.u[free], u_new[free], dt, "trapezoidal")  # exact
    area_before, budget.mesh_area = budget.mesh_area, None  # remesh_particles' for tri
    if area_before is None:
        area_before = alpha_shape.signed_areas(parts.x, tri.cells).sum()
    area_moved = alpha_shape.signed_areas(x_new, tri.cells).sum()
    budget.add(advection=area_moved - area_before)
    if target_area is not None:
        x_new += restore_area(x_new, tri.edges, tri.colours, target_area - area_moved, max_offset)
        area_corrected = alpha_shape.signed_areas(x_new, tri.cells).sum()
        budget.add(correction=area_corrected - area_moved)
        area_moved = area_corrected
    x_new, hit, seg = project_crossings(walls, parts.x, x_new, dt)
    if len(hit):
        n = left_normals(walls.a[seg], walls.b[seg])
        rel = u_new[hit] - walls.velocity(seg, x_new[hit])
        u_new[hit] -= np.minimum(np.einsum("kd,kd->k", rel, n), 0.0)[:, None] * n
    area_projected = alpha_shape.signed_areas(x_new, tri.cells).sum()
    budget.add(walls=area_projected - area_moved)
    budget.last_area = area_projected
    return FluidParticles(
        x=x_new,
        u=u_new,
        p=p_new,
        h=parts.h,
        ids=parts.ids,
        dudt=(u_new - parts.u) / dt,
        dpdt=(p_new - parts.p) / dt,
    )
