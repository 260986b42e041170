"""Meshes of fixed polygons and discs by gmsh: the initial particle clouds and the meshes of
fixed-mesh runs."""

from __future__ import annotations

from collections.abc import Sequence

from mpi4py import MPI

import dolfinx
import numpy as np
import numpy.typing as npt

from pfemdem_fenicsx.pfem import gmsh_init
from pfemdem_fenicsx.pfem.mesh import create_mesh, tag_facets_by_segments


def polygon_points_cells(
    vertices: npt.ArrayLike,
    h: float,
    refine_edges: Sequence[int] | None = None,
    h_max: float | None = None,
    growth: float = 0.5,
) -> tuple[np.ndarray, np.ndarray]:
    """Triangulate a simple polygon with gmsh; returns (points, triangles).

    Size ``h`` everywhere, or, with ``refine_edges`` (indices of edges i -> i+1), a size that is
    h on those edges and grows as h + growth * distance up to ``h_max``.
    """
    import gmsh

    verts = np.asarray(vertices, dtype=np.float64)
    if verts.ndim != 2 or verts.shape[1] != 2 or len(verts) < 3:
        raise ValueError("a polygon needs at least three 2D vertices")
    if not h > 0:
        raise ValueError(f"mesh size must be positive, got {h}")
    started = gmsh.isInitialized()
    if not started:
        gmsh_init.initialize()
    graded = refine_edges is not None and h_max is not None and h_max > h
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        # options outlive the model while gmsh stays initialised (alpha_shape keeps it so):
        # set every one this mesh depends on, or a graded call leaves the next uniform one
        # with its point sizes ignored (a 4-triangle square)
        gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0 if graded else 1)
        gmsh.option.setNumber("Mesh.MeshSizeFromPoints", 0 if graded else 1)
        gmsh.model.add("polygon")
        pts = [gmsh.model.geo.addPoint(x, y, 0.0, h) for x, y in verts]
        lines = [gmsh.model.geo.addLine(pts[i], pts[(i + 1) % len(pts)]) for i in range(len(pts))]
        loop = gmsh.model.geo.addCurveLoop(lines)
        gmsh.model.geo.addPlaneSurface([loop])
        gmsh.model.geo.synchronize()
        if graded:
            fd = gmsh.model.mesh.field.add("Distance")
            gmsh.model.mesh.field.setNumbers(fd, "CurvesList", [lines[i] for i in refine_edges])
            gmsh.model.mesh.field.setNumber(fd, "Sampling", 200)
            fm = gmsh.model.mesh.field.add("MathEval")
            gmsh.model.mesh.field.setString(fm, "F", f"Min({h_max}, {h} + {growth} * F{fd})")
            gmsh.model.mesh.field.setAsBackgroundMesh(fm)
        gmsh.option.setNumber("Mesh.Algorithm", 6)
        gmsh.model.mesh.generate(2)
        tags, coords, _ = gmsh.model.mesh.getNodes()
        etypes, _, enodes = gmsh.model.mesh.getElements(2)
        tri = np.asarray(enodes[list(etypes).index(2)], dtype=np.int64).reshape(-1, 3)
        index = np.full(int(tags.max()) + 1, -1, dtype=np.int64)
        index[tags.astype(np.int64)] = np.arange(len(tags))
        tri = index[tri]
        used = np.unique(tri)
        remap = np.full(len(tags), -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        pts2 = coords.reshape(-1, 3)[used, :2]
        return np.ascontiguousarray(pts2), remap[tri]
    finally:
        gmsh.model.remove()
        if not started:
            gmsh.finalize()


def polygon_mesh(
    comm: MPI.Comm,
    vertices: npt.ArrayLike,
    edge_tags: Sequence[int],
    h: float,
    root: int = 0,
) -> tuple[dolfinx.mesh.Mesh, dolfinx.mesh.MeshTags]:
    """Mesh a polygon (vertices in order) with edge i from vertex i to i+1 coloured edge_tags[i]."""
    verts = np.asarray(vertices, dtype=np.float64)
    if len(edge_tags) != len(verts):
        raise ValueError(f"{len(verts)} vertices need {len(verts)} edge tags, got {len(edge_tags)}")
    pts, tri = polygon_points_cells(verts, h) if comm.rank == root else (None, None)
    msh = create_mesh(comm, pts, tri, root=root)
    segments = np.stack([verts, np.roll(verts, -1, axis=0)], axis=1)
    ft = tag_facets_by_segments(msh, segments, edge_tags, tol=1e-6 * h)
    return msh, ft


def rectangle_mesh(
    comm: MPI.Comm,
    corner0: Sequence[float],
    corner1: Sequence[float],
    n: Sequence[int],
    edge_tags: Sequence[int],
    diagonal: str = "crossed",
) -> tuple[dolfinx.mesh.Mesh, dolfinx.mesh.MeshTags]:
    """Structured rectangle; edges (bottom, right, top, left) coloured ``edge_tags``."""
    diag = {
        "crossed": dolfinx.mesh.DiagonalType.crossed,
        "right": dolfinx.mesh.DiagonalType.right,
        "left": dolfinx.mesh.DiagonalType.left,
    }[diagonal]
    msh = dolfinx.mesh.create_rectangle(
        comm,
        [np.asarray(corner0, float), np.asarray(corner1, float)],
        list(n),
        dolfinx.mesh.CellType.triangle,
        diagonal=diag,
    )
    (x0, y0), (x1, y1) = corner0, corner1
    verts = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64)
    segments = np.stack([verts, np.roll(verts, -1, axis=0)], axis=1)
    tol = 1e-9 * max(x1 - x0, y1 - y0)
    return msh, tag_facets_by_segments(msh, segments, edge_tags, tol=tol)


def disc_vertices(center: Sequence[float], radius: float, h: float) -> np.ndarray:
    """Vertices of a regular polygon inscribed in a circle, with edges of about ``h``."""
    n = max(8, int(np.ceil(2 * np.pi * radius / h)))
    th = 2 * np.pi * np.arange(n) / n
    return np.column_stack([center[0] + radius * np.cos(th), center[1] + radius * np.sin(th)])
