"""Rigid discs with non-smooth contact dynamics (Moreau-Jean), vectorised with numpy.

Leysens et al. (2025), section 3.2 (eqs 10-13) and eq (23): implicit Euler on the velocities,
contact impulses found so that at the end of the step no contact overlaps (Signorini, no
bounce) and every tangential impulse lies in the Coulomb cone |p_t| <= mu p_n. The contact
problem is solved by projected Gauss-Seidel over colour groups of contacts that share no body
(each group updated with whole-array operations, no Python loop over contacts), or by a
relaxed projected Jacobi over all contacts at once, both warm-started from the impulses the
same pairs had at the previous step.

Contact frame of a contact between body i and body j (j = -1 for a wall): n is the unit
normal from i to j, t = (-n_y, n_x). The relative velocity at the contact point is
u = v_j - v_i - (omega_i r_i + omega_j r_j) t, the impulse p = p_n n + p_t t acts on j (and -p
on i), and the torques are -r p_t on both bodies. A wall contact's second body is a body of
infinite mass that moves with the wall.

Bodies are stored as generalised velocities V = (v_x, v_y, omega) so that the solver's kernels
are written once over the rows of V; a 3D version would have six columns and spheres.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .walls import Wall, WallSet, closest_on_segments

METHODS = ("gauss-seidel", "jacobi")


@dataclass
class Grains:
    """Disc state: positions y (n, 2), velocities v (n, 2), angular velocities w (n,),
    radii r (n,), masses m (n,) per unit depth; moments of inertia of uniform discs,
    I = m r^2 / 2."""

    y: np.ndarray
    v: np.ndarray
    w: np.ndarray
    r: np.ndarray
    m: np.ndarray
    last_contacts: Contacts | None = None  # the previous step's impulses, for a warm start

    @property
    def inertia(self) -> np.ndarray:
        return 0.5 * self.m * self.r**2

    @property
    def count(self) -> int:
        return len(self.m)

    @classmethod
    def discs(cls, y, r, density: float) -> Grains:
        y = np.atleast_2d(np.asarray(y, dtype=float))
        r = np.broadcast_to(np.asarray(r, dtype=float), (len(y),)).copy()
        if (r <= 0).any() or density <= 0:
            raise ValueError("radii and density must be positive")
        m = density * np.pi * r**2  # per unit depth (2D discs)
        return cls(y=y, v=np.zeros_like(y), w=np.zeros(len(y)), r=r, m=m)

    def kinetic_energy(self) -> float:
        """Translational plus rotational kinetic energy (J per unit depth)."""
        return float(
            0.5 * (self.m * np.einsum("nd,nd->n", self.v, self.v)).sum()
            + 0.5 * (self.inertia * self.w**2).sum()
        )

    def rms_speed(self) -> float:
        """Root-mean-square speed, weighted by mass."""
        if not self.count:
            return 0.0
        v2 = np.einsum("nd,nd->n", self.v, self.v)
        return float(np.sqrt((self.m * v2).sum() / self.m.sum()))

    def max_speed(self) -> float:
        return float(np.sqrt(np.einsum("nd,nd->n", self.v, self.v).max())) if self.count else 0.0


# -- creating grains ---------------------------------------------------------------------------
def polydisperse_radii(n: int, radius: float, ratio: float, rng: np.random.Generator):
    """n radii uniform in [radius / ratio, radius * ratio] (the paper's polydispersity)."""
    if radius <= 0 or ratio < 1:
        raise ValueError(f"need radius > 0 and ratio >= 1, got {radius}, {ratio}")
    return rng.uniform(radius / ratio, radius * ratio, n)


def _inside_polygon(p: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd point-in-polygon test, vectorised over points and edges."""
    a, b = poly, np.roll(poly, -1, axis=0)
    x, y = p[:, 0:1], p[:, 1:2]
    cond = (a[:, 1] > y) != (b[:, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xc = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    return (np.count_nonzero(cond & (x < xc), axis=1) % 2) == 1


def fill_polygon(
    polygon,
    radius: float,
    density: float,
    ratio: float = 1.0,
    count: int | None = None,
    mass: float | None = None,
    seed: int = 0,
) -> Grains:
    """Discs of mean radius ``radius`` and polydispersity ``ratio`` in a polygon, bottom first.

    The centres sit on a hexagonal lattice of spacing 2 r_max, at least r_max from the
    polygon's edges, filled from the lowest row up; give ``count`` discs or a ``mass`` (per
    unit depth: radii are drawn until their mass reaches it). Raises ``ValueError`` if the
    polygon holds fewer. Radii come from a seeded generator: the same call gives the same
    grains. Settle them (``settle``) to get a packed column.
    """
    if (count is None) == (mass is None):
        raise ValueError("give exactly one of count and mass")
    rng = np.random.default_rng(seed)
    if count is not None:
        if count < 1:
            raise ValueError(f"count must be positive, got {count}")
        r = polydisperse_radii(count, radius, ratio, rng)
    else:
        if mass <= 0:
            raise ValueError(f"mass must be positive, got {mass}")
        mean_m = density * np.pi * radius**2 * (ratio**2 + 1 + ratio**-2) / 3
        r = polydisperse_radii(int(2 * mass / mean_m) + 10, radius, ratio, rng)
        cum = np.cumsum(density * np.pi * r**2)
        n = int(np.searchsorted(cum, mass))  # the first n + 1 reach the mass
        if n + 1 < len(r) and n > 0 and abs(cum[n - 1] - mass) < abs(cum[n] - mass):
            n -= 1
        r = r[: n + 1]
    poly = np.asarray(polygon, dtype=float)
    rmax = radius * ratio
    s = 2 * rmax * (1 + 1e-6)
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    rows = np.arange(lo[1] + rmax, hi[1], s * np.sqrt(3) / 2)
    cols = np.arange(lo[0] + rmax, hi[0] + s, s)
    X, Y = np.meshgrid(cols, rows)
    X = X + 0.5 * s * (np.arange(len(rows)) % 2)[:, None]
    p = np.column_stack([X.ravel(), Y.ravel()])
    p = p[_inside_polygon(p, poly)]
    a, b = poly, np.roll(poly, -1, axis=0)
    if len(p):
        _, d = closest_on_segments(
            np.repeat(p, len(a), axis=0), np.tile(a, (len(p), 1)), np.tile(b, (len(p), 1))
        )
        p = p[d.reshape(len(p), len(a)).min(axis=1) >= rmax * (1 - 1e-9)]
    if len(p) < len(r):
        raise ValueError(
            f"the region holds {len(p)} discs of radius up to {rmax:g} m, {len(r)} asked for"
        )
    p = p[np.lexsort((p[:, 0], p[:, 1]))][: len(r)]
    return Grains.discs(deposit(p, r, rmax), r, density)


def deposit(p: np.ndarray, r: np.ndarray, rmax: float) -> np.ndarray:
    """Drop lattice discs straight down, row by row from the lowest, until each touches a disc
    already placed below or reaches the lowest lattice site of its column: the geometric part
    of settling (the discs then need only small motions to come to rest). Rows, not discs,
    are looped over; each row is one vectorised query."""
    p = p.copy()
    rows = np.unique(np.round(p[:, 1] / rmax, 6))
    row_of = np.searchsorted(rows, np.round(p[:, 1] / rmax, 6))
    # lowest lattice site under each disc: the floor it would sit on with radius rmax
    xs = cKDTree(p[:, :1])
    floor = np.array([p[nb, 1].min() for nb in xs.query_ball_point(p[:, :1], 0.5 * rmax)])
    floor = floor - rmax + r
    placed = np.zeros(len(p), dtype=bool)
    for k in range(len(rows)):
        now = np.flatnonzero(row_of == k)
        y = floor[now].copy()
        if placed.any():
            below = np.flatnonzero(placed)
            tree = cKDTree(p[below, :1])
            cand = tree.query_ball_point(p[now, :1], r[now] + rmax)
            cnt = np.fromiter((len(c) for c in cand), dtype=np.int64, count=len(cand))
            if cnt.sum():
                who = np.repeat(np.arange(len(now)), cnt)
                other = below[np.concatenate([np.asarray(c, dtype=np.int64) for c in cand])]
                dx = p[now[who], 0] - p[other, 0]
                reach = (r[now[who]] + r[other]) ** 2 - dx**2
                ok = reach > 0
                h = np.full(len(who), -np.inf)
                h[ok] = p[other[ok], 1] + np.sqrt(reach[ok])
                top = np.full(len(now), -np.inf)
                np.maximum.at(top, who, h)
                y = np.maximum(y, top)
        p[now, 1] = np.minimum(p[now, 1], y)
        placed[now] = True
    return p


# -- contacts ----------------------------------------------------------------------------------
@dataclass
class Contacts:
    """Candidate contacts of one step: bodies (j = -1 for a wall), normal, gap, and for wall
    contacts the wall velocity."""

    i: np.ndarray
    j: np.ndarray
    n: np.ndarray
    gap: np.ndarray
    wall_velocity: np.ndarray
    mu: np.ndarray
    key: np.ndarray  # identifies the pair across steps: i, and j or the wall segment
    wall_segment: np.ndarray  # segment index for wall contacts, -1 otherwise
    p_n: np.ndarray = field(default=None)
    p_t: np.ndarray = field(default=None)
    colour: np.ndarray = field(default=None)  # Gauss-Seidel colour (-1: not coloured yet)
    dt: float = 0.0  # the step the impulses belong to

    def __post_init__(self):
        if self.p_n is None:
            self.p_n = np.zeros(len(self.i))
            self.p_t = np.zeros(len(self.i))
        if self.colour is None:
            self.colour = np.full(len(self.i), -1, dtype=np.int64)

    @property
    def count(self) -> int:
        return len(self.i)

    @property
    def active(self) -> int:
        """Contacts that carry an impulse."""
        return int(np.count_nonzero(self.p_n > 0))


def detect(g: Grains, walls: WallSet | None, margin: float, mu: float, mu_wall: float) -> Contacts:
    """Disc-disc and disc-wall pairs whose gap is below ``margin`` (which should cover the
    step's motion), with their normals and gaps."""
    nb = g.count
    rmax = float(g.r.max()) if nb else 0.0
    if nb > 1:
        pairs = cKDTree(g.y).query_pairs(2 * rmax + margin, output_type="ndarray")
    else:
        pairs = np.empty((0, 2), dtype=np.int64)
    i, j = pairs[:, 0], pairs[:, 1]
    d = g.y[j] - g.y[i]
    dist = np.sqrt(np.einsum("kd,kd->k", d, d))
    gap = dist - g.r[i] - g.r[j]
    keep = gap < margin
    i, j, d, dist, gap = i[keep], j[keep], d[keep], dist[keep], gap[keep]
    n = d / dist[:, None]
    wv = np.zeros((len(i), 2))
    mus = np.full(len(i), mu)
    key = i * (nb + 1) + j
    seg = np.full(len(i), -1)
    if walls is not None and walls.n_segments and nb:
        pi, si = walls.candidates(g.y, rmax + margin)
        c, dw = closest_on_segments(g.y[pi], walls.a[si], walls.b[si])
        gw = dw - g.r[pi]
        ok = (gw < margin) & (dw > 0)
        pi, si, c, dw, gw = pi[ok], si[ok], c[ok], dw[ok], gw[ok]
        nw = (c - g.y[pi]) / dw[:, None]
        i = np.concatenate([i, pi])
        j = np.concatenate([j, np.full(len(pi), -1)])
        n = np.concatenate([n, nw])
        gap = np.concatenate([gap, gw])
        wv = np.concatenate([wv, walls.velocity(si, c)])
        mus = np.concatenate([mus, np.full(len(pi), mu_wall)])
        sid = walls.segment_id[si]  # stable across steps, even when a wall is removed
        key = np.concatenate([key, -(pi * (walls.n_all_segments + 1) + sid + 1)])
        seg = np.concatenate([seg, si])
    return Contacts(i=i, j=j, n=n, gap=gap, wall_velocity=wv, mu=mus, key=key, wall_segment=seg)


def warm_start(c: Contacts, previous: Contacts | None) -> None:
    """Start from the impulses the same pairs had at the previous step (zero for new ones)."""
    if previous is None or previous.count == 0 or c.count == 0:
        return
    order = np.argsort(previous.key)
    keys = previous.key[order]
    pos = np.clip(np.searchsorted(keys, c.key), 0, len(keys) - 1)
    same = keys[pos] == c.key
    # impulses are forces times the step: scale them if the step changed (settling to run)
    scale = c.dt / previous.dt if c.dt and previous.dt else 1.0
    c.p_n[same] = scale * previous.p_n[order][pos[same]]
    c.p_t[same] = scale * previous.p_t[order][pos[same]]
    c.colour[same] = previous.colour[order][pos[same]]


def colour_contacts(
    i: np.ndarray, j: np.ndarray, seed: int = 0, keep: np.ndarray | None = None
) -> list[np.ndarray]:
    """Split contacts into colours in which no two share a body (j < 0, a wall, is shared by
    none), vectorised greedy colouring of Jones-Plassmann's kind.

    Each round takes the contacts whose priority is the lowest among the uncoloured contacts
    on each of their bodies (they share no body with one another) and gives each the lowest
    colour not yet used on either of its bodies, tracked as a bit mask per body. Priorities
    are a seeded random permutation: in contact order a chain of touching discs would take
    one round per disc. The number of colours stays close to the sequential greedy one (at
    most twice the largest number of contacts on a body, minus one).

    ``keep``: a colour per contact to keep (-1: colour it), e.g. the colours the same pairs
    had at the previous step, which stay valid: only the new contacts are coloured then.
    """
    if np.any(i == j):
        raise ValueError("a contact joins a body to itself")
    n = len(i)
    nb = int(max(i.max(initial=-1), j.max(initial=-1))) + 1
    left = np.random.default_rng(seed).permutation(n)  # contacts left, in priority order
    colour = np.full(n, -1, dtype=np.int64)
    used = np.zeros(nb + 1, dtype=np.uint64)  # colours used on each body; slot nb: walls
    if keep is not None and np.any(keep >= 0):
        kept = np.flatnonzero(keep >= 0)
        colour[kept] = keep[kept]
        bit = np.left_shift(np.uint64(1), keep[kept].astype(np.uint64))
        np.bitwise_or.at(used, i[kept], bit)
        on = j[kept] >= 0
        np.bitwise_or.at(used, j[kept][on], bit[on])
        left = left[colour[left] < 0]
    while len(left):
        il, jl = i[left], j[left]
        on = jl >= 0
        rank = np.arange(len(left))
        # fancy assignment keeps the last of repeated indices: write in reverse so that the
        # lowest rank lands in each body's slot
        fi = np.full(nb, len(left))
        fi[il[::-1]] = rank[::-1]
        fj = np.full(nb, len(left))
        fj[jl[on][::-1]] = rank[on][::-1]
        first = np.minimum(fi, fj)
        take = (first[il] == rank) & (~on | (first[np.maximum(jl, 0)] == rank))
        k = left[take]
        ib, jb = i[k], np.where(j[k] >= 0, j[k], nb)
        busy = used[ib] | np.where(j[k] >= 0, used[jb], np.uint64(0))
        free = ~busy & (busy + np.uint64(1))  # lowest clear bit
        if np.any(free == 0):
            raise RuntimeError("more than 64 contact colours: a body has over 32 contacts")
        colour[k] = np.log2(free.astype(np.float64)).astype(np.int64)
        used[ib] |= free
        used[jb] |= np.where(j[k] >= 0, free, np.uint64(0))
        left = left[~take]
    order = np.argsort(colour, kind="stable")
    bounds = np.searchsorted(colour[order], np.arange(colour.max(initial=-1) + 2))
    groups = [order[bounds[c] : bounds[c + 1]] for c in range(len(bounds) - 1)]
    return [k for k in groups if len(k)]  # kept colours may have left gaps


# -- the contact problem -----------------------------------------------------------------------
@dataclass
class SolveInfo:
    iterations: int
    residual: float
    contacts: Contacts | None
    converged: bool = True


def _body_arrays(g: Grains, c: Contacts):
    """Generalised velocities V (bodies then one infinite-mass body per wall contact), their
    inverse masses, and each contact's two body rows a, b."""
    nb = g.count
    wall = c.j < 0
    nw = int(np.count_nonzero(wall))
    b = c.j.copy()
    b[wall] = nb + np.arange(nw)
    V = np.zeros((nb + nw, 3))
    V[:nb, :2], V[:nb, 2] = g.v, g.w
    V[nb:, :2] = c.wall_velocity[wall]
    inv = np.zeros((nb + nw, 3))
    inv[:nb, 0] = inv[:nb, 1] = 1.0 / g.m
    inv[:nb, 2] = 1.0 / g.inertia
    rb = np.where(wall, 0.0, g.r[np.maximum(c.j, 0)])
    return V, inv, c.i, b, g.r[c.i], rb


def contact_operators(n: np.ndarray, ra: np.ndarray, rb: np.ndarray):
    """Per contact, the rows G_a, G_b (k, 2, 3) that map the two bodies' generalised
    velocities to the relative velocity (u_n, u_t) = G_b V_b - G_a V_a, so that an impulse P
    changes them by inv_M_a G_a^T P (with a minus sign) and inv_M_b G_b^T P."""
    k = len(n)
    t = np.column_stack([-n[:, 1], n[:, 0]])
    Ga = np.zeros((k, 2, 3))
    Gb = np.zeros((k, 2, 3))
    Ga[:, 0, :2] = Gb[:, 0, :2] = n
    Ga[:, 1, :2] = Gb[:, 1, :2] = t
    Ga[:, 1, 2] = ra
    Gb[:, 1, 2] = -rb
    return Ga, Gb


def solve_contacts(
    g: Grains,
    c: Contacts,
    dt: float,
    tol: float,
    max_iter: int = 1000,
    relax: float = 1.0,
    method: str = "gauss-seidel",
) -> SolveInfo:
    """Projected Gauss-Seidel or Jacobi on the contact impulses; updates g.v, g.w in place.

    The impulses of ``c`` are the starting point (a warm start): their velocity changes are
    added first. ``"gauss-seidel"``: contacts are coloured so that no two of a
    colour share a body, and the colours are swept in turn, each with whole-array operations.
    ``"jacobi"``: all contacts at once, each body receiving its contacts' corrections divided
    by their number (times ``relax``). Per contact the normal and tangential parts decouple
    for discs (W_nt = 0), so the local problem is solved exactly: Signorini on the end-of-step
    gap, u_n >= -gap / dt, then the Coulomb cone. Convergence: the largest change of a
    contact's relative velocity in a sweep is below ``tol`` (m/s).
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, not {method!r}")
    if c.count == 0:
        return SolveInfo(0, 0.0, c)
    V, inv, a, b, ra, rb = _body_arrays(g, c)
    Ga, Gb = contact_operators(c.n, ra, rb)
    Ra = inv[a][:, None, :] * Ga  # velocity change of a per unit impulse (before the minus)
    Rb = inv[b][:, None, :] * Gb
    W = np.einsum("kcd,kcd->kc", Ga, Ra) + np.einsum("kcd,kcd->kc", Gb, Rb)  # W_nn, W_tt
    iW = 1.0 / W
    target = -c.gap / dt
    mu = c.mu
    P = np.column_stack([c.p_n, c.p_t])
    _scatter(V, a, b, np.einsum("kc,kcd->kd", P, Ra), np.einsum("kc,kcd->kd", P, Rb))
    if method == "gauss-seidel":
        groups = colour_contacts(a, np.where(c.j < 0, -1, b), keep=c.colour)
        order = np.concatenate(groups)
        for col, k in enumerate(groups):
            c.colour[k] = col
        bounds = np.cumsum([0] + [len(k) for k in groups])
        # contiguous colours: every per-colour array below is a slice, not a copy
        a, b, Ga, Gb, Ra, Rb, W, iW, target, mu, P = (
            x[order] for x in (a, b, Ga, Gb, Ra, Rb, W, iW, target, mu, P)
        )
        slices = [slice(s, e) for s, e in itertools.pairwise(bounds)]
    else:
        order = None
        slices = [slice(0, c.count)]
        nrows = len(V)
        count = np.bincount(a, minlength=nrows) + np.bincount(b, minlength=nrows)
        # one share per contact, so that both bodies receive the same impulse correction
        share = (relax / np.maximum(count[a], count[b]))[:, None]
    res = np.inf
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007
        res = 0.0
        for s in slices:
            Va, Vb = V[a[s]], V[b[s]]
            U = np.einsum("kcd,kd->kc", Gb[s], Vb) - np.einsum("kcd,kd->kc", Ga[s], Va)
            Ps = P[s]
            pn = np.maximum(Ps[:, 0] - (U[:, 0] - target[s]) * iW[s, 0], 0.0)
            lim = mu[s] * pn
            pt = np.minimum(np.maximum(Ps[:, 1] - U[:, 1] * iW[s, 1], -lim), lim)
            dP = np.column_stack([pn - Ps[:, 0], pt - Ps[:, 1]])
            res = max(res, float(np.abs(dP * W[s]).max()))
            if order is not None:
                P[s] = np.column_stack([pn, pt])
                V[a[s]] = Va - np.einsum("kc,kcd->kd", dP, Ra[s])
                V[b[s]] = Vb + np.einsum("kc,kcd->kd", dP, Rb[s])
            else:
                dP *= share  # each contact takes a share of its correction
                P += dP
                _scatter(V, a, b, np.einsum("kc,kcd->kd", dP, Ra), np.einsum("kc,kcd->kd", dP, Rb))
        if res < tol:
            break
    if order is not None:
        back = np.empty_like(order)
        back[order] = np.arange(len(order))
        P = P[back]
    c.p_n, c.p_t = P[:, 0].copy(), P[:, 1].copy()
    nb = g.count
    g.v[:] = V[:nb, :2]
    g.w[:] = V[:nb, 2]
    return SolveInfo(it, res, c, converged=res < tol)


def _scatter(V: np.ndarray, a: np.ndarray, b: np.ndarray, dVa, dVb) -> None:
    """V[a] -= dVa and V[b] += dVb, summing over contacts that share a body."""
    for d in range(V.shape[1]):
        V[:, d] -= np.bincount(a, dVa[:, d], minlength=len(V))
        V[:, d] += np.bincount(b, dVb[:, d], minlength=len(V))


# -- time stepping -----------------------------------------------------------------------------
@dataclass(frozen=True)
class ContactLaw:
    """Coulomb friction between grains (mu) and with walls (mu_wall); the contact problem's
    tolerance ``tol`` on a displacement (m): a sweep has converged when the largest change
    of a contact's relative velocity times dt is below it."""

    mu: float = 0.5
    mu_wall: float = 0.5
    tol: float = 1e-9
    max_iter: int = 1000
    method: str = "gauss-seidel"
    relax: float = 1.0

    def __post_init__(self):
        if self.mu < 0 or self.mu_wall < 0:
            raise ValueError("friction coefficients must be non-negative")
        if not self.tol > 0 or self.max_iter < 1:
            raise ValueError("tol must be positive and max_iter at least 1")
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, not {self.method!r}")


def step(
    g: Grains,
    dt: float,
    gravity,
    walls: WallSet | None = None,
    law: ContactLaw | None = None,
    force: np.ndarray | None = None,
    timer=None,
) -> SolveInfo:
    """One Moreau-Jean step: free velocities with gravity (and ``force`` per grain, N per
    unit depth), contact impulses, then positions (eq 23). Walls are moved to the end of the
    step. ``timer`` (a ``StageTimer``) receives "dem-detect" and "dem-solve"."""
    law = law or ContactLaw()
    t0 = time.perf_counter()
    g.v += dt * np.asarray(gravity, dtype=float)
    if force is not None:
        g.v += dt * force / g.m[:, None]
    margin = 2.0 * g.max_speed() * dt + 1e-3 * float(g.r.min())
    if walls is not None:
        margin += 2.0 * walls.max_speed() * dt
    c = detect(g, walls, margin, law.mu, law.mu_wall)
    c.dt = dt
    warm_start(c, g.last_contacts)
    t1 = time.perf_counter()
    info = solve_contacts(
        g, c, dt, law.tol / dt, max_iter=law.max_iter, relax=law.relax, method=law.method
    )
    g.last_contacts = c
    g.y += dt * g.v
    if walls is not None:
        walls.move_to(walls.t + dt)
    if timer is not None:
        timer.add("dem-detect", t1 - t0)
        timer.add("dem-solve", time.perf_counter() - t1)
    return info


def substeps(dt: float, g: Grains, fraction: float = 0.1, force=None, gravity=None) -> int:
    """Number of solid sub-steps in a step dt: enough that no grain moves more than
    ``fraction`` of the smallest diameter per sub-step (section 4.7), judged on the present
    speeds plus what gravity and ``force`` add over dt."""
    if not g.count:
        return 1
    v = np.sqrt(np.einsum("nd,nd->n", g.v, g.v))
    acc = np.zeros(g.count)
    if gravity is not None:
        acc += float(np.linalg.norm(gravity))
    if force is not None:
        acc += np.linalg.norm(force, axis=1) / g.m
    vmax = float((v + acc * dt).max())
    return max(1, math.ceil(vmax * dt / (fraction * 2 * float(g.r.min()))))


@dataclass
class AdvanceInfo:
    substeps: int
    iterations: int  # the largest of the sub-steps
    residual: float
    contacts: Contacts | None
    converged: bool


def advance(
    g: Grains,
    dt: float,
    gravity,
    walls: WallSet | None = None,
    law: ContactLaw | None = None,
    force: np.ndarray | None = None,
    fraction: float = 0.1,
    timer=None,
) -> AdvanceInfo:
    """Advance the grains by dt in as many sub-steps as ``substeps`` asks for, with a
    constant external ``force`` over the step."""
    n = substeps(dt, g, fraction, force, gravity)
    its, res, ok, info = 0, 0.0, True, None
    for _ in range(n):
        info = step(g, dt / n, gravity, walls, law, force, timer)
        its, res, ok = max(its, info.iterations), max(res, info.residual), ok and info.converged
    return AdvanceInfo(n, its, res, info.contacts, ok)


def settle(
    g: Grains,
    walls: WallSet,
    gravity,
    law: ContactLaw,
    dt: float,
    rest_speed: float,
    max_time: float,
    hold: float = 0.05,
    damping: float = 0.0,
) -> tuple[float, int]:
    """Let the grains fall and pack under gravity, with the walls held where they are, until
    their root-mean-square speed has stayed below ``rest_speed`` for ``hold`` seconds; then
    set them at rest. (Not the largest speed: with a loose contact tolerance single grains
    jitter at about tol / dt, and a column of thousands always has one above any threshold.)
    ``damping`` (per step, in [0, 1)) takes that fraction of every velocity away before each
    step, so that the grains compact gently instead of falling onto one another. Returns the
    time and steps it took; raises ``RuntimeError`` if they still move after ``max_time``.
    """
    if not 0.0 <= damping < 1.0:
        raise ValueError(f"damping must be in [0, 1), got {damping}")
    t0 = walls.t
    still = WallSet([Wall(w.name, w.points_at(t0)) for w in walls.walls if w.present(t0)])
    g.last_contacts = None
    t, n, quiet = 0.0, 0, 0.0
    while t < max_time:
        g.v *= 1.0 - damping
        g.w *= 1.0 - damping
        step(g, dt, gravity, still, law)
        t, n = t + dt, n + 1
        quiet = quiet + dt if g.rms_speed() < rest_speed else 0.0
        if quiet >= hold:
            g.v[:] = 0.0
            g.w[:] = 0.0
            return t, n
    raise RuntimeError(
        f"grains still move at {g.rms_speed():.3g} m/s (rms) after settling for {max_time} s "
        f"(rest speed {rest_speed} m/s)"
    )


# -- diagnostics -------------------------------------------------------------------------------
def max_overlap(g: Grains, walls: WallSet | None = None) -> float:
    """The largest interpenetration (m) between two discs or a disc and a wall (0 if none)."""
    c = detect(g, walls, 0.0, 0.0, 0.0)
    return float(max(0.0, -c.gap.min())) if c.count else 0.0


def contact_network(g: Grains, gap: float) -> np.ndarray:
    """Label of each grain's cluster: grains closer than ``gap`` are connected."""
    if g.count < 2:
        return np.zeros(g.count, dtype=np.int64)
    rmax = float(g.r.max())
    pairs = cKDTree(g.y).query_pairs(2 * rmax + gap, output_type="ndarray")
    i, j = pairs[:, 0], pairs[:, 1]
    d = np.linalg.norm(g.y[j] - g.y[i], axis=1) - g.r[i] - g.r[j]
    keep = d < gap
    A = coo_matrix((np.ones(keep.sum()), (i[keep], j[keep])), shape=(g.count, g.count))
    _, labels = connected_components(A, directed=False)
    return labels


def main_body(g: Grains, gap: float) -> np.ndarray:
    """Mask of the grains in the largest cluster of the contact network (grains closer than
    ``gap``): the pile without the grains that rolled or bounced away from it."""
    labels = contact_network(g, gap)
    if not len(labels):
        return np.zeros(0, dtype=bool)
    return labels == np.bincount(labels).argmax()


def surface_slope(g: Grains, mask: np.ndarray, lo: float = 0.15, hi: float = 0.85) -> float:
    """Angle (degrees) of the free surface of a pile: the top of the grains in ``mask`` is
    taken per column of width 2 r_max along x, and a line is fitted through the columns whose
    top lies between ``lo`` and ``hi`` of the pile's height (the flank, not the plateau or
    the toe)."""
    y, r = g.y[mask], g.r[mask]
    w = 2 * float(r.max())
    col = np.floor((y[:, 0] - y[:, 0].min()) / w).astype(np.int64)
    top = np.full(col.max() + 1, -np.inf)
    np.maximum.at(top, col, y[:, 1] + r)
    x = (np.arange(len(top)) + 0.5) * w
    base = float((y[:, 1] - r).min())
    h = top - base
    keep = np.isfinite(h) & (h >= lo * h.max()) & (h <= hi * h.max())
    if keep.sum() < 3:
        return float("nan")
    slope = np.polyfit(x[keep], h[keep], 1)[0]
    return float(np.degrees(np.arctan(abs(slope))))
