"""What the instruments of a flume measure on one step's fluid mesh, as pure functions over
the particle arrays: probes (pressure and velocity at a point), flush-mounted pressure
sensors (the mean pressure over a patch of a wall) and the fluid's load on each wall (force,
moment and the power the wall puts in).

The mesh is the remesher's triangulation in particle numbering: nodes ``x`` (n, d), cells
(m, d + 1), boundary edges (fluid on their left, so that the fluid's outward normal points to
their right) with their colours. The fields are P1 on the nodes, so the integrals along an
edge below are exact: the trapezoid rule for a linear pressure, Simpson's for a linear
pressure times a linear lever arm or wall velocity. The stress is eq (4) of Leysens et al.
(2025): sigma = -p I + eta (grad u + grad u^T), the viscous part from each edge's cell.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def locate(points: np.ndarray, x: np.ndarray, cells: np.ndarray, k: int = 12):
    """For each point: the cell that holds it (-1: none, the point is dry) and its
    barycentric coordinates there. Candidates are the ``k`` cells of nearest centroids."""
    n = len(points)
    where = np.full(n, -1, dtype=np.int64)
    lam = np.zeros((n, cells.shape[1] if len(cells) else 3))
    if n == 0 or len(cells) == 0:
        return where, lam
    p = x[cells]
    k = min(k, len(cells))
    _, cand = cKDTree(p.mean(axis=1)).query(points, k=k)
    cand = cand.reshape(n, k)
    v = p[cand]  # (n, k, d + 1, d)
    T = np.swapaxes(v[..., 1:, :] - v[..., :1, :], -1, -2)
    ok = np.abs(np.linalg.det(T)) > 0
    T[~ok] = np.eye(x.shape[1])
    rest = np.linalg.solve(T, (points[:, None, :] - v[..., 0, :])[..., None])[..., 0]
    full = np.concatenate([1.0 - rest.sum(axis=-1, keepdims=True), rest], axis=-1)
    tol = -1e-12
    inside = ok & (full >= tol).all(axis=-1)
    hit = inside.any(axis=1)
    first = np.argmax(inside, axis=1)
    rows = np.flatnonzero(hit)
    where[rows] = cand[rows, first[rows]]
    lam[rows] = full[rows, first[rows]]
    return where, lam


def sample(points: np.ndarray, x: np.ndarray, cells: np.ndarray, *fields: np.ndarray):
    """Each P1 nodal field (n,) or (n, c) at ``points``: NaN where no cell holds a point."""
    where, lam = locate(np.asarray(points, dtype=float), x, cells)
    out = []
    for f in fields:
        f = np.asarray(f, dtype=float)
        vals = np.einsum("pk,pk...->p...", lam, f[cells[np.maximum(where, 0)]])
        vals[where < 0] = np.nan
        out.append(vals)
    return out


def edge_cells(cells: np.ndarray, edges: np.ndarray, n_nodes: int) -> np.ndarray:
    """The cell each boundary edge belongs to (triangles: the one cell with both nodes)."""
    if len(edges) == 0:
        return np.zeros(0, dtype=np.int64)
    pairs = np.concatenate([cells[:, [0, 1]], cells[:, [1, 2]], cells[:, [2, 0]]])
    owner = np.tile(np.arange(len(cells)), 3)
    keys = np.sort(pairs, axis=1) @ np.array([n_nodes, 1], dtype=np.int64)
    want = np.sort(edges, axis=1) @ np.array([n_nodes, 1], dtype=np.int64)
    order = np.argsort(keys)
    pos = np.searchsorted(keys[order], want)
    pos = np.minimum(pos, len(keys) - 1)
    found = keys[order][pos] == want
    if not found.all():
        raise ValueError("a boundary edge is in no cell")
    return owner[order][pos]


def cell_gradients(x: np.ndarray, cells: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The gradient of each component of the P1 field ``u`` (n, c) on each cell: (m, c, d)."""
    p = x[cells]
    T = np.swapaxes(p[:, 1:] - p[:, :1], -1, -2)  # (m, d, d): columns are the edges
    du = u[cells[:, 1:]] - u[cells[:, :1]]  # (m, d, c)
    # du[:, j, :] = grad(u) . T[:, :, j]: solve T^T G^T = du
    return np.swapaxes(np.linalg.solve(np.swapaxes(T, -1, -2), du), -1, -2)


def _normals(x: np.ndarray, edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The unit outward normal of the fluid on each edge (to the edge's right) and its
    length."""
    t = x[edges[:, 1]] - x[edges[:, 0]]
    length = np.linalg.norm(t, axis=1)
    n = np.column_stack([t[:, 1], -t[:, 0]]) / np.maximum(length, 1e-300)[:, None]
    return n, length


def wall_edge_loads(
    x: np.ndarray, cells: np.ndarray, edges: np.ndarray, p: np.ndarray, u: np.ndarray,
    eta: float, centre: np.ndarray, wall_velocity: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """The load of the fluid on each boundary edge, as the wall under it feels it: the force
    int (p I - eta (grad u + grad u^T)) n ds (n the fluid's outward normal), its moment about
    ``centre`` (per edge, (B, 2) or (2,)), and the power the wall puts into the fluid,
    -int (force density) . w ds with ``wall_velocity`` w at the edge's two nodes (B, 2, 2)."""
    if len(edges) == 0:
        return np.zeros((0, 2)), np.zeros(0), np.zeros(0)
    n, length = _normals(x, edges)
    cell = edge_cells(cells, edges, len(x))
    G = cell_gradients(x, cells[cell], u)  # (B, 2, 2), one per edge's cell
    tau_n = eta * np.einsum("bij,bj->bi", G + np.swapaxes(G, 1, 2), n)  # viscous traction
    pa, pb = p[edges[:, 0]], p[edges[:, 1]]
    # force density along the edge: f(s) = p(s) n - tau_n, p linear, tau_n constant
    force = (0.5 * (pa + pb) * length)[:, None] * n - length[:, None] * tau_n
    xa, xb = x[edges[:, 0]], x[edges[:, 1]]
    c = np.broadcast_to(np.asarray(centre, dtype=float), xa.shape)

    def cross(r, f):
        return r[:, 0] * f[:, 1] - r[:, 1] * f[:, 0]

    def density(r, ps):
        return ps[:, None] * n - tau_n

    ra, rb, rm = xa - c, xb - c, 0.5 * (xa + xb) - c
    pm = 0.5 * (pa + pb)
    moment = (
        length
        / 6.0
        * (
            cross(ra, density(ra, pa))
            + 4.0 * cross(rm, density(rm, pm))
            + cross(rb, density(rb, pb))
        )
    )
    power = np.zeros(len(edges))
    if wall_velocity is not None:
        wa, wb = wall_velocity[:, 0], wall_velocity[:, 1]
        wm = 0.5 * (wa + wb)

        def dot(f, w):
            return np.einsum("bi,bi->b", f, w)

        power = (
            -length
            / 6.0
            * (dot(density(ra, pa), wa) + 4.0 * dot(density(rm, pm), wm) + dot(density(rb, pb), wb))
        )
    return force, moment, power


def patch_pressure(
    x: np.ndarray, edges: np.ndarray, p: np.ndarray, a: np.ndarray, b: np.ndarray,
    centre: np.ndarray, width: float, tol: float, p0: float = 0.0,
) -> tuple[float, float]:  # fmt: skip
    """The mean pressure over a patch of the wall segment a -> b, ``width`` long about
    ``centre`` (a point of the segment), as a flush-mounted transducer of that diameter reads
    it: the integral of p over the fluid's boundary edges that lie on the patch (within
    ``tol`` of the segment), plus the outer pressure ``p0`` over the dry rest, over the width.
    Returns it and the wetted fraction of the patch."""
    t = (b - a) / np.linalg.norm(b - a)
    nrm = np.array([-t[1], t[0]])
    s0 = float((centre - a) @ t)
    lo, hi = s0 - 0.5 * width, s0 + 0.5 * width
    if len(edges) == 0:
        return p0, 0.0
    xa, xb = x[edges[:, 0]], x[edges[:, 1]]
    on = (np.abs((xa - a) @ nrm) <= tol) & (np.abs((xb - a) @ nrm) <= tol)
    sa, sb = (xa[on] - a) @ t, (xb[on] - a) @ t
    pa, pb = p[edges[on, 0]], p[edges[on, 1]]
    swap = sa > sb
    sa, sb = np.where(swap, sb, sa), np.where(swap, sa, sb)
    pa, pb = np.where(swap, pb, pa), np.where(swap, pa, pb)
    c0, c1 = np.maximum(sa, lo), np.minimum(sb, hi)
    keep = c1 > c0
    span = np.where(sb > sa, sb - sa, 1.0)

    def at(s):
        return pa + (pb - pa) * (s - sa) / span

    wet = float((c1 - c0)[keep].sum())
    integral = float((0.5 * (at(c0) + at(c1)) * (c1 - c0))[keep].sum())
    wet = min(wet, width)
    return (integral + p0 * (width - wet)) / width, wet / width
