"""Grains on the fluid mesh: exact disc-triangle overlaps and the projected grain fields.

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

This module composes geometry with the mesh; geometry and physics modules do not import it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.spatial import cKDTree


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

    def grain_area(self, n_grains: int | None = None) -> np.ndarray:
        return np.bincount(self.grain, self.area, minlength=n_grains or self.count)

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

    def matrix(self, x: np.ndarray, cells: np.ndarray, n_grains: int | None = None):
        """The projection matrix P (nodes, grains), P_ig = int_{grain g} phi_i with one
        point per piece at its centroid (exact for P1), computed once per mesh. Every
        projection of eqs (16)-(18) is P times per-grain values, and every grain average
        of a P1 field f is (P^T f)_g / (grain area)_g: one sparse product each instead of a
        pass per piece and component."""
        n_grains = max(n_grains or 0, self.count)
        if self._P is None or self._P.shape != (len(x), n_grains):
            w = self.weights(x, cells) * self.area[:, None]
            self._P = sparse.csr_matrix(
                (w.ravel(), (cells[self.cell].ravel(), np.repeat(self.grain, w.shape[1]))),
                shape=(len(x), n_grains),
            )
        return self._P


def mesh_overlaps(
    y: np.ndarray, r: np.ndarray, x: np.ndarray, cells: np.ndarray, tol: float = 0.0
) -> Overlaps:
    """The pieces of discs (y, r) in triangles (x[cells]): candidates from a k-d tree of the
    cell centroids searched within r + the largest centroid-to-vertex distance, then the
    exact overlaps of all candidates at once. Pieces with area <= tol * pi r^2 are dropped."""
    tri = x[cells][:, :, :2]
    cen = (tri[:, 0] + tri[:, 1] + tri[:, 2]) / 3.0
    off = tri - cen[:, None, :]
    own = np.sqrt(np.einsum("cvd,cvd->cv", off, off).max(axis=1))  # each cell's reach
    reach = float(own.max()) if len(own) else 0.0
    if len(y) == 0 or len(cells) == 0:
        e = np.empty(0, dtype=np.int64)
        return Overlaps(e, e, np.empty(0), np.empty((0, 2)), len(y))
    pairs = cKDTree(y).sparse_distance_matrix(
        cKDTree(cen), float(r.max()) + reach, output_type="ndarray"
    )
    grain, cell = pairs["i"].astype(np.int64), pairs["j"].astype(np.int64)
    near = pairs["v"] < r[grain] + own[cell]
    grain, cell = grain[near], cell[near]
    area, centroid = disc_triangle_overlap(y[grain], r[grain], tri[cell])
    keep = area > tol * np.pi * r[grain] ** 2
    return Overlaps(grain[keep], cell[keep], area[keep], centroid[keep], len(y))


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
    t = x[cells][:, :, :2]
    area = 0.5 * np.abs(_cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]))
    return np.bincount(cells.ravel(), np.repeat(area / 3.0, 3), minlength=len(x))


def project_solid_fraction(
    x: np.ndarray, cells: np.ndarray, ov: Overlaps, values: np.ndarray | None = None
) -> np.ndarray:
    """Nodal sums of sum_p int_{V_p} phi_i v_p, one centroid point per piece: the right-hand
    sides of eqs (16)-(18). ``values`` per grain (n, ...) or None for v = 1 (eq 16)."""
    if values is None:
        return np.asarray(ov.matrix(x, cells).sum(axis=1)).ravel()
    values = np.asarray(values, dtype=float)
    return ov.matrix(x, cells, len(values)) @ values


def void_fraction(
    x: np.ndarray, cells: np.ndarray, ov: Overlaps, eps_min: float = 1e-8
) -> tuple[np.ndarray, int]:
    """Nodal void fraction of eq (16) with the lumped mass matrix, bounded to [eps_min, 1]
    as in the paper (a node inside a grain has eps = 0 exactly; one at the edge of a piece may
    get 1 + 1e-16 from round-off), and the number
    of nodes whose solid fraction exceeded 1 beyond round-off: only grains that overlap one
    another can do that, and the caller should report it."""
    solid = project_solid_fraction(x, cells, ov) / lumped_mass(x, cells)
    eps = 1.0 - solid
    overshoot = int(np.count_nonzero(eps < -1e-12))
    return np.clip(eps, eps_min, 1.0), overshoot


# -- fluid-grain force (eqs 14-15, 20-21) ---------------------------------------------------------
def drag_gamma(eps: np.ndarray, rel_speed: np.ndarray, d: np.ndarray, rho: float, eta: float):
    """gamma of eq (15): Dallavalle's drag with Di Felice's voidage function, as the paper
    writes it, eps^-2.8 (0.77 sqrt(eps Re_p) + 5.88)^2 with Re_p = rho d |u - v| / eta."""
    re = rho * np.asarray(d) * np.asarray(rel_speed) / eta
    eps = np.asarray(eps)
    return eps**-2.8 * (0.77 * np.sqrt(eps * re) + 5.88) ** 2


def drag_factor(gamma: np.ndarray, volume: np.ndarray, d: np.ndarray, eta: float):
    """beta = V gamma eta / d^2 (kg/s per unit depth in 2D): the drag force on a grain is
    beta (u - v) (eq 15 integrated over the grain)."""
    return np.asarray(volume) * np.asarray(gamma) * eta / np.asarray(d) ** 2


def predict_grain_velocity(m, v_n, dt, gravity, f_contact, volume, grad_p, beta, u):
    """v* of eq (21), with the paper's gamma read as the grain's drag factor beta (eq 20):
    v* = (m/dt + beta)^-1 [m/dt v_n + m g + F_c + V (-grad p) + beta u]."""
    m = np.asarray(m)[:, None]
    b = np.asarray(beta)[:, None]
    rhs = m / dt * v_n + m * np.asarray(gravity) + f_contact
    rhs = rhs - np.asarray(volume)[:, None] * grad_p + b * u
    return rhs / (m / dt + b)


def grain_averages(ov: Overlaps, x, cells, nodal: np.ndarray, n_grains: int) -> np.ndarray:
    """Average over each grain of a P1 nodal field (n_nodes, k), one point per piece at its
    centroid: exact for P1 fields, sum_pieces area phi_i / sum_pieces area."""
    out = ov.matrix(x, cells, n_grains).T @ np.asarray(nodal, dtype=float)
    area = ov.grain_area(n_grains)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(area[:, None] > 0, out / area[:, None], 0.0)


def _per_area(ov: Overlaps, values: np.ndarray) -> np.ndarray:
    """Per-grain values divided by the grain's area on the mesh (zero for grains off it)."""
    area = ov.grain_area(len(values))
    scale = np.divide(1.0, area, out=np.zeros_like(area), where=area > 0)
    return values * scale.reshape((-1,) + (1,) * (values.ndim - 1))


def reaction_on_fluid(ov: Overlaps, x, cells, force: np.ndarray, n_nodes: int) -> np.ndarray:
    """Nodal loads (n_nodes, k) of the reaction -F_p of each grain's fluid force, spread over
    the grain's pieces by area and onto nodes by the P1 shape functions at the centroids (the
    right-hand side of eq 18). The nodal loads add up to -sum_p F_p: Newton's third law holds
    element by element, to round-off."""
    if n_nodes != len(x):
        raise ValueError(f"n_nodes = {n_nodes} but the mesh has {len(x)} nodes")
    return -(ov.matrix(x, cells, len(force)) @ _per_area(ov, np.asarray(force, dtype=float)))


def exchange_fields(
    ov: Overlaps, x, cells, beta: np.ndarray, v_hat: np.ndarray, mass: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Nodal K (per unit area) and v_hat for ``forms.grain_exchange_form``: each grain's drag
    factor beta_p (kg/s) is spread over its pieces by area and onto nodes by P1 weights,
    K_i = sum_p beta_p s_pi / M_ii, and v_hat_i is the beta s-weighted mean of the grains'
    v_hat_p. With vertex quadrature the fluid then loses sum_i M_ii K_i (u_i - v_hat_i) =
    sum_p beta_p (u_avg,p - v_hat_p): exactly the drag the grains receive."""
    b = _per_area(ov, np.asarray(beta, dtype=float))
    P = ov.matrix(x, cells, len(b))
    out = P @ np.column_stack([b, b[:, None] * v_hat])
    bw, vh = out[:, 0], out[:, 1:]
    with np.errstate(invalid="ignore", divide="ignore"):
        vh = np.where(bw[:, None] > 0, vh / bw[:, None], 0.0)
    return bw / mass, vh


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


def grain_void_fraction(y: np.ndarray, r: np.ndarray, scale: float = 4.0) -> np.ndarray:
    """The void fraction each grain's drag law sees (eq 15), measured on the grains, not on
    the mesh: 1 - (grain area inside the disc of radius scale * r_p around grain p) / (that
    disc's area). The paper does not say which eps enters eq (15); the mesh's projected eps
    falls to eps_min inside a grain once h < d, which would make the drag depend on the mesh.
    This one does not (a lone grain sees 1 - 1/scale^2)."""
    R = scale * r
    ij = cKDTree(y).query_pairs(float(R.max() + r.max()), output_type="ndarray")
    own = np.arange(len(y))
    p = np.concatenate([ij[:, 0], ij[:, 1], own])
    q = np.concatenate([ij[:, 1], ij[:, 0], own])
    a = lens_area(np.linalg.norm(y[q] - y[p], axis=1), R[p], r[q])
    solid = np.bincount(p, a, minlength=len(y))
    return 1.0 - solid / (np.pi * R**2)


# -- one coupled step (the exchange of Figure 4 between "project grains" and "solve contacts") --
def nodal_gradient(x: np.ndarray, cells: np.ndarray, p: np.ndarray, mass: np.ndarray):
    """Lumped L2 projection of the gradient of a P1 field: G_i / M_ii with
    G_i = int phi_i grad p (exact for P1 p). Zero at nodes without cells."""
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


DRAG_SCHEMES = ("semi-implicit", "explicit")


@dataclass
class Exchange:
    """The fluid-grain exchange of one step: the grains' pieces on the mesh, the per-grain
    coefficients of ``F_p = K_p (u_p - v_hat_p) - c_p V_p grad p_p`` and the nodal fields the
    fluid solver receives (``eps``, ``K``, ``v_hat``, ``phi``, and ``v`` for the grain flux
    of the continuity equation). Nodes without cells (particles outside the mesh) carry
    eps = 1 and no exchange."""

    ov: Overlaps
    mass: np.ndarray  # lumped nodal mass
    volume: np.ndarray  # immersed area of each grain (its pieces)
    beta: np.ndarray  # drag factor of eq (15), kg/s per unit depth
    K_p: np.ndarray
    c_p: np.ndarray
    v_hat: np.ndarray  # (n, 2) grain velocity without fluid forces
    fields: dict[str, np.ndarray]
    overshoot: int  # nodes where overlapping grains pushed the solid fraction past 1
    scheme: str


def grain_exchange(
    y: np.ndarray,
    r: np.ndarray,
    m: np.ndarray,
    v: np.ndarray,
    f_contact: np.ndarray,
    x: np.ndarray,
    cells: np.ndarray,
    u_n: np.ndarray,
    rho: float,
    eta: float,
    dt: float,
    gravity,
    *,
    eps_min: float = 1e-8,
    scheme: str = "semi-implicit",
    drag_eps: np.ndarray | None = None,
) -> Exchange:
    """Project grains (y, r, m, v) onto the mesh (x, cells) and linearise their fluid force
    for the coming fluid solve (eqs 14-18 and 20-21).

    The drag factor beta_p uses gamma of eq (15) at the slip velocity of the start of the step
    (gamma^n) and at ``drag_eps`` (default ``grain_void_fraction``), times the grain's
    immersed area. ``scheme="semi-implicit"`` folds the prediction v* of eq (21) into the
    force: with a = m/dt, K_p = a beta / (a + beta), c_p = a / (a + beta) and v_hat =
    v^n + dt (g + F_c^n / m), so that the fluid sees the drag implicitly and K_p never
    exceeds a. ``scheme="explicit"`` is the classic lagged force K_p = beta, c_p = 1,
    v_hat = v^n, applied to the fluid at u^n (kept to show where it fails, section 4.6).
    The grains' flux in the continuity equation is implicit too (``forms.continuity_form``,
    ``grain_flux``): ``phi``, ``q`` and ``kappa`` are the nodal projections of c_p, c_p v_hat
    and c_p dt V / m, and ``v`` is the projected v^n of eq (17) (kept for output; the
    explicit scheme's flux is (1 - eps) v^n, which is what phi = 1 - eps, q = (1 - eps) v^n,
    kappa = 0 give).
    """
    if scheme not in DRAG_SCHEMES:
        raise ValueError(f"drag scheme must be one of {DRAG_SCHEMES}, not {scheme!r}")
    n = len(y)
    ov = mesh_overlaps(y, r, x, cells)
    mass = lumped_mass(x, cells)
    has = mass > 0
    solid = project_solid_fraction(x, cells, ov)
    eps = np.ones(len(x))
    eps[has] = 1.0 - solid[has] / mass[has]
    overshoot = int(np.count_nonzero(eps < -1e-12))
    eps = np.clip(eps, eps_min, 1.0)
    volume = ov.grain_area(n)
    ub = grain_averages(ov, x, cells, u_n, n)
    if drag_eps is None:
        drag_eps = grain_void_fraction(y, r)
    d = 2.0 * r
    gam = drag_gamma(drag_eps, np.linalg.norm(ub - v, axis=1), d, rho, eta)
    beta = drag_factor(gam, volume, d, eta)
    if scheme == "semi-implicit":
        a = m / dt
        K_p, c_p = a * beta / (a + beta), a / (a + beta)
        v_hat = v + dt * (np.asarray(gravity, dtype=float) + f_contact / m[:, None])
    else:
        K_p, c_p, v_hat = beta.copy(), np.ones(n), v.copy()
    safe_mass = np.where(has, mass, 1.0)  # nodes without cells receive nothing anyway
    kappa_p = c_p * dt * volume / m if scheme == "semi-implicit" else np.zeros(n)
    # every projection at once: P times the per-grain columns [beta s, beta s v_hat, c_p,
    # c_p v_hat, kappa_p, v] (one sparse product instead of six; exchange_fields and
    # project_solid_fraction are the same sums column by column)
    b = _per_area(ov, np.asarray(K_p, dtype=float))
    gd = v.shape[1]
    cols = np.column_stack([b, b[:, None] * v_hat, c_p, c_p[:, None] * v_hat, kappa_p, v])
    out = ov.matrix(x, cells, n) @ cols
    bw, bv = out[:, 0], out[:, 1 : 1 + gd]
    with np.errstate(invalid="ignore", divide="ignore"):
        vh = np.where(bw[:, None] > 0, bv / bw[:, None], 0.0)
    K = bw / safe_mass
    phi = out[:, 1 + gd] / safe_mass
    q = out[:, 2 + gd : 2 + 2 * gd] / safe_mass[:, None]
    kappa = out[:, 2 + 2 * gd] / safe_mass
    flux = out[:, 3 + 2 * gd :]
    v_nodal = np.zeros_like(flux)
    on = solid > 0
    v_nodal[on] = flux[on] / solid[on, None]
    fields = {"eps": eps, "K": K, "v_hat": vh, "phi": phi, "q": q, "kappa": kappa, "v": v_nodal}
    return Exchange(ov, mass, volume, beta, K_p, c_p, v_hat, fields, overshoot, scheme)


def fluid_force_on_grains(
    ex: Exchange,
    x: np.ndarray,
    cells: np.ndarray,
    u: np.ndarray,
    p: np.ndarray,
    grad_p: np.ndarray | None = None,
) -> np.ndarray:
    """F_p = K_p (u_p - v_hat_p) - c_p V_p (grad p)_p per grain (N per unit depth), with u the
    velocity the fluid solve used in the drag (u^{n+1} for the semi-implicit scheme, u^n for
    the explicit one) and p = p^{n+1}. The grain averages use the same pieces and weights as
    the fluid's exchange terms, so the fluid receives exactly -sum_p F_p. ``grad_p``: the
    ``nodal_gradient`` of p if already computed."""
    n = len(ex.K_p)
    if grad_p is None:
        grad_p = nodal_gradient(x, cells, p, ex.mass)
    ub = grain_averages(ex.ov, x, cells, u, n)
    gp = grain_averages(ex.ov, x, cells, grad_p, n)
    return ex.K_p[:, None] * (ub - ex.v_hat) - (ex.c_p * ex.volume)[:, None] * gp


def force_on_fluid(
    ex: Exchange,
    x: np.ndarray,
    cells: np.ndarray,
    u: np.ndarray,
    p: np.ndarray,
    grad_p: np.ndarray | None = None,
) -> np.ndarray:
    """The total force (per unit depth) the grains' exchange terms put on the fluid in its
    momentum equation, evaluated as the forms integrate them: -sum_i M_ii K_i (u_i - v_hat_i)
    (vertex quadrature) + sum_i phi_i int phi_i grad p. Newton's third law: it equals minus
    the sum of ``fluid_force_on_grains``."""
    f = ex.fields
    if grad_p is None:
        grad_p = nodal_gradient(x, cells, p, ex.mass)
    drag = -(ex.mass * f["K"])[:, None] * (u - f["v_hat"])
    press = f["phi"][:, None] * ex.mass[:, None] * grad_p
    return (drag + press).sum(axis=0)
