"""Grains on the fluid mesh: exact disc-triangle overlaps and the P1 kernels built on them.

Leysens et al. (2025), sections 3.3 and 4.5 (eqs 16-18, Figures 3 and 8). Each grain is cut
into its intersections with the mesh elements it touches; every piece has an exact area and
centroid, and the grain's fields are integrated with one point per piece, at its centroid.
For P1 shape functions this is exact: a linear function integrates over any region to the
region's area times its value at the centroid. Hence the projected void fraction conserves
the grain area to round-off, and a grain spread over several elements loads all of them.

Disc-triangle intersection (after Strobl et al. 2016, the paper's [36]): the triangle is the
signed sum of the three triangles (centre, P, Q) over its edges PQ. The disc's intersection
with one of them is the part of PQ inside the circle (a triangle from the centre) flanked by
two circular sectors, so area and first moment are closed-form: no case analysis, and all of
it vectorised over disc-triangle pairs.

Pure geometry over numpy arrays (discs, triangles, P1 weights); ``coupling`` builds the
exchange with the fluid from it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.spatial import cKDTree

from pfemdem_fenicsx import kernels
from pfemdem_fenicsx.coupling import matrix_kernels, overlap_kernels


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _edge_pieces(px, py, qx, qy, R):
    """Signed area and first moment (about the centre) of disc(0, R) cut by the triangles
    (0, p, q), for 1D arrays of the components of p and q relative to the disc centre.

    The edge PQ enters the disc at u and leaves it at v (u = v = p when it misses it); the
    piece is the triangle (0, u, v) between the sectors p -> u and v -> q. The first moment
    of the sector from angle a0 to a1 is R^3 / 3 (sin a1 - sin a0, cos a0 - cos a1), and
    (cos, sin) of a0 and a1 are the unit directions of its end points: no trigonometry but
    the angle the area needs. A zero vector (a vertex on the centre) spans no sector.
    Everything is on contiguous component arrays: at a few thousand pairs the cost is the
    number of numpy passes, and this is about 60% of the (k, 2) form."""
    dx, dy = qx - px, qy - py
    a = dx * dx + dy * dy
    b = px * dx + py * dy
    R2 = R * R
    disc = b * b - a * (px * px + py * py - R2)
    with np.errstate(divide="ignore", invalid="ignore"):
        sq = np.sqrt(np.maximum(disc, 0.0))
        inv_a = 1.0 / np.where(a > 0, a, 1.0)
        s1 = np.clip((-b - sq) * inv_a, 0.0, 1.0)
        s2 = np.clip((-b + sq) * inv_a, 0.0, 1.0)
    chord = (disc > 0) & (a > 0) & (s2 > s1)
    s1 = s1 * chord
    s2 = s2 * chord
    ux, uy = px + s1 * dx, py + s1 * dy
    vx, vy = px + s2 * dx, py + s2 * dy
    tri = 0.5 * (ux * vy - uy * vx)
    theta = np.arctan2(px * uy - py * ux, px * ux + py * uy)
    theta += np.arctan2(vx * qy - vy * qx, vx * qx + vy * qy)
    area = tri + 0.5 * R2 * theta

    def inv_len(x, y):
        n = np.sqrt(x * x + y * y)
        return 1.0 / np.where(n > 0, n, 1.0)

    ip, iq, iu, iv = inv_len(px, py), inv_len(qx, qy), inv_len(ux, uy), inv_len(vx, vy)
    k = R2 * R / 3.0
    mx = tri * (ux + vx) / 3.0 + k * (uy * iu - py * ip + qy * iq - vy * iv)
    my = tri * (uy + vy) / 3.0 + k * (px * ip - ux * iu + vx * iv - qx * iq)
    return area, mx, my


def disc_triangle_overlap(
    centre: np.ndarray, radius: np.ndarray, tri: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Area and centroid of the intersection of discs (centre (k, 2), radius (k,)) with
    triangles (k, 3, 2), pair by pair. Where the area is zero the centroid is the disc centre.
    Either orientation of the triangle is accepted."""
    centre = np.asarray(centre, dtype=float)
    k = len(centre)
    R = np.broadcast_to(np.asarray(radius, dtype=float), (k,))
    rel = np.asarray(tri, dtype=float)[:, :, :2] - centre[:, None, :]
    X = np.ascontiguousarray(rel[:, :, 0].T)  # (3, k): the vertices' coordinates
    Y = np.ascontiguousarray(rel[:, :, 1].T)
    nxt = [1, 2, 0]
    # the three edges (P, Q) = (vertex e, vertex e + 1) of every pair in one pass
    a, mx, my = _edge_pieces(X.ravel(), Y.ravel(), X[nxt].ravel(), Y[nxt].ravel(), np.tile(R, 3))
    area = a.reshape(3, k).sum(axis=0)
    mx = mx.reshape(3, k).sum(axis=0)
    my = my.reshape(3, k).sum(axis=0)
    sign = np.sign((X[1] - X[0]) * (Y[2] - Y[0]) - (Y[1] - Y[0]) * (X[2] - X[0]))
    area *= sign
    pos = area > 0
    inv = np.where(pos, sign / np.where(pos, area, 1.0), 0.0)
    centroid = centre + np.column_stack([mx * inv, my * inv])
    return np.maximum(area, 0.0), centroid


@dataclass
class Overlaps:
    """Every non-empty piece of a grain in a mesh element: grain, cell, area, centroid."""

    grain: np.ndarray
    cell: np.ndarray
    area: np.ndarray
    centroid: np.ndarray
    n_grains: int | None = None  # grains searched (default: the largest index + 1)
    _lam: np.ndarray | None = None
    _P: sparse.csr_matrix | None = None
    _csr: tuple | None = None

    def grain_area(self, n_grains: int | None = None) -> np.ndarray:
        n = n_grains or self.count
        return np.bincount(self.grain, self.area, minlength=n).astype(float, copy=False)

    @property
    def count(self) -> int:
        """Number of grains (columns of ``matrix``)."""
        if self.n_grains is not None:
            return self.n_grains
        return int(self.grain.max()) + 1 if len(self.grain) else 0

    def weights(self, x: np.ndarray, cells: np.ndarray) -> np.ndarray:
        """P1 shape functions (pieces, 3) at the pieces' centroids, computed once: the
        overlaps belong to the mesh (x, cells) they were found on."""
        if self._lam is None:
            self._lam = p1_weights(x, cells, self.cell, self.centroid)
        return self._lam

    def project(self, x: np.ndarray, cells: np.ndarray, values: np.ndarray) -> np.ndarray:
        """P @ values: per-grain values (grains, ...) to nodal integrals (nodes, ...)."""
        if kernels.compiled():
            return matrix_kernels.csr_dot(self._parts(x, cells, len(values)), values, len(x))
        return self.matrix(x, cells, len(values)) @ values

    def restrict(self, x: np.ndarray, cells: np.ndarray, nodal: np.ndarray, n_grains: int):
        """P^T @ nodal: each grain's integral of a P1 field (grains, ...)."""
        if kernels.compiled():
            n = max(n_grains or 0, self.count)
            return matrix_kernels.csr_tdot(self._parts(x, cells, n), nodal, n)
        return self.matrix(x, cells, n_grains).T @ nodal

    def _parts(self, x: np.ndarray, cells: np.ndarray, n_grains: int):
        """P as CSR arrays (data, indices, indptr) over the nodes, computed once (compiled)."""
        if self._csr is None:
            self._csr = matrix_kernels.piece_matrix(cells, self.cell, self.grain,
                                                     self.weights(x, cells), self.area, len(x),
                                                     max(n_grains, self.count))  # fmt: skip
        return self._csr

    def matrix(self, x: np.ndarray, cells: np.ndarray, n_grains: int | None = None):
        """The projection matrix P (nodes, grains), P_ig = int_{grain g} phi_i with one
        point per piece at its centroid (exact for P1), computed once per mesh. Every
        projection of eqs (16)-(18) is P times per-grain values, and every grain average
        of a P1 field f is (P^T f)_g / (grain area)_g: one sparse product each instead of a
        pass per piece and component."""
        n_grains = max(n_grains or 0, self.count)
        if self._P is None or self._P.shape != (len(x), n_grains):
            if kernels.compiled():
                csr = self._parts(x, cells, n_grains)
                self._P = sparse.csr_matrix(csr, shape=(len(x), n_grains))
            else:
                w = self.weights(x, cells) * self.area[:, None]
                self._P = sparse.csr_matrix(
                    (w.ravel(), (cells[self.cell].ravel(), np.repeat(self.grain, w.shape[1]))),
                    shape=(len(x), n_grains),
                )
        return self._P


def mesh_overlaps(
    y: np.ndarray,
    r: np.ndarray,
    x: np.ndarray,
    cells: np.ndarray,
    tol: float = 0.0,
) -> Overlaps:
    """The pieces of discs (y, r) in triangles (x[cells]): candidates from a k-d tree of the
    cell centroids searched within r + the largest centroid-to-vertex distance, then the
    exact overlaps of all candidates at once (in the loops of ``overlap_kernels`` where the
    compiled kernels run, ``kernels``). Pieces with area <= tol * pi r^2 are dropped."""
    return mesh_overlaps_of(y, [r], x, cells, tol)[0]


def mesh_overlaps_of(
    y: np.ndarray,
    radii: list[np.ndarray],
    x: np.ndarray,
    cells: np.ndarray,
    tol: float = 0.0,
) -> list[Overlaps]:
    """``mesh_overlaps`` of the same centres with several radii (a grain and its kernel),
    from one candidate search at the largest."""
    radii = [np.asarray(r, dtype=float) for r in radii]
    compiled = kernels.compiled()
    if len(y) == 0 or len(cells) == 0:
        e = np.empty(0, dtype=np.int64)
        return [Overlaps(e, e, np.empty(0), np.empty((0, 2)), len(y)) for _ in radii]
    big = np.maximum.reduce(radii)
    if compiled:  # the candidates within each pair's reach, from compiled bins
        tx, ty, cen, own, _ = overlap_kernels.cell_geometry(x, cells)
        grain0, cell0 = overlap_kernels.near_pairs(y, big, cen, own)
        dist = np.linalg.norm(cen[cell0] - y[grain0, :2], axis=1) if len(radii) > 1 else None
    else:
        tri = x[cells][:, :, :2]
        cen = (tri[:, 0] + tri[:, 1] + tri[:, 2]) / 3.0
        off = tri - cen[:, None, :]
        own = np.sqrt(np.einsum("cvd,cvd->cv", off, off).max(axis=1))  # each cell's reach
        pairs = cKDTree(y).sparse_distance_matrix(
            cKDTree(cen), float(big.max() + own.max()), output_type="ndarray"
        )
        grain0, cell0, dist = pairs["i"].astype(np.int64), pairs["j"].astype(np.int64), pairs["v"]
    out = []
    for r in radii:
        lam = None
        if compiled:
            grain, cell = grain0, cell0
            if np.any(r < big):  # a smaller radius than the search's: drop the far candidates
                # first (the kernel decides the near ones exactly; the margin covers the two
                # distance computations' round-off)
                near = dist < (r[grain0] + own[cell0]) * (1.0 + 1e-9)
                grain, cell = grain0[near], cell0[near]
            area, centroid, lam = overlap_kernels.candidate_pieces(y, r, tx, ty, cen, own, grain,
                                                                   cell)  # fmt: skip
        else:
            near = dist < r[grain0] + own[cell0]
            grain, cell = grain0[near], cell0[near]
            # cells wholly inside their disc (most of them for a kernel wider than the mesh)
            # are their own piece; only the cells the circle cuts are clipped
            rel = tri[cell] - y[grain][:, None, :]
            inside = np.einsum("kvd,kvd->kv", rel, rel).max(axis=1) <= r[grain] ** 2
            area = np.empty(len(grain))
            centroid = np.empty((len(grain), 2))
            t_in = tri[cell[inside]]
            area[inside] = 0.5 * np.abs(_cross(t_in[:, 1] - t_in[:, 0], t_in[:, 2] - t_in[:, 0]))
            centroid[inside] = cen[cell[inside]]
            cut = ~inside
            area[cut], centroid[cut] = disc_triangle_overlap(
                y[grain[cut]], r[grain[cut]], tri[cell[cut]]
            )
        keep = area > (tol * np.pi * r[grain] ** 2 if tol > 0 else 0.0)
        ov = Overlaps(grain[keep], cell[keep], area[keep], centroid[keep], len(y))
        if lam is not None:
            ov._lam = lam[keep]
        out.append(ov)
    return out


@dataclass
class Projection:
    """Grains spread over the mesh by cell weights: B (grains, cells), in CSR (indptr, cell,
    weight), is each grain's weight in each cell, given to the cell's three nodes a third
    each, so that the projection matrix is P = C B^T with C (nodes, cells) the incidence
    over 3 (one point per cell, at its centroid, where the P1 shape functions are 1/3).
    Products go through B and C (compiled where numba is installed) and P is not built
    unless ``matrix`` is called. ``extra``: whole columns added to P (the own pieces of
    grains the weights miss). It stands where an ``Overlaps`` does for the projections and
    grain averages (``project``, ``restrict``, ``grain_area``)."""

    indptr: np.ndarray
    cell: np.ndarray
    weight: np.ndarray
    cells: np.ndarray
    n_nodes: int
    area: np.ndarray  # column sums of P: each grain's projected area
    extra: sparse.csr_matrix | None = None  # (nodes, grains)

    def grain_area(self, n_grains: int | None = None) -> np.ndarray:
        return self.area

    @property
    def count(self) -> int:
        return len(self.indptr) - 1

    @property
    def B(self) -> sparse.csr_matrix:
        return sparse.csr_matrix((self.weight, self.cell, self.indptr),
                                 shape=(self.count, len(self.cells)))  # fmt: skip

    def _C(self) -> sparse.csc_matrix:
        """C (nodes, cells), as the CSC view of its transpose (a cell's three nodes)."""
        nc = len(self.cells)
        CT = sparse.csr_matrix((np.full(3 * nc, 1.0 / 3.0), self.cells.ravel(),
                                np.arange(0, 3 * nc + 1, 3)), shape=(nc, self.n_nodes))  # fmt: skip
        return CT.T

    def project(self, x, cells, values: np.ndarray) -> np.ndarray:
        """P @ values = C (B^T values): the cells' weighted sums, a third to each node."""
        values = np.asarray(values, dtype=float)
        if kernels.compiled():
            per_cell = matrix_kernels.csr_tdot((self.weight, self.cell, self.indptr), values,
                                                len(self.cells))  # fmt: skip
            out = matrix_kernels.cells_to_nodes(self.cells, per_cell, self.n_nodes)
        else:
            out = self._C() @ (self.B.T @ values)
        if self.extra is not None:
            out = out + self.extra @ values
        return out

    def restrict(self, x, cells, nodal: np.ndarray, n_grains: int | None = None) -> np.ndarray:
        """P^T @ nodal = B (C^T nodal): the grains' sums of the cell averages."""
        nodal = np.asarray(nodal, dtype=float)
        if kernels.compiled():
            mean = matrix_kernels.cell_mean(self.cells, nodal)
            out = matrix_kernels.csr_dot((self.weight, self.cell, self.indptr), mean,
                                          self.count)  # fmt: skip
        else:
            c = self.cells
            out = self.B @ ((nodal[c[:, 0]] + nodal[c[:, 1]] + nodal[c[:, 2]]) / 3.0)
        if self.extra is not None:
            out = out + self.extra.T @ nodal
        return out

    def matrix(self, x=None, cells=None, n_grains: int | None = None):
        """P (nodes, grains), built."""
        P = (self._C() @ self.B.T).tocsr()
        return P if self.extra is None else (P + self.extra).tocsr()


def bump_projection(
    y: np.ndarray,
    H: np.ndarray,
    volume: np.ndarray,
    x: np.ndarray,
    cells: np.ndarray,
    fallback: Overlaps | None = None,
    grain_sum=None,
) -> Projection:
    """Each grain p spread over the smooth bump W_p = (1 - rho^2 / H_p^2)^2 of support H_p,
    integrated against the P1 shape functions with one point per cell, at its centroid:
    P_ip = V_p sum_{c ∋ i} |c| W_p(x_c) / 3 / sum_c |c| W_p(x_c), scaled so that the grain
    projects exactly ``volume`` (its immersed area). Only the mesh's cells carry weight, so
    near a wall or the free surface the weight stays in the fluid. The weights, hence every
    projection and grain average, change continuously (C1) with the grains' positions; no
    element is cut.

    In two dimensions the bump's second moment is H^2 / 4 (<x^2> = H^2 / 8), that of the
    top-hat disc of radius H / sqrt 2 (``Closure``); on the nodes the P1 hat functions
    add their own spread, as they do to the top-hat's exact pieces. A grain with immersed
    area but no cell centroid in its bump (a mesh coarser than H) is projected by its own
    pieces, ``fallback``. The compiled kernels find the cells in one loop of
    ``overlap_kernels``; the numpy reference searches a k-d tree of the centroids.

    ``grain_sum``: the cells are one rank's part of a mesh spread over the ranks, and this
    adds each grain's bump weight over them (``part_sums.PartSums.grains``), by which every
    rank scales its weights."""
    n = len(y)
    y, H = np.asarray(y, dtype=float), np.asarray(H, dtype=float)
    volume = np.asarray(volume, dtype=float)
    if kernels.compiled():
        indptr, cell, weight, total = overlap_kernels.bump_cells(y, H, volume, x, cells)
    else:
        t = x[cells][:, :, :2]
        cen = t.mean(axis=1)
        area = 0.5 * np.abs(_cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]))
        if n and len(cells):
            pairs = cKDTree(y[:, :2]).sparse_distance_matrix(
                cKDTree(cen), float(H.max()), output_type="ndarray"
            )
            g, c = pairs["i"].astype(np.int64), pairs["j"].astype(np.int64)
        else:
            g = c = np.empty(0, dtype=np.int64)
        q2 = np.sum((cen[c] - y[g, :2]) ** 2, axis=1) / H[g] ** 2
        keep = q2 < 1.0
        g, c, q2 = g[keep], c[keep], q2[keep]
        w = area[c] * (1.0 - q2) ** 2
        total = np.bincount(g, w, minlength=n)
        scale = np.divide(volume, total, out=np.zeros(n), where=total > 0)
        B = sparse.csr_matrix((w * scale[g], (g, c)), shape=(n, len(cells)))
        indptr, cell, weight = B.indptr, B.indices, B.data
    if grain_sum is not None:  # the weights were scaled by V / this rank's total
        local, total = total, grain_sum(total)
        ratio = np.divide(local, total, out=np.zeros(n), where=total > 0)
        weight = weight * np.repeat(ratio, np.diff(indptr))
    lost = (total <= 0) & (volume > 0)
    extra = None
    if lost.any() and fallback is not None:
        extra = (fallback.matrix(x, cells, n) @ sparse.diags(lost.astype(float))).tocsr()
        total = np.where(lost, 1.0, total)
    return Projection(indptr, cell, weight, np.ascontiguousarray(cells, dtype=np.int64), len(x),
                      np.where(total > 0, volume, 0.0), extra)  # fmt: skip


def p1_weights(x: np.ndarray, cells: np.ndarray, cell: np.ndarray, pts: np.ndarray):
    """Barycentric coordinates (k, 3) of points ``pts`` in triangles ``cells[cell]``: the P1
    shape functions of the three nodes there (Cramer's rule, component by component)."""
    c = cells[cell]
    x0, x1, x2 = x[c[:, 0], :2], x[c[:, 1], :2], x[c[:, 2], :2]
    ax, ay = x1[:, 0] - x0[:, 0], x1[:, 1] - x0[:, 1]
    bx, by = x2[:, 0] - x0[:, 0], x2[:, 1] - x0[:, 1]
    wx, wy = pts[:, 0] - x0[:, 0], pts[:, 1] - x0[:, 1]
    inv = 1.0 / (ax * by - ay * bx)
    l1 = (wx * by - wy * bx) * inv
    l2 = (ax * wy - ay * wx) * inv
    return np.column_stack([1.0 - l1 - l2, l1, l2])


def lumped_mass(x: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Row sums of the P1 mass matrix: a third of each triangle's area to each node."""
    if kernels.compiled():
        out = np.zeros(len(x))
        matrix_kernels._lumped_mass(np.ascontiguousarray(x), np.ascontiguousarray(cells), out)
        return out
    t = x[cells][:, :, :2]
    area = 0.5 * np.abs(_cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]))
    return np.bincount(cells.ravel(), np.repeat(area / 3.0, 3), minlength=len(x))


def grain_averages(ov: Overlaps, x, cells, nodal: np.ndarray, n_grains: int) -> np.ndarray:
    """Average over each grain of a P1 nodal field (n_nodes, k), one point per piece at its
    centroid: exact for P1 fields, sum_pieces area phi_i / sum_pieces area."""
    out = ov.restrict(x, cells, np.asarray(nodal, dtype=float), n_grains)
    area = ov.grain_area(n_grains)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(area[:, None] > 0, out / area[:, None], 0.0)


def per_area(ov: Overlaps, values: np.ndarray) -> np.ndarray:
    """Per-grain values divided by the grain's area on the mesh (zero for grains off it)."""
    area = ov.grain_area(len(values))
    scale = np.divide(1.0, area, out=np.zeros_like(area), where=area > 0)
    return values * scale.reshape((-1,) + (1,) * (values.ndim - 1))


def lens_area(d: np.ndarray, r1: np.ndarray, r2: np.ndarray) -> np.ndarray:
    """Area of the intersection of two discs of radii r1, r2 whose centres are d apart."""
    d, r1, r2 = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (d, r1, r2)))
    out = np.zeros(d.shape)
    inside = d <= np.abs(r1 - r2)
    out[inside] = np.pi * np.minimum(r1, r2)[inside] ** 2
    part = (d < r1 + r2) & ~inside
    dd, a, b = d[part], r1[part], r2[part]
    c1 = np.clip((dd**2 + a**2 - b**2) / (2 * dd * a), -1, 1)
    c2 = np.clip((dd**2 + b**2 - a**2) / (2 * dd * b), -1, 1)
    k = (-dd + a + b) * (dd + a - b) * (dd - a + b) * (dd + a + b)
    out[part] = a**2 * np.arccos(c1) + b**2 * np.arccos(c2) - 0.5 * np.sqrt(np.maximum(k, 0))
    return out


def disc_lenses(y: np.ndarray, R: np.ndarray, r: np.ndarray):
    """Ordered pairs (p, q), p != q, of discs whose centres are within R_p + r_q, and the
    area of disc q (radius r_q) inside the disc of radius R_p about p: compiled, the pairs
    whose lens is not empty; numpy, every pair within the largest reach (empty lenses 0)."""
    if len(y) < 2:
        e = np.empty(0, dtype=np.int64)
        return e, e, np.empty(0)
    if kernels.compiled():
        return overlap_kernels.lens_pairs(y, R, r)
    ij = cKDTree(y).query_pairs(float(R.max() + r.max()), output_type="ndarray")
    p = np.concatenate([ij[:, 0], ij[:, 1]])
    q = np.concatenate([ij[:, 1], ij[:, 0]])
    return p, q, lens_area(np.linalg.norm(y[q] - y[p], axis=1), R[p], r[q])


def nodal_gradient(x: np.ndarray, cells: np.ndarray, p: np.ndarray, mass: np.ndarray):
    """Lumped L2 projection of the gradient of a P1 field: G_i / M_ii with
    G_i = int phi_i grad p (exact for P1 p). Zero at nodes without cells. (In one compiled
    loop where numba is installed; the numpy below is the reference.)"""
    if kernels.compiled():
        out = np.empty((len(x), 2))
        matrix_kernels._nodal_gradient(np.ascontiguousarray(x), np.ascontiguousarray(cells),
                                        np.ascontiguousarray(p, dtype=float),
                                        np.ascontiguousarray(mass, dtype=float), out)  # fmt: skip
        return out
    return _nodal_gradient_numpy(x, cells, p, mass)


def _nodal_gradient_numpy(x: np.ndarray, cells: np.ndarray, p: np.ndarray, mass: np.ndarray):
    x0, x1, x2 = x[cells[:, 0], :2], x[cells[:, 1], :2], x[cells[:, 2], :2]
    ax, ay = x1[:, 0] - x0[:, 0], x1[:, 1] - x0[:, 1]
    bx, by = x2[:, 0] - x0[:, 0], x2[:, 1] - x0[:, 1]
    d1, d2 = p[cells[:, 1]] - p[cells[:, 0]], p[cells[:, 2]] - p[cells[:, 0]]
    # area * grad p / 3 per cell: area = |det| / 2 and grad p = (d1 b_y - d2 a_y,
    # a_x d2 - b_x d1) / det
    s = np.sign(ax * by - ay * bx) / 6.0
    per_cell = (s * (d1 * by - d2 * ay), s * (ax * d2 - bx * d1))
    nodes = cells.ravel()
    out = np.column_stack([np.bincount(nodes, np.repeat(g, 3), minlength=len(x)) for g in per_cell])
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(mass[:, None] > 0, out / mass[:, None], 0.0)
