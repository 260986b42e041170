"""The remesher spread over ranks gives the serial remesher's mesh.

The kernel tests run the ranks' parts one after the other in one process (any number of
parts); the ``mpi`` tests run them on the ranks of ``mpiexec`` (2 in ``make test``, 3 in
``make test-mpi3``) with the halo sent through DMSwarm and the mesh built by dolfinx.
"""

from mpi4py import MPI

import dolfinx
import numpy as np
import pytest
import ufl

from pfemdem_fenicsx.pfem import alpha_shape
from pfemdem_fenicsx.pfem.decomposition import Decomposition, bisect, halo, owners, whole
from pfemdem_fenicsx.pfem.distributed import (
    JITTER,
    PartMap,
    adapt_part,
    halo_width,
    jitter,
    part_mesh,
    triangulate_distributed,
    triangulate_part,
    update_halo,
)
from pfemdem_fenicsx.pfem.mesh import create_mesh_with_facet_tags
from pfemdem_fenicsx.pfem.migration import send_rows
from pfemdem_fenicsx.pfem.remesh import (
    RemeshSettings,
    insertion_pairs,
    protection,
    removal_mask,
    size_field,
    triangulate,
)
from pfemdem_fenicsx.pfem.walls import Wall, WallSet
from pfemdem_fenicsx.tags import Boundary as B

TANK = WallSet([Wall("tank", [[0.0, 1.0], [0.0, 0.0], [2.0, 0.0], [2.0, 1.0]])])
S = RemeshSettings(h_min=0.01, h_max=0.04)


def cloud(kind: str, seed: int = 1):
    """Particles (x, h, ids) in the tank: ``random``, a water column of scattered points in
    two pieces (a column and a drop in the air) with a size field from its top; ``lattice``,
    the same plus a block of points on a square lattice (cocircular fours)."""
    rng = np.random.default_rng(seed)
    column = rng.random((6000, 2)) * [0.8, 0.4]
    drop = np.array([1.4, 0.7]) + 0.08 * (rng.random((300, 2)) - 0.5)
    x = [column, drop]
    if kind == "lattice":
        g = np.arange(0.0, 0.2, 0.01)
        gx, gy = np.meshgrid(g + 1.2, g + 0.005)
        x.append(np.column_stack([gx.ravel(), gy.ravel()]))
    x = np.concatenate(x)
    top = np.column_stack([np.linspace(0, 0.8, 81), np.full(81, 0.4)])
    h = size_field(x, top, S)
    ids = (rng.permutation(len(x)) * 3 + 7).astype(np.int64)  # ids are not positions
    return x, h, ids


def strips(cuts) -> Decomposition:
    p = len(cuts) + 1
    lo, hi = np.full((p, 2), -np.inf), np.full((p, 2), np.inf)
    lo[1:, 0], hi[:-1, 0] = cuts, cuts
    return Decomposition(lo, hi)


def cell_set(cells, ids):
    return {tuple(t) for t in np.sort(ids[cells], axis=1)}


def edge_set(edges, colours, ids):
    return {(int(a), int(b), int(c)) for (a, b), c in zip(ids[edges], colours)}


def parts_in_turn(x, h, ids, dec, walls, s):
    """Every part of ``dec`` triangulated from its own points and its halo, in cloud
    numbering: the union of the cells, of the boundary edges and of their colours."""
    own = owners(dec, x)
    rows, ranks = halo(dec, x, halo_width(s))
    cells, edges, colours = [], [], []
    for r in range(dec.size):
        mine = np.flatnonzero(own == r)
        loc = np.concatenate([mine, rows[ranks == r]])
        pt = triangulate_part(x[loc], h[loc], ids[loc], len(mine), walls, s)
        cells.append(loc[pt.cells])
        edges.append(loc[pt.edges])
        colours.append(pt.colours)
    return np.concatenate(cells), np.concatenate(edges), np.concatenate(colours)


# cuts: 2, 3 and 4 parts; the last puts a part where no particle is (0.9 < x < 1.3)
@pytest.mark.parametrize("cuts", [[0.4], [0.3, 1.1], [0.2, 0.55, 0.9, 1.3]])
def test_the_parts_make_the_serial_alpha_shape(cuts):
    """A cloud in general position: the union of the parts' elements is the serial alpha
    shape, element for element, each once; so are the boundary edges with their colours."""
    x, h, ids = cloud("random")
    serial = triangulate(x, h, TANK, S)
    cells, edges, colours = parts_in_turn(x, h, ids, strips(cuts), TANK, S)
    assert len(cells) == len(serial.cells)  # no element twice
    assert cell_set(cells, ids) == cell_set(serial.cells, ids)
    assert len(edges) == len(serial.edges)
    assert edge_set(edges, colours, ids) == edge_set(serial.edges, serial.colours, ids)
    assert alpha_shape.n_regions(cells, len(x)) == 2  # the column and the drop


def test_the_parts_adapt_as_the_whole_cloud():
    """Each part inserts and removes what the serial adaptation does on the whole cloud (ties
    broken by id): the union of the parts' kept particles and of their new midpoints (as the
    pairs of ids they split) are the serial ones, each once."""
    x, h, ids = cloud("random")
    tri = triangulate(x, h, TANK, S)
    shrunk = 0.4 * h  # a finer size field than the mesh's: insertions, and removals too
    shrunk[x[:, 1] < 0.2] = 2.5 * h[x[:, 1] < 0.2]
    protected = protection(tri.cells, tri.edges, tri.free_surface_nodes, len(x))
    keep_ref = set(ids[~removal_mask(x, tri.cells, shrunk, S, protected, key=ids)].tolist())
    pairs_ref = {tuple(p) for p in np.sort(ids[insertion_pairs(x, tri.cells, shrunk, S, TANK)], 1)}
    # measured: 298 midpoints and 1297 removals of 6300 particles
    assert len(pairs_ref) > 50 and len(keep_ref) < len(x) - 50
    dec = strips([0.3, 1.1])
    own = owners(dec, x)
    rows, ranks = halo(dec, x, halo_width(S))
    kept_all, pairs_all = [], []
    for r in range(dec.size):
        mine = np.flatnonzero(own == r)
        loc = np.concatenate([mine, rows[ranks == r]])
        part = triangulate_part(x[loc], h[loc], ids[loc], len(mine), TANK, S)
        fields = {"u": x[loc] * 2.0}
        kept, new_x, new_f, pairs = adapt_part(x[loc], fields, shrunk[loc], ids[loc], len(mine),
                                               part.near, protected[loc], S, TANK)  # fmt: skip
        assert np.allclose(new_f["u"], 2.0 * new_x)  # fields interpolated on the split edge
        kept_all += ids[loc[kept]].tolist()
        pairs_all += [tuple(p) for p in np.sort(ids[loc[pairs]], axis=1)]
    assert len(kept_all) == len(keep_ref) and set(kept_all) == keep_ref
    assert len(pairs_all) == len(pairs_ref) and set(pairs_all) == pairs_ref


def test_a_lattice_is_cut_alike_on_every_part():
    """Cocircular points: the parts' union is the serial triangulation of the jittered
    positions (the same whatever the parts), with the unjittered serial outline and area."""
    x, h, ids = cloud("lattice")
    jittered = x + JITTER * S.h_min * jitter(ids, 2)
    serial = triangulate(jittered, h, TANK, S)
    plain = triangulate(x, h, TANK, S)
    for cuts in ([0.4], [0.3, 1.25, 1.3]):  # the second cuts through the lattice
        cells, edges, colours = parts_in_turn(x, h, ids, strips(cuts), TANK, S)
        assert cell_set(cells, ids) == cell_set(serial.cells, ids)
        assert len(cells) == len(serial.cells)
        assert edge_set(edges, colours, ids) == edge_set(plain.edges, plain.colours, ids)
        area = alpha_shape.signed_areas(x, cells).sum()
        assert area == pytest.approx(alpha_shape.signed_areas(x, plain.cells).sum(), rel=1e-12)


def test_jitter_depends_on_the_id_alone():
    ids = np.array([5, 17, 5, 2**40], dtype=np.int64)
    j = jitter(ids, 3)
    assert j.shape == (4, 3) and np.all(np.abs(j) <= 0.5)
    assert np.array_equal(j[0], j[2]) and not np.array_equal(j[0], j[1])
    assert abs(jitter(np.arange(20000), 2).mean()) < 0.01  # centred


def test_halo_is_every_other_box_within_the_width():
    rng = np.random.default_rng(3)
    x = rng.random((2000, 2)) * [2.0, 1.0]
    dec = strips([0.5, 1.0, 1.5])
    own = owners(dec, x)
    assert np.array_equal(own, np.searchsorted([0.5, 1.0, 1.5], x[:, 0], side="right"))
    rows, ranks = halo(dec, x, 0.1)
    got = set(zip(rows.tolist(), ranks.tolist()))
    edges = np.array([0.5, 1.0, 1.5])
    want = {(i, r) for i in range(len(x)) for r in range(4) if r != own[i]
            and np.maximum(np.maximum(np.r_[-np.inf, edges][r] - x[i, 0],
                                      x[i, 0] - np.r_[edges, np.inf][r]), 0) <= 0.1}  # fmt: skip
    assert got == want
    assert np.array_equal(owners(whole(2), x), np.zeros(len(x)))


def test_bisection_on_one_rank_is_all_of_space():
    dec = bisect(MPI.COMM_SELF, np.random.default_rng(0).random((10, 2)))
    assert dec.size == 1 and np.isinf(dec.lo).all() and np.isinf(dec.hi).all()


# -- on the ranks of mpiexec -----------------------------------------------------------------
def spread(comm, x, h, ids, cost=None):
    """Rank 0's cloud bisected over the ranks and sent to its owners: each rank's (x, h, ids)
    and the decomposition."""
    mine = slice(None) if comm.rank == 0 else slice(0, 0)
    dec = bisect(comm, x[mine], None if cost is None else cost[mine])
    got = send_rows(comm, dec.owners(x[mine]), {"x": x[mine], "h": h[mine], "ids": ids[mine]})
    return got["x"], got["h"], got["ids"], dec


@pytest.mark.mpi
def test_bisection_balances_the_cost():
    """Equal cost per rank to one point's cost, with costs that double across the cloud."""
    comm = MPI.COMM_WORLD
    rng = np.random.default_rng(comm.rank)
    x = rng.random((5000, 2)) * [3.0, 1.0]
    cost = 1.0 + x[:, 0] / 3.0
    dec = bisect(comm, x, cost)
    own = dec.owners(x)
    per_rank = comm.allreduce(np.bincount(own, cost, minlength=comm.size))
    assert np.allclose(per_rank, per_rank.mean(), atol=2.0)
    # the boxes tile the plane: every point has exactly one
    inside = [((x >= dec.lo[r]) & (x < dec.hi[r])).all(axis=1) for r in range(comm.size)]
    assert (np.sum(inside, axis=0) == 1).all()


@pytest.mark.mpi
def test_send_rows_delivers_every_row_once():
    comm = MPI.COMM_WORLD
    n = 1000 + 17 * comm.rank
    ids = comm.rank * 10**6 + np.arange(n, dtype=np.int64)
    dest = (ids * 7919) % comm.size
    vec = np.column_stack([ids * 0.5, -ids * 1.0])
    got = send_rows(comm, dest, {"ids": ids, "vec": vec})
    assert got["ids"].dtype == np.int64 and got["vec"].shape[1] == 2
    assert np.all((got["ids"] * 7919) % comm.size == comm.rank)
    assert np.array_equal(got["vec"], np.column_stack([got["ids"] * 0.5, -got["ids"] * 1.0]))
    assert comm.allreduce(len(got["ids"])) == comm.allreduce(n)
    # every row to rank 0: the others receive none
    total = comm.allreduce(n)
    got = send_rows(comm, np.zeros(n, dtype=int), {"ids": ids, "vec": vec})
    assert len(got["ids"]) == (total if comm.rank == 0 else 0)
    assert got["vec"].shape == (len(got["ids"]), 2)


@pytest.mark.mpi
@pytest.mark.parametrize("kind", ["random", "lattice"])
def test_the_ranks_make_the_serial_mesh(kind):
    """On the ranks: the union of the parts is the serial alpha shape (of the jittered
    cloud for the lattice), every element once; the distributed dolfinx mesh has the serial
    mesh's area, boundary length and second moment to round-off; and the ranks' shares of
    the elements are within 25% of each other's (the cost the bisection balances is the
    particle count)."""
    comm = MPI.COMM_WORLD
    x0, h0, ids0 = cloud(kind)
    x, h, ids, dec = spread(comm, x0, h0, ids0)
    part, halo_ = triangulate_distributed(comm, dec, x, h, ids, TANK, S)
    local = np.concatenate([ids, halo_.ids])
    cells = comm.gather(np.sort(local[part.cells], axis=1), root=0)
    edges = comm.gather((local[part.edges], part.colours), root=0)
    if comm.rank == 0:
        xs = x0 + JITTER * S.h_min * jitter(ids0, 2) if kind == "lattice" else x0
        serial = triangulate(xs, h0, TANK, S)
        got = np.concatenate(cells)
        assert len(got) == len(serial.cells)
        assert {tuple(t) for t in got} == cell_set(serial.cells, ids0)
        e = np.concatenate([a for a, _ in edges])
        c = np.concatenate([b for _, b in edges])
        assert {(int(a), int(b), int(k)) for (a, b), k in zip(e, c)} == edge_set(
            serial.edges, serial.colours, ids0
        )
    msh, ft = part_mesh(comm, part, x, halo_)
    plain = triangulate(x0, h0, TANK, S)
    ref, ref_ft = create_mesh_with_facet_tags(MPI.COMM_SELF, x0, plain.cells, plain.edges,
                                              plain.colours)  # fmt: skip

    def integrals(m, tags, c):
        X = ufl.SpatialCoordinate(m)
        ds = ufl.Measure("ds", domain=m, subdomain_data=tags)
        forms = [1.0 * ufl.dx(domain=m), 1.0 * ds, (X[0] ** 2 + X[1]) * ufl.dx,
                 X[1] * ds(int(B.WALL)), X[0] * ds(int(B.FREE_SURFACE))]  # fmt: skip
        return [c.allreduce(dolfinx.fem.assemble_scalar(dolfinx.fem.form(f))) for f in forms]

    assert integrals(msh, ft, comm) == pytest.approx(
        integrals(ref, ref_ft, MPI.COMM_SELF), rel=1e-12
    )
    n_cells = comm.allgather(msh.topology.index_map(2).size_local)
    assert max(n_cells) <= 1.25 * min(n_cells)


@pytest.mark.mpi
def test_particle_values_go_to_the_mesh_and_back():
    """A linear field given on each rank's own particles: on the mesh's dofs (the halo's
    values sent by their owners) it is the field at the dofs' coordinates; taken back from
    the Function, every particle in an element gets its value again, whichever rank's mesh
    holds its node."""
    comm = MPI.COMM_WORLD
    x0, h0, ids0 = cloud("random")
    x, h, ids, dec = spread(comm, x0, h0, ids0)
    part, halo_ = triangulate_distributed(comm, dec, x, h, ids, TANK, S)
    msh, _ = part_mesh(comm, part, x, halo_)
    V = dolfinx.fem.functionspace(msh, ("Lagrange", 1, (2,)))
    field = lambda p: np.column_stack([1 + 2 * p[:, 0] - p[:, 1], 3 * p[:, 1]])  # noqa: E731
    own = field(x)
    local = np.concatenate([own, update_halo(comm, halo_, ids, own)])
    assert np.array_equal(local[len(x) :], field(halo_.x))
    m = PartMap(V, ids, halo_)
    f = dolfinx.fem.Function(V)
    m.to_function(local, f)
    dof_x = V.tabulate_dof_coordinates()[:, :2]
    assert np.allclose(f.x.array.reshape(-1, 2), field(dof_x), rtol=0, atol=1e-12)
    back = np.full_like(own, np.nan)
    m.from_function(f, back)
    in_mesh = comm.allreduce(np.unique(np.concatenate([ids, halo_.ids])[part.cells]).tolist())
    used = np.isin(ids, np.unique(in_mesh))
    assert np.array_equal(back[used], own[used]) and np.isnan(back[~used]).all()
