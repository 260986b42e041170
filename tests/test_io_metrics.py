"""Outputs and diagnostics: VTU files read back, exact P1 integrals, timers."""

from mpi4py import MPI

import dolfinx
import numpy as np
import pytest

from pfemdem_fenicsx.fluid import metrics
from pfemdem_fenicsx.io import CSVWriter, PVDWriter, read_csv
from pfemdem_fenicsx.pfem.polygons import rectangle_mesh
from pfemdem_fenicsx.tags import Boundary as B
from pfemdem_fenicsx.timing import STAGES, StageTimer


def linear_fields(comm):
    msh, ft = rectangle_mesh(comm, [0, 0], [2, 1], [8, 4], [B.WALL, B.WALL, B.FREE_SURFACE, B.WALL])
    V = dolfinx.fem.functionspace(msh, ("Lagrange", 1, (2,)))
    Q = dolfinx.fem.functionspace(msh, ("Lagrange", 1))
    u = dolfinx.fem.Function(V, name="velocity")
    u.interpolate(lambda x: np.vstack([1 + x[0], 2 * x[1]]))
    p = dolfinx.fem.Function(Q, name="pressure")
    p.interpolate(lambda x: 3 * x[0] - x[1])
    return msh, ft, u, p


@pytest.mark.mpi
def test_exact_p1_integrals():
    msh, _, u, p = linear_fields(MPI.COMM_WORLD)
    assert metrics.fluid_area(msh) == pytest.approx(2.0, rel=1e-13)
    # int_0^2 int_0^1 (1 + x)^2 + 4 y^2 = 26/3 + 8/3 = 34/3; KE = rho/2 of that
    assert metrics.kinetic_energy(u, 2.0) == pytest.approx(34.0 / 3.0, rel=1e-12)
    assert metrics.integral(p) == pytest.approx(6.0 - 1.0, rel=1e-12)
    # -int rho g . x with g = (1, -10): rho (10 int y - int x) = 2 (10 * 1 - 2) = 16
    assert metrics.potential_energy(msh, 2.0, [1.0, -10.0]) == pytest.approx(16.0, rel=1e-12)
    assert metrics.max_abs(u) == pytest.approx(np.hypot(3.0, 2.0), rel=1e-12)
    assert metrics.extrema(p) == pytest.approx((-1.0, 6.0))
    assert metrics.sizes(msh) == (9 * 5 + 8 * 4, 4 * 8 * 4)


@pytest.mark.mpi
def test_vtu_pvd_read_back(tmp_path):
    pv = pytest.importorskip("pyvista")
    comm = MPI.COMM_WORLD
    out = comm.bcast(tmp_path, root=0)
    msh, ft, u, p = linear_fields(comm)
    w = PVDWriter(out, "fluid", comm)
    w.write(0.0, msh, [u, p], ft)
    w.write(0.5, msh, [u, p], ft)
    if comm.rank != 0:
        return
    grid = pv.read(out / "fluid_00001.vtu")
    tri = grid.extract_cells(np.flatnonzero(grid.celltypes == 5))
    assert tri.n_cells == 128
    pts, pres = grid.points, grid.point_data["pressure"]
    assert np.allclose(pres, 3 * pts[:, 0] - pts[:, 1])  # fields sit on the right nodes
    vel = grid.point_data["velocity"]
    assert np.allclose(vel[:, 0], 1 + pts[:, 0]) and np.allclose(vel[:, 2], 0)
    edges = grid.celltypes == 3  # boundary edges, coloured
    assert edges.sum() == 2 * (8 + 4)
    colours = grid.cell_data["boundary"][edges]
    assert set(colours) == {int(B.WALL), int(B.FREE_SURFACE)}
    assert (colours == B.FREE_SURFACE).sum() == 8
    series = pv.get_reader(out / "fluid.pvd")
    assert list(series.time_values) == [0.0, 0.5]


def test_csv_writer_header_is_fixed(tmp_path):
    w = CSVWriter(tmp_path / "m.csv", MPI.COMM_SELF)
    w.write({"t": 0.0, "x": 1})
    w.write({"t": 0.5, "x": 2})
    with pytest.raises(ValueError, match="differ"):
        w.write({"t": 1.0})
    w.close()
    m = read_csv(tmp_path / "m.csv")
    assert m["t"].tolist() == [0.0, 0.5] and m["x"].tolist() == [1.0, 2.0]


def test_stage_timer(tmp_path):
    timer = StageTimer()
    with timer("solve"):
        sum(range(1000))
    with timer("solve"):
        pass
    timer.add("remesh", 0.25)
    assert timer.calls["solve"] == 2 and timer.totals["remesh"] == 0.25
    timer.write_csv(tmp_path / "t.csv")
    t = read_csv(tmp_path / "t.csv")
    assert list(t["stage"][:9]) == list(STAGES)
    assert "share" in timer.table()


def test_serial_mesh_keeps_the_input_numbering():
    """On one rank ``mesh.create_mesh`` builds the dolfinx mesh itself, in a Morton order: the
    nodes are the input points (x[input_global_indices]), each cell is an input cell
    (original_cell_index) with the same vertices, the area and a P1 integral are those of
    dolfinx's own create_mesh; with a point in no cell it leaves the point out, as dolfinx
    does."""
    import basix.ufl
    import ufl

    from pfemdem_fenicsx.pfem import alpha_shape
    from pfemdem_fenicsx.pfem.mesh import create_mesh

    comm = MPI.COMM_SELF
    rng = np.random.default_rng(3)
    x = rng.random((400, 2))
    cells = alpha_shape.orient(x, alpha_shape.delaunay(x))
    msh = create_mesh(comm, x, cells)
    inp = msh.geometry.input_global_indices
    assert np.array_equal(msh.geometry.x[:, :2], x[inp])
    local = msh.geometry.dofmaps[0]
    orig = msh.topology.original_cell_index
    assert np.array_equal(np.sort(inp[local], axis=1), np.sort(cells[orig], axis=1))
    domain = ufl.Mesh(basix.ufl.element("Lagrange", "triangle", 1, shape=(2,)))
    ref = dolfinx.mesh.create_mesh(comm, cells, domain, x)
    for m in (msh, ref):
        m.topology.create_connectivity(1, 2)
    integral = [
        dolfinx.fem.assemble_scalar(
            dolfinx.fem.form((1 + ufl.SpatialCoordinate(m)[0] ** 2) * ufl.dx(domain=m))
        )
        for m in (msh, ref)
    ]
    assert integral[0] == pytest.approx(integral[1], rel=1e-13)
    assert metrics.fluid_area(msh) == pytest.approx(metrics.fluid_area(ref), rel=1e-13)
    lonely = create_mesh(comm, np.vstack([x, [[5.0, 5.0]]]), cells)
    assert lonely.geometry.x.shape[0] == len(x)


def test_polygon_mesh_size_does_not_depend_on_an_earlier_graded_mesh():
    """gmsh options outlive a model while gmsh stays initialised (the gmsh triangulator keeps
    it so): a uniform polygon mesh made after a graded one must still honour its size h.
    Before the fix it came out as 4 triangles, the graded call having switched off the point
    sizes."""
    import gmsh

    from pfemdem_fenicsx.pfem.polygons import polygon_points_cells

    square = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]
    started = gmsh.isInitialized()
    if not started:
        gmsh.initialize(interruptible=False)
    try:
        before, _ = polygon_points_cells(square, 0.1)
        polygon_points_cells(square, 0.02, refine_edges=[2], h_max=0.2)  # graded
        after, cells = polygon_points_cells(square, 0.1)
    finally:
        if not started:
            gmsh.finalize()
    # about 2 / (sqrt(3) / 2 h^2) ~ 130 nodes for h = 0.1 on the unit square, as before
    assert len(after) == len(before) and len(cells) > 150


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="the one-rank facet search")
def test_serial_facet_tags_equal_dolfinx_meshtags_from_entities():
    """Every edge of a Delaunay mesh tagged, given in random order and orientation: the
    direct search finds the facets dolfinx finds; an edge that is no facet is refused."""
    import dolfinx.graph
    from scipy.spatial import Delaunay

    from pfemdem_fenicsx.pfem.mesh import _facet_tags_local, create_mesh

    rng = np.random.default_rng(3)
    pts = rng.random((400, 2))
    tri = Delaunay(pts).simplices
    msh = create_mesh(MPI.COMM_SELF, pts, tri)
    msh.topology.create_connectivity(1, 2)
    node = np.empty(len(pts), dtype=np.int64)
    node[msh.geometry.input_global_indices] = np.arange(len(pts))
    e = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    e = np.unique(e, axis=0)
    e = e[rng.permutation(len(e))]
    e[::2] = e[::2, ::-1]
    vals = rng.integers(1, 9, len(e)).astype(np.int32)
    theirs = dolfinx.mesh.meshtags_from_entities(
        msh, 1, dolfinx.graph.adjacencylist(node[e].astype(np.int32)), vals
    )
    ours = _facet_tags_local(msh, node[e], vals)
    assert len(ours.indices) == msh.topology.index_map(1).size_local
    assert np.array_equal(ours.indices, theirs.indices)
    assert np.array_equal(ours.values, theirs.values)
    far = np.array([[e[0, 0], e[0, 0]]])  # a degenerate pair is no facet
    with pytest.raises(ValueError, match="not a facet"):
        _facet_tags_local(msh, node[far], vals[:1])


@pytest.mark.mpi
def test_distributed_mesh_is_the_input_mesh_on_every_rank():
    """On several ranks ``mesh.create_mesh_with_facet_tags`` splits the mesh itself: every
    input point is a node owned by exactly one rank (x = points[input_global_indices], ghosts
    included), every input cell is on exactly one rank with its vertices, the area, a P1
    integral and the exterior boundary are dolfinx's own create_mesh's, and every tagged
    edge is found once with its value, on the rank of its cell."""
    import basix.ufl
    import ufl

    from pfemdem_fenicsx.pfem import alpha_shape
    from pfemdem_fenicsx.pfem.mesh import create_mesh_with_facet_tags

    comm = MPI.COMM_WORLD
    rng = np.random.default_rng(5)
    x = rng.random((3000, 2))
    cells = alpha_shape.orient(x, alpha_shape.delaunay(x))
    edges, _ = alpha_shape.boundary_edges(cells)
    vals = rng.integers(1, 4, len(edges)).astype(np.int32)
    root = comm.rank == 0
    msh, tags = create_mesh_with_facet_tags(
        comm, x if root else None, cells if root else None, edges if root else None,
        vals if root else None,
    )  # fmt: skip
    inp = msh.geometry.input_global_indices
    assert np.array_equal(msh.geometry.x[:, :2], x[inp])
    n_owned = msh.topology.index_map(0).size_local
    owned = np.concatenate(comm.allgather(inp[:n_owned]))
    assert np.array_equal(np.sort(owned), np.arange(len(x)))
    local = msh.geometry.dofmaps[0]
    orig = msh.topology.original_cell_index
    assert np.array_equal(np.sort(inp[local], axis=1), np.sort(cells[orig], axis=1))
    assert np.array_equal(np.sort(np.concatenate(comm.allgather(orig))), np.arange(len(cells)))
    domain = ufl.Mesh(basix.ufl.element("Lagrange", "triangle", 1, shape=(2,)))
    ref = dolfinx.mesh.create_mesh(comm, cells if root else np.empty((0, 3), np.int64), domain,
                                   x if root else np.empty((0, 2)))  # fmt: skip
    for m in (msh, ref):
        m.topology.create_connectivity(1, 2)
    f = [(1 + ufl.SpatialCoordinate(m)[0] ** 2) * ufl.dx(domain=m) for m in (msh, ref)]
    val = [comm.allreduce(dolfinx.fem.assemble_scalar(dolfinx.fem.form(g))) for g in f]
    assert val[0] == pytest.approx(val[1], rel=1e-13)
    ext = [comm.allreduce(len(dolfinx.mesh.exterior_facet_indices(m.topology))) for m in (msh, ref)]
    assert ext[0] == ext[1] == len(edges)
    # every tag once, with its value: the tagged facets' vertex pairs are the input edges
    msh.topology.create_connectivity(1, 0)
    f2v = msh.topology.connectivity(1, 0)
    c2v = msh.topology.connectivity(2, 0).array
    node_of_vertex = np.empty(len(inp), dtype=np.int64)
    node_of_vertex[c2v] = local.ravel()
    got = [
        (tuple(sorted(inp[node_of_vertex[f2v.links(k)]])), v)
        for k, v in zip(tags.indices, tags.values)
    ]
    got = sorted(g for part in comm.allgather(got) for g in part)
    want = sorted((tuple(sorted(e)), int(v)) for e, v in zip(edges.tolist(), vals))
    assert got == want


def test_the_pngs_of_a_run_share_one_view(tmp_path):
    """Every PNG of a PFEM run has the same view (the first frame's fluid and grains, widened
    to the walls' span): the same image size from the first frame to the last, while the
    water spreads along the tank."""
    from pathlib import Path

    from mpi4py import MPI

    from matplotlib.image import imread

    from pfemdem_fenicsx.case import load_case
    from pfemdem_fenicsx.run.loop import run_case

    demo = Path(__file__).resolve().parents[1] / "cases" / "demo.toml"
    case = load_case(demo, ["time.end=0.1", "output.every=40", "output.vtk=false",
                            "output.progress_every=0"])  # fmt: skip
    run_case(case, tmp_path / "out", MPI.COMM_SELF)
    shapes = {imread(p).shape for p in sorted((tmp_path / "out").glob("snapshot_*.png"))}
    assert len(list((tmp_path / "out").glob("snapshot_*.png"))) >= 3 and len(shapes) == 1
