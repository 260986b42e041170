"""Delaunay triangulation, the alpha-shape filter (eq 19), boundary edges and element quality.

Pure functions over numpy arrays (Leysens et al. 2025, sections 4.1-4.2, Figure 4 points 1-2).
"""

from __future__ import annotations

import importlib.util

import numpy as np
from scipy.spatial import Delaunay, QhullError

from pfemdem_fenicsx.pfem import gmsh_init

DELAUNAY_METHODS = ("auto", "triangle", "gmsh", "qhull")
#: without Triangle, "auto" uses gmsh from this many points on (2D): below it Qhull is faster
#: here (5k points: 12.6 against 16.2 ms; 20k: 64 against 70 ms; 1e5: 480 against 376 ms).
GMSH_FROM = 30_000
#: Shewchuk's Triangle through the optional ``triangle`` package (the ``fast`` extra)
HAVE_TRIANGLE = importlib.util.find_spec("triangle") is not None


def delaunay(x: np.ndarray, method: str = "qhull") -> np.ndarray:
    """Simplices (M, d+1) of the Delaunay triangulation of points x (N, d), as int64.

    ``method="qhull"`` (scipy, any dimension) covers the whole convex hull.
    ``method="triangle"`` (2D) is Shewchuk's Triangle (the optional ``triangle`` package,
    non-commercial licence): the same triangles as Qhull, 0.07 s at 1e5 points against
    0.40 s for gmsh and 0.68 s for Qhull here.
    ``method="auto"`` is Triangle for 2D clouds when it is installed; otherwise gmsh from
    ``GMSH_FROM`` points on, else Qhull.
    ``method="gmsh"`` (2D) is ``gmsh.algorithm.triangulate``, 1.4x faster than Qhull at 1e5
    points. It returns the Delaunay triangles whose circumcircles stay within the cloud's
    bounding box enlarged by three times its size, which is all of them up to slivers on the
    hull that any alpha shape removes. Of exactly coincident points, every method keeps one
    and leaves the others out of every triangle.
    """
    if method not in DELAUNAY_METHODS:
        raise ValueError(f"Delaunay method must be one of {DELAUNAY_METHODS}, not {method!r}")
    if len(x) < x.shape[1] + 1:
        return np.empty((0, x.shape[1] + 1), dtype=np.int64)
    if method == "auto" and x.shape[1] == 2:
        method = "triangle" if HAVE_TRIANGLE else "gmsh" if len(x) >= GMSH_FROM else "qhull"
    if method == "triangle" and x.shape[1] == 2:
        return _delaunay_triangle(x)
    if method == "gmsh" and x.shape[1] == 2:
        return _delaunay_gmsh(x)
    # Qbb Qc Qz Q12: scipy's defaults (every point kept). Q3 Q5 skip Qhull's merging of
    # redundant vertices and its final outer-plane correction: 35% faster at 1e5 points
    # here, and the hull-coverage and empty-circle test still holds.
    try:
        tri = Delaunay(x, qhull_options="Qbb Qc Qz Q12 Q3 Q5")
    except QhullError:
        if np.linalg.matrix_rank(x - x.mean(axis=0)) < x.shape[1]:  # all on one line/plane
            return np.empty((0, x.shape[1] + 1), dtype=np.int64)
        raise
    return tri.simplices.astype(np.int64)


def _delaunay_triangle(x: np.ndarray) -> np.ndarray:
    if not HAVE_TRIANGLE:
        raise ImportError(
            "the 'triangle' Delaunay method needs the triangle package: pip install triangle"
            " (or the fast extra), or choose pfem.triangulator = 'gmsh' or 'qhull'"
        )
    import triangle

    # Q: quiet, z: zero-based indices. The input numbering is kept (no 'j'), so of
    # coincident points the unused copies simply appear in no triangle.
    out = triangle.triangulate({"vertices": np.ascontiguousarray(x, dtype=np.float64)}, "Qz")
    tri = out.get("triangles")  # absent when all points are collinear
    if tri is None:
        return np.empty((0, 3), dtype=np.int64)
    return np.asarray(tri, dtype=np.int64)


def _delaunay_gmsh(x: np.ndarray) -> np.ndarray:
    import gmsh

    if not gmsh.isInitialized():
        gmsh_init.initialize()
    # one of each group of coincident points (gmsh would make flat triangles of them)
    order = np.lexsort(x.T[::-1])
    xs = x[order]
    first = np.ones(len(x), dtype=bool)
    first[1:] = (xs[1:] != xs[:-1]).any(axis=1)
    keep = np.sort(order[first])
    # four far corners: the hull's slivers, which gmsh may leave out, are made with them
    lo, hi = x.min(axis=0), x.max(axis=0)
    L = 3.0 * max(float((hi - lo).max()), 1e-300)
    corners = np.array([[lo[0] - L, lo[1] - L], [hi[0] + L, lo[1] - L],
                        [hi[0] + L, hi[1] + L], [lo[0] - L, hi[1] + L]])  # fmt: skip
    pts = np.concatenate([x[keep], corners])
    t = np.asarray(gmsh.algorithm.triangulate(pts.ravel()), dtype=np.int64).reshape(-1, 3) - 1
    t = t[(t < len(keep)).all(axis=1)]
    return keep[t]


def signed_areas(x: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Signed areas of triangles (positive when counter-clockwise). Gathers coordinate by
    coordinate: four times faster than gathering the (cells, 2) vertex arrays."""
    X, Y = x[:, 0], x[:, 1]
    i, j, k = cells[:, 0], cells[:, 1], cells[:, 2]
    xa, ya = X[i], Y[i]
    return 0.5 * ((X[j] - xa) * (Y[k] - ya) - (Y[j] - ya) * (X[k] - xa))


def orient(x: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """The same triangles, all counter-clockwise."""
    cells = cells.copy()
    flip = signed_areas(x, cells) < 0
    cells[flip, 1], cells[flip, 2] = cells[flip, 2], cells[flip, 1].copy()
    return cells


def _edge_squares(x: np.ndarray, cells: np.ndarray):
    """Squared lengths of the edges opposite to vertices 0, 1, 2 of each triangle, as three
    1D arrays (any number of coordinates, gathered one at a time)."""
    i, j, k = cells[:, 0], cells[:, 1], cells[:, 2]
    s0 = s1 = s2 = np.zeros(len(cells))
    for d in range(x.shape[1]):
        X = x[:, d]
        a, b, c = X[i], X[j], X[k]
        s0, s1, s2 = s0 + (c - b) ** 2, s1 + (a - c) ** 2, s2 + (b - a) ** 2
    return s0, s1, s2


def edge_lengths(x: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Lengths (M, 3) of the edges opposite to vertices 0, 1, 2 (any number of
    coordinates). One gather per vertex and coordinate: 14.4 -> 5.5 ms on 2e5 triangles
    against gathering (M, 3) blocks and permuting their columns."""
    return np.sqrt(np.column_stack(_edge_squares(x, cells)))


def circumradii(x: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Circumradius R = abc / (4 A) of each triangle (inf for a degenerate one), with
    abc = sqrt(a^2 b^2 c^2): one square root per triangle instead of three."""
    s0, s1, s2 = _edge_squares(x, cells)
    area = np.abs(signed_areas(x, cells))
    with np.errstate(divide="ignore"):
        R = np.sqrt(s0 * s1 * s2) / (4.0 * np.where(area > 0, area, 1))
    return np.where(area > 0, R, np.inf)


def signed_measures(x: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Signed measure of simplices: the triangles' signed areas in 2D, the determinant of the
    edge vectors (d! times the signed volume) in any other dimension."""
    if x.shape[1] == 2:
        return signed_areas(x, cells)
    return np.linalg.det(x[cells[:, 1:]] - x[cells[:, :1]])


def inverted_cells(x_old: np.ndarray, x_new: np.ndarray, cells: np.ndarray) -> int:
    """How many simplices of ``cells`` a motion of their nodes from ``x_old`` to ``x_new``
    turned inside out: the sign of their measure flipped, or it fell to zero."""
    if len(cells) == 0:
        return 0
    before, after = signed_measures(x_old, cells), signed_measures(x_new, cells)
    return int(np.count_nonzero(np.sign(after) != np.sign(before)))


def quality(x: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Radius ratio 2 r / R in [0, 1] (1 for an equilateral triangle, 0 when degenerate)."""
    ell = edge_lengths(x, cells)
    area = np.abs(signed_areas(x, cells))
    s = 0.5 * ell.sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        q = 8.0 * area**2 / (s * ell.prod(axis=1))
    return np.nan_to_num(q, nan=0.0)


def alpha_filter(
    x: np.ndarray, cells: np.ndarray, h_nodes: np.ndarray, alpha: float, min_quality: float = 0.0
) -> np.ndarray:
    """Mask of the triangles kept by eq (19): R_e < alpha h(x_e), with h of the element the
    largest of its nodes' values, and of non-zero area (flat triangles on straight walls go)."""
    R = circumradii(x, cells)
    h = h_nodes[cells].max(axis=1)
    keep = R < alpha * h
    if min_quality > 0:
        keep &= quality(x, cells) > min_quality
    return keep


def boundary_edges(cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Edges that belong to exactly one triangle, oriented as in that (CCW) triangle, and the
    index of that triangle. For CCW cells the fluid is on the left of each edge."""
    if len(cells) == 0:
        return np.empty((0, 2), dtype=np.int64), np.empty(0, dtype=np.int64)
    e = np.concatenate([cells[:, [1, 2]], cells[:, [2, 0]], cells[:, [0, 1]]])
    n = int(cells.max()) + 1
    k = np.minimum(e[:, 0], e[:, 1]).astype(np.int64) * n + np.maximum(e[:, 0], e[:, 1])
    # an edge is on the boundary when its key has no equal neighbour once sorted (one argsort:
    # 73 -> 29 ms for 2e5 triangles against np.unique with inverse and counts)
    order = np.argsort(k)
    ks = k[order]
    single = np.ones(len(ks), dtype=bool)
    same = ks[1:] == ks[:-1]
    single[1:] &= ~same
    single[:-1] &= ~same
    idx = np.sort(order[single])  # in the order of e, as before
    return e[idx], idx % len(cells)


def n_holes(cells: np.ndarray, n: int) -> int:
    """Number of holes in a triangulated 2D region: loops of its boundary inside the fluid
    (air pockets). From the Euler characteristic, V - E + F = pieces - holes, with pieces
    connected through shared nodes (``n_regions``)."""
    if len(cells) == 0:
        return 0
    edges = np.sort(cells[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    n_edges = len(np.unique(edges[:, 0] * n + edges[:, 1]))
    n_nodes = len(np.unique(cells))
    return n_regions(cells, n) - (n_nodes - n_edges + len(cells))


def n_regions(cells: np.ndarray, n: int) -> int:
    """Number of connected pieces of fluid (elements sharing a node are connected)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    if len(cells) == 0:
        return 0
    i = np.repeat(cells[:, 0], 2)
    j = cells[:, 1:].ravel()
    graph = coo_matrix((np.ones(len(i)), (i, j)), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    return len(np.unique(labels[np.unique(cells)]))
