"""The contacts of one NSCD step: detection, warm start, colouring and the contact problem.

Leysens et al. (2025), section 3.2 (eqs 10-13): at the end of a step no contact overlaps
(Signorini, no bounce) and every tangential impulse lies in the Coulomb cone
|p_t| <= mu p_n. The problem is solved by projected Gauss-Seidel over colour groups of
contacts that share no body (each group updated with whole-array operations, no Python loop
over contacts), or by a relaxed projected Jacobi over all contacts at once, both
warm-started from the impulses the same pairs had at the previous step.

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
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from . import contact_kernels as ck
from .walls import WallSet, closest_on_segments

if TYPE_CHECKING:
    from .grains import Grains

METHODS = ("gauss-seidel", "jacobi", "apgd")
BACKENDS = ("numpy", "compiled")
CRITERIA = ("change", "overlap", "normal")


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
    pair: np.ndarray | None = None  # disc contacts: index in the Verlet list (walls: -1)
    listing: tuple | None = None  # which Verlet list and build the pair indices refer to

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


class NeighbourList:
    """Disc pairs within 2 r_max + ``skin`` of one another when the list was built (a Verlet
    list), reused until some disc has moved more than (skin - margin) / 2 since: until then
    every pair with a gap below ``margin`` is on it (a pair off it was farther apart than
    2 r_max + skin, and each of its discs has moved less than half the difference)."""

    def __init__(self, skin: float):
        if not skin > 0:
            raise ValueError(f"the Verlet skin must be positive, got {skin}")
        self.skin = skin
        self.pairs = np.empty((0, 2), dtype=np.int64)
        self.y0 = None
        self.r0 = None
        self.builds = 0
        self.uses = 0

    def pairs_for(self, y: np.ndarray, r: np.ndarray, margin: float) -> np.ndarray:
        """The listed pairs, rebuilt first if the discs moved too far (or changed)."""
        if margin >= self.skin:
            raise ValueError(
                f"detection margin {margin:.3g} m exceeds the Verlet skin {self.skin:.3g} m"
            )
        stale = self.y0 is None or len(y) != len(self.y0) or not np.array_equal(r, self.r0)
        if not stale:
            d = y - self.y0
            stale = (
                float(np.einsum("nd,nd->n", d, d).max(initial=0.0))
                > (0.5 * (self.skin - margin)) ** 2
            )
        if stale:
            pairs = _pairs_within(y, 2 * float(r.max(initial=0.0)) + self.skin)
            # from the top down: the order the compiled Gauss-Seidel sweeps the contacts in
            top = np.maximum(y[pairs[:, 0], 1], y[pairs[:, 1], 1])
            self.pairs = np.ascontiguousarray(pairs[np.argsort(-top, kind="stable")])
            self.y0, self.r0 = y.copy(), r.copy()
            self.builds += 1
        self.uses += 1
        return self.pairs


def _pairs_within(y: np.ndarray, reach: float) -> np.ndarray:
    if len(y) < 2:
        return np.empty((0, 2), dtype=np.int64)
    return cKDTree(y).query_pairs(reach, output_type="ndarray")


def detect(
    g: Grains,
    walls: WallSet | None,
    margin: float,
    mu: float,
    mu_wall: float,
    neighbours: NeighbourList | None = None,
    compiled: bool = False,
) -> Contacts:
    """Disc-disc and disc-wall pairs whose gap is below ``margin`` (which should cover the
    step's motion), with their normals and gaps; disc pairs come from ``neighbours`` (a
    Verlet list, sorted from the top down) if given, else from a fresh k-d tree. The disc
    contacts keep the order of the pairs, the wall contacts follow, disc by disc. A wall
    contact's friction is its wall's (``Wall.friction``), or ``mu_wall``.
    ``compiled``: the same with the loops of ``contact_kernels``."""
    nb = g.count
    rmax = float(g.r.max()) if nb else 0.0
    if neighbours is not None:
        pairs = neighbours.pairs_for(g.y, g.r, margin)
    else:
        pairs = _pairs_within(g.y, 2 * rmax + margin)
    if compiled:
        i, j = np.empty(len(pairs), np.int64), np.empty(len(pairs), np.int64)
        n, gap, q = np.empty((len(pairs), 2)), np.empty(len(pairs)), np.empty(len(pairs), np.int64)
        k = ck.pair_gaps(pairs, g.y, g.r, margin, i, j, n, gap, q)
        i, j, n, gap, q = i[:k], j[:k], n[:k], gap[:k], q[:k]
    else:
        i, j = pairs[:, 0], pairs[:, 1]
        d = g.y[j] - g.y[i]
        dist = np.sqrt(np.einsum("kd,kd->k", d, d))
        gap = dist - g.r[i] - g.r[j]
        q = np.flatnonzero(gap < margin)
        i, j, d, dist, gap = i[q], j[q], d[q], dist[q], gap[q]
        n = d / dist[:, None]
    wv = np.zeros((len(i), 2))
    mus = np.full(len(i), mu)
    key = i * (nb + 1) + j
    seg = np.full(len(i), -1)
    if walls is not None and walls.n_segments and nb:
        if compiled and walls.n_segments <= 16:
            m = nb * walls.n_segments
            pi, si, dw = np.empty(m, np.int64), np.empty(m, np.int64), np.empty(m)
            c = np.empty((m, 2))
            k = ck.wall_gaps(g.y, g.r, walls.a, walls.b, margin, pi, si, c, dw)
            pi, si, c, dw = pi[:k], si[:k], c[:k], dw[:k]
            gw = dw - g.r[pi]
        else:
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
        own = walls.seg_friction[si]  # a wall's own friction where it has one
        mus = np.concatenate([mus, np.where(np.isnan(own), mu_wall, own)])
        sid = walls.segment_id[si]  # stable across steps, even when a wall is removed
        key = np.concatenate([key, -(pi * (walls.n_all_segments + 1) + sid + 1)])
        seg = np.concatenate([seg, si])
    pair = np.concatenate([q, np.full(len(i) - len(q), -1, dtype=np.int64)])
    listing = (id(neighbours), neighbours.builds) if neighbours is not None else None
    return Contacts(i=i, j=j, n=n, gap=gap, wall_velocity=wv, mu=mus, key=key, wall_segment=seg,
                    pair=pair, listing=listing)  # fmt: skip


def warm_start(c: Contacts, previous: Contacts | None) -> None:
    """Start from the impulses the same pairs had at the previous step (zero for new ones)."""
    if previous is None or previous.count == 0 or c.count == 0:
        return
    scale = c.dt / previous.dt if c.dt and previous.dt else 1.0
    if c.listing is not None and c.listing == previous.listing:
        # the same Verlet list: disc pairs match by their index in it, walls by key
        npairs = int(max(c.pair.max(initial=-1), previous.pair.max(initial=-1))) + 1
        at = np.full(npairs + 1, -1, dtype=np.int64)  # slot npairs: the walls
        disc = previous.pair >= 0
        at[previous.pair[disc]] = np.flatnonzero(disc)
        src = at[np.where(c.pair >= 0, c.pair, npairs)]
        same = src >= 0
        c.p_n[same] = scale * previous.p_n[src[same]]
        c.p_t[same] = scale * previous.p_t[src[same]]
        c.colour[same] = previous.colour[src[same]]
        walls, pwalls = np.flatnonzero(c.pair < 0), np.flatnonzero(~disc)
        if len(walls) and len(pwalls):
            _match_keys(c, walls, previous, pwalls, scale)
        return
    _match_keys(c, np.arange(c.count), previous, np.arange(previous.count), scale)


def _match_keys(c: Contacts, rows, previous: Contacts, prows, scale: float) -> None:
    """Warm start of c's contacts ``rows`` from previous's ``prows`` with the same key."""
    order = prows[np.argsort(previous.key[prows])]
    keys = previous.key[order]
    pos = np.clip(np.searchsorted(keys, c.key[rows]), 0, len(keys) - 1)
    same = keys[pos] == c.key[rows]
    # impulses are forces times the step: scale them if the step changed (settling to run)
    src, dst = order[pos[same]], rows[same]
    c.p_n[dst] = scale * previous.p_n[src]
    c.p_t[dst] = scale * previous.p_t[src]
    c.colour[dst] = previous.colour[src]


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
    backend: str = "numpy",
    order: np.ndarray | None = None,
    criterion: str = "change",
    queue: bool = False,
) -> SolveInfo:
    """Projected Gauss-Seidel or Jacobi on the contact impulses; updates g.v, g.w in place.

    The impulses of ``c`` are the starting point (a warm start): their velocity changes are
    added first. ``"gauss-seidel"``: contacts are coloured so that no two of a
    colour share a body, and the colours are swept in turn, each with whole-array operations.
    ``"jacobi"``: all contacts at once, each body receiving its contacts' corrections divided
    by their number (times ``relax``). Per contact the normal and tangential parts decouple
    for discs (W_nt = 0), so the local problem is solved exactly: Signorini on the end-of-step
    gap, u_n >= -gap / dt, then the Coulomb cone. Convergence (``criterion``): ``"change"``,
    the largest change of a contact's relative velocity in a sweep is below ``tol`` (m/s);
    ``"overlap"``, after a sweep no contact approaches faster than its target by ``tol``, so
    that no overlap at the end of the step exceeds tol * dt (the paper's criterion, section
    4.7: "no overlap occurs at the end of the time step"); ``"normal"``, after a sweep the
    normal complementarity |min(p_n W_nn, u_n - target)| is below ``tol`` everywhere: no
    overlap beyond tol * dt and no contact pushing while it opens. The tangential impulses
    are not tested by the last two: with mu = 0.9 the frictional sweep stalls (docs/grains.md),
    and "change" then takes most of the sweeps.

    ``backend="compiled"`` (Gauss-Seidel only; needs numba) runs the same sweep as one
    compiled loop over the contacts (``contact_kernels``), in ``order`` if given (e.g. the
    colour order, to reproduce the numpy iterates) or else in the contacts' order (top down
    from a Verlet list: ``detect``). With ``queue`` (compiled, "change" only, no ``order``)
    the contacts are solved from a queue instead of in full sweeps: a contact goes back in
    it when a neighbour's impulse changed a velocity by more than ``tol``
    (``contact_kernels._gauss_seidel_queue``); ``iterations`` then counts the updates per
    contact, rounded up.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, not {method!r}")
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, not {backend!r}")
    if criterion not in CRITERIA:
        raise ValueError(f"criterion must be one of {CRITERIA}, not {criterion!r}")
    if c.count == 0:
        return SolveInfo(0, 0.0, c)
    V, inv, a, b, ra, rb = _body_arrays(g, c)
    if backend == "compiled":
        return _solve_compiled(
            g, c, V, inv, a, b, ra, rb, dt, tol, max_iter, method, order,
            CRITERIA.index(criterion), queue=queue,
        )  # fmt: skip
    Ga, Gb = contact_operators(c.n, ra, rb)
    Ra = inv[a][:, None, :] * Ga  # velocity change of a per unit impulse (before the minus)
    Rb = inv[b][:, None, :] * Gb
    W = np.einsum("kcd,kcd->kc", Ga, Ra) + np.einsum("kcd,kcd->kc", Gb, Rb)  # W_nn, W_tt
    iW = 1.0 / W
    target = -c.gap / dt
    mu = c.mu
    P = np.column_stack([c.p_n, c.p_t])
    if method == "apgd":
        return _solve_apgd(
            g, c, V, a, b, Ga, Gb, Ra, Rb, W, target, mu, P, tol, max_iter, criterion
        )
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
        if criterion != "change":  # measured after the sweep
            Un = np.einsum("kd,kd->k", Gb[:, 0], V[b]) - np.einsum("kd,kd->k", Ga[:, 0], V[a])
            if criterion == "overlap":  # the approach beyond the target
                res = max(float((target - Un).max()), 0.0)
            else:  # normal complementarity
                res = float(np.abs(np.minimum(P[:, 0] * W[:, 0], Un - target)).max())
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


def _solve_compiled(
    g, c, V, inv, a, b, ra, rb, dt, tol, max_iter, method, order, criterion, queue=False
):
    if method != "gauss-seidel":
        raise ValueError(f"the compiled backend has Gauss-Seidel only, not {method!r}")
    if not ck.HAVE_NUMBA:
        raise ValueError("the compiled backend needs numba (pip install numba, or the fast extra)")
    if queue and order is None and criterion == 0:
        P = np.column_stack([c.p_n, c.p_t])
        upd, res, ok = ck.gauss_seidel_queue(
            a, b, np.ascontiguousarray(c.n), ra, rb, inv[:, 0].copy(), inv[:, 2].copy(),
            V, P, -c.gap / dt, c.mu, tol, max_iter * c.count,
        )  # fmt: skip
        c.p_n, c.p_t = P[:, 0].copy(), P[:, 1].copy()
        nb = g.count
        g.v[:] = V[:nb, :2]
        g.w[:] = V[:nb, 2]
        return SolveInfo(-(-int(upd) // c.count), float(res), c, converged=bool(ok))
    natural = order is None  # the detection's order (top down with a Verlet list)
    o = np.arange(c.count) if natural else np.asarray(order, dtype=np.int64)
    P = np.column_stack([c.p_n, c.p_t])
    it, res = ck.gauss_seidel(
        o, a, b, np.ascontiguousarray(c.n), ra, rb, inv[:, 0].copy(), inv[:, 2].copy(),
        V, P, -c.gap / dt, c.mu, tol, max_iter, criterion,
    )  # fmt: skip
    c.p_n, c.p_t = P[:, 0].copy(), P[:, 1].copy()
    nb = g.count
    g.v[:] = V[:nb, :2]
    g.w[:] = V[:nb, 2]
    return SolveInfo(int(it), float(res), c, converged=res < tol)


def _cone(P: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """Projection of impulses (p_n, p_t) on the 2D Coulomb cones |p_t| <= mu p_n."""
    pn, pt = P[:, 0], P[:, 1]
    at = np.abs(pt)
    inside = at <= mu * pn
    polar = mu * at <= -pn
    s = (pn + mu * at) / (1.0 + mu * mu)
    out = np.column_stack([s, mu * s * np.sign(pt)])
    out[inside] = P[inside]
    out[polar & ~inside] = 0.0
    return out


def _solve_apgd(g, c, V0, a, b, Ga, Gb, Ra, Rb, W, target, mu, P, tol, max_iter, criterion):
    """Accelerated projected gradient descent on the cone complementarity problem (Mazhar,
    Heyn, Negrut and Tasora, ACM TOG 34, 2015): Nesterov's scheme with a backtracked step
    1/L, adaptive restart, and the projection on the Coulomb cones. It minimises
    1/2 P.N P + P.r over the cones, whose optimality conditions are Coulomb's with the
    Anitescu convexification: a sliding contact opens at mu |u_t| instead of staying closed.
    The gradient N P + r is the relative velocity minus its target: one scatter and one
    gather per evaluation, whatever the contacts' colouring."""

    def velocity(Q):
        V = V0.copy()
        _scatter(V, a, b, np.einsum("kc,kcd->kd", Q, Ra), np.einsum("kc,kcd->kd", Q, Rb))
        return V

    def gradient(Q):
        V = velocity(Q)
        U = np.einsum("kcd,kd->kc", Gb, V[b]) - np.einsum("kcd,kd->kc", Ga, V[a])
        U[:, 0] -= target
        return U, V

    r, _ = gradient(np.zeros_like(P))

    def energy(Q, grad):  # 1/2 Q.N Q + Q.r with grad = N Q + r
        return 0.5 * float(np.einsum("kc,kc->", Q, grad + r))

    def residual(Q, grad, last):
        if criterion == "change":
            return float(np.abs((Q - last) * W).max())
        if criterion == "overlap":
            return max(float(-grad[:, 0].min()), 0.0)
        return float(np.abs(np.minimum(Q[:, 0] * W[:, 0], grad[:, 0])).max())

    x = _cone(P, mu)
    y = x.copy()
    L = float((W.max(axis=1)).max())  # the Delassus diagonal bounds its spectral radius below
    theta, res, it = 1.0, np.inf, 0
    gy, _ = gradient(y)
    for it in range(1, max_iter + 1):  # noqa: B007
        fy = energy(y, gy)
        while True:
            xn = _cone(y - gy / L, mu)
            gx, _ = gradient(xn)
            d = xn - y
            if energy(xn, gx) <= fy + float(np.einsum("kc,kc->", gy, d)) + 0.5 * L * float(
                np.einsum("kc,kc->", d, d)
            ) * (1 + 1e-12):
                break
            L *= 2.0
        res = residual(xn, gx, x)
        if res < tol:
            x = xn
            break
        tn = 0.5 * (-theta * theta + theta * np.sqrt(theta * theta + 4.0))
        beta = theta * (1.0 - theta) / (theta * theta + tn)
        if float(np.einsum("kc,kc->", gy, xn - x)) > 0:  # restart
            y, tn = xn.copy(), 1.0
        else:
            y = xn + beta * (xn - x)
        x, theta = xn, tn
        gy, _ = gradient(y)
        L *= 0.9
    V = velocity(x)
    c.p_n, c.p_t = x[:, 0].copy(), x[:, 1].copy()
    nb = g.count
    g.v[:] = V[:nb, :2]
    g.w[:] = V[:nb, 2]
    return SolveInfo(it, res, c, converged=res < tol)


def _scatter(V: np.ndarray, a: np.ndarray, b: np.ndarray, dVa, dVb) -> None:
    """V[a] -= dVa and V[b] += dVb, summing over contacts that share a body."""
    for d in range(V.shape[1]):
        V[:, d] -= np.bincount(a, dVa[:, d], minlength=len(V))
        V[:, d] += np.bincount(b, dVb[:, d], minlength=len(V))
