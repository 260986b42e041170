"""The remesher on every rank: each rank triangulates its own particles and a halo of its
neighbours', keeps the elements it owns and builds its part of the dolfinx mesh.

The rule that makes the ranks' pieces one mesh (Leysens et al. 2025, Figure 4 points 2-5,
spread over the ranks):

- An element survives the alpha shape only if its circumradius is below alpha h <= alpha
  h_max (eq 19), so every point inside its circumcircle lies within 2 alpha h_max of each of
  its vertices. A rank that holds its own particles and every particle within that distance
  of its box (the halo) therefore finds exactly the alpha-shape elements of the whole cloud
  that have a vertex of its own: their circumcircles are empty in its points if and only if
  they are empty in all of them.
- Each element is kept by the owner of its vertex with the smallest particle id, and each
  boundary edge by the owner of its end with the smaller id (all of that edge's elements
  have that vertex, so that rank sees them all and can tell that the edge has one).
- Points in a lattice are cocircular, and a Delaunay triangulation of them is not unique: two
  ranks could cut the same square along different diagonals. The triangulation is computed
  on the positions moved by a pseudo-random offset of 1e-9 h_min drawn from each particle's
  id (the same on every rank), which makes it unique; the geometry is the true positions'.

``triangulate_part`` is the pure kernel (one rank's points in, its elements out);
``triangulate_distributed`` adds the halo exchange; ``part_mesh`` builds the distributed
dolfinx mesh from the parts, each rank's cells staying on it (no graph partitioner).
"""

from __future__ import annotations

from dataclasses import dataclass

from mpi4py import MPI

import basix.ufl
import dolfinx
import numpy as np
import ufl

from pfemdem_fenicsx.pfem import alpha_shape
from pfemdem_fenicsx.pfem.decomposition import Decomposition
from pfemdem_fenicsx.pfem.migration import send_rows
from pfemdem_fenicsx.pfem.part_memory import (
    PartMemory,
    gather_recent,
    memory_width,
    recent_region,
)
from pfemdem_fenicsx.pfem.remesh import (
    RemeshSettings,
    colour_edges,
    insertion_pairs,
    recent_fluid,
    removal_mask,
    surface_alpha_filter,
    through_walls,
)
from pfemdem_fenicsx.pfem.walls import WallSet

#: offsets of the positions the Delaunay triangulation sees, as a fraction of h_min
JITTER = 1e-9


def halo_width(s: RemeshSettings) -> float:
    """The largest circumdiameter of an element the alpha shape keeps (eq 19): 2 alpha h_max
    (``alpha_surface`` only ever removes more)."""
    return 2.0 * s.alpha * s.h_max


def jitter(ids: np.ndarray, d: int) -> np.ndarray:
    """(N, d) offsets in [-0.5, 0.5) drawn from the ids alone (splitmix64 of id and axis)."""
    out = np.empty((len(ids), d))
    with np.errstate(over="ignore"):
        for k in range(d):  # a loop over the axes
            z = ids.astype(np.uint64) * np.uint64(d) + np.uint64(k) + np.uint64(0x9E3779B97F4A7C15)
            z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
            z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
            z = z ^ (z >> np.uint64(31))
            out[:, k] = (z >> np.uint64(11)).astype(np.float64) / 2.0**53 - 0.5
    return out


@dataclass
class PartTriangulation:
    """One rank's part of the alpha shape. The local points are this rank's particles (the
    first ``n_owned``) and then its halo; indices below are into them."""

    ids: np.ndarray  # (n,) particle ids of the local points
    n_owned: int
    cells: np.ndarray  # (M, 3) CCW, the elements this rank owns
    edges: np.ndarray  # (B, 2) the boundary edges this rank owns, fluid on their left
    colours: np.ndarray  # (B,) Boundary tag of each
    # (B,) for each edge, the vertex (local index) whose owner owns the edge's element;
    # ``triangulate_distributed`` sends each edge there, after which it is None
    edge_home: np.ndarray | None = None
    # every element with a vertex of this rank's (all of its own particles' elements), and
    # the boundary edges among them with an end of this rank's, with their colours
    near: np.ndarray | None = None
    near_edges: np.ndarray | None = None
    near_colours: np.ndarray | None = None


def triangulate_part(
    x: np.ndarray,
    h: np.ndarray,
    ids: np.ndarray,
    n_owned: int,
    walls: WallSet,
    s: RemeshSettings,
    previous: tuple[np.ndarray, np.ndarray] | None = None,
) -> PartTriangulation:
    """The alpha-shape elements and boundary edges of the whole cloud that this rank owns,
    from its own points (the first ``n_owned`` of x) and its halo (every other point within
    ``halo_width(s)`` of its own): as ``remesh.triangulate`` finds them. ``previous``: the
    last steps' fluid around this rank (``part_memory.recent_region``, on x first), which,
    unless ``s.fill_air``, an element's centroid must lie in."""
    ids = np.asarray(ids, dtype=np.int64)
    d = x.shape[1]
    xj = x + JITTER * s.h_min * jitter(ids, d)
    cells = alpha_shape.orient(x, alpha_shape.delaunay(xj, s.triangulator))
    owned = np.zeros(len(x), dtype=bool)
    owned[:n_owned] = True
    # only the elements with a vertex of this rank's are certain (module docstring)
    keep = owned[cells].any(axis=1) & alpha_shape.alpha_filter(x, cells, h, s.alpha)
    if previous is not None and not s.fill_air:
        keep[np.flatnonzero(keep)] = recent_fluid(x, cells[keep], previous)
    keep &= surface_alpha_filter(x, cells, h, s)
    cells = cells[keep]
    cells = cells[~through_walls(x, cells, h, walls)]
    first = (cells[np.arange(len(cells)), np.argmin(ids[cells], axis=1)] if len(cells)
             else np.empty(0, dtype=np.int64))  # fmt: skip
    near_edges, which = alpha_shape.boundary_edges(cells)
    near_edges, which = (
        near_edges[owned[near_edges].any(axis=1)],
        which[owned[near_edges].any(axis=1)],
    )
    tol = s.wall_tol * np.minimum(h[near_edges[:, 0]], h[near_edges[:, 1]])
    near_colours = colour_edges(x[near_edges[:, 0]], x[near_edges[:, 1]], walls, tol)
    lower = np.where(ids[near_edges[:, 0]] < ids[near_edges[:, 1]], near_edges[:, 0],
                     near_edges[:, 1])  # fmt: skip
    mine = owned[lower]
    return PartTriangulation(ids, int(n_owned), cells[owned[first]], near_edges[mine],
                             near_colours[mine], first[which[mine]], cells, near_edges,
                             near_colours)  # fmt: skip


@dataclass
class Halo:
    """This rank's copies of its neighbours' particles: their rows in the neighbours' arrays
    (``rank``, ``row``), in the order of their ids."""

    ids: np.ndarray
    rank: np.ndarray
    row: np.ndarray
    x: np.ndarray
    h: np.ndarray
    # what this rank sent: its rows ``sent_rows`` went to ranks ``sent_ranks``
    sent_rows: np.ndarray
    sent_ranks: np.ndarray

    @property
    def n(self) -> int:
        return len(self.ids)


def gather_halo(comm: MPI.Comm, dec: Decomposition, x: np.ndarray, h: np.ndarray,
                ids: np.ndarray, width: float) -> Halo:  # fmt: skip
    """Every other rank's particles within ``width`` of this rank's box (collective)."""
    rows, ranks = dec.halo(x, width)
    got = send_rows(comm, ranks, {"ids": ids[rows], "x": x[rows], "h": h[rows],
                                  "rank": np.full(len(rows), comm.rank), "row": rows})  # fmt: skip
    order = np.argsort(got["ids"], kind="stable")
    return Halo(**{k: v[order] for k, v in got.items()}, sent_rows=rows, sent_ranks=ranks)


def update_halo(comm: MPI.Comm, halo: Halo, ids: np.ndarray, values: np.ndarray) -> np.ndarray:
    """The neighbours' ``values`` (one row per particle of theirs) at this rank's halo
    particles, in the halo's order (collective)."""
    got = send_rows(comm, halo.sent_ranks, {"ids": ids[halo.sent_rows],
                                            "v": values[halo.sent_rows]})  # fmt: skip
    return got["v"][np.argsort(got["ids"], kind="stable")]


def return_to_owners(comm: MPI.Comm, halo: Halo, at: np.ndarray, values: np.ndarray,
                     out: np.ndarray) -> None:  # fmt: skip
    """Write ``values`` of the halo particles ``at`` (indices into the halo) into their
    owners' ``out`` (collective; a particle that comes back from several ranks gets one of
    its values)."""
    got = send_rows(comm, halo.rank[at], {"row": halo.row[at], "v": values})
    out[got["row"]] = got["v"]


def triangulate_distributed(comm: MPI.Comm, dec: Decomposition, x: np.ndarray, h: np.ndarray,
                            ids: np.ndarray, walls: WallSet, s: RemeshSettings,
                            memory: PartMemory | None = None,
                            ) -> tuple[PartTriangulation, Halo]:  # fmt: skip
    """This rank's part of the alpha shape of the cloud whose particles x, h, ids are spread
    over the ranks by ``dec`` (each rank passes its own), and the halo it used (collective).
    ``memory`` (``fill_air = false``): the ranks' last steps' elements, which the elements
    must lie in (``part_memory``) and which learn this step's."""
    width = memory_width(s) if memory is not None else halo_width(s)
    halo = gather_halo(comm, dec, x, h, ids, width)
    local = np.concatenate([ids, halo.ids])
    xl = np.concatenate([x, halo.x])
    previous = None
    if memory is not None and not memory.empty:
        previous = recent_region(*gather_recent(comm, dec, memory, width), memory.steps,
                                 local, xl)  # fmt: skip
    part = triangulate_part(xl, np.concatenate([h, halo.h]), local, len(x), walls, s, previous)
    if memory is not None:
        memory.remember(local[part.cells], xl[part.cells])
    # each boundary edge to the rank that owns its element, which tags it in its mesh
    home = part.edge_home
    dest = np.full(len(home), comm.rank, dtype=np.int64)
    away = home >= len(x)
    dest[away] = halo.rank[home[away] - len(x)]
    got = send_rows(comm, dest, {"a": local[part.edges[:, 0]], "b": local[part.edges[:, 1]],
                                 "colour": part.colours})  # fmt: skip
    order = np.argsort(local, kind="stable")
    where = lambda i: order[np.searchsorted(local, i, sorter=order)]  # noqa: E731
    part.edges = np.column_stack([where(got["a"]), where(got["b"])]).astype(np.int64)
    part.colours = got["colour"]
    part.edge_home = None
    return part, halo


def _vertex_owners(comm: MPI.Comm, used: np.ndarray, n_owned: int, halo: Halo, ids: np.ndarray):
    """Who owns each mesh vertex of this rank's cells (``used``: local point indices, sorted):
    a particle's owner if its cells include one of the particle's, else the lowest rank whose
    cells do. Returns the owner rank of each used point (collective: the particles' owners
    hear who uses theirs and answer)."""
    away = used[used >= n_owned] - n_owned  # halo points in this rank's cells
    heard = send_rows(comm, halo.rank[away], {"row": halo.row[away],
                                              "user": np.full(len(away), comm.rank)})  # fmt: skip
    mine_used = np.zeros(n_owned, dtype=bool)
    mine_used[used[used < n_owned]] = True
    owner = np.where(mine_used, comm.rank, np.iinfo(np.int64).max)
    outside = ~mine_used[heard["row"]]
    np.minimum.at(owner, heard["row"][outside], heard["user"][outside])
    told = send_rows(comm, heard["user"], {"ids": ids[heard["row"]],
                                           "owner": owner[heard["row"]]})  # fmt: skip
    out = np.full(len(used), comm.rank, dtype=np.int64)
    order = np.argsort(halo.ids)
    at = order[np.searchsorted(halo.ids, told["ids"], sorter=order)]  # halo index
    halo_owner = np.empty(halo.n, dtype=np.int64)
    halo_owner[at] = told["owner"]
    out[used >= n_owned] = halo_owner[away]
    return out, heard


def part_mesh(comm: MPI.Comm, part: PartTriangulation, x: np.ndarray, halo: Halo,
              ) -> tuple[dolfinx.mesh.Mesh, dolfinx.mesh.MeshTags]:  # fmt: skip
    """The distributed P1 mesh of the ranks' parts and its facet tags (the boundary edges'
    colours), collective. Each rank's elements stay on it; a vertex is owned by its
    particle's owner when that rank's elements use it, else by the lowest rank whose
    elements do; the vertices are numbered rank by rank; a node's input index
    (``geometry.input_global_indices``) is its particle's id. The topology and geometry are
    built directly, as ``mesh._distributed_mesh`` builds them (no graph partitioner)."""
    from dolfinx import cpp

    from pfemdem_fenicsx.pfem.mesh import _INDEXMAP_TAG, _facet_tags_local, spatial_order

    n_owned, d = len(x), x.shape[1]
    ids = part.ids
    used = np.unique(part.cells)
    owner, heard = _vertex_owners(comm, used, n_owned, halo, ids[:n_owned])
    # this rank's vertices: its own, in a Morton order (locality), then the ghosts
    xl = np.concatenate([x, halo.x])
    own = used[owner == comm.rank]
    own = own[spatial_order(xl[own])] if len(own) else own
    ghost = used[owner != comm.rank]
    start = comm.exscan(len(own)) or 0
    # global numbers: each vertex's owner numbers it and tells the particle's owner, who
    # tells every rank that uses it
    number = np.full(len(xl), -1, dtype=np.int64)
    number[own] = start + np.arange(len(own))
    back = own[own >= n_owned] - n_owned  # vertices this rank owns for a neighbour
    up = send_rows(comm, halo.rank[back], {"row": halo.row[back], "n": number[own[own >= n_owned]]})
    number[up["row"]] = up["n"]
    down = send_rows(comm, heard["user"], {"ids": ids[heard["row"]], "n": number[heard["row"]]})
    order = np.argsort(ids)
    number[order[np.searchsorted(ids, down["ids"], sorter=order)]] = down["n"]
    vertex_owner = np.full(len(xl), -1, dtype=np.int64)
    vertex_owner[used] = owner
    local = np.full(len(xl), -1, dtype=np.int64)
    local[own] = np.arange(len(own))
    local[ghost] = len(own) + np.arange(len(ghost))
    cells = local[part.cells]
    corder = np.argsort(cells.min(axis=1), kind="stable") if len(cells) else np.empty(0, int)
    cells = np.ascontiguousarray(cells[corder], dtype=np.int32)
    simplex = {2: "triangle", 3: "tetrahedron"}[d]
    domain = ufl.Mesh(basix.ufl.element("Lagrange", simplex, 1, shape=(d,)))
    vmap = cpp.common.IndexMap(comm, len(own), number[ghost], vertex_owner[ghost].astype(np.int32),
                               _INDEXMAP_TAG)  # fmt: skip
    cstart = comm.exscan(len(cells)) or 0
    topology = cpp.mesh.Topology(
        cell_type=dolfinx.mesh.to_type(simplex),
        vertex_map=vmap,
        cell_map=cpp.common.IndexMap(comm, len(cells)),
        cells=cpp.graph.AdjacencyList_int32(cells),
        original_index=(cstart + corder).astype(np.int64),
    )
    element = dolfinx.fem.coordinate_element(domain.ufl_coordinate_element().basix_element)
    verts = np.concatenate([own, ghost])
    geometry = cpp.mesh.Geometry_float64(vmap, cells, element._cpp_object,
                                         np.ascontiguousarray(xl[verts]), ids[verts])  # fmt: skip
    msh = dolfinx.mesh.Mesh(cpp.mesh.Mesh_float64(comm, topology, geometry), domain)
    msh.topology.create_connectivity(d - 1, d)
    return msh, _facet_tags_local(msh, local[part.edges], part.colours)


class PartMap:
    """Moves nodal values between this rank's particles (its own, then its halo) and the P1
    Functions of a space on ``part_mesh``'s mesh: every node of a rank's mesh is one of its
    local particles."""

    def __init__(self, V: dolfinx.fem.FunctionSpace, ids: np.ndarray, halo: Halo):
        """``ids``: this rank's own particles' ids."""
        from pfemdem_fenicsx.fluid.metrics import node_to_dof

        msh = V.mesh
        n_owned = len(ids)
        self.comm, self.halo, self.n_owned = msh.comm, halo, n_owned
        self.bs = V.dofmap.index_map_bs
        local = np.concatenate([ids, halo.ids])
        inp = np.asarray(msh.geometry.input_global_indices, dtype=np.int64)
        n_dofs = V.dofmap.index_map.size_local + V.dofmap.index_map.num_ghosts
        dof_id = np.empty(n_dofs, dtype=np.int64)
        dof_id[node_to_dof(V)] = inp
        order = np.argsort(local)
        self.point = order[np.searchsorted(local, dof_id, sorter=order)]  # dof -> point
        self.mine = self.point < n_owned
        # the halo particles in this rank's mesh, each once, and one dof of each
        hp, first = np.unique(self.point[~self.mine], return_index=True)
        self.halo_points = hp - n_owned
        self.halo_dofs = np.flatnonzero(~self.mine)[first]

    def to_function(self, values: np.ndarray, f: dolfinx.fem.Function) -> None:
        """Set f from per-particle values (n_owned + halo rows, each (bs,) or scalar)."""
        v = np.asarray(values).reshape(len(values), -1)
        f.x.array[:] = v[self.point].ravel()

    def from_function(self, f: dolfinx.fem.Function, out: np.ndarray) -> None:
        """Write f's nodal values into ``out`` (this rank's own particles, (n_owned, bs) or
        (n_owned,)), collective: a particle whose node only another rank's mesh holds gets
        it from there. f's ghost values must be current."""
        vals = f.x.array.reshape(-1, self.bs)
        o = out.reshape(len(out), -1)
        o[self.point[self.mine]] = vals[self.mine]
        return_to_owners(self.comm, self.halo, self.halo_points, vals[self.halo_dofs], o)


def adapt_part(x: np.ndarray, fields: dict[str, np.ndarray], h: np.ndarray, ids: np.ndarray,
               n_owned: int, near: np.ndarray, protected: np.ndarray, s: RemeshSettings,
               walls: WallSet | None = None) -> tuple:  # fmt: skip
    """``remesh.adapt`` of this rank's own particles (the first ``n_owned`` of the local
    points x, fields, h, ids, ``protected``; the rest its halo), on ``near``, every element
    with a vertex of its own (``PartTriangulation.near``) at the particles' current places.
    A rank inserts the midpoints of the edges whose end of lower id is its own and decides
    the removal of its own particles: it sees every element at those particles, so its
    decisions are the serial ones, with ties broken by id. Returns the kept own particles'
    rows (indices into the local points), their positions and fields with the inserted ones
    after them, and the inserted particles' source pairs (local indices)."""
    pairs = insertion_pairs(x, near, h, s, walls)
    if len(pairs):
        lower = np.where(ids[pairs[:, 0]] < ids[pairs[:, 1]], pairs[:, 0], pairs[:, 1])
        pairs = pairs[lower < n_owned]
    remove = removal_mask(x, near, h, s, protected, key=ids)
    kept = np.flatnonzero(~remove[:n_owned])
    out_x = np.concatenate([x[kept], x[pairs].mean(axis=1)])
    out = {k: np.concatenate([v[kept], v[pairs].mean(axis=1)]) for k, v in fields.items()}
    return kept, out_x, out, pairs


def new_ids(comm: MPI.Comm, ids: np.ndarray, count: int) -> np.ndarray:
    """``count`` ids for this rank's new particles, unused by any rank (collective)."""
    top = comm.allreduce(int(ids.max()) if len(ids) else -1, op=MPI.MAX)
    start = comm.exscan(count) or 0
    return top + 1 + start + np.arange(count, dtype=np.int64)


class OwnParticleMap:
    """``PartMap`` with the interface of ``mesh.ParticleMap`` for this rank's own particles:
    the halo's values come from their owners (collective)."""

    def __init__(self, V: dolfinx.fem.FunctionSpace, ids: np.ndarray, halo: Halo):
        self.map, self.ids, self.halo = PartMap(V, ids, halo), ids, halo

    def to_function(self, values: np.ndarray, f: dolfinx.fem.Function) -> None:
        v = np.asarray(values)
        comm = self.map.comm
        self.map.to_function(np.concatenate([v, update_halo(comm, self.halo, self.ids, v)]), f)

    def to_function_local(self, values: np.ndarray, f: dolfinx.fem.Function) -> None:
        """From values at the own particles and the halo (no exchange)."""
        self.map.to_function(values, f)

    def from_function(self, f: dolfinx.fem.Function, out: np.ndarray) -> None:
        f.x.scatter_forward()
        self.map.from_function(f, out)
