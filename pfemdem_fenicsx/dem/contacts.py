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

import numpy as np

from pfemdem_fenicsx import kernels
from pfemdem_fenicsx.dem import contact_kernels as ck
from pfemdem_fenicsx.dem.grains import Grains
from pfemdem_fenicsx.dem.neighbours import Contacts, NeighbourList, _pairs_within
from pfemdem_fenicsx.pfem.walls import WallSet, closest_on_segments


def detect(
    g: Grains,
    walls: WallSet | None,
    margin: float,
    mu: float,
    mu_wall: float,
    neighbours: NeighbourList | None = None,
) -> Contacts:
    """Disc-disc and disc-wall pairs whose gap is below ``margin`` (which should cover the
    step's motion), with their normals and gaps; disc pairs come from ``neighbours`` (a
    Verlet list, sorted from the top down) if given, else from a fresh k-d tree. The disc
    contacts keep the order of the pairs, the wall contacts follow, disc by disc. A wall
    contact's friction is its wall's (``Wall.friction``), or ``mu_wall``.
    Where the compiled kernels run (``kernels``), with the loops of ``contact_kernels``."""
    compiled = kernels.compiled()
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
    listing = (neighbours.token, neighbours.builds) if neighbours is not None else None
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


# -- diagnostics -------------------------------------------------------------------------------
def max_overlap(g: Grains, walls: WallSet | None = None) -> float:
    """The largest interpenetration (m) between two discs or a disc and a wall (0 if none)."""
    c = detect(g, walls, 0.0, 0.0, 0.0)
    return float(max(0.0, -c.gap.min())) if c.count else 0.0
