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

try:
    import numba

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised where numba is absent
    numba = None
    HAVE_NUMBA = False


def _gauss_seidel(order, a, b, n, ra, rb, inv_m, inv_i, V, P, target, mu, tol, max_iter):
    """Projected Gauss-Seidel on contact impulses P (k, 2) with the bodies' generalised
    velocities V (rows, 3), both updated in place. Contact c joins rows a[c] and b[c]
    (inverse mass and inertia inv_m, inv_i; zero for a wall's row) along the unit normal
    n[c] from a to b, with lever arms ra, rb. The warm-start impulses already in P are
    applied first. Returns (sweeps, residual): the residual is the largest change of a
    contact velocity in the last sweep, which is below ``tol`` on convergence."""
    k = len(order)
    iwn = np.empty(k)
    iwt = np.empty(k)
    wn = np.empty(k)
    wt = np.empty(k)
    for c in range(k):
        ia, ib = a[c], b[c]
        nx, ny = n[c, 0], n[c, 1]
        s = nx * nx + ny * ny
        wn[c] = inv_m[ia] * s + inv_m[ib] * s
        wt[c] = (
            inv_m[ia] * s + inv_i[ia] * ra[c] * ra[c] + inv_m[ib] * s + inv_i[ib] * rb[c] * rb[c]
        )
        iwn[c] = 1.0 / wn[c]
        iwt[c] = 1.0 / wt[c]
        pn, pt = P[c, 0], P[c, 1]
        fx = pn * nx - pt * ny
        fy = pn * ny + pt * nx
        V[ia, 0] -= inv_m[ia] * fx
        V[ia, 1] -= inv_m[ia] * fy
        V[ia, 2] -= inv_i[ia] * ra[c] * pt
        V[ib, 0] += inv_m[ib] * fx
        V[ib, 1] += inv_m[ib] * fy
        V[ib, 2] -= inv_i[ib] * rb[c] * pt
    res = np.inf
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007
        res = 0.0
        for q in range(k):
            c = order[q]
            ia, ib = a[c], b[c]
            nx, ny = n[c, 0], n[c, 1]
            dvx = V[ib, 0] - V[ia, 0]
            dvy = V[ib, 1] - V[ia, 1]
            un = nx * dvx + ny * dvy
            ut = -ny * dvx + nx * dvy - rb[c] * V[ib, 2] - ra[c] * V[ia, 2]
            pn0, pt0 = P[c, 0], P[c, 1]
            pn = pn0 - (un - target[c]) * iwn[c]
            if pn < 0.0:
                pn = 0.0
            lim = mu[c] * pn
            pt = pt0 - ut * iwt[c]
            if pt > lim:
                pt = lim
            elif pt < -lim:
                pt = -lim
            dpn, dpt = pn - pn0, pt - pt0
            e = abs(dpn * wn[c])
            if e > res:
                res = e
            e = abs(dpt * wt[c])
            if e > res:
                res = e
            P[c, 0], P[c, 1] = pn, pt
            fx = dpn * nx - dpt * ny
            fy = dpn * ny + dpt * nx
            V[ia, 0] -= inv_m[ia] * fx
            V[ia, 1] -= inv_m[ia] * fy
            V[ia, 2] -= inv_i[ia] * ra[c] * dpt
            V[ib, 0] += inv_m[ib] * fx
            V[ib, 1] += inv_m[ib] * fy
            V[ib, 2] -= inv_i[ib] * rb[c] * dpt
        if res < tol:
            break
    return it, res


if HAVE_NUMBA:
    gauss_seidel = numba.njit(cache=True, nogil=True)(_gauss_seidel)
else:  # pragma: no cover
    gauss_seidel = None
