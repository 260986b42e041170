"""Delaunay, eq (19) alpha filter, boundary edges and element quality on known point sets."""

import numpy as np
import pytest

from pfemdem_fenicsx.pfem import alpha_shape


def grid(nx, ny, h=1.0):
    x, y = np.meshgrid(np.arange(nx + 1) * h, np.arange(ny + 1) * h)
    return np.column_stack([x.ravel(), y.ravel()])


def test_equilateral_circumradius_and_quality():
    x = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, np.sqrt(3) / 2]])
    c = np.array([[0, 1, 2]])
    assert alpha_shape.circumradii(x, c)[0] == pytest.approx(1 / np.sqrt(3), rel=1e-14)
    assert alpha_shape.quality(x, c)[0] == pytest.approx(1.0, rel=1e-14)
    flat = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    assert alpha_shape.quality(flat, c)[0] == 0.0 and np.isinf(alpha_shape.circumradii(flat, c)[0])


def test_square_boundary_edges_orientation():
    x = grid(4, 3)
    cells = alpha_shape.orient(x, alpha_shape.delaunay(x))
    assert (alpha_shape.signed_areas(x, cells) > 0).all()
    assert alpha_shape.signed_areas(x, cells).sum() == pytest.approx(12.0)
    edges, owner = alpha_shape.boundary_edges(cells)
    assert len(edges) == 2 * (4 + 3)
    # the fluid is on the left of each boundary edge: the owner's third node is to the left
    third = np.array([np.setdiff1d(cells[o], e)[0] for o, e in zip(owner, edges)])
    a, b, c = x[edges[:, 0]], x[edges[:, 1]], x[third]
    cross = (b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0]
    assert (cross > 0).all()


def test_alpha_filter_recovers_a_non_convex_shape():
    """An L-shaped cloud: the convex hull fills the notch, the alpha shape does not."""
    x = grid(10, 10, 0.1)
    x = x[~((x[:, 0] > 0.55) & (x[:, 1] > 0.55))]  # remove the upper-right quarter
    cells = alpha_shape.orient(x, alpha_shape.delaunay(x))
    keep = alpha_shape.alpha_filter(x, cells, np.full(len(x), 0.1), alpha=1.2)
    area = alpha_shape.signed_areas(x, cells[keep]).sum()
    # the notch (0.5, 1] x (0.5, 1] is gone, except the half grid cell at its inner corner that
    # the alpha shape (R = 0.071 < 1.2 h) rightly keeps: 1 - 0.25 + 0.005
    assert area == pytest.approx(0.755, rel=1e-12)
    assert alpha_shape.signed_areas(x, cells).sum() > area + 0.05  # the hull is bigger


HULL_METHODS = ["qhull", *(["triangle"] if alpha_shape.HAVE_TRIANGLE else [])]


@pytest.mark.parametrize("method", HULL_METHODS)
def test_delaunay_covers_the_hull(method):
    """Every point is a vertex, the triangles tile the convex hull exactly (a triangulation
    that misses hull triangles, as gmsh.algorithm.triangulate does, would lose fluid along
    straight walls), and the Delaunay empty-circle property holds."""
    from scipy.spatial import ConvexHull

    rng = np.random.default_rng(4)
    x = np.vstack([rng.random((3000, 2)), grid(10, 10, 0.1)])  # with collinear hull points
    cells = alpha_shape.orient(x, alpha_shape.delaunay(x, method))
    area = alpha_shape.signed_areas(x, cells)
    assert area.sum() == pytest.approx(ConvexHull(x).volume, rel=1e-12)
    assert len(np.unique(cells)) == len(x)
    # Delaunay: no point inside the circumcircle of a non-flat triangle (checked on a sample)
    keep = area > 1e-12
    c = cells[keep][:200]
    a, b, d = x[c[:, 0]], x[c[:, 1]], x[c[:, 2]]
    ax, ay, bx, by, dx, dy = a[:, 0], a[:, 1], b[:, 0], b[:, 1], d[:, 0], d[:, 1]
    den = 2 * (ax * (by - dy) + bx * (dy - ay) + dx * (ay - by))
    ux = (
        (ax**2 + ay**2) * (by - dy) + (bx**2 + by**2) * (dy - ay) + (dx**2 + dy**2) * (ay - by)
    ) / den
    uy = (
        (ax**2 + ay**2) * (dx - bx) + (bx**2 + by**2) * (ax - dx) + (dx**2 + dy**2) * (bx - ax)
    ) / den
    r2 = (ax - ux) ** 2 + (ay - uy) ** 2
    dist2 = (x[None, :, 0] - ux[:, None]) ** 2 + (x[None, :, 1] - uy[:, None]) ** 2
    assert (dist2 >= r2[:, None] * (1 - 1e-9)).all()


def test_gmsh_and_triangle_delaunay_match_qhull_within_any_alpha_shape():
    """The gmsh triangulation (with far corners) and Triangle's give the same alpha shape as
    Qhull, cover a square cloud with collinear points on all four sides exactly, and leave
    exact duplicates out as Qhull does."""
    rng = np.random.default_rng(7)
    t = rng.random((4, 60))
    sides = np.concatenate([np.c_[t[0], 0 * t[0]], np.c_[t[1], 1 + 0 * t[1]],
                            np.c_[0 * t[2], t[2]], np.c_[1 + 0 * t[3], t[3]]])  # fmt: skip
    x = np.vstack([rng.random((2500, 2)), sides, [[0, 0], [1, 0], [0, 1], [1, 1]]])
    x = np.vstack([x, x[:7]])  # seven exact duplicates
    h = np.full(len(x), 0.02)
    same = np.arange(len(x))
    same[-7:] = np.arange(7)  # the methods may keep different copies of a duplicate
    shapes = {}
    methods = ["qhull", "gmsh", *(["triangle"] if alpha_shape.HAVE_TRIANGLE else [])]
    for method in methods:
        cells = alpha_shape.orient(x, alpha_shape.delaunay(x, method))
        assert len(np.unique(cells)) == len(x) - 7
        assert alpha_shape.signed_areas(x, cells).sum() == pytest.approx(1.0, rel=1e-12)
        for alpha in (1.2, 5.0, 50.0):
            kept = cells[alpha_shape.alpha_filter(x, cells, h, alpha)]
            shapes[method, alpha] = {tuple(c) for c in np.sort(same[kept], axis=1)}
    for alpha in (1.2, 5.0, 50.0):
        for method in methods[1:]:
            assert shapes[method, alpha] == shapes["qhull", alpha]
    with pytest.raises(ValueError, match="Delaunay method"):
        alpha_shape.delaunay(x, "cgal")
    collinear = np.c_[np.arange(5.0), np.zeros(5)]
    for method in methods:
        assert alpha_shape.delaunay(collinear, method).shape[1] == 3


def test_inverted_cells_counts_the_simplices_a_motion_turns_inside_out():
    """A vertex pushed through the opposite edge inverts its triangle and only it; a rigid
    motion or a stretch inverts none; the same holds for a tetrahedron in 3D."""
    from pfemdem_fenicsx.pfem.alpha_shape import inverted_cells

    x = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    cells = np.array([[0, 1, 2], [1, 3, 2]])
    rot = np.array([[0.6, -0.8], [0.8, 0.6]])
    assert inverted_cells(x, x @ rot.T + 3.0, cells) == 0
    assert inverted_cells(x, x * [2.0, 0.5], cells) == 0
    pushed = x.copy()
    pushed[0] = [0.8, 0.8]  # past the edge 1-2 of the first triangle only
    assert inverted_cells(x, pushed, cells) == 1
    flat = x.copy()
    flat[0] = [0.5, 0.5]  # onto that edge: zero area counts
    assert inverted_cells(x, flat, cells) == 1
    tet = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    through = tet.copy()
    through[3, 2] = -0.5
    assert inverted_cells(tet, tet + 1.0, np.array([[0, 1, 2, 3]])) == 0
    assert inverted_cells(tet, through, np.array([[0, 1, 2, 3]])) == 1


def test_n_holes_counts_the_air_pockets_of_a_triangulated_region():
    """A square of 4 x 4 cells has none; without its centre cell it has one; two squares
    touching at a corner are one piece with no hole; without two cells apart, two holes."""
    from pfemdem_fenicsx.pfem.alpha_shape import n_holes

    def grid(k, skip=()):
        cells = []
        for i in range(k):
            for j in range(k):
                if (i, j) in skip:
                    continue
                a, b, c, d = (
                    i * (k + 1) + j,
                    (i + 1) * (k + 1) + j,
                    (i + 1) * (k + 1) + j + 1,
                    i * (k + 1) + j + 1,
                )
                cells += [[a, b, c], [a, c, d]]
        return np.array(cells), (k + 1) ** 2

    cells, n = grid(4)
    assert n_holes(cells, n) == 0
    assert n_holes(*grid(4, {(1, 1)})) == 1
    assert n_holes(*grid(5, {(1, 1), (3, 3)})) == 2
    corner = np.array([[0, 1, 2], [2, 3, 4]])  # two triangles sharing node 2
    assert n_holes(corner, 5) == 0
