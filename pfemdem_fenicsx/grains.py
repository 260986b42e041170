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
on i), and the torques are -r p_t on both bodies.

Work in progress (issue 4): disc-disc and disc-wall contacts and the solver exist and are
tested on the analytic cases (slope rolling and sliding, drop, moving belt, a resting stack);
packed-column generation, sub-stepping, outputs and the dry collapse do not. On a stack of five
discs at rest (tol 1e-8 m/s) a cold start takes 519 Jacobi or 137 Gauss-Seidel sweeps, a warm
start 1-8 Gauss-Seidel sweeps per step.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from .walls import WallSet, closest_on_segments


@dataclass
class Grains:
    """Disc state: positions y (n, 2), velocities v (n, 2), angular velocities w (n,),
    radii r (n,), masses m (n,); moments of inertia of uniform discs, I = m r^2 / 2."""

    y: np.ndarray
    v: np.ndarray
    w: np.ndarray
    r: np.ndarray
    m: np.ndarray
    last_contacts: Contacts | None = None  # the previous step's impulses, for a warm start

    @property
    def inertia(self) -> np.ndarray:
        return 0.5 * self.m * self.r**2

    @classmethod
    def discs(cls, y, r, density: float) -> Grains:
        y = np.atleast_2d(np.asarray(y, dtype=float))
        r = np.broadcast_to(np.asarray(r, dtype=float), (len(y),)).copy()
        if (r <= 0).any() or density <= 0:
            raise ValueError("radii and density must be positive")
        m = density * np.pi * r**2  # per unit depth (2D discs)
        return cls(y=y, v=np.zeros_like(y), w=np.zeros(len(y)), r=r, m=m)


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
    p_n: np.ndarray = field(default=None)
    p_t: np.ndarray = field(default=None)

    def __post_init__(self):
        if self.p_n is None:
            self.p_n = np.zeros(len(self.i))
            self.p_t = np.zeros(len(self.i))

    @property
    def count(self) -> int:
        return len(self.i)


def detect(g: Grains, walls: WallSet | None, margin: float, mu: float, mu_wall: float) -> Contacts:
    """Disc-disc and disc-wall pairs whose gap is below ``margin`` (which should cover the
    step's motion), with their normals and gaps."""
    rmax = float(g.r.max()) if len(g.r) else 0.0
    pairs = cKDTree(g.y).query_pairs(2 * rmax + margin, output_type="ndarray")
    i, j = pairs[:, 0], pairs[:, 1]
    d = g.y[j] - g.y[i]
    dist = np.linalg.norm(d, axis=1)
    gap = dist - g.r[i] - g.r[j]
    keep = gap < margin
    i, j, d, dist, gap = i[keep], j[keep], d[keep], dist[keep], gap[keep]
    n = d / dist[:, None]
    wv = np.zeros((len(i), 2))
    mus = np.full(len(i), mu)
    nb = len(g.m)
    key = i * (nb + 1) + j
    if walls is not None and walls.n_segments:
        pi, si = walls.candidates(g.y, rmax + margin)
        c, dw = closest_on_segments(g.y[pi], walls.a[si], walls.b[si])
        gw = dw - g.r[pi]
        ok = (gw < margin) & (dw > 0)
        pi, si, c, dw, gw = pi[ok], si[ok], c[ok], dw[ok], gw[ok]
        # one contact per disc and wall point: the nearest segment of each disc-corner pair
        nw = (c - g.y[pi]) / dw[:, None]
        i = np.concatenate([i, pi])
        j = np.concatenate([j, np.full(len(pi), -1)])
        n = np.concatenate([n, nw])
        gap = np.concatenate([gap, gw])
        wv = np.concatenate([wv, walls.seg_velocity[si]])
        mus = np.concatenate([mus, np.full(len(pi), mu_wall)])
        key = np.concatenate([key, -(pi * (walls.n_segments + 1) + si + 1)])
    return Contacts(i=i, j=j, n=n, gap=gap, wall_velocity=wv, mu=mus, key=key)


def warm_start(c: Contacts, previous: Contacts | None) -> None:
    """Start from the impulses the same pairs had at the previous step (zero for new ones)."""
    if previous is None or previous.count == 0 or c.count == 0:
        return
    order = np.argsort(previous.key)
    keys = previous.key[order]
    pos = np.clip(np.searchsorted(keys, c.key), 0, len(keys) - 1)
    same = keys[pos] == c.key
    c.p_n[same] = previous.p_n[order][pos[same]]
    c.p_t[same] = previous.p_t[order][pos[same]]


def colour_contacts(i: np.ndarray, j: np.ndarray) -> list[np.ndarray]:
    """Split contacts into groups in which no two share a body (j < 0, a wall, is shared by
    none), greedily and vectorised: each round takes every contact that is the first, among
    those left, on both of its bodies."""
    if np.any(i == j):
        raise ValueError("a contact joins a body to itself")
    left = np.arange(len(i))
    nb = int(max(i.max(initial=-1), j.max(initial=-1))) + 1
    groups = []
    while len(left):
        # a contact goes in this group if it is the lowest-numbered one left on each of its
        # bodies; the first contact left always is, so every round makes progress
        first = np.full(nb, len(i))
        np.minimum.at(first, i[left], left)
        on = j[left] >= 0
        np.minimum.at(first, j[left][on], left[on])
        take = (first[i[left]] == left) & (~on | (first[np.maximum(j[left], 0)] == left))
        groups.append(left[take])
        left = left[~take]
    return groups


@dataclass
class SolveInfo:
    iterations: int
    residual: float
    contacts: Contacts | None


def solve_contacts(
    g: Grains,
    c: Contacts,
    dt: float,
    tol: float,
    max_iter: int = 10000,
    relax: float = 1.0,
    method: str = "gauss-seidel",
) -> SolveInfo:
    """Projected Gauss-Seidel or Jacobi on the contact impulses; updates g.v, g.w in place.

    ``"gauss-seidel"``: contacts are coloured so that no two of a colour share a body, and the
    colours are swept in turn, each with whole-array operations. ``"jacobi"``: all contacts at
    once, each body receiving the mean of its contacts' corrections (times ``relax``).
    Convergence: the largest change of a contact's relative velocity in a sweep is below
    ``tol`` (m/s).
    """
    if c.count == 0:
        return SolveInfo(0, 0.0, c)
    n = c.n
    t = np.column_stack([-n[:, 1], n[:, 0]])
    wall = c.j < 0
    jj = np.where(wall, 0, c.j)
    inv_m = 1.0 / g.m
    inv_I = 1.0 / g.inertia
    ri = g.r[c.i]
    rj = np.where(wall, 0.0, g.r[jj])
    im_j = np.where(wall, 0.0, inv_m[jj])
    iI_j = np.where(wall, 0.0, inv_I[jj])
    W_nn = inv_m[c.i] + im_j
    W_tt = inv_m[c.i] + im_j + ri**2 * inv_I[c.i] + rj**2 * iI_j
    target = -c.gap / dt  # Signorini on the gap at the end of the step: u_n >= -gap / dt
    nb = len(g.m)
    counts = np.bincount(c.i, minlength=nb) + np.bincount(jj[~wall], minlength=nb)
    share = relax / np.maximum(counts[c.i], np.where(wall, 1, counts[jj]))
    p_n, p_t = c.p_n.copy(), c.p_t.copy()
    if method == "jacobi":
        groups = [np.arange(c.count)]
    elif method == "gauss-seidel":
        groups = colour_contacts(c.i, c.j)
        share = np.ones(c.count)  # contacts of one colour share no body: full corrections
    else:
        raise ValueError(f"method must be 'gauss-seidel' or 'jacobi', not {method!r}")
    res = np.inf
    for it in range(1, max_iter + 1):  # noqa: B007  (it is reported after the loop)
        res = 0.0
        for k in groups:
            ik, jk, wk = c.i[k], jj[k], wall[k]
            vj = np.where(wk[:, None], c.wall_velocity[k], g.v[jk])
            wj = np.where(wk, 0.0, g.w[jk])
            rel = vj - g.v[ik]
            un = np.einsum("kd,kd->k", rel, n[k])
            ut = np.einsum("kd,kd->k", rel, t[k]) - (g.w[ik] * ri[k] + wj * rj[k])
            pn_new = np.maximum(0.0, p_n[k] - (un - target[k]) / W_nn[k])
            pt_new = np.clip(p_t[k] - ut / W_tt[k], -c.mu[k] * pn_new, c.mu[k] * pn_new)
            dpn, dpt = pn_new - p_n[k], pt_new - p_t[k]
            # a contact's own velocity change for its full correction, as the residual
            res = max(res, float(np.max(np.abs(dpn) * W_nn[k] + np.abs(dpt) * W_tt[k])))
            dpn = dpn * share[k]
            dpt = dpt * share[k]
            p_n[k] += dpn
            p_t[k] += dpt
            dp = dpn[:, None] * n[k] + dpt[:, None] * t[k]
            # -dp on i, +dp on j, torques -r dp_t on both
            on = ~wk
            for d in range(2):
                g.v[:, d] -= np.bincount(ik, dp[:, d], minlength=nb) * inv_m
                g.v[:, d] += np.bincount(jk[on], dp[on, d], minlength=nb) * inv_m
            g.w -= np.bincount(ik, ri[k] * dpt, minlength=nb) * inv_I
            g.w -= np.bincount(jk[on], rj[k][on] * dpt[on], minlength=nb) * inv_I
        if res < tol:
            break
    c.p_n, c.p_t = p_n, p_t
    return SolveInfo(it, res, c)


def step(
    g: Grains,
    dt: float,
    gravity,
    walls: WallSet | None = None,
    mu: float = 0.5,
    mu_wall: float = 0.5,
    tol: float = 1e-9,
    force: np.ndarray | None = None,
    relax: float = 1.0,
    method: str = "gauss-seidel",
) -> SolveInfo:
    """One Moreau-Jean step: free velocities with gravity (and ``force`` per grain), contact
    impulses, then positions (eq 23)."""
    gvec = np.asarray(gravity, dtype=float)
    g.v += dt * gvec
    if force is not None:
        g.v += dt * force / g.m[:, None]
    vmax = float(np.linalg.norm(g.v, axis=1).max()) if len(g.m) else 0.0
    margin = 2.0 * vmax * dt + 1e-3 * float(g.r.min())
    if walls is not None:
        margin += 2.0 * float(np.abs(walls.seg_velocity).max(initial=0.0)) * dt
    c = detect(g, walls, margin, mu, mu_wall)
    warm_start(c, g.last_contacts)
    # the warm-start impulses act before the iteration corrects them
    if c.count:
        t_ = np.column_stack([-c.n[:, 1], c.n[:, 0]])
        p = c.p_n[:, None] * c.n + c.p_t[:, None] * t_
        on = c.j >= 0
        nb = len(g.m)
        ri = g.r[c.i]
        rj = g.r[np.where(on, c.j, 0)]
        for d in range(2):
            g.v[:, d] -= np.bincount(c.i, p[:, d], minlength=nb) / g.m
            g.v[:, d] += np.bincount(c.j[on], p[on, d], minlength=nb) / g.m
        g.w -= np.bincount(c.i, ri * c.p_t, minlength=nb) / g.inertia
        g.w -= np.bincount(c.j[on], rj[on] * c.p_t[on], minlength=nb) / g.inertia
    info = solve_contacts(g, c, dt, tol, relax=relax, method=method)
    g.last_contacts = c
    g.y += dt * g.v
    if walls is not None:
        walls.move_to(walls.t + dt)
    return info
