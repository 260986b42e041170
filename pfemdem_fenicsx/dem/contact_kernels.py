"""Compiled kernels of the contact problem (optional: numba, in the ``fast`` extra).

The numpy solver of ``contacts`` is the reference. Its projected Gauss-Seidel sweeps the
contacts colour by colour, a dozen whole-array operations per colour, so that a sub-step of a
few hundred grains costs a few thousand Python-level calls whatever the arithmetic. The same
sweep written as one loop over the contacts costs the arithmetic only. The kernel below is
that loop. Given the contacts in colour order it computes the iterates of the numpy sweep
(within a colour no two contacts share a body, so the order inside a colour does not matter);
``tests/test_contact_kernels.py`` compares the two. In a run it sweeps the contacts in any
order (no colouring is needed), sorted from the bottom up.

The kernel is written for discs (three generalised velocities per body, W_nt = 0); spheres
would need six and the 3 x 3 local problem.
"""

from __future__ import annotations

import numpy as np

from pfemdem_fenicsx.kernels import HAVE_NUMBA, numba


def _apply(c, a, b, n, ra, rb, inv_m, inv_i, V, dpn, dpt):
    """Add the impulse (dpn, dpt) of contact c to its bodies' velocities (-) and (+)."""
    ia, ib = a[c], b[c]
    nx, ny = n[c, 0], n[c, 1]
    fx = dpn * nx - dpt * ny
    fy = dpn * ny + dpt * nx
    V[ia, 0] -= inv_m[ia] * fx
    V[ia, 1] -= inv_m[ia] * fy
    V[ia, 2] -= inv_i[ia] * ra[c] * dpt
    V[ib, 0] += inv_m[ib] * fx
    V[ib, 1] += inv_m[ib] * fy
    V[ib, 2] -= inv_i[ib] * rb[c] * dpt


def _prepare(a, b, n, ra, rb, inv_m, inv_i, V, P):
    """The diagonal of the Delassus operator (W_nn, W_tt per contact) and its inverse, with
    the warm-start impulses already in P applied to V."""
    k = len(a)
    w = np.empty((k, 2))
    iw = np.empty((k, 2))
    for c in range(k):
        ia, ib = a[c], b[c]
        s = n[c, 0] * n[c, 0] + n[c, 1] * n[c, 1]
        w[c, 0] = inv_m[ia] * s + inv_m[ib] * s
        w[c, 1] = (
            inv_m[ia] * s + inv_i[ia] * ra[c] * ra[c] + inv_m[ib] * s + inv_i[ib] * rb[c] * rb[c]
        )
        iw[c, 0] = 1.0 / w[c, 0]
        iw[c, 1] = 1.0 / w[c, 1]
        _apply(c, a, b, n, ra, rb, inv_m, inv_i, V, P[c, 0], P[c, 1])
    return w, iw


def _solve_one(c, a, b, n, ra, rb, inv_m, inv_i, V, P, target, mu, w, iw):
    """The exact local solve of contact c (Signorini, then the Coulomb cone), applied to P
    and V; returns the largest change it made to a contact velocity."""
    ia, ib = a[c], b[c]
    nx, ny = n[c, 0], n[c, 1]
    dvx = V[ib, 0] - V[ia, 0]
    dvy = V[ib, 1] - V[ia, 1]
    un = nx * dvx + ny * dvy
    ut = -ny * dvx + nx * dvy - rb[c] * V[ib, 2] - ra[c] * V[ia, 2]
    pn0, pt0 = P[c, 0], P[c, 1]
    pn = max(pn0 - (un - target[c]) * iw[c, 0], 0.0)
    lim = mu[c] * pn
    pt = min(max(pt0 - ut * iw[c, 1], -lim), lim)
    P[c, 0], P[c, 1] = pn, pt
    _apply(c, a, b, n, ra, rb, inv_m, inv_i, V, pn - pn0, pt - pt0)
    return max(abs((pn - pn0) * w[c, 0]), abs((pt - pt0) * w[c, 1]))


if HAVE_NUMBA:  # the kernels below call the compiled helpers
    _apply = numba.njit(cache=True, nogil=True)(_apply)
    _prepare = numba.njit(cache=True, nogil=True)(_prepare)
    _solve_one = numba.njit(cache=True, nogil=True)(_solve_one)


def _gauss_seidel(order, a, b, n, ra, rb, inv_m, inv_i, V, P, target, mu, tol, max_iter,
                  criterion):  # fmt: skip
    """Projected Gauss-Seidel on contact impulses P (k, 2) with the bodies' generalised
    velocities V (rows, 3), both updated in place. Contact c joins rows a[c] and b[c]
    (inverse mass and inertia inv_m, inv_i; zero for a wall's row) along the unit normal
    n[c] from a to b, with lever arms ra, rb. The warm-start impulses already in P are
    applied first. The sweeps go through ``order``. Returns (sweeps, residual), the residual
    below ``tol`` on convergence. ``criterion`` 0 ("change"): the largest change of a contact
    velocity in the last sweep; 1 ("overlap"): after the sweep, the largest approach beyond a
    contact's target velocity (the end-of-step overlap over dt); 2 ("normal"): after the
    sweep, the largest |min(p_n W_nn, u_n - target)|, the normal complementarity (no overlap,
    and no push where the contact opens)."""
    k = len(order)
    w, iw = _prepare(a, b, n, ra, rb, inv_m, inv_i, V, P)
    res = np.inf
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007 (the count is returned)
        res = 0.0
        for q in range(k):
            res = max(res, _solve_one(order[q], a, b, n, ra, rb, inv_m, inv_i, V, P, target,
                                      mu, w, iw))  # fmt: skip
        if criterion > 0:
            res = 0.0
            for c in range(k):
                ia, ib = a[c], b[c]
                un = n[c, 0] * (V[ib, 0] - V[ia, 0]) + n[c, 1] * (V[ib, 1] - V[ia, 1])
                e = target[c] - un
                if criterion == 2:  # normal complementarity: min(p_n W_nn, u_n - target)
                    e = abs(min(P[c, 0] * w[c, 0], un - target[c]))
                res = max(res, e)
        if res < tol:
            break
    return it, res


if HAVE_NUMBA:
    gauss_seidel = numba.njit(cache=True, nogil=True)(_gauss_seidel)
    prepare = _prepare
else:  # pragma: no cover
    gauss_seidel = None
    prepare = _prepare  # Python loops without numba: slow, but the same


def _pair_gaps(pairs, y, r, margin, i, j, n, gap, q):
    """The pairs of ``pairs`` whose gap is below ``margin``, in their order: fills i, j, the
    unit normal n from i to j, the gap and the index in ``pairs``; returns how many."""
    k = 0
    for p in range(len(pairs)):
        a, b = pairs[p, 0], pairs[p, 1]
        dx, dy = y[b, 0] - y[a, 0], y[b, 1] - y[a, 1]
        d = np.sqrt(dx * dx + dy * dy)
        e = d - r[a] - r[b]
        if e < margin:
            i[k], j[k], gap[k], q[k] = a, b, e, p
            n[k, 0], n[k, 1] = dx / d, dy / d
            k += 1
    return k


def _wall_gaps(y, r, wa, wb, margin, pi, si, c, dw):
    """Disc-segment pairs whose gap is below ``margin``, disc by disc and segment by segment:
    fills the disc and segment, the closest point on the segment and the distance to it;
    returns how many (``pi`` etc. must hold len(y) * len(wa))."""
    k = 0
    for p in range(len(y)):
        for s in range(len(wa)):
            ex, ey = wb[s, 0] - wa[s, 0], wb[s, 1] - wa[s, 1]
            L2 = ex * ex + ey * ey
            t = ((y[p, 0] - wa[s, 0]) * ex + (y[p, 1] - wa[s, 1]) * ey) / (L2 if L2 > 0 else 1.0)
            t = min(max(t, 0.0), 1.0)
            cx, cy = wa[s, 0] + t * ex, wa[s, 1] + t * ey
            d = np.sqrt((y[p, 0] - cx) ** 2 + (y[p, 1] - cy) ** 2)
            if d - r[p] < margin and d > 0:
                pi[k], si[k], dw[k] = p, s, d
                c[k, 0], c[k, 1] = cx, cy
                k += 1
    return k


if HAVE_NUMBA:
    pair_gaps = numba.njit(cache=True, nogil=True)(_pair_gaps)
    wall_gaps = numba.njit(cache=True, nogil=True)(_wall_gaps)
else:  # pragma: no cover
    pair_gaps = wall_gaps = None


def _contacts_of_bodies(a, b, rows):
    """The contacts of each body row as compressed rows (start, contacts): body r's are
    contacts[start[r]:start[r + 1]]."""
    k = len(a)
    start = np.zeros(rows + 1, dtype=np.int64)
    for c in range(k):
        start[a[c] + 1] += 1
        start[b[c] + 1] += 1
    for r in range(rows):
        start[r + 1] += start[r]
    fill = start[:-1].copy()
    contacts = np.empty(2 * k, dtype=np.int64)
    for c in range(k):
        contacts[fill[a[c]]] = c
        fill[a[c]] += 1
        contacts[fill[b[c]]] = c
        fill[b[c]] += 1
    return start, contacts


if HAVE_NUMBA:
    _contacts_of_bodies = numba.njit(cache=True, nogil=True)(_contacts_of_bodies)


def _gauss_seidel_queue(a, b, n, ra, rb, inv_m, inv_i, V, P, target, mu, tol, max_updates):
    """Projected Gauss-Seidel driven by a queue of contacts, in the manner of the peer's
    solver: the contacts start in the queue in their order; one taken from it is solved
    exactly (``_solve_one``, as in ``_gauss_seidel``), and if its impulse changed a contact
    velocity by more than ``tol`` the contacts of its two bodies (walls excepted) go back in
    the queue. The queue empties once no contact has a neighbour whose last correction
    exceeded ``tol`` since it was last solved: the "change" criterion of the full sweeps
    applied contact by contact, with work only where the velocities still change. Returns
    (updates, residual, converged): with an empty queue the residual is the largest last
    correction below ``tol`` (those above it were each followed by their neighbours'
    solves); stopped by ``max_updates``, the largest correction of the last len(a) updates."""
    k = len(a)
    count, touching = _contacts_of_bodies(a, b, len(inv_m))  # each body's contacts
    w, iw = _prepare(a, b, n, ra, rb, inv_m, inv_i, V, P)
    queue = np.empty(k, dtype=np.int64)  # a ring: at most k contacts are queued at once
    queued = np.ones(k, dtype=np.bool_)
    for c in range(k):
        queue[c] = c
    head, size, updates = 0, k, 0
    recent = np.zeros(max(k, 1))  # the last k corrections, for the residual
    last = np.zeros(k)  # each contact's last correction
    while size > 0 and updates < max_updates:
        c = queue[head]
        head = head + 1 if head + 1 < k else 0
        size -= 1
        queued[c] = False
        e = _solve_one(c, a, b, n, ra, rb, inv_m, inv_i, V, P, target, mu, w, iw)
        recent[updates % k] = e
        last[c] = e
        updates += 1
        if e > tol:
            for body in (a[c], b[c]):
                if inv_m[body] == 0.0:
                    continue  # a wall: the impulse does not move it
                for q in range(count[body], count[body + 1]):
                    d = touching[q]
                    if not queued[d]:
                        queued[d] = True
                        tail = head + size
                        queue[tail - k if tail >= k else tail] = d
                        size += 1
    res = 0.0
    if size > 0:  # stopped by max_updates: not converged
        for q in range(min(updates, k)):
            res = max(res, recent[q])
        return updates, res, False
    for c in range(k):
        if last[c] <= tol:
            res = max(res, last[c])
    return updates, res, True


if HAVE_NUMBA:
    gauss_seidel_queue = numba.njit(cache=True, nogil=True)(_gauss_seidel_queue)
else:  # pragma: no cover
    gauss_seidel_queue = None


def _queue_solve(a, b, n, ra, rb, inv_m, inv_i, V, P, target, mu, w, iw, tol, max_updates,
                 start, contacts, queued, seeds, rows):  # fmt: skip
    """The queue of ``_gauss_seidel_queue`` started from the contacts ``seeds`` and those of
    the bodies ``rows`` (through the compressed rows of ``_contacts_of_bodies``), with the
    Delassus diagonal w, iw of ``_prepare``: the local solve of one iteration of the domain
    decomposition (``dem.distributed``), which queues again the contacts of the bodies whose
    velocities the gluing changed. ``queued`` (all False on return from a converged solve)
    flags the contacts in the queue. Returns (updates, residual, converged) as the full
    solve does, the residual over the contacts solved."""
    k = len(a)
    queue = np.empty(max(k, 1), dtype=np.int64)
    size = 0
    for q in range(len(seeds)):
        c = seeds[q]
        if not queued[c]:
            queued[c] = True
            queue[size] = c
            size += 1
    for q in range(len(rows)):
        body = rows[q]
        for p in range(start[body], start[body + 1]):
            c = contacts[p]
            if not queued[c]:
                queued[c] = True
                queue[size] = c
                size += 1
    head, updates, res = 0, 0, 0.0
    while size > 0 and updates < max_updates:
        c = queue[head]
        head = head + 1 if head + 1 < k else 0
        size -= 1
        queued[c] = False
        e = _solve_one(c, a, b, n, ra, rb, inv_m, inv_i, V, P, target, mu, w, iw)
        updates += 1
        if e > tol:
            for body in (a[c], b[c]):
                if inv_m[body] == 0.0:
                    continue  # a wall: the impulse does not move it
                for q in range(start[body], start[body + 1]):
                    d = contacts[q]
                    if not queued[d]:
                        queued[d] = True
                        tail = head + size
                        queue[tail - k if tail >= k else tail] = d
                        size += 1
        else:
            res = max(res, e)
    if size > 0:
        return updates, np.inf, False
    return updates, res, True


contacts_of_bodies = _contacts_of_bodies
if HAVE_NUMBA:
    queue_solve = numba.njit(cache=True, nogil=True)(_queue_solve)
else:  # pragma: no cover
    queue_solve = _queue_solve
