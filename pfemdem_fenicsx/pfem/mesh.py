"""dolfinx meshes from numpy arrays, boundary colouring by segments, and simple fixed domains.

``create_mesh`` is the bridge every remeshed step goes through: rank ``root`` holds the points
and simplices, dolfinx distributes them. ``polygon_mesh`` meshes a polygon with gmsh (used for
the fixed-mesh cases and tests); its facets are coloured by the polygon edge they lie on.
"""

from __future__ import annotations

from collections.abc import Sequence

from mpi4py import MPI

import basix.ufl
import dolfinx
import numpy as np
import numpy.typing as npt
import ufl

from pfemdem_fenicsx.fluid.metrics import node_to_dof

_SIMPLEX = {1: "interval", 2: "triangle", 3: "tetrahedron"}


def spatial_order(x: np.ndarray, bits: int = 16) -> np.ndarray:
    """Permutation that sorts points (N, d) along a Morton (Z-order) curve, any dimension.

    Points close in space end up close in the order, which keeps the matrix rows of
    neighbouring nodes together (cache locality in assembly and in the solvers)."""
    n, d = x.shape
    if n == 0:
        return np.empty(0, dtype=np.int64)
    lo, hi = x.min(axis=0), x.max(axis=0)
    q = ((x - lo) / np.where(hi > lo, hi - lo, 1.0) * (2**bits - 1)).astype(np.uint64)
    code = np.zeros(n, dtype=np.uint64)
    for b in range(bits):  # interleave bit b of every coordinate
        for k in range(d):
            code |= ((q[:, k] >> np.uint64(b)) & np.uint64(1)) << np.uint64(d * b + k)
    return np.argsort(code, kind="stable")


def _serial_mesh(comm: MPI.Comm, x: np.ndarray, c: np.ndarray, domain: ufl.Mesh):
    """The dolfinx mesh of (x, c) on one rank, built directly from its topology and geometry.

    ``dolfinx.mesh.create_mesh`` also builds the dual graph and reorders the cells for
    locality (0.5 s at 1e5 nodes here); on one rank there is nothing to distribute, and a
    Morton order of the nodes gives the same locality for a few ms. The input indices of
    nodes and cells are kept as dolfinx keeps them (``input_global_indices``,
    ``original_cell_index``)."""
    from dolfinx import cpp

    order = spatial_order(x)
    rank = np.empty(len(x), dtype=np.int64)
    rank[order] = np.arange(len(x))
    cells = rank[c]
    corder = np.argsort(cells.min(axis=1), kind="stable") if len(cells) else np.empty(0, int)
    cells = np.ascontiguousarray(cells[corder], dtype=np.int32)
    vmap = cpp.common.IndexMap(comm, len(x))
    topology = cpp.mesh.Topology(
        cell_type=dolfinx.mesh.to_type(domain.ufl_cell().cellname),
        vertex_map=vmap,
        cell_map=cpp.common.IndexMap(comm, len(cells)),
        cells=cpp.graph.AdjacencyList_int32(cells),
        original_index=corder.astype(np.int64),
    )
    element = dolfinx.fem.coordinate_element(domain.ufl_coordinate_element().basix_element)
    geometry = cpp.mesh.Geometry_float64(
        vmap, cells, element._cpp_object, np.ascontiguousarray(x[order]), order.astype(np.int64)
    )
    return dolfinx.mesh.Mesh(cpp.mesh.Mesh_float64(comm, topology, geometry), domain)


def _partition(
    x: np.ndarray, c: np.ndarray, size: int, edges: np.ndarray | None = None
) -> list[dict]:
    """Rank ``root``'s half of ``_distributed_mesh``: split the cells (x, c) into ``size``
    parts of equal count along a Morton curve (by each cell's first vertex on it), give each
    vertex to the lowest part that uses it, number the vertices part by part, and pack for
    each part its
    cells in local numbering (owned vertices first, then ghosts), the ghosts' global numbers
    and owners, coordinates and input indices of its vertices, its cells' input indices and
    the ``edges`` (vertex pairs, input indices; boundary edges of the mesh) that lie in its
    cells, in local numbering, with their positions in ``edges``."""
    nv, nc, k = len(x), len(c), c.shape[1]
    vorder = spatial_order(x)
    morton = np.empty(nv, dtype=np.int64)
    morton[vorder] = np.arange(nv)
    # cells in the Morton order of their first vertex along the curve, cut into equal counts
    part = np.empty(nc, dtype=np.int32)
    part[np.argsort(morton[c].min(axis=1), kind="stable")] = (
        np.arange(nc, dtype=np.int64) * size
    ) // nc
    owner = np.full(nv, size, dtype=np.int32)
    np.minimum.at(owner, c.ravel(), np.repeat(part, k))
    perm = vorder[np.argsort(owner[vorder], kind="stable")]  # global number -> input index
    vnum = np.empty(nv, dtype=np.int64)
    vnum[perm] = np.arange(nv)
    offsets = np.concatenate([[0], np.cumsum(np.bincount(owner, minlength=size))])
    if edges is not None and len(edges):
        # each boundary edge lies in one cell: find it by the edge's sorted vertex pair among
        # the edges of the cells with two or more vertices on tagged edges
        e = np.sort(np.asarray(edges, dtype=np.int64), axis=1)
        tagged = np.zeros(nv, dtype=bool)
        tagged[e.ravel()] = True
        cand = np.flatnonzero(tagged[c].sum(axis=1) >= 2)
        cc = c[cand]
        ce = np.sort(np.stack([cc, np.roll(cc, -1, axis=1)], axis=2).reshape(-1, 2), axis=1)
        ckey = ce[:, 0] * nv + ce[:, 1]
        ekey = e[:, 0] * nv + e[:, 1]
        order = np.argsort(ckey)
        pos = np.minimum(np.searchsorted(ckey, ekey, sorter=order), len(ckey) - 1)
        hit = order[pos]
        if not np.array_equal(ckey[hit], ekey):
            raise ValueError("a tagged edge is not an edge of the mesh")
        edge_part = part[cand[hit // k]]
    else:
        e = np.empty((0, 2), dtype=np.int64)
        edge_part = np.empty(0, dtype=np.int32)
    by_part = np.argsort(part, kind="stable")
    bounds = np.concatenate([[0], np.cumsum(np.bincount(part, minlength=size))])
    out = []
    for r in range(size):
        cr = by_part[bounds[r] : bounds[r + 1]]
        gc = vnum[c[cr]]
        keep = np.argsort(gc.min(axis=1), kind="stable")  # cells in vertex order (locality)
        cr, gc = cr[keep], gc[keep]
        lo, hi = offsets[r], offsets[r + 1]
        used = np.unique(gc)
        ghosts = used[(used < lo) | (used >= hi)]
        n_owned = int(hi - lo)

        def local(g, lo=lo, hi=hi, ghosts=ghosts, n_owned=n_owned):
            own = (g >= lo) & (g < hi)
            return np.where(own, g - lo, n_owned + np.searchsorted(ghosts, g))

        mine = np.flatnonzero(edge_part == r)
        out.append(
            dict(
                n_owned=n_owned,
                ghosts=ghosts.astype(np.int64),
                owners=(np.searchsorted(offsets, ghosts, side="right") - 1).astype(np.int32),
                cells=np.ascontiguousarray(local(gc), dtype=np.int32),
                x=np.ascontiguousarray(x[perm[np.concatenate([np.arange(lo, hi), ghosts])]]),
                input_index=perm[np.concatenate([np.arange(lo, hi), ghosts])].astype(np.int64),
                cell_index=cr.astype(np.int64),
                edges=local(vnum[e[mine]]).astype(np.int64),
                edge_rows=mine,
            )
        )
    return out


_INDEXMAP_TAG = 7741  # MPI tag of the index maps' ghost-owner exchange


def _distributed_mesh(
    comm: MPI.Comm, payload: list[dict] | None, domain: ufl.Mesh, root: int = 0
) -> tuple[dolfinx.mesh.Mesh, dict]:
    """A distributed dolfinx P1 mesh built directly from ``_partition``'s parts (on
    ``root``): one scatter, then each rank makes its index maps, topology and geometry
    (no graph partitioner, no dual graph). Cells are not ghosted (dolfinx's default
    GhostMode.none); vertices on the parts' interfaces are owned by the lower part.
    0.05 s on each rank plus 0.1 s of packing for 1e5 points, against 0.45-0.53 s for
    ``dolfinx.mesh.create_mesh`` on two ranks. Returns the mesh and this rank's part."""
    from dolfinx import cpp

    d = comm.scatter(payload, root=root)
    vmap = cpp.common.IndexMap(comm, d["n_owned"], d["ghosts"], d["owners"], _INDEXMAP_TAG)
    cmap = cpp.common.IndexMap(comm, len(d["cells"]))
    topology = cpp.mesh.Topology(
        cell_type=dolfinx.mesh.to_type(domain.ufl_cell().cellname),
        vertex_map=vmap,
        cell_map=cmap,
        cells=cpp.graph.AdjacencyList_int32(d["cells"]),
        original_index=d["cell_index"],
    )
    element = dolfinx.fem.coordinate_element(domain.ufl_coordinate_element().basix_element)
    geometry = cpp.mesh.Geometry_float64(
        vmap, d["cells"], element._cpp_object, d["x"], d["input_index"]
    )
    return dolfinx.mesh.Mesh(cpp.mesh.Mesh_float64(comm, topology, geometry), domain), d


def _checked_arrays(comm: MPI.Comm, points, cells, root: int):
    """Validate (points, cells) on ``root``; every rank gets the arrays it passes on (empty
    off root), the domain and whether every point is in a cell."""
    if comm.rank == root:
        x = np.ascontiguousarray(points, dtype=np.float64)
        c = np.ascontiguousarray(cells, dtype=np.int64)
        if x.ndim != 2 or c.ndim != 2:
            raise ValueError(f"points and cells must be 2D arrays, got {x.shape} and {c.shape}")
        if c.size and (c.min() < 0 or c.max() >= len(x)):
            raise ValueError("cells refer to points that do not exist")
        if not 1 <= c.shape[1] - 1 <= x.shape[1] <= 3:
            raise ValueError(f"cells of {c.shape[1]} vertices in {x.shape[1]}D are not simplices")
        info = (x.shape[1], c.shape[1], bool(np.bincount(c.ravel(), minlength=len(x)).all()))
    else:
        info = None
    gdim, nv, all_used = comm.bcast(info, root=root)
    if comm.rank != root:
        x = np.empty((0, gdim), dtype=np.float64)
        c = np.empty((0, nv), dtype=np.int64)
    domain = ufl.Mesh(basix.ufl.element("Lagrange", _SIMPLEX[nv - 1], 1, shape=(gdim,)))
    return x, c, domain, all_used


def create_mesh(
    comm: MPI.Comm, points: npt.ArrayLike, cells: npt.ArrayLike, root: int = 0
) -> dolfinx.mesh.Mesh:
    """A P1 simplex mesh from points (N, gdim) and cells (M, tdim+1) held on rank ``root``.

    Other ranks' arrays are ignored (they may pass None). The particle-to-node map of the
    result is ``msh.geometry.input_global_indices``; cells keep ``original_cell_index``.
    On one rank the mesh is built directly (``_serial_mesh``); on several, ``root`` splits
    it along a space-filling curve and each rank builds its part (``_distributed_mesh``).
    Points in no cell (which dolfinx leaves out) go through ``dolfinx.mesh.create_mesh``.
    """
    x, c, domain, all_used = _checked_arrays(comm, points, cells, root)
    if all_used and comm.size == 1:
        return _serial_mesh(comm, x, c, domain)
    if all_used:
        payload = _partition(x, c, comm.size) if comm.rank == root else None
        return _distributed_mesh(comm, payload, domain, root)[0]
    return dolfinx.mesh.create_mesh(comm, c, domain, x)


def point_segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances (N, M) from points (N, d) to segments [a_j, b_j] (M, d); any dimension."""
    ab = b - a  # (M, d)
    ap = points[:, None, :] - a[None, :, :]  # (N, M, d)
    L2 = np.einsum("md,md->m", ab, ab)
    t = np.clip(np.einsum("nmd,md->nm", ap, ab) / np.where(L2 > 0, L2, 1.0), 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(points[:, None, :] - closest, axis=-1)


def boundary_facets(msh: dolfinx.mesh.Mesh) -> np.ndarray:
    """Local indices of the exterior facets of ``msh``."""
    tdim = msh.topology.dim
    msh.topology.create_connectivity(tdim - 1, tdim)
    return dolfinx.mesh.exterior_facet_indices(msh.topology)


def tag_facets_by_segments(
    msh: dolfinx.mesh.Mesh,
    segments: npt.ArrayLike,
    values: Sequence[int],
    tol: float,
    default: int | None = None,
) -> dolfinx.mesh.MeshTags:
    """Colour each exterior facet with the value of the segment both its vertices lie on.

    ``segments`` is (M, 2, gdim). A facet whose vertices are all within ``tol`` of segment j
    gets ``values[j]`` (the first such j); facets on no segment get ``default`` or are left
    untagged when ``default`` is None.
    """
    seg = np.asarray(segments, dtype=np.float64)
    vals = np.asarray(values, dtype=np.int32)
    if seg.ndim != 3 or seg.shape[1] != 2 or len(vals) != len(seg):
        raise ValueError("segments must be (M, 2, gdim) with one value per segment")
    tdim = msh.topology.dim
    facets = boundary_facets(msh)
    gdim = msh.geometry.dim
    nodes = dolfinx.mesh.entities_to_geometry(msh, tdim - 1, facets)  # (nf, tdim)
    fx = msh.geometry.x[nodes][..., :gdim]  # (nf, tdim, gdim)
    d = point_segment_distance(fx.reshape(-1, gdim), seg[:, 0, :gdim], seg[:, 1, :gdim])
    on = (d.reshape(len(facets), tdim, len(seg)) <= tol).all(axis=1)  # (nf, M)
    hit = on.any(axis=1)
    tag = np.where(hit, vals[np.argmax(on, axis=1)], -1 if default is None else default)
    keep = tag >= 0
    order = np.argsort(facets[keep])
    return dolfinx.mesh.meshtags(
        msh, tdim - 1, facets[keep][order].astype(np.int32), tag[keep][order].astype(np.int32)
    )


def create_mesh_with_facet_tags(
    comm: MPI.Comm,
    points: np.ndarray | None,
    cells: np.ndarray | None,
    edges: np.ndarray | None,
    values: np.ndarray | None,
    root: int = 0,
) -> tuple[dolfinx.mesh.Mesh, dolfinx.mesh.MeshTags]:
    """``create_mesh`` plus facet tags given on rank ``root`` as vertex pairs (indices into
    ``points``) and their values. On several ranks each part carries the tags of its cells'
    edges (triangles; otherwise dolfinx sends each tag to the rank owning its facet)."""
    import dolfinx.graph
    import dolfinx.io

    x, c, domain, all_used = _checked_arrays(comm, points, cells, root)
    if comm.rank == root:
        ent = np.ascontiguousarray(edges, dtype=np.int64)
        val = np.ascontiguousarray(values, dtype=np.int32)
    else:
        ent = np.empty((0, c.shape[1] - 1), dtype=np.int64)
        val = np.empty(0, dtype=np.int32)
    if all_used and comm.size > 1 and c.shape[1] == 3:
        # each rank gets the tagged edges of its own cells with its part: no search
        payload = None
        if comm.rank == root:
            payload = _partition(x, c, comm.size, ent)
            for d in payload:
                d["edge_values"] = val[d["edge_rows"]]
        msh, d = _distributed_mesh(comm, payload, domain, root)
        msh.topology.create_connectivity(1, 2)
        return msh, _facet_tags_local(msh, d["edges"], d["edge_values"])
    if all_used and comm.size == 1:
        msh = _serial_mesh(comm, x, c, domain)
    else:
        msh = dolfinx.mesh.create_mesh(comm, c, domain, x)
    tdim = msh.topology.dim
    msh.topology.create_connectivity(tdim - 1, tdim)
    if comm.size == 1:  # input point i is node rank[i]: nothing to send
        rank = np.empty(msh.geometry.x.shape[0], dtype=np.int64)
        rank[msh.geometry.input_global_indices] = np.arange(len(rank))
        return msh, _facet_tags_local(msh, rank[ent], val)
    local_ent, local_val = dolfinx.io.distribute_entity_data(msh, tdim - 1, ent, val)
    tags = dolfinx.mesh.meshtags_from_entities(
        msh, tdim - 1, dolfinx.graph.adjacencylist(local_ent), local_val.astype(np.int32)
    )
    return msh, tags


def _facet_tags_local(
    msh: dolfinx.mesh.Mesh, nodes: np.ndarray, values: np.ndarray
) -> dolfinx.mesh.MeshTags:
    """Facet tags of a P1 mesh (this rank's part) from facets given by their local geometry
    nodes: each
    facet is found by its sorted vertex tuple among all facets (one sort; 15 ms at 2e5
    cells against 90 ms for ``meshtags_from_entities``). Raises if a facet is not one of
    the mesh's."""
    tdim = msh.topology.dim
    nv = tdim  # vertices of a facet of a simplex
    c2v = msh.topology.connectivity(tdim, 0).array
    vertex_of_node = np.empty(msh.geometry.x.shape[0], dtype=np.int64)
    vertex_of_node[msh.geometry.dofmaps[0].ravel()] = c2v
    msh.topology.create_connectivity(tdim - 1, 0)
    f2v = np.sort(msh.topology.connectivity(tdim - 1, 0).array.reshape(-1, nv), axis=1)
    want = np.sort(vertex_of_node[np.asarray(nodes, dtype=np.int64).reshape(-1, nv)], axis=1)
    n = int(c2v.max()) + 1 if c2v.size else 1
    key = np.zeros(len(f2v), dtype=np.int64)
    wkey = np.zeros(len(want), dtype=np.int64)
    for k in range(nv):  # mixed-radix key of the sorted tuple (n^3 < 2^63 up to 2e6 vertices)
        key = key * n + f2v[:, k]
        wkey = wkey * n + want[:, k]
    order = np.argsort(key)
    pos = np.searchsorted(key, wkey, sorter=order)
    pos = np.minimum(pos, len(key) - 1)
    found = order[pos]
    if len(wkey) and not np.array_equal(key[found], wkey):
        raise ValueError("a tagged facet is not a facet of the mesh")
    srt = np.argsort(found, kind="stable")
    facets, vals = found[srt].astype(np.int32), np.asarray(values, dtype=np.int32)[srt]
    if len(facets) > 1 and not (np.diff(facets) > 0).all():
        raise ValueError("a facet is tagged twice")
    return dolfinx.mesh.meshtags(msh, tdim - 1, facets, vals)


class ParticleMap:
    """Moves nodal values between particle arrays on rank ``root`` and P1 Functions.

    ``used[i]`` is the particle behind input point i of ``create_mesh`` (held on ``root``).
    Built once per mesh; each transfer is one scatter or gather of the values.
    """

    def __init__(self, V: dolfinx.fem.FunctionSpace, used: np.ndarray | None, root: int = 0):

        msh = V.mesh
        self.comm, self.root = msh.comm, root
        self.bs = V.dofmap.index_map_bs
        inp = np.asarray(msh.geometry.input_global_indices, dtype=np.int64)
        n_dofs = V.dofmap.index_map.size_local + V.dofmap.index_map.num_ghosts
        self.n_owned = V.dofmap.index_map.size_local
        dof_input = np.empty(n_dofs, dtype=np.int64)
        dof_input[node_to_dof(V)] = inp
        self.dof_input = dof_input
        all_inputs = self.comm.gather(dof_input, root=root)
        if self.comm.rank == root:
            self._particles = [np.asarray(used)[d] for d in all_inputs]

    def to_function(self, values: np.ndarray | None, f: dolfinx.fem.Function) -> None:
        """Set f from per-particle values (N, bs) or (N,) given on ``root``."""
        if self.comm.rank == self.root:
            v = np.asarray(values).reshape(len(values), -1)
            parts = [v[p] for p in self._particles]
        else:
            parts = None
        mine = self.comm.scatter(parts, root=self.root)
        f.x.array[:] = mine.ravel()

    def to_functions(self, values: list[np.ndarray] | None, fs: list[dolfinx.fem.Function]) -> None:
        """``to_function`` of several per-particle arrays (given on ``root``) in one scatter."""
        if self.comm.rank == self.root:
            vs = [np.asarray(v).reshape(len(v), -1) for v in values]
            parts = [[v[p] for v in vs] for p in self._particles]
        else:
            parts = None
        # one rank: nothing to send (a scatter would pickle the arrays)
        mine = parts[0] if self.comm.size == 1 else self.comm.scatter(parts, root=self.root)
        for m, f in zip(mine, fs):
            f.x.array[:] = m.ravel()

    def from_function(self, f: dolfinx.fem.Function, out: np.ndarray | None) -> None:
        """Write the owned nodal values of f into ``out`` (N, bs) or (N,) on ``root``."""
        vals = f.x.array.reshape(-1, self.bs)[: self.n_owned]
        parts = self.comm.gather(vals, root=self.root)
        if self.comm.rank == self.root:
            o = out.reshape(len(out), -1)
            for p, v in zip(self._particles, parts):
                o[p[: len(v)]] = v


def boundary_edge_dofs(msh: dolfinx.mesh.Mesh, Q: dolfinx.fem.FunctionSpace) -> np.ndarray:
    """This rank's exterior facets as pairs (triples in 3D) of the P1 space ``Q``'s local
    dofs."""
    tdim = msh.topology.dim
    msh.topology.create_connectivity(tdim - 1, tdim)
    facets = dolfinx.mesh.exterior_facet_indices(msh.topology)
    nodes = dolfinx.mesh.entities_to_geometry(msh, tdim - 1, facets)
    return node_to_dof(Q)[nodes]
