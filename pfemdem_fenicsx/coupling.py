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
from scipy.spatial import cKDTree


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _edge_piece(p: np.ndarray, q: np.ndarray, R: np.ndarray):
    """Signed area and first moment (about the centre) of disc(0, R) cut by the triangle
    (0, p, q), for arrays of p, q (k, 2) relative to the disc centre."""
    d = q - p
    a = np.einsum("kd,kd->k", d, d)
    b = np.einsum("kd,kd->k", p, d)
    c = np.einsum("kd,kd->k", p, p) - R**2
    disc = b * b - a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        sq = np.sqrt(np.maximum(disc, 0.0))
        a_safe = np.where(a > 0, a, 1.0)
        s1 = np.clip((-b - sq) / a_safe, 0.0, 1.0)
        s2 = np.clip((-b + sq) / a_safe, 0.0, 1.0)
    chord = (disc > 0) & (a > 0) & (s2 > s1)
    s1 = np.where(chord, s1, 0.0)
    s2 = np.where(chord, s2, 0.0)
    u = p + s1[:, None] * d  # where the edge enters the disc (p itself if p is inside)
    v = p + s2[:, None] * d  # where it leaves
    # without a chord the whole piece is the sector from p to q: make u = v = p there
    u = np.where(chord[:, None], u, p)
    v = np.where(chord[:, None], v, p)
    area = np.zeros(len(p))
    moment = np.zeros((len(p), 2))
    # triangle (0, u, v)
    tri = 0.5 * _cross(u, v)
    area += tri
    moment += tri[:, None] * (u + v) / 3.0
    # sectors p -> u and v -> q (angles signed, directions from the centre). The first
    # moment of the sector from angle a0 to a1 is R^3 / 3 (sin a1 - sin a0, cos a0 - cos a1),
    # and (cos, sin) of a0 and a1 are the unit directions of s and e: no trigonometry but the
    # one angle the area needs (a zero vector, a vertex on the centre, has no direction and
    # spans no sector)
    for s, e in ((p, u), (v, q)):
        theta = np.arctan2(_cross(s, e), np.einsum("kd,kd->k", s, e))
        ls = np.sqrt(np.einsum("kd,kd->k", s, s))
        le = np.sqrt(np.einsum("kd,kd->k", e, e))
        ds = s / np.where(ls > 0, ls, 1.0)[:, None]
        de = e / np.where(le > 0, le, 1.0)[:, None]
        area += 0.5 * R**2 * theta
        moment[:, 0] += R**3 / 3.0 * (de[:, 1] - ds[:, 1])
        moment[:, 1] += R**3 / 3.0 * (ds[:, 0] - de[:, 0])
    return area, moment


def disc_triangle_overlap(
    centre: np.ndarray, radius: np.ndarray, tri: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Area and centroid of the intersection of discs (centre (k, 2), radius (k,)) with
    triangles (k, 3, 2), pair by pair. Where the area is zero the centroid is the disc centre.
    Either orientation of the triangle is accepted."""
    centre = np.asarray(centre, dtype=float)
    R = np.broadcast_to(np.asarray(radius, dtype=float), (len(centre),))
    rel = np.asarray(tri, dtype=float) - centre[:, None, :]
    area = np.zeros(len(centre))
    moment = np.zeros((len(centre), 2))
    for e in range(3):
        a, m = _edge_piece(rel[:, e], rel[:, (e + 1) % 3], R)
        area += a
        moment += m
    sign = np.sign(_cross(rel[:, 1] - rel[:, 0], rel[:, 2] - rel[:, 0]))
    area *= sign
    moment *= sign[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        centroid = centre + np.where(area[:, None] > 0, moment / area[:, None], 0.0)
    return np.maximum(area, 0.0), centroid


@dataclass
class Overlaps:
    """Every non-empty piece of a grain in a mesh element: grain, cell, area, centroid."""

    grain: np.ndarray
    cell: np.ndarray
    area: np.ndarray
    centroid: np.ndarray
    _lam: np.ndarray | None = None

    def grain_area(self, n_grains: int) -> np.ndarray:
        return np.bincount(self.grain, self.area, minlength=n_grains)

    def weights(self, x: np.ndarray, cells: np.ndarray) -> np.ndarray:
        """P1 shape functions (pieces, 3) at the pieces' centroids, computed once: the
        overlaps belong to the mesh (x, cells) they were found on."""
        if self._lam is None:
            self._lam = p1_weights(x, cells, self.cell, self.centroid)
        return self._lam


def mesh_overlaps(
    y: np.ndarray, r: np.ndarray, x: np.ndarray, cells: np.ndarray, tol: float = 0.0
) -> Overlaps:
    """The pieces of discs (y, r) in triangles (x[cells]): candidates from a k-d tree of the
    cell centroids searched within r + the largest centroid-to-vertex distance, then the
    exact overlaps of all candidates at once. Pieces with area <= tol * pi r^2 are dropped."""
    tri = x[cells][:, :, :2]
    cen = tri.mean(axis=1)
    own = np.linalg.norm(tri - cen[:, None, :], axis=2).max(axis=1)  # each cell's reach
    reach = float(own.max())
    if len(y) == 0 or len(cells) == 0:
        e = np.empty(0, dtype=np.int64)
        return Overlaps(e, e, np.empty(0), np.empty((0, 2)))
    pairs = cKDTree(y).sparse_distance_matrix(
        cKDTree(cen), float(r.max()) + reach, output_type="ndarray"
    )
    grain, cell = pairs["i"].astype(np.int64), pairs["j"].astype(np.int64)
    near = pairs["v"] < r[grain] + own[cell]
    grain, cell = grain[near], cell[near]
    area, centroid = disc_triangle_overlap(y[grain], r[grain], tri[cell])
    keep = area > tol * np.pi * r[grain] ** 2
    return Overlaps(grain[keep], cell[keep], area[keep], centroid[keep])


def p1_weights(x: np.ndarray, cells: np.ndarray, cell: np.ndarray, pts: np.ndarray):
    """Barycentric coordinates (k, 3) of points ``pts`` in triangles ``cells[cell]``: the P1
    shape functions of the three nodes there."""
    t = x[cells[cell]][:, :, :2]
    T = np.stack([t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]], axis=2)  # (k, 2, 2)
    lam = np.linalg.solve(T, (pts - t[:, 0])[:, :, None])[:, :, 0]
    return np.column_stack([1.0 - lam.sum(axis=1), lam])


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
    lam = ov.weights(x, cells)
    w = lam * ov.area[:, None]  # (k, 3)
    nodes = cells[ov.cell]
    if values is None:
        return np.bincount(nodes.ravel(), w.ravel(), minlength=len(x))
    vals = np.asarray(values)[ov.grain]
    if vals.ndim == 1:
        return np.bincount(nodes.ravel(), (w * vals[:, None]).ravel(), minlength=len(x))
    out = np.zeros((len(x), vals.shape[1]))
    for d in range(vals.shape[1]):
        out[:, d] = np.bincount(nodes.ravel(), (w * vals[:, d : d + 1]).ravel(), minlength=len(x))
    return out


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
    lam = ov.weights(x, cells)
    vals = np.einsum("pa,pak->pk", lam, np.asarray(nodal)[cells[ov.cell]])
    area = ov.grain_area(n_grains)
    out = np.zeros((n_grains, vals.shape[1]))
    for k in range(vals.shape[1]):
        out[:, k] = np.bincount(ov.grain, ov.area * vals[:, k], minlength=n_grains)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(area[:, None] > 0, out / area[:, None], 0.0)


def reaction_on_fluid(ov: Overlaps, x, cells, force: np.ndarray, n_nodes: int) -> np.ndarray:
    """Nodal loads (n_nodes, k) of the reaction -F_p of each grain's fluid force, spread over
    the grain's pieces by area and onto nodes by the P1 shape functions at the centroids (the
    right-hand side of eq 18). The nodal loads add up to -sum_p F_p: Newton's third law holds
    element by element, to round-off."""
    area = ov.grain_area(len(force))
    share = ov.area / area[ov.grain]
    lam = ov.weights(x, cells)
    nodes = cells[ov.cell].ravel()
    out = np.zeros((n_nodes, force.shape[1]))
    for k in range(force.shape[1]):
        w = -(share * force[ov.grain, k])[:, None] * lam
        out[:, k] = np.bincount(nodes, w.ravel(), minlength=n_nodes)
    return out


def exchange_fields(
    ov: Overlaps, x, cells, beta: np.ndarray, v_hat: np.ndarray, mass: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Nodal K (per unit area) and v_hat for ``forms.grain_exchange_form``: each grain's drag
    factor beta_p (kg/s) is spread over its pieces by area and onto nodes by P1 weights,
    K_i = sum_p beta_p s_pi / M_ii, and v_hat_i is the beta s-weighted mean of the grains'
    v_hat_p. With vertex quadrature the fluid then loses sum_i M_ii K_i (u_i - v_hat_i) =
    sum_p beta_p (u_avg,p - v_hat_p): exactly the drag the grains receive."""
    area = ov.grain_area(len(beta))
    lam = ov.weights(x, cells)
    w = (beta[ov.grain] * ov.area / area[ov.grain])[:, None] * lam  # (pieces, 3)
    nodes = cells[ov.cell].ravel()
    bw = np.bincount(nodes, w.ravel(), minlength=len(x))
    vh = np.zeros((len(x), v_hat.shape[1]))
    for k in range(v_hat.shape[1]):
        vh[:, k] = np.bincount(nodes, (w * v_hat[ov.grain, k][:, None]).ravel(), minlength=len(x))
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
    t = x[cells][:, :, :2]
    T = np.stack([t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]], axis=1)  # rows: edge vectors
    dp = np.stack([p[cells[:, 1]] - p[cells[:, 0]], p[cells[:, 2]] - p[cells[:, 0]]], axis=1)
    grad = np.linalg.solve(T, dp[:, :, None])[:, :, 0]  # (cells, 2)
    area = 0.5 * np.abs(_cross(T[:, 0], T[:, 1]))
    out = np.zeros((len(x), grad.shape[1]))
    for k in range(grad.shape[1]):
        out[:, k] = np.bincount(
            cells.ravel(), np.repeat(area * grad[:, k] / 3.0, 3), minlength=len(x)
        )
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
    K, vh = exchange_fields(ov, x, cells, K_p, v_hat, safe_mass)
    phi = project_solid_fraction(x, cells, ov, c_p) / safe_mass
    q = project_solid_fraction(x, cells, ov, c_p[:, None] * v_hat) / safe_mass[:, None]
    kappa_p = c_p * dt * volume / m if scheme == "semi-implicit" else np.zeros(n)
    kappa = project_solid_fraction(x, cells, ov, kappa_p) / safe_mass
    flux = project_solid_fraction(x, cells, ov, v)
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
