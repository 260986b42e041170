"""The contact problem of an NSCD step: the contact operators and the solvers (projected
Gauss-Seidel, Jacobi, APGD), numpy reference and compiled kernels."""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from pfemdem_fenicsx import kernels
from pfemdem_fenicsx.dem import contact_kernels as ck
from pfemdem_fenicsx.dem.contacts import colour_contacts
from pfemdem_fenicsx.dem.grains import Grains
from pfemdem_fenicsx.dem.neighbours import Contacts

METHODS = ("gauss-seidel", "jacobi", "apgd")


CRITERIA = ("change", "overlap", "normal")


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

    Gauss-Seidel, where the compiled kernels run (``kernels``), is the same sweep as one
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
    if criterion not in CRITERIA:
        raise ValueError(f"criterion must be one of {CRITERIA}, not {criterion!r}")
    if c.count == 0:
        return SolveInfo(0, 0.0, c)
    V, inv, a, b, ra, rb = _body_arrays(g, c)
    if method == "gauss-seidel" and kernels.compiled():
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
